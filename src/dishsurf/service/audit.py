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

An older anchor file put back (a **replay**: a copy of the file from before a cut-off,
whose HMAC holds) would make the chain cut back to it verify. Each anchor therefore
carries its number (``anchor_no``, one more at every write) and the chain's length, and
each anchor written is also appended to the **anchor journal** (``NAME.journal`` beside
the anchor file unless given; each line under the same HMAC). :meth:`AuditLog.verify`
reports an anchor file older than the journal's newest line, or differing from it, or
a numbered anchor file without its journal (deleted: the journal is made before the
first numbered file), and :meth:`AuditLog.anchor` does not move forward from one (the
evidence stays). The
anchor file is written before its journal line: a kill between the two leaves the file
one anchor ahead of the journal, which is no replay. What is not detected: the anchor
file and the journal put back together (keep the journal where whoever can replace the
anchor file can only append, e.g. ``chattr +a``, or on another host), and anything
forged by whoever holds the key.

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
import dataclasses
import fcntl
import hashlib
import hmac
import json
import os
import threading
from dataclasses import asdict, dataclass
from pathlib import Path

import sqlalchemy as sa

from dishsurf.errors import InputError
from dishsurf.io.atomic import write_bytes
from dishsurf.service.archive import audit, utc_now

__all__ = [
    "ANCHOR_FORMAT",
    "GENESIS",
    "Anchor",
    "AuditLog",
    "ChainCheck",
    "entry_mac",
    "start_anchoring",
]

ANCHOR_FORMAT = "dishsurf-audit-anchor/2"
# Read still (anchor number 0, the length its sequence number): files written before.
_OLD_ANCHOR_FORMAT = "dishsurf-audit-anchor/1"
# The journal's newest line is looked for in its last bytes only (lines are ~260 bytes).
_JOURNAL_TAIL_BYTES = 1 << 16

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


def _after_last_newline(fh):
    """The offset just past the file's last newline (0 without one)."""
    end = fh.seek(0, 2)
    while end > 0:
        start = max(0, end - 4096)
        fh.seek(start)
        at = fh.read(end - start).rfind(b"\n")
        if at >= 0:
            return start + at + 1
        end = start
    return 0


