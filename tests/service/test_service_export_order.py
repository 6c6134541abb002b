"""The export's rows are in order of the parsed acquisition time, not of its text."""

from datetime import UTC, datetime

from dishsurf.service.export import series
from dishsurf.service.ingest import Inbox, Worker
from service.archive_ops_support import stub_measure
from service.service_support import drop, fake_epoch, retime

# Text order: C, B, A; time order: A (23:30 UTC the day before), C, B.
TIMES = {
    "A": "2026-01-01T01:30:00+02:00",
    "B": "2026-01-01T00:00:01Z",
    "C": "2026-01-01T00:00:00.500Z",
}


def test_rows_sort_by_the_parsed_time(archive, tmp_path):
    a, log = archive
    inbox = Inbox(a, log, tmp_path / "inbox")
    ref = fake_epoch(tmp_path / "ref", "x", reference=True)
    retime(ref, "2025-12-31T00:00:00Z")
    drop(ref, inbox.inbox)
    ids = {}
    for i, (name, t) in enumerate(TIMES.items(), 1):
        e = fake_epoch(tmp_path / name, "x", seed=i)
        ids[name] = retime(e, t, elevation_deg=10.0 * i)
        drop(e, inbox.inbox)
    inbox.scan()
    worker = Worker(a, log, measure=stub_measure)
    while worker.process_one() is not None:
        pass
    rows = series(a, "rms")
    assert [r["epoch_id"] for r in rows] == [ids["A"], ids["C"], ids["B"]]
    assert [r["time_utc"] for r in rows] == [
        datetime(2025, 12, 31, 23, 30, tzinfo=UTC),
        datetime(2026, 1, 1, 0, 0, 0, 500000, tzinfo=UTC),
        datetime(2026, 1, 1, 0, 0, 1, tzinfo=UTC),
    ]
    for name, el in zip(TIMES, (10.0, 20.0, 30.0), strict=True):  # the stub's truth
        (row,) = [r for r in rows if r["epoch_id"] == ids[name]]
        assert abs(row["rms_normal_targets_mm"] - 0.01 * el) < 1e-12
