"""Read measured points from instrument files into a :class:`PointSet` in metres.

Four kinds of file are understood:

* delimited text tables of x, y, z (``.csv``, ``.txt``, ``.xyz``, ``.asc``,
  ``.dat``), read by :func:`read_table`;
* NumPy ``.npy`` arrays, read by :func:`read_npy`;
* Leica PTX laser-scanner exports, read by :func:`read_ptx`;
* total-station polar observations (horizontal angle, vertical angle, slope
  distance) in a delimited text table, read by :func:`read_total_station`.

:func:`read_points` picks one of them from the file extension or an explicit
format. Every reader returns coordinates in metres, whatever the file used, and
raises :class:`~dishsurf.errors.InputError` with a one-line message naming the
file and, where there is one, the 1-based line number, for anything wrong with
the file or the options. Non-finite coordinates are kept as they are: removing
them is a separate, explicit step (:func:`dishsurf.pointcloud.drop_nonfinite`).
"""

from __future__ import annotations

import math
import os
import re
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from numbers import Integral
from pathlib import Path

import numpy as np
import numpy.lib.format as npy_format

from dishsurf.errors import DishsurfWarning, InputError

__all__ = [
    "PointSet",
    "read_npy",
    "read_points",
    "read_ptx",
    "read_table",
    "read_total_station",
]

PathLike = str | os.PathLike[str]
ColumnSpec = Sequence[int] | Sequence[str] | None

_COMMENT_PREFIXES = ("#", "//")
# Tried in this order: a semicolon file often has decimal commas in it, so ';'
# must win over ','; a tab is the least likely to appear inside a field.
_AUTO_DELIMITERS = ("\t", ";", ",")
# How many leading non-comment lines must agree on a delimiter.
_DELIMITER_SAMPLE = 5
_LENGTH_UNITS = ("m", "mm")
_ANGLE_UNITS = ("deg", "gon")
_VERTICAL_KINDS = ("zenith", "elevation")

# Header tokens (the leading word of a column name) that identify each column.
_XYZ_AXES = (frozenset({"x"}), frozenset({"y"}), frozenset({"z"}))
_POLAR_AXES = (
    frozenset({"hz", "ha", "hzangle", "horizontal", "hor", "azimuth", "az", "bearing", "alpha"}),
    frozenset({"v", "va", "vz", "vertical", "vert", "zenith", "za", "zd", "elevation", "el"}),
    frozenset({"sd", "s", "slope", "slopedistance", "dist", "distance", "range"}),
)
# Unit words that may follow the leading token in a header, e.g. "x [mm]".
_LENGTH_UNIT_WORDS = {"m": "m", "metre": "m", "meter": "m", "mm": "mm"}
_ANGLE_UNIT_WORDS = {"deg": "deg", "degree": "deg", "degrees": "deg", "gon": "gon", "grad": "gon"}
_ZENITH_WORDS = frozenset({"zenith", "za", "zd", "vz"})
_ELEVATION_WORDS = frozenset({"elevation", "el"})

_PTX_HEADER_LINES = 10
_PTX_FIELDS = (4, 7)  # x y z intensity [r g b]
# The printed PTX matrices carry about six decimals; anything further from a
# rotation than this is a wrong or transposed matrix, not rounding.
_ROTATION_TOLERANCE = 1e-4

_EXTENSIONS = {
    ".asc": "table",
    ".csv": "table",
    ".dat": "table",
    ".txt": "table",
    ".xyz": "table",
    ".npy": "npy",
    ".ptx": "ptx",
}
_FORMAT_OPTIONS = {
    "table": frozenset({"delimiter"}),
    "npy": frozenset(),
    "ptx": frozenset(),
    "polar": frozenset({"angle_unit", "vertical", "delimiter"}),
}


