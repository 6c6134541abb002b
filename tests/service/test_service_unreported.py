"""An actuator the controller has not reported fails the dry run and the verify."""

import math

import numpy as np
import sqlalchemy as sa

from dishsurf.io.atomic import write_bytes
from dishsurf.service.adapters import DocumentOutbox, acknowledge, report_status, take_next
from dishsurf.service.archive import alarms
from dishsurf.service.handoff import CheckLimits, Handoff, StrokeSet
from dishsurf.service.strokes_document import ack_bytes

LIMITS = CheckLimits(-15e-3, 15e-3, 2e-3, 3e-3)
IDS = ["A0", "A1", "A2", "A3"]
EL = math.radians(40.0)
# 1 mm strokes from zero: within every limit from positions reported at zero.
STROKES_M = [1e-3, -1e-3, 0.5e-3, 0.2e-3]


def _handoff(archive, folder):
    a, log = archive
    box = DocumentOutbox(folder, IDS, elevation_window_rad=math.radians(2.0))
    return Handoff(a, log, box, limits=LIMITS, neighbours=[[0, 1], [1, 2], [2, 3]]), box


def _set(from_m):
    return StrokeSet.make(
        epoch_id="e" * 64,
        elevation_rad=EL,
        from_positions_m=from_m,
        strokes_m=STROKES_M,
        ids=IDS,
        limits=LIMITS,
        predicted_residual_m=float("nan"),
    )


def _violations(result):
    return {(v.kind, v.actuator) for v in result.violations}


def test_no_report_or_a_partial_one_fails_the_dry_run(archive, tmp_path):
    h, box = _handoff(archive, tmp_path / "outbox")
    assert np.isnan(box.indicated_m()).all() and box.unreported() == tuple(IDS)
    # Before any report: the positions are unknown, not zero; every actuator fails.
    r = h.dry_run(h.propose(_set(np.zeros(4)), actor="op"), actor="op")
    assert not r.passed
    assert {("step", a) for a in IDS} <= _violations(r)
    # A report that leaves out A2 counts as no report.
    report_status(box.folder, ["A0", "A1", "A3"], [0.0, 0.0, 0.0], mode="remote")
    assert np.isnan(box.indicated_m()).all() and box.unreported() == ("A2",)
    r = h.dry_run(h.propose(_set(np.zeros(4)), actor="op"), actor="op")
    assert not r.passed and ("step", "A2") in _violations(r)
    # Every id reported: the same set passes.
    report_status(box.folder, IDS, [0.0] * 4, mode="remote")
    np.testing.assert_array_equal(box.indicated_m(), 0.0)
    assert h.dry_run(h.propose(_set(box.indicated_m()), actor="op"), actor="op").passed


def test_verify_fails_with_an_alarm_naming_the_unreported_ids(archive, tmp_path):
    a, _ = archive
    h, box = _handoff(archive, tmp_path / "outbox")
    report_status(box.folder, IDS, [0.0] * 4, mode="remote")
    ss = _set(box.indicated_m())
    sha = h.propose(ss, actor="op")
    assert h.dry_run(sha, actor="op").passed
    assert h.apply(sha, actor="op", elevation_rad=EL)
    path, doc = take_next(box.folder)
    # The controller acknowledges with A1 and A3 left out, the others where commanded.
    partial = ack_bytes(doc.sha256, ["A0", "A2"], [ss.positions_m[0], ss.positions_m[2]])
    write_bytes(path.with_suffix(".ack"), partial)
    assert h.verify(sha, actor="op") == ["A0", "A1", "A2", "A3"]
    with a.engine.connect() as conn:
        (msg,) = conn.scalars(sa.select(alarms.c.message)).all()
    assert "2 not reported by the controller (A1, A3)" in msg
    assert h.halted()
    # A whole acknowledgement: verified.
    acknowledge(box.folder, path, doc, ss.positions_m)
    assert h.verify(sha, actor="op") == []
