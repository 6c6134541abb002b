"""Map of normal residuals over the aperture, in the fitted dish frame."""

from __future__ import annotations

import numpy as np

from dishsurf.plot.save import save_figure

__all__ = ["figure_formats", "plot_residual_map"]


def figure_formats():
    """File extensions (no dot, sorted) that :func:`plot_residual_map` can write.

    Those of matplotlib's canvas, less ``pgf`` when its TeX engine is not installed
    (matplotlib needs it to measure text).

    Examples
    --------
    >>> "png" in figure_formats() and "txt" not in figure_formats()
    True
    """
    import shutil

    import matplotlib
    from matplotlib.backend_bases import FigureCanvasBase

    formats = set(FigureCanvasBase.get_supported_filetypes())
    if shutil.which(matplotlib.rcParams["pgf.texsystem"]) is None:
        formats.discard("pgf")
    return sorted(formats)


def plot_residual_map(path, points_m, fit, *, title=None):
    """Draw the normal residuals (mm) of a fit over its aperture and save the figure.

    Retained points are coloured by residual on a symmetric scale clipped at the 99th
    percentile (so one bad point does not wash the map out); rejected points are
    drawn as grey crosses.

    Parameters
    ----------
    path : str or Path or None
        Output image, its extension naming the format (one of :func:`figure_formats`);
        None only returns the figure.
    points_m : (N, 3) ndarray
        The fitted points in the input frame.
    fit : SurfaceFit
        The fit of those points.
    title : str, optional
        Figure title; by default the method, F and RMS.

    Returns
    -------
    matplotlib.figure.Figure
        The figure (saved to ``path`` unless that is None).
    """
    # matplotlib is imported here: it costs ~1 s and only figures need it. A bare
    # Figure draws with Agg and leaves pyplot's global state alone.
    from matplotlib.figure import Figure

    dish = fit.to_dish_frame(points_m)
    dn_mm = fit.residuals_m * 1e3
    keep = fit.inliers
    limit = _nice_limit(float(np.percentile(np.abs(dn_mm[keep]), 99)))
    fig = Figure(figsize=(10.0, 6.0), layout="constrained")
    ax, hist = fig.subplots(1, 2, width_ratios=(3, 1))
    x, y, v = dish[keep, 0], dish[keep, 1], np.clip(dn_mm[keep], -limit, limit)
    levels = np.linspace(-limit, limit, 21)
    if np.count_nonzero(keep) >= 50:
        # A filled map over the measured area (Delaunay triangles of the points), with
        # the points on top: the map shows patterns, the dots where data really are.
        filled = ax.tricontourf(x, y, v, levels=levels, cmap="RdBu_r")
        ax.plot(x, y, ",", color="k", alpha=0.4)
    else:
        filled = ax.scatter(x, y, c=v, s=40, cmap="RdBu_r", vmin=-limit, vmax=limit)
    if (~keep).any():
        ax.scatter(
            dish[~keep, 0],
            dish[~keep, 1],
            marker="x",
            s=25,
            c="k",
            label=f"rejected ({np.count_nonzero(~keep)})",
        )
        ax.legend(loc="upper right")
    fig.colorbar(filled, ax=ax, label="normal residual (mm), + toward focus", shrink=0.9)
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
    hist.hist(
        dn_mm[keep],
        bins=min(60, max(10, int(np.sqrt(keep.sum())))),
        color="0.4",
        orientation="horizontal",
    )
    hist.set_ylim(-limit * 1.5, limit * 1.5)
    hist.set_xlabel("points")
    hist.set_ylabel("normal residual (mm)")
    hist.set_title(f"{np.count_nonzero(keep)} retained")
    if path is not None:
        save_figure(fig, path, dpi=120)
    return fig


def _nice_limit(value):
    """Round a colour-scale limit up to 1, 1.5, 2, 3, 5 or 7.5 times a power of ten."""
    if not value > 0:
        return 1e-6
    decade = 10.0 ** np.floor(np.log10(value))
    for step in (1.0, 1.5, 2.0, 3.0, 5.0, 7.5, 10.0):
        if value <= step * decade:
            return step * decade
    return 10.0 * decade