@dataclass(frozen=True, eq=False, repr=False)
class PointSet:
    """Points read from one file, in metres.

    Parameters
    ----------
    points_m : array_like, shape (N, 3)
        Coordinates in metres. Stored as a read-only float64 copy; rows may
        still be non-finite (cleaning is a separate step).
    source : str
        The path the points came from.
    ids : tuple of str, optional
        One label per point, when the file had a text id column.
    n_no_return : int, optional
        Number of PTX no-return points (scanner (0, 0, 0)) that were dropped.

    Notes
    -----
    Equality is identity: comparing the arrays element-wise is left to the
    caller, who knows what tolerance is meant. The repr is a one-line summary,
    since a scan can hold millions of points and labels.
    """

    points_m: np.ndarray
    source: str
    ids: tuple[str, ...] | None = None
    n_no_return: int = 0

    def __post_init__(self) -> None:
        # Our own copy, so freezing it cannot affect the caller's array.
        try:
            points = np.array(self.points_m, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InputError(
                f"points_m must be an (N, 3) array of numbers: {_one_line(exc)}"
            ) from exc
        if points.ndim != 2 or points.shape[1] != 3:
            raise InputError(f"points_m has shape {points.shape}, expected (N, 3)")
        points.flags.writeable = False
        object.__setattr__(self, "points_m", points)
        if self.ids is not None:
            ids = tuple(str(label) for label in self.ids)
            if len(ids) != points.shape[0]:
                raise InputError(
                    f"{len(ids)} ids for {points.shape[0]} points, expected one per point"
                )
            object.__setattr__(self, "ids", ids)
        if self.n_no_return < 0:
            raise InputError(f"n_no_return must be >= 0, got {self.n_no_return}")

    def __repr__(self) -> str:
        labels = "" if self.ids is None else ", with ids"
        return (
            f"PointSet({self.points_m.shape[0]} points from {self.source!r}{labels}, "
            f"n_no_return={self.n_no_return})"
        )


# --------------------------------------------------------------------------- public readers


def read_points(
    path: PathLike,
    *,
    format: str | None = None,
    units: str = "m",
    columns: ColumnSpec = None,
    **options: object,
) -> PointSet:
    """Read a point file of any supported format.

    Parameters
    ----------
    path : str or os.PathLike
        The file to read.
    format : {"table", "npy", "ptx", "polar"}, optional
        The file format. By default it follows from the extension: ``.csv``,
        ``.txt``, ``.xyz``, ``.asc`` and ``.dat`` are tables, ``.npy`` NumPy
        arrays and ``.ptx`` Leica PTX. Total-station polar data must be asked
        for explicitly with ``"polar"``.
    units : {"m", "mm"}, optional
        Length unit of the file; for ``"polar"`` the unit of the distances.
    columns : sequence of three int or three str, optional
        Columns to use, for ``"table"`` and ``"polar"`` only; see
        :func:`read_table`.
    **options
        Further options of the chosen reader: ``delimiter`` for tables,
        ``angle_unit``, ``vertical`` and ``delimiter`` for polar data.

    Returns
    -------
    PointSet
        The points, in metres.

    Raises
    ------
    InputError
        If the file is missing, empty, unreadable or malformed, the extension
        is unknown, or an option does not apply to the format.
    """
    _check_file(path)
    fmt = _resolve_format(path, format)
    _check_format_options(fmt, columns, options)
    if fmt == "table":
        return read_table(path, columns=columns, units=units, **options)
    if fmt == "polar":
        return read_total_station(path, columns=columns, distance_units=units, **options)
    if fmt == "npy":
        return read_npy(path, units=units)
    return read_ptx(path, units=units)


def read_table(
    path: PathLike,
    *,
    columns: ColumnSpec = None,
    units: str = "m",
    delimiter: str | None = None,
) -> PointSet:
    """Read x, y, z from a delimited text table (CSV, TXT, XYZ).

    Blank lines and comment lines (starting with ``#`` or ``//``) are skipped.
    The first remaining line is a header when it has text where the next line
    has numbers. ``nan`` and ``inf`` are read as non-finite values and kept.

    Parameters
    ----------
    path : str or os.PathLike
        The file to read.
    columns : sequence of three int or three str, optional
        The x, y and z columns, as 0-based indices or as header names
        (case-insensitive). By default the header's x, y and z columns (names
        whose leading word is x, y or z, such as ``X``, ``x_mm`` or
        ``"x [mm]"``), or else the first three columns holding numbers.
    units : {"m", "mm"}, optional
        Length unit of the values in the file; ``"mm"`` is converted to metres.
    delimiter : str, optional
        Field separator. By default the first of tab, ``;`` and ``,`` found on
        every one of the first few lines, else runs of whitespace. ``" "``
        means runs of whitespace.

    Returns
    -------
    PointSet
        The points in metres. When a column that is not a coordinate holds
        text (such as point names like ``P001``), the first such column
        becomes :attr:`PointSet.ids`.

    Raises
    ------
    InputError
        For a missing or empty file, a value that is not a number, a row with
        the wrong number of fields, no data rows or a bad option. The message
        names the 1-based line and column.

    Warns
    -----
    DishsurfWarning
        When the header names a length unit (``x [mm]``) other than `units`.

    Notes
    -----
    Quoted fields containing the delimiter are not supported.
    """
    units = _check_length_units(units, "units")
    table = _read_columns(path, columns=columns, delimiter=delimiter, axes=_XYZ_AXES)
    _warn_on_unit_words(str(path), table.names, units, _LENGTH_UNIT_WORDS, "units", stacklevel=2)
    return PointSet(_to_metres(table.values, units), str(path), ids=table.ids)


def read_total_station(
    path: PathLike,
    *,
    angle_unit: str = "deg",
    vertical: str = "zenith",
    columns: ColumnSpec = None,
    distance_units: str = "m",
    delimiter: str | None = None,
) -> PointSet:
    """Read total-station polar observations and convert them to x, y, z.

    With horizontal angle alpha (a bearing: from +y towards +x), elevation
    beta and slope distance s::

        x = s cos(beta) sin(alpha)
        y = s cos(beta) cos(alpha)
        z = s sin(beta)

    The table is parsed exactly as by :func:`read_table`.

    Parameters
    ----------
    path : str or os.PathLike
        The file to read.
    angle_unit : {"deg", "gon"}, optional
        Unit of both angles (400 gon = 360 deg).
    vertical : {"zenith", "elevation"}, optional
        Whether the vertical angle is a zenith distance (beta = 90 deg -
        angle) or an elevation above the horizon (beta = angle).
    columns : sequence of three int or three str, optional
        The horizontal angle, vertical angle and slope distance columns, as
        0-based indices or header names. By default the header's columns
        named like ``Hz``, ``V`` and ``SD``, or else the first three columns
        holding numbers.
    distance_units : {"m", "mm"}, optional
        Unit of the slope distances.
    delimiter : str, optional
        Field separator; see :func:`read_table`.

    Returns
    -------
    PointSet
        The points in metres, in the instrument frame (origin at the
        instrument, z up).

    Raises
    ------
    InputError
        For anything :func:`read_table` rejects, a bad option, a slope distance
        that is zero or negative, or a finite angle beyond its range: a
        horizontal angle beyond +-400 gon (+-360 deg), a zenith angle outside
        0-400 gon (0-360 deg: face-II readings over half a circle are
        converted correctly), an elevation outside +-100 gon (+-90 deg). The
        message names the line and the likely mistake (gon read as deg, zenith
        angles read as elevations).

    Warns
    -----
    DishsurfWarning
        When the header names an angle unit, a distance unit or a kind of
        vertical angle other than the one asked for.
    """
    angle_unit = _check_choice(angle_unit, "angle_unit", _ANGLE_UNITS)
    vertical = _check_choice(vertical, "vertical", _VERTICAL_KINDS)
    distance_units = _check_length_units(distance_units, "distance_units")
    source = str(path)
    table = _read_columns(path, columns=columns, delimiter=delimiter, axes=_POLAR_AXES)
    _warn_on_polar_header(source, table.names, angle_unit, vertical, distance_units)
    _check_distances(source, table.values[:, 2], table.line_numbers, distance_units)
    _check_angles(source, table, angle_unit, vertical)
    points = _polar_to_xyz(
        table.values[:, 0],
        table.values[:, 1],
        _to_metres(table.values[:, 2], distance_units),
        angle_unit=angle_unit,
        vertical=vertical,
    )
    return PointSet(points, source, ids=table.ids)


def read_npy(path: PathLike, *, units: str = "m") -> PointSet:
    """Read points from a NumPy ``.npy`` file.

    Parameters
    ----------
    path : str or os.PathLike
        The file to read: an (N, 3) array of numbers, or a 1-D structured
        array with fields ``x``, ``y`` and ``z`` (case-insensitive).
    units : {"m", "mm"}, optional
        Length unit of the stored values.

    Returns
    -------
    PointSet
        The points in metres.

    Raises
    ------
    InputError
        If the file is missing, is not a plain ``.npy`` array (pickled objects
        are refused), or holds an array of another shape or kind.
    """
    units = _check_length_units(units, "units")
    source = str(path)
    array = _load_npy(_check_file(path), source)
    if array.dtype.names is not None:
        points = _structured_xyz(array, source)
    else:
        points = _plain_xyz(array, source)
    if points.shape[0] == 0:
        raise InputError(f"{source} holds no points, expected at least one")
    return PointSet(_to_metres(points, units), source)


def read_ptx(path: PathLike, *, units: str = "m") -> PointSet:
    """Read a Leica PTX laser-scanner export, one or several scans.

    Each scan is a 10-line header (columns, rows, scanner position, scanner
    axes and a 4x4 transform in row-vector form) followed by ``rows *
    columns`` lines of ``x y z intensity`` or ``x y z intensity r g b``. The
    transform is applied as ``[x y z 1] @ M``, that is ``p @ R + t`` with the
    rotation ``R`` in the upper-left 3x3 and the translation ``t`` in the last
    row. Points at exactly (0, 0, 0) in scanner coordinates are the scanner's
    no-return marker; they are dropped and counted.

    Parameters
    ----------
    path : str or os.PathLike
        The file to read.
    units : {"m", "mm"}, optional
        Length unit of the file (PTX is normally in metres).

    Returns
    -------
    PointSet
        All scans' points in the common frame, in metres, with
        :attr:`PointSet.n_no_return` set.

    Raises
    ------
    InputError
        For a missing or empty file, a malformed or truncated scan (with the
        line number), a transform that is not a rotation plus translation, or
        a file in which no point has a return.
    """
    units = _check_length_units(units, "units")
    source = str(path)
    lines = _split_lines(_read_text(path))
    end = _end_of_content(lines)
    blocks, n_no_return, start, scan = [], 0, 0, 0
    while start < end:
        scan += 1
        header = _read_ptx_header(source, lines, start, end, scan)
        first, stop = start + _PTX_HEADER_LINES, start + _PTX_HEADER_LINES + header.n_points
        if stop > end:
            raise InputError(
                f"{source} line {end}: scan {scan} is truncated: its header (line {start + 1}) "
                f"promises {header.n_points} point lines but the file ends after {end - first}"
            )
        scanner_xyz = _read_ptx_points(source, lines, first, stop, scan)
        returned = np.any(scanner_xyz != 0.0, axis=1)
        n_no_return += int(returned.size - np.count_nonzero(returned))
        with np.errstate(invalid="ignore"):  # inf * 0 in a non-finite point is fine: it stays NaN
            blocks.append(scanner_xyz[returned] @ header.rotation + header.translation)
        start = stop
    if not blocks:  # nothing but a byte-order mark, blanks or comments
        raise InputError(f"{source}: no scan in the file, expected a PTX header on line 1")
    points = np.concatenate(blocks)
    if points.shape[0] == 0:
        raise InputError(f"{source}: none of the {n_no_return} points has a return, expected some")
    return PointSet(_to_metres(points, units), source, n_no_return=n_no_return)


# --------------------------------------------------------------------------- files and options


def _check_file(path: PathLike) -> Path:
    """Return `path` as a Path after checking it is an existing, non-empty file."""
    file = Path(path)
    if file.is_dir():
        raise InputError(f"{path} is a directory, expected a point file")
    if not file.exists():
        raise InputError(f"no such file: {path}")
    try:
        size = file.stat().st_size
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror or exc}") from None
    if size == 0:
        raise InputError(f"{path} is empty, expected point data")
    return file


