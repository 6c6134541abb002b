"""Stroke sets handed to the surface controller: proposed, checked, applied once, verified.

The metrology proposes; the controller moves. A :class:`StrokeSet` names the epoch it
was measured from, the elevation and temperature it is valid for, each actuator's
stroke and commanded position, which actuators are enabled, the limits it was checked
against, the predicted residual and its expiry; its SHA-256 over the canonical content
is its identity. :class:`Handoff` keeps the rules:

1. **propose**: the set is stored (``proposed``); the same content again is the same set;
2. **dry-run**: every actuator checked (:func:`check_strokes`): a non-finite value, a
   stroke on a disabled actuator, a position beyond the travel, a step beyond
   ``max_step_m`` from where the controller is now, two actuators of one panel
   further apart than ``max_neighbour_difference_m``, and a set proposed from other
   positions than the controller's (stale). ``dry-run-passed`` or ``dry-run-failed``;
3. **apply**: only a set whose own hash passed its dry run, before its expiry, within
   its elevation window, and still passing the dry run's limits against the
   controller's positions now (a rollback or a move at the controller since the dry run
   leaves it stale: refused); a second apply of the same set does nothing; an
   automatic apply is refused while an alarm is active;
4. **verify**: the controller's indicated positions against the commanded ones
   (``verify_tolerance_m``, enabled actuators; one not reported fails, and the alarm
   names it); a failure raises an alarm, which halts
   automatic apply until an engineer clears it;
5. **rollback**: to the newest verified set before the current one, or to zero.

Apply and rollback move the surface: they are refused while the controller reports
a mode other than ``remote`` (its local or maintenance mode: someone at the telescope
has it), and they take the :class:`ControlLock`: one actor commands at a time, the
lock held for ``lock_timeout_s`` after its holder's last command or until released.

Every step is one transaction with its audit entry (:mod:`dishsurf.service.audit`).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import threading
import time
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime, timedelta

import numpy as np
import sqlalchemy as sa

from dishsurf.errors import DishsurfError, InputError
from dishsurf.service.archive import alarms, stroke_sets, utc_now

__all__ = [
    "CheckLimits",
    "ControlLock",
    "DryRun",
    "Handoff",
    "HandoffRefused",
    "StrokeSet",
    "Violation",
    "check_strokes",
    "panel_neighbours",
]


# The default elevation window's half-width (settings: elevation_window_deg).
_TWO_DEG = math.radians(2.0)


class HandoffRefused(DishsurfError):
    """A hand-off step the rules do not allow (the message says which rule)."""


def _iso(t):
    return t.isoformat(timespec="microseconds").replace("+00:00", "Z")


def _parse(text):
    return datetime.fromisoformat(text.replace("Z", "+00:00"))


@dataclass(frozen=True)
class CheckLimits:
    """What a dry run checks against, m.

    Attributes
    ----------
    travel_min_m, travel_max_m : float
        The actuators' travel.
    max_step_m : float
        Largest move of one actuator in one apply.
    max_neighbour_difference_m : float
        Largest position difference of two corners of one panel.
    stale_tolerance_m : float
        Largest difference between the positions the set was proposed from and the
        controller's now.
    """

    travel_min_m: float
    travel_max_m: float
    max_step_m: float
    max_neighbour_difference_m: float
    stale_tolerance_m: float = 2.0e-5


@dataclass(frozen=True)
class StrokeSet:
    """One set of strokes, as proposed.

    Attributes
    ----------
    epoch_id : str
        Content id of the epoch it was measured from.
    elevation_rad : float
        Elevation it is valid at.
    temperature_c : float or None
        Structure temperature it was measured at.
    ids : tuple of str
        Actuators, in the controller's order.
    strokes_m : tuple of float
        Moves from the positions it was proposed from.
    positions_m : tuple of float
        Commanded positions (from-positions plus strokes).
    enabled : tuple of bool
    limits : dict
        :class:`CheckLimits` as applied (m).
    predicted_residual_m : float
        Half-path RMS predicted after the correction.
    created_utc, expires_utc : str
    """

    epoch_id: str
    elevation_rad: float
    temperature_c: float | None
    ids: tuple
    strokes_m: tuple
    positions_m: tuple
    enabled: tuple
    limits: dict
    predicted_residual_m: float
    created_utc: str
    expires_utc: str

    @classmethod
    def make(
        cls,
        *,
        epoch_id,
        elevation_rad,
        from_positions_m,
        strokes_m,
        ids,
        enabled=None,
        limits,
        predicted_residual_m=float("nan"),
        temperature_c=None,
        expiry_s=600.0,
        now=None,
    ):
        """A set from arrays: positions are ``from_positions_m + strokes_m``.

        Parameters
        ----------
        epoch_id : str
            The epoch's content id.
        elevation_rad : float
            The elevation the set is for.
        from_positions_m, strokes_m : (A,) array_like, m
            Where the actuators are, and the moves.
        ids : sequence of str
            Actuator ids.
        enabled : (A,) array_like of bool, optional
            Default all.
        limits : CheckLimits
            The limits the dry run will apply.
        predicted_residual_m : float
            Predicted half-path RMS after the correction.
        temperature_c : float, optional
            The structure's temperature.
        expiry_s : float
            Lifetime, s.
        now : datetime, optional
            Creation time (default now, UTC).
        """
        s = np.asarray(strokes_m, dtype=float)
        p0 = np.asarray(from_positions_m, dtype=float)
        if s.shape != (len(ids),) or p0.shape != s.shape:
            raise InputError(f"{len(ids)} actuators need {len(ids)} strokes and positions")
        on = np.ones(len(ids), bool) if enabled is None else np.asarray(enabled, bool)
        t = now or datetime.now(UTC)
        return cls(
            epoch_id=epoch_id,
            elevation_rad=float(elevation_rad),
            temperature_c=None if temperature_c is None else float(temperature_c),
            ids=tuple(ids),
            strokes_m=tuple(float(v) for v in s),
            positions_m=tuple(float(v) for v in p0 + s),
            enabled=tuple(bool(v) for v in on),
            limits=asdict(limits),
            predicted_residual_m=float(predicted_residual_m),
            created_utc=_iso(t),
            expires_utc=_iso(t + timedelta(seconds=expiry_s)),
        )

    def canonical(self):
        """The canonical JSON bytes: sorted keys, no spaces, floats as Python writes them."""
        return json.dumps(asdict(self), sort_keys=True, separators=(",", ":")).encode()

    @property
    def sha256(self):
        """The set's identity: SHA-256 of :meth:`canonical`."""
        return hashlib.sha256(self.canonical()).hexdigest()

    @classmethod
    def from_json(cls, text):
        """The set whose :meth:`canonical` text is ``text``."""
        doc = json.loads(text)
        for key in ("ids", "strokes_m", "positions_m", "enabled"):
            doc[key] = tuple(doc[key])
        return cls(**doc)


