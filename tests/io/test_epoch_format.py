"""Epoch format /2: manifest, checksums, content id, geometry digest; pairs of epochs."""

import json
import warnings
from dataclasses import replace

import numpy as np
import pytest

from dishsurf.errors import DishsurfWarning, InputError
from dishsurf.io.epoch import (
    EPOCH_FORMAT,
    EPOCH_JSON,
    content_id,
    geometry_digest,
    read_epoch,
    write_epoch,
)
from dishsurf.photogrammetry.epoch import check_pair
from dishsurf.telescope import load_telescope


@pytest.fixture(scope="module")
def tel():
    return load_telescope("generic-small")


def _frames(tel, value=0):
    return {mc.id: np.full((1, 768, 1024), value, dtype=np.uint16) for mc in tel.cameras_mounted}


def _write(path, tel, *, reference=False, time_utc="2026-01-01T00:00:00Z", value=0):
    write_epoch(
        path,
        telescope_name=tel.name,
        meta={"elevation_deg": 40.0, "reference": reference, "time_utc": time_utc},
        frames=_frames(tel, value),
        geometry_digest=geometry_digest(tel),
    )
    return read_epoch(path, telescope=tel)


def test_manifest_lists_every_file_with_its_hash(tmp_path, tel):
    ep = _write(tmp_path / "e", tel)
    doc = json.loads((tmp_path / "e" / EPOCH_JSON).read_text())
    assert doc["format"] == EPOCH_FORMAT == "dishsurf-epoch/2"
    names = {p.name for p in (tmp_path / "e").iterdir()} - {EPOCH_JSON}
    assert set(doc["files"]) == names
    assert all(len(v["sha256"]) == 64 for v in doc["files"].values())
    assert ep.content_id == doc["content_id"] == content_id(doc)
    assert doc["geometry_digest"] == geometry_digest(tel)


def test_altered_byte_is_found_by_verify_and_fails_that_camera(tmp_path, tel):
    _write(tmp_path / "e", tel)
    cam = tel.cameras_mounted[0].id
    path = tmp_path / "e" / f"{cam}.tif"
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    path.write_bytes(bytes(data))
    assert not read_epoch(tmp_path / "e", telescope=tel).failed  # sizes agree
    ep = read_epoch(tmp_path / "e", telescope=tel, verify=True)
    assert set(ep.failed) == {cam}
    assert "does not match its SHA-256" in ep.failed[cam]


def test_edited_manifest_is_refused(tmp_path, tel):
    _write(tmp_path / "e", tel)
    path = tmp_path / "e" / EPOCH_JSON
    doc = json.loads(path.read_text())
    doc["elevation_deg"] = 60.0
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="content_id does not match the manifest"):
        read_epoch(tmp_path / "e")


def test_integer_camera_id_is_one_line(tmp_path, tel):
    _write(tmp_path / "e", tel)
    path = tmp_path / "e" / EPOCH_JSON
    doc = json.loads(path.read_text())
    doc["cameras"][0]["id"] = 7
    doc["content_id"] = content_id(doc)
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"cameras\[0\]\.id = 7, expected a camera id string"):
        read_epoch(tmp_path / "e", telescope=tel)


def test_geometry_digest_ignores_text_but_not_geometry(tmp_path):
    import tomllib
    from importlib import resources

    from dishsurf.telescope import telescope_from_dict

    text = (resources.files("dishsurf") / "data/telescopes/generic-small.toml").read_text()
    base = tomllib.loads(text)
    a = telescope_from_dict(base)
    b = telescope_from_dict(tomllib.loads(text.replace("\n", "\n\n")))
    assert geometry_digest(a) == geometry_digest(b)
    moved = tomllib.loads(text)
    cam = moved["cameras"][0]
    cam["centre_m"] = [v + 0.01 for v in cam["centre_m"]]  # 10 mm
    c = telescope_from_dict(moved)
    assert geometry_digest(c) != geometry_digest(a)
    _write(tmp_path / "e", a)
    with pytest.raises(InputError, match=r"another camera and target geometry.*--accept-geometry"):
        read_epoch(tmp_path / "e", telescope=c)
    assert read_epoch(tmp_path / "e", telescope=c, accept_geometry=True).content_id


def test_format_1_is_read_with_a_warning(tmp_path, tel):
    _write(tmp_path / "e", tel)
    path = tmp_path / "e" / EPOCH_JSON
    doc = json.loads(path.read_text())
    for key in ("files", "content_id", "geometry_digest"):
        doc.pop(key)
    doc["format"] = "dishsurf-epoch/1"
    path.write_text(json.dumps(doc))
    with pytest.warns(DishsurfWarning, match="format dishsurf-epoch/1, read without checksums"):
        ep = read_epoch(tmp_path / "e", telescope=tel)
    assert not ep.failed and ep.content_id is None


def test_pair_same_swapped_and_older(tmp_path, tel):
    ref = _write(tmp_path / "ref", tel, reference=True)
    ep = _write(tmp_path / "e1", tel, time_utc="2026-01-02T00:00:00Z", value=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_pair(tel, ref, ep)
    with pytest.raises(InputError, match="are the same epoch"):
        check_pair(tel, ref, ref)
    copy = read_epoch(tmp_path / "ref", telescope=tel)
    with pytest.raises(InputError, match="are the same epoch"):
        check_pair(tel, ref, replace(copy, path=tmp_path / "elsewhere"))
    with pytest.raises(InputError, match=r"is a reference epoch and .* is not: swapped"):
        check_pair(tel, ep, ref)
    late = _write(tmp_path / "ref2", tel, reference=True, time_utc="2026-02-01T00:00:00Z")
    with pytest.warns(DishsurfWarning, match="taken before its reference"):
        check_pair(tel, late, ep)


def test_rewriting_an_epoch_leaves_no_file_of_the_old_one(tmp_path, tel):
    frames = _frames(tel)
    write_epoch(tmp_path / "e", telescope_name=tel.name, meta={"elevation_deg": 1.0}, frames=frames)
    first = tel.cameras_mounted[0].id
    del frames[first]
    write_epoch(tmp_path / "e", telescope_name=tel.name, meta={"elevation_deg": 1.0}, frames=frames)
    assert not (tmp_path / "e" / f"{first}.tif").exists()