def _read_text(path: PathLike) -> str:
    """Read a text file, refusing missing, unreadable and empty ones."""
    file = _check_file(path)
    try:
        data = file.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror or exc}") from None
    if not data.strip():
        raise InputError(f"{path} is empty (only whitespace), expected point data")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        # Survey software often writes Latin-1 headers ("°"); the numbers are ASCII anyway.
        return data.decode("latin-1")


def _split_lines(text: str) -> list[str]:
    """Split text into lines on LF, CRLF or CR only, so line numbers match an editor's."""
    # str.splitlines would also split on \x85 and friends, which Latin-1 text may contain.
    return text.replace("\r\n", "\n").replace("\r", "\n").split("\n")


def _resolve_format(path: PathLike, format: str | None) -> str:
    """The reader to use: `format` if given, else the one for the extension."""
    if format is not None:
        return _check_choice(format, "format", tuple(_FORMAT_OPTIONS))
    suffix = Path(path).suffix.lower()
    if suffix not in _EXTENSIONS:
        known = ", ".join(sorted(_EXTENSIONS))
        raise InputError(
            f"{path}: unknown file type {suffix or '(no extension)'!r}; known extensions are "
            f"{known} (or pass format='polar' for total-station data)"
        )
    return _EXTENSIONS[suffix]


