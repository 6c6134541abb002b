"""OOF uncertainties on simulated maps: are the stated sigmas the scatter?

Two parts; prints JSON, the numbers are in docs/oof.md.

    .venv/bin/python scripts/study_oof_noise.py noise --snr-factor 1   # the maps' SNR
    .venv/bin/python scripts/study_oof_noise.py noise --snr-factor 0.25
    .venv/bin/python scripts/study_oof_noise.py outside               # truth beyond order 5

*noise*: a truth of Zernike orders 2-4, beams by direct summation on a 0.25 m grid
(not the fit's 48 x 48 grid), the SRT preset with a Gaussian illumination, white noise
at the real maps' SNR (peak over the border's robust scatter: 205, 520, 66 for minus,
in focus, plus) times ``--snr-factor``, ``--seeds`` draws. Each draw is fitted at
orders 1-4 with block-resampled sigmas; per coefficient of order 4 the pooled
RMS(error / sigma) is reported for the resampled and the formal sigma, the error
taken both against the truth and against the noise-free fit (the model's own bias
removed). The surface error per order (path, illumination weighted, piston and tilt
removed) against lambda / 50.

*outside*: a truth of orders 2-8 (noise-free), fitted at order 5: the fit's path
error against the truth, beside the truth's part beyond order 5 (what is left after
its illumination-weighted least-squares fit by orders 0-5 on the open aperture).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "src"))

from dishsurf.holography.beammap import C_M_PER_S  # noqa: E402
from dishsurf.holography.oof import OofMaps, _Model, fit_oof, zernike_terms  # noqa: E402
from dishsurf.simulate.beams import aperture_field, far_field  # noqa: E402
from dishsurf.structure.zernike import ZernikePattern  # noqa: E402
from dishsurf.telescope import load_telescope  # noqa: E402

FREQ = 22.23e9
DZ = 0.027
LAM = C_M_PER_S / FREQ
SNR = np.array([205.0, 520.0, 66.0])  # the SRT maps' (minus, in focus, plus)
# Phase, rad: of the size the SRT maps show (defocus and coma-like terms largest).
TRUTH_4 = {(2, 0): 0.6, (2, 2): 0.2, (2, -2): -0.15, (3, -1): 0.7, (3, -3): 0.3,
           (3, 1): -0.1, (4, 0): -0.15, (4, 4): -0.1, (4, -2): 0.12}  # fmt: skip
TRUTH_8 = {**TRUTH_4, (5, -1): -0.2, (5, -5): -0.15, (6, 0): 0.12, (6, 4): -0.1,
           (7, -3): 0.1, (8, 2): 0.08, (8, -6): -0.08}  # fmt: skip


def gaussian_srt():
    tel = load_telescope("srt")
    ill = dataclasses.replace(tel.optics.illumination, kind="gaussian")
    return dataclasses.replace(tel, optics=dataclasses.replace(tel.optics, illumination=ill))


def truth_phase(truth, x, y, radius):
    return sum(c * ZernikePattern(n, m, radius).values(x, y) for (n, m), c in truth.items())


def simulate(tel, truth, n_side=100, extent=1.62e-3):
    """Noise-free power maps of the phase ``truth`` by direct summation, 0.25 m cells."""
    radius = tel.optics.diameter_m / 2.0
    f = tel.focal_length_m
    step = 0.25
    xf = (np.arange(-int(radius / step) - 1, int(radius / step) + 1) + 0.5) * step
    gx, gy = np.meshgrid(xf, xf)
    # phase = -k dL and dL = -2 dn cos(alpha): the normal deviation of the phase.
    path = -truth_phase(truth, gx, gy, radius) / (2 * np.pi / LAM)
    dn = -path * np.sqrt(1 + (gx**2 + gy**2) / (4 * f * f)) / 2.0
    uv = np.linspace(-extent, extent, n_side)
    power = []
    for dz in (-DZ, 0.0, DZ):
        field = aperture_field(tel, gx, gy, wavelength_m=LAM, normal_m=dn, defocus_m=dz)
        power.append(np.abs(far_field(field, xf, xf, uv, uv, wavelength_m=LAM)) ** 2)
    return OofMaps(uv, uv, np.array(power), np.array([-DZ, 0.0, DZ]), FREQ)


def path_error_m(tel, fit, truth):
    """Illumination-weighted RMS of fit - truth path on the fit's open aperture,
    piston and tilt removed from the difference."""
    radius = tel.optics.diameter_m / 2.0
    gx, gy = np.meshgrid(fit.x_m, fit.x_m)
    ok = np.isfinite(fit.phase_rad)
    d = fit.phase_rad[ok] - truth_phase(truth, gx[ok], gy[ok], radius)
    w = 10.0 ** (-fit.taper_db * (np.hypot(gx[ok], gy[ok]) / radius) ** 2 / 20.0)
    a = np.stack([np.ones(ok.sum()), gx[ok], gy[ok]], axis=1) * np.sqrt(w)[:, None]
    coef, *_ = np.linalg.lstsq(a, d * np.sqrt(w), rcond=None)
    d = d - (a / np.sqrt(w)[:, None]) @ coef
    return float(np.sqrt(np.sum(w * d**2) / np.sum(w)) / (2 * np.pi / LAM))


def truncation_m(tel, truth, order, n_grid=48, taper_db=None):
    """The truth's path beyond ``order``: what its weighted fit by orders 0..order
    leaves on the fit's open aperture (illumination weighted RMS)."""
    dummy = OofMaps(np.zeros(2), np.zeros(2), np.ones((1, 2, 2)), [0.0], FREQ)
    model = _Model(tel, dummy, order, n_grid)
    taper = tel.optics.edge_taper_db if taper_db is None else taper_db
    w = model.amplitude(taper)
    gx, gy = model.gx.ravel()[model.sel], model.gy.ravel()[model.sel]
    phase = truth_phase(truth, gx, gy, model.radius)
    basis = np.vstack([np.ones_like(phase), model.basis])
    sw = np.sqrt(w)
    coef, *_ = np.linalg.lstsq((basis * sw).T, phase * sw, rcond=None)
    rest = phase - coef @ basis
    return float(np.sqrt(np.sum(w * rest**2) / np.sum(w)) / model.k)


