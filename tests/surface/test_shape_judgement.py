"""Is it a paraboloid? Shapes that are not, dishes that are (with noise or deformation)."""

import numpy as np
import pytest

from dishsurf.surface.fit import fit_paraboloid
from dishsurf.surface.shape_judgement import (
    RMS_OF_EXTENT_LIMIT,
    STRUCTURE_OF_EXTENT_LIMIT,
    judge_paraboloid,
)

NOISE_M = 0.3e-3


def _noisy(rng, pts):
    return pts + rng.normal(0.0, NOISE_M, pts.shape)


def spherical_cap(rng, n, radius_m, aperture_m):
    r = aperture_m / 2 * np.sqrt(rng.uniform(0, 1, n))
    phi = rng.uniform(0, 2 * np.pi, n)
    x, y = r * np.cos(phi), r * np.sin(phi)
    return np.column_stack([x, y, radius_m - np.sqrt(radius_m**2 - x * x - y * y)])


def test_a_hemisphere_is_not_a_paraboloid():
    rng = np.random.default_rng(1)
    v = rng.normal(size=(3000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v[:, 2] = -np.abs(v[:, 2])
    pts = _noisy(rng, 10.0 * v)
    j = judge_paraboloid(fit_paraboloid(pts, robust=True), pts)
    assert j.rms_of_extent > RMS_OF_EXTENT_LIMIT and "not a paraboloid" in j.reason


def test_a_cylinder_is_the_far_flank_of_a_narrow_paraboloid():
    rng = np.random.default_rng(2)
    theta, length = rng.uniform(-np.pi / 3, np.pi / 3, 3000), rng.uniform(-10, 10, 3000)
    pts = _noisy(rng, np.column_stack([10 * np.sin(theta), length, -10 * np.cos(theta)]))
    # A paraboloid of F ~ 1 mm fits it to the noise, far from its vertex; the fit does
    # not converge, and strict=False shows why it is no dish.
    with pytest.warns(UserWarning):
        fit = fit_paraboloid(pts, strict=False)
    j = judge_paraboloid(fit, pts)
    assert j.radius_of_focal_length > 100 and "cylinder" in j.reason


def test_a_strongly_astigmatic_surface_is_another_shape_but_a_gravity_deformed_dish_is_a_dish():
    rng = np.random.default_rng(3)
    for diameter, f, astig_rms, accepted in ((10.0, 4.0, 8e-3, False), (100.0, 40.0, 3e-3, True)):
        r = diameter / 2 * np.sqrt(rng.uniform(0, 1, 4000))
        phi = rng.uniform(0, 2 * np.pi, 4000)
        x, y = r * np.cos(phi), r * np.sin(phi)
        # Astigmatism rho^2 cos 2 phi, scaled to the RMS asked for (m).
        shape = (r / (diameter / 2)) ** 2 * np.cos(2 * phi)
        dz = astig_rms * shape / np.sqrt(np.mean(shape**2))
        pts = _noisy(rng, np.column_stack([x, y, (x * x + y * y) / (4 * f) + dz]))
        j = judge_paraboloid(fit_paraboloid(pts), pts)
        assert j.is_paraboloid is accepted, j
        if not accepted:
            assert j.rms_of_extent < RMS_OF_EXTENT_LIMIT  # only the structure test sees it
            assert j.structure_rms_m > STRUCTURE_OF_EXTENT_LIMIT * j.extent_m
            assert "smooth low-order shape" in j.reason


def test_a_shallow_spherical_cap_at_the_noise_level_is_a_dish():
    rng = np.random.default_rng(4)
    # R = 100 m over 10 m: the sphere departs from its best paraboloid by r^4 / 8R^3,
    # about 0.02 mm RMS, under the 0.3 mm noise.
    pts = _noisy(rng, spherical_cap(rng, 3000, 100.0, 10.0))
    fit = fit_paraboloid(pts, robust=True)
    j = judge_paraboloid(fit, pts)
    assert j.is_paraboloid and j.inlier_fraction > 0.99
    assert fit.focal_length_m == pytest.approx(50.0, rel=0.01)  # R / 2
    assert fit.rms_normal_m == pytest.approx(NOISE_M, rel=0.05)


def test_a_dish_under_most_of_a_box_of_returns_is_a_minority():
    rng = np.random.default_rng(5)
    x, y = rng.uniform(-5, 5, (2, 1000))
    dish = _noisy(rng, np.column_stack([x, y, (x * x + y * y) / 16.0]))
    pts = np.vstack([dish, rng.uniform([-5, -5, 0], [5, 5, 3], (1500, 3))])
    j = judge_paraboloid(fit_paraboloid(pts, robust=True), pts)
    assert j.inlier_fraction < 0.5 and "of the points lie on" in j.reason


def test_the_structure_is_the_applied_astigmatism_and_the_rest_the_noise():
    # 80,000 points (the normal equations gather three blocks) of a 20 m dish displaced
    # along its normal by 0.5 mm of astigmatism, which no paraboloid of revolution
    # absorbs, and 0.1 mm of noise: the smooth part must be the astigmatism's RMS and
    # the rest the noise's.
    rng = np.random.default_rng(11)
    n, f, aperture = 80_000, 30.0, 10.0  # m
    rho = aperture * np.sqrt(rng.uniform(0, 1, n))
    phi = rng.uniform(0, 2 * np.pi, n)
    x, y = rho * np.cos(phi), rho * np.sin(phi)
    normal = np.column_stack([-x / (2 * f), -y / (2 * f), np.ones(n)])
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    astigmatism = 0.5e-3 * (rho / aperture) ** 2 * np.cos(2 * phi)  # m
    noise = rng.normal(0.0, 0.1e-3, n)
    pts = np.column_stack([x, y, rho**2 / (4 * f)]) + (astigmatism + noise)[:, None] * normal
    judged = judge_paraboloid(fit_paraboloid(pts), pts)
    assert judged.structure_rms_m == pytest.approx(np.sqrt(np.mean(astigmatism**2)), rel=0.02)
    assert judged.rest_rms_m == pytest.approx(np.sqrt(np.mean(noise**2)), rel=0.02)
