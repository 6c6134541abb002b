"""A stroke set proposed from an archived measurement's actuator table, through the API,
then dry-run, applied and verified on the simulated controller."""

import csv
import io
import json
import math
import warnings
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest
import sqlalchemy as sa

from dishsurf.actuators.corrections import CSV_COLUMNS
from dishsurf.errors import InputError
from dishsurf.service.api import create_app
from dishsurf.service.archive import stroke_sets
from dishsurf.service.handoff import CheckLimits, Handoff, StrokeSet
from dishsurf.service.ingest import Inbox, Worker
from dishsurf.service.proposal import (
    CLOCK_SKEW_S,
    move_since,
    stroke_set_from_measurement,
    surface_at,
)
from dishsurf.service.settings import HandoffSettings, Settings
from dishsurf.service.sim_controller import SimulatedController
from dishsurf.service.tokens import Tokens, new_token
from service.service_support import drop, fake_epoch, retime

IDS = ["A0", "A1", "A2", "A3"]
LIMITS = CheckLimits(-15e-3, 15e-3, 2e-3, 3e-3)
# The truth the table is written from (mm): A2 clipped at 1.5 mm (a stroke of 1.8
# asked), A3 not determined by the solve.
STROKE_MM = {"A0": 0.25, "A1": -0.5, "A2": 1.8, "A3": float("nan")}
POSITION_MM = {"A0": 0.25, "A1": -0.5, "A2": 1.5, "A3": float("nan")}
FLAGS = {"A0": "", "A1": "", "A2": "clipped", "A3": "undetermined"}


