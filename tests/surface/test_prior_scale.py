"""The prior's scale by REML: honest sigmas where the prior under-states the motion.

Readings are synthetic (no rendering), as in ``test_random_motion.py``: every target
of every mounted qtt camera, offsets ``project(P + d) - project(P)`` plus Gaussian
noise; the truth a random normal field drawn by the simulator, the prior the solve's
statement of it. Errors and sigmas at the 2048 actuators after the best-fit
paraboloid.
"""

import numpy as np
import pytest
from surface_support import image_offsets, qtt_scene

from dishsurf.blas_threads import one_blas_thread
from dishsurf.errors import InputError
from dishsurf.simulate.deformation import normal_component, random_smooth_field
from dishsurf.surface.image_solve import Readings, solve_image_space
from dishsurf.surface.modes import (
    remove_modes,
)
from dishsurf.surface.prior_scale import fit_prior_scale, scaled_priors
from dishsurf.surface.random_motion import MotionPrior
from dishsurf.telescope import load_telescope

MM = 1e-3
SIGMA_PX = 0.01
SEEDS = (21, 22)  # a field per seed: RMS(error / sigma) of one draw spreads (1.09, 1.58)


@pytest.fixture(scope="module")
def qtt():
    return qtt_scene()


def _z(q, truth, sol):
    """RMS(error / sigma) at the actuators after the best-fit paraboloid."""
    act = q["actuators"]
    err = remove_modes(sol.normal(act), act, q["paraboloid"]) - remove_modes(
        normal_component(truth, act, q["f"]), act, q["paraboloid"]
    )
    sig = sol.normal_sigma(act, remove=q["paraboloid"])
    return float(np.sqrt(np.mean((err / sig) ** 2))), float(np.sqrt(np.mean(err**2)))


def _draw(q, seed, prior):
    """(z, error RMS, scale) of one truth solved with the prior as given and by REML."""
    rng = np.random.default_rng(seed)
    truth = random_smooth_field(
        rng,
        rms_m=0.1 * MM,
        radius_m=q["radius"],
        focal_length_m=q["f"],
        correlation_length_m=10.0,
    )
    offsets = image_offsets(q["cams"], q["xyz"], truth, rng=rng, sigma_px=SIGMA_PX)
    readings = Readings(q["cams"], q["xyz"], offsets, SIGMA_PX)
    out = {}
    for key, scale in (("given", None), ("reml", "reml")):
        sol = solve_image_space(
            readings, q["basis"], motion_prior=prior, method="dense", prior_scale=scale
        )
        out[key] = (*_z(q, truth, sol), sol.prior_scale)
    if seed == SEEDS[0]:
        # The reduced (mixed-model) path takes the same scale and the same sigmas.
        sol = solve_image_space(
            readings, q["basis"], motion_prior=prior, method="reduced", prior_scale="reml"
        )
        out["reduced"] = (*_z(q, truth, sol), sol.prior_scale)
    return out


def test_reml_scale_makes_an_understated_prior_honest(qtt):
    # The truth holds 0.1 mm of normal motion over 10 m beyond order 6; the prior says
    # 0.04 mm: a factor 6.25 on the covariance, which the offsets show.
    prior = MotionPrior(0.04 * MM, 10.0, 0.0, 10.0)
    with one_blas_thread():
        draws = [_draw(qtt, seed, prior) for seed in SEEDS]
    z_given, z_reml = (
        float(np.sqrt(np.mean([d[k][0] ** 2 for d in draws]))) for k in ("given", "reml")
    )
    e_given, e_reml = (float(np.mean([d[k][1] for d in draws])) for k in ("given", "reml"))
    scales = [d["reml"][2] for d in draws]
    print(
        f"\nprior 0.04 mm against 0.1 mm: RMS(error / sigma) {z_given:.2f} as given, "
        f"{z_reml:.2f} with the REML scale {np.round(scales, 2)}; error "
        f"{e_given / MM:.4f} -> {e_reml / MM:.4f} mm"
    )
    assert z_given > 1.25  # the given prior under-reports
    assert 0.8 <= z_reml <= 1.25
    assert all(6.25 / 2.5 < t < 6.25 * 2.5 for t in scales)
    assert all(d["given"][2] == 1.0 for d in draws)
    assert draws[0]["reduced"] == pytest.approx(draws[0]["reml"], rel=1e-4)
    # The error is not made worse by the wider prior (it weights the data better).
    assert e_reml < 1.05 * e_given


def test_reml_scale_of_a_pure_gaussian_problem():
    # y = A c + u + e with cov(u) = 4 P: the estimate is near 4 (400 values, a
    # correlation of 6 samples: ~70 independent ones, ~20 % of spread each).
    rng = np.random.default_rng(5)
    n = 400
    x = np.linspace(0.0, 1.0, n)
    p = np.exp(-((x[:, None] - x[None, :]) ** 2) / (2 * 0.015**2))
    a = np.column_stack([np.ones(n), x])
    estimates = []
    with one_blas_thread():
        root = np.linalg.cholesky(4.0 * p + 1e-9 * np.eye(n))
        for _ in range(4):
            y = a @ [3.0, -1.0] + root @ rng.normal(size=n) + 0.5 * rng.normal(size=n)
            estimates.append(fit_prior_scale(a, y, 0.25 * np.eye(n), p))
    print(f"\nREML scale, truth 4: {np.round(estimates, 2)}")
    assert 2.5 < np.median(estimates) < 6.0


