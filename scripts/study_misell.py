"""Misell phase retrieval: recovery of a simulated truth at the SRT maps' SNR, and the
real SRT maps against the OOF fit. Prints JSON; the numbers are in docs/oof.md.

    .venv/bin/python scripts/study_misell.py            # ~3 min on two shared cores
    .venv/bin/python scripts/study_misell.py defocus    # d_z 13.5-81 mm, SNR 1 and 10 x

The truth is not the retrieval's model: beams by direct summation on a 0.25 m grid
(the retrieval's is about 1.3 m) with the description's pedestal illumination (the
retrieval assumes a Gaussian taper, fitted), Zernike terms of orders 2-3 plus a
smooth random field beyond order 5 (of correlation length 6 m), on the SRT maps'
raster (100 x 100, +-1.62 mrad) and defocus (+-27 mm). Noise: white, per map, at the
SNR of the real maps (peak over the border's robust scatter) and at 3 and 10 times it;
two draws of five starts each.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "src"))

from dishsurf.holography.beammap import C_M_PER_S  # noqa: E402
from dishsurf.holography.misell import border_noise, retrieve_phase  # noqa: E402
from dishsurf.holography.oof import OofMaps, fit_oof  # noqa: E402
from dishsurf.io.beam_map import read_power_raster  # noqa: E402
from dishsurf.simulate.beams import aperture_field, far_field  # noqa: E402
from dishsurf.structure.zernike import ZernikePattern  # noqa: E402
from dishsurf.telescope import load_telescope  # noqa: E402

DATA = ROOT / "tests" / "data" / "srt-oof-2019-04-26"
FILES = (
    "20190426-110938-S0000-MAPPA_OUT1.txt",
    "20190426-101052-S0000-MAPPA_IN.txt",
    "20190426-112403-S0000-MAPPA_OUT2.txt",
)
FREQ = 22.23e9
DZ = 0.027
TRUTH_PATH_M = {(2, 2): 0.4e-3, (3, -1): 0.3e-3, (3, 3): -0.25e-3, (2, -2): 0.15e-3}


def real_maps():
    rasters = [read_power_raster(DATA / f) for f in FILES]
    u, v, _ = rasters[0]
    return OofMaps(u, v, np.array([r[2] for r in rasters]), np.array([-DZ, 0.0, DZ]), FREQ)


def smooth_field(gx, gy, rms_m, length_m, rng):
    """A random field of ``length_m`` correlation (Gaussian-filtered white noise)."""
    from scipy.ndimage import gaussian_filter

    step = gx[0, 1] - gx[0, 0]
    f = gaussian_filter(rng.normal(size=gx.shape), length_m / step / 2.0, mode="wrap")
    return f * rms_m / f.std()


def simulate(tel, rng, snr, beyond_rms_m=0.15e-3, dz_m=DZ):
    lam = C_M_PER_S / FREQ
    radius = tel.optics.diameter_m / 2.0
    f = tel.focal_length_m
    step = 0.25
    xf = (np.arange(-int(radius / step) - 1, int(radius / step) + 1) + 0.5) * step
    gx, gy = np.meshgrid(xf, xf)
    path = sum(
        c * ZernikePattern(n, m, radius).values(gx, gy) for (n, m), c in TRUTH_PATH_M.items()
    )
    path = path + smooth_field(gx, gy, beyond_rms_m, 6.0, rng)
    dn = -path * np.sqrt(1 + (gx**2 + gy**2) / (4 * f * f)) / 2.0
    uv = real_maps().u
    power = []
    for dz in (-dz_m, 0.0, dz_m):
        field = aperture_field(tel, gx, gy, wavelength_m=lam, normal_m=dn, defocus_m=dz)
        power.append(np.abs(far_field(field, xf, xf, uv, uv, wavelength_m=lam)) ** 2)
    power = np.array(power)
    peak = power[1].max()
    noisy = power + (peak / snr)[:, None, None] * rng.normal(size=power.shape)
    maps = OofMaps(uv, uv, noisy, np.array([-dz_m, 0.0, dz_m]), FREQ)
    return maps, (xf, dn)


def surface_error(x_m, normal_m, truth):
    """RMS of a retrieved normal map less the truth's (piston and tilt removed), m."""
    from scipy.interpolate import RegularGridInterpolator

    xf, dn = truth
    gx, gy = np.meshgrid(x_m, x_m)
    ok = np.isfinite(normal_m)
    t = RegularGridInterpolator((xf, xf), dn)(np.column_stack([gy[ok], gx[ok]]))
    a = np.column_stack([np.ones(ok.sum()), gx[ok], gy[ok]])
    d = normal_m[ok] - t
    d = d - a @ np.linalg.lstsq(a, d, rcond=None)[0]
    return float(np.sqrt(np.mean(d**2)))


