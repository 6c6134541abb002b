"""Adapters to the surface controller: stroke documents through a folder, by file or REST.

The hand-off (:mod:`dishsurf.service.handoff`) talks to a controller through ``ids``,
``command(positions_m, *, stroke_set=None)``, ``indicated_m()`` and ``mode()``.
:class:`DocumentOutbox` is such a controller for one that is not on the service's
bus: each command becomes a ``dishsurf-strokes/1`` document
(:mod:`dishsurf.service.strokes_document`) written into a folder (temporary file,
fsync, rename: a reader sees it whole or not at all), and the controller's
acknowledgements (``dishsurf-strokes-ack/1``) tell the positions its encoders
indicate and its mode. Two transports over the same folder:

* **file drop**: the controller reads the folder itself, :func:`take_next` (the hash
  checked) and :func:`acknowledge` (an ``.ack`` file beside the document, written the
  same way); :func:`report_status` tells its mode and positions without a document;
* **REST pull**: ``GET /strokes/next`` (:meth:`DocumentOutbox.next_document`, with an
  ETag, the document's hash) and ``POST /strokes/{sha}/ack``
  (:meth:`DocumentOutbox.acknowledge`) in :mod:`dishsurf.service.api`.

Documents are named ``strokes-<UTC time>-<hash>.json``, so that names sort in the order
they were sent. Each is a whole set of positions: only the newest counts; it is
pending until acknowledged.

Examples
--------
>>> import tempfile
>>> box = DocumentOutbox(tempfile.mkdtemp(), ["A", "B"])
>>> box.command([1e-4, 2e-4])
>>> path, doc = take_next(box.folder)
>>> _ = acknowledge(box.folder, path, doc, [1e-4, 2e-4])
>>> box.indicated_m().tolist(), take_next(box.folder)
([0.0001, 0.0002], None)
"""

from __future__ import annotations

import os
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from dishsurf.errors import InputError
from dishsurf.io.atomic import write_bytes
from dishsurf.service.strokes_document import (
    ack_bytes,
    read_ack,
    read_stroke_document,
    stroke_document_bytes,
)

__all__ = ["DocumentOutbox", "acknowledge", "connect", "report_status", "take_next"]

_STATUS = "status.json"


def _documents(folder):
    """The documents of a folder, oldest first (their names sort by time)."""
    return sorted(Path(folder).glob("strokes-*.json"))


def _ack_path(doc_path):
    return doc_path.with_suffix(".ack")


def take_next(folder):
    """The newest document if it is not acknowledged yet (the controller's side).

    Parameters
    ----------
    folder : str or Path
        The outbox.

    Returns
    -------
    (Path, StrokeDocument) or None
        None when the newest document is acknowledged (or there is none).

    Raises
    ------
    InputError
        A document whose hash does not check.
    """
    docs = _documents(folder)
    if not docs or _ack_path(docs[-1]).exists():
        return None
    return docs[-1], read_stroke_document(docs[-1].read_bytes())


def acknowledge(folder, path, document, indicated_m, *, status="applied", mode="remote", reason=""):
    """Acknowledge a document (the controller's side): its ``.ack`` file, written whole.

    Parameters
    ----------
    folder : str or Path
        The outbox.
    path : Path
        The document's file (from :func:`take_next`).
    document : StrokeDocument
        The document read.
    indicated_m : (A,) sequence of float, m
        Positions indicated after the command.
    status : {"applied", "refused"}
        Whether the controller commanded it.
    mode : {"remote", "local", "maintenance"}
        The controller's mode.
    reason : str
        Why refused.

    Returns
    -------
    Path
        The ``.ack`` file.
    """
    data = ack_bytes(
        document.sha256, document.ids, indicated_m, status=status, mode=mode, reason=reason
    )
    return write_bytes(Path(folder) / _ack_path(Path(path)).name, data)


def report_status(folder, ids, indicated_m, *, mode):
    """Tell the service the controller's mode and positions without a document."""
    return write_bytes(
        Path(folder) / _STATUS, ack_bytes("", ids, indicated_m, status="applied", mode=mode)
    )


