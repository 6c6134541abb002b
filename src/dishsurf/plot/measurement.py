"""One-page summary of a measurement: target readings, solved surface, actuator strokes."""

from __future__ import annotations

import numpy as np

from dishsurf.errors import InputError
from dishsurf.plot.save import save_figure

__all__ = ["plot_measurement"]

_FIGSIZE_IN = (16.0, 5.5)
_DEVIATION_LABEL = "normal deviation (mm), + toward focus"
_STROKE_LABEL = "actuator stroke (mm), + moves toward focus"


def plot_measurement(
    path,
    *,
    dish_radius_m,
    hub_radius_m,
    target_xy_m,
    target_dn_mm,
    target_flagged,
    surface_xy_m,
    surface_mm,
    actuator_xy_m,
    stroke_mm,
    actuator_flags,
    title=None,
    summary_lines=(),
):
    """Draw targets, solved surface and actuator strokes side by side and save the figure.

    Three panels over the aperture in the dish frame: (1) the target readings coloured
    by normal deviation, flagged targets as black crosses; (2) the solved surface as a
    filled contour over the annulus between hub and rim, the targets as small dots;
    (3) the actuators coloured by stroke, flagged ones circled in black. Each colour
    scale is symmetric about zero and clipped at the 99th percentile of the absolute
    values, rounded up to a nice number, so that one outlier does not wash a map out.

    Parameters
    ----------
    path : str or Path or None
        Output image (PNG, PDF or SVG by extension); None only returns the figure.
    dish_radius_m : float
        Rim radius of the aperture (m).
    hub_radius_m : float
        Radius of the central hub, inside which there is no surface (m); 0 for none.
    target_xy_m : (T, 2) array_like
        Target positions x, y in the dish frame (m).
    target_dn_mm : (T,) array_like
        Measured normal deviation of every target from the best-fit paraboloid (mm),
        positive toward the focus; NaN for a target that was flagged or not used.
    target_flagged : (T,) array_like of bool
        True for targets left out of the solution (drawn as black crosses).
    surface_xy_m : (S, 2) array_like
        Dense sample points x, y of the solved surface in the dish frame (m).
    surface_mm : (S,) array_like
        Solved normal deviation from the best-fit paraboloid at those points (mm),
        positive toward the focus; NaN where undetermined.
    actuator_xy_m : (A, 2) array_like
        Actuator positions x, y in the dish frame (m).
    stroke_mm : (A,) array_like
        Commanded stroke of every actuator (mm), positive moving the surface toward
        the focus; NaN where undetermined.
    actuator_flags : (A,) array_like of bool
        True for actuators whose stroke was clipped or is undetermined (circled).
    title : str, optional
        Figure title; by default none.
    summary_lines : sequence of str
        Lines printed in a small text box on the first panel, e.g.
        ``"RMS 0.21 mm after best fit"``.

    Returns
    -------
    matplotlib.figure.Figure
        The figure (written to ``path`` unless that is None).

    Raises
    ------
    InputError
        If an array has the wrong shape, the arrays of one kind differ in length, or
        the radii are not ``0 <= hub < rim``.
    """
    rim, hub = float(dish_radius_m), float(hub_radius_m)
    if not (np.isfinite(rim) and np.isfinite(hub) and 0 <= hub < rim):
        raise InputError(
            f"need 0 <= hub_radius_m < dish_radius_m, got hub {hub:g} m, rim {rim:g} m"
        )
    txy = _xy("target_xy_m", target_xy_m)
    tdn = _values("target_dn_mm", target_dn_mm, len(txy), "target_xy_m")
    tflag = _values("target_flagged", target_flagged, len(txy), "target_xy_m", dtype=bool)
    sxy = _xy("surface_xy_m", surface_xy_m)
    smm = _values("surface_mm", surface_mm, len(sxy), "surface_xy_m")
    axy = _xy("actuator_xy_m", actuator_xy_m)
    stroke = _values("stroke_mm", stroke_mm, len(axy), "actuator_xy_m")
    aflag = _values("actuator_flags", actuator_flags, len(axy), "actuator_xy_m", dtype=bool)
    summary_lines = [str(line) for line in summary_lines]

    # matplotlib is imported here: it costs ~0.4 s and only figures need it. A bare
    # Figure draws with Agg and leaves pyplot's global state (and its import) alone.
    from matplotlib.figure import Figure
    from matplotlib.tri import Triangulation

    fig = Figure(figsize=_FIGSIZE_IN)
    axes = [fig.add_axes(rect) for rect in _panel_rects()]
    ax_t, ax_s, ax_a = axes

    # (1) Target readings.
    used = ~tflag & np.isfinite(tdn)
    dn_limit = _symmetric_limit(tdn[used])
    sc = ax_t.scatter(
        txy[used, 0],
        txy[used, 1],
        c=np.clip(tdn[used], -dn_limit, dn_limit),
        s=18,
        cmap="RdBu_r",
        vmin=-dn_limit,
        vmax=dn_limit,
        edgecolors="0.3",
        linewidths=0.3,
        zorder=3,
    )
    # Unflagged targets without a reading are drawn hollow: present, not used.
    blank = ~tflag & ~np.isfinite(tdn)
    if blank.any():
        ax_t.scatter(
            txy[blank, 0],
            txy[blank, 1],
            s=18,
            facecolors="none",
            edgecolors="0.5",
            linewidths=0.6,
            zorder=3,
            label=f"no reading ({np.count_nonzero(blank)})",
        )
    if tflag.any():
        ax_t.scatter(
            txy[tflag, 0],
            txy[tflag, 1],
            marker="x",
            s=30,
            c="k",
            linewidths=1.2,
            zorder=4,
            label=f"flagged ({np.count_nonzero(tflag)})",
        )
    _colorbar(fig, ax_t, sc, dn_limit, _DEVIATION_LABEL, extend=_extend(tdn[used], dn_limit))
    # Titles at a fixed height (y=1): nothing is drawn above the maps, and matplotlib's
    # automatic placement measures every tick label of every axes to find that out.
    ax_t.set_title(f"Target readings ({np.count_nonzero(used)} of {len(txy)} used)", y=1.0)
    if summary_lines:
        ax_t.text(
            0.02,
            0.98,
            "\n".join(summary_lines),
            transform=ax_t.transAxes,
            va="top",
            ha="left",
            fontsize="small",
            bbox={"boxstyle": "round,pad=0.4", "fc": "white", "ec": "0.6", "alpha": 0.9},
            zorder=5,
        )

    # (2) Solved surface, filled over the annulus only.
    good = np.isfinite(smm) & np.isfinite(sxy).all(axis=1)
    s_limit = _symmetric_limit(smm[good])
    s_extend = _extend(smm[good], s_limit)
    levels = np.linspace(-s_limit, s_limit, 21)
    filled = None
    if np.count_nonzero(good) >= 3:
        try:
            tri = Triangulation(sxy[good, 0], sxy[good, 1])
        except (ValueError, RuntimeError):  # collinear or duplicate points only
            tri = None
        if tri is not None and len(tri.triangles):
            cx = tri.x[tri.triangles].mean(axis=1)
            cy = tri.y[tri.triangles].mean(axis=1)
            rc = np.hypot(cx, cy)
            mask = (rc < hub) | (rc > rim)
            if not mask.all():
                tri.set_mask(mask)
                # Unclipped, with extended end levels: beyond the scale is the end colour.
                # Dense layers are rasterised in vector output (PDF, SVG): thousands of
                # contour paths or markers, where the text and axes stay vectors.
                filled = ax_s.tricontourf(
                    tri, smm[good], levels=levels, cmap="RdBu_r", extend=s_extend
                )
                filled.set_rasterized(True)
    if filled is None:  # too few points for a map: show the samples themselves
        filled = ax_s.scatter(
            sxy[good, 0],
            sxy[good, 1],
            c=np.clip(smm[good], -s_limit, s_limit),
            s=10,
            cmap="RdBu_r",
            vmin=-s_limit,
            vmax=s_limit,
        )
    ax_s.scatter(txy[:, 0], txy[:, 1], s=3, c="k", alpha=0.5, lw=0, zorder=3)
    # A contour set carries its own extension; a scatter needs it told.
    cbar_extend = {} if hasattr(filled, "levels") else {"extend": s_extend}
    _colorbar(fig, ax_s, filled, s_limit, _DEVIATION_LABEL, **cbar_extend)
    ax_s.set_title("Solved surface (relative to best-fit paraboloid)", y=1.0)

    # (3) Actuator strokes.
    known = np.isfinite(stroke)
    a_limit = _symmetric_limit(stroke[known])
    sa = ax_a.scatter(
        axy[known, 0],
        axy[known, 1],
        c=np.clip(stroke[known], -a_limit, a_limit),
        s=_marker_size(axy, rim),
        cmap="RdBu_r",
        vmin=-a_limit,
        vmax=a_limit,
        lw=0,
        zorder=3,
        rasterized=True,
    )
    if aflag.any():
        ax_a.scatter(
            axy[aflag, 0],
            axy[aflag, 1],
            s=4 * _marker_size(axy, rim) + 12,
            facecolors="none",
            edgecolors="k",
            linewidths=0.9,
            zorder=4,
            label=f"clipped / undetermined ({np.count_nonzero(aflag)})",
        )
    _colorbar(fig, ax_a, sa, a_limit, _STROKE_LABEL, extend=_extend(stroke[known], a_limit))
    ax_a.set_title(f"Actuator strokes ({len(axy)} actuators)", y=1.0)

    phi = np.linspace(0, 2 * np.pi, 361)
    pad = 1.06 * rim
    for ax in axes:
        for r in (hub, rim):
            if r > 0:
                ax.plot(r * np.cos(phi), r * np.sin(phi), color="0.35", lw=0.8, zorder=2)
        ax.set_aspect("equal")
        ax.set_xlim(-pad, pad)
        # A strip below the rim for the legend, so that it hides no data; equal
        # aspect turns it into height the wide figure has to spare.
        ax.set_ylim(-1.2 * rim, pad)
        ax.set_xlabel("x dish (m)")
        ax.set_ylabel("y dish (m)")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(
                loc="lower right",
                fontsize="x-small",
                framealpha=0.9,
                borderpad=0.3,
                handletextpad=0.3,
            )
    if title:
        fig.suptitle(title)
    if path is not None:
        save_figure(fig, path, dpi=120)
    return fig


