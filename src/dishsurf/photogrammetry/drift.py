"""Estimate each camera's drift from reference targets on stable structure, and remove it.

A camera turned by 1 arcsec reads as ~0.25 mm at the rim (DESIGN.md s4), so each
epoch the three small rotations and the image scale of every camera
(:class:`~dishsurf.camera.drift.CameraDrift`) are fitted to the image offsets of the
reference targets in its view (which do not move), by Gauss-Newton on the full camera
model with its analytic Jacobian (:meth:`~dishsurf.camera.drift.CameraDrift.image_offsets`),
and their effect is subtracted from the offsets of the dish targets.

With all reference targets at one depth, a translation of the camera is not
separable from a rotation; the model has none (a shift of the camera by ``t`` reads
as a rotation of ``t / Z_ref``, wrong for targets at other depths by ``t (1/Z_ref -
1/Z)``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dishsurf.camera.drift import CameraDrift

__all__ = ["DriftEstimate", "correct_offsets", "estimate_drift"]


@dataclass(frozen=True)
class DriftEstimate:
    """A camera's fitted drift.

    Attributes
    ----------
    drift : CameraDrift
    covariance : (4, 4) ndarray
        Of (rx, ry, rz, scale), from the reference targets' centroid sigmas.
    residual_rms_px : float
        RMS of the reference offsets the model leaves.
    n_references : int
    ok : bool
        Enough references (at least 3) and a well-determined fit.
    """

    drift: CameraDrift
    covariance: np.ndarray
    residual_rms_px: float
    n_references: int
    ok: bool


def _drift(p):
    return CameraDrift(tuple(float(v) for v in p[:3]), float(p[3]))


def estimate_drift(camera, xyz_m, offsets_px, sigma_px, *, fit_scale=True, iterations=3):
    """Fit a camera's rotations and scale to the offsets of its reference targets.

    Parameters
    ----------
    camera : dishsurf.camera.model.Camera
        As calibrated at the reference epoch.
    xyz_m : (R, 3) ndarray
        Reference target positions (dish frame).
    offsets_px : (R, 2) ndarray
        Their measured ``uv_epoch - uv_reference``.
    sigma_px : (R, 2) ndarray
        1-sigma per axis.
    fit_scale : bool
        Fit the image scale too (else it is held at zero).
    iterations : int
        Gauss-Newton steps (the model is nearly linear: two suffice).

    Returns
    -------
    DriftEstimate
    """
    xyz = np.asarray(xyz_m, dtype=float).reshape(-1, 3)
    du = np.asarray(offsets_px, dtype=float).reshape(-1, 2)
    w = 1.0 / np.asarray(sigma_px, dtype=float).reshape(-1, 2)
    good = np.isfinite(du).all(axis=1) & np.isfinite(w).all(axis=1)
    xyz, du, w = xyz[good], du[good], w[good]
    n_par = 4 if fit_scale else 3
    p = np.zeros(4)
    if len(xyz) * 2 < n_par:
        return DriftEstimate(CameraDrift(), np.full((4, 4), np.nan), np.nan, len(xyz), False)
    for _ in range(iterations):
        base, jac = _drift(p).image_offsets(camera, xyz, jacobian=True)
        a = jac[:, :, :n_par].reshape(-1, n_par) * w.ravel()[:, None]
        r = ((du - base) * w).ravel()
        step, *_ = np.linalg.lstsq(a, r, rcond=None)
        p[:n_par] += step
    resid = du - _drift(p).image_offsets(camera, xyz)
    cov = np.full((4, 4), np.nan)
    cond = np.linalg.cond(a)
    if np.isfinite(cond) and cond < 1e12:
        cov[:n_par, :n_par] = np.linalg.inv(a.T @ a)
    ok = len(xyz) >= 3 and cond < 1e8
    return DriftEstimate(
        CameraDrift(tuple(p[:3]), float(p[3])), cov, float(np.sqrt(np.mean(resid**2))), len(xyz), ok
    )


def correct_offsets(camera, drift, xyz_m, offsets_px):
    """Offsets with a camera's drift removed: ``du - (drifted(P) - camera(P))``.

    Parameters
    ----------
    camera : dishsurf.camera.model.Camera
        As calibrated at the reference epoch.
    drift : CameraDrift
        Its estimated drift.
    xyz_m : (K, 3) ndarray
        The targets' reference positions.
    offsets_px : (K, 2) ndarray
        Measured offsets.

    Returns
    -------
    (K, 2) ndarray
    """
    xyz = np.asarray(xyz_m, dtype=float)
    return np.asarray(offsets_px, dtype=float) - drift.image_offsets(camera, xyz)
