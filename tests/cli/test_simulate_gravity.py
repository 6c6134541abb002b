"""`simulate epoch --elevation-deg` deforms the dish by the true structure's gravity."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from dishsurf.cli.main import app
from dishsurf.simulate.truth import true_structure
from dishsurf.telescope import load_telescope

TEL = ["simulate", "epoch", "--telescope", "generic-small", "--exposures", "1"]


def run(*args):
    result = CliRunner().invoke(app, [str(a) for a in args])
    return result.exit_code, result.stdout, result.stderr


@pytest.fixture(scope="module")
def ref(tmp_path_factory):
    d = tmp_path_factory.mktemp("gravity")
    code, _, err = run(*TEL, "--elevation-deg", "60", "--reference", "--out", d / "ref")
    assert code == 0, err
    return d


def _truth(folder):
    return json.loads((folder / "truth.json").read_text())


def test_gravity_between_the_reference_elevation_and_the_epoch(ref):
    out = ref / "e20"
    code, _, err = run(*TEL, "--elevation-deg", "20", "--reference-dir", ref / "ref", "--out", out)
    assert code == 0, err
    truth = _truth(out)
    assert truth["deformation"]["gravity"] == {
        "reference_elevation_deg": 60.0,
        "truth_seed": 1,
        "shape_error": 0.3,
    }
    tel = load_telescope("generic-small")
    expected = true_structure(tel, seed=1).gravity_change(20.0, 60.0)
    xyz = np.array(truth["targets"]["position_m"])
    got = np.array(truth["targets"]["displacement_m"])
    np.testing.assert_allclose(got, expected.displacement(xyz), rtol=0, atol=1e-12)  # m
    # A 12 m dish sags by tens of um between 60 and 20 deg; the renderer saw it.
    assert 5e-6 < float(np.sqrt(np.mean(got**2))) < 5e-3


def test_no_gravity_at_the_reference_elevation_or_when_asked(ref):
    same = ref / "e60"
    code, _, err = run(*TEL, "--elevation-deg", "60", "--reference-dir", ref / "ref", "--out", same)
    assert code == 0, err
    assert not np.any(np.array(_truth(same)["targets"]["displacement_m"]))
    off = ref / "off"
    args = ["--elevation-deg", "20", "--no-gravity", "--reference-dir", ref / "ref", "--out", off]
    code, _, err = run(*TEL, *args)
    assert code == 0, err
    assert _truth(off)["deformation"]["gravity"] is None
    assert not np.any(np.array(_truth(off)["targets"]["displacement_m"]))


def test_without_a_reference_dir_the_rigging_elevation_is_assumed(tmp_path):
    code, _, err = run(*TEL, "--elevation-deg", "30", "--out", tmp_path / "e")
    assert code == 0, err
    assert "rigging elevation" in err
    rigging = load_telescope("generic-small").frame.rigging_elevation_deg
    assert _truth(tmp_path / "e")["deformation"]["gravity"]["reference_elevation_deg"] == rigging


def test_the_truth_seed_is_never_the_models(tmp_path):
    code, _, err = run(*TEL, "--elevation-deg", "30", "--truth-seed", "0", "--out", tmp_path / "e")
    assert code == 2
    assert "truth-seed" in err
