"""``dishsurf fit``: the best-fit paraboloid of a file of measured points."""

from __future__ import annotations

import json
import warnings
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from dishsurf.cli.errors import friendly

__all__ = ["fit_command", "fit_table"]


class Method(StrEnum):
    rigid = "rigid"
    fixed_focal = "fixed-focal"
    quadric = "quadric"
    linear = "linear"
    zpoly = "zpoly"


class Units(StrEnum):
    m = "m"
    mm = "mm"


class Format(StrEnum):
    table = "table"
    npy = "npy"
    ptx = "ptx"
    polar = "polar"


def fit_table(fit, *, title):
    """A short rich table of a fit for people: F, vertex, axis, RMS, efficiency."""
    from dishsurf.io.fit_json import fit_summary

    s = fit_summary(fit)
    t = Table(title=title, show_header=False, box=None, pad_edge=False)
    t.add_column(style="bold")
    t.add_column()
    sig = s["focal_length_sigma_m"] or 0.0
    t.add_row("focal length", f"{fit.focal_length_m:.6f} m ± {sig * 1e3:.3f} mm")
    v, vs = fit.vertex_m, fit.vertex_sigma_m
    t.add_row(
        "vertex",
        "  ".join(f"{a:.5f}±{b * 1e3:.2f}mm" for a, b in zip(v, vs, strict=True)) + "  (m)",
    )
    t.add_row("axis", "  ".join(f"{a:+.7f}" for a in fit.axis))
    sx, sy = np.degrees(fit.rotation_sigma_rad) * 3600.0
    t.add_row(
        "rotation x, y",
        f"{fit.rotation_x_rad:+.7f}, {fit.rotation_y_rad:+.7f} rad (± {sx:.2f}, {sy:.2f} arcsec)",
    )
    t.add_row(
        "RMS (mm)",
        f"normal {fit.rms_normal_m * 1e3:.4f}   axial {fit.rms_axial_m * 1e3:.4f}   "
        f"half-path {fit.rms_half_path_m * 1e3:.4f}",
    )
    eff = s["efficiency"]
    t.add_row(
        "Ruze efficiency",
        "   ".join(
            f"{e:.3f} at {w:g} mm"
            for w, e in zip(eff["wavelength_mm"], eff["efficiency"], strict=True)
        ),
    )
    t.add_row("50 % efficiency down to", f"{s['shortest_wavelength_50pct_mm']:.2f} mm")
    t.add_row("points", f"{fit.n_points} used as given, {fit.n_rejected} rejected as outliers")
    t.add_row("fit", f"{fit.iterations} evaluations, condition number {fit.condition_number:.3g}")
    return t


@friendly
def fit_command(
    points: Annotated[
        Path,
        typer.Argument(help="Measured points: CSV/TXT, .npy, .ptx, or polar with --format polar."),
    ],
    method: Annotated[
        Method, typer.Option(help="Fitting method (see docs/fitting.md).")
    ] = Method.rigid,
    focal_length: Annotated[
        float | None,
        typer.Option(
            "--focal-length", help="Focal length, m: fixed for fixed-focal, design for linear."
        ),
    ] = None,
    units: Annotated[
        Units, typer.Option(help="Units of the coordinates (or distances) in the file.")
    ] = Units.m,
    fmt: Annotated[
        Format | None, typer.Option("--format", help="File format; by default from the extension.")
    ] = None,
    columns: Annotated[
        str | None,
        typer.Option(help="Three columns to read, by name or 0-based index: 'x,y,z' or '1,2,3'."),
    ] = None,
    angle_unit: Annotated[str, typer.Option(help="Polar data: deg or gon.")] = "deg",
    vertical: Annotated[
        str, typer.Option(help="Polar data: zenith or elevation angle.")
    ] = "zenith",
    robust: Annotated[
        bool, typer.Option("--robust", help="Reject outliers (railings, feed legs, ground).")
    ] = False,
    refuse_nonfinite: Annotated[
        bool,
        typer.Option("--refuse-nonfinite", help="Fail on NaN/inf rows instead of dropping them."),
    ] = False,
    max_iterations: Annotated[
        int, typer.Option(min=1, help="Limit on evaluations of the iterative methods.")
    ] = 200,
    residuals: Annotated[
        Path | None, typer.Option(help="Write per-point residuals to this CSV.")
    ] = None,
    plot: Annotated[Path | None, typer.Option(help="Draw the residual map to this image.")] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON object instead of the table.")
    ] = False,
    telescope: Annotated[
        str | None,
        typer.Option(
            "--telescope",
            "-t",
            help="Preset or file: compute its actuator strokes (see --strokes).",
        ),
    ] = None,
    strokes: Annotated[
        Path | None,
        typer.Option(help="Write the telescope's stroke table (CSV) that corrects this surface."),
    ] = None,
    dish_frame: Annotated[
        bool,
        typer.Option(
            "--dish-frame",
            help="Points already in the dish frame (default: placed by the fixed-focal fit).",
        ),
    ] = False,
    sigma_mm: Annotated[
        float | None,
        typer.Option("--sigma-mm", help="1-sigma normal noise of the points, mm, for the strokes."),
    ] = None,
):
    """Fit the best paraboloid to measured points and report how far the surface is from it."""
    # Imported here, not with the command line: `dishsurf measure` needs none of them.
    from dishsurf.io.fit_json import fit_summary
    from dishsurf.pointcloud import check_extent, drop_nonfinite, read_points
    from dishsurf.surface.fit import fit_paraboloid

    options = {}
    if fmt == Format.polar:
        options = {"angle_unit": angle_unit, "vertical": vertical}
    cols = None
    if columns is not None:
        parts = [c.strip() for c in columns.split(",")]
        cols = [int(c) if c.lstrip("-").isdigit() else c for c in parts]
    console = Console(stderr=as_json)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pointset = read_points(
            points, format=fmt.value if fmt else None, units=units.value, columns=cols, **options
        )
        pts, kept = drop_nonfinite(pointset.points_m, refuse=refuse_nonfinite)
        n_dropped = int(kept.size - kept.sum())
        if n_dropped:
            console.print(f"dropped {n_dropped} of {kept.size} points with NaN or inf coordinates")
        if pointset.n_no_return:
            console.print(f"dropped {pointset.n_no_return} scanner no-return points (0, 0, 0)")
        check_extent(pts)
        fit = fit_paraboloid(
            pts,
            method=method.value,
            focal_length=focal_length,
            robust=robust,
            max_iterations=max_iterations,
        )
    for w in caught:
        console.print(f"warning: {w.message}")
    from dishsurf.cli.fit_strokes import strokes_from_cloud

    strokes_from_cloud(
        pts,
        telescope=telescope,
        out=strokes,
        dish_frame=dish_frame,
        sigma_mm=sigma_mm,
        robust=robust,
        source=points,
        console=console,
    )
    if residuals is not None:
        from dishsurf.io.residuals import write_residuals

        write_residuals(residuals, pts, fit)
    if plot is not None:
        from dishsurf.plot.residual_map import plot_residual_map

        plot_residual_map(plot, pts, fit)
    if as_json:
        print(json.dumps(fit_summary(fit, n_dropped_nonfinite=n_dropped)))
    else:
        console.print(
            fit_table(fit, title=f"{method.value} fit of {len(pts)} points from {points}")
        )
