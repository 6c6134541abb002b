"""The error of each camera's drift estimate, shared by every reading of that camera.

The offsets the solve reads have each camera's drift, fitted to the reference targets
in its view (:func:`dishsurf.photogrammetry.drift.estimate_drift`), removed. The fit
has an error ``delta_c ~ N(0, Sigma_c)`` in ``(rx, ry, rz, scale)`` (and
``(tx, ty, tz)`` where the camera's references lay at two depths and its translation
was fitted: a (7, 7) covariance), and every
corrected offset of camera ``c`` carries ``-D_k delta_c``, with ``D_k`` the
derivative of reading ``k``'s offset with respect to the drift
(:meth:`dishsurf.camera.drift.CameraDrift.image_offsets`). It is one error per camera
(a rank-4, or rank-7, covariance over its readings), not independent noise per reading: a turn
of one arcsec moves all of a camera's targets together, which averaging over targets
does not beat.

Both solve paths use it: the dense one adds ``D Sigma D^T`` to the offsets'
covariance (:func:`drift_offset_covariance`), the reduced one solves for the four
(or seven) whitened errors per camera (:func:`drift_design`).
"""

from __future__ import annotations

import numpy as np

from dishsurf.camera.drift import N_DRIFT, N_DRIFT_TRANSLATION, CameraDrift
from dishsurf.errors import InputError

__all__ = ["drift_design", "drift_factors", "drift_offset_covariance"]


def drift_factors(cameras, drift_covariance):
    """Square-root factors of the drift covariances of the readings' cameras.

    Parameters
    ----------
    cameras : sequence of Camera
        The readings' cameras.
    drift_covariance : mapping or None
        ``camera.id`` -> (4, 4) covariance of ``(rx, ry, rz, scale)`` (rad^2, and
        unit scale), or (7, 7) of ``(rx, ry, rz, scale, tx, ty, tz)`` (m for the
        translation); an entry with NaN, or a camera with no entry, has no term.

    Returns
    -------
    dict
        ``camera.id`` -> (n, R) ndarray ``S`` with ``S S^T = Sigma`` (n = 4 or 7 the
        model's size, R <= n its rank), for the cameras that have a term.
    """
    if drift_covariance is None:
        return {}
    if not hasattr(drift_covariance, "items"):
        raise InputError(
            "drift_covariance must map camera ids to (4, 4) or (7, 7) covariances, got "
            f"{type(drift_covariance).__name__}"
        )
    ids = {c.id for c in cameras}
    out = {}
    for cid, cov in drift_covariance.items():
        if cid not in ids or cov is None:
            continue
        s = np.asarray(cov, dtype=float)
        if s.shape not in ((N_DRIFT, N_DRIFT), (N_DRIFT_TRANSLATION, N_DRIFT_TRANSLATION)):
            raise InputError(f"drift_covariance[{cid!r}] must be (4, 4) or (7, 7), got {s.shape}")
        if not np.all(np.isfinite(s)):
            continue
        lam, vec = np.linalg.eigh(0.5 * (s + s.T))
        scale = max(float(np.abs(lam).max()), 1e-300)
        if np.abs(s - s.T).max() > 1e-8 * scale or lam.min() < -1e-8 * scale:
            raise InputError(
                f"drift_covariance[{cid!r}] must be a symmetric positive semi-definite "
                f"{s.shape} matrix"
            )
        keep = lam > 1e-12 * scale
        if keep.any():
            out[cid] = vec[:, keep] * np.sqrt(lam[keep])
    return out


def _jacobians(cameras, xyz_m, factors):
    """Reading indices and ``D_k S_c`` (K_c, 2, R) of every camera with a term."""
    groups = {}
    for i, c in enumerate(cameras):
        if c.id in factors:
            groups.setdefault(c.id, (c, []))[1].append(i)
    zero = CameraDrift()
    for cid, (cam, rows) in groups.items():
        rows = np.asarray(rows)
        s = factors[cid]
        _, d = zero.image_offsets(
            cam, xyz_m[rows], jacobian=True, translation=s.shape[0] == N_DRIFT_TRANSLATION
        )
        yield cid, rows, d @ s


def _width(factors):
    """Drift unknowns per camera: four, or seven when any camera's model has the shift.

    One width for every camera keeps the reduced solve's blocks regular; a camera
    with fewer has zero columns, unknowns that stay at their N(0, 1) prior.
    """
    return max((s.shape[0] for s in factors.values()), default=N_DRIFT)


def drift_design(cameras, xyz_m, factors):
    """Offsets per unit whitened drift error, reading by reading.

    Parameters
    ----------
    cameras : sequence of Camera
        The camera of each reading (K).
    xyz_m : (K, 3) ndarray, m
        Target positions.
    factors : dict
        From :func:`drift_factors`.

    Returns
    -------
    blocks : (K, 2, W) ndarray, px
        ``D_k S_c`` (zero columns beyond the factor's rank; zero for a reading whose
        camera has no term); W = 4, or 7 when a camera's model has the translation.
    column : (K,) int ndarray
        First of the camera's W columns among the drift unknowns; -1 without.
    n_columns : int
        W per camera with a term; the unknowns are ``N(0, I)`` a priori.
    """
    k = len(cameras)
    width = _width(factors)
    blocks = np.zeros((k, 2, width))
    column = np.full(k, -1)
    start = 0
    for _, idx, ds in _jacobians(cameras, np.asarray(xyz_m, dtype=float), factors):
        blocks[idx, :, : ds.shape[2]] = ds
        column[idx] = start
        start += width
    return blocks, column, start


def drift_offset_covariance(cameras, xyz_m, factors):
    """``D Sigma D^T`` over the readings, px^2: each camera's block, (2K, 2K).

    Parameters
    ----------
    cameras : sequence of Camera
        The camera of each reading (K).
    xyz_m : (K, 3) ndarray, m
        Target positions.
    factors : dict
        From :func:`drift_factors`.

    Returns
    -------
    (2K, 2K) ndarray
    """
    k = len(cameras)
    out = np.zeros((2 * k, 2 * k))
    for _, idx, ds in _jacobians(cameras, np.asarray(xyz_m, dtype=float), factors):
        flat = ds.reshape(-1, ds.shape[2])
        rows = (2 * idx[:, None] + np.arange(2)[None, :]).ravel()
        out[np.ix_(rows, rows)] += flat @ flat.T
    return out
