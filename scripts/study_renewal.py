"""Study: the absolute state carried over reference renewals, on simulated readings.

Per draw (generic-small, simulated readings, no rendering; Zernike order 3): an
absolute state at the old reference (random normal field, 0.3 mm over 4 m), a tie
(0.03 mm over 5 m, a 0.2 mm axial shift; lengths scaled with the radius on another
telescope) during which two targets are replaced (a jump
of ``--jump-mm`` along the normal and 0.5 mm sideways) and one camera is serviced
(turned 0.05 deg, shifted 0.3 mm), then a later change (0.4 mm over 3 m, a 0.3 mm
lateral shift). Each draw has its own fields, targets, camera and noise. It prints
one JSON object: per draw, whether the replaced targets and the camera were found
(and what else was left out), the carried map's error against the truth (mm RMS,
RMS and max of error / sigma), the same for the tie read without leaving anything
out, and the difference of a later epoch measured through both chains (against the
old reference with the old map, against the new one with the carried map), over
its sigma.

``--telescope`` and ``--zernike-order`` change the telescope and the solves' order.

Usage (from the repository root; ~3 s per draw on the two-core machine, ~2 min per
draw of qtt-stereo-actuators' 2016 targets)::

    .venv/bin/python scripts/study_renewal.py --draws 10 > renewal.json
    .venv/bin/python scripts/study_renewal.py --draws 1 --telescope qtt-stereo-actuators \\
        --zernike-order 6 --jump-mm 0.3
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from dishsurf.camera.drift import CameraDrift
from dishsurf.pipeline import measure_epoch, truth_after_best_fit
from dishsurf.renewal import renew_reference
from dishsurf.simulate.deformation import parse_deformation
from dishsurf.simulate.readings import simulate_targets
from dishsurf.telescope import load_telescope


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def one_draw(tel, draw, jump_m, order=3):
    """The figures of one draw (see the module docstring)."""
    rng = np.random.default_rng([7, draw])
    f, radius = tel.focal_length_m, tel.optics.diameter_m / 2

    def field(specs):
        return parse_deformation(specs, focal_length_m=f, radius_m=radius, rng=rng)

    # Correlation lengths of 2/3, 5/6 and 1/2 of the radius (4, 5 and 3 m on generic-small).
    absolute = field([f"normal:rms_mm=0.3,corr_m={radius * 2 / 3:g}"])
    tie = field([f"normal:rms_mm=0.03,corr_m={radius * 5 / 6:g}", "rigid:dz_mm=0.2"])
    later = field([f"normal:rms_mm=0.4,corr_m={radius / 2:g}", "rigid:dx_mm=0.3"])
    tt, mounted = tel.target_table, tel.cameras_mounted
    k_cam = int(rng.integers(len(mounted)))
    serviced = mounted[k_cam].id
    others = np.setdiff1d(np.arange(len(tt)), mounted[k_cam].targets)
    jumped = sorted(rng.choice(others, 2, replace=False).tolist())
    replaced = sorted(tt.ids[i] for i in jumped)

    def tie_seen(xyz):
        d = tie.displacement(xyz)
        for i in jumped:
            here = np.all(np.isclose(xyz, tt.xyz_m[i]), axis=1)
            d[here] += jump_m * tt.normals[i] + np.array([0.5e-3, 0.0, 0.0])
        return d

    tie_targets = simulate_targets(
        tel,
        tie_seen,
        rng=rng,
        drift={serviced: CameraDrift((np.radians(0.05), 0.0, 0.0), 0.0)},
        mount_translation_m={serviced: np.array([0.3e-3, 0.0, 0.0])},
    )
    old_map = truth_after_best_fit(tel, absolute.displacement)
    old_sigma = np.full(len(old_map), 0.01e-3)
    r = renew_reference(
        tel, tie_targets, old_map_m=old_map, old_sigma_m=old_sigma, zernike_order=order
    )
    truth = truth_after_best_fit(tel, lambda x: absolute.displacement(x) + tie.displacement(x))
    raw = measure_epoch(
        tel, None, None, targets=tie_targets, reference_map=old_map, zernike_order=order
    )
    chain1 = measure_epoch(
        tel,
        None,
        None,
        targets=simulate_targets(
            tel, lambda x: tie.displacement(x) + later.displacement(x), rng=rng
        ),
        reference_map=old_map,
        zernike_order=order,
    )
    chain2 = measure_epoch(
        tel,
        None,
        None,
        targets=simulate_targets(tel, later.displacement, rng=rng),
        reference_map=r.deviation_m,
        zernike_order=order,
    )
    d = chain2.deviation_m - chain1.deviation_m
    s = np.sqrt(chain1.sigma_m**2 + chain2.sigma_m**2 + r.tie_sigma_m**2)
    found = [i for i, _ in r.screen.replaced]
    return {
        "draw": draw,
        "replaced_found": sorted(set(found) & set(replaced)) == replaced,
        "also_left_out": sorted(set(found) - set(replaced)),
        "serviced_found": [c for c, _ in r.screen.serviced] == [serviced],
        "map_error_mm": _rms(r.deviation_m - truth) * 1e3,
        "map_z_rms": _rms((r.deviation_m - truth) / r.sigma_m),
        "map_z_max": float(np.max(np.abs(r.deviation_m - truth) / r.sigma_m)),
        "map_sigma_mm": _rms(r.sigma_m) * 1e3,
        "unscreened_error_mm": _rms(raw.deviation_m - truth) * 1e3,
        "unscreened_max_mm": float(np.max(np.abs(raw.deviation_m - truth))) * 1e3,
        "screened_max_mm": float(np.max(np.abs(r.deviation_m - truth))) * 1e3,
        "chain_difference_mm": _rms(d) * 1e3,
        "chain_z_rms": _rms(d / s),
        "chain_z_max": float(np.max(np.abs(d / s))),
        "truth_mm": _rms(truth) * 1e3,
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--draws", type=int, default=10, help="number of draws, count")
    p.add_argument("--jump-mm", type=float, default=1.2, help="normal jump, mm")
    p.add_argument("--telescope", default="generic-small", help="preset or file")
    p.add_argument("--zernike-order", type=int, default=3, help="of every solve, count")
    a = p.parse_args(argv)
    tel = load_telescope(a.telescope)
    runs = [one_draw(tel, k, a.jump_mm * 1e-3, a.zernike_order) for k in range(a.draws)]
    keys = [k for k in runs[0] if isinstance(runs[0][k], float)]
    summary = {k: float(np.median([r[k] for r in runs])) for k in keys}
    summary["replaced_found"] = sum(r["replaced_found"] for r in runs)
    summary["serviced_found"] = sum(r["serviced_found"] for r in runs)
    summary["draws"] = a.draws
    print(json.dumps({"median": summary, "runs": runs}, indent=1))


if __name__ == "__main__":
    main()
