"""``dishsurf measure`` and ``dishsurf demo`` as a user runs them."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from dishsurf.actuators.corrections import CSV_COLUMNS
from dishsurf.cli.main import app
from dishsurf.io.products import SIGMA_PART_COLUMNS


def run(*args):
    result = CliRunner().invoke(app, [str(a) for a in args])
    return result.exit_code, result.stdout, result.stderr


@pytest.fixture(scope="module")
def epochs(tmp_path_factory):
    root = tmp_path_factory.mktemp("measure")
    common = ["simulate", "epoch", "--telescope", "generic-small", "--elevation-deg", "50"]
    assert run(*common, "--reference", "--seed", "1", "--out", root / "ref")[0] == 0
    code, _, err = run(
        *common,
        "--seed",
        "2",
        "--deformation",
        "zernike:n=3,m=1,rms_mm=0.5",
        "--deformation",
        "rigid:dz_mm=0.5",
        "--reference-dir",
        root / "ref",
        "--out",
        root / "e1",
    )
    assert code == 0, err
    return root


def test_measure_writes_the_tables_and_the_figure(epochs, tmp_path):
    out = tmp_path / "out"
    code, stdout, err = run("measure", epochs / "ref", epochs / "e1", "--out", out, "--json")
    assert code == 0, err
    data = json.loads(stdout)
    for key in (
        "rms_normal_targets_mm",
        "rms_normal_actuators_mm",
        "focal_length_m",
        "pointing_arcsec",
        "feed_correction_mm",
        "pointing_xel_arcsec",
        "pointing_el_arcsec",
        "pointing_xel_sigma_arcsec",
        "pointing_el_sigma_arcsec",
        "feed_correction_sigma_mm",
        "subreflector_move_mm",
        "n_targets_used",
        "n_targets_flagged",
        "cameras_failed",
        "timings_s",
        "efficiency_after",
    ):
        assert key in data
    assert "reference map: none given" in err
    lines = (out / "actuators.csv").read_text().splitlines()
    comments = [line for line in lines if line.startswith("#")]
    assert [c.split("=")[0] for c in comments] == ["# elevation_deg", "# time_utc", "# source"]
    table = lines[len(comments) :]
    assert tuple(table[0].split(",")) == CSV_COLUMNS + SIGMA_PART_COLUMNS
    # generic-small: boundaries of 16, 16, 32, 32, 32 corners
    assert len(table) == 1 + 128
    fit = json.loads((out / "fit.json").read_text())
    assert fit["method"] == "fixed-focal" and fit["converged"]
    assert (out / "measure.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "targets.csv").exists()
    # Truth: a 0.5 mm RMS coma (order 3) after the best fit, recovered to within noise.
    truth = json.loads((epochs / "e1" / "truth.json").read_text())
    assert truth["targets"]["ids"]
    assert 0.1 < data["rms_normal_actuators_mm"] < 1.0


def test_reference_map_and_positions(epochs, tmp_path):
    from dishsurf.actuators.corrections import actuator_ids
    from dishsurf.telescope import load_telescope

    ids = actuator_ids(load_telescope("generic-small").layout)
    ref_map = tmp_path / "map.csv"
    ref_map.write_text(
        "# elevation_deg=20\n# time_utc=2026-12-01T00:00:00Z\nid,deviation_mm\n"
        + "".join(f"{i},0.1\n" for i in ids)
    )
    now = tmp_path / "now.csv"
    now.write_text("id,position_mm\n" + "".join(f"{i},4.99\n" for i in ids))
    code, _, err = run(
        "measure",
        epochs / "ref",
        epochs / "e1",
        "--out",
        tmp_path / "o",
        "--reference-map",
        ref_map,
        "--actuators-now",
        now,
        "--json",
        "--no-plot",
    )
    assert code == 0, err
    assert "measured at 20 deg elevation, the reference epoch at 50 deg" in err
    rows = [r for r in (tmp_path / "o" / "actuators.csv").read_text().splitlines() if r[0] != "#"][
        1:
    ]
    positions = np.array([float(r.split(",")[7]) for r in rows])
    assert positions.max() <= 5.0 + 1e-9  # the stroke limit of generic-small
    assert any("clipped" in r for r in rows)
    bad = tmp_path / "bad.csv"
    bad.write_text("id,deviation_mm\nB00-000,x\n")
    code, _, err = run(
        "measure", epochs / "ref", epochs / "e1", "--out", tmp_path / "o2", "--reference-map", bad
    )
    assert code == 2 and "bad.csv line 2" in err


def test_model_options(epochs, tmp_path):
    ref, e1 = epochs / "ref", epochs / "e1"
    code, stdout, err = run(
        "measure", ref, e1, "--out", tmp_path / "a", "--no-plot", "--json", "--motion-prior", "none"
    )
    assert code == 0, err
    assert json.loads(stdout)["motion_prior"] is None
    code, stdout, err = run(
        "measure",
        ref,
        e1,
        "--out",
        tmp_path / "b",
        "--no-plot",
        "--json",
        "--motion-prior",
        "0.01,2,0.02,3,0.005",
        "--zernike-order",
        "4",
    )
    assert code == 0, err
    data = json.loads(stdout)
    assert data["zernike_order"] == 4
    assert data["motion_prior"] == pytest.approx(
        {
            "normal_rms_mm": 0.01,
            "normal_length_m": 2.0,
            "inplane_rms_mm": 0.02,
            "inplane_length_m": 3.0,
            "setting_rms_mm": 0.005,
        }
    )
    code, stdout, err = run("measure", ref, e1, "--out", tmp_path / "c", "--no-plot")
    assert code == 0, err
    said = " ".join(stdout.split())  # the console wraps long lines
    assert "model: structure generic-small (gravity_A, gravity_B, wind_0, wind_90)" in said
    assert "Zernike to order 6; motion prior" in said


def test_the_prior_scale_widens_the_sigmas_and_is_recorded(epochs, tmp_path):
    """A factor on the motion prior's covariance reaches the solve (the summary's
    factor is the solution's), is recorded in the products and widens the sigmas."""
    ref, e1 = epochs / "ref", epochs / "e1"
    got = {}
    for name, extra in (("given", []), ("four", ["--prior-scale", "4"])):
        code, stdout, err = run(
            "measure", ref, e1, "--out", tmp_path / name, "--no-plot", "--json", *extra
        )
        assert code == 0, err
        got[name] = json.loads(stdout)
    assert got["given"]["prior_scale"] == 1.0 and got["four"]["prior_scale"] == 4.0
    wide, narrow = (got[k]["actuator_sigma"]["sigma_change_rms_mm"] for k in ("four", "given"))
    # generic-small's sigmas are mostly its readings' noise (2.16 mm): the prior's
    # share is small there, but a larger prior can only widen them.
    assert wide > (1 + 1e-4) * narrow
    assert json.loads((tmp_path / "four" / "summary.json").read_text())["prior_scale"] == 4.0


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("--motion-prior", "0.1,2", "--motion-prior '0.1,2': expected"),
        ("--motion-prior", "lots", "--motion-prior 'lots': expected"),
        ("--motion-prior", "-0.1,2,0.1,3", "NORMAL_MM = -0.1, expected a finite > 0"),
        ("--motion-prior", "0.1,2,0.1,nan", "INPLANE_M = nan, expected a finite > 0"),
        ("--motion-prior", "0.1,2,0.1,3,-1", "SETTING_MM = -1, expected a finite >= 0"),
        ("--prior-scale", "0", "--prior-scale '0': expected 'given', 'reml' or a positive"),
        ("--prior-scale", "lots", "--prior-scale 'lots': expected"),
        ("--zernike-order", "six", "--zernike-order 'six': expected an integer"),
        ("--zernike-order", "-1", "--zernike-order '-1'"),
    ],
)
def test_model_options_refuse_bad_values(epochs, tmp_path, option, value, message):
    code, _, err = run(
        "measure", epochs / "ref", epochs / "e1", "--out", tmp_path / "x", option, value
    )
    assert code == 2
    assert message in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_the_reference_search_can_be_turned_off(epochs, tmp_path):
    """The cameras stand where they are described: the search finds the designed
    images, and without it (designed windows) the surface is the same; the products
    record the settings."""
    ref, e1 = epochs / "ref", epochs / "e1"
    out = {}
    for name, extra in (
        ("on", []),
        ("off", ["--pose-uncertainty-deg", "0", "--centre-uncertainty-mm", "0"]),
    ):
        code, stdout, err = run(
            "measure", ref, e1, "--out", tmp_path / name, "--no-plot", "--json", *extra
        )
        assert code == 0, err
        out[name] = json.loads(stdout)["rms_normal_actuators_mm"]
    # Windows centred on the found blobs instead of the designed images: the centroids
    # move by a fraction of their noise (measured 0.3941 against 0.3959 mm).
    assert out["off"] == pytest.approx(out["on"], rel=0.02)
    prov = json.loads((tmp_path / "off" / "summary.json").read_text())["provenance"]
    assert prov["options"]["pose_uncertainty_deg"] == 0.0


