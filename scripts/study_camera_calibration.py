"""Study: camera calibration from a survey, against synthetic truth (docs/calibration.md).

Over ``--draws`` survey draws of every camera of a telescope
(:func:`dishsurf.simulate.survey.calibration_scenario`: as-built cameras ~5 mm and
~2 mrad off design; a laser-tracker survey with 10 ppm scale, 0.5 mm target-centre
eccentricity, 50 um noise and 2 % blunders of 10 mm; image positions with 0.05 px
centroid noise, no rendering), the dish frame is realised from the survey
(:func:`dishsurf.surface.datum.realise_datum`) and every camera calibrated
(:func:`dishsurf.camera.calibration.calibrate_camera`). One JSON object on stdout:

* ``pose``: the share of cameras whose pose error passes chi-square(6) at p > 0.001
  with the reported covariance, the mean squared Mahalanobis distance (6 when honest),
  and the median 1-sigma of rotation (urad) and centre (mm); ``without_datum_share``
  and ``without_survey_covariance`` the same with those parts of the model left out;
* ``blunders``: surveyed, named (by the datum or a camera), missed, falsely named;
* ``lens`` (with ``--lens``): one draw with every true lens 0.5 % longer in focal
  length and with radial distortion worth 1 % of scale at the long edge, the
  intrinsics calibrated too: the normal-reading bias of a known 2 mm displacement
  (:func:`dishsurf.photogrammetry.displacement.read_normal`) with the designed and
  the calibrated camera, and the focal length's error over its sigma.

Usage (from the repository root; ``--draws 10 --lens`` took 10 minutes on the shared
two-core machine under load)::

    .venv/bin/python scripts/study_camera_calibration.py --draws 10 --lens
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from scipy.stats import chi2

from dishsurf.camera.calibration import calibrate_camera, pose_error
from dishsurf.photogrammetry.displacement import read_normal
from dishsurf.simulate.survey import calibration_scenario
from dishsurf.surface.datum import realise_datum
from dishsurf.telescope import load_telescope

CENTROID_PX = 0.05
SCALE_SIGMA = 1e-5


def _azimuth_points(tel, ids):
    """The rim targets of every eighth line that were surveyed, at their design azimuths."""
    tt = tel.target_table
    rim = tt.radius_m >= tt.radius_m.max() - 1e-9
    picks = np.flatnonzero(rim & (tt.line % 8 == 0))
    return {tt.ids[i]: float(tt.azimuth_rad[i]) for i in picks if tt.ids[i] in set(ids)}


def _frame(tel, scenario):
    survey = scenario.draw.survey
    dish = [k for k in survey.ids if k in set(tel.target_table.ids)]
    datum = realise_datum(
        survey, dish_ids=dish, azimuth=_azimuth_points(tel, survey.ids), scale_sigma=SCALE_SIGMA
    )
    xyz, cov = datum.survey_in_dish(survey)
    return survey, datum, xyz, cov


def _pose_draw(tel, seed, units):
    """Squared Mahalanobis distances (3 models) and blunder counts of one draw."""
    scenario = calibration_scenario(
        tel, units=units, rng=np.random.default_rng(seed), scale_sigma=SCALE_SIGMA
    )
    survey, datum, xyz, cov = _frame(tel, scenario)
    d2 = {"full": [], "without_datum_share": [], "without_survey_covariance": []}
    sig_rot, sig_c = [], []
    named = set(datum.rejected_ids)
    for v in scenario.views:
        r = survey.index(v.ids)
        args = (v.mounted.camera, v.ids, v.uv_px, CENTROID_PX, xyz[r])
        for key, c, dat in (
            ("full", cov[r], datum),
            ("without_datum_share", cov[r], None),
            ("without_survey_covariance", np.zeros_like(cov[r]), datum),
        ):
            cal = calibrate_camera(*args, c, datum=dat)
            e = pose_error(cal.camera.pose, v.true.pose)
            d2[key].append(float(e @ np.linalg.solve(cal.pose_covariance, e)))
            if key == "full":
                named |= set(cal.blunder_ids)
                s = cal.sigmas
                sig_rot.append(np.linalg.norm(s[:3]) / np.sqrt(3))
                sig_c.append(np.linalg.norm(s[3:6]) / np.sqrt(3))
    truth = set(scenario.draw.blunder_ids)
    blunders = {
        "surveyed": len(truth),
        "named": len(named & truth),
        "missed": len(truth - named),
        "falsely_named": len(named - truth),
    }
    return d2, sig_rot, sig_c, blunders


def _pose_study(tel, draws):
    units = range(1, tel.units.count + 1)
    d2 = {}
    rot, cen = [], []
    counts = {"surveyed": 0, "named": 0, "missed": 0, "falsely_named": 0}
    for seed in range(draws):
        one, r, c, b = _pose_draw(tel, seed, units)
        for k, v in one.items():
            d2.setdefault(k, []).extend(v)
        rot += r
        cen += c
        counts = {k: counts[k] + b[k] for k in counts}

    def summary(v):
        v = np.array(v)
        return {
            "cameras": int(v.size),
            "share_passing_p_0.001": float(np.mean(chi2.sf(v, 6) > 1e-3)),
            "mean_d2": float(v.mean()),
        }

    pose = summary(d2["full"])
    pose["median_sigma_rotation_urad"] = float(np.median(rot) * 1e6)
    pose["median_sigma_centre_mm"] = float(np.median(cen) * 1e3)
    pose["without_datum_share"] = summary(d2["without_datum_share"])
    pose["without_survey_covariance"] = summary(d2["without_survey_covariance"])
    return pose, counts


def _lens_study(tel, seed=1000):
    scenario = calibration_scenario(
        tel,
        units=range(1, tel.units.count + 1),
        rng=np.random.default_rng(seed),
        lens=(1.005, 0.01),
        blunder_rate=0.0,
        scale_sigma=SCALE_SIGMA,
    )
    survey, datum, xyz, cov = _frame(tel, scenario)
    tt = tel.target_table
    s = 2e-3
    design, calibrated, f_err = [], [], []
    for v in scenario.views:
        r = survey.index(v.ids)
        cal = calibrate_camera(
            v.mounted.camera,
            v.ids,
            v.uv_px,
            CENTROID_PX,
            xyz[r],
            cov[r],
            intrinsics=True,
            datum=datum,
        )
        rows = [tt.index(k) for k in v.ids if k in set(tt.ids)]
        p, n = tt.xyz_m[rows], tt.normals[rows]
        off = v.true.project(p + s * n) - v.true.project(p)
        sig = np.full_like(off, CENTROID_PX)
        design += list(read_normal(v.mounted.camera, p, n, off, sig).dn_m / s - 1)
        calibrated += list(read_normal(cal.camera, p, n, off, sig).dn_m / s - 1)
        k = cal.parameter_names.index("focal_length_m")
        f_err.append(
            (cal.camera.intrinsics.focal_length_m - v.true.intrinsics.focal_length_m)
            / cal.sigmas[k]
        )
    design, calibrated = np.array(design) * 100, np.array(calibrated) * 100
    return {
        "cameras": len(scenario.views),
        "readings": int(design.size),
        "design_bias_percent": {
            "mean": float(design.mean()),
            "min": float(design.min()),
            "max": float(design.max()),
        },
        "calibrated_bias_percent": {
            "mean": float(calibrated.mean()),
            "rms": float(np.sqrt(np.mean(calibrated**2))),
            "max_abs": float(np.abs(calibrated).max()),
        },
        "focal_error_over_sigma_rms": float(np.sqrt(np.mean(np.square(f_err)))),
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--telescope", default="qtt-stereo", help="preset or file (qtt-stereo)")
    parser.add_argument("--draws", type=int, default=10, help="survey draws (10)")
    parser.add_argument("--lens", action="store_true", help="also the lens study (off)")
    args = parser.parse_args(argv)
    tel = load_telescope(args.telescope)
    t0 = time.perf_counter()
    pose, blunders = _pose_study(tel, args.draws)
    out = {"telescope": tel.name, "draws": args.draws, "pose": pose, "blunders": blunders}
    if args.lens:
        out["lens"] = _lens_study(tel)
    out["seconds"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
