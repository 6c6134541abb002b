"""OOF uncertainties on simulated maps: are the stated sigmas the scatter?

Two parts; prints JSON, the numbers are in docs/oof.md.

    .venv/bin/python scripts/study_oof_noise.py noise --snr-factor 1   # the maps' SNR
    .venv/bin/python scripts/study_oof_noise.py noise --snr-factor 0.25
    .venv/bin/python scripts/study_oof_noise.py outside               # truth beyond order 5
    .venv/bin/python scripts/study_oof_noise.py defocus --seeds 3     # which d_z work
    .venv/bin/python scripts/study_oof_noise.py grid                  # the aperture grid
    .venv/bin/python scripts/study_oof_noise.py noise --save a.npz    # keep the draws
    .venv/bin/python scripts/study_oof_noise.py variants a.npz b.npz  # grid sigma rules

*noise*: a truth of Zernike orders 2-4, beams by direct summation on a 0.25 m grid
(not the fit's 48 x 48 grid), the SRT preset with a Gaussian illumination, white noise
at the real maps' SNR (peak over the border's robust scatter: 205, 520, 66 for minus,
in focus, plus) times ``--snr-factor``, ``--seeds`` draws. Each draw is fitted at
orders 1-4, the sigmas at order 4 (noise: the residual beyond the band limit, wild
bootstrap; systematic: its smooth part block resampled); per coefficient of order 4
the RMS(error / sigma) is reported for the resampled (noise), formal and total
sigma, the error taken against the noise-free fit (the model's own bias removed)
and against the truth (there with ``sigma_total``, the grid's part in it, and
without the grid's part). The surface error per order (path, illumination weighted, piston and tilt
removed) against lambda / 50.

*variants*: on the draws ``noise --save`` kept (per seed the coefficients, the noise
and systematic sigmas and the grid's one-difference sigmas ``|K(48) - K(72)| /
sqrt(2)``, before their pooling over the radial order), the ratio to the truth with
``sigma_total`` built from each rule in ``GRID_VARIANTS`` for the grid's part: so the
rules are compared on the same draws from one run.

*defocus*: a truth of orders 2-6, d_z of ``--dz-multiples`` x 27 mm, SNR factors
``--snr-factors``, fitted at orders 1-6 (no resampling): per case the median over the
seeds of the coefficient error RMS (orders >= 2, rad) and of the path error (um).

*grid*: the noise-free maps of *noise* fitted at order 4 on ``--grids`` aperture
grids: the coefficient bias against the truth (RMS, largest) and the fit's time.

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

from dishsurf.holography import oof as _oof  # noqa: E402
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
TRUTH_6 = {**TRUTH_4, (5, -1): -0.2, (5, -5): -0.15, (6, 0): 0.12, (6, 4): -0.1}
TRUTH_8 = {**TRUTH_4, (5, -1): -0.2, (5, -5): -0.15, (6, 0): 0.12, (6, 4): -0.1,
           (7, -3): 0.1, (8, 2): 0.08, (8, -6): -0.08}  # fmt: skip


def gaussian_srt():
    tel = load_telescope("srt")
    ill = dataclasses.replace(tel.optics.illumination, kind="gaussian")
    return dataclasses.replace(tel, optics=dataclasses.replace(tel.optics, illumination=ill))


def truth_phase(truth, x, y, radius):
    return sum(c * ZernikePattern(n, m, radius).values(x, y) for (n, m), c in truth.items())


def simulate(tel, truth, n_side=100, extent=1.62e-3, dz_m=DZ):
    """Noise-free power maps of the phase ``truth`` by direct summation, 0.25 m cells,
    defocus -dz_m, 0, +dz_m."""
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
    for dz in (-dz_m, 0.0, dz_m):
        field = aperture_field(tel, gx, gy, wavelength_m=LAM, normal_m=dn, defocus_m=dz)
        power.append(np.abs(far_field(field, xf, xf, uv, uv, wavelength_m=LAM)) ** 2)
    return OofMaps(uv, uv, np.array(power), np.array([-dz_m, 0.0, dz_m]), FREQ)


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


def noisy(clean, factor, rng):
    """The maps with white noise at the SRT maps' SNR times ``factor``."""
    sigma = clean.power.max(axis=(1, 2)) / (SNR * factor)
    return dataclasses.replace(
        clean, power=clean.power + sigma[:, None, None] * rng.normal(size=clean.power.shape)
    )


