"""``dishsurf fit`` and ``dishsurf demo fit`` as a user runs them."""

import json
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import dish_points
from dishsurf.cli.main import app

REQUIRED = (
    "method focal_length_m focal_length_sigma_m vertex_m axis rotation_x_rad rotation_y_rad "
    "translation_m rms_normal_m rms_half_path_m efficiency n_points n_rejected converged"
).split()
UNITLESS = {
    "method",
    "axis",
    "efficiency",
    "n_points",
    "n_rejected",
    "n_dropped_nonfinite",
    "converged",
    "determined",
    "iterations",
    "condition_number",
    "parameters",
    "residual",
    "robust_rounds",
}
UNIT_SUFFIXES = ("_m", "_rad", "_mm", "_per_m")


def run(*args):
    result = CliRunner().invoke(app, [str(a) for a in args])
    return result.exit_code, result.stdout, result.stderr


@pytest.fixture
def cloud_csv(tmp_path, paper_case):
    path = tmp_path / "cloud.csv"
    np.savetxt(path, paper_case[0], delimiter=",", header="x,y,z", comments="")
    return path


def test_json_output_has_the_schema_and_the_answer(cloud_csv):
    code, out, _ = run("fit", cloud_csv, "--json")
    assert code == 0
    data = json.loads(out)
    assert all(key in data for key in REQUIRED)
    for key in data:
        assert key in UNITLESS or key.endswith(UNIT_SUFFIXES), key
    assert data["method"] == "rigid" and data["converged"] and data["n_points"] == 1000
    assert abs(data["focal_length_m"] - 8.75) < 3 * data["focal_length_sigma_m"]
    assert np.allclose(data["vertex_m"], [1, 2, 3], atol=2e-3)
    assert np.allclose(data["translation_m"], data["vertex_m"])
    assert data["rotation_x_rad"] == pytest.approx(-np.pi / 6, abs=1e-4)
    assert set(data["efficiency"]) == {"wavelength_mm", "efficiency"}
    assert data["efficiency"]["wavelength_mm"][0] == pytest.approx(3.0)
    sigma = data["rms_half_path_m"]
    assert data["efficiency"]["efficiency"][0] == pytest.approx(
        np.exp(-((4 * np.pi * sigma / 3e-3) ** 2))
    )
    assert sigma < data["rms_normal_m"]  # the half-path error is the smaller


def test_human_table(cloud_csv):
    code, out, _ = run("fit", cloud_csv)
    assert code == 0
    for word in ("focal length", "vertex", "axis", "RMS (mm)", "Ruze efficiency", "rejected"):
        assert word in out


def test_residuals_csv_and_plot(cloud_csv, tmp_path):
    res, png = tmp_path / "res.csv", tmp_path / "map.png"
    code, out, _ = run("fit", cloud_csv, "--residuals", res, "--plot", png, "--json")
    assert code == 0
    table = np.genfromtxt(res, delimiter=",", names=True)
    assert len(table) == 1000
    rms = float(np.sqrt(np.mean(table["normal_mm"] ** 2)))
    assert rms == pytest.approx(json.loads(out)["rms_normal_m"] * 1e3, rel=1e-6)
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_millimetre_files(tmp_path, paper_case):
    path = tmp_path / "mm.txt"
    np.savetxt(path, paper_case[0] * 1e3)
    code, out, _ = run("fit", path, "--units", "mm", "--json")
    assert code == 0
    assert json.loads(out)["focal_length_m"] == pytest.approx(8.75, abs=5e-4)
    # The same file read as metres spans kilometres: refused, with the likely cause.
    code, _, err = run("fit", path)
    assert code == 2 and "--units mm" in err


