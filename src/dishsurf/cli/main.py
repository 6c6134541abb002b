"""The ``dishsurf`` command line: a few lines over the library per command."""

from __future__ import annotations

import typer

from dishsurf.cli import design, simulate, telescope
from dishsurf.cli.demo import demo_fit
from dishsurf.cli.fit import fit_command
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

demo = typer.Typer(help="Run the main jobs on built-in simulated data.", no_args_is_help=True)
demo.command("fit")(demo_fit)
app.add_typer(demo, name="demo")
app.add_typer(telescope.app, name="telescope")
app.add_typer(design.app, name="design")
app.add_typer(simulate.app, name="simulate")
app.command("targets")(targets_command)


def run():
    """Console-script entry point."""
    app()
