"""Readings without rendering against the rendered path and against exact truth."""

import numpy as np
import pytest

from dishsurf.errors import InputError
from dishsurf.geometry.paraboloid import normals
from dishsurf.io.epoch import epoch_in_memory
from dishsurf.photogrammetry.displacement import read_normal
from dishsurf.photogrammetry.epoch import target_displacements
from dishsurf.simulate.readings import simulate_targets
from dishsurf.simulate.scenarios import random_drift, render_pair
from dishsurf.simulate.truth import scenario_truth, true_structure
from dishsurf.telescope import load_telescope


@pytest.fixture(scope="module")
def small():
    return load_telescope("generic-small")


@pytest.fixture(scope="module")
def qtt():
    return load_telescope("qtt")


def _lift(tel, mm=1.0):
    """A normal motion of ``mm`` everywhere: its normal reading is known exactly."""
    f = tel.focal_length_m
    return lambda xyz: mm * 1e-3 * normals(xyz[:, 0], xyz[:, 1], f)


def test_agrees_with_the_rendered_path_within_the_sigmas(small):
    # One truth outside the model (true structure, in-surface motion, rigid shift) and
    # one drift, measured by rendering + target_displacements and by simulate_targets.
    # Statistic: z = (dn_sim - dn_rendered) / hypot(sigma_sim, sigma_rendered) over
    # every reading both give; independent noise with honest sigmas gives RMS(z) ~ 1
    # (less where the shared truth's drift errors correlate), mean ~ 0.
    rng = np.random.default_rng(1)
    truth = scenario_truth(
        small, elevation_deg=20.0, rng=rng, structure=true_structure(small, seed=1001)
    )
    drift = random_drift(small, rng)
    ref, ep = render_pair(small, truth, exposures=4, rng=rng, drift=drift)
    rendered = target_displacements(
        small, epoch_in_memory(small.name, ref.frames), epoch_in_memory(small.name, ep.frames)
    )
    sim = simulate_targets(small, truth.displacement, rng=5, drift=drift, exposures=4)
    by_key = {(r.id, r.camera): r for r in rendered.rows}
    assert set(by_key) == {(r.id, r.camera) for r in sim.rows}
    z, same_flags = [], 0
    for r in sim.rows:
        q = by_key[(r.id, r.camera)]
        same_flags += set(r.flags) == set(q.flags)
        z.append((r.dn_m - q.dn_m) / np.hypot(r.sigma_m, q.sigma_m))
    z = np.array(z)
    assert np.all(np.isfinite(z))
    assert 0.5 < np.sqrt(np.mean(z**2)) < 1.4, np.sqrt(np.mean(z**2))
    assert abs(z.mean()) < 3.0 / np.sqrt(len(z)) + 0.2
    assert same_flags >= 0.9 * len(z)  # "not-normal" near its threshold may differ


def test_noiseless_readings_are_exact_and_the_drift_is_recovered(qtt):
    drift = random_drift(qtt, np.random.default_rng(9))
    e = simulate_targets(qtt, _lift(qtt), rng=1, centroid_sigma_px=1e-9, drift=drift)
    dn = np.array([r.dn_m for r in e.rows])
    # Second order only: the exact method's one Newton step and the drift removed at
    # the reference position, not the moved one (3e-8 m measured at 1 mm).
    np.testing.assert_allclose(dn, 1e-3, atol=1e-7)  # m
    for c in e.cameras:
        np.testing.assert_allclose(
            c.drift_rot_arcsec, drift[c.id].rotation_arcsec, atol=1e-4
        )  # arcsec
        np.testing.assert_allclose(c.drift_scale_ppm, drift[c.id].scale_ppm, atol=1e-3)
        assert c.drift_covariance.shape == (4, 4) and np.all(np.isfinite(c.drift_covariance))


def test_noise_matches_the_stated_sigma_with_the_drift_in_sigma_m(qtt):
    tt = qtt.target_table
    z, z_centroid, ratio = [], [], []
    for seed in range(4):
        rng = np.random.default_rng(seed)
        e = simulate_targets(qtt, _lift(qtt), rng=rng, drift=random_drift(qtt, rng))
        sigma = qtt.measurement.centroid_precision_px / np.sqrt(
            qtt.cameras_mounted[0].spec.exposures
        )
        for r in e.rows:
            np.testing.assert_allclose(r.sigma_px, np.sqrt(2) * sigma, rtol=1e-12)
            if not r.ok:
                continue
            mc = qtt.camera(r.camera)
            i = tt.index(r.id)
            alone = read_normal(
                mc.camera, tt.xyz_m[[i]], tt.normals[[i]], r.offset_px[None], r.sigma_px[None]
            ).sigma_m[0]
            z.append((r.dn_m - 1e-3) / r.sigma_m)
            z_centroid.append((r.dn_m - 1e-3) / alone)
            ratio.append(r.sigma_m / alone)
    z, z_centroid = np.array(z), np.array(z_centroid)
    assert len(z) > 1000
    # 1000+ readings: RMS(z) of unit normals is within +-0.05 of 1 at ~2 sigma (the
    # drift error is shared by a camera's readings, which widens the spread a little).
    assert 0.92 < np.sqrt(np.mean(z**2)) < 1.08, np.sqrt(np.mean(z**2))
    # The drift fit's share is real: with the centroids' sigma alone z is too wide.
    assert np.median(ratio) > 1.01
    assert np.sqrt(np.mean(z_centroid**2)) > np.sqrt(np.mean(z**2))


def test_reproducible_with_a_seed(small):
    drift = random_drift(small, np.random.default_rng(2))
    a = simulate_targets(small, _lift(small), rng=7, drift=drift)
    b = simulate_targets(small, _lift(small), rng=7, drift=drift)
    c = simulate_targets(small, _lift(small), rng=8, drift=drift)
    assert [r.dn_m for r in a.rows] == [r.dn_m for r in b.rows]
    assert [r.dn_m for r in a.rows] != [r.dn_m for r in c.rows]


def test_a_target_off_the_sensor_is_flagged_missing(small):
    mc = small.cameras_mounted[0]
    gone = small.target_table.xyz_m[mc.targets[0]]

    def moved(xyz):
        d = _lift(small)(xyz)
        d[np.all(np.isclose(xyz, gone), axis=1)] = [0.0, 0.0, -5.0]  # 5 m away
        return d

    e = simulate_targets(small, moved, rng=1)
    row = next(
        r for r in e.rows if r.camera == mc.id and r.id == small.target_table.ids[mc.targets[0]]
    )
    assert "missing" in row.flags and np.isnan(row.dn_m)
    assert sum(not r.ok for r in e.rows if r.camera == mc.id) >= 1


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"displacement_m": np.zeros((3, 3))}, "callable"),
        ({"displacement_m": lambda xyz: np.zeros((2, 3))}, "finite"),
        ({"exposures": 0}, "positive integer"),
        ({"centroid_sigma_px": -0.1}, "> 0 px"),
        ({"centroid_sigma_px": "x"}, "> 0 px"),
        ({"drift": {"nope": None}}, "unknown cameras"),
        ({"drift": [1]}, "dict"),
        ({"drift": {"U01C1": 5}}, "CameraDrift"),
    ],
)
def test_bad_input_is_refused_in_one_line(small, kwargs, match):
    args = {"displacement_m": _lift(small), "rng": 1, **kwargs}
    with pytest.raises(InputError, match=match) as err:
        simulate_targets(small, **args)
    assert "\n" not in str(err.value)