def noise_study(seeds, factor, resample, n_side):
    tel = gaussian_srt()
    clean = simulate(tel, TRUTH_4, n_side=n_side)
    terms = zernike_terms(4)
    k_true = np.array([TRUTH_4.get(t, 0.0) for t in terms])
    ref = fit_oof(tel, clean, order=4)[-1].coeffs_rad
    peaks = clean.power.max(axis=(1, 2))
    sigma = peaks / (SNR * factor)
    err, s_res, s_for, surf = [], [], [], []
    t0 = time.perf_counter()
    for seed in range(seeds):
        rng = np.random.default_rng(1000 + seed)
        noisy = clean.power + sigma[:, None, None] * rng.normal(size=clean.power.shape)
        maps = dataclasses.replace(clean, power=noisy)
        fits = fit_oof(tel, maps, order=4, resample=resample, rng=rng)
        last = fits[-1]
        err.append(last.coeffs_rad)
        s_res.append(last.sigma_resampled_rad)
        s_for.append(last.sigma_formal_rad)
        surf.append([path_error_m(tel, f, TRUTH_4) for f in fits])
    k = np.array(err)
    s_res, s_for, surf = np.array(s_res), np.array(s_for), np.array(surf)

    def pooled(e, s):
        return dict(
            zip(
                [f"{t}" for t in terms],
                np.sqrt(np.mean((e / s) ** 2, axis=0)).round(3).tolist(),
                strict=True,
            )
        )

    out = {
        "raster": f"{n_side} x {n_side}, +-1.62 mrad",
        "snr": (SNR * factor).tolist(),
        "seeds": seeds,
        "resample": resample,
        "noise_free_fit_minus_truth_rad": dict(
            zip(map(str, terms), (ref - k_true).round(4).tolist(), strict=True)
        ),
        "rms_err_over_sigma_resampled_vs_truth": pooled(k - k_true, s_res),
        "rms_err_over_sigma_resampled_vs_noise_free_fit": pooled(k - ref, s_res),
        "rms_err_over_sigma_formal_vs_noise_free_fit": pooled(k - ref, s_for),
        "median_sigma_resampled_rad": float(np.median(s_res)),
        "median_sigma_formal_rad": float(np.median(s_for)),
        "scatter_rad": dict(
            zip(map(str, terms), k.std(axis=0, ddof=1).round(4).tolist(), strict=True)
        ),
        "path_error_um_per_order_median": (np.median(surf, axis=0) * 1e6).round(1).tolist(),
        "path_error_um_per_order_worst": (surf.max(axis=0) * 1e6).round(1).tolist(),
        "lambda_over_50_um": LAM / 50 * 1e6,
        "seconds": time.perf_counter() - t0,
    }
    return out


def outside_study(n_side, order=5):
    tel = gaussian_srt()
    maps = simulate(tel, TRUTH_8, n_side=n_side)
    t0 = time.perf_counter()
    fits = fit_oof(tel, maps, order=order)
    fit = fits[-1]
    return {
        "raster": f"{n_side} x {n_side}, +-1.62 mrad",
        "truth": "orders 2-8, noise-free",
        "fit_order": order,
        "fit_path_error_um": path_error_m(tel, fit, TRUTH_8) * 1e6,
        "truncation_um": truncation_m(tel, TRUTH_8, order, taper_db=fit.taper_db) * 1e6,
        "truth_path_rms_um": truncation_m(tel, TRUTH_8, 1, taper_db=fit.taper_db) * 1e6,
        "residual_rms_per_map": fit.residual_rms.round(4).tolist(),
        "taper_db": fit.taper_db,
        "converged": fit.converged,
        "seconds": time.perf_counter() - t0,
    }


def main():
    p = argparse.ArgumentParser()
    p.add_argument("part", choices=["noise", "outside"])
    p.add_argument("--snr-factor", type=float, default=1.0)
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--resample", type=int, default=10)
    p.add_argument("--n-side", type=int, default=100)
    a = p.parse_args()
    if a.part == "noise":
        out = noise_study(a.seeds, a.snr_factor, a.resample, a.n_side)
    else:
        out = outside_study(a.n_side)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
