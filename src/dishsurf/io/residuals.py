"""Per-point residual tables (CSV) of a fit."""

from __future__ import annotations

import numpy as np

__all__ = ["write_residuals"]


def write_residuals(path, points_m, fit):
    """Write one row per input point: position, residuals in mm, inlier flag.

    Columns: ``index, x_m, y_m, z_m`` (input frame), ``x_dish_m, y_dish_m, z_dish_m``
    (fitted dish frame), ``normal_mm, axial_mm, half_path_mm, inlier``.
    """
    pts = np.asarray(points_m, dtype=float)
    dish = fit.to_dish_frame(pts)
    dn = fit.residuals_m
    table = np.column_stack(
        [
            np.arange(len(pts)),
            pts,
            dish,
            dn * 1e3,
            dn / fit.half_path_factors * 1e3,
            dn * fit.half_path_factors * 1e3,
            fit.inliers.astype(int),
        ]
    )
    header = "index,x_m,y_m,z_m,x_dish_m,y_dish_m,z_dish_m,normal_mm,axial_mm,half_path_mm,inlier"
    fmt = ["%d"] + ["%.9f"] * 6 + ["%.6f"] * 3 + ["%d"]
    np.savetxt(path, table, delimiter=",", header=header, comments="", fmt=fmt)
