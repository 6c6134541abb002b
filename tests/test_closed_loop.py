"""Closed loop on a simulated qtt: measure, set the actuators of an unknown plant, repeat.

The truth (the true structure's gravity at 90 deg, :mod:`dishsurf.simulate.truth`: other
shape tables, seed and a 30 % shape error than the model, scaled to ~1 mm; a smooth
random normal field, in-surface motion and a rigid shift) is held fixed; the actuators are a
:class:`dishsurf.simulate.plant.Plant` (gain and axis errors, whole steps, bending
panels) the stroke solve does not know. Each iteration renders an epoch of the targets
moved by truth + plant against one undeformed reference, measures it, and applies the
strokes. The curve is the TRUE illumination-weighted half-path RMS after the best-fit
paraboloid over the whole surface.

The image solve carries a motion prior (``measure_epoch``'s default
:meth:`~dishsurf.surface.random_motion.MotionPrior.for_aperture`): without it the
in-surface part of the perturbed gravity response was read as normal motion and the
loop held at ~0.048 mm, 2.1x the noise-only floor. With it the first correction
reaches ~0.017 mm. Later epochs creep up a little (~0.019 mm): the actuators'
unknown gain and axis errors and whole steps show only at the 320 actuators that
carry targets, as uncorrelated motion the smooth fields do not hold (reduced
chi-square ~1 -> ~2).

The predicted floor (:attr:`EpochMeasurement.residual_half_path_rms_m`: the panel
model's misfit to the solved surface and the solved surface's uncertainty under the
prior) is conservative, ~2.5-3x the true residual: the prior's normal variance
stays where normal and in-surface motion cannot be told apart.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from dishsurf.actuators.panels import solve_strokes
from dishsurf.camera.drift import ARCSEC, CameraDrift
from dishsurf.geometry.paraboloid import half_path_factor, normals, sag
from dishsurf.io.epoch import epoch_in_memory
from dishsurf.pipeline import measure_epoch, panel_sample_points, truth_after_best_fit
from dishsurf.simulate.deformation import (
    RigidMotion,
    ScaledField,
    SumField,
    random_smooth_field,
)
from dishsurf.simulate.frames import render_epoch
from dishsurf.simulate.plant import Plant
from dishsurf.simulate.truth import outside_basis, scenario_truth, true_structure
from dishsurf.surface.metrics import illumination_weights
from dishsurf.surface.modes import combine, focal_mode, rigid_modes
from dishsurf.telescope import load_telescope

EXPOSURES = 4
ITERATIONS = 4
SAMPLES_PER_SIDE = 2  # the pipeline's own best-fit points
PARABOLOID = ("tx", "ty", "tz", "rx", "ry")


def _truth(tel, rng):
    f, r = tel.focal_length_m, tel.optics.diameter_m / 2
    gravity = scenario_truth(
        tel,
        elevation_deg=90.0,
        rng=rng,
        structure=true_structure(tel),
        inplane_rms_m=0.0,
        rigid=False,
    )
    g_rms = float(np.sqrt(np.mean(truth_after_best_fit(tel, gravity.displacement) ** 2)))
    return SumField(
        (
            ScaledField(gravity, 0.9e-3 / g_rms),
            random_smooth_field(
                rng, rms_m=0.3e-3, correlation_length_m=30, radius_m=r, focal_length_m=f
            ),
            random_smooth_field(
                rng,
                rms_m=0.05e-3,
                correlation_length_m=20,
                radius_m=r,
                focal_length_m=f,
                components="tangential",
            ),
            RigidMotion(translation_m=(0.0, 0.3e-3, 1.0e-3), rotation_rad=(2 * ARCSEC, 0.0, 0.0)),
        )
    )


def _true_deviation(tel, truth, plant):
    """True normal deviation of truth + plant after the best-fit paraboloid.

    The paraboloid (tx, ty, tz, rx, ry at the design focal length) is fitted by least
    squares to the normal deviation on the pipeline's panel sample points, as
    :func:`dishsurf.pipeline.truth_after_best_fit` does; returns the points (x, y)
    and the residual there.
    """
    f = tel.focal_length_m
    xy = panel_sample_points(tel.layout, per_side=SAMPLES_PER_SIDE)
    xyz = np.column_stack([xy, sag(xy[:, 0], xy[:, 1], f)])
    n = normals(xy[:, 0], xy[:, 1], f)
    dn = np.einsum("ij,ij->i", truth.displacement(xyz), n) + plant.surface_normal_m(xy)
    a = combine(rigid_modes(focal_length_m=f), focal_mode(f)).subset(PARABOLOID).normal(xyz).T
    coef, *_ = np.linalg.lstsq(a, dn, rcond=None)
    return xy, dn - a @ coef


def _half_path_rms(tel, xy, dev):
    """Illumination-weighted half-path RMS of a normal deviation at points, m."""
    r = np.hypot(xy[:, 0], xy[:, 1])
    w = illumination_weights(
        r, diameter_m=tel.optics.diameter_m, edge_taper_db=tel.optics.edge_taper_db
    )
    f = tel.focal_length_m
    return float(np.sqrt(np.average((dev * half_path_factor(r, f)) ** 2, weights=w)))


def _true_half_path_rms(tel, truth, plant):
    """The loop's figure of merit: the true residual's half-path RMS, m."""
    return _half_path_rms(tel, *_true_deviation(tel, truth, plant))


def _panel_model_floor(tel, truth, plant):
    """What ideal strokes from an exact measurement would leave (the panel model's misfit)."""
    xy, dev = _true_deviation(tel, truth, plant)
    fit = solve_strokes(tel.layout, tel.focal_length_m, xy, dev)
    return _half_path_rms(tel, xy, fit.residual_m)


@pytest.fixture(scope="module")
def loop():
    t0 = time.perf_counter()
    tel = load_telescope("qtt")
    rng = np.random.default_rng(7)
    truth = _truth(tel, rng)
    from dishsurf.pipeline import measurement_basis

    act = tel.layout.actuators.xyz(tel.focal_length_m)
    ob = outside_basis(truth, measurement_basis(tel), act, tel.focal_length_m)
    plant = Plant(tel.layout, tel.focal_length_m, rng=rng)
    tt = tel.target_table
    ref = render_epoch(tel, exposures=EXPOSURES, rng=rng)
    reference = epoch_in_memory(tel.name, ref.frames)
    curve = [_true_half_path_rms(tel, truth, plant)]
    floors, chi2, panel_floor = [], [], []
    for _ in range(ITERATIONS):
        drift = {
            mc.id: CameraDrift(tuple(rng.normal(0, 1.0, 3) * ARCSEC), float(rng.normal(0, 10e-6)))
            for mc in tel.cameras_mounted
        }
        ep = render_epoch(
            tel,
            displacement_m=truth.displacement(tt.xyz_m) + plant.target_displacement(tt.xyz_m),
            drift=drift,
            plan=ref.plan,
            exposures=EXPOSURES,
            rng=rng,
        )
        m = measure_epoch(
            tel, reference, epoch_in_memory(tel.name, ep.frames), actuators_now_m=plant.commanded_m
        )
        panel_floor.append(_panel_model_floor(tel, truth, plant))
        plant.apply(m.strokes.stroke_mm * 1e-3)
        curve.append(_true_half_path_rms(tel, truth, plant))
        floors.append(m.residual_half_path_rms_m)
        chi2.append(float(m.solution.reduced_chi2))
    out = {
        "curve_m": np.array(curve),
        "floors_m": np.array(floors),
        "chi2": np.array(chi2),
        "panel_floor_m": np.array(panel_floor),
        "runtime_s": time.perf_counter() - t0,
        "outside": ob,
    }
    print(
        f"\ntruth outside the model: {ob.describe()} at the actuators",
        "\nclosed loop, true half-path RMS (mm) per iteration:",
        " ".join(f"{v * 1e3:.4f}" for v in out["curve_m"]),
        "\npredicted floor of each measurement (mm):",
        " ".join(f"{v * 1e3:.4f}" for v in out["floors_m"]),
        "\nbest an exact measurement could do through the panel model (mm):",
        " ".join(f"{v * 1e3:.4f}" for v in out["panel_floor_m"]),
        "\nreduced chi-square of each solve:",
        " ".join(f"{v:.1f}" for v in out["chi2"]),
        f"\nruntime {out['runtime_s']:.1f} s",
    )
    return out


def test_first_correction_reaches_near_the_noise_floor(loop):
    rms, floors = loop["curve_m"], loop["floors_m"]
    assert 0.5e-3 < rms[0] < 1.5e-3  # ~1 mm before any correction
    assert rms[1] < 0.1 * rms[0]
    # The unknown plant (gains, axes, steps, bending) and what the basis misses keep it
    # above the first measurement's predicted floor, but within a few times of it.
    assert rms[1] < 3.0 * floors[0]


def test_the_loop_holds_once_converged(loop):
    # Later epochs see the actuators' known motion taken out of the image offsets
    # (pipeline: actuators_now_m), so the loop neither drifts nor diverges; the plant's
    # unknown errors (seen at only the target-carrying actuators) cost a little.
    rms = loop["curve_m"]
    # Each later epoch measures what is left with its own error (0.0313 mm after the
    # first correction, then 0.0358, 0.0370, 0.0347 on the true structure, whose part
    # outside the basis no correction removes): within 1.5x of the first, not growing.
    assert max(rms[2:]) < 1.5 * rms[1]
    assert rms[-1] < 1.1 * min(rms[2:])
    # Reduced chi-square 1.9, 3.5, 3.6, 3.5 now that part of the truth lies outside the
    # basis (it was ~1 -> ~2 when the truth was the model's own gravity, perturbed).
    assert max(loop["chi2"]) < 4.0


def test_reaches_the_predicted_floor_within_three_iterations(loop):
    rms, floors = loop["curve_m"], loop["floors_m"]
    # The criterion: within 1.2x the predicted floor in <= 3 iterations.
    assert min(rms[1:4]) <= 1.2 * floors[min(2, len(floors) - 1)]
    # The prediction is honest (never below what the loop really reaches) and not
    # vacuous (within a few times of it).
    assert np.all(rms[1:] <= floors * 1.0)
    assert np.all(floors < 4.0 * rms[1:])
    # And the loop is far from the panel model's own limit: what is left is the
    # measurement's error, not the panels'.
    assert np.all(loop["panel_floor_m"][1:] < 0.5 * rms[2:])
