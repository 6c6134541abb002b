"""Holography and the hub cameras on one simulated dish (docs/holography.md).

The map's sigma at the actuators is checked against the spread of maps whose beam
samples got noise (not the pixel noise the propagation draws), the removed terms'
shapes against the inversion's own removal, and one reduced draw of the study
(``scripts/study_holo_cameras.py``) against its truths and the truth-free check.
"""

from dataclasses import replace

import numpy as np
import pytest

from dishsurf.design.holo_cameras import HoloCameraSetup, draw_holo_cameras
from dishsurf.holography import invert
from dishsurf.holography.handoff import actuator_noise, correct_normal_map, term_shapes
from dishsurf.holography.inversion import without_terms
from dishsurf.simulate.beams import simulate_beam_map
from dishsurf.simulate.deformation import parse_deformation
from dishsurf.telescope import load_telescope

SMALL = load_telescope("generic-small")


@pytest.fixture(scope="module")
def small_map():
    rng = np.random.default_rng(5)
    field = parse_deformation(
        ["normal:rms_mm=0.1,corr_m=2"],
        focal_length_m=SMALL.focal_length_m,
        radius_m=SMALL.optics.diameter_m / 2,
        rng=rng,
    )
    return simulate_beam_map(SMALL, frequency_hz=12e9, n=64, aperture_span=1.5, deviation=field)


def test_actuator_noise_is_the_spread_of_noisy_maps(small_map):
    # Noise added to the beam samples (what a receiver adds), inverted, taken to the
    # actuators: the spread there is what actuator_noise predicts from the pixels.
    snr = 2000.0
    rng = np.random.default_rng(11)
    clean = small_map.beam_map
    sigma_c = np.abs(clean.values).max() / snr / np.sqrt(2.0)

    def noisy():
        v = clean.values + sigma_c * (
            rng.standard_normal(clean.values.shape) + 1j * rng.standard_normal(clean.values.shape)
        )
        return invert(SMALL, replace(clean, values=v, snr=snr))

    first = noisy()
    predicted = actuator_noise(SMALL, first, rng=rng, draws=40)
    devs = []
    for _ in range(30):
        corr, _ = correct_normal_map(SMALL, noisy(), actuator_sigma_m=predicted)
        devs.append(corr.actuator_deviation_m)
    devs = np.array(devs)
    spread = devs.std(axis=0, ddof=1)
    covered = ~corr.uncovered
    ratio = np.sqrt(np.mean(spread[covered] ** 2) / np.mean(predicted[covered] ** 2))
    print(f"spread over predicted: {ratio:.3f}")
    # 30 maps x ~110 actuators: the pooled ratio's own scatter is ~2 %.
    assert ratio == pytest.approx(1.0, abs=0.1), ratio
    assert np.median(predicted[covered]) > 1e-6  # m: a real noise


def test_term_shapes_are_what_the_inversion_removes(small_map):
    res = invert(SMALL, small_map.beam_map)
    gx, gy = np.meshgrid(res.x_m, res.y_m)
    on = res.mask
    xy = np.column_stack([gx[on], gy[on]])
    # A piston, a pointing offset, 0.2 mm of focus and (prime focus) 0.5 mm of lateral
    # feed, as a normal map.
    coef = np.array([0.3, 1e-5, -2e-5, 2e-4, 5e-4, -3e-4])[: len(res.terms)]
    assert len(res.terms) == 6  # prime focus: the lateral terms are fitted
    grid = np.full(gx.shape, np.nan)
    grid[on] = term_shapes(SMALL, res, xy) @ coef
    left = without_terms(SMALL, res, grid)
    assert np.nanmax(np.abs(grid)) > 1e-4  # m: a real signal
    assert np.nanmax(np.abs(left)) < 1e-9  # m


def test_holography_and_cameras_on_one_dish():
    # One draw, reduced to run in seconds: a smooth random change (not the study's
    # thermal one on a true structure, tens of seconds to build), a 128 x 128 map
    # (1.07 m resolution: it blurs the 0.1 mm setting errors of A by ~0.02 mm RMS,
    # which a map's noise sigma does not hold, so SNR 3000 makes the noise the larger
    # part here) and one camera solve (the change is the hand-off's solve less the
    # reference map). One draw: the bands are wider than the study's 10-draw ones.
    setup = HoloCameraSetup(
        map_size=128, snr=3000.0, change="smooth", separate_camera_solve=False, noise_draws=8
    )
    d = draw_holo_cameras(load_telescope("qtt"), setup, seed=0)
    print(d)
    assert d["change_rms_mm"] > 0.05 and d["map_a_rms_mm"] > 0.05  # real signals
    # (a) each path against its truth.
    # Bands of a factor 4/3 either way: a sigma wrong by 1.5x fails them (measured
    # 1.15 for holography, 0.83 for (b) and (c)).
    assert 0.75 < d["a_holo_b_z_rms"] < 1.33
    assert d["a_camera_error_rms_mm"] < 0.04  # the goal is 0.03 over many draws
    # (b) the truth-free check and (c) the hand-off through the stroke CSV, whose
    # sigma holds map A's (without it the ratio is larger: 1.02 measured).
    assert 0.75 < d["b_z_rms"] < 1.33
    assert 0.75 < d["c_z_rms"] < 1.33
    assert d["c_z_rms"] < d["c_z_rms_without_map_a_sigma"]
