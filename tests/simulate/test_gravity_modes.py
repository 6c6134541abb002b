"""Unit gravity modes: built once, cached on disk exactly when asked, remembered at points."""

import dataclasses
import pickle

import numpy as np
import pytest

from dishsurf.cache import CACHE_ENV
from dishsurf.errors import InputError
from dishsurf.geometry.paraboloid import normals
from dishsurf.structure import loads
from dishsurf.structure.fields import NormalField, SumField, TangentialField, normal_component
from dishsurf.structure.loads import (
    GravityLoad,
    RememberingField,
    field_rms_m,
    unit_gravity_modes,
)
from dishsurf.structure.zernike import ZernikePattern

F, R, HUB = 36.3, 55.0, 6.0


@pytest.fixture
def cache(tmp_path, monkeypatch):
    folder = tmp_path / "cache"
    monkeypatch.setenv(CACHE_ENV, str(folder))
    unit_gravity_modes.cache_clear()
    yield folder
    unit_gravity_modes.cache_clear()


def _points(n=500, seed=0):
    rng = np.random.default_rng(seed)
    r = np.sqrt(rng.uniform(HUB**2, R**2, n))
    phi = rng.uniform(0, 2 * np.pi, n)
    x, y = r * np.cos(phi), r * np.sin(phi)
    return np.column_stack([x, y, (x * x + y * y) / (4 * F)])


def _fresh(gravity, n_points):
    """The modes as built without any cache: each component over its normal RMS."""
    kw = {"focal_length_m": F, "radius_m": R, "hub_radius_m": HUB, "n_points": n_points}
    pts = loads._aperture_points(F, R, HUB, n=n_points)
    out = []
    for comp in gravity.components:
        rms = np.sqrt(np.mean(normal_component(comp, pts, F) ** 2))
        assert field_rms_m(comp, **kw) == pytest.approx(rms, rel=1e-13)
        out.append((comp, rms))
    return out


def test_modes_from_the_disk_cache_equal_a_fresh_build(cache):
    gravity = GravityLoad(F, R, 45.0, hub_radius_m=HUB, seed=3)
    built = unit_gravity_modes(gravity, n_points=2000)
    (path,) = cache.glob("gravity-modes-*.json")
    unit_gravity_modes.cache_clear()  # the next call reads the file
    read = unit_gravity_modes(gravity, n_points=2000)
    pts = _points()
    for a, b, (comp, rms) in zip(built, read, _fresh(gravity, 2000), strict=True):
        assert a is not b
        assert np.array_equal(a.displacement(pts), b.displacement(pts))
        np.testing.assert_allclose(a.displacement(pts), comp.displacement(pts) / rms, rtol=1e-12)
        # Unit normal RMS on the sample it was scaled on.
        assert np.sqrt(
            np.mean(normal_component(b, loads._aperture_points(F, R, HUB, n=2000), F) ** 2)
        ) == (pytest.approx(1.0, rel=1e-12))
    assert path.exists()


