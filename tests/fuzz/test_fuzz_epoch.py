"""epoch.json under mutations of a manifest the program wrote."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from _mutate import PROFILE, assert_one_line_naming, mutated
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dishsurf.errors import DishsurfWarning, InputError
from dishsurf.io.epoch import EPOCH_JSON, content_id, geometry_digest, read_epoch, write_epoch
from dishsurf.telescope import load_telescope

TEL = load_telescope("generic-small")
# Fields a refusal of epoch.json may name instead of a line.
FIELDS = (
    "format",
    "telescope",
    "cameras",
    "content_id",
    "files",
    "exposures",
    "geometry_digest",
    "id",
    "manifest",
    "JSON object",
)


@pytest.fixture(scope="module")
def epoch_dir(tmp_path_factory):
    """A small generic-small epoch: one exposure, tiny frames in ROIs is not needed."""
    d = tmp_path_factory.mktemp("fuzz-epoch") / "e"
    frames = {
        mc.id: np.full((1, 768, 1024), 100 + k, dtype=np.uint16)
        for k, mc in enumerate(TEL.cameras_mounted)
    }
    write_epoch(
        d,
        telescope_name=TEL.name,
        meta={"elevation_deg": 45.0, "time_utc": "2026-12-01T00:00:00Z"},
        frames=frames,
        geometry_digest=geometry_digest(TEL),
    )
    return d


def _folder(tmp_path, epoch_dir, manifest):
    """A folder with links to the epoch's frames and the given manifest bytes."""
    d = tmp_path / "e"
    d.mkdir()
    for f in epoch_dir.iterdir():
        if f.name != EPOCH_JSON:
            (d / f.name).symlink_to(f)
    (d / EPOCH_JSON).write_bytes(manifest)
    return d


def _resealed(data):
    """The mutated manifest with its content id made to match again, if it is a JSON object.

    Without this nearly every mutation would stop at the content-id check; sealed
    again, the mutation reaches the checks of every field.
    """
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        return data
    if not isinstance(doc, dict):
        return data
    try:
        doc["content_id"] = content_id(doc)
    except (TypeError, ValueError):  # not canonical JSON: left to the reader to refuse
        return data
    return json.dumps(doc).encode()


def test_the_seed_reads(epoch_dir):
    ep = read_epoch(epoch_dir, telescope=TEL, verify=True)
    assert not ep.failed and len(ep.sources) == len(TEL.cameras_mounted)


@settings(PROFILE, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data(), reseal=st.booleans())
def test_mutated_manifest_is_read_or_refused_in_one_line(epoch_dir, tmp_path_factory, data, reseal):
    good = (epoch_dir / EPOCH_JSON).read_bytes()
    manifest = data.draw(mutated(good))
    if reseal:
        manifest = _resealed(manifest)
    d = _folder(tmp_path_factory.mktemp("m"), epoch_dir, manifest)
    before = (d / EPOCH_JSON).read_bytes()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DishsurfWarning)  # a /1 manifest warns
            ep = read_epoch(d, telescope=TEL)
    except InputError as exc:
        assert_one_line_naming(exc, str(d), fields=FIELDS, whole_file=("not a complete epoch",))
    else:
        # A sane result: every camera read or failed with a one-line reason.
        assert set(ep.sources) | set(ep.failed) >= {mc.id for mc in TEL.cameras_mounted}
        for reason in ep.failed.values():
            assert "\n" not in reason
        assert ep.meta["telescope"] == TEL.name
    assert (d / EPOCH_JSON).read_bytes() == before
