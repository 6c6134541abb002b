"""Study: the error at the actuators against a camera mount's translation.

Camera mounts shift as the hub warms (~2 um/K). A shift the drift model cannot hold
reads as 2-12 um of normal motion per um (docs/accuracy.md, "Camera mount
translation"); the references at two depths (1.5 and 4 m) of the study variant
docs/examples/qtt-stereo-two-depths.toml (the default) let the drift fit hold it
(dishsurf.photogrammetry.drift.estimate_drift). Per shift level: scenario 5
of dishsurf.design.accuracy (gravity at 60 deg, 0.13 mm of unknown in-surface
motion, a true structure apart from the model, camera drift, a rigid shift) with
simulated readings, every camera's mount shifted by the level in a random direction,
read with the translation term (``fit_translation=True``) and without it; the same
draws (seeds) for both. One JSON object on stdout: per level and term the error at the
actuators (median, worst and RMS over the draws of each draw's RMS), RMS(error /
sigma) at the actuators and of the readings, and the largest level at which the
median error stays within ``--goal-mm``.

Usage (from the repository root; about 15 s per draw on the two-core machine)::

    .venv/bin/python scripts/study_mount.py --draws 10 > mount.json
    .venv/bin/python scripts/study_mount.py --draws 10 --term with > with.json
"""

import argparse
import json
import sys
import time
from pathlib import Path

from dishsurf.design.accuracy import SCENARIOS, run_scenario
from dishsurf.telescope import load_telescope

ROOT = Path(__file__).resolve().parent.parent
TERMS = {"with": True, "without": False}


def _progress(label):
    t0 = time.perf_counter()

    def report(i, n):
        print(f"{label}: draw {i}/{n}, {time.perf_counter() - t0:.0f} s", file=sys.stderr)

    return report


def study(tel, levels_um, draws, terms, seed=0):
    """Per term and level the summary of :func:`run_scenario` (mm, as its dict)."""
    out = {}
    for term in terms:
        rows = []
        for level in levels_um:
            s = run_scenario(
                tel,
                SCENARIOS[5],
                draws=draws,
                seed=seed,
                progress=_progress(f"{term} term, {level} um"),
                readings="simulated",
                mount_shift_m=level * 1e-6,
                fit_translation=TERMS[term],
            )["default"].as_dict()
            rows.append(
                {
                    "shift_um": level,
                    "error_rms_mm": s["error_rms_mm"],
                    "rms_error_over_sigma": s["rms_error_over_sigma"],
                    "readings_rms_error_over_sigma": s["readings"]["rms_error_over_sigma"],
                    "seconds_per_draw": s["seconds_per_draw"],
                }
            )
        out[term] = rows
    return out


def holds_to(rows, goal_mm):
    """The largest level up to which every level's median error is within the goal."""
    best = None
    for r in sorted(rows, key=lambda r: r["shift_um"]):
        if r["error_rms_mm"]["median"] > goal_mm:
            break
        best = r["shift_um"]
    return best


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--telescope", default=str(ROOT / "docs" / "examples" / "qtt-stereo-two-depths.toml")
    )
    ap.add_argument("--levels-um", default="0,2,5,10,20", help="Shift levels, um.")
    ap.add_argument("--draws", type=int, default=10)
    ap.add_argument("--term", choices=["both", *TERMS], default="both")
    ap.add_argument("--goal-mm", type=float, default=0.03)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    levels = [float(v) for v in args.levels_um.split(",")]
    terms = list(TERMS) if args.term == "both" else [args.term]
    tel = load_telescope(args.telescope)
    res = study(tel, levels, args.draws, terms, seed=args.seed)
    out = {
        "telescope": tel.name,
        "scenario": SCENARIOS[5].title,
        "draws": args.draws,
        "goal_mm": args.goal_mm,
        "terms": res,
        "holds_to_um": {t: holds_to(rows, args.goal_mm) for t, rows in res.items()},
    }
    json.dump(out, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
