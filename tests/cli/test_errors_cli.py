"""Exit codes and the one line on stderr, as the console script (``run``) gives them.

``main(argv)`` is what ``dishsurf`` runs (``run`` only adds ``sys.exit``): usage errors,
dishsurf's errors, "done, but look", Ctrl-C and any other exception each end as one
line on stderr and an exit code (the table in ``dishsurf.cli.errors`` and the README).
"""

import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from dishsurf.cli import design as design_cli
from dishsurf.cli.errors import misfit_reason
from dishsurf.cli.main import main

SRC = Path(__file__).resolve().parents[2] / "src"


@pytest.fixture(scope="module")
def small_epochs(epochs):
    """ref and e1 of generic-small (read-only): the session's ``epochs``."""
    return epochs


def run(capsys, *args):
    """Exit code, stdout and the stderr lines of ``dishsurf ARGS``."""
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err.splitlines()


@pytest.fixture
def reports(tmp_path, monkeypatch):
    """Reports go to a fresh temporary folder."""
    folder = tmp_path / "tmp"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


INTERNAL = re.compile(
    r"^error: internal error(?: while (?P<verb>reading|writing) (?P<file>\S+))?: (?P<what>.+?)"
    r"(?: at (?P<where>\S+:\d+ in \S+))?; report: (?P<report>\S+)$"
)


def _check_report(line, folder):
    m = INTERNAL.match(line)
    assert m, line
    report = Path(m["report"])
    assert report.parent == folder and report.is_file()
    text = report.read_text()
    for key in ("argv: ['dishsurf'", "python: ", "numpy: ", "dishsurf: ", "Traceback"):
        assert key in text
    return m


# --- usage errors and options: exit 2 ---------------------------------------------------


def test_an_unknown_option_is_one_line_naming_the_help(capsys):
    code, out, err = run(capsys, "simulate", "epoch", "-h")
    assert code == 2 and out == ""
    assert err == ["error: No such option: -h; see 'dishsurf simulate epoch --help'"]


def test_a_missing_argument_is_one_line(capsys):
    code, _, err = run(capsys, "targets", "ref")
    assert code == 2
    assert err == ["error: Missing argument 'epoch_dir'.; see 'dishsurf targets --help'"]


@pytest.mark.parametrize(
    ("args", "line"),
    [
        (["--rule", "ring"], "error: --rule 'ring': expected rings, lines or rings,lines"),
        (
            ["--counts", "1000"],
            "error: --counts 1000: target count must be from 1 to 48 (the targets of "
            "generic-small), got 1000",
        ),
    ],
)
def test_pipeline_count_refuses_before_simulating(capsys, args, line):
    code, out, err = run(capsys, "design", "pipeline-count", "-t", "generic-small", *args)
    assert (code, out, err) == (2, "", [line])


@pytest.mark.parametrize(
    ("args", "line"),
    [
        (
            ["demo", "fit", "--points", "-5"],
            "error: Invalid value for '--points': Input should be greater than or equal to "
            "20; see 'dishsurf demo fit --help'",
        ),
        (
            ["design", "target-count", "--noise-mm", "-1"],
            "error: Invalid value for '--noise-mm': got -1, expected a finite number > 0 (mm)"
            "; see 'dishsurf design target-count --help'",
        ),
        (
            ["design", "ruze", "--wavelength-mm", "nan"],
            "error: Invalid value for '--wavelength-mm': got nan, expected a finite number > 0 "
            "(mm); see 'dishsurf design ruze --help'",
        ),
        (
            ["design", "ruze", "--efficiency", "1"],
            "error: Invalid value for '--efficiency': got 1, expected a finite number > 0 and "
            "< 1 (dimensionless); see 'dishsurf design ruze --help'",
        ),
        (
            ["design", "tables", "--dl-mm", "0"],
            "error: Invalid value for '--dl-mm': got 0, expected a finite number > 0 (mm); see "
            "'dishsurf design tables --help'",
        ),
        (
            ["demo", "--elevation-deg", "-1"],
            "error: Invalid value for '--elevation-deg': got -1, expected a finite number 0 to "
            "90 (deg); see 'dishsurf demo --help'",
        ),
        (
            ["design", "pipeline-count", "--elevation-deg", "nan"],
            "error: Invalid value for '--elevation-deg': got nan, expected a finite number 0 "
            "to 90 (deg); see 'dishsurf design pipeline-count --help'",
        ),
        (
            [
                "simulate",
                "epoch",
                "-t",
                "generic-small",
                "--elevation-deg",
                "50",
                "--out",
                "x",
                "--temperature-c",
                "300",
            ],
            "error: Invalid value for '--temperature-c': got 300, expected a finite number -90 "
            "to 60 (deg C); see 'dishsurf simulate epoch --help'",
        ),
        (
            [
                "simulate",
                "epoch",
                "-t",
                "generic-small",
                "--elevation-deg",
                "50",
                "--out",
                "x",
                "--seed",
                "-1",
            ],
            "error: Invalid value for '--seed': Input should be greater than or equal to 0; "
            "see 'dishsurf simulate epoch --help'",
        ),
        (
            ["measure", "ref", "e1", "--out", "x", "--turbulence-angle-deg", "0"],
            "error: Invalid value for '--turbulence-angle-deg': got 0, expected a finite "
            "number > 0 and <= 90 (deg); see 'dishsurf measure --help'",
        ),
        (
            [
                "simulate",
                "epoch",
                "-t",
                "generic-small",
                "--elevation-deg",
                "50",
                "--out",
                "x",
                "--turbulence-px",
                "nan",
            ],
            "error: Invalid value for '--turbulence-px': got nan, expected a finite number 0 "
            "to 50 (px); see 'dishsurf simulate epoch --help'",
        ),
    ],
)
def test_bad_values_name_the_option_typed_in_its_units(capsys, tmp_path, monkeypatch, args, line):
    monkeypatch.chdir(tmp_path)
    code, out, err = run(capsys, *args)
    assert (code, err) == (2, [line])
    assert out == "" and not (tmp_path / "x").exists()


