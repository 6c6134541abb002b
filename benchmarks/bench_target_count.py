"""Speed of the target-count study (seeds/000 Fig. 3); prints JSON.

Goal on the 2-core reference machine: the default study, 1000 trials x 12 counts on
the QTT layout (whole dish, zpoly), in <= 0.5 s. Also times the rigid method and the
per-unit variants. Medians of repeated runs after a warm-up (the first rigid call
imports scipy.optimize through the fitter), since the machine is shared.

    .venv/bin/python benchmarks/bench_target_count.py [--quick]
"""

from __future__ import annotations

import argparse
import json

from dishsurf.design.target_count import DEFAULT_COUNTS, target_count_study
from dishsurf.geometry.layout import PanelLayout
from timing import median_time

FOCAL_LENGTH_M = 36.3
QTT = PanelLayout(
    (6.0, 8.65, 11.15, 13.65, 15.95, 18.25, 20.7, 23.15, 25.7, 28.25, 30.95, 33.65)
    + (36.375, 39.1, 41.675, 44.25, 46.475, 48.7, 50.85, 53.0, 55.0),
    (32,) * 4 + (64,) * 4 + (128,) * 12,
)
GOAL_S = 0.5


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    args = parser.parse_args()
    repeats = 3 if args.quick else 9
    out = {}
    for method in ("zpoly", "rigid"):
        for per_unit in (False, True):

            def run(method=method, per_unit=per_unit):
                return target_count_study(
                    QTT, FOCAL_LENGTH_M, trials=1000, method=method, per_unit=per_unit
                )

            study = run()  # warm-up
            median, best = median_time(run, repeats)
            k = study.counts.index(320)
            out[f"{method}_{'per_unit' if per_unit else 'whole_dish'}"] = {
                "median_s": median,
                "min_s": best,
                "repeats": repeats,
                "trials": study.trials,
                "counts": len(DEFAULT_COUNTS),
                "goal_s": GOAL_S,
                "meets_goal": median <= GOAL_S,
                "rms_corners_320_mm": float(study.rms_corners_m[k] * 1e3),
            }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