def test_scaled_priors_scale_the_covariance():
    m, s = scaled_priors(MotionPrior(0.05 * MM, 12.0, 0.1 * MM, 15.0, 0.02 * MM), None, 4.0)
    assert s is None
    assert (m.normal_rms_m, m.inplane_rms_m, m.setting_rms_m) == pytest.approx(
        (0.1 * MM, 0.2 * MM, 0.04 * MM)
    )
    assert (m.normal_length_m, m.inplane_length_m) == (12.0, 15.0)


def test_prior_scale_checks(qtt):
    readings = Readings(qtt["cams"][:20], qtt["xyz"][:20], np.zeros((20, 2)), SIGMA_PX)
    with pytest.raises(InputError, match="prior_scale"):
        solve_image_space(readings, qtt["basis"], prior_scale="reml")
    prior = MotionPrior(0.04 * MM, 10.0, 0.0, 10.0)
    assert solve_image_space(
        readings, qtt["basis"], motion_prior=prior, prior_scale=2.0
    ).prior_scale == pytest.approx(2.0)
    for bad in ("ml", -1.0, float("nan")):
        with pytest.raises(InputError, match="prior_scale"):
            solve_image_space(readings, qtt["basis"], motion_prior=prior, prior_scale=bad)
    with pytest.raises(InputError, match="design"):
        fit_prior_scale(np.ones((3, 1)), np.ones(4), np.eye(4), np.eye(4))
    with pytest.raises(InputError, match="prior_covariance"):
        fit_prior_scale(np.ones((4, 1)), np.ones(4), np.eye(4), np.eye(3))


def test_measure_epoch_passes_the_scale_through():
    # The pipeline's option reaches the solve: a scale is estimated and recorded, and
    # the prior as given stays the default.
    from dishsurf.pipeline import measure_epoch
    from dishsurf.simulate.readings import simulate_targets
    from dishsurf.simulate.truth import scenario_truth

    tel = load_telescope("generic-small")
    truth = scenario_truth(tel, elevation_deg=60.0, rng=np.random.default_rng(3))
    targets = simulate_targets(tel, truth.displacement, rng=4)
    with one_blas_thread():
        given = measure_epoch(tel, None, None, targets=targets, solve_method="dense")
        reml = measure_epoch(
            tel, None, None, targets=targets, solve_method="dense", prior_scale="reml"
        )
    assert given.solution.prior_scale == 1.0
    assert reml.solution.prior_scale != 1.0
    assert not np.allclose(given.sigma_m, reml.sigma_m)


def test_measure_epoch_refuses_a_scale_without_a_motion_prior():
    from dishsurf.pipeline import measure_epoch
    from dishsurf.simulate.readings import simulate_targets

    tel = load_telescope("generic-small")
    targets = simulate_targets(tel, lambda xyz: np.zeros_like(xyz), rng=4)
    with pytest.raises(InputError, match="prior_scale scales the motion prior"):
        measure_epoch(tel, None, None, targets=targets, motion_prior=None, prior_scale="reml")
    with pytest.raises(InputError, match="prior_scale scales the motion prior"):
        measure_epoch(tel, None, None, targets=targets, motion_prior=None, prior_scale=2.0)


def test_a_scale_on_its_bound_is_noted():
    # Offsets that are noise alone (their covariance exactly the fixed one): the
    # REML optimum lies below the low bound, and the note says the factor is the bound.
    from dishsurf.surface.prior_scale import PRIOR_SCALE_BOUNDS, prior_scale_note

    rng = np.random.default_rng(8)
    n = 300
    x = np.linspace(0.0, 1.0, n)
    p = np.exp(-((x[:, None] - x[None, :]) ** 2) / (2 * 0.05**2))
    a = np.column_stack([np.ones(n), x])
    with one_blas_thread():
        t = fit_prior_scale(a, 0.01 * rng.normal(size=n), 1e-4 * np.eye(n), p)
    assert t == pytest.approx(PRIOR_SCALE_BOUNDS[0], rel=0.01)
    assert "low bound" in prior_scale_note(t)
    assert "high bound" in prior_scale_note(PRIOR_SCALE_BOUNDS[1] * 0.999)
    assert prior_scale_note(0.5) is None and prior_scale_note(1.2e-3) is None


def test_measure_epoch_notes_a_scale_on_its_bound():
    # A motion prior of 1 m RMS against an undeformed dish: the scale wants ~1e-10,
    # the search stops at 1e-3, and the measurement says so.
    from dishsurf.pipeline import measure_epoch
    from dishsurf.simulate.readings import simulate_targets

    tel = load_telescope("generic-small")
    targets = simulate_targets(tel, None, rng=4)
    prior = MotionPrior(1.0, 4.0, 0.0, 4.0)
    with one_blas_thread():
        m = measure_epoch(tel, None, None, targets=targets, solve_method="dense",
                          prior_scale="reml", motion_prior=prior, structure="none")  # fmt: skip
    assert m.solution.prior_scale == pytest.approx(1e-3, rel=0.01)
    assert any(n.startswith("prior scale 0.001 sits on its low bound") for n in m.notes)
