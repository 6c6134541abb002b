"""OOF on the SRT maps: the order chosen by held-out maps, the surface RMS under the
peer's definitions, and the order-5 surface against order 6. Prints JSON; the numbers
are in docs/oof.md.

    .venv/bin/python scripts/study_oof.py        # ~3 min on two shared cores
    .venv/bin/python scripts/study_oof.py --no-held-out   # order 5 against 6 only

Held out: every pair of the three maps is fitted and the third predicted (its scale
and baseline fitted, nothing else); the order with the smallest mean held-out
residual is the one the maps support.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "scripts"))

from study_misell import real_maps  # noqa: E402

from dishsurf.holography.oof import fit_oof, leave_one_map_out, peer_surface_rms  # noqa: E402
from dishsurf.telescope import load_telescope  # noqa: E402


def held_out(tel, maps):
    """The held-out residual per map for orders 3-6, and the order they favour."""
    out = {"held_out_residual_per_map": {}}
    for order in (3, 4, 5, 6):
        out["held_out_residual_per_map"][order] = leave_one_map_out(tel, maps, order=order).tolist()
    means = {o: float(np.mean(v)) for o, v in out["held_out_residual_per_map"].items()}
    out["order_by_held_out_maps"] = min(means, key=means.get)
    return out


def shift_over_sigma(f5, f6, sigma):
    """Order 6's coefficients of orders 2-5 less order 5's, over both ``sigma`` (an
    attribute name) in quadrature: their RMS and largest."""
    c5 = dict(zip(f5.terms, f5.coeffs_rad, strict=True))
    s5 = dict(zip(f5.terms, getattr(f5, sigma), strict=True))
    c6 = dict(zip(f6.terms, f6.coeffs_rad, strict=True))
    s6 = dict(zip(f6.terms, getattr(f6, sigma), strict=True))
    z = [(c6[t] - c5[t]) / np.hypot(s5[t], s6[t]) for t in f5.terms if t[0] >= 2]
    return {"rms": float(np.sqrt(np.mean(np.square(z)))), "max": float(np.max(np.abs(z)))}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--no-held-out", action="store_true", help="skip the held-out maps")
    a = p.parse_args()
    tel = load_telescope("srt")
    maps = real_maps()
    out = {} if a.no_held_out else held_out(tel, maps)
    fits = fit_oof(tel, maps, order=6, resample=10, rng=np.random.default_rng(0), resample_from=5)
    f5, f6 = fits[4], fits[5]
    out["rms_normal_um"] = {o: f.rms_normal_m * 1e6 for o, f in ((5, f5), (6, f6))}
    out["peer_rms_normal_um"] = {o: peer_surface_rms(tel, f) * 1e6 for o, f in ((5, f5), (6, f6))}
    d = f6.normal_m - f5.normal_m
    out["order6_minus_order5"] = {
        "normal_rms_um": float(np.sqrt(np.nanmean(d**2)) * 1e6),
        "coefficient_shift_over_sigma_total": shift_over_sigma(f5, f6, "sigma_total_rad"),
        "coefficient_shift_over_sigma_resampled": shift_over_sigma(f5, f6, "sigma_resampled_rad"),
        "median_sigma_rad": {
            name: {o: float(np.median(getattr(f, name))) for o, f in ((5, f5), (6, f6))}
            for name in (
                "sigma_resampled_rad",
                "sigma_systematic_rad",
                "sigma_discretisation_rad",
                "sigma_total_rad",
            )
        },
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