def _panel_rects():
    """Figure-fraction rectangles of the three maps.

    Fixed, not a layout engine's: constrained layout measured every label twice per
    save and cost half the figure's time. Each column holds the y labels, the map
    (square in data units: the equal aspect shrinks it inside its rectangle) and the
    colour bar with its label to the right of it.
    """
    width, height = _FIGSIZE_IN
    column = width / 3
    left_in, map_in, bottom_in, top_in = 0.66, 3.4, 0.55, 0.75
    return [
        (
            (k * column + left_in) / width,
            bottom_in / height,
            map_in / width,
            (height - bottom_in - top_in) / height,
        )
        for k in range(3)
    ]


def _colorbar(fig, ax, mappable, limit, label, **kwargs):
    """A colour bar as tall as the (square) map beside it, ticked at nice values."""
    # An inset rather than ax=: equal-aspect axes are shorter than their grid cell,
    # and a bar stealing from the cell would stand taller than the map.
    cax = ax.inset_axes((1.03, 0.0, 0.045, 1.0))
    cbar = fig.colorbar(mappable, cax=cax, label=label, **kwargs)
    cbar.set_ticks(np.linspace(-limit, limit, 5))
    return cbar


def _xy(name, value):
    """``value`` as an (N, 2) float array, or an InputError naming ``name``."""
    a = np.asarray(value, dtype=float)
    if a.ndim != 2 or a.shape[1] != 2:
        raise InputError(f"{name} must have shape (N, 2), got {a.shape}")
    return a