def test_without_a_cache_folder_nothing_is_written(tmp_path, monkeypatch):
    # No DISHSURF_CACHE_DIR: the modes are built in memory, nothing lands in the home.
    monkeypatch.delenv(CACHE_ENV, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.chdir(tmp_path)
    unit_gravity_modes.cache_clear()
    try:
        gravity = GravityLoad(F, R, 45.0, hub_radius_m=HUB, seed=3)
        modes = unit_gravity_modes(gravity, n_points=2000)
    finally:
        unit_gravity_modes.cache_clear()
    assert len(modes) == 2 and not list(tmp_path.iterdir())


def test_an_explicit_cache_folder_is_used(tmp_path, monkeypatch):
    monkeypatch.delenv(CACHE_ENV, raising=False)
    unit_gravity_modes.cache_clear()
    try:
        gravity = GravityLoad(F, R, 45.0, hub_radius_m=HUB, seed=3)
        built = unit_gravity_modes(gravity, n_points=2000, cache_dir=tmp_path)
        assert len(list(tmp_path.glob("gravity-modes-*.json"))) == 1
        unit_gravity_modes.cache_clear()
        read = unit_gravity_modes(gravity, n_points=2000, cache_dir=tmp_path)
    finally:
        unit_gravity_modes.cache_clear()
    pts = _points()
    for a, b in zip(built, read, strict=True):
        assert np.array_equal(a.displacement(pts), b.displacement(pts))


def test_another_load_or_sample_misses_the_cache(cache):
    base = GravityLoad(F, R, 45.0, hub_radius_m=HUB, seed=3)
    unit_gravity_modes(base, n_points=2000)
    unit_gravity_modes(dataclasses.replace(base, seed=4), n_points=2000)
    unit_gravity_modes(dataclasses.replace(base, rigging_elevation_deg=50.0), n_points=2000)
    unit_gravity_modes(base, n_points=3000)
    assert len(list(cache.glob("gravity-modes-*.json"))) == 4
    pts = _points()
    a = unit_gravity_modes(base, n_points=2000)[0].displacement(pts)
    b = unit_gravity_modes(dataclasses.replace(base, seed=4), n_points=2000)[0].displacement(pts)
    assert not np.allclose(a, b)


def test_a_stale_file_of_other_code_is_not_used(cache, monkeypatch):
    gravity = GravityLoad(F, R, 45.0, hub_radius_m=HUB, seed=3)
    unit_gravity_modes(gravity, n_points=2000)
    # Code that builds the modes differently has another fingerprint: a new entry.
    unit_gravity_modes.cache_clear()
    monkeypatch.setattr("dishsurf.cache.source_fingerprint", lambda *m: "other code")
    unit_gravity_modes(gravity, n_points=2000)
    assert len(list(cache.glob("gravity-modes-*.json"))) == 2


def test_the_mirrored_random_patterns_are_drawn_as_before():
    # _mirrored_random draws its base modes as RandomSmoothPattern.draw does; the
    # same seed must give the same wavevectors and phases.
    from dishsurf.structure.patterns import RandomSmoothPattern

    kw = {"correlation_length_m": 13.75, "radius_m": R}
    drawn = RandomSmoothPattern.draw(
        np.random.default_rng(9), n_modes=loads._RANDOM_MODES, inner_radius_m=HUB, **kw
    )
    mirrored = loads._mirrored_random(np.random.default_rng(9), -1, hub_radius_m=HUB, **kw)
    m = loads._RANDOM_MODES
    assert np.array_equal(mirrored.wavevectors_per_m[:m], drawn.wavevectors_per_m)
    assert np.array_equal(mirrored.phases_rad[:m], drawn.phases_rad)
    assert np.array_equal(mirrored.phases_rad[m:], drawn.phases_rad + np.pi)


def test_normal_part_without_in_surface_fields_equals_the_normal_component():
    z = ZernikePattern(2, 2, R)
    field = SumField(
        (
            NormalField(1e-3, z, focal_length_m=F),
            TangentialField(2e-3, z, 1e-3, ZernikePattern(1, 1, R), focal_length_m=F),
        )
    )
    pts = _points()
    # normal_component skips the in-surface part; n . d of the whole field agrees.
    n = normals(pts[:, 0], pts[:, 1], F)
    full = np.einsum("ij,ij->i", n, field.displacement(pts))
    np.testing.assert_allclose(normal_component(field, pts, F), full, rtol=1e-13, atol=1e-18)


class _Counting:
    """A field that counts how often it is evaluated."""

    def __init__(self):
        self.calls = 0

    def displacement(self, xyz_m):
        self.calls += 1
        return np.asarray(xyz_m, dtype=float) * 1e-3


def test_remembering_field_answers_repeats_from_memory_as_new_arrays():
    inner = _Counting()
    field = RememberingField(inner)
    pts = _points(50)
    first = field.displacement(pts)
    first[:] = 0.0  # the caller's array: the remembered one must not change
    again = field.displacement(pts.copy())
    assert inner.calls == 1
    assert np.array_equal(again, pts * 1e-3)
    other = pts + 1e-12  # other points, however close, are evaluated
    field.displacement(other)
    assert inner.calls == 2


def test_remembering_field_keeps_only_the_last_point_sets():
    inner = _Counting()
    field = RememberingField(inner)
    sets = [_points(10, seed=s) for s in range(loads._REMEMBER_SETS + 1)]
    for p in sets:
        field.displacement(p)
    field.displacement(sets[-1])
    assert inner.calls == len(sets)
    field.displacement(sets[0])  # the oldest was forgotten
    assert inner.calls == len(sets) + 1


def test_remembering_field_does_not_keep_very_large_point_sets():
    inner = _Counting()
    field = RememberingField(inner)
    big = np.zeros((loads._REMEMBER_MAX_POINTS + 1, 3))
    field.displacement(big)
    field.displacement(big)
    assert inner.calls == 2
    with pytest.raises(InputError):
        RememberingField(object())


def test_remembering_field_pickles_without_its_memory():
    gravity = GravityLoad(F, R, 45.0, hub_radius_m=HUB, seed=3)
    (mode, _) = unit_gravity_modes(gravity, n_points=2000)
    pts = _points()
    before = mode.displacement(pts)  # now remembered
    back = pickle.loads(pickle.dumps(mode))
    assert isinstance(back, RememberingField) and not back._memo
    assert np.array_equal(back.displacement(pts), before)
    assert np.array_equal(back.normal_component(pts, F), mode.normal_component(pts, F))


def test_the_simulate_modules_re_export_the_structure():
    from dishsurf.simulate import deformation as sim_deformation
    from dishsurf.simulate import loads as sim_loads
    from dishsurf.structure import fields

    assert sim_loads.GravityLoad is GravityLoad
    assert sim_loads.unit_gravity_modes is unit_gravity_modes
    assert sim_loads.FocalChange is fields.FocalChange
    assert sim_deformation.NormalField is NormalField
    for module in (sim_deformation, sim_loads):
        assert all(hasattr(module, name) for name in module.__all__)
