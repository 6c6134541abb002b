"""The HTTP API: epochs, measurements and stroke sets, behind role tokens.

Every route but ``/health`` needs ``Authorization: Bearer ID.SECRET``
(:mod:`dishsurf.service.tokens`): 401 without a valid token, 403 for a role below
the route's. Before any token is looked at, a client (by address) that made more than
``rate_per_minute`` requests in the last minute gets 429, and a body declared larger
than ``max_body_bytes`` gets 413. Tokens are never logged: the audit log names the
token's id.

Routes: ``GET /health``; viewer: ``GET /epochs`` (newest first, paged: ``limit``
up to 1000, default 100, and the answer's ``next_cursor`` as ``cursor`` for the next
page), ``GET /epochs/{id}``, ``GET /measurements/{id}``, ``GET /stroke-sets/{sha}``,
``GET /metrics`` (Prometheus text, :mod:`dishsurf.service.metrics`),
``GET /series/{kind}`` (``rms``, ``pointing`` or ``feed``: the rows of
:func:`dishsurf.service.export.series`, oldest first, ``since``/``until`` ISO 8601,
paged as ``/epochs``), ``GET /cameras/health`` and ``GET /actuators/health`` (the
latest measurement's, :mod:`dishsurf.service.health`); operator:
``POST /stroke-sets`` (a :class:`~dishsurf.service.handoff.StrokeSet` as JSON),
``POST /stroke-sets/{sha}/dry-run``, ``.../apply`` (``{"elevation_deg"}``),
``.../verify``; engineer: ``POST /measurements/{id}/stroke-set`` (the set of that
measurement's actuator table, :mod:`dishsurf.service.proposal`, proposed),
``POST /rollback`` (``{"to"}``), ``POST /alarms/clear``, ``GET /audit/verify``.

The control lock (:class:`~dishsurf.service.handoff.ControlLock`): ``GET /control``
(viewer: the controller's mode and the lock's holder), ``POST /control/lock`` and
``DELETE /control/lock`` (operator). The REST pull of stroke documents
(:mod:`dishsurf.service.adapters`, controller ``rest-pull``), for the controller's
token (operator): ``GET /strokes/next`` (the pending ``dishsurf-strokes/1`` document,
``ETag`` its hash; ``If-None-Match`` with it: 304; none pending: 204),
``POST /strokes/{sha}/ack`` and ``POST /controller/status``
(``dishsurf-strokes-ack/1``).
"""

# No `from __future__ import annotations`: FastAPI reads the routes' annotations, which
# name the role dependencies made inside create_app.
import base64
import binascii
import collections
import json
import math
import threading
import time
import warnings
from dataclasses import asdict
from typing import Annotated, Literal

with warnings.catch_warnings():
    # fastapi 0.163 imports opentelemetry._logs, which opentelemetry-api 1.46 deprecates
    # on import: their matter, not a warning for whoever imports the API.
    warnings.simplefilter("ignore", DeprecationWarning)
    from fastapi import Body, Depends, FastAPI, Header, HTTPException, Query, Request
    from fastapi.responses import JSONResponse, Response
    from pydantic import BaseModel, ConfigDict, Field

import sqlalchemy as sa

from dishsurf.errors import InputError
from dishsurf.io.epoch import canonical_time_utc
from dishsurf.service import archive as archive_tables
from dishsurf.service import health as latest
from dishsurf.service import metrics
from dishsurf.service.export import parse_utc, series
from dishsurf.service.handoff import HandoffRefused, StrokeSet
from dishsurf.service.proposal import stroke_set_from_measurement
from dishsurf.service.strokes_document import ACK_FORMAT, MODES
from dishsurf.service.tokens import Tokens

__all__ = ["create_app"]


class _RateLimit:
    """At most ``n`` requests per client in any 60 s."""

    def __init__(self, n):
        self.n = n
        self._seen = collections.defaultdict(collections.deque)
        self._lock = threading.Lock()

    def allow(self, client, now):
        with self._lock:
            q = self._seen[client]
            while q and now - q[0] > 60.0:
                q.popleft()
            if len(q) >= self.n:
                return False
            q.append(now)
            return True


