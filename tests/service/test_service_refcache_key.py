"""The reference-centroid cache misses when the targets' or references' diameters change."""

import dataclasses as dc
import json

from dishsurf.io.epoch import geometry_digest, read_epoch
from dishsurf.photogrammetry.epoch import target_displacements
from dishsurf.service.refcache import ReferenceCache
from dishsurf.telescope import load_telescope


def test_other_target_or_reference_diameters_miss_the_key(service_epochs, tmp_path):
    d = service_epochs
    tel = load_telescope(json.loads((d / "ref" / "epoch.json").read_text())["telescope"])
    # 50 mm targets instead of 40 mm; 15 mm reference targets instead of 12 mm.
    bigger_targets = dc.replace(tel, targets=dc.replace(tel.targets, diameter_m=0.05))
    bigger_refs = dc.replace(
        tel, cameras=tuple(dc.replace(c, reference_diameter_m=0.015) for c in tel.cameras)
    )
    ref, e3 = read_epoch(d / "ref", telescope=tel), read_epoch(d / "e3", telescope=tel)
    n = len(tel.cameras_mounted)
    cid, digest = ref.meta["content_id"], geometry_digest(tel)
    cache = ReferenceCache(cid, digest, folder=tmp_path / "cache")
    target_displacements(tel, ref, e3, reference_readings=cache)
    assert (cache.hits, cache.misses) == (0, n)
    for k, other in enumerate((bigger_targets, bigger_refs), start=2):
        assert geometry_digest(other) == digest  # the digest does not see them
        target_displacements(other, ref, e3, reference_readings=cache)
        assert (cache.hits, cache.misses) == (0, k * n)  # searched again for other sizes
    target_displacements(tel, ref, e3, reference_readings=cache)
    assert (cache.hits, cache.misses) == (n, 3 * n)  # the first telescope's still kept
