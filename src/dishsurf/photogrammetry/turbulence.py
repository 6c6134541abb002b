"""Turbulence read from the scatter of an epoch's exposures.

The air jitters every exposure's centroid of a sight line by ``N(0, sigma_j^2)`` per
image axis, AR(1) in time with lag-1 correlation ``rho`` (the model of
:mod:`dishsurf.simulate.atmosphere`). The centroid a reading uses is the mean over
the epoch's ``n`` exposures, whose jitter variance is ``sigma_j^2 F(rho, n) / n``
(:func:`ar1_variance_factor`). :func:`estimate_turbulence` recovers ``sigma_j`` and
``rho`` from per-exposure centroids; :func:`exposure_series` measures those from one
camera's frames, and :func:`pooled_turbulence` turns both epochs' series of all
cameras into the epoch pair's weather record and the offsets' jitter variance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from dishsurf.errors import InputError
from dishsurf.photogrammetry.centroid import TargetFlag, measure_targets
from dishsurf.photogrammetry.frames import FrameSource

__all__ = [
    "ExposureFrames",
    "ar1_variance_factor",
    "estimate_turbulence",
    "exposure_series",
    "pooled_turbulence",
]

# Per-exposure flags that keep a target's series out of the scatter.
_BAD = TargetFlag.MISSING | TargetFlag.SATURATED | TargetFlag.EDGE


@dataclass(frozen=True)
class ExposureFrames(FrameSource):
    """One exposure of another source, as a source of one exposure."""

    camera_id: str
    source: FrameSource
    index: int

    @property
    def shape(self):
        """``(1, height_px, width_px)``."""
        return (1, *self.source.shape[1:])

    def window(self, u0, v0, width, height):
        """See :meth:`FrameSource.window`: exposure ``index`` only."""
        return self.source.window(u0, v0, width, height)[self.index : self.index + 1]


def ar1_variance_factor(rho, n):
    """``F(rho, n)``: the variance of an n-exposure mean is ``sigma^2 F / n``.

    Examples
    --------
    >>> ar1_variance_factor(0.0, 10)
    1.0
    """
    k = np.arange(1, int(n))
    return float(1.0 + 2.0 * np.sum((1.0 - k / n) * float(rho) ** k))


def _moments(n, rho):
    """Expected demeaned sum of squares and lag-1 products of one unit AR(1) series."""
    i = np.arange(n)
    r = float(rho) ** np.abs(i[:, None] - i[None, :])
    m = np.eye(n) - 1.0 / n
    s = np.eye(n, k=1)
    return float(np.trace(m @ r)), float(np.trace(m @ s @ m @ r))


def estimate_turbulence(series_px, white_sigma_px):
    """Jitter level and time correlation from per-exposure centroids.

    Parameters
    ----------
    series_px : (n, M) ndarray, px
        Per-exposure centroid coordinates of M sight-line axes (any offsets: each
        column's mean is removed).
    white_sigma_px : float, px
        The centroid's own per-exposure noise (independent between exposures; with
        sigmas that differ between columns, their RMS: the moments are linear in it).

    Returns
    -------
    sigma_px : float
        Per-exposure jitter, 1-sigma per axis (0 when the scatter exceeds the white
        noise's by less than 3 standard errors).
    rho : float
        Lag-1 correlation of the jitter.

    Notes
    -----
    The demeaned sum of squares ``V`` and lag-1 sum ``C`` over the columns have
    expectations ``M [s_w^2 (n - 1) + s_j^2 a(rho)]`` and ``M [s_w^2 b_0 + s_j^2
    b(rho)]`` with ``a = tr(M R)``, ``b = tr(M S M R)`` (``M`` the demeaning matrix,
    ``R`` the AR(1) correlation, ``S`` the lag-1 shift). ``rho`` solves the ratio;
    ``s_j^2`` follows from ``V``. A scatter about the mean alone underestimates
    ``s_j^2`` by ``a(rho) / (n - 1)`` (0.54 at 4 exposures with ``rho = 0.61``).
    """
    x = np.asarray(series_px, dtype=float)
    n, m = x.shape
    if n < 3:
        raise InputError(f"the scatter needs at least 3 exposures, got {n}")
    x = x - x.mean(axis=0)
    v = float(np.sum(x**2)) / m
    c = float(np.sum(x[1:] * x[:-1])) / m
    w2 = float(white_sigma_px) ** 2
    b0 = _moments(n, 0.0)[1]

    def level(rho):
        a, _ = _moments(n, rho)
        return (v - w2 * (n - 1)) / a

    def misfit(rho):
        return c - w2 * b0 - level(rho) * _moments(n, rho)[1]

    # No more scatter than the white noise's, within 3 of its standard errors
    # (sd of V / m is w^2 sqrt(2 (n - 1) / m)): no turbulence, and rho unread
    # (a near-1 rho would blow the small excess up through a(rho) -> 0).
    if v - w2 * (n - 1) <= 3.0 * w2 * math.sqrt(2.0 * (n - 1) / m):
        return 0.0, 0.0
    lo, hi = 0.0, 0.995
    f_lo, f_hi = misfit(lo), misfit(hi)
    if f_lo * f_hi > 0:
        rho = lo if abs(f_lo) < abs(f_hi) else hi
    else:
        rho = brentq(misfit, lo, hi, xtol=1e-6)
    return math.sqrt(max(level(rho), 0.0)), float(rho)


def exposure_series(source, uv_px, *, window_px, **options):
    """Per-exposure centroids of one camera's targets, and their own noise.

    Parameters
    ----------
    source : FrameSource
        The camera's exposures of one epoch.
    uv_px : (K, 2) array_like, px
        Expected images (as :func:`~dishsurf.photogrammetry.centroid.measure_targets`).
    window_px : int
        Window side, px.
    **options
        Centroid options of one exposure (``saturation_dn``, gain, read noise, ...).

    Returns
    -------
    series : (n, 2J) ndarray, px
        ``u`` and ``v`` of the J targets measured well in every exposure.
    white_sigma_px : float, px
        RMS of their per-exposure centroid sigmas (NaN when none).
    """
    per = [
        measure_targets(ExposureFrames(source.camera_id, source, t), uv_px, window_px=window_px,
                        **options)
        for t in range(source.n_exposures)
    ]  # fmt: skip
    uv = np.stack([np.column_stack([p.u_px, p.v_px]) for p in per])  # (n, K, 2)
    sig = np.stack([np.column_stack([p.sigma_u_px, p.sigma_v_px]) for p in per])
    bad = np.any([(np.asarray(p.flags) & int(_BAD)) != 0 for p in per], axis=0)
    good = ~bad & np.all(np.isfinite(uv), axis=(0, 2)) & np.all(np.isfinite(sig), axis=(0, 2))
    series = uv[:, good].reshape(len(per), -1)
    white = float(np.sqrt(np.mean(sig[:, good] ** 2))) if good.any() else math.nan
    return series, white


def pooled_turbulence(reference, now, correlation_angle_rad):
    """The epoch pair's jitter from both epochs' series, pooled over the cameras.

    Parameters
    ----------
    reference, now : sequence of (series, white_sigma_px)
        :func:`exposure_series` of every camera, per epoch. The cameras are grouped
        by exposure count and white noise as given; each epoch's columns are pooled
        with their white variances averaged (the moments are linear in them).
    correlation_angle_rad : float, rad
        The jitter's correlation angle between a camera's sight lines (recorded).

    Returns
    -------
    weather : dict
        ``turbulence_px_reference``, ``turbulence_rho_reference`` (and ``_now``),
        ``turbulence_offset_px`` (1-sigma per axis of an offset's jitter part: both
        epochs' means) and ``correlation_angle_rad``.
    variance_px2 : float, px^2
        ``turbulence_offset_px ** 2``: what the offsets' variances gain.
    """
    weather = {"correlation_angle_rad": float(correlation_angle_rad)}
    var = 0.0
    for name, series in (("reference", reference), ("now", now)):
        used = [(s, w) for s, w in series if s.shape[1] and np.isfinite(w)]
        if not used:
            raise InputError(f"no target measured in every exposure of the {name} epoch")
        n = {s.shape[0] for s, _ in used}
        if len(n) != 1:
            raise InputError(f"the {name} epoch's cameras differ in exposures: {sorted(n)}")
        n = n.pop()
        cols = np.hstack([s for s, _ in used])
        w2 = sum(w**2 * s.shape[1] for s, w in used) / cols.shape[1]
        level, rho = estimate_turbulence(cols, math.sqrt(w2))
        weather[f"turbulence_px_{name}"] = level
        weather[f"turbulence_rho_{name}"] = rho
        var += level**2 * ar1_variance_factor(rho, n) / n
    weather["turbulence_offset_px"] = math.sqrt(var)
    return weather, var
