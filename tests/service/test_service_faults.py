"""A full disk or a database away: the epoch waits, the loop retries, an alarm meanwhile."""

import errno
import hashlib
import json
import shutil
import threading
import time
import warnings
from pathlib import Path

import pytest
import sqlalchemy as sa

from dishsurf.service import ingest
from dishsurf.service.api import create_app
from dishsurf.service.archive import audit, measurements
from dishsurf.service.ingest import Inbox, Worker, backoff_s, run_loop, service_alarms
from dishsurf.service.settings import Settings
from dishsurf.service.tokens import Tokens
from service.service_support import drop, fake_epoch

DEADLINE_S = 5.0


def _measure(reference_dir, epoch_dir, out):
    """Products as the measurement writes them, without measuring: summary.json last."""
    out.mkdir(parents=True)
    (out / "surface.csv").write_text("x,y\n0,0\n")
    summary = {"epoch": Path(epoch_dir).name, "cameras": [{"id": "C1", "ok": True}]}
    (out / "summary.json").write_text(json.dumps(summary))
    return []


def _until(what, why, *, deadline_s=DEADLINE_S):
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < deadline_s:
        got = what()
        if got:
            return got
        time.sleep(0.01)
    pytest.fail(f"not within {deadline_s} s: {why}")


def _health(a, log):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from fastapi.testclient import TestClient
    app = create_app(Settings.for_root(a.root), a, log, tokens=Tokens({}))
    r = TestClient(app).get("/health")
    assert r.status_code == 200
    return r.json()


def _files(folder):
    """Each file's name and SHA-256 (the inbox folder, to see it untouched)."""
    return {
        p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(Path(folder).rglob("*"))
        if p.is_file()
    }


@pytest.fixture
def service(archive, tmp_path):
    """Two epochs (a reference and one to measure) in the inbox, and a loop to start."""
    a, log = archive
    # Copied as from another file system (the rename path: test_service_inbox_rename.py).
    inbox = Inbox(a, log, tmp_path / "inbox", rename=False)
    drop(fake_epoch(tmp_path / "r", "2026-01-01T00:00:00Z", reference=True), inbox.inbox)
    drop(fake_epoch(tmp_path / "e", "2026-01-01T00:01:00Z"), inbox.inbox)
    worker = Worker(a, log, measure=_measure, max_attempts=3)
    stop = threading.Event()
    loop = threading.Thread(
        target=run_loop,
        args=(inbox, worker, stop),
        kwargs={"poll_interval_s": 0.01, "max_backoff_s": 0.04},
    )
    yield a, log, inbox, worker, loop
    stop.set()
    if loop.is_alive():
        loop.join()


def _alarm(a, kind, failures=3):
    """An alarm of the kind, after at least ``failures`` failed passes."""
    found = [x for x in service_alarms(a).active() if x["kind"] == kind]
    return found[0] if found and found[0]["failures"] >= failures else None


def _archived_once(a, log, loop):
    """The end state: both epochs archived once, one measurement, nothing half done."""
    _until(
        lambda: a.counts()["archived"] == 2 and not service_alarms(a).active(),
        "both epochs archived and the alarm cleared",
    )
    assert loop.is_alive()  # the loop kept running through the fault
    assert a.counts() == {"received": 0, "processing": 0, "archived": 2, "rejected": 0}
    assert [r["attempts"] for r in a.epochs()] == [1, 1]  # the retries were not counted
    with a.engine.connect() as conn:
        assert conn.execute(sa.select(sa.func.count()).select_from(measurements)).scalar() == 1
        assert conn.exec_driver_sql("PRAGMA integrity_check").scalar() == "ok"
        actions = conn.execute(sa.select(audit.c.action, audit.c.subject)).all()
    assert sum(act == "epoch-received" for act, _ in actions) == 2
    assert sum(act == "epoch-archived" for act, _ in actions) == 2
    assert len(list((a.root / "epochs").iterdir())) == 2
    assert len(list((a.root / "products").glob("*/*"))) == 1
    assert not list((a.root / "staging").iterdir())
    assert log.verify().ok
    return [subject for act, subject in actions if act == "service-alarm-cleared"]


