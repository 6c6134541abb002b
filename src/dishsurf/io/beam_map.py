"""The beam-map file ``dishsurf-beammap/1``: a complex holography map with its provenance.

Two encodings of one content, told apart by their first bytes (FITS starts with
``SIMPLE``; anything else is text):

* **Text**: ``# key=value`` lines, then a CSV table with a header line. Columns:
  ``u``, ``v`` (direction cosines along the dish frame's x, y; dimensionless) and
  either ``re``, ``im`` (the complex voltage) or ``amplitude``, ``phase_deg``;
  optional ``kind`` (``map``, the default, or ``boresight``), ``time_index`` (the
  sample's place on the raster's clock: ``i n_u + j`` for map sample ``(i, j)``,
  required on boresight rows) and ``ref_amplitude`` (the reference channel's
  amplitude, map rows). With ``sampling=grid`` map rows may come in any order; they
  must fill a regular ``(u, v)`` grid once each. With ``sampling=scattered`` they are
  samples anywhere (an on-the-fly scan), ``time_index`` optional (default: the map
  rows' order), and the ``raster_*`` keys give the raster the inversion grids them
  onto (:mod:`dishsurf.holography.gridding`). Numbers are written at full precision (the shortest
  repr that round-trips), so a text file reads back bit-identical.
* **FITS**: an empty primary HDU whose header holds the same keys (``HIERARCH``
  cards) and a binary table ``SAMPLES`` with the same columns (``kind`` a string,
  the rest float64).

Keys (units in the names; every one required unless said):

=====================  ==================================================================
``format``             ``dishsurf-beammap/1``
``telescope``          the description's name
``frequency_hz``       observing frequency, Hz (> 0)
``elevation_deg``      elevation of the map centre, deg (0 to 90)
``centre_az_deg``      azimuth of the map centre, deg (0 to 360)
``time_utc``           start of the map, ISO 8601 UTC (``2026-12-01T03:00:00Z``)
``sample_time_s``      time per sample, s (> 0): ``time_index`` times it is the time
``source``             what was observed (a beacon, a satellite, ``simulated``)
``source_distance_m``  optional: the source's distance, m (> 0); absent: at infinity
``snr``                optional: peak voltage over the RMS complex noise per sample
``sampling``           ``grid`` (a raster) or ``scattered`` (samples to be gridded)
``raster_n_u``         with ``scattered`` only (and then required): the raster's
``raster_n_v``         samples along u and v (even, >= 4) and its steps
``raster_step_u``      (direction cosines, > 0); the raster is
``raster_step_v``      ``(i - n // 2) * step``
``near_field_corrected``  optional: ``true`` when the phases were already corrected
                       for the source distance (default ``false``)
``phase_sign``         +1, or -1 when the data's phasors carry ``exp(-j omega t)``
``u_sign, v_sign``     +1, or -1 when the data's u (v) runs against the dish's x (y)
``swap_uv``            ``true`` when the data's first map axis is u
``defocus_sign``       +1, or -1 when the data counts a focus offset toward the dish > 0
=====================  ==================================================================

The signs are :class:`~dishsurf.holography.beammap.MapConvention`'s. A key whose
name differs from one above only in its unit (``frequency_ghz``) is refused as a
wrong unit; any other unknown key is refused too. Every refusal is one
:class:`~dishsurf.errors.InputError` line naming the file and the line, key or column.

Examples
--------
>>> import tempfile, pathlib, numpy as np
>>> from dishsurf.holography import BeamMap
>>> u = (np.arange(4) - 2) * 1e-3
>>> beam = BeamMap(np.ones((4, 4)) * (1 + 2j), u, u, 12e9)
>>> rec = BeamMapRecord(beam, telescope="demo", time_utc="2026-12-01T03:00:00Z",
...                     elevation_deg=50.0, centre_az_deg=180.0, sample_time_s=0.1,
...                     source="beacon")
>>> path = pathlib.Path(tempfile.mkdtemp()) / "beam.txt"
>>> _ = write_beam_map(path, rec)
>>> back = read_beam_map(path)
>>> back.elevation_deg, bool(np.array_equal(back.beam.values, beam.values))
(50.0, True)
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np

from dishsurf.errors import InputError
from dishsurf.holography.beammap import BeamMap, MapConvention
from dishsurf.holography.gridding import BeamSamples, raster_axis

__all__ = [
    "BEAMMAP_FORMAT",
    "BeamMapRecord",
    "beam_map_fits_bytes",
    "beam_map_text",
    "read_beam_map",
    "read_power_raster",
    "write_beam_map",
]

BEAMMAP_FORMAT = "dishsurf-beammap/1"
_FITS_TABLE = "SAMPLES"
# key -> (kind, required); kinds: "str", "num" (finite float), "sign", "bool", "time".
_KEYS = {
    "format": ("str", True),
    "telescope": ("str", True),
    "frequency_hz": ("num", True),
    "elevation_deg": ("num", True),
    "centre_az_deg": ("num", True),
    "time_utc": ("time", True),
    "sample_time_s": ("num", True),
    "source": ("str", True),
    "source_distance_m": ("num", False),
    "snr": ("num", False),
    "sampling": ("str", True),
    "raster_n_u": ("num", False),
    "raster_n_v": ("num", False),
    "raster_step_u": ("num", False),
    "raster_step_v": ("num", False),
    "near_field_corrected": ("bool", False),
    "phase_sign": ("sign", True),
    "u_sign": ("sign", True),
    "v_sign": ("sign", True),
    "swap_uv": ("bool", True),
    "defocus_sign": ("sign", True),
}
# Ranges of the numbers: (low, high, low included).
_RANGES = {
    "frequency_hz": (0.0, math.inf, False),
    "elevation_deg": (0.0, 90.0, True),
    "centre_az_deg": (0.0, 360.0, True),
    "sample_time_s": (0.0, math.inf, False),
    "source_distance_m": (0.0, math.inf, False),
    "snr": (0.0, math.inf, False),
    "raster_n_u": (4.0, 1e6, True),
    "raster_n_v": (4.0, 1e6, True),
    "raster_step_u": (0.0, 1.0, False),
    "raster_step_v": (0.0, 1.0, False),
}
_RASTER_KEYS = ("raster_n_u", "raster_n_v", "raster_step_u", "raster_step_v")
_UNIT_WORDS = {"hz", "ghz", "mhz", "khz", "deg", "rad", "s", "ms", "m", "km", "mm", "db"}
_COLUMNS = ("kind", "u", "v", "time_index", "re", "im", "amplitude", "phase_deg", "ref_amplitude")
_NUMERIC = ("u", "v", "time_index", "re", "im", "amplitude", "phase_deg", "ref_amplitude")


@dataclass(frozen=True)
class BeamMapRecord:
    """A beam map with where, when and how it was taken.

    Attributes
    ----------
    beam : dishsurf.holography.BeamMap or BeamSamples
        The complex raster (or scattered samples and their raster), its axes,
        frequency, boresight references, source distance, SNR and sign convention.
    telescope : str
        The description's name.
    time_utc : str
        Start of the map, ISO 8601 UTC.
    elevation_deg, centre_az_deg : float, deg
        Direction of the map centre.
    sample_time_s : float, s
        Time per sample of the raster's clock.
    source : str
        What was observed.
    reference_amplitude : (n_v, n_u) or (M,) ndarray, optional
        The reference channel's amplitude at every map sample.
    near_field_corrected : bool
        The phases were already corrected for the source distance.
    """

    beam: BeamMap
    telescope: str
    time_utc: str
    elevation_deg: float
    centre_az_deg: float
    sample_time_s: float
    source: str
    reference_amplitude: np.ndarray | None = None
    near_field_corrected: bool = False

    def __post_init__(self):
        if not isinstance(self.beam, BeamMap | BeamSamples):
            raise InputError(f"expected a BeamMap or BeamSamples, got {type(self.beam).__name__}")
        meta = {k: v for k, v in self.meta().items() if v is not None}
        _checked_meta("record", {k: (str(v), None) for k, v in meta.items()})
        ref = self.reference_amplitude
        if ref is not None:
            ref = np.asarray(ref, dtype=float)
            if ref.shape != self.beam.values.shape or not np.all(np.isfinite(ref)):
                raise InputError(
                    f"reference_amplitude must be {self.beam.values.shape} finite values, "
                    f"got {ref.shape}"
                )
            object.__setattr__(self, "reference_amplitude", ref)

    def meta(self):
        """The file's keys and their values (None: left out), in the file's order."""
        b, c = self.beam, self.beam.convention
        scattered = isinstance(b, BeamSamples)
        raster = {k: None for k in _RASTER_KEYS}
        if scattered:
            raster = {
                "raster_n_u": b.raster_u.size,
                "raster_n_v": b.raster_v.size,
                # The sample after the centre is 1 * step exactly (raster_axis).
                "raster_step_u": float(b.raster_u[b.raster_u.size // 2 + 1]),
                "raster_step_v": float(b.raster_v[b.raster_v.size // 2 + 1]),
            }
        return {
            "format": BEAMMAP_FORMAT,
            "telescope": self.telescope,
            "frequency_hz": float(b.frequency_hz),
            "elevation_deg": float(self.elevation_deg),
            "centre_az_deg": float(self.centre_az_deg),
            "time_utc": self.time_utc,
            "sample_time_s": float(self.sample_time_s),
            "source": self.source,
            "source_distance_m": b.source_distance_m,
            "snr": b.snr,
            "sampling": "scattered" if scattered else "grid",
            **raster,
            "near_field_corrected": "true" if self.near_field_corrected else None,
            "phase_sign": c.phase_sign,
            "u_sign": c.u_sign,
            "v_sign": c.v_sign,
            "swap_uv": "true" if c.swap_uv else "false",
            "defocus_sign": c.defocus_sign,
        }


def _cell(value):
    """A number at full precision (the shortest repr that round-trips)."""
    if isinstance(value, int | np.integer):
        return str(int(value))
    return repr(float(value))


def _columns(rec):
    """The table's columns: map rows (row-major), then the boresight rows."""
    b = rec.beam
    if isinstance(b, BeamSamples):
        gu, gv, t = b.u, b.v, b.time
    else:
        gu, gv = np.meshgrid(b.u, b.v)
        t = np.arange(b.values.size, dtype=float)
    n_b = b.boresight.size
    cols = {
        "kind": ["map"] * b.values.size + ["boresight"] * n_b,
        "u": np.concatenate([gu.ravel(), np.zeros(n_b)]),
        "v": np.concatenate([gv.ravel(), np.zeros(n_b)]),
        "time_index": np.concatenate([t, b.boresight_time]),
        "re": np.concatenate([b.values.real.ravel(), b.boresight.real]),
        "im": np.concatenate([b.values.imag.ravel(), b.boresight.imag]),
    }
    if rec.reference_amplitude is not None:
        cols["ref_amplitude"] = np.concatenate(
            [rec.reference_amplitude.ravel(), np.full(n_b, np.nan)]
        )
    return cols


