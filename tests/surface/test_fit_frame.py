"""Fits anywhere: site coordinates, and fits that are undetermined are never a result."""

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from conftest import dish_points
from dishsurf.errors import DishsurfWarning, FitError, InputError
from dishsurf.geometry.frames import DishPose
from dishsurf.surface.fit import CONDITION_LIMIT, fit_paraboloid

SITE = np.array([5000.0, 5000.0, 1800.0])  # an ordinary site grid, m


def _qtt_cloud():
    """A 110 m-class dish (QTT: F = 36.3 m), 0.3 mm normal errors, in its dish frame."""
    pts, _ = dish_points(np.random.default_rng(3), 1000, 36.3, 110.0, error_m=0.3e-3)
    return pts


def _paper_cloud():
    """seeds/003's case, as tests/conftest.py builds it (F = 8.75 m, tilted, shifted)."""
    rng = np.random.default_rng(2010)
    pts, _ = dish_points(rng, 1000, 8.75, 25.0, error_m=0.5e-3)
    pose = DishPose(np.radians(-30.0), np.radians(-45.0), np.array([1.0, 2.0, 3.0]))
    return pose.from_dish(pts)


def _shallow_cloud():
    """The shallowest dish of the near-null test: f/D = 2 (condition number ~1e3)."""
    pts, _ = dish_points(np.random.default_rng(5), 1000, 50.0, 25.0, error_m=0.5e-3)
    return pts


CLOUDS = {
    "paper": (_paper_cloud(), 8.75),
    "qtt": (_qtt_cloud(), 36.3),
    "shallow": (_shallow_cloud(), 50.0),
}
METHOD_OPTIONS = {
    "rigid": lambda f: {},
    "fixed-focal": lambda f: {"method": "fixed-focal", "focal_length": f},
    "quadric": lambda f: {"method": "quadric"},
    "zpoly": lambda f: {"method": "zpoly"},
}
REFERENCE = {
    (name, method): fit_paraboloid(pts, **options(f))
    for name, (pts, f) in CLOUDS.items()
    for method, options in METHOD_OPTIONS.items()
    if not (method == "zpoly" and name == "paper")
}


def _within_evaluations(n, ref):
    # The same cost to rounding: the solvers work in a centred, scaled frame, so a
    # moved cloud differs only where a stopping test falls by rounding (5 against 7
    # evaluations seen with the warm-started Gauss-Newton steps); a conditioning loss
    # would take many more.
    return abs(n - ref) <= max(2, 0.2 * ref)


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    case=st.sampled_from(sorted(REFERENCE)),
    quaternion=st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(lambda q: np.linalg.norm(q) > 0.1),
    offset=st.tuples(*[st.floats(-1e6, 1e6)] * 3),
)
def test_a_cloud_moved_anywhere_fits_as_at_the_origin(case, quaternion, offset):
    """Site coordinates: any rigid pose, offsets up to 1e6 m per axis.

    zpoly keeps its axis along z by definition, so it is moved by the offset only.
    """
    name, method = case
    points, f = CLOUDS[name]
    ref = REFERENCE[case]
    rot = Rotation.from_quat(quaternion) if method != "zpoly" else Rotation.identity()
    # Known limit of the pose convention R_y(beta) R_x(alpha): with the axis within
    # 0.5 deg of +-y (alpha = +-90 deg) beta turns about the axis and is not a parameter
    # of the paraboloid; such fits give the same F but take 5 (quadric: 84) evaluations.
    assume(abs(rot.apply(np.array(ref.axis))[1]) < np.cos(np.radians(0.5)))
    moved = rot.apply(points) + np.asarray(offset)
    fit = fit_paraboloid(moved, **METHOD_OPTIONS[method](f))
    assert fit.focal_length_m == pytest.approx(ref.focal_length_m, rel=1e-6)
    assert fit.rms_normal_m == pytest.approx(ref.rms_normal_m, rel=0.01)
    assert _within_evaluations(fit.iterations, ref.iterations), (fit.iterations, ref.iterations)
    # The vertex and axis move with the cloud: to 10 um against sigmas of 0.1-50 mm.
    assert np.allclose(fit.vertex_m, rot.apply(np.array(ref.vertex_m)) + offset, atol=1e-5)
    assert np.allclose(fit.axis, rot.apply(np.array(ref.axis)), atol=1e-8)
    assert fit.focal_length_sigma_m == pytest.approx(ref.focal_length_sigma_m, rel=1e-3)