def _check_format_options(fmt: str, columns: ColumnSpec, options: dict[str, object]) -> None:
    """Refuse options the chosen reader does not take, naming the ones it does."""
    if columns is not None and fmt in ("npy", "ptx"):
        raise InputError(f"columns does not apply to {fmt} files, only to table and polar ones")
    if fmt == "polar" and "distance_units" in options:
        raise InputError("for format 'polar' give the distance unit as units=, not distance_units=")
    unknown = sorted(set(options) - _FORMAT_OPTIONS[fmt])
    if unknown:
        accepted = ", ".join(sorted(_FORMAT_OPTIONS[fmt])) or "none"
        raise InputError(
            f"option {unknown[0]!r} does not apply to format {fmt!r}; it accepts: {accepted}"
        )


def _check_choice(value: object, option: str, accepted: tuple[str, ...]) -> str:
    """Return `value` lower-cased if it is one of `accepted`, else raise."""
    if isinstance(value, str) and value.lower() in accepted:
        return value.lower()
    listed = (
        " or ".join(map(repr, accepted))
        if len(accepted) == 2
        else ("one of " + ", ".join(map(repr, accepted)))
    )
    raise InputError(f"{option} must be {listed}, got {value!r}")


def _check_length_units(units: object, option: str) -> str:
    """Return the lower-cased length unit ('m' or 'mm')."""
    return _check_choice(units, option, _LENGTH_UNITS)


def _to_metres(values: np.ndarray, units: str) -> np.ndarray:
    """Convert lengths in `units` to metres."""
    # Dividing by 1000 is correctly rounded; multiplying by 1e-3 (inexact) is not.
    return values / 1000.0 if units == "mm" else values


def _one_line(exc: BaseException) -> str:
    """An exception's message squeezed onto one line."""
    return " ".join(str(exc).split())


# --------------------------------------------------------------------------- delimited tables


@dataclass(frozen=True)
class _Columns:
    """Three numeric columns of a delimited table, still in the file's units."""

    values: np.ndarray  # (N, 3) float64
    line_numbers: np.ndarray  # (N,) 1-based file line of each row
    names: tuple[str, ...] | None  # header names of the three columns
    ids: tuple[str, ...] | None


@dataclass(frozen=True)
class _Layout:
    """Where the header and the data rows of a table are, and how fields split."""

    delimiter: str | None  # None means runs of whitespace
    header: tuple[str, ...] | None
    header_line: int | None  # 1-based
    data_index: list[int]  # 0-based line indices of the data rows


def _read_columns(
    path: PathLike,
    *,
    columns: ColumnSpec,
    delimiter: str | None,
    axes: tuple[frozenset[str], frozenset[str], frozenset[str]],
) -> _Columns:
    """Parse a delimited table and return three of its numeric columns."""
    source = str(path)
    lines = _split_lines(_read_text(path))
    layout = _layout(source, lines, delimiter)
    split = _splitter(layout.delimiter)
    first_line = layout.data_index[0] + 1
    first_fields = split(lines[layout.data_index[0]])
    n_fields = len(layout.header) if layout.header is not None else len(first_fields)
    chosen = _choose_columns(source, columns, layout, first_fields, first_line, axes)
    data = [lines[i] for i in layout.data_index]
    _check_field_counts(source, data, layout, n_fields)
    values = _parse_numbers(source, data, layout, chosen)
    id_column = _id_column(first_fields, chosen)
    ids = None if id_column is None else tuple(_clean_field(split(ln)[id_column]) for ln in data)
    names = None if layout.header is None else tuple(layout.header[c] for c in chosen)
    line_numbers = np.asarray(layout.data_index, dtype=np.intp) + 1
    return _Columns(values, line_numbers, names, ids)


def _layout(source: str, lines: list[str], delimiter: str | None) -> _Layout:
    """Find the delimiter, the header (if any) and the data rows."""
    significant = [
        i
        for i, line in enumerate(lines)
        if (text := line.lstrip()) and not text.startswith(_COMMENT_PREFIXES)
    ]
    if not significant:
        raise InputError(f"{source}: no data rows, only blank or comment lines")
    sample = [lines[i] for i in significant[:_DELIMITER_SAMPLE]]
    delim = _resolve_delimiter(delimiter, sample)
    split = _splitter(delim)
    second = split(sample[1]) if len(sample) > 1 else None
    if not _is_header(split(sample[0]), second):
        return _Layout(delim, None, None, significant)
    if len(significant) == 1:
        raise InputError(f"{source}: no data rows, only the header on line {significant[0] + 1}")
    header = tuple(_clean_field(name) for name in split(sample[0]))
    return _Layout(delim, header, significant[0] + 1, significant[1:])


