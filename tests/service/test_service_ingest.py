"""The inbox and the worker: exactly once, idempotent re-drops, conflicts refused, kills."""

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa

from dishsurf.io.products import read_measurement
from dishsurf.service.archive import Archive, audit, camera_health, epochs, measurements, timings
from dishsurf.service.audit import AuditLog
from dishsurf.service.ingest import Inbox, Worker, run_loop
from service.service_support import BACKENDS, KEY, drop, fake_epoch, retime

HERE = Path(__file__).parent
on_both = pytest.mark.parametrize("backend", BACKENDS)


def _state(a, cid):
    return a.epoch(cid)["state"]


def test_a_generic_small_epoch_is_archived_within_5_s(archive, service_epochs, tmp_path):
    a, log = archive
    inbox = Inbox(a, log, tmp_path / "inbox")
    worker = Worker(a, log)
    stop = threading.Event()
    t = threading.Thread(
        target=run_loop, args=(inbox, worker, stop), kwargs={"poll_interval_s": 0.1}
    )
    t.start()
    try:
        t0 = time.perf_counter()
        drop(service_epochs / "ref", inbox.inbox)
        drop(service_epochs / "e2", inbox.inbox)
        cid = json.loads((service_epochs / "e2" / "epoch.json").read_text())["content_id"]
        while time.perf_counter() - t0 < 5.0:
            row = a.epoch(cid)
            if row is not None and row["state"] in ("archived", "rejected"):
                break
            time.sleep(0.05)
        elapsed = time.perf_counter() - t0
    finally:
        stop.set()
        t.join()
    row = a.epoch(cid)
    assert row is not None and row["state"] == "archived", row
    assert elapsed < 5.0
    m = a.measurement(cid)
    products = read_measurement(a.root / m["product_folder"])
    assert products.provenance["epoch"]["content_id"] == cid
    # The stored summary is the product's, and the folder is named by its files.
    assert json.loads(m["summary_json"]) == products.summary
    assert m["product_folder"].endswith(m["product_sha256"])
    # generic-small at 0.5 mm RMS (the simulated truth): the solve sees motion of that size.
    assert 0.1 < products.summary["rms_normal_targets_mm"] < 1.0
    assert not list(inbox.inbox.iterdir())  # taken: gone from the inbox
    assert log.verify().ok


@on_both
def test_a_re_drop_returns_the_same_id_and_does_nothing(archive, tmp_path):
    a, log = archive
    inbox = Inbox(a, log, tmp_path / "inbox")
    src = fake_epoch(tmp_path / "e1", "2026-01-01T00:00:00Z")
    drop(src, inbox.inbox)
    (first,) = inbox.scan()
    n_audit = len(log.entries())
    drop(src, inbox.inbox, name="again")
    (again,) = inbox.scan()
    assert first.outcome == "received" and again.outcome == "same"
    assert again.content_id == first.content_id
    assert len(a.epochs()) == 1 and len(log.entries()) == n_audit
    assert not list(inbox.inbox.iterdir())


@on_both
def test_other_content_under_the_same_time_is_refused_and_audited(archive, tmp_path):
    a, log = archive
    inbox = Inbox(a, log, tmp_path / "inbox")
    drop(fake_epoch(tmp_path / "e1", "2026-01-01T00:00:00Z", seed=1), inbox.inbox)
    (first,) = inbox.scan()
    drop(fake_epoch(tmp_path / "e2", "2026-01-01T00:00:00Z", seed=2), inbox.inbox)
    (second,) = inbox.scan()
    assert second.outcome == "refused" and second.content_id != first.content_id
    assert "already" in second.reason
    assert [e["content_id"] for e in a.epochs()] == [first.content_id]
    last = log.entries()[-1]
    assert last["action"] == "epoch-refused" and last["subject"] == second.content_id
    # Kept aside, not lost.
    assert len(list((a.root / "refused").iterdir())) == 1


@on_both
def test_a_folder_whose_files_do_not_check_waits_then_is_refused(archive, tmp_path):
    a, log = archive
    now = [0.0]
    inbox = Inbox(a, log, tmp_path / "inbox", settle_s=10.0, clock=lambda: now[0])
    dest = drop(fake_epoch(tmp_path / "e1", "2026-01-01T00:00:00Z"), inbox.inbox)
    frame = next(p for p in dest.iterdir() if p.suffix == ".tif")
    data = bytearray(frame.read_bytes())
    data[-1] ^= 0xFF  # same size, other bytes: only the SHA-256 tells
    frame.write_bytes(bytes(data))
    assert [t.outcome for t in inbox.scan()] == ["waiting"]
    now[0] = 11.0
    (t,) = inbox.scan()
    assert t.outcome == "refused" and "SHA-256" in t.reason
    assert a.epochs() == []


