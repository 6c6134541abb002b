"""Progress of ``dishsurf measure``: per camera, then per stage; never when piped."""

import dataclasses
import io
import itertools
import json
import subprocess
import sys

import numpy as np
import pytest
from rich.console import Console
from typer.testing import CliRunner

from dishsurf.cli.main import app
from dishsurf.cli.measure import measure_with_progress, write_measurement
from dishsurf.cli.progress import CommandProgress
from dishsurf.io.epoch import epoch_in_memory
from dishsurf.io.products import measurement_provenance
from dishsurf.photogrammetry.epoch import target_displacements
from dishsurf.pipeline import measure_epoch
from dishsurf.simulate.deformation import parse_deformation
from dishsurf.simulate.frames import render_epoch
from dishsurf.telescope import load_telescope


@pytest.fixture(scope="module")
def small_pair():
    tel = load_telescope("generic-small")
    rng = np.random.default_rng(11)
    field = parse_deformation(
        ["zernike:n=3,m=1,rms_mm=0.5"],
        focal_length_m=tel.focal_length_m,
        radius_m=tel.optics.diameter_m / 2,
        rng=rng,
    )
    ref = render_epoch(tel, exposures=2, rng=rng)
    ep = render_epoch(
        tel,
        displacement_m=field.displacement(tel.target_table.xyz_m),
        plan=ref.plan,
        exposures=2,
        rng=rng,
    )
    meta = {"elevation_deg": 50.0}
    return (
        tel,
        epoch_in_memory(tel.name, ref.frames, meta=meta),
        epoch_in_memory(tel.name, ep.frames, meta=meta),
    )


def test_cameras_report_one_by_one_failed_ones_included(small_pair):
    tel, ref, ep = small_pair
    failed = tel.cameras_mounted[1].id
    broken = dataclasses.replace(
        ep,
        sources={k: v for k, v in ep.sources.items() if k != failed},
        failed={failed: "no frame file"},
    )
    calls = []
    target_displacements(tel, ref, broken, progress=lambda done, total: calls.append((done, total)))
    n = len(tel.cameras_mounted)
    assert calls == [(k, n) for k in range(1, n + 1)]


def test_measure_reports_increasing_fractions_and_the_same_result(small_pair, tmp_path):
    tel, ref, ep = small_pair
    reports = []
    m = measure_with_progress(tel, ref, ep, lambda d, f: reports.append((d, f)))
    provenance = measurement_provenance(tel, ref, ep, m, options={})
    write_measurement(
        tmp_path / "out",
        tel,
        m,
        provenance=provenance,
        progress=lambda d, f: reports.append((d, f)),
    )
    fractions = [f for _, f in reports]
    assert all(b >= a for a, b in itertools.pairwise(fractions))
    assert 0.0 <= fractions[0] and fractions[-1] < 1.0
    cameras = [d for d, _ in reports if d.startswith("measuring targets: camera")]
    assert len(cameras) == len(tel.cameras_mounted)
    descriptions = [d for d, _ in reports]
    for stage in ("solving the surface", "solving the strokes", "drawing the figure"):
        assert stage in descriptions
    # The targets, read first and handed over, give what measure_epoch alone gives,
    # and are counted in its timings.
    direct = measure_epoch(tel, ref, ep)
    assert np.array_equal(m.strokes.stroke_mm, direct.strokes.stroke_mm)
    assert m.timings_s["targets_s"] > 0.0
    assert m.timings_s["total_s"] >= m.timings_s["targets_s"]


def test_the_bar_draws_on_a_terminal_and_never_moves_back():
    out = io.StringIO()
    console = Console(file=out, force_terminal=True, width=100)
    with CommandProgress(console, enabled=True) as bar:
        bar.update("measuring targets: camera 1 of 2", 0.25)
        bar.update("solving the surface", 0.1)  # behind: the bar keeps 0.25
        assert bar.fraction == 0.25
        bar.update("drawing the figure", 0.9)
    assert "measuring targets" in out.getvalue() or "drawing the figure" in out.getvalue()
    quiet = io.StringIO()
    with CommandProgress(Console(file=quiet), enabled=False) as bar:
        bar.update("anything", 0.5)
    assert quiet.getvalue() == ""


def test_piped_json_holds_the_json_only(tmp_path):
    common = ["simulate", "epoch", "--telescope", "generic-small", "--elevation-deg", "50"]
    runner = CliRunner()
    assert runner.invoke(app, [*common, "--reference", "--out", str(tmp_path / "r")]).exit_code == 0
    code = runner.invoke(
        app,
        [
            *common,
            "--seed",
            "2",
            "--reference-dir",
            str(tmp_path / "r"),
            "--out",
            str(tmp_path / "e"),
        ],
    ).exit_code
    assert code == 0
    result = runner.invoke(
        app,
        ["measure", str(tmp_path / "r"), str(tmp_path / "e"), "--out", str(tmp_path / "o")]
        + ["--json", "--no-plot"],
    )
    assert result.exit_code == 0, result.stderr
    json.loads(result.stdout)  # one JSON object, nothing else
    assert "measuring targets" not in result.stderr and "\x1b[" not in result.stderr


def test_the_command_line_imports_no_simulator_or_plotting():
    # `dishsurf measure` must not pay for scipy.stats (the renderer) or matplotlib
    # (only its figure needs it, and imports it then).
    code = (
        "import sys, dishsurf.cli.main; "
        "print(sorted(m for m in ('scipy.stats', 'matplotlib', 'dishsurf.simulate.frames') "
        "if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
