"""Scattered samples: the non-uniform FFT against direct sums, and a jittered raster
gridded and inverted against the raster's own inversion, with the error predicted
from the jitter and the raster field's leakage beyond the fitted disc."""

import numpy as np
import pytest

from dishsurf.errors import InputError
from dishsurf.holography import invert
from dishsurf.holography.gridding import (
    BeamSamples,
    _check_coverage,
    grid_samples,
    support_radius_m,
)
from dishsurf.holography.nufft import TOLERANCE, nufft_adjoint, nufft_forward, nufft_plan
from dishsurf.simulate.beams import simulate_beam_map
from dishsurf.telescope import load_telescope

FREQ = 12e9
JITTER = 0.2  # raster cells RMS, along u and along v


def _bump(x, y):
    return 2e-4 * np.exp(-((np.hypot(x - 2.0, y + 1.0) / 1.2) ** 2))


@pytest.fixture(scope="module")
def tel():
    return load_telescope("generic-small")


@pytest.fixture(scope="module")
def pair(tel):
    kw = {"frequency_hz": FREQ, "n": 64, "normal_m": _bump, "defocus_m": 1e-3, "drift_rad": 2.0}
    raster = simulate_beam_map(tel, **kw)
    scattered = simulate_beam_map(tel, jitter_cells=JITTER, rng=np.random.default_rng(4), **kw)
    return raster.beam_map, scattered.beam_map


@pytest.mark.parametrize(("n_v", "n_u"), [(16, 20), (15, 21)])
def test_the_nufft_is_the_direct_sum_and_its_adjoint(n_v, n_u):
    rng = np.random.default_rng(1)
    m = 300
    c = rng.standard_normal((n_v, n_u)) + 1j * rng.standard_normal((n_v, n_u))
    # Points beyond one period too: the polynomial is periodic in n cells.
    tu, tv = rng.uniform(-1.2 * n_u, 1.2 * n_u, m), rng.uniform(-9, 9, m)
    p, q = np.arange(n_v) - n_v // 2, np.arange(n_u) - n_u // 2
    phase = tu[:, None, None] * q[None, None, :] / n_u + tv[:, None, None] * p[None, :, None] / n_v
    e = np.exp(2j * np.pi * phase).reshape(m, -1)
    plan = nufft_plan(tu, tv, (n_v, n_u))
    # Requested 1e-12 (TOLERANCE); measured at most 1.3e-12 of the largest value.
    direct = e @ c.ravel()
    assert TOLERANCE == 1e-12
    assert np.abs(nufft_forward(plan, c) - direct).max() < 1e-11 * np.abs(direct).max()
    r = rng.standard_normal(m) + 1j * rng.standard_normal(m)
    adj = (e.conj().T @ r).reshape(n_v, n_u)
    assert np.abs(nufft_adjoint(plan, r) - adj).max() < 1e-11 * np.abs(adj).max()


def test_raster_points_as_samples_invert_as_the_raster(tel, pair):
    raster, _ = pair
    gu, gv = np.meshgrid(raster.u, raster.v)
    samples = BeamSamples(gu.ravel(), gv.ravel(), raster.values.ravel(), raster.u, raster.v,
                          FREQ, boresight=raster.boresight,
                          boresight_time=raster.boresight_time)  # fmt: skip
    a, b = invert(tel, raster), invert(tel, samples)
    # On a raster the fit is the DFT restricted to its disc, which holds the mask.
    assert np.array_equal(a.mask, b.mask)
    assert np.abs(a.normal_m - b.normal_m)[a.mask].max() < 1e-9  # m


