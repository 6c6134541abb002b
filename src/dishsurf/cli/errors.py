"""How the command line reports failures: one line, no traceback, a non-zero exit."""

from __future__ import annotations

import functools
import sys

import typer

from dishsurf.errors import FitError, InputError

__all__ = ["EXIT_FIT", "EXIT_INPUT", "friendly"]

EXIT_INPUT = 2  # the user's input or options (also click's usage errors)
EXIT_FIT = 3  # an estimate that failed or cannot be trusted


def friendly(command):
    """Turn dishsurf's errors raised by a command into ``error: ...`` and an exit code."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except InputError as exc:
            print(f"error: {exc}", file=sys.stderr)
            raise typer.Exit(EXIT_INPUT) from None
        except FitError as exc:
            print(f"error: {exc}", file=sys.stderr)
            raise typer.Exit(EXIT_FIT) from None
        except OSError as exc:
            # Writing an output file can fail too (no such folder, no permission).
            print(f"error: {exc.strerror or exc}: {exc.filename}", file=sys.stderr)
            raise typer.Exit(EXIT_INPUT) from None

    return wrapper