def _resolve_delimiter(delimiter: str | None, sample: list[str]) -> str | None:
    """The delimiter to split on; None stands for runs of whitespace."""
    if delimiter is None:
        for candidate in _AUTO_DELIMITERS:
            if all(candidate in line for line in sample):
                return candidate
        return None
    if not isinstance(delimiter, str) or len(delimiter) != 1 or delimiter in '"#.+-_':
        raise InputError(
            f"delimiter must be one character such as ',', ';', '\\t' or ' ' "
            f"(runs of whitespace), got {delimiter!r}"
        )
    if delimiter.isalnum():
        raise InputError(f"delimiter must not be a letter or digit, got {delimiter!r}")
    return None if delimiter == " " else delimiter


def _splitter(delimiter: str | None) -> Callable[[str], list[str]]:
    """A function splitting one line into stripped fields."""
    if delimiter is None:
        return str.split
    return lambda line: [field.strip() for field in line.split(delimiter)]


def _delimiter_name(delimiter: str | None) -> str:
    """How to name a delimiter in a message."""
    return {None: "whitespace", "\t": "tabs"}.get(delimiter, repr(delimiter))


def _parse_float(text: str) -> float | None:
    """`text` as a float, or None; accepts exactly what numpy.loadtxt accepts."""
    # float() alone also takes "1_000" and non-ASCII digits, which loadtxt
    # refuses; the fast and the slow path must agree on what a number is.
    if not text.isascii() or "_" in text:
        return None
    try:
        return float(text)
    except ValueError:
        return None


def _is_header(first: list[str], second: list[str] | None) -> bool:
    """Whether the first line is a header: all text, or text where the next line has numbers."""
    first_numeric = [_parse_float(field) is not None for field in first]
    if not any(first_numeric):
        return True
    if all(first_numeric) or second is None:
        return False
    # A text id column ("P001") is text on every line; a header is text above numbers.
    return any(
        not is_number and _parse_float(below) is not None
        for is_number, below in zip(first_numeric, second, strict=False)
    )


def _clean_field(field: str) -> str:
    """A header name or id without surrounding whitespace and double quotes."""
    field = field.strip()
    if len(field) >= 2 and field[0] == field[-1] == '"':
        return field[1:-1].strip()
    return field


def _leading_words(name: str) -> list[str]:
    """The alphanumeric words of a header name, lower-cased: 'X [mm]' -> ['x', 'mm']."""
    return [word for word in re.split(r"[^a-z0-9]+", name.lower()) if word]


def _leading_word(name: str) -> str:
    """The first word of a header name, lower-cased ('' if it has none)."""
    words = _leading_words(name)
    return words[0] if words else ""


# --------------------------------------------------------------------------- column choice


def _choose_columns(
    source: str,
    columns: ColumnSpec,
    layout: _Layout,
    first_fields: list[str],
    first_line: int,
    axes: tuple[frozenset[str], frozenset[str], frozenset[str]],
) -> tuple[int, ...]:
    """The three 0-based column indices to read."""
    header = layout.header
    n_fields = len(header) if header is not None else len(first_fields)
    if columns is not None:
        return _columns_from_spec(source, columns, header, n_fields)
    if header is not None:
        by_name = _columns_from_header(source, header, axes)
        if by_name is not None:
            return by_name
    numeric = [i for i, field in enumerate(first_fields) if _parse_float(field) is not None]
    if len(numeric) < 3:
        raise InputError(
            f"{source} line {first_line}: only {len(numeric)} of the {len(first_fields)} fields "
            f"(split on {_delimiter_name(layout.delimiter)}) are numbers, expected at least 3"
        )
    return tuple(numeric[:3])


def _columns_from_spec(
    source: str, columns: Sequence[int] | Sequence[str], header: tuple[str, ...] | None, n: int
) -> tuple[int, ...]:
    """Resolve user-given columns (three indices or three header names)."""
    if isinstance(columns, str) or len(columns) != 3:
        raise InputError(f"columns must be three column indices or names, got {columns!r}")
    if all(isinstance(c, Integral) and not isinstance(c, bool) for c in columns):
        chosen = tuple(int(c) for c in columns)
        for c in chosen:
            if not 0 <= c < n:
                raise InputError(
                    f"{source}: column index {c} is out of range; the rows have {n} columns "
                    f"(0 to {n - 1})"
                )
    elif all(isinstance(c, str) for c in columns):
        chosen = tuple(_column_by_name(source, str(c), header) for c in columns)
    else:
        raise InputError(f"columns must be three ints or three names, got {columns!r}")
    if len(set(chosen)) != 3:
        raise InputError(f"columns must be three different columns, got {columns!r}")
    return chosen


def _column_by_name(source: str, name: str, header: tuple[str, ...] | None) -> int:
    """The index of the header column called `name` (case-insensitive)."""
    if header is None:
        raise InputError(
            f"{source} has no header line, so columns must be 0-based indices, got name {name!r}"
        )
    matches = [i for i, h in enumerate(header) if h.lower() == name.strip().lower()]
    if len(matches) != 1:
        problem = "no column" if not matches else f"{len(matches)} columns"
        listed = ", ".join(repr(h) for h in header)
        raise InputError(f"{source}: {problem} named {name!r}; the header has {listed}")
    return matches[0]


