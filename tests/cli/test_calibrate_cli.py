"""``dishsurf calibrate``: a rendered reference epoch of cameras standing where their
description does not say (0.1 deg, 5 mm) and a tracker survey with its errors
(10 ppm scale, 0.5 mm eccentricity, two blunders) -> a calibrated description whose
cameras are where they stand, within their covariance; epochs of the old geometry read
with it; bad surveys refused in one line."""

import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from dishsurf.camera.calibration import pose_error
from dishsurf.camera.model import Camera, Pose
from dishsurf.cli.main import main
from dishsurf.io.epoch import geometry_digest, read_epoch, write_epoch
from dishsurf.io.survey import write_survey
from dishsurf.simulate.frames import render_epoch
from dishsurf.simulate.survey import simulate_survey, telescope_points
from dishsurf.telescope import load_telescope


def _as_built(tel, rng):
    out = {}
    for mc in tel.cameras_mounted:
        cam = mc.camera
        axis, shift = rng.normal(size=3), rng.normal(size=3)
        turn = Rotation.from_rotvec(axis / np.linalg.norm(axis) * math.radians(0.1))
        pose = Pose(
            cam.pose.rotation * turn, cam.pose.centre_m + 5e-3 * shift / np.linalg.norm(shift)
        )
        out[mc.id] = Camera(cam.intrinsics, pose, id=cam.id)
    return out


@pytest.fixture(scope="module")
def surveyed(tmp_path_factory):
    tel = load_telescope("generic-small")
    rng = np.random.default_rng(11)
    built = _as_built(tel, rng)
    render = render_epoch(tel, exposures=2, as_built=built, rng=3)
    folder = tmp_path_factory.mktemp("cal")
    write_epoch(
        folder / "ref",
        telescope_name=tel.name,
        meta={"elevation_deg": 45.0, "reference": True, "time_utc": "2026-12-17T10:00:00Z"},
        frames=render.frames,
        geometry_digest=geometry_digest(tel),
    )
    ids = list(tel.target_table.ids) + list(tel.reference_table.ids)
    xyz, facing = telescope_points(tel, ids)
    draw = simulate_survey(xyz, facing, ids, rng=rng, blunders=2)
    write_survey(folder / "survey.csv", draw.survey, unit="mm")
    return tel, built, draw, folder


def test_calibrated_cameras_stand_where_the_truth_does(surveyed, capsys):
    tel, built, draw, folder = surveyed
    out = folder / "cal.toml"
    rc = main(
        [
            "calibrate",
            str(folder / "ref"),
            str(folder / "survey.csv"),
            "--telescope",
            tel.name,
            "--out",
            str(out),
            "--json",
        ]
    )
    assert rc == 0
    report = json.loads(capsys.readouterr().out)
    # The two blunders are named, by the datum or by a camera's fit.
    assert set(draw.blunder_ids) <= set(report["blunders"])
    cal = load_telescope(out)
    assert cal.calibration is not None and cal.calibration.parent_geometry_digest == (
        geometry_digest(tel)
    )
    d2 = []
    for c in report["cameras"]:
        assert c["calibrated"], c
        got = cal.camera(c["id"])
        truth = built[c["id"]].pose
        # In the written parameters: OpenCV's rvec (rad) and the centre (m).
        err = np.concatenate(
            [
                got.camera.pose.opencv_extrinsics[0] - truth.opencv_extrinsics[0],
                got.camera.pose.centre_m - truth.centre_m,
            ]
        )
        cov = np.array(got.calibration.pose_covariance)
        d2.append(float(err @ np.linalg.solve(cov, err)))
        # The design was 0.1 deg (1745 urad) and 5 mm off.
        assert np.linalg.norm(pose_error(got.camera.pose, truth)[:3]) < 1e-3
    # Every camera's pose error passes chi-square(6) at p > 0.001.
    assert max(d2) < chi2.ppf(0.999, 6), np.round(d2, 1)
    # Epochs of the geometry the survey calibrates are read with the new description.
    ep = read_epoch(folder / "ref", telescope=cal)
    assert any("calibrat" in n for n in ep.notes)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda t: t.replace("# unit: mm", "# unit: inch"), "unit"),
        (lambda t: t.replace("L01T01", "L99T99", 1), "L99T99"),
        (lambda t: "\n".join(t.splitlines()[:5]) + "\n", "points"),
    ],
)
def test_bad_surveys_are_refused_in_one_line(surveyed, tmp_path, capsys, edit, match):
    tel, _, _, folder = surveyed
    bad = tmp_path / "survey.csv"
    bad.write_text(edit((folder / "survey.csv").read_text()))
    rc = main(
        [
            "calibrate",
            str(folder / "ref"),
            str(bad),
            "--telescope",
            tel.name,
            "--out",
            str(tmp_path / "cal.toml"),
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1 and match in err[0]
    assert not (tmp_path / "cal.toml").exists()
