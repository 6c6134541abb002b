"""Per-actuator input files: the reference map (absolute state) and current positions.

Both are CSV with a header: ``id`` and one value column (``deviation_mm`` for a
reference map, ``position_mm`` for positions), ids as in ``actuators.csv``
(``B<boundary>-<index>``). The value column may instead be named with ``_um`` or
``_m`` (``position_um``): the unit in the name is the unit of the values. Comment
lines ``# key=value`` carry metadata; a reference map should give ``elevation_deg``
and ``time_utc`` of its measurement. A metadata key that ends in a unit
(``elevation_deg``) holds a number, which may repeat that unit (``50 deg``).

Files in UTF-8 (with or without a byte-order mark) or Latin-1, with LF or CRLF line
ends, are read alike. Everything wrong with a file raises
:class:`~dishsurf.errors.InputError` with one line naming the file, the line and
what was expected:

* a value that is not a finite number, an unknown or repeated actuator id, an
  actuator without a value;
* a value implausible for the column's unit (more than :data:`PLAUSIBLE_MM`:
  micrometres written as millimetres; or every value, not all zero, below 1 um:
  metres written as millimetres), unless ``accept_units``;
* a position beyond the actuators' travel (when the caller gives ``travel_mm``),
  unless ``accept_units``.

Examples
--------
>>> import tempfile, pathlib
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> _ = (d / "now.csv").write_text("# elevation_deg=50 deg\\nid,position_mm\\nA,0.5\\nB,-1.25\\n")
>>> values_m, meta = read_actuator_values(d / "now.csv", ["A", "B"], column="position_mm")
>>> values_m.tolist(), meta["elevation_deg"]
([0.0005, -0.00125], '50')
"""

from __future__ import annotations

import csv
import math
import re
import warnings
from datetime import datetime
from pathlib import Path

import numpy as np

from dishsurf.errors import DishsurfWarning, InputError

__all__ = ["PLAUSIBLE_MM", "read_actuator_values"]

# No reflector actuator moves, and no reflector surface is off, by more than this:
# larger values are micrometres written as millimetres (QTT's travel is +-15 mm).
PLAUSIBLE_MM = 100.0
# Every value smaller than this (but not all zero) is below any actuator's
# resolution or any surface measurement's precision: metres written as mm.
_TINY_MM = 1e-3

# Unit suffix of a column name -> factor to metres.
_COLUMN_UNITS = {"mm": 1e-3, "um": 1e-6, "m": 1.0}
# Unit suffixes of metadata keys and the words a value may carry for each.
_META_UNITS = {
    "deg": ("deg", "degree", "degrees", "°"),
    "mm": ("mm",),
    "um": ("um", "µm", "μm"),
    "m": ("m",),
    "s": ("s",),
    "k": ("k",),
    "c": ("c", "°c"),
    "hpa": ("hpa",),
}
# Ranges of metadata values that have one, by key.
_META_RANGES = {"elevation_deg": (0.0, 90.0)}


