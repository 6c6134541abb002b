"""Refraction along the sight lines: the bend a temperature gradient gives, and its correction.

Air's refractive index falls as it warms: ``dn/dT = -(n - 1) / T``, with ``n - 1 =
2.78e-4`` for visible light at 15 C and 1013.25 hPa (Edlen), so :data:`DN_DT_PER_K` =
-9.6e-7 /K there; ``n - 1`` goes as the density ``P / T``, so an epoch's ``dn/dT``
as ``P / T^2`` (:attr:`Weather.dn_dt_per_k`: 0 C at 800 hPa gives 0.88 times it).
The pressure falls with height too: ``dn/dh = dn/dT (dT/dh + g M / R)``, the
hydrostatic term ``g M / R`` = 0.0342 K/m (:data:`HYDROSTATIC_K_PER_M`) acting as
a permanent vertical gradient that bends the sight lines in isothermal air and
cancels between two epochs only at the same elevation.

A ray bends toward the denser (colder) air with curvature vector ``k = grad(n)_perp
/ n ~ dn/dT * grad(T)_perp`` (the part across the ray). A ray from the camera (``s =
0``) that reaches a target at ``s = L`` leaves the camera along ``c - (1/L) int_0^L
(L - s) k(s) ds`` (``c`` the chord's direction), so the camera
sees the target displaced across the chord by::

    delta = - int_0^L (L - s) k_perp(s) ds          (m, at the target's range)

which for a uniform gradient ``G`` across the line is ``|dn/dT| G L^2 / 2``: 0.11 mm
for 48 m at 0.1 K/m, 0.8 um for a 4 m line to a drift reference (:func:`bend_m`).
The field here is ``grad T = (g_v (1 + h / H) + g M / R) up + g_r r_hat``: a
vertical gradient ``g_v`` (``up`` the dish-frame unit vector of the local vertical, ``h = x . up``,
:func:`local_up`) whose change with height (``H``, a truth's, which no correction
knows) is optional, and a radial one ``g_r`` from the dish axis (``r_hat`` in the
aperture plane). The integral is taken by 8-point Gauss-Legendre.

The correction
--------------
An epoch records the gradients its sensors read (``epoch.json``:
``vertical_gradient_k_per_m``, ``radial_gradient_k_per_m`` and the sensors' 1-sigma
per component ``gradient_sigma_k_per_m``; :func:`recorded_weather`). Only the change
since the reference epoch reaches the offsets: :func:`refraction_correction` gives
the image shift those gradients predict now minus the one they predict at the
reference, the hydrostatic term's change of direction between the two elevations
included (subtracted from the offsets before the drift fit, whose 1 m references
bend by microns) and the bend of the sensors' error (the floor added to the
offsets' sigmas). ``dn/dT`` takes the epoch's ``temperature_c`` and
``pressure_hpa`` (default the standard 1013.25 hPa: a site at 2000 m, ~800 hPa,
should record its pressure, or the bends are taken 27 % too large). An epoch with
neither gradient nor sigma fields beside one that has them is isothermal air at its
elevation (the note says "not recorded"); a pair with none is not corrected at all,
the hydrostatic bend included. Simulated readings (:mod:`dishsurf.simulate.readings`) and
measured frames (:func:`dishsurf.photogrammetry.epoch.target_displacements`) both
correct through it.

Examples
--------
>>> w = Weather(vertical_gradient_k_per_m=0.1, hydrostatic_k_per_m=0.0)
>>> shift = apparent_shift_m(w, (0.0, 0.0, 0.0), [[48.0, 0.0, 0.0]])
>>> round(float(shift[0, 2]) * 1e3, 3)  # mm, toward the warm side (up)
0.111
>>> shift = apparent_shift_m(Weather(), (0.0, 0.0, 0.0), [[48.0, 0.0, 0.0]])
>>> round(float(shift[0, 2]) * 1e3, 4)  # mm: isothermal air, the pressure's fall alone
0.038
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dishsurf.errors import InputError

__all__ = [
    "DN_DT_PER_K",
    "GRADIENT_FIELDS",
    "GRADIENT_SIGMA_FIELD",
    "HYDROSTATIC_K_PER_M",
    "N_MINUS_1_STANDARD",
    "PRESSURE_FIELD",
    "STANDARD_PRESSURE_HPA",
    "STANDARD_TEMPERATURE_C",
    "Weather",
    "apparent_shift_m",
    "bend_m",
    "epoch_air",
    "local_up",
    "recorded_weather",
    "refraction_correction",
    "refraction_px",
]

#: n - 1 of visible light at :data:`STANDARD_TEMPERATURE_C` and
#: :data:`STANDARD_PRESSURE_HPA` (Edlen).
N_MINUS_1_STANDARD = 2.78e-4
STANDARD_TEMPERATURE_C = 15.0
STANDARD_PRESSURE_HPA = 1013.25
_KELVIN = 273.15
# dn/dT = -(n - 1)/T at 15 C, 1013.25 hPa, 1/K (Weather.dn_dt_per_k: at its T and P).
DN_DT_PER_K = -N_MINUS_1_STANDARD / (STANDARD_TEMPERATURE_C + _KELVIN)
#: ``g M / R``, K/m: the pressure's fall with height gives ``dn/dh = dn/dT (dT/dh +
#: g M / R)``, as a vertical temperature gradient of this size would (dry air).
HYDROSTATIC_K_PER_M = 9.80665 * 0.0289644 / 8.314462618

#: The gradients an ``epoch.json`` may record, K/m.
GRADIENT_FIELDS = ("vertical_gradient_k_per_m", "radial_gradient_k_per_m")
#: The recorded gradients' 1-sigma per component, K/m.
GRADIENT_SIGMA_FIELD = "gradient_sigma_k_per_m"
#: The site pressure an ``epoch.json`` may record, hPa (else the telescope's setting).
PRESSURE_FIELD = "pressure_hpa"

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
        Unit vector of the local vertical (default the dish axis: at zenith;
        :func:`local_up` at an elevation).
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
    temperature_c, pressure_hpa : float, C and hPa
        The air's temperature and pressure: ``dn/dT = -(n - 1) / T`` with ``n - 1``
        proportional to ``P / T`` (:attr:`dn_dt_per_k`).
    hydrostatic_k_per_m : float, K/m
        The vertical temperature gradient equivalent to the pressure's fall with
        height (:data:`HYDROSTATIC_K_PER_M`; 0: the temperature gradients alone).
        Always there in real air: it cancels between two epochs only at the same
        elevation.
    """

    vertical_gradient_k_per_m: float = 0.0
    radial_gradient_k_per_m: float = 0.0
    up: tuple = (0.0, 0.0, 1.0)
    vertical_scale_height_m: float = math.inf
    turbulence_px: float = 0.0
    exposure_interval_s: float = 0.5
    correlation_time_s: float = 1.0
    correlation_angle_rad: float = math.radians(3.0)
    temperature_c: float = STANDARD_TEMPERATURE_C
    pressure_hpa: float = STANDARD_PRESSURE_HPA
    hydrostatic_k_per_m: float = HYDROSTATIC_K_PER_M

    def __post_init__(self):
        up = np.asarray(self.up, dtype=float)
        if up.shape != (3,) or not np.isclose(np.linalg.norm(up), 1.0, atol=1e-6):
            raise InputError(f"up must be a unit 3-vector, got {self.up!r}")
        if not (math.isfinite(self.temperature_c) and -90.0 < self.temperature_c < 70.0):
            raise InputError(f"temperature_c must be -90 to 70 C, got {self.temperature_c!r}")
        if not (math.isfinite(self.pressure_hpa) and self.pressure_hpa > 0):
            raise InputError(f"pressure_hpa must be a number > 0 hPa, got {self.pressure_hpa!r}")
        for name in ("vertical_gradient_k_per_m", "radial_gradient_k_per_m", "hydrostatic_k_per_m"):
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

    @property
    def still(self):
        """No temperature gradient and no hydrostatic term: nothing bends."""
        return (
            self.vertical_gradient_k_per_m == 0
            and self.radial_gradient_k_per_m == 0
            and self.hydrostatic_k_per_m == 0
        )

    @property
    def dn_dt_per_k(self):
        """``dn/dT = -(n - 1) / T`` at this air's temperature and pressure, 1/K.

        ``n - 1`` scales as the density ``P / T``, so ``dn/dT`` as ``P / T^2``.
        """
        t0 = STANDARD_TEMPERATURE_C + _KELVIN
        t = self.temperature_c + _KELVIN
        return DN_DT_PER_K * (self.pressure_hpa / STANDARD_PRESSURE_HPA) * (t0 / t) ** 2

    def gradient(self, xyz_m):
        """The equivalent ``grad T`` at points, K/m, (N, 3): the temperature gradients
        and the hydrostatic term along ``up`` (``grad n = dn/dT`` times this)."""
        p = np.asarray(xyz_m, dtype=float)
        up = np.asarray(self.up, dtype=float)
        g_v = self.vertical_gradient_k_per_m * (1.0 + (p @ up) / self.vertical_scale_height_m)
        g_v = g_v + self.hydrostatic_k_per_m
        r = np.hypot(p[..., 0], p[..., 1])
        r_hat = np.zeros_like(p)
        on = r > 1e-9
        r_hat[on, 0] = p[on, 0] / r[on]
        r_hat[on, 1] = p[on, 1] / r[on]
        return g_v[..., None] * up + self.radial_gradient_k_per_m * r_hat