# --- internal errors: exit 70, one line and a report --------------------------------------


def test_any_exception_is_one_line_and_a_report(capsys, reports, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("boom\nsecond line")

    monkeypatch.setattr(design_cli, "ruze_efficiency", broken)
    code, out, err = run(capsys, "design", "ruze")
    assert code == 70 and out == "" and len(err) == 1
    m = _check_report(err[0], reports)
    assert m["what"] == "RuntimeError: boom second line"
    # The innermost frame in dishsurf: the comprehension inside ruze.
    assert re.fullmatch(r"dishsurf/cli/design\.py:\d+ in (ruze|<dictcomp>)", m["where"])
    assert "argv: ['dishsurf', 'design', 'ruze']" in Path(m["report"]).read_text()


def test_a_warning_no_command_caught_is_one_line(capsys, monkeypatch):
    import warnings

    from dishsurf.errors import DishsurfWarning

    real = design_cli.ruze_efficiency

    def warns(*args, **kwargs):
        warnings.warn("the surface is\nodd", DishsurfWarning, stacklevel=1)
        return real(*args, **kwargs)

    monkeypatch.setattr(design_cli, "ruze_efficiency", warns)
    with warnings.catch_warnings():
        warnings.simplefilter("once")
        code, out, err = run(capsys, "design", "ruze", "--wavelength-mm", "3")
    assert code == 0 and "needs a half-path RMS" in out
    assert err == ["warning: the surface is odd"]


def test_ctrl_c_is_one_line_interrupted(capsys, monkeypatch):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(design_cli, "ruze_efficiency", interrupted)
    assert run(capsys, "design", "ruze") == (130, "", ["interrupted"])


def test_an_unwritable_output_is_one_line(capsys, tmp_path):
    target = tmp_path / "no-such-folder" / "count.png"
    code, _, err = run(
        capsys,
        "design",
        "target-count",
        "-t",
        "generic-small",
        "--trials",
        "2",
        "--count",
        "16",
        "--plot",
        target,
    )
    assert code == 2
    assert err == [f"error: {target}: the folder {target.parent} does not exist; create it first"]


@pytest.fixture(scope="module")
def actuator_ids():
    from dishsurf.actuators.corrections import actuator_ids as ids_of
    from dishsurf.telescope import load_telescope

    return ids_of(load_telescope("generic-small").layout)


def _map(ids, header):
    return header + "id,deviation_mm\n" + "".join(f"{i},0.0\n" for i in ids)


def _measure_with_map(capsys, tmp_path, small_epochs, holo):
    e = small_epochs
    args = ["measure", e / "ref", e / "e1", "--out", tmp_path / "r", "--no-plot"]
    return run(capsys, *args, "--reference-map", holo)


@pytest.mark.parametrize(
    "header",
    ["# elevation_deg=50 deg\n", "# elevation_deg=50°\n", "# operator=José\n"],
    ids=["unit-word", "degree-sign", "latin-1"],
)
def test_a_reference_map_with_units_or_latin1_is_read(
    capsys, tmp_path, small_epochs, actuator_ids, header
):
    holo = tmp_path / "holo.csv"
    holo.write_bytes(_map(actuator_ids, header).encode("latin-1"))
    before = holo.read_bytes()
    code, _, err = _measure_with_map(capsys, tmp_path, small_epochs, holo)
    # Done (exit 4 is "done, but look" on this rough epoch), never a traceback.
    assert code in (0, 4), err
    assert not any(line.startswith("error:") for line in err)
    assert holo.read_bytes() == before


@pytest.mark.parametrize(
    ("header", "message"),
    [
        ("# elevation_deg=fifty\n", "elevation_deg"),
        ("# elevation_deg=50 m\n", "elevation_deg"),
        ("# elevation_deg=120\n", "elevation_deg"),
    ],
)
def test_a_bad_reference_map_is_an_input_error_naming_file_and_line(
    capsys, tmp_path, small_epochs, actuator_ids, header, message
):
    holo = tmp_path / "holo.csv"
    holo.write_text(_map(actuator_ids, header))
    before = holo.read_bytes()
    code, _, err = _measure_with_map(capsys, tmp_path, small_epochs, holo)
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith("error: ") and "holo.csv" in err[0] and "line 1" in err[0]
    assert message in err[0]
    assert holo.read_bytes() == before


def test_a_figure_with_an_unknown_suffix_is_refused_before_fitting(capsys, tmp_path, monkeypatch):
    from dishsurf.simulate.points import paraboloid_cloud

    monkeypatch.chdir(tmp_path)
    cloud = paraboloid_cloud(300, 8.75, 25.0, error_m=2e-4, rng=np.random.default_rng(0))
    np.savetxt("scan.csv", cloud.points_m, delimiter=",", header="x,y,z", comments="")
    code, _, err = run(capsys, "fit", "scan.csv", "--plot", "x.txt")
    assert code == 2 and len(err) == 1
    assert err[0].startswith("error: --plot x.txt: '.txt' is not a figure format; expected one of")
    assert not (tmp_path / "x.txt").exists()


def _integer_camera_id(small_epochs, tmp_path):
    from dishsurf.io.epoch import content_id

    bad = tmp_path / "e1"
    shutil.copytree(small_epochs / "e1", bad)
    meta = json.loads((bad / "epoch.json").read_text())
    meta["cameras"][0]["id"] = 1
    meta["content_id"] = content_id(meta)  # edited, and sealed again: the id is the fault
    (bad / "epoch.json").write_text(json.dumps(meta))
    return bad


def test_an_integer_camera_id_is_an_input_error_naming_the_field(
    capsys, reports, tmp_path, small_epochs
):
    bad = _integer_camera_id(small_epochs, tmp_path)
    before = (bad / "epoch.json").read_bytes()
    code, _, err = run(capsys, "targets", small_epochs / "ref", bad)
    assert code == 2 and len(err) == 1
    assert "epoch.json" in err[0] and "cameras[0].id = 1" in err[0]
    assert (bad / "epoch.json").read_bytes() == before


def test_an_edited_manifest_is_an_input_error(capsys, tmp_path, small_epochs):
    bad = tmp_path / "e1"
    shutil.copytree(small_epochs / "e1", bad)
    meta = json.loads((bad / "epoch.json").read_text())
    meta["cameras"][0]["id"] = 1
    (bad / "epoch.json").write_text(json.dumps(meta))
    code, _, err = run(capsys, "targets", small_epochs / "ref", bad)
    assert code == 2 and len(err) == 1
    assert "content_id does not match the manifest" in err[0]


# --- done, but look: exit 4 ---------------------------------------------------------------


def test_targets_with_every_camera_missing_is_done_but_look(capsys, tmp_path, small_epochs):
    empty = tmp_path / "empty"
    shutil.copytree(small_epochs / "e1", empty)
    for f in empty.glob("*.tif"):
        f.unlink()
    csv = tmp_path / "t.csv"
    code, out, err = run(capsys, "targets", small_epochs / "ref", empty, "--json", "--out", csv)
    assert code == 4
    assert err == [
        "look: nothing measured: no usable reading, 8 of 8 cameras failed (first: camera "
        "U01C1: no frame file U01C1.tif)"
    ]
    # Done: the outputs are there.
    assert len(json.loads(out)["cameras"]) == 8
    assert csv.read_text().startswith("id,camera,")


def test_measure_with_a_misfit_beyond_chance_is_done_but_look(capsys, tmp_path, small_epochs):
    out = tmp_path / "r"
    code, stdout, err = run(
        capsys,
        "measure",
        small_epochs / "ref",
        small_epochs / "e1",
        "--out",
        out,
        "--no-plot",
        "--zernike-order",
        "0",
        "--motion-prior",
        "none",
        "--json",
    )
    assert code == 4
    summary = json.loads(stdout)
    look = err[-1]
    m = re.fullmatch(
        r"look: reduced chi-square (\S+) is above (\S+), the 99\.9 % quantile for (\d+) "
        r"degrees of freedom: the model does not hold the readings \(sigmas were inflated "
        r"(\S+) times\)",
        look,
    )
    assert m, look
    chi2, threshold, dof = float(m[1]), float(m[2]), int(m[3])
    assert chi2 == pytest.approx(summary["reduced_chi2"], rel=1e-3)
    assert threshold == pytest.approx(stats.chi2.ppf(0.999, dof) / dof, rel=1e-2)
    assert chi2 > threshold
    assert not any(line.startswith("error") for line in err)
    for name in ("targets.csv", "fit.json", "actuators.csv", "summary.json"):
        assert (out / name).is_file()


def test_measure_whose_model_holds_exits_0(capsys, tmp_path, small_epochs):
    code, stdout, err = run(
        capsys,
        "measure",
        small_epochs / "ref",
        small_epochs / "e1",
        "--out",
        tmp_path / "r",
        "--no-plot",
        "--json",
    )
    assert code == 0, err
    assert not any(line.startswith("look") for line in err)
    assert json.loads(stdout)["reduced_chi2"] < 1.5


@pytest.mark.parametrize("dof", [5, 135, 640, 20000])
def test_misfit_reason_is_the_chi_square_quantile(dof):
    q = stats.chi2.ppf(0.999, dof) / dof
    assert misfit_reason(q * (1 - 1e-6), dof) is None
    assert misfit_reason(q * (1 + 1e-6), dof).startswith(f"reduced chi-square {q:.4g} is above")


def test_misfit_without_degrees_of_freedom_deserves_a_look():
    assert "do not test the model" in misfit_reason(math.nan, 0)
    assert "do not test the model" in misfit_reason(math.inf, 10)


# --- the console script itself ------------------------------------------------------------


def _env():
    return {**os.environ, "PYTHONPATH": str(SRC)}


def test_the_console_script_gives_one_line_and_the_exit_code(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "dishsurf", "simulate", "epoch", "-h"],
        capture_output=True,
        text=True,
        env=_env(),
        cwd=tmp_path,
        timeout=60,
    )
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr == "error: No such option: -h; see 'dishsurf simulate epoch --help'\n"


