"""Epochs from the inbox into the archive, each measured once.

:class:`Inbox` watches a folder (polling): a subfolder is taken once its
``epoch.json`` is there and every file the manifest lists has its size and SHA-256.
Its content id (the manifest's hash) names it:

* a new content id under a new natural key (telescope, ``time_utc``) is stored as
  ``ROOT/epochs/<content id>``, recorded ``received`` and audited: on the archive's
  file system the inbox folder itself is renamed there (its files and folders
  fsynced first; the inbox folder is the stored copy), else its files are copied
  aside, renamed into place, and the inbox folder removed after the row;
* the same content id again (a re-drop) is removed from the inbox, and nothing else;
* another content id under a natural key already taken is refused: moved to
  ``ROOT/refused/`` and audited;
* a folder whose files do not check yet is left alone (a camera system still writing
  it), and refused once it stayed so for ``settle_s``.

:class:`Worker` takes ``received`` epochs, oldest first, marks one ``processing``,
measures it against the newest archived reference epoch of its telescope
(:class:`Measurer`, which keeps each telescope and reference epoch read), moves the
products to their content address and, in one transaction, records the measurement,
its camera health and timings, marks the epoch ``archived`` and audits it. A
reference epoch is archived without a measurement.

:func:`run_loop` runs the watcher in a thread of its own beside the worker, so that
a drop is taken while an epoch is measured; the worker claims only once the drops of
the watcher's pass are all in the queue (the oldest first, a reference with its
epochs before them).

Killed anywhere, nothing is half done: the rows of one step commit together or not
at all, and on its start the worker puts ``processing`` epochs back to ``received``
(rejecting one that was taken ``max_attempts`` times: it kills the worker), records
the epochs renamed into the store whose rows a kill prevented (:func:`adopt_stored`)
and removes staging folders and product folders no row names.

A full disk or an unreachable database (:func:`fault_kind`) is a condition of the
host, not of the epoch: the step at hand is undone (its staging folder removed, the
epoch left in the inbox or put back to ``received`` without counting the attempt),
:func:`run_loop` raises one in-memory alarm per condition (:class:`ServiceAlarms`,
shown by ``/health``) and retries with a doubling pause; the first pass that goes
through clears the alarms and audits each (``service-alarm-cleared``).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import logging
import os
import shutil
import stat
import threading
import time
import warnings
import weakref
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import sqlalchemy as sa

from dishsurf.errors import DishsurfError, InputError
from dishsurf.io.epoch import EPOCH_JSON, canonical_time_utc, read_epoch_meta
from dishsurf.service.archive import camera_health, epochs, measurements, timings, utc_now

__all__ = [
    "Inbox",
    "Measurer",
    "ServiceAlarms",
    "Taken",
    "Worker",
    "adopt_stored",
    "backoff_s",
    "fault_kind",
    "run_loop",
    "same_file_system",
    "service_alarms",
    "verify_epoch_folder",
]

_SUMMARY = "summary.json"
_log = logging.getLogger("dishsurf.service")

#: errno values of a store that cannot take more bytes (full disk, quota).
_DISK_FULL = {errno.ENOSPC, errno.EDQUOT}


def fault_kind(exc):
    """The host condition an exception reports, or None for any other failure.

    Parameters
    ----------
    exc : BaseException
        The exception a step raised.

    Returns
    -------
    str or None
        ``"disk-full"`` (``OSError`` ENOSPC or EDQUOT), ``"database-unreachable"``
        (``sqlalchemy.exc.OperationalError``: a server gone, a file that cannot be
        opened or written, SQLite's "database or disk is full"), else None.
    """
    if isinstance(exc, OSError) and exc.errno in _DISK_FULL:
        return "disk-full"
    if isinstance(exc, sa.exc.OperationalError) and _host_condition(exc):
        return "database-unreachable"
    return None


# What a database error says when the host, not the code, is at fault. Anything else
# an OperationalError carries ("no such table", a syntax error: a migration not run, a
# bug) fails the epoch as any error does, rather than being waited out for ever.
_HOST_CONDITIONS = (
    "unable to open database",
    "database is locked",
    "disk is full",
    "disk i/o error",
    "could not connect",
    "connection refused",
    "connection timed out",
    "server closed the connection",
    "terminating connection",
    "the database system is",
    "no route to host",
    "could not translate host name",
)


def _host_condition(exc):
    """Whether a database error is the server or its disk being away, not a bug."""
    if getattr(exc, "connection_invalidated", False):
        return True
    text = str(getattr(exc, "orig", None) or exc).lower()
    return any(c in text for c in _HOST_CONDITIONS)


class ServiceAlarms:
    """The host conditions the loop is waiting out, in memory (one per kind).

    In memory rather than in the ``alarms`` table: the database may be the condition
    (it cannot record its own absence), and an ``alarms`` row would halt the hand-off's
    automatic apply, which a full inbox disk has no bearing on. Each is audited when
    it clears, the database being reachable then.

    The loop's two threads (the inbox watcher and the worker) raise them as two
    sources: an alarm clears once every source that met it went through a pass (a
    worker with nothing to do does not clear the watcher's full disk).
    """

    def __init__(self):
        self._active = {}
        self._sources = {}
        self._lock = threading.Lock()
        self._clearing = threading.Lock()

    def raise_alarm(self, kind, message, *, source=None):
        """Record one more failure of ``kind``; the first one raises the alarm.

        Parameters
        ----------
        kind : str
            ``"disk-full"`` or ``"database-unreachable"`` (:func:`fault_kind`).
        message : str
            The last failure, one line.
        source : str, optional
            Who met the condition (``"watcher"``, ``"worker"``).

        Returns
        -------
        bool
            True when the alarm was raised now (not active before).
        """
        with self._lock:
            self._sources.setdefault(kind, set()).add(source)
            alarm = self._active.get(kind)
            if alarm is None:
                self._active[kind] = {
                    "kind": kind,
                    "message": message,
                    "since_utc": utc_now(),
                    "failures": 1,
                }
                return True
            alarm.update(message=message, failures=alarm["failures"] + 1)
            return False

    def active(self):
        """The active alarms (copies), oldest first."""
        with self._lock:
            return [dict(a) for a in self._active.values()]

    def clear(self, archive, log, *, source=None):
        """Audit and clear the alarms whose conditions are gone.

        Parameters
        ----------
        archive : dishsurf.service.archive.Archive
            Where the clearing is audited.
        log : dishsurf.service.audit.AuditLog
            Its audit log.
        source : str, optional
            The source that went through a pass: the alarms no other source still
            meets are cleared. None: every alarm.

        Returns
        -------
        int
            Alarms cleared.
        """
        # One clearing at a time (two threads): each alarm audited once, and active
        # until its entry is committed (a reader that sees it gone finds the entry).
        with self._clearing:
            with self._lock:
                for kind in self._active:
                    sources = self._sources.setdefault(kind, set())
                    if source is None:
                        sources.clear()
                    else:
                        sources.discard(source)
                gone = [dict(a) for k, a in self._active.items() if not self._sources[k]]
            if not gone:
                return 0
            with archive.engine.begin() as conn:
                for a in gone:
                    detail = {**a, "cleared_utc": utc_now()}
                    log.append(
                        conn,
                        actor="ingest",
                        action="service-alarm-cleared",
                        subject=a["kind"],
                        detail=detail,
                    )
            with self._lock:
                for a in gone:
                    if not self._sources.get(a["kind"]):  # not met again meanwhile
                        self._active.pop(a["kind"], None)
                        self._sources.pop(a["kind"], None)
        return len(gone)


_ALARMS = weakref.WeakKeyDictionary()
_ALARMS_LOCK = threading.Lock()


def service_alarms(archive):
    """The :class:`ServiceAlarms` of an archive (one per Archive object, in this process)."""
    with _ALARMS_LOCK:
        if archive not in _ALARMS:
            _ALARMS[archive] = ServiceAlarms()
        return _ALARMS[archive]


def backoff_s(failures, poll_interval_s, most_s):
    """The pause after ``failures`` passes in a row failed on a host condition, s.

    ``poll_interval_s`` doubled per failure after the first, at most ``most_s``.
    """
    return min(most_s, poll_interval_s * 2.0 ** min(failures - 1, 30))


#: Threads that hash an epoch's files (hashlib releases the GIL on large buffers, so
#: two files are hashed at once; more would contend with the worker for two cores).
HASH_THREADS = 2


def _sha256(path):
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def _in_threads(fn, items, threads):
    """``[fn(x) for x in items]``, in ``threads`` threads (in order; one: here)."""
    items = list(items)
    if threads <= 1 or len(items) <= 1:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="dishsurf-hash") as pool:
        return list(pool.map(fn, items))


def verify_epoch_folder(folder, *, threads=HASH_THREADS, sync=False):
    """The manifest of a complete epoch folder, every file checked by size and SHA-256.

    Parameters
    ----------
    folder : Path
        The epoch folder.
    threads : int
        Files hashed at once, count (default :data:`HASH_THREADS`).
    sync : bool
        Also fsync each listed file, in as many threads again beside the hashing (the
        disk writes while the cores hash): a folder to be renamed into the store must
        be on disk, and a camera system may not have synced it. Default False.

    Returns
    -------
    dict
        ``epoch.json``.

    Raises
    ------
    InputError
        No manifest, a manifest edited or malformed, not of format /2 (no
        checksums), a file missing, of another size or altered, no ``time_utc``, or a
        ``telescope`` or ``time_utc`` longer than its column.
    """
    with warnings.catch_warnings():
        # A /1 epoch warns on reading; here it is refused (below), not warned about.
        warnings.simplefilter("ignore")
        meta = read_epoch_meta(folder)
    files = meta.get("files")
    if not isinstance(files, dict) or not meta.get("content_id"):
        raise InputError(f"{folder}: format {meta.get('format')!r} has no checksums; expected /2")
    if not isinstance(meta.get("time_utc"), str):
        raise InputError(f"{folder}: epoch.json has no time_utc; expected the acquisition time")
    for key in ("telescope", "time_utc"):
        # PostgreSQL refuses a longer string than the column's; SQLite would keep it.
        most = epochs.c[key].type.length
        value = meta.get(key)
        if not isinstance(value, str) or len(value) > most:
            got = f"{len(value)} characters" if isinstance(value, str) else repr(value)
            raise InputError(
                f"{folder}: epoch.json {key} is {got}; expected a string of at most {most}"
            )
    # An instant: stored as its canonical UTC text (archive.UtcInstant), none without offset.
    canonical_time_utc(meta["time_utc"], what=f"{folder}: epoch.json time_utc")
    # Every name and size first: a folder still being written fails here, unhashed.
    for name, rec in files.items():
        path = folder / name
        if Path(name).is_absolute() or ".." in Path(name).parts or not path.is_file():
            raise InputError(f"{folder}: {name} listed in the manifest is missing")
        if path.stat().st_size != rec["bytes"]:
            raise InputError(f"{folder}: {name} does not match its size and SHA-256")
    paths = [folder / name for name in files]
    if sync:
        with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="dishsurf-sync") as pool:
            synced = [pool.submit(_fsync, p) for p in paths]
            digests = _in_threads(_sha256, paths, threads)
            for done in synced:
                done.result()
    else:
        digests = _in_threads(_sha256, paths, threads)
    for (name, rec), digest in zip(files.items(), digests, strict=True):
        if digest != rec["sha256"]:
            raise InputError(f"{folder}: {name} does not match its size and SHA-256")
    return meta


@dataclass(frozen=True)
class Taken:
    """What the inbox did with one folder.

    Attributes
    ----------
    folder : Path
    outcome : str
        ``"received"`` (new), ``"same"`` (a re-drop of an epoch taken before),
        ``"refused"`` or ``"waiting"`` (files not complete yet).
    content_id : str or None
    reason : str
    """

    folder: Path
    outcome: str
    content_id: str | None = None
    reason: str = ""


def _fsync(path):
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def same_file_system(a, b):
    """Whether two existing folders are on one file system (``st_dev``): a rename moves."""
    return os.stat(a).st_dev == os.stat(b).st_dev


def _movable(folder, meta):
    """Whether a verified folder may itself become the stored copy (renamed, not copied).

    Only when it holds the manifest's files and nothing else, each a plain file of one
    link: a stray file would be kept with the epoch, a symbolic link would store a
    path instead of bytes, and a second hard link would let a writer outside the inbox
    change the stored bytes. Anything else is copied (the listed files only).
    """
    listed = {Path(name) for name in meta["files"]} | {Path(EPOCH_JSON)}
    dirs = {p for name in listed for p in name.parents} - {Path(".")}
    for p in folder.rglob("*"):
        rel = p.relative_to(folder)
        st = p.lstat()
        if stat.S_ISDIR(st.st_mode) and rel in dirs:
            continue
        if not stat.S_ISREG(st.st_mode) or rel not in listed or st.st_nlink != 1:
            return False
    return True


def _insert_received(conn, log, meta, **detail):
    """Insert an epoch's ``received`` row and audit it (in the caller's transaction)."""
    cid, now = meta["content_id"], utc_now()
    conn.execute(
        sa.insert(epochs).values(
            content_id=cid,
            telescope=meta["telescope"],
            time_utc=meta["time_utc"],
            elevation_deg=meta.get("elevation_deg"),
            temperature_c=meta.get("temperature_c"),
            is_reference=bool(meta.get("reference", False)),
            state="received",
            folder=f"epochs/{cid}",
            received_utc=now,
            updated_utc=now,
        )
    )
    log.append(
        conn,
        actor="ingest",
        action="epoch-received",
        subject=cid,
        detail={"telescope": meta["telescope"], "time_utc": meta["time_utc"], **detail},
    )


def _holder(archive, meta):
    """The content id holding an epoch's natural key, or None."""
    with archive.engine.connect() as conn:
        return conn.execute(
            sa.select(epochs.c.content_id).where(
                epochs.c.telescope == meta["telescope"], epochs.c.time_utc == meta["time_utc"]
            )
        ).scalar()


def _conflict(meta, other):
    return (
        f"telescope {meta['telescope']!r} at {meta['time_utc']} is epoch "
        f"{other[:12]} already; this one has other content ({meta['content_id'][:12]})"
    )


def _refuse(archive, log, folder, cid, reason, *, name=None, **detail):
    """Move a folder to ``ROOT/refused/`` and audit it; the folder it became."""
    aside = archive.root / "refused" / f"{name or folder.name}-{utc_now().replace(':', '')}"
    os.replace(folder, aside)
    with archive.engine.begin() as conn:
        log.append(
            conn,
            actor="ingest",
            action="epoch-refused",
            subject=cid or folder.name,
            detail={"reason": reason, "kept_as": aside.name, **detail},
        )
    return aside


def adopt_stored(archive, log):
    """Record the epochs stored in ``ROOT/epochs/`` without a row; refuse what fails.

    An inbox folder renamed into the store is gone from the inbox: a kill between the
    rename and its row leaves the stored folder alone. Each such folder is checked
    again (manifest, sizes, SHA-256, named by its content id) and recorded ``received``
    (audited ``epoch-received`` with ``adopted: true``); one that does not check, or
    whose natural key another epoch holds, is refused (moved to ``ROOT/refused/``).

    Returns
    -------
    int
        Epochs recorded.
    """
    with archive.engine.connect() as conn:
        known = set(conn.scalars(sa.select(epochs.c.content_id)))
    adopted = 0
    for folder in sorted((archive.root / "epochs").iterdir()):
        if folder.name in known or not folder.is_dir():
            continue
        try:
            meta = verify_epoch_folder(folder)
            if meta["content_id"] != folder.name:
                raise InputError(
                    f"{folder}: holds epoch {meta['content_id'][:12]}; expected its own"
                )
        except InputError as exc:
            _refuse(archive, log, folder, folder.name, str(exc), name=f"stored-{folder.name}")
            continue
        try:
            with archive.engine.begin() as conn:
                _insert_received(conn, log, meta, adopted=True)
        except sa.exc.IntegrityError:
            if archive.epoch(folder.name) is not None:
                continue  # another process recorded it meanwhile
            reason = _conflict(meta, _holder(archive, meta))
            _refuse(archive, log, folder, folder.name, reason, name=f"stored-{folder.name}")
            continue
        _log.warning("epoch %s stored without its row: recorded", folder.name)
        adopted += 1
    return adopted


class Inbox:
    """The inbox watcher.

    Parameters
    ----------
    archive : dishsurf.service.archive.Archive
    log : dishsurf.service.audit.AuditLog
    inbox : str or Path
        The folder epochs are dropped into (one subfolder each).
    settle_s : float
        How long a folder whose files do not check is waited for before it is refused.
    clock : callable
        Seconds, monotonic (tests pass their own).
    rename : bool, optional
        Store a verified folder by renaming it into ``ROOT/epochs/`` (its files and
        folders fsynced first) rather than copying it; default: when the inbox and
        ``ROOT/epochs/`` are on one file system. A folder holding more than the
        manifest's files is copied whatever this says (see :func:`_movable`).
    recheck_s : float
        Least time between two checks of a folder whose files did not check, s
        (0: every scan; a folder still being written is hashed once per this).
    """

    def __init__(
        self,
        archive,
        log,
        inbox,
        *,
        settle_s=60.0,
        clock=time.monotonic,
        rename=None,
        recheck_s=0.0,
    ):
        self.archive, self.log = archive, log
        self.inbox = Path(inbox)
        self.inbox.mkdir(parents=True, exist_ok=True)
        self.settle_s = settle_s
        self.recheck_s = recheck_s
        self._clock = clock
        self._first_bad = {}
        self._last_bad = {}
        if rename is None:
            rename = same_file_system(self.inbox, archive.root / "epochs")
        self.rename = bool(rename)
        # Held while folders are taken (see scan); a worker claims under it.
        self.taking = threading.Lock()
        # Renamed into the store, their rows not committed (a host condition): retried
        # by the next scan. A kill meanwhile leaves them to :func:`adopt_stored`.
        self._unrecorded = {}

    def scan(self, on_taken=None):
        """One pass over the inbox: every subfolder, oldest name first.

        Parameters
        ----------
        on_taken : callable, optional
            Called with each :class:`Taken` at the pass's end (the worker is woken).

        Returns
        -------
        list of Taken
            One per subfolder with a manifest (folders without one are skipped), after
            one per stored epoch whose row a host condition held back.
        """
        ready = [f for f in sorted(self.inbox.iterdir()) if self._ready(f)]
        out = []
        if not ready and not self._unrecorded:
            return out
        # Held through the pass: a worker claims once every drop seen is in the queue,
        # so that it takes the oldest, and a reference dropped with its epochs first.
        with self.taking:
            for folder, meta in list(self._unrecorded.values()):
                out.append(self._record(folder, meta, moved=True))
            out.extend(self.take(folder) for folder in ready)
        if on_taken is not None:
            for taken in out:
                on_taken(taken)
        return out

    def _ready(self, folder):
        """Whether a folder of the inbox is to be taken now (it has a manifest)."""
        # Hidden folders are a writer's staging (dishsurf's own ``.tmp-``).
        name = folder.name
        if name.startswith(".") or ".tmp-" in name or ".old-" in name or not folder.is_dir():
            return False
        return (folder / EPOCH_JSON).is_file() and not self._too_soon(folder)

    def _too_soon(self, folder):
        last = self._last_bad.get(folder)
        return last is not None and self._clock() - last < self.recheck_s

    def take(self, folder):
        """Take one folder of the inbox (see the module docstring).

        Parameters
        ----------
        folder : Path
            A subfolder of the inbox.

        Returns
        -------
        Taken
        """
        folder = Path(folder)
        try:
            # Renamed, the folder is the stored copy: synced while it is hashed.
            meta = verify_epoch_folder(folder, sync=self.rename)
        except InputError as exc:
            now = self._clock()
            first = self._first_bad.setdefault(folder, now)
            self._last_bad[folder] = now
            if now - first < self.settle_s:
                return Taken(folder, "waiting", reason=str(exc))
            self._forget(folder)
            return self._refuse(folder, None, str(exc))
        self._forget(folder)
        cid = meta["content_id"]
        known = self.archive.epoch(cid)
        if known is not None:
            shutil.rmtree(folder)
            return Taken(folder, "same", cid)
        other = _holder(self.archive, meta)
        if other is not None:
            return self._refuse(folder, cid, _conflict(meta, other), conflict_with=other)
        moved = self._store(folder, meta)
        return self._record(folder, meta, moved=moved)

    def _forget(self, folder):
        self._first_bad.pop(folder, None)
        self._last_bad.pop(folder, None)

    def _record(self, folder, meta, *, moved):
        """Commit the row of an epoch stored; the inbox folder removed if it was copied."""
        cid = meta["content_id"]
        try:
            with self.archive.engine.begin() as conn:
                _insert_received(conn, self.log, meta)
        except sa.exc.IntegrityError:
            # Another process took it between the look-up and the insert.
            self._unrecorded.pop(cid, None)
            if not moved:
                return self.take(folder)  # look again: the same, or refused
            return self._lost_race(folder, meta)
        except Exception:
            if moved:
                self._unrecorded[cid] = (folder, meta)
            raise
        self._unrecorded.pop(cid, None)
        if not moved:
            shutil.rmtree(folder)
        return Taken(folder, "received", cid)

    def _lost_race(self, folder, meta):
        """A renamed folder whose insert failed on a key: the same epoch, or refused."""
        cid = meta["content_id"]
        if self.archive.epoch(cid) is not None:
            return Taken(folder, "same", cid)  # the stored folder is that row's
        other = _holder(self.archive, meta)
        reason = _conflict(meta, other)
        stored = self.archive.epoch_folder(cid)
        _refuse(self.archive, self.log, stored, cid, reason, name=folder.name, conflict_with=other)
        return Taken(folder, "refused", cid, reason)

    def _store(self, folder, meta):
        """Put a verified folder's files at ``ROOT/epochs/<cid>``; True if it was renamed.

        Renamed (same file system, :func:`_movable`): its files and folders fsynced,
        the folder renamed, both parents fsynced. Else copied: the manifest's files,
        then the manifest, aside (each fsynced), the copy renamed into place.
        """
        cid = meta["content_id"]
        dest = self.archive.epoch_folder(cid)
        if dest.exists():
            return False  # an earlier run stored it and died before its row: complete
        if self.rename and _movable(folder, meta):
            try:
                return self._move(folder, meta, dest)
            except OSError as exc:
                if exc.errno != errno.EXDEV:
                    raise
                # One file system seen through two mounts: rename cannot cross them.
                self.rename = False
        self._copy(folder, meta, dest)
        return False

    def _move(self, folder, meta, dest):
        """Rename a verified folder into the store, durably; True, or False if taken."""
        names = [*meta["files"], EPOCH_JSON]
        # The camera system may not have synced its files: on disk before the row
        # (most were synced during the hashing: little left to write here).
        _in_threads(_fsync, [folder / name for name in names], HASH_THREADS)
        subdirs = {folder / p for name in names for p in Path(name).parents} - {folder / "."}
        for d in sorted(subdirs, key=lambda p: len(p.parts), reverse=True):
            _fsync(d)
        _fsync(folder)
        try:
            os.rename(folder, dest)
        except OSError as exc:
            if exc.errno == errno.EXDEV or not (dest / EPOCH_JSON).is_file():
                raise
            return False  # another watcher stored the same content first: keep that one
        _fsync(dest.parent)
        _fsync(folder.parent)
        return True

    def _copy(self, folder, meta, dest):
        """Copy the manifest's files, then the manifest, aside; rename into place."""
        cid = meta["content_id"]
        # Named by process and thread: two watchers may copy the same epoch at once.
        stage = self.archive.staging_folder(f"epoch-{cid}-{os.getpid()}-{threading.get_ident()}")
        shutil.rmtree(stage, ignore_errors=True)
        try:
            stage.mkdir(parents=True)
            for name in [*meta["files"], EPOCH_JSON]:
                target = stage / name
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(folder / name, target)
                _fsync(target)
            _fsync(stage)
        except OSError:
            # A full disk: no half copy kept; the inbox folder is untouched, taken again.
            shutil.rmtree(stage, ignore_errors=True)
            raise
        try:
            os.replace(stage, dest)
        except OSError:
            if not (dest / EPOCH_JSON).is_file():
                raise
            # Another watcher renamed the same content into place first: keep that one.
            shutil.rmtree(stage)
            return
        _fsync(dest.parent)

    def _refuse(self, folder, cid, reason, **detail):
        _refuse(self.archive, self.log, folder, cid, reason, **detail)
        return Taken(folder, "refused", cid, reason)


class Measurer:
    """Measure an epoch folder against a reference folder and write the products.

    Keeps each telescope description and each reference epoch read (the reference's
    frames are memory-mapped: reading it again per epoch would cost a manifest check
    and the opening of every file), and each reference epoch's centroids
    (:class:`~dishsurf.service.refcache.ReferenceCache`: measured once, not per epoch).

    Parameters
    ----------
    cache_folder : str or Path, optional
        Where the reference centroids are kept as files (the worker's default:
        ``ROOT/cache``), so that a restarted worker does not measure them again;
        None: in memory only.
    """

    def __init__(self, *, cache_folder=None):
        self._telescopes = {}
        self._references = {}
        self._centroids = {}
        self.cache_folder = cache_folder

    def _telescope(self, name):
        from dishsurf.telescope import load_telescope

        if name not in self._telescopes:
            self._telescopes[name] = load_telescope(name)
        return self._telescopes[name]

    def _reference_cache(self, tel, reference):
        from dishsurf.io.epoch import geometry_digest
        from dishsurf.service.refcache import ReferenceCache

        key = (reference.meta["content_id"], geometry_digest(tel))
        if key not in self._centroids:
            self._centroids[key] = ReferenceCache(*key, folder=self.cache_folder)
        return self._centroids[key]

    def __call__(self, reference_dir, epoch_dir, out):
        """Write the products of ``epoch_dir`` against ``reference_dir`` to ``out``.

        Returns
        -------
        list of str
            The warnings raised on the way (one line each).
        """
        from dishsurf.io.epoch import read_epoch
        from dishsurf.io.products import measurement_provenance, write_measurement
        from dishsurf.photogrammetry.epoch import check_pair, target_displacements
        from dishsurf.pipeline import measure_epoch

        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            meta = read_epoch_meta(epoch_dir)
            tel = self._telescope(meta["telescope"])
            key = str(reference_dir)
            if key not in self._references:
                self._references[key] = read_epoch(reference_dir, telescope=tel)
            reference = self._references[key]
            epoch = read_epoch(epoch_dir, telescope=tel)
            check_pair(tel, reference, epoch)
            # measure_epoch's own reading of the targets, with the reference's kept.
            targets = target_displacements(
                tel, reference, epoch, reference_readings=self._reference_cache(tel, reference)
            )
            m = measure_epoch(tel, reference, epoch, targets=targets)
            prov = measurement_provenance(tel, reference, epoch, m, options={})
            write_measurement(out, tel, m, provenance=prov)
        return [str(w.message) for w in caught]


class Worker:
    """Measures received epochs one at a time.

    Parameters
    ----------
    archive : dishsurf.service.archive.Archive
    log : dishsurf.service.audit.AuditLog
    measure : callable, optional
        ``measure(reference_dir, epoch_dir, out) -> list of str`` writes a complete
        product folder (``summary.json`` last) at ``out`` and returns notes; default
        :class:`Measurer`.
    max_attempts : int
        An epoch taken this often without finishing is rejected.
    raw_cap_bytes : int, optional
        Size cap of the epochs' frames (:func:`~dishsurf.service.retention.
        enforce_retention`, run by :meth:`retain`); None: no cap.
    """

    def __init__(self, archive, log, *, measure=None, max_attempts=5, raw_cap_bytes=None):
        self.archive, self.log = archive, log
        self.measure = measure or Measurer(cache_folder=archive.root / "cache")
        self.max_attempts = max_attempts
        self.raw_cap_bytes = raw_cap_bytes
        # The epoch a host condition left ``processing`` (put back on the next call).
        self._held = None

    def retain(self):
        """Delete the oldest epochs' frames above the cap (none without one).

        Returns
        -------
        dishsurf.service.retention.Retained or None
        """
        if self.raw_cap_bytes is None:
            return None
        from dishsurf.service.retention import enforce_retention

        return enforce_retention(self.archive, self.log, self.raw_cap_bytes)

    def recover(self):
        """Put what a killed worker left back in the queue; sweep its folders.

        Also records the epochs a killed watcher stored without their rows
        (:func:`adopt_stored`).

        Returns
        -------
        int
            Epochs put back (``processing`` to ``received``, or recorded).
        """
        with self.archive.engine.begin() as conn:
            stuck = conn.execute(
                sa.select(epochs.c.content_id, epochs.c.attempts).where(
                    epochs.c.state == "processing"
                )
            ).all()
            for cid, attempts in stuck:
                if attempts >= self.max_attempts:
                    self._finish(conn, cid, "rejected", f"the worker died {attempts} times on it")
                else:
                    conn.execute(
                        sa.update(epochs)
                        .where(epochs.c.content_id == cid)
                        .values(state="received", updated_utc=utc_now())
                    )
                    self.log.append(conn, actor="worker", action="epoch-requeued", subject=cid)
        adopted = adopt_stored(self.archive, self.log)
        self.archive.sweep()
        return len(stuck) + adopted

    def _finish(self, conn, cid, state, reason=None):
        conn.execute(
            sa.update(epochs)
            .where(epochs.c.content_id == cid)
            .values(state=state, reason=reason, updated_utc=utc_now())
        )
        action = "epoch-archived" if state == "archived" else "epoch-rejected"
        self.log.append(conn, actor="worker", action=action, subject=cid, detail={"reason": reason})

    def _oldest_received(self, conn):
        q = sa.select(epochs).where(epochs.c.state == "received").order_by(epochs.c.time_utc)
        return conn.execute(q.limit(1)).mappings().first()

    def claim(self):
        """Mark the oldest received epoch ``processing`` and return its row, or None.

        None only when no epoch is waiting: one that another worker claimed between
        the look-up and the update (the update takes only a row still ``received``)
        is passed over for the next.
        """
        while True:
            with self.archive.engine.begin() as conn:
                row = self._oldest_received(conn)
                if row is None:
                    return None
                done = conn.execute(
                    sa.update(epochs)
                    .where(epochs.c.content_id == row["content_id"], epochs.c.state == "received")
                    .values(
                        state="processing", attempts=epochs.c.attempts + 1, updated_utc=utc_now()
                    )
                )
                if done.rowcount == 1:
                    return dict(row)

    def _reference(self, row):
        with self.archive.engine.connect() as conn:
            return conn.execute(
                sa.select(epochs.c.content_id)
                .where(
                    epochs.c.telescope == row["telescope"],
                    epochs.c.is_reference.is_(True),
                    epochs.c.state == "archived",
                    epochs.c.time_utc <= row["time_utc"],
                )
                .order_by(epochs.c.time_utc.desc())
                .limit(1)
            ).scalar()

    def release(self):
        """Put back to ``received`` the epoch a host condition left ``processing``.

        The attempt is not counted: a full disk or a database away is no fault of the
        epoch, and counting it would reject the epoch after ``max_attempts`` retries.
        """
        if self._held is None:
            return
        with self.archive.engine.begin() as conn:
            conn.execute(
                sa.update(epochs)
                .where(epochs.c.content_id == self._held, epochs.c.state == "processing")
                .values(state="received", attempts=epochs.c.attempts - 1, updated_utc=utc_now())
            )
        self._held = None

    def process_one(self, gate=None):
        """Claim and process one epoch.

        Parameters
        ----------
        gate : context manager, optional
            Held while claiming (the inbox's ``taking`` lock: the drops being taken
            are in the queue before the oldest is claimed).

        Returns
        -------
        str or None
            Its content id; None when none was waiting.

        Raises
        ------
        OSError, sqlalchemy.exc.OperationalError
            A host condition (:func:`fault_kind`): the epoch is put back to
            ``received`` (now, or by the next call if the database is away).
        """
        self.release()
        with gate or contextlib.nullcontext():
            row = self.claim()
        if row is None:
            return None
        self._held = row["content_id"]
        try:
            self._process(row)
        except Exception as exc:
            if fault_kind(exc) is None:
                # Not a host condition: the attempt counts (the next call must not
                # put the epoch back as if it were one).
                self._held = None
            else:
                try:
                    self.release()
                except Exception as again:
                    if fault_kind(again) is None:
                        raise
            raise
        self._held = None
        return row["content_id"]

    def _process(self, row):
        """Measure and archive (or reject) one claimed epoch; returns its content id."""
        cid = row["content_id"]
        if row["is_reference"]:
            with self.archive.engine.begin() as conn:
                self._finish(conn, cid, "archived")
            return cid
        ref = self._reference(row)
        if ref is None:
            with self.archive.engine.begin() as conn:
                reason = (
                    f"no archived reference epoch of telescope {row['telescope']!r} "
                    f"at or before {row['time_utc']}"
                )
                self._finish(conn, cid, "rejected", reason)
            return cid
        stage = self.archive.staging_folder(f"products-{cid}-{os.getpid()}")
        shutil.rmtree(stage, ignore_errors=True)
        t0 = time.perf_counter()
        try:
            notes = self.measure(
                self.archive.root / f"epochs/{ref}", self.archive.root / row["folder"], stage
            )
        except DishsurfError as exc:
            shutil.rmtree(stage, ignore_errors=True)
            with self.archive.engine.begin() as conn:
                self._finish(conn, cid, "rejected", str(exc).splitlines()[0])
            return cid
        except Exception as exc:  # a bug: back in the queue, rejected after max_attempts
            shutil.rmtree(stage, ignore_errors=True)
            if fault_kind(exc) is not None:
                raise  # the host's condition, not the epoch's: retried, not counted
            self._failed(row, exc)
            return cid
        try:
            self._archive(cid, ref, stage, notes, time.perf_counter() - t0)
        finally:
            # Moved to its address or not, no staging folder outlives the step.
            shutil.rmtree(stage, ignore_errors=True)
        return cid

    def _failed(self, row, exc):
        state = "rejected" if row["attempts"] + 1 >= self.max_attempts else "received"
        with self.archive.engine.begin() as conn:
            if state == "rejected":
                self._finish(
                    conn, row["content_id"], state, f"internal error: {type(exc).__name__}: {exc}"
                )
            else:
                conn.execute(
                    sa.update(epochs)
                    .where(epochs.c.content_id == row["content_id"])
                    .values(state="received", updated_utc=utc_now())
                )

    def _archive(self, cid, ref, stage, notes, seconds):
        summary_text = (stage / _SUMMARY).read_text(encoding="utf-8")
        summary = json.loads(summary_text)
        digest, rel = self.archive.store_products(stage)
        with self.archive.engine.begin() as conn:
            mid = conn.execute(
                sa.insert(measurements).values(
                    epoch_id=cid,
                    reference_id=ref,
                    summary_json=summary_text,
                    product_folder=rel,
                    product_sha256=digest,
                    created_utc=utc_now(),
                )
            ).inserted_primary_key[0]
            cams = [
                {
                    "measurement_id": mid,
                    "camera": c["id"],
                    "ok": bool(c["ok"]),
                    "reason": c.get("reason"),
                }
                for c in summary.get("cameras", ())
            ]
            if cams:
                conn.execute(sa.insert(camera_health), cams)
            stages = {**summary.get("timings_s", {}), "service_measure_s": seconds}
            conn.execute(
                sa.insert(timings),
                [
                    {"measurement_id": mid, "stage": k, "seconds": float(v)}
                    for k, v in stages.items()
                ],
            )
            self._finish(conn, cid, "archived")
            if notes:
                self.log.append(
                    conn,
                    actor="worker",
                    action="measurement-notes",
                    subject=cid,
                    detail={"notes": notes[:20]},
                )


def _worker_pass(worker, stop, gate):
    """Work the queue until it is empty (or ``stop``), then enforce the retention."""
    while not stop.is_set() and worker.process_one(gate) is not None:
        pass
    # Once the queue is empty: the frames of epochs just measured count too.
    worker.retain()


def _wait_out(exc, alarms, source, failures, stop, poll_interval_s, max_backoff_s):
    """Raise the alarm of a host condition and pause; re-raise anything else.

    Returns
    -------
    int
        Failed passes in a row, this one counted.
    """
    kind = fault_kind(exc)
    if kind is None:
        raise exc
    message = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    if alarms.raise_alarm(kind, message, source=source):
        _log.error("service alarm %s: %s (retrying)", kind, message)
    failures += 1
    stop.wait(backoff_s(failures, poll_interval_s, max_backoff_s))
    return failures


class _Watcher(threading.Thread):
    """Takes the inbox's drops while the worker measures; wakes it on each received.

    The queue's order stays by epoch time: the worker claims the oldest ``received``
    row whenever it is free, whatever the order the drops were taken in.
    """

    def __init__(self, inbox, wake, alarms, outer, *, interval_s, poll_interval_s, max_backoff_s):
        super().__init__(name="dishsurf-inbox", daemon=True)
        self.inbox, self.wake, self.alarms, self.outer = inbox, wake, alarms, outer
        self.interval_s, self.poll_interval_s = interval_s, poll_interval_s
        self.max_backoff_s = max_backoff_s
        self.stop = threading.Event()
        self.error = None  # a failure not of the host: re-raised by the worker's loop
        # Set after the first pass (through or not): the worker starts then, so that
        # the drops waiting at a start are queued before it claims (the oldest first).
        self.first_pass = threading.Event()

    def _taken(self, taken):
        if taken.outcome == "received":
            self.wake.set()

    def run(self):
        try:
            self._watch()
        finally:
            self.first_pass.set()
            self.wake.set()  # the worker's loop sees a stop or an error at once

    def _watch(self):
        failures = 0
        while not (self.stop.is_set() or self.outer.is_set()):
            try:
                try:
                    self.inbox.scan(on_taken=self._taken)
                finally:
                    self.first_pass.set()
                self.alarms.clear(self.inbox.archive, self.inbox.log, source="watcher")
            except Exception as exc:
                try:
                    failures = _wait_out(
                        exc,
                        self.alarms,
                        "watcher",
                        failures,
                        self.stop,
                        self.poll_interval_s,
                        self.max_backoff_s,
                    )
                except Exception as bug:
                    self.error = bug
                    return
                continue
            failures = 0
            # Woken by the worker's loop ending (its ``finally``), or by the outer stop
            # within one interval.
            self.stop.wait(self.interval_s)


#: Longest pause between two looks at the inbox, s (a look at names costs little;
#: a folder whose files do not check is hashed again only after ``Inbox.recheck_s``).
WATCH_INTERVAL_S = 0.2


def run_loop(
    inbox, worker, stop, *, poll_interval_s=1.0, max_backoff_s=60.0, watch_interval_s=None
):
    """Watch and work until ``stop`` is set; wait out a full disk or a database away.

    The worker's queue is worked in this thread; the inbox is watched in another
    (:class:`_Watcher`), started once :meth:`Worker.recover` went through, so that a
    drop is taken while an epoch is measured. Each raises and clears its own alarms
    (the ``source`` of :meth:`ServiceAlarms.raise_alarm`): an alarm clears once every
    side that met the condition went through a pass.

    Parameters
    ----------
    inbox : Inbox
        The watcher.
    worker : Worker
        The worker.
    stop : threading.Event
        Set to end the loop (after the epoch at hand).
    poll_interval_s : float
        Pause of the worker when nothing was waiting (it is woken sooner by a drop
        taken), s.
    max_backoff_s : float
        Longest pause between passes failing on a host condition, s (the pause starts
        at ``poll_interval_s`` and doubles per failed pass, :func:`backoff_s`).
    watch_interval_s : float, optional
        Pause between two looks at the inbox, s; default the smaller of
        ``poll_interval_s`` and :data:`WATCH_INTERVAL_S`.

    Raises
    ------
    Exception
        A failure not of the host, in either thread (the loop stops: ``/health``
        reports it).
    """
    alarms = service_alarms(worker.archive)
    failures = 0
    while not stop.is_set():
        try:
            # Before the watcher starts: the sweep removes every staging folder.
            worker.recover()
            break
        except Exception as exc:
            failures = _wait_out(
                exc, alarms, "worker", failures, stop, poll_interval_s, max_backoff_s
            )
    if stop.is_set():
        return
    wake = threading.Event()
    if watch_interval_s is None:
        watch_interval_s = min(poll_interval_s, WATCH_INTERVAL_S)
    watcher = _Watcher(
        inbox,
        wake,
        alarms,
        stop,
        interval_s=watch_interval_s,
        poll_interval_s=poll_interval_s,
        max_backoff_s=max_backoff_s,
    )
    watcher.start()
    try:
        while not (watcher.first_pass.wait(poll_interval_s) or stop.is_set()):
            pass
        failures = 0
        while not stop.is_set() and watcher.error is None:
            try:
                _worker_pass(worker, stop, getattr(inbox, "taking", None))
                alarms.clear(worker.archive, worker.log, source="worker")
            except Exception as exc:
                failures = _wait_out(
                    exc, alarms, "worker", failures, stop, poll_interval_s, max_backoff_s
                )
                continue
            failures = 0
            wake.wait(poll_interval_s)
            wake.clear()
        if watcher.error is not None:
            raise watcher.error
    finally:
        watcher.stop.set()
        watcher.join()


def start_background(inbox, worker, *, poll_interval_s=1.0, max_backoff_s=60.0):
    """Run :func:`run_loop` in a daemon thread; returns ``(thread, stop)``."""
    stop = threading.Event()
    t = threading.Thread(
        target=run_loop,
        args=(inbox, worker, stop),
        kwargs={"poll_interval_s": poll_interval_s, "max_backoff_s": max_backoff_s},
        name="dishsurf-ingest",
        daemon=True,
    )
    t.start()
    return t, stop
