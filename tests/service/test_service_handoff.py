"""The stroke hand-off: dry runs, apply once, verify, alarm and halt, rollback, audit chain."""

import math
import threading
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest
import sqlalchemy as sa

from dishsurf.actuators.corrections import actuator_ids
from dishsurf.service.archive import audit
from dishsurf.service.audit import AuditLog, entry_mac
from dishsurf.service.handoff import (
    CheckLimits,
    Handoff,
    HandoffRefused,
    StrokeSet,
    panel_neighbours,
)
from dishsurf.service.sim_controller import SimulatedController
from dishsurf.telescope import load_telescope
from service.service_support import BACKENDS, KEY

EL = math.radians(50.0)
LIMITS = CheckLimits(
    travel_min_m=-15e-3, travel_max_m=15e-3, max_step_m=2e-3, max_neighbour_difference_m=3e-3
)


@pytest.fixture(scope="module")
def tel():
    return load_telescope("generic-small")


def _handoff(archive, tel, *, stuck=(), lag_s=0.0):
    a, log = archive
    ids = actuator_ids(tel.layout)
    ctl = SimulatedController(ids, travel_m=(-15e-3, 15e-3), stuck=stuck, lag_s=lag_s)
    h = Handoff(a, log, ctl, limits=LIMITS, neighbours=panel_neighbours(tel.layout))
    return h, ctl, ids


def _smooth_strokes(tel, amplitude_m=0.5e-3, phase=0.0):
    """A smooth stroke field over the dish: within every limit at 0.5 mm."""
    act = tel.layout.actuators
    r = act.radius_m / act.radius_m.max()
    return amplitude_m * r**2 * np.cos(act.azimuth_rad + phase)


def _set(h, ctl, ids, strokes, **kw):
    return StrokeSet.make(
        epoch_id="e" * 64,
        elevation_rad=kw.pop("elevation_rad", EL),
        from_positions_m=ctl.indicated_m(),
        strokes_m=strokes,
        ids=ids,
        limits=LIMITS,
        predicted_residual_m=30e-6,
        **kw,
    )


def test_apply_without_a_passed_dry_run_of_that_hash_is_refused(archive, tel):
    h, ctl, ids = _handoff(archive, tel)
    good = h.propose(_set(h, ctl, ids, _smooth_strokes(tel)), actor="op")
    other = h.propose(_set(h, ctl, ids, _smooth_strokes(tel, phase=1.0)), actor="op")
    assert h.dry_run(good, actor="op").passed
    with pytest.raises(HandoffRefused, match="only a set whose dry run passed"):
        h.apply(other, actor="op", elevation_rad=EL)
    assert ctl.commands == 0


@pytest.mark.parametrize(
    ("kind", "edit"),
    [
        ("nan", lambda s, on: (s.__setitem__(3, np.nan), on)),
        ("disabled", lambda s, on: (s, on.__setitem__(3, False))),
        ("travel", lambda s, on: (s.__setitem__(3, 16e-3), on)),
        ("step", lambda s, on: (s.__setitem__(3, 2.5e-3), on)),
    ],
)
def test_each_kind_of_limit_is_flagged(archive, tel, kind, edit):
    h, ctl, ids = _handoff(archive, tel)
    s = _smooth_strokes(tel, amplitude_m=0.2e-3)
    on = np.ones(len(ids), bool)
    edit(s, on)
    result = h.dry_run(h.propose(_set(h, ctl, ids, s, enabled=on), actor="op"), actor="op")
    assert not result.passed
    assert kind in result.kinds()
    assert {v.actuator.split("/")[0] for v in result.violations if v.kind == kind} >= {ids[3]}


def test_neighbours_too_far_apart_are_flagged_and_stale_sets_too(archive, tel):
    h, ctl, ids = _handoff(archive, tel)
    nb = panel_neighbours(tel.layout)
    i, j = nb[0]
    s = np.zeros(len(ids))
    s[i], s[j] = 1.8e-3, -1.8e-3  # each step within 2 mm, 3.6 mm apart
    result = h.dry_run(h.propose(_set(h, ctl, ids, s), actor="op"), actor="op")
    assert result.kinds() == ["neighbour"]
    bad = {v.actuator for v in result.violations}
    assert f"{ids[i]}/{ids[j]}" in bad
    assert math.isclose(max(v.value_m for v in result.violations), 3.6e-3, rel_tol=1e-9)
    # Proposed from other positions than the controller's now.
    ss = _set(h, ctl, ids, _smooth_strokes(tel))
    ctl.command(np.full(len(ids), 0.1e-3))
    assert h.dry_run(h.propose(ss, actor="op"), actor="op").kinds() == ["stale"]


