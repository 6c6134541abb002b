"""Calibrate a telescope's cameras from a reference epoch and a survey of its targets.

The step behind ``dishsurf calibrate``: for each camera of the description,

1. find its targets and references in the reference epoch with the pose uncertain
   (:func:`dishsurf.photogrammetry.find.find_targets`: the designed images may be tens
   of pixels off) and measure the matched blobs' centroids and sigmas;
2. take the surveyed points among them, in the dish frame the survey realises
   (:func:`dishsurf.surface.datum.realise_datum`: the best-fit paraboloid of the
   surveyed dish targets for axis and vertex, named points for the azimuth), with
   the survey's covariances;
3. resect the camera against them (:func:`dishsurf.camera.calibration.calibrate_camera`:
   pose, optionally focal length, principal point and k1, k2; blunders named and
   left out), the datum's error in the pose covariance.

A camera without enough matched surveyed points is not calibrated: it keeps its
design and the report says why. Nothing is written here: the caller writes the
description back (:func:`dishsurf.io.telescope_toml.calibrated_dict`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dishsurf.camera.calibration import calibrate_camera
from dishsurf.errors import InputError
from dishsurf.photogrammetry.centroid import measure_targets, remeasure_targets
from dishsurf.photogrammetry.epoch import _found, _image_px, _noise, _window_px
from dishsurf.photogrammetry.frames import MeanFrames
from dishsurf.surface.datum import realise_datum

__all__ = ["CameraOutcome", "SurveyCalibration", "calibrate_from_survey", "default_azimuths"]

# Fewer matched surveyed points than this and a camera is left as designed: a pose is
# six numbers, the intrinsics five more, and a blunder must be detectable.
MIN_POINTS_POSE = 8
MIN_POINTS_LENS = 14


@dataclass(frozen=True)
class CameraOutcome:
    """One camera's result.

    Attributes
    ----------
    id : str
    fit : dishsurf.camera.calibration.CameraFit or None
        None when the camera was not calibrated.
    n_found, n_points : int
        Targets and references matched in the reference epoch; of them, surveyed.
    reason : str
        Why it was not calibrated ("" when it was).
    unmatched : tuple of (str, str)
        Ids the search could not match, with the reason.
    """

    id: str
    fit: object
    n_found: int
    n_points: int
    reason: str = ""
    unmatched: tuple = ()

    def summary(self):
        """A JSON-ready dict (units in the keys)."""
        doc = {
            "id": self.id,
            "calibrated": self.fit is not None,
            "n_found": self.n_found,
            "n_surveyed_points": self.n_points,
            "unmatched": [list(u) for u in self.unmatched],
        }
        if self.fit is None:
            doc["reason"] = self.reason
            return doc
        f = self.fit
        s = f.sigmas
        doc.update(
            converged=f.converged,
            blunders=list(f.blunder_ids),
            reduced_chi2=f.reduced_chi2,
            rotation_sigma_urad=(s[:3] * 1e6).tolist(),
            centre_sigma_mm=(s[3:6] * 1e3).tolist(),
            residual_rms_px=float(np.sqrt(np.mean(f.residuals_px[f.used] ** 2))),
        )
        if len(s) > 6:
            doc["focal_length_px"] = float(f.camera.intrinsics.fx_px)
            doc["focal_length_sigma_px"] = float(s[6])
        return doc


@dataclass(frozen=True)
class SurveyCalibration:
    """Every camera's outcome, the datum, and the surveyed points in the dish frame."""

    datum: object
    cameras: tuple
    ids: tuple
    xyz_m: np.ndarray
    sigma_m: np.ndarray

    @property
    def calibrated(self):
        """The outcomes with a fit."""
        return tuple(c for c in self.cameras if c.fit is not None)

    @property
    def blunder_ids(self):
        """Points named as blunders by the datum or by any camera's fit."""
        out = list(self.datum.rejected_ids)
        for c in self.calibrated:
            out += [b for b in c.fit.blunder_ids if b not in out]
        return tuple(out)


def default_azimuths(tel, survey_ids):
    """Design azimuths of the surveyed targets on the outermost radius, rad.

    The datum's rotation about the axis: those targets were set at these azimuths (the
    rim is where an azimuth is best defined).

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description.
    survey_ids : sequence of str
        The survey's ids.

    Returns
    -------
    dict
        Id -> azimuth, rad.
    """
    tt = tel.target_table
    index = {k: i for i, k in enumerate(tt.ids)}
    rows = [index[k] for k in survey_ids if k in index]
    if not rows:
        raise InputError("the survey has no dish targets, expected targets of the description")
    r = tt.radius_m[rows]
    outer = [i for i in rows if tt.radius_m[i] >= r.max() - 1e-6]
    return {tt.ids[i]: float(tt.azimuth_rad[i]) for i in outer}


