"""The one correction stage: deviation samples -> best-fit paraboloid -> strokes.

The truth is never the model: the deformations here are smooth random fields and
Zernike terms (``dishsurf.simulate.deformation``, own seeds), not the panel model's
bilinear corners, and every figure says how much of the truth the panel model cannot
hold (its misfit to the noise-free truth).
"""

import time

import numpy as np
import pytest

from dishsurf.actuators.correction import (
    PARABOLOID_TERMS,
    correct_cloud,
    correct_surface,
    paraboloid_terms,
)
from dishsurf.actuators.panels import influence_matrix
from dishsurf.errors import InputError
from dishsurf.geometry.frames import DishPose
from dishsurf.geometry.paraboloid import half_path_factor, normals, sag
from dishsurf.simulate.deformation import (
    NormalField,
    SumField,
    ZernikePattern,
    normal_component,
    random_smooth_field,
)
from dishsurf.surface.metrics import illumination_weights
from dishsurf.surface.modes import combine, focal_mode, rigid_modes
from dishsurf.telescope import load_telescope


def _rms(v):
    return float(np.sqrt(np.mean(np.square(v))))


def _on_dish(tel, n, rng):
    """``n`` points spread evenly over the panelled annulus, on the design surface."""
    b = tel.panels.boundaries_m
    r = np.sqrt(rng.uniform(b[0] ** 2, b[-1] ** 2, n))
    phi = rng.uniform(0.0, 2 * np.pi, n)
    x, y = r * np.cos(phi), r * np.sin(phi)
    return np.column_stack([x, y, sag(x, y, tel.focal_length_m)])


def _deformation(tel, rng):
    """A smooth field, a panel-scale field and three Zernike terms (none of them bilinear)."""
    f, radius = tel.focal_length_m, tel.optics.diameter_m / 2
    return SumField(
        (
            random_smooth_field(
                rng, rms_m=0.2e-3, correlation_length_m=10.0, radius_m=radius, focal_length_m=f
            ),
            random_smooth_field(
                rng,
                rms_m=0.08e-3,
                correlation_length_m=1.5,
                radius_m=radius,
                focal_length_m=f,
                n_modes=400,
            ),
            NormalField(0.15e-3, ZernikePattern(3, 1, radius), focal_length_m=f),
            NormalField(0.10e-3, ZernikePattern(4, 2, radius), focal_length_m=f),
            NormalField(0.08e-3, ZernikePattern(6, -4, radius), focal_length_m=f),
        )
    )


@pytest.fixture(scope="module")
def qtt():
    return load_telescope("qtt")


@pytest.fixture(scope="module")
def small():
    return load_telescope("generic-small")