def defocus_study():
    """One draw of two starts per d_z (0.5-3 x 27 mm) and SNR (the maps', 10 x)."""
    tel = load_telescope("srt")
    real = real_maps()
    peaks = real.power.max(axis=(1, 2)) - np.median(real.power, axis=(1, 2))
    snr_real = peaks / border_noise(real.power)
    rng = np.random.default_rng(2027)
    rows = []
    for mult in (0.5, 1.0, 2.0, 3.0):
        for factor in (1.0, 10.0):
            maps, truth = simulate(tel, rng, snr_real * factor, dz_m=mult * DZ)
            res = retrieve_phase(tel, maps, starts=2, taper_db="fit", seed=int(rng.integers(1e6)))
            errs = [surface_error(res.x_m, n, truth) for n in res.start_normal_m]
            rows.append({"dz_mm": mult * DZ * 1e3, "snr_factor": factor,
                         "surface_error_um": [round(e * 1e6, 1) for e in errs],
                         "stopped_by_rule": [s.converged for s in res.starts]})  # fmt: skip
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    print(json.dumps({"lambda_over_50_um": C_M_PER_S / FREQ / 50 * 1e6, "rows": rows}, indent=1))


def main():
    if sys.argv[1:] == ["defocus"]:
        return defocus_study()
    tel = load_telescope("srt")
    lam = C_M_PER_S / FREQ
    real = real_maps()
    peaks = real.power.max(axis=(1, 2)) - np.median(real.power, axis=(1, 2))
    snr_real = peaks / border_noise(real.power)
    out = {
        "wavelength_mm": lam * 1e3,
        "lambda_over_50_um": lam / 50 * 1e6,
        "snr_real_per_map": snr_real.round(1).tolist(),
        "simulated": [],
    }
    rng = np.random.default_rng(2026)
    for label, factor in (("srt", 1.0), ("3 x srt", 3.0), ("10 x srt", 10.0)):
        errs, conv, its = [], [], []
        for _draw in range(2):
            maps, truth = simulate(tel, rng, snr_real * factor)
            res = retrieve_phase(tel, maps, starts=5, taper_db="fit", seed=int(rng.integers(1e6)))
            for s, normal in zip(res.starts, res.start_normal_m, strict=True):
                errs.append(surface_error(res.x_m, normal, truth))  # every start, not the best
                conv.append(s.converged)
                its.append(len(s.misfit))
        out["simulated"].append(
            {
                "snr": label,
                "starts": len(errs),
                "surface_error_um_median": float(np.median(errs) * 1e6),
                "surface_error_um_max": float(np.max(errs) * 1e6),
                "all_within_lambda_over_50": bool(np.max(errs) <= lam / 50),
                "stopped_by_rule": int(np.sum(conv)),
                "iterations_max": int(np.max(its)),
            }
        )
    mis = retrieve_phase(tel, real, starts=5, taper_db="fit", noise_draws=10)
    oof = fit_oof(tel, real, order=5, resample=10, rng=np.random.default_rng(0))[-1]
    out["real"] = {
        "misell": mis.summary(),
        "oof_order5": {
            "taper_db": oof.taper_db,
            "rms_normal_um": oof.rms_normal_m * 1e6,
            "coefficients_rad": oof.coeffs_rad.tolist(),
            "sigma_resampled_rad": oof.sigma_resampled_rad.tolist(),
        },
        "difference_rad": (mis.zernike_rad - oof.coeffs_rad).tolist(),
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