@on_both
def test_a_manifest_value_longer_than_its_column_is_refused(archive, tmp_path):
    # PostgreSQL enforces VARCHAR(40) and VARCHAR(200) where SQLite would store
    # anything: both refuse such an epoch at the inbox, the same way, before any row.
    a, log = archive
    inbox = Inbox(a, log, tmp_path / "inbox", settle_s=0.0)
    long_time = "2026-01-01T00:00:00." + "0" * 20 + "Z"  # 41 characters
    drop(fake_epoch(tmp_path / "e1", long_time), inbox.inbox)
    drop(fake_epoch(tmp_path / "e2", "2026-01-01T00:00:00Z", telescope="t" * 201), inbox.inbox)
    reasons = [t.reason for t in inbox.scan() if t.outcome == "refused"]
    assert len(reasons) == 2
    assert "time_utc is 41 characters; expected a string of at most 40" in reasons[0]
    assert "telescope is 201 characters; expected a string of at most 200" in reasons[1]
    assert a.epochs() == []
    # At the columns' lengths: taken, and read back whole.
    drop(fake_epoch(tmp_path / "e3", long_time[:-2] + "Z", telescope="t" * 200), inbox.inbox)
    (t,) = inbox.scan()
    assert t.outcome == "received"
    row = a.epoch(t.content_id)
    # Stored as the canonical text of its instant (see test_service_instants.py).
    assert (row["time_utc"], row["telescope"]) == ("2026-01-01T00:00:00.000000Z", "t" * 200)


def _fake_measure(reference_dir, epoch_dir, out):
    """Products as the measurement writes them, without measuring: summary.json last."""
    out.mkdir(parents=True)
    (out / "surface.csv").write_text("x,y\n0,0\n")
    cameras = [{"id": "C1", "ok": True}, {"id": "C2", "ok": False, "reason": "no targets"}]
    summary = {"epoch": Path(epoch_dir).name, "cameras": cameras, "timings_s": {"solve_s": 0.25}}
    (out / "summary.json").write_text(json.dumps(summary))
    return ["a note"]


@on_both
def test_the_worker_archives_once_with_health_timings_and_audit(archive, tmp_path):
    a, log = archive
    inbox = Inbox(a, log, tmp_path / "inbox")
    drop(fake_epoch(tmp_path / "r", "2026-01-01T00:00:00Z", reference=True), inbox.inbox)
    drop(fake_epoch(tmp_path / "e", "2026-01-01T00:01:00Z"), inbox.inbox)
    taken = {t.folder.name: t.content_id for t in inbox.scan()}
    worker = Worker(a, log, measure=_fake_measure)
    assert [worker.process_one() for _ in range(3)] == [taken["r"], taken["e"], None]
    assert a.counts() == {"received": 0, "processing": 0, "archived": 2, "rejected": 0}
    m = a.measurement(taken["e"])
    assert m["reference_id"] == taken["r"] and m["product_folder"].endswith(m["product_sha256"])
    assert json.loads(m["summary_json"])["epoch"] == taken["e"]
    with a.engine.connect() as conn:
        health = conn.execute(
            sa.select(camera_health.c.camera, camera_health.c.ok, camera_health.c.reason)
            .where(camera_health.c.measurement_id == m["id"])
            .order_by(camera_health.c.camera)
        ).all()
        stages = dict(
            conn.execute(
                sa.select(timings.c.stage, timings.c.seconds).where(
                    timings.c.measurement_id == m["id"]
                )
            ).all()
        )
    assert [tuple(h) for h in health] == [("C1", True, None), ("C2", False, "no targets")]
    assert stages["solve_s"] == 0.25 and stages["service_measure_s"] > 0.0
    actions = [e["action"] for e in log.entries()]
    assert actions.count("epoch-archived") == 2 and actions[-1] == "measurement-notes"
    assert log.verify().ok