def test_noisy_cloud_strokes_agree_with_truth_within_sigma(qtt, capsys):
    # qtt (1920 panels, 2048 actuators), 40 000 points, a deformation of 0.3 mm RMS
    # along the normal, 0.1 mm noise on every coordinate, the cloud in a scanner frame.
    rng = np.random.default_rng(20261217)
    f = qtt.focal_length_m
    on = _on_dish(qtt, 40_000, rng)
    dn = normal_component(_deformation(qtt, rng), on, f)
    dn *= 0.3e-3 / _rms(dn)
    truth_dish = on + dn[:, None] * normals(on[:, 0], on[:, 1], f)
    pose = DishPose(np.radians(0.3), np.radians(-0.2), np.array([0.5, -0.3, 2.0]))
    truth = pose.from_dish(truth_dish)
    noise_m = 0.1e-3
    noisy = truth + rng.normal(0.0, noise_m, truth.shape)

    t0 = time.perf_counter()
    ct = correct_cloud(qtt, truth).correction
    t1 = time.perf_counter()
    cn = correct_cloud(qtt, noisy, sigma_m=noise_m).correction
    t2 = time.perf_counter()

    s_true, s_noisy = ct.solution.strokes_m, cn.solution.strokes_m
    sigma = cn.solution.sigma_m
    z = (s_noisy - s_true) / sigma
    # What the noisy strokes leave on the TRUE surface, against what the stage predicts.
    xy = ct.sample_xyz_m[:, :2]
    r = np.hypot(xy[:, 0], xy[:, 1])
    left = ct.deviation_m + influence_matrix(qtt.layout, f, xy) @ s_noisy
    w = illumination_weights(r, diameter_m=qtt.optics.diameter_m)
    true_after = float(np.sqrt(np.average((left * half_path_factor(r, f)) ** 2, weights=w)))
    with capsys.disabled():
        print(
            f"\nqtt cloud of 40k points: truth {_rms(ct.deviation_m) * 1e3:.3f} mm RMS after "
            f"best fit, strokes {_rms(s_true) * 1e3:.3f} mm RMS; panel-model misfit to the "
            f"noise-free truth {ct.misfit_rms_m * 1e3:.4f} mm RMS "
            f"({ct.misfit_rms_m / _rms(ct.deviation_m):.1%} of it outside the model); "
            f"stroke sigma median {np.median(sigma) * 1e3:.4f} mm; (noisy - truth) / sigma: "
            f"RMS {_rms(z):.3f}, max |.| {np.max(np.abs(z)):.2f}, "
            f"{np.mean(np.abs(z) > 3):.2%} beyond 3; predicted residual "
            f"{cn.residual_half_path_rms_m * 1e3:.4f} mm half-path, true "
            f"{true_after * 1e3:.4f} mm; time {t1 - t0:.1f} s truth, {t2 - t1:.1f} s noisy "
            "(with sigma)"
        )
    # The truth is mostly, not wholly, within the panel model: the misfit is reported
    # and is neither zero nor most of the surface.
    assert 0.02e-3 < ct.misfit_rms_m < 0.1e-3
    assert 0.2e-3 < _rms(ct.deviation_m) < 0.3e-3
    # Noisy strokes agree with the truth's within the propagated sigma, and that sigma
    # is not inflated either: 2048 near-Gaussian draws.
    assert 0.7 <= _rms(z) <= 1.5
    assert np.max(np.abs(z)) <= 5.0
    assert np.mean(np.abs(z) > 3) < 0.01
    assert 0.005e-3 < np.median(sigma) < 0.1e-3
    # The prediction takes the points' noise out of the misfit and puts in what the
    # strokes copy of it: close to what the noisy strokes truly leave.
    assert 0.5 < cn.residual_half_path_rms_m / true_after < 2.0
    # The placing fit took the rigid terms out; the stage finds ~none left.
    assert all(abs(ct.removed[k]) < 1e-9 for k in PARABOLOID_TERMS)


def test_removed_terms_pointing_and_feed_in_the_dish_frame(small):
    # A known tilt, shift and focal change of the best-fit paraboloid over a smooth
    # residual: the stage reports them and the strokes carry only the residual.
    rng = np.random.default_rng(7)
    f = small.focal_length_m
    on = _on_dish(small, 5000, rng)
    coef = np.array([0.1e-3, -0.2e-3, 0.5e-3, 3e-5, -2e-5, 0.4e-3])  # tx..ry, focal
    rigid = paraboloid_terms(on, f, free_focal=True).T @ coef
    rest = normal_component(
        random_smooth_field(
            rng, rms_m=0.1e-3, correlation_length_m=3.0, radius_m=6.0, focal_length_m=f
        ),
        on,
        f,
    )
    c = correct_surface(small, on, rigid + rest, free_focal=True)
    c_rest = correct_surface(small, on, rest, free_focal=True)
    for k, v in zip(PARABOLOID_TERMS + ("focal",), coef, strict=True):
        assert c.removed[k] == pytest.approx(v + c_rest.removed[k], abs=1e-12)
    np.testing.assert_allclose(c.solution.strokes_m, c_rest.solution.strokes_m, atol=1e-12)
    np.testing.assert_allclose(
        c.pointing_arcsec,
        np.degrees(coef[3:5] + [c_rest.removed["rx"], c_rest.removed["ry"]]) * 3600,
        rtol=1e-9,
    )
    # The focus moves with the vertex, by the tilt times F, and by dF.
    rx, ry = c.removed["rx"], c.removed["ry"]
    expected = [
        c.removed["tx"] + ry * f,
        c.removed["ty"] - rx * f,
        c.removed["tz"] + c.removed["focal"],
    ]
    np.testing.assert_allclose(c.feed_correction_m, expected, atol=1e-15)
    assert c.focal_length_m == pytest.approx(f + c.removed["focal"])
    np.testing.assert_allclose(c.paraboloid_normal(on), rigid + rest - c.deviation_m, atol=1e-15)


