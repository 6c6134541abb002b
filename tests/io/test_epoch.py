"""The epoch directory: round trip, and bad files that fail one camera only."""

import json

import numpy as np
import pytest

from dishsurf.errors import InputError
from dishsurf.io.epoch import EPOCH_FORMAT, content_id, read_epoch, read_truth, write_epoch
from dishsurf.photogrammetry.frames import RoiFrames, TiffFrames
from dishsurf.telescope import load_telescope

META = {"elevation_deg": 45.0, "reference": True, "seed": 7, "temperature_c": 12.5}


def _reseal(path, doc):
    """Write an edited epoch.json with its content id made to match again."""
    doc["content_id"] = content_id(doc)
    path.write_text(json.dumps(doc))


def _write(tmp_path, n_full=3, rng=None):
    rng = np.random.default_rng(0) if rng is None else rng
    full = {f"C{i}": rng.integers(0, 65536, (3, 24, 32), dtype=np.uint16) for i in range(n_full)}
    roi = RoiFrames(
        "R0",
        np.array([[0, 0], [20, 10]]),
        rng.integers(0, 65536, (2, 3, 8, 12), dtype=np.uint16),
        32,
        24,
    )
    write_epoch(
        tmp_path,
        telescope_name="demo",
        meta={**META, "time_utc": "2026-01-01T00:00:00Z"},
        frames={**full, "R0": roi},
        truth={"shift_px": np.arange(3.0), "bad": np.nan},
        camera_meta={"C0": {"exposure_scale_dn_m2": 2.5}},
    )
    return full, roi


def test_round_trip_gives_the_same_pixels(tmp_path):
    full, roi = _write(tmp_path)
    ep = read_epoch(tmp_path)
    assert ep.failed == {}
    assert set(ep.sources) == {"C0", "C1", "C2", "R0"}
    for cam, data in full.items():
        src = ep.sources[cam]
        assert isinstance(src, TiffFrames)
        assert src.shape == (3, 24, 32)
        np.testing.assert_array_equal(src.window(0, 0, 32, 24), data)
        np.testing.assert_array_equal(src.window(5, 3, 7, 9), data[:, 3:12, 5:12])
    src = ep.sources["R0"]
    assert isinstance(src, RoiFrames) and src.shape == (3, 24, 32)
    np.testing.assert_array_equal(src.origins, roi.origins)
    np.testing.assert_array_equal(src.windows, roi.windows)
    np.testing.assert_array_equal(src.window(21, 12, 4, 5), roi.windows[1][:, 2:7, 1:5])

    m = ep.meta
    assert m["format"] == EPOCH_FORMAT and m["telescope"] == "demo"
    assert (m["exposures"], m["reference"], m["seed"], m["temperature_c"]) == (3, True, 7, 12.5)
    assert m["time_utc"] == "2026-01-01T00:00:00Z" and m["elevation_deg"] == 45.0
    assert ep.cameras["C0"]["kind"] == "full" and ep.cameras["R0"]["kind"] == "roi"
    assert ep.cameras["C0"]["exposure_scale_dn_m2"] == 2.5
    assert (ep.cameras["R0"]["width_px"], ep.cameras["R0"]["height_px"]) == (32, 24)
    assert read_truth(tmp_path) == {"shift_px": [0.0, 1.0, 2.0], "bad": None}


def test_truncated_missing_and_corrupt_files_fail_only_their_camera(tmp_path):
    _write(tmp_path, n_full=4)
    c1 = tmp_path / "C1.tif"
    c1.write_bytes(c1.read_bytes()[: c1.stat().st_size // 2])  # cut mid-pixels
    c2 = tmp_path / "C2.tif"
    c2.write_bytes(c2.read_bytes()[:40])  # cut inside the header
    (tmp_path / "C3.tif").unlink()
    r0 = tmp_path / "R0.roi.npy"
    r0.write_bytes(r0.read_bytes()[:100])
    ep = read_epoch(tmp_path)
    assert set(ep.sources) == {"C0"}
    assert set(ep.failed) == {"C1", "C2", "C3", "R0"}
    assert "truncated" in ep.failed["C1"]
    assert "C2" in ep.failed["C2"] and "truncated" in ep.failed["C2"]
    assert "no frame file C3.tif" in ep.failed["C3"]
    assert "R0.roi.npy is truncated" in ep.failed["R0"]  # the manifest knows its size
    assert all("\n" not in why for why in ep.failed.values())


def test_header_damage_is_reported_as_unreadable(tmp_path):
    _write(tmp_path, n_full=2)
    c1 = tmp_path / "C1.tif"
    data = bytearray(c1.read_bytes())
    data[:4] = b"JUNK"  # size intact, not a TIFF any more
    c1.write_bytes(bytes(data))
    ep = read_epoch(tmp_path)
    assert set(ep.failed) == {"C1"} and "cannot read" in ep.failed["C1"]
    assert set(ep.sources) == {"C0", "R0"}


def test_wrong_size_frame_fails_only_that_camera(tmp_path):
    _write(tmp_path, n_full=2)
    path = tmp_path / "epoch.json"
    doc = json.loads(path.read_text())
    doc["cameras"][1]["width_px"] = 30  # C1's file holds 32 px
    _reseal(path, doc)
    ep = read_epoch(tmp_path)
    assert set(ep.failed) == {"C1"} and "32 x 24 px" in ep.failed["C1"]
    assert set(ep.sources) == {"C0", "R0"}


def test_frames_are_checked_against_the_telescope(tmp_path):
    tel = load_telescope("generic-small")
    good = np.zeros((1, 768, 1024), dtype=np.uint16)
    frames = {mc.id: good for mc in tel.cameras_mounted}
    frames["U03C1"] = np.zeros((1, 384, 512), dtype=np.uint16)
    del frames["U05C1"]
    write_epoch(tmp_path, telescope_name=tel.name, meta={"elevation_deg": 30.0}, frames=frames)
    ep = read_epoch(tmp_path, telescope=tel)
    assert set(ep.failed) == {"U03C1", "U05C1"}
    assert "512 x 384" in ep.failed["U03C1"] and "1024 x 768" in ep.failed["U03C1"]
    assert "not in epoch.json" in ep.failed["U05C1"]
    assert len(ep.sources) == 6
    assert all(src.shape == (1, 768, 1024) for src in ep.sources.values())
    with pytest.raises(InputError, match="telescope 'generic-small', not 'qtt'"):
        read_epoch(tmp_path, telescope=load_telescope("qtt"))


def test_missing_or_malformed_epoch_json_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match=r"no epoch\.json"):
        read_epoch(tmp_path)
    (tmp_path / "epoch.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        read_epoch(tmp_path)
    (tmp_path / "epoch.json").write_text(json.dumps({"format": "other/9"}))
    with pytest.raises(InputError, match="format"):
        read_epoch(tmp_path)
    (tmp_path / "epoch.json").write_text(json.dumps({"format": EPOCH_FORMAT, "telescope": "x"}))
    with pytest.raises(InputError, match="cameras"):
        read_epoch(tmp_path)


def test_write_epoch_refuses_frames_it_cannot_store(tmp_path):
    with pytest.raises(InputError, match="uint16"):
        write_epoch(
            tmp_path,
            telescope_name="demo",
            meta={"elevation_deg": 1.0},
            frames={"C0": np.zeros((2, 4, 4))},
        )
    with pytest.raises(InputError, match="elevation_deg"):
        write_epoch(tmp_path, telescope_name="demo", meta={}, frames={})
    assert not (tmp_path / "epoch.json").exists()
