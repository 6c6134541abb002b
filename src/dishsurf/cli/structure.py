"""``dishsurf structure``: structure models as data (``dishsurf-structure/1``)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer

from dishsurf.cli.errors import friendly
from dishsurf.errors import InputError
from dishsurf.telescope import PRESETS, load_telescope

__all__ = ["app", "check", "generate"]

app = typer.Typer(
    help="Structure models (a telescope's FE response to unit loads): make and check them.",
    no_args_is_help=True,
)


@app.command("generate")
@friendly
def generate(
    telescope: Annotated[
        str,
        typer.Option("--telescope", "-t", help=f"A preset ({', '.join(PRESETS)}) or a TOML file."),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Structure folder to write.")],
    seed: Annotated[
        int, typer.Option(min=0, help="Seed of the gravity responses, dimensionless.")
    ] = 0,
    uncertainty: Annotated[
        float,
        typer.Option(
            help="1-sigma relative shape uncertainty of every case as a fraction of its RMS, "
            "dimensionless.",
        ),
    ] = 0.3,
    force: Annotated[
        bool,
        typer.Option("--force", help="Replace a non-empty --out folder whole (never an input)."),
    ] = False,
):
    """Write the built-in load model at the telescope's actuator points as a structure folder."""
    from dishsurf.actuators.corrections import actuator_ids
    from dishsurf.io.atomic import FolderWriter, check_output_folder
    from dishsurf.structure.model import MANIFEST, synthetic_structure
    from dishsurf.structure.model_files import structure_files

    if not (math.isfinite(uncertainty) and uncertainty >= 0):
        raise InputError(f"--uncertainty {uncertainty!r}: expected a number >= 0")
    # The description may name the very folder this writes.
    tel = load_telescope(telescope, structure_must_exist=False)
    inputs = [telescope] if Path(telescope).is_file() else []
    check_output_folder(out, inputs=inputs, force=force, option="--out")
    f = tel.focal_length_m
    model = synthetic_structure(
        tel.layout.actuators.xyz(f),
        actuator_ids(tel.layout),
        focal_length_m=f,
        radius_m=tel.optics.diameter_m / 2.0,
        hub_radius_m=tel.optics.hub_radius_m,
        rigging_elevation_deg=tel.frame.rigging_elevation_deg,
        x_axis_raises_elevation=tel.frame.x_axis_raises_elevation,
        seed=seed,
        uncertainty=uncertainty,
        telescope=tel.name,
    )
    texts = structure_files(model)
    with FolderWriter(out, marker=MANIFEST, option="--out") as w:
        for name, text in texts.items():  # the manifest last: the completion marker
            w.write_text(name, text)
    size = sum(len(t.encode()) for t in texts.values())
    print(
        f"wrote {out}: {len(model.cases)} cases at {len(model.node_ids)} nodes of {tel.name} "
        f"(seed {seed}), {size / 1e3:.0f} kB"
    )


@app.command("check")
@friendly
def check(
    path: Annotated[
        Path, typer.Argument(help="A structure folder, or its structure.toml manifest.")
    ],
):
    """Read and check a structure model; print its cases, or the one-line refusal."""
    from dishsurf.structure.model_files import read_structure

    model = read_structure(path)
    print(
        f"{model.path}: {len(model.cases)} cases at {len(model.node_ids)} nodes, "
        f"F = {model.focal_length_m:g} m, rigging {model.rigging_elevation_deg:g} deg"
        + (f", telescope {model.telescope}" if model.telescope else "")
    )
    for c in model.cases:
        extra = "" if c.wind_direction_deg is None else f", wind from {c.wind_direction_deg:g} deg"
        print(
            f"  {c.name:<20} {c.law:<19} normal RMS {model.normal_rms_m(c.name) * 1e3:.4g} mm"
            f" per unit{extra}, uncertainty {c.uncertainty:g}"
        )
    print(f"sha256 {model.sha256}")
