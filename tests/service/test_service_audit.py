"""The audit chain under concurrent writers, on SQLite and PostgreSQL."""

import threading

import pytest

from dishsurf.service.archive import Archive
from dishsurf.service.audit import AuditLog
from service.service_support import BACKENDS, KEY


@pytest.mark.parametrize("backend", BACKENDS)
def test_two_appends_at_once_take_consecutive_entries(archive, database_url):
    # Writer 1 appends and holds its transaction open; writer 2 (another engine, as
    # another process) appends meanwhile. PostgreSQL's row locks alone let writer 2
    # read the same last entry and take the same sequence number: it must wait instead.
    a, log = archive
    b = Archive(a.root, database_url, migrate=False)
    other = AuditLog(b.engine, KEY)
    appended, done, errors = threading.Event(), threading.Event(), []

    def first():
        try:
            with a.engine.begin() as conn:
                log.append(conn, actor="one", action="note", subject="-")
                appended.set()
                # Writer 2 is (or soon will be) in its append: commit after a while.
                done.wait(0.5)
        except Exception as exc:  # reported below, not lost in the thread
            errors.append(exc)
            appended.set()

    def second():
        appended.wait(10)
        try:
            with b.engine.begin() as conn:
                other.append(conn, actor="two", action="note", subject="-")
        except Exception as exc:
            errors.append(exc)
        done.set()

    threads = [threading.Thread(target=f) for f in (first, second)]
    try:
        for t in threads:
            t.start()
        for t in threads:
            t.join(30)
    finally:
        b.close()
    assert errors == []
    entries = log.entries()
    assert [(e["seq"], e["actor"]) for e in entries] == [(1, "one"), (2, "two")]
    assert log.verify().ok