def beam_map_text(rec):
    """The text encoding of a record (see the module docstring).

    Parameters
    ----------
    rec : BeamMapRecord
        The map and its provenance.

    Returns
    -------
    str
    """
    buf = io.StringIO()
    buf.write(f"# {BEAMMAP_FORMAT}: a complex holography beam map (docs/holography.md)\n")
    for key, value in rec.meta().items():
        if value is not None:
            buf.write(f"# {key}={_cell(value) if isinstance(value, float) else value}\n")
    cols = _columns(rec)
    out = csv.writer(buf, lineterminator="\n")
    out.writerow(list(cols))
    kinds = cols["kind"]
    for k in range(len(kinds)):
        row = [kinds[k]]
        for name in list(cols)[1:]:
            x = cols[name][k]
            row.append("" if (name == "ref_amplitude" and kinds[k] != "map") else _cell(x))
        out.writerow(row)
    return buf.getvalue()


def beam_map_fits_bytes(rec):
    """The FITS encoding of a record (see the module docstring).

    Parameters
    ----------
    rec : BeamMapRecord
        The map and its provenance.

    Returns
    -------
    bytes
    """
    from astropy.io import fits

    primary = fits.PrimaryHDU()
    for key, value in rec.meta().items():
        if value is not None:
            primary.header[f"HIERARCH {key}"] = value
    cols = _columns(rec)
    n = len(cols["kind"])
    table = [fits.Column(name="kind", format="9A", array=np.array(cols["kind"], dtype="U9"))]
    table += [
        fits.Column(name=k, format="D", array=np.asarray(cols[k], dtype=np.float64))
        for k in list(cols)[1:]
    ]
    hdu = fits.BinTableHDU.from_columns(table, name=_FITS_TABLE, nrows=n)
    buf = io.BytesIO()
    fits.HDUList([primary, hdu]).writeto(buf)
    return buf.getvalue()