def _points(tel, mc):
    tt, rt = tel.target_table, tel.reference_table
    refs = tel.references_seen(mc)
    ids = [tt.ids[i] for i in mc.targets] + [rt.ids[j] for j in refs]
    xyz = np.vstack([tt.xyz_m[mc.targets], rt.xyz_m[refs]])
    n_t = len(mc.targets)
    sizes = np.concatenate(
        [
            _image_px(tel, mc, xyz[:n_t], tel.targets.diameter_m),
            _image_px(tel, mc, xyz[n_t:], rt.diameter_m[refs]),
        ]
    )
    return ids, xyz, sizes, _window_px(tel, mc, mc.targets, xyz[:n_t], sizes_px=sizes[n_t:])


def _camera(tel, mc, source, index, xyz_dish, cov_dish, datum, *, intrinsics, pose_deg, centre_m):
    ids, xyz, sizes, window = _points(tel, mc)
    opts = {
        "saturation_dn": min(65535.0, mc.spec.full_well_e / mc.spec.gain_e_per_dn),
        "gain_e_per_dn": mc.spec.gain_e_per_dn,
        "read_noise_e": mc.spec.read_noise_e,
    }
    mean = MeanFrames(mc.id, source)
    noise = {"window_px": window, **_noise(opts, source.n_exposures)}
    # As the reference step of measure: the designed windows first, searched only
    # when they do not hold every target.
    designed_uv = mc.camera.project(xyz)
    designed = measure_targets(mean, designed_uv, **noise)
    uv, flags, unmatched, _ = _found(tel, mc, source, xyz, sizes, designed, pose_deg, centre_m)
    got = remeasure_targets(mean, designed, designed_uv, uv, **noise)
    ok = (flags == 0) & (np.asarray(got.flags) == 0)
    uv_px = np.column_stack([got.u_px, got.v_px])
    sig = np.column_stack([got.sigma_u_px, got.sigma_v_px])
    ok &= np.isfinite(uv_px).all(axis=1) & np.isfinite(sig).all(axis=1)
    rows = [k for k in range(len(ids)) if ok[k] and ids[k] in index]
    need = MIN_POINTS_LENS if intrinsics else MIN_POINTS_POSE
    if len(rows) < need:
        reason = (
            f"{len(rows)} matched surveyed points, expected >= {need} "
            f"({'pose and lens' if intrinsics else 'pose'})"
        )
        return CameraOutcome(mc.id, None, int(ok.sum()), len(rows), reason, unmatched)
    s = [index[ids[k]] for k in rows]
    fit = calibrate_camera(
        mc.camera,
        [ids[k] for k in rows],
        uv_px[rows],
        sig[rows],
        xyz_dish[s],
        cov_dish[s],
        intrinsics=intrinsics,
        datum=datum,
    )
    return CameraOutcome(mc.id, fit, int(ok.sum()), len(rows), "", unmatched)


def calibrate_from_survey(
    tel,
    sources,
    survey,
    *,
    azimuth=None,
    intrinsics=False,
    scale_sigma=1e-5,
    pose_uncertainty_deg=0.2,
    centre_uncertainty_m=0.01,
    progress=None,
):
    """Calibrate every camera that has frames in the reference epoch.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description (its design: the search's start).
    sources : dict
        Camera id -> FrameSource of the reference epoch.
    survey : dishsurf.io.survey.Survey
        The surveyed targets and references, instrument frame.
    azimuth : dict, optional
        Id -> azimuth (rad) of the points that fix the rotation about the axis;
        :func:`default_azimuths` without it.
    intrinsics : bool
        Also fit focal length, principal point and k1, k2.
    scale_sigma : float
        1-sigma relative scale error of the survey instrument.
    pose_uncertainty_deg : float, deg
        The largest pointing error of a camera the search covers.
    centre_uncertainty_m : float, m
        The largest error of a camera's optical centre it covers.
    progress : callable, optional
        Called with ``(done, total)`` after each camera.

    Returns
    -------
    SurveyCalibration

    Raises
    ------
    InputError
        The datum is undetermined or does not fit the survey (one line).
    """
    tt = set(tel.target_table.ids)
    dish = [k for k in survey.ids if k in tt]
    datum = realise_datum(
        survey,
        dish_ids=dish,
        azimuth=azimuth or default_azimuths(tel, survey.ids),
        scale_sigma=scale_sigma,
    )
    xyz, cov = datum.survey_in_dish(survey)
    index = {k: i for i, k in enumerate(survey.ids)}
    outcomes = []
    mounted = [mc for mc in tel.cameras_mounted if mc.id in sources]
    for n, mc in enumerate(mounted, 1):
        outcomes.append(
            _camera(
                tel,
                mc,
                sources[mc.id],
                index,
                xyz,
                cov,
                datum,
                intrinsics=intrinsics,
                pose_deg=pose_uncertainty_deg,
                centre_m=centre_uncertainty_m,
            )
        )
        if progress is not None:
            progress(n, len(mounted))
    sigma = np.sqrt(np.trace(cov, axis1=1, axis2=2) / 3.0)
    return SurveyCalibration(datum, tuple(outcomes), tuple(survey.ids), xyz, sigma)
