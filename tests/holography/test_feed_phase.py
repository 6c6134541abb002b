"""The feed's own phase pattern: simulated, read as surface when left in, removed when
given. The pattern is written here from the geometry (the feed angle of the ray to
each aperture point), not taken from the inversion."""

import numpy as np
import pytest
from aperture_kernel import smoothed_field

from dishsurf.errors import InputError
from dishsurf.holography import invert
from dishsurf.holography.inversion import without_terms
from dishsurf.simulate.beams import simulate_beam_map
from dishsurf.telescope import load_telescope

C = 299_792_458.0
FREQ = 12e9
COEF = (0.3, 0.6)  # rad at theta = 1 rad: a horn's phase error, ~0.4 + 0.9 rad at the rim


def _bump(x, y):
    return 2e-4 * np.exp(-((np.hypot(x - 2.0, y + 1.0) / 1.2) ** 2))


def _phase(tel, gx, gy):
    """The pattern at aperture points: theta the feed angle of the ray, rad."""
    theta = 2 * np.arctan(np.hypot(gx, gy) / (2 * tel.focal_length_m))
    return COEF[0] * theta**2 + COEF[1] * theta**4


def _smoothed(tel, beam, with_pattern):
    """The fine aperture field (times the pattern's ``exp(-j phi)``) seen through the
    map window on the inversion's grid."""
    phase = (lambda gx, gy: _phase(tel, gx, gy)) if with_pattern else None
    return smoothed_field(
        tel, beam, frequency_hz=FREQ, normal_m=_bump, defocus_m=1e-3, phase_rad=phase
    )


@pytest.fixture(scope="module")
def maps():
    tel = load_telescope("generic-small")
    kw = {"frequency_hz": FREQ, "n": 64, "normal_m": _bump, "defocus_m": 1e-3}
    plain = simulate_beam_map(tel, **kw)
    fed = simulate_beam_map(tel, feed_phase_rad=COEF, **kw)
    return tel, invert(tel, plain.beam_map), fed.beam_map


def test_a_given_feed_pattern_is_removed(maps):
    tel, plain, fed = maps
    res = invert(tel, fed, feed_phase_rad=COEF)
    m = plain.mask & res.mask
    diff = np.where(m, res.normal_m - plain.normal_m, np.nan)
    # What is left is the window's smoothing of the pattern, which does not commute
    # with removing it after the FFT (steepest at the rim): predicted from the kernel.
    k = 2 * np.pi * FREQ / C
    gx, gy = np.meshgrid(res.x_m, res.y_m)
    secant = np.sqrt(1 + (gx**2 + gy**2) / (4 * tel.focal_length_m**2))
    a_fed, a_plain = _smoothed(tel, fed, True), _smoothed(tel, fed, False)
    phase = np.angle(a_fed * np.exp(1j * _phase(tel, gx, gy)) / a_plain)
    predicted = without_terms(tel, plain, np.where(m, phase / (2 * k) * secant, np.nan))
    rms = np.sqrt(np.nanmean(diff**2))
    assert np.sqrt(np.nanmean((diff - predicted) ** 2)) < 0.05 * rms
    assert rms < 0.2 * 147e-6  # m: against 147 um with the pattern left in


def test_a_feed_pattern_left_in_reads_as_its_path_less_the_removed_terms(maps):
    tel, plain, fed = maps
    res = invert(tel, fed)
    m = plain.mask & res.mask
    gx, gy = np.meshgrid(res.x_m, res.y_m)
    f = tel.focal_length_m
    theta = 2 * np.arctan(np.hypot(gx, gy) / (2 * f))
    k = 2 * np.pi * FREQ / C
    # The pattern as a path phi / k: a surface pushed away from the focus by
    # phi / 2k along the axis (a longer path reads as a negative normal deviation).
    secant = np.sqrt(1 + (gx**2 + gy**2) / (4 * f * f))
    pattern = -(COEF[0] * theta**2 + COEF[1] * theta**4) / (2 * k) * secant
    want = without_terms(tel, res, np.where(m, pattern, np.nan))
    got = res.normal_m - plain.normal_m
    assert np.sqrt(np.nanmean(want[m] ** 2)) > 20e-6  # m: the pattern is seen
    # Its sign and size, to the window's smoothing of the pattern (~22 um, the
    # remainder predicted in the test above): 24 um measured against 141 um; with the
    # sign wrong it would be ~280 um.
    assert np.sqrt(np.mean((got - want)[m] ** 2)) < 0.2 * np.sqrt(np.nanmean(want[m] ** 2))


def test_a_malformed_pattern_is_refused(maps):
    tel, _, fed = maps
    with pytest.raises(InputError, match="expected two numbers"):
        invert(tel, fed, feed_phase_rad=(0.3,))
