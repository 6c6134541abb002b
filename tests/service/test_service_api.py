"""The HTTP API: tokens and roles, body size, rate limit, and the hand-off through it."""

import warnings

import numpy as np
import pytest

from dishsurf.service.api import create_app
from dishsurf.service.settings import Settings
from dishsurf.service.sim_controller import SimulatedController
from service.api_setup import IDS, handoff_to, ingest_one_epoch, stroke_set, tokens_for


@pytest.fixture
def client(archive, tmp_path):
    # After dishsurf.service.api, which imports fastapi with its import-time warning
    # silenced (the suite turns warnings into errors); starlette 1.10 warns that it
    # prefers httpx2 to the pinned httpx 0.28.1 at import: silenced too.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from fastapi.testclient import TestClient

    a, log = archive
    ctl = SimulatedController(IDS)
    h = handoff_to(a, log, ctl)
    tokens, auth = tokens_for("viewer", "operator", "engineer")
    settings = Settings.for_root(a.root, max_body_bytes=4096, rate_per_minute=50)
    app = create_app(settings, a, log, handoff=h, tokens=tokens)
    ingest_one_epoch(a, log, tmp_path, tmp_path / "inbox")
    return TestClient(app), auth, ctl, IDS


def test_a_token_is_needed_and_roles_are_kept(client):
    c, auth, _, _ = client
    assert c.get("/health").status_code == 200
    assert c.get("/epochs").status_code == 401
    assert c.get("/epochs", headers={"Authorization": "Bearer nope.nope"}).status_code == 401
    tid = auth["viewer"]["Authorization"].split()[1].split(".")[0]
    assert c.get("/epochs", headers={"Authorization": f"Bearer {tid}.wrong"}).status_code == 401
    r = c.get("/epochs", headers=auth["viewer"])
    assert r.status_code == 200 and len(r.json()["epochs"]) == 1
    assert c.post("/stroke-sets/x/dry-run", headers=auth["viewer"]).status_code == 403
    assert c.post("/rollback", headers=auth["operator"]).status_code == 403


def test_the_hand_off_through_the_api(client):
    c, auth, ctl, _ = client
    ss = stroke_set()
    doc = {**ss.__dict__}
    sha = c.post("/stroke-sets", json=doc, headers=auth["operator"]).json()["sha256"]
    assert sha == ss.sha256
    apply = f"/stroke-sets/{sha}/apply"
    assert c.post(apply, json={"elevation_deg": 40.0}, headers=auth["operator"]).status_code == 409
    assert c.post(f"/stroke-sets/{sha}/dry-run", headers=auth["operator"]).json()["passed"]
    r = c.post(apply, json={"elevation_deg": 40.5}, headers=auth["operator"])
    assert r.json() == {"applied": True}
    assert c.post(apply, json={"elevation_deg": 40.5}, headers=auth["operator"]).json() == {
        "applied": False
    }
    assert c.post(f"/stroke-sets/{sha}/verify", headers=auth["operator"]).json()["verified"]
    np.testing.assert_allclose(ctl.indicated_m(), ss.positions_m, atol=1e-12)  # m
    assert c.get("/audit/verify", headers=auth["engineer"]).json()["ok"]


def test_an_oversized_body_gets_413_and_a_flood_429(client):
    c, auth, _, _ = client
    big = {"x": "y" * 5000}
    assert c.post("/stroke-sets", json=big, headers=auth["operator"]).status_code == 413
    codes = [c.get("/epochs").status_code for _ in range(60)]
    # Limited before the token is looked at: the flood has none.
    assert codes.count(429) >= 60 - 50 + 1 and codes[0] == 401
