"""Strict JSON for every output: NaN and infinities become ``null``, never ``NaN``.

Python's :mod:`json` writes ``NaN`` and ``Infinity`` by default, which no JSON parser
is obliged to read; an undetermined number is ``null`` in every file and every
``--json`` output of dishsurf.

Examples
--------
>>> json_text({"sigma_m": float("inf"), "a": np.array([1.0, np.nan])})
'{"sigma_m": null, "a": [1.0, null]}'
"""

from __future__ import annotations

import json
import math

import numpy as np

__all__ = ["finite_or_none", "json_text"]


def finite_or_none(value):
    """Python and numpy values as JSON-ready ones, recursively; non-finite floats -> None.

    Examples
    --------
    >>> finite_or_none({"a": np.array([1.0, np.inf]), "b": (np.float64("nan"), 2)})
    {'a': [1.0, None], 'b': [None, 2]}
    """
    if isinstance(value, dict):
        return {str(k): finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite_or_none(v) for v in value]
    if isinstance(value, np.ndarray):
        return finite_or_none(value.tolist())
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        v = float(value)
        return v if math.isfinite(v) else None
    return value


def json_text(doc, *, indent=None):
    """``doc`` as strict JSON text (one line unless ``indent``), no trailing newline."""
    return json.dumps(finite_or_none(doc), indent=indent, allow_nan=False)
