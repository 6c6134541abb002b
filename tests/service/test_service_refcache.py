"""The reference epoch's centroids: measured once, the same bits from the cache, never stale."""

import json
from dataclasses import fields

import numpy as np
import pytest

import dishsurf.photogrammetry.epoch as epoch_module
from dishsurf.io.epoch import geometry_digest, read_epoch
from dishsurf.io.products import read_measurement
from dishsurf.photogrammetry.epoch import target_displacements
from dishsurf.service.ingest import Measurer
from dishsurf.service.refcache import ReferenceCache
from dishsurf.telescope import load_telescope


@pytest.fixture
def centroid_calls(monkeypatch):
    """How often the epoch's measurement centroided a set of windows."""
    calls = []
    real = epoch_module.measure_targets

    def counted(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(epoch_module, "measure_targets", counted)
    return calls


def _same(a, b):
    """Two EpochTargets' rows and cameras equal bit for bit (NaN where NaN)."""
    assert len(a.rows) == len(b.rows) and len(a.cameras) == len(b.cameras)
    for x, y in [*zip(a.rows, b.rows, strict=True), *zip(a.cameras, b.cameras, strict=True)]:
        for f in fields(x):
            u, v = getattr(x, f.name), getattr(y, f.name)
            if isinstance(u, str | bool) or f.name in ("flags", "unmatched"):
                assert u == v, f.name
            else:
                np.testing.assert_array_equal(np.asarray(u, float), np.asarray(v, float))


def test_the_second_epoch_reuses_the_references_centroids_bit_for_bit(
    service_epochs, tmp_path, centroid_calls
):
    d = service_epochs
    measurer = Measurer(cache_folder=tmp_path / "cache")
    measurer(d / "ref", d / "e2", tmp_path / "p2")
    first = len(centroid_calls)
    measurer(d / "ref", d / "e3", tmp_path / "p3")
    second = len(centroid_calls) - first
    # The first epoch centroids the reference and itself per camera, the second itself only.
    assert first == 2 * second and second > 0
    # A restarted worker's cache (a new object) finds the file: no camera measured, and
    # the readings are those measured without any cache, bit for bit.
    tel = load_telescope(json.loads((d / "ref" / "epoch.json").read_text())["telescope"])
    ref, e3 = read_epoch(d / "ref", telescope=tel), read_epoch(d / "e3", telescope=tel)
    cache = ReferenceCache(ref.meta["content_id"], geometry_digest(tel), folder=tmp_path / "cache")
    _same(
        target_displacements(tel, ref, e3, reference_readings=cache),
        target_displacements(tel, ref, e3),
    )
    assert (cache.hits, cache.misses) == (len(tel.cameras_mounted), 0)
    s3 = read_measurement(tmp_path / "p3").summary
    assert 0.1 < s3["rms_normal_targets_mm"] < 1.0  # the 0.5 mm RMS simulated


def test_other_settings_or_another_reference_miss_the_cache(service_epochs, tmp_path):
    d = service_epochs
    tel = load_telescope(json.loads((d / "ref" / "epoch.json").read_text())["telescope"])
    ref, e2 = read_epoch(d / "ref", telescope=tel), read_epoch(d / "e2", telescope=tel)
    cache = ReferenceCache(ref.meta["content_id"], geometry_digest(tel), folder=tmp_path / "c")
    n = len(tel.cameras_mounted)
    target_displacements(tel, ref, e2, reference_readings=cache)
    assert (cache.hits, cache.misses) == (0, n)
    # No search (the designed images): other settings, so measured again, not reused.
    kw = {"pose_uncertainty_deg": 0.0, "centre_uncertainty_m": 0.0}
    got = target_displacements(tel, ref, e2, reference_readings=cache, **kw)
    assert (cache.hits, cache.misses) == (0, 2 * n)
    _same(got, target_displacements(tel, ref, e2, **kw))
    # The same files under another reference id (a re-made reference) miss too.
    other = ReferenceCache("0" * 64, geometry_digest(tel), folder=tmp_path / "c")
    target_displacements(tel, ref, e2, reference_readings=other)
    assert (other.hits, other.misses) == (0, n)
