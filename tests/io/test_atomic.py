"""The atomic writer: whole files and folders, or the old ones, whatever happens."""

import os
import signal
import subprocess
import sys
import textwrap

import pytest

from dishsurf.errors import InputError
from dishsurf.io import atomic
from dishsurf.io.atomic import (
    FolderWriter,
    check_output_file,
    check_output_folder,
    recover,
    require_complete,
    write_json,
    write_text,
)


def _tree(folder):
    """Every file under ``folder`` with its bytes."""
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


def test_write_text_replaces_whole_and_leaves_no_temporary(tmp_path):
    p = tmp_path / "a.csv"
    write_text(p, "old\n")
    write_text(p, "new\n")
    assert p.read_text() == "new\n"
    assert [q.name for q in tmp_path.iterdir()] == ["a.csv"]


def test_write_json_has_no_nan_or_infinity(tmp_path):
    p = write_json(tmp_path / "a.json", {"a": float("nan"), "b": [1.0, float("inf")], "c": 2})
    assert p.read_text().split() == [
        "{",
        '"a":',
        "null,",
        '"b":',
        "[",
        "1.0,",
        "null",
        "],",
        '"c":',
        "2",
        "}",
    ]


def test_missing_parent_is_one_line_naming_the_option(tmp_path):
    with pytest.raises(InputError, match=r"^--residuals .*: the folder .* does not exist"):
        write_text(tmp_path / "no" / "a.csv", "x", option="--residuals")


