"""``dishsurf measure`` on a qtt epoch: frames on disk -> the stroke table; prints JSON.

Simulates a reference and a deformed epoch of the ``qtt`` preset (96 cameras, their
readout windows, the preset's 25 exposures unless ``--exposures``; the simulated true
structure's gravity at 20 deg against the 45 deg rigging, :mod:`dishsurf.simulate.truth`,
a rigid shift of the dish, camera drift; the part of it outside the solver's basis is
in the JSON, ``truth_outside_basis``)
into a folder, then times, with medians of repeats:

* in process, warm file cache, without the figure: ``read_epoch`` x 2 +
  ``measure_epoch``, per stage (its ``timings_s``) and scaled to 32 cameras; the
  first call (which also builds the telescope's modal basis) separately;
* in a fresh process: the load modes (``surface.modes.load_modes``) from a disk
  cache (``DISHSURF_CACHE_DIR`` set to a warmed temporary folder) and as a plain
  ``dishsurf`` process gets them (no cache variable: built, since the cache is
  opt-in), and importing ``dishsurf.cli.main``;
* the whole ``dishsurf measure REF EPOCH --out OUT --json`` process, with the figure
  and with ``--no-plot`` (``OUT`` removed before each run; exit 0 or 4 both count);
* a speed probe: a 3-million-step Python loop, so that figures of different days
  and machines compare (divide by it).

OpenBLAS runs one thread, as in ``dishsurf`` itself, unless ``OPENBLAS_NUM_THREADS``
is set (``OPENBLAS_NUM_THREADS=2`` is this machine's OpenBLAS default). The JSON also
gives the load average: the machine is shared.

Goals on the 2-core machine (issue 5): ``measure_epoch`` <= 0.5 s per 32 cameras'
worth of targets in process warm (<= 1.5 s for the 96 qtt cameras), and the whole
``dishsurf measure`` process, figure included, <= 3 s.

    .venv/bin/python benchmarks/bench_measure.py [--dir DIR] [--exposures N] [--repeats N]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# As `dishsurf` itself does (cli/main.py), one OpenBLAS thread unless told otherwise,
# before numpy loads it, so that in-process and whole-process figures are alike. On
# the shared 2-core machine two threads made the image solve's 704 x 704 Cholesky
# 0.1-1.5 s instead of 0.01-0.03 s whenever the other core was busy.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from dishsurf.io.epoch import read_epoch, write_epoch
from dishsurf.pipeline import measure_epoch
from dishsurf.simulate.scenarios import demo_outside_basis, demo_truth, random_drift, render_pair
from dishsurf.telescope import load_telescope
from timing import median_time, probe_seconds

GOALS_S = {
    "measure_epoch_warm_per_32_cameras": 0.5,
    "measure_epoch_warm_qtt_96_cameras": 1.5,
    "dishsurf_measure_process_with_figure": 3.0,
}


def _simulate(tel, folder, exposures):
    """Write ``folder/ref`` and ``folder/epoch``: a reference and a deformed epoch;
    returns how much of the truth lies outside the solver's basis."""
    rng = np.random.default_rng(1)
    field = demo_truth(tel, elevation_deg=20.0, rng=rng, inplane_rms_m=0.0)
    drift = random_drift(tel, rng)
    ref, ep = render_pair(tel, field, exposures=exposures, rng=rng, drift=drift)
    for name, render, is_ref in (("ref", ref, True), ("epoch", ep, False)):
        write_epoch(
            folder / name,
            telescope_name=tel.name,
            frames=render.frames,
            meta={"reference": is_ref, "elevation_deg": 20.0, "exposures": exposures},
        )
    return demo_outside_basis(tel, field)


def _child_seconds(code, repeats, *, drop=(), **env):
    """Median of what a fresh interpreter running ``code`` prints (seconds); ``drop``
    names environment variables the child does not get."""
    times = []
    for _ in range(repeats):
        out = subprocess.run(
            [sys.executable, "-c", code],
            check=True,
            capture_output=True,
            text=True,
            env={**{k: v for k, v in os.environ.items() if k not in drop}, **env},
        )
        times.append(float(out.stdout.split()[-1]))
    return statistics.median(times)


def _process_seconds(cmd, repeats, out_dir):
    """Median and minimum wall time of running ``cmd`` to completion, ``out_dir`` removed
    before each run; exit 0 or 4 ("done, but look") are both a finished measurement."""
    times = []
    for _ in range(repeats):
        shutil.rmtree(out_dir, ignore_errors=True)
        t0 = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, check=False)
        times.append(time.perf_counter() - t0)
        if done.returncode not in (0, 4):
            raise SystemExit(f"{' '.join(cmd)} exited {done.returncode}: {done.stderr[-300:]}")
    return statistics.median(times), min(times)