class DocumentOutbox:
    """A controller reached through stroke documents in a folder.

    Parameters
    ----------
    folder : str or Path
        The outbox (made when missing).
    ids : sequence of str
        The controller's actuators, in order.
    elevation_window_rad : float, optional
        Written into each document's validity.
    """

    def __init__(self, folder, ids, *, elevation_window_rad=None):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.ids = tuple(ids)
        self.elevation_window_rad = elevation_window_rad

    def command(self, positions_m, *, stroke_set=None):
        """Write the document commanding ``positions_m`` (a set's, or a rollback's)."""
        data = stroke_document_bytes(
            stroke_set, self.ids, positions_m, elevation_window_rad=self.elevation_window_rad
        )
        sha = read_stroke_document(data).sha256
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S%fZ")
        write_bytes(self.folder / f"strokes-{stamp}-{sha}.json", data)

    def _latest_report(self):
        """The newest acknowledgement or status report, or None."""
        paths = [
            p for p in (*self.folder.glob("strokes-*.ack"), self.folder / _STATUS) if p.exists()
        ]
        for p in sorted(paths, key=lambda p: os.stat(p).st_mtime_ns, reverse=True):
            try:
                return read_ack(p.read_bytes())
            except (InputError, OSError):
                continue  # a broken report says nothing; an older one may
        return None

    def unreported(self):
        """The ids the newest report does not give a position for (every id before any)."""
        r = self._latest_report()
        got = {} if r is None else r["indicated_m"]
        return tuple(a for a in self.ids if a not in got)

    def indicated_m(self):
        """The positions last reported, (A,) m; NaN everywhere before a report of every id.

        A report that leaves out an actuator counts as no report: positions are never
        guessed (a zero would pass the dry run's step check for an actuator that may
        be anywhere), and NaN fails every check and the verify.
        """
        r = self._latest_report()
        got = {} if r is None else r["indicated_m"]
        if any(a not in got for a in self.ids):
            return np.full(len(self.ids), np.nan)
        return np.array([float(got[a]) for a in self.ids])

    def mode(self):
        """The controller's mode last reported (``remote`` before any report)."""
        r = self._latest_report()
        return "remote" if r is None else r["mode"]

    def next_document(self):
        """The pending document: ``(sha256, bytes)``, or None (REST pull)."""
        got = take_next(self.folder)
        return None if got is None else (got[1].sha256, got[0].read_bytes())

    def report(self, data):
        """Record a status report received (REST pull): the controller's mode and positions.

        Raises
        ------
        InputError
            A report that does not read (``dishsurf-strokes-ack/1``).
        """
        ack = read_ack(data)
        write_bytes(self.folder / _STATUS, data)
        return ack

    def acknowledge(self, sha, data):
        """Record an acknowledgement received for document ``sha`` (REST pull).

        Parameters
        ----------
        sha : str
            The document's hash.
        data : bytes
            The acknowledgement.

        Returns
        -------
        dict
            The acknowledgement, read.

        Raises
        ------
        KeyError
            No document of that hash.
        InputError
            An acknowledgement that does not read or names another document.
        """
        paths = (
            [p for p in _documents(self.folder) if p.stem.endswith(sha)] if len(sha) == 64 else []
        )
        if not paths:
            raise KeyError(sha)
        ack = read_ack(data)
        if ack["document_sha256"] != sha:
            raise InputError(
                f"acknowledgement of {ack['document_sha256'][:12]!r} sent for {sha[:12]}"
            )
        write_bytes(_ack_path(paths[-1]), data)
        return ack


def connect(settings, archive, log):
    """The hand-off over the controller the settings name (``controller``).

    Parameters
    ----------
    settings : dishsurf.service.settings.Settings
        ``controller``: ``none`` (no hand-off), ``simulated`` (demonstrations, tests),
        ``file-drop`` or ``rest-pull`` (a :class:`DocumentOutbox` in
        ``controller_folder``); ``telescope`` names the actuators and panels.
    archive : dishsurf.service.archive.Archive
        The database.
    log : dishsurf.service.audit.AuditLog
        The audit chain.

    Returns
    -------
    (Handoff or None, DocumentOutbox or None)
        The outbox only for ``rest-pull`` (its routes are served).
    """
    from dishsurf.actuators.corrections import actuator_ids
    from dishsurf.service.handoff import CheckLimits, ControlLock, Handoff, panel_neighbours
    from dishsurf.service.sim_controller import SimulatedController
    from dishsurf.telescope import load_telescope

    if settings.controller == "none":
        return None, None
    h = settings.handoff
    layout = load_telescope(settings.telescope).layout
    ids = actuator_ids(layout)
    travel = (h.travel_min_m, h.travel_max_m)
    if settings.controller == "simulated":
        ctl = SimulatedController(ids, travel_m=travel)
    else:
        folder = settings.controller_folder
        ctl = DocumentOutbox(folder, ids, elevation_window_rad=h.elevation_window_rad)
    handoff = Handoff(
        archive,
        log,
        ctl,
        limits=CheckLimits(*travel, h.max_step_m, h.max_neighbour_difference_m),
        neighbours=panel_neighbours(layout),
        elevation_window_rad=h.elevation_window_rad,
        verify_tolerance_m=h.verify_tolerance_m,
        lock=ControlLock(h.lock_timeout_s),
    )
    return handoff, ctl if settings.controller == "rest-pull" else None
