"""Distances and Jacobian by coordinate columns against the closed-form foot point."""

import numpy as np
import pytest

from dishsurf.geometry.frames import DishPose, pose_matrix, pose_matrix_derivatives
from dishsurf.geometry.paraboloid import normal_distance
from dishsurf.surface.posed_paraboloid import (
    columns,
    distances,
    distances_and_jacobian,
    rotation,
    rotation_derivatives,
)

POSE = (0.3, -1.1, np.array([2.0, -1.0, 0.5]))
F = 3.0


def _cloud(rng, n=3000):
    """Points near and far from the surface, on the axis and beyond the centre of curvature."""
    x, y = rng.uniform(-8, 8, (2, n))
    z = (x * x + y * y) / (4 * F) + rng.normal(0, 0.5, n)
    dish = np.column_stack([x, y, z])
    dish[:20] = np.column_stack([np.zeros(20), np.zeros(20), np.linspace(-2.0, 15.0, 20)])
    dish[20:40, 2] += 10.0  # z > 2F: three real roots of the foot cubic
    return DishPose(*POSE).from_dish(dish)


@pytest.mark.parametrize("angles", [(0.3, -1.1), (2.6, 3.0), (-1.5, 0.0)])
def test_the_written_out_rotation_is_the_pose_matrix(angles):
    assert np.allclose(rotation(*angles), pose_matrix(*angles), atol=1e-15)
    for mine, ref in zip(
        rotation_derivatives(*angles), pose_matrix_derivatives(*angles), strict=True
    ):
        assert np.allclose(mine, ref, atol=1e-15)


def test_distances_are_the_closed_form_orthogonal_distances():
    pts = _cloud(np.random.default_rng(1))
    a, b, t = POSE
    dn, factor = distances(columns(pts), a, b, t, F)
    ref, _, n = normal_distance(DishPose(a, b, t).to_dish(pts), F, return_foot=True)
    # The same cubic solved the same way: equal to rounding of ~10 m lengths.
    assert np.max(np.abs(dn - ref)) < 1e-12
    assert np.max(np.abs(factor - n[:, 2])) < 1e-13


def test_the_jacobian_is_the_derivative_of_the_distances():
    pts = _cloud(np.random.default_rng(2))[40:]  # one foot per point: smooth distances
    cols = columns(pts)
    p = np.r_[POSE[0], POSE[1], POSE[2], F]
    _, jac = distances_and_jacobian(cols, p[0], p[1], p[2:5], p[5])
    for k in range(6):
        h = 1e-6
        up, down = p.copy(), p.copy()
        up[k] += h
        down[k] -= h
        diff = (
            distances(cols, up[0], up[1], up[2:5], up[5])[0]
            - distances(cols, down[0], down[1], down[2:5], down[5])[0]
        ) / (2 * h)
        # Central differences of metre-sized distances: good to ~1e-8.
        assert np.max(np.abs(jac[:, k] - diff)) < 1e-6, k
