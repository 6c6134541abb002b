"""Stroke documents to the controller: file drop and REST pull, modes, the control lock."""

import json
import math
import warnings

import numpy as np
import pytest

from dishsurf.errors import InputError
from dishsurf.service.adapters import DocumentOutbox, acknowledge, report_status, take_next
from dishsurf.service.api import create_app
from dishsurf.service.handoff import CheckLimits, ControlLock, Handoff, HandoffRefused, StrokeSet
from dishsurf.service.settings import Settings, load_settings
from dishsurf.service.strokes_document import ack_bytes, read_stroke_document
from dishsurf.service.tokens import Tokens, new_token

LIMITS = CheckLimits(-15e-3, 15e-3, 2e-3, 3e-3)
IDS = [f"A{i}" for i in range(6)]
CHAIN = [[0, 1], [1, 2], [2, 3], [3, 4], [4, 5]]
EL = math.radians(40.0)


def _bits(values):
    return np.asarray(values, dtype=np.float64).view(np.uint64)


def _set(seed, from_m=None):
    # Strokes with every mantissa bit in use (and a third of a micrometre, which no
    # decimal text of fewer than 17 digits writes exactly): a rounding shows.
    rng = np.random.default_rng(seed)
    s = rng.uniform(-0.9e-3, 0.9e-3, len(IDS))
    s[0] = 1e-6 / 3
    return StrokeSet.make(
        epoch_id="e" * 64,
        elevation_rad=EL,
        from_positions_m=np.zeros(len(IDS)) if from_m is None else from_m,
        strokes_m=s,
        ids=IDS,
        limits=LIMITS,
        predicted_residual_m=float("nan"),
        temperature_c=11.5,
    )


def _handoff(archive, folder, **kw):
    a, log = archive
    box = DocumentOutbox(folder, IDS, elevation_window_rad=math.radians(2.0))
    # The controller tells its positions before the first command (unknown until then).
    report_status(box.folder, IDS, np.zeros(len(IDS)), mode="remote")
    return Handoff(a, log, box, limits=LIMITS, neighbours=CHAIN, **kw), box


def _apply(h, ss, actor="op"):
    sha = h.propose(ss, actor=actor)
    assert h.dry_run(sha, actor=actor).passed
    assert h.apply(sha, actor=actor, elevation_rad=EL)
    return sha


def test_file_drop_round_trips_bit_identical_strokes(archive, tmp_path):
    h, box = _handoff(archive, tmp_path / "outbox")
    ss = _set(1)
    sha = _apply(h, ss)
    path, doc = take_next(box.folder)
    assert doc.command == "apply" and doc.stroke_set_sha256 == sha and doc.ids == tuple(IDS)
    np.testing.assert_array_equal(_bits(doc.strokes_m), _bits(ss.strokes_m))
    np.testing.assert_array_equal(_bits(doc.positions_m), _bits(ss.positions_m))
    assert doc.validity["elevation_rad"] == EL and doc.validity["temperature_c"] == 11.5
    assert doc.predicted_residual_m is None  # NaN is written null, never NaN
    assert sorted(p.name for p in box.folder.iterdir()) == ["status.json", path.name]  # no tmp
    # Before the acknowledgement the positions are not reported there: verify fails.
    assert h.verify(sha, actor="op") == IDS[1:]  # A0 moves 0.3 um: within the tolerance
    acknowledge(box.folder, path, doc, doc.positions_m)
    assert take_next(box.folder) is None
    assert h.verify(sha, actor="op") == []
    # An altered document is refused by the controller's reader.
    h2 = _apply(h, _set(2, from_m=box.indicated_m()))
    path2, _ = take_next(box.folder)
    text = path2.read_text()
    first = json.loads(text)["body"]["actuators"][1]["position_m"]
    path2.write_text(text.replace(repr(first), repr(first + 1e-6), 1))
    with pytest.raises(InputError, match="SHA-256"):
        take_next(box.folder)
    assert h2 != sha