def test_every_method_runs(cloud_csv, tmp_path):
    for method in ("rigid", "fixed-focal", "quadric"):
        extra = ["--focal-length", "8.75"] if method in ("fixed-focal", "linear") else []
        code, out, err = run("fit", cloud_csv, "--method", method, "--json", *extra)
        assert code == 0, err
        assert json.loads(out)["method"] == method
    # zpoly keeps its axis along z: on the tilted cloud its 0.4 m RMS is refused...
    code, _, err = run("fit", cloud_csv, "--method", "zpoly")
    assert code == 2 and "--method zpoly cannot follow" in err and "--accept-units" in err
    # ... unless asked for.
    code, out, err = run("fit", cloud_csv, "--method", "zpoly", "--json", "--accept-units")
    assert code == 0, err
    assert json.loads(out)["rms_normal_m"] > 0.3  # m
    # The linear method: refused on the tilted cloud, fine near the design pose.
    code, _, err = run("fit", cloud_csv, "--method", "linear", "--focal-length", "8.75")
    assert code == 3 and "too large for the linear method" in err
    rng = np.random.default_rng(4)
    near, _ = dish_points(rng, 500, 8.75, 25.0, error_m=0.2e-3)
    path = tmp_path / "near.csv"
    np.savetxt(path, near + [1e-3, 0.0, -2e-3], delimiter=",")
    code, out, err = run("fit", path, "--method", "linear", "--focal-length", "8.75", "--json")
    assert code == 0, err
    data = json.loads(out)
    error = np.abs(np.subtract(data["vertex_m"], [1e-3, 0.0, -2e-3]))
    assert np.all(error < 3 * np.asarray(data["vertex_sigma_m"]))


def test_nonfinite_rows_are_dropped_with_a_count_or_refused(tmp_path, paper_case):
    pts = paper_case[0].copy()
    pts[[5, 50, 500], 2] = np.nan
    path = tmp_path / "nan.csv"
    np.savetxt(path, pts, delimiter=",")
    code, out, err = run("fit", path, "--json")
    assert code == 0
    assert "dropped 3 of 1000 points" in err
    assert json.loads(out)["n_dropped_nonfinite"] == 3
    assert json.loads(out)["n_points"] == 997
    code, _, err = run("fit", path, "--refuse-nonfinite")
    assert code == 2 and "NaN or inf" in err


def test_robust_flag_reports_rejections(tmp_path, paper_case):
    pts = paper_case[0].copy()
    pts[:30] += 0.5  # 3 % of points half a metre off
    path = tmp_path / "outliers.csv"
    np.savetxt(path, pts, delimiter=",")
    code, out, _ = run("fit", path, "--robust", "--json")
    assert code == 0
    data = json.loads(out)
    assert 30 <= data["n_rejected"] <= 35
    assert data["rms_normal_m"] < 0.3e-3


@pytest.mark.parametrize(
    ("content", "args", "message", "code"),
    [
        (None, [], "no such file", 2),
        ("x,y,z\n1,2,3\n4,5,oops\n", [], "line 3", 2),
        ("1,2,3\n4,5,6\n7,8,9\n", [], "points cannot determine", 3),
        ("".join(f"{i % 7},{i // 7},1.5\n" for i in range(49)), [], "plane", 2),
        (None, ["--max-iterations", "2"], "did not converge", 3),
        (None, ["--units", "km"], "units", 2),
        (None, ["--method", "linear"], "design focal length", 2),
    ],
)
def test_bad_input_gets_one_line_and_an_exit_code(
    tmp_path, cloud_csv, content, args, message, code
):
    path = cloud_csv if content is None and args else tmp_path / "missing.csv"
    if content is not None:
        path = tmp_path / "bad.csv"
        path.write_text(content)
    rc, out, err = run("fit", path, *args)
    assert rc == code
    assert message in err
    assert "Traceback" not in err + out


def test_installed_command_never_shows_a_traceback(tmp_path):
    bad = tmp_path / "bad.npy"
    np.save(bad, np.zeros((4, 2)))
    proc = subprocess.run(
        [sys.executable, "-m", "dishsurf", "fit", str(bad)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "(N, 3)" in proc.stderr


def test_demo_fit_prints_the_paper_tables():
    code, out, _ = run("demo", "fit")
    assert code == 0
    for word in ("Table 1", "Table 2", "paper rigid", "ours rigid", "linear", "zpoly", "Near-null"):
        assert word in out
