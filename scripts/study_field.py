"""Study: the air along the sight lines, on qtt-stereo scenario 5-like draws.

Each draw is scenario 5 of docs/accuracy.md (gravity at 60 deg, 0.13 mm of unknown
in-surface motion, a true structure apart from the model, drift, a rigid shift) with
simulated readings; the same truth, drift and seed are measured under every air
condition below, so the conditions compare draw by draw. Solved dense (the
turbulence's correlation between sight lines is carried; the reduced path carries
the sigmas only), the motion prior's scale estimated from each epoch's offsets by
REML (``measure_epoch(prior_scale="reml")``; ``--prior-scale none``: the prior as
given, as the study was first run). One JSON object on stdout:

* ``turbulence``: jitter 0.025-0.4 px per exposure (cadence 0.5 s, correlation time
  1 s: rho = 0.61; correlation angle 3 deg), 4 exposures;
* ``span``: 0.1 px over 4, 16 and 64 exposures (2, 8, 32 s) and 0.05 px over 64;
  the gain from averaging (the turbulence's part of the offsets' error, and of the
  actuators', beyond the still air's at the same exposures) against
  ``sqrt((F(rho, 4) / 4) / (F(rho, n) / n))`` and, at the actuators, against the
  solve's own sigma (its variance beyond the still air's, at 4 over n exposures);
* ``gradient``: 0.05-0.2 K/m vertical (and half that radial) since a still, isothermal
  reference, recorded with a 0.01 K/m error per component, the truth's vertical
  gradient doubling over 50 m of height (which the correction does not know); and
  0.1 K/m left uncorrected.

Usage (from the repository root; ~10 s per condition and draw on the two-core
machine, ~25 min for 10 draws)::

    .venv/bin/python scripts/study_field.py --draws 10 > field.json
    .venv/bin/python scripts/study_field.py --draws 2 --study span
    .venv/bin/python scripts/study_field.py --draws 3 --study turbulence --levels 0.05 \
        --readings rendered > turbulence-rendered.json

``--readings rendered`` renders both epochs of every condition in its air
(``render_epoch(air=...)``) and measures the frames, the jitter estimated from the
exposures' scatter (``target_displacements(turbulence_angle_rad=...)``).
"""

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from dishsurf.design.accuracy import SCENARIOS, scenario_truth_of
from dishsurf.io.epoch import epoch_in_memory
from dishsurf.photogrammetry.epoch import target_displacements
from dishsurf.pipeline import measure_epoch, truth_best_fit
from dishsurf.simulate.atmosphere import Air, Weather, ar1_variance_factor, local_up
from dishsurf.simulate.frames import render_epoch
from dishsurf.simulate.readings import simulate_targets
from dishsurf.simulate.scenarios import random_drift
from dishsurf.simulate.truth import true_structure
from dishsurf.telescope import load_telescope

GRADIENT_ERROR_K_PER_M = 0.01
SCALE_HEIGHT_M = 50.0
# The floor's share of the predicted bend (``--relative-floor``; a 50 m scale height
# changes the gradient by ~25 % between the hub and a target 27 m higher or lower).
# 0: measured better (docs/field.md), the residual is correlated, not independent.
GRADIENT_RELATIVE_SIGMA = 0.0
# The motion prior's scale: "reml" estimates it from each epoch's offsets
# (``measure_epoch(prior_scale="reml")``); None takes it as given (``--prior-scale``).
PRIOR_SCALE = "reml"


def up_at(tel, elevation_deg):
    """Local vertical in the dish frame at an elevation (DESIGN s3: ``local_up``)."""
    return local_up(elevation_deg, x_axis_raises_elevation=tel.frame.x_axis_raises_elevation)


LEVELS_PX = (0.025, 0.05, 0.1, 0.2, 0.4)


