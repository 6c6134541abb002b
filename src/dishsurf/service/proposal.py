"""A stroke set proposed from an archived measurement's actuator table.

The worker archives each measurement's ``actuators.csv`` (one row per actuator: the
stroke that cancels the deviation seen and the position it commands, clipped to the
travel, mm; flags ``clipped`` and ``undetermined``). :func:`stroke_set_from_measurement`
turns it into a :class:`~dishsurf.service.handoff.StrokeSet` for the controller, as an
operator would post one:

* the table is solved from mid-range (zero) when its provenance names no actuator
  positions, as the service measures: its strokes are moves from where the surface
  stood when the epoch was taken, its positions right only if that was zero;
* the set is proposed from where the surface stood then, as the audit log tells
  (:func:`surface_at`): zero, or the positions of the newest set applied and verified
  (or rolled back to) before the epoch; it commands those plus the table's strokes,
  a clipped actuator no further than the position the table clipped it to (an
  absolute travel limit, solved from zero);
* the dry run's stale check then compares those positions with the controller's, so
  a surface moved since without the service (at the controller) is not moved;
* a set is refused when the audit log records a move of the surface (an apply, a
  rollback, a controller's acknowledgement) newer than the epoch's time less
  :data:`CLOCK_SKEW_S`, or when the newest set applied before the epoch was not
  verified by then: where the surface stood is then not known (moved, measured,
  rolled back to zero: the stale check would pass, and the strokes measured from the
  moved surface be commanded from zero);
* an actuator the solve did not determine, or with no finite position, is left where
  it is: stroke 0 and disabled;
* the elevation and temperature are its epoch's, the limits and expiry the hand-off's.
"""

from __future__ import annotations

import csv
import io
import json
import math
from datetime import UTC, datetime, timedelta

import numpy as np
import sqlalchemy as sa

from dishsurf.errors import InputError
from dishsurf.io.products import ACTUATORS_CSV
from dishsurf.service.archive import audit, stroke_sets
from dishsurf.service.handoff import StrokeSet

__all__ = [
    "CLOCK_SKEW_S",
    "MOVES",
    "move_since",
    "read_actuator_table",
    "stroke_set_from_measurement",
    "surface_at",
]

# The audit actions after which the surface may stand elsewhere than before.
MOVES = ("strokes-applied", "strokes-rolled-back", "strokes-acknowledged")
# The epoch's time is the acquisition computer's clock, the audit's the service's: a
# move up to this much before the epoch's time is taken as after it, s.
CLOCK_SKEW_S = 60.0


