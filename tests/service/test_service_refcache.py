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
    tel = load_telescope(json.loads((d / "ref" / "epoch.json").read_text())["telescope"])
    n = len(tel.cameras_mounted)
    # The worker's measurement: the reference and the epoch centroided per camera, kept.
    Measurer(cache_folder=tmp_path / "cache")(d / "ref", d / "e2", tmp_path / "p2")
    assert len(centroid_calls) == 2 * n and len(list((tmp_path / "cache").iterdir())) == n
    assert 0.1 < read_measurement(tmp_path / "p2").summary["rms_normal_targets_mm"] < 1.0
    # The next epoch, by a restarted worker (a new cache object on the same folder):
    # the epoch alone is centroided, and its readings are those without any cache.
    ref, e3 = read_epoch(d / "ref", telescope=tel), read_epoch(d / "e3", telescope=tel)
    cache = ReferenceCache(ref.meta["content_id"], geometry_digest(tel), folder=tmp_path / "cache")
    kept = target_displacements(tel, ref, e3, reference_readings=cache)
    assert len(centroid_calls) == 3 * n and (cache.hits, cache.misses) == (n, 0)
    _same(kept, target_displacements(tel, ref, e3))  # 2 n more calls
    # Other settings (no search: the designed images) are not served the kept ones.
    seen = []

    def spy(camera, settings, compute):
        seen.append((camera, settings))
        return cache(camera, settings, compute)

    kw = {"pose_uncertainty_deg": 0.0, "centre_uncertainty_m": 0.0}
    target_displacements(tel, ref, e3, reference_readings=spy, **kw)
    assert (cache.hits, cache.misses) == (n, n) and len(centroid_calls) == 7 * n
    # Nor is another reference (a re-made one, another content id) under those settings.
    other = ReferenceCache("0" * 64, geometry_digest(tel), folder=tmp_path / "cache")
    camera, settings = seen[0]
    other(camera, settings, lambda: cache(camera, settings, None))
    assert (other.hits, other.misses) == (0, 1)
