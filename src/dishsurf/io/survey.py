"""Survey files: surveyed target and reference positions in the instrument's frame.

A laser tracker or total station writes one row per point::

    # unit: mm
    id,x,y,z,sigma
    L01T01,8649.98,0.12,515.33,0.05
    U01ALR1,...

- one header comment ``# unit: m`` or ``# unit: mm`` (the only units accepted; every
  length column, ``sigma`` included, is in it), before the column names;
- columns ``id,x,y,z,sigma`` in that order; ``sigma`` is the 1-sigma isotropic
  uncertainty of the point (instrument noise and target-centre eccentricity);
- points in the instrument's own frame: :mod:`dishsurf.surface.datum` realises the
  dish frame from them.

Other ``#`` lines are comments. Ids must be known to the telescope (its targets and
references), unique, and the numbers finite with ``sigma > 0``.

Examples
--------
>>> import tempfile, pathlib
>>> rows = ["# unit: mm", "id,x,y,z,sigma"] + [f"P{i},{i}000,0,0,0.1" for i in range(7)]
>>> path = pathlib.Path(tempfile.mkdtemp()) / "survey.csv"
>>> _ = path.write_text("\\n".join(rows) + "\\n")
>>> s = read_survey(path, known_ids=[f"P{i}" for i in range(9)])
>>> len(s), s.xyz_m[3].tolist(), float(s.sigma_m[0])
(7, [3.0, 0.0, 0.0], 0.0001)
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dishsurf.errors import InputError
from dishsurf.io.atomic import write_text

__all__ = ["MIN_SURVEY_POINTS", "SURVEY_UNITS", "Survey", "read_survey", "write_survey"]

# Metres per unit of the accepted units.
SURVEY_UNITS = {"m": 1.0, "mm": 1e-3}

# The datum fits six parameters to the surveyed dish targets (axis tilt 2, vertex 3,
# focal length 1) and needs at least one more point to have a residual to check.
MIN_SURVEY_POINTS = 7

_COLUMNS = ["id", "x", "y", "z", "sigma"]

# How many unknown ids a refusal names.
_NAMED = 3


@dataclass(frozen=True)
class Survey:
    """Surveyed points in the instrument's frame.

    Attributes
    ----------
    ids : tuple of str
    xyz_m : (N, 3) ndarray
        Positions, instrument frame, m.
    sigma_m : (N,) ndarray
        Isotropic 1-sigma per point, m.
    source : str
        Where the points came from (a path), for messages.
    """

    ids: tuple
    xyz_m: np.ndarray
    sigma_m: np.ndarray
    source: str = "<survey>"

    def __len__(self):
        return len(self.ids)

    def index(self, ids):
        """Rows of the given ids (each must be surveyed).

        Parameters
        ----------
        ids : sequence of str
            Ids to look up.

        Returns
        -------
        (K,) int ndarray
        """
        row = {k: i for i, k in enumerate(self.ids)}
        missing = [k for k in ids if k not in row]
        if missing:
            raise InputError(
                f"{self.source}: {_first(missing)} not surveyed; expected ids of the survey"
            )
        return np.array([row[k] for k in ids], dtype=int)


def _first(ids):
    """The first few ids of a list, for a one-line message."""
    more = f" and {len(ids) - _NAMED} more" if len(ids) > _NAMED else ""
    return ", ".join(repr(k) for k in ids[:_NAMED]) + more


def _unit(line, source):
    """Metres per unit from a ``# unit: X`` comment, or None if the line is another."""
    body = line.lstrip("#").strip()
    key, sep, value = body.partition(":")
    if not sep or key.strip().lower() != "unit":
        return None
    unit = value.strip()
    if unit not in SURVEY_UNITS:
        raise InputError(
            f"{source}: unit {unit!r} is not accepted; expected '# unit: m' or '# unit: mm'"
        )
    return SURVEY_UNITS[unit]


