"""``dishsurf telescope``: show, validate and list telescope descriptions."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from dishsurf.cli.errors import friendly
from dishsurf.telescope import PRESETS, load_telescope, resolve_telescope

__all__ = ["app"]

app = typer.Typer(help="Telescope descriptions: presets and files.", no_args_is_help=True)

TelescopeArg = Annotated[
    str, typer.Argument(help=f"A preset ({', '.join(PRESETS)}) or a TOML file.")
]


def _camera_table(tel):
    t = Table(title="cameras (unit 1; every unit has the same kinds)")
    for col in (
        "id",
        "centre (m)",
        "lens (mm)",
        "sensor (px)",
        "pixel (um)",
        "radii (m)",
        "targets",
        "exposures",
    ):
        t.add_column(col, justify="right")
    for mc in tel.cameras_mounted:
        if mc.unit != 1:
            continue
        s = mc.spec
        t.add_row(
            mc.id,
            ", ".join(f"{v:.2f}" for v in mc.camera.pose.centre_m),
            f"{s.lens_focal_length_mm:g}",
            f"{s.sensor_px[0]} x {s.sensor_px[1]}",
            f"{s.pixel_size_um:g}",
            f"{s.radius_range_m[0]:g}-{s.radius_range_m[1]:g}",
            str(len(mc.targets)),
            str(s.exposures),
        )
    return t


def _print_tables(console, tel, counts):
    """The panel and actuator counts of a layout given as tables."""
    p = tel.layout.panels
    k = np.array([len(a) for a in p.adjusters])
    per_k = ", ".join(
        f"{n} with {v}" for v, n in zip(*np.unique(k, return_counts=True), strict=True)
    )
    console.print(
        f"panels: {counts['panels']} from {Path(tel.panels.table).name} ({per_k} adjusters; "
        f"{int(p.bilinear.sum())} bilinear, the others rigid plates)"
    )
    console.print(f"actuators: {counts['actuators']} from {Path(tel.actuators.table).name}")


@app.command("show")
@friendly
def show(
    telescope: TelescopeArg,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
):
    """Print a description: optics, panels, actuators, targets and cameras."""
    tel = load_telescope(telescope)
    counts = tel.summary()
    acts = tel.layout.actuators
    rings = tel.layout.kind == "rings"
    per_boundary = np.bincount(acts.boundary).tolist() if rings else []
    if as_json:
        out = {
            "name": tel.name,
            "title": tel.title,
            "focal_length_m": tel.focal_length_m,
            "diameter_m": tel.optics.diameter_m,
            "aperture_centre_m": tel.aperture_centre_m.tolist(),
            **counts,
            "actuators_per_boundary": per_boundary,
            "layout": tel.layout.kind,
            "ring_boundaries_m": list(tel.panels.boundaries_m),
            "panels_per_ring": list(tel.panels.panels_per_ring),
            "cameras_per_unit": [c.id for c in tel.cameras_mounted if c.unit == 1],
        }
        print(json.dumps(out))
        return
    console = Console()
    console.print(f"[bold]{tel.name}[/bold]: {tel.title}")
    o = tel.optics
    console.print(
        f"F = {o.focal_length_m} m, D = {o.diameter_m} m "
        f"(f/D = {o.focal_length_m / o.diameter_m:.3f}), "
        f"hub radius {o.hub_radius_m} m, edge taper {o.edge_taper_db} dB, "
        f"rigging elevation {tel.frame.rigging_elevation_deg} deg"
    )
    if tel.off_axis:
        cx, cy = tel.aperture_centre_m
        console.print(
            f"off-axis aperture: a circle of D about ({cx:g}, {cy:g}) m in the parent's frame "
            f"(F is the parent's)"
        )
    if rings:
        rings = tel.panels.panels_per_ring
        console.print(
            f"panels: {counts['panels']} in {len(rings)} rings ({_runs(rings)}), "
            f"boundaries {tel.panels.boundaries_m[0]}-{tel.panels.boundaries_m[-1]} m"
        )
        console.print(
            f"actuators: {counts['actuators']} at the shared corners "
            f"({_runs(per_boundary)} per boundary)"
        )
    else:
        _print_tables(console, tel, counts)
    t = tel.targets
    if t is None:
        console.print(f"targets: none; measurement units: {counts['units']}; cameras: none")
        if tel.notes:
            console.print(tel.notes.strip())
        return
    rule = f"{t.lines} radial lines x {len(t.radii_m)} radii" if t.lines else "an explicit table"
    console.print(
        f"targets: {counts['targets']} ({rule}), diameter {t.diameter_m * 1e3:g} mm, "
        f"facing {t.orientation}"
    )
    console.print(
        f"measurement units: {counts['units']}; cameras: {counts['cameras']}; "
        f"reference targets: {counts['reference_targets']}"
    )
    console.print(_camera_table(tel))
    if tel.notes:
        console.print(tel.notes.strip())


def _runs(values):
    """'4 x 32, 4 x 64, 12 x 128' from a list."""
    out, prev, n = [], None, 0
    for v in list(values) + [None]:
        if v == prev:
            n += 1
            continue
        if prev is not None:
            out.append(f"{n} x {prev}")
        prev, n = v, 1
    return ", ".join(out)


@app.command("validate")
@friendly
def validate(
    file: Annotated[
        str,
        typer.Argument(help="The TOML file to check (or a preset name, or preset:NAME)."),
    ],
):
    """Check one description (file or preset); exit 2 with the first problem if it is not valid.

    The checks are physical too: plausible F and D, cameras in front of the surface
    whose axes meet the dish, targets on the dish, unique ids.
    """
    where = resolve_telescope(file)
    tel = load_telescope(file)
    c = tel.summary()
    print(
        f"ok: {tel.name} ({where}): {c['panels']} panels, {c['actuators']} actuators, "
        f"{c['targets']} targets, {c['cameras']} cameras"
    )


@app.command("list")
def list_presets():
    """List the descriptions that ship with dishsurf."""
    for name in PRESETS:
        print(f"{name}: {load_telescope(name).title}")