def conditions(study, levels=LEVELS_PX):
    """Name -> (exposures, air factory or None) of each condition of a study."""
    out = {}
    if study in ("turbulence", "all"):
        out["still"] = (4, None)
        for lev in levels:
            out[f"turbulence_{lev}px"] = (4, _turbulent(lev))
    if study in ("span", "all"):
        out.setdefault("still", (4, None))
        for n in (4, 16, 64):
            out["turbulence_0.1px" + ("" if n == 4 else f"_n{n}")] = (n, _turbulent(0.1))
        out["turbulence_0.05px_n64"] = (64, _turbulent(0.05))
        out["still_n16"] = (16, None)
        out["still_n64"] = (64, None)
    if study in ("gradient", "all"):
        # Its still air is the turbulence study's (the same truths, seed by seed).
        for g in (0.05, 0.1, 0.2):
            out[f"gradient_{g}K_per_m"] = (4, _gradient(g))
        out["gradient_0.1K_per_m_uncorrected"] = (4, _gradient(0.1, corrected=False))
    return out


def _turbulent(level):
    def air(rng, up, up_reference):
        w = Weather(turbulence_px=level, up=up)
        return Air(now=w, reference=replace(w, up=up_reference))

    return air


def _gradient(g, corrected=True):
    def air(rng, up, up_reference):
        true = Weather(
            vertical_gradient_k_per_m=g,
            radial_gradient_k_per_m=g / 2,
            up=up,
            vertical_scale_height_m=SCALE_HEIGHT_M,
        )
        # The reference isothermal (the pressure's fall with height still bends it).
        still = Weather(up=up_reference)
        if not corrected:
            return Air(now=true, reference=still, recorded_now=Weather(up=up))
        e = rng.normal(0.0, GRADIENT_ERROR_K_PER_M, 4)
        recorded = Weather(
            vertical_gradient_k_per_m=g + e[0], radial_gradient_k_per_m=g / 2 + e[1], up=up
        )
        # The isothermal reference recorded with its own sensor error.
        rec_ref = Weather(
            vertical_gradient_k_per_m=e[2], radial_gradient_k_per_m=e[3], up=up_reference
        )
        return Air(
            now=true,
            reference=still,
            recorded_now=recorded,
            recorded_reference=rec_ref,
            gradient_sigma_k_per_m=GRADIENT_ERROR_K_PER_M,
            gradient_relative_sigma=GRADIENT_RELATIVE_SIGMA,
        )

    return air


def _rendered_targets(tel, truth, drift, n, air, rng):
    """Both epochs rendered in their air, recorded as their sensors read it, and
    measured from the frames (the jitter estimated from the exposures' scatter when
    there is turbulence)."""
    at_reference = None
    if air is not None:
        at_reference = replace(air, now=air.reference, recorded_now=air.recorded_reference)
    ref = render_epoch(tel, exposures=n, rng=rng, air=at_reference)
    ep = render_epoch(
        tel,
        displacement_m=truth.displacement(tel.target_table.xyz_m),
        drift=drift,
        plan=ref.plan,
        exposures=n,
        rng=rng,
        air=air,
    )
    reference, epoch = (
        epoch_in_memory(tel.name, e.frames, meta={"elevation_deg": el, **e.weather})
        for e, el in ((ref, tel.frame.rigging_elevation_deg), (ep, SCENARIOS[5].elevation_deg))
    )
    angle = None if air is None else air.now.correlation_angle_rad
    return target_displacements(tel, reference, epoch, turbulence_angle_rad=angle)


