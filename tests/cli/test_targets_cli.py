"""``dishsurf simulate epoch`` and ``dishsurf targets`` as a user runs them."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from dishsurf.cli.main import app
from dishsurf.io.products import TARGET_COLUMNS


def run(*args):
    result = CliRunner().invoke(app, [str(a) for a in args])
    return result.exit_code, result.stdout, result.stderr


@pytest.fixture(scope="module")
def epochs(tmp_path_factory):
    root = tmp_path_factory.mktemp("epochs")
    common = ["simulate", "epoch", "--telescope", "generic-small", "--elevation-deg", "50"]
    code, _, err = run(*common, "--reference", "--seed", "1", "--out", root / "ref")
    assert code == 0, err
    code, _, err = run(
        *common,
        "--seed",
        "2",
        "--deformation",
        "normal:rms_mm=0.4,corr_m=3",
        "--drift-rot-arcsec",
        "3",
        "--reference-dir",
        root / "ref",
        "--out",
        root / "e1",
    )
    assert code == 0, err
    return root


def test_targets_json_has_the_schema_and_matches_truth(epochs, tmp_path):
    csv = tmp_path / "targets.csv"
    code, out, err = run("targets", epochs / "ref", epochs / "e1", "--json", "--out", csv)
    assert code == 0, err
    data = json.loads(out)
    row = data["targets"][0]
    assert set(row) == {"id", "camera", "du_px", "dv_px", "dn_mm", "sigma_mm", "perp_px", "flags"}
    cam = data["cameras"][0]
    assert {"id", "ok", "drift_rot_arcsec", "drift_scale_ppm"} <= set(cam)
    assert len(cam["drift_rot_arcsec"]) == 3
    assert {"read_s", "measure_s", "total_s"} <= set(data["timings_s"])
    truth = json.loads((epochs / "e1" / "truth.json").read_text())
    t = dict(zip(truth["targets"]["ids"], truth["targets"]["normal_displacement_mm"], strict=True))
    err = np.array([r["dn_mm"] - t[r["id"]] for r in data["targets"] if not r["flags"]])
    sig = np.array([r["sigma_mm"] for r in data["targets"] if not r["flags"]])
    # A clean epoch: nothing flagged but, at the integrity check's false-flag rate
    # (0.3-0.45 %, docs/photogrammetry.md "Glints and occlusions"), a reading or two
    # as occluded or glint.
    flagged = [r["flags"] for r in data["targets"] if r["flags"]]
    assert len(flagged) <= 2 and all(set(f) <= {"occluded", "glint"} for f in flagged), flagged
    assert np.sqrt(np.mean((err / sig) ** 2)) < 1.5
    # The drift fitted per camera is the simulated one to a fraction of an arcsec.
    for c in data["cameras"]:
        true_rot = truth["drift"][c["id"]]["rotation_arcsec"]
        assert np.abs(np.subtract(c["drift_rot_arcsec"], true_rot)).max() < 1.5
    lines = csv.read_text().splitlines()
    assert tuple(lines[0].split(",")) == TARGET_COLUMNS
    assert len(lines) == len(data["targets"]) + 1


def test_paper_method_and_human_output(epochs):
    code, out, _ = run("targets", epochs / "ref", epochs / "e1", "--method", "paper")
    assert code == 0 and "normal displacement: RMS" in out
    code, _, err = run("targets", epochs / "ref", epochs / "e1", "--method", "magic")
    assert code == 2 and "exact" in err


def test_a_truncated_or_missing_frame_fails_only_its_camera(epochs, tmp_path):
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(epochs / "e1", broken)
    tif = broken / "U02C1.tif"
    tif.write_bytes(tif.read_bytes()[: tif.stat().st_size // 2])
    (broken / "U05C1.tif").unlink()
    code, out, err = run("targets", epochs / "ref", broken, "--json")
    assert code == 0, err
    cams = {c["id"]: c for c in json.loads(out)["cameras"]}
    assert not cams["U02C1"]["ok"] and not cams["U05C1"]["ok"]
    assert sum(c["ok"] for c in cams.values()) == len(cams) - 2
    assert cams["U05C1"]["reason"]


def test_bad_folders_get_one_line(tmp_path, epochs):
    code, _, err = run("targets", tmp_path, epochs / "e1")
    assert code == 2 and "epoch.json" in err and "Traceback" not in err
    code, _, err = run("targets", epochs / "ref", epochs / "e1", "--telescope", "qtt")
    assert code == 2 and "telescope" in err
