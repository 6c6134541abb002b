"""``dishsurf measure``: an epoch against its reference -> the stroke table."""

from __future__ import annotations

import json
import sys
import time
import warnings
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from dishsurf.cli.errors import friendly

__all__ = ["measure_command", "write_measurement"]


def write_measurement(out, tel, m, *, plot=True):
    """Write targets.csv, fit.json, actuators.csv, summary.json and measure.png."""
    from dishsurf.actuators.corrections import write_stroke_csv
    from dishsurf.cli.targets import write_targets_csv
    from dishsurf.geometry.paraboloid import normals, sag
    from dishsurf.io.fit_json import fit_summary
    from dishsurf.surface.fit import fit_paraboloid

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_targets_csv(out / "targets.csv", m.targets)
    write_stroke_csv(out / "actuators.csv", m.strokes)
    # The solved surface as a point cloud, fitted like any measured points.
    f = tel.focal_length_m
    xy = m.sample_xy_m
    xyz = np.column_stack([xy, sag(xy[:, 0], xy[:, 1], f)])
    surface = xyz + m.solution.normal(xyz)[:, None] * normals(xy[:, 0], xy[:, 1], f)
    fit = fit_paraboloid(surface, method="fixed-focal", focal_length=f)
    (out / "fit.json").write_text(json.dumps(fit_summary(fit)) + "\n")
    (out / "summary.json").write_text(json.dumps(m.summary()) + "\n")
    if plot:
        from dishsurf.plot.measurement import plot_measurement

        tt = tel.target_table
        dn = np.full(len(tt), np.nan)
        flagged = np.ones(len(tt), dtype=bool)
        for r in m.targets.rows:
            if r.ok:
                i = tt.index(r.id)
                dn[i], flagged[i] = r.dn_m * 1e3, False
        act = m.actuator_xyz_m
        plot_measurement(
            out / "measure.png",
            dish_radius_m=tel.optics.diameter_m / 2,
            hub_radius_m=tel.optics.hub_radius_m,
            target_xy_m=tt.xyz_m[:, :2],
            target_dn_mm=dn,
            target_flagged=flagged,
            surface_xy_m=xy,
            surface_mm=m.sample_deviation_m * 1e3,
            actuator_xy_m=act[:, :2],
            stroke_mm=m.strokes.stroke_mm,
            actuator_flags=np.array([bool(f) for f in m.strokes.flags]),
            title=f"{tel.name}: measured surface and strokes",
            summary_lines=(
                f"RMS {m.rms_actuators_m * 1e3:.3f} mm at actuators after best fit",
                f"pointing {m.pointing_arcsec[0]:+.2f}, {m.pointing_arcsec[1]:+.2f} arcsec",
            ),
        )


@friendly
def measure_command(
    reference_dir: Annotated[Path, typer.Argument(help="The reference epoch's folder.")],
    epoch_dir: Annotated[Path, typer.Argument(help="The epoch's folder.")],
    out: Annotated[Path, typer.Option(help="Folder for the results.")],
    telescope: Annotated[
        str | None, typer.Option("--telescope", "-t", help="Preset or file; default: the epoch's.")
    ] = None,
    zernike_order: Annotated[int, typer.Option(help="Highest Zernike order of the model.")] = 6,
    free_focal: Annotated[
        bool, typer.Option("--free-focal", help="Remove the best-fit focal change too.")
    ] = False,
    reference_map: Annotated[
        Path | None, typer.Option(help="Absolute deviations at the reference epoch (CSV, mm).")
    ] = None,
    actuators_now: Annotated[
        Path | None,
        typer.Option(help="Actuator positions now, relative to the reference epoch (CSV, mm)."),
    ] = None,
    no_plot: Annotated[bool, typer.Option("--no-plot", help="Skip the figure.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
):
    """Measure an epoch against its reference and write the actuator strokes."""
    from rich.console import Console

    from dishsurf.actuators.corrections import actuator_ids
    from dishsurf.io.actuator_maps import read_actuator_values
    from dishsurf.io.epoch import read_epoch
    from dishsurf.pipeline import measure_epoch
    from dishsurf.telescope import load_telescope

    t0 = time.perf_counter()
    console = Console(stderr=True, soft_wrap=True)
    probe = read_epoch(epoch_dir)
    tel = load_telescope(telescope or probe.meta["telescope"])
    reference = read_epoch(reference_dir, telescope=tel)
    epoch = read_epoch(epoch_dir, telescope=tel)
    ids = actuator_ids(tel.layout)
    ref_map = now = None
    if reference_map is not None:
        ref_map, meta = read_actuator_values(reference_map, ids, column="deviation_mm")
        el_map, el_ref = meta.get("elevation_deg"), reference.meta.get("elevation_deg")
        if el_map is None:
            console.print(
                "warning: the reference map does not say at which elevation it was measured"
            )
        elif el_ref is not None and abs(float(el_map) - float(el_ref)) > 1.0:
            console.print(
                f"warning: the reference map was measured at {float(el_map):g} deg elevation, "
                f"the reference epoch at {float(el_ref):g} deg: gravity differs between them"
            )
    else:
        console.print(
            "reference map: none given, the surface at the reference epoch is taken as perfect"
        )
    if actuators_now is not None:
        now, _ = read_actuator_values(actuators_now, ids, column="position_mm")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m = measure_epoch(
            tel,
            reference,
            epoch,
            zernike_order=zernike_order,
            free_focal=free_focal,
            reference_map=ref_map,
            actuators_now_m=now,
            progress=(lambda stage, frac: console.print(f"  {stage} done", style="dim"))
            if sys.stderr.isatty()
            else None,
        )
    for w in caught:
        console.print(f"warning: {w.message}")
    write_measurement(out, tel, m, plot=not no_plot)
    summary = m.summary()
    summary["timings_s"] = {**summary["timings_s"], "whole_s": time.perf_counter() - t0}
    if as_json:
        print(json.dumps(summary))
        return
    c = Console()
    c.print(
        f"{summary['n_targets_used']} readings used, {summary['n_targets_flagged']} flagged; "
        f"cameras failed: {', '.join(summary['cameras_failed']) or 'none'}"
    )
    c.print(
        f"normal deviation after best fit: {summary['rms_normal_targets_mm']:.4f} mm RMS at "
        f"targets, {summary['rms_normal_actuators_mm']:.4f} mm at actuators"
    )
    px, py = summary["pointing_arcsec"]
    c.print(
        f"pointing offset {px:+.2f}, {py:+.2f} arcsec; feed correction "
        + ", ".join(f"{v:+.3f}" for v in summary["feed_correction_mm"])
        + " mm"
    )
    s = m.strokes.stroke_mm
    c.print(
        f"strokes: RMS {np.sqrt(np.mean(s**2)):.4f} mm, {s.min():+.3f} to {s.max():+.3f} mm; "
        f"{sum(bool(f) for f in m.strokes.flags)} actuators flagged"
    )
    eff = summary["efficiency_after"]
    c.print(
        "predicted after correction: half-path RMS "
        f"{summary['residual_half_path_rms_mm']:.4f} mm; efficiency "
        + ", ".join(
            f"{e:.3f} at {w:g} mm"
            for w, e in zip(eff["wavelength_mm"], eff["efficiency"], strict=True)
        )
    )
    c.print("timings: " + ", ".join(f"{k} {v:.2f}" for k, v in summary["timings_s"].items()))
    c.print(
        f"wrote {out}/targets.csv, fit.json, actuators.csv, summary.json"
        + ("" if no_plot else ", measure.png")
    )
