"""An online backup of the archive and its restore, on either database.

A backup folder holds:

* ``archive.sqlite``: the database at one moment. From SQLite it is SQLite's own
  online backup (:meth:`sqlite3.Connection.backup`, a consistent copy while the
  worker and the API write, WAL included). From PostgreSQL it is a logical copy made
  through SQLAlchemy inside one ``REPEATABLE READ READ ONLY`` transaction (one
  snapshot of every table) into a SQLite file of the same schema and revision;
* ``products/`` and ``epochs/``: the product folders and the epochs' files, copied
  after the database (a row names only a folder put in place before it committed,
  and products are never deleted, so every product the copy names is there).
  Content addressed: a folder already in the backup is not copied again, so a
  second backup into the same folder copies what is new only;
* ``backup.json``, written last: when, from where, the alembic revision, the rows
  per table. A folder without it is not a backup.

Why a logical copy rather than ``pg_dump``: it needs no client binaries of the
server's major version on the machine, a backup of either database restores into
either, and the copy is the one :func:`verify_backup` checks. ``pg_dump`` (on the
PATH in production; pgserver bundles one under ``pgserver/pginstall/bin``) stays the
tool for a whole cluster.

:func:`restore` checks the backup, migrates a temporary copy of its database to the
newest revision (the migrations are the truth of how older rows become newer ones; a
backup of a revision the code does not know is refused), refuses a target that holds
anything unless told (``force``: its rows are deleted first), brings the target to
the newest revision, copies the rows in the order the foreign keys need
(PostgreSQL's id sequences then set past the copied ids) and copies the folders.
The audit chain is copied as it was: it verifies with the service's key, which is
not in the backup (keep the key file apart, as a secret). Given that key, the
restore appends an entry ``restored-from-backup`` and anchors the restored chain's
head: an anchor left from before would name an entry past it.
"""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import tempfile
from pathlib import Path

import sqlalchemy as sa

from dishsurf.errors import InputError
from dishsurf.io.atomic import write_json
from dishsurf.service.archive import (
    Archive,
    current_revision,
    make_engine,
    measurements,
    metadata,
    tree_digest,
    upgrade,
    utc_now,
)

__all__ = ["BACKUP_JSON", "backup", "restore", "verify_backup"]

BACKUP_JSON = "backup.json"
_DB = "archive.sqlite"
_FOLDERS = ("products", "epochs")


def _counts(conn):
    return {
        t.name: conn.execute(sa.select(sa.func.count()).select_from(t)).scalar()
        for t in metadata.sorted_tables
    }


def _sqlite_copy(src_path, dest):
    """SQLite's online backup of the database file ``src_path`` into ``dest``."""
    src = sqlite3.connect(src_path)
    out = sqlite3.connect(dest)
    try:
        with out:
            src.backup(out)
    finally:
        out.close()
        src.close()


def _logical_copy(archive, dest):
    """Every table of the archive, read in one snapshot, into the SQLite file ``dest``."""
    rev = current_revision(archive.engine)
    target = make_engine(f"sqlite:///{dest}")
    try:
        upgrade(target, rev)
        with archive.engine.connect() as src, target.begin() as out:
            if archive.engine.dialect.name == "postgresql":
                src.execute(sa.text("SET TRANSACTION ISOLATION LEVEL REPEATABLE READ READ ONLY"))
            _copy_rows(src, out)
    finally:
        target.dispose()


def _copy_rows(src, out, *, batch=1000):
    for table in metadata.sorted_tables:
        result = src.execute(sa.select(table).order_by(*table.primary_key.columns))
        while rows := result.mappings().fetchmany(batch):
            out.execute(sa.insert(table), [dict(r) for r in rows])


