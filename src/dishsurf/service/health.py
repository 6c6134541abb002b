"""The health of cameras and actuators as the latest measurement saw them.

The latest measurement is that of the measured epoch acquired last (times compared
parsed, as :func:`dishsurf.service.export.series` does). Cameras come from the archive's
camera health table; actuators from the measurement's ``actuators.csv``
(:data:`dishsurf.actuators.corrections.CSV_COLUMNS`: deviation, sigma, stroke and
position in mm), a value the table writes ``nan`` given as None; a row that does not
read is named, not answered, and a table that does not read at all is an
:class:`~dishsurf.errors.InputError`.
"""

from __future__ import annotations

import csv
import io
import math

import sqlalchemy as sa

from dishsurf.errors import InputError
from dishsurf.io.products import ACTUATORS_CSV
from dishsurf.service.archive import camera_health, epochs, measurements
from dishsurf.service.export import parse_utc

__all__ = ["actuator_health", "camera_status", "latest_measurement"]

_MM = ("deviation_mm", "sigma_mm", "stroke_mm", "position_mm")


def latest_measurement(archive):
    """``(measurement id, epoch id, time_utc, product folder)`` of the latest, or None."""
    q = sa.select(
        measurements.c.id, epochs.c.content_id, epochs.c.time_utc, measurements.c.product_folder
    ).join(epochs, measurements.c.epoch_id == epochs.c.content_id)
    with archive.engine.connect() as conn:
        found = conn.execute(q).all()
    if not found:
        return None
    return max(found, key=lambda r: (parse_utc(r[2]), r[1]))


def _head(row):
    return {"epoch_id": row[1], "time_utc": parse_utc(row[2]).isoformat().replace("+00:00", "Z")}


def camera_status(archive):
    """The latest measurement's cameras: ``{"epoch_id", "time_utc", "cameras"}``, or None.

    ``cameras``: ``{"camera", "ok", "reason"}`` each, by camera id.
    """
    row = latest_measurement(archive)
    if row is None:
        return None
    q = (
        sa.select(camera_health.c.camera, camera_health.c.ok, camera_health.c.reason)
        .where(camera_health.c.measurement_id == row[0])
        .order_by(camera_health.c.camera)
    )
    with archive.engine.connect() as conn:
        cams = [{"camera": c, "ok": bool(ok), "reason": r} for c, ok, r in conn.execute(q)]
    return _head(row) | {"cameras": cams}


def _mm(text):
    """A length cell, mm: None for ``nan``; InputError for a cell that is no number."""
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise InputError(f"{text!r} is not a number") from None
    return v if math.isfinite(v) else None


def _actuator(r):
    """One row read: ``(actuator, None)``, or ``(None, why it does not read)``."""
    if None in r:
        return None, f"{len(r[None])} cells more than the header's"
    if None in r.values():
        return None, "fewer cells than the header's"
    if not r["id"]:
        return None, "no id"
    out = {"id": r["id"], "flags": r["flags"]}
    for k in _MM:
        try:
            out[k] = _mm(r[k])
        except InputError as exc:
            return None, f"{k} {exc}; expected a length in mm or nan"
    return out, None


def _read_table(path):
    """The rows of an actuator table, by column name, and their line numbers.

    Raises
    ------
    InputError
        A table that does not read as text CSV or lacks a column health reports.
    """
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path.name} is not UTF-8 text ({exc.reason})") from None
    kept = [(n, line) for n, line in enumerate(io.StringIO(text), 1) if not line.startswith("#")]
    reader = csv.DictReader(io.StringIO("".join(line for _, line in kept)))
    try:
        # The file's line number of each row's last line (the reader counts the body's).
        rows = [(kept[reader.line_num - 1][0], r) for r in reader]
    except csv.Error as exc:
        raise InputError(f"{path.name} does not read as CSV: {exc}") from None
    missing = [k for k in ("id", *_MM, "flags") if k not in (reader.fieldnames or ())]
    if missing:
        raise InputError(
            f"{path.name} has no column {', '.join(missing)}; expected the columns of "
            "dishsurf.actuators.corrections.CSV_COLUMNS"
        )
    return rows


def actuator_health(archive):
    """The latest measurement's actuators, or None (no measurement, or no actuator table).

    A row that does not read (a length cell neither a number nor ``nan``, a row
    shorter or longer than the header, no id) is named in ``malformed`` and the others
    are answered.

    Returns
    -------
    dict or None
        ``{"epoch_id", "time_utc", "actuators", "malformed"}``; ``actuators``: ``{"id",
        "deviation_mm", "sigma_mm", "stroke_mm", "position_mm", "flags"}`` each, in
        the table's order; ``malformed``: ``{"line", "id", "reason"}`` each (``line``
        the file's, from 1; ``id`` None when the row has none).

    Raises
    ------
    InputError
        The table as a whole does not read (not UTF-8 CSV, a column missing).
    """
    row = latest_measurement(archive)
    if row is None:
        return None
    path = archive.root / row[3] / ACTUATORS_CSV
    if not path.is_file():
        return None
    acts, malformed = [], []
    for line, r in _read_table(path):
        got, why = _actuator(r)
        if got is not None:
            acts.append(got)
        else:
            malformed.append({"line": line, "id": r.get("id") or None, "reason": why})
    return _head(row) | {"actuators": acts, "malformed": malformed}
