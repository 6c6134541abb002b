"""Reference renewal: a new reference epoch tied to the old one, the absolute state carried.

The hub cameras measure change since a reference epoch, and a reference map (from
holography or a survey) gives the absolute state at that epoch. When targets are
cleaned or replaced, or a camera is serviced, a new reference epoch NEW is taken, close
in time and elevation to the old one OLD: the *tie*. The state at NEW is the state at
OLD plus the change from OLD to NEW that the unchanged targets and cameras measure:

``map_NEW = best_fit_removed(map_OLD + change(OLD -> NEW))``,
``sigma_NEW = sqrt(best_fit_removed(sigma_OLD)^2 + sigma_tie^2)``

per actuator, where the change is the image-space solve of
:func:`dishsurf.pipeline.measure_epoch` over the tie's readings (so the same best-fit
paraboloid is removed that every later measurement removes), and the old map's sigma
goes through that best fit as ``measure --reference-map`` takes it
(``reference_map_sigma_m``): the part of the old map's error that the paraboloid
takes up is not in the carried map, and the fit spreads some of it to the actuators
around it. What changed between the
two epochs for another reason must not be read as surface change, and is left out of
the tie (:func:`screen_tie`):

* **replaced or cleaned targets**: named by the caller, or found because their image
  changed in flux or shape (GLINT / OCCLUDED,
  :mod:`dishsurf.photogrammetry.integrity`), or because their reading jumps away from
  their neighbours' by more than :data:`JUMP_SIGMA` (and :data:`JUMP_MIN_M`): over a
  tie the surface moves smoothly and little, a new target glued a millimetre off does
  not;
* **serviced cameras**: named by the caller, or found because the drift fitted to
  their reference targets is far beyond any drift between two epochs
  (:data:`SERVICE_ROTATION_ARCSEC`, :data:`SERVICE_SCALE_PPM`,
  :data:`SERVICE_TRANSLATION_UM`), or because its readings are off the other cameras'
  nearest ones by a median :data:`CAMERA_MEDIAN_SIGMA` (a shift its references
  cannot see): a camera taken off its mount and put back. The drift model would absorb
  a pure turn, but not such a shift, so all of the camera's readings are left out; the
  surface it saw is carried by the solve's modes and motion prior, with the sigma that
  goes with that.

Later epochs are then measured against NEW with the new map: a replaced target's new
position and a serviced camera's new pose are what NEW images, so they are not change.

Examples
--------
>>> check_tie({"elevation_deg": 50.0, "time_utc": "2026-01-01T10:00:00"},
...           {"elevation_deg": 50.4, "time_utc": "2026-01-01T11:00:00"})
(0.4, 1.0)
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from datetime import datetime

import numpy as np

from dishsurf.errors import InputError
from dishsurf.pipeline import USABLE_FLAGS, measure_epoch

__all__ = [
    "CAMERA_MEDIAN_SIGMA",
    "JUMP_MIN_M",
    "JUMP_SIGMA",
    "MAX_ELEVATION_DIFFERENCE_DEG",
    "SERVICE_ROTATION_ARCSEC",
    "SERVICE_SCALE_PPM",
    "SERVICE_TRANSLATION_UM",
    "Renewal",
    "TieScreen",
    "check_changed",
    "check_tie",
    "renew_reference",
    "screen_tie",
]

# The tie must be taken this close in elevation to the old reference: gravity changes
# the surface by ~0.01 mm per degree near the rigging elevation on qtt-sized dishes,
# and the tie should measure small change (its error grows with what it measures).
MAX_ELEVATION_DIFFERENCE_DEG = 1.0
# A reading this many sigma (its own and its neighbours' spread) off its neighbours'...
JUMP_SIGMA = 5.0
# ... and at least this far off (m) is a target that moved by itself: replaced.
JUMP_MIN_M = 0.05e-3
# Neighbours a target's reading is compared with.
_NEIGHBOURS = 6
# Camera drift between two epochs is arcseconds and ppm (DESIGN.md s4; the thermal
# mount shift microns, drift.py); a fitted drift beyond these is a camera re-mounted.
SERVICE_ROTATION_ARCSEC = 30.0
SERVICE_SCALE_PPM = 200.0
SERVICE_TRANSLATION_UM = 50.0
# A camera whose readings are off the other cameras' nearest by a median of this many
# sigmas (0.67 for noise), with at least this many readings, moved: no surface change
# over a tie is that local.
CAMERA_MEDIAN_SIGMA = 2.0
_MIN_CAMERA_READINGS = 3
# Flags of a reading whose image changed in flux or shape.
_IMAGE_CHANGED = frozenset({"glint", "occluded"})


def check_tie(old_meta, new_meta, *, max_elevation_deg=MAX_ELEVATION_DIFFERENCE_DEG):
    """Refuse a tie whose epochs are not close enough in elevation, or out of order.

    Parameters
    ----------
    old_meta, new_meta : dict
        The two reference epochs' ``epoch.json`` (``elevation_deg``, ``time_utc``).
    max_elevation_deg : float, deg
        Largest elevation difference accepted.

    Returns
    -------
    tuple
        ``(elevation difference, deg; time difference, hours or NaN when a time is
        missing)``.

    Raises
    ------
    InputError
        An elevation missing or beyond the bound, or NEW taken before OLD.
    """
    try:
        el_old, el_new = float(old_meta["elevation_deg"]), float(new_meta["elevation_deg"])
    except (KeyError, TypeError, ValueError):
        raise InputError(
            "the tie's epochs must both record elevation_deg, expected a number in each epoch.json"
        ) from None
    d_el = abs(el_new - el_old)
    if not d_el <= max_elevation_deg:
        raise InputError(
            f"the new reference was taken at {el_new:g} deg elevation, the old one at "
            f"{el_old:g} deg: {d_el:g} deg apart, expected at most {max_elevation_deg:g} deg "
            "for a tie"
        )
    try:
        hours = (
            datetime.fromisoformat(new_meta["time_utc"])
            - datetime.fromisoformat(old_meta["time_utc"])
        ).total_seconds() / 3600.0
    except (KeyError, TypeError, ValueError):
        hours = float("nan")
    if hours < 0:
        raise InputError(
            f"the new reference ({new_meta['time_utc']}) was taken before the old one "
            f"({old_meta['time_utc']}): give the old reference first"
        )
    return round(d_el, 9), hours


@dataclass(frozen=True)
class TieScreen:
    """What :func:`screen_tie` left out of a tie.

    Attributes
    ----------
    targets : EpochTargets
        The tie's readings, those left out flagged ``replaced`` or ``serviced``.
    replaced : tuple of (str, str)
        ``(target id, reason)``: ``"given"``, ``"flux or shape changed"`` or
        ``"jumped X mm from its neighbours (Z sigma)"``.
    serviced : tuple of (str, str)
        ``(camera id, reason)``: ``"given"`` or ``"pose moved: ..."``.
    """

    targets: object
    replaced: tuple
    serviced: tuple


def _check_ids(given, known, what, option):
    unknown = sorted(set(given) - set(known))
    if unknown:
        raise InputError(
            f"{option} {unknown[0]}: no such {what} in the telescope "
            f"(expected one of {', '.join(sorted(known)[:3])}, ...)"
        )


def check_changed(tel, *, replaced=(), serviced=()):
    """Refuse target and camera ids the telescope does not have.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description.
    replaced, serviced : iterable of str
        Target ids and camera ids (as ``--replaced-target`` and ``--serviced-camera``).

    Raises
    ------
    InputError
        Naming the first unknown id.
    """
    _check_ids(replaced, tel.target_table.ids, "target", "--replaced-target")
    _check_ids(serviced, [mc.id for mc in tel.cameras_mounted], "camera", "--serviced-camera")


def _moved_pose(cam):
    """Why a camera's fitted drift says its pose changed, or ''."""
    if not cam.ok or cam.reason:
        return ""
    rot = float(np.linalg.norm(cam.drift_rot_arcsec))
    shift = float(np.linalg.norm(cam.drift_translation_um)) if cam.translation_fitted else 0.0
    if rot > SERVICE_ROTATION_ARCSEC:
        return f"pose moved: turned {rot:.0f} arcsec since the old reference"
    if abs(cam.drift_scale_ppm) > SERVICE_SCALE_PPM:
        return f"pose moved: image scale changed {cam.drift_scale_ppm:+.0f} ppm"
    if shift > SERVICE_TRANSLATION_UM:
        return f"pose moved: shifted {shift:.0f} um"
    return ""