def draw(tel, scenario, seed, conds, readings="simulated"):
    """Every condition measured on one truth: name -> (error_rms_m, z, weather)."""
    rng = np.random.default_rng(int(seed))
    structure = true_structure(tel, seed=1000 + int(seed), shape_error=0.3, shapes="true")
    truth = scenario_truth_of(tel, scenario, rng, structure)
    drift = random_drift(tel, rng)
    fit = truth_best_fit(tel, truth.displacement)
    up = up_at(tel, scenario.elevation_deg)
    up_reference = up_at(tel, tel.frame.rigging_elevation_deg)
    # Noiseless, still-air offsets after a perfect drift removal: what each
    # condition's offsets scatter about.
    ideal = simulate_targets(tel, truth.displacement, rng=0, drift=drift, centroid_sigma_px=1e-9)
    clean = {(r.id, r.camera): np.asarray(r.offset_px) for r in ideal.rows}
    out = {}
    for k, (name, (n, air)) in enumerate(conds.items()):
        r = np.random.default_rng([int(seed), k])
        the_air = None if air is None else air(r, up, up_reference)
        if readings == "rendered":
            targets = _rendered_targets(tel, truth, drift, n, the_air, r)
        else:
            targets = simulate_targets(
                tel, truth.displacement, rng=r, drift=drift, exposures=n, air=the_air
            )
        m = measure_epoch(
            tel, None, None, targets=targets, solve_method="dense", prior_scale=PRIOR_SCALE
        )
        err = m.deviation_m - fit.actuator_deviation_m
        du = np.array(
            [
                np.asarray(r.offset_px) - clean[(r.id, r.camera)]
                for r in targets.rows
                if not r.flags and np.all(np.isfinite(r.offset_px))
            ]
        )
        weather = dict(
            targets.weather,
            offset_rms_px=float(np.sqrt(np.mean(du**2))),
            # The solve's own variance at the actuators (the averaging gain's
            # prediction) and the prior's scale it chose.
            sigma_ms_m2=float(np.mean(m.sigma_m**2)),
            prior_scale=m.solution.prior_scale,
        )
        out[name] = (float(np.sqrt(np.mean(err**2))), err / m.sigma_m, weather)
    return out


def summary(results, conds):
    """Per condition: median and RMS error (mm), RMS(error / sigma), the estimates."""
    table = {}
    for name, (n, _) in conds.items():
        rows = [r[name] for r in results]
        err = np.array([e for e, _, _ in rows])
        z = np.concatenate([z for _, z, _ in rows])
        est = [w.get("turbulence_px_now", 0.0) for _, _, w in rows]
        off = [w["offset_rms_px"] for _, _, w in rows]
        table[name] = {
            "exposures": n,
            "error_rms_mm": {
                "median": float(np.median(err)) * 1e3,
                "rms": float(np.sqrt(np.mean(err**2))) * 1e3,
                "max": float(err.max()) * 1e3,
            },
            "rms_error_over_sigma": float(np.sqrt(np.mean(z**2))),
            "turbulence_px_estimated_median": float(np.median(est)),
            "offset_error_rms_px": float(np.sqrt(np.mean(np.square(off)))),
            "sigma_rms_mm": float(np.sqrt(np.mean([w["sigma_ms_m2"] for _, _, w in rows]))) * 1e3,
            "prior_scale_median": float(np.median([w["prior_scale"] for _, _, w in rows])),
        }
    return table


def gains(table, results, rho):
    """Averaging gain of the turbulence's part of the error, 4 -> 16, 64 exposures."""
    out = {}
    for lev in (0.05, 0.1):
        base4 = f"turbulence_{lev}px"
        if base4 not in table:
            continue
        for n in (16, 64):
            name = f"{base4}_n{n}"
            if name not in table:
                continue
            # The turbulence's part of the error: over the still air's of the same
            # draws (the same exposures), in quadrature, RMS over draws.
            e4 = _excess(results, base4, "still")
            en = _excess(results, name, f"still_n{n}")
            o4 = _excess(results, base4, "still", key="offset_rms_px")
            on = _excess(results, name, f"still_n{n}", key="offset_rms_px")
            predicted = math.sqrt(
                (ar1_variance_factor(rho, 4) / 4) / (ar1_variance_factor(rho, n) / n)
            )
            # From the solve's own sigma: the turbulence's share of the actuators'
            # variance at 4 exposures over that at n, each beyond the still air's.
            s4 = _excess(results, base4, "still", key="sigma_ms_m2", squared=True)
            sn = _excess(results, name, f"still_n{n}", key="sigma_ms_m2", squared=True)
            out[name] = {
                "predicted_gain": predicted,
                "predicted_gain_actuators_from_sigma": s4 / sn if sn > 0 else None,
                "measured_gain_offsets": o4 / on if on > 0 else None,
                "measured_gain_actuator_error": e4 / en if en > 0 else None,
                "sqrt_n_ratio": math.sqrt(n / 4),
            }
    return out


