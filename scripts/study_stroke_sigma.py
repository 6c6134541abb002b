"""Study: the strokes' sigma of ``holo invert --strokes`` against the spread of noisy maps.

Per seed: ``--maps`` beam maps of generic-small at 12 GHz (a 0.1 mm bump, the feed
0.5 mm out, SNR ``--snr``) simulated with independent receiver noise, each inverted
and taken through the stroke stage (the fit weighted by the sampled sigma); the
sigma is reported from the first map by
:func:`~dishsurf.holography.handoff.correct_from_map` (draws of the map's pixel
noise) and, for comparison, by the same draws averaged over panel neighbours
(``actuator_noise(..., smooth=True)``) and by the stroke stage's independent-sample
propagation (``correct_normal_map`` without ``actuator_sigma_m``). Prints, per seed, the spread
of the actuators' deviation over each sigma, pooled over the covered actuators (1 is
honest; < 1 an overstated sigma), as one JSON line.

Usage (from the repository root; about 15 s per seed at 48 x 48, 25 s at 64 x 64)::

    PYTHONPATH=src .venv/bin/python scripts/study_stroke_sigma.py --size 48 --seeds 1 2 3 4
"""

import argparse
import json

import numpy as np

from dishsurf.holography import invert
from dishsurf.holography.handoff import (
    NOISE_DRAWS,
    actuator_noise,
    correct_from_map,
    correct_normal_map,
)
from dishsurf.simulate.beams import simulate_beam_map
from dishsurf.telescope import load_telescope


def _bump(x, y):
    """A 0.1 mm normal bump off the centre, m."""
    return 1e-4 * np.exp(-((np.hypot(x - 1.5, y + 1.0) / 1.5) ** 2))


def one_seed(tel, seed, size, maps, snr):
    """The pooled spread over the two sigmas for one seed, as a dict."""
    rng = np.random.default_rng(seed)
    kw = {"frequency_hz": 12e9, "n": size, "normal_m": _bump, "defocus_m": 5e-4, "snr": snr}
    results = [invert(tel, simulate_beam_map(tel, rng=rng, **kw).beam_map) for _ in range(maps)]
    drawn = correct_from_map(tel, results[0]).correction
    analytic, _ = correct_normal_map(tel, results[0])
    smoothed = actuator_noise(
        tel, results[0], rng=np.random.default_rng(0), draws=NOISE_DRAWS, smooth=True
    )
    devs = np.array(
        [
            correct_normal_map(tel, r, actuator_sigma_m=drawn.actuator_sigma_m)[
                0
            ].actuator_deviation_m
            for r in results
        ]
    )
    covered = ~drawn.uncovered
    spread = devs.std(axis=0, ddof=1)[covered]

    def ratio(sigma):
        return float(np.sqrt(np.mean(spread**2) / np.mean(sigma[covered] ** 2)))

    return {
        "seed": seed,
        "size": size,
        "maps": maps,
        "covered": int(covered.sum()),
        "spread_over_drawn_sigma": ratio(drawn.actuator_sigma_m),
        "spread_over_smoothed_sigma": ratio(smoothed),
        "spread_over_analytic_sigma": ratio(analytic.actuator_sigma_m),
        "median_drawn_sigma_um": float(np.median(drawn.actuator_sigma_m[covered]) * 1e6),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=48, help="map samples per axis")
    parser.add_argument("--maps", type=int, default=20, help="noisy maps per seed")
    parser.add_argument("--snr", type=float, default=1000.0, help="peak over noise RMS")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4])
    args = parser.parse_args()
    tel = load_telescope("generic-small")
    for seed in args.seeds:
        print(json.dumps(one_seed(tel, seed, args.size, args.maps, args.snr)), flush=True)


if __name__ == "__main__":
    main()
