"""The raw windows' retention: the oldest epochs' frames deleted at a size cap.

An epoch's frames (the readout windows) are kept as files in ``ROOT/epochs/<content
id>``, named by its content id, never in the database. They are the archive's bulk:
once an epoch is measured its products hold what the service reports, so when the
frames together exceed ``raw_cap_bytes`` (:class:`~dishsurf.service.settings.
Settings`), :func:`enforce_retention` deletes the frames of the oldest epochs (by
acquisition time) until they fit. It keeps:

* every epoch's ``epoch.json`` (its manifest: what was there, with each file's
  SHA-256), its database rows and its products;
* the frames of epochs not yet ``archived`` or ``rejected`` (still to be measured);
* the frames of every archived reference epoch: an epoch is measured against its
  telescope's newest reference at or before its own time, so an epoch that arrives
  late (acquired between two references) needs the older one, and no pass can know
  which late epochs are still to come. References are few (one per re-setting of
  the panels), so keeping them all costs little. The cap is a target: these may
  keep the total above it.

Each deletion is recorded twice: an audit entry ``raw-deleted`` (bytes and files
freed) and a file ``raw-deleted.json`` beside the manifest.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass

import sqlalchemy as sa

from dishsurf.io.atomic import write_json
from dishsurf.io.epoch import EPOCH_JSON
from dishsurf.service.archive import epochs, utc_now

__all__ = ["DELETED_JSON", "Retained", "enforce_retention", "raw_bytes"]

DELETED_JSON = "raw-deleted.json"
_KEEP = {EPOCH_JSON, DELETED_JSON}


@dataclass(frozen=True)
class Retained:
    """What one pass of :func:`enforce_retention` did.

    Attributes
    ----------
    deleted : tuple of str
        Content ids whose frames were deleted, oldest first.
    freed_bytes : int
    raw_bytes : int
        The frames' total after the pass.
    """

    deleted: tuple
    freed_bytes: int
    raw_bytes: int


def _frames(folder):
    return [p for p in folder.rglob("*") if p.is_file() and p.name not in _KEEP]


def raw_bytes(folder):
    """Bytes of an epoch folder's frames (the manifest and the deletion record left out)."""
    return sum(p.stat().st_size for p in _frames(folder)) if folder.is_dir() else 0


def _protected(conn):
    """Content ids whose frames are kept whatever the cap."""
    pending = set(
        conn.scalars(
            sa.select(epochs.c.content_id).where(epochs.c.state.in_(("received", "processing")))
        )
    )
    # Every archived reference, not only the newest: an epoch is measured against the
    # newest reference at or before its own time, and one that arrives late (or is
    # not received yet) may need an older one.
    refs = conn.scalars(
        sa.select(epochs.c.content_id).where(
            epochs.c.is_reference.is_(True), epochs.c.state == "archived"
        )
    )
    return pending | set(refs)


def enforce_retention(archive, log, cap_bytes):
    """Delete the oldest epochs' frames until they total at most ``cap_bytes``.

    Parameters
    ----------
    archive : dishsurf.service.archive.Archive
        The archive.
    log : dishsurf.service.audit.AuditLog
        Its audit log.
    cap_bytes : int or None
        The frames' size cap, bytes; None: keep everything.

    Returns
    -------
    Retained
    """
    with archive.engine.connect() as conn:
        rows = conn.execute(
            sa.select(epochs.c.content_id, epochs.c.folder).order_by(epochs.c.time_utc)
        ).all()
        keep = _protected(conn)
    sizes = {cid: raw_bytes(archive.root / folder) for cid, folder in rows}
    total = sum(sizes.values())
    deleted, freed = [], 0
    if cap_bytes is None:
        return Retained((), 0, total)
    for cid, folder in rows:
        if total <= cap_bytes:
            break
        if cid in keep or sizes[cid] == 0:
            continue
        freed_here, n = _delete_frames(archive.root / folder)
        with archive.engine.begin() as conn:
            log.append(
                conn,
                actor="retention",
                action="raw-deleted",
                subject=cid,
                detail={"bytes": freed_here, "files": n, "cap_bytes": int(cap_bytes)},
            )
        total -= freed_here
        freed += freed_here
        deleted.append(cid)
    return Retained(tuple(deleted), freed, total)


def _delete_frames(folder):
    """Delete a folder's frames, the record written first (a kill leaves it true)."""
    files = _frames(folder)
    size = sum(p.stat().st_size for p in files)
    write_json(
        folder / DELETED_JSON, {"deleted_utc": utc_now(), "bytes": size, "files": len(files)}
    )
    for p in files:
        p.unlink()
    for sub in sorted((p for p in folder.iterdir() if p.is_dir()), reverse=True):
        shutil.rmtree(sub, ignore_errors=True)
    return size, len(files)
