"""The ``dishsurf`` command line: a few lines over the library per command."""

# The imports below come after the BLAS setting and the Ctrl-C handler of the loading.
# ruff: noqa: E402

from __future__ import annotations

import os
import signal
import sys
from typing import Annotated

# One BLAS thread unless the user asks for more, set before numpy loads OpenBLAS. The
# command line's matrices are small (a qtt epoch: a 704 x 704 Cholesky factor, SVDs of
# 704 x 34): a second thread gains nothing on them, and on a 2-core machine whose
# other core is busy, OpenBLAS's first threaded call stalled `dishsurf measure` for
# 0.1-1.0 s (measured: first Cholesky of 704 x 704 0.13-1.0 s with 2 threads, 0.01 s
# with 1). The library itself leaves the setting alone.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def _interrupted_while_loading(signum, frame):
    # Ctrl-C during the imports below (1-2 s): one line, no traceback, nothing to undo.
    os.write(2, b"interrupted\n")
    os._exit(130)


try:
    _sigint = signal.signal(signal.SIGINT, _interrupted_while_loading)
except ValueError:  # imported outside the main thread: signals are not ours to set
    _sigint = None

import typer

from dishsurf.cli import design, simulate, telescope
from dishsurf.cli.checks import ELEVATION_DEG
from dishsurf.cli.demo import demo_fit
from dishsurf.cli.fit import fit_command
from dishsurf.cli.measure import measure_command
from dishsurf.cli.targets import targets_command

# From here Ctrl-C is a KeyboardInterrupt again: commands unwind, run_command says so.
if _sigint is not None:
    signal.signal(signal.SIGINT, _sigint)

__all__ = ["app", "main", "run"]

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
    from dishsurf.cli.errors import run_command

    args = sys.argv[1:] if argv is None else list(argv)
    return run_command(typer.main.get_command(app), args, prog_name="dishsurf")


def run():
    """Console-script entry point: every failure is one line on stderr and an exit code."""
    sys.exit(main())