def pooled(terms, e, s):
    """Per term, RMS over the seeds of e / s; and all terms pooled."""
    q = (e / s) ** 2
    per = dict(zip(map(str, terms), np.sqrt(np.mean(q, axis=0)).round(3).tolist(), strict=True))
    return {"per_term": per, "pooled": round(float(np.sqrt(np.mean(q))), 3)}


def _order_ms(terms, sigma):
    """Per coefficient, the mean square of ``sigma`` (..., J) over its radial order."""
    n = np.array([t[0] for t in terms])
    out = np.empty_like(sigma)
    for order in np.unique(n):
        out[..., n == order] = np.mean(sigma[..., n == order] ** 2, axis=-1, keepdims=True)
    return out


# The grid's sigma from the one-difference sigmas ``own`` and their order's mean square.
GRID_VARIANTS = {
    "own": lambda own, ms: own,
    "max_own_order_rms": lambda own, ms: np.maximum(own, np.sqrt(ms)),
    "order_rms": lambda own, ms: np.sqrt(ms),
    "shrinkage": lambda own, ms: np.sqrt(0.5 * (own**2 + ms)),
}


def variants_study(paths):
    """The ratio to the truth with ``sigma_total`` built from each grid variant, on
    the draws saved by ``noise --save``."""
    out = {}
    for path in paths:
        d = np.load(path)
        terms = [tuple(t) for t in d["terms"].tolist()]
        own = d["sigma_grid_one_difference_rad"]
        ms = _order_ms(terms, own)
        err = d["coeffs_rad"] - d["truth_rad"]
        rows = {}
        for name, rule in GRID_VARIANTS.items():
            grid = rule(own, ms)
            total = np.sqrt(d["sigma_resampled_rad"] ** 2 + d["sigma_systematic_rad"] ** 2
                            + grid**2)  # fmt: skip
            r = pooled(terms, err, total)
            per = list(r["per_term"].values())
            rows[name] = {"pooled": r["pooled"], "per_term_range": [min(per), max(per)],
                          "median_grid_sigma_rad": round(float(np.median(grid)), 5)}  # fmt: skip
        out[str(path)] = {"snr_factor": float(d["snr_factor"]), "seeds": len(err),
                          "variants": rows}  # fmt: skip
    return out


