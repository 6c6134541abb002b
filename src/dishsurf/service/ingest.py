"""Epochs from the inbox into the archive, each measured once.

:class:`Inbox` watches a folder (polling): a subfolder is taken once its
``epoch.json`` is there and every file the manifest lists has its size and SHA-256.
Its content id (the manifest's hash) names it:

* a new content id under a new natural key (telescope, ``time_utc``) is copied to
  ``ROOT/epochs/<content id>`` (aside, then renamed), recorded ``received`` and
  audited, then removed from the inbox;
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

Killed anywhere, nothing is half done: the rows of one step commit together or not
at all, and on its start the worker puts ``processing`` epochs back to ``received``
(rejecting one that was taken ``max_attempts`` times: it kills the worker) and
removes staging folders and product folders no row names.

A full disk or an unreachable database (:func:`fault_kind`) is a condition of the
host, not of the epoch: the step at hand is undone (its staging folder removed, the
epoch left in the inbox or put back to ``received`` without counting the attempt),
:func:`run_loop` raises one in-memory alarm per condition (:class:`ServiceAlarms`,
shown by ``/health``) and retries with a doubling pause; the first pass that goes
through clears the alarms and audits each (``service-alarm-cleared``).
"""

from __future__ import annotations

import errno
import hashlib
import json
import logging
import os
import shutil
import threading
import time
import warnings
import weakref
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
    "backoff_s",
    "fault_kind",
    "run_loop",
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
    """

    def __init__(self):
        self._active = {}
        self._lock = threading.Lock()

    def raise_alarm(self, kind, message):
        """Record one more failure of ``kind``; the first one raises the alarm.

        Returns
        -------
        bool
            True when the alarm was raised now (not active before).
        """
        with self._lock:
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

    def clear(self, archive, log):
        """Audit and clear every active alarm (the condition is gone).

        Returns
        -------
        int
            Alarms cleared.
        """
        alarms = self.active()
        if not alarms:
            return 0
        with archive.engine.begin() as conn:
            for a in alarms:
                detail = {**a, "cleared_utc": utc_now()}
                log.append(
                    conn,
                    actor="ingest",
                    action="service-alarm-cleared",
                    subject=a["kind"],
                    detail=detail,
                )
        with self._lock:
            for a in alarms:
                self._active.pop(a["kind"], None)
        return len(alarms)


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


def _sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def verify_epoch_folder(folder):
    """The manifest of a complete epoch folder, every file checked by size and SHA-256.

    Parameters
    ----------
    folder : Path
        The epoch folder.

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
    for name, rec in files.items():
        path = folder / name
        if Path(name).is_absolute() or ".." in Path(name).parts or not path.is_file():
            raise InputError(f"{folder}: {name} listed in the manifest is missing")
        if path.stat().st_size != rec["bytes"] or _sha256(path) != rec["sha256"]:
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
    """

    def __init__(self, archive, log, inbox, *, settle_s=60.0, clock=time.monotonic):
        self.archive, self.log = archive, log
        self.inbox = Path(inbox)
        self.inbox.mkdir(parents=True, exist_ok=True)
        self.settle_s = settle_s
        self._clock = clock
        self._first_bad = {}

    def scan(self):
        """One pass over the inbox: every subfolder, oldest name first.

        Returns
        -------
        list of Taken
            One per subfolder with a manifest (folders without one are skipped).
        """
        out = []
        for folder in sorted(p for p in self.inbox.iterdir() if p.is_dir()):
            # Hidden folders are a writer's staging (dishsurf's own ``.tmp-``).
            if folder.name.startswith(".") or ".tmp-" in folder.name or ".old-" in folder.name:
                continue
            if not (folder / EPOCH_JSON).is_file():
                continue
            out.append(self.take(folder))
        return out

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
            meta = verify_epoch_folder(folder)
        except InputError as exc:
            first = self._first_bad.setdefault(folder, self._clock())
            if self._clock() - first < self.settle_s:
                return Taken(folder, "waiting", reason=str(exc))
            self._first_bad.pop(folder, None)
            return self._refuse(folder, None, str(exc))
        self._first_bad.pop(folder, None)
        cid = meta["content_id"]
        known = self.archive.epoch(cid)
        if known is not None:
            shutil.rmtree(folder)
            return Taken(folder, "same", cid)
        with self.archive.engine.connect() as conn:
            other = conn.execute(
                sa.select(epochs.c.content_id).where(
                    epochs.c.telescope == meta["telescope"], epochs.c.time_utc == meta["time_utc"]
                )
            ).scalar()
        if other is not None:
            reason = (
                f"telescope {meta['telescope']!r} at {meta['time_utc']} is epoch "
                f"{other[:12]} already; this one has other content ({cid[:12]})"
            )
            return self._refuse(folder, cid, reason, conflict_with=other)
        self._store(folder, meta)
        now = utc_now()
        try:
            with self.archive.engine.begin() as conn:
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
                self.log.append(
                    conn,
                    actor="ingest",
                    action="epoch-received",
                    subject=cid,
                    detail={"telescope": meta["telescope"], "time_utc": meta["time_utc"]},
                )
        except sa.exc.IntegrityError:
            # Another process took it between the look-up and the insert: look again.
            return self.take(folder)
        shutil.rmtree(folder)
        return Taken(folder, "received", cid)

    def _store(self, folder, meta):
        """Copy the manifest's files, then the manifest, aside; rename into place."""
        cid = meta["content_id"]
        dest = self.archive.epoch_folder(cid)
        if dest.exists():
            return  # an earlier run stored it and died before its row: complete (renamed)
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
        aside = self.archive.root / "refused" / f"{folder.name}-{utc_now().replace(':', '')}"
        os.replace(folder, aside)
        with self.archive.engine.begin() as conn:
            self.log.append(
                conn,
                actor="ingest",
                action="epoch-refused",
                subject=cid or folder.name,
                detail={"reason": reason, "kept_as": aside.name, **detail},
            )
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

    def __init__(self, archive, log, *, measure=None, max_attempts=3, raw_cap_bytes=None):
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

        Returns
        -------
        int
            Epochs put back.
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
        self.archive.sweep()
        return len(stuck)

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

    def process_one(self):
        """Claim and process one epoch.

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


def _one_pass(inbox, worker, stop):
    try:
        inbox.scan()
    except Exception as exc:
        if fault_kind(exc) is None:
            raise
        # A drop that cannot be taken (a full disk) must not stop the epochs already
        # taken, nor the retention that may free the space: then the fault again.
        while not stop.is_set() and worker.process_one() is not None:
            pass
        worker.retain()
        raise
    while not stop.is_set() and worker.process_one() is not None:
        # New drops are taken between epochs, so the queue's order stays by time.
        inbox.scan()
    # Once the queue is empty: the frames of epochs just measured count too.
    worker.retain()


def run_loop(inbox, worker, stop, *, poll_interval_s=1.0, max_backoff_s=60.0):
    """Watch and work until ``stop`` is set; wait out a full disk or a database away.

    Parameters
    ----------
    inbox : Inbox
        The watcher.
    worker : Worker
        The worker.
    stop : threading.Event
        Set to end the loop (after the epoch at hand).
    poll_interval_s : float
        Pause between passes when nothing was waiting, s.
    max_backoff_s : float
        Longest pause between passes failing on a host condition, s (the pause starts
        at ``poll_interval_s`` and doubles per failed pass, :func:`backoff_s`).
    """
    alarms = service_alarms(worker.archive)
    recovered, failures = False, 0
    while not stop.is_set():
        try:
            if not recovered:
                worker.recover()
                recovered = True
            _one_pass(inbox, worker, stop)
            alarms.clear(worker.archive, worker.log)
        except Exception as exc:
            kind = fault_kind(exc)
            if kind is None:
                raise
            message = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
            if alarms.raise_alarm(kind, message):
                _log.error("service alarm %s: %s (retrying)", kind, message)
            failures += 1
            stop.wait(backoff_s(failures, poll_interval_s, max_backoff_s))
            continue
        failures = 0
        stop.wait(poll_interval_s)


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