def test_an_expired_or_out_of_window_proposal_is_refused(archive, tel):
    h, ctl, ids = _handoff(archive, tel)
    old = datetime.now(UTC) - timedelta(seconds=700)
    sha = h.propose(_set(h, ctl, ids, _smooth_strokes(tel), now=old), actor="op")
    assert h.dry_run(sha, actor="op").passed
    with pytest.raises(HandoffRefused, match="expired"):
        h.apply(sha, actor="op", elevation_rad=EL)
    sha = h.propose(_set(h, ctl, ids, _smooth_strokes(tel)), actor="op")
    h.dry_run(sha, actor="op")
    with pytest.raises(HandoffRefused, match="elevation"):
        h.apply(sha, actor="op", elevation_rad=EL + math.radians(2.5))
    assert ctl.commands == 0


def test_apply_twice_applies_once_and_verifies_on_a_healthy_plant(archive, tel):
    h, ctl, ids = _handoff(archive, tel, lag_s=0.02)
    s = _smooth_strokes(tel)
    sha = h.propose(_set(h, ctl, ids, s), actor="op")
    h.dry_run(sha, actor="op")
    assert h.apply(sha, actor="op", elevation_rad=EL) is True
    assert h.apply(sha, actor="op", elevation_rad=EL) is False
    assert ctl.commands == 1
    assert h.verify(sha, actor="op", timeout_s=2.0) == []
    np.testing.assert_allclose(ctl.indicated_m(), s, atol=2e-5)  # m
    assert h.row(sha)["state"] == "verified" and h.halted() == []


