"""Checks of values at the public boundary, with one-line messages.

Each returns the value in the type the code works in, or raises
:class:`~dishsurf.errors.InputError` naming the value and what was expected.
"""

from __future__ import annotations

import math

import numpy as np

from dishsurf.errors import InputError

__all__ = [
    "finite",
    "finite_float",
    "positive",
    "positive_float",
    "positive_int",
    "surface_points",
    "vector3",
]


def positive_float(value, name):
    """``value`` as a float > 0 and finite.

    Examples
    --------
    >>> positive_float("2.5", "focal_length_m")
    2.5
    """
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} = {value!r}: expected a positive number") from None
    if not (math.isfinite(x) and x > 0.0):
        raise InputError(f"{name} = {value!r}: expected a positive finite number")
    return x


def finite_float(value, name):
    """``value`` as a finite float."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} = {value!r}: expected a finite number") from None
    if not math.isfinite(x):
        raise InputError(f"{name} = {value!r}: expected a finite number")
    return x


def positive_int(value, name):
    """``value`` as an int >= 1 (an integer-valued float is accepted, a bool is not)."""
    if isinstance(value, bool):
        raise InputError(f"{name} = {value!r}: expected a positive integer")
    try:
        ok = float(value) == int(value)
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok or int(value) <= 0:
        raise InputError(f"{name} = {value!r}: expected a positive integer")
    return int(value)


def vector3(value, name):
    """``value`` as a (3,) float array of finite numbers."""
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected 3 finite numbers, got {value!r}") from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise InputError(f"{name}: expected 3 finite numbers, got {value!r}")
    return v


# Name-first checks, worded "<name> must be ...": the simulation and modal code's
# messages, where the name is a field of a spec or a dataclass.


def finite(name, value):
    """``value`` as a finite float (``name`` in the message)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise InputError(f"{name} must be finite, got {value!r}")
    return v


def positive(name, value):
    """``value`` as a finite float > 0 (``name`` in the message)."""
    v = finite(name, value)
    if not v > 0:
        raise InputError(f"{name} must be positive and finite, got {value!r}")
    return v


def surface_points(xyz_m):
    """``xyz_m`` as an (N, 3) array of finite floats."""
    pts = np.asarray(xyz_m, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"surface points must have shape (N, 3), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise InputError("surface points must be finite")
    return pts
