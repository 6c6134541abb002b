"""A stroke set proposed from an archived measurement's actuator table.

The worker archives each measurement's ``actuators.csv`` (one row per actuator: the
stroke that cancels the deviation seen and the position it commands, clipped to the
travel, mm; flags ``clipped`` and ``undetermined``). :func:`stroke_set_from_measurement`
turns it into a :class:`~dishsurf.service.handoff.StrokeSet` for the controller, as an
operator would post one:

* the positions commanded are the table's ``position_mm`` (clipped as it says);
* they are proposed from the positions the measurement was solved from: mid-range
  (zero) when its provenance names no actuator positions, as the service measures;
  the dry run's stale check then compares those with the controller's, so a surface
  that stood elsewhere when the epoch was taken is not moved by its strokes;
* a set is refused when the audit log records a move of the surface (an apply, a
  rollback, a controller's acknowledgement) newer than the epoch's time less
  :data:`CLOCK_SKEW_S`: the surface may then have been elsewhere when the epoch was
  taken, and be back at zero now, which the stale check cannot tell (moved, measured,
  rolled back: the strokes measured from the moved surface would be applied to zero);
* an actuator the solve did not determine, or with no finite position, is left where
  it is: stroke 0 and disabled;
* the elevation and temperature are its epoch's, the limits and expiry the hand-off's.
"""

from __future__ import annotations

import csv
import io
import json
import math
from datetime import datetime, timedelta

import numpy as np
import sqlalchemy as sa

from dishsurf.errors import InputError
from dishsurf.io.products import ACTUATORS_CSV
from dishsurf.service.archive import audit
from dishsurf.service.handoff import StrokeSet

__all__ = [
    "CLOCK_SKEW_S",
    "MOVES",
    "move_since",
    "read_actuator_table",
    "stroke_set_from_measurement",
]

# The audit actions after which the surface may stand elsewhere than before.
MOVES = ("strokes-applied", "strokes-rolled-back", "strokes-acknowledged")
# The epoch's time is the acquisition computer's clock, the audit's the service's: a
# move up to this much before the epoch's time is taken as after it, s.
CLOCK_SKEW_S = 60.0


def _float(text, where):
    try:
        return float(text)
    except (TypeError, ValueError):
        raise InputError(f"{where}: {text!r} is not a number; expected mm") from None


def read_actuator_table(path):
    """The rows of a measurement's ``actuators.csv``: id -> (stroke m, position m, flags).

    Parameters
    ----------
    path : Path
        The file (``#`` comment lines before the column names).

    Returns
    -------
    dict
        In the file's order; NaN where the file says ``nan``.

    Raises
    ------
    InputError
        No such file, a column missing, a value that is no number, an id twice.
    """
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: no actuator table ({exc.__class__.__name__})") from None
    body = "".join(line for line in io.StringIO(text) if not line.startswith("#"))
    reader = csv.DictReader(io.StringIO(body))
    need = {"id", "stroke_mm", "position_mm", "flags"}
    if not need <= set(reader.fieldnames or ()):
        raise InputError(f"{path}: expected the columns {sorted(need)}")
    out = {}
    for n, row in enumerate(reader, start=2):
        where = f"{path} row {n}"
        if row["id"] in out:
            raise InputError(f"{where}: actuator {row['id']} twice")
        stroke = _float(row["stroke_mm"], where) * 1e-3
        position = _float(row["position_mm"], where) * 1e-3
        out[row["id"]] = (stroke, position, (row["flags"] or "").split(";"))
    return out


def _utc(text):
    return datetime.fromisoformat(text.replace("Z", "+00:00"))


def move_since(engine, time_utc, *, skew_s=None):
    """The newest audit entry of a surface move after ``time_utc - skew_s``, or None.

    Parameters
    ----------
    engine : sqlalchemy.engine.Engine
        The archive's (its ``audit`` table).
    time_utc : str
        An epoch's time, ISO 8601.
    skew_s : float, optional
        The clocks' allowance, s (default :data:`CLOCK_SKEW_S`).

    Returns
    -------
    dict or None
        ``seq``, ``time_utc``, ``action``, ``subject`` of the entry.
    """
    skew = CLOCK_SKEW_S if skew_s is None else skew_s
    since = _utc(time_utc) - timedelta(seconds=skew)
    q = (
        sa.select(audit.c.seq, audit.c.time_utc, audit.c.action, audit.c.subject)
        .where(audit.c.action.in_(MOVES))
        .order_by(audit.c.seq.desc())
        .limit(1)
    )
    with engine.connect() as conn:
        row = conn.execute(q).mappings().first()
    # Entries are appended one at a time, so the newest by number is the newest in time.
    return None if row is None or _utc(row["time_utc"]) < since else dict(row)


