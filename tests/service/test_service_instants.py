"""Epoch times compared as instants: one canonical UTC text per instant, whatever offset
it was written with, in the natural key, the worker's reference and retention's order."""

import pytest
import sqlalchemy as sa

from dishsurf.errors import InputError
from dishsurf.io.epoch import canonical_time_utc
from dishsurf.service.archive import epochs
from dishsurf.service.ingest import Inbox, Worker
from dishsurf.service.retention import enforce_retention
from service.service_support import BACKENDS, drop, fake_epoch

on_both = pytest.mark.parametrize("backend", BACKENDS)


@pytest.mark.parametrize(
    ("text", "canonical"),
    [
        ("2026-01-01T02:00:00+02:00", "2026-01-01T00:00:00.000000Z"),
        ("2026-01-01T00:00:00Z", "2026-01-01T00:00:00.000000Z"),
        ("2025-12-31T20:30:00.25-03:30", "2026-01-01T00:00:00.250000Z"),
        ("2026-06-01T12:00:00.123456+00:00", "2026-06-01T12:00:00.123456Z"),
    ],
)
def test_one_instant_has_one_text(text, canonical):
    assert canonical_time_utc(text) == canonical


def test_text_order_is_time_order_across_offsets():
    # As written, "...T01:30:00+02:00" (23:30 the day before) sorts after "...T00:00:00Z".
    written = ["2026-01-01T01:30:00+02:00", "2026-01-01T00:00:00Z", "2026-01-01T00:30:00+00:30"]
    assert sorted(written)[-1] == written[0]  # the oldest instant sorts last as text
    assert sorted(canonical_time_utc(t) for t in written) == [
        "2025-12-31T23:30:00.000000Z",
        "2026-01-01T00:00:00.000000Z",
        "2026-01-01T00:00:00.000000Z",
    ]


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("2026-01-01T00:00:00", "has no offset"),
        ("2026-01-01", "has no offset"),
        ("yesterday", "is not a time"),
        (None, "is not a time"),
    ],
)
def test_a_time_without_offset_or_no_time_is_refused(text, why):
    with pytest.raises(InputError, match=why) as err:
        canonical_time_utc(text)
    assert "\n" not in str(err.value) and "expected ISO 8601 with its offset" in str(err.value)


def _row(cid, t, *, reference, state="archived"):
    return {
        "content_id": cid,
        "telescope": "demo",
        "time_utc": t,
        "is_reference": reference,
        "state": state,
        "folder": f"epochs/{cid}",
        "received_utc": "2026-01-02T00:00:00Z",
        "updated_utc": "2026-01-02T00:00:00Z",
    }


@on_both
def test_the_same_instant_with_another_offset_is_refused_as_the_same_key(archive, tmp_path):
    a, log = archive
    inbox = Inbox(a, log, tmp_path / "inbox", settle_s=0.0)
    drop(fake_epoch(tmp_path / "e1", "2026-01-01T00:00:00Z"), inbox.inbox)
    drop(fake_epoch(tmp_path / "e2", "2026-01-01T02:00:00+02:00", seed=1), inbox.inbox)
    taken = sorted(inbox.scan(), key=lambda t: t.folder.name)
    assert [t.outcome for t in taken] == ["received", "refused"]
    assert "already; this one has other content" in taken[1].reason
    (row,) = a.epochs()
    assert row["time_utc"] == "2026-01-01T00:00:00.000000Z"


def test_an_epoch_time_without_offset_is_refused_at_the_inbox(archive, tmp_path):
    a, log = archive
    inbox = Inbox(a, log, tmp_path / "inbox", settle_s=0.0)
    drop(fake_epoch(tmp_path / "e1", "2026-01-01T00:00:00"), inbox.inbox)
    (taken,) = inbox.scan()
    assert taken.outcome == "refused" and "\n" not in taken.reason
    assert "epoch.json time_utc '2026-01-01T00:00:00' has no offset" in taken.reason
    assert a.epochs() == []


