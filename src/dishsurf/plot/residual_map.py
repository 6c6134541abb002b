"""Map of normal residuals over the aperture, in the fitted dish frame."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_residual_map"]


def plot_residual_map(path, points_m, fit, *, title=None):
    """Draw the normal residuals (mm) of a fit over its aperture and save the figure.

    Retained points are coloured by residual on a symmetric scale clipped at the 99th
    percentile (so one bad point does not wash the map out); rejected points are
    drawn as grey crosses.

    Parameters
    ----------
    path : str or Path
        Output image (PNG, PDF or SVG by extension).
    points_m : (N, 3) ndarray
        The fitted points in the input frame.
    fit : SurfaceFit
        The fit of those points.
    title : str, optional
        Figure title; by default the method, F and RMS.
    """
    # matplotlib is imported here: it costs ~1 s and only figures need it.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dish = fit.to_dish_frame(points_m)
    dn_mm = fit.residuals_m * 1e3
    keep = fit.inliers
    limit = float(np.percentile(np.abs(dn_mm[keep]), 99)) or 1e-6
    fig, ax = plt.subplots(figsize=(7.0, 6.0), layout="constrained")
    size = max(2.0, min(30.0, 6000.0 / max(len(dish), 1)))
    sc = ax.scatter(
        dish[keep, 0],
        dish[keep, 1],
        c=dn_mm[keep],
        s=size,
        cmap="RdBu_r",
        vmin=-limit,
        vmax=limit,
        linewidths=0,
    )
    if (~keep).any():
        ax.scatter(
            dish[~keep, 0],
            dish[~keep, 1],
            marker="x",
            s=20,
            c="0.5",
            label=f"rejected ({np.count_nonzero(~keep)})",
        )
        ax.legend(loc="upper right")
    fig.colorbar(sc, ax=ax, label="normal residual (mm), + toward focus")
    ax.set_aspect("equal")
    ax.set_xlabel("x dish (m)")
    ax.set_ylabel("y dish (m)")
    ax.set_title(
        title
        or (
            f"{fit.method} fit: F = {fit.focal_length_m:.4f} m, "
            f"RMS {fit.rms_normal_m * 1e3:.3f} mm normal"
        )
    )
    fig.savefig(path, dpi=120)
    plt.close(fig)
