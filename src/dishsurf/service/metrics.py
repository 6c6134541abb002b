"""The service's gauges in Prometheus's text exposition format (version 0.0.4).

Read from the archive at each scrape, so that any process serving the API gives the
same numbers: epochs per state, the age of the last archived epoch (s since it was
archived), the worker's queue (epochs received, not yet claimed), active alarms and
the audit chain's length. No client library: the format is ``# HELP``, ``# TYPE`` and
``name{label="value"} number`` lines.
"""

from __future__ import annotations

from datetime import UTC, datetime

import sqlalchemy as sa

from dishsurf.service.archive import EPOCH_STATES, alarms, audit, epochs
from dishsurf.service.ingest import service_alarms

#: The inbox loop's host conditions (:func:`dishsurf.service.ingest.fault_kind`).
SERVICE_ALARM_KINDS = ("disk-full", "database-unreachable")

__all__ = ["CONTENT_TYPE", "exposition", "gauges"]

#: The media type Prometheus expects of the text format.
CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"


def _age_s(text, now):
    t = datetime.fromisoformat(text.replace("Z", "+00:00"))
    t = t.replace(tzinfo=UTC) if t.tzinfo is None else t
    return (now - t).total_seconds()


def gauges(archive, *, now=None):
    """The gauges' values.

    Parameters
    ----------
    archive : dishsurf.service.archive.Archive
        The archive.
    now : datetime, optional
        Aware UTC; default the clock.

    Returns
    -------
    list of tuple
        ``(name, help, [(labels dict, value), ...])``; the last archived epoch's age is
        NaN while none is archived.
    """
    now = now or datetime.now(UTC)
    waiting = {a["kind"] for a in service_alarms(archive).active()}
    counts = archive.counts()
    with archive.engine.connect() as conn:
        last = conn.execute(
            sa.select(sa.func.max(epochs.c.updated_utc)).where(epochs.c.state == "archived")
        ).scalar()
        active = conn.execute(
            sa.select(sa.func.count()).select_from(alarms).where(alarms.c.cleared_utc.is_(None))
        ).scalar()
        chain = conn.execute(sa.select(sa.func.count()).select_from(audit)).scalar()
    return [
        (
            "dishsurf_epochs",
            "Epochs in the archive, by state.",
            [({"state": s}, counts[s]) for s in EPOCH_STATES],
        ),
        (
            "dishsurf_last_archived_age_seconds",
            "Seconds since the last epoch was archived (NaN: none yet).",
            [({}, float("nan") if last is None else _age_s(last, now))],
        ),
        (
            "dishsurf_queue_length",
            "Epochs received and waiting for the worker.",
            [({}, counts["received"])],
        ),
        ("dishsurf_alarms_active", "Alarms not cleared.", [({}, active)]),
        (
            "dishsurf_service_alarms",
            "Host conditions the inbox loop is waiting out (1: active), by kind.",
            [({"kind": k}, int(k in waiting)) for k in SERVICE_ALARM_KINDS],
        ),
        ("dishsurf_audit_entries", "Entries of the audit chain.", [({}, chain)]),
    ]


def _number(v):
    if v != v:  # NaN
        return "NaN"
    return repr(float(v)) if isinstance(v, float) else str(int(v))


def exposition(archive, *, now=None):
    """The gauges as Prometheus text (see :func:`gauges`)."""
    lines = []
    for name, text, samples in gauges(archive, now=now):
        lines += [f"# HELP {name} {text}", f"# TYPE {name} gauge"]
        for labels, value in samples:
            tag = ",".join(f'{k}="{v}"' for k, v in labels.items())
            lines.append(f"{name}{{{tag}}} {_number(value)}" if tag else f"{name} {_number(value)}")
    return "\n".join(lines) + "\n"
