"""The ``dishsurf`` command line: a few lines over the library per command."""

# The imports below come after the BLAS setting (single_blas_thread() must run before
# numpy loads) and the Ctrl-C handler of the loading.
# ruff: noqa: E402

from __future__ import annotations

import os
import signal
import sys
from typing import Annotated

from dishsurf.threads import single_blas_thread

# One BLAS thread unless the user asks for more, set before numpy loads OpenBLAS (the
# reasons and the measurements are in dishsurf.threads). Importing the library
# leaves the setting alone; this is the command line asking for it.
single_blas_thread()


def _interrupted_while_loading(signum, frame):
    # Ctrl-C during the imports below (1-2 s): one line, no traceback, nothing to undo.
    os.write(2, b"interrupted\n")
    os._exit(130)


try:
    _sigint = signal.signal(signal.SIGINT, _interrupted_while_loading)
except ValueError:  # imported outside the main thread: signals are not ours to set
    _sigint = None

import typer

from dishsurf.cli import design, holo, reference, scan, simulate, structure, telescope
from dishsurf.cli.calibrate import calibrate_command
from dishsurf.cli.checks import ELEVATION_DEG
from dishsurf.cli.demo import demo_fit
from dishsurf.cli.fit import fit_command
from dishsurf.cli.measure import measure_command
from dishsurf.cli.serve import archive_app, serve_command
from dishsurf.cli.targets import targets_command

__all__ = ["app", "main", "run"]

app = typer.Typer(
    name="dishsurf",
    help="Measure the surface of a large radio-telescope reflector and say how to correct it.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.command("fit")(fit_command)
app.command("calibrate")(calibrate_command)

demo = typer.Typer(help="Run the main jobs on built-in simulated data.")
demo.command("fit")(demo_fit)


@demo.callback(invoke_without_command=True)
def _demo(
    ctx: typer.Context,
    elevation_deg: Annotated[
        float,
        typer.Option(
            callback=ELEVATION_DEG,
            help="Elevation of the deformed epoch, deg (0-90): gravity is simulated there, "
            "against the reference at the rigging elevation.",
        ),
    ] = 20.0,
    exposures: Annotated[int, typer.Option(min=1, help="Exposures per epoch, count.")] = 8,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the simulation, dimensionless.")] = 1,
    out: Annotated[
        str | None,
        typer.Option(help="Also write the results to this folder (default: print only)."),
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="Replace a non-empty --out folder whole.")
    ] = False,
):
    """The main job: simulate a reference and a deformed QTT epoch and measure it."""
    if ctx.invoked_subcommand is None:
        from dishsurf.cli.demo_measure import demo_measure

        demo_measure(
            elevation_deg=elevation_deg, exposures=exposures, seed=seed, out=out, force=force
        )


app.add_typer(demo, name="demo")
app.add_typer(telescope.app, name="telescope")
app.add_typer(design.app, name="design")
app.add_typer(simulate.app, name="simulate")
app.add_typer(structure.app, name="structure")
app.add_typer(holo.app, name="holo")
app.add_typer(scan.app, name="scan")
app.add_typer(reference.app, name="reference")
app.command("targets")(targets_command)
app.command("measure")(measure_command)
app.command("serve")(serve_command)
app.add_typer(archive_app, name="archive")

# From here (the app built: typer's option objects are made at definition time too)
# Ctrl-C is a KeyboardInterrupt again: commands unwind, run_command says so.
if _sigint is not None:
    signal.signal(signal.SIGINT, _sigint)


def main(argv=None):
    """Run the command line on ``argv`` and return the exit code; nothing escapes.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments after the program name; default ``sys.argv[1:]``.

    Returns
    -------
    int
        The exit code (the table in :mod:`dishsurf.cli.errors`).
    """
    try:
        from dishsurf.cli.errors import run_command

        # Building the click command takes a moment on a busy machine: Ctrl-C there
        # is one line too.
        command = typer.main.get_command(app)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130  # EXIT_INTERRUPTED (its module may not be imported yet)
    args = sys.argv[1:] if argv is None else list(argv)
    return run_command(command, args, prog_name="dishsurf")


def run():
    """Console-script entry point: every failure is one line on stderr and an exit code."""
    sys.exit(main())