def _copy_missing(src_root, dest_root):
    """Copy each content-addressed folder of ``src_root`` that ``dest_root`` lacks.

    Returns
    -------
    int
        Folders copied.
    """
    copied = 0
    for sub in _FOLDERS:
        base = Path(src_root) / sub
        if not base.is_dir():
            continue
        # products/ab/<digest> and epochs/<content id>: the leaves are the named folders.
        leaves = (
            [p for shard in base.iterdir() for p in shard.iterdir()]
            if sub == "products"
            else list(base.iterdir())
        )
        for leaf in leaves:
            if not leaf.is_dir() or ".tmp-" in leaf.name:
                continue
            dest = Path(dest_root) / leaf.relative_to(src_root)
            if dest.exists():
                continue
            dest.parent.mkdir(parents=True, exist_ok=True)
            tmp = dest.with_name(f"{dest.name}.tmp-{os.getpid()}")
            shutil.rmtree(tmp, ignore_errors=True)
            shutil.copytree(leaf, tmp)
            os.replace(tmp, dest)
            copied += 1
    return copied


def backup(archive, out):
    """Back the archive up into the folder ``out`` while the service runs.

    Parameters
    ----------
    archive : dishsurf.service.archive.Archive
        The archive.
    out : str or Path
        The backup folder: new, or an earlier backup (its folders are kept and only
        what is missing is copied; its database is replaced).

    Returns
    -------
    dict
        The manifest written as ``backup.json``.
    """
    out = Path(out)
    # An earlier backup killed before its manifest still has its database: go on.
    earlier = (out / BACKUP_JSON).is_file() or (out / _DB).is_file()
    if out.exists() and any(out.iterdir()) and not earlier:
        raise InputError(
            f"--out {out}: a folder that is not a backup; "
            "expected a new or empty folder or an earlier backup"
        )
    out.mkdir(parents=True, exist_ok=True)
    started = utc_now()
    tmp = out / f"{_DB}.tmp-{os.getpid()}"
    tmp.unlink(missing_ok=True)
    if archive.engine.dialect.name == "sqlite":
        _sqlite_copy(archive.engine.url.database, tmp)
    else:
        _logical_copy(archive, tmp)
    copy = make_engine(f"sqlite:///{tmp}")
    try:
        with copy.connect() as conn:
            counts = _counts(conn)
        revision = current_revision(copy)
    finally:
        copy.dispose()
    (out / BACKUP_JSON).unlink(missing_ok=True)  # incomplete until the new manifest
    os.replace(tmp, out / _DB)
    copied = _copy_missing(archive.root, out)
    manifest = {
        "format": "dishsurf-backup/1",
        "started_utc": started,
        "finished_utc": utc_now(),
        "source": archive.engine.url.render_as_string(hide_password=True),
        "database": archive.engine.dialect.name,
        "revision": revision,
        "rows": counts,
        "folders_copied": copied,
    }
    write_json(out / BACKUP_JSON, manifest)
    return manifest


