"""The inbox on the archive's file system: a drop renamed into the store, not copied;
a kill or a database away between the rename and the row; the watcher beside the
worker; the files hashed in threads; the alarms of two threads."""

import errno
import json
import os
import threading
import time
from pathlib import Path

import pytest
import sqlalchemy as sa

from dishsurf.errors import InputError
from dishsurf.service import ingest
from dishsurf.service.ingest import Inbox, Worker, run_loop, service_alarms, verify_epoch_folder
from service.service_support import drop, fake_epoch


def _measure(reference_dir, epoch_dir, out):
    """Products as the measurement writes them, without measuring: summary.json last."""
    out.mkdir(parents=True)
    (out / "surface.csv").write_text("x,y\n0,0\n")
    summary = {"epoch": Path(epoch_dir).name, "cameras": [{"id": "C1", "ok": True}]}
    (out / "summary.json").write_text(json.dumps(summary))
    return []


def _inodes(folder):
    return {p.relative_to(folder).as_posix(): p.stat().st_ino for p in folder.rglob("*")}


def _actions(log, cid):
    return [e["action"] for e in log.entries() if e["subject"] == cid]


def test_a_drop_on_the_same_file_system_is_renamed_not_copied(archive, tmp_path):
    a, log = archive
    inbox = Inbox(a, log, tmp_path / "inbox")
    assert inbox.rename  # tmp_path: the inbox and ROOT/epochs on one file system
    dropped = drop(fake_epoch(tmp_path / "e1", "2026-01-01T00:00:00Z"), inbox.inbox)
    before = _inodes(dropped)
    (t,) = inbox.scan()
    stored = a.epoch_folder(t.content_id)
    assert t.outcome == "received" and not dropped.exists()
    # The very files dropped (same inodes): no byte copied, every one still checks.
    assert _inodes(stored) == before
    assert verify_epoch_folder(stored)["content_id"] == t.content_id
    assert a.epoch(t.content_id)["state"] == "received"
    assert not list((a.root / "staging").iterdir())


@pytest.mark.parametrize("extra", ["stray file", "second link", "forced copy"])
def test_a_folder_that_is_not_only_its_files_is_copied(archive, tmp_path, extra):
    # A stray file would be stored with the epoch, a hard link would let a writer
    # outside the inbox change the stored bytes: such a folder is copied, listed files only.
    a, log = archive
    inbox = Inbox(a, log, tmp_path / "inbox", rename=extra != "forced copy")
    dropped = drop(fake_epoch(tmp_path / "e1", "2026-01-01T00:00:00Z"), inbox.inbox)
    frame = next(p for p in dropped.iterdir() if p.suffix == ".tif")
    if extra == "stray file":
        (dropped / "notes.txt").write_text("camera log\n")
    elif extra == "second link":
        os.link(frame, tmp_path / "elsewhere.tif")
    ino = frame.stat().st_ino
    (t,) = inbox.scan()
    stored = a.epoch_folder(t.content_id)
    assert t.outcome == "received" and not dropped.exists()
    assert (stored / frame.name).stat().st_ino != ino  # a copy
    assert sorted(p.name for p in stored.iterdir()) == sorted(["epoch.json", frame.name])


def test_a_kill_between_the_rename_and_the_row_is_recorded_by_recover(archive, tmp_path):
    a, log = archive
    inbox = Inbox(a, log, tmp_path / "inbox")
    drop(fake_epoch(tmp_path / "r", "2026-01-01T00:00:00Z", reference=True), inbox.inbox)
    inbox.scan()
    dropped = drop(fake_epoch(tmp_path / "e", "2026-01-01T00:01:00Z", seed=3), inbox.inbox)
    cid = json.loads((dropped / "epoch.json").read_text())["content_id"]
    insert = ingest._insert_received

    def killed(conn, log, meta, **detail):
        # A kill: nothing after this point runs (not an Exception: no handler sees it).
        raise KeyboardInterrupt

    ingest._insert_received = killed
    try:
        with pytest.raises(KeyboardInterrupt):
            inbox.scan()
    finally:
        ingest._insert_received = insert
    # Gone from the inbox, complete in the store, no row: the next scan cannot see it.
    assert not dropped.exists() and a.epoch(cid) is None
    assert (a.epoch_folder(cid) / "epoch.json").is_file()
    # A new process: its inbox finds nothing; the worker's start records the epoch.
    again = Inbox(a, log, tmp_path / "inbox")
    assert again.scan() == []
    worker = Worker(a, log, measure=_measure)
    assert worker.recover() == 1
    assert a.epoch(cid)["state"] == "received"
    received = [e for e in log.entries() if e["subject"] == cid]
    assert [e["action"] for e in received] == ["epoch-received"]
    assert json.loads(received[0]["detail_json"])["adopted"] is True
    while worker.process_one() is not None:
        pass
    assert a.epoch(cid)["state"] == "archived" and a.measurement(cid) is not None
    # Exactly once: a second start finds nothing more to record.
    assert worker.recover() == 0
    assert _actions(log, cid) == ["epoch-received", "epoch-archived"]
    assert log.verify().ok