def test_the_air_jitter_is_measured_carried_and_solved_again(epochs, tmp_path):
    """An epoch rendered in 0.1 px of jitter per exposure: with --turbulence-angle-deg
    the jitter is read from the 4 exposures' scatter, recorded, carried as correlated
    noise (the solve is then nearer the truth and its sigmas honest, where without it
    the reduced chi-square inflates them), and the products solve again the same."""
    from dishsurf.actuators.corrections import actuator_ids
    from dishsurf.io.actuator_maps import read_actuator_values
    from dishsurf.io.products import read_measurement, solve_again
    from dishsurf.telescope import load_telescope

    common = ["simulate", "epoch", "--telescope", "generic-small", "--elevation-deg", "50"]
    code, _, err = run(*common, "--seed", "2", "--deformation", "normal:rms_mm=0.5,corr_m=3",
                       "--reference-dir", epochs / "ref", "--turbulence-px", "0.1",
                       "--out", tmp_path / "air")  # fmt: skip
    assert code == 0, err
    truth = json.loads((tmp_path / "air" / "truth.json").read_text())
    assert truth["air"]["turbulence_px"] == 0.1
    got = {}
    for name, extra in (("carried", ["--turbulence-angle-deg", "3"]), ("not", [])):
        code, stdout, err = run("measure", epochs / "ref", tmp_path / "air", "--out",
                                tmp_path / name, "--no-plot", "--json", *extra)  # fmt: skip
        got[name] = (code, json.loads(stdout), err)
    assert got["carried"][0] == 0, got["carried"][2]
    # Without it the readings scatter beyond their sigmas: done, but look (exit 4).
    assert got["not"][0] == 4 and "reduced chi-square" in got["not"][2]
    got = {name: doc for name, (_, doc, _) in got.items()}
    air = got["carried"]["air"]
    assert air["correlation_angle_rad"] == pytest.approx(np.radians(3.0))
    # Estimated from 4 exposures of 120 targets: 0.126 px on this draw.
    assert 0.06 < air["turbulence_px_now"] < 0.15 and air["turbulence_px_reference"] < 0.03
    assert "turbulence_px_now" not in (got["not"]["air"] or {})
    # Measured 0.88 mm against 2.16 mm RMS at the actuators (the truth's motion is
    # 0.5 mm RMS before the best fit); sigmas 3.3 mm against 14.8 mm.
    carried, ignored = got["carried"], got["not"]
    assert carried["rms_normal_actuators_mm"] < 0.6 * ignored["rms_normal_actuators_mm"]
    sig = [g["actuator_sigma"]["sigma_change_rms_mm"] for g in (carried, ignored)]
    assert sig[0] < 0.5 * sig[1]
    tel = load_telescope("generic-small")
    again = solve_again(read_measurement(tmp_path / "carried"), tel)
    written, _ = read_actuator_values(
        tmp_path / "carried" / "actuators.csv", actuator_ids(tel.layout), column="stroke_mm"
    )
    np.testing.assert_allclose(again.strokes.stroke_mm * 1e-3, written, rtol=0, atol=1e-12)