@pytest.mark.skipif(sys.platform == "win32", reason="SIGINT to a child process")
@pytest.mark.parametrize("delay_s", [0.5, 8.0], ids=["while-importing", "while-simulating"])
def test_a_real_ctrl_c_is_interrupted_and_130(tmp_path, delay_s):
    # What `python -m dishsurf demo` runs, after a line that says the interpreter is up
    # (under load its own start-up, before dishsurf is imported, takes a while; the
    # imports then take >1 s). Four exposures: the simulation of two qtt epochs then
    # takes ~30 s; with one, the whole demo took ~8 s on a fast machine and ended
    # before the signal at 8 s (exit 0, nothing on stderr).
    code = (
        "import sys; print('ready', flush=True); sys.argv[1:] = ['demo', '--exposures', '4']; "
        "from dishsurf.cli.main import run; run()"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(),
        cwd=tmp_path,
        # A suite started in the background of a shell without job control inherits
        # SIGINT ignored, which the command line rightly keeps: the child gets the
        # default, as from a terminal.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    assert proc.stdout.readline() == "ready\n"
    time.sleep(delay_s)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert (proc.returncode, err) == (130, "interrupted\n")


def test_the_demo_refuses_a_used_out_folder_before_simulating(capsys, tmp_path, monkeypatch):
    # The refusal used to come after the ~15 s simulation and measurement.
    import dishsurf.simulate.scenarios as scenarios

    def never(*args, **kwargs):
        raise AssertionError("simulated before checking --out")

    monkeypatch.setattr(scenarios, "demo_epochs", never)
    (tmp_path / "mine.txt").write_text("a user's file")
    code, out, err = run(capsys, "demo", "--out", tmp_path)
    assert code == 2 and out == ""
    assert err == [
        f"error: --out {tmp_path}: exists and is not empty; pass --force to replace it whole"
    ]
    assert (tmp_path / "mine.txt").read_text() == "a user's file"
