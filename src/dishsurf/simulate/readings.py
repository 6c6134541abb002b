"""Target readings of an epoch without rendering: exact projections plus centroid noise.

:func:`simulate_targets` gives the :class:`~dishsurf.photogrammetry.epoch.EpochTargets`
that :func:`~dishsurf.photogrammetry.epoch.target_displacements` would measure from
rendered frames, in a fraction of a second instead of tens of seconds per epoch, for
studies over many draws and layouts with thousands of targets. Each camera's targets
and reference targets are projected exactly (the full camera model, lens distortion
included):

* reference epoch: the design positions ``P`` through the camera as calibrated;
* now: the displaced positions ``P + d(P)`` (reference targets: ``P`` or, with
  ``reference_motion``, ``P + m(P)``) through the drifted camera
  (:meth:`~dishsurf.camera.drift.CameraDrift.apply`), its mount shifted by
  ``mount_translation_m`` where given;

then each image coordinate of each epoch gets independent Gaussian centroid noise of
one stated sigma, and the offsets go through the very drift fit, drift removal and
normal reading of the rendered path
(:func:`~dishsurf.photogrammetry.epoch.camera_readings`).

What the noise model leaves out: the image's size, flux and shape (every target is
as precise as every other: the renderer's sigma grows for faint, small or oblique
images), blending with neighbours, pixel-locking, saturation and edge effects on the
centroid. Readings are flagged as the measurement would flag them (module
:func:`simulate_targets`), never silently left out.
"""

from __future__ import annotations

import time

import numpy as np

from dishsurf.camera.drift import CameraDrift
from dishsurf.errors import InputError
from dishsurf.photogrammetry.centroid import TargetFlag
from dishsurf.photogrammetry.epoch import EpochTargets, camera_readings, cross_check
from dishsurf.photogrammetry.refraction import refraction_correction, refraction_px
from dishsurf.simulate.atmosphere import Air, ar1_variance_factor, estimate_turbulence
from dishsurf.simulate.frames import retro_return

__all__ = ["simulate_targets"]

# The renderer's images reach this far beyond the disc's rim (PSF and margin), px.
_BLUR_PX = 2.0


def _positions(fn, xyz, name):
    """``xyz + fn(xyz)`` of a displacement callable, checked."""
    if fn is None:
        return xyz
    if not callable(fn):
        raise InputError(
            f"{name} must be a callable xyz (N, 3) -> displacement (N, 3) in m, "
            f"got {type(fn).__name__}"
        )
    d = np.asarray(fn(xyz), dtype=float)
    if d.shape != xyz.shape or not np.all(np.isfinite(d)):
        raise InputError(f"{name} must return finite (N, 3) displacements, got shape {d.shape}")
    return xyz + d


def _validity(tel, cam, xyz, facing, uv, diameter_m):
    """TargetFlag of each point as the renderer and the centroider would see it.

    MISSING: behind the camera, its centre off the sensor, or seen beyond the
    sheeting's cut-off (:func:`~dishsurf.simulate.frames.retro_return` is 0, the
    renderer draws nothing); EDGE: its image (rim plus blur) reaches past the sensor
    edge; FAINT: seen beyond the description's ``max_incidence_deg``, where the return
    fades (the rendered path may still measure some of these).
    """
    flags = np.zeros(len(xyz), dtype=int)
    to_cam = np.asarray(cam.pose.centre_m) - xyz
    rng = np.linalg.norm(to_cam, axis=1)
    if facing is not None:
        cos_inc = np.einsum("ij,ij->i", facing, to_cam) / rng
        theta = np.arccos(np.clip(cos_inc, -1.0, 1.0))
        flags |= np.where(retro_return(theta) <= 0, int(TargetFlag.MISSING), 0)
        flags |= np.where(
            theta > np.radians(tel.measurement.max_incidence_deg), int(TargetFlag.FAINT), 0
        )
    intr = cam.intrinsics
    half = intr.focal_length_m * diameter_m / (2 * intr.pixel_size_m * rng) + _BLUR_PX
    on = cam.in_sensor(uv)
    flags |= np.where(on, 0, int(TargetFlag.MISSING))
    # in_sensor with a margin per point: the rim's distance from the nearest edge.
    w, h = intr.width_px, intr.height_px
    with np.errstate(invalid="ignore"):
        room = np.minimum(
            np.minimum(uv[:, 0] + 0.5, w - 0.5 - uv[:, 0]),
            np.minimum(uv[:, 1] + 0.5, h - 0.5 - uv[:, 1]),
        )
        flags |= np.where(on & (room < half), int(TargetFlag.EDGE), 0)
    return flags


