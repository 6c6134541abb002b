"""No hidden state: results pickle whole, and nothing lands in the home directory unasked."""

from __future__ import annotations

import dataclasses
import math
import os
import pickle
import stat
import subprocess
import sys

import numpy as np
import pytest

from dishsurf.cache import CACHE_ENV
from dishsurf.io.epoch import read_epoch
from dishsurf.pipeline import measure_epoch
from dishsurf.telescope import load_telescope


@pytest.fixture(scope="module")
def small(epochs):
    """The session's generic-small reference and epoch (tests/conftest.py), read."""
    tel = load_telescope("generic-small")
    return tel, read_epoch(epochs / "ref", telescope=tel), read_epoch(epochs / "e2", telescope=tel)


def _same(a, b, path="result"):
    """Assert that two results hold the same values, all the way down."""
    assert type(a) is type(b), f"{path}: {type(a).__name__} != {type(b).__name__}"
    if isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, path
        assert np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"), path
    elif dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            _same(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _same(a[k], b[k], f"{path}[{k!r}]")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{path}[{i}]")
    elif isinstance(a, float):
        assert a == b or (math.isnan(a) and math.isnan(b)), path
    else:
        assert a == b, path


def test_an_epoch_measurement_pickles_and_unpickles_whole(small):
    tel, ref, ep = small
    m = measure_epoch(tel, ref, ep)
    back = pickle.loads(pickle.dumps(m))
    _same(m, back)
    # Spelled out for the figures a caller acts on.
    assert np.array_equal(back.strokes.stroke_mm, m.strokes.stroke_mm)
    assert np.array_equal(back.deviation_m, m.deviation_m)
    assert np.array_equal(back.sigma_m, m.sigma_m, equal_nan=True)
    assert back.strokes.flags == m.strokes.flags
    # The unpickled solution still evaluates its modes (the load modes' memo is rebuilt
    # empty) and gives the same surface.
    xyz = m.actuator_xyz_m
    assert np.array_equal(back.solution.normal(xyz), m.solution.normal(xyz))


def test_measure_succeeds_with_a_read_only_home_and_writes_nothing_there(tmp_path):
    from typer.testing import CliRunner

    from dishsurf.cli.main import app

    common = ["simulate", "epoch", "--telescope", "generic-small", "--elevation-deg", "50"]
    for args in (
        ["--reference", "--seed", "1", "--out", tmp_path / "ref"],
        ["--seed", "2", "--deformation", "zernike:n=3,m=1,rms_mm=0.5"]
        + ["--reference-dir", tmp_path / "ref", "--out", tmp_path / "e1"],
    ):
        result = CliRunner().invoke(app, [str(a) for a in common + args])
        assert result.exit_code == 0, result.stderr
    home = tmp_path / "home"
    home.mkdir()
    home.chmod(stat.S_IRUSR | stat.S_IXUSR)
    env = {k: v for k, v in os.environ.items() if k not in (CACHE_ENV, "XDG_CACHE_HOME")}
    env["HOME"] = str(home)
    # matplotlib keeps its own font cache under the home; that is matplotlib's choice,
    # not dishsurf's, so it is sent elsewhere to test what dishsurf writes.
    env["MPLCONFIGDIR"] = str(tmp_path / "mpl")
    cmd = [sys.executable, "-m", "dishsurf", "measure", tmp_path / "ref", tmp_path / "e1"]
    try:
        proc = subprocess.run(
            [*map(str, cmd), "--out", str(tmp_path / "out")],
            env=env,
            capture_output=True,
            text=True,
            timeout=600,
            check=False,
        )
        written = list(home.rglob("*"))
    finally:
        home.chmod(stat.S_IRWXU)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "out" / "actuators.csv").exists()
    # Run as root the mode bits do not stop a write, so look for one too.
    assert written == []


def test_the_library_leaves_blas_threads_alone_and_the_command_line_sets_one():
    code = (
        "import os, sys; import dishsurf.pipeline; a = os.environ.get('OPENBLAS_NUM_THREADS'); "
        "import dishsurf.cli.main; print(a, os.environ.get('OPENBLAS_NUM_THREADS'))"
    )
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    ).stdout
    # The command line's call comes after numpy was loaded here, so it sets the
    # variable for the processes it starts; run as `dishsurf` it comes first.
    assert out.split() == ["None", "1"]