def _table_text(table_ids, positions_mm, strokes_mm=STROKE_MM, flags=FLAGS):
    """An ``actuators.csv`` written by column name, so that it follows CSV_COLUMNS."""
    out = io.StringIO()
    out.write("# source=test\n")
    writer = csv.DictWriter(out, fieldnames=CSV_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for i in table_ids:
        row = {"id": i, "ring": 1, "azimuth_deg": 0.0, "radius_m": 5.0, "deviation_mm": 0.0}
        row |= {"sigma_mm": 0.005, "stroke_mm": strokes_mm[i], "stroke_sigma_mm": 0.005}
        writer.writerow(row | {"position_mm": positions_mm[i], "flags": flags[i]})
    return out.getvalue()


def _measure(table_ids=IDS, actuators_now=None, positions_mm=POSITION_MM):
    def measure(reference_dir, epoch_dir, out):
        out.mkdir(parents=True)
        summary = {
            "cameras": [{"id": "C1", "ok": True}],
            "timings_s": {"solve_s": 0.01},
            "residual_half_path_rms_mm": 0.031,
            "provenance": {"actuators_now": actuators_now},
        }
        (out / "summary.json").write_text(json.dumps(summary))
        (out / "actuators.csv").write_text(_table_text(table_ids, positions_mm))
        return []

    return measure


@pytest.fixture
def service(archive, tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # starlette's import-time warning (test_service_api)
        from fastapi.testclient import TestClient

    a, log = archive
    ctl = SimulatedController(IDS)
    h = Handoff(a, log, ctl, limits=LIMITS, neighbours=[[0, 1], [1, 2], [2, 3]])
    made = {role: new_token() for role in ("operator", "engineer")}
    tokens = Tokens({tid: (role, digest) for role, (tid, _, digest) in made.items()})
    settings = Settings.for_root(
        a.root, rate_per_minute=10**6, handoff=HandoffSettings(expiry_s=1234.0)
    )
    app = create_app(settings, a, log, handoff=h, tokens=tokens)
    auth = {role: {"Authorization": f"Bearer {tok}"} for role, (_, tok, _) in made.items()}
    return TestClient(app), auth, ctl, a, log


def _archive_one(a, log, tmp_path, measure, name="e", time_utc=None):
    """A reference and one epoch at 40 deg, 7.5 C, measured by ``measure``; its id."""
    inbox = Inbox(a, log, tmp_path / "inbox")
    if a.epochs() == []:
        ref = fake_epoch(tmp_path / "ref", "2026-01-01T00:00:00Z", reference=True)
        drop(ref, inbox.inbox)
    n = len(a.epochs())
    e = fake_epoch(tmp_path / name, "x", seed=n + 1)
    t = time_utc or f"2026-01-01T0{n + 1}:00:00Z"
    cid = retime(e, t, elevation_deg=40.0, temperature_c=7.5)
    drop(e, inbox.inbox)
    inbox.scan()
    worker = Worker(a, log, measure=measure)
    while worker.process_one() is not None:
        pass
    assert a.epoch(cid)["state"] == "archived", a.epoch(cid)["reason"]
    return cid


def test_a_set_from_a_measurement_is_proposed_dry_run_applied_and_verified(service, tmp_path):
    c, auth, ctl, a, log = service
    cid = _archive_one(a, log, tmp_path, _measure())
    route = f"/measurements/{cid}/stroke-set"
    assert c.post(route, headers=auth["operator"]).status_code == 403  # engineer's
    r = c.post(route, headers=auth["engineer"])
    assert r.status_code == 200, r.text
    sha = r.json()["sha256"]
    ss = c.get(f"/stroke-sets/{sha}", headers=auth["operator"]).json()
    doc = json.loads(ss["content_json"])
    assert doc["epoch_id"] == cid and ss["state"] == "proposed"
    assert doc["elevation_rad"] == pytest.approx(math.radians(40.0), abs=1e-15)
    assert doc["temperature_c"] == 7.5
    assert doc["ids"] == IDS
    # Commanded: the table's positions (A2 clipped as it says); A3 left where it is.
    np.testing.assert_allclose(doc["positions_m"], [0.25e-3, -0.5e-3, 1.5e-3, 0.0], atol=1e-15)
    np.testing.assert_allclose(doc["strokes_m"], [0.25e-3, -0.5e-3, 1.5e-3, 0.0], atol=1e-15)
    assert doc["enabled"] == [True, True, True, False]
    assert doc["limits"] == {
        "travel_min_m": -15e-3,
        "travel_max_m": 15e-3,
        "max_step_m": 2e-3,
        "max_neighbour_difference_m": 3e-3,
        "stale_tolerance_m": 2e-5,
    }
    assert doc["predicted_residual_m"] == pytest.approx(31e-6, rel=1e-12)
    life = datetime.fromisoformat(doc["expires_utc"]) - datetime.fromisoformat(doc["created_utc"])
    assert life.total_seconds() == 1234.0  # the settings' expiry
    # Then the hand-off as for a posted set.
    assert c.post(f"/stroke-sets/{sha}/dry-run", headers=auth["operator"]).json()["passed"]
    body = {"elevation_deg": 40.5}
    r = c.post(f"/stroke-sets/{sha}/apply", json=body, headers=auth["operator"])
    assert r.json() == {"applied": True}
    assert c.post(f"/stroke-sets/{sha}/verify", headers=auth["operator"]).json()["verified"]
    np.testing.assert_allclose(ctl.indicated_m()[:3], [0.25e-3, -0.5e-3, 1.5e-3], atol=1e-12)
    # A second set from the same measurement, after the surface moved: refused, the
    # move named, rather than moving the surface again.
    r = c.post(route, headers=auth["engineer"])
    assert r.status_code == 409 and f"epoch {cid[:12]} was taken at" in r.json()["detail"]
    assert f"records strokes-applied {sha[:12]}" in r.json()["detail"]


def _now_utc():
    return datetime.now(UTC).isoformat(timespec="microseconds").replace("+00:00", "Z")


def test_a_set_measured_on_a_corrected_surface_adds_to_it_and_not_after_a_rollback(
    service, tmp_path, monkeypatch
):
    # The surface corrected by S1, measured there (E2), then rolled back to zero. E2's
    # table is solved from zero: its strokes are moves from S1, its positions right
    # only for a surface that was at zero.
    monkeypatch.setattr("dishsurf.service.proposal.CLOCK_SKEW_S", 0.0)  # no wait in a test
    c, auth, ctl, a, log = service
    op, eng = auth["operator"], auth["engineer"]
    first = _archive_one(a, log, tmp_path, _measure(), name="e1")
    sha1 = c.post(f"/measurements/{first}/stroke-set", headers=eng).json()["sha256"]
    assert c.post(f"/stroke-sets/{sha1}/dry-run", headers=op).json()["passed"]
    c.post(f"/stroke-sets/{sha1}/apply", json={"elevation_deg": 40.0}, headers=op)
    assert c.post(f"/stroke-sets/{sha1}/verify", headers=op).json()["verified"]
    s1 = np.array([0.25e-3, -0.5e-3, 1.5e-3, 0.0])
    np.testing.assert_allclose(ctl.indicated_m(), s1, atol=1e-12)
    after = _now_utc()
    second = _archive_one(a, log, tmp_path, _measure(), name="e2", time_utc=after)
    route = f"/measurements/{second}/stroke-set"
    # Proposed from S1: S1 plus the table's strokes; A2 stays at the 1.5 mm it was
    # clipped to (the travel's end), A3 (undetermined) where it is.
    right = np.array([0.5e-3, -1.0e-3, 1.5e-3, 0.0])
    r = c.post(route, headers=eng)
    assert r.status_code == 200, r.text
    doc = json.loads(c.get(f"/stroke-sets/{r.json()['sha256']}", headers=op).json()["content_json"])
    np.testing.assert_allclose(doc["positions_m"], right, atol=1e-15)
    np.testing.assert_allclose(doc["strokes_m"], right - s1, atol=1e-15)
    # The surface moved at the controller, not through the service: stale.
    ctl.command(np.zeros(4))
    sha_moved = c.post(route, headers=eng).json()["sha256"]
    dry = c.post(f"/stroke-sets/{sha_moved}/dry-run", headers=op).json()
    assert not dry["passed"] and {v["kind"] for v in dry["violations"]} == {"stale"}
    ctl.command(s1)  # and back
    sha2 = r.json()["sha256"]
    assert c.post(f"/stroke-sets/{sha2}/dry-run", headers=op).json()["passed"]
    c.post(f"/stroke-sets/{sha2}/apply", json={"elevation_deg": 40.0}, headers=op)
    assert c.post(f"/stroke-sets/{sha2}/verify", headers=op).json()["verified"]
    np.testing.assert_allclose(ctl.indicated_m(), right, atol=1e-12)
    # The lock is the operator's: the engineer's rollback is refused (409, no traceback).
    r = c.post("/rollback", json={"to": "zero"}, headers=eng)
    assert r.status_code == 409 and "the control lock is held by" in r.json()["detail"]
    assert c.delete("/control/lock", headers=op).json()["released"]
    # Rolled back to zero: the stale check would pass a set from zero; the move since
    # E2 refuses any.
    r = c.post("/rollback", json={"to": "zero"}, headers=eng)
    assert r.status_code == 200, r.text
    r = c.post(route, headers=eng)
    assert r.status_code == 409, r.text
    detail = r.json()["detail"]
    assert f"epoch {second[:12]} was taken at {after}" in detail
    assert "records strokes-rolled-back" in detail
    np.testing.assert_allclose(ctl.indicated_m(), 0.0, atol=1e-12)  # nothing moved
    # Measured after the rollback: from zero, the table's own positions.
    third = _archive_one(a, log, tmp_path, _measure(), name="e3", time_utc=_now_utc())
    r = c.post(f"/measurements/{third}/stroke-set", headers=eng)
    assert r.status_code == 200, r.text
    doc = json.loads(c.get(f"/stroke-sets/{r.json()['sha256']}", headers=op).json()["content_json"])
    np.testing.assert_allclose(doc["positions_m"], s1, atol=1e-15)


def test_the_surface_after_a_rollback_to_a_verified_set_is_that_set(archive):
    a, log = archive
    ctl = SimulatedController(IDS)
    h = Handoff(a, log, ctl, limits=LIMITS, neighbours=[[0, 1]])
    el = math.radians(40.0)
    shas = []
    for strokes in ([0.2e-3, 0.1e-3, 0.0, 0.0], [0.1e-3, 0.1e-3, 0.1e-3, 0.0]):
        ss = StrokeSet.make(
            epoch_id="e" * 64,
            elevation_rad=el,
            from_positions_m=ctl.indicated_m(),
            strokes_m=strokes,
            ids=IDS,
            limits=LIMITS,
        )
        shas.append(h.propose(ss, actor="t"))
        assert h.dry_run(shas[-1], actor="t").passed
        h.apply(shas[-1], actor="t", elevation_rad=el)
        assert h.verify(shas[-1], actor="t") == []
    np.testing.assert_allclose(
        surface_at(a.engine, _now_utc(), IDS, skew_s=0.0), [0.3e-3, 0.2e-3, 0.1e-3, 0.0]
    )
    assert h.rollback(actor="t") == shas[0]
    np.testing.assert_allclose(
        surface_at(a.engine, _now_utc(), IDS, skew_s=0.0), [0.2e-3, 0.1e-3, 0.0, 0.0]
    )
    assert surface_at(a.engine, "2026-01-01T00:00:00Z", IDS).tolist() == [0.0] * 4


def test_a_surface_applied_but_not_verified_before_the_epoch_is_not_known(
    service, tmp_path, monkeypatch
):
    monkeypatch.setattr("dishsurf.service.proposal.CLOCK_SKEW_S", 0.0)
    c, auth, _, a, log = service
    op, eng = auth["operator"], auth["engineer"]
    first = _archive_one(a, log, tmp_path, _measure(), name="e1")
    sha1 = c.post(f"/measurements/{first}/stroke-set", headers=eng).json()["sha256"]
    assert c.post(f"/stroke-sets/{sha1}/dry-run", headers=op).json()["passed"]
    c.post(f"/stroke-sets/{sha1}/apply", json={"elevation_deg": 40.0}, headers=op)
    second = _archive_one(a, log, tmp_path, _measure(), name="e2", time_utc=_now_utc())
    r = c.post(f"/measurements/{second}/stroke-set", headers=eng)
    assert r.status_code == 409, r.text
    assert f"stroke set {sha1[:12]}, applied at" in r.json()["detail"]
    assert "was not verified" in r.json()["detail"]
    # Verified after the epoch: still not known to have stood there when it was taken.
    assert c.post(f"/stroke-sets/{sha1}/verify", headers=op).json()["verified"]
    r = c.post(f"/measurements/{second}/stroke-set", headers=eng)
    assert r.status_code == 409 and "was not verified" in r.json()["detail"]


def test_a_move_within_the_clock_skew_before_the_epoch_counts(archive):
    a, log = archive
    with a.engine.begin() as conn:
        seq = log.append(conn, actor="t", action="strokes-applied", subject="ab" * 32)
    moved = log.entries()[-1]["time_utc"]
    t = datetime.fromisoformat(moved.replace("Z", "+00:00"))

    def at(dt_s):
        return (t + timedelta(seconds=dt_s)).isoformat().replace("+00:00", "Z")

    assert move_since(a.engine, at(CLOCK_SKEW_S - 1.0))["seq"] == seq
    assert move_since(a.engine, at(CLOCK_SKEW_S + 1.0)) is None
    assert move_since(a.engine, at(1.0), skew_s=0.5) is None
    with a.engine.begin() as conn:  # not a move: no refusal
        log.append(conn, actor="t", action="strokes-proposed", subject="cd" * 32)
    assert move_since(a.engine, at(CLOCK_SKEW_S + 1.0)) is None


def test_a_measurement_that_makes_no_set_for_the_controller_is_refused(service, tmp_path):
    c, auth, _, a, log = service
    assert (
        c.post(f"/measurements/{'0' * 64}/stroke-set", headers=auth["engineer"]).status_code == 404
    )
    short = _archive_one(a, log, tmp_path, _measure(table_ids=IDS[:3]), name="e1")
    r = c.post(f"/measurements/{short}/stroke-set", headers=auth["engineer"])
    assert r.status_code == 409 and "has no A3" in r.json()["detail"]
    named = {"path": "/data/now.csv", "sha256": "0" * 64}
    other = _archive_one(a, log, tmp_path, _measure(actuators_now=named), name="e2")
    r = c.post(f"/measurements/{other}/stroke-set", headers=auth["engineer"])
    assert r.status_code == 409 and "/data/now.csv" in r.json()["detail"]
    # Solved from A0 at 0.1 mm (not named in the provenance): its position is not its stroke.
    moved = _archive_one(
        a, log, tmp_path, _measure(positions_mm=POSITION_MM | {"A0": 0.35}), name="e3"
    )
    r = c.post(f"/measurements/{moved}/stroke-set", headers=auth["engineer"])
    assert (
        r.status_code == 409
        and "actuator A0: position differs from its stroke" in r.json()["detail"]
    )
    with a.engine.connect() as conn:  # nothing proposed
        assert conn.execute(sa.select(sa.func.count()).select_from(stroke_sets)).scalar() == 0


def _folder(tmp_path, table_ids=IDS, positions_mm=POSITION_MM, **more):
    folder = tmp_path / "m"
    folder.mkdir()
    (folder / "summary.json").write_text(json.dumps({"provenance": {"actuators_now": None}}))
    (folder / "actuators.csv").write_text(_table_text(table_ids, positions_mm, **more))
    return folder


def _propose(folder):
    epoch = {"content_id": "e" * 64, "time_utc": "2026-01-01T00:00:00Z", "elevation_deg": 40.0}
    return stroke_set_from_measurement(
        folder, epoch, ids=IDS, limits=LIMITS, expiry_s=60.0, engine=None
    )


def test_an_infinite_position_is_refused_on_its_line_of_the_file(tmp_path):
    # Line 1 the comment, 2 the column names, 3 A0, 4 A1: the line an editor shows.
    folder = _folder(tmp_path, positions_mm=POSITION_MM | {"A1": float("inf")})
    with pytest.raises(InputError, match=r"actuators.csv line 4: 'inf' is infinite"):
        _propose(folder)


def test_a_table_naming_actuators_the_controller_does_not_have_is_refused(tmp_path):
    folder = _folder(
        tmp_path,
        table_ids=[*IDS, "B9"],
        positions_mm=POSITION_MM | {"B9": 0.1},
        strokes_mm=STROKE_MM | {"B9": 0.1},
        flags=FLAGS | {"B9": ""},
    )
    with pytest.raises(InputError, match="names B9, which the controller does not have"):
        _propose(folder)