def read_actuator_values(path, ids, *, column, travel_mm=None, accept_units=False):
    """Read one value per actuator (mm in the file, m returned) and the file's metadata.

    Parameters
    ----------
    path : str or Path
        The CSV file.
    ids : sequence of str
        Every actuator id of the telescope, in order.
    column : str
        The value column, e.g. ``"deviation_mm"``; ``"deviation_um"`` and
        ``"deviation_m"`` are read too (one of them, not two).
    travel_mm : (float, float), optional
        The actuators' travel ``(stroke_min_mm, stroke_max_mm)`` (the telescope's
        ``[actuators]``): a value outside it is refused. For positions; leave it out
        for a reference map (a surface may be off by more than the actuators move).
    accept_units : bool, optional
        Accept values that look like a unit mistake or lie beyond the travel (a
        :class:`~dishsurf.errors.DishsurfWarning` says how many).

    Returns
    -------
    values_m : (A,) ndarray
        In the order of ``ids``.
    meta : dict
        ``key: value`` strings from ``# key=value`` comment lines; a number with a
        unit word has the word removed (``"50 deg"`` -> ``"50"``).

    Raises
    ------
    InputError
        For anything wrong with the file (see the module docstring).
    """
    p = Path(path)
    name = p.name
    lines = _read_lines(p)
    base, _, unit = column.rpartition("_")
    if not base or unit not in _COLUMN_UNITS:
        raise InputError(f"column must be a name ending in _mm, _um or _m, got {column!r}")
    meta, header, header_line, rows = _split(name, lines)
    id_col, value_col, value_name = _header(name, header, header_line, base)
    to_m = _COLUMN_UNITS[value_name.rpartition("_")[2]]
    index = {k: i for i, k in enumerate(ids)}
    values = np.full(len(ids), np.nan)
    first_line = np.zeros(len(ids), dtype=int)
    for number, fields in rows:
        if len(fields) != len(header):
            hint = (
                "; dishsurf expects a '.' decimal point"
                if len(fields) > len(header) and any(re.fullmatch(r"-?\d+", f) for f in fields)
                else ""
            )
            raise InputError(
                f"{name} line {number}: {len(fields)} fields, expected {len(header)} like the "
                f"header on line {header_line}{hint}"
            )
        actuator = fields[id_col]
        if actuator not in index:
            raise InputError(
                f"{name} line {number}: unknown actuator id {actuator!r}, expected one of the "
                f"telescope's ({_examples(ids)})"
            )
        k = index[actuator]
        if first_line[k]:
            raise InputError(
                f"{name} line {number}: actuator {actuator} again (first on line "
                f"{first_line[k]}), expected each actuator once"
            )
        first_line[k] = number
        values[k] = _number(name, number, value_name, fields[value_col])
    missing = np.flatnonzero(first_line == 0)
    if missing.size:
        raise InputError(
            f"{name}: {missing.size} of {len(ids)} actuators have no {value_name} (the first is "
            f"{ids[missing[0]]}), expected one row per actuator"
        )
    values_mm = values * (to_m / 1e-3)
    _check_plausible(name, values_mm, first_line, ids, value_name, travel_mm, accept_units)
    return values * to_m, meta


def _read_lines(p):
    """The file's lines: UTF-8 (BOM or not) or else Latin-1; LF, CRLF or CR."""
    if not p.is_file():
        raise InputError(f"no such file: {p}" if not p.exists() else f"{p} is not a file")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read {p}: {exc.strerror or exc}") from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        # Spreadsheets on Windows write Latin-1 ("°" in a comment); ids are ASCII.
        text = data.decode("latin-1")
    # Not str.splitlines: it also splits on \x85 and friends, which Latin-1 may hold,
    # and the line numbers must match an editor's.
    return text.replace("\r\n", "\n").replace("\r", "\n").split("\n")


def _split(name, lines):
    """Metadata, the header fields, its line number and the data rows (number, fields)."""
    meta, meta_line, header, header_line, rows = {}, {}, None, None, []
    for number, line in enumerate(lines, start=1):
        text = line.strip()
        if not text:
            continue
        if text.startswith("#"):
            key, eq, value = text[1:].partition("=")
            key = key.strip()
            if not eq or not key:
                continue  # a free comment
            parsed = _meta_value(name, number, key, value.strip())
            if key in meta_line and meta[key] != parsed:
                raise InputError(
                    f"{name} line {number}: {key} again, with another value (first on line "
                    f"{meta_line[key]}), expected each metadata key once"
                )
            meta_line.setdefault(key, number)
            meta[key] = parsed
            continue
        if "\x00" in line:
            raise InputError(
                f"{name} line {number}: a NUL byte, expected text (is this a CSV file?)"
            )
        try:
            fields = [f.strip() for f in next(csv.reader([line]))]
        except csv.Error as exc:
            raise InputError(f"{name} line {number}: not CSV ({exc}), expected fields") from None
        if header is None:
            header, header_line = fields, number
        else:
            rows.append((number, fields))
    if header is None:
        raise InputError(f"{name}: no header line, expected one with 'id' and a value column")
    return meta, header, header_line, rows


def _header(name, header, header_line, base):
    """Columns of the id and of the value, and the value column's name."""
    for i, h in enumerate(header):
        if h in header[:i]:
            raise InputError(
                f"{name} line {header_line}: column {h!r} twice in the header, expected once"
            )
    values = [
        h for h in header if h.rpartition("_")[0] == base and h.rpartition("_")[2] in _COLUMN_UNITS
    ]
    if "id" not in header or len(values) != 1:
        found = ", ".join(map(repr, header))
        problem = "two value columns" if len(values) > 1 else f"the header is {found}"
        raise InputError(
            f"{name} line {header_line}: {problem}, expected 'id' and one of '{base}_mm', "
            f"'{base}_um' or '{base}_m'"
        )
    return header.index("id"), header.index(values[0]), values[0]