@pytest.mark.parametrize("backend", BACKENDS)
def test_two_applies_at_once_command_once(archive, tel, monkeypatch):
    # Both read the set "dry-run-passed" before either records it applied.
    _, log = archive
    h, ctl, ids = _handoff(archive, tel)
    sha = h.propose(_set(h, ctl, ids, _smooth_strokes(tel)), actor="op")
    h.dry_run(sha, actor="op")
    gate = threading.Barrier(2, timeout=20)
    need = Handoff._need

    def need_then_wait(self, sha):
        r = need(self, sha)
        gate.wait()
        return r

    monkeypatch.setattr(Handoff, "_need", need_then_wait)
    out = []
    threads = [
        threading.Thread(target=lambda: out.append(h.apply(sha, actor="op", elevation_rad=EL)))
        for _ in range(2)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert sorted(out) == [False, True] and ctl.commands == 1
    assert [e["action"] for e in log.entries()].count("strokes-applied") == 1
    assert log.verify().ok


def test_stuck_actuators_fail_verify_alarm_and_halt_automatic_apply(archive, tel):
    ids = actuator_ids(tel.layout)
    strokes = _smooth_strokes(tel, amplitude_m=1e-3)
    # Three far apart among those that move by more than 0.5 mm (tolerance 20 um).
    moving = np.flatnonzero(np.abs(strokes) > 0.5e-3)
    stuck = [ids[k] for k in moving[[0, len(moving) // 2, -1]]]
    h, ctl, ids = _handoff(archive, tel, stuck=stuck)
    sha = h.propose(_set(h, ctl, ids, strokes), actor="auto")
    h.dry_run(sha, actor="auto")
    h.apply(sha, actor="auto", elevation_rad=EL, automatic=True)
    bad = h.verify(sha, actor="auto", timeout_s=0.1)
    assert sorted(bad) == sorted(stuck)
    assert h.row(sha)["state"] == "verify-failed"
    assert len(h.halted()) == 1 and "3 actuators" in h.halted()[0]
    nxt = h.propose(_set(h, ctl, ids, np.zeros(len(ids))), actor="auto")
    h.dry_run(nxt, actor="auto")
    with pytest.raises(HandoffRefused, match="halted"):
        h.apply(nxt, actor="auto", elevation_rad=EL, automatic=True)
    h.clear_alarms(actor="engineer")
    assert h.apply(nxt, actor="auto", elevation_rad=EL, automatic=True)


def test_rollback_restores_the_last_verified_set_then_zero(archive, tel):
    h, ctl, ids = _handoff(archive, tel)
    first = _smooth_strokes(tel)
    a = h.propose(_set(h, ctl, ids, first), actor="op")
    h.dry_run(a, actor="op")
    h.apply(a, actor="op", elevation_rad=EL)
    assert h.verify(a, actor="op") == []
    b = h.propose(
        _set(h, ctl, ids, _smooth_strokes(tel, amplitude_m=0.3e-3, phase=2.0)), actor="op"
    )
    assert h.dry_run(b, actor="op").passed
    h.apply(b, actor="op", elevation_rad=EL)
    assert h.rollback(actor="op") == a
    np.testing.assert_allclose(ctl.indicated_m(), first, atol=1e-12)  # m
    assert h.rollback(actor="op") is None
    np.testing.assert_allclose(ctl.indicated_m(), 0.0, atol=1e-12)  # m


def test_a_set_whose_dry_run_passed_before_a_rollback_is_not_applied_after_it(archive, tel):
    _, log = archive
    h, ctl, ids = _handoff(archive, tel)
    first = _smooth_strokes(tel, amplitude_m=1.5e-3)
    a = h.propose(_set(h, ctl, ids, first), actor="op")
    h.dry_run(a, actor="op")
    h.apply(a, actor="op", elevation_rad=EL)
    # Proposed from the first set's positions, 1.5 mm from zero at the rim: each
    # step within 2 mm of them, up to 3 mm from zero.
    b = h.propose(_set(h, ctl, ids, _smooth_strokes(tel, amplitude_m=1.5e-3)), actor="op")
    assert h.dry_run(b, actor="op").passed
    assert h.rollback(actor="op") is None  # to zero: nothing verified before
    n = ctl.commands
    with pytest.raises(HandoffRefused, match=r"moved since its dry run.*stale") as err:
        h.apply(b, actor="op", elevation_rad=EL)
    assert "\n" not in str(err.value)
    assert ctl.commands == n and h.row(b)["state"] == "dry-run-passed"
    np.testing.assert_allclose(ctl.indicated_m(), 0.0, atol=1e-12)  # m: nothing moved
    refused = [e for e in log.entries() if e["action"] == "strokes-apply-refused"]
    assert refused and refused[-1]["subject"] == b


def test_a_move_at_the_controller_after_the_dry_run_refuses_apply_a_jitter_does_not(archive, tel):
    h, ctl, ids = _handoff(archive, tel)
    s = _smooth_strokes(tel)
    sha = h.propose(_set(h, ctl, ids, s), actor="op")
    assert h.dry_run(sha, actor="op").passed
    ctl.command(np.full(len(ids), 0.1e-3))  # someone moves the surface by 0.1 mm
    with pytest.raises(HandoffRefused, match="moved since its dry run"):
        h.apply(sha, actor="op", elevation_rad=EL)
    assert ctl.commands == 1
    # Back within the stale tolerance (20 um) of where the dry run found it: applied.
    ctl.command(np.full(len(ids), 5e-6))
    assert h.apply(sha, actor="op", elevation_rad=EL) is True
    assert h.apply(sha, actor="op", elevation_rad=EL) is False  # still applied once
    assert ctl.commands == 3
    np.testing.assert_allclose(ctl.indicated_m(), s, atol=1e-12)  # m


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_audit_chain_verifies_and_a_tampered_entry_is_detected(archive, tel):
    a, log = archive
    h, ctl, ids = _handoff(archive, tel)
    sha = h.propose(_set(h, ctl, ids, _smooth_strokes(tel)), actor="op")
    h.dry_run(sha, actor="op")
    h.apply(sha, actor="op", elevation_rad=EL)
    h.verify(sha, actor="op")
    check = log.verify()
    assert check.ok and check.n_entries == 4
    # Alter entry 3 (the apply) and recompute the chain from there on without the key.
    rows = log.entries()
    guessed = b"a guessed key, not the real one!"
    with a.engine.begin() as conn:
        prev = rows[1]["mac"]
        for r in rows[2:]:
            r = dict(r, actor="someone else") if r["seq"] == 3 else dict(r)
            mac = entry_mac(guessed, prev, r)
            conn.execute(
                sa.update(audit)
                .where(audit.c.seq == r["seq"])
                .values(actor=r["actor"], prev_mac=prev, mac=mac)
            )
            prev = mac
    after = log.entries()
    # The links hold (each entry names its predecessor's MAC)...
    assert all(x["prev_mac"] == y["mac"] for x, y in zip(after[1:], after, strict=False))
    check = AuditLog(a.engine, KEY).verify()
    assert not check.ok and check.first_bad_seq == 3  # ...the real key's MAC does not
