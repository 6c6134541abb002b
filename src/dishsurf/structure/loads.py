"""Load laws of a large dish: gravity against elevation, temperature and wind.

Each load returns a deformation field (:mod:`dishsurf.structure.fields`): anything
with ``displacement(xyz_m) -> (N, 3)``, dish frame, m, built from normal, tangential
and rigid fields and :class:`~dishsurf.structure.fields.FocalChange` (points moved
along the design normal onto a paraboloid of another focal length). The laws are
shared by the measurement model, whose load modes are :func:`unit_gravity_modes`
(:func:`dishsurf.surface.modes.load_modes`), and by the simulated truth
(:func:`dishsurf.simulate.loads.load_case` sums the loads of one observing condition;
:func:`dishsurf.simulate.loads.perturbed` jitters them out of the modes' span).

Gravity
    The dish frame has +x along the elevation axis, so gravity acts in the y-z plane:
    ``g = g (cos el) y_hat - g (sin el) z_hat`` when a right-handed turn about +x
    raises the elevation (``-y`` is "up" at the horizon). Linear elasticity gives
    ``d(el) = (cos el - cos el0) A + (sin el - sin el0) B`` relative to the rigging
    elevation ``el0``, where the panels were set: ``A`` is the response to a unit side
    load along +y, ``B`` to a unit axial load along -z. Both fields are mirror
    symmetric about the y-z plane, ``d(-x, y, z) = M d(x, y, z)`` with
    ``M = diag(-1, 1, 1)``, because the structure and the load are. In terms of the
    azimuth ``theta`` from +x, ``theta -> pi - theta`` under that mirror, so a symmetric
    scalar (the normal component, the radial-in-surface component) holds
    ``cos(m theta)`` for even ``m`` and ``sin(m theta)`` for odd ``m`` (Zernike (n, m)
    with even ``m >= 0`` or odd ``m < 0``); the azimuthal-in-surface component, whose
    unit vector flips under the mirror, holds the opposite set; a rigid part holds
    only a translation in y-z and a rotation about x.

    Each of ``A`` and ``B`` is, after von Hoerner's homology principle that the
    Effelsberg 100 m and the GBT were designed by: a best-fit-paraboloid change
    (focal length, vertex shift in y-z, axis tilt about x) carrying most of the
    normal deviation; a smaller residual of symmetric low-order Zernike terms
    (astigmatism ``cos 2 theta`` from the elevation bearings on the x axis, coma
    ``sin theta`` from the side load, trefoil, spherical) and a smooth random part,
    made symmetric by averaging a random pattern with its mirror image; and an
    in-surface part. Published behaviour of 64-110 m dishes without active-surface
    correction (Effelsberg 100 m, Hachenberg et al. 1973 and later holography; GBT
    100 m, Prestage et al. 2009 and Hunter et al. 2011, whose finite-element gravity
    model is the bulk of the active-surface look-up table; Tianma 65 m and SRT 64 m,
    whose active surfaces were built to remove the gravity deformation) is of order
    1 mm RMS away from the rigging elevation, most of it removed by refocusing (a
    best-fit paraboloid), leaving a few tenths of a mm. These are order-of-magnitude
    figures, not a quotation of any one paper; the defaults give, for a dish like the
    QTT 110 m (F = 36.3 m, D = 110 m, hub 6 m, rigging 45 deg), 1.47 mm RMS of
    normal deviation at the horizon and 1.18 mm at the zenith, 0.36 and 0.32 mm after
    a best-fit paraboloid (0.73 and 0.23 mm at 15 deg; see
    :meth:`GravityLoad.deviation_rms_m`). Every amplitude is a parameter.

Temperature
    A uniform change ``dT`` scales a steel structure by ``alpha dT`` (``alpha = 1.2e-5
    / K``), so the reflector stays a paraboloid of focal length ``F (1 + alpha dT)``
    (:class:`FocalChange`), the vertex moving by ``alpha dT`` times its height above the
    point the structure grows from (zero by default: the hub, where the cameras are,
    is the reference). A linear gradient across the aperture (K/m, in x and y) makes
    the warmer side's focal length longer: coma and secondary coma along the gradient
    (a refit absorbs most of the plain coma), of a stated normal RMS per kelvin of
    difference across the diameter; a front-to-back difference (K) bends the backup
    structure: defocus with some spherical aberration. Measured thermal surface
    errors of large dishes in sunshine are of order 0.1-0.3 mm for a few kelvin (GBT,
    Effelsberg): the defaults, 0.08 mm per K across the aperture (0.24 mm RMS, 0.20 mm
    after a best fit, for 3 K) and 0.1 mm per K front to back (0.06 mm after a best
    fit), are order-of-magnitude choices.

Wind
    A deformation proportional to the dynamic pressure, ``v**2``, of fixed low-order
    shape in the frame of the wind (tilt, defocus, astigmatism and coma along the
    wind, the windward edge pushed in most), of normal RMS ``rms_per_speed2_m v**2``
    over the disc. The default, 1e-6 m / (m/s)**2, gives 0.1 mm at 10 m/s (0.05 mm
    after a best fit), an order-of-magnitude choice for 100 m class dishes.

Examples
--------
>>> load = GravityLoad(36.3, 55.0, 45.0, hub_radius_m=6.0)
>>> load.deviation_rms_m(45.0)
0.0
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys
import threading
from collections import OrderedDict
from dataclasses import KW_ONLY, dataclass
from functools import cached_property

import numpy as np

from dishsurf import cache as _cache
from dishsurf.errors import InputError
from dishsurf.geometry import paraboloid
from dishsurf.geometry.paraboloid import normals, sag
from dishsurf.structure import description as _description
from dishsurf.structure import fields as _fields
from dishsurf.structure import patterns as _patterns
from dishsurf.structure import zernike as _zernike
from dishsurf.structure.fields import (
    DeformationField,
    FocalChange,
    NormalField,
    RigidMotion,
    ScaledField,
    SumField,
    TangentialField,
    normal_component,
)
from dishsurf.structure.patterns import ConstantPattern, RandomSmoothPattern, normalisation_sample
from dishsurf.structure.zernike import ZernikePattern
from dishsurf.validate import finite as _finite
from dishsurf.validate import positive as _positive
from dishsurf.validate import surface_points as _points

__all__ = [
    "STEEL_EXPANSION_PER_K",
    "GravityLoad",
    "GravityShapes",
    "RememberingField",
    "ThermalLoad",
    "WindLoad",
    "describe",
    "field_rms_m",
    "from_description",
    "paraboloid_residual",
    "unit_gravity_modes",
]

STEEL_EXPANSION_PER_K = 1.2e-5

# Shapes of the gravity responses. Paraboloid parts: share of the normal RMS of each
# of focal change, rotation about x, y and z translation, with the signs of a dish
# sagging under its load (side load along +y: it sags toward +y; axial load along -z:
# the vertex sinks and the rim sags more, a flatter dish of longer focal length).
_A_PARABOLOID = {"focal": 0.35, "rot_x": 0.6, "ty": 0.55, "tz": -0.3}
_B_PARABOLOID = {"focal": 0.8, "rot_x": 0.15, "ty": 0.1, "tz": -0.55}
# Symmetric Zernike residuals (n, m): even m >= 0 (cos) or odd m < 0 (sin).
_A_ZERNIKE = {(2, 2): 0.6, (3, -1): 0.5, (3, -3): 0.3, (4, 2): 0.25, (5, -1): 0.2}
_B_ZERNIKE = {(2, 2): 0.5, (4, 0): 0.5, (4, 4): 0.3, (3, -1): 0.15, (6, 0): 0.2}
# In-surface parts: (radial pattern, azimuthal pattern), the radial one symmetric and
# the azimuthal one antisymmetric; A's pair is a sideways sag growing with radius.
_A_TANGENTIAL = ((1, -1), (1, 1))
_B_TANGENTIAL = ((2, 2), (2, -2))
# Wind shape in the wind frame: (n, m>=0) -> weight (normalised to unit RMS).
_WIND_SHAPE = {(1, 1): 0.5, (2, 0): 0.35, (2, 2): 0.45, (3, 1): 0.55, (3, 3): 0.2}
_FRONT_TO_BACK = {(2, 0): 0.8, (4, 0): 0.6}
# Side-to-side gradient along +x (turned to +y by m -> -m): coma and secondary coma;
# a paraboloid refit absorbs most of the plain coma (a lateral shift and tilt).
_GRADIENT = {(3, 1): 0.6, (5, 1): 0.8}
# Points of the aperture sample for RMS normalisation and the deviation helpers.
_SAMPLE_POINTS = 4_000
_RANDOM_MODES = 100


# --------------------------------------------------------------------------- helpers


def _non_negative(name, value):
    v = _finite(name, value)
    if v < 0:
        raise InputError(f"{name} must be non-negative, got {value!r}")
    return v


def _elevation(value):
    v = _finite("elevation_deg", value)
    if not 0.0 <= v <= 90.0:
        raise InputError(f"elevation_deg must be within 0-90, got {value!r}")
    return v


def _pair(name, value):
    try:
        v = tuple(float(c) for c in value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be two numbers (x, y), got {value!r}") from None
    if len(v) != 2 or not all(math.isfinite(c) for c in v):
        raise InputError(f"{name} must be two finite numbers (x, y), got {value!r}")
    return v


def _aperture_points(focal_length_m, radius_m, hub_radius_m, n=_SAMPLE_POINTS):
    x, y = normalisation_sample(radius_m, inner_radius_m=hub_radius_m, n=n)
    return np.column_stack([x, y, sag(x, y, focal_length_m)])


def _rms(values):
    return float(np.sqrt(np.mean(np.square(values))))


def _mirrored_random(rng, parity, *, correlation_length_m, radius_m, hub_radius_m):
    """A random smooth pattern made (anti)symmetric in x, unit RMS on the aperture.

    The mirror image of ``cos(k . p + phi)`` is ``cos(Mk . p + phi)``, so averaging a
    draw with its mirror is again a random-feature pattern, with the mirrored
    wavevectors appended (and phases shifted by pi for the antisymmetric one).

    The base modes are drawn as :meth:`RandomSmoothPattern.draw` draws them (``2 M``
    normals, then ``M`` uniforms), without its normalisation, which only the
    mirrored sum needs: that halves the cosines a gravity response costs to build.
    """
    base_k = rng.standard_normal((_RANDOM_MODES, 2)) / correlation_length_m
    base_phases = rng.uniform(0.0, 2.0 * math.pi, _RANDOM_MODES)
    shift = 0.0 if parity > 0 else math.pi
    wavevectors = np.concatenate([base_k, base_k * np.array([-1.0, 1.0])])
    phases = np.concatenate([base_phases, base_phases + shift])
    raw = RandomSmoothPattern(wavevectors, phases, 1.0, correlation_length_m)
    x, y = normalisation_sample(radius_m, inner_radius_m=hub_radius_m)
    return RandomSmoothPattern(
        wavevectors, phases, 1.0 / _rms(raw.values(x, y)), correlation_length_m
    )


def _zernike_part(shape, amplitude_m, focal_length_m, radius_m):
    norm = math.sqrt(sum(w * w for w in shape.values()))
    return [
        NormalField(
            amplitude_m * w / norm, ZernikePattern(n, m, radius_m), focal_length_m=focal_length_m
        )
        for (n, m), w in shape.items()
    ]


_PARABOLOID_KEYS = ("focal", "rot_x", "ty", "tz")


def _symmetric(m):
    """Whether Zernike ``(n, m)`` is mirror symmetric in x (even m >= 0 or odd m < 0)."""
    return (m >= 0) == (m % 2 == 0)


def _paraboloid_table(name, value):
    items = value.items() if isinstance(value, dict) else value
    try:
        table = tuple((str(k), float(w)) for k, w in items)
    except (TypeError, ValueError):
        raise InputError(
            f"{name} must map focal, rot_x, ty, tz to weights, got {value!r}"
        ) from None
    if sorted(k for k, _ in table) != sorted(_PARABOLOID_KEYS):
        raise InputError(f"{name} must give exactly {', '.join(_PARABOLOID_KEYS)}, got {value!r}")
    if not all(math.isfinite(w) for _, w in table) or not any(w for _, w in table):
        raise InputError(f"{name} weights must be finite and not all zero, got {value!r}")
    return table


def _zernike_table(name, value):
    if isinstance(value, dict):
        items = [(*k, w) for k, w in value.items()]
    else:
        items = list(value)
    try:
        table = tuple((int(n), int(m), float(w)) for n, m, w in items)
    except (TypeError, ValueError):
        raise InputError(f"{name} must map (n, m) to weights, got {value!r}") from None
    if not table:
        raise InputError(f"{name} must hold at least one term")
    for n, m, w in table:
        if n < 0 or abs(m) > n or (n - m) % 2 or not math.isfinite(w):
            raise InputError(f"{name}: Zernike ({n}, {m}) with weight {w} is not a valid term")
        if not _symmetric(m):
            raise InputError(
                f"{name}: Zernike ({n}, {m}) is not mirror symmetric about the y-z plane "
                "(a gravity response needs even m >= 0 or odd m < 0)"
            )
    if len({(n, m) for n, m, _ in table}) != len(table) or not any(w for *_, w in table):
        raise InputError(f"{name} must hold distinct terms, not all of weight 0, got {value!r}")
    return table


def _tangential_table(name, value):
    try:
        (nr, mr), (na, ma) = ((int(a), int(b)) for a, b in value)
    except (TypeError, ValueError):
        raise InputError(
            f"{name} must be ((n, m) radial, (n, m) azimuthal), got {value!r}"
        ) from None
    for n, m in ((nr, mr), (na, ma)):
        if n < 0 or abs(m) > n or (n - m) % 2:
            raise InputError(f"{name}: Zernike ({n}, {m}) is not a valid term")
    if not _symmetric(mr) or _symmetric(ma):
        raise InputError(
            f"{name}: the radial pattern must be mirror symmetric (even m >= 0 or odd m < 0) "
            f"and the azimuthal one antisymmetric, got {value!r}"
        )
    return ((nr, mr), (na, ma))


@dataclass(frozen=True)
class GravityShapes:
    """The shape tables of the gravity responses ``A`` (side load) and ``B`` (axial).

    The default tables are the measurement model's (module docstring); a simulated
    truth passes others (:data:`dishsurf.simulate.truth.TRUE_GRAVITY_SHAPES`). Every
    term must be mirror symmetric about the y-z plane, as the structure and the load
    are; the tables are normalised to the parts' RMS by :class:`GravityLoad`, so only
    the ratios of the weights count.

    Parameters
    ----------
    a_paraboloid, b_paraboloid : dict or sequence of (str, float)
        Weights of ``focal``, ``rot_x``, ``ty``, ``tz`` in the best-fit-paraboloid part.
    a_zernike, b_zernike : dict or sequence of (int, int, float)
        ``(n, m) -> weight`` of the Zernike residual (even m >= 0 or odd m < 0).
    a_tangential, b_tangential : ((int, int), (int, int))
        Zernike ``(n, m)`` of the radial (symmetric) and the azimuthal (antisymmetric)
        low-order in-surface pattern.

    Examples
    --------
    >>> GravityShapes() == GravityShapes(a_zernike={(2, 2): 0.6, (3, -1): 0.5,
    ...     (3, -3): 0.3, (4, 2): 0.25, (5, -1): 0.2})
    True
    """

    _: KW_ONLY
    a_paraboloid: tuple = tuple(_A_PARABOLOID.items())
    b_paraboloid: tuple = tuple(_B_PARABOLOID.items())
    a_zernike: tuple = tuple((*k, w) for k, w in _A_ZERNIKE.items())
    b_zernike: tuple = tuple((*k, w) for k, w in _B_ZERNIKE.items())
    a_tangential: tuple = _A_TANGENTIAL
    b_tangential: tuple = _B_TANGENTIAL

    def __post_init__(self):
        for name in ("a_paraboloid", "b_paraboloid"):
            object.__setattr__(self, name, _paraboloid_table(name, getattr(self, name)))
        for name in ("a_zernike", "b_zernike"):
            object.__setattr__(self, name, _zernike_table(name, getattr(self, name)))
        for name in ("a_tangential", "b_tangential"):
            object.__setattr__(self, name, _tangential_table(name, getattr(self, name)))

    def tables(self, which):
        """``(paraboloid dict, Zernike dict, tangential pair)`` of ``"a"`` or ``"b"``."""
        if which not in ("a", "b"):
            raise InputError(f"which must be 'a' or 'b', got {which!r}")
        parabola = dict(getattr(self, f"{which}_paraboloid"))
        zernike = {(n, m): w for n, m, w in getattr(self, f"{which}_zernike")}
        return parabola, zernike, getattr(self, f"{which}_tangential")


_MODEL_SHAPES = GravityShapes()


@dataclass(frozen=True)
class GravityLoad:
    """Gravity deformation against elevation, zero at the rigging elevation.

    ``d(el) = (cos el - cos el0) A + (sin el - sin el0) B`` (module docstring), with
    ``A`` (side load) and ``B`` (axial load) mirror symmetric about the y-z plane and
    built deterministically from ``seed``.

    Parameters
    ----------
    focal_length_m : float, m
        Design focal length.
    radius_m : float, m
        Aperture radius (the Zernike disc and the RMS normalisation).
    rigging_elevation_deg : float, deg
        Elevation ``el0`` at which the panels were set, 0-90.
    hub_radius_m : float, m
        Inner radius of the surface the RMS values are taken over.
    paraboloid_rms_m : float, m
        Normal RMS of the best-fit-paraboloid part of each of ``A`` and ``B``.
    residual_rms_m : float, m
        Normal RMS of the residual (Zernike plus random) of each of ``A`` and ``B``.
    random_share : float
        Fraction (0-1) of the residual's mean square that is random.
    tangential_rms_m : float, m
        RMS of the in-surface displacement magnitude of each of ``A`` and ``B``, half
        of its mean square low-order and half random.
    correlation_length_m : float, m, optional
        Correlation length of the random parts; ``radius_m / 4`` by default.
    seed : int
        Seed of the random parts.
    shapes : GravityShapes, optional
        The shape tables; None (or tables equal to the default) for the measurement
        model's own, :class:`GravityShapes` ``()``.
    x_axis_raises_elevation : bool
        True when a right-handed turn about +x raises the elevation (gravity along +y
        at the horizon); False mirrors the fields in y.

    Examples
    --------
    >>> g = GravityLoad(36.3, 55.0, 45.0)
    >>> round(g.factors(90.0)[0], 6), round(g.factors(90.0)[1], 6)
    (-0.707107, 0.292893)
    """

    focal_length_m: float
    radius_m: float
    rigging_elevation_deg: float
    _: KW_ONLY
    hub_radius_m: float = 0.0
    paraboloid_rms_m: float = 2.8e-3
    residual_rms_m: float = 0.55e-3
    random_share: float = 0.5
    tangential_rms_m: float = 0.5e-3
    correlation_length_m: float | None = None
    seed: int = 0
    x_axis_raises_elevation: bool = True
    shapes: GravityShapes | None = None

    def __post_init__(self):
        for name in ("focal_length_m", "radius_m"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        object.__setattr__(self, "rigging_elevation_deg", _elevation(self.rigging_elevation_deg))
        for name in ("hub_radius_m", "paraboloid_rms_m", "residual_rms_m", "tangential_rms_m"):
            object.__setattr__(self, name, _non_negative(name, getattr(self, name)))
        if not self.hub_radius_m < self.radius_m:
            raise InputError(f"hub_radius_m must be below radius_m, got {self.hub_radius_m}")
        share = _non_negative("random_share", self.random_share)
        if share > 1:
            raise InputError(f"random_share must be within 0-1, got {self.random_share!r}")
        object.__setattr__(self, "random_share", share)
        length = self.correlation_length_m
        length = (
            self.radius_m / 4.0 if length is None else _positive("correlation_length_m", length)
        )
        object.__setattr__(self, "correlation_length_m", length)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer):
            raise InputError(f"seed must be an integer, got {self.seed!r}")
        object.__setattr__(self, "seed", int(self.seed))
        object.__setattr__(self, "x_axis_raises_elevation", bool(self.x_axis_raises_elevation))
        shapes = self.shapes
        if isinstance(shapes, dict):  # from a description
            shapes = GravityShapes(**shapes)
        if shapes is not None and not isinstance(shapes, GravityShapes):
            raise InputError(f"shapes must be GravityShapes or None, got {type(shapes).__name__}")
        # The model's own tables are stored as None: one load, one description.
        object.__setattr__(self, "shapes", None if shapes == _MODEL_SHAPES else shapes)

    def factors(self, elevation_deg):
        """The weights ``(cos el - cos el0, sin el - sin el0)`` of ``A`` and ``B``.

        Parameters
        ----------
        elevation_deg : float, deg
            Elevation, 0-90.

        Returns
        -------
        tuple of float
        """
        el, el0 = math.radians(_elevation(elevation_deg)), math.radians(self.rigging_elevation_deg)
        return math.cos(el) - math.cos(el0), math.sin(el) - math.sin(el0)

    @cached_property
    def components(self):
        """The fields ``(A, B)``: responses to unit side and axial loads.

        Returns
        -------
        tuple of SumField
        """
        rng = np.random.default_rng(self.seed)
        pts = _aperture_points(self.focal_length_m, self.radius_m, self.hub_radius_m)
        if self.shapes is None:  # the module's tables themselves: bit for bit as before
            tables = (
                (_A_PARABOLOID, _A_ZERNIKE, _A_TANGENTIAL),
                (_B_PARABOLOID, _B_ZERNIKE, _B_TANGENTIAL),
            )
        else:
            tables = (self.shapes.tables("a"), self.shapes.tables("b"))
        fields = tuple(self._response(rng, pts, *t) for t in tables)
        if not self.x_axis_raises_elevation:
            fields = tuple(_flip_y(f) for f in fields)
        return fields

    def _response(self, rng, pts, parabola, zernike, tangential):
        f, r, hub = self.focal_length_m, self.radius_m, self.hub_radius_m
        # Unit-coefficient parts, scaled so each has its share of the normal RMS, then
        # the whole paraboloid part rescaled (the parts are not orthogonal).
        units = {
            "focal": FocalChange(1e-3, focal_length_m=f),
            "rot_x": RigidMotion(rotation_rad=(1e-5, 0.0, 0.0)),
            "ty": RigidMotion((0.0, 1e-3, 0.0)),
            "tz": RigidMotion((0.0, 0.0, 1e-3)),
        }
        norm = math.sqrt(sum(w * w for w in parabola.values()))
        coef = {k: parabola[k] / norm / _rms(normal_component(units[k], pts, f)) for k in units}
        trial = self._paraboloid(coef)
        rescale = self.paraboloid_rms_m / max(_rms(normal_component(trial, pts, f)), 1e-300)
        parts = [self._paraboloid({k: v * rescale for k, v in coef.items()})]
        low = self.residual_rms_m * math.sqrt(1.0 - self.random_share)
        parts += _zernike_part(zernike, low, f, r)
        random_kw = {"correlation_length_m": self.correlation_length_m, "radius_m": r}
        parts.append(
            NormalField(
                self.residual_rms_m * math.sqrt(self.random_share),
                _mirrored_random(rng, +1, hub_radius_m=hub, **random_kw),
                focal_length_m=f,
            )
        )
        half = self.tangential_rms_m / 2.0  # four equal quarters of the mean square
        (nr, mr), (na, ma) = tangential
        parts.append(
            TangentialField(
                half, ZernikePattern(nr, mr, r), half, ZernikePattern(na, ma, r), focal_length_m=f
            )
        )
        parts.append(
            TangentialField(
                half,
                _mirrored_random(rng, +1, hub_radius_m=hub, **random_kw),
                half,
                _mirrored_random(rng, -1, hub_radius_m=hub, **random_kw),
                focal_length_m=f,
            )
        )
        return SumField(tuple(parts))

    def _paraboloid(self, coef):
        return SumField(
            (
                FocalChange(coef["focal"] * 1e-3, focal_length_m=self.focal_length_m),
                RigidMotion(
                    (0.0, coef["ty"] * 1e-3, coef["tz"] * 1e-3),
                    (coef["rot_x"] * 1e-5, 0.0, 0.0),
                ),
            )
        )

    def at(self, elevation_deg):
        """The deformation at an elevation, relative to the rigging elevation.

        Parameters
        ----------
        elevation_deg : float, deg
            Elevation, 0-90.

        Returns
        -------
        SumField
            ``ScaledField(A, cos el - cos el0) + ScaledField(B, sin el - sin el0)``.
        """
        ca, sb = self.factors(elevation_deg)
        a, b = self.components
        return SumField((ScaledField(a, ca), ScaledField(b, sb)))

    def deviation_rms_m(self, elevation_deg, *, best_fit=False, n_points=_SAMPLE_POINTS):
        """RMS normal deviation at an elevation, before or after a best-fit paraboloid.

        Parameters
        ----------
        elevation_deg : float, deg
            Elevation, 0-90.
        best_fit : bool
            False: RMS of the normal component of the displacement (about zero).
            True: RMS of what is left of it after a least-squares best-fit paraboloid
            (:func:`paraboloid_residual`).
        n_points : int
            Points of the equal-area aperture sample (hub excluded).

        Returns
        -------
        float, m
        """
        return field_rms_m(
            self.at(elevation_deg),
            focal_length_m=self.focal_length_m,
            radius_m=self.radius_m,
            hub_radius_m=self.hub_radius_m,
            best_fit=best_fit,
            n_points=n_points,
        )


def field_rms_m(
    field, *, focal_length_m, radius_m, hub_radius_m=0.0, best_fit=False, n_points=_SAMPLE_POINTS
):
    """RMS normal deviation of a field over the aperture, before or after a best fit.

    Parameters
    ----------
    field : DeformationField
        The deformation.
    focal_length_m : float, m
        Design focal length.
    radius_m : float, m
        Aperture radius.
    hub_radius_m : float, m
        Inner radius of the surface.
    best_fit : bool
        Whether to take the residual after a least-squares best-fit paraboloid
        (:func:`paraboloid_residual`) instead of the raw normal component.
    n_points : int
        Points of the equal-area aperture sample.

    Returns
    -------
    float, m
    """
    pts = _aperture_points(focal_length_m, radius_m, hub_radius_m, n=n_points)
    dn = normal_component(field, pts, focal_length_m)
    if not best_fit:
        return _rms(dn)
    if not np.any(dn):  # nothing moved: a fit would only return rounding
        return 0.0
    return _rms(paraboloid_residual(dn, pts, focal_length_m))


def paraboloid_residual(dn_m, xyz_m, focal_length_m):
    """Normal deviations minus their least-squares best-fit paraboloid, to first order.

    The paraboloid's terms are the design paraboloid moved by ``tx, ty, tz``, turned
    by ``rx, ry`` about the vertex, and refocused by ``dF``; their normal components
    at a point ``p`` with normal ``n`` are ``n_x, n_y, n_z``, ``(e_x x p) . n``,
    ``(e_y x p) . n`` and ``-n_z r**2 / (4 F**2)``. Linear in the deviation, this is
    the small-deformation form of a rigid best fit of the displaced points
    (:func:`dishsurf.surface.fit.fit_paraboloid`, which the structure does not
    need): for the load laws here the two RMS values agree to a few parts in 1e5.

    Parameters
    ----------
    dn_m : (N,) array_like, m
        Normal deviations at the points (positive toward the focus).
    xyz_m : (N, 3) array_like, m
        The points, on the design surface (dish frame).
    focal_length_m : float, m
        Design focal length ``F``.

    Returns
    -------
    (N,) ndarray, m
        The residual.

    Examples
    --------
    >>> pts = _aperture_points(10.0, 5.0, 0.0, n=200)
    >>> shift = normal_component(RigidMotion((0.0, 2e-4, 1e-3)), pts, 10.0)
    >>> bool(np.abs(paraboloid_residual(shift, pts, 10.0)).max() < 1e-15)
    True
    """
    pts = _points(xyz_m)
    f = _positive("focal_length_m", focal_length_m)
    dn = np.asarray(dn_m, dtype=float)
    if dn.shape != (len(pts),):
        raise InputError(f"dn_m must have shape ({len(pts)},), got {dn.shape}")
    n = normals(pts[:, 0], pts[:, 1], f)
    r2 = pts[:, 0] ** 2 + pts[:, 1] ** 2
    a = np.column_stack(
        [
            n,
            np.einsum("ij,ij->i", np.cross([1.0, 0.0, 0.0], pts), n),
            np.einsum("ij,ij->i", np.cross([0.0, 1.0, 0.0], pts), n),
            -n[:, 2] * r2 / (4.0 * f * f),
        ]
    )
    # Columns to unit norm: rotations (per rad) and translations (per m) differ by the
    # dish size, which would otherwise set lstsq's rank cut.
    a = a / np.linalg.norm(a, axis=0)
    coef, *_ = np.linalg.lstsq(a, dn, rcond=None)
    return dn - a @ coef


# Point sets a RememberingField keeps, and the largest it keeps (points): the panel
# samples of a qtt measurement are 7680 points (17280 at 3 x 3 per panel); at most
# ~8 MB per field.
_REMEMBER_SETS = 8
_REMEMBER_MAX_POINTS = 20_000


@dataclass(frozen=True, eq=False)
class RememberingField:
    """A fixed field that keeps its displacement at the last few point sets asked for.

    A measurement evaluates the same modes at the same points again and again: the
    actuators, the panel samples and the targets, for the value and for its sigma,
    every epoch. A gravity response costs about 600 cosines per point; looked up by
    the exact bytes of the points, a repeated request returns the values computed
    before, bit for bit (as a new array: callers may write to it).

    The remembered values and the lock that guards them belong to one process: a
    pickled field (a result sent back from a process pool) carries only ``field``
    and starts with an empty memory.

    Parameters
    ----------
    field : DeformationField
        The field; it must not change (the patterns of this package do not).
    """

    field: object

    def __post_init__(self):
        if not isinstance(self.field, DeformationField):
            raise InputError(
                f"field must have a displacement(xyz_m) method, got {type(self.field)}"
            )
        object.__setattr__(self, "_memo", OrderedDict())
        object.__setattr__(self, "_lock", threading.Lock())

    def __reduce__(self):
        # A lock does not pickle, and the memo is only a faster way to the same values.
        return (type(self), (self.field,))

    def displacement(self, xyz_m):
        """Displacement of surface points.

        Parameters
        ----------
        xyz_m : (N, 3) array_like, m
            Points on the design surface (dish frame).

        Returns
        -------
        (N, 3) ndarray, m
        """
        pts = np.ascontiguousarray(xyz_m, dtype=float)
        if pts.ndim != 2 or len(pts) > _REMEMBER_MAX_POINTS:
            return self.field.displacement(pts)
        key = (pts.shape, pts.tobytes())
        return self._remembered(key, lambda: self.field.displacement(pts))

    def normal_component(self, xyz_m, focal_length_m):
        """Normal component at surface points, remembered like the displacement.

        Parameters
        ----------
        xyz_m : (N, 3) array_like, m
            Points on the design surface (dish frame).
        focal_length_m : float, m
            Focal length of the design normals.

        Returns
        -------
        (N,) ndarray, m
        """
        pts = np.ascontiguousarray(xyz_m, dtype=float)
        f = float(focal_length_m)
        if pts.ndim != 2 or len(pts) > _REMEMBER_MAX_POINTS:
            return normal_component(self.field, pts, f)
        key = ("normal", f, pts.shape, pts.tobytes())
        return self._remembered(key, lambda: normal_component(self.field, pts, f))

    def _remembered(self, key, compute):
        with self._lock:
            found = self._memo.get(key)
            if found is not None:
                self._memo.move_to_end(key)
                return found.copy()
        value = np.asarray(compute(), dtype=float)
        with self._lock:
            self._memo[key] = value.copy()
            while len(self._memo) > _REMEMBER_SETS:
                self._memo.popitem(last=False)
        return value


@functools.lru_cache(maxsize=8)
def unit_gravity_modes(gravity, *, n_points=_SAMPLE_POINTS, cache_dir=None):
    """A gravity load's responses ``A`` and ``B``, each scaled to unit normal RMS.

    The RMS is taken on the equal-area sample of ``n_points`` over the surface (hub
    excluded); each mode keeps its in-surface and paraboloid parts and remembers its
    values at recent point sets (:class:`RememberingField`). The modes are fixed by
    the load, and building them costs some 30 million cosines (0.8-1.1 s on the
    2-core machine): they are kept in memory per process and load. On disk they are
    kept only when asked (:mod:`dishsurf.cache`: ``cache_dir``, or the folder
    ``$DISHSURF_CACHE_DIR``), as their exact :func:`describe` documents under a key of
    the load's parameters, ``n_points``, the numpy version and the source of the
    modules that build them; read back they take ~10 ms.

    Parameters
    ----------
    gravity : GravityLoad
        The load.
    n_points : int
        Points of the normalisation sample.
    cache_dir : path-like, optional
        Folder of the disk cache; ``$DISHSURF_CACHE_DIR`` when None (no disk cache
        when that is unset too).

    Returns
    -------
    (RememberingField, RememberingField)
        Coefficient = normal RMS, m.
    """

    def build():
        kw = {
            "focal_length_m": gravity.focal_length_m,
            "radius_m": gravity.radius_m,
            "hub_radius_m": gravity.hub_radius_m,
            "n_points": int(n_points),
        }
        return [
            describe(ScaledField(comp, 1.0 / field_rms_m(comp, **kw)))
            for comp in gravity.components
        ]

    modules = (sys.modules[__name__], _fields, _patterns, _zernike, _description, paraboloid)
    inputs = {
        "gravity": dataclasses.asdict(gravity),
        "n_points": int(n_points),
        "numpy": np.__version__,
        "code": _cache.source_fingerprint(*modules),
    }
    documents = _cache.cached_json("gravity-modes", inputs, build, folder=cache_dir)
    # Rebuilt from the documents whether they were read or just built, so that a
    # cached and a fresh basis are the same to the bit.
    return tuple(RememberingField(from_description(d)) for d in documents)


# --------------------------------------------------------------------------- thermal


@dataclass(frozen=True)
class ThermalLoad:
    """Uniform temperature change and linear gradients of the structure.

    Parameters
    ----------
    focal_length_m : float, m
        Design focal length.
    radius_m : float, m
        Aperture radius.
    expansion_per_k : float, 1/K
        Linear expansion coefficient of the structure (steel by default).
    support_offset_m : float, m
        Height of the vertex above the point the structure grows from (its vertex
        shift is ``alpha dT`` times this); 0 keeps the vertex on the hub.
    gradient_rms_per_k_m : float, m/K
        Normal RMS over the disc per kelvin of temperature difference across the
        diameter (``|gradient| * 2 radius``).
    front_to_back_rms_per_k_m : float, m/K
        Normal RMS over the disc per kelvin of front-to-back difference.

    Examples
    --------
    >>> t = ThermalLoad(36.3, 55.0)
    >>> round(t.focal_change_m(10.0), 9)
    0.004356
    """

    focal_length_m: float
    radius_m: float
    _: KW_ONLY
    expansion_per_k: float = STEEL_EXPANSION_PER_K
    support_offset_m: float = 0.0
    gradient_rms_per_k_m: float = 0.08e-3
    front_to_back_rms_per_k_m: float = 0.1e-3

    def __post_init__(self):
        for name in ("focal_length_m", "radius_m"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        for name in ("expansion_per_k", "gradient_rms_per_k_m", "front_to_back_rms_per_k_m"):
            object.__setattr__(self, name, _non_negative(name, getattr(self, name)))
        object.__setattr__(
            self, "support_offset_m", _finite("support_offset_m", self.support_offset_m)
        )

    def focal_change_m(self, delta_t_k):
        """Focal-length change ``alpha dT F`` of a uniform temperature change.

        Parameters
        ----------
        delta_t_k : float, K
            Temperature change.

        Returns
        -------
        float, m
        """
        return self.expansion_per_k * _finite("delta_t_k", delta_t_k) * self.focal_length_m

    def at(self, delta_t_k, *, gradient_k_per_m=(0.0, 0.0), front_to_back_k=0.0):
        """The thermal deformation.

        Parameters
        ----------
        delta_t_k : float, K
            Uniform temperature change from the rigging state.
        gradient_k_per_m : (2,) float, K/m
            Linear temperature gradient across the aperture, ``(dT/dx, dT/dy)``.
        front_to_back_k : float, K
            Front (reflector) minus back temperature of the backup structure.

        Returns
        -------
        SumField
            Focal change, vertex shift, gradient coma and front-to-back bending.
        """
        gx, gy = _pair("gradient_k_per_m", gradient_k_per_m)
        dt = _finite("delta_t_k", delta_t_k)
        ftb = _finite("front_to_back_k", front_to_back_k)
        f, r = self.focal_length_m, self.radius_m
        strain = self.expansion_per_k * dt
        # Across-diameter difference times the RMS per kelvin; the warmer side grows,
        # its focal length lengthens and its surface sinks: negative coma toward it.
        per = -self.gradient_rms_per_k_m * 2.0 * r
        parts = [
            FocalChange(strain * f, focal_length_m=f),
            RigidMotion((0.0, 0.0, strain * self.support_offset_m)),
        ]
        parts += _zernike_part(_GRADIENT, per * gx, f, r)
        parts += _zernike_part({(n, -m): w for (n, m), w in _GRADIENT.items()}, per * gy, f, r)
        parts += _zernike_part(_FRONT_TO_BACK, self.front_to_back_rms_per_k_m * ftb, f, r)
        return SumField(tuple(parts))


# ------------------------------------------------------------------------------ wind


@dataclass(frozen=True)
class WindLoad:
    """Wind deformation ``~ v**2`` of fixed low-order shape along the wind.

    Parameters
    ----------
    focal_length_m : float, m
        Design focal length.
    radius_m : float, m
        Aperture radius (Zernike disc).
    rms_per_speed2_m : float, m / (m/s)**2
        Normal RMS over the disc per squared wind speed.

    Examples
    --------
    >>> w = WindLoad(36.3, 55.0)
    >>> round(w.rms_m(10.0), 9)
    0.0001
    """

    focal_length_m: float
    radius_m: float
    _: KW_ONLY
    rms_per_speed2_m: float = 1.0e-6

    def __post_init__(self):
        for name in ("focal_length_m", "radius_m"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        object.__setattr__(
            self, "rms_per_speed2_m", _non_negative("rms_per_speed2_m", self.rms_per_speed2_m)
        )

    def rms_m(self, speed_m_s):
        """Normal RMS over the disc at a wind speed.

        Parameters
        ----------
        speed_m_s : float, m/s
            Wind speed.

        Returns
        -------
        float, m
        """
        return self.rms_per_speed2_m * _finite("speed_m_s", speed_m_s) ** 2

    def at(self, speed_m_s, azimuth_deg):
        """The wind deformation.

        Parameters
        ----------
        speed_m_s : float, m/s
            Wind speed.
        azimuth_deg : float, deg
            Azimuth in the aperture plane (from +x toward +y) of the windward edge,
            which is pushed in the most.

        Returns
        -------
        SumField
            Normal Zernike terms, each ``(n, m)`` shape turned to the wind as
            ``cos(m psi) Z(n, m) + sin(m psi) Z(n, -m)``.
        """
        psi = math.radians(_finite("azimuth_deg", azimuth_deg))
        amplitude = -self.rms_m(speed_m_s)  # pushed in: away from the focus
        norm = math.sqrt(sum(w * w for w in _WIND_SHAPE.values()))
        f, r = self.focal_length_m, self.radius_m
        parts = []
        for (n, m), w in _WIND_SHAPE.items():
            a = amplitude * w / norm
            parts.append(
                NormalField(a * math.cos(m * psi), ZernikePattern(n, m, r), focal_length_m=f)
            )
            if m:
                parts.append(
                    NormalField(a * math.sin(m * psi), ZernikePattern(n, -m, r), focal_length_m=f)
                )
        return SumField(tuple(parts))


# --------------------------------------------------------------------- mirror in y


def _flip_pattern_y(p):
    """``p(x, -y)`` as ``(pattern, sign)``."""
    if isinstance(p, ConstantPattern):
        return p, 1.0
    if isinstance(p, ZernikePattern):
        return p, -1.0 if p.m < 0 else 1.0  # sin(m theta) is odd in y, cos even
    if isinstance(p, RandomSmoothPattern):
        k = p.wavevectors_per_m * np.array([1.0, -1.0])
        return RandomSmoothPattern(k, p.phases_rad, p.scale, p.correlation_length_m), 1.0
    raise InputError(f"cannot mirror pattern of type {type(p).__name__}")


def _flip_y(field):
    """The mirror image ``M d(M p)`` in y, ``M = diag(1, -1, 1)``."""
    if isinstance(field, SumField):
        return SumField(tuple(_flip_y(f) for f in field.fields))
    if isinstance(field, ScaledField):
        return ScaledField(_flip_y(field.field), field.factor)
    if isinstance(field, FocalChange):
        return field
    if isinstance(field, RigidMotion):
        m = np.array([1.0, -1.0, 1.0])
        # A rotation vector is a pseudo-vector: it mirrors as -M w.
        return RigidMotion(field.translation_m * m, -field.rotation_rad * m, field.pivot_m * m)
    if isinstance(field, NormalField):
        p, s = _flip_pattern_y(field.pattern)
        return NormalField(s * field.amplitude_m, p, focal_length_m=field.focal_length_m)
    if isinstance(field, TangentialField):
        # e_r(Mp) = M e_r(p) but e_phi(Mp) = -M e_phi(p): the azimuthal sign flips.
        pr, sr = _flip_pattern_y(field.radial_pattern)
        pa, sa = _flip_pattern_y(field.azimuthal_pattern)
        return TangentialField(
            sr * field.radial_amplitude_m,
            pr,
            -sa * field.azimuthal_amplitude_m,
            pa,
            focal_length_m=field.focal_length_m,
        )
    raise InputError(f"cannot mirror field of type {type(field).__name__}")


# --------------------------------------------------------------------- descriptions

_LOAD_KINDS = {"gravity_load": GravityLoad, "thermal_load": ThermalLoad, "wind_load": WindLoad}


def describe(obj):
    """JSON-ready description ``{"kind": ..., "parameters": {...}}`` of a field or load.

    Fields are described by :func:`dishsurf.structure.description.describe` (a
    :class:`~dishsurf.structure.fields.FocalChange` as kind ``"FocalChange"``); loads
    by their parameters (kinds ``gravity_load``, ``thermal_load``, ``wind_load``),
    from which the identical, seeded load is rebuilt.

    Parameters
    ----------
    obj : DeformationField, GravityLoad, ThermalLoad or WindLoad
        What to describe.

    Returns
    -------
    dict

    Examples
    --------
    >>> describe(WindLoad(36.3, 55.0))["kind"]
    'wind_load'
    """
    for kind, cls in _LOAD_KINDS.items():
        if isinstance(obj, cls):
            return {"kind": kind, "parameters": dataclasses.asdict(obj)}
    return _description.describe(obj)


def from_description(description):
    """Rebuild a field or load from :func:`describe` output.

    Parameters
    ----------
    description : dict
        As returned by :func:`describe` (possibly through JSON).

    Returns
    -------
    DeformationField or load

    Examples
    --------
    >>> f = FocalChange(1e-3, focal_length_m=10.0)
    >>> from_description(describe(f)) == f
    True
    """
    if not isinstance(description, dict) or not isinstance(description.get("parameters"), dict):
        raise InputError("a description must be a dict with 'kind' and 'parameters'")
    kind, p = description.get("kind"), description["parameters"]
    try:
        if kind in _LOAD_KINDS:
            return _LOAD_KINDS[kind](**p)
        if kind == "FocalChange":
            return FocalChange(p["delta_f_m"], focal_length_m=p["focal_length_m"])
        if kind == "sum":
            return SumField(tuple(from_description(f) for f in p["fields"]))
        if kind == "scaled":
            return ScaledField(from_description(p["field"]), p["factor"])
    except (KeyError, TypeError) as err:
        raise InputError(f"description of kind {kind!r} is incomplete: {err}") from None
    return _description.from_description(description)