def write_beam_map(path, rec, *, option=None):
    """Write a record atomically: FITS for ``.fits`` / ``.fit``, else text.

    Parameters
    ----------
    path : str or Path
        The file.
    rec : BeamMapRecord
        The map and its provenance.
    option : str, optional
        The option that named ``path``, for messages.

    Returns
    -------
    Path
    """
    from dishsurf.io.atomic import write_bytes, write_text

    path = Path(path)
    if path.suffix.lower() in (".fits", ".fit"):
        return write_bytes(path, beam_map_fits_bytes(rec), option=option)
    return write_text(path, beam_map_text(rec), option=option)


def read_beam_map(path):
    """Read a ``dishsurf-beammap/1`` file, text or FITS.

    Parameters
    ----------
    path : str or Path
        The file.

    Returns
    -------
    BeamMapRecord

    Raises
    ------
    InputError
        One line naming the file and the line, key or column: a missing or unknown
        key, a key in the wrong unit, a number out of range or not finite, a ragged
        raster, an unknown format version.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"no such file: {p}" if not p.exists() else f"{p} is not a file")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read {p}: {exc.strerror or exc}") from None
    if data.startswith(b"SIMPLE  ="):
        meta, cols = _parse_fits(p.name, data)
    else:
        meta, cols = _parse_text(p.name, data)
    return _record(p.name, meta, cols)


def _parse_text(name, data):
    """``{key: (text, line)}`` and ``{column: [(text, line), ...]}`` of a text file."""
    if b"\x00" in data:
        raise InputError(f"{name}: a NUL byte, expected a text beam map (or FITS)")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    meta, header, rows = {}, None, []
    for number, line in enumerate(lines, start=1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            key, eq, value = s[1:].partition("=")
            if not eq:
                continue  # a free comment
            key = key.strip()
            if key in meta:
                raise InputError(f"{name} line {number}: {key} again (first on line "
                                 f"{meta[key][1]}), expected each key once")  # fmt: skip
            meta[key] = (value.strip(), number)
            continue
        try:
            fields = [f.strip() for f in next(csv.reader([line]))]
        except csv.Error as exc:
            raise InputError(f"{name} line {number}: not CSV ({exc})") from None
        if header is None:
            header = (fields, number)
        else:
            if len(fields) != len(header[0]):
                raise InputError(
                    f"{name} line {number}: {len(fields)} fields, expected {len(header[0])} "
                    f"like the header on line {header[1]}"
                )
            rows.append((fields, number))
    if header is None:
        raise InputError(f"{name}: no header line, expected the columns u, v, re, im")
    names, line = header
    for i, h in enumerate(names):
        if h not in _COLUMNS:
            raise InputError(
                f"{name} line {line}: column {h!r}, expected some of {', '.join(_COLUMNS)}"
            )
        if h in names[:i]:
            raise InputError(f"{name} line {line}: column {h!r} twice, expected once")
    cols = {h: [(r[i], n) for r, n in rows] for i, h in enumerate(names)}
    return meta, cols


def _parse_fits(name, data):
    """The same of a FITS file: header cards and the SAMPLES table's columns."""
    import warnings

    from astropy.io import fits

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with fits.open(io.BytesIO(data), memmap=False) as hdul:
                hdul.verify("exception")
                meta = {
                    card.keyword.lower(): (_fits_value(card.value), None)
                    for card in hdul[0].header.cards
                    if card.keyword and card.keyword not in _FITS_OWN
                }
                if _FITS_TABLE not in hdul:
                    raise InputError(f"{name}: no {_FITS_TABLE} table, expected the samples")
                table = hdul[_FITS_TABLE].data
                cols = {}
                for col in hdul[_FITS_TABLE].columns.names:
                    values = table[col]
                    cols[col] = [(_fits_cell(x), None) for x in values]
    except InputError:
        raise
    except Exception as exc:  # astropy raises many kinds for a damaged file
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"{name}: not a readable FITS beam map ({message})") from None
    return meta, cols


