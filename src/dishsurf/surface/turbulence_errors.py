"""Turbulence jitter shared between the sight lines of one camera.

The air near a camera jitters all of its sight lines together: the epoch-mean jitter
of two readings of one camera at angle ``theta`` between their lines correlates by
``exp(-theta^2 / (2 theta_c^2))`` (:mod:`dishsurf.simulate.atmosphere`), per image
axis, independently between cameras. Each reading's own variance ``s_t^2`` is in its
``sigma_px`` (the marginal sigma); this module gives the covariance between distinct
readings, which the dense solve adds to the offsets' covariance beside the drift's.
"""

from __future__ import annotations

import numpy as np

from dishsurf.errors import InputError

__all__ = ["check_turbulence", "turbulence_offset_covariance"]


def check_turbulence(turbulence):
    """``(sigma_px, correlation_angle_rad)`` as floats, or an InputError."""
    try:
        s, a = (float(v) for v in turbulence)
    except (TypeError, ValueError):
        raise InputError(
            f"turbulence must be (sigma_px, correlation_angle_rad), got {turbulence!r}"
        ) from None
    if not (np.isfinite(s) and s >= 0 and np.isfinite(a) and a > 0):
        raise InputError(f"turbulence needs sigma_px >= 0 and an angle > 0 rad, got {(s, a)}")
    return s, a


def turbulence_offset_covariance(cameras, xyz_m, turbulence):
    """Covariance between distinct readings' offsets from shared jitter, px^2 (2K, 2K).

    Parameters
    ----------
    cameras : sequence of Camera
        The camera of each reading (K).
    xyz_m : (K, 3) ndarray, m
        Target positions.
    turbulence : (float, float)
        ``sigma_px`` (1-sigma per axis of each offset's jitter) and
        ``correlation_angle_rad``.

    Returns
    -------
    (2K, 2K) ndarray
        ``s^2 exp(-theta^2 / 2 theta_c^2)`` between the same axis of two readings of
        one camera; zero on the diagonal (it is in the readings' sigmas), between
        axes and between cameras.
    """
    s, angle = check_turbulence(turbulence)
    pts = np.asarray(xyz_m, dtype=float)
    k = len(cameras)
    out = np.zeros((2 * k, 2 * k))
    groups = {}
    for i, c in enumerate(cameras):
        groups.setdefault(id(c), (c, []))[1].append(i)
    for cam, rows in groups.values():
        rows = np.asarray(rows)
        d = pts[rows] - np.asarray(cam.pose.centre_m)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        theta = np.arccos(np.clip(d @ d.T, -1.0, 1.0))
        corr = s**2 * np.exp(-0.5 * (theta / angle) ** 2)
        np.fill_diagonal(corr, 0.0)
        for axis in (0, 1):
            idx = 2 * rows + axis
            out[np.ix_(idx, idx)] += corr
    return out