def verify_backup(folder):
    """Check a backup: its manifest, its rows per table and every product's digest.

    Parameters
    ----------
    folder : str or Path
        A backup folder.

    Returns
    -------
    dict
        The manifest.

    Raises
    ------
    InputError
        No manifest or database, rows that do not match the manifest, a product
        folder missing or whose files do not have its digest.
    """
    folder = Path(folder)
    try:
        manifest = json.loads((folder / BACKUP_JSON).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        raise InputError(
            f"{folder}: no readable {BACKUP_JSON}; expected a folder written by backup"
        ) from None
    if not (folder / _DB).is_file():
        raise InputError(f"{folder}: no {_DB}; expected the backup's database")
    engine = make_engine(f"sqlite:///{folder / _DB}")
    try:
        with engine.connect() as conn:
            counts = _counts(conn)
            products = conn.execute(
                sa.select(measurements.c.product_folder, measurements.c.product_sha256)
            ).all()
    finally:
        engine.dispose()
    if counts != manifest.get("rows"):
        raise InputError(
            f"{folder}: rows per table {counts} differ from the manifest's {manifest.get('rows')}"
        )
    for rel, digest in products:
        path = folder / rel
        if not path.is_dir() or tree_digest(path) != digest:
            raise InputError(
                f"{folder}: product {rel} is missing or altered; "
                f"expected files of SHA-256 {digest[:12]}"
            )
    return manifest


def _is_empty(archive):
    with archive.engine.connect() as conn:
        rows = sum(_counts(conn).values())
    files = any(any((archive.root / sub).iterdir()) for sub in _FOLDERS)
    return rows == 0 and not files


def _at_head(folder, tmp):
    """A copy of the backup's database in ``tmp``, migrated to the code's newest revision.

    The migrations say how each revision's rows become the next one's, so the rows are
    copied from the copy (the backup itself is left as it was).

    Raises
    ------
    InputError
        A backup of a revision this code does not know (made by a newer version).
    """
    from alembic.util.exc import CommandError

    _sqlite_copy(folder / _DB, tmp / _DB)
    engine = make_engine(f"sqlite:///{tmp / _DB}")
    try:
        upgrade(engine)
    except CommandError:
        rev = current_revision(engine)
        engine.dispose()
        raise InputError(
            f"{folder}: a backup at schema revision {rev!r}, which this version does not "
            "know; expected one made by this version or an older one"
        ) from None
    return engine


def _audit_restored(target, folder, key, anchor_file):
    """Record the restore in the restored chain and anchor its head (see :func:`restore`)."""
    from dishsurf.service.audit import AuditLog

    log = AuditLog(target.engine, key, anchor_file=anchor_file)
    check = log.verify_chain_only()
    if not check.ok:
        return None, f"entry {check.first_bad_seq}: {check.reason}"
    with target.engine.begin() as conn:
        log.append(
            conn,
            actor="restore",
            action="restored-from-backup",
            subject=str(folder),
            detail={"backup": str(folder), "entries_restored": check.n_entries},
        )
    return (log.reanchor() if anchor_file is not None else None), ""


def restore(folder, root, url=None, *, force=False, key=None, anchor_file=None):
    """Restore a backup into an archive root and database.

    Parameters
    ----------
    folder : str or Path
        The backup (checked first, :func:`verify_backup`).
    root : str or Path
        The archive root to restore into.
    url : str, optional
        Its database (default: SQLite ``ROOT/archive.sqlite``).
    force : bool
        Restore into an archive that holds rows or folders (its rows are deleted
        first; its folders kept, the backup's added).
    key : bytes, optional
        The service's audit key. When the restored chain verifies under it, the
        restore appends an entry ``restored-from-backup`` and anchors the chain's head
        in ``anchor_file``, whatever the old anchor named (it may name an entry past
        the restored chain, after which anchoring would stop).
    anchor_file : str or Path, optional
        The settings' ``audit_anchor_file``.

    Returns
    -------
    dict
        The backup's manifest, with ``anchored_seq`` (the entry anchored, or None) and
        ``audit_problem`` (why the chain did not verify under ``key``, or "").

    Raises
    ------
    InputError
        A backup that does not check or was made by a newer version, or a target not
        empty without ``force``.
    """
    folder = Path(folder)
    manifest = verify_backup(folder)
    target = Archive(root, url, migrate=False)
    try:
        with tempfile.TemporaryDirectory(prefix=".restore-", dir=target.root) as tmp:
            source = _at_head(folder, Path(tmp))
            try:
                upgrade(target.engine)  # both at the newest revision: the same columns
                if not _is_empty(target) and not force:
                    raise InputError(
                        f"restore into {root}: the archive is not empty; "
                        "expected an empty one (or force)"
                    )
                with source.connect() as src, target.engine.begin() as out:
                    for table in reversed(metadata.sorted_tables):
                        out.execute(sa.delete(table))
                    _copy_rows(src, out)
                    if target.engine.dialect.name == "postgresql":
                        _reset_sequences(out)
            finally:
                source.dispose()
        _copy_missing(folder, target.root)
        seq, problem = (
            (None, "no key") if key is None else _audit_restored(target, folder, key, anchor_file)
        )
    finally:
        target.close()
    return {**manifest, "anchored_seq": seq, "audit_problem": problem}


def _reset_sequences(conn):
    """Set PostgreSQL's id sequences past the ids copied in (the next insert's id is new)."""
    for table in metadata.sorted_tables:
        for col in table.primary_key.columns:
            if col.autoincrement is True and isinstance(col.type, sa.Integer):
                conn.execute(
                    sa.text(
                        f"SELECT setval(pg_get_serial_sequence('{table.name}', '{col.name}'), "
                        f"COALESCE((SELECT MAX({col.name}) FROM {table.name}), 0) + 1, false)"
                    )
                )
