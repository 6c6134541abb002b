"""Checks of option values at the door, in the option's own name and units, and the
options several commands share (one text, one default, one check each).

The library checks its arguments too, but in its own names and SI units
(``noise_m ... got -0.001``); a value typed as ``--noise-mm -1`` is refused here as
``Invalid value for '--noise-mm': got -1, expected a finite number > 0 (mm)``, a usage
error (exit 2), before any work is done.
"""

from __future__ import annotations

import math
from typing import Annotated

import typer

__all__ = [
    "CENTRE_UNCERTAINTY_MM",
    "ELEVATION_DEG",
    "EPOCH_TELESCOPE",
    "POSE_UNCERTAINTY_DEG",
    "in_range",
]

#: The reference epoch's search reach, shared by ``dishsurf targets`` and ``measure``.
POSE_UNCERTAINTY_DEG = Annotated[
    float,
    typer.Option(
        "--pose-uncertainty-deg",
        min=0.0,
        help="Largest camera pointing error the reference epoch's search covers, deg "
        "(default 0.2; 0 with --centre-uncertainty-mm 0: no search, designed images).",
    ),
]
CENTRE_UNCERTAINTY_MM = Annotated[
    float,
    typer.Option(
        "--centre-uncertainty-mm",
        min=0.0,
        help="Largest camera centre error the search covers, mm (default 10).",
    ),
]

#: The telescope of a command that reads epochs: the one they name unless given.
EPOCH_TELESCOPE = Annotated[
    str | None,
    typer.Option("--telescope", "-t", help="Preset or file; default: the epoch's."),
]


def _bound_text(low, high, low_open, high_open, unit):
    parts = []
    if low is not None:
        parts.append(f"{'>' if low_open else '>='} {low:g}")
    if high is not None:
        parts.append(f"{'<' if high_open else '<='} {high:g}")
    text = " and ".join(parts)
    if low is not None and high is not None and not (low_open or high_open):
        text = f"{low:g} to {high:g}"
    return f"a finite number {text}" + (f" ({unit})" if unit else "")


def in_range(*, unit, low=None, high=None, low_open=False, high_open=False):
    """A typer callback refusing values outside a range, NaN and infinities.

    Parameters
    ----------
    unit : str
        The option's unit as the user types it (``"mm"``, ``"deg"``), for the message.
    low, high : float, optional
        The bounds; None for none.
    low_open, high_open : bool, optional
        Whether the bound itself is refused.

    Returns
    -------
    callable
        ``callback(value)`` for ``typer.Option(callback=...)``: returns the value, or
        raises :class:`typer.BadParameter` (a usage error, exit 2). A list (a
        repeatable option) is checked item by item; None passes.

    Examples
    --------
    >>> check = in_range(unit="mm", low=0.0, low_open=True)
    >>> check(0.5)
    0.5
    >>> check(-1.0)
    Traceback (most recent call last):
    ...
    typer._click.exceptions.BadParameter: got -1, expected a finite number > 0 (mm)
    """
    expected = _bound_text(low, high, low_open, high_open, unit)

    def ok(v):
        return (
            math.isfinite(v)
            and (low is None or (v > low if low_open else v >= low))
            and (high is None or (v < high if high_open else v <= high))
        )

    def check(value):
        if value is None:
            return value
        for v in value if isinstance(value, list | tuple) else [value]:
            if not ok(float(v)):
                raise typer.BadParameter(f"got {v:g}, expected {expected}")
        return value

    return check


#: Elevations, deg: 0 (horizon) to 90 (zenith).
ELEVATION_DEG = in_range(unit="deg", low=0.0, high=90.0)