class _Detail(BaseModel):
    """An error's answer: a message, or FastAPI's list of validation errors."""

    detail: str | list[dict]


# Request bodies: the OpenAPI schema says what a route takes, so that a client (and
# schemathesis) knows; what the schema cannot say (ids in the controller's order, a
# hash that exists) the hand-off refuses with 404, 409 or 422.
_Finite = Annotated[float, Field(allow_inf_nan=False)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class _StrokeSetIn(_Strict):
    """A :class:`~dishsurf.service.handoff.StrokeSet` as JSON (lengths m, angles rad)."""

    epoch_id: str
    elevation_rad: _Finite
    temperature_c: _Finite | None
    ids: list[str]
    strokes_m: list[float]
    positions_m: list[float]
    enabled: list[bool]
    limits: dict[str, float]
    predicted_residual_m: float
    created_utc: str
    expires_utc: str


class _ApplyIn(_Strict):
    elevation_deg: Annotated[float, Field(ge=0.0, le=90.0, description="elevation now, deg")]


class _RollbackIn(_Strict):
    to: Literal["last-verified", "zero"] = "last-verified"


class _AckIn(BaseModel):
    """A ``dishsurf-strokes-ack/1`` document (indicated positions in m)."""

    format: Literal[ACK_FORMAT]
    document_sha256: str
    status: Literal["applied", "refused"]
    mode: Literal[MODES]
    reason: str = ""
    indicated_m: dict[str, _Finite]


# Answers (their schemas are in the OpenAPI document, and FastAPI checks them).
class _Health(BaseModel):
    ok: bool
    epochs: dict[str, int]
    status: Literal["ok", "degraded"] = "ok"
    alarms: list[dict] = []


class _Proposed(BaseModel):
    sha256: str


class _ViolationOut(BaseModel):
    kind: str
    actuator: str
    value_m: float | None
    limit_m: float | None


class _DryRunOut(BaseModel):
    passed: bool
    violations: list[_ViolationOut]


class _Applied(BaseModel):
    applied: bool


class _Verified(BaseModel):
    verified: bool
    actuators_off: list[str]


class _Restored(BaseModel):
    restored: str | None


class _Cleared(BaseModel):
    cleared: int


class _ChainOut(BaseModel):
    ok: bool
    n_entries: int
    first_bad_seq: int | None
    reason: str
    anchored_seq: int | None
    anchor_no: int | None


class _Control(BaseModel):
    mode: str
    lock_holder: str | None
    lock_seconds_left: float | None
    lock_timeout_s: float


class _Lock(BaseModel):
    holder: str
    seconds_left: float


class _Released(BaseModel):
    released: bool


class _Acked(BaseModel):
    acknowledged: str
    status: str


class _Mode(BaseModel):
    mode: str


class _SeriesOut(BaseModel):
    """A page of a time series: rows oldest first, each value's unit in its key."""

    kind: str
    rows: list[dict]
    next_cursor: str | None


class _EpochsOut(BaseModel):
    """A page of epochs, newest first."""

    epochs: list[dict]
    next_cursor: str | None


class _CameraOut(BaseModel):
    camera: str
    ok: bool
    reason: str | None


class _CamerasOut(BaseModel):
    """The cameras as the latest measurement saw them."""

    epoch_id: str
    time_utc: str
    cameras: list[_CameraOut]


class _ActuatorOut(BaseModel):
    id: str
    deviation_mm: float | None
    sigma_mm: float | None
    stroke_mm: float | None
    position_mm: float | None
    flags: str


class _MalformedRow(BaseModel):
    line: int
    id: str | None
    reason: str


class _ActuatorsOut(BaseModel):
    """The actuators as the latest measurement saw them (lengths mm, None: unknown);
    the rows of its table that do not read, named in ``malformed``."""

    epoch_id: str
    time_utc: str
    actuators: list[_ActuatorOut]
    malformed: list[_MalformedRow]


_METRICS = {
    200: {
        "description": "Prometheus text exposition, version 0.0.4",
        "content": {"text/plain": {"schema": {"type": "string"}}},
    }
}


_TEXT = {
    204: "nothing pending",
    304: "the pending document is the one named by If-None-Match",
    404: "not found",
    409: "refused by the hand-off's rules",
    422: "not a valid request",
    503: "no controller connected",
}


def _error(text):
    return {"description": text, "model": _Detail}


def _r(*codes):
    """The OpenAPI answers of a route besides 200 and the common ones."""
    return {c: _error(_TEXT[c]) if c >= 400 else {"description": _TEXT[c]} for c in codes}


# Answers every route may give besides its own (documented for the OpenAPI schema).
_COMMON = {
    401: _error("no valid token"),
    403: _error("a role below the route's"),
    413: _error("body larger than max_body_bytes"),
    429: _error("more than rate_per_minute requests in a minute"),
}


def _cursor(key):
    """An opaque cursor: the last row's sort key, base64 of its JSON."""
    return base64.urlsafe_b64encode(json.dumps(key).encode()).decode()


def _after(cursor):
    """The sort key a cursor names; HTTP 422 for one this API did not give."""
    try:
        key = json.loads(base64.urlsafe_b64decode(cursor.encode()))
        if isinstance(key, list) and len(key) == 2 and all(isinstance(k, str) for k in key):
            return key
    except (ValueError, binascii.Error, UnicodeError):
        pass
    raise HTTPException(422, "cursor is not one this API gave; expected a next_cursor")


def _page(rows, key, limit, cursor):
    """Rows after ``cursor`` in the order of ``key`` (two strings), at most ``limit``."""
    if cursor is not None:
        after = _after(cursor)
        rows = [r for r in rows if list(key(r)) > after]
    page = rows[:limit]
    more = len(rows) > limit
    return page, (_cursor(list(key(page[-1]))) if more else None)


def _epoch_page(archive, state, limit, after):
    """Epoch rows newest first (by time, then content id) after the key ``after``.

    Keyset paging in the database: an epoch archived between two pages neither shifts
    the next page nor is counted twice.
    """
    t, cid = archive_tables.epochs.c.time_utc, archive_tables.epochs.c.content_id
    q = sa.select(archive_tables.epochs).order_by(t.desc(), cid.desc()).limit(limit + 1)
    if state is not None:
        q = q.where(archive_tables.epochs.c.state == state)
    if after is not None:
        try:  # the column takes times only (archive.UtcInstant): a forged cursor is a 422
            canonical_time_utc(after[0])
        except InputError:
            raise HTTPException(
                422, "cursor is not one this API gave; expected a next_cursor"
            ) from None
        q = q.where(sa.or_(t < after[0], sa.and_(t == after[0], cid < after[1])))
    with archive.engine.connect() as conn:
        rows = [dict(r) for r in conn.execute(q).mappings()]
    more = len(rows) > limit
    rows = rows[:limit]
    nxt = _cursor([rows[-1]["time_utc"], rows[-1]["content_id"]]) if more else None
    return rows, nxt


def create_app(settings, archive, log, *, handoff=None, tokens=None, outbox=None, loop_alive=None):
    """The FastAPI app over an archive.

    Parameters
    ----------
    settings : dishsurf.service.settings.Settings
        Limits (body size, rate).
    archive : dishsurf.service.archive.Archive
        The database.
    log : dishsurf.service.audit.AuditLog
        The audit chain.
    handoff : dishsurf.service.handoff.Handoff, optional
        Without one (no controller connected) the hand-off routes answer 503.
    tokens : Tokens, optional
        Default: read from ``settings.tokens_file``.
    outbox : dishsurf.service.adapters.DocumentOutbox, optional
        The controller's documents, pulled over REST; without one those routes answer 503.
    loop_alive : callable, optional
        ``loop_alive() -> bool``: whether the inbox and worker loop still runs;
        ``/health`` reports ``worker-stopped`` when it does not.

    Returns
    -------
    fastapi.FastAPI
    """
    tokens = tokens or Tokens.read(settings.tokens_file)
    limit = _RateLimit(settings.rate_per_minute)
    app = FastAPI(title="dishsurf service", docs_url=None, redoc_url=None, responses=_COMMON)

    @app.middleware("http")
    async def _guard(request: Request, call_next):
        client = request.client.host if request.client else "-"
        if not limit.allow(client, time.monotonic()):
            return JSONResponse({"detail": "too many requests"}, status_code=429)
        size = request.headers.get("content-length")
        if size is not None and (not size.isdigit() or int(size) > settings.max_body_bytes):
            return JSONResponse({"detail": "body too large"}, status_code=413)
        return await call_next(request)

    def role(needed):
        def check(request: Request):
            auth = request.headers.get("authorization", "")
            token = auth[7:] if auth.lower().startswith("bearer ") else ""
            got = tokens.role(token)
            if got is None:
                raise HTTPException(401, "a valid token is needed", {"WWW-Authenticate": "Bearer"})
            if not Tokens.allows(got, needed):
                raise HTTPException(403, f"this needs the {needed} role")
            return token.partition(".")[0]

        return Depends(check)

    viewer = Annotated[str, role("viewer")]
    operator = Annotated[str, role("operator")]
    engineer = Annotated[str, role("engineer")]

    def need_handoff():
        if handoff is None:
            raise HTTPException(503, "no surface controller connected")
        return handoff

    def refused(exc):
        return HTTPException(409 if isinstance(exc, HandoffRefused) else 422, str(exc))

    @app.get("/health", response_model=_Health)
    def health():
        # A full disk or a database away (the inbox loop's alarms): degraded, with why.
        import sqlalchemy as sa

        from dishsurf.service.ingest import service_alarms

        # Kinds, times and counts only: the messages carry paths and hosts, which a
        # caller without a token is not shown (they are in the log and the audit).
        keep = ("kind", "since_utc", "failures")
        alarms = [{k: a[k] for k in keep if k in a} for a in service_alarms(archive).active()]
        try:
            counts = archive.counts()
        except sa.exc.OperationalError:
            counts = {}
            if not any(a["kind"] == "database-unreachable" for a in alarms):
                alarms.append({"kind": "database-unreachable"})
        if loop_alive is not None and not loop_alive():
            alarms.append({"kind": "worker-stopped"})
        status = "degraded" if alarms else "ok"
        return {"ok": not alarms, "status": status, "epochs": counts, "alarms": alarms}

    @app.get("/metrics", response_class=Response, responses=_METRICS)
    def metrics_text(who: viewer):
        return Response(metrics.exposition(archive), media_type=metrics.CONTENT_TYPE)

    def _utc(text, name):
        try:
            return None if text is None else parse_utc(text, option=name)
        except InputError as exc:
            raise HTTPException(422, str(exc)) from None

    @app.get("/series/{kind}", response_model=_SeriesOut, responses=_r(422))
    def time_series(
        kind: Literal["rms", "pointing", "feed"],
        who: viewer,
        since: Annotated[str | None, Query(description="ISO 8601, at or after")] = None,
        until: Annotated[str | None, Query(description="ISO 8601, before")] = None,
        limit: Annotated[int, Query(ge=1, le=1000, description="rows per page")] = 100,
        cursor: Annotated[str | None, Query(description="a page's next_cursor")] = None,
    ):
        rows = series(archive, kind, since=_utc(since, "since"), until=_utc(until, "until"))
        # Oldest first, the content id breaking ties, so that pages neither skip nor
        # repeat; the key's times are UTC at fixed width, so text order is time order.
        key = lambda r: (r["time_utc"].isoformat(timespec="microseconds"), r["epoch_id"])  # noqa: E731
        page, nxt = _page(sorted(rows, key=key), key, limit, cursor)
        for r in page:
            r["time_utc"] = r["time_utc"].isoformat().replace("+00:00", "Z")
        return {"kind": kind, "rows": page, "next_cursor": nxt}

    @app.get("/cameras/health", response_model=_CamerasOut, responses=_r(404))
    def cameras_health(who: viewer):
        got = latest.camera_status(archive)
        if got is None:
            raise HTTPException(404, "no measurement archived yet")
        return got

    @app.get(
        "/actuators/health",
        response_model=_ActuatorsOut,
        responses=_r(404) | {409: _error("the latest actuator table does not read")},
    )
    def actuators_health(who: viewer):
        try:
            got = latest.actuator_health(archive)
        except InputError as exc:
            raise HTTPException(409, f"the latest measurement's {exc}") from None
        if got is None:
            raise HTTPException(404, "no measurement with an actuator table archived yet")
        return got

    @app.get("/epochs", response_model=_EpochsOut, responses=_r(422))
    def list_epochs(
        who: viewer,
        state: str | None = None,
        limit: Annotated[int, Query(ge=1, le=1000, description="epochs per page")] = 100,
        cursor: Annotated[str | None, Query(description="a page's next_cursor")] = None,
    ):
        rows, nxt = _epoch_page(archive, state, limit, None if cursor is None else _after(cursor))
        return {"epochs": rows, "next_cursor": nxt}

    @app.get("/epochs/{cid}", responses=_r(404, 422))
    def one_epoch(cid: str, who: viewer):
        row = archive.epoch(cid)
        if row is None:
            raise HTTPException(404, "no such epoch")
        return row

    @app.get("/measurements/{cid}", responses=_r(404, 422))
    def one_measurement(cid: str, who: viewer):
        row = archive.measurement(cid)
        if row is None:
            raise HTTPException(404, "no measurement of that epoch")
        return {**row, "summary": json.loads(row.pop("summary_json"))}

    @app.get("/stroke-sets/{sha}", responses=_r(404, 422, 503))
    def one_set(sha: str, who: viewer):
        row = need_handoff().row(sha)
        if row is None:
            raise HTTPException(404, "no such stroke set")
        return row

    @app.post("/stroke-sets", response_model=_Proposed, responses=_r(409, 422, 503))
    def propose(doc: Annotated[_StrokeSetIn, Body()], who: operator):
        h = need_handoff()
        try:
            ss = StrokeSet.from_json(json.dumps(doc.model_dump()))
            return {"sha256": h.propose(ss, actor=who)}
        except InputError as exc:
            # The schema holds; the controller's actuators differ: a conflict.
            raise HTTPException(409, str(exc)) from None

    @app.post(
        "/measurements/{cid}/stroke-set",
        response_model=_Proposed,
        responses=_r(404, 409, 422, 503),
    )
    def propose_from_measurement(cid: str, who: engineer):
        # The set of an archived measurement's actuator table (dishsurf.service.proposal),
        # proposed as POST /stroke-sets proposes a posted one; dry run and apply as usual.
        h = need_handoff()
        m = archive.measurement(cid)
        if m is None:
            raise HTTPException(404, "no measurement of that epoch")
        try:
            ss = stroke_set_from_measurement(
                archive.root / m["product_folder"],
                archive.epoch(cid),
                ids=h.controller.ids,
                limits=h.limits,
                expiry_s=settings.handoff.expiry_s,
                engine=archive.engine,
            )
            return {"sha256": h.propose(ss, actor=who)}
        except InputError as exc:
            # The measurement is there; its products do not make a set for this controller.
            raise HTTPException(409, str(exc)) from None

    @app.post("/stroke-sets/{sha}/dry-run", response_model=_DryRunOut, responses=_r(409, 422, 503))
    def dry_run(sha: str, who: operator):
        try:
            r = need_handoff().dry_run(sha, actor=who)
        except HandoffRefused as exc:
            raise refused(exc) from None
        return {"passed": r.passed, "violations": [asdict(v) for v in r.violations]}

    @app.post("/stroke-sets/{sha}/apply", response_model=_Applied, responses=_r(409, 422, 503))
    def apply(sha: str, doc: Annotated[_ApplyIn, Body()], who: operator):
        el = math.radians(doc.elevation_deg)
        try:
            done = need_handoff().apply(sha, actor=who, elevation_rad=el)
        except HandoffRefused as exc:
            raise refused(exc) from None
        return {"applied": done}

    @app.post("/stroke-sets/{sha}/verify", response_model=_Verified, responses=_r(409, 422, 503))
    def verify(sha: str, who: operator):
        try:
            bad = need_handoff().verify(sha, actor=who)
        except HandoffRefused as exc:
            raise refused(exc) from None
        return {"verified": not bad, "actuators_off": bad}

    @app.post("/rollback", response_model=_Restored, responses=_r(409, 422, 503))
    def rollback(who: engineer, doc: Annotated[_RollbackIn | None, Body()] = None):
        try:
            to = need_handoff().rollback(actor=who, to=(doc or _RollbackIn()).to)
        except (InputError, HandoffRefused) as exc:  # the lock held, not in remote mode
            raise refused(exc) from None
        return {"restored": to}

    @app.post("/alarms/clear", response_model=_Cleared, responses=_r(503))
    def clear(who: engineer):
        return {"cleared": need_handoff().clear_alarms(actor=who)}

    @app.get("/audit/verify", response_model=_ChainOut)
    def audit_verify(who: engineer):
        return asdict(log.verify())

    @app.get("/control", response_model=_Control, responses=_r(503))
    def control(who: viewer):
        h = need_handoff()
        held = h.lock.holder()
        return {
            "mode": h.controller_mode(),
            "lock_holder": None if held is None else held[0],
            "lock_seconds_left": None if held is None else held[1],
            "lock_timeout_s": h.lock.timeout_s,
        }

    @app.post("/control/lock", response_model=_Lock, responses=_r(409, 503))
    def take_lock(who: operator):
        try:
            return {"holder": who, "seconds_left": need_handoff().lock.take(who)}
        except HandoffRefused as exc:
            raise refused(exc) from None

    @app.delete("/control/lock", response_model=_Released, responses=_r(409, 503))
    def release_lock(who: operator):
        return {"released": need_handoff().lock.release(who)}

    def need_outbox():
        if outbox is None:
            raise HTTPException(503, "no controller pulls stroke documents here (rest-pull)")
        return outbox

    @app.get("/strokes/next", responses=_r(204, 304, 422, 503))
    def next_strokes(who: operator, if_none_match: Annotated[str | None, Header()] = None):
        got = need_outbox().next_document()
        if got is None:
            return Response(status_code=204)
        sha, data = got
        etag = f'"{sha}"'
        if if_none_match is not None and etag in [t.strip() for t in if_none_match.split(",")]:
            return Response(status_code=304, headers={"ETag": etag})
        return Response(data, media_type="application/json", headers={"ETag": etag})

    def _acknowledged(sha, doc, who, action):
        with archive.engine.begin() as conn:
            log.append(
                conn,
                actor=who,
                action=action,
                subject=sha or "-",
                detail={"status": doc["status"], "mode": doc["mode"], "reason": doc["reason"]},
            )
        log.anchor()

    @app.post("/strokes/{sha}/ack", response_model=_Acked, responses=_r(404, 422, 503))
    def ack_strokes(sha: str, doc: Annotated[_AckIn, Body()], who: operator):
        try:
            ack = need_outbox().acknowledge(sha, doc.model_dump_json().encode())
        except KeyError:
            raise HTTPException(404, "no stroke document of that hash") from None
        except InputError as exc:
            raise HTTPException(422, str(exc)) from None
        _acknowledged(sha, ack, who, "strokes-acknowledged")
        return {"acknowledged": sha, "status": ack["status"]}

    @app.post("/controller/status", response_model=_Mode, responses=_r(422, 503))
    def controller_status(doc: Annotated[_AckIn, Body()], who: operator):
        try:
            ack = need_outbox().report(doc.model_dump_json().encode())
        except InputError as exc:
            raise HTTPException(422, str(exc)) from None
        _acknowledged("", ack, who, "controller-status")
        return {"mode": ack["mode"]}

    return app