def test_terms_are_the_modal_basis_normals(small):
    # The stage writes the paraboloid's terms itself (no modal basis); they are the
    # normals of surface.modes' rigid and focal modes.
    rng = np.random.default_rng(2)
    on = _on_dish(small, 300, rng)
    f = small.focal_length_m
    basis = combine(rigid_modes(focal_length_m=f), focal_mode(f)).subset(
        PARABOLOID_TERMS + ("focal",)
    )
    np.testing.assert_allclose(
        paraboloid_terms(on, f, free_focal=True), basis.normal(on), rtol=0, atol=1e-15
    )


def test_a_gap_in_the_samples_is_flagged_uncovered(small):
    rng = np.random.default_rng(11)
    f = small.focal_length_m
    on = _on_dish(small, 8000, rng)
    phi = np.arctan2(on[:, 1], on[:, 0])
    keep = ~((phi > 0.4) & (phi < 1.6))  # a sector with no samples
    dn = normal_component(
        random_smooth_field(
            rng, rms_m=0.2e-3, correlation_length_m=3.0, radius_m=6.0, focal_length_m=f
        ),
        on[keep],
        f,
    )
    c = correct_surface(small, on[keep], dn, sigma_m=0.05e-3)
    act_phi = np.arctan2(c.actuator_xyz_m[:, 1], c.actuator_xyz_m[:, 0])
    # Deep in the gap (at least one actuator spacing from the nearest sample), and far
    # from it.
    act_r = np.hypot(c.actuator_xyz_m[:, 0], c.actuator_xyz_m[:, 1])
    inside = (act_phi > 0.7) & (act_phi < 1.3) & (act_r >= 3.4)
    outside = (act_phi < 0.2) | (act_phi > 1.8)
    assert c.uncovered[inside].all() and not c.uncovered[outside].any()
    flags = np.array(c.strokes.flags)
    assert all("uncovered" in fl and "uncertain" in fl for fl in flags[inside])
    # Sigma: one per stroke, finite, and larger where the samples are missing.
    assert np.all(np.isfinite(c.strokes.sigma_mm))
    assert np.median(c.actuator_sigma_m[inside]) > 3 * np.median(c.actuator_sigma_m[outside])


def test_precomputed_actuator_values_are_used(small):
    rng = np.random.default_rng(4)
    f = small.focal_length_m
    on = _on_dish(small, 2000, rng)
    n_act = len(small.layout.actuators)
    act = small.layout.actuators.xyz(f)
    dev = 1e-4 * np.cos(on[:, 0])
    given = 1e-4 * np.cos(act[:, 0])
    sig = np.full(n_act, 2e-5)
    sig[0] = 1e-4  # five times the median: uncertain
    uncovered = np.zeros(n_act, dtype=bool)
    uncovered[5] = True
    c = correct_surface(
        small, on, dev, actuator_deviation_m=given, actuator_sigma_m=sig, uncovered=uncovered
    )
    np.testing.assert_allclose(c.actuator_deviation_m, given - c.paraboloid_normal(act), atol=1e-18)
    np.testing.assert_allclose(c.strokes.sigma_mm, sig * 1e3)
    assert c.strokes.flags[0] == "uncertain"
    assert c.strokes.flags[5] == "uncertain;uncovered"
    assert sum(bool(fl) for fl in c.strokes.flags) == 2


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"deviation_m": np.zeros(3)}, "deviation_m must give 10 values"),
        ({"sigma_m": -1.0}, "sigma_m must be > 0"),
        ({"weights": -np.ones(10)}, "weights must be >= 0"),
        ({"actuators_now_m": np.zeros(2)}, "actuators_now_m must give 128 values"),
        ({"uncovered": np.zeros(3, bool)}, "uncovered must give 128 values"),
        ({"near_m": 0.0}, "near_m must be a positive distance"),
    ],
)
def test_bad_input_raises(small, kwargs, message):
    rng = np.random.default_rng(0)
    on = _on_dish(small, 10, rng)
    args = {"deviation_m": np.zeros(10), **kwargs}
    with pytest.raises(InputError, match=message):
        correct_surface(small, on, **args)


def test_too_few_samples_and_bad_points(small):
    with pytest.raises(InputError, match="5 terms; 3 samples are too few"):
        correct_surface(small, np.zeros((3, 3)), np.zeros(3))
    with pytest.raises(InputError, match=r"\(N, 3\) array"):
        correct_surface(small, np.zeros((3, 2)), np.zeros(3))
