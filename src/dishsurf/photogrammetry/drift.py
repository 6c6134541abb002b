"""Estimate each camera's drift from reference targets on stable structure, and remove it.

A camera turned by 1 arcsec reads as ~0.25 mm at the rim (DESIGN.md s4), so each
epoch the three small rotations and the image scale of every camera
(:class:`~dishsurf.camera.drift.CameraDrift`) are fitted to the image offsets of the
reference targets in its view (which do not move), by Gauss-Newton on the full camera
model with its analytic Jacobian (:meth:`~dishsurf.camera.drift.CameraDrift.image_offsets`),
and their effect is subtracted from the offsets of the dish targets.

Camera mounts also shift as the hub warms (~2 um/K). A shift ``t`` of the camera
seen from references at one depth reads as a rotation of ``t / Z_ref`` and is wrong
for a target at depth ``Z`` by ``t (1/Z_ref - 1/Z)``: with references 4 m out and
targets 15-60 m away it leaves 4-12 um of normal reading per um of shift. References
at two depths (their depths differ by :data:`MIN_DEPTH_RATIO` or more) determine it,
and the model then has the translation too (seven parameters); otherwise it is not
fitted and :func:`translation_leak` gives what a shift leaves in each reading, for
the reading's report to state against an assumed bound
(:data:`MOUNT_SHIFT_M_PER_K` x :data:`ASSUMED_TEMPERATURE_CHANGE_K`).

Finite references at two depths, rather than collimated references at infinity: a
collimator's image does not move with a shift and would pin the rotation alone, but
it needs optics and a stable mount of its own on the hub; two passive targets on the
hub's brackets, a near and a far one, need neither and give the scale as well.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dishsurf.camera.drift import N_DRIFT, N_DRIFT_TRANSLATION, CameraDrift

__all__ = [
    "ASSUMED_TEMPERATURE_CHANGE_K",
    "MIN_DEPTH_RATIO",
    "MOUNT_SHIFT_M_PER_K",
    "DriftEstimate",
    "assumed_mount_shift_m",
    "correct_offsets",
    "depth_ratio",
    "estimate_drift",
    "translation_leak",
]

# The farthest reference must be this many times as far as the nearest for the
# translation to be fitted: its sigma grows as 1 / (1/Z_near - 1/Z_far), and below
# 1.5 (e.g. 4 m and 6 m) a 0.002 px centroid leaves microns of shift unknown.
MIN_DEPTH_RATIO = 1.5
# A steel mount bracket of ~0.2 m moves its camera by ~2 um per K (12e-6 / K).
MOUNT_SHIFT_M_PER_K = 2e-6
# The temperature change between a reference epoch and an epoch that the default
# bound assumes (a few hours of a sunny day on the hub).
ASSUMED_TEMPERATURE_CHANGE_K = 5.0
# A translation needs redundancy beyond its seven parameters.
_MIN_REFERENCES_TRANSLATION = 5


def assumed_mount_shift_m(temperature_change_k=ASSUMED_TEMPERATURE_CHANGE_K):
    """The bound on a mount's shift that an unfitted translation is stated against, m.

    Parameters
    ----------
    temperature_change_k : float, K
        Temperature change of the hub between the reference epoch and the epoch.

    Returns
    -------
    float
        ``MOUNT_SHIFT_M_PER_K * |temperature_change_k|``.

    Examples
    --------
    >>> round(assumed_mount_shift_m(5.0) * 1e6, 6)
    10.0
    """
    return MOUNT_SHIFT_M_PER_K * abs(float(temperature_change_k))


@dataclass(frozen=True)
class DriftEstimate:
    """A camera's fitted drift.

    Attributes
    ----------
    drift : CameraDrift
    covariance : (4, 4) or (7, 7) ndarray
        Of (rx, ry, rz, scale[, tx, ty, tz]) (rad, 1, m), from the reference
        targets' centroid sigmas: (7, 7) when the translation was fitted.
    residual_rms_px : float
        RMS of the reference offsets the model leaves.
    n_references : int
    ok : bool
        Enough references (at least 3) and a well-determined fit.
    translation_fitted : bool
        The references lie at two depths and the translation was fitted; False: it
        is not determined and held at zero (:func:`translation_leak` says what a
        shift then leaves).
    depth_ratio : float
        Farthest over nearest reference depth (camera z) of the good references.
    """

    drift: CameraDrift
    covariance: np.ndarray
    residual_rms_px: float
    n_references: int
    ok: bool
    translation_fitted: bool = False
    depth_ratio: float = np.nan


def depth_ratio(camera, xyz_m):
    """Farthest over nearest depth (camera z) of points in front of a camera.

    Parameters
    ----------
    camera : dishsurf.camera.model.Camera
        The camera whose depths they are.
    xyz_m : (R, 3) array_like
        Points, dish frame, m.

    Returns
    -------
    float
        NaN without a point in front.
    """
    z = camera.pose.world_to_camera(np.asarray(xyz_m, dtype=float).reshape(-1, 3))[:, 2]
    z = z[z > 0]
    return float(z.max() / z.min()) if z.size else float("nan")


def _fit(camera, xyz, du, w, free, n_model, iterations):
    """Gauss-Newton over the ``free`` parameters of an ``n_model`` drift model."""
    p = np.zeros(n_model)
    translation = n_model == N_DRIFT_TRANSLATION
    for _ in range(iterations):
        base, jac = CameraDrift.from_parameters(p).image_offsets(
            camera, xyz, jacobian=True, translation=translation
        )
        a = jac[:, :, free].reshape(-1, len(free)) * w.ravel()[:, None]
        r = ((du - base) * w).ravel()
        step, *_ = np.linalg.lstsq(a, r, rcond=None)
        p[free] += step
    cond = np.linalg.cond(a)
    cov = np.full((n_model, n_model), np.nan)
    if np.isfinite(cond) and cond < 1e12:
        cov[np.ix_(free, free)] = np.linalg.inv(a.T @ a)
    return p, cov, cond


def estimate_drift(
    camera,
    xyz_m,
    offsets_px,
    sigma_px,
    *,
    fit_scale=True,
    fit_translation=True,
    min_depth_ratio=MIN_DEPTH_RATIO,
    iterations=3,
):
    """Fit a camera's rotations, scale (and shift) to the offsets of its references.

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
    fit_translation : bool
        Fit the camera's translation where the references determine it: at least five
        good ones, the farthest ``min_depth_ratio`` times as deep as the nearest.
        False: never (the rotation-and-scale model).
    min_depth_ratio : float
        See ``fit_translation``.
    iterations : int
        Gauss-Newton steps (the model is nearly linear: two suffice).

    Returns
    -------
    DriftEstimate
        Its covariance is (7, 7) when the translation was fitted, else (4, 4).

    Examples
    --------
    >>> from dishsurf.camera.model import Camera, Intrinsics, pose_from_aim
    >>> intr = Intrinsics(focal_length_m=0.05, pixel_size_m=5e-6, width_px=1000, height_px=800)
    >>> cam = Camera(intr, pose_from_aim([0, 0, 0], [0, 0, 10], up=(0, -1, 0)))
    >>> uv = [[100, 100], [900, 100], [100, 700], [900, 700], [500, 400], [300, 600]]
    >>> refs = cam.unproject(uv, depth_m=[2.0, 2.0, 2.0, 6.0, 6.0, 6.0])
    >>> truth = CameraDrift((1e-5, 0.0, 0.0), 0.0, (2e-6, 0.0, 0.0))
    >>> du = truth.apply(cam).project(refs) - cam.project(refs)
    >>> est = estimate_drift(cam, refs, du, np.full_like(du, 1e-3))
    >>> est.translation_fitted, (np.round(est.drift.translation_um, 3) + 0.0).tolist()
    (True, [2.0, 0.0, 0.0])
    """
    xyz = np.asarray(xyz_m, dtype=float).reshape(-1, 3)
    du = np.asarray(offsets_px, dtype=float).reshape(-1, 2)
    w = 1.0 / np.asarray(sigma_px, dtype=float).reshape(-1, 2)
    good = np.isfinite(du).all(axis=1) & np.isfinite(w).all(axis=1)
    xyz, du, w = xyz[good], du[good], w[good]
    ratio = depth_ratio(camera, xyz)
    free = [0, 1, 2, 3] if fit_scale else [0, 1, 2]
    if len(xyz) * 2 < len(free):
        return DriftEstimate(
            CameraDrift(),
            np.full((N_DRIFT, N_DRIFT), np.nan),
            np.nan,
            len(xyz),
            False,
            False,
            ratio,
        )
    with_t = (
        fit_translation
        and len(xyz) >= _MIN_REFERENCES_TRANSLATION
        and np.isfinite(ratio)
        and ratio >= min_depth_ratio
    )
    if with_t:
        p, cov, cond = _fit(camera, xyz, du, w, [*free, 4, 5, 6], N_DRIFT_TRANSLATION, iterations)
        if not cond < 1e8:  # the depths did not separate shift from turn after all
            with_t = False
    if not with_t:
        p, cov, cond = _fit(camera, xyz, du, w, free, N_DRIFT, iterations)
    drift = CameraDrift.from_parameters(p)
    resid = du - drift.image_offsets(camera, xyz)
    ok = len(xyz) >= 3 and cond < 1e8
    return DriftEstimate(
        drift, cov, float(np.sqrt(np.mean(resid**2))), len(xyz), ok, bool(with_t), ratio
    )


def translation_leak(camera, ref_xyz_m, ref_sigma_px, xyz_m, *, fit_scale=True):
    """Image offset a mount shift leaves at each target after a fit without translation.

    The rotation-and-scale fit to the references takes up what it can of their image
    motion under a shift ``t``, ``p = G t`` (``G`` the weighted least-squares map of
    the references' ``D_t`` onto their ``D_p``); a target's corrected offset keeps
    ``(D_t - D_p G) t``. Linear, at zero drift.

    Parameters
    ----------
    camera : dishsurf.camera.model.Camera
        As calibrated at the reference epoch.
    ref_xyz_m : (R, 3) ndarray
        The good reference targets the drift was fitted to.
    ref_sigma_px : (R, 2) ndarray
        Their offsets' 1-sigma per axis (the fit's weights).
    xyz_m : (K, 3) ndarray
        The camera's targets.
    fit_scale : bool
        As :func:`estimate_drift` took it.

    Returns
    -------
    (K, 2, 3) ndarray
        px per m of shift along camera x, y, z.
    """
    zero = CameraDrift()
    free = [0, 1, 2, 3] if fit_scale else [0, 1, 2]
    _, jr = zero.image_offsets(camera, ref_xyz_m, jacobian=True, translation=True)
    w = 1.0 / np.asarray(ref_sigma_px, dtype=float).reshape(-1, 2).ravel()[:, None]
    a = jr[:, :, free].reshape(-1, len(free)) * w
    b = jr[:, :, 4:].reshape(-1, 3) * w
    g, *_ = np.linalg.lstsq(a, b, rcond=None)
    _, jt = zero.image_offsets(camera, xyz_m, jacobian=True, translation=True)
    return jt[:, :, 4:] - jt[:, :, free] @ g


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
