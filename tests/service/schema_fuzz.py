"""schemathesis against the service's OpenAPI schema, in process, on a throwaway archive.

Shared by tests/service/test_service_schema.py (few cases per route) and
scripts/study_api_schema.py (100 per route). The archive (SQLite) holds an epoch and a
stroke set whose dry run passed, and the controller (a document outbox, pulled over
REST) one pending document, so that a share of the cases names things that exist:
for each route, schemathesis's cases from the schema, and as many again with the
known ids in the path (and, for the routes whose body must match the archive, a
valid body). Every response is checked: no 5xx, its status code, content type,
headers and body as the schema documents.
"""

import collections
import json
import time
import warnings
from pathlib import Path

import hypothesis
import numpy as np
from hypothesis import HealthCheck, Phase
from hypothesis import strategies as st

from dishsurf.service.adapters import DocumentOutbox, report_status, take_next
from dishsurf.service.api import create_app
from dishsurf.service.archive import Archive
from dishsurf.service.audit import AuditLog
from dishsurf.service.settings import Settings
from dishsurf.service.strokes_document import ack_bytes
from service.api_setup import IDS, handoff_to, ingest_one_epoch, stroke_set, tokens_for
from service.service_support import KEY


def _checks():
    from schemathesis.checks import not_a_server_error
    from schemathesis.specs.openapi.checks import (
        content_type_conformance,
        response_headers_conformance,
        response_schema_conformance,
        status_code_conformance,
    )

    return [
        not_a_server_error,
        status_code_conformance,
        content_type_conformance,
        response_headers_conformance,
        response_schema_conformance,
    ]


def _service(folder):
    """The app over a fresh archive with one epoch, one set and one pending document."""
    folder = Path(folder)
    a = Archive(folder / "root")
    log = AuditLog(a.engine, KEY, anchor_file=folder / "audit.anchor")
    box = DocumentOutbox(folder / "outbox", IDS)
    report_status(box.folder, IDS, np.zeros(len(IDS)), mode="remote")  # positions known
    h = handoff_to(a, log, box)
    ingest_one_epoch(a, log, folder, folder / "root/inbox")
    ss = stroke_set(expiry_s=3600.0)
    sha = h.propose(ss, actor="setup")
    assert h.dry_run(sha, actor="setup").passed
    box.command(ss.positions_m, stroke_set=ss)
    _, doc = take_next(box.folder)
    settings = Settings.for_root(a.root, rate_per_minute=10**9)
    tokens, auth = tokens_for("engineer")
    app = create_app(settings, a, log, handoff=h, tokens=tokens, outbox=box)
    cid = a.epochs()[0]["content_id"]
    known = {"cid": cid, "sha": sha, "doc": doc.sha256}
    bodies = {
        ("POST", "/stroke-sets"): {**ss.__dict__},
        ("POST", "/stroke-sets/{sha}/apply"): {"elevation_deg": 40.0},
        ("POST", "/strokes/{sha}/ack"): json.loads(ack_bytes(doc.sha256, IDS, doc.positions_m)),
    }
    return app, a, auth["engineer"], known, bodies


def _strategy(op, known, bodies):
    """Cases from the schema, and as many naming what exists (and valid bodies)."""
    names = {p.name for p in op.path_parameters}
    strategies = [op.as_strategy()]
    if names:
        path = {"cid": known["cid"]} if "cid" in names else {"sha": known["sha"]}
        if op.path.startswith("/strokes/"):
            path = {"sha": known["doc"]}
        strategies.append(op.as_strategy(path_parameters=path))
    body = bodies.get((op.method.upper(), op.path))
    if body is not None:
        path = {"sha": known["doc"] if op.path.startswith("/strokes/") else known["sha"]}
        path = path if names else None
        case = lambda: op.Case(path_parameters=path, body=body, media_type="application/json")  # noqa: E731
        strategies.append(st.builds(case))
    return st.one_of(strategies)


def _run(op, strategy, auth, max_examples, seed):
    """One route's cases: the counts of status codes and of failures by their text."""
    checks = _checks()
    codes, failures = collections.Counter(), collections.Counter()

    @hypothesis.seed(seed)
    @hypothesis.settings(
        max_examples=max_examples,
        deadline=None,
        database=None,
        phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    @hypothesis.given(strategy)
    def run(case):
        r = case.call(headers=auth)
        codes[r.status_code] += 1
        try:
            case.validate_response(r, headers=auth, checks=checks)
        except BaseExceptionGroup as exc:  # schemathesis's failures, all of them
            for e in exc.exceptions:
                failures[f"{r.status_code} {str(e).splitlines()[0]}"] += 1
        except AssertionError as exc:
            failures[f"{r.status_code} {str(exc).splitlines()[0]}"] += 1

    run()
    return codes, failures


def fuzz(folder, *, max_examples, seed=0):
    """Run every route of the schema; per route, the counts of status codes and failures.

    Parameters
    ----------
    folder : Path
        A fresh folder for the archive.
    max_examples : int
        Cases per route (hypothesis's ``max_examples``; a route with a single possible
        request gets one).
    seed : int
        hypothesis's seed.

    Returns
    -------
    dict
        ``{"METHOD /path": {"cases": n, "codes": {code: n}, "failures": {text: n},
        "seconds": s}}``.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import schemathesis

    app, archive, auth, known, bodies = _service(folder)
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    out = {}
    try:
        for result in schema.get_all_operations():
            op = result.ok()
            t0 = time.monotonic()
            codes, failures = _run(op, _strategy(op, known, bodies), auth, max_examples, seed)
            out[f"{op.method.upper()} {op.path}"] = {
                "cases": sum(codes.values()),
                "codes": dict(sorted(codes.items())),
                "failures": dict(failures),
                "seconds": round(time.monotonic() - t0, 2),
            }
    finally:
        archive.close()
    return out


def share_2xx(stats):
    """The share of 2xx answers of one route's stats."""
    n = sum(stats["codes"].values())
    return sum(v for k, v in stats["codes"].items() if 200 <= k < 300) / max(n, 1)