def _columns_from_header(
    source: str, header: tuple[str, ...], axes: tuple[frozenset[str], ...]
) -> tuple[int, ...] | None:
    """Columns whose leading header word names each axis, or None if not all are named."""
    found = []
    for words in axes:
        matches = [i for i, name in enumerate(header) if _leading_word(name) in words]
        if len(matches) > 1:
            listed = ", ".join(repr(header[i]) for i in matches)
            raise InputError(
                f"{source}: the header has columns {listed} for one coordinate, expected one; "
                f"pass columns= to choose"
            )
        found.append(matches[0] if matches else None)
    if None in found or len(set(found)) != 3:
        return None
    return tuple(found)


def _id_column(first_fields: list[str], chosen: tuple[int, ...]) -> int | None:
    """The first non-coordinate column holding text (point names), if any."""
    for i, field in enumerate(first_fields):
        if i not in chosen and _clean_field(field) and _parse_float(field) is None:
            return i
    return None


# --------------------------------------------------------------------------- parsing numbers


def _check_field_counts(source: str, data: list[str], layout: _Layout, n_fields: int) -> None:
    """Raise for the first data row whose number of fields differs from `n_fields`."""
    delim = layout.delimiter
    if delim is None:
        counts = np.fromiter(map(len, map(str.split, data)), dtype=np.intp, count=len(data))
    else:
        counts = np.fromiter((line.count(delim) for line in data), np.intp, len(data)) + 1
    bad = np.flatnonzero(counts != n_fields)
    if bad.size == 0:
        return
    row = int(bad[0])
    hint = ""
    if layout.header_line is not None:
        reference = f"the header on line {layout.header_line}"
        if row == 0:  # every row disagrees with the header, so suspect the header
            hint = f"; do the header names contain {_delimiter_name(delim)}?"
    else:
        reference = f"line {layout.data_index[0] + 1}"
    raise InputError(
        f"{source} line {layout.data_index[row] + 1}: {counts[row]} fields separated by "
        f"{_delimiter_name(delim)}, expected {n_fields} like {reference}{hint}"
    )


def _parse_numbers(
    source: str, data: list[str], layout: _Layout, chosen: tuple[int, ...]
) -> np.ndarray:
    """The chosen columns as an (N, 3) float64 array (fast), or an error at the bad line."""
    try:
        return np.loadtxt(
            data,
            dtype=np.float64,
            delimiter=layout.delimiter,
            usecols=chosen,
            comments=None,
            ndmin=2,
        )
    except ValueError as exc:
        line_numbers = [i + 1 for i in layout.data_index]
        raise _locate_bad_value(
            source, data, line_numbers, chosen, _splitter(layout.delimiter), layout.header, exc
        ) from exc


def _locate_bad_value(
    source: str,
    data: Sequence[str],
    line_numbers: Sequence[int],
    chosen: Sequence[int],
    split: Callable[[str], list[str]],
    header: tuple[str, ...] | None,
    exc: Exception,
) -> InputError:
    """Scan slowly for the first value that is not a number and describe it."""
    for line, number in zip(data, line_numbers, strict=True):
        fields = split(line)
        for c in chosen:
            if _parse_float(fields[c]) is None:
                return InputError(_bad_value_message(source, number, c, fields[c], header))
    # The fast parser refused something the precise scan accepts; say what it said.
    return InputError(f"{source}: could not read the numbers: {_one_line(exc)}")


def _bad_value_message(
    source: str, line: int, column: int, text: str, header: tuple[str, ...] | None
) -> str:
    """'FILE line 7: column 3 ('z') is 'abc', expected a number' (columns counted from 1)."""
    name = f" ({header[column]!r})" if header is not None else ""
    value = f"is {text!r}" if text else "is empty"
    hint = "; dishsurf expects a '.' decimal point" if "," in text else ""
    return f"{source} line {line}: column {column + 1}{name} {value}, expected a number{hint}"


# --------------------------------------------------------------------------- header hints


def _warn_on_unit_words(
    source: str,
    names: Sequence[str] | None,
    given: str,
    vocabulary: dict[str, str],
    option: str,
    *,
    stacklevel: int,
) -> None:
    """Warn once when header names carry a unit word that contradicts the option given."""
    clashing, stated = [], set()
    for name in names or ():
        units = {vocabulary[w] for w in _leading_words(name)[1:] if w in vocabulary}
        if units and given not in units:
            clashing.append(repr(name))
            stated |= units
    if clashing:
        unit = sorted(stated)[0]
        warnings.warn(
            f"{source}: the header ({', '.join(clashing)}) says {unit} but {option}={given!r} "
            f"was given; pass {option}={unit!r} if the values are in {unit}",
            DishsurfWarning,
            stacklevel=stacklevel + 1,
        )


def _warn_on_polar_header(
    source: str, names: Sequence[str] | None, angle_unit: str, vertical: str, distance_units: str
) -> None:
    """Warn about header words that contradict the polar options."""
    if names is None:
        return
    _warn_on_unit_words(
        source, names[:2], angle_unit, _ANGLE_UNIT_WORDS, "angle_unit", stacklevel=3
    )
    _warn_on_unit_words(
        source, names[2:], distance_units, _LENGTH_UNIT_WORDS, "distance_units", stacklevel=3
    )
    word = _leading_word(names[1])
    other = "elevation" if vertical == "zenith" else "zenith"
    if word in (_ELEVATION_WORDS if vertical == "zenith" else _ZENITH_WORDS):
        warnings.warn(
            f"{source}: the vertical angle column is named {names[1]!r} but vertical={vertical!r} "
            f"was given; pass vertical={other!r} if that is what the file holds",
            DishsurfWarning,
            stacklevel=3,
        )