def _excess(results, name, still, key=None, squared=False):
    """RMS over draws of a condition's error beyond the still air's, in quadrature
    (``squared``: the value is already a mean square)."""

    def value(r):
        v = r[0] if key is None else r[2][key]
        return math.sqrt(v) if squared else v

    e = np.array([value(r[name]) for r in results])
    e0 = np.array([value(r[still]) for r in results])
    return float(np.sqrt(max(np.mean(e**2) - np.mean(e0**2), 0.0)))


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--draws", type=int, default=10, help="draws per condition (default 10)")
    p.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--study", choices=("turbulence", "span", "gradient", "all"), default="all")
    p.add_argument(
        "--out", default=None, help="also write the JSON here after every draw (default: no)"
    )
    p.add_argument(
        "--readings",
        choices=("simulated", "rendered"),
        default="simulated",
        help="simulate the readings or render both epochs and measure the frames "
        "(~100x slower; default simulated)",
    )
    p.add_argument(
        "--levels",
        type=float,
        nargs="+",
        default=list(LEVELS_PX),
        help="turbulence study's jitter levels, px per exposure (default 0.025 0.05 0.1 0.2 0.4)",
    )
    p.add_argument(
        "--relative-floor",
        type=float,
        default=GRADIENT_RELATIVE_SIGMA,
        help="share of the predicted bend added to the sigmas, 1 (default 0)",
    )
    p.add_argument(
        "--prior-scale",
        choices=("reml", "none"),
        default="reml",
        help="motion prior's scale: estimated from each epoch (reml) or as given (none); "
        "default reml",
    )
    args = p.parse_args()
    globals()["GRADIENT_RELATIVE_SIGMA"] = args.relative_floor
    globals()["PRIOR_SCALE"] = None if args.prior_scale == "none" else "reml"
    tel = load_telescope("qtt-stereo")
    conds = conditions(args.study, tuple(args.levels))
    t0 = time.perf_counter()
    results = []
    for i in range(args.draws):
        results.append(draw(tel, SCENARIOS[5], args.seed + i, conds, args.readings))
        print(f"draw {i + 1}/{args.draws}, {time.perf_counter() - t0:.0f} s", file=sys.stderr)
        if args.out:
            # Written aside and renamed: a reader never sees half a file.
            tmp = Path(args.out).with_suffix(".part")
            tmp.write_text(json.dumps(report(results, conds, t0, args.readings), indent=1) + "\n")
            tmp.replace(args.out)
    json.dump(report(results, conds, t0, args.readings), sys.stdout, indent=1)
    print()


def report(results, conds, t0, readings="simulated"):
    """The JSON document of the draws so far."""
    table = summary(results, conds)
    rho = Weather().rho
    doc = {
        "telescope": "qtt-stereo",
        "scenario": SCENARIOS[5].title,
        "readings": readings,
        "draws": len(results),
        "cadence_s": Weather().exposure_interval_s,
        "correlation_time_s": Weather().correlation_time_s,
        "rho": rho,
        "correlation_angle_deg": math.degrees(Weather().correlation_angle_rad),
        "gradient_error_k_per_m": GRADIENT_ERROR_K_PER_M,
        "gradient_relative_sigma": GRADIENT_RELATIVE_SIGMA,
        "prior_scale": PRIOR_SCALE or "none",
        "conditions": table,
        "averaging_gain": gains(table, results, rho),
        "seconds": time.perf_counter() - t0,
    }
    return doc


if __name__ == "__main__":
    main()
