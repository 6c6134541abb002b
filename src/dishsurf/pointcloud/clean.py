"""Checks and clean-up of measured points before any fit.

Readers keep every row they read, including non-finite ones, so that nothing is
dropped behind the user's back; :func:`drop_nonfinite` removes (or refuses)
those rows explicitly, and :func:`check_extent` catches the commonest unit
mistake, millimetres read as metres or the other way round, before it turns
into a nonsensical fit.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from dishsurf.errors import InputError

__all__ = ["check_extent", "drop_nonfinite", "unit_hint"]


def drop_nonfinite(
    points_m: ArrayLike, *, refuse: bool = False, source: str | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Remove the points that have a NaN or infinite coordinate.

    Parameters
    ----------
    points_m : array_like, shape (N, 3)
        Point coordinates (any length unit). Not modified.
    refuse : bool, optional
        Raise instead of dropping when any point is non-finite.
    source : str, optional
        The file the points came from, named at the start of a message.

    Returns
    -------
    finite : numpy.ndarray, shape (M, 3)
        A new float64 array of the finite points, in their original order.
    kept : numpy.ndarray, shape (N,)
        Boolean mask of the input rows that were kept.

    Raises
    ------
    InputError
        If `points_m` is not an (N, 3) array of real numbers, or if `refuse`
        is true and some point is non-finite (the message gives the first such
        row, counting from 0).

    Examples
    --------
    >>> finite, kept = drop_nonfinite([[0.0, 0.0, 1.0], [np.nan, 0.0, 0.0]])
    >>> finite.tolist(), kept.tolist()
    ([[0.0, 0.0, 1.0]], [True, False])
    """
    points = _as_points(points_m)
    kept = np.all(np.isfinite(points), axis=1)
    n_bad = int(kept.size - np.count_nonzero(kept))
    if refuse and n_bad:
        first = int(np.flatnonzero(~kept)[0])
        raise InputError(
            f"{_prefix(source)}{n_bad} of {kept.size} points have NaN or inf coordinates (first "
            f"at row {first}, counting from 0); fix the input or let them be dropped"
        )
    return points[kept], kept


def check_extent(
    points_m: ArrayLike,
    *,
    min_m: float = 0.3,
    max_m: float = 2000.0,
    accept_units: bool = False,
    source: str | None = None,
    units: str | None = None,
) -> None:
    """Check that the points span a plausible size for a reflector, in metres.

    The span is the largest side of the axis-aligned bounding box of the
    finite points. A span above `max_m` usually means millimetres were read as
    metres; one below `min_m` (30 cm: no reflector is smaller) the opposite.

    Parameters
    ----------
    points_m : array_like, shape (N, 3)
        Point coordinates in metres. Non-finite rows are ignored. Not modified.
    min_m : float, optional
        Smallest plausible span, in metres.
    max_m : float, optional
        Largest plausible span, in metres.
    accept_units : bool, optional
        Accept a span outside ``[min_m, max_m]`` (the points are what they are).
    source : str, optional
        The file the points came from, named at the start of a message.
    units : {"m", "mm"}, optional
        The unit the file was read in (``--units``), for the hint at the likely
        mistake.

    Raises
    ------
    InputError
        If the span is outside ``[min_m, max_m]`` (unless `accept_units`; a span
        of zero is refused always), if there is no finite point,
        if `points_m` is not an (N, 3) array of real numbers, or if the bounds
        are not ``0 < min_m < max_m``.
    """
    _check_bounds(min_m, max_m)
    points = _as_points(points_m)
    at = _prefix(source)
    if points.shape[0] == 0:
        raise InputError(f"{at}there are no points, expected at least one")
    finite = points[np.all(np.isfinite(points), axis=1)]
    if finite.shape[0] == 0:
        raise InputError(f"{at}none of the {points.shape[0]} points is finite, expected some")
    span = float(np.max(np.ptp(finite, axis=0)))
    if span == 0.0:
        raise InputError(
            f"{at}all {finite.shape[0]} finite points are at one position, expected a span of "
            f"at least {min_m:g} m"
        )
    if accept_units:
        return
    if span > max_m or span < min_m:
        small = span < min_m
        raise InputError(
            f"{at}the points span {span:.6g} m"
            + (f" with --units {units}" if units else "")
            + f", {'less' if small else 'more'} than any reflector "
            f"({min_m if small else max_m:g} m): {unit_hint(units, too_small=small)} "
            "(--accept-units to take them as they are)"
        )


def unit_hint(units, *, too_small):
    """The likely unit mistake behind a size too small or too large for a reflector.

    Parameters
    ----------
    units : {"m", "mm"} or None
        The unit the file was read in.
    too_small : bool
        Whether the size is below the plausible range (else above it).

    Returns
    -------
    str
        A short question naming the mistake, e.g. "were metres read as --units mm?".
    """
    if too_small:
        if units == "m":
            return "is the file in another unit than --units m (km?), or not a reflector?"
        return "were metres read as --units mm?"
    if units == "mm":
        return "is the file in another unit than --units mm (um?)"
    return "were millimetres read as metres? (use --units mm)"


def _prefix(source: str | None) -> str:
    """'FILE: ' for a message, or nothing."""
    return "" if source is None else f"{source}: "


def _as_points(points_m: ArrayLike) -> np.ndarray:
    """`points_m` as an (N, 3) float64 array (a view where possible), or an InputError."""
    try:
        points = np.asarray(points_m)
    except ValueError as exc:  # ragged nested lists
        raise InputError(f"points must be an (N, 3) array of numbers: {exc}") from exc
    if points.ndim != 2 or points.shape[1] != 3 or points.dtype.kind not in "iuf":
        raise InputError(
            f"points must be an (N, 3) array of real numbers, got shape {points.shape} "
            f"of dtype {points.dtype}"
        )
    return points.astype(np.float64, copy=False)


def _check_bounds(min_m: float, max_m: float) -> None:
    """Refuse extent bounds that are not 0 < min_m < max_m (finite)."""
    if not (np.isfinite(min_m) and np.isfinite(max_m) and 0.0 < min_m < max_m):
        raise InputError(f"extent bounds must satisfy 0 < min_m < max_m, got {min_m} and {max_m}")