def test_a_stored_folder_that_does_not_check_is_refused_by_recover(archive, tmp_path):
    a, log = archive
    src = fake_epoch(tmp_path / "e", "2026-01-01T00:00:00Z")
    cid = json.loads((src / "epoch.json").read_text())["content_id"]
    stored = a.epoch_folder(cid)
    os.rename(drop(src, tmp_path / "elsewhere"), stored)
    frame = next(p for p in stored.iterdir() if p.suffix == ".tif")
    data = bytearray(frame.read_bytes())
    data[-1] ^= 0xFF
    frame.write_bytes(bytes(data))
    assert Worker(a, log).recover() == 0
    assert a.epoch(cid) is None and not stored.exists()
    (kept,) = (a.root / "refused").iterdir()
    assert kept.name.startswith(f"stored-{cid}")
    last = log.entries()[-1]
    assert (last["action"], last["subject"]) == ("epoch-refused", cid)
    assert "SHA-256" in json.loads(last["detail_json"])["reason"]


def test_a_database_away_after_the_rename_is_recorded_by_the_next_scan(archive, tmp_path):
    a, log = archive
    inbox = Inbox(a, log, tmp_path / "inbox")
    dropped = drop(fake_epoch(tmp_path / "e", "2026-01-01T00:00:00Z"), inbox.inbox)
    cid = json.loads((dropped / "epoch.json").read_text())["content_id"]
    down = {"on": True}

    def unreachable(conn, cursor, statement, *args):
        if down["on"] and statement.startswith("INSERT INTO epochs"):
            raise sa.exc.OperationalError(statement, {}, Exception("server closed the connection"))

    sa.event.listen(a.engine, "before_cursor_execute", unreachable)
    try:
        with pytest.raises(sa.exc.OperationalError) as err:
            inbox.scan()
        assert ingest.fault_kind(err.value) == "database-unreachable"
        assert not dropped.exists() and a.epoch(cid) is None
        with pytest.raises(sa.exc.OperationalError):
            inbox.scan()  # still away: still held
        down["on"] = False
        (t,) = inbox.scan()
    finally:
        sa.event.remove(a.engine, "before_cursor_execute", unreachable)
    assert (t.outcome, t.content_id) == ("received", cid)
    assert a.epoch(cid)["state"] == "received" and inbox.scan() == []
    assert _actions(log, cid) == ["epoch-received"]


def test_a_full_disk_at_the_fsync_leaves_the_drop_in_the_inbox(archive, tmp_path, monkeypatch):
    a, log = archive
    inbox = Inbox(a, log, tmp_path / "inbox")
    dropped = drop(fake_epoch(tmp_path / "e", "2026-01-01T00:00:00Z"), inbox.inbox)
    before = _inodes(dropped)
    fsync = ingest._fsync

    def full(path):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(ingest, "_fsync", full)
    with pytest.raises(OSError) as err:
        inbox.scan()
    assert ingest.fault_kind(err.value) == "disk-full"
    assert _inodes(dropped) == before and not list((a.root / "epochs").iterdir())
    assert a.epochs() == []
    monkeypatch.setattr(ingest, "_fsync", fsync)
    (t,) = inbox.scan()
    assert t.outcome == "received" and _inodes(a.epoch_folder(t.content_id)) == before


def test_a_renamed_drop_that_loses_its_natural_key_is_refused(archive, tmp_path, monkeypatch):
    # Another process records other content under the same (telescope, time_utc)
    # between this one's look-up and its insert: the renamed folder is refused whole.
    a, log = archive
    inbox = Inbox(a, log, tmp_path / "inbox")
    drop(fake_epoch(tmp_path / "e1", "2026-01-01T00:00:00Z", seed=1), inbox.inbox)
    (first,) = inbox.scan()
    dropped = drop(fake_epoch(tmp_path / "e2", "2026-01-01T00:00:00Z", seed=2), inbox.inbox)
    holder = ingest._holder
    calls = []

    def not_yet(archive, meta):
        calls.append(meta["content_id"])
        return None if len(calls) == 1 else holder(archive, meta)

    monkeypatch.setattr(ingest, "_holder", not_yet)
    (t,) = inbox.scan()
    assert t.outcome == "refused" and first.content_id[:12] in t.reason
    assert not dropped.exists() and not a.epoch_folder(t.content_id).exists()
    assert [e["content_id"] for e in a.epochs()] == [first.content_id]
    (kept,) = (a.root / "refused").iterdir()
    assert verify_epoch_folder(kept)["content_id"] == t.content_id  # kept whole
    assert log.entries()[-1]["action"] == "epoch-refused"