@dataclass(frozen=True)
class Violation:
    """One broken limit: its kind, the actuator(s), the value and the limit (m)."""

    kind: str
    actuator: str
    value_m: float
    limit_m: float


@dataclass(frozen=True)
class DryRun:
    """What a dry run found.

    Attributes
    ----------
    passed : bool
    violations : tuple of Violation
    """

    passed: bool
    violations: tuple = field(default_factory=tuple)

    def kinds(self):
        """The kinds of limit broken, sorted."""
        return sorted({v.kind for v in self.violations})


class ControlLock:
    """One actor commands the surface at a time, for ``timeout_s`` after its last command.

    Kept in the service's memory: a restart frees it.

    Parameters
    ----------
    timeout_s : float
        How long the lock stays with its holder after each use, s.
    clock : callable
        Seconds (monotonic); tests pass their own.
    """

    def __init__(self, timeout_s=300.0, *, clock=time.monotonic):
        self.timeout_s = float(timeout_s)
        self._clock = clock
        self._holder, self._until = None, -math.inf
        self._mutex = threading.Lock()

    def holder(self):
        """``(actor, seconds left)`` of the holder, or None when free."""
        with self._mutex:
            left = self._until - self._clock()
            return (self._holder, left) if self._holder is not None and left > 0 else None

    def take(self, actor):
        """Take (or keep) the lock for ``timeout_s``; refused while another holds it.

        Returns
        -------
        float
            Seconds the lock is now held for.
        """
        with self._mutex:
            now = self._clock()
            if self._holder not in (None, actor) and self._until > now:
                raise HandoffRefused(
                    f"the control lock is held by {self._holder} for "
                    f"{self._until - now:.0f} s more; wait or ask them to release it"
                )
            self._holder, self._until = actor, now + self.timeout_s
            return self.timeout_s

    def release(self, actor):
        """Release the lock if ``actor`` holds it; True when it did."""
        with self._mutex:
            if self._holder != actor or self._until <= self._clock():
                return False
            self._holder, self._until = None, -math.inf
            return True