def local_up(elevation_deg, *, x_axis_raises_elevation=True):
    """The local vertical in the dish frame at an elevation.

    With ``x_axis_raises_elevation`` a right-handed turn about +x raises the dish
    axis, so that -y points up at the horizon (gravity along +y, as
    :mod:`dishsurf.structure.loads` has it): ``up = (0, -s cos el, sin el)``,
    ``s = +1`` (``-1`` when -x raises the elevation).

    Parameters
    ----------
    elevation_deg : float, deg
        0-90.
    x_axis_raises_elevation : bool
        The telescope frame's setting (``tel.frame.x_axis_raises_elevation``).

    Returns
    -------
    (3,) tuple of float

    Examples
    --------
    >>> [round(v, 6) for v in local_up(90.0)], [round(v, 6) for v in local_up(0.0)]
    ([0.0, -0.0, 1.0], [0.0, -1.0, 0.0])
    """
    el = float(elevation_deg)
    if not (math.isfinite(el) and 0.0 <= el <= 90.0):
        raise InputError(f"elevation_deg = {elevation_deg!r}: expected 0 to 90 deg")
    s = 1.0 if x_axis_raises_elevation else -1.0
    r = math.radians(el)
    return (0.0, -s * math.cos(r), math.sin(r))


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
        k = weather.dn_dt_per_k * weather.gradient(o + t * chord)
        k_perp = k - np.einsum("ij,ij->i", k, c)[:, None] * c
        # ds = L dt and (L - s) = L (1 - t).
        out -= (w * (1.0 - t) * length**2)[:, None] * k_perp
    return out