def _flag(rows, keep, flag):
    return [r if keep(r) else replace(r, flags=(*r.flags, flag)) for r in rows]


def _against_neighbours(q_xyz, q_dn, q_sig, p_xyz, p_dn, p_sig, *, same=False):
    """Each query reading minus the median of its nearest pool readings, and its z.

    The variance of the neighbours' median: its noise (pi/2 sigma^2 / n for a median)
    and what their spread (median absolute deviation) holds beyond their noise: the
    surface's change over the spacing, or a replaced neighbour. ``same``: the query is
    the pool (a point is not its own neighbour).
    """
    d2 = np.sum((q_xyz[:, None, :] - p_xyz[None, :, :]) ** 2, axis=2)
    if same:
        np.fill_diagonal(d2, np.inf)
    near = np.argsort(d2, axis=1)[:, :_NEIGHBOURS]
    local = np.median(p_dn[near], axis=1)
    noise2 = np.mean(p_sig[near] ** 2, axis=1)
    spread2 = (1.4826 * np.median(np.abs(p_dn[near] - local[:, None]), axis=1)) ** 2
    local2 = 0.5 * np.pi * noise2 / _NEIGHBOURS + np.clip(spread2 - noise2, 0.0, None)
    off = q_dn - local
    return off, off / np.sqrt(q_sig**2 + local2)