_FITS_OWN = ("SIMPLE", "BITPIX", "NAXIS", "EXTEND", "COMMENT", "HISTORY")


def _fits_value(value):
    """A header card's value as the text reader would see it."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _fits_cell(x):
    """A FITS table cell as the text reader would see it (full precision)."""
    if isinstance(x, bytes | str | np.str_ | np.bytes_):
        return x.decode() if isinstance(x, bytes) else str(x)
    v = float(x)
    return "" if math.isnan(v) else repr(v)


def _where(name, line, key):
    return f"{name} line {line}: {key}" if line else f"{name}: {key}"


def _checked_meta(name, meta):
    """The keys' values, typed and checked; ``meta`` is ``{key: (text, line)}``."""
    out = {}
    for key, (text, line) in meta.items():
        if key not in _KEYS:
            base, _, unit = key.rpartition("_")
            same = [k for k in _KEYS if base and k.rpartition("_")[0] == base]
            if same and unit.lower() in _UNIT_WORDS:
                raise InputError(
                    f"{_where(name, line, key)} is in the wrong unit, expected {same[0]}"
                )
            raise InputError(f"{_where(name, line, key)} is not a key of {BEAMMAP_FORMAT}")
        out[key] = _typed(name, line, key, text)
    if "format" in out and out["format"] != BEAMMAP_FORMAT:
        raise InputError(f"{name}: format {out['format']!r}, expected {BEAMMAP_FORMAT!r}")
    missing = [k for k, (_, req) in _KEYS.items() if req and k not in out]
    if missing:
        raise InputError(f"{name}: key {missing[0]} missing ({len(missing)} missing in all)")
    if out["sampling"] not in ("grid", "scattered"):
        raise InputError(f"{name}: sampling {out['sampling']!r}, expected 'grid' or 'scattered'")
    given = [k for k in _RASTER_KEYS if k in out]
    if out["sampling"] == "grid" and given:
        raise InputError(f"{name}: {given[0]} with sampling 'grid', expected it with 'scattered'")
    if out["sampling"] == "scattered":
        missing = [k for k in _RASTER_KEYS if k not in out]
        if missing:
            raise InputError(
                f"{name}: key {missing[0]} missing, expected with sampling 'scattered'"
            )
        for key in ("raster_n_u", "raster_n_v"):
            if out[key] != int(out[key]) or int(out[key]) % 2:
                raise InputError(f"{name}: {key} is {out[key]:g}, expected an even count")
    return out


