"""read_epoch_meta: epoch.json alone, for finding the telescope before reading frames."""

import numpy as np
import pytest

from dishsurf.errors import InputError
from dishsurf.io.epoch import read_epoch, read_epoch_meta, write_epoch


def test_meta_is_read_without_opening_the_frames(tmp_path):
    frames = {"C1": np.zeros((2, 8, 10), dtype=np.uint16)}
    write_epoch(tmp_path, telescope_name="demo", meta={"elevation_deg": 30.0}, frames=frames)
    (tmp_path / "C1.tif").write_bytes(b"not a tiff")  # a broken frame file
    meta = read_epoch_meta(tmp_path)
    assert meta["telescope"] == "demo" and meta["elevation_deg"] == 30.0
    assert [c["id"] for c in meta["cameras"]] == ["C1"]
    assert "C1" in read_epoch(tmp_path).failed  # reading the frames does fail


def test_a_missing_or_foreign_epoch_json_is_refused(tmp_path):
    with pytest.raises(InputError, match=r"no epoch\.json"):
        read_epoch_meta(tmp_path)
    (tmp_path / "epoch.json").write_text('{"format": "other/1"}')
    with pytest.raises(InputError, match="format"):
        read_epoch_meta(tmp_path)
