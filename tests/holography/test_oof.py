"""OOF holography: the SRT raster reader, the far field, recovery of a simulated truth
(beams by direct summation, dishsurf.simulate.beams), the real SRT maps, the twin."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from dishsurf.errors import InputError
from dishsurf.holography.beammap import C_M_PER_S
from dishsurf.holography.oof import OofMaps, _Model, beam_by_fft, fit_oof
from dishsurf.io.beam_map import read_power_raster
from dishsurf.simulate.beams import aperture_field, far_field
from dishsurf.structure.zernike import ZernikePattern
from dishsurf.telescope import load_telescope

DATA = Path(__file__).parent.parent / "data" / "srt-oof-2019-04-26"
MINUS = DATA / "20190426-110938-S0000-MAPPA_OUT1.txt"
FOCUS = DATA / "20190426-101052-S0000-MAPPA_IN.txt"
PLUS = DATA / "20190426-112403-S0000-MAPPA_OUT2.txt"
FREQ = 22.23e9
DZ = 0.027
PEER = np.array([0.045, 0.045, 0.069])  # pyoof's residual RMS per map (-, 0, +)


def srt_maps(labels=(-DZ, 0.0, DZ)):
    u, v, p_minus = read_power_raster(MINUS)
    _, _, p0 = read_power_raster(FOCUS)
    _, _, p_plus = read_power_raster(PLUS)
    return OofMaps(u, v, np.array([p_minus, p0, p_plus]), np.array(labels), FREQ)


def test_reader_grid_and_row_order():
    u, v, p = read_power_raster(FOCUS)
    assert p.shape == (100, 100)
    assert u[0] == pytest.approx(-1.62e-3, abs=1e-9) and v[-1] == pytest.approx(1.62e-3, abs=1e-9)
    assert np.all(np.diff(u) > 0) and np.all(np.diff(v) > 0)
    # The file runs v fastest: its second line is (u[0], v[1]).
    line2 = [float(x) for x in FOCUS.read_text().splitlines()[1].split()]
    assert p[1, 0] == line2[2] and v[1] == pytest.approx(line2[1], abs=1e-9)
    # Line 101 is (u[1], v[0]).
    line101 = [float(x) for x in FOCUS.read_text().splitlines()[100].split()]
    assert p[0, 1] == line101[2]


def _write(tmp_path, rows):
    path = tmp_path / "map.txt"
    path.write_text("\n".join("\t".join(str(x) for x in r) for r in rows) + "\n")
    return path


@pytest.mark.parametrize(
    ("rows", "match"),
    [
        ([(0, 0, 1), (0, 1, 2), (1, 0), (1, 1, 4)], "expected three finite numbers"),
        ([(0, 0, 1), (0, 1, "x"), (1, 0, 3), (1, 1, 4)], "line 2"),
        ([(0, 0, 1), (0, 1, 2), (1, 0, 3), (1, 0, 4)], "grid"),
        ([(0, 0, 1), (0, 1, 2), (1, 0, 3), (1, 1, 4), (3, 0, 1), (3, 1, 1)], "evenly spaced"),
        ([(0, 0, 1), (0, 0, 2), (1, 1, 3), (1, 1, 4)], "once"),
        ([(0, 0, 1)], "at least 2 x 2"),
    ],
)
def test_reader_refuses_in_one_line(tmp_path, rows, match):
    with pytest.raises(InputError, match=match) as err:
        read_power_raster(_write(tmp_path, rows))
    assert "\n" not in str(err.value)


def test_direct_dft_matches_zero_padded_fft():
    """The fit's DFT at the samples equals the zero-padded FFT where the grids meet."""
    tel = load_telescope("srt")
    lam = C_M_PER_S / FREQ
    n_grid, n_fft = 48, 300
    step = tel.optics.diameter_m / n_grid
    du = lam / (n_fft * step)
    axis = (np.arange(n_fft) - n_fft // 2) * du
    keep = np.abs(axis) <= 1.7e-3
    maps = OofMaps(axis[keep], axis[keep], np.ones((1, keep.sum(), keep.sum())), [DZ], FREQ)
    model = _Model(tel, maps, 2, n_grid)
    coeffs = np.array([0.3, -0.2, 0.5, 0.1, -0.4])
    dft = model.beams(coeffs, 12.0)[0]
    flat = np.zeros(n_grid * n_grid, complex)
    phase = coeffs @ model.basis + model.defocus_phase[0]
    flat[model.sel] = model.amplitude(12.0) * np.exp(1j * phase)
    fft, u = beam_by_fft(flat.reshape(n_grid, n_grid), step, du, lam)
    fft = fft[np.ix_(keep, keep)] / (np.sum(model.amplitude(12.0)) * step**2)
    assert np.allclose(u[keep], axis[keep])
    assert np.max(np.abs(dft - fft)) < 1e-9 * np.max(np.abs(dft))


TRUTH_PATH_M = {(1, 1): 0.05e-3, (2, 2): 0.4e-3, (3, -1): 0.3e-3, (3, 3): -0.25e-3}


def _truth_path(x, y, radius):
    return sum(c * ZernikePattern(n, m, radius).values(x, y) for (n, m), c in TRUTH_PATH_M.items())


def _simulated(tel, labels):
    """Power maps by direct summation on a finer grid than the fit's (cell centres)."""
    lam = C_M_PER_S / FREQ
    radius = tel.optics.diameter_m / 2.0
    f = tel.focal_length_m
    step = 0.25
    xf = (np.arange(-int(radius / step) - 1, int(radius / step) + 1) + 0.5) * step
    gx, gy = np.meshgrid(xf, xf)
    sec_a2 = (gx**2 + gy**2) / (4 * f * f)
    # The normal deviation whose path error (-2 dn cos alpha) is the Zernike truth.
    dn = -_truth_path(gx, gy, radius) * np.sqrt(1 + sec_a2) / 2.0
    uv = np.linspace(-1.6e-3, 1.6e-3, 56)
    power = []
    for dz in labels:
        field = aperture_field(tel, gx, gy, wavelength_m=lam, normal_m=dn, defocus_m=dz)
        b = far_field(field, xf, xf, uv, uv, wavelength_m=lam)
        power.append(np.abs(b) ** 2)
    return OofMaps(uv, uv, np.array(power), np.array(labels), FREQ)


def _gaussian_srt():
    tel = load_telescope("srt")
    optics = dataclasses.replace(
        tel.optics, illumination=dataclasses.replace(tel.optics.illumination, kind="gaussian")
    )
    return dataclasses.replace(tel, optics=optics)


def _flat(values, x, y):
    ok = np.isfinite(values)
    a = np.stack([np.ones(ok.sum()), x[ok], y[ok]], axis=1)
    coef, *_ = np.linalg.lstsq(a, values[ok], rcond=None)
    return values[ok] - a @ coef


@pytest.fixture(scope="module")
def simulated_fit():
    """The Gaussian SRT, its simulated maps of TRUTH_PATH_M and their order-3 fit."""
    tel = _gaussian_srt()
    maps = _simulated(tel, (-DZ, 0.0, DZ))
    return tel, maps, fit_oof(tel, maps, order=3, n_grid=48)[-1]


def test_recovers_a_simulated_truth_to_lambda_over_200(simulated_fit):
    tel, _, fit = simulated_fit
    lam = C_M_PER_S / FREQ
    assert fit.converged
    gx, gy = np.meshgrid(fit.x_m, fit.x_m)
    truth = np.where(
        np.isfinite(fit.path_m), _truth_path(gx, gy, tel.optics.diameter_m / 2), np.nan
    )
    err = _flat(fit.path_m, gx, gy) - _flat(truth, gx, gy)
    assert np.sqrt(np.mean(err**2)) < lam / 200
    assert fit.taper_db == pytest.approx(tel.optics.edge_taper_db, abs=0.5)
    assert np.all(fit.residual_rms < 1e-2)  # the fit's 1.3 m cells against a 0.25 m sum


def test_twin_fits_the_swapped_labels_equally_well(simulated_fit):
    """Surface negated and rotated 180 deg: K(n, m) -> (-1)^(n + 1) K(n, m)."""
    tel, maps, right = simulated_fit
    swapped = dataclasses.replace(maps, defocus_m=-maps.defocus_m)
    twin = fit_oof(tel, swapped, order=3, n_grid=48)[-1]
    assert np.all(twin.residual_rms < 1e-2) and np.all(right.residual_rms < 1e-2)
    parity = np.array([(-1) ** (n + 1) for n, _ in right.terms])
    assert np.allclose(twin.coeffs_rad, parity * right.coeffs_rad, atol=0.02)
    assert twin.rms_path_m == pytest.approx(right.rms_path_m, rel=0.02)


def test_real_srt_maps_order_3_beats_the_peer():
    fits = fit_oof(load_telescope("srt"), srt_maps(), order=3, n_grid=48)
    last = fits[-1]
    assert [f.order for f in fits] == [1, 2, 3]
    assert last.converged and not last.at_bound
    # Measured 0.023, 0.015, 0.043 (minus, in focus, plus); pyoof 0.045, 0.045, 0.069.
    assert np.all(last.residual_rms < PEER)
    assert 0.2 < last.efficiency < 0.6


def test_real_maps_twin_with_swapped_labels():
    """On the SRT maps too: the swapped labels give the twin, residuals the same."""
    tel = load_telescope("srt")
    right = fit_oof(tel, srt_maps(), order=2)[-1]
    twin = fit_oof(tel, srt_maps((DZ, 0.0, -DZ)), order=2)[-1]
    assert np.allclose(twin.residual_rms, right.residual_rms, rtol=1e-3)
    parity = np.array([(-1) ** (n + 1) for n, _ in right.terms])
    assert np.allclose(twin.coeffs_rad, parity * right.coeffs_rad, atol=0.01)


def test_one_blas_thread_restores_the_count():
    from dishsurf.holography.blas_threads import _controls, one_blas_thread

    before = [get() for get, _ in _controls()]
    with one_blas_thread():
        assert all(get() == 1 for get, _ in _controls())
    assert [get() for get, _ in _controls()] == before


def test_real_maps_leave_one_map_out_at_order_3():
    """Fit two maps, predict the third (its scale and baseline fitted only): measured
    0.069, 0.041, 0.054 at order 3 and 0.074, 0.031, 0.043 at order 5
    (scripts/study_oof.py)."""
    from dishsurf.holography.oof import leave_one_map_out

    held_out = leave_one_map_out(load_telescope("srt"), srt_maps(), order=3)
    assert np.all(held_out <= 0.08)


def test_peer_rms_uses_the_effective_focal_length_and_the_whole_disc():
    from dishsurf.holography.oof import peer_surface_rms

    tel = load_telescope("srt")
    fit = fit_oof(tel, srt_maps(), order=2)[-1]
    peer = peer_surface_rms(tel, fit)
    # Unweighted over the disc with F_eff against weighted on the open aperture with
    # F: the same phase, so the two differ by their definitions only (about 10 %).
    assert 0.7 * fit.rms_normal_m < peer < 1.1 * fit.rms_normal_m


def _born_wolf_u(n, ell, rho, theta):
    """pyoof's U(n, l, rho, theta), written out: Born & Wolf's circle polynomial with
    R_n^|l|(1) = 1, cos(l theta) for l >= 0, sin(|l| theta) for l < 0."""
    from math import factorial as f

    m = abs(ell)
    a, b = (n + m) // 2, (n - m) // 2
    radial = sum((-1) ** s * f(n - s) * rho ** (n - 2 * s) / (f(s) * f(a - s) * f(b - s))
                 for s in range(b + 1))  # fmt: skip
    return radial * (np.sin(m * theta) if ell < 0 else np.cos(m * theta))


def test_pyoof_coefficients_give_the_same_phase_map():
    from dishsurf.holography.oof import to_pyoof_coefficients, zernike_terms

    radius = 32.0
    terms = zernike_terms(6)
    coeffs = np.random.default_rng(3).normal(0.0, 0.5, len(terms))
    x = np.linspace(-radius, radius, 41)
    gx, gy = np.meshgrid(x, x)
    disc = np.hypot(gx, gy) <= radius
    gx, gy = gx[disc], gy[disc]
    ours = sum(c * ZernikePattern(n, m, radius).values(gx, gy)
               for c, (n, m) in zip(coeffs, terms, strict=True))  # fmt: skip
    k_pyoof = to_pyoof_coefficients(terms, coeffs)
    rho, theta = np.hypot(gx, gy) / radius, np.arctan2(gy, gx)
    theirs = 2 * np.pi * sum(k * _born_wolf_u(n, m, rho, theta)
                             for k, (n, m) in zip(k_pyoof, terms, strict=True))  # fmt: skip
    assert np.max(np.abs(ours - theirs)) < 1e-9 * np.max(np.abs(ours))
    # Defocus: Z(2, 0) = sqrt(3) (2 rho^2 - 1) = sqrt(3) U(2, 0); 1 rad = sqrt(3)/(2 pi) waves.
    assert to_pyoof_coefficients([(2, 0)], [1.0])[0] == pytest.approx(np.sqrt(3) / (2 * np.pi))
    with pytest.raises(InputError, match="one each"):
        to_pyoof_coefficients(terms, coeffs[:-1])


TRUTH_8_RAD = {(2, 0): 0.6, (2, 2): 0.2, (3, -1): 0.7, (3, -3): 0.3, (4, 0): -0.15,
               (5, -1): -0.2, (6, 0): 0.12, (6, 4): -0.1, (7, -3): 0.1, (8, 2): 0.08}  # fmt: skip


def test_truth_beyond_order_5_costs_little_more_than_its_truncation(monkeypatch):
    """Orders 2-8 noise-free, fitted at order 5: the fit's path error against the truth
    is at least the truth's part beyond order 5 (what its weighted fit by orders 0-5
    leaves) and at most 1.4 times it. scripts/study_oof_noise.py outside: 507 um
    against 417 um (another truth, 100 x 100 raster); here 472 against 393 um."""
    import sys

    tel = _gaussian_srt()
    lam = C_M_PER_S / FREQ
    k = 2 * np.pi / lam
    radius = tel.optics.diameter_m / 2
    # _simulated's truth is this module's TRUTH_PATH_M (path, m): swap it for this test.
    path = {t: -c / k for t, c in TRUTH_8_RAD.items()}
    monkeypatch.setattr(sys.modules[__name__], "TRUTH_PATH_M", path)
    maps = _simulated(tel, (-DZ, 0.0, DZ))
    fit = fit_oof(tel, maps, order=5)[-1]
    assert fit.converged
    gx, gy = np.meshgrid(fit.x_m, fit.x_m)
    ok = np.isfinite(fit.phase_rad)
    x, y = gx[ok], gy[ok]
    truth = sum(c * ZernikePattern(n, m, radius).values(x, y) for (n, m), c in TRUTH_8_RAD.items())
    w = 10.0 ** (-fit.taper_db * (np.hypot(x, y) / radius) ** 2 / 20.0)

    def weighted_rest(values, basis):
        sw = np.sqrt(w)
        coef, *_ = np.linalg.lstsq((basis * sw).T, values * sw, rcond=None)
        rest = values - coef @ basis
        return np.sqrt(np.sum(w * rest**2) / np.sum(w)) / k

    tilt = np.array([np.ones_like(x), x, y])
    low = np.array([ZernikePattern(n, m, radius).values(x, y)
                    for n in range(6) for m in range(-n, n + 1, 2)])  # fmt: skip
    error = weighted_rest(fit.phase_rad[ok] - truth, tilt)
    truncation = weighted_rest(truth, low)
    assert truncation > lam / 50  # the truth does reach beyond the basis
    assert truncation <= error < 1.4 * truncation


def test_summary_gives_the_pyoof_coefficients_and_sigmas():
    from dishsurf.holography.oof import to_pyoof_coefficients

    fit = fit_oof(load_telescope("srt"), srt_maps(), order=1, resample=2)[-1]
    doc = fit.summary()
    assert doc["sigma_systematic_rad"] == fit.sigma_systematic_rad.tolist()
    parts = (fit.sigma_resampled_rad, fit.sigma_systematic_rad, fit.sigma_discretisation_rad)
    assert np.allclose(doc["sigma_total_rad"], np.sqrt(sum(p**2 for p in parts)))
    assert np.allclose(doc["coefficients_pyoof_waves"],
                       np.asarray(doc["coefficients_rad"]) * 2 / (2 * np.pi))  # fmt: skip
    assert np.allclose(doc["sigma_resampled_pyoof_waves"],
                       to_pyoof_coefficients(fit.terms, fit.sigma_resampled_rad))  # fmt: skip
    assert len(doc["sigma_formal_pyoof_waves"]) == len(fit.terms) == 2


def test_real_maps_noise_floor_is_the_border_scatter_and_grows_on_the_beam():
    """On the real maps the part beyond D / lambda (the data's own: a model has none
    there) has the border's robust scatter where the map is below its median (within
    20 %); on the beam (> 30 % of the peak) it is 4-15 times larger: the noise grows
    with the signal, which the per-pixel (wild) bootstrap keeps."""
    from dishsurf.holography.misell import border_noise
    from dishsurf.holography.oof import noise_part

    tel = load_telescope("srt")
    maps = srt_maps()
    data = maps.normalised
    noise, _ = noise_part(data, maps.u, maps.v, tel.optics.diameter_m / (C_M_PER_S / FREQ))
    span = maps.power.max(axis=(1, 2)) - maps.power.min(axis=(1, 2))
    border = border_noise(maps.power) / span
    for d in (0, 1):  # the plus map's border (0.0136) is noisier than its floor (0.0090)
        floor = np.sqrt(np.mean(noise[d][data[d] < np.median(data[d])] ** 2))
        beam = np.sqrt(np.mean(noise[d][data[d] > 0.3] ** 2))
        assert floor == pytest.approx(border[d], rel=0.2)
        assert 4 * floor < beam < 15 * floor


def test_band_split_puts_the_beam_in_band_and_white_noise_out():
    """A noise-free model map has no power beyond D / lambda; white noise's level is
    read back from the part beyond it, whatever smooth misfit is added."""
    from dishsurf.holography.oof import band_limit_cycles_per_rad, band_split, noise_sigma

    tel = _gaussian_srt()
    uv = np.linspace(-1.6e-3, 1.6e-3, 56)
    maps = OofMaps(uv, uv, np.ones((3, 56, 56)), np.array([-DZ, 0.0, DZ]), FREQ)
    model = _Model(tel, maps, 3, 48)
    coeffs = np.array([TRUTH_PATH_M.get(t, 0.0) for t in model.terms]) * model.k
    b = model.beams(coeffs, 12.0)
    maps = dataclasses.replace(maps, power=b.real**2 + b.imag**2)
    limit = band_limit_cycles_per_rad(model)
    beam = maps.normalised[1]
    _, rest, in_band = band_split(beam, maps.u, maps.v, limit)
    assert np.sqrt(np.mean(rest**2)) < 1e-3 * np.sqrt(np.mean(beam**2))
    assert 0.05 < in_band < 0.3
    rng = np.random.default_rng(3)
    sigma = np.array([0.005, 0.002, 0.015])
    misfit = 0.01 * maps.normalised[::-1]  # smooth, larger than two of the noises
    resid = misfit + sigma[:, None, None] * rng.normal(size=misfit.shape)
    assert np.allclose(noise_sigma(resid, maps.u, maps.v, limit), sigma, rtol=0.05)


class _Surface:
    """A normal map on the fit's grid: what the handoff samples."""

    def __init__(self, x_m, normal_m):
        self.x_m = self.y_m = x_m
        self.normal_m = normal_m
        self.sigma_normal_m = None


def test_oof_strokes_read_back_and_cancel_the_simulated_truth(tmp_path, simulated_fit):
    """The strokes of ``holo oof --strokes`` (its writer) read back as a reference map
    and match the strokes of the truth's own normal map within 10 um RMS (of 324)."""
    from dishsurf.cli.holo import _normal_map_strokes
    from dishsurf.geometry.layout import actuator_ids
    from dishsurf.holography.handoff import correct_normal_map
    from dishsurf.io.actuator_maps import read_actuator_values

    tel, _, fit = simulated_fit
    out = tmp_path / "strokes.csv"
    doc = _normal_map_strokes(tel, fit, "oof", [MINUS, FOCUS, PLUS], 22.23, out)
    ids = actuator_ids(tel.layout)
    stroke_m, meta = read_actuator_values(out, ids, column="stroke_mm", accept_units=True)
    dev_m, _ = read_actuator_values(out, ids, column="deviation_mm", accept_units=True)
    assert meta["source"].startswith("dishsurf holo oof")
    assert doc["surface_best_fit"]["n_actuators"] == len(ids)
    # The truth's normal deviation, on the same grid and mask (the path is -2 dn cos a).
    gx, gy = np.meshgrid(fit.x_m, fit.x_m)
    a2 = (gx**2 + gy**2) / (4 * tel.focal_length_m**2)
    dn = -_truth_path(gx, gy, tel.optics.diameter_m / 2) * np.sqrt(1 + a2) / 2.0
    truth, _ = correct_normal_map(tel, _Surface(fit.x_m, np.where(np.isfinite(fit.normal_m),
                                                                  dn, np.nan)))  # fmt: skip
    t = truth.strokes
    truth_stroke = np.array([r["stroke_mm"] for r in t.rows()]) * 1e-3
    ok = np.isfinite(truth_stroke) & np.isfinite(stroke_m)
    assert ok.sum() > 0.9 * len(ids)
    assert np.sqrt(np.mean(truth_stroke[ok] ** 2)) > 150e-6  # the truth needs strokes
    assert np.sqrt(np.mean((stroke_m[ok] - truth_stroke[ok]) ** 2)) < 10e-6  # 1.3 um measured
    truth_dev = np.array([r["deviation_mm"] for r in t.rows()]) * 1e-3
    assert np.sqrt(np.mean((dev_m[ok] - truth_dev[ok]) ** 2)) < 10e-6


def test_cli_oof_strokes_and_resample_refusal(tmp_path, capsys):
    import json

    from dishsurf.cli.main import main

    args = ["holo", "oof", "--in-focus", str(FOCUS), "--minus", str(MINUS), "--plus", str(PLUS),
            "--order", "1"]  # fmt: skip
    out = tmp_path / "strokes.csv"
    assert main([*args, "--resample", "0", "--strokes", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["strokes"]["file"] == str(out) and doc["strokes"]["n_panel_samples"] > 1000
    assert "# source=dishsurf holo oof" in out.read_text()
    assert main([*args, "--resample", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--resample 1" in err and "\n" not in err


def test_noise_part_refuses_maps_sampled_too_coarsely_for_a_noise_estimate():
    """A raster whose whole spectrum lies within D / lambda has no noise-only part:
    the scale 1 / sqrt(1 - in_band) would be infinite (the sigma NaN)."""
    from dishsurf.holography.oof import noise_part

    lam = C_M_PER_S / FREQ
    limit = 64.0 / lam  # D / lambda, cycles / rad
    rng = np.random.default_rng(5)
    coarse = np.arange(-20, 21) * lam / (1.2 * 64.0)
    with pytest.raises(InputError, match=r"beyond the band limit.*sample at most"):
        noise_part(rng.normal(size=(3, 41, 41)), coarse, coarse, limit)
    fine = np.arange(-30, 31) * lam / (2.0 * 64.0)  # half the band's sampling: fine
    noise, _ = noise_part(rng.normal(size=(3, 61, 61)), fine, fine, limit)
    assert np.all(np.isfinite(noise))
    assert np.sqrt(np.mean(noise**2)) == pytest.approx(1.0, rel=0.1)  # white, sigma 1


def test_discretisation_sigma_holds_the_grid_bias_against_the_truth(simulated_fit):
    """Noise-free maps by a 0.25 m direct sum: the 48 x 48 fit's error against the truth
    is mostly the grid's (1.3 m cells), which the noise and misfit sigmas miss; the
    refit on 72 x 72 estimates it without the truth."""
    tel, maps, _ = simulated_fit
    fit = fit_oof(tel, maps, order=3, resample=2, resample_from=3)[-1]
    path = np.array([TRUTH_PATH_M.get(t, 0.0) for t in fit.terms])
    err = fit.coeffs_rad + path * 2 * np.pi / (C_M_PER_S / FREQ)  # phase = -k path
    grid = fit.sigma_discretisation_rad
    assert np.all(np.isfinite(grid)) and np.all(grid >= 0)
    assert np.allclose(fit.sigma_total_rad**2, fit.sigma_resampled_rad**2
                       + fit.sigma_systematic_rad**2 + grid**2)  # fmt: skip
    assert fit.summary()["sigma_discretisation_rad"] == grid.tolist()
    without = np.hypot(fit.sigma_resampled_rad, fit.sigma_systematic_rad)
    assert np.max(np.abs(err) / without) > 3.0  # the grid's bias outruns those sigmas
    assert np.max(np.abs(err) / fit.sigma_total_rad) < 2.0
    rms_err, rms_grid = np.sqrt(np.mean(err**2)), np.sqrt(np.mean(grid**2))
    assert 0.5 * rms_err < rms_grid < 2.5 * rms_err  # of the bias's size, not inflated
    none = fit_oof(tel, maps, order=1, resample=2, n_grid_check=0)[-1]
    assert none.sigma_discretisation_rad is None


def test_a_difference_near_zero_gets_its_orders_rms():
    """One grid difference per coefficient: each coefficient, the one that happens to be
    ~0 among them, gets the RMS of its radial order's; other orders keep theirs."""
    from dishsurf.holography.oof import order_rms, zernike_terms

    terms = zernike_terms(3)  # 2, 3 and 4 terms of orders 1, 2, 3
    sigma = np.array([0.004, 0.003, 1e-9, 0.006, 0.008, 0.001, 0.002, 0.002, 0.001])  # rad
    out = order_rms(terms, sigma)
    np.testing.assert_allclose(out[:2], np.sqrt(0.5 * (0.004**2 + 0.003**2)), rtol=1e-12)
    np.testing.assert_allclose(out[2:5], np.sqrt((0.006**2 + 0.008**2) / 3), rtol=1e-12)
    np.testing.assert_allclose(out[5:], np.sqrt(0.00001 / 4), rtol=1e-12)  # 0.00158 rad
    with pytest.raises(InputError, match="9 sigmas for 2 terms"):
        order_rms(terms[:2], sigma)


def test_the_order_rms_keeps_few_sigmas_far_below_the_truth():
    """Grid errors of a known spread per order (the truth), two grids each: one
    difference per coefficient leaves a quarter under 0.32 of the spread; the order's
    RMS far fewer, and its mean square is the spread's (max(own, order's RMS) would
    be 1.43 times it)."""
    from dishsurf.holography.oof import order_rms, zernike_terms

    rng = np.random.default_rng(3)
    terms = zernike_terms(6)  # 27 terms, orders 1-6
    spread = np.array([0.002 * (1 + t[0] % 3) for t in terms])  # rad, per order
    draws = 4000
    errors = rng.normal(size=(2, draws, len(terms))) * spread  # the two grids' errors
    single = np.abs(errors[0] - errors[1]) / np.sqrt(2)
    pooled = np.array([order_rms(terms, d) for d in single])
    low_single = np.mean(single < 0.32 * spread)
    low_pooled = np.mean(pooled < 0.32 * spread)
    assert 0.22 < low_single < 0.28  # P(|N(0, 1)| < 0.32) = 0.251
    assert low_pooled < 0.025  # 0.017; order 1's two terms: P(chi2_2 / 2 < 0.10) = 0.097
    assert np.mean((pooled / spread) ** 2) == pytest.approx(1.0, abs=0.05)  # not inflated
    assert 0.85 < np.median(pooled / spread) < 1.0  # 0.93: chi2_k / k's median below 1


def test_check_grid_refuses_the_fit_grid(simulated_fit):
    tel, maps, _ = simulated_fit
    with pytest.raises(InputError, match="check grid"):
        fit_oof(tel, maps, order=1, resample=2, n_grid_check=48)
