"""Nothing lost: outputs never over an input, a full folder only with --force.

Each case asserts the exit code, the one-line message, and that the user's files are
byte-identical afterwards.
"""

import shutil

import pytest
from epochs_support import DEFORM, TEL, cli, ok


def _snapshot(*folders):
    out = {}
    for folder in folders:
        paths = [folder] if folder.is_file() else sorted(folder.rglob("*"))
        out.update({str(p): p.read_bytes() for p in paths if p.is_file()})
    return out


def _refused(result, message):
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1, result.output
    assert lines[0].startswith("error: ") and message in lines[0], lines[0]


@pytest.fixture
def work(epochs, tmp_path):
    """A private copy of the shared epochs, for the tests that change them."""
    for name in ("ref", "e2", "old-result"):
        shutil.copytree(epochs / name, tmp_path / name)
    (tmp_path / "e3").symlink_to(epochs / "e3")  # read only
    return tmp_path


def test_simulate_into_an_existing_epoch_needs_force(work):
    before = _snapshot(work / "e2")
    args = ["simulate", "epoch", *TEL, "--seed", 9, *DEFORM, "--reference-dir", work / "ref"]
    _refused(cli(*args, "--out", work / "e2"), "exists and is not empty; pass --force")
    assert _snapshot(work / "e2") == before
    ok(cli(*args, "--out", work / "e2", "--force"))
    assert _snapshot(work / "e2") != before


# The refused cases run on the shared epochs themselves: they must leave them as they were.


def test_simulate_over_its_reference_is_refused_even_with_force(epochs):
    before = _snapshot(epochs / "ref")
    args = ["simulate", "epoch", *TEL, *DEFORM, "--reference-dir", epochs / "ref", "--force"]
    _refused(cli(*args, "--out", epochs / "ref"), "is the input")
    _refused(cli(*args, "--out", epochs / "ref" / "sub"), "lies inside the input")
    assert _snapshot(epochs / "ref") == before


def test_simulate_reference_over_a_reference_needs_force(epochs):
    before = _snapshot(epochs / "ref")
    _refused(
        cli("simulate", "epoch", *TEL, "--reference", "--out", epochs / "ref"),
        "exists and is not empty",
    )
    assert _snapshot(epochs / "ref") == before


def test_targets_out_inside_an_epoch_is_refused(epochs):
    before = _snapshot(epochs / "ref", epochs / "e2")
    result = cli("targets", epochs / "ref", epochs / "e2", "--out", epochs / "e2" / "epoch.json")
    _refused(result, "inside the input folder")
    assert _snapshot(epochs / "ref", epochs / "e2") == before


@pytest.mark.parametrize(
    ("where", "message"),
    [("e2", "is the input"), ("ref/res", "lies inside the input"), (".", "holds the input")],
)
def test_measure_out_over_inputs_is_refused(epochs, where, message):
    before = _snapshot(epochs / "ref", epochs / "e2")
    out = epochs / where
    result = cli("measure", epochs / "ref", epochs / "e2", "--out", out, "--force", "--no-plot")
    _refused(result, message)
    assert _snapshot(epochs / "ref", epochs / "e2") == before


def test_measure_into_an_old_result_needs_force_and_leaves_nothing_stale(work):
    old = work / "old-result"
    (old / "notes.txt").write_text("a user's file in an old result\n")
    before = _snapshot(old)
    args = ["measure", work / "ref", work / "e3", "--out", old, "--no-plot"]
    _refused(cli(*args), "exists and is not empty; pass --force")
    assert _snapshot(old) == before
    ok(cli(*args, "--force"))
    names = sorted(p.name for p in old.iterdir())
    assert names == ["actuators.csv", "fit.json", "summary.json", "targets.csv"]


@pytest.mark.parametrize(("first", "second"), [("ref", "ref"), ("e2", "ref")])
def test_same_or_swapped_epochs_are_refused(epochs, tmp_path, first, second):
    before = _snapshot(epochs / "ref", epochs / "e2")
    args = ["measure", epochs / first, epochs / second, "--out", tmp_path / "r", "--no-plot"]
    _refused(cli(*args), "same epoch" if first == second else "swapped")
    assert _snapshot(epochs / "ref", epochs / "e2") == before
    assert not (tmp_path / "r").exists()


def test_reader_refuses_a_folder_without_its_manifest(work):
    (work / "e2" / "epoch.json").unlink()
    result = cli("targets", work / "ref", work / "e2")
    _refused(result, "not a complete epoch (no epoch.json)")
