"""The target-count study (seeds/000 s3.2, Fig. 3) against the real fitters."""

import numpy as np
import pytest

from dishsurf.design.target_count import (
    DEFAULT_COUNTS,
    TargetCountStudy,
    equal_interval_target_indices,
    equal_interval_targets,
    measurement_unit,
    target_count_study,
)
from dishsurf.errors import InputError
from dishsurf.geometry.layout import PanelLayout
from dishsurf.geometry.paraboloid import normal_distance, normals, sag
from dishsurf.surface.fit import fit_paraboloid

F = 36.3
BOUNDARIES = (6.0, 8.65, 11.15, 13.65, 15.95, 18.25, 20.7, 23.15, 25.7, 28.25, 30.95, 33.65)
BOUNDARIES += (36.375, 39.1, 41.675, 44.25, 46.475, 48.7, 50.85, 53.0, 55.0)
QTT = PanelLayout(BOUNDARIES, (32,) * 4 + (64,) * 4 + (128,) * 12)
NOISE = 0.05e-3


def _poly(c, points):
    x, y = points[:, 0], points[:, 1]
    return c[0] + c[1] * x + c[2] * y + c[3] * x * y + c[4] * x * x + c[5] * y * y


def _noise(seed, count, trials):
    # The study's documented draw: (count, trials) standard normals per count.
    return np.random.default_rng(seed).standard_normal((count, trials)) * NOISE


def _summary(per_trial):
    per_trial = np.asarray(per_trial)
    return np.sqrt(np.mean(per_trial**2)), np.percentile(per_trial, [5.0, 95.0])


# --------------------------------------------------------------------------------------
# Targets.


def test_qtt_layout_has_the_papers_points():
    assert len(QTT.panels) == 1920
    assert len(QTT.actuators) == 2048


