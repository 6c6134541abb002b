"""A 2-D non-uniform FFT: a trigonometric polynomial evaluated at scattered points.

The polynomial is the one a raster inversion implies: coefficients ``c[p, q]`` on the
centred grid ``p, q = -n/2 .. n/2 - 1`` (the aperture pixels) and

    V(t_u, t_v) = sum c[p, q] exp(+2 pi j (q t_u / n_u + p t_v / n_v)),

``t`` in raster cells (``u = t du``). At integer ``t`` it is the raster's inverse DFT.
Off the raster it is FINUFFT's type-2 transform (Barnett, Magland & af Klinteberg
2019, SIAM J. Sci. Comput. 41, C479; the Flatiron Institute's library), with the
points at ``2 pi t / n`` rad and the modes in increasing order, which is this grid's
order; :func:`nufft_adjoint` is the same plan run backwards (the type-1 transform of
opposite sign), so the pair is adjoint to rounding, as the conjugate-gradient solve in
:mod:`dishsurf.holography.gridding` wants. The relative error is
:data:`TOLERANCE` (the library's ``eps``: about that in the l2 norm over the points).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["TOLERANCE", "NufftPlan", "nufft_adjoint", "nufft_forward", "nufft_plan"]

#: The requested relative accuracy (FINUFFT's ``eps``): below the gridding's
#: conjugate-gradient tolerance (1e-10), so the solve sees an exact operator.
TOLERANCE = 1e-12


@dataclass(frozen=True)
class NufftPlan:
    """A FINUFFT plan of scattered points on a raster's coefficient grid.

    Attributes
    ----------
    shape : (n_v, n_u)
        The raster (and coefficient grid).
    plan : finufft.Plan
        The type-2 plan (``isign = +1``) with the points set.
    """

    shape: tuple
    plan: object


def _angles(t, n):
    """Points ``t`` (raster cells) as FINUFFT's angles ``2 pi t / n`` in [-pi, pi).

    The polynomial has period ``n`` cells, so the wrap is exact; it keeps the points
    inside the library's accepted range whatever the caller passes.
    """
    x = 2.0 * np.pi * np.asarray(t, float).ravel() / n
    return np.mod(x + np.pi, 2.0 * np.pi) - np.pi


def nufft_plan(t_u, t_v, shape, *, tolerance=TOLERANCE):
    """The plan of points ``(t_u, t_v)`` (raster cells from the centre sample).

    Parameters
    ----------
    t_u, t_v : (M,) array_like
        The points, in raster cells (``u / du``, ``v / dv``).
    shape : (n_v, n_u)
        The raster.
    tolerance : float
        FINUFFT's relative accuracy, default :data:`TOLERANCE`.

    Returns
    -------
    NufftPlan
    """
    import finufft

    n_v, n_u = (int(s) for s in shape)
    # One thread: the command line runs one BLAS thread on a shared 2-core machine,
    # and the gridding's transforms are small (milliseconds) at 64^2 to 512^2.
    plan = finufft.Plan(2, (n_v, n_u), eps=tolerance, isign=+1, nthreads=1)
    # The first angle goes with the first axis of the coefficients (v, then u).
    plan.setpts(_angles(t_v, n_v), _angles(t_u, n_u))
    return NufftPlan((n_v, n_u), plan)


def nufft_forward(plan, c):
    """``V`` at the plan's points from the coefficients ``c`` (n_v, n_u)."""
    c = np.ascontiguousarray(c, dtype=complex)
    return plan.plan.execute(c)


def nufft_adjoint(plan, values):
    """The adjoint of :func:`nufft_forward`: coefficients (n_v, n_u) from point values."""
    values = np.ascontiguousarray(values, dtype=complex)
    return plan.plan.execute_adjoint(values)
