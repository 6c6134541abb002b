"""Speed of the OOF fit, orders 1 -> 5 on the three real SRT maps (goal <= 10 s); JSON.

Timed: :func:`dishsurf.holography.oof.fit_oof` (no resampling) on the 100 x 100 maps of
tests/data/srt-oof-2019-04-26, beside the machine's speed probe
(:func:`timing.probe_seconds`, ~0.2 s on a quiet machine), since the machine is
shared. One BLAS thread (as the command line): a second thread stalls on a busy core.

    .venv/bin/python benchmarks/bench_oof.py [--repeats N] [--n-grid 48]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy loads BLAS

import numpy as np

from dishsurf.holography.oof import OofMaps, fit_oof
from dishsurf.io.beam_map import read_power_raster
from dishsurf.telescope import load_telescope
from timing import median_time, probe_seconds

GOAL_S = 10.0
DATA = Path(__file__).parent.parent / "tests" / "data" / "srt-oof-2019-04-26"
FILES = ("110938-S0000-MAPPA_OUT1", "101052-S0000-MAPPA_IN", "112403-S0000-MAPPA_OUT2")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--order", type=int, default=5)
    parser.add_argument("--n-grid", type=int, default=48, help="aperture cells across")
    args = parser.parse_args()
    rasters = [read_power_raster(DATA / f"20190426-{f}.txt") for f in FILES]
    u, v, _ = rasters[0]
    maps = OofMaps(u, v, np.array([r[2] for r in rasters]), np.array([-0.027, 0, 0.027]), 22.23e9)
    tel = load_telescope("srt")
    fits = []
    median, best = median_time(
        lambda: fits.append(fit_oof(tel, maps, order=args.order, n_grid=args.n_grid)), args.repeats
    )
    last = fits[-1]
    print(json.dumps({
        "probe_s": probe_seconds(),
        "median_s": median,
        "min_s": best,
        "goal_s": GOAL_S,
        "n_grid": args.n_grid,
        "orders": [
            {"order": f.order, "residual_rms_per_map": f.residual_rms.round(4).tolist(),
             "rms_path_um": round(f.rms_path_m * 1e6, 1),
             "rms_normal_um": round(f.rms_normal_m * 1e6, 1),
             "phase_efficiency": round(f.efficiency, 3), "seconds": round(f.seconds, 3)}
            for f in last
        ],
    }, indent=1))  # fmt: skip


if __name__ == "__main__":
    main()
