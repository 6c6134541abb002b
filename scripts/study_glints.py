"""Study: how many glints and occlusions the integrity flags catch (dishsurf.design.glints).

Window renders of 24 targets (8-14 px images, 700-3000 DN peaks, one exposure per epoch),
each trial a reference and an epoch window with independent noise; artefacts injected
in the epoch (dishsurf.simulate.artefacts), counted against the renderer's truth. One
JSON object on stdout: per seed, the counts of every kind, of the glint and occlusion
groups, and the clean scatter of the statistics in their noise units.

Usage (from the repository root; about 1 s per 1000 trials on the two-core machine)::

    .venv/bin/python scripts/study_glints.py --per-kind 1000 --clean 4000 --seeds 3 > glints.json
"""

import argparse
import dataclasses
import json
import sys
import time

from dishsurf.design.glints import run_glint_study


def main(argv=None):
    """Run the study and print its JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-kind", type=int, default=1000, help="trials per kind (4 kinds)")
    parser.add_argument("--clean", type=int, default=4000, help="clean trials")
    parser.add_argument("--seeds", type=int, default=3, help="seeds 0 .. N-1")
    parser.add_argument("--chi2-limit", type=float, default=None, help="override CHI2_LIMIT")
    parser.add_argument("--peak-limit", type=float, default=None, help="override PEAK_LIMIT_SIGMA")
    args = parser.parse_args(argv)
    limits = {}
    if args.chi2_limit is not None:
        limits["chi2_limit"] = args.chi2_limit
    if args.peak_limit is not None:
        limits["peak_limit_sigma"] = args.peak_limit
    out = {"per_kind": args.per_kind, "clean": args.clean, "limits": limits, "seeds": []}
    for seed in range(args.seeds):
        t = time.perf_counter()
        st = run_glint_study(per_kind=args.per_kind, clean=args.clean, seed=seed, **limits)
        counts = {k: dataclasses.asdict(v) for k, v in st.counts.items()}
        counts["glint"] = dataclasses.asdict(st.glint)
        counts["occlusion"] = dataclasses.asdict(st.occlusion)
        out["seeds"].append(
            {
                "seed": seed,
                "counts": counts,
                "clean_rms": {k: round(float(v), 4) for k, v in st.clean_rms.items()},
                "seconds": round(time.perf_counter() - t, 2),
            }
        )
    json.dump(out, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