@pytest.mark.parametrize("name", ["paper", "qtt"])
@pytest.mark.parametrize(
    "method", ["rigid", "fixed-focal", "quadric", "rigid-algebraic", "robust", "zpoly"]
)
def test_every_method_on_a_site_grid_gives_the_origin_answer(name, method):
    points, f_true = CLOUDS[name]
    if method == "zpoly" and name != "qtt":
        pytest.skip("zpoly keeps its axis along z; the paper's cloud is tilted")
    kwargs = {
        "rigid": {},
        "fixed-focal": {"method": "fixed-focal", "focal_length": f_true},
        "quadric": {"method": "quadric"},
        "rigid-algebraic": {"residual": "algebraic"},
        "robust": {"robust": True},
        "zpoly": {"method": "zpoly"},
    }[method]
    here = fit_paraboloid(points, **kwargs)
    there = fit_paraboloid(points + SITE, **kwargs)
    assert there.converged and there.determined
    assert there.focal_length_m == pytest.approx(here.focal_length_m, rel=1e-9)
    assert np.allclose(there.vertex_m, here.vertex_m + SITE, atol=1e-8)  # m
    assert np.allclose(there.axis, here.axis, atol=1e-10)
    assert there.rms_normal_m == pytest.approx(here.rms_normal_m, rel=1e-6)
    assert np.allclose(there.residuals_m, here.residuals_m, atol=1e-9)  # m
    assert there.condition_number == pytest.approx(here.condition_number, rel=1e-6)
    assert there.condition_number < 1e4
    assert np.allclose(there.vertex_sigma_m, here.vertex_sigma_m, rtol=1e-6, atol=1e-12)
    assert there.focal_length_sigma_m == pytest.approx(here.focal_length_sigma_m, rel=1e-6)
    assert _within_evaluations(there.iterations, here.iterations)


def test_quadric_parameters_are_reported_in_the_users_frame():
    points, _ = CLOUDS["paper"]
    fit = fit_paraboloid(points + SITE, method="quadric")
    a, b, b1, b2, b3, c = fit.params
    xr = (points + SITE) @ DishPose(a, b, np.zeros(3)).matrix
    algebraic = xr[:, 0] ** 2 + xr[:, 1] ** 2 + xr @ np.r_[b1, b2, b3] + c
    # The quadric's value is ~ 4 F times the axial residual: a fraction of a mm here.
    assert np.sqrt(np.mean(algebraic**2)) < 4 * 8.75 * 1e-3
    rotated = np.asarray(fit.extra["translation_rotated_frame_m"])
    assert np.linalg.norm(rotated) == pytest.approx(np.linalg.norm(fit.vertex_m), rel=1e-9)


def test_zpoly_coefficients_are_those_of_the_users_frame():
    points, _ = CLOUDS["qtt"]
    shift = np.array([300.0, -200.0, 50.0])
    fit = fit_paraboloid(points + shift, method="zpoly")
    c = np.asarray(fit.extra["coefficients"])
    x, y, z = (points + shift).T
    height = c[0] + c[1] * x + c[2] * y + c[3] * x * y + c[4] * x * x + c[5] * y * y
    assert np.sqrt(np.mean((z - height) ** 2)) < 0.5e-3  # m, the 0.3 mm errors
    assert np.allclose(fit.vertex_m, shift, atol=1e-4)  # m
    assert c[4] == pytest.approx(1 / (4 * 36.3), rel=1e-4)


def test_linear_method_is_about_the_design_frame_so_a_site_grid_is_a_large_motion():
    # The linear method asks how far the dish moved from its design pose at the
    # origin: 7 km is not a small motion, and it says so rather than centring.
    points, _ = CLOUDS["qtt"]
    with pytest.raises(FitError, match="too large for the linear method"):
        fit_paraboloid(points + SITE, method="linear", focal_length=36.3)


