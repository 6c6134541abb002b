"""Speed of the windowed centroid, measure_windows; prints JSON.

Two cases: 1000 windows of 32 x 32 px with one exposure each (one camera's targets,
one exposure), and 300 windows with 25 exposures each (an epoch of averaged
exposures). Targets: 10 px Gaussian-blurred discs at random sub-pixel positions,
1000-3000 DN peaks on 100 DN, Poisson and read noise, uint16. Medians of repeated
runs, since the machine is shared.

    .venv/bin/python benchmarks/bench_centroid.py [--quick]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from dishsurf.photogrammetry.centroid import measure_windows
from timing import median_time

WINDOW_PX = 32


def _stamps(rng, k, n):
    """``(k, n, 32, 32)`` uint16 windows, one target each (supersampled 8 x 8)."""
    ss = 8
    sub = (np.arange(WINDOW_PX * ss) + 0.5) / ss - 0.5
    centres = (WINDOW_PX - 1) / 2 + rng.uniform(-0.5, 0.5, (k, 2))
    du = sub[None, None, :] - centres[:, 0, None, None]
    dv = sub[None, :, None] - centres[:, 1, None, None]
    disc = (du**2 + dv**2 <= 25.0).reshape(k, WINDOW_PX, ss, WINDOW_PX, ss).mean(axis=(2, 4))
    signal = 100.0 + rng.uniform(1000, 3000, (k, 1, 1)) * disc
    signal = np.broadcast_to(signal[:, None], (k, n, WINDOW_PX, WINDOW_PX))
    counts = rng.poisson(signal) + rng.normal(0.0, 6.0, signal.shape)
    return np.clip(np.rint(counts), 0, 4095).astype(np.uint16)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    args = parser.parse_args()
    rng = np.random.default_rng(1)
    out = {}
    for k, n, repeats in ((1000, 1, 31), (300, 25, 11)):
        stack = _stamps(rng, k, n)
        res = measure_windows(stack, saturation_dn=4095)  # warm-up and a check
        median, best = median_time(
            lambda stack=stack: measure_windows(stack, saturation_dn=4095),
            repeats if not args.quick else 3,
        )
        out[f"measure_windows_{k}x{n}_of_{WINDOW_PX}px"] = {
            "windows": k,
            "exposures": n,
            "median_s": median,
            "min_s": best,
            "repeats": repeats if not args.quick else 3,
            "per_window_exposure_us": 1e6 * median / (k * n),
            "flagged": int(np.count_nonzero(res.flags)),
        }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
