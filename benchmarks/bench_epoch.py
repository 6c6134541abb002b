"""One qtt epoch from frames on disk to every target's displacement; prints JSON.

Simulates a reference and a deformed epoch of the ``qtt`` preset (96 cameras, their
readout windows, all exposures) into a folder, then times, with medians of repeats:

* in process, warm file cache: ``read_epoch`` + ``target_displacements``, per stage
  and per camera;
* in process, cold file cache (pages evicted with posix_fadvise before each run);
* the whole ``dishsurf targets`` process.

Goals on the 2-core machine (stated for 32 cameras' worth of targets): <= 0.5 s in
process warm, <= 2 s whole process. The speed probe
(:func:`timing.probe_seconds`) is printed from before and after the runs.

    .venv/bin/python benchmarks/bench_epoch.py [--dir DIR] [--exposures N] [--repeats N]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from dishsurf.io.epoch import read_epoch, write_epoch
from dishsurf.photogrammetry.epoch import target_displacements
from dishsurf.pipeline import measure_epoch
from dishsurf.simulate.deformation import parse_deformation
from dishsurf.simulate.frames import render_epoch
from dishsurf.telescope import load_telescope
from timing import median_time, probe_seconds


def _simulate(tel, folder, exposures):
    rng = np.random.default_rng(1)
    field = parse_deformation(
        ["normal:rms_mm=0.5,corr_m=15"],
        focal_length_m=tel.focal_length_m,
        radius_m=tel.optics.diameter_m / 2,
        rng=rng,
    )
    ref = render_epoch(tel, exposures=exposures, rng=rng)
    ep = render_epoch(
        tel,
        displacement_m=field.displacement(tel.target_table.xyz_m),
        plan=ref.plan,
        exposures=exposures,
        rng=rng,
    )
    for name, render, is_ref in (("ref", ref, True), ("epoch", ep, False)):
        write_epoch(
            folder / name,
            telescope_name=tel.name,
            frames=render.frames,
            meta={"reference": is_ref, "elevation_deg": 50.0, "exposures": exposures},
        )


def _evict(folder):
    for path in folder.rglob("*"):
        if path.is_file():
            fd = os.open(path, os.O_RDONLY)
            try:
                os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
            finally:
                os.close(fd)


def _run(tel, folder):
    ref = read_epoch(folder / "ref", telescope=tel)
    ep = read_epoch(folder / "epoch", telescope=tel)
    return target_displacements(tel, ref, ep)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", type=Path, help="Reuse (or create) epochs in this folder.")
    parser.add_argument("--exposures", type=int, default=None, help="default: the preset's")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    probe_before = probe_seconds()
    tel = load_telescope("qtt")
    exposures = args.exposures or tel.cameras_mounted[0].spec.exposures
    tmp = None
    folder = args.dir
    if folder is None:
        tmp = tempfile.TemporaryDirectory()
        folder = Path(tmp.name)
    if not (folder / "epoch" / "epoch.json").exists():
        t0 = time.perf_counter()
        _simulate(tel, folder, exposures)
        print(f"simulated in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    result = _run(tel, folder)  # warm-up
    warm, warm_min = median_time(lambda: _run(tel, folder), args.repeats)
    colds = []
    for _ in range(max(1, args.repeats // 2)):
        _evict(folder)
        t0 = time.perf_counter()
        _run(tel, folder)
        colds.append(time.perf_counter() - t0)
    cmd = [
        sys.executable,
        "-m",
        "dishsurf",
        "targets",
        str(folder / "ref"),
        str(folder / "epoch"),
        "--json",
    ]
    procs = []
    for _ in range(3):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        procs.append(time.perf_counter() - t0)

    # Part 2: frames on disk -> the stroke table, in process (no figure) and the whole
    # `dishsurf measure` process with the figure.
    def measure():
        ref = read_epoch(folder / "ref", telescope=tel)
        ep = read_epoch(folder / "epoch", telescope=tel)
        return measure_epoch(tel, ref, ep)

    measured = measure()
    measure_warm, _ = median_time(measure, max(1, args.repeats // 2))
    cmd = [
        sys.executable,
        "-m",
        "dishsurf",
        "measure",
        str(folder / "ref"),
        str(folder / "epoch"),
        "--out",
        str(folder / "result"),
        "--json",
    ]
    measure_procs = []
    for _ in range(2):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        measure_procs.append(time.perf_counter() - t0)
    size = sum(
        p.stat().st_size for p in folder.rglob("*") if p.is_file() and "result" not in p.parts
    )
    n_cam = len(tel.cameras_mounted)
    out = {
        "telescope": tel.name,
        "cameras": n_cam,
        "exposures": exposures,
        "target_readings": len(result.rows),
        "epoch_files_mb": size / 2**20 / 2,
        "in_process_warm_s": {"median": warm, "min": warm_min},
        "in_process_cold_s": {"median": statistics.median(colds)},
        "whole_process_s": {"median": statistics.median(procs)},
        "per_32_cameras_warm_s": warm * 32 / n_cam,
        "stages_s": result.timings_s,
        "per_camera_s": {
            "median": statistics.median(result.camera_times_s.values()),
            "max": max(result.camera_times_s.values()),
        },
        "goals_s": {"in_process_warm_32_cameras": 0.5, "whole_process": 2.0},
        "measure_epoch_warm_s": {"median": measure_warm, "stages": measured.timings_s},
        "measure_epoch_per_32_cameras_warm_s": measure_warm * 32 / n_cam,
        "dishsurf_measure_process_s": {"median": statistics.median(measure_procs)},
        "measure_goals_s": {"in_process_warm_32_cameras": 0.5, "whole_process_with_figure": 3.0},
        # The machine's speed at the start and the end (a 3-million-step Python loop, s):
        # figures of runs whose probes differ much are not comparable.
        "probe_s": {"before": probe_before, "after": probe_seconds()},
    }
    print(json.dumps(out, indent=2))
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
