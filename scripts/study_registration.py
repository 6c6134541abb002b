"""Study: scanner stations registered by common targets, and what that does to the fit.

For each seed, a three-station scene (feed arm, rim, ground) of the off-axis 100 m
section (F = 60 m), its stations written in their own frames with 12 sphere targets
(0.3 mm centre noise doubling at 100 m, 15 % missed per station), registered by
:func:`dishsurf.pointcloud.registration.register_stations`, then fitted robustly;
against the same cloud merged perfectly by the simulation. Prints JSON lines and a
summary.

Usage: ``python scripts/study_registration.py [--seeds 10] [--points 20000]``
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from dishsurf.pointcloud.registration import StationTargets, register_stations
from dishsurf.simulate.scan import scan_cloud, station_scans
from dishsurf.surface.fit import fit_paraboloid
from dishsurf.surface.registration_errors import registration_effect


def one(seed, n_points):
    """One scene's registration and fits."""
    cloud = scan_cloud(n_points=n_points, stations=("feed-arm", "rim", "ground"), seed=seed)
    _, scans = station_scans(cloud, n_targets=12, seed=seed + 1000)
    reg = register_stations(
        [StationTargets(s.target_ids, s.target_xyz_m, s.target_sigma_m) for s in scans]
    )
    s0 = cloud.stations[0]
    mahal = []
    for k in range(1, len(scans)):
        sk = cloud.stations[k]
        R, t = s0.rotation.T @ sk.rotation, s0.rotation.T @ (sk.position_m - s0.position_m)
        e = np.r_[
            Rotation.from_matrix(reg.rotations[k] @ R.T).as_rotvec(), reg.translations_m[k] - t
        ]
        mahal.append(float(e @ np.linalg.solve(reg.covariances[k], e)))
    merged = np.vstack([reg.transform(k, s.points_m) for k, s in enumerate(scans)])
    fits = {
        name: fit_paraboloid(pts, robust=True, seed=0)
        for name, pts in (("perfect", cloud.points_m), ("registered", merged))
    }
    effect = registration_effect(reg, [s.points_m for s in scans], fits["registered"])
    return {
        "seed": seed,
        "registration_focal_sigma_mm": effect.focal_length_sigma_m * 1e3,
        "chi_square": reg.chi_square,
        "dof": reg.dof,
        "mahalanobis": mahal,
        **{
            f"{n}_focal_error_mm": (f.focal_length_m - cloud.focal_length_m) * 1e3
            for n, f in fits.items()
        },
        **{f"{n}_focal_sigma_mm": f.focal_length_sigma_m * 1e3 for n, f in fits.items()},
        **{f"{n}_rms_normal_mm": f.rms_normal_m * 1e3 for n, f in fits.items()},
    }


def main(argv=None):
    """Run the study and print its rows and summary."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--points", type=int, default=20_000)
    a = p.parse_args(argv)
    rows = [one(s, a.points) for s in range(a.seeds)]
    for r in rows:
        print(json.dumps(r))
    m = np.concatenate([r["mahalanobis"] for r in rows])
    z = {
        n: np.array([r[f"{n}_focal_error_mm"] / r[f"{n}_focal_sigma_mm"] for r in rows])
        for n in ("perfect", "registered")
    }
    z["registered_with_registration_sigma"] = np.array(
        [
            r["registered_focal_error_mm"]
            / np.hypot(r["registered_focal_sigma_mm"], r["registration_focal_sigma_mm"])
            for r in rows
        ]
    )
    rms = np.array([r["registered_rms_normal_mm"] / r["perfect_rms_normal_mm"] for r in rows])
    summary = {
        "stations_within_chi2_6dof_p001": f"{int(np.sum(m < chi2.isf(1e-3, 6)))}/{len(m)}",
        "mahalanobis_median": float(np.median(m)),
        "focal_error_over_sigma_rms": {n: float(np.sqrt(np.mean(v**2))) for n, v in z.items()},
        "focal_error_mm_max": {
            n: float(np.max(np.abs([r[f"{n}_focal_error_mm"] for r in rows])))
            for n in ("perfect", "registered")
        },
        "registration_focal_sigma_mm_median": float(
            np.median([r["registration_focal_sigma_mm"] for r in rows])
        ),
        "rms_ratio_registered_over_perfect_max": float(rms.max()),
    }
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
