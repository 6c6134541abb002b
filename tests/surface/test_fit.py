"""Best-fit paraboloids against synthetic truth (seeds/003)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import dish_points
from dishsurf.errors import FitError, InputError
from dishsurf.geometry.frames import DishPose, pose_matrix
from dishsurf.surface.fit import _check_shape, fit_paraboloid


def _truth(pose, f):
    return np.r_[pose.rotation_x_rad, pose.rotation_y_rad, pose.translation_m, f]


def _fitted(fit):
    return np.r_[fit.rotation_x_rad, fit.rotation_y_rad, fit.vertex_m, fit.focal_length_m]


def _sigmas(fit):
    return np.r_[fit.rotation_sigma_rad, fit.vertex_sigma_m, fit.focal_length_sigma_m]


@settings(max_examples=30, deadline=None)
@given(
    f_over_d=st.floats(0.25, 2.0),
    diameter=st.floats(2.0, 120.0),
    alpha=st.floats(-1.5, 1.5),
    beta=st.floats(-3.1, 3.1),
    shift=st.tuples(*[st.floats(-100.0, 100.0)] * 3),
    off_axis=st.floats(0.0, 0.6),
    seed=st.integers(0, 2**32 - 1),
)
def test_exact_paraboloid_in_any_pose_is_recovered(
    f_over_d, diameter, alpha, beta, shift, off_axis, seed
):
    rng = np.random.default_rng(seed)
    f = f_over_d * diameter
    # An aperture of the parent paraboloid, centred on or off the axis.
    sub = diameter * (1 - off_axis)
    pts, _ = dish_points(rng, 300, f, sub, centre=(off_axis * diameter / 2, 0.0))
    pose = DishPose(alpha, beta, np.array(shift))
    fit = fit_paraboloid(pose.from_dish(pts))
    assert fit.converged
    assert fit.rms_normal_m < 1e-9 * diameter  # m
    assert np.max(np.abs(fit.residuals_m)) < 1e-8 * diameter
    assert fit.focal_length_m == pytest.approx(f, rel=1e-7)
    assert np.allclose(fit.axis, pose.axis, atol=1e-8)
    assert np.allclose(fit.vertex_m, pose.translation_m, atol=1e-7 * diameter)


def test_paper_case_recovered_within_three_sigma(paper_case, capsys):
    points, pose, err = paper_case
    truth = _truth(pose, 8.75)
    fit = fit_paraboloid(points)
    z = (_fitted(fit) - truth) / _sigmas(fit)
    paper = np.r_[-0.523554, -0.785384, 1.000136, 2.000733, 2.999485, 8.750016]  # Table 1
    with capsys.disabled():
        print("\nparameter   ours-truth     sigma      paper-truth")
        for name, d, s, p in zip(
            ("alpha", "beta", "Tx", "Ty", "Tz", "F"),
            _fitted(fit) - truth,
            _sigmas(fit),
            paper - truth,
            strict=True,
        ):
            print(f"{name:8s} {d:+12.3e} {s:10.3e} {p:+12.3e}")
    assert np.all(np.abs(z) < 3), z
    # The residuals are the injected errors (uniform +-0.5 mm: RMS 0.289 mm).
    assert fit.rms_normal_m == pytest.approx(np.sqrt(np.mean(err**2)), rel=0.02)
    assert np.corrcoef(fit.residuals_m, err)[0, 1] > 0.99


def test_near_null_mode_is_the_rotation_about_the_centre_of_curvature(paper_case):
    # A tilt of the dish about the centre of curvature (vertex + 2F axis) moves a
    # shallow dish almost only within itself, so tilt and lateral vertex shift
    # correlate: shallower dishes correlate more and raise the condition number.
    rng = np.random.default_rng(5)
    corr, cond = [], []
    for f_over_d in (0.35, 1.0, 2.0):
        pts, _ = dish_points(rng, 1000, 25.0 * f_over_d, 25.0, error_m=0.5e-3)
        fit = fit_paraboloid(pts)
        c = fit.covariance
        corr.append(abs(c[0, 3] / np.sqrt(c[0, 0] * c[3, 3])))  # rotation_x with vertex_y
        cond.append(fit.condition_number)
    assert corr[0] < corr[1] < corr[2] and corr[2] > 0.99
    assert cond[0] < cond[1] < cond[2]


def test_fixed_focal_length(paper_case):
    points, pose, _ = paper_case
    fit = fit_paraboloid(points, method="fixed-focal", focal_length=8.75)
    assert fit.param_names == ("rotation_x", "rotation_y", "vertex_x", "vertex_y", "vertex_z")
    assert fit.focal_length_m == 8.75 and fit.focal_length_sigma_m == 0.0
    z = (_fitted(fit)[:5] - _truth(pose, 8.75)[:5]) / _sigmas(fit)[:5]
    assert np.all(np.abs(z) < 3), z
    # A wrong fixed focal length leaves a clear residual.
    wrong = fit_paraboloid(points, method="fixed-focal", focal_length=8.85)
    assert wrong.rms_normal_m > 2 * fit.rms_normal_m


def test_quadric_method_reports_the_vertex_in_the_measurement_frame(paper_case):
    points, pose, _ = paper_case
    fit = fit_paraboloid(points, method="quadric")
    z = (_fitted(fit) - _truth(pose, 8.75)) / _sigmas(fit)
    assert np.all(np.abs(z) < 3), z
    # The paper's Table 1 "translation" of this method is the rotated-frame one,
    # R^T T, whose length is still |T| (sqrt 14 m).
    rotated = np.asarray(fit.extra["translation_rotated_frame_m"])
    assert np.allclose(rotated, pose.matrix.T @ pose.translation_m, atol=2e-3)
    assert np.linalg.norm(rotated) == pytest.approx(np.sqrt(14.0), abs=2e-3)


def test_algebraic_residual_option(paper_case):
    points, pose, _ = paper_case
    fit = fit_paraboloid(points, residual="algebraic")
    assert fit.extra["residual"] == "algebraic"
    z = (_fitted(fit) - _truth(pose, 8.75)) / _sigmas(fit)
    assert np.all(np.abs(z) < 4), z


def test_linear_method_agrees_for_small_motion_and_fails_for_large(paper_case):
    rng = np.random.default_rng(7)
    pts, _ = dish_points(rng, 1000, 8.75, 25.0, error_m=0.2e-3)
    small = DishPose(np.radians(10 / 3600), np.radians(-15 / 3600), np.array([1e-3, -2e-3, 1.5e-3]))
    moved = small.from_dish(pts)
    lin = fit_paraboloid(moved, method="linear", focal_length=8.75)
    rig = fit_paraboloid(moved)
    assert np.allclose(lin.vertex_m, rig.vertex_m, atol=2e-6)  # m
    assert np.allclose(
        [lin.rotation_x_rad, lin.rotation_y_rad],
        [rig.rotation_x_rad, rig.rotation_y_rad],
        atol=2e-7,
    )  # rad
    assert lin.rms_normal_m == pytest.approx(rig.rms_normal_m, rel=1e-3)
    # The paper's case (30 and 45 deg, 3.7 m): the linearisation breaks down.
    points, pose, _ = paper_case
    with pytest.raises(FitError, match="too large for the linear method"):
        fit_paraboloid(points, method="linear", focal_length=8.75)
    with pytest.warns(UserWarning, match="too large"):
        bad = fit_paraboloid(points, method="linear", focal_length=8.75, strict=False)
    assert not bad.converged
    assert np.linalg.norm(bad.vertex_m - pose.translation_m) > 0.5  # m
    assert bad.rms_normal_m > 100 * fit_paraboloid(points).rms_normal_m
    assert bad.extra["linearisation_error_m"] > 0.1


def test_zpoly_recovers_an_axis_aligned_paraboloid():
    rng = np.random.default_rng(3)
    pts, err = dish_points(rng, 500, 36.3, 110.0, error_m=0.1e-3)
    pts = pts + [0.3, -0.2, 0.05]
    fit = fit_paraboloid(pts, method="zpoly")
    assert fit.focal_length_m == pytest.approx(36.3, abs=3 * fit.focal_length_sigma_m)
    assert np.allclose(fit.vertex_m, [0.3, -0.2, 0.05], atol=3 * fit.vertex_sigma_m.max() + 1e-6)
    assert fit.rms_normal_m == pytest.approx(np.sqrt(np.mean(err**2)), rel=0.05)
    assert fit.extra["astigmatism_per_m"] < 1e-6


def test_weights_zero_is_the_same_as_leaving_points_out(paper_case):
    points, _, _ = paper_case
    w = np.ones(len(points))
    w[::3] = 0.0
    a = fit_paraboloid(points, weights=w)
    b = fit_paraboloid(points[w > 0])
    assert np.allclose(_fitted(a), _fitted(b), atol=1e-9)
    assert a.rms_normal_m == pytest.approx(b.rms_normal_m, rel=1e-9)


@pytest.mark.parametrize("method", ["rigid", "quadric", "zpoly"])
def test_robust_mode_fits_five_percent_gross_outliers_as_if_absent(method):
    rng = np.random.default_rng(11)
    pts, _ = dish_points(rng, 2000, 36.3, 110.0, error_m=0.3e-3)
    # zpoly keeps its axis along z: it is for points already near the dish frame.
    tilt = (2.0, -1.0) if method != "zpoly" else (0.0, 0.0)
    pose = DishPose(*np.radians(tilt), np.array([0.5, -0.3, 0.2]))
    clean = pose.from_dish(pts)
    bad = rng.choice(len(pts), 100, replace=False)
    dirty = clean.copy()
    # Railings and feed legs: 5 cm to 3 m off the surface, both sides.
    dirty[bad] += rng.uniform(0.05, 3.0, (100, 1)) * rng.choice([-1, 1], (100, 1)) * pose.axis
    fit = fit_paraboloid(dirty, method=method, robust=True)
    ref = fit_paraboloid(np.delete(clean, bad, axis=0), method=method)
    assert set(bad) <= set(fit.rejected_indices)
    assert fit.n_rejected <= 100 + 5
    assert np.all(np.abs(_fitted(fit) - _fitted(ref)) <= 0.5 * _sigmas(ref) + 1e-12)
    assert fit.rms_normal_m == pytest.approx(ref.rms_normal_m, rel=0.02)
    # Without robust mode the same cloud is badly fitted.
    assert fit_paraboloid(dirty, method=method).rms_normal_m > 50 * fit.rms_normal_m


def test_result_is_frozen(paper_case):
    fit = fit_paraboloid(paper_case[0])
    with pytest.raises(AttributeError):
        fit.focal_length_m = 1.0
    with pytest.raises(ValueError):
        fit.residuals_m[0] = 0.0
    assert np.allclose(fit.focus_m, fit.vertex_m + 8.75 * fit.axis, atol=1e-3)


@pytest.mark.parametrize(
    ("points", "message"),
    [
        (np.column_stack([np.arange(10.0), 2 * np.arange(10.0), np.zeros(10)]), "line"),
        (np.column_stack([np.random.default_rng(0).uniform(-1, 1, (50, 2)), np.ones(50)]), "plane"),
        (
            np.column_stack([np.cos(np.arange(40.0)), np.sin(np.arange(40.0)), np.full(40, 0.1)]),
            "single ring",
        ),
        (np.zeros((20, 3)), "coincide"),
        (np.ones((5, 2)), r"\(N, 3\)"),
    ],
)
def test_degenerate_input_is_refused(points, message):
    with pytest.raises(InputError, match=message):
        fit_paraboloid(points)


def test_nonfinite_and_bad_options_are_refused(paper_case):
    points = paper_case[0].copy()
    points[3, 1] = np.nan
    with pytest.raises(InputError, match="NaN or inf"):
        fit_paraboloid(points)
    with pytest.raises(InputError, match="unknown fit method"):
        fit_paraboloid(paper_case[0], method="best")
    with pytest.raises(InputError, match="needs a focal length"):
        fit_paraboloid(paper_case[0], method="fixed-focal")
    with pytest.raises(InputError, match="design focal length"):
        fit_paraboloid(paper_case[0], method="linear")
    with pytest.raises(InputError, match="positive"):
        fit_paraboloid(paper_case[0], focal_length=-3.0)
    with pytest.raises(InputError, match="one value per point"):
        fit_paraboloid(paper_case[0], weights=np.ones(3))


def test_a_fit_that_does_not_converge_is_never_a_result(paper_case):
    with pytest.raises(FitError, match="did not converge"):
        fit_paraboloid(paper_case[0], max_iterations=2)
    with pytest.warns(UserWarning, match="did not converge"):
        fit = fit_paraboloid(paper_case[0], max_iterations=2, strict=False)
    assert not fit.converged


def test_a_tilted_plane_or_line_on_a_site_grid_is_refused_and_a_thin_slab_is_not():
    # The degeneracy test measures the cloud's thickness along the eigenvectors of its
    # scatter matrix: it must still resolve 1e-9 of the extent on a site grid, where the
    # scatter's own smallest eigenvalue is rounding noise.
    rng = np.random.default_rng(4)
    rot = pose_matrix(0.4, -0.7)
    u, v = rng.uniform(-50.0, 50.0, (2, 100_000))
    site = np.array([4000.0, -3000.0, 1800.0])  # m

    def placed(z):
        return np.column_stack([u, v, z]) @ rot.T + site

    with pytest.raises(InputError, match="plane"):
        fit_paraboloid(placed(np.zeros_like(u)))
    line = np.column_stack([u, 0.5 * u, -0.2 * u]) @ rot.T + site
    with pytest.raises(InputError, match="line"):
        fit_paraboloid(line)
    # A slab 1e-6 m thick over 100 m (1e-8 of its extent) is thin, not degenerate: the
    # shape check passes it, as the SVD of the centred cloud does.
    slab = placed(rng.uniform(-1e-6, 1e-6, u.size))
    centred = slab - slab.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    assert s[2] > 1e-9 * s[0]
    _check_shape(slab, 6)