def test_folder_writer_swaps_whole_folder_and_drops_stale_files(tmp_path):
    out = tmp_path / "out"
    with FolderWriter(out, marker="summary.json") as w:
        w.write_text("measure.png", "figure")
        w.write_text("summary.json", "{}")
    with FolderWriter(out, marker="summary.json") as w:
        w.write_text("summary.json", '{"run": 2}')
    # The second run drew no figure: the first run's figure does not stay beside it.
    assert _tree(out) == {"summary.json": b'{"run": 2}'}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_folder_writer_keeps_old_folder_on_error(tmp_path):
    out = tmp_path / "out"
    with FolderWriter(out, marker="m") as w:
        w.write_text("m", "old")
    with pytest.raises(ZeroDivisionError), FolderWriter(out, marker="m") as w:
        w.write_text("a", "half")
        _ = 1 / 0
    assert _tree(out) == {"m": b"old"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_folder_without_marker_is_not_committed(tmp_path):
    with pytest.raises(RuntimeError, match="completion marker m was not written"):
        with FolderWriter(tmp_path / "out", marker="m") as w:
            w.write_text("a", "x")
    assert not (tmp_path / "out").exists()


def test_file_after_marker_is_refused(tmp_path):
    with pytest.raises(RuntimeError, match="after the completion marker"):
        with FolderWriter(tmp_path / "out", marker="m") as w:
            w.write_text("m", "x")
            w.write_text("late", "x")


def test_recover_restores_old_folder_left_between_renames(tmp_path, capsys):
    out = tmp_path / "out"
    old = tmp_path / "out.old-999999999-deadbeef"  # a pid that cannot run
    old.mkdir()
    (old / "m").write_text("old")
    (tmp_path / "out.tmp-999999999-deadbeef").mkdir()
    assert recover(out, marker="m") == old
    assert _tree(out) == {"m": b"old"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert capsys.readouterr().err.strip().startswith(f"restored {out} from out.old-")


def test_require_complete(tmp_path):
    (tmp_path / "e").mkdir()
    with pytest.raises(InputError, match=r"^.*e: not a complete epoch \(no epoch.json\)"):
        require_complete(tmp_path / "e", "epoch.json", what="epoch")
    with pytest.raises(InputError, match="no such epoch folder"):
        require_complete(tmp_path / "f", "epoch.json", what="epoch")


def test_output_file_equal_to_or_inside_an_input_is_refused(tmp_path):
    cloud = tmp_path / "s.csv"
    cloud.write_text("1,2,3\n")
    epoch = tmp_path / "e1"
    epoch.mkdir()
    with pytest.raises(InputError, match=r"^--residuals .*s.csv: that is the input"):
        check_output_file(cloud, inputs=[cloud], option="--residuals")
    with pytest.raises(InputError, match="inside the input folder"):
        check_output_file(epoch / "epoch.json", inputs=[epoch], option="--out")
    check_output_file(tmp_path / "r.csv", inputs=[cloud, epoch])


def test_output_folder_rules(tmp_path):
    ref, e1, out = tmp_path / "ref", tmp_path / "e1", tmp_path / "out"
    for d in (ref, e1, out):
        d.mkdir()
    (out / "old.csv").write_text("x")
    with pytest.raises(InputError, match="is the input"):
        check_output_folder(ref, inputs=[ref, e1], force=True)
    with pytest.raises(InputError, match="lies inside the input"):
        check_output_folder(e1 / "r", inputs=[ref, e1], force=True)
    with pytest.raises(InputError, match="holds the input"):
        check_output_folder(tmp_path, inputs=[ref, e1], force=True)
    with pytest.raises(InputError, match="not empty; pass --force"):
        check_output_folder(out, inputs=[ref, e1])
    check_output_folder(out, inputs=[ref, e1], force=True)
    check_output_folder(tmp_path / "new", inputs=[ref, e1])


_WRITER = textwrap.dedent(
    """
    import sys
    from dishsurf.io.atomic import FolderWriter, write_text
    out, run = sys.argv[1], sys.argv[2]
    with FolderWriter(out, marker="summary.json") as w:
        for i in range(3):
            w.write_text(f"f{i}.csv", f"{run}-{i}\\n" * 1000)
        w.write_text("summary.json", run)
    write_text(out + ".csv", (run + "\\n") * 1000)
    """
)


def _run_writer(tmp_path, run, env=None):
    return subprocess.run(
        [sys.executable, "-c", _WRITER, str(tmp_path / "out"), run],
        env={**os.environ, **(env or {})},
        capture_output=True,
        text=True,
        check=False,
    )


def _state(tmp_path):
    """``old``, ``new`` or ``aside`` (no OUT, the complete old under OUT.old-*)."""
    out = tmp_path / "out"
    if out.exists():
        tree = _tree(out)
        runs = {v.decode().split("-")[0].strip() for v in tree.values()}
        assert set(tree) == {"f0.csv", "f1.csv", "f2.csv", "summary.json"}, tree.keys()
        assert len(runs) == 1, runs
        return runs.pop()
    olds = list(tmp_path.glob("out.old-*"))
    assert len(olds) == 1
    assert (olds[0] / "summary.json").read_text() == "old"
    return "aside"


@pytest.mark.parametrize("kind", ["interrupt", "kill"])
def test_fault_at_every_operation_leaves_one_of_three_states(tmp_path, kind):
    first = _run_writer(tmp_path, "old")
    assert first.returncode == 0, first.stderr
    states = set()
    k = 1
    while True:
        result = _run_writer(tmp_path, "new", {"DISHSURF_FAULT_AT": str(k), "DISHSURF_FAULT": kind})
        state = _state(tmp_path)
        states.add(state)
        csv = (tmp_path / "out.csv").read_text().split()
        assert set(csv) in ({"old"}, {"new"})  # the file: whole old or whole new
        if result.returncode == 0:
            assert state == "new"
            break
        # Python ends on an uncaught KeyboardInterrupt as if killed by SIGINT.
        expected = -signal.SIGKILL if kind == "kill" else -signal.SIGINT
        assert result.returncode == expected, result.stderr
        # The next run restores or cleans up, then writes the new folder whole.
        restore = _run_writer(tmp_path, "old")
        assert restore.returncode == 0
        assert _state(tmp_path) == "old"
        assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "out.csv"]
        k += 1
    assert k >= 7  # staging, 4 files, 2 renames, removal, the csv's write and rename
    assert "old" in states
    if kind == "kill":
        assert "aside" in states


def test_operation_counter_counts_without_fault(monkeypatch, tmp_path):
    monkeypatch.delenv("DISHSURF_FAULT_AT", raising=False)
    before = atomic._operations
    write_text(tmp_path / "a", "x")
    assert atomic._operations - before == 2  # the write and the rename