def _values(name, value, n, like, dtype=float):
    """``value`` as an (n,) array, or an InputError naming it and the array it must match."""
    a = np.asarray(value, dtype=dtype)
    if a.ndim != 1 or len(a) != n:
        raise InputError(f"{name} must have shape ({n},) to match {like}, got {a.shape}")
    return a


def _symmetric_limit(values):
    """A nice colour-scale limit at the 99th percentile of ``|values|`` (1 if none)."""
    values = np.abs(values[np.isfinite(values)])
    if not values.size:
        return 1.0
    return _nice_limit(float(np.percentile(values, 99)))


def _extend(values, limit):
    """Colour-bar arrows for the ends of a symmetric scale that ``values`` were clipped at."""
    low, high = bool((values < -limit).any()), bool((values > limit).any())
    return {(False, False): "neither", (True, False): "min", (False, True): "max"}.get(
        (low, high), "both"
    )


def _nice_limit(value):
    """Round a colour-scale limit up to 1, 1.5, 2, 3, 5 or 7.5 times a power of ten."""
    if not value > 0:
        return 1e-3
    decade = 10.0 ** np.floor(np.log10(value))
    for step in (1.0, 1.5, 2.0, 3.0, 5.0, 7.5, 10.0):
        if value <= step * decade:
            return step * decade
    return 10.0 * decade


def _marker_size(xy, rim):
    """Scatter size (pt^2) so that markers about fill their share of the aperture."""
    n = max(len(xy), 1)
    # An actuator's share of a 5-inch-wide axis over 2.08 rims: sqrt(pi) rim / sqrt(n).
    spacing_pt = 5.0 * 72 / 2.08 * np.sqrt(np.pi / n)
    return float(np.clip(0.6 * spacing_pt, 2.0, 12.0) ** 2)
