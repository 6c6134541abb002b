"""3-D displacement fields of the reflector: normal, in-surface, rigid, focal change, sums.

A *field* is a frozen dataclass with a method ``displacement(xyz_m) -> (N, 3)`` that
gives the 3-D displacement (dish frame, m) of surface points ``xyz_m`` (N, 3), which
are taken to lie on the design surface ``z = (x**2 + y**2) / (4F)``. Fields that need
the local surface normal use the ``x, y`` of each point only (the normal of the design
paraboloid there), so a point's ``z`` never changes its displacement except through
:class:`RigidMotion`. Fields multiply scalar patterns
(:mod:`dishsurf.structure.patterns`, :mod:`dishsurf.structure.zernike`) by amplitudes.

Fields combine with :class:`SumField` and :class:`ScaledField`;
:func:`normal_component` and :func:`in_surface_component` split a displacement along
the design normal. The same fields describe the measurement model (the modes a solver
fits, :mod:`dishsurf.surface.modes`) and the simulated truth (:mod:`dishsurf.simulate`).
"""

from __future__ import annotations

import math
from dataclasses import KW_ONLY, dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from dishsurf.errors import InputError
from dishsurf.geometry.paraboloid import normals, sag
from dishsurf.structure.patterns import ScalarPattern, _check_pattern
from dishsurf.validate import finite as _finite
from dishsurf.validate import positive as _positive
from dishsurf.validate import surface_points as _points

__all__ = [
    "DeformationField",
    "FocalChange",
    "NormalField",
    "RigidMotion",
    "ScaledField",
    "SumField",
    "TangentialField",
    "in_surface_component",
    "normal_component",
    "rotation_matrix",
    "tangent_frame",
]


@runtime_checkable
class DeformationField(Protocol):
    """Anything with ``displacement(xyz_m) -> (N, 3)`` (dish frame, m)."""

    def displacement(self, xyz_m) -> np.ndarray:
        """Displacement of surface points ``xyz_m`` (N, 3), m."""
        ...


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


@dataclass(frozen=True)
class FocalChange:
    """Surface points moved along the design normal onto the paraboloid of ``F + dF``.

    Exact, not linearised: each design point ``p`` moves by ``t n`` with ``t`` the root
    near zero of ``|p + t n|_xy**2 = 4 (F + dF) (z + t n_z)``, so displaced points lie
    on the new paraboloid to rounding and a fit finds ``F + dF``. The normal
    displacement is about ``-dF r**2 / (4 F**2)`` times the half-path factor.

    Parameters
    ----------
    delta_f_m : float, m
        Focal-length change ``dF``; ``F + dF`` must stay positive.
    focal_length_m : float, m
        Design focal length ``F`` (keyword-only).

    Examples
    --------
    >>> f = FocalChange(1e-3, focal_length_m=10.0)
    >>> bool(abs(f.displacement([[0.0, 0.0, 0.0]])).max() == 0.0)
    True
    """

    delta_f_m: float
    _: KW_ONLY
    focal_length_m: float

    def __post_init__(self):
        object.__setattr__(self, "delta_f_m", _finite("delta_f_m", self.delta_f_m))
        f = _positive("focal_length_m", self.focal_length_m)
        object.__setattr__(self, "focal_length_m", f)
        if not f + self.delta_f_m > 0:
            raise InputError(
                f"focal_length_m + delta_f_m must be positive, got {f + self.delta_f_m}"
            )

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
        pts = np.asarray(xyz_m, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
            raise InputError(f"surface points must be a finite (N, 3) array, got {pts.shape}")
        f, g = self.focal_length_m, self.focal_length_m + self.delta_f_m
        x, y = pts[:, 0], pts[:, 1]
        n = normals(x, y, f)
        a = n[:, 0] ** 2 + n[:, 1] ** 2
        b = 2.0 * (x * n[:, 0] + y * n[:, 1]) - 4.0 * g * n[:, 2]  # < 0 everywhere
        c = 4.0 * sag(x, y, f) * (f - g)  # x^2 + y^2 - 4 g z on the design surface
        # The root near zero in the cancellation-free form c / q (b < 0).
        q = 0.5 * (np.sqrt(b * b - 4.0 * a * c) - b)
        return (c / q)[:, None] * n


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
    >>> from dishsurf.structure.patterns import ConstantPattern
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