def panel_neighbours(layout):
    """The pairs of actuators of one panel, (E, 2) int, each pair once.

    The layout's :attr:`neighbour_pairs` (:func:`dishsurf.geometry.layout.panel_pairs`):
    neighbours through shared panels, not distances. A ring layout's, and a table
    layout's bilinear panels', are the four corner pairs round each panel's edges; a
    table layout's other panels pair every two of their adjusters.

    Parameters
    ----------
    layout : dishsurf.geometry.layout.PanelLayout or TableLayout
        The panel layout.
    """
    return np.asarray(layout.neighbour_pairs, dtype=int)


def check_strokes(stroke_set, limits, now_m, neighbours):
    """Every limit of a dry run (see the module docstring).

    Parameters
    ----------
    stroke_set : StrokeSet
        The set.
    limits : CheckLimits
        The limits.
    now_m : (A,) ndarray, m
        The controller's indicated positions now.
    neighbours : (E, 2) int ndarray
        Pairs of actuator indices of one panel (:func:`panel_neighbours`).

    Returns
    -------
    DryRun
    """
    ids = stroke_set.ids
    s = np.asarray(stroke_set.strokes_m, float)
    p = np.asarray(stroke_set.positions_m, float)
    on = np.asarray(stroke_set.enabled, bool)
    out = []

    def flag(kind, mask, values, limit):
        out.extend(Violation(kind, ids[i], float(values[i]), limit) for i in np.flatnonzero(mask))

    bad = ~(np.isfinite(s) & np.isfinite(p))
    flag("nan", bad, s, math.nan)
    ok = ~bad
    with np.errstate(invalid="ignore"):
        flag("disabled", ok & ~on & (s != 0), s, 0.0)
        flag("travel", ok & (p < limits.travel_min_m), p, limits.travel_min_m)
        flag("travel", ok & (p > limits.travel_max_m), p, limits.travel_max_m)
        # Written so that NaN fails: a position not reported (NaN) is never within a limit.
        step = np.abs(p - now_m)
        flag("step", ok & ~(step <= limits.max_step_m), step, limits.max_step_m)
        stale = np.abs(p - s - now_m)
        flag("stale", ok & ~(stale <= limits.stale_tolerance_m), stale, limits.stale_tolerance_m)
        i, j = np.asarray(neighbours).T
        d = np.abs(p[i] - p[j])
        for k in np.flatnonzero(ok[i] & ok[j] & (d > limits.max_neighbour_difference_m)):
            out.append(
                Violation(
                    "neighbour",
                    f"{ids[i[k]]}/{ids[j[k]]}",
                    float(d[k]),
                    limits.max_neighbour_difference_m,
                )
            )
    return DryRun(not out, tuple(out))


