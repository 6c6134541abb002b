"""The whole ``dishsurf measure`` process of two versions of the code, timed in turn.

Renders a qtt reference and deformed epoch once (this version), then runs
``dishsurf measure REF EPOCH --out OUT --json --no-plot`` with the old code's
``src`` first on ``PYTHONPATH`` and with this version's, alternating, and prints one
JSON object: each version's median and the median of the per-pair ratios (new / old),
with the speed probe and the load average (the machine is shared; a ratio taken pair
by pair in one run is what compares).

Issue 11 asks for no regression against part 1 with the structure read from its file
instead of computed: run it with part 1's tree as the old code, e.g.

    git worktree add --detach /tmp/part1 f50caf3
    .venv/bin/python benchmarks/compare_measure_speed.py --old-src /tmp/part1/src --pairs 7
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from timing import probe_seconds


def _run(src, folder, out):
    env = {**os.environ, "PYTHONPATH": str(src)}
    env.pop("DISHSURF_CACHE_DIR", None)  # neither version may lean on a cache
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "dishsurf", "measure", str(folder / "ref"), str(folder / "ep")]
    cmd += ["--out", str(out), "--json", "--no-plot"]
    t = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - t
    if proc.returncode not in (0, 4):
        raise SystemExit(f"{src}: dishsurf measure exited {proc.returncode}: {proc.stderr}")
    return seconds


def _epochs(folder, new_src):
    env = {**os.environ, "PYTHONPATH": str(new_src)}
    base = [sys.executable, "-m", "dishsurf", "simulate", "epoch", "--telescope", "qtt"]
    base += ["--exposures", "4", "--roi"]
    subprocess.run(
        [*base, "--elevation-deg", "45", "--reference", "--out", str(folder / "ref")],
        env=env,
        check=True,
        capture_output=True,
    )
    subprocess.run(
        [
            *base,
            "--elevation-deg",
            "20",
            "--reference-dir",
            str(folder / "ref"),
            "--out",
            str(folder / "ep"),
            "--drift-rot-arcsec",
            "1",
            "--seed",
            "3",
        ],
        env=env,
        check=True,
        capture_output=True,
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--old-src", type=Path, required=True, help="The old code's src folder.")
    parser.add_argument("--pairs", type=int, default=7)
    args = parser.parse_args()
    new_src = Path(__file__).resolve().parents[1] / "src"
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        _epochs(folder, new_src)
        _run(args.old_src, folder, folder / "o")  # warm the file cache, both versions
        _run(new_src, folder, folder / "n")
        old, new = [], []
        for _ in range(args.pairs):
            old.append(_run(args.old_src, folder, folder / "o"))
            new.append(_run(new_src, folder, folder / "n"))
    ratios = [n / o for n, o in zip(new, old, strict=True)]
    print(
        json.dumps(
            {
                "command": "dishsurf measure REF EPOCH --out OUT --json --no-plot",
                "case": "qtt, 4 exposures, ROI readout",
                "pairs": args.pairs,
                "old_src": str(args.old_src),
                "old_median_s": statistics.median(old),
                "new_median_s": statistics.median(new),
                "ratio_new_over_old_median": statistics.median(ratios),
                "ratio_range": [min(ratios), max(ratios)],
                "speed_probe_3m_loop_s": probe_seconds(),
                "load_average_1_5_15_min": [round(v, 2) for v in os.getloadavg()],
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
