"""Helpers of the service's tests: tiny fake epochs, re-timed epochs, inbox drops, backends."""

import json
import shutil
from pathlib import Path

import numpy as np

from dishsurf.io.epoch import EPOCH_JSON, content_id, write_epoch

KEY = b"0123456789abcdef0123456789abcdef"

#: The archive's databases a test parametrises ``backend`` over (service_fixtures).
BACKENDS = ("sqlite", "postgresql")


def fake_epoch(folder, time_utc, *, reference=False, telescope="demo", seed=0):
    """A small ``dishsurf-epoch/2`` folder (one camera, random frames) at ``time_utc``."""
    rng = np.random.default_rng(seed)
    frames = {"C1": rng.integers(0, 4000, size=(2, 8, 8), dtype=np.uint16)}
    meta = {"time_utc": time_utc, "reference": reference, "elevation_deg": 45.0}
    write_epoch(folder, telescope_name=telescope, meta=meta, frames=frames)
    return Path(folder)


def retime(folder, time_utc, **changes):
    """Rewrite an epoch's ``time_utc`` (and any other field), its content id recomputed."""
    path = Path(folder) / EPOCH_JSON
    doc = json.loads(path.read_text())
    doc.update(time_utc=time_utc, **changes)
    doc["content_id"] = content_id(doc)
    path.write_text(json.dumps(doc, indent=1))
    return doc["content_id"]


def drop(source, inbox, name=None):
    """Drop an epoch into the inbox as a camera system would: frames first, manifest last."""
    dest = Path(inbox) / (name or Path(source).name)
    dest.mkdir(parents=True)
    for p in sorted(Path(source).iterdir()):
        if p.name != EPOCH_JSON:
            shutil.copyfile(p, dest / p.name)
    shutil.copyfile(Path(source) / EPOCH_JSON, dest / EPOCH_JSON)
    return dest