def _typed(name, line, key, text):
    kind = _KEYS[key][0]
    where = _where(name, line, key)
    if kind == "str":
        if not text or "\n" in text:
            raise InputError(f"{where} is empty, expected a text")
        return text
    if kind == "time":
        try:
            t = datetime.fromisoformat(text)
        except ValueError:
            t = None
        if t is None or t.utcoffset() is None or t.utcoffset().total_seconds() != 0:
            raise InputError(
                f"{where} is {text!r}, expected an ISO 8601 UTC time such as 2026-12-01T03:00:00Z"
            )
        return text
    if kind == "bool":
        if text.lower() not in ("true", "false"):
            raise InputError(f"{where} is {text!r}, expected true or false")
        return text.lower() == "true"
    value = _number(text)
    if kind == "sign":
        if value not in (1.0, -1.0):
            raise InputError(f"{where} is {text!r}, expected +1 or -1")
        return int(value)
    if value is None or not math.isfinite(value):
        raise InputError(f"{where} is {text!r}, expected a finite number")
    lo, hi, closed = _RANGES.get(key, (-math.inf, math.inf, True))
    if not ((lo <= value if closed else lo < value) and value <= hi):
        raise InputError(f"{where} is {text!r}, expected {lo:g} {'to' if closed else '<'} {hi:g}")
    return value


def _number(text):
    """A float from ASCII text, or None."""
    if not text.isascii() or "_" in text:
        return None
    try:
        return float(text)
    except ValueError:
        return None


def _column(name, cols, key, rows):
    """The numeric column ``key`` at ``rows`` (finite), with the line of a bad cell."""
    out = np.empty(len(rows))
    for k, r in enumerate(rows):
        text, line = cols[key][r]
        value = _number(text)
        if value is None or not math.isfinite(value):
            shown = f"{text!r}" if text else "empty"
            where = f"{name} line {line}" if line else f"{name}: row {r + 1}"
            raise InputError(f"{where}: column {key} is {shown}, expected a finite number")
        out[k] = value
    return out


