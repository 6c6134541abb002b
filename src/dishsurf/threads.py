"""BLAS threads: one for dishsurf's small matrices, unless the user chose a number.

dishsurf's matrices are small (a qtt epoch: a 704 x 704 Cholesky factor, SVDs of
704 x 34): a second OpenBLAS thread gains nothing on them, and on a 2-core machine
whose other core is busy, OpenBLAS's first threaded call stalled ``dishsurf measure``
for 0.1-1.0 s (measured: first Cholesky of 704 x 704 0.13-1.0 s with 2 threads,
0.01 s with 1). Running epochs in a pool of processes wants one thread per process
for the same reason.

OpenBLAS reads ``OPENBLAS_NUM_THREADS`` once, when numpy first loads it, so the
setting must come before ``import numpy``: the command line calls
:func:`single_blas_thread` first thing, and a script or a process pool's parent can
do the same (children inherit the environment). Importing dishsurf changes nothing by
itself, and this module imports nothing that loads BLAS.

Examples
--------
>>> env = {}
>>> _ = single_blas_thread(env)
>>> env
{'OPENBLAS_NUM_THREADS': '1'}
>>> _ = single_blas_thread(env := {"OPENBLAS_NUM_THREADS": "2"})  # the user's choice stays
>>> env
{'OPENBLAS_NUM_THREADS': '2'}
"""

from __future__ import annotations

import os
import sys

__all__ = ["BLAS_THREADS_ENV", "single_blas_thread"]

#: The variable OpenBLAS (numpy's and scipy's BLAS) reads its thread count from.
BLAS_THREADS_ENV = "OPENBLAS_NUM_THREADS"


def single_blas_thread(environ=None):
    """Set one BLAS thread in the environment unless a count is already set there.

    Parameters
    ----------
    environ : MutableMapping, optional
        The environment to set it in; ``os.environ`` (this process and the processes
        it starts) by default.

    Returns
    -------
    bool
        True when it can still apply to this process: the environment is
        ``os.environ`` and numpy is not imported yet (else it applies only to the
        processes started from now on).
    """
    env = os.environ if environ is None else environ
    env.setdefault(BLAS_THREADS_ENV, "1")
    return env is os.environ and "numpy" not in sys.modules
