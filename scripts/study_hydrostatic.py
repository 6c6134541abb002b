"""The hydrostatic refraction term's share at the actuators between two elevations.

Noiseless simulated readings (centroid sigma 1e-6 px) of an undeformed dish in
isothermal air, the epoch at ``--elevation-deg`` against a reference at
``--reference-elevation-deg``, both drawn with the pressure's fall with height
(``Weather``'s ``hydrostatic_k_per_m``); measured (dense solve, defaults otherwise)
with the correction from the recorded air ("corrected") and with the temperature
gradients alone, the term left out ("without": the behaviour before it existed).
The deviation at the actuators is the error (the truth is flat). Prints JSON.

    PYTHONPATH=src .venv/bin/python scripts/study_hydrostatic.py --telescope qtt-stereo \
        --elevation-deg 30 --reference-elevation-deg 90
"""

import argparse
import json
import sys

import numpy as np

from dishsurf.blas_threads import one_blas_thread
from dishsurf.photogrammetry.refraction import Weather, local_up
from dishsurf.pipeline import measure_epoch
from dishsurf.simulate.atmosphere import Air
from dishsurf.simulate.readings import simulate_targets
from dishsurf.telescope import load_telescope


def run(tel, elevation_deg, reference_elevation_deg, seed=3):
    """Condition -> (RMS, max) of the actuator error, um."""
    raises = tel.frame.x_axis_raises_elevation
    up = local_up(elevation_deg, x_axis_raises_elevation=raises)
    up_ref = local_up(reference_elevation_deg, x_axis_raises_elevation=raises)
    now, ref = Weather(up=up), Weather(up=up_ref)
    off = {"hydrostatic_k_per_m": 0.0}
    airs = {
        "still": None,
        "corrected": Air(now=now, reference=ref),
        "without": Air(
            now=now,
            reference=ref,
            recorded_now=Weather(up=up, **off),
            recorded_reference=Weather(up=up_ref, **off),
        ),
    }
    out = {}
    for name, air in airs.items():
        t = simulate_targets(tel, None, rng=seed, air=air, centroid_sigma_px=1e-6)
        with one_blas_thread():
            d = measure_epoch(tel, None, None, targets=t, solve_method="dense").deviation_m
        out[name] = {
            "actuator_error_rms_um": float(np.sqrt(np.mean(d**2)) * 1e6),
            "actuator_error_max_um": float(np.abs(d).max() * 1e6),
        }
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--telescope", default="qtt-stereo", help="built-in name (default qtt-stereo)")
    p.add_argument("--elevation-deg", type=float, default=30.0, help="epoch, deg (default 30)")
    p.add_argument(
        "--reference-elevation-deg", type=float, default=90.0, help="reference, deg (default 90)"
    )
    a = p.parse_args(argv)
    tel = load_telescope(a.telescope)
    result = run(tel, a.elevation_deg, a.reference_elevation_deg)
    json.dump({"telescope": a.telescope, "elevation_deg": a.elevation_deg,
               "reference_elevation_deg": a.reference_elevation_deg, **result},
              sys.stdout, indent=1)  # fmt: skip
    print()


if __name__ == "__main__":
    main()