def _record(name, meta, cols):
    """Assemble and check a record from the parsed keys and columns."""
    m = _checked_meta(name, meta)
    n = len(next(iter(cols.values()))) if cols else 0
    for need in ("u", "v"):
        if need not in cols:
            raise InputError(f"{name}: column {need} missing, expected u, v, re, im")
    polar = "amplitude" in cols or "phase_deg" in cols
    pair = ("amplitude", "phase_deg") if polar else ("re", "im")
    if polar and ("re" in cols or "im" in cols):
        raise InputError(f"{name}: columns re, im and amplitude, phase_deg, expected one pair")
    for need in pair:
        if need not in cols:
            raise InputError(f"{name}: column {need} missing, expected {pair[0]} and {pair[1]}")
    kinds = [t for t, _ in cols["kind"]] if "kind" in cols else ["map"] * n
    for k, kind in enumerate(kinds):
        if kind not in ("map", "boresight"):
            line = cols["kind"][k][1]
            where = f"{name} line {line}" if line else f"{name}: row {k + 1}"
            raise InputError(f"{where}: column kind is {kind!r}, expected map or boresight")
    rows_map = [k for k, t in enumerate(kinds) if t == "map"]
    rows_b = [k for k, t in enumerate(kinds) if t == "boresight"]
    a, b = (_column(name, cols, c, rows_map) for c in pair)
    values = a * np.exp(1j * np.radians(b)) if polar else a + 1j * b
    u, v = _column(name, cols, "u", rows_map), _column(name, cols, "v", rows_map)
    if rows_b and "time_index" not in cols:
        raise InputError(f"{name}: boresight rows without the column time_index")
    bore = np.zeros(0, complex)
    bore_t = np.zeros(0)
    if rows_b:
        ba, bb = (_column(name, cols, c, rows_b) for c in pair)
        bore = ba * np.exp(1j * np.radians(bb)) if polar else ba + 1j * bb
        bore_t = _column(name, cols, "time_index", rows_b)
    if m["sampling"] == "scattered":
        return _scattered_record(name, m, cols, rows_map, (u, v, values), (bore, bore_t))
    grid_u, iu = np.unique(u, return_inverse=True)
    grid_v, iv = np.unique(v, return_inverse=True)
    cell = iv * grid_u.size + iu
    counts = np.bincount(cell, minlength=grid_u.size * grid_v.size)
    if np.any(counts != 1):
        raise InputError(
            f"{name}: ragged raster: {len(rows_map)} map samples on {grid_u.size} u x "
            f"{grid_v.size} v values ({int(np.sum(counts == 0))} cells empty, "
            f"{int(np.sum(counts > 1))} repeated), expected every (u, v) once"
        )
    raster = np.empty(grid_u.size * grid_v.size, complex)
    raster[cell] = values
    raster = raster.reshape(grid_v.size, grid_u.size)
    if "time_index" in cols and rows_map:
        t = _column(name, cols, "time_index", rows_map)
        if not np.array_equal(t, cell.astype(float)):
            bad = int(np.flatnonzero(t != cell)[0])
            line = cols["time_index"][rows_map[bad]][1]
            where = f"{name} line {line}" if line else f"{name}: row {rows_map[bad] + 1}"
            raise InputError(
                f"{where}: column time_index is {t[bad]:g}, expected {cell[bad]} (row-major raster)"
            )
    ref = None
    if "ref_amplitude" in cols and rows_map:
        ref_flat = np.empty(raster.size)
        ref_flat[cell] = _column(name, cols, "ref_amplitude", rows_map)
        ref = ref_flat.reshape(raster.shape)
    try:
        beam = BeamMap(
            raster,
            grid_u,
            grid_v,
            m["frequency_hz"],
            bore,
            bore_t,
            source_distance_m=m.get("source_distance_m"),
            snr=m.get("snr"),
            convention=_convention(m),
        )
        return _with_provenance(beam, m, ref)
    except InputError as exc:
        raise InputError(f"{name}: {exc}") from None


def _convention(m):
    return MapConvention(
        phase_sign=m["phase_sign"],
        u_sign=m["u_sign"],
        v_sign=m["v_sign"],
        swap_uv=m["swap_uv"],
        defocus_sign=m["defocus_sign"],
    )


def _with_provenance(beam, m, ref):
    return BeamMapRecord(
        beam,
        telescope=m["telescope"],
        time_utc=m["time_utc"],
        elevation_deg=m["elevation_deg"],
        centre_az_deg=m["centre_az_deg"],
        sample_time_s=m["sample_time_s"],
        source=m["source"],
        reference_amplitude=ref,
        near_field_corrected=bool(m.get("near_field_corrected", False)),
    )