def test_a_full_disk_during_ingest_leaves_the_inbox_and_retries(service, monkeypatch):
    a, log, inbox, _, loop = service
    before = {p.name: _files(p) for p in inbox.inbox.iterdir()}
    full = threading.Event()
    full.set()
    copy = shutil.copyfile

    def copyfile(src, dst, **kw):
        # The first file of each epoch goes in; the next finds the disk full.
        if full.is_set() and any(Path(dst).parent.iterdir()):
            raise OSError(errno.ENOSPC, "No space left on device", str(dst))
        return copy(src, dst, **kw)

    monkeypatch.setattr(ingest.shutil, "copyfile", copyfile)
    loop.start()
    alarm = _until(lambda: _alarm(a, "disk-full"), "a disk-full alarm")
    assert "No space left on device" in alarm["message"]
    health = _health(a, log)
    assert (health["ok"], health["status"]) == (False, "degraded")
    assert [x["kind"] for x in health["alarms"]] == ["disk-full"]
    # Meanwhile: no row, no half folder, the inbox as it was dropped.
    assert a.counts()["received"] == 0 and not list((a.root / "epochs").iterdir())
    assert {p.name: _files(p) for p in inbox.inbox.iterdir()} == before
    full.clear()
    assert _archived_once(a, log, loop) == ["disk-full"]
    assert not list(inbox.inbox.iterdir())
    assert _health(a, log)["status"] == "ok"


def test_a_full_disk_during_the_product_write_keeps_the_epoch_received(service):
    a, log, _, worker, loop = service
    full = threading.Event()
    full.set()

    def measure(reference_dir, epoch_dir, out):
        if full.is_set():
            out.mkdir(parents=True)
            (out / "surface.csv").write_text("x,y\n")  # half the products, then full
            raise OSError(errno.ENOSPC, "No space left on device", str(out / "summary.json"))
        return _measure(reference_dir, epoch_dir, out)

    worker.measure = measure
    loop.start()
    # More failed passes than max_attempts: the epoch is still not rejected.
    _until(
        lambda: _alarm(a, "disk-full", failures=2 * worker.max_attempts),
        "a disk-full alarm, twice max_attempts failed passes",
    )
    assert a.counts()["rejected"] == 0 and a.measurement(a.epochs()[0]["content_id"]) is None
    assert not list((a.root / "products").glob("*/*"))
    full.clear()
    assert _archived_once(a, log, loop) == ["disk-full"]


def test_a_database_away_during_ingest_loses_nothing(service):
    a, log, inbox, _, loop = service
    state = {"armed": True, "down": False}

    def unreachable(conn, cursor, statement, *args):
        # Away from the first insert of an epoch on: the store has it, the row not.
        if state["armed"] and statement.startswith("INSERT INTO epochs"):
            state["down"] = True
        if state["down"]:
            raise sa.exc.OperationalError(statement, {}, Exception("server closed the connection"))

    sa.event.listen(a.engine, "before_cursor_execute", unreachable)
    loop.start()
    alarm = _until(lambda: _alarm(a, "database-unreachable"), "a database alarm")
    assert "server closed the connection" in alarm["message"]
    health = _health(a, log)
    assert (health["ok"], health["status"], health["epochs"]) == (False, "degraded", {})
    assert len(list(inbox.inbox.iterdir())) == 2  # nothing left the inbox
    # The first epoch is complete in the store (its row to come), nothing half copied.
    (stored,) = (a.root / "epochs").iterdir()
    assert _files(stored) in [_files(p) for p in inbox.inbox.iterdir()]
    assert not list((a.root / "staging").iterdir())
    state.update(armed=False, down=False)
    assert _archived_once(a, log, loop) == ["database-unreachable"]
    sa.event.remove(a.engine, "before_cursor_execute", unreachable)


def test_the_backoff_doubles_up_to_its_cap():
    assert [backoff_s(n, 1.0, 60.0) for n in (1, 2, 3, 6, 7, 8, 100)] == [
        1.0,
        2.0,
        4.0,
        32.0,
        60.0,
        60.0,
        60.0,
    ]