def test_values_near_the_origin_are_those_before_the_solvers_centred_the_cloud():
    """Pinned from the fit before centring (commit 931a94c): same parameters, sigmas."""
    points, _ = CLOUDS["paper"]
    rigid = fit_paraboloid(points)
    assert rigid.focal_length_m == pytest.approx(8.750060006053511, rel=1e-9)
    assert rigid.focal_length_sigma_m == pytest.approx(6.678406493674559e-05, rel=1e-6)
    assert np.allclose(
        rigid.vertex_sigma_m, [4.3456664904771e-4, 4.7585540226710e-4, 4.4589777583360e-4]
    )
    quadric = fit_paraboloid(points, method="quadric")
    assert quadric.focal_length_m == pytest.approx(8.7500628360657, rel=1e-9)
    assert quadric.focal_length_sigma_m == pytest.approx(6.71059102182539e-05, rel=1e-6)
    fixed = fit_paraboloid(points, method="fixed-focal", focal_length=8.75)
    assert np.allclose(fixed.vertex_m, [1.0001480598350, 2.0003150593224, 2.9998931151777])


# --------------------------------------------------------------------------------------
# Undetermined is not a result.


def _noisy_plane(n=500, noise_m=0.3e-3, seed=1):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-10.0, 10.0, (n, 2))
    return np.column_stack([xy, rng.normal(0.0, noise_m, n)])


@pytest.mark.parametrize("method", ["rigid", "quadric", "zpoly"])
def test_a_noisy_plane_is_refused_as_undetermined(method):
    # Before: rigid gave F = 665 km at condition number 2.3e11, exit 0.
    with pytest.raises(FitError, match=r"undetermined|did not converge"):
        fit_paraboloid(_noisy_plane(), method=method)


def test_undetermined_messages_say_why():
    with pytest.raises(FitError, match=r"condition number 2\.\de\+11 is beyond 1e\+08"):
        fit_paraboloid(_noisy_plane())
    with pytest.raises(FitError, match="curvature within 3 sigma of a plane"):
        fit_paraboloid(_noisy_plane(), method="zpoly")


@pytest.mark.parametrize(("method", "n_params"), [("rigid", 6), ("quadric", 6), ("zpoly", 6)])
def test_no_degrees_of_freedom_is_undetermined(method, n_params):
    pts, _ = dish_points(np.random.default_rng(8), n_params, 8.75, 25.0)
    with pytest.raises(FitError, match=f"{n_params} points cannot determine"):
        fit_paraboloid(pts, method=method)
    with pytest.raises(FitError, match="need at least 6"):
        fit_paraboloid(pts[:5], method="fixed-focal", focal_length=8.75)


def test_a_flat_patch_is_undetermined_while_a_dish_is_not():
    # The same 2000 points: on the QTT paraboloid (fine), flattened to its mean plane.
    pts, _ = dish_points(np.random.default_rng(12), 2000, 36.3, 110.0, error_m=0.3e-3)
    assert fit_paraboloid(pts).condition_number < 100
    flat = pts.copy()
    flat[:, 2] = np.random.default_rng(13).normal(0.0, 0.3e-3, len(pts))
    with pytest.raises(FitError, match=r"undetermined|did not converge"):
        fit_paraboloid(flat)


def test_strict_false_returns_an_undetermined_fit_marked_so():
    with pytest.warns(DishsurfWarning, match="undetermined"):
        fit = fit_paraboloid(_noisy_plane(), strict=False)
    assert not fit.determined
    assert fit.condition_number > CONDITION_LIMIT


def test_a_focal_length_is_refused_by_the_methods_that_fit_it(paper_case):
    for method in ("rigid", "quadric", "zpoly"):
        with pytest.raises(InputError, match=f"the {method} method fits the focal length"):
            fit_paraboloid(paper_case[0], method=method, focal_length=8.75)


def test_a_dish_fit_warns_of_nothing():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fit = fit_paraboloid(CLOUDS["qtt"][0] + SITE)
    assert fit.determined and fit.converged
