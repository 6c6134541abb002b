"""An on-disk cache of JSON documents: results that are slow to compute and fixed by inputs.

A document is stored under a key, the SHA-256 of everything that determines it (its
inputs and a fingerprint of the code that computes it, see :func:`source_fingerprint`),
so that a change of either misses the cache instead of returning a stale answer.
Every file is a plain JSON document (never a pickle) and is re-read whole: one that
cannot be read, does not parse or was stored under another key is recomputed and
replaced. Deleting the folder, or any file in it, only costs the recomputation.

Nothing is written unless asked: the folder is the one passed to :func:`cached_json`,
else ``$DISHSURF_CACHE_DIR`` when that is set (``off`` or the empty string keep the
cache off); otherwise there is no disk cache and every document is computed. A folder
that cannot be created or written just leaves the cache unused.

This module sits at the bottom of the layers (beside :mod:`dishsurf.errors`) and
imports nothing of dishsurf, so that any layer can keep a slow, fixed result in it
(:func:`dishsurf.structure.loads.unit_gravity_modes`).

Examples
--------
>>> import tempfile
>>> with tempfile.TemporaryDirectory() as d:
...     first = cached_json("demo", {"n": 3}, lambda: [1, 2, 3], folder=d)
...     again = cached_json("demo", {"n": 3}, lambda: "not called", folder=d)
>>> first, again
([1, 2, 3], [1, 2, 3])
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path

__all__ = ["CACHE_ENV", "cache_dir", "cache_key", "cached_json", "source_fingerprint"]

CACHE_ENV = "DISHSURF_CACHE_DIR"

# Bumped when the layout of the stored documents changes.
_FORMAT = "dishsurf-cache/1"


def cache_dir(folder=None):
    """The cache folder (not created here), or None when there is no disk cache.

    Parameters
    ----------
    folder : path-like, optional
        An explicit folder, returned as a Path; when None, ``$DISHSURF_CACHE_DIR``
        decides (unset, empty or ``off``: no disk cache). The user's home is never
        used by default.

    Returns
    -------
    Path or None
    """
    if folder is not None:
        return Path(folder)
    env = os.environ.get(CACHE_ENV)
    if env is None or env.strip().lower() in ("", "off"):
        return None
    return Path(env)


def source_fingerprint(*modules):
    """SHA-256 of the source files of some modules: part of a key that code changes break.

    Parameters
    ----------
    *modules : module
        Imported modules with a ``__file__``.

    Returns
    -------
    str
        Hex digest.
    """
    h = hashlib.sha256()
    for m in modules:
        h.update(Path(m.__file__).read_bytes())
    return h.hexdigest()


def cache_key(kind, inputs):
    """The key of a document: SHA-256 of its kind and inputs as canonical JSON.

    Parameters
    ----------
    kind : str
        What is stored (also the start of the file name).
    inputs : JSON-ready object
        Everything the document depends on.

    Returns
    -------
    str
        Hex digest.
    """
    text = json.dumps([_FORMAT, kind, inputs], sort_keys=True, allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def cached_json(kind, inputs, compute, *, folder=None):
    """The document of ``inputs``: from the cache, or computed (and stored if asked).

    Parameters
    ----------
    kind : str
        What is stored: a short name, letters, digits and ``-`` only.
    inputs : JSON-ready object
        Everything the document depends on, code fingerprints included.
    compute : callable
        ``compute() -> JSON-ready object``, called on a miss.
    folder : path-like, optional
        Folder of the cache (see :func:`cache_dir`); without one and without
        ``$DISHSURF_CACHE_DIR``, ``compute()`` is returned and nothing is written.

    Returns
    -------
    object
        The document (as JSON gives it back: tuples become lists).
    """
    key = cache_key(kind, inputs)
    where = cache_dir(folder)
    path = None if where is None else where / f"{kind}-{key[:40]}.json"
    if path is not None:
        found = _read(path, key)
        if found is not None:
            return found["value"]
    value = compute()
    if path is not None:
        _write(path, {"format": _FORMAT, "key": key, "value": value})
    return value


def _read(path, key):
    """The stored document at ``path`` if it is whole and of ``key``, else None."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("format") != _FORMAT or doc.get("key") != key:
        return None
    return doc if "value" in doc else None


def _write(path, doc):
    """Store ``doc`` atomically (a reader never sees half a file); failures are ignored."""
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        text = json.dumps(doc, allow_nan=False)
        with tempfile.NamedTemporaryFile(
            "w", dir=path.parent, prefix=path.name, suffix=".tmp", delete=False, encoding="utf-8"
        ) as f:
            tmp = Path(f.name)
            f.write(text)
        os.replace(tmp, path)
    except (OSError, TypeError, ValueError):
        # A read-only or full disk, or a value JSON cannot hold: the result stands,
        # only uncached.
        if tmp is not None:
            tmp.unlink(missing_ok=True)
