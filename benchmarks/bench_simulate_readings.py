"""Speed of simulated readings on qtt (320 targets, 96 cameras; goal well under 0.5 s); JSON.

Timed: :func:`dishsurf.simulate.readings.simulate_targets` of a smooth lift with each
camera's drift, beside the machine's speed probe (:func:`timing.probe_seconds`, ~0.2 s
on a quiet machine), since the machine is shared. It was a timed test (bound 1.0 s);
a shared machine several times slower some days made that test fail without a cause.

    .venv/bin/python benchmarks/bench_simulate_readings.py [--repeats N]
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy loads BLAS

import numpy as np

from dishsurf.simulate.readings import simulate_targets
from dishsurf.simulate.scenarios import random_drift
from dishsurf.telescope import load_telescope
from timing import median_time, probe_seconds

GOAL_S = 0.5


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    tel = load_telescope("qtt")
    drift = random_drift(tel, np.random.default_rng(0))

    def lift(xyz):
        r2 = xyz[:, 0] ** 2 + xyz[:, 1] ** 2
        return np.column_stack([np.zeros(len(xyz)), np.zeros(len(xyz)), 1e-4 * r2 / 55.0**2])

    simulate_targets(tel, lift, rng=0, drift=drift)  # the first call builds the caches
    seeds = iter(range(1, 1000))
    median, best = median_time(
        lambda: simulate_targets(tel, lift, rng=next(seeds), drift=drift), args.repeats
    )
    print(json.dumps({"probe_s": probe_seconds(), "median_s": median, "min_s": best,
                      "goal_s": GOAL_S}, indent=1))  # fmt: skip


if __name__ == "__main__":
    main()
