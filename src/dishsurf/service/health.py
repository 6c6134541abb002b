"""The health of cameras and actuators as the latest measurement saw them.

The latest measurement is that of the measured epoch acquired last (times compared
parsed, as :func:`dishsurf.service.export.series` does). Cameras come from the archive's
camera health table; actuators from the measurement's ``actuators.csv``
(:data:`dishsurf.actuators.corrections.CSV_COLUMNS`: deviation, sigma, stroke and
position in mm), a value the table writes ``nan`` given as None.
"""

from __future__ import annotations

import csv
import io
import math

import sqlalchemy as sa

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
    v = float(text)
    return v if math.isfinite(v) else None


def actuator_health(archive):
    """The latest measurement's actuators, or None (no measurement, or no actuator table).

    Returns
    -------
    dict or None
        ``{"epoch_id", "time_utc", "actuators"}``; ``actuators``: ``{"id",
        "deviation_mm", "sigma_mm", "stroke_mm", "position_mm", "flags"}`` each, in
        the table's order.
    """
    row = latest_measurement(archive)
    if row is None:
        return None
    path = archive.root / row[3] / ACTUATORS_CSV
    if not path.is_file():
        return None
    text = path.read_text(encoding="utf-8")
    body = "".join(line for line in io.StringIO(text) if not line.startswith("#"))
    acts = [
        {"id": r["id"], **{k: _mm(r[k]) for k in _MM}, "flags": r["flags"]}
        for r in csv.DictReader(io.StringIO(body))
    ]
    return _head(row) | {"actuators": acts}
