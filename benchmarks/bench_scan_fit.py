"""Speed of the robust rigid fit of laser-scanner clouds, consensus start included; JSON.

Goals on the 2-core reference machine (speed probe ~0.2 s): the robust fit of a 56,000
point off-axis 100 m section with 2 % of its points on other structures <= 0.3 s, and
of 10^6 points <= 3 s. The probe (``timing.probe_seconds``) says how fast the machine
ran today, so figures from different days can be compared: the goals scale with it
(``goal_at_probe_s`` = goal x probe / 0.2 s, the probe the mean of the one before and
the one after the runs), and ``meets_goal`` compares the median with that. Medians of
repeated runs; ``cpu_median_s`` is the median processor time of a fit (all threads),
which a busy machine inflates much less than the wall time.

    .venv/bin/python benchmarks/bench_scan_fit.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from dishsurf.simulate.scan import scan_cloud
from dishsurf.surface.consensus import consensus_start
from dishsurf.surface.fit import fit_paraboloid
from timing import median_time, probe_seconds

# The probe of the machine the goals were set on, s.
REFERENCE_PROBE_S = 0.2


def cpu_median(func, repeats):
    """Median processor time (all threads of the process) of ``repeats`` calls, s."""
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        func()
        times.append(time.process_time() - t0)
    return statistics.median(times)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    args = parser.parse_args()
    out = {"probe_s": probe_seconds()}
    for n, repeats, goal in ((56_000, 11 if not args.quick else 3, 0.3), (10**6, 3, 3.0)):
        cloud = scan_cloud(n_points=n, structure_fraction=0.02, seed=1)
        pts = cloud.points_m
        fit = fit_paraboloid(pts, robust=True)  # warm-up and a check that it is right
        median, best = median_time(lambda pts=pts: fit_paraboloid(pts, robust=True), repeats)
        cpu = cpu_median(lambda pts=pts: fit_paraboloid(pts, robust=True), repeats)
        centred = (pts - pts.mean(axis=0)) / 50.0
        cons_median, _ = median_time(lambda c=centred: consensus_start(c), repeats)
        out[f"robust_rigid_fit_{len(pts)}_points"] = {
            "median_s": median,
            "min_s": best,
            "cpu_median_s": cpu,
            "consensus_median_s": cons_median,
            "repeats": repeats,
            "goal_s": goal,
            "evaluations": fit.iterations,
            "robust_rounds": fit.extra["robust_rounds"],
            "focal_length_error_m": abs(fit.focal_length_m - cloud.focal_length_scanned_m),
            "n_rejected": fit.n_rejected,
            "n_outliers_true": int(cloud.outlier.sum()),
        }
    out["probe_after_s"] = probe_seconds()
    probe = 0.5 * (out["probe_s"] + out["probe_after_s"])
    for key, value in out.items():
        if key.startswith("robust_rigid_fit_"):
            value["goal_at_probe_s"] = value["goal_s"] * probe / REFERENCE_PROBE_S
            value["meets_goal"] = value["median_s"] <= value["goal_at_probe_s"]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