def _means(tel, rows):
    """Per target of usable rows: ids, positions, mean reading and its sigma."""
    by = {}
    for r in rows:
        if set(r.flags) <= USABLE_FLAGS and np.isfinite(r.dn_m):
            by.setdefault(r.id, []).append(r)
    ids = list(by)
    tt = tel.target_table
    xyz = tt.xyz_m[[tt.index(i) for i in ids]].reshape(-1, 3)
    dn = np.array([np.mean([r.dn_m for r in by[i]]) for i in ids])
    # The mean of a target's readings (independent cameras) and its sigma.
    sig = np.array([np.sqrt(np.sum([r.sigma_m**2 for r in by[i]])) / len(by[i]) for i in ids])
    return ids, xyz, dn, sig


def _jumps(tel, rows):
    """Target id -> reason, for targets whose reading jumps from its neighbours'."""
    ids, xyz, dn, sig = _means(tel, rows)
    if len(ids) <= _NEIGHBOURS:
        return {}
    off, z = _against_neighbours(xyz, dn, sig, xyz, dn, sig, same=True)
    out = {}
    for k in np.flatnonzero((np.abs(z) > JUMP_SIGMA) & (np.abs(off) > JUMP_MIN_M)):
        out[ids[k]] = f"jumped {off[k] * 1e3:+.3f} mm from its neighbours ({z[k]:+.0f} sigma)"
    return out


