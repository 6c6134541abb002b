"""Interrupted or killed at any file operation, a command leaves whole results only.

The writer's fault injection (``DISHSURF_FAULT_AT=k``, see :mod:`dishsurf.io.atomic`)
fails the k-th file operation of ``simulate epoch``, ``targets`` and ``measure`` on
``generic-small``, for every k until the command gets through. Afterwards each
output is in one of three states: the complete old one, the complete new one, or
no output and the complete old one under ``OUT.old-*``, which the next command
restores. A few real SIGINT and SIGKILL runs at random moments check the same
without the injection.
"""

import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from epochs_support import DEFORM, TEL
from epochs_support import cli as _cli
from epochs_support import ok as _ok

from dishsurf.errors import InputError
from dishsurf.io import atomic
from dishsurf.io.atomic import recover
from dishsurf.io.epoch import EPOCH_JSON, read_epoch


def _tree(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def _epoch_state(out, old_id, new_seed=3):
    """'old', 'new' or 'aside'; fails on anything else.

    The new epoch is told by its seed: its content id holds the time it was written.
    """
    if out.exists():
        epoch = read_epoch(out)  # complete: manifest, sizes and content id agree
        assert not epoch.failed
        if epoch.content_id == old_id:
            return "old"
        assert epoch.meta["seed"] == new_seed
        return "new"
    olds = list(out.parent.glob(out.name + ".old-*"))
    assert len(olds) == 1, "no output and no complete old one beside it"
    assert read_epoch_state_aside(olds[0]) == old_id
    return "aside"


def read_epoch_state_aside(folder):
    import json

    return json.loads((folder / EPOCH_JSON).read_text())["content_id"]


def _source(tree):
    """The content id of the epoch a measurement folder measured (its summary parses)."""
    import json

    return json.loads(tree["summary.json"])["provenance"]["epoch"]["content_id"]


def _measure_state(out, old, new):
    """'old', 'new' or 'aside', told by the epoch measured (numbers may differ in the
    last digit between an in-process run and a child's, whose BLAS runs one thread)."""
    if out.exists():
        tree = _tree(out)
        assert tree.keys() == new.keys()  # whole, and no stale file of the old run
        assert _source(tree) in (_source(old), _source(new))
        return "old" if _source(tree) == _source(old) else "new"
    olds = list(out.parent.glob(out.name + ".old-*"))
    assert len(olds) == 1
    assert _source(_tree(olds[0])) == _source(old)
    return "aside"


def _simulate_args(epochs, out, seed):
    return [
        "simulate",
        "epoch",
        *TEL,
        "--seed",
        seed,
        *DEFORM,
        "--reference-dir",
        epochs / "ref",
        "--out",
        out,
        "--force",
    ]


def _sweep(run, state, restore, *, limit=60):
    """Fail operation k = 1, 2, ... until the command gets through; check each state."""
    states = []
    for k in range(1, limit):
        code = run(k)
        s = state()
        states.append(s)
        if code == 0:
            assert s == "new"
            return states
        restore(s)
    raise AssertionError(f"the command never got through in {limit} operations")


def _fault_env(monkeypatch, k, kind="interrupt"):
    monkeypatch.setenv(atomic.FAULT_AT_ENV, str(k))
    monkeypatch.setenv(atomic.FAULT_KIND_ENV, kind)


def test_simulate_epoch_interrupted_at_every_operation(epochs, tmp_path, monkeypatch):
    out = tmp_path / "epoch"
    shutil.copytree(epochs / "e2", out)
    old_id = read_epoch(out).content_id

    def run(k):
        _fault_env(monkeypatch, k)
        code = _cli(*_simulate_args(epochs, out, 3)).exit_code
        monkeypatch.delenv(atomic.FAULT_AT_ENV)
        return code

    def restore(state):
        # Failed in the clean-up after the swap, the new epoch is whole: start again.
        if state == "new":
            shutil.rmtree(out)
            shutil.copytree(epochs / "e2", out)
        recover(out, marker=EPOCH_JSON, report=lambda line: None)
        assert _epoch_state(out, old_id) == "old"

    states = _sweep(run, lambda: _epoch_state(out, old_id), restore)
    assert len(states) >= 12  # 8 cameras' frames, truth, manifest, the swap
    assert sorted(p.name for p in tmp_path.iterdir()) == ["epoch"]


def test_measure_interrupted_at_every_operation(epochs, tmp_path, monkeypatch):
    out = tmp_path / "result"
    # The old result has a figure; the new run draws none, and no figure may stay.
    _ok(_cli("measure", epochs / "ref", epochs / "e2", "--out", out))
    old, new = _tree(out), _tree(epochs / "new-result")
    assert "measure.png" in old and "measure.png" not in new

    def run(k):
        _fault_env(monkeypatch, k)
        args = ["measure", epochs / "ref", epochs / "e3", "--out", out, "--force", "--no-plot"]
        code = _cli(*args).exit_code
        monkeypatch.delenv(atomic.FAULT_AT_ENV)
        return code

    def state():
        if out.exists() and "measure.png" in _tree(out):
            assert _tree(out).keys() == old.keys()
            assert _source(_tree(out)) == _source(old)
            return "old"
        if out.exists() and _source(_tree(out)) == _source(old):
            return "old-result"  # restored after a failure in the clean-up
        return _measure_state(out, old, new)

    def restore(s):
        if s == "new":
            shutil.rmtree(out)
            shutil.copytree(epochs / "old-result", out)
        recover(out, marker="summary.json", report=lambda line: None)
        assert state() in ("old", "old-result")

    states = _sweep(run, state, restore)
    assert len(states) >= 7


def test_targets_interrupted_at_every_operation(epochs, tmp_path, monkeypatch):
    out = tmp_path / "t.csv"
    shutil.copy(epochs / "old.csv", out)
    old, new = (epochs / "old.csv").read_bytes(), (epochs / "new.csv").read_bytes()
    assert old != new

    def run(k):
        _fault_env(monkeypatch, k)
        code = _cli("targets", epochs / "ref", epochs / "e3", "--out", out).exit_code
        monkeypatch.delenv(atomic.FAULT_AT_ENV)
        return code

    def state():
        data = out.read_bytes()
        assert data in (old, new)
        return "old" if data == old else "new"

    states = _sweep(run, state, lambda s: out.write_bytes(old))
    assert len(states) == 3  # the write, the rename, then through


def _default_sigint():
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _subprocess(args, env=None):
    return subprocess.Popen(
        [sys.executable, "-m", "dishsurf", *[str(a) for a in args]],
        env={**os.environ, **(env or {})},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        # A child of a background job inherits SIGINT ignored: Ctrl-C is what we test.
        preexec_fn=_default_sigint,
    )


def test_simulate_epoch_killed_at_every_operation(epochs, tmp_path):
    out = tmp_path / "epoch"
    shutil.copytree(epochs / "e2", out)
    old_id = read_epoch(out).content_id
    states = []
    for k in range(1, 60):
        env = {atomic.FAULT_AT_ENV: str(k), atomic.FAULT_KIND_ENV: "kill"}
        proc = _subprocess(_simulate_args(epochs, out, 3), env)
        proc.communicate(timeout=120)
        states.append(_epoch_state(out, old_id))
        if proc.returncode == 0:
            break
        assert proc.returncode == -signal.SIGKILL
        if states[-1] == "new":  # killed in the clean-up after the swap
            shutil.rmtree(out)
            shutil.copytree(epochs / "e2", out)
        # A partial folder is never read as an epoch: the staging one lacks its marker
        # until its last file, and then it is complete.
        for staging in tmp_path.glob("epoch.tmp-*"):
            if not (staging / EPOCH_JSON).exists():
                with pytest.raises(InputError, match="not a complete epoch"):
                    read_epoch(staging)
        recover(out, marker=EPOCH_JSON, report=lambda line: None)
        assert _epoch_state(out, old_id) == "old"
    assert states[-1] == "new"
    assert "aside" in states  # killed between the two renames: the old one waits aside


def test_measure_killed_at_every_operation(epochs, tmp_path):
    out = tmp_path / "result"
    shutil.copytree(epochs / "old-result", out)
    old, new = _tree(epochs / "old-result"), _tree(epochs / "new-result")
    states = []
    for k in range(1, 60):
        env = {atomic.FAULT_AT_ENV: str(k), atomic.FAULT_KIND_ENV: "kill"}
        args = ["measure", epochs / "ref", epochs / "e3", "--out", out, "--force", "--no-plot"]
        proc = _subprocess(args, env)
        proc.communicate(timeout=120)
        states.append(_measure_state(out, old, new))
        if proc.returncode == 0:
            break
        assert proc.returncode == -signal.SIGKILL
        if states[-1] == "new":  # killed in the clean-up after the swap
            shutil.rmtree(out)
            shutil.copytree(epochs / "old-result", out)
        recover(out, marker="summary.json", report=lambda line: None)
        assert _measure_state(out, old, new) == "old"
    assert states[-1] == "new" and "aside" in states


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_real_signals_at_random_moments(epochs, tmp_path, sig):
    """Two runs per command, each signalled at a random moment of its life."""
    rng = np.random.default_rng(sig)
    out = tmp_path / "epoch"
    shutil.copytree(epochs / "e2", out)
    old_id = read_epoch(out).content_id
    result = tmp_path / "result"
    shutil.copytree(epochs / "old-result", result)
    old, new = _tree(epochs / "old-result"), _tree(epochs / "new-result")
    for _ in range(2):
        for args, check in (
            (_simulate_args(epochs, out, 3), lambda: _epoch_state(out, old_id)),
            (
                ["measure", epochs / "ref", epochs / "e3", "--out", result, "--force", "--no-plot"],
                lambda: _measure_state(result, old, new),
            ),
        ):
            proc = _subprocess(args)
            time.sleep(rng.uniform(0.5, 4.0))
            proc.send_signal(sig)
            _, err = proc.communicate(timeout=120)
            assert b"Traceback" not in err, err.decode(errors="replace")[-800:]  # one line, 130
            check()
            recover(out, marker=EPOCH_JSON, report=lambda line: None)
            recover(result, marker="summary.json", report=lambda line: None)
            check()
