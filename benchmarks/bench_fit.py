"""Speed of the rigid best-fit paraboloid, own start included; prints JSON.

Goals on the 2-core reference machine: 320 points <= 10 ms, 10^6 points <= 3 s; 56,000
points beside the 0.8 s a GBT scan analysis takes with a given start.
Also times the exact normal distance of 10^7 points. Medians of repeated runs,
since the machine is shared.

    .venv/bin/python benchmarks/bench_fit.py [--quick]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from dishsurf.geometry.frames import DishPose
from dishsurf.geometry.paraboloid import normal_distance
from dishsurf.simulate.points import paraboloid_cloud
from dishsurf.surface.fit import fit_paraboloid
from timing import median_time


def _cloud(n, seed):
    # A QTT-sized dish in a scanner's frame: tilted, shifted, 0.3 mm errors.
    pose = DishPose(np.radians(25.0), np.radians(-40.0), np.array([12.0, -7.0, 30.0]))
    return paraboloid_cloud(
        n, 36.3, 110.0, pose=pose, error_m=0.5e-3, rng=np.random.default_rng(seed)
    ).points_m


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    args = parser.parse_args()
    out = {}
    for n, repeats, goal in (
        (320, 51 if not args.quick else 11, 0.010),
        # The size of a GBT laser scan; its own analysis code takes 0.8 s given a start.
        (56_000, 11 if not args.quick else 3, 0.8),
        (10**6, 5 if not args.quick else 2, 3.0),
    ):
        pts = _cloud(n, 1)
        fit = fit_paraboloid(pts)  # warm-up and a check that it is right
        median, best = median_time(lambda pts=pts: fit_paraboloid(pts), repeats)
        out[f"rigid_fit_{n}_points"] = {
            "median_s": median,
            "min_s": best,
            "repeats": repeats,
            "goal_s": goal,
            "meets_goal": median <= goal,
            "evaluations": fit.iterations,
            "focal_length_error_m": abs(fit.focal_length_m - 36.3),
        }
    pts = _cloud(10**7, 2)
    median, best = median_time(lambda: normal_distance(pts, 36.3), 3 if not args.quick else 1)
    out["normal_distance_1e7_points"] = {"median_s": median, "min_s": best}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
