"""The stroke document ``dishsurf-strokes/1``: what the controller receives, by any transport.

One JSON object, the same bytes whichever adapter carries it (a file drop, a REST pull;
ZeroMQ or OPC UA later carry the same bytes)::

    {"format": "dishsurf-strokes/1",
     "body": {
       "command": "apply",                  # or "rollback": positions only
       "stroke_set_sha256": "9f2c...",      # the hand-off's set (null for a rollback)
       "epoch_id": "4b1e...",               # null for a rollback
       "validity": {"elevation_rad": 0.8727, "elevation_window_rad": 0.0349,
                    "temperature_c": 11.5, "created_utc": "...Z", "expires_utc": "...Z"},
       "predicted_residual_m": 3.1e-05,
       "actuators": [{"id": "P0001-A", "stroke_m": 1.2e-04, "position_m": 1.2e-04,
                      "enabled": true}, ...]},
     "body_sha256": "c0ff..."}

Lengths in metres, angles in radians, temperature in degrees Celsius, times ISO 8601
UTC; ``position_m`` is the commanded position (where the actuator is to be),
``stroke_m`` the move from where it was when the set was proposed. A rollback (an
engineer's decision: to the last verified set, or to zero) carries positions only:
``stroke_m``, ``validity``, ``stroke_set_sha256`` and ``epoch_id`` are null; the audit
log names the set restored. ``body_sha256`` is
the SHA-256 of the canonical body: JSON with sorted keys, no spaces, floats as Python's
``repr`` writes them (the shortest text that reads back to the same double, so every
stroke arrives bit-identical), no NaN (an unknown value is ``null``). The document's
identity is ``body_sha256``. A reader refuses another format, a body whose hash differs,
and a document that is not an object of these fields.

The controller answers with an acknowledgement ``dishsurf-strokes-ack/1``::

    {"format": "dishsurf-strokes-ack/1", "document_sha256": "c0ff...",
     "status": "applied",                   # or "refused" (then "reason")
     "mode": "remote",                      # or "local", "maintenance"
     "indicated_m": {"P0001-A": 1.2e-04, ...}}

Examples
--------
>>> doc = stroke_document_bytes(None, ["A", "B"], [0.0, 1e-4])
>>> d = read_stroke_document(doc)
>>> d.command, d.positions_m, d.stroke_set_sha256
('rollback', (0.0, 0.0001), None)
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass

from dishsurf.errors import InputError

__all__ = [
    "ACK_FORMAT",
    "FORMAT",
    "MODES",
    "StrokeDocument",
    "ack_bytes",
    "read_ack",
    "read_stroke_document",
    "stroke_document_bytes",
]

FORMAT = "dishsurf-strokes/1"
ACK_FORMAT = "dishsurf-strokes-ack/1"
#: The controller's modes: only ``remote`` takes commands from the service.
MODES = ("remote", "local", "maintenance")


def _canonical(body):
    return json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def _finite(v):
    return None if v is None or not math.isfinite(v) else float(v)


@dataclass(frozen=True)
class StrokeDocument:
    """A read stroke document.

    Attributes
    ----------
    sha256 : str
        The document's identity (``body_sha256``).
    command : {"apply", "rollback"}
        A set applied, or positions only (``strokes_m`` NaN).
    stroke_set_sha256, epoch_id : str or None
    ids : tuple of str
    strokes_m, positions_m : tuple of float
    enabled : tuple of bool
    validity : dict
    predicted_residual_m : float or None
    """

    sha256: str
    command: str
    stroke_set_sha256: str | None
    epoch_id: str | None
    ids: tuple
    strokes_m: tuple
    positions_m: tuple
    enabled: tuple
    validity: dict
    predicted_residual_m: float | None


def stroke_document_bytes(stroke_set, ids, positions_m, *, elevation_window_rad=None):
    """The document commanding ``positions_m``, as UTF-8 bytes (one line, newline-ended).

    Parameters
    ----------
    stroke_set : dishsurf.service.handoff.StrokeSet or None
        The set commanded; None for positions alone (a rollback): no strokes, no
        validity.
    ids : sequence of str
        Actuator ids, in the order of ``positions_m``.
    positions_m : (A,) sequence of float, m
        Commanded positions.
    elevation_window_rad : float, optional
        Half-width of the elevation window the set is valid in.
    """
    pos = [float(p) for p in positions_m]
    if len(pos) != len(ids) or not all(math.isfinite(p) for p in pos):
        raise InputError(f"a stroke document needs {len(ids)} finite positions, got {len(pos)}")
    if stroke_set is None:
        strokes, enabled, validity = [None] * len(pos), [True] * len(pos), None
        sha = epoch = residual = None
    else:
        strokes, enabled = [float(v) for v in stroke_set.strokes_m], list(stroke_set.enabled)
        validity = {
            "elevation_rad": stroke_set.elevation_rad,
            "elevation_window_rad": _finite(elevation_window_rad),
            "temperature_c": stroke_set.temperature_c,
            "created_utc": stroke_set.created_utc,
            "expires_utc": stroke_set.expires_utc,
        }
        sha, epoch = stroke_set.sha256, stroke_set.epoch_id
        residual = _finite(stroke_set.predicted_residual_m)
    body = {
        "command": "rollback" if stroke_set is None else "apply",
        "stroke_set_sha256": sha,
        "epoch_id": epoch,
        "validity": validity,
        "predicted_residual_m": residual,
        "actuators": [
            {"id": str(a), "stroke_m": s, "position_m": p, "enabled": bool(e)}
            for a, s, p, e in zip(ids, strokes, pos, enabled, strict=True)
        ],
    }
    doc = {
        "format": FORMAT,
        "body": body,
        "body_sha256": hashlib.sha256(_canonical(body)).hexdigest(),
    }
    return (json.dumps(doc, separators=(",", ":"), allow_nan=False) + "\n").encode()


def _number(v):
    """A length read: null (a rollback's strokes) is NaN."""
    return math.nan if v is None else float(v)


def _command(v):
    if v not in ("apply", "rollback"):
        raise ValueError(f"command {v!r}, expected apply or rollback")
    return v


def _load(data, what):
    try:
        doc = json.loads(data)
    except (UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"{what}: not JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise InputError(f"{what}: expected a JSON object")
    return doc


def read_stroke_document(data):
    """Read and check a stroke document.

    Parameters
    ----------
    data : bytes or str
        The document.

    Returns
    -------
    StrokeDocument

    Raises
    ------
    InputError
        Another format, a body whose SHA-256 is not ``body_sha256``, missing fields.
    """
    doc = _load(data, "stroke document")
    if doc.get("format") != FORMAT:
        raise InputError(f"stroke document: format {doc.get('format')!r}, expected {FORMAT!r}")
    body = doc.get("body")
    if not isinstance(body, dict):
        raise InputError("stroke document: no body object")
    sha = hashlib.sha256(_canonical(body)).hexdigest()
    if sha != doc.get("body_sha256"):
        raise InputError("stroke document: the body's SHA-256 is not body_sha256 (altered?)")
    try:
        act = body["actuators"]
        return StrokeDocument(
            sha256=sha,
            command=_command(body["command"]),
            stroke_set_sha256=body["stroke_set_sha256"],
            epoch_id=body["epoch_id"],
            ids=tuple(str(a["id"]) for a in act),
            strokes_m=tuple(_number(a["stroke_m"]) for a in act),
            positions_m=tuple(float(a["position_m"]) for a in act),
            enabled=tuple(bool(a["enabled"]) for a in act),
            validity=body["validity"],
            predicted_residual_m=body["predicted_residual_m"],
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(
            f"stroke document: a field is missing or of the wrong kind ({exc})"
        ) from None


def ack_bytes(document_sha256, ids, indicated_m, *, status="applied", mode="remote", reason=""):
    """An acknowledgement of a document, as UTF-8 bytes (the controller's side).

    Parameters
    ----------
    document_sha256 : str
        The document's ``body_sha256``.
    ids : sequence of str
        Actuator ids, in the order of ``indicated_m``.
    indicated_m : (A,) sequence of float, m
        The positions the controller's encoders report after the command.
    status : {"applied", "refused"}
        Whether the controller commanded it.
    mode : {"remote", "local", "maintenance"}
        The controller's mode (only ``remote`` takes commands).
    reason : str
        Why refused.
    """
    doc = {
        "format": ACK_FORMAT,
        "document_sha256": document_sha256,
        "status": status,
        "mode": mode,
        "reason": reason,
        "indicated_m": {str(a): float(v) for a, v in zip(ids, indicated_m, strict=True)},
    }
    return (json.dumps(doc, separators=(",", ":"), allow_nan=False) + "\n").encode()


def read_ack(data):
    """Read and check an acknowledgement: a dict with its fields checked.

    Raises
    ------
    InputError
        Another format, an unknown status or mode, positions that are not finite numbers.
    """
    doc = _load(data, "acknowledgement")
    if doc.get("format") != ACK_FORMAT:
        raise InputError(f"acknowledgement: format {doc.get('format')!r}, expected {ACK_FORMAT!r}")
    if doc.get("status") not in ("applied", "refused"):
        raise InputError(
            f"acknowledgement: status {doc.get('status')!r}, expected applied or refused"
        )
    if doc.get("mode") not in MODES:
        raise InputError(f"acknowledgement: mode {doc.get('mode')!r}, expected one of {MODES}")
    doc.setdefault("reason", "")
    if not isinstance(doc["reason"], str):
        raise InputError("acknowledgement: reason must be text")
    ind = doc.get("indicated_m")
    ok = isinstance(ind, dict) and all(
        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
        for v in ind.values()
    )
    if not ok or not isinstance(doc.get("document_sha256"), str):
        raise InputError("acknowledgement: expected document_sha256 and indicated_m {id: metres}")
    return doc
