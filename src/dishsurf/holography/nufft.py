"""A 2-D non-uniform FFT: a trigonometric polynomial evaluated at scattered points.

The polynomial is the one a raster inversion implies: coefficients ``c[p, q]`` on the
centred grid ``p, q = -n/2 .. n/2 - 1`` (the aperture pixels) and

    V(t_u, t_v) = sum c[p, q] exp(+2 pi j (q t_u / n_u + p t_v / n_v)),

``t`` in raster cells (``u = t du``). At integer ``t`` it is the raster's inverse DFT.
Off the raster it is computed by convolutional gridding: the coefficients divided by
the kernel's transform (the correction in the aperture), an FFT onto a grid twice as
fine, and a Kaiser-Bessel kernel of ``W = 8`` fine cells interpolating from it
(Beatty, Nishimura & Pauly 2005, IEEE TMI 24, 799, for the kernel's shape parameter;
Fessler & Sutton 2003, IEEE TSP 51, 560, for the method). At oversampling 2 and
``W = 8`` the relative error is about 1e-6. :func:`nufft_adjoint` is the exact
adjoint of :func:`nufft_forward` (spreading instead of interpolation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["NufftPlan", "nufft_adjoint", "nufft_forward", "nufft_plan"]

_SIGMA = 2  # oversampling of the fine grid
_WIDTH = 8  # kernel width, fine cells
# Beatty et al. (2005), eq. 5: the shape that minimises the aliasing at this sigma, W.
_BETA = np.pi * np.sqrt(_WIDTH**2 / _SIGMA**2 * (_SIGMA - 0.5) ** 2 - 0.8)


def _kernel(z):
    """Kaiser-Bessel kernel at ``z`` fine cells from its centre (0 beyond W / 2)."""
    s = 1.0 - (2.0 * z / _WIDTH) ** 2
    return np.where(s > 0, np.i0(_BETA * np.sqrt(np.clip(s, 0, None))), 0.0)


def _correction(n):
    """The kernel's transform at coefficient ``p = -n/2 .. n/2-1`` (by quadrature).

    Interpolating a fine grid of period ``N = sigma n`` with the kernel multiplies
    coefficient ``p`` by ``sum_z phi(z) exp(-2 pi j z p / N)``; dividing by it first
    undoes that (the kernel is even, so the sum is real).
    """
    z = np.linspace(-_WIDTH / 2, _WIDTH / 2, 4001)
    w = _kernel(z)
    p = np.arange(n) - n // 2
    big_n = _SIGMA * n
    dz = z[1] - z[0]
    return (w[None, :] * np.cos(2 * np.pi * np.outer(p, z) / big_n)).sum(axis=1) * dz


@dataclass(frozen=True)
class NufftPlan:
    """The interpolation weights of scattered points on a raster's fine grid.

    Attributes
    ----------
    shape : (n_v, n_u)
        The raster (and coefficient grid).
    iu, iv : (M, W) int ndarray
        Fine-grid indices (mod ``N``) of each point's kernel taps, along u and v.
    wu, wv : (M, W) ndarray
        The kernel's weights there.
    corr_u, corr_v : (n_u,), (n_v,) ndarray
        The kernel's transforms (the aperture correction).
    """

    shape: tuple
    iu: np.ndarray
    iv: np.ndarray
    wu: np.ndarray
    wv: np.ndarray
    corr_u: np.ndarray
    corr_v: np.ndarray


def _taps(t, n):
    """Fine-grid indices and kernel weights of points ``t`` (raster cells)."""
    f = np.asarray(t, float) * _SIGMA
    first = np.floor(f).astype(int) - _WIDTH // 2 + 1
    idx = first[:, None] + np.arange(_WIDTH)[None, :]
    return np.mod(idx, _SIGMA * n), _kernel(f[:, None] - idx)


def nufft_plan(t_u, t_v, shape):
    """The plan of points ``(t_u, t_v)`` (raster cells from the centre sample).

    Parameters
    ----------
    t_u, t_v : (M,) array_like
        The points, in raster cells (``u / du``, ``v / dv``).
    shape : (n_v, n_u)
        The raster.

    Returns
    -------
    NufftPlan
    """
    n_v, n_u = shape
    iu, wu = _taps(t_u, n_u)
    iv, wv = _taps(t_v, n_v)
    return NufftPlan((n_v, n_u), iu, iv, wu, wv, _correction(n_u), _correction(n_v))


def _pad(c, plan):
    """Corrected coefficients placed on the fine grid's frequencies (index p mod N)."""
    n_v, n_u = plan.shape
    big = np.zeros((_SIGMA * n_v, _SIGMA * n_u), complex)
    scaled = c / np.outer(plan.corr_v, plan.corr_u)
    p = np.mod(np.arange(n_v) - n_v // 2, _SIGMA * n_v)
    q = np.mod(np.arange(n_u) - n_u // 2, _SIGMA * n_u)
    big[np.ix_(p, q)] = scaled
    return big, p, q


def nufft_forward(plan, c):
    """``V`` at the plan's points from the coefficients ``c`` (n_v, n_u)."""
    big, _, _ = _pad(c, plan)
    fine = np.fft.ifft2(big) * big.size  # sum_p c_p exp(+2 pi j l p / N)
    out = np.zeros(plan.iu.shape[0], complex)
    for a in range(_WIDTH):
        rows = fine[plan.iv[:, a][:, None], plan.iu]
        out += plan.wv[:, a] * np.einsum("mw,mw->m", rows, plan.wu)
    return out


def nufft_adjoint(plan, values):
    """The adjoint of :func:`nufft_forward`: coefficients (n_v, n_u) from point values."""
    n_v, n_u = plan.shape
    big_v, big_u = _SIGMA * n_v, _SIGMA * n_u
    values = np.asarray(values, complex)
    re = np.zeros(big_v * big_u)
    im = np.zeros(big_v * big_u)
    for a in range(_WIDTH):
        w = plan.wv[:, a][:, None] * plan.wu * values[:, None]
        flat = (plan.iv[:, a][:, None] * big_u + plan.iu).ravel()
        re += np.bincount(flat, weights=w.real.ravel(), minlength=re.size)
        im += np.bincount(flat, weights=w.imag.ravel(), minlength=im.size)
    fine = (re + 1j * im).reshape(big_v, big_u)
    spec = np.fft.fft2(fine)  # sum_l g_l exp(-2 pi j l p / N)
    p = np.mod(np.arange(n_v) - n_v // 2, big_v)
    q = np.mod(np.arange(n_u) - n_u // 2, big_u)
    return spec[np.ix_(p, q)] / np.outer(plan.corr_v, plan.corr_u)
