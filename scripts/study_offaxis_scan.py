"""How well a simulated scan of the ``offaxis-100`` section is placed on its aperture.

A laser-scanner cloud (``dishsurf.simulate.scan``, one feed-arm station, its shadows,
mixed pixels and other structures) of the perfect section is turned into strokes by
:func:`dishsurf.actuators.correction.correct_cloud` (robust placing fit). The fit
fixes the axis and the vertex; the turn about the axis comes from the cloud's
area-weighted centroid. The script prints, per seed, the error of that turn (the
used points against their true places in the dish frame) and the stroke RMS (noise
only: the truth is the design surface).

Run from the repository root (about 20 s a seed)::

    PYTHONPATH=src python scripts/study_offaxis_scan.py --points 20000 --seeds 0 1 2
"""

from __future__ import annotations

import argparse

import numpy as np

from dishsurf.actuators.correction import correct_cloud
from dishsurf.simulate.scan import scan_cloud
from dishsurf.telescope import load_telescope


def one(tel, n_points, seed):
    """(turn error deg, lateral error at the far rim m, stroke RMS mm, uncovered)."""
    cloud = scan_cloud(n_points=n_points, range_noise_m=0.1e-3, seed=seed)
    first = cloud.stations[0]
    dish = cloud.points_m @ first.rotation.T + first.position_m  # the truth, dish frame
    res = correct_cloud(tel, cloud.points_m, robust=True)
    c = res.correction
    truth = dish[res.used]
    turn = np.arctan2(c.sample_xyz_m[:, 1], c.sample_xyz_m[:, 0]) - np.arctan2(
        truth[:, 1], truth[:, 0]
    )
    turn = np.mean(np.angle(np.exp(1j * turn)))
    return (
        float(np.degrees(turn)),
        float(turn * 104.0),
        float(np.sqrt(np.mean(c.strokes.stroke_mm**2))),
        int(c.uncovered.sum()),
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=20000, help="surface points, count")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="scan seeds")
    args = parser.parse_args()
    tel = load_telescope("offaxis-100")
    print("seed  turn error (deg)  at r = 104 m (m)  stroke RMS (mm)  uncovered")
    for seed in args.seeds:
        deg, lateral, stroke, uncovered = one(tel, args.points, seed)
        print(f"{seed:4d}  {deg:+16.4f}  {lateral:+16.4f}  {stroke:15.4f}  {uncovered:9d}")


if __name__ == "__main__":
    main()
