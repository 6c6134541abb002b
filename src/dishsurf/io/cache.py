"""The on-disk JSON cache, kept importable here: it lives in :mod:`dishsurf.cache`.

It moved to the bottom of the layers so that the structure's load modes
(:func:`dishsurf.structure.loads.unit_gravity_modes`) can use it without importing
``io``, which sits above them.
"""

from dishsurf.cache import CACHE_ENV, cache_dir, cache_key, cached_json, source_fingerprint

__all__ = ["CACHE_ENV", "cache_dir", "cache_key", "cached_json", "source_fingerprint"]
