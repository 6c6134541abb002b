"""``dishsurf telescope`` and ``dishsurf design`` as a user runs them."""

import json

import pytest
from typer.testing import CliRunner

from dishsurf.cli.main import app


def run(*args):
    result = CliRunner().invoke(app, [str(a) for a in args])
    return result.exit_code, result.stdout, result.stderr


def test_telescope_show_and_validate(tmp_path):
    code, out, _ = run("telescope", "show", "qtt-paper", "--json")
    data = json.loads(out)
    assert code == 0
    assert (data["panels"], data["actuators"], data["targets"], data["cameras"]) == (
        1920,
        2048,
        320,
        32,
    )
    code, out, _ = run("telescope", "show", "qtt")
    assert code == 0 and "2048 at the shared corners" in out and "U01C0" in out
    code, out, _ = run("telescope", "list")
    assert code == 0 and "qtt-paper" in out
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[optics]\nfocal_length_m = 0\n')
    code, _, err = run("telescope", "validate", bad)
    assert code == 2 and "bad.toml" in err and "focal_length_m" in err and "Traceback" not in err


def test_design_tables_json_schema():
    code, out, _ = run("design", "tables", "--paper-compatible", "--json")
    assert code == 0
    data = json.loads(out)
    row = data["targets"][0]
    assert set(row) >= {
        "id",
        "radius_m",
        "camera",
        "alpha_deg",
        "beta_deg",
        "depth_m",
        "dS_per_dL",
        "dS_per_dL_eq13",
    }
    assert len(data["targets"]) == 32 * 15
    cam = data["cameras"][0]
    assert set(cam) >= {"id", "f_mm", "f_min_mm", "dL_nearest_mm", "dL_farthest_mm"}
    assert cam["f_min_mm"] == pytest.approx(44.2, abs=0.05)
    code, out, _ = run("design", "tables", "--paper-compatible")
    assert code == 0 and "paper alpha" in out and "16.654" in out


def test_design_coverage_fails_for_the_paper_and_passes_for_qtt(tmp_path):
    code, out, err = run("design", "coverage", "-t", "qtt-paper", "--json", "--strict")
    assert code == 4
    assert err.startswith("look: the design fails 3 of 4 checks: every target on a sensor (")
    assert len(err.splitlines()) == 1
    data = json.loads(out)
    assert data["n_unseen"] > 280 and data["predicted_rms_normal_mm"] is None
    assert not data["checks"]["every_target_on_a_sensor"]
    png = tmp_path / "cov.png"
    code, out, _ = run("design", "coverage", "-t", "qtt", "--json", "--strict", "--plot", png)
    assert code == 0
    data = json.loads(out)
    assert all(data["checks"].values())
    assert data["predicted_rms_normal_mm"] <= 0.015
    cam = data["cameras"][0]
    assert set(cam) >= {
        "id",
        "n_targets",
        "n_on_sensor",
        "fov_deg",
        "off_sensor",
        "max_incidence_deg",
    }
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_design_target_count_and_ruze(tmp_path):
    code, out, _ = run(
        "design", "target-count", "--trials", "200", "--json", "--count", "160", "--count", "320"
    )
    assert code == 0
    data = json.loads(out)
    assert data["counts"] == [160, 320] and data["rms_corners_mm"][1] < 0.1
    assert len(data["rms_actuators_mm"]) == 2
    code, out, _ = run("design", "target-count", "--count", "100")
    assert code == 2
    code, out, _ = run("design", "ruze", "--json")
    data = json.loads(out)
    assert data["efficiency_at_fraction"]["lambda/20"] == pytest.approx(0.674, abs=1e-3)
    assert data["rms_needed_mm"][0] == pytest.approx(0.1988, abs=1e-4)
