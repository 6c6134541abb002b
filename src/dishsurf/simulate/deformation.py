"""Deformation fields of the reflector: known displacements for synthetic truth.

A *field* is a frozen dataclass with a method ``displacement(xyz_m) -> (N, 3)`` that
gives the 3-D displacement (dish frame, m) of surface points ``xyz_m`` (N, 3), which
are taken to lie on the design surface ``z = (x**2 + y**2) / (4F)``. Fields that need
the local surface normal use the ``x, y`` of each point only (the normal of the design
paraboloid there), so a point's ``z`` never changes its displacement except through
:class:`RigidMotion`.

A *pattern* is a frozen dataclass with ``values(x_m, y_m) -> ndarray``: a scalar
function on the aperture plane, dimensionless, which fields multiply by an amplitude.

Fields combine with :class:`SumField` and :class:`ScaledField`. The command line builds
them from short text specs with :func:`parse_deformation`; :func:`describe` turns any
field into a JSON-ready dict for truth files and :func:`from_description` rebuilds the
identical field from it.

Random fields (:func:`random_smooth_field`) are normalised on a fixed sample of the
aperture, :func:`normalisation_sample`, so their RMS there is the requested value to
rounding.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import KW_ONLY, dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from dishsurf.errors import InputError
from dishsurf.geometry.paraboloid import normals
from dishsurf.validate import finite as _finite
from dishsurf.validate import positive as _positive
from dishsurf.validate import surface_points as _points

__all__ = [
    "ConstantPattern",
    "DeformationField",
    "NormalField",
    "RandomSmoothPattern",
    "RigidMotion",
    "ScalarPattern",
    "ScaledField",
    "SumField",
    "TangentialField",
    "ZernikePattern",
    "describe",
    "from_description",
    "in_surface_component",
    "normal_component",
    "normalisation_sample",
    "parse_deformation",
    "random_smooth_field",
    "rotation_matrix",
    "tangent_frame",
]

_ARCSEC = math.pi / (180.0 * 3600.0)
_MM = 1e-3
# Size of the fixed aperture sample the random fields are normalised on: dense enough
# that the RMS on a fresh sample agrees to well under 1 % for L >= radius / 20.
_NORMALISATION_POINTS = 20_000
# Rows evaluated at once by the random pattern, to bound the (rows, modes) temporary.
_CHUNK = 16_384


@runtime_checkable
class DeformationField(Protocol):
    """Anything with ``displacement(xyz_m) -> (N, 3)`` (dish frame, m)."""

    def displacement(self, xyz_m) -> np.ndarray:
        """Displacement of surface points ``xyz_m`` (N, 3), m."""
        ...


@runtime_checkable
class ScalarPattern(Protocol):
    """Anything with ``values(x_m, y_m) -> ndarray``: a dimensionless aperture function."""

    def values(self, x_m, y_m) -> np.ndarray:
        """Pattern value at aperture positions ``x_m, y_m`` (broadcast), dimensionless."""
        ...


# --------------------------------------------------------------------------- helpers


def _vector3(name, value):
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be three numbers, got {value!r}") from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise InputError(f"{name} must be three finite numbers, got {value!r}")
    v = v.copy()
    v.flags.writeable = False
    return v


def _check_pattern(pattern):
    if not isinstance(pattern, ScalarPattern):
        raise InputError(f"pattern must have a values(x_m, y_m) method, got {type(pattern)}")


def _check_field(field):
    if not isinstance(field, DeformationField):
        raise InputError(f"field must have a displacement(xyz_m) method, got {type(field)}")


def tangent_frame(x_m, y_m, focal_length_m):
    """Unit radial-in-surface and azimuthal tangents of the design paraboloid.

    Parameters
    ----------
    x_m, y_m : array_like, m
        Aperture positions (broadcast together, shape S).
    focal_length_m : float, m
        Focal length F.

    Returns
    -------
    e_r, e_phi : ndarray, shape S + (3,)
        ``e_r ~ (cos phi, sin phi, r / 2F)`` along the meridian, outward;
        ``e_phi = (-sin phi, cos phi, 0)``. Both are orthogonal to the normal.
        On the axis, where the azimuth is undefined, ``phi = 0`` is taken.

    Examples
    --------
    >>> e_r, e_phi = tangent_frame(0.0, 0.0, 1.0)
    >>> e_r.tolist(), e_phi.tolist()
    ([1.0, 0.0, 0.0], [-0.0, 1.0, 0.0])
    """
    f = _positive("focal_length_m", focal_length_m)
    x, y = np.broadcast_arrays(np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float))
    r = np.hypot(x, y)
    phi = np.arctan2(y, x)  # arctan2(0, 0) = 0: the axis convention above
    c, s = np.cos(phi), np.sin(phi)
    slope = r / (2.0 * f)
    norm = np.sqrt(1.0 + slope * slope)
    e_r = np.stack([c / norm, s / norm, slope / norm], axis=-1)
    e_phi = np.stack([-s, c, np.zeros_like(c)], axis=-1)
    return e_r, e_phi


def normalisation_sample(radius_m, *, inner_radius_m=0.0, n=_NORMALISATION_POINTS):
    """The fixed, equal-area sample of the aperture that random fields are scaled on.

    A sunflower (Vogel) spiral: point ``i`` at radius
    ``sqrt(r_in**2 + (R**2 - r_in**2) (i + 1/2) / n)`` and azimuth ``i`` times the golden
    angle, so every point stands for the same area of the annulus.

    Parameters
    ----------
    radius_m : float, m
        Outer radius ``R`` of the aperture.
    inner_radius_m : float, m
        Inner radius ``r_in`` (the hub); 0 for the full disc.
    n : int
        Number of points.

    Returns
    -------
    x_m, y_m : (n,) ndarray, m

    Examples
    --------
    >>> x, y = normalisation_sample(2.0, n=100)
    >>> bool(np.hypot(x, y).max() < 2.0)
    True
    """
    big = _positive("radius_m", radius_m)
    small = _finite("inner_radius_m", inner_radius_m)
    if not 0.0 <= small < big:
        raise InputError(f"inner_radius_m must be in [0, radius_m), got {inner_radius_m!r}")
    if int(n) != n or n < 1:
        raise InputError(f"n must be a positive integer, got {n!r}")
    i = np.arange(int(n), dtype=float)
    r = np.sqrt(small * small + (big * big - small * small) * (i + 0.5) / n)
    theta = i * math.pi * (3.0 - math.sqrt(5.0))
    return r * np.cos(theta), r * np.sin(theta)


def rotation_matrix(rotation_rad):
    """Rotation matrix of a rotation vector (axis times angle), exact (Rodrigues).

    Parameters
    ----------
    rotation_rad : (3,) array_like, rad
        Rotation vector.

    Returns
    -------
    (3, 3) ndarray

    Examples
    --------
    >>> np.round(rotation_matrix([0.0, 0.0, np.pi / 2]), 12).tolist()
    [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    """
    return np.eye(3) + _rotation_minus_identity(_vector3("rotation_rad", rotation_rad))


def _rotation_minus_identity(w):
    # R - I = sinc(t) K + (1 - cos t)/t**2 K**2, with both coefficients written through
    # np.sinc so they stay accurate at tiny angles (arcsecond tilts) instead of cancelling.
    t = float(np.linalg.norm(w))
    k = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    a = float(np.sinc(t / math.pi))
    b = 0.5 * float(np.sinc(t / (2.0 * math.pi))) ** 2
    return a * k + b * (k @ k)


# -------------------------------------------------------------------------- patterns


@dataclass(frozen=True)
class ConstantPattern:
    """The same value everywhere (a piston when used in a :class:`NormalField`).

    Parameters
    ----------
    value : float
        The value, dimensionless.
    """

    value: float = 1.0

    def __post_init__(self):
        object.__setattr__(self, "value", _finite("value", self.value))

    def values(self, x_m, y_m):
        """Pattern value at aperture positions.

        Parameters
        ----------
        x_m, y_m : array_like, m
            Aperture positions (broadcast together).

        Returns
        -------
        ndarray
            ``value`` in the broadcast shape.
        """
        x, _ = np.broadcast_arrays(np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float))
        return np.full(x.shape, self.value)


def _radial_coefficients(n, m):
    # R_n^m(rho) = sum_k (-1)^k (n-k)! / (k! ((n+m)/2-k)! ((n-m)/2-k)!) rho^(n-2k),
    # in exact integers so that high orders do not lose digits to the factorials.
    return [
        (
            (-1) ** k
            * math.factorial(n - k)
            // (
                math.factorial(k)
                * math.factorial((n + m) // 2 - k)
                * math.factorial((n - m) // 2 - k)
            ),
            n - 2 * k,
        )
        for k in range((n - m) // 2 + 1)
    ]


@dataclass(frozen=True)
class ZernikePattern:
    """A Zernike polynomial on the aperture disc, (n, m) indexed, unit RMS on the disc.

    ``Z = sqrt(n + 1) R_n^|m|(rho)`` for ``m = 0`` and
    ``sqrt(2 (n + 1)) R_n^|m|(rho) cos(m theta)`` (``m > 0``) or ``sin(|m| theta)``
    (``m < 0``), with ``rho = r / radius_m`` and ``theta`` the azimuth from +x toward +y.
    This is Noll's normalisation (mean of ``Z**2`` over the disc is 1, distinct modes
    orthogonal) with the plain (n, m) index: ``(0, 0)`` piston, ``(1, 1)`` tilt about y,
    ``(2, 0)`` defocus, ``(2, 2)`` astigmatism. Beyond the disc the polynomial is
    evaluated as it is (extrapolated).

    Parameters
    ----------
    n : int
        Radial order, ``n >= 0``.
    m : int
        Signed azimuthal order, ``|m| <= n`` and ``n - |m|`` even.
    radius_m : float, m
        Radius of the disc the polynomial is defined on.

    Examples
    --------
    >>> float(ZernikePattern(2, 0, 1.0).values(1.0, 0.0)) == math.sqrt(3.0)
    True
    """

    n: int
    m: int
    radius_m: float

    def __post_init__(self):
        n, m = self.n, self.m
        if not all(isinstance(v, int | np.integer) and not isinstance(v, bool) for v in (n, m)):
            raise InputError(f"Zernike n and m must be integers, got n={n!r}, m={m!r}")
        if n < 0 or abs(m) > n or (n - abs(m)) % 2:
            raise InputError(f"Zernike needs n >= 0, |m| <= n, n - |m| even; got n={n}, m={m}")
        object.__setattr__(self, "n", int(n))
        object.__setattr__(self, "m", int(m))
        object.__setattr__(self, "radius_m", _positive("radius_m", self.radius_m))

    def values(self, x_m, y_m):
        """Pattern value at aperture positions.

        Parameters
        ----------
        x_m, y_m : array_like, m
            Aperture positions (broadcast together).

        Returns
        -------
        ndarray
            The normalised Zernike polynomial there.
        """
        x, y = np.broadcast_arrays(np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float))
        rho = np.hypot(x, y) / self.radius_m
        am = abs(self.m)
        radial = np.zeros_like(rho)
        for coef, power in _radial_coefficients(self.n, am):
            radial = radial + coef * rho**power
        if self.m == 0:
            return math.sqrt(self.n + 1.0) * radial
        theta = np.arctan2(y, x)
        angular = np.cos(am * theta) if self.m > 0 else np.sin(am * theta)
        return math.sqrt(2.0 * (self.n + 1.0)) * radial * angular


@dataclass(frozen=True, eq=False)
class RandomSmoothPattern:
    """A smooth random function by random Fourier features (Gaussian covariance).

    ``f(x) = scale * sqrt(2 / M) * sum_j cos(k_j . x + phi_j)`` over ``M`` modes. With
    ``k_j ~ N(0, I / L**2)`` (the spectrum of the covariance below) and ``phi_j``
    uniform in ``[0, 2 pi)``, the unscaled function has zero mean and covariance
    ``E f(x) f(x + d) = exp(-|d|**2 / (2 L**2))`` over the ensemble; at ``|d| = L``
    the correlation is ``exp(-1/2) ~= 0.61``. One draw is a fixed, deterministic
    function evaluable anywhere. Build it with :meth:`draw`.

    Parameters
    ----------
    wavevectors_per_m : (M, 2) array_like, rad/m
        The ``k_j``.
    phases_rad : (M,) array_like, rad
        The ``phi_j``.
    scale : float
        Overall factor (set by :meth:`draw` to give unit RMS on the normalisation sample).
    correlation_length_m : float, m
        The ``L`` the wavevectors were drawn for (kept for descriptions).
    """

    wavevectors_per_m: np.ndarray
    phases_rad: np.ndarray
    scale: float = 1.0
    correlation_length_m: float = math.nan

    def __post_init__(self):
        k = np.array(self.wavevectors_per_m, dtype=float)
        p = np.array(self.phases_rad, dtype=float)
        if k.ndim != 2 or k.shape[1] != 2 or k.shape[0] < 1:
            raise InputError(f"wavevectors_per_m must have shape (M, 2), got {k.shape}")
        if p.shape != (k.shape[0],):
            raise InputError(f"phases_rad must have shape ({k.shape[0]},), got {p.shape}")
        if not (np.all(np.isfinite(k)) and np.all(np.isfinite(p))):
            raise InputError("wavevectors_per_m and phases_rad must be finite")
        k.flags.writeable = False
        p.flags.writeable = False
        object.__setattr__(self, "wavevectors_per_m", k)
        object.__setattr__(self, "phases_rad", p)
        object.__setattr__(self, "scale", _finite("scale", self.scale))
        object.__setattr__(self, "correlation_length_m", float(self.correlation_length_m))

    @classmethod
    def draw(cls, rng, *, correlation_length_m, radius_m, n_modes=200, inner_radius_m=0.0):
        """Draw one pattern, scaled to unit RMS on :func:`normalisation_sample`.

        Parameters
        ----------
        rng : numpy.random.Generator
            Source of the modes (``2 M`` normals then ``M`` uniforms are drawn).
        correlation_length_m : float, m
            ``L`` of the Gaussian covariance.
        radius_m : float, m
            Outer radius of the aperture the RMS is taken over.
        n_modes : int
            Number of Fourier features ``M``.
        inner_radius_m : float, m
            Inner radius of the aperture the RMS is taken over.

        Returns
        -------
        RandomSmoothPattern
        """
        if not isinstance(rng, np.random.Generator):
            raise InputError(f"rng must be a numpy.random.Generator, got {type(rng)}")
        length = _positive("correlation_length_m", correlation_length_m)
        if int(n_modes) != n_modes or n_modes < 1:
            raise InputError(f"n_modes must be a positive integer, got {n_modes!r}")
        x, y = normalisation_sample(radius_m, inner_radius_m=inner_radius_m)
        k = rng.standard_normal((int(n_modes), 2)) / length
        phases = rng.uniform(0.0, 2.0 * math.pi, int(n_modes))
        raw = cls(k, phases, 1.0, length)
        rms = float(np.sqrt(np.mean(raw.values(x, y) ** 2)))
        if not rms > 0:  # every mode at a node of every sample point: vanishingly rare
            raise InputError("random pattern vanished on the aperture; draw again")
        return cls(k, phases, 1.0 / rms, length)

    def values(self, x_m, y_m):
        """Pattern value at aperture positions.

        Parameters
        ----------
        x_m, y_m : array_like, m
            Aperture positions (broadcast together).

        Returns
        -------
        ndarray
            The random function there.
        """
        x, y = np.broadcast_arrays(np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float))
        xf, yf = x.ravel(), y.ravel()
        out = np.empty(xf.shape)
        kx, ky = self.wavevectors_per_m[:, 0], self.wavevectors_per_m[:, 1]
        factor = self.scale * math.sqrt(2.0 / self.phases_rad.size)
        for start in range(0, xf.size, _CHUNK):
            sl = slice(start, start + _CHUNK)
            arg = np.outer(xf[sl], kx) + np.outer(yf[sl], ky) + self.phases_rad
            out[sl] = factor * np.cos(arg).sum(axis=1)
        return out.reshape(x.shape)


# ---------------------------------------------------------------------------- fields


@dataclass(frozen=True)
class NormalField:
    """Displacement along the local design normal: ``d = amplitude_m * pattern(x, y) * n``.

    Parameters
    ----------
    amplitude_m : float, m
        Amplitude multiplying the pattern (its RMS when the pattern has unit RMS).
    pattern : ScalarPattern
        The scalar pattern on the aperture.
    focal_length_m : float, m
        Focal length of the design paraboloid whose normals are used (keyword-only).
    """

    amplitude_m: float
    pattern: ScalarPattern
    _: KW_ONLY
    focal_length_m: float

    def __post_init__(self):
        object.__setattr__(self, "amplitude_m", _finite("amplitude_m", self.amplitude_m))
        _check_pattern(self.pattern)
        object.__setattr__(self, "focal_length_m", _positive("focal_length_m", self.focal_length_m))

    def displacement(self, xyz_m):
        """Displacement of surface points.

        Parameters
        ----------
        xyz_m : (N, 3) array_like, m
            Points on the design surface (dish frame); only ``x, y`` are used.

        Returns
        -------
        (N, 3) ndarray, m
        """
        pts = _points(xyz_m)
        x, y = pts[:, 0], pts[:, 1]
        value = self.amplitude_m * np.asarray(self.pattern.values(x, y), dtype=float)
        return value[:, None] * normals(x, y, self.focal_length_m)


@dataclass(frozen=True)
class TangentialField:
    """Displacement within the surface: radial-in-surface and azimuthal components.

    ``d = a_r p_r(x, y) e_r + a_phi p_phi(x, y) e_phi`` with the unit tangents of
    :func:`tangent_frame`. Its normal component is zero (to rounding). Note that a
    pattern not vanishing on the axis gives a direction that jumps there, as any
    radial/azimuthal field does.

    Parameters
    ----------
    radial_amplitude_m : float, m
        Amplitude ``a_r`` of the radial-in-surface component.
    radial_pattern : ScalarPattern
        Pattern ``p_r`` of the radial component.
    azimuthal_amplitude_m : float, m
        Amplitude ``a_phi`` of the azimuthal component.
    azimuthal_pattern : ScalarPattern
        Pattern ``p_phi`` of the azimuthal component.
    focal_length_m : float, m
        Focal length of the design paraboloid (keyword-only).
    """

    radial_amplitude_m: float
    radial_pattern: ScalarPattern
    azimuthal_amplitude_m: float
    azimuthal_pattern: ScalarPattern
    _: KW_ONLY
    focal_length_m: float

    def __post_init__(self):
        for name in ("radial_amplitude_m", "azimuthal_amplitude_m"):
            object.__setattr__(self, name, _finite(name, getattr(self, name)))
        _check_pattern(self.radial_pattern)
        _check_pattern(self.azimuthal_pattern)
        object.__setattr__(self, "focal_length_m", _positive("focal_length_m", self.focal_length_m))

    def displacement(self, xyz_m):
        """Displacement of surface points.

        Parameters
        ----------
        xyz_m : (N, 3) array_like, m
            Points on the design surface (dish frame); only ``x, y`` are used.

        Returns
        -------
        (N, 3) ndarray, m
        """
        pts = _points(xyz_m)
        x, y = pts[:, 0], pts[:, 1]
        e_r, e_phi = tangent_frame(x, y, self.focal_length_m)
        a = self.radial_amplitude_m * np.asarray(self.radial_pattern.values(x, y), dtype=float)
        b = self.azimuthal_amplitude_m * np.asarray(
            self.azimuthal_pattern.values(x, y), dtype=float
        )
        return a[:, None] * e_r + b[:, None] * e_phi


@dataclass(frozen=True)
class RigidMotion:
    """The dish moving as a rigid body relative to the hub (the cameras).

    ``d = R (x - pivot) + pivot + t - x``, exact (not linearised), evaluated as
    ``(R - I)(x - pivot) + t`` so that small rotations keep their digits.

    Parameters
    ----------
    translation_m : (3,) array_like, m
        Translation ``t``.
    rotation_rad : (3,) array_like, rad
        Rotation vector (axis times angle) of ``R``.
    pivot_m : (3,) array_like, m
        Point the rotation is about; the vertex by default.

    Examples
    --------
    >>> RigidMotion((0.0, 0.0, 1e-3)).displacement([[1.0, 2.0, 3.0]]).tolist()
    [[0.0, 0.0, 0.001]]
    """

    translation_m: np.ndarray = (0.0, 0.0, 0.0)
    rotation_rad: np.ndarray = (0.0, 0.0, 0.0)
    pivot_m: np.ndarray = (0.0, 0.0, 0.0)

    def __post_init__(self):
        for name in ("translation_m", "rotation_rad", "pivot_m"):
            object.__setattr__(self, name, _vector3(name, getattr(self, name)))

    def __eq__(self, other):
        if not isinstance(other, RigidMotion):
            return NotImplemented
        return all(
            np.array_equal(getattr(self, f), getattr(other, f))
            for f in ("translation_m", "rotation_rad", "pivot_m")
        )

    def __hash__(self):
        return hash((tuple(self.translation_m), tuple(self.rotation_rad), tuple(self.pivot_m)))

    def displacement(self, xyz_m):
        """Displacement of points.

        Parameters
        ----------
        xyz_m : (N, 3) array_like, m
            Points (dish frame); any points, not only surface ones.

        Returns
        -------
        (N, 3) ndarray, m
        """
        pts = _points(xyz_m)
        return (pts - self.pivot_m) @ _rotation_minus_identity(self.rotation_rad).T + (
            self.translation_m
        )


@dataclass(frozen=True)
class SumField:
    """The sum of several fields (the empty sum is no deformation).

    Parameters
    ----------
    fields : tuple of DeformationField
        The fields added.
    """

    fields: tuple = ()

    def __post_init__(self):
        fields = tuple(self.fields)
        for f in fields:
            _check_field(f)
        object.__setattr__(self, "fields", fields)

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
        pts = _points(xyz_m)
        total = np.zeros_like(pts)
        for f in self.fields:
            total = total + f.displacement(pts)
        return total


@dataclass(frozen=True)
class ScaledField:
    """A field multiplied by a constant factor.

    Parameters
    ----------
    field : DeformationField
        The field scaled.
    factor : float
        The factor, dimensionless.
    """

    field: DeformationField
    factor: float

    def __post_init__(self):
        _check_field(self.field)
        object.__setattr__(self, "factor", _finite("factor", self.factor))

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
        return self.factor * self.field.displacement(_points(xyz_m))


# ----------------------------------------------------------------- random and parts


def random_smooth_field(
    rng,
    *,
    rms_m,
    correlation_length_m,
    radius_m,
    focal_length_m,
    components="normal",
    n_modes=200,
    inner_radius_m=0.0,
):
    """A smooth random deformation with a Gaussian covariance.

    Each scalar pattern is a :class:`RandomSmoothPattern`: random Fourier features with
    wavevectors ``k ~ N(0, I / L**2)`` (the spectrum of the covariance
    ``exp(-|d|**2 / (2 L**2))`` in the aperture plane, correlation ``exp(-1/2)`` at
    ``|d| = L``), phases uniform in ``[0, 2 pi)``; deterministic for a given ``rng``
    state and evaluable anywhere. Patterns are scaled on :func:`normalisation_sample`
    (RMS about zero, the mean not removed) so that, on that sample:

    * ``"normal"``: the RMS of the normal displacement is ``rms_m``;
    * ``"tangential"``: the RMS of the in-surface displacement magnitude is ``rms_m``,
      split equally (``rms_m / sqrt 2`` each) between independent radial and azimuthal
      patterns;
    * ``"3d"``: both of the above, independent, each at ``rms_m`` (so the RMS of the
      3-D magnitude is ``sqrt(2) rms_m``).

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the modes.
    rms_m : float, m
        RMS of each component set, as above.
    correlation_length_m : float, m
        ``L`` of the covariance.
    radius_m : float, m
        Outer radius of the aperture the RMS is taken over.
    focal_length_m : float, m
        Focal length of the design paraboloid (for the normals and tangents).
    components : {"normal", "tangential", "3d"}
        Which displacement components the field has.
    n_modes : int
        Fourier features per scalar pattern.
    inner_radius_m : float, m
        Inner (hub) radius of the aperture the RMS is taken over.

    Returns
    -------
    NormalField, TangentialField or SumField
        ``"3d"`` gives ``SumField((normal, tangential))``.
    """
    rms = _finite("rms_m", rms_m)
    if rms < 0:
        raise InputError(f"rms_m must be non-negative, got {rms_m!r}")
    if components not in ("normal", "tangential", "3d"):
        raise InputError(f"components must be 'normal', 'tangential' or '3d', got {components!r}")
    f = _positive("focal_length_m", focal_length_m)

    def draw():
        return RandomSmoothPattern.draw(
            rng,
            correlation_length_m=correlation_length_m,
            radius_m=radius_m,
            n_modes=n_modes,
            inner_radius_m=inner_radius_m,
        )

    parts = []
    if components in ("normal", "3d"):
        parts.append(NormalField(rms, draw(), focal_length_m=f))
    if components in ("tangential", "3d"):
        half = rms / math.sqrt(2.0)
        parts.append(TangentialField(half, draw(), half, draw(), focal_length_m=f))
    return parts[0] if len(parts) == 1 else SumField(tuple(parts))


def normal_component(field, xyz_m, focal_length_m):
    """Normal component ``n . d`` of a field's displacement at surface points.

    Parameters
    ----------
    field : DeformationField
        The field.
    xyz_m : (N, 3) array_like, m
        Points on the design surface (dish frame).
    focal_length_m : float, m
        Focal length of the design paraboloid.

    Returns
    -------
    (N,) ndarray, m
        Positive toward the focus side.

    Examples
    --------
    >>> f = NormalField(1e-3, ConstantPattern(), focal_length_m=5.0)
    >>> normal_component(f, [[1.0, 0.0, 0.05]], 5.0).round(12).tolist()
    [0.001]
    """
    _check_field(field)
    return _normal_of(field, _points(xyz_m), _positive("focal_length_m", focal_length_m))


def _normal_of(field, pts, f):
    # Sums and scalings are taken part by part so that in-surface fields, which have
    # no normal component on the surface they are defined on, cost nothing: they are
    # most of what a gravity response costs to evaluate.
    if isinstance(field, TangentialField) and field.focal_length_m == f:
        return np.zeros(len(pts))
    if isinstance(field, SumField):
        total = np.zeros(len(pts))
        for part in field.fields:
            total = total + _normal_of(part, pts, f)
        return total
    if isinstance(field, ScaledField):
        return field.factor * _normal_of(field.field, pts, f)
    own = getattr(field, "normal_component", None)
    if callable(own):  # a field that knows its normal part (or remembers it)
        return np.asarray(own(pts, f), dtype=float)
    n = normals(pts[:, 0], pts[:, 1], f)
    return np.einsum("ij,ij->i", n, field.displacement(pts))


def in_surface_component(field, xyz_m, focal_length_m):
    """Magnitude of the in-surface (tangential) part ``|d - (n . d) n|``.

    Parameters
    ----------
    field : DeformationField
        The field.
    xyz_m : (N, 3) array_like, m
        Points on the design surface (dish frame).
    focal_length_m : float, m
        Focal length of the design paraboloid.

    Returns
    -------
    (N,) ndarray, m
    """
    _check_field(field)
    pts = _points(xyz_m)
    n = normals(pts[:, 0], pts[:, 1], _positive("focal_length_m", focal_length_m))
    d = field.displacement(pts)
    dn = np.einsum("ij,ij->i", n, d)
    return np.linalg.norm(d - dn[:, None] * n, axis=1)


# ------------------------------------------------------------------ text specs


# kind -> (required keys, optional keys with defaults)
_SPEC_KEYS = {
    "none": ((), {}),
    "normal": (("rms_mm", "corr_m"), {"n_modes": 200}),
    "tangential": (("rms_mm", "corr_m"), {"n_modes": 200}),
    "3d": (("rms_mm", "corr_m"), {"n_modes": 200}),
    "zernike": (("n", "m", "rms_mm"), {}),
    "rigid": (
        (),
        {
            "dx_mm": 0.0,
            "dy_mm": 0.0,
            "dz_mm": 0.0,
            "rx_arcsec": 0.0,
            "ry_arcsec": 0.0,
            "rz_arcsec": 0.0,
            "px_m": 0.0,
            "py_m": 0.0,
            "pz_m": 0.0,
        },
    ),
}
_INT_KEYS = {"n", "m", "n_modes"}


def _parse_one(spec):
    if not isinstance(spec, str):
        raise InputError(f"deformation spec must be a string, got {spec!r}")
    kind, _, rest = spec.strip().partition(":")
    kind = kind.strip().lower()
    if kind not in _SPEC_KEYS:
        raise InputError(
            f"unknown deformation kind {kind!r} in {spec!r}; accepted: {', '.join(_SPEC_KEYS)}"
        )
    required, optional = _SPEC_KEYS[kind]
    accepted = (*required, *optional)
    values = dict(optional)
    seen = set()
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, eq, text = (s.strip() for s in item.partition("="))
        if key not in accepted:
            raise InputError(
                f"unknown key {key!r} for {kind!r} in {spec!r}; "
                f"accepted: {', '.join(accepted) or 'none'}"
            )
        if not eq or not text:
            raise InputError(f"key {key!r} in {spec!r} needs a value, as {key}=VALUE")
        if key in seen:
            raise InputError(f"key {key!r} given twice in {spec!r}")
        seen.add(key)
        try:
            values[key] = int(text) if key in _INT_KEYS else float(text)
        except ValueError:
            kind_of = "an integer" if key in _INT_KEYS else "a number"
            raise InputError(f"{key} in {spec!r} must be {kind_of}, got {text!r}") from None
        if not math.isfinite(values[key]):
            raise InputError(f"{key} in {spec!r} must be finite, got {text!r}")
    missing = [k for k in required if k not in seen]
    if missing:
        raise InputError(f"{kind!r} in {spec!r} needs {', '.join(missing)}")
    if "rms_mm" in values and values["rms_mm"] < 0:
        raise InputError(f"rms_mm in {spec!r} must be non-negative")
    return kind, values


def parse_deformation(specs, *, focal_length_m, radius_m, rng):
    """Build a field from command-line specs ``KIND[:key=value,...]``.

    Kinds and keys (units in the key names; unlisted keys default as shown):

    * ``none``: no deformation;
    * ``normal:rms_mm=0.3,corr_m=15[,n_modes=200]``: random normal field;
    * ``tangential:rms_mm=0.2,corr_m=15[,n_modes=200]``: random in-surface field;
    * ``3d:rms_mm=0.2,corr_m=15[,n_modes=200]``: both (see :func:`random_smooth_field`);
    * ``zernike:n=2,m=0,rms_mm=0.5``: a normal :class:`ZernikePattern` over ``radius_m``
      ((n, m) index, signed m) with that RMS over the disc;
    * ``rigid:dx_mm=0,dy_mm=0,dz_mm=1,rx_arcsec=0,ry_arcsec=0,rz_arcsec=0[,px_m,py_m,pz_m]``:
      a :class:`RigidMotion`, rotation vector in arcsec, pivot (default the vertex) in m.

    Parameters
    ----------
    specs : list of str
        The specs, added together; an empty list is no deformation.
    focal_length_m : float, m
        Focal length of the design paraboloid.
    radius_m : float, m
        Aperture radius (random-field normalisation and Zernike disc).
    rng : numpy.random.Generator
        Source of the random fields, drawn in the order of the specs.

    Returns
    -------
    DeformationField
        The single field when one spec is given, else a :class:`SumField`.

    Examples
    --------
    >>> f = parse_deformation(["rigid:dz_mm=1"], focal_length_m=5.0, radius_m=3.0,
    ...                       rng=np.random.default_rng(0))
    >>> f.translation_m.tolist()
    [0.0, 0.0, 0.001]
    """
    if isinstance(specs, str):
        raise InputError("specs must be a list of strings, not one string")
    f = _positive("focal_length_m", focal_length_m)
    radius = _positive("radius_m", radius_m)
    parsed = [_parse_one(s) for s in specs]  # all checked before any random draw
    if parsed and not isinstance(rng, np.random.Generator):
        raise InputError(f"rng must be a numpy.random.Generator, got {type(rng)}")
    fields = []
    for kind, v in parsed:
        if kind == "none":
            continue
        if kind in ("normal", "tangential", "3d"):
            fields.append(
                random_smooth_field(
                    rng,
                    rms_m=v["rms_mm"] * _MM,
                    correlation_length_m=v["corr_m"],
                    radius_m=radius,
                    focal_length_m=f,
                    components=kind,
                    n_modes=v["n_modes"],
                )
            )
        elif kind == "zernike":
            pattern = ZernikePattern(v["n"], v["m"], radius)
            fields.append(NormalField(v["rms_mm"] * _MM, pattern, focal_length_m=f))
        else:  # rigid
            fields.append(
                RigidMotion(
                    translation_m=[v["dx_mm"] * _MM, v["dy_mm"] * _MM, v["dz_mm"] * _MM],
                    rotation_rad=[
                        v["rx_arcsec"] * _ARCSEC,
                        v["ry_arcsec"] * _ARCSEC,
                        v["rz_arcsec"] * _ARCSEC,
                    ],
                    pivot_m=[v["px_m"], v["py_m"], v["pz_m"]],
                )
            )
    return fields[0] if len(fields) == 1 else SumField(tuple(fields))


# ------------------------------------------------------------------ descriptions


def _describe_pattern(p):
    if isinstance(p, ConstantPattern):
        return {"kind": "constant", "parameters": {"value": p.value}}
    if isinstance(p, ZernikePattern):
        return {
            "kind": "zernike",
            "parameters": {"n": p.n, "m": p.m, "radius_m": p.radius_m, "indexing": "(n, m)"},
        }
    if isinstance(p, RandomSmoothPattern):
        return {
            "kind": "random_smooth",
            "parameters": {
                "correlation_length_m": p.correlation_length_m,
                "n_modes": int(p.phases_rad.size),
                "scale": p.scale,
                "wavevectors_per_m": p.wavevectors_per_m.tolist(),
                "phases_rad": p.phases_rad.tolist(),
            },
        }
    if dataclasses.is_dataclass(p):  # a user pattern: its own fields, best effort
        return {"kind": type(p).__name__, "parameters": _plain(dataclasses.asdict(p))}
    raise InputError(f"cannot describe pattern of type {type(p).__name__}")


def _plain(obj):
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def describe(field):
    """JSON-ready description ``{"kind": ..., "parameters": {...}}`` of a field.

    Everything needed to rebuild the identical field is included (the modes of random
    patterns too), so :func:`from_description` inverts it.

    Parameters
    ----------
    field : DeformationField
        The field.

    Returns
    -------
    dict
        Nested dicts, lists, str, int and float only.

    Examples
    --------
    >>> describe(SumField())
    {'kind': 'sum', 'parameters': {'fields': []}}
    """
    if isinstance(field, SumField):
        return {"kind": "sum", "parameters": {"fields": [describe(f) for f in field.fields]}}
    if isinstance(field, ScaledField):
        return {
            "kind": "scaled",
            "parameters": {"factor": field.factor, "field": describe(field.field)},
        }
    if isinstance(field, NormalField):
        return {
            "kind": "normal",
            "parameters": {
                "amplitude_m": field.amplitude_m,
                "focal_length_m": field.focal_length_m,
                "pattern": _describe_pattern(field.pattern),
            },
        }
    if isinstance(field, TangentialField):
        return {
            "kind": "tangential",
            "parameters": {
                "radial_amplitude_m": field.radial_amplitude_m,
                "radial_pattern": _describe_pattern(field.radial_pattern),
                "azimuthal_amplitude_m": field.azimuthal_amplitude_m,
                "azimuthal_pattern": _describe_pattern(field.azimuthal_pattern),
                "focal_length_m": field.focal_length_m,
            },
        }
    if isinstance(field, RigidMotion):
        return {
            "kind": "rigid",
            "parameters": {
                "translation_m": field.translation_m.tolist(),
                "rotation_rad": field.rotation_rad.tolist(),
                "pivot_m": field.pivot_m.tolist(),
            },
        }
    if dataclasses.is_dataclass(field):
        return {"kind": type(field).__name__, "parameters": _plain(dataclasses.asdict(field))}
    raise InputError(f"cannot describe field of type {type(field).__name__}")


def _pattern_from(d):
    kind, p = _kind_params(d)
    if kind == "constant":
        return ConstantPattern(p["value"])
    if kind == "zernike":
        return ZernikePattern(int(p["n"]), int(p["m"]), p["radius_m"])
    if kind == "random_smooth":
        return RandomSmoothPattern(
            p["wavevectors_per_m"], p["phases_rad"], p["scale"], p["correlation_length_m"]
        )
    raise InputError(f"unknown pattern kind {kind!r}; accepted: constant, zernike, random_smooth")


def _kind_params(d):
    if not isinstance(d, dict) or "kind" not in d or not isinstance(d.get("parameters"), dict):
        raise InputError("a description must be a dict with 'kind' and 'parameters'")
    return d["kind"], d["parameters"]


def from_description(description):
    """Rebuild a field from :func:`describe` output (the built-in kinds).

    Parameters
    ----------
    description : dict
        As returned by :func:`describe` (possibly through JSON).

    Returns
    -------
    DeformationField

    Examples
    --------
    >>> from_description(describe(RigidMotion((1.0, 0.0, 0.0)))) == RigidMotion((1.0, 0, 0))
    True
    """
    kind, p = _kind_params(description)
    try:
        if kind == "sum":
            return SumField(tuple(from_description(f) for f in p["fields"]))
        if kind == "scaled":
            return ScaledField(from_description(p["field"]), p["factor"])
        if kind == "normal":
            return NormalField(
                p["amplitude_m"], _pattern_from(p["pattern"]), focal_length_m=p["focal_length_m"]
            )
        if kind == "tangential":
            return TangentialField(
                p["radial_amplitude_m"],
                _pattern_from(p["radial_pattern"]),
                p["azimuthal_amplitude_m"],
                _pattern_from(p["azimuthal_pattern"]),
                focal_length_m=p["focal_length_m"],
            )
        if kind == "rigid":
            return RigidMotion(p["translation_m"], p["rotation_rad"], p["pivot_m"])
    except KeyError as err:
        raise InputError(f"description of kind {kind!r} lacks {err.args[0]!r}") from None
    raise InputError(
        f"unknown field kind {kind!r}; accepted: sum, scaled, normal, tangential, rigid"
    )
