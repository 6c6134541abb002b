"""The audit log: every decision the service takes, chained by HMAC.

Each entry holds ``mac = HMAC-SHA256(key, prev_mac || canonical entry)``, where the
canonical entry is the JSON of its sequence number, time, actor, action, subject and
detail, and ``prev_mac`` is the previous entry's ``mac`` (64 zeros for the first).
Altering any entry breaks its own MAC; recomputing the chain after the altered entry
needs the key, which the database does not hold (it is the settings' key file). An
alteration with the chain recomputed by someone without the key (plain SHA-256, a
guessed key) is detected by :func:`verify_chain` all the same.

What the chain does not detect on its own: the newest entries cut off. Anchoring the
newest MAC outside the database (a print, a second system) is not built yet.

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

import hashlib
import hmac
import json
from dataclasses import dataclass

import sqlalchemy as sa

from dishsurf.service.archive import audit, utc_now

__all__ = ["GENESIS", "AuditLog", "ChainCheck", "entry_mac"]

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
    """

    ok: bool
    n_entries: int
    first_bad_seq: int | None = None
    reason: str = ""


class AuditLog:
    """The chained log on a database.

    Parameters
    ----------
    engine : sqlalchemy.engine.Engine
    key : bytes
        The HMAC key (:meth:`dishsurf.service.settings.Settings.audit_key`).
    """

    def __init__(self, engine, key):
        self.engine = engine
        self._key = bytes(key)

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

    def verify(self):
        """Check every link and MAC of the chain.

        Returns
        -------
        ChainCheck
        """
        prev, n, expected_seq = GENESIS, 0, 1
        with self.engine.connect() as conn:
            for row in conn.execute(sa.select(audit).order_by(audit.c.seq)).mappings():
                n += 1
                if row["seq"] != expected_seq:
                    return ChainCheck(False, n, row["seq"], f"expected entry {expected_seq}")
                if row["prev_mac"] != prev:
                    return ChainCheck(False, n, row["seq"], "link to the previous entry broken")
                if not hmac.compare_digest(row["mac"], entry_mac(self._key, prev, row)):
                    return ChainCheck(False, n, row["seq"], "MAC does not match the entry")
                prev, expected_seq = row["mac"], expected_seq + 1
        return ChainCheck(True, n)