def stroke_set_from_measurement(
    folder, epoch, *, ids, limits, expiry_s, engine=None, skew_s=None, now=None
):
    """The stroke set of an archived measurement (see the module docstring).

    Parameters
    ----------
    folder : Path
        The measurement's product folder (``summary.json``, ``actuators.csv``).
    epoch : dict
        Its epoch's row: ``content_id``, ``time_utc``, ``elevation_deg``,
        ``temperature_c``.
    ids : sequence of str
        The controller's actuators, in its order.
    limits : dishsurf.service.handoff.CheckLimits
        The limits its dry run applies.
    expiry_s : float
        The set's lifetime, s.
    engine : sqlalchemy.engine.Engine, optional
        The archive's, whose audit log is searched for a move since the epoch
        (:func:`move_since`); None: not searched (the caller has).
    skew_s : float, optional
        The clocks' allowance, s (default :data:`CLOCK_SKEW_S`).
    now : datetime, optional
        Its creation time (default now, UTC).

    Returns
    -------
    StrokeSet

    Raises
    ------
    InputError
        No summary or actuator table that reads, a table without an actuator of the
        controller or with a position that differs from its stroke without being
        clipped, an epoch without elevation, a measurement solved from named
        actuator positions, or a move of the surface recorded since the epoch.
    """
    if engine is not None:
        moved = move_since(engine, epoch["time_utc"], skew_s=skew_s)
        if moved is not None:
            skew = CLOCK_SKEW_S if skew_s is None else skew_s
            raise InputError(
                f"epoch {epoch['content_id'][:12]} was taken at {epoch['time_utc']}, and the "
                f"audit log records {moved['action']} {moved['subject'][:12]} at "
                f"{moved['time_utc']} (entry {moved['seq']}; moves up to {skew:g} s before "
                "the epoch count): the surface may have stood elsewhere when it was taken; "
                "expected a measurement taken after the surface's last move"
            )
    try:
        summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
        named = (summary.get("provenance") or {}).get("actuators_now")
    except (OSError, UnicodeDecodeError, ValueError, AttributeError) as exc:
        raise InputError(f"{folder}: summary.json does not read ({exc})") from None
    if named is not None:
        where = named.get("path") if isinstance(named, dict) else named
        raise InputError(
            f"the measurement was solved from the actuator positions in {where}; "
            "expected one solved from mid-range: post its set to /stroke-sets instead"
        )
    table = read_actuator_table(folder / ACTUATORS_CSV)
    missing = [i for i in ids if i not in table]
    if missing:
        raise InputError(
            f"the measurement's actuator table has no {', '.join(missing[:5])}"
            f"{' ...' if len(missing) > 5 else ''}; expected every actuator of the controller"
        )
    el = epoch.get("elevation_deg")
    if el is None or not math.isfinite(el):
        raise InputError(f"epoch {epoch['content_id'][:12]} has no elevation; expected degrees")
    position = np.array([table[i][1] for i in ids])
    stroke = np.array([table[i][0] for i in ids])
    on = np.array([math.isfinite(table[i][1]) and "undetermined" not in table[i][2] for i in ids])
    # From mid-range, a position not clipped is its stroke; else the table was solved
    # from positions its provenance does not name, and the set's "from" would be wrong.
    kept = on & np.array(["clipped" not in table[i][2] for i in ids])
    off = kept & ~(np.abs(position - stroke) <= 1e-9)
    if off.any():
        bad = ids[int(np.flatnonzero(off)[0])]
        raise InputError(
            f"actuator {bad}: position differs from its stroke, not clipped; expected a "
            "table solved from mid-range (zero) positions"
        )
    from_m = np.zeros(len(ids))
    residual_mm = summary.get("residual_half_path_rms_mm")
    return StrokeSet.make(
        epoch_id=epoch["content_id"],
        elevation_rad=math.radians(el),
        temperature_c=epoch.get("temperature_c"),
        from_positions_m=from_m,
        strokes_m=np.where(on, position - from_m, 0.0),
        ids=ids,
        enabled=on,
        limits=limits,
        predicted_residual_m=math.nan if residual_mm is None else residual_mm * 1e-3,
        expiry_s=expiry_s,
        now=now,
    )