@on_both
def test_two_workers_claiming_at_once_take_two_epochs(archive, tmp_path, monkeypatch):
    # Both look up the oldest received epoch (the same one) before either updates it.
    a, log = archive
    inbox = Inbox(a, log, tmp_path / "inbox")
    for k in (1, 2):
        drop(fake_epoch(tmp_path / f"e{k}", f"2026-01-01T00:0{k}:00Z", seed=k), inbox.inbox)
    cids = [t.content_id for t in inbox.scan()]
    gate = threading.Barrier(2, timeout=20)
    look = Worker._oldest_received
    waited = set()

    def look_then_wait(self, conn):
        row = look(self, conn)
        if threading.get_ident() not in waited:
            waited.add(threading.get_ident())
            gate.wait()
        return row

    monkeypatch.setattr(Worker, "_oldest_received", look_then_wait)
    out = []
    threads = [
        threading.Thread(target=lambda: out.append(Worker(a, log).claim())) for _ in range(2)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert sorted(r["content_id"] for r in out) == sorted(cids)
    assert [a.epoch(c)["attempts"] for c in cids] == [1, 1]
    assert a.counts()["processing"] == 2


@on_both
def test_an_epoch_without_reference_is_rejected_with_its_reason(archive, tmp_path):
    a, log = archive
    inbox = Inbox(a, log, tmp_path / "inbox")
    drop(fake_epoch(tmp_path / "e1", "2026-01-01T00:00:00Z"), inbox.inbox)
    (t,) = inbox.scan()
    Worker(a, log, measure=lambda *args: pytest.fail("measured")).process_one()
    row = a.epoch(t.content_id)
    assert row["state"] == "rejected" and "no archived reference epoch" in row["reason"]


@on_both
def test_an_epoch_that_kills_the_worker_is_rejected_after_max_attempts(archive, tmp_path):
    a, log = archive
    inbox = Inbox(a, log, tmp_path / "inbox")
    drop(fake_epoch(tmp_path / "r", "2026-01-01T00:00:00Z", reference=True), inbox.inbox)
    drop(fake_epoch(tmp_path / "e", "2026-01-01T00:01:00Z"), inbox.inbox)
    taken = {t.folder.name: t.content_id for t in inbox.scan()}
    worker = Worker(a, log, max_attempts=2)
    worker.process_one()  # the reference
    for _ in range(2):  # claimed, then "killed" while processing
        assert worker.claim() is not None
        worker.recover()
    row = a.epoch(taken["e"])
    assert row["state"] == "rejected" and "died 2 times" in row["reason"]
    assert _state(a, taken["r"]) == "archived"


def _at_once(inboxes, folders, monkeypatch):
    """Take one folder per inbox in threads, all past their look-ups before any insert."""
    gate = threading.Barrier(len(inboxes), timeout=20)
    store = Inbox._store

    waited = set()

    def store_then_wait(self, folder, meta):
        moved = store(self, folder, meta)
        if threading.get_ident() not in waited:  # the first pass only, not a retry
            waited.add(threading.get_ident())
            gate.wait()  # every thread has looked the epoch up and found nothing
        return moved

    monkeypatch.setattr(Inbox, "_store", store_then_wait)
    out = [None] * len(inboxes)

    def take(k):
        out[k] = inboxes[k].take(folders[k])

    threads = [threading.Thread(target=take, args=(k,)) for k in range(len(inboxes))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert all(t is not None for t in out), "a taker died (see the thread's traceback)"
    return out


@on_both
def test_two_ingests_of_the_same_epoch_at_once_one_wins(
    archive, database_url, tmp_path, monkeypatch
):
    # Two watchers on two connections (two engines, as two processes would have) take
    # two drops of one epoch in the same instant: one receives it, the other finds it.
    a, log = archive
    b = Archive(a.root, database_url)
    try:
        inboxes = [
            Inbox(a, log, tmp_path / "in1"),
            Inbox(b, AuditLog(b.engine, KEY), tmp_path / "in2"),
        ]
        src = fake_epoch(tmp_path / "e1", "2026-01-01T00:00:00Z")
        folders = [drop(src, i.inbox) for i in inboxes]
        out = _at_once(inboxes, folders, monkeypatch)
    finally:
        b.close()
    assert sorted(t.outcome for t in out) == ["received", "same"]
    assert out[0].content_id == out[1].content_id
    assert [e["content_id"] for e in a.epochs()] == [out[0].content_id]
    received = [e for e in log.entries() if e["action"] == "epoch-received"]
    assert len(received) == 1
    assert log.verify().ok
    assert not any(list(i.inbox.iterdir()) for i in inboxes)
    assert sorted(p.name for p in (a.root / "epochs").iterdir()) == [out[0].content_id]
    assert not list((a.root / "staging").iterdir())


@on_both
def test_two_ingests_of_other_epochs_at_once_chain_the_audit(
    archive, database_url, tmp_path, monkeypatch
):
    # Two epochs at once: both received, their audit entries one after the other.
    a, log = archive
    b = Archive(a.root, database_url)
    try:
        inboxes = [
            Inbox(a, log, tmp_path / "in1"),
            Inbox(b, AuditLog(b.engine, KEY), tmp_path / "in2"),
        ]
        folders = [
            drop(fake_epoch(tmp_path / f"e{k}", f"2026-01-01T00:0{k}:00Z", seed=k), i.inbox)
            for k, i in enumerate(inboxes)
        ]
        out = _at_once(inboxes, folders, monkeypatch)
    finally:
        b.close()
    assert [t.outcome for t in out] == ["received", "received"]
    assert [e["seq"] for e in log.entries()] == [1, 2]
    assert log.verify().ok


def _stub_run(root, seed, url=None):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(HERE.parents[1] / "src"), str(HERE)])}
    p = subprocess.Popen(
        [
            sys.executable,
            str(HERE / "service_stub.py"),
            str(root),
            str(seed),
            *([url] if url else []),
        ],
        stdout=subprocess.PIPE,
        env=env,
    )
    assert p.stdout.readline().strip() == b"ready"
    return p


