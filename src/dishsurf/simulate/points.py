"""Simulated measured point clouds of a paraboloid with known pose and errors."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dishsurf.geometry.frames import DishPose
from dishsurf.geometry.paraboloid import normals, sag

__all__ = ["SimulatedCloud", "paraboloid_cloud"]


@dataclass(frozen=True)
class SimulatedCloud:
    """Points in a measurement frame and the truth behind them.

    Attributes
    ----------
    points_m : (N, 3) ndarray
        Measured points (measurement frame).
    pose : DishPose
        True placement of the dish frame.
    focal_length_m : float
    normal_errors_m : (N,) ndarray
        The normal deviation given to each point.
    """

    points_m: np.ndarray
    pose: DishPose
    focal_length_m: float
    normal_errors_m: np.ndarray


def paraboloid_cloud(
    n, focal_length_m, diameter_m, *, pose=None, error_m=0.0, centre_m=(0.0, 0.0), rng=None
):
    """Points spread evenly over a circular aperture of a paraboloid.

    Parameters
    ----------
    n : int
        Number of points.
    focal_length_m, diameter_m : float
        The paraboloid and the aperture diameter.
    pose : DishPose, optional
        Where the dish frame sits in the measurement frame (default: identity).
    error_m : float
        Normal errors uniform in ``[-error_m, error_m]`` (RMS ``error_m / sqrt 3``).
    centre_m : (2,) float
        Aperture centre in the dish frame: an off-axis section when not zero.
    rng : numpy.random.Generator, optional
        Source of the random positions and errors.

    Returns
    -------
    SimulatedCloud
    """
    rng = np.random.default_rng() if rng is None else rng
    pose = pose or DishPose(0.0, 0.0, np.zeros(3))
    r = diameter_m / 2 * np.sqrt(rng.uniform(0, 1, n))
    phi = rng.uniform(0, 2 * np.pi, n)
    x = centre_m[0] + r * np.cos(phi)
    y = centre_m[1] + r * np.sin(phi)
    err = rng.uniform(-error_m, error_m, n) if error_m else np.zeros(n)
    dish = np.column_stack([x, y, sag(x, y, focal_length_m)])
    dish += err[:, None] * normals(x, y, focal_length_m)
    return SimulatedCloud(pose.from_dish(dish), pose, float(focal_length_m), err)
