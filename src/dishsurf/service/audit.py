"""The audit log: every decision the service takes, chained by HMAC.

Each entry holds ``mac = HMAC-SHA256(key, prev_mac || canonical entry)``, where the
canonical entry is the JSON of its sequence number, time, actor, action, subject and
detail, and ``prev_mac`` is the previous entry's ``mac`` (64 zeros for the first).
Altering any entry breaks its own MAC; recomputing the chain after the altered entry
needs the key, which the database does not hold (it is the settings' key file). An
alteration with the chain recomputed by someone without the key (plain SHA-256, a
guessed key) is detected by :func:`verify_chain` all the same.

What the chain does not detect on its own: the newest entries cut off. The **anchor**
does: :meth:`AuditLog.anchor` writes the newest committed entry's sequence number and
MAC to a file outside the database (the settings' ``audit_anchor_file``; written to a
temporary file, fsynced and renamed), itself under an HMAC of the key, and
:meth:`AuditLog.verify` requires that entry in the chain with that MAC. The anchor
moves forward only from a chain that still holds its anchored entry, so that a cut-off
followed by new entries stays detected. Entries newer than the last anchor are not
covered: the service anchors after each hand-off step and every poll interval.

Examples
--------
>>> import tempfile
>>> from dishsurf.service.archive import Archive
>>> a = Archive(tempfile.mkdtemp())
>>> log = AuditLog(a.engine, b"k" * 32)
>>> with a.engine.begin() as conn:
...     _ = log.append(conn, actor="test", action="note", subject="-", detail={"n": 1})
>>> log.verify().ok
True
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import hmac
import json
import threading
from dataclasses import dataclass
from pathlib import Path

import sqlalchemy as sa

from dishsurf.errors import InputError
from dishsurf.io.atomic import write_bytes
from dishsurf.service.archive import audit, utc_now

__all__ = ["ANCHOR_FORMAT", "GENESIS", "AuditLog", "ChainCheck", "entry_mac", "start_anchoring"]

ANCHOR_FORMAT = "dishsurf-audit-anchor/1"

GENESIS = "0" * 64


def _canonical(entry):
    keys = ("seq", "time_utc", "actor", "action", "subject", "detail_json")
    return json.dumps([entry[k] for k in keys], separators=(",", ":")).encode()


def entry_mac(key, prev_mac, entry):
    """The MAC of an entry after ``prev_mac``.

    Parameters
    ----------
    key : bytes
        The audit key.
    prev_mac : str
        The previous entry's MAC (hex), :data:`GENESIS` for the first.
    entry : mapping
        ``seq, time_utc, actor, action, subject, detail_json``.

    Returns
    -------
    str
        64 hex digits.
    """
    return hmac.new(key, prev_mac.encode() + b"\n" + _canonical(entry), hashlib.sha256).hexdigest()


def _lock_chain(conn):
    """Hold the chain's end until the caller's transaction ends.

    An entry's sequence number and link come from the last entry read, so two writers
    must not read it at once. SQLite locks the whole database at a transaction's first
    write: a write that changes nothing takes that lock before the read (its driver
    would run a leading read outside the transaction). PostgreSQL locks rows only: a
    table lock that conflicts with itself (readers pass) serialises the appends.
    """
    if conn.dialect.name == "postgresql":
        conn.execute(sa.text("LOCK TABLE audit IN SHARE ROW EXCLUSIVE MODE"))
    else:
        conn.execute(sa.update(audit).where(sa.false()).values(seq=audit.c.seq))


@contextlib.contextmanager
def _file_lock(path):
    """An exclusive lock on ``.NAME.lock`` beside ``path`` (other processes wait)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(f".{path.name}.lock"), "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


@dataclass(frozen=True)
class ChainCheck:
    """What :meth:`AuditLog.verify` found.

    Attributes
    ----------
    ok : bool
    n_entries : int
    first_bad_seq : int or None
        The first entry whose link or MAC does not hold.
    reason : str
    anchored_seq : int or None
        The entry the anchor names (None: no anchor file).
    """

    ok: bool
    n_entries: int
    first_bad_seq: int | None = None
    reason: str = ""
    anchored_seq: int | None = None


