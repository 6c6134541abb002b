"""The reference epoch's centroids, measured once and kept for every later epoch.

Every epoch is measured against its telescope's reference epoch, whose targets are
searched for and centroided the same way each time: the same frames, the same
settings, the same answer. :class:`ReferenceCache` keeps each camera's answer, in
memory and as a JSON file in ``ROOT/cache/`` (through :func:`dishsurf.cache.
cached_json`, written atomically), under a key of everything it depends on:

* the reference's content id (the SHA-256 of its manifest, hence of its frames);
* the telescope's geometry digest (:func:`dishsurf.io.epoch.geometry_digest`);
* the camera and the centroid settings :func:`~dishsurf.photogrammetry.epoch.
  target_displacements` hands over (window, noise model, search reach, the targets'
  positions, the image sizes searched for, which the targets' and reference targets'
  diameters set and the geometry digest leaves out);
* a fingerprint of the source of the centroiding, the search and the epoch's
  measurement, so that a change of code misses instead of answering stale.

Stored arrays come back bit for bit: floats as JSON numbers (Python writes the
shortest text that reads back to the same double), non-finite values as text.
"""

from __future__ import annotations

import numpy as np

from dishsurf.cache import cache_key, cached_json, source_fingerprint
from dishsurf.photogrammetry.centroid import CentroidResult

__all__ = ["ReferenceCache", "decode_readings", "encode_readings"]

_KIND = "reference-centroids"


def _array_doc(a):
    a = np.asarray(a)
    flat = a.ravel().tolist()
    if a.dtype.kind == "f":
        # JSON has no NaN or infinity; their text reads back with float().
        flat = [x if np.isfinite(x) else repr(x) for x in flat]
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": flat}


def _array(doc):
    dtype = np.dtype(doc["dtype"])
    data = doc["data"]
    if dtype.kind == "f":
        data = [float(x) for x in data]
    return np.array(data, dtype=dtype).reshape(doc["shape"])


def encode_readings(readings):
    """A camera's reference readings as a JSON-ready dict.

    Parameters
    ----------
    readings : (ndarray, tuple, float, CentroidResult)
        ``(flags, unmatched, pose_error_deg, centroids)`` as the hook of
        :func:`~dishsurf.photogrammetry.epoch.target_displacements` returns them.

    Returns
    -------
    dict
    """
    flags, unmatched, pose_deg, ref = readings
    return {
        "flags": _array_doc(flags),
        "unmatched": [list(u) for u in unmatched],
        "pose_error_deg": float(pose_deg) if np.isfinite(pose_deg) else repr(float(pose_deg)),
        "centroids": {
            name: _array_doc(getattr(ref, name)) for name in CentroidResult.__dataclass_fields__
        },
    }


def decode_readings(doc):
    """The inverse of :func:`encode_readings`."""
    ref = CentroidResult(**{name: _array(a) for name, a in doc["centroids"].items()})
    unmatched = tuple(tuple(u) for u in doc["unmatched"])
    return _array(doc["flags"]), unmatched, float(doc["pose_error_deg"]), ref


def _fingerprint():
    from dishsurf.photogrammetry import centroid, epoch, find, frames

    return source_fingerprint(centroid, epoch, find, frames)


class ReferenceCache:
    """Reference readings of one reference epoch and telescope, per camera and settings.

    Pass it as ``reference_readings`` to :func:`~dishsurf.photogrammetry.epoch.
    target_displacements`.

    Parameters
    ----------
    reference_id : str
        The reference epoch's content id.
    geometry : str
        The telescope's geometry digest.
    folder : str or Path, optional
        Where the files are kept; None: in memory only.

    Attributes
    ----------
    hits, misses : int
        Cameras answered from the cache (memory or file) and computed.
    """

    def __init__(self, reference_id, geometry, *, folder=None):
        self.reference_id, self.geometry, self.folder = reference_id, geometry, folder
        self._memory = {}
        self._code = _fingerprint()
        self.hits = self.misses = 0

    def __call__(self, camera_id, settings, compute):
        """The readings of ``camera_id`` under ``settings``: kept, or ``compute()``'s."""
        inputs = {
            "reference": self.reference_id,
            "geometry": self.geometry,
            "camera": camera_id,
            "settings": settings,
            "code": self._code,
        }
        key = cache_key(_KIND, inputs)
        if key in self._memory:
            self.hits += 1
            return self._memory[key]
        computed = []

        def fresh():
            computed.append(True)
            return encode_readings(compute())

        # Without a folder there is nothing to write: cached_json only computes.
        doc = cached_json(_KIND, inputs, fresh, folder=self.folder)
        if computed:
            self.misses += 1
        else:
            self.hits += 1
        out = decode_readings(doc)
        # Handed to every later epoch: read-only, so that no caller can change them.
        for a in (out[0], *(getattr(out[3], f) for f in CentroidResult.__dataclass_fields__)):
            a.setflags(write=False)
        self._memory[key] = out
        return out