def _moved_together(tel, rows):
    """Camera id -> reason, for cameras whose readings all left the other cameras'.

    A shift the drift fit cannot see leaves readings off by the same pattern over the
    whole camera; each reading is compared with the other cameras' nearest readings,
    and a camera whose readings are off by a median :data:`CAMERA_MEDIAN_SIGMA` (the
    median: a replaced target or two do not move it) is taken as serviced.
    """
    tt = tel.target_table
    out = {}
    usable = [r for r in rows if set(r.flags) <= USABLE_FLAGS and np.isfinite(r.dn_m)]
    for cam in sorted({r.camera for r in usable}):
        own = [r for r in usable if r.camera == cam]
        ids, xyz, dn, sig = _means(tel, [r for r in usable if r.camera != cam])
        if len(own) < _MIN_CAMERA_READINGS or len(ids) <= _NEIGHBOURS:
            continue
        q_xyz = tt.xyz_m[[tt.index(r.id) for r in own]]
        q_dn = np.array([r.dn_m for r in own])
        q_sig = np.array([r.sigma_m for r in own])
        off, z = _against_neighbours(q_xyz, q_dn, q_sig, xyz, dn, sig)
        med_z, med_off = np.median(np.abs(z)), np.median(np.abs(off))
        if med_z > CAMERA_MEDIAN_SIGMA and med_off > JUMP_MIN_M:
            out[cam] = (
                f"pose moved: its readings are off the other cameras' by a median "
                f"{med_off * 1e3:.3f} mm ({med_z:.1f} sigma)"
            )
    return out


def screen_tie(tel, targets, *, replaced=(), serviced=()):
    """Leave the replaced targets and the serviced cameras out of a tie's readings.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description.
    targets : EpochTargets
        The readings of the new reference against the old one.
    replaced : iterable of str
        Target ids known to be replaced or cleaned.
    serviced : iterable of str
        Camera ids known to be serviced.

    Returns
    -------
    TieScreen
        Given and detected ones, with their reasons (module docstring).

    Raises
    ------
    InputError
        An unknown target or camera id, or no reading left to tie the epochs with.
    """
    replaced, serviced = list(replaced), list(serviced)
    check_changed(tel, replaced=replaced, serviced=serviced)
    cams = {c: "given" for c in serviced}
    for cam in targets.cameras:
        why = _moved_pose(cam)
        if why and cam.id not in cams:
            cams[cam.id] = why
    rows = _flag(targets.rows, lambda r: r.camera not in cams, "serviced")
    gone = {t: "given" for t in replaced}
    for r in rows:
        if r.id not in gone and "serviced" not in r.flags and set(r.flags) & _IMAGE_CHANGED:
            gone[r.id] = "flux or shape changed"
    rows = _flag(rows, lambda r: r.id not in gone, "replaced")
    # Cameras before targets: a moved camera's readings would be taken for jumps, and
    # its readings are neighbours of the others'.
    moved = _moved_together(tel, rows)
    cams.update(moved)
    rows = _flag(rows, lambda r: r.camera not in moved, "serviced")
    for tid, why in _jumps(tel, rows).items():
        gone.setdefault(tid, why)
    rows = _flag(rows, lambda r: r.id not in gone or "replaced" in r.flags, "replaced")
    if not any(set(r.flags) <= USABLE_FLAGS for r in rows):
        raise InputError(
            "the two reference epochs have no common target left (every reading is flagged, "
            "replaced or of a serviced camera): nothing ties them, expected unchanged targets"
        )
    return TieScreen(
        replace(targets, rows=tuple(rows)),
        tuple(sorted(gone.items())),
        tuple(sorted(cams.items())),
    )


