"""Retention: the oldest epochs' frames deleted at a size cap, products, rows and manifests kept."""

import json

import pytest
import sqlalchemy as sa

from dishsurf.errors import InputError
from dishsurf.service.archive import measurements
from dishsurf.service.ingest import Worker
from dishsurf.service.retention import DELETED_JSON, enforce_retention, raw_bytes
from dishsurf.service.settings import load_settings
from service.archive_ops_support import archive_epochs


def test_a_tiny_cap_deletes_the_oldest_frames_only_and_records_it(archive, tmp_path):
    a, log = archive
    ids = archive_epochs(a, log, tmp_path, [30.0, 40.0, 50.0, 60.0])
    ref, epochs = ids[0], ids[1:]
    size = {cid: raw_bytes(a.epoch_folder(cid)) for cid in ids}
    assert min(size.values()) > 0
    # Room for the reference's frames and two epochs': the two oldest epochs go.
    cap = size[ref] + size[epochs[2]] + size[epochs[3]]
    done = enforce_retention(a, log, cap)
    assert done.deleted == tuple(epochs[:2])
    assert done.freed_bytes == size[epochs[0]] + size[epochs[1]]
    assert done.raw_bytes == cap
    for cid in epochs[:2]:
        folder = a.epoch_folder(cid)
        assert sorted(p.name for p in folder.iterdir()) == ["epoch.json", DELETED_JSON]
        assert json.loads((folder / DELETED_JSON).read_text())["bytes"] == size[cid]
        assert a.epoch(cid)["state"] == "archived"  # the row stays
    with a.engine.connect() as conn:
        kept = conn.execute(sa.select(measurements.c.product_folder)).scalars().all()
    assert len(kept) == 4 and all((a.root / p / "summary.json").is_file() for p in kept)
    entries = [e for e in log.entries() if e["action"] == "raw-deleted"]
    assert [e["subject"] for e in entries] == list(epochs[:2])
    assert json.loads(entries[0]["detail_json"])["bytes"] == size[epochs[0]]
    assert log.verify().ok
    # Under the cap: nothing more. A cap of 1 byte: everything but the reference.
    assert enforce_retention(a, log, cap).deleted == ()
    assert enforce_retention(a, log, 1).deleted == tuple(epochs[2:])
    assert raw_bytes(a.epoch_folder(ref)) == size[ref]  # still measured against


def test_the_worker_keeps_the_cap_once_its_queue_is_empty(archive, tmp_path):
    a, log = archive
    ids = archive_epochs(a, log, tmp_path, [30.0, 40.0])
    Worker(a, log, raw_cap_bytes=1).retain()
    assert [raw_bytes(a.epoch_folder(cid)) > 0 for cid in ids] == [True, False, False]
    assert Worker(a, log).retain() is None  # no cap: nothing looked at


def test_the_cap_is_a_setting_in_bytes(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('root = "r"\nraw_cap_bytes = 2_000_000\n')
    assert load_settings(path).raw_cap_bytes == 2_000_000
    path.write_text('root = "r"\n')
    assert load_settings(path).raw_cap_bytes is None
    path.write_text('root = "r"\nraw_cap_bytes = 1.5e9\n')
    with pytest.raises(InputError, match="expected an integer > 0"):
        load_settings(path)