def _append_line(path, data):
    """Append one line to ``path`` and fsync it (and the folder, for a new file).

    A tail torn by a kill while appending (bytes after the last newline) is cut off
    first. The caller holds the file lock, so the tail is no other writer's line.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    new = not path.exists()
    with open(path, "ab+") as fh:
        size = fh.seek(0, 2)
        whole = _after_last_newline(fh) if size else 0
        if whole < size:
            try:
                os.ftruncate(fh.fileno(), whole)
            except OSError:
                # An append-only journal (chattr +a) cannot be cut: the torn tail is
                # ended instead, a line of its own that a later line then hides.
                data = b"\n" + data
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    if new:
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@dataclass(frozen=True)
class Anchor:
    """One anchor, as in the anchor file or a journal line.

    Attributes
    ----------
    anchor_no : int
        Its number: one more than the anchor written before it (0: a /1 file).
    seq : int
        The entry anchored (the chain's head then).
    mac : str
        That entry's MAC.
    length : int
        The chain's number of entries then.
    time_utc : str or None
        When it was written (None: a /1 file).
    """

    anchor_no: int
    seq: int
    mac: str
    length: int
    time_utc: str | None = None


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
    anchor_no : int or None
        The anchor file's number (None: no anchor file).
    """

    ok: bool
    n_entries: int
    first_bad_seq: int | None = None
    reason: str = ""
    anchored_seq: int | None = None
    anchor_no: int | None = None


class AuditLog:
    """The chained log on a database.

    Parameters
    ----------
    engine : sqlalchemy.engine.Engine
    key : bytes
        The HMAC key (:meth:`dishsurf.service.settings.Settings.audit_key`).
    anchor_file : str or Path, optional
        Where the chain's head is anchored (None: not anchored).
    journal_file : str or Path, optional
        The anchor journal; default ``NAME.journal`` beside ``anchor_file``.
    """

    def __init__(self, engine, key, *, anchor_file=None, journal_file=None):
        self.engine = engine
        self._key = bytes(key)
        self.anchor_file = None if anchor_file is None else Path(anchor_file)
        if journal_file is None and self.anchor_file is not None:
            journal_file = self.anchor_file.with_name(self.anchor_file.name + ".journal")
        self.journal_file = None if journal_file is None else Path(journal_file)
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

    def _anchor_mac(self, fmt, fields):
        text = "\n".join(str(v) for v in (fmt, *fields))
        return hmac.new(self._key, text.encode(), hashlib.sha256).hexdigest()

    def _parse_anchor(self, doc, where):
        """An :class:`Anchor` from its JSON object, its HMAC checked."""
        try:
            fmt, tag = doc["format"], str(doc["hmac"])
            if fmt == _OLD_ANCHOR_FORMAT:
                got = Anchor(0, int(doc["seq"]), str(doc["mac"]), int(doc["seq"]))
                fields = (got.seq, got.mac)
            elif fmt == ANCHOR_FORMAT:
                got = Anchor(
                    int(doc["anchor_no"]),
                    int(doc["seq"]),
                    str(doc["mac"]),
                    int(doc["length"]),
                    str(doc["time_utc"]),
                )
                fields = (got.anchor_no, got.seq, got.mac, got.length, got.time_utc)
            else:
                raise ValueError(f"format {fmt!r}")
        except (ValueError, KeyError, TypeError) as exc:
            raise InputError(f"{where}: unreadable ({exc})") from None
        if not hmac.compare_digest(tag, self._anchor_mac(fmt, fields)):
            raise InputError(f"{where}: its HMAC does not hold (altered?)")
        return got

    def read_anchor_file(self):
        """The anchor file's :class:`Anchor`, or None when there is no anchor file.

        Raises
        ------
        InputError
            An anchor file that does not read or whose HMAC does not hold.
        """
        if self.anchor_file is None or not self.anchor_file.exists():
            return None
        where = f"audit anchor {self.anchor_file}"
        try:
            doc = json.loads(self.anchor_file.read_bytes())
        except (OSError, ValueError) as exc:
            raise InputError(f"{where}: unreadable ({exc})") from None
        if not isinstance(doc, dict):
            raise InputError(f"{where}: unreadable (not a JSON object)")
        return self._parse_anchor(doc, where)

    def read_anchor(self):
        """The anchored ``(seq, mac)``, or None when there is no anchor file.

        Raises
        ------
        InputError
            An anchor file that does not read or whose HMAC does not hold.
        """
        got = self.read_anchor_file()
        return None if got is None else (got.seq, got.mac)

    def newest_journaled(self):
        """The journal's newest :class:`Anchor`, or None (no journal, or empty).

        A last line without its newline (a kill while appending) is left out.

        Raises
        ------
        InputError
            A newest line that does not read or whose HMAC does not hold.
        """
        path = self.journal_file
        if path is None or not path.exists():
            return None
        try:
            with open(path, "rb") as fh:
                size = fh.seek(0, 2)
                fh.seek(max(0, size - _JOURNAL_TAIL_BYTES))
                tail = fh.read()
        except OSError as exc:
            raise InputError(f"audit anchor journal {path}: unreadable ({exc})") from None
        lines = tail.split(b"\n")[:-1]  # the part after the last newline is torn
        if size > _JOURNAL_TAIL_BYTES:
            lines = lines[1:]  # the first may be cut by the seek
        if not lines:
            return None
        where = f"audit anchor journal {path}, last line"
        try:
            doc = json.loads(lines[-1])
        except ValueError as exc:
            raise InputError(f"{where}: unreadable ({exc})") from None
        if not isinstance(doc, dict):
            raise InputError(f"{where}: unreadable (not a JSON object)")
        return self._parse_anchor(doc, where)

    def _replayed(self, in_file, journaled):
        """Why the anchor file is not the journal's newest anchor, or "" when it is."""
        if journaled is None:
            # The journal is made before the first numbered anchor file is written, so
            # one of those without it means the journal was deleted (the evidence).
            gone = self.journal_file is not None and not self.journal_file.exists()
            if gone and in_file is not None and in_file.anchor_no >= 1:
                return (
                    f"the anchor file is anchor {in_file.anchor_no} but the journal "
                    f"{self.journal_file} is missing (deleted?)"
                )
            return ""
        if in_file is None or in_file.anchor_no < journaled.anchor_no:
            have = "no anchor file" if in_file is None else f"anchor {in_file.anchor_no}"
            return (
                f"the anchor file is {have} but the journal records anchor "
                f"{journaled.anchor_no} (entry {journaled.seq}): an older anchor file put "
                "back (replayed)"
            )
        if in_file.anchor_no == journaled.anchor_no and in_file != journaled:
            return f"anchor {in_file.anchor_no} differs between the anchor file and the journal"
        return ""

    def _head(self, conn):
        return conn.execute(
            sa.select(audit.c.seq, audit.c.mac).order_by(audit.c.seq.desc()).limit(1)
        ).first()

    def anchor(self):
        """Anchor the newest committed entry; the anchored ``seq`` (None: not anchored).

        The anchor does not move when its entry is no longer in the chain with its MAC,
        when the anchor file is older than the journal's newest anchor (:meth:`verify`
        then reports either), or when the chain is empty.
        """
        if self.anchor_file is None:
            return None
        # The head is read under the lock: of two writers (threads or processes), the
        # later one reads a head at least as new, so the anchor never moves back.
        with self._anchor_mutex, _file_lock(self.anchor_file), self.engine.connect() as conn:
            head = self._head(conn)
            try:
                old, journaled = self.read_anchor_file(), self.newest_journaled()
            except InputError:  # an unreadable anchor is evidence: leave it for verify
                return None
            if self._replayed(old, journaled):
                return None if old is None else old.seq
            if old is not None:
                row = conn.execute(sa.select(audit.c.mac).where(audit.c.seq == old.seq)).first()
                if row is None or row.mac != old.mac:
                    return old.seq
                if head.seq <= old.seq:
                    return old.seq
            if head is None:
                return None
            return self._write_anchor(conn, head, old, journaled)

    def reanchor(self):
        """Anchor the newest committed entry whatever the anchor named before.

        For a chain put in place as a whole (a restore): the old anchor may name an
        entry past the restored chain's end, and :meth:`anchor` would then never move
        again. Only for a chain already checked with :meth:`verify_chain_only`. The
        anchor's number still grows past both the file's and the journal's.

        Returns
        -------
        int or None
            The anchored ``seq`` (None: not anchored, or the chain is empty).
        """
        if self.anchor_file is None:
            return None
        with self._anchor_mutex, _file_lock(self.anchor_file), self.engine.connect() as conn:
            head = self._head(conn)
            if head is None:
                return None
            old = journaled = None
            with contextlib.suppress(InputError):  # replaced whatever they hold
                old = self.read_anchor_file()
            with contextlib.suppress(InputError):
                journaled = self.newest_journaled()
            return self._write_anchor(conn, head, old, journaled)

    def _write_anchor(self, conn, head, old, journaled):
        """Write the anchor file, then append the same anchor to the journal."""
        number = 1 + max((a.anchor_no for a in (old, journaled) if a is not None), default=0)
        length = conn.execute(sa.select(sa.func.count()).select_from(audit)).scalar()
        new = Anchor(number, head.seq, head.mac, int(length), utc_now())
        fields = (new.anchor_no, new.seq, new.mac, new.length, new.time_utc)
        doc = {
            "format": ANCHOR_FORMAT,
            **asdict(new),
            "hmac": self._anchor_mac(ANCHOR_FORMAT, fields),
        }
        line = json.dumps(doc, separators=(",", ":")) + "\n"
        if not self.journal_file.exists():
            # Made before the file: an anchor file numbered without a journal is then
            # a journal deleted, not a kill before its first line.
            _append_line(self.journal_file, b"")
        write_bytes(self.anchor_file, line.encode())
        # After the file: a kill in between leaves the journal one anchor behind it,
        # which verify takes for what it is (no replay), never ahead of it.
        _append_line(self.journal_file, line.encode())
        return head.seq

    def verify(self):
        """Check every link and MAC of the chain, and that it holds the anchored entry.

        Returns
        -------
        ChainCheck
        """
        # The journal first: a writer writes the file, then the journal line, so an
        # anchor written meanwhile can only make the file newer, never older.
        problems, journaled, anchored = [], None, None
        try:
            journaled = self.newest_journaled()
        except InputError as exc:
            problems.append(str(exc))
        try:
            anchored = self.read_anchor_file()
        except InputError as exc:
            problems.append(str(exc))
        # The chain checked whatever the anchor's evidence says: its findings are kept.
        check = self._check(anchored)
        if not problems:  # a replay is judged from a readable file and journal only
            problems = [why] if (why := self._replayed(anchored, journaled)) else []
        if problems:  # the anchor's problems first
            reason = "; ".join(problems + ([] if check.ok else [check.reason]))
            return dataclasses.replace(check, ok=False, reason=reason)
        return check

    def verify_chain_only(self):
        """Check every link and MAC of the chain, the anchor left out (:class:`ChainCheck`)."""
        return self._check(None)

    def _check(self, anchored):
        """The chain's links and MACs, and the :class:`Anchor` ``anchored`` if given."""
        a_seq = None if anchored is None else anchored.seq
        a_no = None if anchored is None else anchored.anchor_no
        prev, n, expected_seq = GENESIS, 0, 1
        with self.engine.connect() as conn:
            for row in conn.execute(sa.select(audit).order_by(audit.c.seq)).mappings():
                n += 1
                if row["seq"] != expected_seq:
                    return ChainCheck(
                        False, n, row["seq"], f"expected entry {expected_seq}", a_seq, a_no
                    )
                if row["prev_mac"] != prev:
                    why = "link to the previous entry broken"
                    return ChainCheck(False, n, row["seq"], why, a_seq, a_no)
                if not hmac.compare_digest(row["mac"], entry_mac(self._key, prev, row)):
                    return ChainCheck(
                        False, n, row["seq"], "MAC does not match the entry", a_seq, a_no
                    )
                if row["seq"] == a_seq and row["mac"] != anchored.mac:
                    why = "the anchored entry's MAC differs (entries replaced)"
                    return ChainCheck(False, n, row["seq"], why, a_seq, a_no)
                prev, expected_seq = row["mac"], expected_seq + 1
        if a_seq is not None and n < max(a_seq, anchored.length):
            why = f"the chain ends at entry {n}, the anchor names entry {a_seq}: entries cut off"
            return ChainCheck(False, n, n + 1, why, a_seq, a_no)
        return ChainCheck(True, n, anchored_seq=a_seq, anchor_no=a_no)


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
