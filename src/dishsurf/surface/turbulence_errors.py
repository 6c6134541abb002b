"""Turbulence jitter shared between the sight lines of one camera.

The air near a camera jitters all of its sight lines together: the epoch-mean jitter
of two readings of one camera at angle ``theta`` between their lines correlates by
``exp(-theta^2 / (2 theta_c^2))`` (:mod:`dishsurf.simulate.atmosphere`), per image
axis, independently between cameras. Each reading's own variance ``s_t^2`` is in its
``sigma_px`` (the marginal sigma); this module gives the covariance between distinct
readings, which the dense solve adds to the offsets' covariance beside the drift's.
The reduced (mixed-model) solve takes the same block as a factor per camera,
:func:`turbulence_design`: the jitter's whitened unknowns, ``N(0, I)``, beside the
drift's.
"""

from __future__ import annotations

import numpy as np

from dishsurf.errors import InputError

__all__ = ["check_turbulence", "turbulence_design", "turbulence_offset_covariance"]

# Eigenvalues of a camera's correlation below this share of its largest are dropped
# from the factor: their variance stays in the readings' own (the diagonal is exact).
_RANK_RTOL = 1e-8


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


def _camera_groups(cameras):
    """(camera, reading indices) per distinct camera object, in first-seen order."""
    groups = {}
    for i, c in enumerate(cameras):
        groups.setdefault(id(c), (c, []))[1].append(i)
    return [(c, np.asarray(rows)) for c, rows in groups.values()]


def _angles(cam, pts):
    """Angles between one camera's sight lines to the points, rad (K, K)."""
    d = pts - np.asarray(cam.pose.centre_m)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.arccos(np.clip(d @ d.T, -1.0, 1.0))


def turbulence_design(cameras, xyz_m, turbulence):
    """Offsets per unit whitened jitter, reading by reading: the covariance's factor.

    Each camera's jitter covariance per axis ``s^2 C`` (``C_ij = exp(-theta_ij^2 /
    2 theta_c^2)``, ones on the diagonal) is written ``s^2 L L^T`` with ``L`` from the
    eigenvectors of ``C`` (eigenvalues below 1e-8 of the largest dropped), on
    unknowns ``N(0, I)`` of its own per axis. The readings' sigmas hold the whole
    jitter variance ``s^2``; the factor carries ``s^2 diag(L L^T)`` of it, which
    the caller takes out of them, so that the offsets' covariance is the dense
    solve's: the readings' variances, plus :func:`turbulence_offset_covariance`.

    Parameters
    ----------
    cameras : sequence of Camera
        The camera of each reading (K).
    xyz_m : (K, 3) ndarray, m
        Target positions.
    turbulence : (float, float)
        ``(sigma_px, correlation_angle_rad)``.

    Returns
    -------
    blocks : (K, 2, W) ndarray, px
        Row ``a`` (u, v) of each reading per unknown of its camera: ``s L_k`` in
        columns ``a R .. a R + R - 1`` (``R = W / 2`` the largest rank kept).
    column : (K,) int ndarray
        First of the camera's W columns among the jitter unknowns.
    n_columns : int
        W per camera.
    variance_px2 : (K,) ndarray, px^2
        ``s^2 diag(L L^T)`` per axis: the part of each reading's variance the factor
        carries.
    """
    s, angle = check_turbulence(turbulence)
    pts = np.asarray(xyz_m, dtype=float)
    k = len(cameras)
    factors = []
    for cam, rows in _camera_groups(cameras):
        corr = np.exp(-0.5 * (_angles(cam, pts[rows]) / angle) ** 2)
        lam, vec = np.linalg.eigh(corr)
        keep = lam > _RANK_RTOL * lam.max()
        factors.append((rows, s * vec[:, keep] * np.sqrt(lam[keep])))
    rank = max((f.shape[1] for _, f in factors), default=0)
    blocks = np.zeros((k, 2, 2 * rank))
    column = np.zeros(k, dtype=int)
    variance = np.zeros(k)
    for g, (rows, f) in enumerate(factors):
        r = f.shape[1]
        blocks[rows, 0, :r] = f
        blocks[rows, 1, rank : rank + r] = f
        column[rows] = 2 * rank * g
        variance[rows] = np.sum(f**2, axis=1)
    return blocks, column, 2 * rank * len(factors), variance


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
    for cam, rows in _camera_groups(cameras):
        theta = _angles(cam, pts[rows])
        corr = s**2 * np.exp(-0.5 * (theta / angle) ** 2)
        np.fill_diagonal(corr, 0.0)
        for axis in (0, 1):
            idx = 2 * rows + axis
            out[np.ix_(idx, idx)] += corr
    return out