def _number(name, number, what, text):
    """A finite float from a field, or an InputError naming the line."""
    value = _float(text)
    if value is None:
        shown = f"is {text!r}" if text else "is empty"
        hint = "; dishsurf expects a '.' decimal point" if "," in text else ""
        raise InputError(f"{name} line {number}: {what} {shown}, expected a number{hint}")
    if not math.isfinite(value):
        raise InputError(f"{name} line {number}: {what} is {text!r}, expected a finite number")
    return value


def _float(text):
    """``text`` as a float, or None (ASCII digits only; no ``1_000``)."""
    if not text.isascii() or "_" in text:
        return None
    try:
        return float(text)
    except ValueError:
        return None


def _meta_value(name, number, key, value):
    """A metadata value, checked where its key says what it is."""
    unit = key.rpartition("_")[2].lower() if "_" in key else ""
    if key == "time_utc":
        try:
            datetime.fromisoformat(value)
        except ValueError:
            raise InputError(
                f"{name} line {number}: time_utc is {value!r}, expected an ISO 8601 time such "
                f"as 2026-12-01T03:00:00Z"
            ) from None
        return value
    if unit not in _META_UNITS:
        return value
    words = _META_UNITS[unit]
    text = value
    match = re.fullmatch(r"(\S+?)\s*([^\d\s.+-]\S*)", value)
    if _float(value) is None and match and _float(match.group(1)) is not None:
        if match.group(2).lower() not in words:
            raise InputError(
                f"{name} line {number}: {key} is {value!r}, expected a number in {unit} "
                f"(the key's unit)"
            )
        text = match.group(1)
    number_value = _float(text)
    if number_value is None or not math.isfinite(number_value):
        raise InputError(
            f"{name} line {number}: {key} is {value!r}, expected a finite number in {unit}"
        )
    lo, hi = _META_RANGES.get(key, (-math.inf, math.inf))
    if not lo <= number_value <= hi:
        raise InputError(
            f"{name} line {number}: {key} is {value!r}, expected {lo:g} to {hi:g} {unit}"
        )
    return text


def _check_plausible(name, values_mm, lines, ids, what, travel_mm, accept_units):
    """Refuse unit mistakes and positions beyond the travel (or warn, if accepted)."""
    unit = what.rpartition("_")[2]
    shown = 1e-3 * {"mm": 1e3, "um": 1e6, "m": 1.0}[unit]  # mm -> the column's unit
    if not values_mm.size:
        return
    problems = []
    big = np.abs(values_mm)
    k = int(np.argmax(big))
    if big[k] > PLAUSIBLE_MM:
        problems.append(
            f"{name} line {lines[k]}: {what} of {ids[k]} is {values_mm[k] * shown:g} {unit}, "
            f"more than any actuator moves ({PLAUSIBLE_MM:g} mm); were the values in um? "
            f"(then name the column {what.rpartition('_')[0]}_um)"
        )
    elif 0 < big[k] < _TINY_MM:
        problems.append(
            f"{name}: every {what} is below {_TINY_MM * shown:g} {unit} (largest "
            f"{values_mm[k] * shown:g} {unit} on line {lines[k]}), less than any actuator "
            f"resolves; were the values in m? (then name the column "
            f"{what.rpartition('_')[0]}_m)"
        )
    if travel_mm is not None:
        lo, hi = travel_mm
        out = np.flatnonzero((values_mm < lo) | (values_mm > hi))
        if out.size:
            j = int(out[0])
            problems.append(
                f"{name} line {lines[j]}: {what} of {ids[j]} is {values_mm[j] * shown:g} {unit}, "
                f"beyond the actuators' travel of {lo:g} to {hi:g} mm ({out.size} of "
                f"{len(ids)} actuators are)"
            )
    if not problems:
        return
    if not accept_units:
        raise InputError(problems[0] + "; accept them with --accept-units")
    warnings.warn(f"accepted as given: {problems[0]}", DishsurfWarning, stacklevel=3)


def _examples(ids):
    """The first and last ids, for a message."""
    ids = list(ids)
    if not ids:
        return "none"
    return f"{ids[0]} to {ids[-1]}" if len(ids) > 1 else ids[0]
