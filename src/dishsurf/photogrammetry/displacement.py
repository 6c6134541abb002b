"""Image offsets -> normal displacement of each target (seeds/000 s4).

Two readings of a target's image offset ``du = uv_epoch - uv_reference`` (px):

``exact``
    The least-squares ``s`` over both image axes for which the target moved by ``s``
    along its true normal reproduces the offset through the full camera model
    (distortion included): with ``g = d(u, v)/ds`` at the target, ``s = g.du / g.g``,
    refined once through the projection for the (tiny) nonlinearity. What is left,
    ``du - g s``, is the *perpendicular residual*: one camera sees the two image-plane
    components of a motion, and a residual well above the centroid noise says the
    motion was not along the normal (in-surface motion, a rigid shift of the dish).
``paper``
    eqs. 5-13: ``dl = |du| * pixel``, ``dL = Z_c dl / f`` and
    ``dS = dL sin(pi - alpha - beta) / sin(alpha)`` (``dphi = 0`` as in the paper's
    tables), signed by the direction of the offset along ``g``;
    ``paper_compatible=True`` also takes the paper's normal (slope ``x / 8F``).

A target seen by two cameras is also solved in 3-D (four equations, three unknowns),
and the two single-camera readings are checked against each other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dishsurf.photogrammetry.sensitivity import sensitivity

__all__ = ["NormalReading", "ThreeDReading", "read_normal", "solve_3d"]

# A 3-D solve whose Jacobian is worse conditioned than this has no useful parallax.
_MAX_CONDITION = 1e4


@dataclass(frozen=True)
class NormalReading:
    """Normal displacements of K targets seen by one camera; arrays (K,).

    Attributes
    ----------
    dn_m : ndarray
        Displacement along the true normal, m (> 0 toward the focus).
    sigma_m : ndarray
        Its 1-sigma uncertainty from the centroid uncertainties of both epochs.
    perp_px : ndarray
        Signed perpendicular residual (px): the offset across the direction a normal
        motion would take in the image.
    perp_sigma_px : ndarray
        Its 1-sigma from centroid noise alone.
    rate_px_per_m : (K, 2) ndarray
        ``g``: image motion per metre of normal motion.
    """

    dn_m: np.ndarray
    sigma_m: np.ndarray
    perp_px: np.ndarray
    perp_sigma_px: np.ndarray
    rate_px_per_m: np.ndarray


def _rates(camera, xyz, normals):
    jac = camera.projection_jacobian(xyz, include_distortion=True)
    return np.einsum("kij,kj->ki", jac, normals)


def read_normal(
    camera,
    xyz_m,
    normals,
    offset_px,
    sigma_px,
    *,
    method="exact",
    focal_length_m=None,
    paper_compatible=False,
):
    """Normal displacement of targets from their image offsets in one camera.

    Parameters
    ----------
    camera : dishsurf.camera.model.Camera
        As calibrated at the reference epoch (drift already removed from the offsets).
    xyz_m : (K, 3) ndarray
        Reference positions of the targets, dish frame.
    normals : (K, 3) ndarray
        Their true unit normals.
    offset_px : (K, 2) ndarray
        Measured ``uv_epoch - uv_reference``.
    sigma_px : (K, 2) ndarray
        1-sigma of the offsets per axis (both epochs combined).
    method : {"exact", "paper"}
        See the module docstring.
    focal_length_m : float
        Of the dish; needed by the paper method (its normal, alpha and beta).
    paper_compatible : bool
        Paper method with the paper's normal.

    Returns
    -------
    NormalReading
    """
    xyz = np.asarray(xyz_m, dtype=float)
    du = np.asarray(offset_px, dtype=float)
    sig = np.asarray(sigma_px, dtype=float)
    g = _rates(camera, xyz, normals)
    gg = np.einsum("ki,ki->k", g, g)
    s = np.einsum("ki,ki->k", g, du) / gg
    if method == "exact":
        # One Newton step through the projection itself: the offset of a motion s is
        # project(P + s n) - project(P), not exactly g s.
        moved = camera.project(xyz + s[:, None] * normals) - camera.project(xyz)
        s = s + np.einsum("ki,ki->k", g, du - moved) / gg
        model = camera.project(xyz + s[:, None] * normals) - camera.project(xyz)
    elif method == "paper":
        sens = sensitivity(camera, xyz, focal_length_m, paper_compatible=paper_compatible)
        intr = camera.intrinsics
        dl = np.linalg.norm(du, axis=1) * intr.pixel_size_m
        d_big_l = sens.depth_m * dl / intr.focal_length_m
        s = np.sign(np.einsum("ki,ki->k", g, du)) * d_big_l * sens.ds_per_dl_eq13
        model = g * s[:, None]
    else:
        from dishsurf.errors import InputError

        raise InputError(f"method must be 'exact' or 'paper', got {method!r}")
    across = np.column_stack([-g[:, 1], g[:, 0]]) / np.sqrt(gg)[:, None]
    perp = np.einsum("ki,ki->k", du - model, across)
    along = g / gg[:, None]
    sigma = np.sqrt(np.einsum("ki,ki->k", along**2, sig**2))
    perp_sigma = np.sqrt(np.einsum("ki,ki->k", across**2, sig**2))
    return NormalReading(s, sigma, perp, perp_sigma, g)


@dataclass(frozen=True)
class ThreeDReading:
    """A target seen by two (or more) cameras, solved in 3-D.

    Attributes
    ----------
    displacement_m : (3,) ndarray
        Dish frame.
    covariance_m2 : (3, 3) ndarray
    dn_m, sigma_dn_m : float
        Its normal component and 1-sigma.
    chi2 : float
        Weighted residual of the four (or more) image equations; 1 degree of freedom
        for two cameras.
    determined : bool
        False when the cameras see the target from (nearly) one point, so that motion
        along the line of sight is not observed; the values are then NaN.
    """

    displacement_m: np.ndarray
    covariance_m2: np.ndarray
    dn_m: float
    sigma_dn_m: float
    chi2: float
    determined: bool = True


def solve_3d(cameras, xyz_m, normal, offsets_px, sigmas_px):
    """3-D displacement of one target from its offsets in several cameras.

    Parameters
    ----------
    cameras : sequence of Camera
        Two or more, as calibrated at the reference epoch.
    xyz_m : (3,) array_like
        The target's reference position.
    normal : (3,) array_like
        Its unit normal.
    offsets_px, sigmas_px : sequence of (2,) array_like
        Measured offsets and their 1-sigma per axis, one per camera.

    Returns
    -------
    ThreeDReading
    """
    p = np.asarray(xyz_m, dtype=float)[None]
    rows, rhs, w = [], [], []
    for cam, du, sg in zip(cameras, offsets_px, sigmas_px, strict=True):
        rows.append(cam.projection_jacobian(p, include_distortion=True)[0])
        rhs.append(np.asarray(du, dtype=float))
        w.append(1.0 / np.asarray(sg, dtype=float))
    a = np.vstack(rows) * np.concatenate(w)[:, None]
    b = np.concatenate(rhs) * np.concatenate(w)
    # Cameras at one optical centre (or nearly) leave the line of sight unobserved.
    if np.linalg.cond(a) > _MAX_CONDITION:
        nan3 = np.full(3, np.nan)
        return ThreeDReading(nan3, np.full((3, 3), np.nan), np.nan, np.nan, np.nan, False)
    d, *_ = np.linalg.lstsq(a, b, rcond=None)
    # One Newton step through the projections, as in read_normal.
    sw = np.concatenate(w)
    for _ in range(2):
        model = np.concatenate([c.project(p + d)[0] - c.project(p)[0] for c in cameras]) * sw
        step, *_ = np.linalg.lstsq(a, b - model, rcond=None)
        d = d + step
    cov = np.linalg.inv(a.T @ a)
    n = np.asarray(normal, dtype=float)
    resid = np.concatenate([c.project(p + d)[0] - c.project(p)[0] for c in cameras]) * sw - b
    return ThreeDReading(d, cov, float(n @ d), float(np.sqrt(n @ cov @ n)), float(resid @ resid))
