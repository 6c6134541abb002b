"""Fitted-surface error against the number of targets (seeds/000 Fig. 3)."""

from __future__ import annotations

import numpy as np

from dishsurf.design.target_count import PAPER_CLAIM_COUNT, PAPER_CLAIM_RMS_M
from dishsurf.errors import InputError
from dishsurf.plot.save import save_figure

__all__ = ["plot_target_count"]

_MEASURES = ("normal", "axial")
_POINTS = ("corners", "actuators")
_MARKERS = ("o", "s", "^", "D", "v", "x")


def plot_target_count(path, studies, *, title=None, measure="normal", points="corners"):
    """Draw the RMS fitted-surface error (mm) against target count and save the figure.

    One line per study (RMS over trials) with its 5-95 % band over trials, on log-log
    axes so that the ``1 / sqrt(count)`` of a well-spread fit is a straight line. The
    paper's claim (below 0.1 mm above 320 targets) is drawn as a dashed line and 320
    targets as a dotted one. Counts a study could not fit (NaN) leave gaps.

    Parameters
    ----------
    path : str or Path or None
        Output image (PNG, PDF or SVG by extension); None only returns the figure.
    studies : sequence of TargetCountStudy
        The curves to draw, e.g. whole-dish zpoly, per-unit zpoly and rigid.
    title : str, optional
        Figure title; by default one naming the noise, trials and measure.
    measure : {"normal", "axial"}
        Offsets along the surface normal, or along z as the paper measured them.
    points : {"corners", "actuators"}
        Evaluate over the panel corner points (the paper's) or the actuator points.

    Returns
    -------
    matplotlib.figure.Figure
        The figure (saved to ``path`` unless that is None).
    """
    studies = list(studies)
    if not studies:
        raise InputError("plot_target_count needs at least one study to draw")
    if measure not in _MEASURES:
        raise InputError(f"measure must be one of {', '.join(_MEASURES)}, got {measure!r}")
    if points not in _POINTS:
        raise InputError(f"points must be one of {', '.join(_POINTS)}, got {points!r}")
    # matplotlib is imported here: it costs ~1 s and only figures need it. A bare
    # Figure draws with Agg and leaves pyplot's global state alone.
    from matplotlib.figure import Figure

    suffix = f"{points}_axial_m" if measure == "axial" else f"{points}_m"
    fig = Figure(figsize=(7.5, 5.0), layout="constrained")
    ax = fig.subplots()
    for i, study in enumerate(studies):
        counts = np.asarray(study.counts, dtype=float)
        rms_mm = getattr(study, f"rms_{suffix}") * 1e3
        band_mm = getattr(study, f"band_{suffix}") * 1e3
        # Whole-dish zpoly and rigid nearly coincide: distinct markers keep both seen.
        marker = _MARKERS[i % len(_MARKERS)]
        (line,) = ax.plot(counts, rms_mm, marker=marker, ms=5, mfc="none", label=study.label)
        lo, hi = study.band_percentiles
        ax.fill_between(
            counts,
            band_mm[:, 0],
            band_mm[:, 1],
            color=line.get_color(),
            alpha=0.2,
            lw=0,
            label=f"{lo:g}-{hi:g} % of trials" if study is studies[0] else None,
        )
    ax.axhline(
        PAPER_CLAIM_RMS_M * 1e3,
        ls="--",
        color="k",
        lw=1,
        label=f"paper: < {PAPER_CLAIM_RMS_M * 1e3:g} mm above {PAPER_CLAIM_COUNT} targets",
    )
    ax.axvline(PAPER_CLAIM_COUNT, ls=":", color="0.4", lw=1)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("number of targets")
    where = "panel corner points" if points == "corners" else "actuator points"
    ax.set_ylabel(f"RMS fitted - true surface, {measure} (mm), over {where}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper right", fontsize="small")
    if title is None:
        s = studies[0]
        title = (
            f"Target count: {s.noise_m * 1e3:g} mm normal noise, {s.trials} trials, {measure} error"
        )
    ax.set_title(title)
    if path is not None:
        save_figure(fig, path)
    return fig
