"""Rigid placement of the dish frame in a measurement frame.

A measured point cloud arrives in the instrument's frame (a laser tracker's, a
scanner's, a total station's). The dish frame of DESIGN.md s3 sits in it as

.. math:: X_{meas} = R_y(\\beta)\\, R_x(\\alpha)\\, X_{dish} + T,

with active rotations (``Rotation.from_euler("xy", [alpha, beta])``, extrinsic: first
about x, then about the fixed y) and ``T`` the vertex. Rotation about the dish axis
is left out: a paraboloid of revolution does not see it.

The rigid-body fitting paper (seeds/003) writes the same relation with a
direction-cosine (passive) matrix, so its angles are the negatives of these.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["DishPose", "axis_angles", "pose_matrix", "pose_matrix_derivatives"]


def pose_matrix(alpha, beta):
    """Rotation matrix ``R_y(beta) R_x(alpha)`` (active), shape (3, 3)."""
    return Rotation.from_euler("xy", [alpha, beta]).as_matrix()


def pose_matrix_derivatives(alpha, beta):
    """Partial derivatives of :func:`pose_matrix` with respect to alpha and beta.

    Returns
    -------
    dR_dalpha, dR_dbeta : (3, 3) ndarray
    """
    rx = Rotation.from_euler("x", alpha).as_matrix()
    ry = Rotation.from_euler("y", beta).as_matrix()
    # d/dt exp(t K) = exp(t K) K, with K the generator of the axis.
    kx = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    ky = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    return ry @ rx @ kx, ry @ ky @ rx


def axis_angles(axis):
    """The (alpha, beta) that turn the dish +z axis onto ``axis``.

    ``R_y(beta) R_x(alpha) e_z = (cos a sin b, -sin a, cos a cos b)``.

    Parameters
    ----------
    axis : (3,) array_like
        Direction (need not be unit length).

    Returns
    -------
    alpha, beta : float, rad
        alpha in [-pi/2, pi/2], beta in (-pi, pi].
    """
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    alpha = -np.arcsin(np.clip(a[1], -1.0, 1.0))
    beta = np.arctan2(a[0], a[2])
    return float(alpha), float(beta)


@dataclass(frozen=True)
class DishPose:
    """Where the dish frame sits in a measurement frame.

    Attributes
    ----------
    rotation_x_rad, rotation_y_rad : float
        alpha and beta of the module docstring.
    translation_m : (3,) ndarray
        The vertex in the measurement frame.
    """

    rotation_x_rad: float
    rotation_y_rad: float
    translation_m: np.ndarray

    @property
    def matrix(self):
        """The rotation matrix ``R`` (3, 3)."""
        return pose_matrix(self.rotation_x_rad, self.rotation_y_rad)

    @property
    def axis(self):
        """Unit vector of the dish axis (vertex toward focus) in the measurement frame."""
        return self.matrix[:, 2].copy()

    def to_dish(self, points):
        """Measurement-frame points (N, 3) to the dish frame: ``R^T (X - T)``."""
        return (np.asarray(points, dtype=float) - self.translation_m) @ self.matrix

    def from_dish(self, points):
        """Dish-frame points (N, 3) to the measurement frame: ``R X + T``."""
        return np.asarray(points, dtype=float) @ self.matrix.T + self.translation_m