@on_both
def test_the_worker_takes_the_newest_reference_at_or_before_the_instant(archive):
    a, log = archive
    # R2 is an hour after R1 but its text, with +02:00, sorts after the epoch's.
    rows = [
        _row("1" * 64, "2026-01-01T00:00:00Z", reference=True),
        _row("2" * 64, "2026-01-01T03:00:00+02:00", reference=True),  # 01:00Z
        _row("3" * 64, "2026-01-01T04:00:00+02:00", reference=True),  # 02:00Z: after E
        _row("e" * 64, "2026-01-01T01:30:00Z", reference=False, state="processing"),
    ]
    with a.engine.begin() as conn:
        conn.execute(sa.insert(epochs), rows)
    e = a.epoch("e" * 64)
    assert Worker(a, log)._reference(e) == "2" * 64
    # A microsecond before, written another way: the newest now.
    with a.engine.begin() as conn:
        conn.execute(
            sa.insert(epochs).values(
                **_row("4" * 64, "2026-01-01T02:29:59.999999+01:00", reference=True)
            )
        )
    assert Worker(a, log)._reference(e) == "4" * 64


def test_retention_deletes_the_oldest_instant_first(archive):
    a, log = archive
    # As text, the +05:00 epoch (the oldest instant) sorts last.
    times = {"a" * 64: "2026-01-01T03:00:00+05:00", "b" * 64: "2026-01-01T00:00:00Z"}
    times["c" * 64] = "2026-01-01T01:00:00Z"
    with a.engine.begin() as conn:
        conn.execute(sa.insert(epochs), [_row(c, t, reference=False) for c, t in times.items()])
    for cid in times:
        folder = a.epoch_folder(cid)
        folder.mkdir()
        (folder / "C1.tif").write_bytes(b"\0" * 1000)
    done = enforce_retention(a, log, cap_bytes=2000)
    assert done.deleted == ("a" * 64,) and done.raw_bytes == 2000


def test_a_cursor_naming_no_time_is_refused_not_a_server_error(archive):
    import base64
    import json
    import warnings

    from dishsurf.service.api import create_app
    from dishsurf.service.settings import Settings
    from dishsurf.service.tokens import Tokens, new_token

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # starlette's import-time warning (test_service_api)
        from fastapi.testclient import TestClient

    a, log = archive
    tid, token, digest = new_token()
    app = create_app(Settings.for_root(a.root), a, log, tokens=Tokens({tid: ("viewer", digest)}))
    c, auth = TestClient(app), {"Authorization": f"Bearer {token}"}
    forged = base64.urlsafe_b64encode(json.dumps(["not a time", "a" * 64]).encode()).decode()
    r = c.get("/epochs", params={"cursor": forged}, headers=auth)
    assert r.status_code == 422 and "cursor is not one this API gave" in r.json()["detail"]
    other = base64.urlsafe_b64encode(json.dumps(["2026-01-01T00:00:00Z", "a"]).encode()).decode()
    assert c.get("/epochs", params={"cursor": other}, headers=auth).status_code == 200


def test_an_aware_datetime_is_stored_as_its_instant_and_a_naive_one_refused(archive):
    from datetime import UTC, datetime, timedelta, timezone

    a, _ = archive
    t = datetime(2026, 1, 1, 2, 0, tzinfo=timezone(timedelta(hours=2)))
    with a.engine.begin() as conn:
        conn.execute(sa.insert(epochs).values(**_row("a" * 64, t, reference=False)))
    assert a.epoch("a" * 64)["time_utc"] == "2026-01-01T00:00:00.000000Z"
    q = sa.select(epochs.c.content_id).where(epochs.c.time_utc == datetime(2026, 1, 1, tzinfo=UTC))
    with a.engine.connect() as conn:
        assert conn.execute(q).scalar() == "a" * 64
        with pytest.raises(sa.exc.StatementError, match="has no offset"):
            conn.execute(sa.select(epochs).where(epochs.c.time_utc == datetime(2026, 1, 1)))
