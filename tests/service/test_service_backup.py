"""Online backup while epochs are ingested, and restore into a fresh archive, both databases."""

import json
import threading

import pytest
import sqlalchemy as sa

from dishsurf.errors import InputError
from dishsurf.service.archive import Archive, epochs, measurements, tree_digest
from dishsurf.service.audit import AuditLog
from dishsurf.service.backup import BACKUP_JSON, backup, restore, verify_backup
from dishsurf.service.ingest import Inbox, Worker, run_loop
from service.archive_ops_support import archive_epochs, drop_epochs, stub_measure
from service.service_support import BACKENDS, KEY


def _consistent(a):
    """Every archived epoch but the references has its measurement, and only those."""
    with a.engine.connect() as conn:
        archived = set(
            conn.scalars(
                sa.select(epochs.c.content_id).where(
                    epochs.c.state == "archived", epochs.c.is_reference.is_(False)
                )
            )
        )
        measured = conn.execute(
            sa.select(
                measurements.c.epoch_id,
                measurements.c.product_folder,
                measurements.c.product_sha256,
            )
        ).all()
    assert {m[0] for m in measured} == archived
    for _, rel, digest in measured:
        assert tree_digest(a.root / rel) == digest
    return archived


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_backup_during_ingest_restores_the_same_epochs_and_products(
    archive, backend, tmp_path, request
):
    a, log = archive
    archive_epochs(a, log, tmp_path, [30.0, 40.0])
    # Epochs keep arriving and being measured while the backup runs.
    inbox = Inbox(a, log, tmp_path / "inbox")
    worker = Worker(a, log, measure=stub_measure)
    stop = threading.Event()
    t = threading.Thread(
        target=run_loop, args=(inbox, worker, stop), kwargs={"poll_interval_s": 0.01}
    )
    t.start()
    try:
        drop_epochs(
            inbox,
            tmp_path / "more",
            [45.0 + i for i in range(6)],
            start_minute=10,
            reference=False,
        )
        manifest = backup(a, tmp_path / "bk")
    finally:
        stop.set()
        t.join()
    assert verify_backup(tmp_path / "bk") == manifest
    assert manifest["database"] == backend and manifest["rows"]["epochs"] >= 3
    if backend == "sqlite":
        url = None
    else:
        _, url = request.getfixturevalue("pg_cluster").new_database()
    restore(tmp_path / "bk", tmp_path / "restored", url)
    b = Archive(tmp_path / "restored", url)
    try:
        got = _consistent(b)
        assert len(got) == manifest["rows"]["measurements"] >= 2
        assert got <= _consistent(a)  # a moment of the source: its epochs, products alike
        for cid in got:
            assert b.measurement(cid)["summary_json"] == a.measurement(cid)["summary_json"]
            assert (b.epoch_folder(cid) / "epoch.json").read_bytes() == (
                a.epoch_folder(cid) / "epoch.json"
            ).read_bytes()
        restored_log = AuditLog(b.engine, KEY)
        assert restored_log.verify().ok
        assert len(restored_log.entries(limit=10**6)) == manifest["rows"]["audit"]
        # The restored archive goes on: a new epoch is archived with a new id.
        more = Inbox(b, restored_log, tmp_path / "inbox2")
        drop_epochs(more, tmp_path / "later", [70.0], start_minute=50, reference=False)
        more.scan()
        assert Worker(b, restored_log, measure=stub_measure).process_one() is not None
        assert restored_log.verify().ok and len(_consistent(b)) == len(got) + 1
    finally:
        b.close()


def test_restore_refuses_a_non_empty_archive_unless_forced_and_a_damaged_backup(archive, tmp_path):
    a, log = archive
    ids = archive_epochs(a, log, tmp_path, [30.0])
    backup(a, tmp_path / "bk")
    # A second backup into the same folder copies nothing again.
    assert backup(a, tmp_path / "bk")["folders_copied"] == 0
    with pytest.raises(InputError, match="not empty"):
        restore(tmp_path / "bk", a.root)
    restore(tmp_path / "bk", a.root, force=True)
    assert a.epoch(ids[1])["state"] == "archived" and log.verify().ok
    rel = a.measurement(ids[1])["product_folder"]
    (tmp_path / "bk" / rel / "surface.csv").write_text("altered\n")
    with pytest.raises(InputError, match="missing or altered"):
        restore(tmp_path / "bk", tmp_path / "fresh")
    (tmp_path / "bk" / BACKUP_JSON).write_text(json.dumps({"rows": {}}))
    with pytest.raises(InputError, match="differ from the manifest"):
        verify_backup(tmp_path / "bk")
    with pytest.raises(InputError, match="not a backup"):
        backup(a, tmp_path / "made")  # a folder of other files
