"""The ``dishsurf`` command line: a few lines over the library per command."""

# The imports below follow single_blas_thread(), which must run before numpy loads.
# ruff: noqa: E402

from __future__ import annotations

from typing import Annotated

from dishsurf.threads import single_blas_thread

# One BLAS thread unless the user asks for more, set before numpy loads OpenBLAS (the
# reasons and the measurements are in dishsurf.threads). Importing the library
# leaves the setting alone; this is the command line asking for it.
single_blas_thread()

import typer

from dishsurf.cli import design, simulate, telescope
from dishsurf.cli.demo import demo_fit
from dishsurf.cli.fit import fit_command
from dishsurf.cli.measure import measure_command
from dishsurf.cli.targets import targets_command

__all__ = ["app", "run"]

app = typer.Typer(
    name="dishsurf",
    help="Measure the surface of a large radio-telescope reflector and say how to correct it.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.command("fit")(fit_command)

demo = typer.Typer(help="Run the main jobs on built-in simulated data.")
demo.command("fit")(demo_fit)


@demo.callback(invoke_without_command=True)
def _demo(
    ctx: typer.Context,
    elevation_deg: Annotated[float, typer.Option(help="Elevation of the deformed epoch.")] = 20.0,
    exposures: Annotated[int, typer.Option(min=1, help="Exposures per epoch.")] = 8,
    seed: Annotated[int, typer.Option(help="Seed of the simulation.")] = 1,
    out: Annotated[str | None, typer.Option(help="Also write the results here.")] = None,
):
    """The main job: simulate a reference and a deformed QTT epoch and measure it."""
    if ctx.invoked_subcommand is None:
        from dishsurf.cli.demo_measure import demo_measure

        demo_measure(elevation_deg=elevation_deg, exposures=exposures, seed=seed, out=out)


app.add_typer(demo, name="demo")
app.add_typer(telescope.app, name="telescope")
app.add_typer(design.app, name="design")
app.add_typer(simulate.app, name="simulate")
app.command("targets")(targets_command)
app.command("measure")(measure_command)


def run():
    """Console-script entry point."""
    app()
