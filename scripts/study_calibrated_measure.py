"""Study: designed against calibrated cameras, end to end, at the actuators.

Every camera of the telescope stands 0.1 deg and 5 mm off its description (a random
axis and direction per camera). A reference epoch and a deformed one are rendered with
those as-built cameras (the second with the camera drifts of
:func:`dishsurf.simulate.scenarios.random_drift`); a laser-tracker survey of the
targets and references is drawn (10 ppm scale, 0.5 mm eccentricity, 50 um noise, two
blunders of 10 mm). The epoch is then measured three ways, with the same frames:

* ``designed``: the description as drawn, the reference epoch searched with the pose
  uncertain (the default of ``dishsurf targets`` / ``measure``);
* ``calibrated``: the description written by the survey calibration
  (:func:`dishsurf.photogrammetry.survey_calibration.calibrate_from_survey`, as
  ``dishsurf calibrate`` does), then the same measurement;
* ``as_built``: the description given the true cameras (the floor: what a perfect
  calibration would give).

The truth is a scenario of :mod:`dishsurf.design.accuracy` (another structure seed than
the solve's, shape errors the modes do not hold). Printed per draw and summarised: the
RMS error at the actuators after the best fit, mm, and RMS(error / sigma).

Usage (from the repository root)::

    .venv/bin/python scripts/study_calibrated_measure.py [--telescope qtt-stereo]
        [--scenario 1] [--draws 3] [--exposures 4]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from dishsurf.camera.model import Camera, Pose
from dishsurf.design.accuracy import SCENARIOS, scenario_truth_of
from dishsurf.io.epoch import epoch_in_memory
from dishsurf.io.survey import write_survey
from dishsurf.io.telescope_toml import calibrated_dict, write_telescope
from dishsurf.photogrammetry.epoch import target_displacements
from dishsurf.photogrammetry.survey_calibration import calibrate_from_survey
from dishsurf.pipeline import measure_epoch, truth_best_fit
from dishsurf.simulate.frames import render_epoch
from dishsurf.simulate.scenarios import random_drift
from dishsurf.simulate.survey import simulate_survey, telescope_points
from dishsurf.simulate.truth import true_structure
from dishsurf.telescope import load_telescope
from dishsurf.telescope_calibration import CameraCalibration


def as_built(tel, rng, *, turn_deg=0.1, shift_m=5e-3):
    """Every mounted camera turned by ``turn_deg`` and moved by ``shift_m``."""
    out = {}
    for mc in tel.cameras_mounted:
        cam = mc.camera
        axis, shift = rng.normal(size=3), rng.normal(size=3)
        turn = Rotation.from_rotvec(axis / np.linalg.norm(axis) * math.radians(turn_deg))
        pose = Pose(
            cam.pose.rotation * turn, cam.pose.centre_m + shift_m * shift / np.linalg.norm(shift)
        )
        out[mc.id] = Camera(cam.intrinsics, pose, id=cam.id)
    return out


def calibrated(tel, reference, survey, survey_path, folder):
    """The description the survey calibration writes, loaded back."""
    cal = calibrate_from_survey(tel, reference.sources, survey)
    bad = set(cal.blunder_ids)
    tt, rt = set(tel.target_table.ids), set(tel.reference_table.ids)
    pts = {
        k: (cal.xyz_m[i].tolist(), float(cal.sigma_m[i]))
        for i, k in enumerate(cal.ids)
        if k not in bad
    }
    doc = calibrated_dict(
        tel,
        calibration_id=f"{tel.name}-study",
        date=__import__("datetime").date(2026, 12, 18),
        survey_sha256=hashlib.sha256(survey_path.read_bytes()).hexdigest(),
        cameras=[
            CameraCalibration.from_camera(
                c.fit.camera, pose_covariance=c.fit.opencv_pose_covariance()
            )
            for c in cal.calibrated
        ],
        targets={k: v for k, v in pts.items() if k in tt},
        references={k: v for k, v in pts.items() if k in rt},
        folder=folder,
    )
    path = folder / "calibrated.toml"
    write_telescope(doc, path)
    return load_telescope(path), len(cal.calibrated), sorted(bad)


def with_cameras(tel, built, folder):
    """The description with the true cameras, as a calibration without errors."""
    doc = calibrated_dict(
        tel,
        calibration_id=f"{tel.name}-as-built",
        date=__import__("datetime").date(2026, 12, 18),
        survey_sha256="0" * 64,
        cameras=[CameraCalibration.from_camera(c) for c in built.values()],
        targets={},
        references={},
        folder=folder,
    )
    path = folder / "as_built.toml"
    write_telescope(doc, path)
    return load_telescope(path)


def one_draw(tel, scenario, seed, exposures):
    """Render, survey, calibrate and measure one draw three ways."""
    rng = np.random.default_rng(seed)
    built = as_built(tel, rng)
    structure = true_structure(tel, seed=1000 + seed, shape_error=0.3)
    truth = scenario_truth_of(tel, scenario, rng, structure)
    drift = random_drift(tel, rng)
    ref = render_epoch(tel, exposures=exposures, as_built=built, rng=rng)
    ep = render_epoch(
        tel,
        displacement_m=truth.displacement(tel.target_table.xyz_m),
        drift=drift,
        as_built=built,
        exposures=exposures,
        rng=rng,
    )
    meta_ref = {"elevation_deg": tel.frame.rigging_elevation_deg}
    reference = epoch_in_memory(tel.name, ref.frames, meta=meta_ref)
    epoch = epoch_in_memory(tel.name, ep.frames, meta={"elevation_deg": scenario.elevation_deg})
    ids = list(tel.target_table.ids) + list(tel.reference_table.ids)
    xyz, facing = telescope_points(tel, ids)
    draw = simulate_survey(xyz, facing, ids, rng=rng, blunders=2)
    out = {"seed": seed}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        survey_path = folder / "survey.csv"
        write_survey(survey_path, draw.survey, unit="mm")
        t0 = time.perf_counter()
        cal_tel, n_cal, named = calibrated(tel, reference, draw.survey, survey_path, folder)
        out["calibration_s"] = time.perf_counter() - t0
        out["cameras_calibrated"] = n_cal
        out["blunders_named"] = set(draw.blunder_ids) <= set(named)
        descriptions = {
            "designed": tel,
            "calibrated": cal_tel,
            "as_built": with_cameras(tel, built, folder),
        }
        fit = truth_best_fit(tel, truth.displacement)
        for name, d in descriptions.items():
            targets = target_displacements(d, reference, epoch)
            m = measure_epoch(d, None, None, targets=targets)
            err = m.deviation_m - fit.actuator_deviation_m
            out[name] = {
                "error_rms_mm": float(np.sqrt(np.mean(err**2)) * 1e3),
                "error_max_mm": float(np.abs(err).max() * 1e3),
                "z_rms": float(np.sqrt(np.mean((err / m.sigma_m) ** 2))),
            }
    return out


def main():
    """Run the draws and print one JSON line each and a summary."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--telescope", default="qtt-stereo")
    p.add_argument("--scenario", type=int, default=1)
    p.add_argument("--draws", type=int, default=3)
    p.add_argument("--exposures", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    tel = load_telescope(a.telescope)
    rows = []
    for i in range(a.draws):
        row = one_draw(tel, SCENARIOS[a.scenario], a.seed + i, a.exposures)
        rows.append(row)
        print(json.dumps(row), flush=True)
    summary = {
        name: {
            "error_rms_mm_median": float(np.median([r[name]["error_rms_mm"] for r in rows])),
            "error_rms_mm_max": float(np.max([r[name]["error_rms_mm"] for r in rows])),
            "z_rms_median": float(np.median([r[name]["z_rms"] for r in rows])),
        }
        for name in ("designed", "calibrated", "as_built")
    }
    summary.update(telescope=tel.name, scenario=a.scenario, draws=a.draws)
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