def noise_study(seeds, factor, resample, n_side, save=None):
    tel = gaussian_srt()
    clean = simulate(tel, TRUTH_4, n_side=n_side)
    terms = zernike_terms(4)
    k_true = np.array([TRUTH_4.get(t, 0.0) for t in terms])
    ref = fit_oof(tel, clean, order=4)[-1].coeffs_rad
    k, s_res, s_sys, s_for, s_noise, surf, s_tot, s_dis = [], [], [], [], [], [], [], []
    one = []  # the grid's one-difference sigmas, before the order's pooling
    floor = _oof.order_rms

    def record(terms_, sigma):
        one.append(np.asarray(sigma, dtype=float))
        return floor(terms_, sigma)

    _oof.order_rms = record  # the fit's pooling, its input kept (order 4: the last)
    t0 = time.perf_counter()
    for seed in range(seeds):
        rng = np.random.default_rng(1000 + seed)
        fits = fit_oof(tel, noisy(clean, factor, rng), order=4, resample=resample, rng=rng,
                       resample_from=4)  # fmt: skip
        last = fits[-1]
        k.append(last.coeffs_rad)
        s_res.append(last.sigma_resampled_rad)
        s_sys.append(last.sigma_systematic_rad)
        s_tot.append(last.sigma_total_rad)
        s_dis.append(last.sigma_discretisation_rad)
        s_for.append(last.sigma_formal_rad)
        s_noise.append(last.noise_sigma)
        surf.append([path_error_m(tel, f, TRUTH_4) for f in fits])
        print(json.dumps({"seed": seed, "seconds": round(time.perf_counter() - t0),
                          "error_rad": (last.coeffs_rad - k_true).tolist(),
                          "sigma_total_rad": last.sigma_total_rad.tolist(),
                          "sigma_grid_one_difference_rad": one[-1].tolist()}),
              file=sys.stderr, flush=True)  # fmt: skip
    _oof.order_rms = floor
    k, s_res, s_sys, s_for = map(np.array, (k, s_res, s_sys, s_for))
    if save:
        np.savez(save, terms=np.array(terms), truth_rad=k_true, noise_free_rad=ref,
                 coeffs_rad=k, sigma_resampled_rad=s_res, sigma_systematic_rad=s_sys,
                 sigma_grid_one_difference_rad=np.array(one[-seeds:]),
                 sigma_discretisation_rad=np.array(s_dis), snr_factor=factor)  # fmt: skip
    surf = np.array(surf)
    s_tot, s_dis = np.array(s_tot), np.array(s_dis)
    s_two = np.hypot(s_res, s_sys)  # without the grid's part: the earlier sigma_total
    per_pixel = clean.power.max(axis=(1, 2)) / (SNR * factor)
    per_pixel = per_pixel / (clean.power.max(axis=(1, 2)) - clean.power.min(axis=(1, 2)))
    return {
        "raster": f"{n_side} x {n_side}, +-1.62 mrad",
        "snr": (SNR * factor).tolist(),
        "seeds": seeds,
        "resample": resample,
        "noise_free_fit_minus_truth_rad": dict(
            zip(map(str, terms), (ref - k_true).round(4).tolist(), strict=True)
        ),
        "noise_per_pixel_true_normalised": np.round(per_pixel, 5).tolist(),
        "noise_per_pixel_estimated_median": np.median(s_noise, axis=0).round(5).tolist(),
        "ratio_sigma_resampled_vs_noise_free_fit": pooled(terms, k - ref, s_res),
        "ratio_sigma_formal_vs_noise_free_fit": pooled(terms, k - ref, s_for),
        "ratio_sigma_total_vs_truth": pooled(terms, k - k_true, s_tot),
        "ratio_sigma_noise_systematic_vs_truth": pooled(terms, k - k_true, s_two),
        "ratio_sigma_resampled_vs_truth": pooled(terms, k - k_true, s_res),
        "median_sigma_resampled_rad": float(np.median(s_res)),
        "median_sigma_systematic_rad": float(np.median(s_sys)),
        "median_sigma_discretisation_rad": float(np.median(s_dis)),
        "median_sigma_formal_rad": float(np.median(s_for)),
        "rms_bias_noise_free_fit_rad": float(np.sqrt(np.mean((ref - k_true) ** 2))),
        "scatter_rad": dict(
            zip(map(str, terms), k.std(axis=0, ddof=1).round(4).tolist(), strict=True)
        ),
        "path_error_um_per_order_median": (np.median(surf, axis=0) * 1e6).round(1).tolist(),
        "path_error_um_per_order_worst": (surf.max(axis=0) * 1e6).round(1).tolist(),
        "lambda_over_50_um": LAM / 50 * 1e6,
        "seconds": time.perf_counter() - t0,
    }


