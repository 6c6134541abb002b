"""Figures drawn in a second process started early, and drawn here when it fails."""

import os
from pathlib import Path

import pytest

from dishsurf.plot.background import FigureProcess

SUPPORT = "figure_process_support"


@pytest.fixture(autouse=True)
def importable(monkeypatch):
    # The other process imports the target by name: let it find this folder.
    here = str(Path(__file__).parent)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([here, os.environ.get("PYTHONPATH", "")]))


def test_the_figure_is_drawn_in_the_other_process(tmp_path):
    path = tmp_path / "pid"
    with FigureProcess(f"{SUPPORT}:write_pid") as fig:
        assert fig.draw(path) is None
    assert path.read_text() != str(os.getpid())


def test_a_process_that_cannot_draw_leaves_it_to_this_one(tmp_path):
    path = tmp_path / "pid"
    with FigureProcess(f"{SUPPORT}:only_in") as fig:
        fig.draw(path, os.getpid())
    assert path.read_text() == str(os.getpid())


def test_a_target_that_is_not_there_is_drawn_here_and_fails_here(tmp_path):
    with FigureProcess("dishsurf.plot.no_such_module:plot") as fig, pytest.raises(ImportError):
        fig.draw(tmp_path / "x")


def test_errors_of_the_figure_itself_are_raised_here(tmp_path):
    with FigureProcess(f"{SUPPORT}:refuse") as fig, pytest.raises(ValueError, match="cannot draw"):
        fig.draw(tmp_path / "x")


def test_an_unused_process_is_stopped():
    fig = FigureProcess(f"{SUPPORT}:write_pid")
    proc = fig._proc
    assert proc.poll() is None  # waiting for its arguments
    fig.close()
    assert proc.poll() is not None
    fig.close()  # twice is fine
