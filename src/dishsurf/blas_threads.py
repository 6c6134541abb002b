"""One OpenBLAS thread for the duration of a block, restored after.

The OOF fit makes thousands of small BLAS calls (a 100 x 48 by 48 x 48 complex
product per map per evaluation, an SVD of the Jacobian per step). On the shared
2-core machine a second OpenBLAS thread made them ~30x slower (measured: the order-3
fit of the SRT maps 44 s with 2 threads, 1.5 s with one; the stroke variance's
~300 products of 50 x 50 by 50 x 2048 blocks on qtt 7.4 s with 2, 0.5 s with one,
load ~5). ``OPENBLAS_NUM_THREADS``
works only before numpy loads (:mod:`dishsurf.threads`, which the command line
uses); a library call cannot rely on that, so this sets the count at run time
through OpenBLAS's own ``*_set_num_threads`` in the libraries already loaded (found
in ``/proc/self/maps``; elsewhere it does nothing).
"""

from __future__ import annotations

import ctypes
from contextlib import contextmanager

__all__ = ["one_blas_thread"]

_NAMES = (
    ("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
    ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
    ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
    ("openblas_get_num_threads", "openblas_set_num_threads"),
)


def _controls():
    """``(get, set)`` pairs of the OpenBLAS libraries loaded in this process."""
    try:
        with open("/proc/self/maps") as fh:
            paths = sorted({ln.split()[-1] for ln in fh if "openblas" in ln.lower() and "/" in ln})
    except OSError:
        return []
    out = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for get, put in _NAMES:
            if hasattr(lib, get) and hasattr(lib, put):
                out.append((getattr(lib, get), getattr(lib, put)))
                break
    return out


@contextmanager
def one_blas_thread():
    """Run the block with one OpenBLAS thread, then restore the counts."""
    controls = _controls()
    saved = [get() for get, _ in controls]
    for _, put in controls:
        put(1)
    try:
        yield
    finally:
        for (_, put), n in zip(controls, saved, strict=True):
            put(n)
