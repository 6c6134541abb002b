"""One OpenBLAS thread for a block: moved to :mod:`dishsurf.blas_threads` (the
stroke variance in ``actuators`` uses it too); kept here for its importers."""

from dishsurf.blas_threads import _controls, one_blas_thread

__all__ = ["_controls", "one_blas_thread"]