@on_both
def test_kills_at_random_moments_end_with_every_epoch_archived_once(
    tmp_path, backend, database_url
):
    rng = np.random.default_rng(7)
    root = tmp_path / "root"
    (root / "inbox").mkdir(parents=True)
    sources = [fake_epoch(tmp_path / "src" / "ref", "2026-01-01T00:00:00Z", reference=True)]
    sources += [
        fake_epoch(tmp_path / "src" / f"e{k:02d}", f"2026-01-01T00:{k:02d}:00Z", seed=k)
        for k in range(1, 13)
    ]
    pending = list(sources)
    kills = 0
    for run in range(5):
        p = _stub_run(root, seed=run, url=database_url)
        # A few drops while it runs (some during a kill's aftermath), the rest next time.
        for _ in range(3):
            if pending:
                drop(pending.pop(0), root / "inbox")
        if run < 4:
            time.sleep(rng.uniform(0.1, 0.6))
            p.send_signal(signal.SIGKILL)
            p.wait()
            p.stdout.close()
            kills += 1
            continue
        for src in pending:
            drop(src, root / "inbox")
        a = Archive(root, database_url, migrate=False)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 30 and a.counts()["archived"] < 13:
            time.sleep(0.1)
        p.send_signal(signal.SIGKILL)
        p.wait()
        p.stdout.close()
    assert kills == 4
    counts = a.counts()
    assert counts == {"received": 0, "processing": 0, "archived": 13, "rejected": 0}, counts
    with a.engine.connect() as conn:
        if backend == "sqlite":
            assert conn.exec_driver_sql("PRAGMA integrity_check").scalar() == "ok"
        rows = conn.execute(sa.select(measurements)).mappings().all()
        n_epochs = conn.execute(sa.select(sa.func.count()).select_from(epochs)).scalar()
        requeued = conn.execute(
            sa.select(sa.func.count()).where(audit.c.action == "epoch-requeued")
        ).scalar()
    assert n_epochs == 13 and len(rows) == 12
    assert len({r["epoch_id"] for r in rows}) == 12
    for r in rows:  # each product folder complete and named by its files
        folder = root / r["product_folder"]
        assert json.loads((folder / "summary.json").read_text())["epoch"] == r["epoch_id"]
    # No product folder and no staging left that no row names.
    assert a.sweep() == 0
    assert len(list((root / "products").glob("*/*"))) == 12
    assert AuditLog(a.engine, KEY).verify().ok
    a.close()
    print(f"kills: {kills}, epochs put back after a kill: {requeued}")


def test_retime_makes_distinct_natural_keys(tmp_path):
    src = fake_epoch(tmp_path / "e", "2026-01-01T00:00:00Z")
    copy = tmp_path / "f"
    shutil.copytree(src, copy)
    assert (
        retime(copy, "2026-01-01T00:05:00Z")
        != json.loads((src / "epoch.json").read_text())["content_id"]
    )
