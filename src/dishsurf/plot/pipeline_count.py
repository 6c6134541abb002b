"""The full-pipeline error at the actuators against the number of targets."""

from __future__ import annotations

import numpy as np

from dishsurf.design.pipeline_count import GOAL_RMS_M
from dishsurf.errors import InputError
from dishsurf.plot.save import save_figure

__all__ = ["plot_pipeline_count"]

_MARKERS = ("o", "s", "^", "D")


def _band(ax, counts, spread_mm, color):
    ok = np.all(np.isfinite(spread_mm), axis=1)
    if ok.sum() >= 2:
        ax.fill_between(counts[ok], *spread_mm[ok].T, color=color, alpha=0.2, lw=0)


def plot_pipeline_count(path, studies, *, design=None, title=None):
    """Draw the error at the actuators (mm) against target count and save the figure.

    Per study (one subset rule): the median over runs of the RMS error at all actuators,
    solid, with the band from the smallest to the largest run; inside the target annulus,
    dashed; the median reported 1-sigma RMS, dotted. Log-log axes, the 0.03 mm goal as a
    horizontal line, and the design-level (noise-only) curve beside them when given.
    Counts where every run failed leave gaps; the solve's warnings are marked with an x.

    Parameters
    ----------
    path : str or Path or None
        Output image (PNG, PDF or SVG by extension); None only returns the figure.
    studies : sequence of PipelineCountStudy
        One curve each, e.g. the rings and the lines rule on the same draws.
    design : TargetCountStudy, optional
        The design-level curve (:func:`dishsurf.design.pipeline_count.design_level_study`),
        drawn at the actuators.
    title : str, optional
        By default one naming the telescope, exposures, draws and trials.

    Returns
    -------
    matplotlib.figure.Figure
        The figure (saved to ``path`` unless that is None).
    """
    studies = list(studies)
    if not studies:
        raise InputError("plot_pipeline_count needs at least one study to draw")
    # matplotlib is imported here: it costs ~1 s and only figures need it. A bare
    # Figure draws with Agg and leaves pyplot's global state alone.
    from matplotlib.figure import Figure
    from matplotlib.ticker import NullFormatter

    fig = Figure(figsize=(10.0, 5.0), layout="constrained")
    ax = fig.subplots()
    for i, s in enumerate(studies):
        counts = np.asarray(s.counts, dtype=float)
        order = np.argsort(counts)
        counts = counts[order]
        marker = _MARKERS[i % len(_MARKERS)]
        (line,) = ax.plot(
            counts,
            s.median("error_m")[order] * 1e3,
            marker=marker,
            ms=5,
            label=f"{s.rule}: error, all actuators (min-max of runs shaded)",
        )
        color = line.get_color()
        _band(ax, counts, s.spread("error_m")[order] * 1e3, color)
        ax.plot(
            counts,
            s.median("error_inside_m")[order] * 1e3,
            ls="--",
            color=color,
            lw=1,
            label=f"{s.rule}: error inside the target annulus",
        )
        ax.plot(
            counts,
            s.median("sigma_rms_m")[order] * 1e3,
            ls=":",
            color=color,
            lw=1.2,
            label=f"{s.rule}: reported sigma (RMS)",
        )
        warned = (s.degenerate | s.failed).any(axis=1)[order]
        if warned.any():
            ax.plot(
                counts[warned],
                s.median("error_m")[order][warned] * 1e3,
                "x",
                color="k",
                ms=9,
                label="solve degenerate or failed" if i == 0 else None,
            )
    if design is not None:
        ax.plot(
            np.asarray(design.counts, dtype=float),
            design.rms_actuators_m * 1e3,
            color="0.45",
            marker=".",
            lw=1,
            label=f"design level: {design.noise_m * 1e3:.4f} mm normal noise, zpoly",
        )
    ax.axhline(GOAL_RMS_M * 1e3, ls="--", color="k", lw=1, label="goal 0.03 mm")
    ax.set_xscale("log")
    ax.set_yscale("log")
    # The counts studied as plain numbers: 20 ... 320 read better than 2 x 10^1.
    ticks = sorted({int(c) for s in studies for c in s.counts})
    ax.set_xticks(ticks, [str(c) for c in ticks])
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("number of targets used")
    ax.set_ylabel("RMS measured - true deviation at the actuators (mm)")
    ax.grid(True, which="both", alpha=0.3)
    # Outside the axes: the sigma curves of sparse subsets reach the top corners.
    fig.legend(loc="outside right upper", fontsize="x-small")
    if title is None:
        s = studies[0]
        title = (
            f"{s.telescope}: full pipeline, {s.exposures} exposures, {s.draws} draw(s) x "
            f"{s.trials} subset(s) per count"
        )
    ax.set_title(title, fontsize="medium")
    if path is not None:
        save_figure(fig, path, dpi=110)
    return fig