@pytest.mark.parametrize("count", [16, 80, 320, 960, 1920])
def test_equal_interval_targets_sit_on_distinct_corner_points(count):
    targets = equal_interval_targets(QTT, F, count=count)
    assert targets.shape == (count, 3)
    # On the design surface ...
    np.testing.assert_allclose(targets[:, 2], sag(targets[:, 0], targets[:, 1], F), atol=1e-12)
    # ... at panel corner points, each at most once.
    corners = QTT.corner_points(F)
    dist = np.linalg.norm(targets[:, None, :] - corners[None, :, :], axis=2)
    nearest = dist.argmin(axis=1)
    assert dist.min(axis=1).max() < 1e-12
    assert len(np.unique(nearest)) == count
    # The same count in every unit, and the unit labels agree with the azimuths.
    idx, unit = equal_interval_target_indices(QTT, count=count)
    np.testing.assert_array_equal(idx, nearest)
    np.testing.assert_array_equal(np.bincount(unit, minlength=16), np.full(16, count // 16))
    azimuth = np.arctan2(targets[:, 1], targets[:, 0])
    np.testing.assert_array_equal(measurement_unit(azimuth), unit)


def test_every_unit_holds_120_qtt_panels_and_the_full_count_takes_them_all():
    units = measurement_unit(QTT.panels.phi_start_rad)
    np.testing.assert_array_equal(np.bincount(units), np.full(16, 120))
    idx, _ = equal_interval_target_indices(QTT, count=1920)
    np.testing.assert_array_equal(np.sort(idx), np.arange(1920))


def test_unit_one_is_centred_on_zero_azimuth_with_half_open_edges():
    edges = np.radians([-11.25, 0.0, 11.25 - 1e-6, 11.25, 22.5, 348.75])
    assert measurement_unit(edges).tolist() == [0, 0, 0, 1, 1, 0]
    # The offset turns the units with it.
    assert measurement_unit(edges + 0.1, unit_offset_rad=0.1).tolist() == [0, 0, 0, 1, 1, 0]


def test_targets_are_spread_ring_by_ring_at_equal_intervals():
    # 320 targets: 20 of each unit's 120 points, every 6th from the 4th (index 3).
    idx, unit = equal_interval_target_indices(QTT, count=320)
    rings = QTT.panels.ring[idx[unit == 0]]
    assert np.all(np.diff(rings) >= 0)  # ring by ring, inner first
    assert rings[0] == 1 and rings[-1] == 19
    assert len(np.unique(rings)) >= 15


@pytest.mark.parametrize(
    ("count", "match"),
    [(100, "not a multiple"), (8, "not a multiple"), (1936, "only 120"), (0, ">= 1")],
)
def test_bad_counts_are_refused(count, match):
    with pytest.raises(InputError, match=match):
        equal_interval_targets(QTT, F, count=count)


def test_bad_study_options_are_refused():
    with pytest.raises(InputError, match="trials"):
        target_count_study(QTT, F, counts=(320,), trials=0)
    with pytest.raises(InputError, match="noise"):
        target_count_study(QTT, F, counts=(320,), noise_m=0.0)
    with pytest.raises(InputError, match="noise"):
        target_count_study(QTT, F, counts=(320,), noise_m=np.nan)
    with pytest.raises(InputError, match="method"):
        target_count_study(QTT, F, counts=(320,), method="quadric")
    with pytest.raises(InputError, match="multiple"):
        target_count_study(QTT, F, counts=(320, 330))
    with pytest.raises(InputError, match="at least one"):
        target_count_study(QTT, F, counts=())
    with pytest.raises(InputError, match="focal length"):
        target_count_study(QTT, -1.0, counts=(320,))


# --------------------------------------------------------------------------------------
# The vectorised solvers against the real fitters.


@pytest.mark.parametrize("count", [96, 320])
def test_vectorised_zpoly_equals_the_real_fits(count):
    seed, trials = 11, 4
    study = target_count_study(QTT, F, counts=(count,), trials=trials, rng=seed)
    noise = _noise(seed, count, trials)
    targets = equal_interval_targets(QTT, F, count=count)
    nz = normals(targets[:, 0], targets[:, 1], F)[:, 2]
    corners = QTT.corner_points(F)
    actuators = QTT.actuators.xyz(F)
    nz_c = normals(corners[:, 0], corners[:, 1], F)[:, 2]
    per = {"corners": [], "corners_axial": [], "actuators_axial": []}
    for t in range(trials):
        # The study's model of the noise: the height error e / n_z at the target.
        measured = targets.copy()
        measured[:, 2] += noise[:, t] / nz
        c = fit_paraboloid(measured, method="zpoly").extra["coefficients"]
        dz = _poly(c, corners) - corners[:, 2]
        per["corners_axial"].append(np.sqrt(np.mean(dz**2)))
        per["corners"].append(np.sqrt(np.mean((dz * nz_c) ** 2)))
        dz_a = _poly(c, actuators) - actuators[:, 2]
        per["actuators_axial"].append(np.sqrt(np.mean(dz_a**2)))
    for name, values in per.items():
        rms, band = _summary(values)
        assert abs(getattr(study, f"rms_{name}_m")[0] - rms) < 1e-12
        np.testing.assert_allclose(getattr(study, f"band_{name}_m")[0], band, rtol=0, atol=1e-12)


def test_zpoly_height_model_matches_a_true_normal_displacement():
    # Displacing the targets along the normal (x and y move too) changes the fit only
    # by second-order terms, ~1e-11 m (module docstring), against ~7e-6 m of error.
    seed, trials, count = 5, 3, 320
    study = target_count_study(QTT, F, counts=(count,), trials=trials, rng=seed)
    noise = _noise(seed, count, trials)
    targets = equal_interval_targets(QTT, F, count=count)
    n = normals(targets[:, 0], targets[:, 1], F)
    corners = QTT.corner_points(F)
    per = []
    for t in range(trials):
        c = fit_paraboloid(targets + noise[:, t, None] * n, method="zpoly").extra["coefficients"]
        per.append(np.sqrt(np.mean((_poly(c, corners) - corners[:, 2]) ** 2)))
    assert abs(study.rms_corners_axial_m[0] - _summary(per)[0]) < 1e-10


@pytest.mark.parametrize("count", [96, 320])
def test_linearised_rigid_matches_the_nonlinear_fit(count):
    seed, trials = 3, 3
    study = target_count_study(QTT, F, counts=(count,), trials=trials, rng=seed, method="rigid")
    noise = _noise(seed, count, trials)
    targets = equal_interval_targets(QTT, F, count=count)
    n = normals(targets[:, 0], targets[:, 1], F)
    corners = QTT.corner_points(F)
    actuators = QTT.actuators.xyz(F)
    nz_c = normals(corners[:, 0], corners[:, 1], F)[:, 2]
    per = {"corners": [], "corners_axial": [], "actuators": []}
    for t in range(trials):
        fit = fit_paraboloid(targets + noise[:, t, None] * n, method="rigid")
        # A true-surface point lies -offset from the fitted surface.
        offset = -normal_distance(fit.to_dish_frame(corners), fit.focal_length_m)
        per["corners"].append(np.sqrt(np.mean(offset**2)))
        per["corners_axial"].append(np.sqrt(np.mean((offset / nz_c) ** 2)))
        offset_a = -normal_distance(fit.to_dish_frame(actuators), fit.focal_length_m)
        per["actuators"].append(np.sqrt(np.mean(offset_a**2)))
    for name, values in per.items():
        rms, band = _summary(values)
        # Agreement is ~1e-6 relative (second-order terms); "a few percent" is the brief.
        assert getattr(study, f"rms_{name}_m")[0] == pytest.approx(rms, rel=1e-3)
        np.testing.assert_allclose(getattr(study, f"band_{name}_m")[0], band, rtol=1e-3)


def test_per_unit_zpoly_equals_one_real_fit_per_unit():
    seed, count = 2, 320
    study = target_count_study(QTT, F, counts=(count,), trials=1, rng=seed, per_unit=True)
    noise = _noise(seed, count, 1)[:, 0]
    targets = equal_interval_targets(QTT, F, count=count)
    _, target_unit = equal_interval_target_indices(QTT, count=count)
    nz = normals(targets[:, 0], targets[:, 1], F)[:, 2]
    corners = QTT.corner_points(F)
    corner_unit = measurement_unit(np.arctan2(corners[:, 1], corners[:, 0]))
    assert np.bincount(corner_unit).tolist() == [120] * 16
    sum_sq = 0.0
    for u in range(16):
        measured = targets[target_unit == u].copy()
        measured[:, 2] += noise[target_unit == u] / nz[target_unit == u]
        c = fit_paraboloid(measured, method="zpoly").extra["coefficients"]
        mine = corners[corner_unit == u]
        sum_sq += np.sum((_poly(c, mine) - mine[:, 2]) ** 2)
    assert abs(study.rms_corners_axial_m[0] - np.sqrt(sum_sq / len(corners))) < 1e-12


# --------------------------------------------------------------------------------------
# What the study finds.


def test_whole_dish_error_falls_like_one_over_root_count():
    study = target_count_study(QTT, F, counts=(80, 320), trials=1000, rng=1)
    ratio = study.rms_corners_m[0] / study.rms_corners_m[1]
    assert ratio == pytest.approx(2.0, rel=0.15)


def test_error_is_linear_in_the_noise():
    a = target_count_study(QTT, F, counts=(64, 320), trials=50, rng=4, noise_m=0.05e-3)
    b = target_count_study(QTT, F, counts=(64, 320), trials=50, rng=4, noise_m=0.1e-3)
    c = target_count_study(QTT, F, counts=(64, 320), trials=50, rng=4, noise_m=0.3e-3)
    for name in ("rms_corners_m", "rms_corners_axial_m", "band_actuators_m"):
        # Doubling is exact in binary floating point; a factor 6 to rounding.
        np.testing.assert_array_equal(getattr(b, name), 2 * getattr(a, name))
        np.testing.assert_allclose(getattr(c, name), 6 * getattr(a, name), rtol=1e-14)


@pytest.mark.parametrize("method", ["zpoly", "rigid"])
def test_per_unit_fits_are_worse_than_the_whole_dish(method):
    kw = {"counts": (320, 640), "trials": 300, "rng": 8, "method": method}
    whole = target_count_study(QTT, F, **kw)
    units = target_count_study(QTT, F, per_unit=True, **kw)
    assert np.all(units.rms_corners_m > 2 * whole.rms_corners_m)
    assert np.all(units.rms_actuators_axial_m > 2 * whole.rms_actuators_axial_m)


def test_per_unit_counts_below_six_targets_a_unit_are_nan():
    study = target_count_study(QTT, F, counts=(32, 64, 96), trials=10, per_unit=True)
    assert np.isnan(study.rms_corners_m[:2]).all() and np.isnan(study.band_corners_m[:2]).all()
    assert np.isfinite(study.rms_corners_m[2])
    # 15 a unit is every 8th point: without the golden-ratio shift from ring to ring
    # the outer targets would all sit on one meridian and the polynomial would lose
    # rank; with it the picks spread and the fit is determined.
    idx, _ = equal_interval_target_indices(QTT, count=240)
    phi = QTT.panels.phi_start_rad[idx[:15]]
    assert len(np.unique(np.round(phi, 9))) >= 5
    assert np.isfinite(
        target_count_study(QTT, F, counts=(240,), trials=10, per_unit=True).rms_corners_m[0]
    )


def test_result_is_frozen_and_read_only():
    study = target_count_study(QTT, F, counts=(320,), trials=10)
    assert isinstance(study, TargetCountStudy)
    assert study.label == "zpoly, whole dish"
    assert study.at(320)["rms_corners_m"] == study.rms_corners_m[0]
    with pytest.raises(InputError, match="not in the study"):
        study.at(321)
    with pytest.raises(AttributeError):
        study.trials = 5
    with pytest.raises(ValueError, match="read-only"):
        study.rms_corners_m[0] = 0.0


def test_default_study_reproduces_and_answers_the_papers_question(capsys):
    studies = {
        (method, per_unit): target_count_study(QTT, F, method=method, per_unit=per_unit)
        for method in ("zpoly", "rigid")
        for per_unit in (False, True)
    }
    zpoly = studies["zpoly", False]
    assert zpoly.counts == DEFAULT_COUNTS and 320 in zpoly.counts and len(zpoly.counts) == 12
    assert all(c % 16 == 0 for c in zpoly.counts)
    # Reproducible by default (seed 0).
    again = target_count_study(QTT, F)
    np.testing.assert_array_equal(again.rms_corners_m, zpoly.rms_corners_m)
    k = zpoly.counts.index(320)
    with capsys.disabled():
        print("\ntarget-count study, QTT, 0.05 mm normal noise, 1000 trials, RMS at 320 targets:")
        for s in studies.values():
            row = s.at(320)
            lo, hi = s.band_corners_m[k] * 1e3
            print(
                f"  {s.label:18s} corners normal {row['rms_corners_m'] * 1e3:.4f} mm "
                f"(5-95 %: {lo:.4f}-{hi:.4f}), axial {row['rms_corners_axial_m'] * 1e3:.4f} mm, "
                f"actuators normal {row['rms_actuators_m'] * 1e3:.4f} mm"
            )
        print("  whole-dish zpoly, corners, normal (mm) by count:")
        print(
            "   "
            + ", ".join(
                f"{c}: {v * 1e3:.4f}"
                for c, v in zip(zpoly.counts, zpoly.rms_corners_m, strict=True)
            )
        )
    # Found: 0.0069 mm along the normal and 0.0081 mm along z at 320 targets, an order
    # of magnitude below the paper's 0.1 mm; the claim's direction holds with room.
    assert zpoly.rms_corners_m[k] < 0.1e-3
    assert zpoly.rms_corners_axial_m[k] < 0.1e-3
    assert 0.005e-3 < zpoly.rms_corners_axial_m[k] < 0.012e-3
    # Along z is larger than along the normal by up to 1 / n_z = 1.25 at the rim (r = 55 m).
    assert 1.0 < zpoly.rms_corners_axial_m[k] / zpoly.rms_corners_m[k] < 1.25
    # Even 32 targets keep the whole-dish fit below 0.1 mm.
    assert np.all(zpoly.rms_corners_m < 0.1e-3)
    # More targets, less error (whole dish).
    assert np.all(np.diff(zpoly.rms_corners_m) < 0)
    assert np.all(np.diff(studies["rigid", False].rms_corners_m) < 0)


def test_plot_target_count_writes_a_figure(tmp_path):
    from dishsurf.plot.target_count import plot_target_count

    studies = [
        target_count_study(QTT, F, trials=50),
        target_count_study(QTT, F, trials=50, per_unit=True),
        target_count_study(QTT, F, trials=50, method="rigid"),
    ]
    import matplotlib.pyplot as plt

    path = tmp_path / "target_count.png"
    before = set(plt.get_fignums())
    plot_target_count(path, studies)
    assert set(plt.get_fignums()) == before  # the figure was closed
    assert path.stat().st_size > 10_000
    axial = tmp_path / "axial.svg"
    plot_target_count(axial, studies, measure="axial", points="actuators", title="axial")
    assert axial.read_text().count("<svg") == 1
    with pytest.raises(InputError, match="measure"):
        plot_target_count(path, studies, measure="half-path")
    with pytest.raises(InputError, match="at least one"):
        plot_target_count(path, [])