def _epoch_offsets(tel, cam, moved_cam, xyz, moved, facing, diameter_m, sigma, rng, extra=None):
    """Noisy offsets, their sigmas and flags of points seen by one camera, both epochs.

    ``extra``: optional (K, 2) px added to the offsets (the air's, see :func:`_air_extra`).
    """
    uv_ref = cam.project(xyz)
    uv_now = moved_cam.project(moved)
    flags = _validity(tel, cam, xyz, facing, uv_ref, diameter_m) | _validity(
        tel, moved_cam, moved, facing, uv_now, diameter_m
    )
    noise = rng.normal(0.0, sigma, (2, len(xyz), 2))
    du = (uv_now + noise[1]) - (uv_ref + noise[0])
    if extra is not None:
        du = du + extra
    bad = (flags & int(TargetFlag.MISSING)) != 0
    du[bad] = np.nan
    sig = np.full((len(xyz), 2), np.sqrt(2.0) * sigma)
    return du, sig, flags


def _air_extra(air, cam, moved_cam, xyz, moved, n, white_px, rng):
    """What the air adds to one camera's offsets (targets and references stacked).

    Returns the added offsets (K, 2) px (true refraction change, minus the change the
    recorded gradients predict, plus both epochs' mean jitter), the sigma floor of the
    recorded gradients' error (K, 2) px, and each epoch's per-exposure centroid
    scatter (n, 2K) px for :func:`~dishsurf.simulate.atmosphere.estimate_turbulence`.
    """
    from dishsurf.simulate.atmosphere import sight_line_jitter_px

    rec_now = air.recorded_now or air.now
    rec_ref = air.recorded_reference or air.reference
    extra = refraction_px(moved_cam, air.now, moved) - refraction_px(cam, air.reference, xyz)
    # The measurement's correction from the recorded gradients (before the drift fit:
    # references bend by microns, targets by tenths of a millimetre at 0.1 K/m).
    predicted, floor = refraction_correction(
        cam,
        xyz,
        rec_now,
        rec_ref,
        sigma_now_k_per_m=air.gradient_sigma_k_per_m,
        sigma_reference_k_per_m=air.gradient_sigma_k_per_m,
        relative_sigma=air.gradient_relative_sigma,
    )
    extra -= predicted
    scatter = []
    for sign, weather in ((-1.0, air.reference), (1.0, air.now)):
        series = sight_line_jitter_px(rng, cam.pose.centre_m, xyz, n, weather)
        extra += sign * series.mean(axis=0)
        white = rng.normal(0.0, white_px, series.shape)
        scatter.append((series + white).reshape(n, -1))
    return extra, floor, scatter


def _turbulence(air, scatter):
    """Pooled jitter estimates per exposure count: the weather record and the
    offset variance of the two epochs' mean jitter, px^2, by exposure count."""
    if air is None:
        return {}, {}
    weather = {"correlation_angle_rad": (air.recorded_now or air.now).correlation_angle_rad}
    var = {}
    if air.now.turbulence_px == 0 and air.reference.turbulence_px == 0:
        return weather, var  # refraction alone: no scatter to estimate (nor exposures needed)
    for (n, white), epochs in scatter.items():
        v = 0.0
        for name, columns in zip(("reference", "now"), epochs, strict=True):
            level, rho = estimate_turbulence(np.hstack(columns), white)
            weather[f"turbulence_px_{name}"] = level
            weather[f"turbulence_rho_{name}"] = rho
            v += level**2 * ar1_variance_factor(rho, n) / n
        var[(n, white)] = v
    if var:
        weather["turbulence_offset_px"] = float(np.sqrt(max(var.values())))
    return weather, var


def _sigma_of(tel, mc, exposures, centroid_sigma_px):
    if centroid_sigma_px is not None:
        return float(centroid_sigma_px)
    n = mc.spec.exposures if exposures is None else exposures
    return tel.measurement.centroid_precision_px / np.sqrt(n)


def _mount_shifts(tel, mount_translation_m):
    """Camera id -> (3,) shift of its optical centre in the dish frame, checked."""
    if mount_translation_m is None:
        return {}
    if not hasattr(mount_translation_m, "items"):
        raise InputError(
            "mount_translation_m must be a dict of camera id -> (3,) shift in m, got "
            f"{type(mount_translation_m).__name__}"
        )
    unknown = set(mount_translation_m) - {mc.id for mc in tel.cameras_mounted}
    if unknown:
        raise InputError(f"mount_translation_m names unknown cameras: {sorted(unknown)[:5]}")
    out = {}
    for cid, t in mount_translation_m.items():
        v = np.asarray(t, dtype=float)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise InputError(
                f"mount_translation_m[{cid!r}] must be 3 finite numbers (m), got shape {v.shape}"
            )
        out[cid] = v
    return out