# --------------------------------------------------------------------------- polar data


def _check_distances(
    source: str, distances: np.ndarray, line_numbers: np.ndarray, units: str
) -> None:
    """Refuse zero and negative slope distances (NaN is left to the cleaning step)."""
    bad = np.flatnonzero(distances <= 0)
    if bad.size:
        row = int(bad[0])
        raise InputError(
            f"{source} line {line_numbers[row]}: slope distance is {distances[row]:g} {units}, "
            f"expected > 0 (a point the instrument measured)"
        )


# The full circle in each angle unit.
_FULL_CIRCLE = {"deg": 360.0, "gon": 400.0}


def _angle_range(angle_unit: str, which: str) -> tuple[float, float]:
    """The possible values of the horizontal angle or of a kind of vertical angle.

    A horizontal angle is a circle reading, in -full to +full; a zenith angle is a
    vertical-circle reading, 0 to full (over half a circle in face II, which the
    conversion handles); an elevation lies within +-a quarter circle.
    """
    full = _FULL_CIRCLE[angle_unit]
    return {
        "horizontal": (-full, full),
        "zenith": (0.0, full),
        "elevation": (-full / 4, full / 4),
    }[which]


def _check_angles(source: str, table: _Columns, angle_unit: str, vertical: str) -> None:
    """Refuse finite angles beyond their range (non-finite ones are left to cleaning)."""
    for k, which, what in ((0, "horizontal", "horizontal"), (1, vertical, "vertical")):
        lo, hi = _angle_range(angle_unit, which)
        v = table.values[:, k]
        bad = np.flatnonzero(np.isfinite(v) & ((v < lo) | (v > hi)))
        if not bad.size:
            continue
        row = int(bad[0])
        value = float(v[row])
        name = f" ({table.names[k]!r})" if table.names is not None else ""
        hint = ""
        if which == "elevation" and 0 <= value <= _FULL_CIRCLE[angle_unit] / 2:
            hint = "; zenith angles? pass vertical='zenith'"
        elif angle_unit == "deg" and abs(value) <= _FULL_CIRCLE["gon"] and which != "elevation":
            hint = "; in gon? pass angle_unit='gon'"
        raise InputError(
            f"{source} line {table.line_numbers[row]}: {what} angle{name} is {value:g} "
            f"{angle_unit}, expected {lo:g} to {hi:g} {angle_unit} for {what} angles"
            + (f" with vertical={vertical!r}" if k == 1 else "")
            + f" ({bad.size} of {v.size} rows are outside){hint}"
        )


def _polar_to_xyz(
    horizontal: np.ndarray,
    vertical_angle: np.ndarray,
    distance_m: np.ndarray,
    *,
    angle_unit: str,
    vertical: str,
) -> np.ndarray:
    """Cartesian (N, 3) points from bearing, vertical angle and slope distance."""
    to_radians = np.pi / 180.0 if angle_unit == "deg" else np.pi / 200.0
    alpha = horizontal * to_radians
    angle = vertical_angle * to_radians
    with np.errstate(invalid="ignore"):  # non-finite angles give NaN points, cleaned later
        # For a zenith angle, cos(beta) = sin(zenith) and sin(beta) = cos(zenith):
        # using them directly avoids rounding pi/2 - zenith.
        if vertical == "zenith":
            cos_beta, sin_beta = np.sin(angle), np.cos(angle)
        else:
            cos_beta, sin_beta = np.cos(angle), np.sin(angle)
        horizontal_m = distance_m * cos_beta
        return np.column_stack(
            (horizontal_m * np.sin(alpha), horizontal_m * np.cos(alpha), distance_m * sin_beta)
        )


# --------------------------------------------------------------------------- npy


