"""Study: the averaging gain at the actuators predicted from the solve's propagation.

For draws of ``scripts/study_field.py`` (qtt-stereo scenario 5, 0.1 px of jitter per
exposure at 4, 16 and 64 exposures, simulated readings, dense solve with the REML
prior scale), the turbulence's share of the actuators' variance is propagated
through the solve itself: offsets drawn from the turbulence covariance the solve
states (``Readings.turbulence``: the correlated part between a camera's sight lines
and its share of each reading's sigma) are solved with the same weights and prior
scale, and their mean square at the actuators after the best-fit paraboloid is the
share (the solve is linear in the offsets). The gain from 4 to n exposures is the
square root of the ratio of the shares; the measured one is ``study_field.py``'s.
One JSON object on stdout.

Usage (from the repository root; ~3 min per draw on the shared two-core machine)::

    PYTHONPATH=src .venv/bin/python scripts/study_field_gain.py --draws 3 > gain.json
"""

import argparse
import dataclasses
import json
import math
import sys
import time

import numpy as np

from dishsurf.design.accuracy import SCENARIOS, scenario_truth_of
from dishsurf.pipeline import USABLE_FLAGS, measure_epoch
from dishsurf.simulate.atmosphere import Air, Weather, ar1_variance_factor, local_up
from dishsurf.simulate.readings import simulate_targets
from dishsurf.simulate.scenarios import random_drift
from dishsurf.simulate.truth import true_structure
from dishsurf.surface.turbulence_errors import turbulence_offset_covariance
from dishsurf.telescope import load_telescope

EXPOSURES = (4, 16, 64)
LEVEL_PX = 0.1


def _turbulence_sample(tel, targets, rng):
    """Offsets drawn from the turbulence covariance the readings state, usable rows."""
    w = targets.weather
    rows = [i for i, r in enumerate(targets.rows) if set(r.flags) <= USABLE_FLAGS]
    cams = [tel.camera(targets.rows[i].camera).camera for i in rows]
    tt = tel.target_table
    xyz = np.array([tt.xyz_m[tt.index(targets.rows[i].id)] for i in rows])
    s = float(w["turbulence_offset_px"])
    cov = turbulence_offset_covariance(cams, xyz, (s, float(w["correlation_angle_rad"])))
    cov[np.diag_indices_from(cov)] += s**2
    d = np.linalg.cholesky(cov + 1e-12 * s**2 * np.eye(len(cov))) @ rng.normal(size=len(cov))
    d = d.reshape(-1, 2)
    new = list(targets.rows)
    for j, i in enumerate(rows):
        new[i] = dataclasses.replace(new[i], offset_px=d[j])
    return dataclasses.replace(targets, rows=tuple(new))


def draw(tel, seed, samples):
    """Exposures -> mean square of the turbulence's share at the actuators, m^2."""
    sc = SCENARIOS[5]
    rng = np.random.default_rng(int(seed))
    structure = true_structure(tel, seed=1000 + int(seed), shape_error=0.3, shapes="true")
    truth = scenario_truth_of(tel, sc, rng, structure)
    drift = random_drift(tel, rng)
    raises = tel.frame.x_axis_raises_elevation
    w = Weather(
        turbulence_px=LEVEL_PX, up=local_up(sc.elevation_deg, x_axis_raises_elevation=raises)
    )
    # The reference at its own elevation (the pressure's fall bends both epochs).
    w_ref = dataclasses.replace(
        w, up=local_up(tel.frame.rigging_elevation_deg, x_axis_raises_elevation=raises)
    )
    out = {}
    for n in EXPOSURES:
        r = np.random.default_rng([int(seed), 100 + n])
        targets = simulate_targets(
            tel,
            truth.displacement,
            rng=r,
            drift=drift,
            exposures=n,
            air=Air(now=w, reference=w_ref),
        )
        m = measure_epoch(
            tel, None, None, targets=targets, solve_method="dense", prior_scale="reml"
        )
        share = []
        for _ in range(samples):
            mt = measure_epoch(
                tel,
                None,
                None,
                targets=_turbulence_sample(tel, targets, r),
                solve_method="dense",
                prior_scale=m.solution.prior_scale,
            )
            share.append(float(np.mean(mt.deviation_m**2)))
        out[n] = {
            "turbulence_share_ms_m2": float(np.mean(share)),
            "sigma_ms_m2": float(np.mean(m.sigma_m**2)),
            "prior_scale": m.solution.prior_scale,
        }
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--draws", type=int, default=3, help="draws (default 3)")
    p.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument(
        "--samples", type=int, default=4, help="turbulence samples per condition (default 4)"
    )
    args = p.parse_args()
    tel = load_telescope("qtt-stereo")
    t0 = time.perf_counter()
    draws = []
    for i in range(args.draws):
        draws.append(draw(tel, args.seed + i, args.samples))
        print(f"draw {i + 1}/{args.draws}, {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    rho = Weather().rho
    share = {n: float(np.mean([d[n]["turbulence_share_ms_m2"] for d in draws])) for n in EXPOSURES}
    doc = {
        "telescope": "qtt-stereo",
        "level_px": LEVEL_PX,
        "draws": len(draws),
        "samples": args.samples,
        "turbulence_share_rms_mm": {n: math.sqrt(v) * 1e3 for n, v in share.items()},
        "predicted_gain_actuators": {
            n: math.sqrt(share[4] / share[n]) for n in EXPOSURES if n != 4
        },
        "predicted_gain_offsets": {
            n: math.sqrt((ar1_variance_factor(rho, 4) / 4) / (ar1_variance_factor(rho, n) / n))
            for n in EXPOSURES
            if n != 4
        },
        "per_draw": draws,
        "seconds": time.perf_counter() - t0,
    }
    json.dump(doc, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
