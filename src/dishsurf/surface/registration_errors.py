"""What a registration's uncertainty does to the paraboloid fitted to the merged cloud.

A fit of a cloud merged from several scanner stations reports sigmas from the scatter
of its points about the surface; the stations' transforms carry their own error,
common to all points of a station, which that scatter does not see: a rotation of a
few arcsec of one station's patch 100 m from the others tilts it by millimetres and
moves the focal length by about as much. This module propagates the registration's
joint covariance to the fit's parameters by central differences: each station
parameter is moved by its sigma, the clouds re-merged, and the retained points
refitted from the fit's own solution (no new rejection).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dishsurf.surface.fit import fit_paraboloid

__all__ = ["RegistrationEffect", "registration_effect"]

#: The fit parameters propagated, in order, with their units.
PARAMETERS = (
    ("focal_length", "m"),
    ("vertex_x", "m"),
    ("vertex_y", "m"),
    ("vertex_z", "m"),
    ("rotation_x", "rad"),
    ("rotation_y", "rad"),
)


@dataclass(frozen=True)
class RegistrationEffect:
    """The registration's share of the fit's uncertainty.

    Attributes
    ----------
    covariance : (6, 6) ndarray
        Of (F, vertex x, y, z, rotation x, y) in m and rad (:data:`PARAMETERS`).
    focal_length_sigma_m : float
        Its focal-length part alone.
    """

    covariance: np.ndarray
    focal_length_sigma_m: float


def _vector(fit):
    return np.r_[fit.focal_length_m, fit.vertex_m, fit.rotation_x_rad, fit.rotation_y_rad]


def _refit(transforms, station_points, keep, start):
    merged = np.vstack([p @ R.T + t for (R, t), p in zip(transforms, station_points, strict=True)])
    return _vector(fit_paraboloid(merged[keep], start=start, strict=False))


def registration_effect(registration, station_points, fit):
    """Propagate a registration's covariance to the fit of its merged cloud.

    Parameters
    ----------
    registration : dishsurf.pointcloud.registration.Registration
        The stations' transforms with their joint covariance.
    station_points : sequence of (N_k, 3) ndarray
        Each station's points in its own frame, m, in the order merged.
    fit : SurfaceFit
        The (robust) fit of the merged cloud: its retained points and solution are
        kept.

    Returns
    -------
    RegistrationEffect
    """
    cov = registration.parameter_covariance
    start = (fit.rotation_x_rad, fit.rotation_y_rad, fit.vertex_m, fit.focal_length_m)
    keep = fit.inliers
    step = np.sqrt(np.clip(np.diag(cov), 0, None))
    D = np.zeros((len(PARAMETERS), len(step)))
    for j, h in enumerate(step):
        if h == 0:
            continue
        e = np.zeros(len(step))
        e[j] = h
        plus = _refit(registration.perturbed(e), station_points, keep, start)
        minus = _refit(registration.perturbed(-e), station_points, keep, start)
        D[:, j] = (plus - minus) / (2 * h)
    out = D @ cov @ D.T
    return RegistrationEffect(covariance=out, focal_length_sigma_m=float(np.sqrt(out[0, 0])))
