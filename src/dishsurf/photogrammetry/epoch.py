"""One epoch against its reference: every camera's targets -> normal displacements.

For each camera: find the targets of the reference epoch around their designed
images, in a region as wide as the stated pose uncertainty moves them, and match
the blobs to them (:mod:`dishsurf.photogrammetry.find`: common shift, pose fit,
tight unique match), then measure them (this gives each blob its target id; a
target without a unique blob is flagged ``unmatched``); measure the epoch in
windows around the reference positions (only those windows are read); fit the
camera's drift to its reference targets and remove it (first, where the epochs
record temperature gradients, take out of every offset the change of the refraction
they predict: :mod:`dishsurf.photogrammetry.refraction`); turn each offset into a
normal displacement (:mod:`dishsurf.photogrammetry.displacement`) whose sigma holds
the drift fit's propagated error. The part after the centroids,
:func:`camera_readings`, is shared with the simulated readings of
:mod:`dishsurf.simulate.readings`. Targets seen by two
cameras are checked against each other, and solved in 3-D where the cameras see
them from different points. A camera whose frames are missing or unreadable is
marked failed and the epoch goes on; a flagged target is reported, never silently
used.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field, replace
from datetime import datetime
from pathlib import Path

import numpy as np

from dishsurf.camera.defocus import blur_diameter_px
from dishsurf.errors import DishsurfWarning, InputError
from dishsurf.photogrammetry.centroid import TargetFlag, measure_targets, remeasure_targets
from dishsurf.photogrammetry.displacement import read_normal, solve_3d
from dishsurf.photogrammetry.drift import (
    assumed_mount_shift_m,
    correct_offsets,
    estimate_drift,
    translation_leak,
)
from dishsurf.photogrammetry.find import (
    DEFAULT_CENTRE_UNCERTAINTY_M,
    DEFAULT_POSE_UNCERTAINTY_DEG,
    find_targets,
    found_at_designed,
)
from dishsurf.photogrammetry.frames import MeanFrames
from dishsurf.photogrammetry.integrity import compare_to_reference
from dishsurf.photogrammetry.refraction import (
    Weather,
    epoch_air,
    recorded_weather,
    refraction_correction,
)
from dishsurf.photogrammetry.turbulence import exposure_series, pooled_turbulence

__all__ = [
    "CameraResult",
    "EpochTargets",
    "TargetRow",
    "camera_readings",
    "check_pair",
    "target_displacements",
]

# A perpendicular residual beyond this many sigma says the motion was not along the normal.
NOT_NORMAL_SIGMA = 5.0
# Two cameras' readings of one target disagreeing by more than this many sigma.
INCONSISTENT_SIGMA = 5.0


@dataclass(frozen=True)
class TargetRow:
    """One (target, camera) reading; SI units.

    Attributes
    ----------
    id, camera : str
    offset_px : (2,) ndarray
        ``du, dv`` after drift removal.
    dn_m, sigma_m : float
        The normal reading and its 1-sigma: the centroids' sigma and the propagated
        error of the camera's drift fit in quadrature (the reading's marginal sigma;
        the drift error is shared by all of the camera's readings).
    perp_px : float
    flags : tuple of str
        Empty when the reading is good.
    sigma_px : (2,) ndarray
        1-sigma of the offset per image axis (both epochs), the centroids' alone: a
        solver that takes the drift as a correlated term
        (:attr:`CameraResult.drift_covariance`) adds it itself, so that it is not
        counted twice.
    """

    id: str
    camera: str
    offset_px: np.ndarray
    dn_m: float
    sigma_m: float
    perp_px: float
    flags: tuple
    sigma_px: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))

    @property
    def ok(self):
        """No flags."""
        return not self.flags


@dataclass(frozen=True)
class CameraResult:
    """What happened to one camera this epoch.

    Attributes
    ----------
    id : str
    ok : bool
        False: the camera failed (``reason`` says why) and gave no rows.
    reason : str
        Why it failed, or why its drift was not determined (its rows then carry
        ``no-drift``); empty otherwise.
    drift_rot_arcsec : (3,) tuple of float
        The fitted drift's rotation vector (camera x, y, z), arcsec.
    drift_scale_ppm : float
        The fitted image-scale change, ppm.
    n_references : int
        Good reference targets the drift was fitted to.
    drift_residual_px : float
        RMS of the reference offsets the drift model leaves.
    drift_covariance : (4, 4) or (7, 7) ndarray
        Covariance of the fitted ``(rx, ry, rz, scale)`` (rad, rad, rad, 1), and
        ``(tx, ty, tz)`` (m) when the translation was fitted, from the reference
        targets' centroid sigmas; NaN where the drift was not determined (no
        references, too few, or an ill-conditioned fit).
    unmatched : tuple of (str, str)
        ``(target id, reason)`` of the targets (reference targets included) the
        reference epoch's search left without a unique blob; the reason a
        :class:`~dishsurf.photogrammetry.match.MatchStatus` name.
    pose_error_deg : float
        Pointing error of the camera against its description that the reference
        epoch's search found, deg (NaN without a search).
    translation_fitted : bool
        The references lay at two depths and the camera's translation was fitted
        (its error is in ``drift_covariance`` and in the readings' sigmas).
    drift_translation_um : (3,) tuple of float
        The fitted translation (reference camera frame), um; zeros when not fitted.
    assumed_shift_m : float, m
        The mount shift an unfitted translation is stated against
        (:func:`~dishsurf.photogrammetry.drift.assumed_mount_shift_m`).
    shift_error_m : float, m
        Largest error of one of the camera's normal readings that a shift of
        ``assumed_shift_m`` in the worst direction leaves when the translation is
        not fitted (the drift fit absorbs what it can of it); 0 when it is fitted;
        NaN without a drift fit. It is not in the readings' sigmas.
    """

    id: str
    ok: bool
    reason: str = ""
    drift_rot_arcsec: tuple = (np.nan, np.nan, np.nan)
    drift_scale_ppm: float = np.nan
    n_references: int = 0
    drift_residual_px: float = np.nan
    drift_covariance: np.ndarray = field(default_factory=lambda: np.full((4, 4), np.nan))
    unmatched: tuple = ()
    pose_error_deg: float = np.nan
    translation_fitted: bool = False
    drift_translation_um: tuple = (0.0, 0.0, 0.0)
    assumed_shift_m: float = np.nan
    shift_error_m: float = np.nan


@dataclass(frozen=True)
class EpochTargets:
    """Every target reading of an epoch.

    Attributes
    ----------
    rows : tuple of TargetRow
    cameras : tuple of CameraResult
    three_d : dict
        Target id -> ThreeDReading, for targets seen by cameras at different points.
    timings_s : dict
        Seconds per stage, summed over cameras.
    camera_times_s : dict
        Seconds per camera.
    weather : dict
        What the epoch pair measured or recorded of the air (empty when nothing):
        with turbulence, ``turbulence_offset_px`` (1-sigma per axis of an offset's
        jitter part, both epochs' means) and ``correlation_angle_rad`` (its
        correlation between a camera's sight lines, :mod:`dishsurf.simulate.atmosphere`);
        with recorded gradients, the refraction correction applied: each epoch's
        ``vertical_gradient_k_per_m_now`` (``_reference``), ``radial_...``,
        ``gradient_sigma_k_per_m_...`` and, over the targets' offsets,
        ``refraction_offset_rms_px``, ``refraction_offset_max_px`` (the correction)
        and ``refraction_sigma_rms_px`` (the floor added to the sigmas).
    """

    rows: tuple
    cameras: tuple
    three_d: dict = field(default_factory=dict)
    timings_s: dict = field(default_factory=dict)
    camera_times_s: dict = field(default_factory=dict)
    weather: dict = field(default_factory=dict)

    def by_target(self):
        """Target id -> list of its rows."""
        out = {}
        for r in self.rows:
            out.setdefault(r.id, []).append(r)
        return out


def check_pair(tel, reference, epoch):
    """Refuse a reference and an epoch that do not belong together.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description both must be of.
    reference, epoch : dishsurf.io.epoch.Epoch
        The two epochs as read.

    Raises
    ------
    InputError
        Of another telescope, with other cameras, the same epoch twice (same folder
        or same content id), or given the wrong way round (``epoch`` a reference
        epoch while ``reference`` is not).

    Warns
    -----
    DishsurfWarning
        The epoch was taken before its reference.
    """
    _same_or_swapped(reference, epoch)
    for name, e in (("reference", reference), ("epoch", epoch)):
        if e.meta.get("telescope") != tel.name:
            raise InputError(
                f"the {name} epoch is of telescope {e.meta.get('telescope')!r}, "
                f"expected {tel.name!r}"
            )
    ids_r = {c["id"] for c in reference.meta["cameras"]}
    ids_e = {c["id"] for c in epoch.meta["cameras"]}
    if ids_r != ids_e:
        only = sorted(ids_r ^ ids_e)
        raise InputError(
            f"the reference and the epoch have different cameras ({', '.join(only[:5])} "
            "in only one): they do not belong together"
        )


def _same_or_swapped(reference, epoch):
    """The checks of :func:`check_pair` that need no telescope."""
    same_path = (
        reference.path is not None
        and epoch.path is not None
        and Path(reference.path).resolve() == Path(epoch.path).resolve()
    )
    ids = reference.meta.get("content_id"), epoch.meta.get("content_id")
    if same_path or (ids[0] is not None and ids[0] == ids[1]):
        raise InputError(
            f"the reference {reference.path} and the epoch {epoch.path} are the same epoch; "
            "measure an epoch against an earlier reference"
        )
    if epoch.meta.get("reference") and not reference.meta.get("reference"):
        raise InputError(
            f"{epoch.path} is a reference epoch and {reference.path} is not: swapped? "
            "Give the reference first"
        )
    t_ref, t_epoch = reference.meta.get("time_utc"), epoch.meta.get("time_utc")
    try:
        older = datetime.fromisoformat(t_epoch) < datetime.fromisoformat(t_ref)
    except (TypeError, ValueError):
        older = False
    if older:
        warnings.warn(
            f"the epoch ({t_epoch}) was taken before its reference ({t_ref})",
            DishsurfWarning,
            stacklevel=3,
        )


# Flags that make a reading unusable; DROPPED_EXPOSURES only says fewer were averaged.
_FATAL = ~int(TargetFlag.DROPPED_EXPOSURES)


def _flag_names(flags):
    return tuple(f.name.lower() for f in TargetFlag if f and f in TargetFlag(int(flags)))


def _image_px(tel, mc, xyz, diameter_m):
    """Expected image diameters, px: the disc's plus its defocus blur."""
    cam = mc.camera
    rng = np.linalg.norm(xyz - cam.pose.centre_m, axis=1)
    size = cam.intrinsics.focal_length_m * diameter_m / (cam.intrinsics.pixel_size_m * rng)
    return size + blur_diameter_px(cam, mc.spec, xyz)


def _window_px(tel, mc, rows, xyz, *, sizes_px=None):
    """A window twice the largest image of the camera's targets, at least 16 px.

    ``sizes_px``: other images the window must hold too (the blurred references).
    """
    size = _image_px(tel, mc, xyz, tel.targets.diameter_m) if len(rows) else np.zeros(0)
    if sizes_px is not None:
        size = np.concatenate([size, sizes_px])
    return int(max(16, 2 * np.ceil(size.max()) + 8)) if size.size else 16


def _found(tel, mc, src, xyz, sizes, designed, pose_uncertainty_deg, centre_uncertainty_m):
    """The reference epoch's image of each target: searched, or the designed one.

    ``designed``: the centroids in windows at the designed images; when they hold
    every target (:func:`~dishsurf.photogrammetry.find.found_at_designed`) the
    search is not run. Returns ``(uv, flags, unmatched, pose_error_deg)``; with no
    pose uncertainty the designed images (no search, as before the search existed).
    """
    cam = mc.camera
    if not pose_uncertainty_deg and not centre_uncertainty_m:
        return cam.project(xyz), np.zeros(len(xyz), dtype=int), (), np.nan
    uncertainty = {
        "size_px": sizes,
        "pose_uncertainty_rad": np.radians(pose_uncertainty_deg),
        "centre_uncertainty_m": centre_uncertainty_m,
    }
    found = found_at_designed(cam, xyz, designed, **uncertainty)
    if found is None:
        found = find_targets(src, cam, xyz, **uncertainty)
    flags = np.where(found.matched, 0, int(TargetFlag.UNMATCHED))
    rt = tel.reference_table
    names = [tel.target_table.ids[i] for i in mc.targets]
    names += [rt.ids[j] for j in tel.references_seen(mc)][: len(xyz) - len(names)]
    reasons = found.reasons()
    unmatched = tuple((names[k], reasons[k]) for k in np.flatnonzero(~found.matched))
    return found.uv_px, flags, unmatched, float(np.degrees(np.linalg.norm(found.rotation_rad)))


def _camera_setup(tel, mc, drift, options):
    """A camera's points (targets, then references), count of targets, image sizes,
    window and centroid options."""
    tt = tel.target_table
    refs = tel.references_seen(mc) if drift else np.zeros(0, dtype=int)
    rt = tel.reference_table
    xyz = np.vstack([tt.xyz_m[mc.targets], rt.xyz_m[refs]])
    n_t = len(mc.targets)
    sizes = np.concatenate(
        [
            _image_px(tel, mc, xyz[:n_t], tel.targets.diameter_m),
            _image_px(tel, mc, xyz[n_t:], rt.diameter_m[refs]),
        ]
    )
    window = _window_px(tel, mc, mc.targets, tt.xyz_m[mc.targets], sizes_px=sizes[n_t:])
    opts = {
        "saturation_dn": min(65535.0, mc.spec.full_well_e / mc.spec.gain_e_per_dn),
        "gain_e_per_dn": mc.spec.gain_e_per_dn,
        "read_noise_e": mc.spec.read_noise_e,
        **options,
    }
    return xyz, n_t, sizes, window, opts


def _turbulence(tel, reference, epoch, drift, angle_rad, options):
    """The pair's jitter from every camera's exposures (designed images' windows)."""
    series = ([], [])
    for mc in tel.cameras_mounted:
        if reference.failed.get(mc.id) or epoch.failed.get(mc.id):
            continue
        xyz, _, _, window, opts = _camera_setup(tel, mc, drift, options)
        uv = mc.camera.project(xyz)
        for out, src in zip(series, (reference.sources[mc.id], epoch.sources[mc.id]), strict=True):
            if src.n_exposures < 3:
                raise InputError(
                    f"turbulence from the exposures' scatter needs at least 3 exposures; "
                    f"camera {mc.id} has {src.n_exposures}"
                )
            out.append(exposure_series(src, uv, window_px=window, **opts))
    return pooled_turbulence(*series, angle_rad)


def _recorded_air(tel, reference, epoch):
    """Both epochs' recorded air: ``(now, reference, sigma_now, sigma_reference,
    unrecorded)``, ``unrecorded`` the names ("now", "reference") of those that record
    no gradient, taken as isothermal air at their elevation.

    None when neither records any (no correction: such epochs' air is unknown).
    """
    raises = tel.frame.x_axis_raises_elevation
    metas = [getattr(e, "meta", None) or {} for e in (epoch, reference)]
    got = [recorded_weather(m, x_axis_raises_elevation=raises) for m in metas]
    if all(g is None for g in got):
        return None
    out, unrecorded = [], []
    for name, meta, g in zip(("now", "reference"), metas, got, strict=True):
        if g is None:
            # The pressure still falls with height: isothermal air at its elevation.
            elevation = meta.get("elevation_deg")
            if isinstance(elevation, bool) or not isinstance(elevation, int | float):
                raise InputError(
                    f"epoch.json of the {'epoch' if name == 'now' else name} records no "
                    "elevation_deg: its refraction (the pressure's fall along the local "
                    "vertical) is unknown"
                )
            g = (Weather(**epoch_air(meta, elevation, raises)), 0.0)
            unrecorded.append(name)
        out.append(g)
    (now, s_now), (ref, s_ref) = out
    return now, ref, s_now, s_ref, tuple(unrecorded)


def _refraction(tel, mc, drift, air):
    """A camera's refraction correction, ``(offset_px, sigma_px)`` of its targets, then
    the references it fits its drift to (:func:`_camera_setup`'s points)."""
    refs = tel.references_seen(mc) if drift else np.zeros(0, dtype=int)
    xyz = np.vstack([tel.target_table.xyz_m[mc.targets], tel.reference_table.xyz_m[refs]])
    now, ref, s_now, s_ref, _ = air
    return refraction_correction(
        mc.camera, xyz, now, ref, sigma_now_k_per_m=s_now, sigma_reference_k_per_m=s_ref
    )


def _refraction_record(air, corrections):
    """What the pair recorded of its gradients and what the correction did, for
    ``EpochTargets.weather`` (the targets' offsets; px RMS over the image axes)."""
    now, ref, s_now, s_ref, unrecorded = air
    record = {}
    for name, w, s in (("now", now, s_now), ("reference", ref, s_ref)):
        record[f"vertical_gradient_k_per_m_{name}"] = w.vertical_gradient_k_per_m
        record[f"radial_gradient_k_per_m_{name}"] = w.radial_gradient_k_per_m
        record[f"gradient_sigma_k_per_m_{name}"] = s
        record[f"temperature_c_{name}"] = w.temperature_c
        record[f"pressure_hpa_{name}"] = w.pressure_hpa
        record[f"elevation_deg_{name}"] = math.degrees(math.asin(min(1.0, w.up[2])))
        record[f"gradients_recorded_{name}"] = name not in unrecorded
    shift = np.vstack([c[0] for c in corrections] or [np.zeros((0, 2))])
    floor = np.vstack([c[1] for c in corrections] or [np.zeros((0, 2))])
    if len(shift):
        record["refraction_offset_rms_px"] = float(np.sqrt(np.mean(shift**2)))
        record["refraction_offset_max_px"] = float(np.abs(shift).max())
        record["refraction_sigma_rms_px"] = float(np.sqrt(np.mean(floor**2)))
    return record


def _noise(opts, n):
    """Centroid options for the mean of n exposures (see MeanFrames)."""
    if n == 1:
        return opts
    return {
        **opts,
        "gain_e_per_dn": opts["gain_e_per_dn"] * n,
        "read_noise_e": opts["read_noise_e"] * np.sqrt(n),
    }


def _measure_camera(
    tel,
    mc,
    ref_src,
    ep_src,
    *,
    method,
    paper_compatible,
    drift,
    average,
    options,
    clock,
    pose_uncertainty_deg=0.0,
    centre_uncertainty_m=0.0,
    fit_translation=True,
    reference_readings=None,
    turbulence_px2=0.0,
    refraction=None,
):
    """One camera's rows from its frames: the centroids, then :func:`camera_readings`.

    ``turbulence_px2``: the offsets' jitter variance, added to their sigmas;
    ``refraction``: ``(offset_px, sigma_px)`` of the camera's points (targets, then
    references) from :func:`_refraction`, subtracted from the offsets and added to
    their sigmas before the drift fit.
    """
    xyz, n_t, sizes, window, opts = _camera_setup(tel, mc, drift, options)
    cam = mc.camera
    raw_ref = ref_src
    if average:
        # One centroid of the mean exposure; its noise is that of n-fold gain and
        # sqrt(n)-fold read noise (MeanFrames). The two epochs may differ in n.
        n_ref, n_ep = ref_src.n_exposures, ep_src.n_exposures
        ref_src, ep_src = MeanFrames(mc.id, ref_src), MeanFrames(mc.id, ep_src)
    else:
        n_ref = n_ep = 1

    # Reference epoch: the targets searched for around their designed images (the
    # pose is uncertain), matched, and measured where their blobs are.
    def measure_reference():
        t = time.perf_counter()
        # The designed windows first: where they hold every target no search is
        # needed, and a target found near its designed image keeps its centroid.
        designed_uv = cam.project(xyz)
        ref_opts = {"window_px": window, **_noise(opts, n_ref)}
        designed = measure_targets(ref_src, designed_uv, **ref_opts)
        t = clock("reference_centroids_s", t)
        found_uv, found_flags, unmatched, pose_deg = _found(
            tel, mc, raw_ref, xyz, sizes, designed, pose_uncertainty_deg, centre_uncertainty_m
        )
        t = clock("reference_search_s", t)
        ref = remeasure_targets(ref_src, designed, designed_uv, found_uv, **ref_opts)
        clock("reference_centroids_s", t)
        return found_flags, unmatched, pose_deg, ref

    if reference_readings is None:
        found_flags, unmatched, pose_deg, ref = measure_reference()
    else:
        # The same reference under the same settings gives the same readings: a cache
        # (dishsurf.service.refcache) may hand back those of an earlier epoch.
        settings = {
            "window_px": window,
            "options": _noise(opts, n_ref),
            "average": bool(average),
            "pose_uncertainty_deg": float(pose_uncertainty_deg),
            "centre_uncertainty_m": float(centre_uncertainty_m),
            "xyz_m": np.asarray(xyz, dtype=float).tolist(),
            # The images' sizes the search looks for: the targets' and reference
            # targets' diameters set them, and the geometry digest leaves those out.
            "size_px": np.asarray(sizes, dtype=float).tolist(),
        }
        found_flags, unmatched, pose_deg, ref = reference_readings(
            mc.id, settings, measure_reference
        )
    ref_uv = np.column_stack([ref.u_px, ref.v_px])
    t = time.perf_counter()
    ep = measure_targets(
        ep_src,
        np.where(np.isfinite(ref_uv), ref_uv, cam.project(xyz)),
        window_px=window,
        **_noise(opts, n_ep),
    )
    clock("epoch_centroids_s", t)
    du = np.column_stack([ep.u_px, ep.v_px]) - ref_uv
    sig = np.hypot(
        np.column_stack([ref.sigma_u_px, ref.sigma_v_px]),
        np.column_stack([ep.sigma_u_px, ep.sigma_v_px]),
    )
    if turbulence_px2:
        sig = np.sqrt(sig**2 + turbulence_px2)
    if refraction is not None:
        du = du - refraction[0]
        sig = np.sqrt(sig**2 + refraction[1] ** 2)
    flags = np.asarray(ref.flags, dtype=int) | np.asarray(ep.flags, dtype=int) | found_flags
    # A glint or a shadow changes the image's flux or shape, not only its centre.
    flags |= compare_to_reference(ref, ep).flags
    rows, result, off = camera_readings(
        tel,
        mc,
        du[:n_t],
        sig[:n_t],
        flags[:n_t],
        reference_offsets_px=du[n_t:] if drift else None,
        reference_sigma_px=sig[n_t:] if drift else None,
        reference_flags=flags[n_t:] if drift else None,
        method=method,
        paper_compatible=paper_compatible,
        clock=clock,
        fit_translation=fit_translation,
    )
    return rows, replace(result, unmatched=unmatched, pose_error_deg=pose_deg), off


def _no_clock(stage, since):
    return time.perf_counter()


def _drift_normal_variance(cam, est, xyz, along):
    """Variance of each normal reading from the drift fit's error (m^2).

    The drift correction subtracts ``D_k p`` from reading ``k``'s offset (``D_k`` the
    image motion per unit drift parameter at the target); an error ``dp`` of
    covariance ``C`` leaves ``-D_k dp`` in the offset and ``-along_k . D_k dp`` in the
    normal reading, of variance ``along_k D_k C D_k^T along_k``.
    """
    cov = np.nan_to_num(est.covariance)  # scale held at zero: NaN rows, no variance
    _, jac = est.drift.image_offsets(cam, xyz, jacobian=True, translation=est.translation_fitted)
    h = np.einsum("ki,kij->kj", along, jac)  # m per unit drift parameter, (K, 4) or (K, 7)
    return np.clip(np.einsum("ki,ij,kj->k", h, cov, h), 0.0, None)


def _shift_error(cam, est, r_xyz, r_sig, good, xyz, along, shift_m):
    """Largest normal-reading error a mount shift of ``shift_m`` leaves (m; 0 if fitted).

    Reading ``k`` moves by ``h_k . t`` under a shift ``t`` the drift fit cannot hold
    (``h_k`` along the reading's image direction of the offset the fit leaves,
    :func:`~dishsurf.photogrammetry.drift.translation_leak`): at most
    ``|h_k| shift_m``, over every direction of the shift.
    """
    if est.translation_fitted:
        return 0.0
    leak = translation_leak(cam, r_xyz[good], r_sig[good], xyz, fit_scale=True)
    h = np.einsum("ki,kij->kj", along, leak)  # m of reading per m of shift, (K, 3)
    norm = np.linalg.norm(h, axis=1)
    norm = norm[np.isfinite(norm)]
    return float(norm.max() * shift_m) if norm.size else float("nan")


def camera_readings(
    tel,
    mc,
    offsets_px,
    sigma_px,
    flags,
    *,
    reference_offsets_px=None,
    reference_sigma_px=None,
    reference_flags=None,
    method="exact",
    paper_compatible=False,
    clock=None,
    fit_translation=True,
    assumed_shift_m=None,
):
    """One camera's target rows from its offsets: drift fit and removal, normal readings.

    The one path from image offsets to :class:`TargetRow` for rendered frames
    (:func:`target_displacements`) and simulated readings
    (:func:`dishsurf.simulate.readings.simulate_targets`).

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description.
    mc : MountedCamera
        The camera; its ``targets`` give the rows' order.
    offsets_px, sigma_px : (K, 2) ndarray, px
        Measured ``uv_epoch - uv_reference`` of its K targets and their 1-sigma per
        axis (both epochs), before drift removal.
    flags : (K,) int ndarray
        :class:`~dishsurf.photogrammetry.centroid.TargetFlag` of each target, both
        epochs or-ed.
    reference_offsets_px, reference_sigma_px : (R, 2) ndarray, px, optional
        The same for the camera's reference targets (``tel.references_seen(mc)``);
        None: no drift is fitted or removed.
    reference_flags : (R,) int ndarray, optional
        Their flags (default none).
    method, paper_compatible
        As :func:`target_displacements` takes them.
    clock : callable, optional
        ``clock(stage, since) -> now`` (timings).
    fit_translation : bool
        Fit the camera's translation where its references lie at two depths
        (:func:`~dishsurf.photogrammetry.drift.estimate_drift`); False: never.
    assumed_shift_m : float, m, optional
        The mount shift that :attr:`CameraResult.shift_error_m` is stated against
        (default :func:`~dishsurf.photogrammetry.drift.assumed_mount_shift_m`:
        2 um/K over 5 K).

    Returns
    -------
    tuple
        ``(rows, CameraResult, {"du": (K, 2), "sig": (K, 2)})``.

    Notes
    -----
    A row's ``sigma_px`` is the centroids' sigma alone, while its ``sigma_m`` adds
    the propagated error of the drift fit in quadrature (the marginal sigma of the
    reading). The drift error is one error shared by all of a camera's readings:
    a solver that takes the readings' offsets with ``sigma_px`` and the drift as
    a correlated term (from :attr:`CameraResult.drift_covariance`) must not add
    it again from ``sigma_m``, which would count it twice.
    """
    clock = clock or _no_clock
    tt = tel.target_table
    cam = mc.camera
    xyz = tt.xyz_m[mc.targets]
    du = np.array(offsets_px, dtype=float).reshape(-1, 2)
    sig = np.array(sigma_px, dtype=float).reshape(-1, 2)
    flags = np.asarray(flags, dtype=int) & _FATAL
    n_t = len(mc.targets)
    if du.shape != (n_t, 2) or sig.shape != (n_t, 2) or flags.shape != (n_t,):
        raise InputError(
            f"camera {mc.id}: offsets, sigmas and flags must be given for its {n_t} targets, "
            f"got shapes {du.shape}, {sig.shape}, {flags.shape}"
        )
    t = time.perf_counter()
    result = CameraResult(mc.id, True, n_references=0)
    est = None
    use_drift = reference_offsets_px is not None
    if use_drift:
        refs = tel.references_seen(mc)
        r_xyz = tel.reference_table.xyz_m[refs]
        r_du = np.asarray(reference_offsets_px, dtype=float).reshape(-1, 2)
        r_sig = np.asarray(reference_sigma_px, dtype=float).reshape(-1, 2)
        r_flags = (
            np.zeros(len(refs), dtype=int)
            if reference_flags is None
            else np.asarray(reference_flags, dtype=int) & _FATAL
        )
        if r_du.shape != (len(refs), 2) or r_sig.shape != r_du.shape or len(r_flags) != len(refs):
            raise InputError(
                f"camera {mc.id}: reference offsets, sigmas and flags must be given for its "
                f"{len(refs)} reference targets, got shapes {r_du.shape}, {r_sig.shape}"
            )
    shift = assumed_mount_shift_m() if assumed_shift_m is None else float(assumed_shift_m)
    if use_drift and len(refs):
        good = (r_flags == 0) & np.isfinite(r_du).all(axis=1) & np.isfinite(r_sig).all(axis=1)
        est = estimate_drift(
            cam, r_xyz[good], r_du[good], r_sig[good], fit_translation=fit_translation
        )
        if est.ok:
            du = correct_offsets(cam, est.drift, xyz, du)
        n_cov = est.covariance.shape[0]
        result = CameraResult(
            mc.id,
            True,
            "" if est.ok else f"drift not determined ({est.n_references} good references)",
            tuple(float(v) for v in est.drift.rotation_arcsec),
            float(est.drift.scale_ppm),
            est.n_references,
            est.residual_rms_px,
            np.array(est.covariance, dtype=float) if est.ok else np.full((n_cov, n_cov), np.nan),
            translation_fitted=bool(est.ok and est.translation_fitted),
            drift_translation_um=tuple(float(v) for v in est.drift.translation_um),
            assumed_shift_m=shift,
        )
    t = clock("drift_s", t)
    reading = read_normal(
        cam,
        xyz,
        tt.normals[mc.targets],
        du,
        sig,
        method=method,
        focal_length_m=tel.focal_length_m,
        paper_compatible=paper_compatible,
    )
    sigma_m = reading.sigma_m
    if est is not None and est.ok and n_t:
        g = reading.rate_px_per_m
        along = g / np.einsum("ki,ki->k", g, g)[:, None]
        sigma_m = np.sqrt(sigma_m**2 + _drift_normal_variance(cam, est, xyz, along))
        result = replace(
            result, shift_error_m=_shift_error(cam, est, r_xyz, r_sig, good, xyz, along, shift)
        )
    clock("displacement_s", t)
    rows = []
    for k, i in enumerate(mc.targets):
        names = list(_flag_names(flags[k]))
        if abs(reading.perp_px[k]) > NOT_NORMAL_SIGMA * reading.perp_sigma_px[k]:
            names.append("not-normal")
        if use_drift and result.reason:
            names.append("no-drift")
        rows.append(
            TargetRow(
                tt.ids[i],
                mc.id,
                du[k].copy(),
                float(reading.dn_m[k]),
                float(sigma_m[k]),
                float(reading.perp_px[k]),
                tuple(names),
                sig[k].copy(),
            )
        )
    return rows, result, {"du": du, "sig": sig}


def target_displacements(
    tel,
    reference,
    epoch,
    *,
    method="exact",
    paper_compatible=False,
    drift=True,
    average_exposures=True,
    progress=None,
    pose_uncertainty_deg=DEFAULT_POSE_UNCERTAINTY_DEG,
    centre_uncertainty_m=DEFAULT_CENTRE_UNCERTAINTY_M,
    fit_translation=True,
    reference_readings=None,
    turbulence_angle_rad=None,
    refraction=True,
    **options,
):
    """Normal displacement of every target between a reference epoch and an epoch.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description the epochs were taken with.
    reference, epoch : dishsurf.io.epoch.Epoch
        As read by :func:`dishsurf.io.epoch.read_epoch`.
    method : {"exact", "paper"}
        How offsets become normal displacements.
    paper_compatible : bool
        With the paper method, its normal too.
    drift : bool
        Estimate and remove each camera's drift from its reference targets.
    average_exposures : bool
        Centroid the mean of each window's exposures once (the default: fast, and as
        precise), rather than each exposure and then the mean of the good centroids
        (slower by the number of exposures, but it drops a single bad exposure).
    progress : callable, optional
        Called with (done, total) after each camera, failed ones included: done
        runs 1, 2, ... total.
    pose_uncertainty_deg : float
        Largest pointing error of a camera against the description, deg: the
        reference epoch is searched that far around the designed images
        (:mod:`dishsurf.photogrammetry.find`). 0 together with
        ``centre_uncertainty_m`` 0: no search, the designed images are measured.
    centre_uncertainty_m : float
        Largest error of a camera's optical centre, m.
    fit_translation : bool
        With ``drift``, fit each camera's translation where its references lie at
        two depths (:func:`~dishsurf.photogrammetry.drift.estimate_drift`).
    reference_readings : callable, optional
        ``reference_readings(camera_id, settings, compute)`` returns the reference
        epoch's ``(flags, unmatched, pose_error_deg, CentroidResult)`` of a camera:
        ``compute()``'s, or those a cache kept under the same reference, camera and
        ``settings`` (a JSON-ready dict of everything they depend on besides the
        frames and the telescope). Default: computed for every call.
    turbulence_angle_rad : float, rad, optional
        Estimate the air's jitter from the scatter of each epoch's exposures (at
        least 3; every exposure centroided at the designed images, pooled over the
        cameras: :func:`~dishsurf.photogrammetry.turbulence.pooled_turbulence`), add
        it to the offsets' sigmas and record it in ``EpochTargets.weather`` with
        this correlation angle between a camera's sight lines. Default None: no
        estimate (the exposures are not read one by one).
    refraction : bool
        Correct each offset by the change of the refraction the epochs' recorded
        temperature gradients predict (``epoch.json`` ``vertical_gradient_k_per_m``,
        ``radial_gradient_k_per_m``; the local vertical from ``elevation_deg``), now
        minus reference, before the drift fit, and add the bend of the gradient
        sensors' error (``gradient_sigma_k_per_m``) to the offsets' sigmas
        (:func:`~dishsurf.photogrammetry.refraction.refraction_correction`, the
        simulated readings' own). An epoch without gradients reads as still,
        isothermal air; a pair without any is not corrected and records nothing.
        What was applied is recorded in ``EpochTargets.weather``. False: no
        correction.
    **options
        Passed to the centroiding (``threshold_sigma``, ``min_snr``, ...).

    Returns
    -------
    EpochTargets
    """
    t0 = time.perf_counter()
    check_pair(tel, reference, epoch)
    rows, cams, offsets, per_camera = [], [], {}, {}
    stages = dict.fromkeys(
        (
            "reference_search_s",
            "reference_centroids_s",
            "epoch_centroids_s",
            "drift_s",
            "displacement_s",
        ),
        0.0,
    )

    def clock(stage, since):
        now = time.perf_counter()
        stages[stage] += now - since
        return now

    weather, jitter2 = {}, 0.0
    if turbulence_angle_rad is not None:
        weather, jitter2 = _turbulence(tel, reference, epoch, drift, turbulence_angle_rad, options)
    air = _recorded_air(tel, reference, epoch) if refraction else None
    corrections = []
    total = len(tel.cameras_mounted)
    for n, mc in enumerate(tel.cameras_mounted, 1):
        tc = time.perf_counter()
        reason = reference.failed.get(mc.id) or epoch.failed.get(mc.id)
        if reason:
            cams.append(CameraResult(mc.id, False, reason))
            if progress is not None:
                progress(n, total)
            continue
        bend = None if air is None else _refraction(tel, mc, drift, air)
        if bend is not None:
            n_t = len(mc.targets)
            corrections.append((bend[0][:n_t], bend[1][:n_t]))
        r, c, off = _measure_camera(
            tel,
            mc,
            reference.sources[mc.id],
            epoch.sources[mc.id],
            method=method,
            paper_compatible=paper_compatible,
            drift=drift,
            average=average_exposures,
            options=options,
            clock=clock,
            pose_uncertainty_deg=pose_uncertainty_deg,
            centre_uncertainty_m=centre_uncertainty_m,
            fit_translation=fit_translation,
            reference_readings=reference_readings,
            turbulence_px2=jitter2,
            refraction=bend,
        )
        per_camera[mc.id] = time.perf_counter() - tc
        rows.extend(r)
        cams.append(c)
        offsets[mc.id] = off
        if progress is not None:
            progress(n, total)
    t1 = time.perf_counter()
    rows, three_d = cross_check(tel, rows, offsets)
    t2 = time.perf_counter()
    timings = {**stages, "measure_s": t1 - t0, "cross_check_s": t2 - t1}
    if air is not None:
        weather = {**weather, **_refraction_record(air, corrections)}
    return EpochTargets(tuple(rows), tuple(cams), three_d, timings, per_camera, weather)


def cross_check(tel, rows, offsets):
    """Flag two readings of one target that disagree; solve in 3-D where possible.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description.
    rows : list of TargetRow
        Every camera's rows.
    offsets : dict
        Camera id -> the third item of :func:`camera_readings` (``du``, ``sig``).

    Returns
    -------
    tuple
        ``(rows, three_d)``: the rows with ``inconsistent`` added where two
        readings disagree by more than ``INCONSISTENT_SIGMA``, and target id ->
        ThreeDReading.
    """
    by_id = {}
    for k, r in enumerate(rows):
        if r.ok:
            by_id.setdefault(r.id, []).append(k)
    tt = tel.target_table
    three_d = {}
    rows = list(rows)
    for target_id, ks in by_id.items():
        if len(ks) < 2:
            continue
        a, b = rows[ks[0]], rows[ks[1]]
        if abs(a.dn_m - b.dn_m) > INCONSISTENT_SIGMA * np.hypot(a.sigma_m, b.sigma_m):
            for k in ks:
                r = rows[k]
                rows[k] = replace(r, flags=(*r.flags, "inconsistent"))
        i = tt.index(target_id)
        cams = [tel.camera(rows[k].camera).camera for k in ks]
        sig = []
        for k in ks:
            mc = tel.camera(rows[k].camera)
            j = int(np.flatnonzero(mc.targets == i)[0])
            sig.append(offsets[mc.id]["sig"][j])
        sol = solve_3d(cams, tt.xyz_m[i], tt.normals[i], [rows[k].offset_px for k in ks], sig)
        if sol.determined:
            three_d[target_id] = sol
    return rows, three_d