def _load_npy(file: Path, source: str) -> np.ndarray:
    """Load a plain .npy array, refusing pickles and archives."""
    try:
        loaded = np.load(file, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        header = _npy_header(file)
        if header is not None and header[1].hasobject:
            raise InputError(
                f"{source} holds an array of shape {header[0]} and dtype {header[1]} (Python "
                f"objects, which are not unpickled), expected (N, 3) real numbers"
            ) from exc
        raise InputError(f"{source} is not a readable .npy array: {_one_line(exc)}") from exc
    if not isinstance(loaded, np.ndarray):
        loaded.close()
        raise InputError(f"{source} is an .npz archive, expected a single .npy array")
    return loaded


def _npy_header(file: Path) -> tuple[tuple[int, ...], np.dtype] | None:
    """The shape and dtype a .npy header declares, or None if it cannot be read."""
    readers = {(1, 0): npy_format.read_array_header_1_0, (2, 0): npy_format.read_array_header_2_0}
    try:
        with file.open("rb") as stream:
            reader = readers.get(npy_format.read_magic(stream))
            if reader is None:
                return None
            shape, _, dtype = reader(stream)
    except (ValueError, OSError, EOFError):
        return None
    return shape, dtype


def _structured_xyz(array: np.ndarray, source: str) -> np.ndarray:
    """The x, y, z fields of a 1-D structured array as an (N, 3) float64 array."""
    names = array.dtype.names or ()
    by_lower = {name.lower(): name for name in names}
    missing = [axis for axis in "xyz" if axis not in by_lower]
    if missing or array.ndim != 1:
        raise InputError(
            f"{source} holds a structured array of shape {array.shape} with fields "
            f"{', '.join(names)}, expected shape (N,) with fields x, y, z"
        )
    fields = [array[by_lower[axis]] for axis in "xyz"]
    if any(f.dtype.kind not in "iuf" for f in fields):
        kinds = ", ".join(str(f.dtype) for f in fields)
        raise InputError(f"{source}: fields x, y, z have dtypes {kinds}, expected real numbers")
    return np.column_stack(fields).astype(np.float64)


def _plain_xyz(array: np.ndarray, source: str) -> np.ndarray:
    """An (N, 3) real array as float64, or an error naming the shape found."""
    if array.ndim != 2 or array.shape[1] != 3 or array.dtype.kind not in "iuf":
        hint = " (transposed?)" if array.ndim == 2 and array.shape[0] == 3 else ""
        raise InputError(
            f"{source} holds an array of shape {array.shape} and dtype {array.dtype}{hint}, "
            f"expected (N, 3) real numbers or a structured array with fields x, y, z"
        )
    return array.astype(np.float64)


# --------------------------------------------------------------------------- PTX


@dataclass(frozen=True)
class _PtxHeader:
    """What a PTX scan header says: how many points follow and where they go."""

    n_points: int
    rotation: np.ndarray  # (3, 3), applied as p @ rotation
    translation: np.ndarray  # (3,)


def _end_of_content(lines: list[str]) -> int:
    """The number of lines up to the last non-blank one."""
    end = len(lines)
    while end and not lines[end - 1].strip():
        end -= 1
    return end


def _read_ptx_header(source: str, lines: list[str], start: int, end: int, scan: int) -> _PtxHeader:
    """Parse the 10 header lines of the scan starting at 0-based line `start`."""
    if start + _PTX_HEADER_LINES > end:
        raise InputError(
            f"{source} line {end}: the file ends inside the header of scan {scan} (which starts "
            f"on line {start + 1}), expected {_PTX_HEADER_LINES} header lines"
        )
    n_cols = _ptx_count(source, lines[start], start + 1, "the number of columns")
    n_rows = _ptx_count(source, lines[start + 1], start + 2, "the number of rows")
    _ptx_numbers(source, lines[start + 2], start + 3, 3, "the scanner position")
    for k in range(3):
        _ptx_numbers(source, lines[start + 3 + k], start + 4 + k, 3, "a scanner axis")
    matrix = np.array(
        [
            _ptx_numbers(source, lines[start + 6 + k], start + 7 + k, 4, "a row of the transform")
            for k in range(4)
        ]
    )
    _check_ptx_transform(source, matrix, start + 7, scan)
    return _PtxHeader(n_cols * n_rows, matrix[:3, :3], matrix[3, :3])


def _ptx_count(source: str, line: str, number: int, what: str) -> int:
    """A non-negative integer alone on a header line."""
    text = line.strip()
    if not (text.isascii() and text.isdigit()):
        raise InputError(
            f"{source} line {number}: {text!r} is not {what} of a PTX scan, expected a "
            f"non-negative integer"
        )
    return int(text)


def _ptx_numbers(source: str, line: str, number: int, n: int, what: str) -> list[float]:
    """`n` finite numbers on a PTX header line."""
    fields = line.split()
    if len(fields) != n:
        raise InputError(
            f"{source} line {number}: {len(fields)} fields, expected {n} numbers ({what})"
        )
    values = []
    for k, field in enumerate(fields, start=1):
        value = _parse_float(field)
        if value is None or not math.isfinite(value):
            raise InputError(
                f"{source} line {number}: field {k} is {field!r}, expected a finite number ({what})"
            )
        values.append(value)
    return values


def _check_ptx_transform(source: str, matrix: np.ndarray, first_line: int, scan: int) -> None:
    """Refuse a transform that is not [[R, 0], [t, 1]] with R a proper rotation."""
    where = f"{source} lines {first_line}-{first_line + 3}: the transform of scan {scan}"
    if not np.allclose(matrix[:, 3], [0.0, 0.0, 0.0, 1.0], rtol=0.0, atol=1e-9):
        column = " ".join(f"{v:g}" for v in matrix[:, 3])
        raise InputError(
            f"{where} has last column {column}, expected 0 0 0 1 (PTX puts the translation in "
            f"the last row; is the matrix transposed?)"
        )
    rotation = matrix[:3, :3]
    error = float(np.max(np.abs(rotation @ rotation.T - np.eye(3))))
    if error > _ROTATION_TOLERANCE or np.linalg.det(rotation) < 0:
        raise InputError(
            f"{where} is not a rotation plus translation (|R R^T - I| = {error:.3g}, "
            f"det R = {np.linalg.det(rotation):.6g}), expected a rigid transform"
        )


def _read_ptx_points(source: str, lines: list[str], start: int, stop: int, scan: int) -> np.ndarray:
    """The x, y, z of point lines `start`..`stop` (0-based, stop exclusive)."""
    block = lines[start:stop]
    if not block:
        return np.empty((0, 3))
    counts = np.fromiter(map(len, map(str.split, block)), dtype=np.intp, count=len(block))
    bad = np.flatnonzero(~np.isin(counts, _PTX_FIELDS))
    if bad.size:
        row = int(bad[0])
        raise InputError(
            f"{source} line {start + row + 1}: {counts[row]} fields, expected 4 or 7 "
            f"(x y z intensity [r g b]) as point {row + 1} of scan {scan}; is the scan shorter "
            f"than its header says?"
        )
    try:
        return np.loadtxt(block, dtype=np.float64, usecols=(0, 1, 2), comments=None, ndmin=2)
    except ValueError as exc:
        numbers = range(start + 1, stop + 1)
        raise _locate_bad_value(source, block, numbers, (0, 1, 2), str.split, None, exc) from exc
