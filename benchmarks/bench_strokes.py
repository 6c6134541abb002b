"""Speed of the strokes with their propagated sigma, now and before; prints JSON.

Two cases, each the whole correction stage with the samples' sigmas (the best fit,
the stroke solve, the stroke sigmas) and, for the ratio, the same call with the
former dense stroke variance (:func:`_dense_variance`, kept here: a Cholesky inverse
and five A x A products) in its place:

* qtt (2048 actuators) from a 512 x 512 holography map
  (:func:`dishsurf.holography.handoff.correct_from_map`; the map as in
  ``bench_holo.py``: 12 GHz, 0.1 mm RMS normal field, SNR 3000; not timed);
* offaxis-100 (2209 actuators, table layout) from a 16000-point cloud in the dish
  frame with 30 um sigma (:func:`dishsurf.actuators.correction.correct_cloud`).

The strokes without sigma are timed too, and both variances are compared (the
largest relative difference of the stroke sigmas). Medians of repeated runs beside
the machine's speed probe (:func:`timing.probe_seconds`), since the machine is
shared. One BLAS thread, as the command line runs (``dishsurf.threads``), unless
``OPENBLAS_NUM_THREADS`` is set.

    .venv/bin/python benchmarks/bench_strokes.py [--quick] [--size N]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy loads BLAS

import argparse
import dataclasses
import json
from contextlib import contextmanager

import numpy as np
from scipy.linalg import lapack

import dishsurf.actuators.panels as panels
from dishsurf.actuators.correction import correct_cloud
from dishsurf.holography import invert
from dishsurf.holography.handoff import correct_from_map
from dishsurf.simulate.beams import simulate_beam_map
from dishsurf.simulate.deformation import parse_deformation
from dishsurf.simulate.points import paraboloid_cloud
from dishsurf.telescope import load_telescope
from timing import median_time, probe_seconds


def _dense_variance(lu_matrix, mu_reg, h_sigma):
    """The former ``panels._stroke_variance``: dense ``P H_sigma P``, A x A."""
    m = lu_matrix.toarray()
    factor, info = lapack.dpotrf(m, lower=False, clean=True)
    if info == 0:
        m_inv, info = lapack.dpotri(factor, lower=False)
    if info != 0:
        raise RuntimeError("not positive definite")
    m_inv = np.triu(m_inv) + np.triu(m_inv, 1).T
    p = m_inv
    for _ in range(panels._REFINEMENTS):
        p = m_inv + m_inv @ (mu_reg @ p)
    ph = (h_sigma @ p).T
    return np.maximum(np.einsum("ij,ij->i", ph, p), 0.0)


@contextmanager
def _former_variance():
    fast = panels._stroke_variance
    panels._stroke_variance = _dense_variance
    try:
        yield
    finally:
        panels._stroke_variance = fast


def _case(call, sigma_of, plain, repeats):
    """Timings (s) of ``call`` with the fast and the former variance, and of ``plain``."""
    fast = call()  # warm-up
    with _former_variance():
        former = call()
    diff = np.nanmax(np.abs(sigma_of(fast) / sigma_of(former) - 1.0))
    plain()
    t_plain, _ = median_time(plain, repeats)
    t_fast, _ = median_time(call, repeats)
    with _former_variance():
        t_former, _ = median_time(call, max(1, repeats // 3))
    return {
        "strokes_s": t_plain,
        "strokes_with_sigma_s": t_fast,
        "strokes_with_sigma_former_s": t_former,
        "speed_up": t_former / t_fast,
        "sigma_max_rel_diff": float(diff),
        "n_actuators": len(sigma_of(fast)),
    }


def _qtt_map(size, repeats):
    tel = load_telescope("qtt")
    rng = np.random.default_rng(3)
    field = parse_deformation(
        ["normal:rms_mm=0.1,corr_m=10"], focal_length_m=tel.focal_length_m, radius_m=55.0, rng=rng
    )
    sim = simulate_beam_map(
        tel, frequency_hz=12e9, n=size, deviation=field, defocus_m=2e-3,
        drift_rad=1.0, snr=3000.0, rng=rng,
    )  # fmt: skip
    res = invert(tel, sim.beam_map)
    plain = dataclasses.replace(res, sigma_normal_m=None)
    out = _case(
        lambda: correct_from_map(tel, res),
        lambda hc: hc.correction.solution.sigma_m,
        lambda: correct_from_map(tel, plain),
        repeats,
    )
    return {"map_size": size, **out}


def _offaxis_cloud(n_points, repeats):
    tel = load_telescope("offaxis-100")
    rng = np.random.default_rng(4)
    cloud = paraboloid_cloud(
        n_points, tel.focal_length_m, 100.0, error_m=30e-6 * np.sqrt(3), centre_m=(54.0, 0.0),
        rng=rng,
    )  # fmt: skip
    pts = cloud.points_m
    out = _case(
        lambda: correct_cloud(tel, pts, dish_frame=True, sigma_m=30e-6),
        lambda cc: cc.correction.solution.sigma_m,
        lambda: correct_cloud(tel, pts, dish_frame=True),
        repeats,
    )
    return {"cloud_points": n_points, **out}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    parser.add_argument("--size", type=int, default=512, help="map samples per axis")
    args = parser.parse_args()
    repeats = 3 if args.quick else 7
    out = {
        "qtt_map": _qtt_map(args.size, repeats),
        "offaxis_cloud": _offaxis_cloud(16000, repeats),
        "probe_s": probe_seconds(),
        "openblas_num_threads": os.environ["OPENBLAS_NUM_THREADS"],
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
