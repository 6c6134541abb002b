"""The air along the sight lines: refraction in temperature gradients, turbulence jitter.

Refraction
----------
The model and its correction live with the measurement, which corrects by it
(:mod:`dishsurf.photogrammetry.refraction`, re-exported here): a ray bends toward
the colder air, and the camera sees a target displaced across its chord by
``delta = - int_0^L (L - s) k_perp(s) ds`` (``|dn/dT| G L^2 / 2`` across a uniform
gradient ``G``: 0.11 mm for 48 m at 0.1 K/m) in the field ``grad T = g_v (1 + h / H)
up + g_r r_hat`` (:class:`Weather`), plus the pressure's fall with height, equivalent
to a permanent ``g M / R = 0.0342 K/m`` along ``up`` even in isothermal air: give
the reference its own elevation's ``up``, or its bend at the epoch's elevation
is drawn as a change. Only the change since the reference epoch
reaches the offsets; left uncorrected, the drift fit, on 3-4 m lines, takes out as a
turn the share ``L_ref / L`` of the targets' angle its references see (~10 % on
qtt-stereo).

Turbulence
----------
Each exposure's centroid of every sight line jitters by ``N(0, sigma_j^2)`` per image
axis; the jitter is AR(1) in time, ``e_t = rho e_(t-1) + sqrt(1 - rho^2) eta_t``,
``rho = exp(-dt / tau)`` at the exposure cadence ``dt`` and correlation time ``tau``,
and correlated between two sight lines of one camera at angle ``theta`` by
``exp(-theta^2 / (2 theta_c^2))`` (the lines share the air near the camera);
independent between cameras and epochs. The centroid the reading uses is the mean
over the epoch's ``n`` exposures, whose variance is ``sigma_j^2 F(rho, n) / n`` with
``F = 1 + 2 sum_(k=1)^(n-1) (1 - k/n) rho^k`` (:func:`ar1_variance_factor`): the gain
from averaging is ``sqrt(n / F)`` instead of ``sqrt(n)``.

:func:`estimate_turbulence` (:mod:`dishsurf.photogrammetry.turbulence`, re-exported)
recovers ``sigma_j`` and ``rho`` from the per-exposure centroids' scatter about their
means, exactly unbiased in expectation for this model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dishsurf.photogrammetry.refraction import (
    DN_DT_PER_K,
    Weather,
    apparent_shift_m,
    bend_m,
    local_up,
    refraction_correction,
)
from dishsurf.photogrammetry.turbulence import ar1_variance_factor, estimate_turbulence

__all__ = [
    "DN_DT_PER_K",
    "Air",
    "Weather",
    "apparent_shift_m",
    "ar1_variance_factor",
    "bend_m",
    "estimate_turbulence",
    "jitter_series",
    "local_up",
    "refraction_correction",
    "sight_line_jitter_px",
    "weather_from_meta",
]


@dataclass(frozen=True)
class Air:
    """The air of a reference epoch and an epoch, as it was and as it was recorded.

    Parameters
    ----------
    now, reference : Weather
        The truth of each epoch, each with its own elevation's ``up``: the
        hydrostatic term bends both, and the default ``up`` is the dish axis
        (zenith).
    recorded_now, recorded_reference : Weather, optional
        The gradients the epochs recorded (default: the truth); the readings are
        corrected by the refraction these predict.
    gradient_sigma_k_per_m : float, K/m
        1-sigma of each recorded gradient component: the residual bend it leaves is
        added to the offsets' sigmas (a floor).
    gradient_relative_sigma : float
        1-sigma of the gradient along a sight line relative to the recorded one (the
        field away from the sensors): that fraction of the predicted bend joins the
        floor.
    """

    now: Weather = field(default_factory=Weather)
    reference: Weather = field(default_factory=Weather)
    recorded_now: Weather | None = None
    recorded_reference: Weather | None = None
    gradient_sigma_k_per_m: float = 0.0
    gradient_relative_sigma: float = 0.0


def _correlation_root(directions, angle_rad):
    """Lower factor of a camera's sight-line correlation ``exp(-theta^2 / 2 theta_c^2)``."""
    cos = np.clip(directions @ directions.T, -1.0, 1.0)
    theta = np.arccos(cos)
    corr = np.exp(-0.5 * (theta / angle_rad) ** 2)
    if np.all(corr - np.eye(len(corr)) < 1e-12):
        return np.eye(len(corr))  # lines far apart: independent (and no eigh of N^2)
    lam, vec = np.linalg.eigh(corr)
    return vec * np.sqrt(np.clip(lam, 0.0, None))


def jitter_series(rng, directions, n, weather):
    """Per-exposure turbulence jitter of one camera's sight lines, px.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the jitter.
    directions : (N, 3) ndarray
        Unit vectors of the sight lines.
    n : int
        Exposures.
    weather : Weather
        Level, cadence and correlations.

    Returns
    -------
    (n, N, 2) ndarray, px
    """
    d = np.asarray(directions, dtype=float)
    out = np.zeros((n, len(d), 2))
    if weather.turbulence_px == 0 or not len(d):
        return out
    root = _correlation_root(d, weather.correlation_angle_rad)
    rho = weather.rho
    e = root @ rng.standard_normal((len(d), 2))
    for t in range(n):
        if t:
            e = rho * e + math.sqrt(1.0 - rho**2) * (root @ rng.standard_normal((len(d), 2)))
        out[t] = e
    return weather.turbulence_px * out


def sight_line_jitter_px(rng, centre_m, xyz_m, n, weather):
    """Per-exposure turbulence jitter of the images of points seen from one camera, px.

    The one jitter model of simulated readings and rendered frames: the sight lines
    from ``centre_m`` to the points through :func:`jitter_series`.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the jitter.
    centre_m : (3,) array_like, m
        The camera's centre.
    xyz_m : (K, 3) ndarray, m
        The points it sees.
    n : int
        Exposures.
    weather : Weather
        Level, cadence and correlations.

    Returns
    -------
    (n, K, 2) ndarray, px
        Image shift ``(du, dv)`` of each point in each exposure.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> sight_line_jitter_px(rng, (0, 0, 0), np.eye(3), 4, Weather(turbulence_px=0.1)).shape
    (4, 3, 2)
    """
    lines = np.asarray(xyz_m, dtype=float).reshape(-1, 3) - np.asarray(centre_m, dtype=float)
    lines /= np.linalg.norm(lines, axis=1, keepdims=True)
    return jitter_series(rng, lines, int(n), weather)


def weather_from_meta(meta, **settings):
    """The recorded :class:`Weather` of an epoch's ``epoch.json``.

    Parameters
    ----------
    meta : dict
        ``epoch.json`` as read; its optional weather fields
        (:data:`dishsurf.io.epoch.WEATHER_FIELDS`): files without them read as
        still, isothermal air. The local vertical is not among them: the
        measurement takes it from ``elevation_deg``
        (:func:`~dishsurf.photogrammetry.refraction.recorded_weather`).
    **settings
        Other :class:`Weather` fields (``up``, the correlations) the file does not hold.

    Returns
    -------
    Weather
    """
    from dishsurf.io.epoch import epoch_weather

    kw = epoch_weather(meta)
    kw.pop("gradient_sigma_k_per_m", None)  # the sensors' error, not the air's
    return Weather(**kw, **settings)