def refraction_px(camera, weather, xyz_m):
    """Image shift refraction gives points seen by ``camera`` in ``weather``, px.

    Parameters
    ----------
    camera : dishsurf.camera.model.Camera
        The camera (its centre is the sight lines' origin).
    weather : Weather
        The gradients.
    xyz_m : (K, 3) ndarray, m
        The points, dish frame.

    Returns
    -------
    (K, 2) ndarray, px
        ``project(x + delta) - project(x)`` (:func:`apparent_shift_m`).
    """
    xyz = np.asarray(xyz_m, dtype=float).reshape(-1, 3)
    if weather.still:
        return np.zeros((len(xyz), 2))
    shift = apparent_shift_m(weather, camera.pose.centre_m, xyz)
    return camera.project(xyz + shift) - camera.project(xyz)


def refraction_correction(
    camera,
    xyz_m,
    now,
    reference,
    *,
    sigma_now_k_per_m=0.0,
    sigma_reference_k_per_m=0.0,
    relative_sigma=0.0,
):
    """The offsets' refraction the recorded gradients predict, and the floor of its error.

    Parameters
    ----------
    camera : dishsurf.camera.model.Camera
        As calibrated (the reference epoch's camera: the correction is taken at the
        design positions, where the offsets are read).
    xyz_m : (K, 3) ndarray, m
        The points (targets and reference targets), dish frame.
    now, reference : Weather
        The gradients each epoch recorded.
    sigma_now_k_per_m, sigma_reference_k_per_m : float, K/m
        1-sigma of each recorded gradient component of each epoch, independent: the
        bend of a vertical and of a radial gradient of that size, in quadrature,
        is the floor.
    relative_sigma : float
        1-sigma of the gradient along a sight line relative to the recorded one
        (the field away from the sensors): that fraction of the predicted change
        joins the floor.

    Returns
    -------
    offset_px : (K, 2) ndarray, px
        ``refraction_px(now) - refraction_px(reference)``: subtract it from the
        offsets ``uv_epoch - uv_reference``.
    sigma_px : (K, 2) ndarray, px
        The floor per image axis, to add in quadrature to the offsets' sigmas.

    Examples
    --------
    >>> from dishsurf.camera.model import Camera, Intrinsics, pose_from_aim
    >>> intr = Intrinsics(focal_length_m=0.05, pixel_size_m=5e-6, width_px=2000,
    ...                   height_px=2000)
    >>> cam = Camera(intr, pose_from_aim([0, 0, 0], [0, 0, 30], up=(0, -1, 0)))
    >>> w = Weather(vertical_gradient_k_per_m=0.1, up=(0.0, -1.0, 0.0), hydrostatic_k_per_m=0)
    >>> still = Weather(hydrostatic_k_per_m=0.0)
    >>> du, floor = refraction_correction(cam, [[0.0, 0.0, 30.0]], w, still)
    >>> round(float(du[0, 1]), 4), float(floor.max())  # px: 43 um at 30 m, up (-v)
    (-0.0145, 0.0)
    """
    xyz = np.asarray(xyz_m, dtype=float).reshape(-1, 3)
    predicted = refraction_px(camera, now, xyz) - refraction_px(camera, reference, xyz)
    floor2 = (float(relative_sigma) * predicted) ** 2
    for sigma, weather in ((sigma_now_k_per_m, now), (sigma_reference_k_per_m, reference)):
        if sigma > 0:
            air = {
                "temperature_c": weather.temperature_c,
                "pressure_hpa": weather.pressure_hpa,
                "hydrostatic_k_per_m": 0.0,  # the sensors' error alone
            }
            for unit in (
                Weather(vertical_gradient_k_per_m=sigma, up=weather.up, **air),
                Weather(radial_gradient_k_per_m=sigma, **air),
            ):
                floor2 = floor2 + refraction_px(camera, unit, xyz) ** 2
    return predicted, np.sqrt(floor2)