def test_sizes_are_checked_before_any_file_is_hashed(tmp_path, monkeypatch):
    src = fake_epoch(tmp_path / "e", "2026-01-01T00:00:00Z")
    assert verify_epoch_folder(src, threads=2)["content_id"]
    frame = next(p for p in src.iterdir() if p.suffix == ".tif")
    with open(frame, "ab") as fh:
        fh.write(b"\0")  # still being written
    hashed = []
    monkeypatch.setattr(ingest, "_sha256", lambda p: hashed.append(p) or "0" * 64)
    with pytest.raises(InputError, match="does not match its size"):
        verify_epoch_folder(src)
    assert hashed == []


def test_the_watcher_takes_a_drop_while_an_epoch_is_measured(archive, tmp_path):
    a, log = archive
    inbox = Inbox(a, log, tmp_path / "inbox")
    measuring = threading.Event()

    def slow(reference_dir, epoch_dir, out):
        measuring.set()
        time.sleep(1.0)
        return _measure(reference_dir, epoch_dir, out)

    worker = Worker(a, log, measure=slow)
    # A reference and two epochs in one pass, named against their time order.
    drop(fake_epoch(tmp_path / "r", "2026-01-01T00:00:00Z", reference=True), inbox.inbox, "z")
    drop(fake_epoch(tmp_path / "e1", "2026-01-01T00:01:00Z", seed=1), inbox.inbox, "y")
    drop(fake_epoch(tmp_path / "e2", "2026-01-01T00:02:00Z", seed=2), inbox.inbox, "x")
    stop = threading.Event()
    loop = threading.Thread(
        target=run_loop, args=(inbox, worker, stop), kwargs={"poll_interval_s": 0.05}
    )
    loop.start()
    try:
        assert measuring.wait(10.0)
        late = drop(fake_epoch(tmp_path / "e3", "2026-01-01T00:03:00Z", seed=3), inbox.inbox)
        t_drop = time.monotonic()
        while late.exists() and time.monotonic() - t_drop < 5.0:
            time.sleep(0.01)
        taken_s = time.monotonic() - t_drop
        t0 = time.monotonic()
        while a.counts()["archived"] < 4 and time.monotonic() - t0 < 10.0:
            time.sleep(0.02)
    finally:
        stop.set()
        loop.join()
    # Taken within the measurement at hand (1 s), not after the two measurements queued.
    assert taken_s < 0.8, taken_s
    assert a.counts()["archived"] == 4
    rows = sorted(a.epochs(), key=lambda r: r["time_utc"])
    archived = [e["subject"] for e in log.entries() if e["action"] == "epoch-archived"]
    assert archived == [r["content_id"] for r in rows]  # by epoch time, reference first
    assert all(a.epoch(r["content_id"])["reason"] is None for r in rows)
    assert log.verify().ok


def test_an_alarm_clears_once_every_thread_that_met_it_went_through(archive):
    a, log = archive
    alarms = service_alarms(a)
    alarms.raise_alarm("disk-full", "OSError: full", source="watcher")
    alarms.raise_alarm("disk-full", "OSError: full", source="worker")
    assert alarms.clear(a, log, source="worker") == 0  # the watcher still meets it
    assert [x["kind"] for x in alarms.active()] == ["disk-full"]
    assert alarms.clear(a, log, source="watcher") == 1
    assert alarms.active() == [] and alarms.clear(a, log, source="watcher") == 0
    cleared = [e for e in log.entries() if e["action"] == "service-alarm-cleared"]
    assert [(e["subject"], json.loads(e["detail_json"])["failures"]) for e in cleared] == [
        ("disk-full", 2)
    ]


def test_drops_waiting_at_a_start_are_queued_before_the_worker_claims(archive, tmp_path):
    # A reference and a later epoch queued already, an earlier epoch in the inbox when
    # the loop starts: the earlier one is measured before the later one.
    a, log = archive
    inbox = Inbox(a, log, tmp_path / "inbox")
    drop(fake_epoch(tmp_path / "r", "2026-01-01T00:00:00Z", reference=True), inbox.inbox)
    drop(fake_epoch(tmp_path / "e2", "2026-01-01T00:02:00Z", seed=2), inbox.inbox)
    inbox.scan()
    drop(fake_epoch(tmp_path / "e1", "2026-01-01T00:01:00Z", seed=1), inbox.inbox)
    ready, looked = inbox._ready, []

    def slow_first_look(folder):
        if not looked:
            time.sleep(0.3)  # a slow inbox listing, on a busy disk
        looked.append(folder)
        return ready(folder)

    inbox._ready = slow_first_look
    worker = Worker(a, log, measure=_measure)
    stop = threading.Event()
    loop = threading.Thread(
        target=run_loop, args=(inbox, worker, stop), kwargs={"poll_interval_s": 0.02}
    )
    loop.start()
    try:
        t0 = time.monotonic()
        while a.counts()["archived"] < 3 and time.monotonic() - t0 < 10.0:
            time.sleep(0.02)
    finally:
        stop.set()
        loop.join()
    by_time = [r["content_id"] for r in sorted(a.epochs(), key=lambda r: r["time_utc"])]
    archived = [e["subject"] for e in log.entries() if e["action"] == "epoch-archived"]
    assert archived == by_time
