"""Near-field maps: a source at R = 3 km, the feed refocused for it, against the same
dish seen from infinity. The truth is computed here from the geometry (the path
``sqrt(R^2 + r^2) - R``, the lens equation's refocus ``F^2 / R``) and the map window's
Dirichlet kernel, not by the inversion's own correction."""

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
R = 3000.0  # m: a tower, well inside 2 D^2 / lambda = 11.5 km for 12 m at 12 GHz


def _bump(x, y):
    return 2e-4 * np.exp(-((np.hypot(x - 2.0, y + 1.0) / 1.2) ** 2))


def _path(tel, r):
    """The spherical wave's extra path and the refocused feed's (exact, no series), m."""
    f = tel.focal_length_m
    a2 = r**2 / (4 * f * f)
    return np.sqrt(R**2 + r**2) - R + f**2 / R * ((1 - a2) / (1 + a2) - 1)


@pytest.fixture(scope="module")
def maps():
    tel = load_telescope("generic-small")
    kw = {"frequency_hz": FREQ, "n": 64, "normal_m": _bump, "defocus_m": 1e-3}
    far = simulate_beam_map(tel, **kw)
    near = simulate_beam_map(tel, source_distance_m=R, **kw)
    return tel, far, near, invert(tel, far.beam_map)


def _smoothed(tel, beam, extra_path):
    """The fine aperture field (times ``exp(-j k extra_path(r))``) seen through the map
    window on the inversion's grid."""
    k = 2 * np.pi * FREQ / C
    return smoothed_field(
        tel,
        beam,
        frequency_hz=FREQ,
        normal_m=_bump,
        defocus_m=1e-3,
        phase_rad=lambda gx, gy: k * extra_path(np.hypot(gx, gy)),
    )


def _rms(a):
    return float(np.sqrt(np.nanmean(a**2)))


def test_an_uncorrected_near_field_map_is_refused(maps):
    tel, _, near, _ = maps
    with pytest.raises(InputError, match=r"within the far field .*--near-field-correct"):
        invert(tel, near.beam_map)
    with pytest.raises(InputError, match="one correction, not two"):
        invert(tel, near.beam_map, near_field_correct=True, near_field_corrected=True)


def test_the_corrected_map_is_the_far_field_map(maps):
    tel, _, near, res_far = maps
    res = invert(tel, near.beam_map, near_field_correct=True)
    assert res.near_field_distance_m == R
    keep = res.mask & res_far.mask
    diff = np.where(keep, res.normal_m - res_far.normal_m, np.nan)
    # What is left is the window's smoothing of the near-field phase, which does not
    # commute with removing it after the FFT: predicted from the kernel directly.
    lam = C / FREQ
    k = 2 * np.pi / lam
    gx, gy = np.meshgrid(res.x_m, res.y_m)
    r = np.hypot(gx, gy)
    secant = np.sqrt(1 + r**2 / (4 * tel.focal_length_m**2))
    a_near = _smoothed(tel, near.beam_map, lambda rr: _path(tel, rr))
    a_far = _smoothed(tel, near.beam_map, lambda rr: 0 * rr)
    phase = np.angle(a_near * np.exp(1j * k * _path(tel, r)) / a_far)
    predicted = without_terms(tel, res_far, np.where(keep, phase / (2 * k) * secant, np.nan))
    assert _rms(diff - predicted) < 0.1e-6  # m: 0.01 um measured (the term fits' weights)
    assert _rms(diff) < 10e-6  # m: 8.5 um measured, all of it the smoothing above
    assert abs(res.removed["defocus_m"] - res_far.removed["defocus_m"]) < 5e-6  # m


def test_without_the_correction_the_quartic_path_is_left(maps):
    tel, _, near, res_far = maps
    # near_field_corrected claims a correction that was not made: the map as it is.
    res = invert(tel, near.beam_map, near_field_corrected=True)
    keep = res.mask & res_far.mask
    diff = np.where(keep, res.normal_m - res_far.normal_m, np.nan)
    gx, gy = np.meshgrid(res.x_m, res.y_m)
    r = np.hypot(gx, gy)
    secant = np.sqrt(1 + r**2 / (4 * tel.focal_length_m**2))
    # The focus term takes what it can of the path; the rest, ~ r^4 / 8 F^2 R, stays
    # (a half-path error of -path / 2), smoothed by the window as above.
    expected = without_terms(tel, res_far, np.where(keep, -_path(tel, r) / 2 * secant, np.nan))
    assert _rms(expected) > 50e-6  # m: 64 um, large beside the corrected map's 8.5 um
    # Measured: 66.9 um against 64.2 um expected, 9.6 um RMS apart. The window's
    # smoothing of the path (8.5 um RMS, the test above) is 13 % of the expected size:
    # twice that is the tolerance on the size and the shape.
    assert _rms(diff) == pytest.approx(_rms(expected), rel=0.26)
    assert _rms(diff - expected) < 0.26 * _rms(expected)
    # Its size: r^4 / 8 F^2 R at the rim, 2.3 mm of path; less its focus-term part.
    f = tel.focal_length_m
    assert 6.0**4 / (8 * f**2 * R) == pytest.approx(2.34e-3, rel=0.01)


def test_the_cli_refuses_then_corrects(tmp_path):
    import json

    from typer.testing import CliRunner

    from dishsurf.cli.main import app

    def run(*args):
        r = CliRunner().invoke(app, [str(a) for a in args])
        return r.exit_code, r.stdout, r.stderr

    beam = tmp_path / "tower.txt"
    code, _, err = run(
        "holo", "simulate", "-t", "generic-small", "--map-size", 32, "--source-distance-m", R,
        "--time-utc", "2026-12-01T03:00:00Z", "--out", beam,
    )  # fmt: skip
    assert code == 0, err
    code, _, err = run("holo", "invert", beam, "-t", "generic-small")
    assert code == 2 and err.strip().count("\n") == 0 and "--near-field-correct" in err
    code, out, err = run("holo", "invert", beam, "-t", "generic-small", "--json",
                         "--near-field-correct")  # fmt: skip
    assert code == 0, err
    assert json.loads(out)["near_field_corrected_for_m"] == R