@pytest.fixture
def rest(archive, tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from fastapi.testclient import TestClient

    a, log = archive
    h, box = _handoff(archive, tmp_path / "state")
    made = {r: new_token() for r in ("viewer", "operator", "engineer")}
    tokens = Tokens({tid: (r, digest) for r, (tid, _, digest) in made.items()})
    app = create_app(Settings.for_root(a.root), a, log, handoff=h, tokens=tokens, outbox=box)
    auth = {r: {"Authorization": f"Bearer {tok}"} for r, (_, tok, _) in made.items()}
    return TestClient(app), auth["operator"], h, box


def test_rest_pull_round_trips_bit_identical_strokes_with_etag_and_ack(rest):
    c, op, h, box = rest
    assert c.get("/strokes/next", headers=op).status_code == 204
    ss = _set(3)
    sha = _apply(h, ss)
    r = c.get("/strokes/next", headers=op)
    assert r.status_code == 200
    doc = read_stroke_document(r.content)
    assert r.headers["etag"] == f'"{doc.sha256}"' and doc.stroke_set_sha256 == sha
    np.testing.assert_array_equal(_bits(doc.strokes_m), _bits(ss.strokes_m))
    np.testing.assert_array_equal(_bits(doc.positions_m), _bits(ss.positions_m))
    again = c.get("/strokes/next", headers={**op, "If-None-Match": r.headers["etag"]})
    assert again.status_code == 304 and again.content == b""
    assert c.post(f"/stroke-sets/{sha}/verify", headers=op).json()["verified"] is False
    ack = json.loads(ack_bytes(doc.sha256, doc.ids, doc.positions_m))
    assert c.post(f"/strokes/{'0' * 64}/ack", json=ack, headers=op).status_code == 404
    bad = {**ack, "indicated_m": {"A0": "x"}}
    assert c.post(f"/strokes/{doc.sha256}/ack", json=bad, headers=op).status_code == 422
    assert c.post(f"/strokes/{doc.sha256}/ack", json=ack, headers=op).status_code == 200
    assert c.get("/strokes/next", headers=op).status_code == 204
    assert c.post(f"/stroke-sets/{sha}/verify", headers=op).json()["verified"] is True
    np.testing.assert_array_equal(_bits(box.indicated_m()), _bits(ss.positions_m))


def test_local_or_maintenance_mode_refuses_commands(rest):
    c, op, h, box = rest
    sha = h.propose(_set(4), actor="op")
    assert h.dry_run(sha, actor="op").passed
    for mode in ("local", "maintenance"):
        status = json.loads(ack_bytes("", IDS, np.zeros(len(IDS)), mode=mode))
        assert c.post("/controller/status", json=status, headers=op).json() == {"mode": mode}
        r = c.post(f"/stroke-sets/{sha}/apply", json={"elevation_deg": 40.0}, headers=op)
        assert r.status_code == 409 and f"in {mode} mode" in r.json()["detail"]
        assert c.get("/control", headers=op).json()["mode"] == mode
    assert take_next(box.folder) is None  # nothing was sent
    report_status(box.folder, IDS, np.zeros(len(IDS)), mode="remote")
    r = c.post(f"/stroke-sets/{sha}/apply", json={"elevation_deg": 40.0}, headers=op)
    assert r.json() == {"applied": True}


def test_the_control_lock_keeps_others_out_until_its_time_out(archive, tmp_path):
    now = [0.0]
    h, box = _handoff(archive, tmp_path / "outbox", lock=ControlLock(60.0, clock=lambda: now[0]))
    _apply(h, _set(5), actor="alice")
    sha = h.propose(_set(6, from_m=box.indicated_m()), actor="bob")
    assert h.dry_run(sha, actor="bob").passed
    now[0] = 59.0
    with pytest.raises(HandoffRefused, match="held by alice"):
        h.apply(sha, actor="bob", elevation_rad=EL)
    with pytest.raises(HandoffRefused, match="held by alice"):
        h.rollback(actor="bob")
    now[0] = 60.5  # alice's lock timed out
    assert h.apply(sha, actor="bob", elevation_rad=EL)
    assert h.lock.holder()[0] == "bob"
    assert not h.lock.release("alice") and h.lock.release("bob") and h.lock.holder() is None


def test_settings_choose_the_controller(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('root = "r"\ncontroller = "rest-pull"\ntelescope = "generic-small"\n')
    s = load_settings(path)
    assert s.controller == "rest-pull" and s.controller_folder == tmp_path / "r/outbox"
    path.write_text('root = "r"\ncontroller = "file-drop"\n')
    with pytest.raises(InputError, match="needs telescope"):
        load_settings(path)
    path.write_text('root = "r"\ncontroller = "opc-ua"\n')
    with pytest.raises(InputError, match="expected one of"):
        load_settings(path)
    path.write_text('root = "r"\n[handoff]\ntravel_min_mm = 5.0\ntravel_max_mm = 1.0\n')
    with pytest.raises(InputError, match="travel_min_mm"):
        load_settings(path)


def test_a_set_sent_is_not_dry_run_again_and_so_not_applied_twice(archive, tmp_path):
    h, box = _handoff(archive, tmp_path / "outbox")
    sha = _apply(h, _set(7))
    with pytest.raises(HandoffRefused, match="sent already"):
        h.dry_run(sha, actor="op")
    assert not h.apply(sha, actor="op", elevation_rad=EL)
    assert len(list(box.folder.glob("strokes-*.json"))) == 1
    # A rollback (to zero: nothing verified before) is a document of positions only.
    assert h.rollback(actor="op") is None
    _, doc = take_next(box.folder)
    assert doc.command == "rollback" and doc.stroke_set_sha256 is None
    assert doc.positions_m == (0.0,) * len(IDS) and np.isnan(doc.strokes_m).all()
    assert doc.validity is None


@pytest.mark.parametrize("kind", ["simulated", "file-drop", "rest-pull"])
def test_connect_builds_the_controller_the_settings_name(archive, tmp_path, kind):
    from dishsurf.service.adapters import connect

    a, log = archive
    s = Settings.for_root(a.root, controller=kind, telescope="generic-small")
    h, pull = connect(s, a, log)
    assert len(h.controller.ids) == len(set(h.controller.ids)) > 0
    assert h.controller_mode() == "remote" and h.lock.timeout_s == 300.0
    assert (pull is not None) == (kind == "rest-pull")
    assert isinstance(h.controller, DocumentOutbox) == (kind != "simulated")
    assert connect(Settings.for_root(a.root), a, log) == (None, None)
