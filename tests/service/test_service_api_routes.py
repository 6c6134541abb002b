"""The API's read routes: Prometheus metrics, time series, paged epochs, health."""

import csv
import io
import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa

from dishsurf.actuators.corrections import CSV_COLUMNS
from dishsurf.service.api import create_app
from dishsurf.service.archive import alarms, utc_now
from dishsurf.service.ingest import Inbox, Worker
from dishsurf.service.settings import Settings
from dishsurf.service.tokens import Tokens, new_token
from service.archive_ops_support import archive_epochs, drop_epochs, stub_measure
from service.service_support import drop, fake_epoch

ELEVATIONS = [20.0, 35.0, 50.0, 65.0, 80.0]


@pytest.fixture
def client(archive):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # starlette's import-time warning (test_service_api)
        from fastapi.testclient import TestClient

    a, log = archive
    tid, token, digest = new_token()
    app = create_app(
        Settings.for_root(a.root, rate_per_minute=10**6),
        a,
        log,
        tokens=Tokens({tid: ("viewer", digest)}),
    )
    return TestClient(app), {"Authorization": f"Bearer {token}"}, a, log


def _samples(text):
    """``{name{labels}: value}`` of the exposition's sample lines; every line checked."""
    out = {}
    for line in text.splitlines():
        if line.startswith("# "):
            assert line.split()[1] in ("HELP", "TYPE"), line
            continue
        name, value = line.rsplit(" ", 1)
        out[name] = float(value)
    return out


def _pages(c, route, auth, limit, key):
    """Every page of a paged route: the items and the number of pages."""
    items, cursor, pages = [], None, 0
    while pages < 20:
        params = {"limit": limit} | ({"cursor": cursor} if cursor else {})
        page = c.get(route, params=params, headers=auth).json()
        items += page[key]
        pages += 1
        cursor = page["next_cursor"]
        if cursor is None:
            break
    return items, pages


def test_metrics_count_what_the_archive_holds(client, tmp_path):
    c, auth, a, log = client
    assert c.get("/metrics").status_code == 401
    empty = _samples(c.get("/metrics", headers=auth).text)
    assert math.isnan(empty["dishsurf_last_archived_age_seconds"])
    archive_epochs(a, log, tmp_path, ELEVATIONS)  # a reference and 5 epochs, all archived
    drop(fake_epoch(tmp_path / "late", "2026-02-01T00:00:00Z", seed=9), tmp_path / "inbox")
    Inbox(a, log, tmp_path / "inbox").scan()  # one waiting for the worker
    with a.engine.begin() as conn:
        for kind in ("verify", "verify", "other"):
            conn.execute(sa.insert(alarms).values(time_utc=utc_now(), kind=kind, message="m"))
        conn.execute(sa.update(alarms).where(alarms.c.kind == "other").values(cleared_utc="x"))
    r = c.get("/metrics", headers=auth)
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/plain; version=0.0.4")
    m = _samples(r.text)
    assert m['dishsurf_epochs{state="archived"}'] == len(ELEVATIONS) + 1
    assert m['dishsurf_epochs{state="received"}'] == m["dishsurf_queue_length"] == 1
    assert m['dishsurf_epochs{state="rejected"}'] == 0
    assert m["dishsurf_alarms_active"] == 2
    assert m["dishsurf_audit_entries"] == len(log.entries(limit=10**6)) > 0
    # Archived a moment ago by the test's own clock: within a minute.
    assert 0.0 <= m["dishsurf_last_archived_age_seconds"] < 60.0


def test_series_pages_cover_the_window_once_with_units_in_keys(client, tmp_path):
    c, auth, a, log = client
    ids = archive_epochs(a, log, tmp_path, ELEVATIONS)
    rows, pages = _pages(c, "/series/rms", auth, 2, "rows")
    assert pages == 3
    assert [r["epoch_id"] for r in rows] == ids[1:]  # oldest first; the reference unmeasured
    # The stub's truth: 0.01 mm of RMS per degree of elevation.
    np.testing.assert_allclose(
        [r["rms_normal_targets_mm"] for r in rows], np.multiply(ELEVATIONS, 0.01), atol=1e-12
    )
    assert rows[0]["time_utc"] == "2026-01-01T00:01:00Z"
    window = {"since": "2026-01-01T00:02:00Z", "until": "2026-01-01T00:04:00Z"}
    p = c.get("/series/pointing", params=window, headers=auth).json()["rows"]
    np.testing.assert_allclose([r["pointing_el_arcsec"] for r in p], [-70.0, -100.0], atol=1e-12)
    f = c.get("/series/feed", headers=auth).json()["rows"]
    np.testing.assert_allclose(
        [r["feed_correction_z_mm"] for r in f], np.multiply(ELEVATIONS, 0.1), atol=1e-12
    )
    for bad in ({"since": "yesterday"}, {"cursor": "not-ours"}, {"limit": 0}):
        assert c.get("/series/rms", params=bad, headers=auth).status_code == 422, bad
    assert c.get("/series/wind", headers=auth).status_code == 422


def test_epoch_pages_cover_every_epoch_once_newest_first(client, tmp_path):
    c, auth, a, log = client
    inbox = Inbox(a, log, tmp_path / "inbox")
    ids = drop_epochs(inbox, tmp_path / "made", [30.0] * 7)
    inbox.scan()
    seen, pages = _pages(c, "/epochs", auth, 3, "epochs")
    assert pages == 3  # 8 epochs: 3 + 3 + 2
    assert [e["content_id"] for e in seen] == ids[::-1]  # newest first, each once
    assert c.get("/epochs", params={"limit": 1001}, headers=auth).status_code == 422
    assert c.get("/epochs", params={"cursor": "%%%"}, headers=auth).status_code == 422
    r = c.get("/epochs", params={"state": "rejected"}, headers=auth).json()
    assert r == {"epochs": [], "next_cursor": None}