def _scattered_record(name, m, cols, rows_map, samples, boresight):
    """A record of scattered samples (``sampling=scattered``)."""
    u, v, values = samples
    t = None
    if "time_index" in cols and rows_map:
        t = _column(name, cols, "time_index", rows_map)
    ref = None
    if "ref_amplitude" in cols and rows_map:
        ref = _column(name, cols, "ref_amplitude", rows_map)
    try:
        beam = BeamSamples(
            u,
            v,
            values,
            raster_axis(m["raster_n_u"], m["raster_step_u"]),
            raster_axis(m["raster_n_v"], m["raster_step_v"]),
            m["frequency_hz"],
            time=t,
            boresight=boresight[0],
            boresight_time=boresight[1],
            source_distance_m=m.get("source_distance_m"),
            snr=m.get("snr"),
            convention=_convention(m),
        )
        return _with_provenance(beam, m, ref)
    except InputError as exc:
        raise InputError(f"{name}: {exc}") from None


def read_power_raster(path):
    """Read a raster power map in plain text: ``u`` (rad), ``v`` (rad), power per line.

    The SRT out-of-focus maps' layout (``tests/data/srt-oof-2019-04-26``): three
    tab- (or blank-) separated columns, no header, ``#`` comments skipped. The rows
    may come in any order (the SRT files run ``v`` fastest); they must fill a regular
    ``(u, v)`` grid once each.

    Parameters
    ----------
    path : str or Path
        The file.

    Returns
    -------
    u, v : (n_u,), (n_v,) ndarray, rad
        The grid's axes, increasing.
    power : (n_v, n_u) ndarray
        Row ``i`` is ``v[i]``, column ``j`` is ``u[j]`` (uncalibrated units).

    Raises
    ------
    InputError
        One line naming the file and the line: not three numbers, a value not finite,
        a grid that is not regular, a point twice or missing.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"no such file: {p}" if not p.exists() else f"{p} is not a file")
    try:
        text = p.read_bytes().decode("utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read {p} as text: {exc}") from None
    rows, lines = [], []
    for number, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        fields = s.split()
        values = [_number(f) for f in fields]
        if len(fields) != 3 or any(v is None or not math.isfinite(v) for v in values):
            raise InputError(
                f"{p.name} line {number}: {s[:40]!r}, expected three finite numbers u, v, power"
            )
        rows.append(values)
        lines.append(number)
    if len(rows) < 4:
        raise InputError(f"{p.name}: {len(rows)} samples, expected a raster of at least 2 x 2")
    data = np.array(rows)
    u_axis = _raster_axis(p.name, data[:, 0], "u")
    v_axis = _raster_axis(p.name, data[:, 1], "v")
    if len(u_axis) * len(v_axis) != len(data):
        raise InputError(
            f"{p.name}: {len(data)} samples on a {len(u_axis)} x {len(v_axis)} grid, "
            "expected each (u, v) once"
        )
    iu = np.searchsorted(u_axis, data[:, 0] - 1e-9 * _step(u_axis))
    iv = np.searchsorted(v_axis, data[:, 1] - 1e-9 * _step(v_axis))
    power = np.full((len(v_axis), len(u_axis)), np.nan)
    seen = np.zeros(power.shape, bool)
    for k, (i, j) in enumerate(zip(iv, iu, strict=True)):
        if seen[i, j]:
            raise InputError(
                f"{p.name} line {lines[k]}: (u, v) already given, expected each grid point once"
            )
        seen[i, j] = True
        power[i, j] = data[k, 2]
    return u_axis, v_axis, power


def _step(axis):
    return float(np.median(np.diff(axis))) if len(axis) > 1 else 1.0


def _raster_axis(name, column, key):
    """The sorted distinct values of a raster column, checked evenly spaced."""
    values = np.sort(column)
    span = values[-1] - values[0]
    if not span > 0:
        raise InputError(f"{name}: column {key} takes one value, expected a raster")
    # Values that agree to 1e-6 of the span are one grid line (the files round).
    breaks = np.flatnonzero(np.diff(values) > 1e-6 * span)
    axis = np.array([g.mean() for g in np.split(values, breaks + 1)])
    d = np.diff(axis)
    if len(axis) < 2 or np.ptp(d) > 0.1 * np.mean(d):  # 1e-6 rad rounding: ~3 %
        raise InputError(f"{name}: column {key} is not evenly spaced, expected a regular raster")
    return axis