class Handoff:
    """The rules of the hand-off, over the archive's tables and a controller.

    Parameters
    ----------
    archive : dishsurf.service.archive.Archive
        The database.
    log : dishsurf.service.audit.AuditLog
        The audit chain.
    controller : object
        ``ids``, ``command(positions_m)``, ``indicated_m()`` (NaN where not reported),
        optionally ``unreported()`` (the ids missing from its report, named by a failed
        verify) (:class:`~dishsurf.service.sim_controller.SimulatedController`).
    limits : CheckLimits
        What dry runs check.
    neighbours : (E, 2) int ndarray
        Panel-edge pairs (:func:`panel_neighbours`).
    elevation_window_rad : float
        Half-width of the window a set may be applied in.
    verify_tolerance_m : float
        Commanded against indicated.
    lock : ControlLock, optional
        Default: a lock of 300 s.
    """

    def __init__(
        self,
        archive,
        log,
        controller,
        *,
        limits,
        neighbours,
        elevation_window_rad=_TWO_DEG,
        verify_tolerance_m=2e-5,
        lock=None,
    ):
        self.archive, self.log, self.controller = archive, log, controller
        self.lock = lock or ControlLock()
        self.limits = limits
        self.neighbours = np.asarray(neighbours, dtype=int).reshape(-1, 2)
        self.elevation_window_rad = elevation_window_rad
        self.verify_tolerance_m = verify_tolerance_m

    @contextlib.contextmanager
    def _tx(self):
        """A transaction; once committed, the audit chain's new head is anchored."""
        with self.archive.engine.begin() as conn:
            yield conn
        self.log.anchor()

    # Reads --------------------------------------------------------------------------

    def row(self, sha):
        """A stroke set's row, or None."""
        with self.archive.engine.connect() as conn:
            r = conn.execute(sa.select(stroke_sets).where(stroke_sets.c.sha256 == sha))
            r = r.mappings().first()
        return None if r is None else dict(r)

    def _need(self, sha):
        r = self.row(sha)
        if r is None:
            raise HandoffRefused(f"no stroke set {sha[:12]}; expected the hash of a proposal")
        return r

    def controller_mode(self):
        """The controller's mode: ``remote`` takes commands; ``local``, ``maintenance`` not."""
        mode = getattr(self.controller, "mode", None)
        return "remote" if mode is None else mode()

    def _may_command(self, actor):
        """Why the surface may not be moved now, or None (and the lock taken)."""
        mode = self.controller_mode()
        if mode != "remote":
            return (
                f"the surface controller is in {mode} mode; it takes commands in remote "
                "mode only (switched at the controller)"
            )
        try:
            self.lock.take(actor)
        except HandoffRefused as exc:
            return str(exc)
        return None

    def halted(self):
        """The active alarms' messages (automatic apply is halted while there are any)."""
        with self.archive.engine.connect() as conn:
            q = sa.select(alarms.c.message).where(alarms.c.cleared_utc.is_(None))
            return list(conn.scalars(q))

    def _set_state(self, conn, sha, state, actor, action, detail=None, *, was=None, **values):
        """Set a set's state and audit it; with ``was``, only from that state.

        Returns
        -------
        bool
            False when ``was`` was given and the set was no longer in it (another
            caller changed it since it was read): nothing changed, nothing audited.
        """
        q = sa.update(stroke_sets).where(stroke_sets.c.sha256 == sha)
        if was is not None:
            q = q.where(stroke_sets.c.state == was)
        if conn.execute(q.values(state=state, **values)).rowcount != 1:
            return False
        self.log.append(conn, actor=actor, action=action, subject=sha, detail=detail)
        return True

    # Steps --------------------------------------------------------------------------

    def propose(self, stroke_set, *, actor):
        """Store a proposal; the same content again is the same proposal.

        Returns
        -------
        str
            Its SHA-256.
        """
        if tuple(stroke_set.ids) != tuple(self.controller.ids):
            raise InputError("a stroke set must list the controller's actuators in its order")
        sha = stroke_set.sha256
        if self.row(sha) is not None:
            return sha
        with self._tx() as conn:
            conn.execute(
                sa.insert(stroke_sets).values(
                    sha256=sha,
                    epoch_id=stroke_set.epoch_id,
                    content_json=stroke_set.canonical().decode(),
                    state="proposed",
                    created_utc=stroke_set.created_utc,
                    expires_utc=stroke_set.expires_utc,
                )
            )
            self.log.append(
                conn,
                actor=actor,
                action="strokes-proposed",
                subject=sha,
                detail={"epoch": stroke_set.epoch_id, "expires_utc": stroke_set.expires_utc},
            )
        return sha

    def dry_run(self, sha, *, actor):
        """Check a proposal against every limit; record and return the result."""
        r = self._need(sha)
        if r["state"] not in ("proposed", "dry-run-passed", "dry-run-failed"):
            # A dry run of a set sent already would make it "dry-run-passed" again and
            # let it be applied a second time.
            raise HandoffRefused(f"stroke set {sha[:12]} is {r['state']}; it was sent already")
        ss = StrokeSet.from_json(r["content_json"])
        result = check_strokes(ss, self.limits, self.controller.indicated_m(), self.neighbours)
        detail = {"passed": result.passed, "violations": [asdict(v) for v in result.violations]}
        with self._tx() as conn:
            changed = self._set_state(
                conn,
                sha,
                "dry-run-passed" if result.passed else "dry-run-failed",
                actor,
                "strokes-dry-run",
                detail={
                    "passed": result.passed,
                    "kinds": result.kinds(),
                    "n_violations": len(result.violations),
                },
                dry_run_json=json.dumps(detail),
                was=r["state"],
            )
        if not changed:
            raise HandoffRefused(f"stroke set {sha[:12]} changed state during its dry run")
        return result

    def apply(self, sha, *, actor, elevation_rad, automatic=False, now=None):
        """Command a set whose dry run passed (see the rules in the module docstring).

        Parameters
        ----------
        sha : str
            The set's hash.
        actor : str
            Who asks.
        elevation_rad : float
            The telescope's elevation now.
        automatic : bool
            Asked by the service itself (refused while an alarm is active).
        now : datetime, optional
            Now (tests).

        Returns
        -------
        bool
            True when commanded now, False when it had been applied already.

        Raises
        ------
        HandoffRefused
            No passed dry run of this hash, expired, outside the elevation window,
            automatic while halted, or the surface moved since the dry run (its limits
            broken against the controller's positions now).
        """
        r = self._need(sha)
        if r["state"] in ("applied", "verified", "verify-failed"):
            return False
        ss = StrokeSet.from_json(r["content_json"])
        t = now or datetime.now(UTC)
        why = None
        if r["state"] != "dry-run-passed":
            why = f"its state is {r['state']}; only a set whose dry run passed is applied"
        elif t > _parse(ss.expires_utc):
            why = f"it expired at {ss.expires_utc}; propose it again"
        elif abs(elevation_rad - ss.elevation_rad) > self.elevation_window_rad:
            why = (
                f"it is valid at {math.degrees(ss.elevation_rad):.2f} +- "
                f"{math.degrees(self.elevation_window_rad):.2f} deg elevation, the telescope "
                f"is at {math.degrees(elevation_rad):.2f} deg"
            )
        elif automatic and self.halted():
            why = f"automatic apply is halted by an alarm: {self.halted()[0]}"
        else:
            # The lock first: once held, no other actor moves the surface between the
            # re-check and the command.
            why = self._may_command(actor) or self._moved_since_dry_run(ss)
        if why is not None:
            with self._tx() as conn:
                self.log.append(
                    conn,
                    actor=actor,
                    action="strokes-apply-refused",
                    subject=sha,
                    detail={"reason": why},
                )
            raise HandoffRefused(f"stroke set {sha[:12]} not applied: {why}")
        with self._tx() as conn:
            # Recorded before the command: a crash after it leaves "applied" and a
            # verify to run, never a moved surface with no record. Only from the
            # state read above: of two applies at once, one commands, one returns.
            applied = self._set_state(
                conn,
                sha,
                "applied",
                actor,
                "strokes-applied",
                detail={"automatic": automatic},
                was="dry-run-passed",
                applied_utc=utc_now(),
            )
        if not applied:
            return False
        self.controller.command(ss.positions_m, stroke_set=ss)
        return True

    def _moved_since_dry_run(self, stroke_set):
        """Why the surface is no longer where the set's dry run found it, or None.

        The dry run's limits again, against the controller's indicated positions now: a
        rollback or a move at the controller since the dry run makes the set stale (its
        from-positions more than ``stale_tolerance_m`` from the positions now) and its
        steps ones the dry run never checked.
        """
        result = check_strokes(
            stroke_set, self.limits, self.controller.indicated_m(), self.neighbours
        )
        if result.passed:
            return None
        v = next((v for v in result.violations if v.kind == "stale"), result.violations[0])
        return (
            f"the surface moved since its dry run: {len(result.violations)} limits "
            f"({', '.join(result.kinds())}) broken against the controller's positions now, "
            f"e.g. {v.actuator} {v.kind} {v.value_m * 1e3:.4f} mm > {v.limit_m * 1e3:.4f} mm; "
            "propose a set from the positions now"
        )

    def verify(self, sha, *, actor, timeout_s=0.0, poll_s=0.02):
        """Compare the controller's indicated positions with a set's commanded ones.

        Parameters
        ----------
        sha : str
            An applied set.
        actor : str
            Who asks.
        timeout_s : float
            How long to wait for the actuators to arrive, s.
        poll_s : float
            Pause between readings, s.

        Returns
        -------
        list of str
            The actuators off by more than the tolerance (empty: verified).
        """
        r = self._need(sha)
        if r["state"] not in ("applied", "verified", "verify-failed"):
            raise HandoffRefused(f"stroke set {sha[:12]} is {r['state']}, not applied")
        ss = StrokeSet.from_json(r["content_json"])
        want = np.asarray(ss.positions_m)
        on = np.asarray(ss.enabled)
        t_end = time.monotonic() + timeout_s
        while True:
            now_m = self.controller.indicated_m()
            # NaN (not reported) fails: never "within the tolerance".
            off = on & ~(np.abs(now_m - want) <= self.verify_tolerance_m)
            if not off.any() or time.monotonic() >= t_end:
                break
            time.sleep(poll_s)
        bad = [ss.ids[i] for i in np.flatnonzero(off)]
        unreported = self._unreported(now_m) if bad else []
        with self._tx() as conn:
            if not bad:
                self._set_state(
                    conn, sha, "verified", actor, "strokes-verified", verified_utc=utc_now()
                )
            else:
                msg = (
                    f"stroke set {sha[:12]}: {len(bad)} actuators not where commanded "
                    f"({', '.join(bad[:5])})"
                )
                if unreported:
                    msg += (
                        f"; {len(unreported)} not reported by the controller "
                        f"({', '.join(unreported[:5])})"
                    )
                self._set_state(
                    conn,
                    sha,
                    "verify-failed",
                    actor,
                    "strokes-verify-failed",
                    detail={"actuators": bad[:50], "unreported": unreported[:50]},
                )
                conn.execute(
                    sa.insert(alarms).values(time_utc=utc_now(), kind="verify", message=msg)
                )
                self.log.append(
                    conn, actor=actor, action="alarm-raised", subject=sha, detail={"message": msg}
                )
        return bad

    def _unreported(self, now_m):
        """The actuators with no reported position: the controller's word, else the NaNs."""
        ask = getattr(self.controller, "unreported", None)
        if ask is not None:
            return list(ask())
        return [a for a, x in zip(self.controller.ids, now_m, strict=True) if not np.isfinite(x)]

    def clear_alarms(self, *, actor):
        """Clear every active alarm (an engineer's decision): automatic apply resumes."""
        with self._tx() as conn:
            n = conn.execute(
                sa.update(alarms)
                .where(alarms.c.cleared_utc.is_(None))
                .values(cleared_utc=utc_now())
            ).rowcount
            self.log.append(
                conn, actor=actor, action="alarms-cleared", subject="-", detail={"n": n}
            )
        return n

    def rollback(self, *, actor, to="last-verified"):
        """Command the newest verified set before the current one, or zero.

        Parameters
        ----------
        actor : str
            Who asks.
        to : {"last-verified", "zero"}
            Where to go; "last-verified" goes to zero when no set was verified before.

        Returns
        -------
        str or None
            The hash of the set restored; None for zero.
        """
        if to not in ("last-verified", "zero"):
            raise InputError(f"rollback to {to!r}: expected 'last-verified' or 'zero'")
        why = self._may_command(actor)
        if why is not None:
            with self._tx() as conn:
                self.log.append(
                    conn,
                    actor=actor,
                    action="strokes-rollback-refused",
                    subject="-",
                    detail={"reason": why},
                )
            raise HandoffRefused(f"not rolled back: {why}")
        with self.archive.engine.connect() as conn:
            applied = conn.execute(
                sa.select(
                    stroke_sets.c.sha256, stroke_sets.c.verified_utc, stroke_sets.c.content_json
                )
                .where(stroke_sets.c.applied_utc.is_not(None))
                .where(stroke_sets.c.state != "rolled-back")
                .order_by(stroke_sets.c.applied_utc.desc())
            ).all()
        current = applied[0].sha256 if applied else None
        target = None
        if to == "last-verified":
            target = next((a for a in applied[1:] if a.verified_utc is not None), None)
        target_set = None if target is None else StrokeSet.from_json(target.content_json)
        positions = (
            np.zeros(len(self.controller.ids))
            if target_set is None
            else np.asarray(target_set.positions_m)
        )
        with self._tx() as conn:
            if current is not None:
                conn.execute(
                    sa.update(stroke_sets)
                    .where(stroke_sets.c.sha256 == current)
                    .values(state="rolled-back")
                )
            self.log.append(
                conn,
                actor=actor,
                action="strokes-rolled-back",
                subject=current or "-",
                detail={"to": None if target is None else target.sha256},
            )
        # Positions only: a rollback is valid now, whatever the restored set's expiry.
        self.controller.command(positions)
        return None if target is None else target.sha256
