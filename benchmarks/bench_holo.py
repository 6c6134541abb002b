"""Speed of the holography inversion of a 512 x 512 map and of its strokes; prints JSON.

The map: qtt at 12 GHz, a random normal field of 0.1 mm RMS, a 2 mm defocus, a
1-rad reference drift, SNR 3000 (simulated on a grid 4x finer than the inversion's,
not timed). Timed: :func:`dishsurf.holography.invert` (drift calibration, FFT,
term fit, masks, figures; goal <= 0.5 s) and
:func:`dishsurf.holography.handoff.correct_from_map` (the map sampled at the panel
samples, the best-fit paraboloid, the stroke solve) without the predicted sigma
(goal <= 0.5 s) and with it (stated: the sigma is :data:`~dishsurf.holography.handoff.
NOISE_DRAWS` noise maps through the same stages). The gridding of scattered samples
is not timed (the goal excludes it): ``--scattered`` times it apart, on a jittered
raster.
Medians of repeated runs beside the machine's speed probe
(:func:`timing.probe_seconds`), since the machine is shared.

    .venv/bin/python benchmarks/bench_holo.py [--quick] [--scattered]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np

from dishsurf.holography import invert
from dishsurf.holography.handoff import NOISE_DRAWS, correct_from_map
from dishsurf.simulate.beams import simulate_beam_map
from dishsurf.simulate.deformation import parse_deformation
from dishsurf.telescope import load_telescope
from timing import median_time, probe_seconds

GOAL_S = 0.5


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    parser.add_argument("--size", type=int, default=512, help="map samples per axis")
    parser.add_argument("--scattered", action="store_true", help="also time the gridding")
    args = parser.parse_args()
    tel = load_telescope("qtt")
    rng = np.random.default_rng(3)
    field = parse_deformation(
        ["normal:rms_mm=0.1,corr_m=10"], focal_length_m=tel.focal_length_m, radius_m=55.0, rng=rng
    )
    t0 = time.perf_counter()
    sim = simulate_beam_map(
        tel, frequency_hz=12e9, n=args.size, deviation=field, defocus_m=2e-3,
        drift_rad=1.0, snr=3000.0, rng=rng,
    )  # fmt: skip
    simulate_s = time.perf_counter() - t0
    res = invert(tel, sim.beam_map)  # warm-up and a check
    repeats = 3 if args.quick else 9
    median, best = median_time(lambda: invert(tel, sim.beam_map), repeats)
    plain = dataclasses.replace(res, sigma_normal_m=None)
    correct_from_map(tel, plain)  # warm-up (imports, the panel samples)
    strokes_s, _ = median_time(lambda: correct_from_map(tel, plain), repeats)
    sigma_s, _ = median_time(lambda: correct_from_map(tel, res), repeats)
    out = {
        "map_size": args.size,
        "invert_median_s": median,
        "invert_best_s": best,
        "goal_s": GOAL_S,
        "strokes_median_s": strokes_s,
        "strokes_goal_s": GOAL_S,
        "strokes_with_sigma_median_s": sigma_s,
        "strokes_sigma_draws": NOISE_DRAWS,
        "simulate_s": simulate_s,
        "probe_s": probe_seconds(),
        "rms_normal_um": res.rms_normal_m * 1e6,
        "defocus_mm": res.removed["defocus_m"] * 1e3,
        "resolution_m": res.resolution_m,
        "n_actuators": correct_from_map(tel, plain).correction.summary()["n_actuators"],
    }
    if args.scattered:
        out.update(_scattered(tel, sim.beam_map, rng))
    print(json.dumps(out, indent=1))


def _scattered(tel, beam, rng):
    """Gridding and inversion of the map's beam at 0.2-cell jittered points, s.

    The beam there is the raster's own trigonometric polynomial (FINUFFT of its
    aperture field, to 1e-12): a speed probe; direct summation at 262144 scattered
    points takes minutes. Its accuracy is ``tests/holography/test_gridding.py``'s.
    """
    from dishsurf.holography.gridding import BeamSamples
    from dishsurf.holography.nufft import nufft_forward, nufft_plan

    n = beam.u.size
    gu, gv = np.meshgrid(np.arange(n) - n // 2, np.arange(n) - n // 2)
    tu = (gu + 0.2 * rng.standard_normal(gu.shape)).ravel()
    tv = (gv + 0.2 * rng.standard_normal(gv.shape)).ravel()
    coef = np.fft.fftshift(np.fft.fft2(np.fft.ifftshift(beam.values))) / beam.values.size
    values = nufft_forward(nufft_plan(tu, tv, beam.values.shape), coef)
    du = beam.u[1] - beam.u[0]
    samples = BeamSamples(tu * du, tv * du, values, beam.u, beam.v, beam.frequency_hz,
                          snr=beam.snr)  # fmt: skip
    t0 = time.perf_counter()
    res = invert(tel, samples)
    return {
        "scattered_grid_and_invert_s": time.perf_counter() - t0,
        "scattered_gridding_iterations": res.gridding["iterations"],
        "scattered_gridding_residual_rms": res.gridding["residual_rms"],
    }


if __name__ == "__main__":
    main()