def _float(text, where):
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise InputError(f"{where}: {text!r} is not a number; expected mm") from None
    if math.isinf(value):  # NaN says "not determined"; an infinity is no position
        raise InputError(f"{where}: {text!r} is infinite; expected mm, or nan")
    return value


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
        No such file, a column missing, a value that is no number or infinite, an id
        twice.
    """
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: no actuator table ({exc.__class__.__name__})") from None
    lines = list(io.StringIO(text))
    kept = [n for n, line in enumerate(lines, start=1) if not line.startswith("#")]
    reader = csv.DictReader(io.StringIO("".join(lines[n - 1] for n in kept)))
    need = {"id", "stroke_mm", "position_mm", "flags"}
    if not need <= set(reader.fieldnames or ()):
        raise InputError(f"{path}: expected the columns {sorted(need)}")
    out = {}
    for row in reader:
        # The file's own line number, its comment lines counted.
        where = f"{path} line {kept[reader.line_num - 1]}"
        if row["id"] in out:
            raise InputError(f"{where}: actuator {row['id']} twice")
        stroke = _float(row["stroke_mm"], where) * 1e-3
        position = _float(row["position_mm"], where) * 1e-3
        out[row["id"]] = (stroke, position, (row["flags"] or "").split(";"))
    return out


def _utc(text):
    """An ISO 8601 time as an aware UTC datetime (no offset: UTC, as the archive keeps)."""
    t = datetime.fromisoformat(text.replace("Z", "+00:00"))
    return t.replace(tzinfo=UTC) if t.utcoffset() is None else t.astimezone(UTC)


def _text(t):
    """The archive's canonical text of an aware time: sorts as the audit's times do."""
    return t.astimezone(UTC).isoformat(timespec="microseconds").replace("+00:00", "Z")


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


def _positions_of(conn, sha, ids):
    """The commanded positions of a stored stroke set, m; None when it is not there."""
    q = sa.select(stroke_sets.c.content_json).where(stroke_sets.c.sha256 == sha)
    text = conn.execute(q).scalar()
    if text is None:
        return None
    ss = StrokeSet.from_json(text)
    if tuple(ss.ids) != tuple(ids):
        raise InputError(
            f"stroke set {sha[:12]} lists other actuators than the controller's; expected "
            "the controller the surface was corrected with"
        )
    return np.asarray(ss.positions_m, dtype=float)


def surface_at(engine, time_utc, ids, *, skew_s=None):
    """Where the surface stood at ``time_utc``, as the audit log tells, m.

    The newest apply or rollback before ``time_utc - skew_s``: zero when there is
    none, or a rollback to zero; the positions of the set rolled back to; those of
    the set applied, if it was verified before ``time_utc - skew_s``.

    Parameters
    ----------
    engine : sqlalchemy.engine.Engine
        The archive's (its ``audit`` and ``stroke_sets`` tables).
    time_utc : str
        An epoch's time, ISO 8601.
    ids : sequence of str
        The controller's actuators, in its order.
    skew_s : float, optional
        The clocks' allowance, s (default :data:`CLOCK_SKEW_S`).

    Returns
    -------
    (A,) ndarray, m

    Raises
    ------
    InputError
        The set applied last before it not verified by then, or not stored.
    """
    skew = CLOCK_SKEW_S if skew_s is None else skew_s
    since = _utc(time_utc) - timedelta(seconds=skew)
    q = (
        sa.select(
            audit.c.seq, audit.c.time_utc, audit.c.action, audit.c.subject, audit.c.detail_json
        )
        .where(audit.c.action.in_(("strokes-applied", "strokes-rolled-back")))
        .where(audit.c.time_utc < _text(since))
        .order_by(audit.c.seq.desc())
        .limit(1)
    )
    with engine.connect() as conn:
        last = conn.execute(q).mappings().first()
        if last is None:
            return np.zeros(len(ids))
        if last["action"] == "strokes-rolled-back":
            to = json.loads(last["detail_json"]).get("to")
            got = np.zeros(len(ids)) if to is None else _positions_of(conn, to, ids)
            sha = to
        else:
            sha = last["subject"]
            q = sa.select(stroke_sets.c.verified_utc).where(stroke_sets.c.sha256 == sha)
            verified = conn.execute(q).scalar()
            if verified is None or _utc(verified) >= since:
                raise InputError(
                    f"stroke set {sha[:12]}, applied at {last['time_utc']} (entry "
                    f"{last['seq']}), was not verified {skew:g} s before the epoch's "
                    f"{time_utc}: where the surface stood is not known; expected a "
                    "measurement of a verified surface"
                )
            got = _positions_of(conn, sha, ids)
    if got is None:
        raise InputError(f"stroke set {sha[:12]} is not stored; expected the sets applied")
    return got


def _refuse_moved_since(engine, epoch, skew_s):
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


def _commanded(table, ids, from_m):
    """The positions a table commands from ``from_m`` (m), and the actuators enabled."""
    position = np.array([table[i][1] for i in ids])
    stroke = np.array([table[i][0] for i in ids])
    on = np.array([math.isfinite(table[i][1]) and "undetermined" not in table[i][2] for i in ids])
    clipped = np.array(["clipped" in table[i][2] for i in ids])
    # From mid-range, a position not clipped is its stroke; else the table was solved
    # from positions its provenance does not name, and the set's "from" would be wrong.
    off = on & ~clipped & ~(np.abs(position - stroke) <= 1e-9)
    if off.any():
        bad = ids[int(np.flatnonzero(off)[0])]
        raise InputError(
            f"actuator {bad}: position differs from its stroke, not clipped; expected a "
            "table solved from mid-range (zero) positions"
        )
    with np.errstate(invalid="ignore"):
        want = from_m + stroke
        # A clipped position is the travel's end on the side the stroke went.
        edge = np.where(stroke >= position, np.minimum(want, position), np.maximum(want, position))
    return np.where(on, np.where(clipped, edge, want), from_m), on


def stroke_set_from_measurement(
    folder, epoch, *, ids, limits, expiry_s, engine, skew_s=None, now=None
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
    engine : sqlalchemy.engine.Engine or None
        The archive's: its audit log tells where the surface stood at the epoch
        (:func:`surface_at`) and whether it moved since (:func:`move_since`). None
        (given, not by default): the table's own positions, proposed from zero, for
        a surface known to have been at zero and to be there still.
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
        actuator positions, a move of the surface recorded since the epoch, or no
        knowing where it stood then (:func:`surface_at`).
    """
    if engine is not None:
        _refuse_moved_since(engine, epoch, skew_s)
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
    # A table of other actuators as well is of another layout, or of another telescope.
    extra = [i for i in table if i not in set(ids)]
    if extra:
        raise InputError(
            f"the measurement's actuator table names {', '.join(extra[:5])}"
            f"{' ...' if len(extra) > 5 else ''}, which the controller does not have; "
            "expected the controller's actuators only"
        )
    el = epoch.get("elevation_deg")
    if el is None or not math.isfinite(el):
        raise InputError(f"epoch {epoch['content_id'][:12]} has no elevation; expected degrees")
    if engine is None:
        from_m = np.zeros(len(ids))
    else:
        from_m = surface_at(engine, epoch["time_utc"], ids, skew_s=skew_s)
    commanded, on = _commanded(table, ids, from_m)
    residual_mm = summary.get("residual_half_path_rms_mm")
    return StrokeSet.make(
        epoch_id=epoch["content_id"],
        elevation_rad=math.radians(el),
        temperature_c=epoch.get("temperature_c"),
        from_positions_m=from_m,
        strokes_m=commanded - from_m,
        ids=ids,
        enabled=on,
        limits=limits,
        predicted_residual_m=math.nan if residual_mm is None else residual_mm * 1e-3,
        expiry_s=expiry_s,
        now=now,
    )
