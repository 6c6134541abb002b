"""Study: the error at the actuators against truths the model does not know.

Two studies (dishsurf.design.accuracy), one JSON object on stdout:

* ``scenarios``: the four numbered scenarios of docs/accuracy.md, each with a true
  structure apart from the model (other shape tables and seed, p = 30 % shape error),
  unknown in-surface motion, camera drift and a rigid shift; per scenario the error
  at the actuators, the part of the truth outside the basis, RMS(error / sigma), with
  the default Zernike order (6), order 8 and the cross-validated order;
* ``wrong_model``: the truth is the model's own structure wrong by p = 10, 30 and
  100 %, solved with the default model, without its Zernike modes and without its
  motion prior, so that what each of them takes is seen;
* ``inplane``: scenarios 1 and 2 with 0.10 and 0.15 mm of unknown in-surface motion,
  beyond what the default motion prior states (the case of "See what one view
  cannot");
* ``uncertainty``: scenarios 1-3 solved with the default motion prior, with one
  widened by the structure file's stated uncertainty at the epoch's elevation (each
  gravity case's ``uncertainty x |law factor| x its 3-D RMS``, over the file's
  ``uncertainty_length_m``), the naive way a solve could use it, and with the
  structure prior (``measure_epoch(structure_prior=True)``: the same shape error,
  only its part beyond the span of the modes, beside the default prior);
  ``--truth-length-m`` gives the truth's shape errors another correlation length
  (the file's 13.75 m, say, where the truth's default is 22 m).

Usage (from the repository root; about 15 s per draw on the two-core machine)::

    .venv/bin/python scripts/study_accuracy.py --draws 10 > accuracy.json
    .venv/bin/python scripts/study_accuracy.py --study wrong_model --draws 4
    .venv/bin/python scripts/study_accuracy.py --study inplane --draws 5
    .venv/bin/python scripts/study_accuracy.py --study uncertainty --draws 5
    .venv/bin/python scripts/study_accuracy.py --study uncertainty --draws 5 --truth-length-m 13.75
"""

import argparse
import json
import math
import sys
import time

import numpy as np

from dishsurf.design.accuracy import SCENARIOS, run_scenario, summarise
from dishsurf.structure.model import gravity_factor
from dishsurf.surface.random_motion import MotionPrior
from dishsurf.telescope import load_telescope

SCENARIO_SOLVES = {
    "default": {},
    "zernike_8": {"zernike_order": 8},
    "zernike_cv": {"zernike_order": "cv"},
}
WRONG_MODEL_SOLVES = {
    "default": {},
    "no_zernike": {"zernike_order": 0},
    "no_motion_prior": {"motion_prior": None},
}


def _progress(label):
    t0 = time.perf_counter()

    def report(i, n):
        print(f"{label}: draw {i}/{n}, {time.perf_counter() - t0:.0f} s", file=sys.stderr)

    return report


def widened_prior(tel, elevation_deg):
    """The telescope's motion prior widened by its structure file's gravity uncertainty."""
    model = tel.structure_model
    base = tel.motion_prior
    var = (base.normal_rms_mm * 1e-3) ** 2
    lengths = []
    for case in model.cases:
        if case.law.startswith("gravity") and case.uncertainty > 0:
            k = gravity_factor(case.law, elevation_deg, model.rigging_elevation_deg)
            rms = float(np.sqrt(np.mean(np.sum(np.asarray(case.displacement_m) ** 2, axis=1))))
            var += (case.uncertainty * abs(k) * rms) ** 2
            lengths.append(case.uncertainty_length_m)
    length = max(lengths) if lengths else base.normal_length_m
    return MotionPrior(math.sqrt(var), length, base.inplane_rms_mm * 1e-3, base.inplane_length_m)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--study",
        choices=("scenarios", "wrong_model", "inplane", "uncertainty", "all"),
        default="all",
    )
    parser.add_argument("--draws", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--exposures", type=int, default=4)
    parser.add_argument("--telescope", default="qtt")
    parser.add_argument("--scenarios", default="1,2,3,4", help="Comma-separated numbers.")
    parser.add_argument(
        "--truth-length-m",
        type=float,
        default=None,
        help="Correlation length of the truth's shape errors (uncertainty study).",
    )
    parser.add_argument("--readings", choices=("rendered", "simulated"), default="rendered")
    args = parser.parse_args()
    tel = load_telescope(args.telescope)
    out = {"telescope": tel.name, "draws": args.draws, "exposures": args.exposures}
    if args.study in ("scenarios", "all"):
        out["scenarios"] = {}
        for k in (int(s) for s in args.scenarios.split(",")):
            res = run_scenario(
                tel,
                SCENARIOS[k],
                draws=args.draws,
                seed=args.seed,
                exposures=args.exposures,
                solves=SCENARIO_SOLVES,
                progress=_progress(f"scenario {k}"),
            )
            out["scenarios"][str(k)] = summarise(res)
    if args.study in ("inplane", "all"):
        out["inplane"] = {}
        for k in (1, 2):
            for rms_mm in (0.10, 0.15):
                res = run_scenario(
                    tel,
                    SCENARIOS[k],
                    draws=args.draws,
                    seed=args.seed,
                    exposures=args.exposures,
                    inplane_rms_m=rms_mm * 1e-3,
                    progress=_progress(f"scenario {k}, {rms_mm} mm in surface"),
                )
                out["inplane"][f"{k}, {rms_mm:.2f} mm"] = summarise(res)["default"]
    if args.study in ("uncertainty", "all"):
        out["uncertainty"] = {}
        for k in (int(s) for s in args.scenarios.split(",")):
            prior = widened_prior(tel, SCENARIOS[k].elevation_deg)
            sc = SCENARIOS[k]
            conditions = {
                "epoch": {
                    "elevation_deg": sc.elevation_deg,
                    "gradient_k_per_m": sc.gradient_k_per_m,
                    "front_to_back_k": sc.front_to_back_k,
                    "wind_speed_m_s": sc.wind_m_s,
                    "wind_azimuth_deg": sc.wind_azimuth_deg,
                },
                "reference": {"elevation_deg": tel.frame.rigging_elevation_deg},
            }
            res = run_scenario(
                tel,
                sc,
                draws=args.draws,
                seed=args.seed,
                exposures=args.exposures,
                shape_error_length_m=args.truth_length_m,
                readings=args.readings,
                solves={
                    "default": {},
                    "widened": {"motion_prior": prior},
                    "structure_prior": {"structure_prior": True, "conditions": conditions},
                },
                progress=_progress(f"scenario {k}, widened and structure prior"),
            )
            out["uncertainty"][str(k)] = {
                "widened_prior_mm": prior.as_dict_mm(),
                **summarise(res),
            }
    if args.study in ("wrong_model", "all"):
        out["wrong_model"] = {}
        for p in (0.1, 0.3, 1.0):
            res = run_scenario(
                tel,
                SCENARIOS[2],
                draws=args.draws,
                seed=args.seed,
                exposures=args.exposures,
                shape_error=p,
                model_shapes=True,
                solves=WRONG_MODEL_SOLVES,
                progress=_progress(f"wrong by {p:.0%}"),
            )
            out["wrong_model"][f"{p:.0%}"] = summarise(res)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
