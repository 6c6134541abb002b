"""Study: holography and the hub cameras on one simulated dish (dishsurf.design.holo_cameras).

State A (the cameras' reference, 0.1 mm RMS of setting errors per actuator) and
B = A plus a 3 K thermal gradient across the aperture (in a random direction) on a
true structure apart from the model, unknown smooth normal and in-surface motion and
the rigid shift of the dish, both at the beacon's 30 deg. Per draw: a 256 x 256
holography map of A and of B at 12 GHz (SNR 1e4, aperture period 1.25 D: 0.54 m
resolution), and the cameras' simulated readings of A -> B solved without and with
the map of A as reference map. Prints one JSON object (every draw and the pooled
figures) on stdout and a table on stderr.

Usage (from the repository root; 1-3 min per draw on the two-core machine)::

    PYTHONPATH=src .venv/bin/python scripts/study_holo_cameras.py --draws 10 > holo_cameras.json
"""

import argparse
import json
import sys
import time

from dishsurf.design.holo_cameras import (
    HoloCameraSetup,
    draw_holo_cameras,
    summarise_holo_cameras,
)
from dishsurf.telescope import load_telescope

ROWS = (
    ("(a) holography of B: error RMS, mm", "a_holo_b_error_rms_mm"),
    ("(a) holography of B: RMS(error / sigma)", "a_holo_b_z_rms"),
    ("(a) cameras A -> B: error RMS, mm (goal 0.03)", "a_camera_error_rms_mm"),
    ("(a) cameras A -> B: RMS(error / sigma)", "a_camera_z_rms"),
    ("(b) dh - dc: RMS, mm", "b_difference_rms_mm"),
    ("(b) RMS((dh - dc) / sigma) (band 0.5-1.5)", "b_z_rms"),
    ("(c) hand-off - holography B: RMS, mm", "c_difference_rms_mm"),
    ("(c) RMS(diff / sigma), map A's sigma in", "c_z_rms"),
    ("(c) the same without map A's sigma", "c_z_rms_without_map_a_sigma"),
    ("median sigma holography B, mm", "holo_sigma_median_mm"),
    ("median sigma cameras, mm", "camera_sigma_median_mm"),
    ("change after the best fit, RMS, mm", "change_rms_mm"),
    ("map of A, RMS, mm", "map_a_rms_mm"),
)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--telescope", default="qtt-stereo-actuators")
    args = parser.parse_args()
    tel = load_telescope(args.telescope)
    setup = HoloCameraSetup()
    draws = []
    t0 = time.perf_counter()
    for i in range(args.draws):
        draws.append(draw_holo_cameras(tel, setup, seed=args.seed + i))
        print(f"draw {i + 1}/{args.draws}, {time.perf_counter() - t0:.0f} s", file=sys.stderr)
        print(json.dumps(draws[-1]), file=sys.stderr)
    pooled = summarise_holo_cameras(draws)
    out = {"telescope": tel.name, "setup": setup.__dict__, "pooled": pooled, "draws": draws}
    print(json.dumps(out, indent=1))
    print(f"{'figure':<48} {'pooled':>8} {'min':>8} {'max':>8}", file=sys.stderr)
    for label, key in ROWS:
        v = [d[key] for d in draws]
        print(f"{label:<48} {pooled[key]:8.3f} {min(v):8.3f} {max(v):8.3f}", file=sys.stderr)


if __name__ == "__main__":
    main()
