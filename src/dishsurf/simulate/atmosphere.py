"""The air along the sight lines: refraction in temperature gradients, turbulence jitter.

Refraction
----------
Air's refractive index falls as it warms: ``dn/dT = -(n - 1) / T``, with ``n - 1 =
2.78e-4`` for visible light at 15 C and 1013 hPa (Edlen), so :data:`DN_DT_PER_K` =
-9.6e-7 /K. A ray bends toward the denser (colder) air with curvature vector
``k = grad(n)_perp / n ~ dn/dT * grad(T)_perp`` (the part across the ray). A ray from
the camera (``s = 0``) that reaches a target at ``s = L`` leaves the camera along
``c - (1/L) int_0^L (L - s) k(s) ds`` (``c`` the chord's direction), so the camera
sees the target displaced across the chord by::

    delta = - int_0^L (L - s) k_perp(s) ds          (m, at the target's range)

which for a uniform gradient ``G`` across the line is ``|dn/dT| G L^2 / 2``: 0.11 mm
for 48 m at 0.1 K/m, 0.8 um for a 4 m line to a drift reference (:func:`bend_m`).
The field here is ``grad T = g_v (1 + h / H) up + g_r r_hat``: a vertical gradient
``g_v`` (``up`` the dish-frame unit vector of the local vertical, ``h = x . up``)
whose change with height (``H``, the truth's, which no correction knows) is
optional, and a radial one ``g_r`` from the dish axis (``r_hat`` in the aperture
plane). The integral is taken by 8-point Gauss-Legendre. Only the change since the
reference epoch reaches the offsets; the drift fit, on 3-4 m lines, absorbs almost none.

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
from dataclasses import dataclass

import numpy as np

from dishsurf.errors import InputError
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
    "sight_line_jitter_px",
    "weather_from_meta",
]

# dn/dT = -(n - 1)/T at 15 C, 1013 hPa, visible light (n - 1 = 2.78e-4, Edlen), 1/K.
DN_DT_PER_K = -2.78e-4 / 288.15

_NODES, _WEIGHTS = np.polynomial.legendre.leggauss(8)


@dataclass(frozen=True)
class Weather:
    """The air of one epoch along the sight lines.

    Parameters
    ----------
    vertical_gradient_k_per_m : float, K/m
        ``dT/dh`` along the local vertical.
    radial_gradient_k_per_m : float, K/m
        ``dT/dr`` away from the dish axis, in the aperture plane.
    up : (3,) tuple, dish frame
        Unit vector of the local vertical (default the dish axis: at zenith).
    vertical_scale_height_m : float, m
        ``H`` of ``g_v (1 + h / H)``: how the vertical gradient changes with height
        (inf: uniform). A truth's term; corrections assume it uniform.
    turbulence_px : float, px
        Jitter of one exposure's centroid, 1-sigma per image axis (0: none).
    exposure_interval_s : float, s
        Exposure cadence ``dt``.
    correlation_time_s : float, s
        ``tau`` of the jitter's AR(1) time correlation.
    correlation_angle_rad : float, rad
        ``theta_c`` of the jitter's correlation between a camera's sight lines.
    """

    vertical_gradient_k_per_m: float = 0.0
    radial_gradient_k_per_m: float = 0.0
    up: tuple = (0.0, 0.0, 1.0)
    vertical_scale_height_m: float = math.inf
    turbulence_px: float = 0.0
    exposure_interval_s: float = 0.5
    correlation_time_s: float = 1.0
    correlation_angle_rad: float = math.radians(3.0)

    def __post_init__(self):
        up = np.asarray(self.up, dtype=float)
        if up.shape != (3,) or not np.isclose(np.linalg.norm(up), 1.0, atol=1e-6):
            raise InputError(f"up must be a unit 3-vector, got {self.up!r}")
        for name in ("vertical_gradient_k_per_m", "radial_gradient_k_per_m"):
            if not math.isfinite(getattr(self, name)):
                raise InputError(f"{name} must be finite, got {getattr(self, name)!r}")
        for name in (
            "turbulence_px",
            "exposure_interval_s",
            "correlation_time_s",
            "correlation_angle_rad",
            "vertical_scale_height_m",
        ):
            v = getattr(self, name)
            if not (v >= 0 if name == "turbulence_px" else v > 0) or math.isnan(v):
                raise InputError(f"{name} must be a number > 0 (turbulence_px >= 0), got {v!r}")

    @property
    def rho(self):
        """AR(1) coefficient between consecutive exposures, ``exp(-dt / tau)``."""
        return math.exp(-self.exposure_interval_s / self.correlation_time_s)

    def gradient(self, xyz_m):
        """``grad T`` at points, K/m, (N, 3)."""
        p = np.asarray(xyz_m, dtype=float)
        up = np.asarray(self.up, dtype=float)
        g_v = self.vertical_gradient_k_per_m * (1.0 + (p @ up) / self.vertical_scale_height_m)
        r = np.hypot(p[..., 0], p[..., 1])
        r_hat = np.zeros_like(p)
        on = r > 1e-9
        r_hat[on, 0] = p[on, 0] / r[on]
        r_hat[on, 1] = p[on, 1] / r[on]
        return g_v[..., None] * up + self.radial_gradient_k_per_m * r_hat


@dataclass(frozen=True)
class Air:
    """The air of a reference epoch and an epoch, as it was and as it was recorded.

    Parameters
    ----------
    now, reference : Weather
        The truth of each epoch.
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

    now: Weather = Weather()
    reference: Weather = Weather()
    recorded_now: Weather | None = None
    recorded_reference: Weather | None = None
    gradient_sigma_k_per_m: float = 0.0
    gradient_relative_sigma: float = 0.0


def bend_m(gradient_k_per_m, length_m):
    """Closed-form apparent displacement of a target across a uniform gradient, m.

    ``|dn/dT| G L^2 / 2``.

    Examples
    --------
    >>> round(bend_m(0.1, 48.0) * 1e3, 3)
    0.111
    """
    return abs(DN_DT_PER_K) * float(gradient_k_per_m) * float(length_m) ** 2 / 2.0


def apparent_shift_m(weather, origin_m, xyz_m):
    """Where refraction makes a camera at ``origin_m`` see targets, minus where they are.

    Parameters
    ----------
    weather : Weather
        The gradients.
    origin_m : (3,) array_like, m
        The camera's centre.
    xyz_m : (N, 3) ndarray, m
        Targets.

    Returns
    -------
    (N, 3) ndarray, m
        ``delta = -int_0^L (L - s) dn/dT grad(T)_perp ds``, across each sight line.
    """
    o = np.asarray(origin_m, dtype=float)
    p = np.asarray(xyz_m, dtype=float).reshape(-1, 3)
    chord = p - o
    length = np.linalg.norm(chord, axis=1)
    c = chord / length[:, None]
    out = np.zeros_like(p)
    for t, w in zip(0.5 * (_NODES + 1.0), 0.5 * _WEIGHTS, strict=True):
        k = DN_DT_PER_K * weather.gradient(o + t * chord)
        k_perp = k - np.einsum("ij,ij->i", k, c)[:, None] * c
        # ds = L dt and (L - s) = L (1 - t).
        out -= (w * (1.0 - t) * length**2)[:, None] * k_perp
    return out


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
        still, isothermal air.
    **settings
        Other :class:`Weather` fields (``up``, the correlations) the file does not hold.

    Returns
    -------
    Weather
    """
    from dishsurf.io.epoch import epoch_weather

    kw = epoch_weather(meta)
    kw.pop("temperature_c", None)
    return Weather(**kw, **settings)
