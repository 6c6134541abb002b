"""Retention keeps every reference's frames: a late epoch is measured against an older one."""

import sqlalchemy as sa

from dishsurf.errors import InputError
from dishsurf.service.archive import measurements
from dishsurf.service.ingest import Inbox, Worker
from dishsurf.service.retention import enforce_retention, raw_bytes
from service.archive_ops_support import stub_measure
from service.service_support import drop, fake_epoch, retime


def _measure(reference_dir, epoch_dir, out):
    """The stub's products, refused (as a measurement would be) without the reference's frames."""
    if raw_bytes(reference_dir) == 0:
        raise InputError(f"reference {reference_dir.name[:12]}: its frames are missing")
    return stub_measure(reference_dir, epoch_dir, out)


def _drop(inbox, folder, time_utc, *, reference=False, seed=0):
    e = fake_epoch(folder, "x", reference=reference, seed=seed)
    cid = retime(e, time_utc, elevation_deg=45.0)
    drop(e, inbox.inbox)
    return cid


def _process(a, log):
    worker = Worker(a, log, measure=_measure)
    while worker.process_one() is not None:
        pass


def test_a_late_epoch_between_two_references_finds_the_older_ones_frames(archive, tmp_path):
    a, log = archive
    inbox = Inbox(a, log, tmp_path / "inbox")
    r1 = _drop(inbox, tmp_path / "r1", "2026-01-01T00:00:00Z", reference=True, seed=1)
    e1 = _drop(inbox, tmp_path / "e1", "2026-01-01T00:30:00Z", seed=2)
    r2 = _drop(inbox, tmp_path / "r2", "2026-01-01T02:00:00Z", reference=True, seed=3)
    e2 = _drop(inbox, tmp_path / "e2", "2026-01-01T02:30:00Z", seed=4)
    inbox.scan()
    _process(a, log)
    assert all(a.epoch(cid)["state"] == "archived" for cid in (r1, e1, r2, e2))
    # A cap of 1 byte: every epoch's frames go but the references'.
    assert set(enforce_retention(a, log, 1).deleted) == {e1, e2}
    assert raw_bytes(a.epoch_folder(r1)) > 0 and raw_bytes(a.epoch_folder(r2)) > 0
    # An epoch acquired at 01:00 arrives now: it is measured against R1, not rejected.
    late = _drop(inbox, tmp_path / "late", "2026-01-01T01:00:00Z", seed=5)
    inbox.scan()
    _process(a, log)
    assert a.epoch(late)["state"] == "archived", a.epoch(late)["reason"]
    with a.engine.connect() as conn:
        ref = conn.scalar(
            sa.select(measurements.c.reference_id).where(measurements.c.epoch_id == late)
        )
    assert ref == r1
