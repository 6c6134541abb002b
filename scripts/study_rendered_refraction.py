"""Study: rendered epochs in temperature gradients, measured with and without the correction.

Each draw renders a still, isothermal reference and, of one truth (a random normal
field, ``--deformation``: not the solve's basis), a still epoch and one in a vertical
gradient ``0.1 * scale`` K/m with ``0.05 * scale`` K/m radially (the local vertical at
the rigging elevation). The bent frames are measured four ways:

* ``still``: the still epoch (its own noise): the error the correction should reach;
* ``exact``: epoch.json records the true gradients;
* ``sensor``: it records them with the sensors' error, ``N(0, 0.01 * scale)`` K/m per
  component (drawn), and that sigma: the correction leaves the error's bend and adds
  it to the sigmas;
* ``uncorrected``: ``target_displacements(refraction=False)``.

Per draw and condition: the error RMS at the actuators against the truth's best fit
(mm), RMS(error / sigma), and the share of the bend left in the offsets (their errors
against the noiseless truth regressed on the true bend). One JSON object on stdout.

Usage (from the repository root)::

    PYTHONPATH=src .venv/bin/python scripts/study_rendered_refraction.py --draws 5
    PYTHONPATH=src .venv/bin/python scripts/study_rendered_refraction.py \
        --telescope qtt-stereo --scale 1 --deformation normal:rms_mm=0.1,corr_m=20 \
        --solve default --draws 1

generic-small's sight lines are 2-6 m (qtt-stereo's 9-56 m) and a pixel spans ~7 mm
at 4 m: 0.1 K/m would move its images by 1e-4 px, so its default ``--scale`` is 1000
(the model is linear in the gradient). Its solve is Zernike to order 3 without the
structure model (``--solve small``), whose sigma at the actuators is ~0.05 mm there.
"""

import argparse
import json
import math
import sys
import time

import numpy as np

from dishsurf.io.epoch import epoch_in_memory
from dishsurf.photogrammetry.epoch import target_displacements
from dishsurf.photogrammetry.refraction import Weather, local_up, refraction_correction
from dishsurf.pipeline import measure_epoch, truth_best_fit
from dishsurf.simulate.atmosphere import Air
from dishsurf.simulate.deformation import parse_deformation
from dishsurf.simulate.frames import render_epoch
from dishsurf.telescope import load_telescope

SOLVES = {"small": {"zernike_order": 3, "structure": "none"}, "default": {}}


def _bend_share(tel, disp, true, targets):
    """Share of the true bend left in the offsets (regression of their errors on it)."""
    tt = tel.target_table
    err, bend = [], []
    for r in targets.rows:
        i = tt.index(r.id)
        cam = tel.camera(r.camera).camera
        p = tt.xyz_m[i][None]
        err.append(np.asarray(r.offset_px) - (cam.project(p + disp[i]) - cam.project(p))[0])
        bend.append(refraction_correction(cam, p, true, Weather())[0][0])
    err, bend = np.array(err), np.array(bend)
    ok = np.isfinite(err).all(axis=1)
    return float(np.sum(err[ok] * bend[ok]) / np.sum(bend[ok] ** 2)), float(
        np.sqrt(np.mean(bend[ok] ** 2))
    )


