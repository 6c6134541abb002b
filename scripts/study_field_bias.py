"""Diagnosis: the error at the actuators split into what the solve knows and what not.

One draw of ``scripts/study_field.py`` (qtt-stereo scenario 5, still air, simulated
readings, dense solve) is solved twice with the same weights: once from its noisy
offsets, once from the noiseless ones (the truth's offsets after a perfect drift
removal). The second's error is the bias from what the model does not hold (the
true structure apart from the model's, in-surface and random normal motion); the
difference is the noise's part. Each is compared with the solve's sigma. One JSON
object on stdout.

Usage (from the repository root; ~1 min on the shared two-core machine)::

    PYTHONPATH=src .venv/bin/python scripts/study_field_bias.py --seed 0
    PYTHONPATH=src .venv/bin/python scripts/study_field_bias.py --seed 0 --prior-scale reml
    PYTHONPATH=src .venv/bin/python scripts/study_field_bias.py --seed 0 --no-inplane
"""

import argparse
import dataclasses
import json
import sys

import numpy as np

from dishsurf.design.accuracy import SCENARIOS, scenario_truth_of
from dishsurf.pipeline import default_motion_prior, measure_epoch, truth_best_fit
from dishsurf.simulate.readings import simulate_targets
from dishsurf.simulate.scenarios import random_drift
from dishsurf.simulate.truth import true_structure
from dishsurf.surface.prior_scale import scaled_priors
from dishsurf.telescope import load_telescope


def _rms(a):
    return float(np.sqrt(np.mean(np.square(a))))


def split(tel, seed, *, inplane=True, prior_factor=1.0, prior_scale=None, exposures=4):
    """Error, bias and noise parts at the actuators (mm) and their RMS over sigma."""
    sc = SCENARIOS[5]
    rng = np.random.default_rng(int(seed))
    structure = true_structure(tel, seed=1000 + int(seed), shape_error=0.3, shapes="true")
    if not inplane:
        sc = dataclasses.replace(sc, inplane_rms_m=0.0)
    truth = scenario_truth_of(tel, sc, rng, structure)
    drift = random_drift(tel, rng)
    fit = truth_best_fit(tel, truth.displacement)
    ideal = simulate_targets(tel, truth.displacement, rng=0, drift=drift, centroid_sigma_px=1e-9)
    clean = {(r.id, r.camera): np.asarray(r.offset_px) for r in ideal.rows}
    noisy = simulate_targets(
        tel,
        truth.displacement,
        rng=np.random.default_rng([int(seed), 0]),
        drift=drift,
        exposures=exposures,
    )
    rows = tuple(dataclasses.replace(r, offset_px=clean[(r.id, r.camera)]) for r in noisy.rows)
    noiseless = dataclasses.replace(noisy, rows=rows)
    prior, _ = scaled_priors(default_motion_prior(tel)[0], None, prior_factor**2)

    def solve(targets, scale):
        return measure_epoch(
            tel,
            None,
            None,
            targets=targets,
            solve_method="dense",
            motion_prior=prior,
            prior_scale=scale,
        )

    m = solve(noisy, prior_scale)
    # The same weights: the noisy solve's prior scale, fixed.
    mb = solve(noiseless, m.solution.prior_scale if prior_scale else None)
    err = m.deviation_m - fit.actuator_deviation_m
    bias = mb.deviation_m - fit.actuator_deviation_m
    sig = m.sigma_m
    return {
        "seed": int(seed),
        "prior_scale": m.solution.prior_scale,
        "reduced_chi2": m.solution.reduced_chi2,
        "error_rms_mm": _rms(err) * 1e3,
        "bias_rms_mm": _rms(bias) * 1e3,
        "noise_rms_mm": _rms(err - bias) * 1e3,
        "sigma_rms_mm": _rms(sig) * 1e3,
        "rms_error_over_sigma": _rms(err / sig),
        "rms_bias_over_sigma": _rms(bias / sig),
        "rms_noise_over_sigma": _rms((err - bias) / sig),
    }


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=0, help="the draw's seed (default 0)")
    p.add_argument(
        "--no-inplane", action="store_true", help="leave the in-surface motion out of the truth"
    )
    p.add_argument(
        "--prior-factor",
        type=float,
        default=1.0,
        help="factor on the default motion prior's RMS, 1 (default 1)",
    )
    p.add_argument(
        "--prior-scale",
        choices=("reml", "none"),
        default="none",
        help="motion prior's scale: as given (none) or estimated by REML; default none",
    )
    args = p.parse_args()
    tel = load_telescope("qtt-stereo")
    out = split(
        tel,
        args.seed,
        inplane=not args.no_inplane,
        prior_factor=args.prior_factor,
        prior_scale=None if args.prior_scale == "none" else "reml",
    )
    json.dump(out, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
