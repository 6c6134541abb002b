import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dishsurf.geometry.frames import DishPose, axis_angles, pose_matrix, pose_matrix_derivatives


def test_pose_matrix_is_rotate_about_x_then_about_y():
    a, b = 0.3, -0.7
    rx = Rotation.from_rotvec([a, 0, 0]).as_matrix()
    ry = Rotation.from_rotvec([0, b, 0]).as_matrix()
    assert np.allclose(pose_matrix(a, b), ry @ rx, atol=1e-15)


def test_derivatives_match_finite_differences():
    a, b, h = 0.4, 1.1, 1e-6
    da, db = pose_matrix_derivatives(a, b)
    assert np.allclose(da, (pose_matrix(a + h, b) - pose_matrix(a - h, b)) / (2 * h), atol=1e-9)
    assert np.allclose(db, (pose_matrix(a, b + h) - pose_matrix(a, b - h)) / (2 * h), atol=1e-9)


@given(st.floats(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3), st.floats(-np.pi + 1e-3, np.pi))
def test_axis_angles_invert_the_axis(a, b):
    axis = pose_matrix(a, b)[:, 2]
    a2, b2 = axis_angles(axis)
    assert np.allclose(pose_matrix(a2, b2)[:, 2], axis, atol=1e-12)
    assert a2 == pytest.approx(a, abs=1e-9)


def test_round_trip_between_frames():
    pose = DishPose(0.2, -0.5, np.array([1.0, 2.0, 3.0]))
    pts = np.random.default_rng(0).normal(size=(10, 3))
    assert np.allclose(pose.to_dish(pose.from_dish(pts)), pts, atol=1e-14)
    assert np.allclose(pose.from_dish(np.zeros((1, 3)))[0], [1, 2, 3])
    assert np.allclose(pose.axis, pose.matrix @ [0, 0, 1])
