"""Scattered beam-map samples gridded onto the raster the inversion needs.

An on-the-fly scan gives rows of nearly regular samples with jitter in both
directions, not a raster. The beam is the Fourier transform of an aperture field
that vanishes beyond the rim, and the raster of step ``du`` sees an aperture period
``lambda / du`` of about twice the diameter: the samples over-determine the field
inside a disc of ``0.6 D``. So the gridding fits that field to the samples, by least
squares, and evaluates its transform on the raster:

    minimise sum_s |V_s - sum_{|x| <= rho} c(x) exp(+j k (u_s x + v_s y))|^2,

the model evaluated at the scattered points by a non-uniform FFT
(:mod:`dishsurf.holography.nufft`, FINUFFT to 1e-12) and solved by conjugate
gradients on the normal equations. Why not interpolate ``re`` and ``im``: the beam
has about four samples per period of its fastest fringe (the rim's), where a linear
interpolation 0.2 cell off a sample is wrong by about 20 %, and a cubic one by a few
per cent; the fit uses the band limit and is exact on a raster (the DFT restricted to
the disc), and its error comes only from the raster field's own leakage beyond
``rho`` (the map window's sidelobes), which the jitter mixes in.

Samples must cover the raster: no gap larger than a cell (an empty disc of more than
:data:`HOLE_CELLS` around a raster point or cell centre is refused in one line), and
none more than a cell beyond the raster's edge.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dishsurf.errors import FitError, InputError
from dishsurf.holography.aperture import aperture_axes
from dishsurf.holography.beammap import C_M_PER_S, BeamMap, MapConvention
from dishsurf.holography.nufft import nufft_adjoint, nufft_forward, nufft_plan

__all__ = [
    "HOLE_CELLS",
    "SUPPORT_FRACTION",
    "BeamSamples",
    "grid_samples",
    "raster_axis",
    "support_radius_m",
]

#: The fitted disc's radius over the diameter (and at most 0.45 of the period).
SUPPORT_FRACTION = 0.6
#: The largest empty disc allowed among the samples, radius in raster cells: one
#: missing sample leaves 1.0 (a hole of one cell, allowed), a missing 2 x 2 block 1.58
#: (refused on a raster; jitter may shrink it below 1.5) and a 3 x 3 block 2.0; a
#: 512 x 512 raster jittered by 0.2 cells RMS reaches about 1.17.
HOLE_CELLS = 1.5


def raster_axis(n, step):
    """The centred raster axis ``(i - n // 2) * step``, ``i = 0 .. n - 1``."""
    return (np.arange(int(n)) - int(n) // 2) * float(step)


@dataclass(frozen=True)
class BeamSamples:
    """Scattered complex beam samples and the raster they are to fill.

    Attributes
    ----------
    u, v : (M,) ndarray
        Direction cosines of every sample (the data's own axes, as
        :class:`~dishsurf.holography.beammap.BeamMap`).
    values : (M,) complex ndarray
        The voltages; any scale.
    raster_u, raster_v : (n_u,), (n_v,) ndarray
        The raster to grid onto: evenly spaced, 0 at the centre sample.
    frequency_hz : float
        The observing frequency.
    time : (M,) ndarray, optional
        Every sample's time index on the boresight samples' clock; default the
        samples' order ``0 .. M - 1``.
    boresight, boresight_time, source_distance_m, snr, convention
        As :class:`~dishsurf.holography.beammap.BeamMap`.
    """

    u: np.ndarray
    v: np.ndarray
    values: np.ndarray
    raster_u: np.ndarray
    raster_v: np.ndarray
    frequency_hz: float
    time: np.ndarray | None = None
    boresight: np.ndarray = field(default_factory=lambda: np.zeros(0, complex))
    boresight_time: np.ndarray = field(default_factory=lambda: np.zeros(0))
    source_distance_m: float | None = None
    snr: float | None = None
    convention: MapConvention = field(default_factory=MapConvention)

    def __post_init__(self):
        u, v = np.asarray(self.u, float).ravel(), np.asarray(self.v, float).ravel()
        vals = np.asarray(self.values, complex).ravel()
        if not (u.size == v.size == vals.size) or u.size < 16:
            raise InputError(
                f"scattered samples need u, v and values of one length >= 16, got "
                f"{u.size}, {v.size}, {vals.size}"
            )
        t = np.arange(u.size, dtype=float) if self.time is None else np.asarray(self.time, float)
        if t.shape != u.shape:
            raise InputError(f"sample times must be {u.size} values, got {t.size}")
        for name, a in (("u", u), ("v", v), ("values", vals), ("time", t)):
            if not np.all(np.isfinite(a)):
                raise InputError(f"scattered samples: {name} not finite, expected finite numbers")
        # A raster of zeros checks the raster axes, frequency, boresight and snr.
        BeamMap(
            np.zeros((np.size(self.raster_v), np.size(self.raster_u))),
            self.raster_u,
            self.raster_v,
            self.frequency_hz,
            self.boresight,
            self.boresight_time,
            snr=self.snr,
        )
        for name, value in (("u", u), ("v", v), ("values", vals), ("time", t)):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "raster_u", np.asarray(self.raster_u, float))
        object.__setattr__(self, "raster_v", np.asarray(self.raster_v, float))
        object.__setattr__(self, "boresight", np.asarray(self.boresight, complex))
        object.__setattr__(self, "boresight_time", np.asarray(self.boresight_time, float))

    @property
    def wavelength_m(self):
        """The wavelength, m."""
        return C_M_PER_S / self.frequency_hz

    @property
    def shape(self):
        """The raster's (n_v, n_u)."""
        return self.raster_v.size, self.raster_u.size

    def cells(self):
        """The samples in raster cells from the centre sample, ``(u / du, v / dv)``."""
        return (
            self.u / (self.raster_u[1] - self.raster_u[0]),
            self.v / (self.raster_v[1] - self.raster_v[0]),
        )


def _check_coverage(samples):
    """Refuse samples beyond the raster's edge or leaving a hole larger than a cell."""
    from scipy.spatial import cKDTree

    tu, tv = samples.cells()
    n_v, n_u = samples.shape
    lo_u, hi_u = -(n_u // 2), n_u - 1 - n_u // 2
    lo_v, hi_v = -(n_v // 2), n_v - 1 - n_v // 2
    beyond = np.maximum.reduce([lo_u - tu, tu - hi_u, lo_v - tv, tv - hi_v, np.zeros_like(tu)])
    if beyond.max() > 1.0:
        k = int(np.argmax(beyond))
        raise InputError(
            f"sample {k} at (u, v) = ({samples.u[k]:.4g}, {samples.v[k]:.4g}) lies "
            f"{beyond[k]:.2g} cells beyond the raster's edge, expected within a cell of it"
        )
    # The empty disc around every raster point and cell centre: 0.71 cells on a
    # raster, 1 cell where one sample is missing, 1.58 cells where a 2 x 2 block is
    # (points inside the raster only: beyond its edge there are no samples to find).
    gu, gv = np.meshgrid(np.arange(lo_u, hi_u + 0.25, 0.5), np.arange(lo_v, hi_v + 0.25, 0.5))
    pts = np.column_stack([gu.ravel(), gv.ravel()])
    dist, _ = cKDTree(np.column_stack([tu, tv])).query(pts)
    if dist.max() > HOLE_CELLS:
        k = int(np.argmax(dist))
        du = samples.raster_u[1] - samples.raster_u[0]
        dv = samples.raster_v[1] - samples.raster_v[0]
        raise InputError(
            f"the samples leave a hole at (u, v) = ({pts[k, 0] * du:.4g}, {pts[k, 1] * dv:.4g}): "
            f"no sample within {dist[k]:.2f} cells, expected no gap larger than a cell "
            f"(an empty disc of radius <= {HOLE_CELLS} cells)"
        )


def support_radius_m(samples, diameter_m):
    """The radius of the fitted aperture disc, m: ``0.6 D``, at most 0.45 period."""
    du = samples.raster_u[1] - samples.raster_u[0]
    dv = samples.raster_v[1] - samples.raster_v[0]
    period = samples.wavelength_m / max(du, dv)
    return min(SUPPORT_FRACTION * diameter_m, 0.45 * period)


def _support(samples, diameter_m):
    """True on the aperture pixels of the fitted disc, (n_v, n_u)."""
    n_v, n_u = samples.shape
    lam = samples.wavelength_m
    x = aperture_axes(n_u, samples.raster_u[1] - samples.raster_u[0], lam)
    y = aperture_axes(n_v, samples.raster_v[1] - samples.raster_v[0], lam)
    gx, gy = np.meshgrid(x, y)
    return np.hypot(gx, gy) <= support_radius_m(samples, diameter_m)


def _solve(plan, data, support, *, tol=1e-10, max_iter=200):
    """Conjugate gradients on ``F^H F c = F^H V``, ``c`` zero off the support."""
    m = data.size

    def normal(c):
        return np.where(support, nufft_adjoint(plan, nufft_forward(plan, c)), 0) / m

    c = np.zeros(support.shape, complex)
    r = np.where(support, nufft_adjoint(plan, data), 0) / m
    p = r.copy()
    rr = np.vdot(r, r).real
    stop = tol * tol * rr
    iterations = 0
    while rr > stop and iterations < max_iter:
        q = normal(p)
        alpha = rr / np.vdot(p, q).real
        c = c + alpha * p
        r = r - alpha * q
        rr_new = np.vdot(r, r).real
        p = r + (rr_new / rr) * p
        rr = rr_new
        iterations += 1
    if rr > stop:
        # Not a raster to trust: samples that leave part of it undetermined converge
        # slowly or not at all.
        raise FitError(
            f"gridding the samples did not converge in {max_iter} iterations (relative "
            f"residual {np.sqrt(rr / (stop / tol**2)):.1e}, expected {tol:.0e}); the samples "
            "may not determine the raster"
        )
    return c, iterations


def grid_samples(samples, diameter_m, *, values=None):
    """The raster of scattered samples, by a band-limited least-squares fit.

    Parameters
    ----------
    samples : BeamSamples
        The samples and the raster to fill.
    diameter_m : float, m
        The dish's diameter (the fitted disc is ``0.6 D``; :data:`SUPPORT_FRACTION`).
    values : (M,) complex ndarray, optional
        The samples' values to use instead of ``samples.values`` (drift removed).

    Returns
    -------
    beam : BeamMap
        The raster, without boresight samples (any drift was in ``values``), with
        the samples' source distance, SNR and convention.
    info : dict
        ``iterations`` of the solve, ``residual_rms`` (the fit's residual at the
        samples over the samples' RMS), ``support_radius_m``.

    Raises
    ------
    InputError
        Samples beyond the raster's edge, or a hole larger than a cell.
    """
    if not isinstance(samples, BeamSamples):
        raise InputError(f"expected BeamSamples, got {type(samples).__name__}")
    _check_coverage(samples)
    data = samples.values if values is None else np.asarray(values, complex)
    plan = nufft_plan(*samples.cells(), samples.shape)
    support = _support(samples, diameter_m)
    c, iterations = _solve(plan, data, support)
    n_v, n_u = samples.shape
    raster = np.fft.fftshift(np.fft.ifft2(np.fft.ifftshift(c))) * (n_u * n_v)
    residual = nufft_forward(plan, c) - data
    info = {
        "iterations": iterations,
        "residual_rms": float(np.sqrt(np.mean(np.abs(residual) ** 2) / np.mean(np.abs(data) ** 2))),
        "support_radius_m": float(support_radius_m(samples, diameter_m)),
    }
    beam = BeamMap(
        raster,
        samples.raster_u,
        samples.raster_v,
        samples.frequency_hz,
        source_distance_m=samples.source_distance_m,
        snr=samples.snr,
        convention=samples.convention,
    )
    return beam, info
