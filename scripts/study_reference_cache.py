"""Study: what the reference centroid cache saves per epoch in the service's worker.

Simulates a reference and an epoch of a telescope, then times the epoch's target
readings (:func:`dishsurf.photogrammetry.epoch.target_displacements`) without the
cache and with it warm (:class:`dishsurf.service.refcache.ReferenceCache`, file in a
temporary folder, a new object per repeat as a restarted worker would have), and
checks the two readings agree bit for bit. Prints one JSON object: median seconds of
each, the reference stages' seconds, and the readings' agreement.

Usage (from the repository root)::

    .venv/bin/python scripts/study_reference_cache.py --telescope generic-small --repeats 5
"""

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from dishsurf.cli.main import main
from dishsurf.io.epoch import geometry_digest, read_epoch
from dishsurf.photogrammetry.epoch import target_displacements
from dishsurf.service.refcache import ReferenceCache
from dishsurf.telescope import load_telescope


def _readings(targets):
    return np.array([[r.dn_m, r.sigma_m, *r.offset_px] for r in targets.rows])


def run(telescope, repeats):
    """The study's figures (see the module docstring)."""
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        tel_args = ["--telescope", telescope, "--elevation-deg", "50"]
        assert main(["simulate", "epoch", *tel_args, "--reference", "--out", str(d / "ref")]) == 0
        deform = ["--seed", "2", "--deformation", "normal:rms_mm=0.5,corr_m=3"]
        ep = [*deform, "--reference-dir", str(d / "ref"), "--out", str(d / "e")]
        assert main(["simulate", "epoch", *tel_args, *ep]) == 0
        tel = load_telescope(telescope)
        ref, e = read_epoch(d / "ref", telescope=tel), read_epoch(d / "e", telescope=tel)
        key = (ref.meta["content_id"], geometry_digest(tel))
        target_displacements(tel, ref, e, reference_readings=ReferenceCache(*key, folder=d / "c"))
        plain, cached = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            a = target_displacements(tel, ref, e)
            t1 = time.perf_counter()
            b = target_displacements(
                tel, ref, e, reference_readings=ReferenceCache(*key, folder=d / "c")
            )
            t2 = time.perf_counter()
            plain.append(t1 - t0)
            cached.append(t2 - t1)
        same = np.array_equal(_readings(a), _readings(b), equal_nan=True)
        return {
            "telescope": telescope,
            "targets": len(a.rows),
            "cameras": len(tel.cameras_mounted),
            "repeats": repeats,
            "uncached_s": statistics.median(plain),
            "cached_s": statistics.median(cached),
            "reference_stages_s": {
                k: a.timings_s[k] for k in ("reference_search_s", "reference_centroids_s")
            },
            "bit_identical": bool(same),
        }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--telescope", default="generic-small")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(json.dumps(run(args.telescope, args.repeats), indent=1))
