"""Save or compare ``measure_epoch``'s strokes and figures across two versions of the code.

Run once with the old code on the path (``save``) and once with the new (``compare``):

    PYTHONPATH=/old/src python benchmarks/compare_measure_epoch.py save before.npz
    PYTHONPATH=/new/src python benchmarks/compare_measure_epoch.py compare before.npz

Cases: simulated generic-small epochs (default options; free focal length with a
reference map and actuator positions) and the qtt demo scenario (default; free focal).
``compare`` prints one JSON object: the largest absolute difference of every figure
(m for lengths, arcsec for the pointing) and whether the flags are the same, and the
part of each case's truth outside the solver's basis (``*/truth_outside_basis_m``).
The truth is :func:`dishsurf.simulate.scenarios.demo_truth`, the simulated true
structure since that change: a file saved before it compares a different truth.
"""

from __future__ import annotations

import json
import sys

import numpy as np

from dishsurf.photogrammetry.epoch import target_displacements
from dishsurf.pipeline import measure_epoch
from dishsurf.simulate import scenarios
from dishsurf.telescope import load_telescope


def _figures(m):
    t = m.strokes
    out = {
        "stroke_m": t.stroke_mm * 1e-3,
        "position_m": t.position_mm * 1e-3,
        "table_deviation_m": t.deviation_mm * 1e-3,
        "table_sigma_m": t.sigma_mm * 1e-3,
        "deviation_m": m.deviation_m,
        "sigma_m": m.sigma_m,
        "sample_deviation_m": m.sample_deviation_m,
        "pointing_arcsec": m.pointing_arcsec,
        "feed_correction_m": m.feed_correction_m,
        "rms_targets_m": np.array([m.rms_targets_m]),
        "rms_actuators_m": np.array([m.rms_actuators_m]),
        "residual_half_path_rms_m": np.array([m.residual_half_path_rms_m]),
        "efficiency": np.array(m.efficiency_after["efficiency"]),
        "focal_length_m": np.array([m.focal_length_m]),
        "flags": np.array(t.flags, dtype=str),
    }
    for k, v in m.removed.items():
        out[f"removed_{k}"] = np.array([v])
    return out


def cases():
    small = load_telescope("generic-small")
    ref, ep, field = scenarios.demo_epochs(small, elevation_deg=20.0, exposures=4, seed=3)
    outside = scenarios.demo_outside_basis(small, field).outside_rms_m
    targets = target_displacements(small, ref, ep)
    n = len(small.layout.actuators)
    rng = np.random.default_rng(5)
    yield "small", measure_epoch(small, ref, ep, targets=targets), outside
    yield (
        "small_free_focal_map_now",
        measure_epoch(
            small,
            ref,
            ep,
            targets=targets,
            free_focal=True,
            reference_map=rng.normal(0, 0.2e-3, n),
            actuators_now_m=rng.normal(0, 0.5e-3, n),
        ),
        outside,
    )
    qtt = load_telescope("qtt")
    ref, ep, field = scenarios.demo_epochs(qtt, elevation_deg=20.0, exposures=8, seed=1)
    outside = scenarios.demo_outside_basis(qtt, field).outside_rms_m
    targets = target_displacements(qtt, ref, ep)
    yield "qtt_demo", measure_epoch(qtt, ref, ep, targets=targets), outside
    yield (
        "qtt_demo_free_focal",
        measure_epoch(qtt, ref, ep, targets=targets, free_focal=True),
        outside,
    )


def main(argv):
    mode, path = argv[1], argv[2]
    got = {}
    for name, m, outside in cases():
        for k, v in _figures(m).items():
            got[f"{name}/{k}"] = v
        got[f"{name}/truth_outside_basis_m"] = np.array([outside])
    if mode == "save":
        np.savez(path, **got)
        return
    before = np.load(path)
    report = {}
    for key in sorted(set(before.files) | set(got)):
        if key not in before.files or key not in got:
            report[key] = "missing on one side"
        elif key.endswith("/flags"):
            report[key] = "same" if np.array_equal(before[key], got[key]) else "DIFFERENT"
        else:
            a, b = np.asarray(before[key], float), np.asarray(got[key], float)
            same_nan = np.array_equal(np.isnan(a), np.isnan(b))
            d = np.abs(a - b)[~np.isnan(a)] if same_nan else np.array([np.inf])
            report[key] = float(d.max()) if d.size else 0.0
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main(sys.argv)