def _check(exposures, centroid_sigma_px, drift, tel):
    if exposures is not None and (
        isinstance(exposures, bool) or not isinstance(exposures, int | np.integer) or exposures < 1
    ):
        raise InputError(f"exposures = {exposures!r}: expected a positive integer")
    if centroid_sigma_px is not None:
        try:
            value = float(centroid_sigma_px)
        except (TypeError, ValueError):
            value = float("nan")
        # Zero would leave the drift fit without weights: use a tiny sigma instead.
        if not (np.isfinite(value) and value > 0):
            raise InputError(f"centroid_sigma_px = {centroid_sigma_px!r}: expected a number > 0 px")
    if drift is not None:
        if not isinstance(drift, dict):
            raise InputError(
                f"drift must be a dict of camera id -> CameraDrift, got {type(drift).__name__}"
            )
        unknown = set(drift) - {mc.id for mc in tel.cameras_mounted}
        if unknown:
            raise InputError(f"drift names unknown cameras: {sorted(unknown)[:5]}")
        wrong = sorted(k for k, d in drift.items() if not isinstance(d, CameraDrift))
        if wrong:
            raise InputError(f"drift must give a CameraDrift per camera; not for {wrong[:5]}")


def simulate_targets(
    tel,
    displacement_m,
    *,
    rng,
    drift=None,
    exposures=None,
    centroid_sigma_px=None,
    reference_motion=None,
    method="exact",
    mount_translation_m=None,
    fit_translation=True,
    air=None,
):
    """Every camera's target readings of an epoch, simulated without rendering.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description: cameras, targets, reference targets.
    displacement_m : callable or None
        The dish's motion since the reference epoch: ``xyz (N, 3) -> (N, 3)`` m, dish
        frame (e.g. :func:`dishsurf.simulate.truth.scenario_truth` ``(...).displacement``);
        None for none.
    rng : numpy.random.Generator or int
        Source of the centroid noise (or its seed).
    drift : dict, optional
        Camera id -> :class:`~dishsurf.camera.drift.CameraDrift` of the epoch
        (:func:`dishsurf.simulate.scenarios.random_drift`); default none.
    exposures : int, optional
        Exposures averaged per epoch (default: each camera spec's ``exposures``).
    centroid_sigma_px : float, px, optional
        1-sigma of one centroid coordinate in one epoch (default: the description's
        ``centroid_precision_px / sqrt(exposures)``). The offset's sigma per axis is
        ``sqrt(2)`` times it (two epochs).
    reference_motion : callable, optional
        Motion of the reference targets (``xyz -> (N, 3)`` m) that the drift model
        does not hold; default none (they are on stable structure).
    method : {"exact", "paper"}
        How offsets become normal readings (as :func:`target_displacements`).
    mount_translation_m : dict, optional
        Camera id -> (3,) shift of its optical centre since the reference epoch, dish
        frame, m (the mount's thermal motion; added to the drift's own); default none.
    fit_translation : bool
        Fit each camera's translation where its references determine it (two
        depths; :func:`~dishsurf.photogrammetry.drift.estimate_drift`); False: the
        rotation-and-scale drift model alone.
    air : dishsurf.simulate.atmosphere.Air, optional
        The air of both epochs (default none: still, isothermal air). Its refraction
        change bends every sight line and is corrected by what the recorded gradients
        predict (their error's bend added to the sigmas); its turbulence jitters every
        exposure, the means enter the offsets, and the level and time correlation
        are estimated from the exposures' scatter
        (:func:`~dishsurf.simulate.atmosphere.estimate_turbulence`, pooled over the
        cameras) into the sigmas and ``EpochTargets.weather``.

    Returns
    -------
    EpochTargets
        As :func:`~dishsurf.photogrammetry.epoch.target_displacements` returns it:
        the drift fitted to each camera's reference targets and removed, normal
        readings with sigmas, flags, the two-camera checks and 3-D solves. A target
        behind a camera, off its sensor or beyond the sheeting's cut-off in either
        epoch is kept as a row flagged ``missing`` (NaN reading), one whose image
        reaches past the sensor edge ``edge``, one seen beyond ``max_incidence_deg``
        ``faint``: flags that keep it out of a solve.

    Notes
    -----
    The noise is independent Gaussian per axis and epoch, the same for every target;
    the image size, flux, obliquity, blending and edge effects that set a rendered
    centroid's precision are not modelled.

    Examples
    --------
    >>> from dishsurf.telescope import load_telescope
    >>> tel = load_telescope("generic-small")
    >>> lift = lambda xyz: np.tile([0.0, 0.0, 1e-3], (len(xyz), 1))  # 1 mm axial
    >>> t = simulate_targets(tel, lift, rng=1)
    >>> len(t.rows) == sum(len(mc.targets) for mc in tel.cameras_mounted)
    True
    """
    t0 = time.perf_counter()
    _check(exposures, centroid_sigma_px, drift, tel)
    if air is not None and not isinstance(air, Air):
        raise InputError(f"air must be an atmosphere.Air, got {type(air).__name__}")
    rng = np.random.default_rng(rng)
    drift = drift or {}
    shifts = _mount_shifts(tel, mount_translation_m)
    tt, rt = tel.target_table, tel.reference_table
    moved_all = _positions(displacement_m, tt.xyz_m, "displacement_m")
    per, scatter = [], {}
    for mc in tel.cameras_mounted:
        cam = mc.camera
        d = drift.get(mc.id)
        if mc.id in shifts:
            d = (d or CameraDrift()).with_shift(cam, shifts[mc.id])
        moved_cam = cam if d is None else d.apply(cam)
        sigma = _sigma_of(tel, mc, exposures, centroid_sigma_px)
        idx = np.asarray(mc.targets, dtype=int)
        refs = tel.references_seen(mc)
        r_xyz = rt.xyz_m[refs]
        r_moved = _positions(reference_motion, r_xyz, "reference_motion")
        extra = (None, None)
        floor = (0.0, 0.0)
        n = mc.spec.exposures if exposures is None else exposures
        if air is not None:
            both, fl, sc = _air_extra(
                air,
                cam,
                moved_cam,
                np.vstack([tt.xyz_m[idx], r_xyz]),
                np.vstack([moved_all[idx], r_moved]),
                n,
                sigma * np.sqrt(n),
                rng,
            )
            extra, floor = (both[: len(idx)], both[len(idx) :]), (fl[: len(idx)], fl[len(idx) :])
            group = scatter.setdefault((n, sigma * np.sqrt(n)), ([], []))
            group[0].append(sc[0])
            group[1].append(sc[1])
        du, sig, flags = _epoch_offsets(
            tel,
            cam,
            moved_cam,
            tt.xyz_m[idx],
            moved_all[idx],
            tt.facing[idx],
            tel.targets.diameter_m,
            sigma,
            rng,
            extra[0],
        )
        # Reference targets face the camera imaging them (as the renderer has it).
        r_du, r_sig, r_flags = _epoch_offsets(
            tel,
            cam,
            moved_cam,
            r_xyz,
            r_moved,
            None,
            np.asarray(rt.diameter_m)[refs],
            sigma,
            rng,
            extra[1],
        )
        per.append(
            (
                mc,
                (n, sigma * np.sqrt(n)),
                (du, sig, flags, floor[0]),
                (r_du, r_sig, r_flags, floor[1]),
            )
        )
    weather, jitter2 = _turbulence(air, scatter)
    rows, cams, offsets = [], [], {}
    for mc, group, (du, sig, flags, fl), (r_du, r_sig, r_flags, r_fl) in per:
        # Each reading's marginal sigma holds its jitter (estimated per group of one
        # exposure count and white noise); its correlation between sight lines is the
        # solve's (weather["turbulence_offset_px"]).
        t2 = jitter2.get(group, 0.0)
        r, c, off = camera_readings(
            tel,
            mc,
            du,
            np.sqrt(sig**2 + t2 + np.square(fl)),
            flags,
            reference_offsets_px=r_du,
            reference_sigma_px=np.sqrt(r_sig**2 + t2 + np.square(r_fl)),
            reference_flags=r_flags,
            method=method,
            fit_translation=fit_translation,
        )
        rows.extend(r)
        cams.append(c)
        offsets[mc.id] = off
    t1 = time.perf_counter()
    rows, three_d = cross_check(tel, rows, offsets)
    timings = {"simulate_s": t1 - t0, "cross_check_s": time.perf_counter() - t1}
    return EpochTargets(tuple(rows), tuple(cams), three_d, timings, {}, weather)