def _with_actuators(reference_dir, epoch_dir, out):
    """The stub's products and an actuator table: deviation 0.01 mm per degree times
    the actuator's number, sigma 0.005 mm, stroke minus the deviation; A2 unknown."""
    notes = stub_measure(reference_dir, epoch_dir, out)
    el = json.loads((Path(epoch_dir) / "epoch.json").read_text())["elevation_deg"]
    text = io.StringIO(f"# elevation_deg={el}\n# source=stub\n")
    # By column name: the table follows CSV_COLUMNS as it grows.
    writer = csv.DictWriter(text, fieldnames=CSV_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for i in range(3):
        dev = "nan" if i == 2 else repr(0.01 * el * (i + 1))
        stroke = "nan" if i == 2 else repr(-0.01 * el * (i + 1))
        row = {"id": f"A{i}", "ring": 1, "azimuth_deg": 120.0 * i, "radius_m": 5.0}
        row |= {"deviation_mm": dev, "sigma_mm": 0.005, "stroke_mm": stroke}
        row |= {"stroke_sigma_mm": 0.005, "position_mm": 0.0, "flags": "" if i < 2 else "nodata"}
        writer.writerow(row)
    (out / "actuators.csv").write_text(text.getvalue())
    return notes


def test_health_is_the_latest_measurements(client, tmp_path):
    c, auth, a, log = client
    assert c.get("/cameras/health", headers=auth).status_code == 404
    assert c.get("/actuators/health", headers=auth).status_code == 404
    inbox = Inbox(a, log, tmp_path / "inbox")
    worker = Worker(a, log, measure=_with_actuators)

    def measure_all():
        inbox.scan()
        while worker.process_one() is not None:
            pass

    ids = drop_epochs(inbox, tmp_path / "made", [80.0, 20.0], start_minute=3)
    measure_all()
    # Measured last but acquired first (00:01): the latest is still 00:04's, at 20 deg.
    drop_epochs(inbox, tmp_path / "made2", [40.0], start_minute=1, reference=False)
    measure_all()
    cams = c.get("/cameras/health", headers=auth).json()
    assert cams["epoch_id"] == ids[2] and cams["time_utc"] == "2026-01-01T00:04:00Z"
    # 20 deg: camera C2 works (it fails only above 60 deg).
    assert [(k["camera"], k["ok"]) for k in cams["cameras"]] == [("C1", True), ("C2", True)]
    acts = c.get("/actuators/health", headers=auth).json()
    assert acts["epoch_id"] == ids[2]
    got = {r["id"]: r for r in acts["actuators"]}
    np.testing.assert_allclose([got["A0"]["deviation_mm"], got["A1"]["deviation_mm"]], [0.2, 0.4])
    np.testing.assert_allclose(got["A1"]["stroke_mm"], -0.4)
    assert got["A0"]["sigma_mm"] == 0.005
    assert got["A2"]["deviation_mm"] is None and got["A2"]["flags"] == "nodata"
    assert acts["malformed"] == []


def _malformed_actuators(reference_dir, epoch_dir, out):
    """The stub's products and an actuator table with a good row (A0), an empty
    position cell (A1), a short row (A2), a text deviation (A3) and a good row (A4)."""
    notes = stub_measure(reference_dir, epoch_dir, out)
    text = io.StringIO()
    text.write("# source=stub\n")  # written: StringIO's initial text is overwritten
    writer = csv.DictWriter(text, fieldnames=CSV_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for i in range(5):
        row = {k: 0.0 for k in CSV_COLUMNS} | {"id": f"A{i}", "flags": ""}
        row |= {"deviation_mm": 0.1 * (i + 1), "position_mm": "" if i == 1 else 0.5}
        row |= {"deviation_mm": "high"} if i == 3 else {}
        line = io.StringIO()
        csv.DictWriter(line, fieldnames=CSV_COLUMNS, lineterminator="\n").writerow(row)
        text.write(line.getvalue() if i != 2 else "A2,1\n")
    (out / "actuators.csv").write_text(text.getvalue())
    return notes


def test_a_malformed_actuator_table_names_its_bad_rows_not_500(client, tmp_path):
    c, auth, a, log = client
    inbox = Inbox(a, log, tmp_path / "inbox")
    worker = Worker(a, log, measure=_malformed_actuators)
    drop_epochs(inbox, tmp_path / "made", [40.0])
    inbox.scan()
    while worker.process_one() is not None:
        pass
    r = c.get("/actuators/health", headers=auth)
    assert r.status_code == 200, r.text
    acts = r.json()
    assert [x["id"] for x in acts["actuators"]] == ["A0", "A4"]
    np.testing.assert_allclose([x["deviation_mm"] for x in acts["actuators"]], [0.1, 0.5])
    bad = {m["id"]: m for m in acts["malformed"]}
    assert sorted(bad) == ["A1", "A2", "A3"]
    # Lines of the file: the comment is line 1, the header 2, A0 3.
    assert [bad[k]["line"] for k in ("A1", "A2", "A3")] == [4, 5, 6]
    assert "position_mm" in bad["A1"]["reason"] and "fewer cells" in bad["A2"]["reason"]
    assert "deviation_mm 'high'" in bad["A3"]["reason"]
    # A table without a column health reports: 409 in one line, not 500.
    row = a.engine.connect().execute(sa.text("select product_folder from measurements")).one()
    path = a.root / row[0] / "actuators.csv"
    path.write_text("id,deviation_mm\nA0,0.1\n")
    r = c.get("/actuators/health", headers=auth)
    assert r.status_code == 409 and "no column sigma_mm" in r.json()["detail"]
    assert "\n" not in r.json()["detail"]