class AuditLog:
    """The chained log on a database.

    Parameters
    ----------
    engine : sqlalchemy.engine.Engine
    key : bytes
        The HMAC key (:meth:`dishsurf.service.settings.Settings.audit_key`).
    anchor_file : str or Path, optional
        Where the chain's head is anchored (None: not anchored).
    """

    def __init__(self, engine, key, *, anchor_file=None):
        self.engine = engine
        self._key = bytes(key)
        self.anchor_file = None if anchor_file is None else Path(anchor_file)
        self._anchor_mutex = threading.Lock()

    def append(self, conn, *, actor, action, subject, detail=None):
        """Append an entry inside the caller's transaction (it commits with the change).

        Parameters
        ----------
        conn : sqlalchemy.engine.Connection
            A connection in a transaction: the entry is part of what it records.
        actor, action, subject : str
            Who (a token id, "ingest", "worker"), what, on what (a content id, a hash).
        detail : dict, optional
            JSON-able details.

        Returns
        -------
        int
            The entry's sequence number.
        """
        _lock_chain(conn)
        last = conn.execute(
            sa.select(audit.c.seq, audit.c.mac).order_by(audit.c.seq.desc()).limit(1)
        ).first()
        seq, prev = (1, GENESIS) if last is None else (last.seq + 1, last.mac)
        entry = {
            "seq": seq,
            "time_utc": utc_now(),
            "actor": str(actor),
            "action": str(action),
            "subject": str(subject),
            "detail_json": json.dumps(detail or {}, sort_keys=True, separators=(",", ":")),
        }
        mac = entry_mac(self._key, prev, entry)
        conn.execute(sa.insert(audit).values(**entry, prev_mac=prev, mac=mac))
        return seq

    def entries(self, *, since=0, limit=1000):
        """Entries after sequence number ``since``, oldest first, as dicts."""
        q = sa.select(audit).where(audit.c.seq > since).order_by(audit.c.seq).limit(limit)
        with self.engine.connect() as conn:
            return [dict(r) for r in conn.execute(q).mappings()]

    # The anchor ----------------------------------------------------------------------

    def _anchor_mac(self, seq, mac):
        return hmac.new(
            self._key, f"{ANCHOR_FORMAT}\n{seq}\n{mac}".encode(), hashlib.sha256
        ).hexdigest()

    def read_anchor(self):
        """The anchored ``(seq, mac)``, or None when there is no anchor file.

        Raises
        ------
        InputError
            An anchor file that does not read or whose HMAC does not hold.
        """
        if self.anchor_file is None or not self.anchor_file.exists():
            return None
        try:
            doc = json.loads(self.anchor_file.read_bytes())
            seq, mac, tag = int(doc["seq"]), str(doc["mac"]), str(doc["hmac"])
            ok = doc["format"] == ANCHOR_FORMAT
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InputError(f"audit anchor {self.anchor_file}: unreadable ({exc})") from None
        if not ok or not hmac.compare_digest(tag, self._anchor_mac(seq, mac)):
            raise InputError(f"audit anchor {self.anchor_file}: its HMAC does not hold (altered?)")
        return seq, mac

    def _head(self, conn):
        return conn.execute(
            sa.select(audit.c.seq, audit.c.mac).order_by(audit.c.seq.desc()).limit(1)
        ).first()

    def anchor(self):
        """Anchor the newest committed entry; the anchored ``seq`` (None: not anchored).

        The anchor does not move when its entry is no longer in the chain with its MAC
        (:meth:`verify` then reports it) or when the chain is empty.
        """
        if self.anchor_file is None:
            return None
        # The head is read under the lock: of two writers (threads or processes), the
        # later one reads a head at least as new, so the anchor never moves back.
        with self._anchor_mutex, _file_lock(self.anchor_file), self.engine.connect() as conn:
            head = self._head(conn)
            try:
                old = self.read_anchor()
            except InputError:  # an unreadable anchor is evidence: leave it for verify
                return None
            if old is not None:
                row = conn.execute(sa.select(audit.c.mac).where(audit.c.seq == old[0])).first()
                if row is None or row.mac != old[1]:
                    return old[0]
                if head.seq <= old[0]:
                    return old[0]
            if head is None:
                return None
            return self._write_anchor(head)

    def reanchor(self):
        """Anchor the newest committed entry whatever the anchor named before.

        For a chain put in place as a whole (a restore): the old anchor may name an
        entry past the restored chain's end, and :meth:`anchor` would then never move
        again. Only for a chain already checked with :meth:`verify_chain_only`.

        Returns
        -------
        int or None
            The anchored ``seq`` (None: not anchored, or the chain is empty).
        """
        if self.anchor_file is None:
            return None
        with self._anchor_mutex, _file_lock(self.anchor_file), self.engine.connect() as conn:
            head = self._head(conn)
            return None if head is None else self._write_anchor(head)

    def _write_anchor(self, head):
        doc = {
            "format": ANCHOR_FORMAT,
            "seq": head.seq,
            "mac": head.mac,
            "time_utc": utc_now(),
            "hmac": self._anchor_mac(head.seq, head.mac),
        }
        write_bytes(self.anchor_file, (json.dumps(doc) + "\n").encode())
        return head.seq

    def verify(self):
        """Check every link and MAC of the chain, and that it holds the anchored entry.

        Returns
        -------
        ChainCheck
        """
        try:
            anchored = self.read_anchor()
        except InputError as exc:
            return ChainCheck(False, 0, None, str(exc))
        return self._check(anchored)

    def verify_chain_only(self):
        """Check every link and MAC of the chain, the anchor left out (:class:`ChainCheck`)."""
        return self._check(None)

    def _check(self, anchored):
        """The chain's links and MACs, and the entry ``anchored`` ``(seq, mac)`` if given."""
        a_seq = None if anchored is None else anchored[0]
        prev, n, expected_seq = GENESIS, 0, 1
        with self.engine.connect() as conn:
            for row in conn.execute(sa.select(audit).order_by(audit.c.seq)).mappings():
                n += 1
                if row["seq"] != expected_seq:
                    return ChainCheck(False, n, row["seq"], f"expected entry {expected_seq}", a_seq)
                if row["prev_mac"] != prev:
                    why = "link to the previous entry broken"
                    return ChainCheck(False, n, row["seq"], why, a_seq)
                if not hmac.compare_digest(row["mac"], entry_mac(self._key, prev, row)):
                    return ChainCheck(False, n, row["seq"], "MAC does not match the entry", a_seq)
                if row["seq"] == a_seq and row["mac"] != anchored[1]:
                    why = "the anchored entry's MAC differs (entries replaced)"
                    return ChainCheck(False, n, row["seq"], why, a_seq)
                prev, expected_seq = row["mac"], expected_seq + 1
        if a_seq is not None and n < a_seq:
            why = f"the chain ends at entry {n}, the anchor names entry {a_seq}: entries cut off"
            return ChainCheck(False, n, n + 1, why, a_seq)
        return ChainCheck(True, n, anchored_seq=a_seq)


def start_anchoring(log, *, interval_s, stop):
    """Anchor ``log`` every ``interval_s`` until ``stop`` (a threading.Event) is set.

    Returns
    -------
    threading.Thread
        Started, a daemon.
    """

    def loop():
        while not stop.wait(interval_s):
            # A database busy for a moment or a full disk: the next round anchors.
            with contextlib.suppress(sa.exc.SQLAlchemyError, OSError):
                log.anchor()

    t = threading.Thread(target=loop, name="audit-anchor", daemon=True)
    t.start()
    return t
