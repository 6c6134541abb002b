"""The audit chain's head anchored outside the database: a cut-off is detected."""

import json

import pytest
import sqlalchemy as sa

from dishsurf.service.archive import audit
from dishsurf.service.audit import AuditLog
from service.service_support import BACKENDS, KEY


def _append(a, log, n):
    for i in range(n):
        with a.engine.begin() as conn:
            log.append(conn, actor="test", action="note", subject="-", detail={"i": i})
        log.anchor()


@pytest.mark.parametrize("backend", BACKENDS)
def test_deleting_the_newest_entries_is_detected(archive, tmp_path):
    a, _ = archive
    log = AuditLog(a.engine, KEY, anchor_file=tmp_path / "elsewhere/audit.anchor")
    _append(a, log, 5)
    check = log.verify()
    assert check.ok and check.n_entries == 5 and check.anchored_seq == 5
    with a.engine.begin() as conn:
        conn.execute(sa.delete(audit).where(audit.c.seq > 3))
    # The chain alone still holds: entries 1-3 link and their MACs check.
    assert AuditLog(a.engine, KEY).verify().ok
    check = log.verify()
    assert not check.ok and check.first_bad_seq == 4 and "cut off" in check.reason
    # New entries after the cut-off do not move the anchor: still detected.
    _append(a, log, 3)
    check = log.verify()
    assert not check.ok and check.first_bad_seq == 5 and "anchored entry" in check.reason


def test_an_altered_anchor_is_detected(archive, tmp_path):
    a, _ = archive
    path = tmp_path / "audit.anchor"
    log = AuditLog(a.engine, KEY, anchor_file=path)
    _append(a, log, 4)
    with a.engine.begin() as conn:
        conn.execute(sa.delete(audit).where(audit.c.seq > 2))
    doc = json.loads(path.read_text())
    path.write_text(json.dumps({**doc, "seq": 2}))  # pretend the chain ended at 2
    check = log.verify()
    assert not check.ok and "HMAC" in check.reason