def _median_stages(runs):
    """Per-key median of several ``timings_s`` dicts."""
    return {k: statistics.median(r[k] for r in runs) for k in runs[0]}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", type=Path, help="Reuse (or create) epochs in this folder.")
    parser.add_argument("--exposures", type=int, default=None, help="default: the preset's")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    tel = load_telescope("qtt")
    exposures = args.exposures or tel.cameras_mounted[0].spec.exposures
    tmp = None
    folder = args.dir
    if folder is None:
        tmp = tempfile.TemporaryDirectory()
        folder = Path(tmp.name)
    have = read_epoch(folder / "epoch").exposures if (folder / "epoch/epoch.json").exists() else 0
    outside = None  # epochs reused from --dir: their truth is not known here
    if have != exposures:
        t0 = time.perf_counter()
        outside = _simulate(tel, folder, exposures)
        print(f"simulated in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    n_cam = len(tel.cameras_mounted)

    runs, target_runs = [], []

    def measure():
        ref = read_epoch(folder / "ref", telescope=tel)
        ep = read_epoch(folder / "epoch", telescope=tel)
        m = measure_epoch(tel, ref, ep)
        runs.append(m.timings_s)
        target_runs.append(m.targets.timings_s)

    first, _ = median_time(measure, 1)  # builds the modal basis; warms the file cache
    runs.clear()
    target_runs.clear()
    warm, warm_min = median_time(measure, args.repeats)

    py = "import time; t = time.perf_counter(); {}; print(time.perf_counter() - t)"
    load_code = (
        "from dishsurf.telescope import load_telescope; "
        "from dishsurf.surface.modes import load_modes; tel = load_telescope('qtt'); "
        + py.format("load_modes(tel)")
    )
    probe = probe_seconds()
    import_s = _child_seconds(py.format("import dishsurf.cli.main"), args.repeats)
    with tempfile.TemporaryDirectory() as cache:
        _child_seconds(load_code, 1, DISHSURF_CACHE_DIR=cache)  # warm it
        load_modes_s = _child_seconds(
            load_code, max(1, args.repeats // 2), DISHSURF_CACHE_DIR=cache
        )
    plain = {k: v for k, v in os.environ.items() if k != "DISHSURF_CACHE_DIR"}
    load_modes_plain_s = _child_seconds(load_code, max(1, args.repeats // 2), **plain)
    cmd = [sys.executable, "-m", "dishsurf", "measure", str(folder / "ref")]
    cmd += [str(folder / "epoch"), "--out", str(folder / "result"), "--json"]
    proc, proc_min = _process_seconds(cmd, args.repeats, folder / "result")
    proc_np, proc_np_min = _process_seconds([*cmd, "--no-plot"], args.repeats, folder / "result")
    out = {
        "telescope": tel.name,
        "cameras": n_cam,
        "exposures": exposures,
        "repeats": args.repeats,
        "measure_epoch_first_call_s": first,
        "measure_epoch_warm_s": {"median": warm, "min": warm_min},
        "measure_epoch_warm_per_32_cameras_s": warm * 32 / n_cam,
        "measure_epoch_stages_s": _median_stages(runs),
        "targets_stages_s": _median_stages(target_runs),
        "load_modes_fresh_process_s": {
            "disk_cache": load_modes_s,
            "no_cache_variable": load_modes_plain_s,
        },
        "import_cli_main_s": import_s,
        "dishsurf_measure_process_s": {"median": proc, "min": proc_min},
        "dishsurf_measure_no_plot_process_s": {"median": proc_np, "min": proc_np_min},
        "goals_s": GOALS_S,
        # A timing benchmark, but its truth is stated: the part the solver cannot fit.
        "truth_outside_basis": None
        if outside is None
        else {
            "outside_rms_mm": outside.outside_rms_m * 1e3,
            "after_fit_rms_mm": outside.after_fit_rms_m * 1e3,
            "fraction": outside.fraction,
        },
        "speed_probe_3m_loop_s": probe,
        # The machine is shared: its load while this ran says how far to trust it.
        "load_average_1_5_15_min": [round(v, 2) for v in os.getloadavg()],
        "openblas_num_threads": os.environ["OPENBLAS_NUM_THREADS"],
    }
    print(json.dumps(out, indent=2))
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