def draw(tel, seed, *, scale, deformation, exposures, solve):
    """One draw: condition -> {error_rms_mm, z_rms, sigma_rms_mm, bend_share}."""
    rng = np.random.default_rng(int(seed))
    el = tel.frame.rigging_elevation_deg
    up = local_up(el, x_axis_raises_elevation=tel.frame.x_axis_raises_elevation)
    g_v, g_r, sensor = 0.1 * scale, 0.05 * scale, 0.01 * scale
    true = Weather(vertical_gradient_k_per_m=g_v, radial_gradient_k_per_m=g_r, up=up)
    e = rng.normal(0.0, sensor, 2)
    recorded = Weather(
        vertical_gradient_k_per_m=g_v + e[0], radial_gradient_k_per_m=g_r + e[1], up=up
    )
    field = parse_deformation(
        [deformation],
        focal_length_m=tel.focal_length_m,
        radius_m=tel.optics.diameter_m / 2,
        rng=rng,
    )
    disp = field.displacement(tel.target_table.xyz_m)
    ref = render_epoch(tel, exposures=exposures, rng=rng)
    kw = {"exposures": exposures, "rng": rng, "plan": ref.plan, "displacement_m": disp}
    still = render_epoch(tel, **kw)
    air = Air(now=true, recorded_now=recorded, gradient_sigma_k_per_m=sensor)
    bent = render_epoch(tel, **kw, air=air)
    meta = {"elevation_deg": el}
    exact = {"vertical_gradient_k_per_m": g_v, "radial_gradient_k_per_m": g_r}
    reference = epoch_in_memory(tel.name, ref.frames, meta=meta)
    epochs = {
        "still": (epoch_in_memory(tel.name, still.frames, meta=meta), True),
        "exact": (epoch_in_memory(tel.name, bent.frames, meta={**meta, **exact}), True),
        "sensor": (epoch_in_memory(tel.name, bent.frames, meta={**meta, **bent.weather}), True),
        "uncorrected": (epoch_in_memory(tel.name, bent.frames, meta={**meta, **exact}), False),
    }
    fit = truth_best_fit(tel, field.displacement)
    out = {}
    for name, (epoch, corrected) in epochs.items():
        targets = target_displacements(tel, reference, epoch, refraction=corrected)
        m = measure_epoch(tel, None, None, targets=targets, **solve)
        err = m.deviation_m - fit.actuator_deviation_m
        share, bend_rms = _bend_share(tel, disp, true, targets)
        out[name] = {
            "error_rms_mm": float(np.sqrt(np.mean(err**2))) * 1e3,
            "z_rms": float(np.sqrt(np.mean((err / m.sigma_m) ** 2))),
            "sigma_rms_mm": float(np.sqrt(np.mean(m.sigma_m**2))) * 1e3,
            "bend_share": share,
            "bend_rms_px": bend_rms,
        }
    return out


def summary(draws):
    """Per condition: the median over draws of each figure, and the worst error."""
    out = {}
    for name in draws[0]:
        rows = [d[name] for d in draws]
        out[name] = {k: float(np.median([r[k] for r in rows])) for k in rows[0]}
        out[name]["error_rms_mm_worst"] = max(r["error_rms_mm"] for r in rows)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--telescope", default="generic-small")
    p.add_argument("--scale", type=float, default=1000.0, help="gradients x this")
    p.add_argument("--deformation", default="normal:rms_mm=0.1,corr_m=4")
    p.add_argument("--exposures", type=int, default=4)
    p.add_argument("--solve", choices=sorted(SOLVES), default="small")
    p.add_argument("--draws", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    tel = load_telescope(a.telescope)
    t0 = time.perf_counter()
    draws = []
    for k in range(a.draws):
        draws.append(
            draw(
                tel,
                a.seed + k,
                scale=a.scale,
                deformation=a.deformation,
                exposures=a.exposures,
                solve=SOLVES[a.solve],
            )
        )
        print(f"draw {k + 1} of {a.draws}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    doc = {
        "telescope": a.telescope,
        "gradients_k_per_m": {
            "vertical": 0.1 * a.scale,
            "radial": 0.05 * a.scale,
            "sensor_sigma": 0.01 * a.scale,
        },
        "deformation": a.deformation,
        "exposures": a.exposures,
        "solve": a.solve,
        "seeds": [a.seed + k for k in range(a.draws)],
        "summary": summary(draws),
        "draws": draws,
        "seconds": math.ceil(time.perf_counter() - t0),
    }
    json.dump(doc, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
