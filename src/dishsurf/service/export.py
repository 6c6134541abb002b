"""Time series of the archive's measurements as a Parquet file.

One row per measured epoch (``what="cameras"``: per epoch and camera), oldest first,
with the epoch's content id, its acquisition time (a UTC timestamp, microseconds),
telescope, elevation and temperature, then the columns of ``what``, each named with
its unit as the products name it:

* ``rms``: ``rms_normal_targets_mm``, ``rms_normal_actuators_mm``,
  ``residual_half_path_rms_mm``, ``reduced_chi2``, ``n_targets_used``,
  ``n_targets_flagged``;
* ``pointing``: ``pointing_el_arcsec``, ``pointing_xel_arcsec`` and their sigmas;
* ``feed``: ``feed_correction_{x,y,z}_mm`` and their sigmas (dish frame);
* ``cameras``: ``camera``, ``ok``, ``reason`` (the camera health table).

A value a summary does not hold is null. The file is written aside and renamed into
place (:func:`dishsurf.io.atomic.atomic_path`).
"""

from __future__ import annotations

import json
from datetime import UTC, datetime

import sqlalchemy as sa

from dishsurf.errors import InputError
from dishsurf.service.archive import camera_health, epochs, measurements

__all__ = ["EXPORTS", "export_series", "parse_utc", "series"]

_FLOAT, _INT = "float64", "int64"


def _pair(key, i):
    return lambda s: (s.get(key) or [None] * 3)[i]


#: Each export's columns: name, Arrow type and how a summary gives its value.
EXPORTS = {
    "rms": [
        (name, kind, lambda s, k=name: s.get(k))
        for name, kind in (
            ("rms_normal_targets_mm", _FLOAT),
            ("rms_normal_actuators_mm", _FLOAT),
            ("residual_half_path_rms_mm", _FLOAT),
            ("reduced_chi2", _FLOAT),
            ("n_targets_used", _INT),
            ("n_targets_flagged", _INT),
        )
    ],
    "pointing": [
        (name, _FLOAT, lambda s, k=name: s.get(k))
        for name in (
            "pointing_el_arcsec",
            "pointing_xel_arcsec",
            "pointing_el_sigma_arcsec",
            "pointing_xel_sigma_arcsec",
        )
    ],
    "feed": [
        (f"feed_correction_{axis}{sig}_mm", _FLOAT, _pair(f"feed_correction{sig}_mm", i))
        for sig in ("", "_sigma")
        for i, axis in enumerate("xyz")
    ],
    "cameras": [],
}


def parse_utc(text, *, option="time"):
    """An ISO 8601 time as an aware UTC datetime (no zone given: UTC).

    Raises
    ------
    InputError
        Not an ISO 8601 time.
    """
    try:
        t = datetime.fromisoformat(text.replace("Z", "+00:00"))
    except (ValueError, AttributeError, TypeError):
        raise InputError(
            f"{option} {text!r} is not a time; expected ISO 8601 such as 2026-06-01T12:00:00Z"
        ) from None
    return t.replace(tzinfo=UTC) if t.tzinfo is None else t.astimezone(UTC)


def series(archive, what, *, since=None, until=None):
    """The rows of an export, oldest first.

    Parameters
    ----------
    archive : dishsurf.service.archive.Archive
        The archive.
    what : str
        A key of :data:`EXPORTS`.
    since, until : datetime, optional
        Epochs acquired at or after ``since`` and before ``until`` (aware, UTC).

    Returns
    -------
    list of dict
    """
    if what not in EXPORTS:
        raise InputError(f"export {what!r} is not known; expected one of {', '.join(EXPORTS)}")
    q = (
        sa.select(
            epochs.c.content_id,
            epochs.c.time_utc,
            epochs.c.telescope,
            epochs.c.elevation_deg,
            epochs.c.temperature_c,
            measurements.c.id,
            measurements.c.summary_json,
        )
        .join(measurements, measurements.c.epoch_id == epochs.c.content_id)
        .order_by(epochs.c.time_utc)
    )
    with archive.engine.connect() as conn:
        found = conn.execute(q).all()
        health = {}
        if what == "cameras":
            for mid, cam, ok, reason in conn.execute(
                sa.select(
                    camera_health.c.measurement_id,
                    camera_health.c.camera,
                    camera_health.c.ok,
                    camera_health.c.reason,
                ).order_by(camera_health.c.camera)
            ):
                health.setdefault(mid, []).append((cam, bool(ok), reason))
    rows = []
    for cid, time_utc, tel, el, temp, mid, summary_text in found:
        # Times are compared parsed: a manifest may write them with other precision.
        t = parse_utc(time_utc)
        if (since is not None and t < since) or (until is not None and t >= until):
            continue
        base = {
            "epoch_id": cid,
            "time_utc": t,
            "telescope": tel,
            "elevation_deg": el,
            "temperature_c": temp,
        }
        if what == "cameras":
            rows += [
                {**base, "camera": c, "ok": ok, "reason": r} for c, ok, r in health.get(mid, ())
            ]
            continue
        summary = json.loads(summary_text)
        rows.append(base | {name: get(summary) for name, _, get in EXPORTS[what]})
    # By the parsed time, as filtered: the text sorts "2026-01-01T01:30:00+02:00"
    # (23:30 UTC the day before) after "2026-01-01T00:00:00Z". Stable: cameras in order.
    rows.sort(key=lambda r: r["time_utc"])
    return rows


def _schema(what):
    import pyarrow as pa

    fields = [
        ("epoch_id", pa.string()),
        ("time_utc", pa.timestamp("us", tz="UTC")),
        ("telescope", pa.string()),
        ("elevation_deg", pa.float64()),
        ("temperature_c", pa.float64()),
    ]
    if what == "cameras":
        fields += [("camera", pa.string()), ("ok", pa.bool_()), ("reason", pa.string())]
    else:
        fields += [(name, getattr(pa, kind)()) for name, kind, _ in EXPORTS[what]]
    return pa.schema(fields, metadata={"format": "dishsurf-export/1", "what": what})


def export_series(archive, what, out, *, since=None, until=None):
    """Write the time series ``what`` to the Parquet file ``out``.

    Parameters
    ----------
    archive : dishsurf.service.archive.Archive
        The archive.
    what : str
        A key of :data:`EXPORTS`.
    out : str or Path
        The file (its folder must exist).
    since, until : datetime, optional
        See :func:`series`.

    Returns
    -------
    int
        Rows written.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    from dishsurf.io.atomic import atomic_path

    rows = series(archive, what, since=since, until=until)
    schema = _schema(what)
    table = pa.Table.from_pylist(rows, schema=schema)
    with atomic_path(out, option="--out") as tmp:
        pq.write_table(table, tmp)
    return len(rows)
