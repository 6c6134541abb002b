"""Restore: a backup at an older schema revision, a newer one refused, the audit re-anchored."""

import json

import pytest
import sqlalchemy as sa
from typer.testing import CliRunner

from dishsurf.cli.main import app
from dishsurf.errors import InputError
from dishsurf.service.archive import Archive, downgrade, epochs, make_engine
from dishsurf.service.audit import AuditLog
from dishsurf.service.backup import BACKUP_JSON, backup, restore
from service.archive_ops_support import archive_epochs
from service.service_support import BACKENDS, KEY


def _set_revision(bk, revision):
    """Bring the backup's database to ``revision`` (0001: by its migration) and say so."""
    # The archive's engine (foreign keys on): 0002's downgrade turns them off for its copy.
    engine = make_engine(f"sqlite:///{bk / 'archive.sqlite'}")
    try:
        if revision == "0001":
            downgrade(engine, "0001")
        else:  # a revision no migration of this code knows
            with engine.begin() as conn:
                conn.execute(
                    sa.text("UPDATE alembic_version SET version_num = :r"), {"r": revision}
                )
    finally:
        engine.dispose()
    manifest = json.loads((bk / BACKUP_JSON).read_text())
    (bk / BACKUP_JSON).write_text(json.dumps({**manifest, "revision": revision}))


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_backup_at_revision_0001_restores_through_the_migrations(
    archive, backend, tmp_path, request
):
    a, log = archive
    ids = archive_epochs(a, log, tmp_path, [30.0, 40.0])
    backup(a, tmp_path / "bk")
    _set_revision(tmp_path / "bk", "0001")  # as a backup made before `attempts` existed
    url = None
    if backend == "postgresql":
        _, url = request.getfixturevalue("pg_cluster").new_database()
    restore(tmp_path / "bk", tmp_path / "restored", url)
    b = Archive(tmp_path / "restored", url)
    try:
        with b.engine.connect() as conn:
            got = dict(conn.execute(sa.select(epochs.c.content_id, epochs.c.attempts)).all())
        assert sorted(got) == sorted(ids) and set(got.values()) == {0}  # 0002's default
        for cid in ids[1:]:
            assert b.measurement(cid)["summary_json"] == a.measurement(cid)["summary_json"]
        assert AuditLog(b.engine, KEY).verify().ok
    finally:
        b.close()


def test_a_backup_newer_than_the_code_is_refused_in_one_line(archive, tmp_path):
    a, log = archive
    archive_epochs(a, log, tmp_path, [30.0])
    backup(a, tmp_path / "bk")
    _set_revision(tmp_path / "bk", "0099")
    with pytest.raises(InputError, match="revision '0099', which this version does not know"):
        restore(tmp_path / "bk", tmp_path / "restored")


def test_restore_force_re_anchors_the_restored_chain_and_records_it(archive, tmp_path):
    a, _ = archive
    anchor = tmp_path / "audit.anchor"
    log = AuditLog(a.engine, KEY, anchor_file=anchor)
    archive_epochs(a, log, tmp_path, [30.0])
    backup(a, tmp_path / "bk")
    n_backed_up = len(log.entries())
    with a.engine.begin() as conn:  # entries after the backup, anchored
        for i in range(3):
            log.append(conn, actor="op", action="note", subject="-", detail={"i": i})
    assert log.anchor() == n_backed_up + 3
    got = restore(tmp_path / "bk", a.root, force=True, key=KEY, anchor_file=anchor)
    # The restored chain, one entry more that says so, anchored at its head.
    assert got["anchored_seq"] == n_backed_up + 1 and got["audit_problem"] == ""
    check = log.verify()
    assert check.ok and check.anchored_seq == n_backed_up + 1, check
    last = log.entries()[-1]
    assert last["action"] == "restored-from-backup" and last["subject"] == str(tmp_path / "bk")
    # Anchoring goes on from there.
    with a.engine.begin() as conn:
        log.append(conn, actor="op", action="note", subject="-")
    assert log.anchor() == n_backed_up + 2 and log.verify().ok


def test_the_restore_command_says_where_it_anchored(archive, tmp_path):
    a, log = archive
    archive_epochs(a, log, tmp_path, [30.0])
    backup(a, tmp_path / "bk")
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    (fresh / "audit.key").write_bytes(KEY + b"\n")
    (tmp_path / "fresh.toml").write_text(f'root = "{fresh}"\n')
    r = CliRunner().invoke(
        app,
        ["archive", "restore", str(tmp_path / "bk"), "--settings", str(tmp_path / "fresh.toml")],
    )
    n = len(log.entries()) + 1
    assert r.exit_code == 0, r.output
    assert f"anchored at entry {n} in {fresh / 'audit.anchor'}" in r.output
    b = Archive(fresh)
    try:
        assert AuditLog(b.engine, KEY, anchor_file=fresh / "audit.anchor").verify().ok
    finally:
        b.close()