def _number(meta, key):
    value = meta.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InputError(f"epoch.json {key} must be a finite number, got {value!r}")
    return float(value)


def recorded_weather(meta, *, x_axis_raises_elevation=True, pressure_hpa=None):
    """The air an epoch recorded and its gradients' 1-sigma, or None when it records none.

    Parameters
    ----------
    meta : dict
        ``epoch.json`` as read: :data:`GRADIENT_FIELDS` (K/m), optional
        :data:`GRADIENT_SIGMA_FIELD` (K/m, default 0), ``temperature_c`` (C, default
        15), :data:`PRESSURE_FIELD` (hPa) and ``elevation_deg``, which sets the local
        vertical (:func:`local_up`) and is needed whenever a gradient or its sigma is
        recorded (the hydrostatic term lies along it too).
    x_axis_raises_elevation : bool
        The telescope frame's setting.
    pressure_hpa : float, hPa, optional
        The site's pressure when the file records none (default
        :data:`STANDARD_PRESSURE_HPA`).

    Returns
    -------
    tuple or None
        ``(Weather, sigma_k_per_m)``: a gradient the file does not record is 0
        (isothermal); None: no gradient nor sigma recorded (files written before the
        fields existed).

    Raises
    ------
    InputError
        A field that is not a finite number, a negative sigma, or a gradient or sigma
        without ``elevation_deg``.

    Examples
    --------
    >>> recorded_weather({"elevation_deg": 45.0}) is None
    True
    >>> w, s = recorded_weather({"elevation_deg": 90.0, "vertical_gradient_k_per_m": 0.1,
    ...                          "gradient_sigma_k_per_m": 0.01, "temperature_c": 0.0})
    >>> w.vertical_gradient_k_per_m, w.radial_gradient_k_per_m, s, w.temperature_c
    (0.1, 0.0, 0.01, 0.0)
    """
    values = {k: _number(meta, k) for k in GRADIENT_FIELDS}
    sigma = _number(meta, GRADIENT_SIGMA_FIELD)
    given = [k for k, v in values.items() if v is not None]
    if sigma is not None:
        given.append(GRADIENT_SIGMA_FIELD)
    if not given:
        return None
    sigma = sigma or 0.0
    if sigma < 0:
        raise InputError(f"epoch.json {GRADIENT_SIGMA_FIELD} must be >= 0 K/m, got {sigma!r}")
    elevation = meta.get("elevation_deg")
    if elevation is None:
        raise InputError(
            f"epoch.json records {', '.join(given)} but no elevation_deg: "
            "the local vertical is unknown"
        )
    if isinstance(elevation, bool) or not isinstance(elevation, int | float):
        raise InputError(f"epoch.json elevation_deg must be a number, got {elevation!r}")
    return Weather(**epoch_air(meta, elevation, x_axis_raises_elevation, pressure_hpa),
                   **{k: v or 0.0 for k, v in values.items()}), sigma  # fmt: skip


def epoch_air(meta, elevation_deg, x_axis_raises_elevation=True, pressure_hpa=None):
    """The :class:`Weather` keywords of an epoch's air apart from its gradients.

    Parameters
    ----------
    meta : dict
        ``epoch.json`` as read (``temperature_c``, :data:`PRESSURE_FIELD`: optional).
    elevation_deg : float, deg
        Sets ``up`` (:func:`local_up`).
    x_axis_raises_elevation : bool
        The telescope frame's setting.
    pressure_hpa : float, hPa, optional
        The site's pressure when ``meta`` records none (default standard).

    Returns
    -------
    dict
        ``up``, ``temperature_c``, ``pressure_hpa``.
    """
    t = _number(meta, "temperature_c")
    p = _number(meta, PRESSURE_FIELD)
    if p is None:
        p = STANDARD_PRESSURE_HPA if pressure_hpa is None else float(pressure_hpa)
    return {
        "up": local_up(elevation_deg, x_axis_raises_elevation=x_axis_raises_elevation),
        "temperature_c": STANDARD_TEMPERATURE_C if t is None else t,
        "pressure_hpa": p,
    }