@dataclass(frozen=True)
class Renewal:
    """The absolute state carried from an old reference epoch to a new one; SI units.

    Attributes
    ----------
    deviation_m : (A,) ndarray
        Normal deviation at each actuator at the new reference, after the best-fit
        paraboloid (what ``--reference-map`` reads).
    sigma_m : (A,) ndarray
        Its 1-sigma: the old map's and the tie's in quadrature.
    tie_sigma_m : (A,) ndarray
        The tie's share (the solve's, inflated by its misfit).
    old_sigma_m : (A,) ndarray
        The old map's share, after the same best fit as the deviations
        (:func:`~dishsurf.pipeline.measure_epoch` ``reference_map_sigma_m``; zero
        without a stated one).
    screen : TieScreen
    measurement : EpochMeasurement
        The tie measured (new reference against the old, the old map added).
    """

    deviation_m: np.ndarray
    sigma_m: np.ndarray
    tie_sigma_m: np.ndarray
    old_sigma_m: np.ndarray
    screen: TieScreen
    measurement: object

    def summary(self):
        """The tie's figures for a lineage record (mm, plain types)."""
        m = self.measurement
        resid = np.asarray(m.solution.residuals_px, dtype=float)
        return {
            "n_readings_used": int(m.n_used),
            "n_readings_left_out": int(m.n_flagged),
            "replaced_targets": [{"id": i, "reason": w} for i, w in self.screen.replaced],
            "serviced_cameras": [{"id": i, "reason": w} for i, w in self.screen.serviced],
            "tie_reduced_chi2": float(m.solution.reduced_chi2),
            "tie_residual_rms_px": float(np.sqrt(np.mean(resid**2))) if resid.size else None,
            "tie_sigma_rms_mm": float(np.sqrt(np.mean(self.tie_sigma_m**2)) * 1e3),
            "old_sigma_rms_mm": float(np.sqrt(np.mean(self.old_sigma_m**2)) * 1e3),
            "sigma_rms_mm": float(np.sqrt(np.mean(self.sigma_m**2)) * 1e3),
            "change_before_best_fit_rms_mm": float(
                np.sqrt(np.mean(m.solution.normal(m.actuator_xyz_m) ** 2))
            )
            * 1e3,
        }


def renew_reference(
    tel,
    targets,
    *,
    old_map_m=None,
    old_sigma_m=None,
    replaced=(),
    serviced=(),
    **measure_options,
):
    """Carry the absolute state at an old reference epoch to a new one over their tie.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description both epochs were taken with.
    targets : EpochTargets
        The new reference's readings against the old one
        (:func:`~dishsurf.photogrammetry.epoch.target_displacements`).
    old_map_m, old_sigma_m : (A,) array_like, m, optional
        The absolute state at the old reference and its 1-sigma per actuator, taken
        as independent between actuators (default: a perfect surface, known exactly;
        a sigma without a map: a perfect surface known to that sigma).
    replaced, serviced : iterable of str
        Target and camera ids known to have changed (:func:`screen_tie` finds others).
    **measure_options
        Passed to :func:`~dishsurf.pipeline.measure_epoch` (``zernike_order``,
        ``motion_prior``, ``structure``, ...), as a later measurement would take them.

    Returns
    -------
    Renewal

    Raises
    ------
    InputError
        See :func:`screen_tie`; a map or sigma of the wrong length or a negative sigma;
        ``structure_prior`` asked for.
    """
    n_act = len(tel.layout.actuators)
    if old_sigma_m is not None:
        old_sigma = np.asarray(old_sigma_m, float)
        if old_sigma.shape != (n_act,) or not np.all(old_sigma >= 0):
            raise InputError(
                f"the old map's sigma must give {n_act} values >= 0, got shape {old_sigma.shape}"
            )
        if old_map_m is None:
            old_map_m = np.zeros(n_act)
    if measure_options.get("structure_prior"):
        raise InputError(
            "structure_prior needs the epochs' observing conditions, which a renewal from "
            "readings does not have: expected structure_prior=False"
        )
    screen = screen_tie(tel, targets, replaced=replaced, serviced=serviced)
    # The old map's sigma through the solve's own path, so that the same best fit is
    # removed from it as from the map (its share after the fit is sigma_reference_map_m).
    m = measure_epoch(
        tel,
        None,
        None,
        targets=screen.targets,
        reference_map=old_map_m,
        reference_map_sigma_m=old_sigma_m,
        **measure_options,
    )
    sigma = np.asarray(m.sigma_m, dtype=float)
    tie = sigma if m.sigma_change_m is None else np.asarray(m.sigma_change_m, dtype=float)
    old = m.sigma_reference_map_m
    return Renewal(
        np.asarray(m.deviation_m, dtype=float),
        sigma,
        tie,
        np.zeros(n_act) if old is None else np.asarray(old, dtype=float),
        screen,
        m,
    )
