"""The robust fit of simulated laser-scanner clouds: off-axis 100 m sections, any pose.

The truth is the scanner simulation (dishsurf.simulate.scan), not the fit's model: its
clouds carry range noise along the beams, mixed pixels at panel gaps and the rim,
shadows and clusters of returns from other structures 5-70 m off the surface.
"""

import numpy as np
import pytest

from dishsurf.errors import FitError
from dishsurf.geometry.paraboloid import foot_point, normal_distance
from dishsurf.simulate.scan import scan_cloud
from dishsurf.surface.consensus import consensus_start
from dishsurf.surface.fit import fit_paraboloid
from dishsurf.surface.shape_judgement import judge_paraboloid

# Parent F = 60 m, aperture centre 54 m off the parent axis, D = 100 m, ~56,000 points,
# 1-2 mm range noise, 1-3 % of the points in clusters of other structures.
CASES = [
    pytest.param((("feed-arm",), 0.02, 1), id="feed-arm"),
    pytest.param((("rim",), 0.01, 2), id="rim"),
    pytest.param((("ground",), 0.03, 3), id="ground"),
    pytest.param((("feed-arm", "rim"), 0.02, 4), id="feed-arm+rim"),
]


@pytest.fixture(scope="module", params=CASES)
def scanned(request):
    stations, fraction, seed = request.param
    cloud = scan_cloud(stations=stations, structure_fraction=fraction, seed=seed)
    return cloud, fit_paraboloid(cloud.points_m, robust=True)


def test_the_focal_length_is_recovered_within_three_sigma_and_a_centimetre(scanned):
    cloud, fit = scanned
    error = abs(fit.focal_length_m - cloud.focal_length_scanned_m)
    assert error <= 3 * fit.focal_length_sigma_m
    assert error <= 0.01  # m
    # The axis too: the true axis in the scanner's frame, within 10 arcsec.
    assert np.degrees(np.arccos(min(1.0, fit.axis @ cloud.pose.axis))) * 3600 < 10.0


def test_the_inlier_rms_is_the_simulated_noise_on_the_normal(scanned):
    cloud, fit = scanned
    noise = np.sqrt(np.mean(cloud.normal_noise_m[cloud.surface] ** 2))
    assert fit.rms_normal_m == pytest.approx(noise, rel=0.10)


def test_outliers_are_rejected_and_inliers_kept(scanned):
    cloud, fit = scanned
    assert np.mean(~fit.inliers[cloud.outlier]) >= 0.99
    assert np.mean(fit.inliers[cloud.surface]) >= 0.99
    # The counts are honest: every rejected point is reported as such.
    assert fit.n_rejected == np.count_nonzero(~fit.inliers)


def test_without_robust_mode_the_far_cluster_spoils_the_fit_and_it_is_judged_so():
    # The case: the algebraic start of all points lets the far cluster choose the
    # axis (F ~ 12-20 m, metres of RMS); now that fit is refused as not a paraboloid.
    cloud = scan_cloud(stations=("feed-arm",), n_points=20_000, seed=5)
    fit = fit_paraboloid(cloud.points_m)
    assert abs(fit.focal_length_m - 60.0) > 10.0
    assert "not a paraboloid" in judge_paraboloid(fit, cloud.points_m).reason
    robust = fit_paraboloid(cloud.points_m, robust=True)
    assert judge_paraboloid(robust, cloud.points_m).is_paraboloid


def test_the_robust_fit_is_deterministic_with_a_seed():
    cloud = scan_cloud(stations=("ground",), n_points=8000, seed=6)
    a = fit_paraboloid(cloud.points_m, robust=True, seed=3)
    b = fit_paraboloid(cloud.points_m, robust=True, seed=3)
    assert a.focal_length_m == b.focal_length_m
    assert np.array_equal(a.inliers, b.inliers)


def test_consensus_finds_a_dish_among_forty_percent_gross_outliers():
    rng = np.random.default_rng(8)
    cloud = scan_cloud(stations=("feed-arm",), n_points=5000, structure_fraction=0.0, seed=8)
    pts = cloud.points_m
    junk = rng.uniform(pts.min(axis=0), pts.max(axis=0), (3300, 3))  # a box of returns
    cons = consensus_start(np.vstack([pts, junk]), seed=0)
    assert cons.focal_length == pytest.approx(60.0, rel=0.01)
    assert np.mean(cons.inliers[: len(pts)]) > 0.95
    assert np.mean(cons.inliers[len(pts) :]) < 0.05


def test_a_noisy_plane_stays_undetermined_in_robust_mode():
    rng = np.random.default_rng(9)
    plane = np.column_stack([rng.uniform(-10, 10, (500, 2)), rng.normal(0, 0.3e-3, 500)])
    with pytest.raises(FitError, match=r"undetermined|no paraboloid|did not converge"):
        fit_paraboloid(plane, robust=True)


def test_the_answer_is_the_least_squares_fit_of_a_stable_retained_set(scanned):
    # The rejection settles on a subsample and ends on the whole cloud: the result must
    # still be the plain fit of the points it kept, and rejecting at 4 robust sigmas of
    # its own residuals must keep exactly those points.
    cloud, fit = scanned
    ref = fit_paraboloid(cloud.points_m[fit.inliers])
    assert abs(fit.focal_length_m - ref.focal_length_m) <= 1e-3 * ref.focal_length_sigma_m
    assert np.all(np.abs(fit.vertex_m - ref.vertex_m) <= 1e-3 * ref.vertex_sigma_m)
    assert fit.focal_length_sigma_m == pytest.approx(ref.focal_length_sigma_m, rel=1e-6)
    r = fit.residuals_m
    centre = np.median(r[fit.inliers])
    scale = 1.4826 * np.median(np.abs(r[fit.inliers] - centre))
    assert np.array_equal(np.abs(r - centre) <= 4.0 * scale, fit.inliers)


def test_the_residuals_are_the_exact_distances_from_the_answer(scanned):
    # The whole cloud's last rejection takes the last evaluation's distances moved by
    # its Jacobian times the last step: they must still be the orthogonal distances of
    # every point, rejected ones included, from the paraboloid reported.
    cloud, fit = scanned
    dish = fit.to_dish_frame(cloud.points_m)
    exact = normal_distance(dish, fit.focal_length_m)
    assert np.max(np.abs(fit.residuals_m - exact)) < 1e-9  # m, on a 100 m dish
    r = np.hypot(dish[:, 0], dish[:, 1])
    foot = foot_point(np.column_stack([r, np.zeros_like(r), dish[:, 2]]), fit.focal_length_m)
    cosine = 1.0 / np.sqrt(1.0 + (foot[:, 0] / (2.0 * fit.focal_length_m)) ** 2)
    assert np.max(np.abs(fit.half_path_factors - cosine)) < 1e-8
