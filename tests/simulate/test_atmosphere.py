"""Refraction, turbulence jitter and its scatter estimate, against closed forms."""

import math

import numpy as np
import pytest

from dishsurf.errors import InputError
from dishsurf.simulate.atmosphere import (
    DN_DT_PER_K,
    Weather,
    apparent_shift_m,
    ar1_variance_factor,
    bend_m,
    estimate_turbulence,
    jitter_series,
)


def test_bend_of_48_m_line_at_0p1_k_per_m_matches_closed_form():
    # A horizontal line (along x) across a vertical gradient (up = z): uniform.
    w = Weather(vertical_gradient_k_per_m=0.1, hydrostatic_k_per_m=0.0)
    origin = np.array([0.0, 0.0, 5.0])
    target = np.array([[48.0, 0.0, 5.0]])
    shift = apparent_shift_m(w, origin, target)[0]
    closed = abs(DN_DT_PER_K) * 0.1 * 48.0**2 / 2.0
    assert bend_m(0.1, 48.0) == pytest.approx(closed, rel=1e-12)
    assert closed == pytest.approx(0.111e-3, abs=2e-6)  # m, the 0.1 mm of the brief
    # Seen displaced toward the warm side (up), by the closed form, nothing along x.
    np.testing.assert_allclose(shift, [0.0, 0.0, closed], atol=1e-12)  # m
    # A 4 m line to a drift reference bends by under a micron.
    short = apparent_shift_m(w, origin, np.array([[4.0, 0.0, 5.0]]))[0]
    assert short[2] == pytest.approx(bend_m(0.1, 4.0), rel=1e-9)
    assert 0.7e-6 < short[2] < 0.8e-6  # m


def test_bend_grows_with_height_where_the_gradient_does():
    # g(h) = g0 (1 + h / H) along a vertical-climbing line: the closed form of
    # -int (L - s) k(s) ds with k linear in s is g0 (L^2/2 + L^3/(6 H') ...); check
    # against a fine trapezoid of the same integral instead of the Gauss rule.
    w = Weather(vertical_gradient_k_per_m=0.1, vertical_scale_height_m=20.0, hydrostatic_k_per_m=0)
    origin = np.zeros(3)
    target = np.array([[30.0, 0.0, 10.0]])
    got = apparent_shift_m(w, origin, target)[0]
    c = target[0] / np.linalg.norm(target[0])
    length = np.linalg.norm(target[0])
    s = np.linspace(0.0, length, 20001)
    k = DN_DT_PER_K * w.gradient(s[:, None] * c)
    k_perp = k - (k @ c)[:, None] * c
    want = -np.trapezoid((length - s)[:, None] * k_perp, s, axis=0)
    np.testing.assert_allclose(got, want, atol=1e-10)  # m


def test_averaging_gain_of_jitter_matches_ar1_prediction():
    w = Weather(
        turbulence_px=0.2,
        exposure_interval_s=0.5,
        correlation_time_s=1.0,
        correlation_angle_rad=1e-4,
    )
    rng = np.random.default_rng(3)
    n = 16
    # Many sight lines far apart: independent samples of the epoch mean.
    d = rng.normal(size=(1500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    series = jitter_series(rng, d, n, w)
    per_exposure = series.std()
    of_mean = series.mean(axis=0).std()
    predicted = math.sqrt(n / ar1_variance_factor(w.rho, n))  # 2.0 here, not 4
    assert per_exposure == pytest.approx(0.2, rel=0.05)  # px
    assert per_exposure / of_mean == pytest.approx(predicted, rel=0.10)
    assert predicted < 0.6 * math.sqrt(n)


def test_nearby_sight_lines_jitter_together():
    w = Weather(turbulence_px=0.1, correlation_angle_rad=math.radians(3.0))
    rng = np.random.default_rng(4)
    near = math.radians(1.5)
    d = np.array([[0.0, 0.0, 1.0], [math.sin(near), 0.0, math.cos(near)], [1.0, 0.0, 0.0]])
    s = np.concatenate([jitter_series(rng, d, 4, w) for _ in range(800)])
    corr = np.corrcoef(s[:, :, 0].T)
    assert corr[0, 1] == pytest.approx(math.exp(-0.5 * 0.5**2), abs=0.05)
    assert abs(corr[0, 2]) < 0.05


def test_scatter_estimate_recovers_level_and_correlation():
    w = Weather(turbulence_px=0.1, correlation_angle_rad=1e-4)
    rng = np.random.default_rng(5)
    d = rng.normal(size=(600, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n, white = 6, 0.03
    x = jitter_series(rng, d, n, w) + rng.normal(0.0, white, (n, 600, 2))
    sigma, rho = estimate_turbulence(x.reshape(n, -1), white)
    # Tolerance: 10 % of the level, 0.08 of rho (1200 series of 6 exposures).
    assert sigma == pytest.approx(0.1, rel=0.10)  # px
    assert rho == pytest.approx(w.rho, abs=0.08)
    # The scatter about the mean alone reads low by sqrt(tr(M R) / (n - 1)).
    naive = math.sqrt(max(x.var(axis=0, ddof=1).mean() - white**2, 0.0))
    i = np.arange(n)
    r = w.rho ** np.abs(i[:, None] - i[None, :])
    shrink = math.sqrt(np.trace((np.eye(n) - 1.0 / n) @ r) / (n - 1))
    assert shrink < 0.85
    assert naive == pytest.approx(0.1 * shrink, rel=0.10)  # px


def test_scatter_of_white_noise_reads_no_turbulence():
    rng = np.random.default_rng(6)
    sigma, _ = estimate_turbulence(rng.normal(0.0, 0.03, (5, 2000)), 0.03)
    assert sigma < 0.01  # px


def test_bad_weather_is_refused():
    with pytest.raises(InputError, match="up"):
        Weather(up=(0.0, 0.0, 2.0))
    with pytest.raises(InputError, match="turbulence_px"):
        Weather(turbulence_px=-0.1)
    with pytest.raises(InputError, match="3 exposures"):
        estimate_turbulence(np.zeros((2, 10)), 0.03)


def test_epoch_weather_round_trips_and_old_files_read_as_still_air(tmp_path):
    from dishsurf.io.epoch import read_epoch, write_epoch
    from dishsurf.simulate.atmosphere import weather_from_meta

    frames = {"C1": np.zeros((3, 4, 6), dtype=np.uint16)}
    meta = {"elevation_deg": 45.0, "vertical_gradient_k_per_m": 0.08, "turbulence_px": 0.1}
    write_epoch(tmp_path / "new", telescope_name="demo", meta=meta, frames=frames)
    w = weather_from_meta(read_epoch(tmp_path / "new").meta)
    assert (w.vertical_gradient_k_per_m, w.turbulence_px) == (0.08, 0.1)
    write_epoch(
        tmp_path / "old", telescope_name="demo", meta={"elevation_deg": 45.0}, frames=frames
    )
    assert weather_from_meta(read_epoch(tmp_path / "old").meta) == Weather()
    with pytest.raises(InputError, match="turbulence_px"):
        write_epoch(
            tmp_path / "bad",
            telescope_name="demo",
            meta={"elevation_deg": 45.0, "turbulence_px": "high"},
            frames=frames,
        )