def _split(path, source):
    """The unit (m per unit) and the data rows of a survey file."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{source}: cannot read the survey ({exc.__class__.__name__})") from None
    scale, rows = None, []
    for line in text.splitlines():
        if not line.strip():
            continue
        if line.lstrip().startswith("#"):
            found = _unit(line, source)
            if found is not None and rows:
                raise InputError(f"{source}: the '# unit:' line must come before the data")
            scale = found if found is not None else scale
            continue
        rows.append(line)
    if scale is None:
        raise InputError(f"{source}: no unit given; expected a '# unit: m' or '# unit: mm' line")
    return scale, rows


def read_survey(path, *, known_ids, min_points=MIN_SURVEY_POINTS):
    """Read a survey file (see the module docstring).

    Parameters
    ----------
    path : str or Path
        The survey file.
    known_ids : iterable of str or None
        Every id the telescope knows (targets and references); None accepts any id
        (a scanner's own target labels).
    min_points : int
        The fewest points accepted (the datum's :data:`MIN_SURVEY_POINTS` by default).

    Returns
    -------
    Survey

    Raises
    ------
    InputError
        Missing or unknown unit, wrong columns, unknown or duplicate ids, a value that
        is not a finite number, ``sigma <= 0``, or fewer than
        :data:`MIN_SURVEY_POINTS` points.
    """
    source = str(path)
    scale, lines = _split(path, source)
    table = list(csv.reader(lines))
    if not table or [c.strip().lower() for c in table[0]] != _COLUMNS:
        got = ",".join(table[0]) if table else "nothing"
        raise InputError(f"{source}: columns {got!r}; expected 'id,x,y,z,sigma'")
    ids, values = [], []
    for n, row in enumerate(table[1:], start=2):
        if len(row) != len(_COLUMNS):
            raise InputError(f"{source}: data row {n - 1} has {len(row)} fields; expected 5")
        try:
            vals = [float(v) for v in row[1:]]
        except ValueError:
            raise InputError(
                f"{source}: point {row[0]!r}: expected numbers in x,y,z,sigma"
            ) from None
        if not all(math.isfinite(v) for v in vals):
            raise InputError(f"{source}: point {row[0]!r} has a NaN or infinite value")
        if vals[3] <= 0:
            raise InputError(f"{source}: point {row[0]!r} has sigma {vals[3]:g}; expected > 0")
        ids.append(row[0].strip())
        values.append(vals)
    seen, dup = set(), []
    for k in ids:
        if k in seen and k not in dup:
            dup.append(k)
        seen.add(k)
    if dup:
        raise InputError(f"{source}: duplicate ids {_first(dup)}; expected each point once")
    known = set(ids if known_ids is None else known_ids)
    unknown = [k for k in ids if k not in known]
    if unknown:
        raise InputError(
            f"{source}: unknown ids {_first(unknown)}; expected the telescope's target "
            "and reference ids"
        )
    if len(ids) < min_points:
        why = (
            " (the datum fits 6 paraboloid parameters and needs one more to check them)"
            if min_points == MIN_SURVEY_POINTS
            else ""
        )
        raise InputError(f"{source}: {len(ids)} points; expected at least {min_points}{why}")
    v = np.array(values, dtype=float) * scale
    return Survey(tuple(ids), v[:, :3], v[:, 3], source)


def write_survey(path, survey, *, unit="mm"):
    """Write a survey file that :func:`read_survey` reads back (atomically).

    Parameters
    ----------
    path : str or Path
        Where to write (replaced atomically).
    survey : Survey
        The points, instrument frame.
    unit : {"m", "mm"}
        Unit of every length column; values are written in full (shortest repr),
        so reading back gives the same floats to a rounding of the unit change.
    """
    if unit not in SURVEY_UNITS:
        raise InputError(f"unit {unit!r}: expected 'm' or 'mm'")
    k = 1.0 / SURVEY_UNITS[unit]
    lines = [f"# unit: {unit}", ",".join(_COLUMNS)]
    for i, (x, y, z), s in zip(survey.ids, survey.xyz_m * k, survey.sigma_m * k, strict=True):
        lines.append(f"{i},{float(x)!r},{float(y)!r},{float(z)!r},{float(s)!r}")
    write_text(path, "\n".join(lines) + "\n")
