"""The strokes' sigma from a map (``holo invert --strokes``) against the spread of noisy maps.

The truth is the scatter of the strokes and the actuators' deviations over maps
simulated with independent receiver noise on the beam samples
(:func:`~dishsurf.simulate.beams.simulate_beam_map` with ``snr``), each inverted and
taken through the same stroke stage; the reported sigma comes from one of the maps.
"""

import numpy as np
import pytest

from dishsurf.holography import invert
from dishsurf.holography.handoff import correct_from_map, correct_normal_map
from dishsurf.simulate.beams import simulate_beam_map
from dishsurf.telescope import load_telescope

TEL = load_telescope("generic-small")
SNR = 1000.0
MAPS = 20


def _bump(x, y):
    """A 0.1 mm normal bump off the centre, m (any shape: the sigma is the noise's)."""
    return 1e-4 * np.exp(-((np.hypot(x - 1.5, y + 1.0) / 1.5) ** 2))


def test_the_stroke_sigma_is_the_spread_of_noisy_maps():
    rng = np.random.default_rng(7)
    # 48 x 48 keeps the 20 simulations (the blockage's shadows) within a few seconds.
    kw = {"frequency_hz": 12e9, "n": 48, "normal_m": _bump, "defocus_m": 5e-4, "snr": SNR}
    maps = [invert(TEL, simulate_beam_map(TEL, rng=rng, **kw).beam_map) for _ in range(MAPS)]
    reported = correct_from_map(TEL, maps[0]).correction
    sigma_dev = reported.actuator_sigma_m
    sigma_stroke = reported.strokes.sigma_mm * 1e-3
    devs, strokes = [], []
    for res in maps:
        # The same estimator (the fit weighted by the sampled sigma), its
        # propagation skipped: only the values are wanted here.
        corr, _ = correct_normal_map(TEL, res, actuator_sigma_m=sigma_dev)
        devs.append(corr.actuator_deviation_m)
        strokes.append(corr.strokes.stroke_mm * 1e-3)
    covered = ~reported.uncovered
    assert covered.sum() > 50
    for name, values, sigma in (("deviation", devs, sigma_dev), ("stroke", strokes, sigma_stroke)):
        spread = np.std(values, axis=0, ddof=1)[covered]
        ratio = np.sqrt(np.mean(spread**2) / np.mean(sigma[covered] ** 2))
        print(f"{name}: spread over reported sigma {ratio:.3f}")
        # 20 maps x 92 actuators (correlated neighbours): seeds 1-4 gave 0.94-1.04;
        # the independent-sample propagation this replaces gave 0.52-0.57.
        assert ratio == pytest.approx(1.0, abs=0.15), (name, ratio)
    assert np.median(sigma_dev[covered]) > 1e-6  # m: a real noise


def test_a_map_that_misses_the_panels_is_refused_in_one_line():
    from dataclasses import replace

    from dishsurf.errors import InputError

    res = invert(TEL, simulate_beam_map(TEL, frequency_hz=12e9, n=32, defocus_m=5e-4).beam_map)
    one = np.zeros_like(res.mask)
    one[16, 16] = True  # the centre pixel: the hub, no panel
    bad = replace(
        res,
        mask=one,
        normal_m=np.where(one, res.normal_m, np.nan),
        sigma_normal_m=np.where(one, res.sigma_normal_m, np.nan),
    )
    with pytest.raises(InputError, match="panel samples fall inside the map's mask"):
        correct_from_map(TEL, bad)
