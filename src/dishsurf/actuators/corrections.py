"""Per-actuator correction tables: strokes, new positions within the limits, CSV files.

An actuator's id is ``B<boundary>-<index>``: the ring boundary it sits on (0 = the
innermost) and its place in azimuth order along that boundary, e.g. ``B04-017``;
a layout given as tables keeps the observatory's own ids (its ``ring`` column is
-1: it has no ring boundaries).
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dishsurf.errors import InputError
from dishsurf.geometry.layout import actuator_ids

__all__ = [
    "StrokeTable",
    "actuator_ids",
    "stroke_csv_text",
    "stroke_for_deviation",
    "stroke_table",
    "write_stroke_csv",
]

# |a . n| below this (axis ~89.94 deg from the normal): the axis cannot move the surface.
_MIN_AXIS_FACTOR = 1e-3

# sigma_mm is the deviation's (what a reference map's reader takes it for);
# stroke_sigma_mm the stroke's, |a . n| times larger where axes leave the normals.
CSV_COLUMNS = (
    "id",
    "ring",
    "azimuth_deg",
    "radius_m",
    "deviation_mm",
    "sigma_mm",
    "stroke_mm",
    "stroke_sigma_mm",
    "position_mm",
    "flags",
)


@dataclass(frozen=True)
class StrokeTable:
    """One row per actuator.

    Attributes
    ----------
    ids : tuple of str
        ``B<boundary:02d>-<index:03d>``.
    ring : (A,) int ndarray
        Ring boundary the actuator sits on (0 = innermost).
    azimuth_deg, radius_m : (A,) ndarray
    deviation_mm : (A,) ndarray
        The normal deviation the solve saw at the actuator, the one its stroke
        cancels: ``-stroke * (a . n)`` (``-stroke`` for axes along the normals).
    sigma_mm : (A,) ndarray
        Standard deviation of the stroke (NaN when not propagated); the CSV's
        ``stroke_sigma_mm`` (its ``sigma_mm`` is :attr:`deviation_sigma_mm`).
    stroke_mm : (A,) ndarray
    position_mm : (A,) ndarray
        Current position plus the stroke, clipped to the limits.
    flags : tuple of str
        ``""`` or ``"clipped"``, ``"undetermined"`` joined by ``;``.
    axis_factor : (A,) ndarray, optional
        ``a . n`` at each actuator (the deviation per unit stroke, negated); None:
        the axes lie along the normals (1).
    """

    ids: tuple
    ring: np.ndarray
    azimuth_deg: np.ndarray
    radius_m: np.ndarray
    deviation_mm: np.ndarray
    sigma_mm: np.ndarray
    stroke_mm: np.ndarray
    position_mm: np.ndarray
    flags: tuple
    axis_factor: np.ndarray | None = None

    def __len__(self):
        return len(self.ids)

    @property
    def deviation_sigma_mm(self):
        """Standard deviation of the deviation the stroke cancels: the stroke's times
        ``|a . n|`` (the CSV's ``sigma_mm``)."""
        if self.axis_factor is None:
            return np.asarray(self.sigma_mm, dtype=float)
        return np.asarray(self.sigma_mm, dtype=float) * np.abs(self.axis_factor)

    def rows(self):
        """The table as a list of dicts keyed by the CSV column names."""
        dev_sigma = self.deviation_sigma_mm
        return [
            {
                "id": self.ids[i],
                "ring": int(self.ring[i]),
                "azimuth_deg": float(self.azimuth_deg[i]),
                "radius_m": float(self.radius_m[i]),
                "deviation_mm": float(self.deviation_mm[i]),
                "sigma_mm": float(dev_sigma[i]),
                "stroke_mm": float(self.stroke_mm[i]),
                "stroke_sigma_mm": float(self.sigma_mm[i]),
                "position_mm": float(self.position_mm[i]),
                "flags": self.flags[i],
            }
            for i in range(len(self))
        ]


def stroke_table(layout, solution, *, actuators_now_m=None, limits_m):
    """Tabulate a stroke solution per actuator.

    Parameters
    ----------
    layout : dishsurf.geometry.layout.PanelLayout
        The layout the solution was computed for.
    solution : dishsurf.actuators.panels.StrokeSolution
        From :func:`~dishsurf.actuators.panels.solve_strokes`.
    actuators_now_m : (A,) array_like, optional
        Current actuator positions, m; zero (mid-range) by default.
    limits_m : tuple of (float or (A,) array_like)
        ``(low, high)`` limits of the actuator *positions*, m.

    Returns
    -------
    StrokeTable
        ``position = clip(now + stroke, low, high)``; ``"clipped"`` when the solve
        limited the stroke or the position had to be clipped here.
    """
    act = layout.actuators
    n_act = len(act)
    s = np.asarray(solution.strokes_m, dtype=float)
    if s.shape != (n_act,):
        raise InputError(f"the solution has {s.shape[0]} strokes, the layout {n_act} actuators")
    now = np.zeros(n_act) if actuators_now_m is None else np.asarray(actuators_now_m, dtype=float)
    if now.shape != (n_act,) or not np.all(np.isfinite(now)):
        raise InputError(f"actuators_now_m must hold {n_act} finite positions")
    lo, hi = (np.broadcast_to(np.asarray(x, dtype=float), (n_act,)) for x in limits_m)
    if not np.all(lo < hi):
        raise InputError("position limits must be (low, high) with low < high")
    target = now + s
    position = np.clip(target, lo, hi)
    clipped = np.asarray(solution.clipped, dtype=bool) | (position != target)
    undetermined = ~np.asarray(solution.determined, dtype=bool)
    flags = tuple(
        ";".join(name for name, on in (("clipped", c), ("undetermined", u)) if on)
        for c, u in zip(clipped, undetermined, strict=True)
    )
    return StrokeTable(
        ids=actuator_ids(layout),
        ring=np.asarray(act.boundary, dtype=int),
        azimuth_deg=np.degrees(act.azimuth_rad),
        radius_m=np.asarray(act.radius_m, dtype=float),
        deviation_mm=-s * solution.axis_factor * 1e3,
        sigma_mm=np.asarray(solution.sigma_m, dtype=float) * 1e3,
        stroke_mm=s * 1e3,
        position_mm=position * 1e3,
        flags=flags,
        axis_factor=np.broadcast_to(np.asarray(solution.axis_factor, dtype=float), (n_act,)),
    )


def stroke_for_deviation(dn_m, axis, normal):
    """Stroke along an axis that cancels a normal deviation: ``-dn / (a . n)``.

    Parameters
    ----------
    dn_m : array_like
        Normal deviation (> 0 toward the focus), m.
    axis : array_like, shape (..., 3)
        Actuator axis (normalised here).
    normal : array_like, shape (..., 3)
        Surface unit normal toward the focus (normalised here).

    Returns
    -------
    ndarray, m
        Broadcast over the leading dimensions.

    Examples
    --------
    >>> float(stroke_for_deviation(0.001, [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]))
    -0.001
    """
    a = np.asarray(axis, dtype=float)
    n = np.asarray(normal, dtype=float)
    if a.shape[-1:] != (3,) or n.shape[-1:] != (3,):
        raise InputError("axis and normal must be 3-vectors (shape (..., 3))")
    la = np.linalg.norm(a, axis=-1)
    ln = np.linalg.norm(n, axis=-1)
    if not (np.all(la > 0) and np.all(ln > 0)):
        raise InputError("axis and normal must be non-zero vectors")
    factor = np.einsum("...k,...k->...", a, n) / (la * ln)
    if np.any(np.abs(factor) < _MIN_AXIS_FACTOR):
        raise InputError(
            "an actuator axis lies (nearly) in the surface: a . n is near zero, "
            "so no stroke along it moves the surface"
        )
    return -np.asarray(dn_m, dtype=float) / factor


def _cell(value):
    """A float at full precision: the shortest repr that round-trips (``nan`` if unknown)."""
    v = float(value)
    return repr(v) if np.isfinite(v) else "nan"


def stroke_csv_text(table, *, header=None, extra=None):
    """A stroke table as CSV text, one row per actuator.

    Parameters
    ----------
    table : StrokeTable
        From :func:`stroke_table`.
    header : dict, optional
        ``# key=value`` lines before the column names (None values are left out),
        e.g. ``elevation_deg``, ``time_utc`` and ``source``: with them the file reads
        back as a reference map (:func:`dishsurf.io.actuator_maps.read_actuator_values`).
    extra : dict, optional
        ``{column name: (A,) values}``: columns after ``flags`` (readers find columns
        by name).

    Returns
    -------
    str
        Columns ``id, ring, azimuth_deg, radius_m, deviation_mm, sigma_mm,
        stroke_mm, stroke_sigma_mm, position_mm, flags`` (then ``extra``): ``sigma_mm``
        is the deviation's, ``stroke_sigma_mm`` the stroke's (``|a . n|`` apart where
        the axes leave the normals); every number at full precision, ``nan`` for an
        unknown sigma.
    """
    extra = {
        k: np.broadcast_to(np.asarray(v, float), (len(table),)) for k, v in (extra or {}).items()
    }
    buf = io.StringIO()
    for key, value in (header or {}).items():
        if value is not None:
            if "\n" in str(value) or "=" in str(key):
                raise InputError(f"header {key!r}: a key without '=' and a one-line value")
            buf.write(f"# {key}={value}\n")
    out = csv.writer(buf, lineterminator="\n")
    out.writerow(CSV_COLUMNS + tuple(extra))
    for i, row in enumerate(table.rows()):
        out.writerow(
            [
                row["id"],
                row["ring"],
                _cell(row["azimuth_deg"]),
                _cell(row["radius_m"]),
                _cell(row["deviation_mm"]),
                _cell(row["sigma_mm"]),
                _cell(row["stroke_mm"]),
                _cell(row["stroke_sigma_mm"]),
                _cell(row["position_mm"]),
                row["flags"],
                *(_cell(v[i]) for v in extra.values()),
            ]
        )
    return buf.getvalue()


def write_stroke_csv(path, table, *, header=None, extra=None):
    """Write :func:`stroke_csv_text` to ``path`` (a plain write: for a file that must
    appear whole, write the text through :func:`dishsurf.io.atomic.write_text`).

    Parameters
    ----------
    path : str or os.PathLike
        File to write.
    table : StrokeTable
        From :func:`stroke_table`.
    header, extra : dict, optional
        As in :func:`stroke_csv_text`.

    Returns
    -------
    pathlib.Path
    """
    path = Path(path)
    path.write_text(stroke_csv_text(table, header=header, extra=extra), encoding="utf-8")
    return path