def defocus_study(seeds, factors, multiples, orders, n_side):
    """Per d_z, SNR and order: coefficient error RMS (rad) and path error (um)."""
    tel = gaussian_srt()
    terms_true = zernike_terms(max(orders))
    rows = []
    t0 = time.perf_counter()
    for mult in multiples:
        clean = simulate(tel, TRUTH_6, n_side=n_side, dz_m=mult * DZ)
        for factor in factors:
            err = {n: [] for n in orders}
            path = {n: [] for n in orders}
            for seed in range(seeds):
                rng = np.random.default_rng(2000 + seed)
                fits = fit_oof(tel, noisy(clean, factor, rng), order=max(orders))
                for f in fits:
                    if f.order not in orders:
                        continue
                    k_true = np.array([TRUTH_6.get(t, 0.0) for t in f.terms])
                    # tilt (1, m) is pointing: left out of the coefficient error.
                    keep = [i for i, t in enumerate(f.terms) if t[0] >= 2]
                    err[f.order].append(np.sqrt(np.mean((f.coeffs_rad - k_true)[keep] ** 2)))
                    path[f.order].append(path_error_m(tel, f, TRUTH_6))
            for n in orders:
                rows.append({
                    "dz_mm": round(mult * DZ * 1e3, 1),
                    "snr_factor": factor,
                    "order": n,
                    "coeff_error_rms_rad_median": round(float(np.median(err[n])), 4),
                    "path_error_um_median": round(float(np.median(path[n])) * 1e6, 1),
                    "path_error_um_worst": round(float(np.max(path[n])) * 1e6, 1),
                })  # fmt: skip
            print(json.dumps(rows[-len(orders) :]), file=sys.stderr, flush=True)
    return {
        "truth": "Zernike orders 2-6 (TRUTH_6), beams by direct summation (0.25 m)",
        "terms_scored": f"orders 2..fit order of {len(terms_true)} (tilt left out)",
        "seeds": seeds,
        "lambda_over_50_um": LAM / 50 * 1e6,
        "rows": rows,
        "seconds": time.perf_counter() - t0,
    }


def grid_study(n_side, grids, order=4):
    """The noise-free fit's coefficient bias against the truth per aperture grid."""
    tel = gaussian_srt()
    clean = simulate(tel, TRUTH_4, n_side=n_side)
    terms = zernike_terms(order)
    k_true = np.array([TRUTH_4.get(t, 0.0) for t in terms])
    rows = []
    for n in grids:
        t0 = time.perf_counter()
        fit = fit_oof(tel, clean, order=order, n_grid=n)[-1]
        bias = fit.coeffs_rad - k_true
        rows.append({
            "n_grid": n,
            "cell_m": round(tel.optics.diameter_m / n, 3),
            "bias_rms_rad": round(float(np.sqrt(np.mean(bias**2))), 5),
            "bias_max_rad": round(float(np.abs(bias).max()), 5),
            "bias_rad": bias.round(5).tolist(),
            "seconds": round(time.perf_counter() - t0, 2),
        })  # fmt: skip
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    return {"truth": "orders 2-4 (TRUTH_4), noise-free", "order": order,
            "terms": [list(t) for t in terms], "rows": rows}  # fmt: skip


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
    p.add_argument("part", choices=["noise", "outside", "defocus", "grid", "variants"])
    p.add_argument("files", nargs="*", help="variants: the .npz files of noise --save")
    p.add_argument("--save", help="noise: the per-seed errors and sigmas to this .npz")
    p.add_argument("--grids", default="32,48,64,96", help="aperture grids, comma separated")
    p.add_argument("--snr-factor", type=float, default=1.0)
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--resample", type=int, default=10)
    p.add_argument("--n-side", type=int, default=100)
    p.add_argument("--dz-multiples", default="0.5,1,2,3", help="d_z / 27 mm, comma separated")
    p.add_argument("--orders", default="3,4,5,6")
    p.add_argument("--snr-factors", default="1,0.25")
    a = p.parse_args()
    if a.part == "noise":
        out = noise_study(a.seeds, a.snr_factor, a.resample, a.n_side, a.save)
    elif a.part == "variants":
        out = variants_study(a.files)
    elif a.part == "defocus":

        def floats(t):
            return [float(x) for x in t.split(",")]

        orders = [int(x) for x in a.orders.split(",")]
        out = defocus_study(a.seeds, floats(a.snr_factors), floats(a.dz_multiples), orders,
                            a.n_side)  # fmt: skip
    elif a.part == "grid":
        out = grid_study(a.n_side, [int(x) for x in a.grids.split(",")])
    else:
        out = outside_study(a.n_side)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
