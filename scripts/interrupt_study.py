"""Study: SIGINT and SIGKILL at random moments of `simulate epoch` and `measure`.

Each trial starts a command over an existing complete output (`--force`), sends it a
signal after a random delay, then checks the output: it must be the complete old
one, the complete new one, or absent with the complete old one under `OUT.old-*`
(restored by the next command that names it). Prints one JSON object with the count
of each end state per command and signal, and the number of bad ones (must be 0).

Usage (from the repository root; about 5 s per trial)::

    .venv/bin/python scripts/interrupt_study.py --trials 60 --seed 1
"""

import argparse
import json
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from dishsurf.errors import InputError
from dishsurf.io.atomic import recover
from dishsurf.io.epoch import EPOCH_JSON, read_epoch

TEL = ["--telescope", "generic-small", "--elevation-deg", "50"]
DEFORM = ["--deformation", "normal:rms_mm=0.5,corr_m=3"]


def _default_sigint():
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _run(args, *, check=True):
    cmd = [sys.executable, "-m", "dishsurf", *map(str, args)]
    return subprocess.run(cmd, check=check, capture_output=True)


def _epoch_state(out, old_id):
    if out.exists():
        try:
            ep = read_epoch(out)
        except InputError:
            return "bad"
        if ep.failed:
            return "bad"
        return "old" if ep.content_id == old_id else "new"
    olds = list(out.parent.glob(out.name + ".old-*"))
    ok = len(olds) == 1 and (olds[0] / EPOCH_JSON).is_file()
    return "aside" if ok else "bad"


def _measure_state(out, old_csv):
    files = {"actuators.csv", "fit.json", "summary.json", "targets.csv"}
    if out.exists():
        if {p.name for p in out.iterdir()} != files:
            return "bad"
        return "old" if (out / "actuators.csv").read_bytes() == old_csv else "new"
    olds = list(out.parent.glob(out.name + ".old-*"))
    ok = len(olds) == 1 and (olds[0] / "summary.json").is_file()
    return "aside" if ok else "bad"


def main():
    """Run the trials and print the JSON summary."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=60, help="trials in all (count)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the delays and signals")
    parser.add_argument("--max-delay-s", type=float, default=12.0, help="longest delay, s")
    opts = parser.parse_args()
    rng = np.random.default_rng(opts.seed)
    d = Path(tempfile.mkdtemp(prefix="dishsurf-interrupt-"))
    _run(["simulate", "epoch", *TEL, "--reference", "--out", d / "ref"])
    sim = ["simulate", "epoch", *TEL, *DEFORM, "--reference-dir", d / "ref", "--force"]
    _run([*sim, "--seed", 2, "--out", d / "e2"])
    _run([*sim, "--seed", 3, "--out", d / "e3"])
    _run(["measure", d / "ref", d / "e2", "--out", d / "old-result", "--no-plot"])
    counts = Counter()
    started = time.perf_counter()
    for trial in range(opts.trials):
        sig = signal.SIGINT if rng.random() < 0.5 else signal.SIGKILL
        delay = rng.uniform(0.2, opts.max_delay_s)
        if trial % 2 == 0:
            kind, out = "simulate", d / "epoch"
            if not out.exists():
                shutil.copytree(d / "e2", out)
            old_id = read_epoch(out).content_id
            args = [*sim, "--seed", 3, "--out", out]
        else:
            kind, out = "measure", d / "result"
            if not out.exists():
                shutil.copytree(d / "old-result", out)
            old_csv = (d / "old-result" / "actuators.csv").read_bytes()
            args = ["measure", d / "ref", d / "e3", "--out", out, "--force", "--no-plot"]
        proc = subprocess.Popen(
            [sys.executable, "-m", "dishsurf", *map(str, args)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            # A child of a background job inherits SIGINT ignored: Ctrl-C is what we test.
            preexec_fn=_default_sigint,
        )
        time.sleep(delay)
        proc.send_signal(sig)
        proc.wait()
        state = _epoch_state(out, old_id) if kind == "simulate" else _measure_state(out, old_csv)
        finished = proc.returncode == 0
        counts[(kind, sig.name, "finished" if finished else state)] += 1
        marker = EPOCH_JSON if kind == "simulate" else "summary.json"
        recover(out, marker=marker, report=lambda line: None)
        if state == "new":  # start the next trial from the old output again
            shutil.rmtree(out)
    shutil.rmtree(d, ignore_errors=True)
    summary = {
        "trials": opts.trials,
        "seed": opts.seed,
        "seconds": round(time.perf_counter() - started, 1),
        "bad": sum(v for k, v in counts.items() if k[2] == "bad"),
        "end_states": {"/".join(k): v for k, v in sorted(counts.items())},
    }
    print(json.dumps(summary, indent=1))
    return 1 if summary["bad"] else 0


if __name__ == "__main__":
    sys.exit(main())
