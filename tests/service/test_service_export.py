"""Parquet export of the archive's time series: round trip through pyarrow, units in names."""

from datetime import UTC, datetime

import numpy as np
import pyarrow.parquet as pq
import pytest

from dishsurf.errors import InputError
from dishsurf.service.export import export_series, parse_utc
from service.archive_ops_support import archive_epochs
from service.service_support import BACKENDS

ELEVATIONS = [20.0, 35.0, 50.0, 65.0, 80.0]


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_rms_series_round_trips_with_its_times_and_units(archive, tmp_path):
    a, log = archive
    ids = archive_epochs(a, log, tmp_path, ELEVATIONS)
    n = export_series(a, "rms", tmp_path / "rms.parquet")
    table = pq.read_table(tmp_path / "rms.parquet")
    assert n == table.num_rows == len(ELEVATIONS)  # the reference has no measurement
    assert table.schema.metadata[b"what"] == b"rms"
    cols = table.to_pydict()
    assert cols["epoch_id"] == ids[1:]
    assert cols["time_utc"][0] == datetime(2026, 1, 1, 0, 1, tzinfo=UTC)
    np.testing.assert_allclose(cols["elevation_deg"], ELEVATIONS, atol=0)
    # The stub's truth: 0.01 mm per degree.
    np.testing.assert_allclose(
        cols["rms_normal_targets_mm"], np.multiply(ELEVATIONS, 0.01), atol=1e-12
    )
    assert cols["n_targets_used"] == [int(e) for e in ELEVATIONS]
    assert cols["residual_half_path_rms_mm"] == [None] * 5  # not in the stub's summary


def test_since_until_pointing_feed_and_cameras(archive, tmp_path):
    a, log = archive
    archive_epochs(a, log, tmp_path, ELEVATIONS)
    since, until = parse_utc("2026-01-01T00:02:00Z"), parse_utc("2026-01-01T00:04:00")
    export_series(a, "pointing", tmp_path / "p.parquet", since=since, until=until)
    p = pq.read_table(tmp_path / "p.parquet").to_pydict()
    np.testing.assert_allclose(p["pointing_el_arcsec"], [-70.0, -100.0], atol=1e-12)  # arcsec
    export_series(a, "feed", tmp_path / "f.parquet")
    f = pq.read_table(tmp_path / "f.parquet").to_pydict()
    np.testing.assert_allclose(f["feed_correction_z_mm"], np.multiply(ELEVATIONS, 0.1), atol=1e-12)
    assert f["feed_correction_x_sigma_mm"] == [None] * 5
    export_series(a, "cameras", tmp_path / "c.parquet")
    c = pq.read_table(tmp_path / "c.parquet").to_pydict()
    assert len(c["camera"]) == 10
    failed = [
        el for el, cam, ok in zip(c["elevation_deg"], c["camera"], c["ok"], strict=True) if not ok
    ]
    assert failed == [65.0, 80.0] and set(c["camera"]) == {"C1", "C2"}


def test_an_unknown_series_or_time_is_refused(archive, tmp_path):
    a, _ = archive
    with pytest.raises(InputError, match="expected one of rms"):
        export_series(a, "wind", tmp_path / "w.parquet")
    with pytest.raises(InputError, match="ISO 8601"):
        parse_utc("yesterday")
    assert not (tmp_path / "w.parquet").exists()