def test_a_jittered_raster_inverts_as_the_raster_within_the_predicted_error(tel, pair):
    raster, scattered = pair
    a, b = invert(tel, raster), invert(tel, scattered)
    keep = a.mask & b.mask
    assert keep.sum() > 0.95 * a.mask.sum()
    got = np.sqrt(np.mean((b.normal_m - a.normal_m)[keep] ** 2))
    # Prediction. The fit represents the aperture inside its disc; the raster field
    # beyond it (the map window's sidelobes) is what it cannot fit. A component at
    # aperture point x sampled with jitter s gives, besides its mean (which the fit
    # rejects: orthogonal on the raster), a random part of power
    # 1 - exp(-(2 pi s |x| / P)^2) (P the aperture period), white over all n^2
    # pixels: the disc's pixels keep their share of it as error.
    values = raster.values * np.exp(-1j * 2.0 * raster.time / raster.time.size)  # drift off
    field = np.fft.fftshift(np.fft.fft2(np.fft.ifftshift(values)))
    gx, gy = np.meshgrid(a.x_m, a.y_m)
    r = np.hypot(gx, gy)
    period = raster.wavelength_m / (raster.u[1] - raster.u[0])
    beyond = r > support_radius_m(scattered, tel.optics.diameter_m)
    lost = np.abs(field[beyond]) ** 2 * (
        1 - np.exp(-((2 * np.pi * JITTER * r[beyond] / period) ** 2))
    )
    sigma_a = np.sqrt(lost.sum() / field.size)
    k = 2 * np.pi / raster.wavelength_m
    secant = np.sqrt(1 + r**2 / (4 * tel.focal_length_m**2))
    sigma_n = sigma_a / (np.sqrt(2) * np.abs(field)) / (2 * k) * secant
    predicted = np.sqrt(np.mean(sigma_n[keep] ** 2))
    # Measured: 2.8 um against 2.6 um predicted (of a 23 um map). The RMS over ~600
    # pixels of errors correlated over a few pixels scatters by ~10 %, and the white
    # spread is a model: a factor 1.5 either way.
    assert predicted / 1.5 < got < 1.5 * predicted
    assert b.gridding["iterations"] < 50
    # One step earlier: the gridded raster against the raster truth, in the aperture
    # inside the disc (what the inversion uses): 0.21 % RMS of the field there against
    # 0.17 % predicted (the same factor 1.5 on an RMS).
    sample_values = scattered.values * np.exp(-1j * 2.0 * scattered.time / raster.time.size)
    gridded, _ = grid_samples(scattered, tel.optics.diameter_m, values=sample_values)
    error = np.fft.fftshift(np.fft.fft2(np.fft.ifftshift(gridded.values - values)))
    inside = np.sum(np.abs(error[~beyond]) ** 2) / np.sum(np.abs(field[~beyond]) ** 2)
    expected = lost.sum() / field.size * (~beyond).sum() / np.sum(np.abs(field[~beyond]) ** 2)
    assert np.sqrt(expected) / 1.5 < np.sqrt(inside) < 1.5 * np.sqrt(expected)


def test_holes_and_strays_are_refused(pair):
    _, s = pair
    du = s.raster_u[1] - s.raster_u[0]
    cell_u, cell_v = np.rint(s.u / du), np.rint(s.v / du)
    one = ~((cell_u == 5) & (cell_v == -3))
    _check_coverage(_subset(s, one))  # one sample missing: a hole of one cell, allowed
    block = np.isin(cell_u, (4, 5, 6)) & np.isin(cell_v, (-4, -3, -2))
    hole = ~block  # a 3 x 3 block missing: an empty disc of about 2 cells
    with pytest.raises(InputError, match=r"hole at .* no gap larger than a cell"):
        invert(load_telescope("generic-small"), _subset(s, hole))
    stray = s.u.copy()
    stray[7] = s.raster_u[-1] + 2.5 * du
    with pytest.raises(InputError, match="beyond the raster's edge"):
        invert(load_telescope("generic-small"), _subset(s, slice(None), u=stray))


def _subset(s, keep, u=None):
    u = s.u if u is None else u
    return BeamSamples(u[keep], s.v[keep], s.values[keep], s.raster_u, s.raster_v,
                       s.frequency_hz, time=s.time[keep])  # fmt: skip


def test_the_cli_writes_and_inverts_scattered_samples(tmp_path):
    import json

    from typer.testing import CliRunner

    from dishsurf.cli.main import app

    out = tmp_path / "otf.txt"
    args = ["holo", "simulate", "-t", "generic-small", "--map-size", "32", "--jitter-cells",
            "0.2", "--time-utc", "2026-12-01T03:00:00Z", "--out", str(out)]  # fmt: skip
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.stderr
    assert "# sampling=scattered" in out.read_text()
    r = CliRunner().invoke(app, ["holo", "invert", str(out), "-t", "generic-small", "--json"])
    assert r.exit_code == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["gridding_iterations"] > 0 and doc["gridding_residual_rms"] < 0.05


def test_the_simulator_writes_only_samples_the_inversion_accepts(tel):
    # Jitter of 0.6 cells put edge samples more than a cell beyond the raster, which
    # the inversion refuses: the simulator keeps them within 0.9 cells.
    rng = np.random.default_rng(5)
    sim = simulate_beam_map(tel, frequency_hz=FREQ, n=32, jitter_cells=0.6, rng=rng)
    b = sim.beam_map
    cell = b.raster_u[1] - b.raster_u[0]
    assert np.abs(b.u).max() <= np.abs(b.raster_u).max() + 0.9 * cell + 1e-12
    res = invert(tel, b)
    assert np.isfinite(res.normal_m[res.mask]).all()


def test_gridding_that_does_not_converge_is_refused(tel, pair, monkeypatch):
    from dishsurf.errors import FitError
    from dishsurf.holography import gridding

    _, scattered = pair
    solve = gridding._solve
    monkeypatch.setattr(gridding, "_solve", lambda *a, **k: solve(*a, **{**k, "max_iter": 2}))
    with pytest.raises(FitError, match="did not converge in 2 iterations"):
        invert(tel, scattered)
