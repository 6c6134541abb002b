"""Modal bases of 3-D reflector displacement: rigid motion, focal change, shapes.

A :class:`ModalBasis` is a list of named displacement fields (each with
``displacement(xyz_m) -> (N, 3)`` in the dish frame, m per unit coefficient) that a
solver combines linearly, ``d(p) = sum_m c_m phi_m(p)``. Keeping the modes 3-D (not
only their normal component) is what lets an image-space solve use what the cameras
see of in-surface and rigid motion.

Builders:

* :func:`rigid_modes`: the six linearised rigid motions of the dish relative to the
  hub (translations along x, y, z in m; small rotations about x, y, z through the
  vertex in rad: ``d = omega x p + t``);
* :func:`focal_mode`: a focal-length change ``dF`` (coefficient in m), to first order;
* :func:`zernike_normal_modes`: normal fields of unit-RMS Zernike polynomials
  (coefficient = normal RMS on the disc, m);
* :func:`load_modes`: the built-in synthetic gravity responses ``A`` and ``B``, each
  scaled to unit normal RMS over the surface (coefficient = that RMS, m);
* :func:`structure_modes`: the load cases of a structure model read from its file
  (:mod:`dishsurf.structure.model`), interpolated over the surface, each scaled to
  unit normal RMS at its nodes; :func:`cases_in_span` says which of them other modes
  already hold;
* :func:`combine`: the concatenation of bases.

:func:`remove_modes` takes a least-squares fit of some modes' normal components out
of a normal-deviation map (e.g. the best-fit paraboloid: rigid + focal).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dishsurf.errors import InputError
from dishsurf.structure.fields import (
    DeformationField,
    NormalField,
    ScaledField,
    TangentialField,
    normal_component,
)
from dishsurf.structure.loads import GravityLoad, unit_gravity_modes
from dishsurf.structure.patterns import ConstantPattern
from dishsurf.structure.zernike import ZernikePattern
from dishsurf.validate import positive as _positive
from dishsurf.validate import surface_points as _points

__all__ = [
    "FocalPattern",
    "LinearRigidMode",
    "ModalBasis",
    "cases_in_span",
    "combine",
    "focal_mode",
    "load_modes",
    "remove_modes",
    "rigid_modes",
    "structure_modes",
    "zernike_normal_modes",
    "zernike_tangential_modes",
]

_RIGID_NAMES = ("tx", "ty", "tz", "rx", "ry", "rz")
_RIGID_UNITS = ("m", "m", "m", "rad", "rad", "rad")
# Points of the equal-area sample the load modes are normalised on.
_LOAD_SAMPLE = 20_000


@dataclass(frozen=True)
class LinearRigidMode:
    """One linearised rigid motion: a unit translation or a unit small rotation.

    ``axis`` 0, 1, 2 is x, y, z. A translation gives ``d = e_axis`` (m per m); a
    rotation gives ``d = e_axis x p`` (m per rad), about the vertex. Linear in the
    coefficient by construction, unlike
    :class:`~dishsurf.structure.fields.RigidMotion`, which is exact.

    Parameters
    ----------
    kind : {"translation", "rotation"}
        Which motion.
    axis : int
        0, 1 or 2 for x, y, z.

    Examples
    --------
    >>> LinearRigidMode("rotation", 0).displacement([[0.0, 2.0, 3.0]]).tolist()
    [[0.0, -3.0, 2.0]]
    """

    kind: str
    axis: int

    def __post_init__(self):
        if self.kind not in ("translation", "rotation"):
            raise InputError(f"kind must be 'translation' or 'rotation', got {self.kind!r}")
        if self.axis not in (0, 1, 2):
            raise InputError(f"axis must be 0, 1 or 2, got {self.axis!r}")

    def displacement(self, xyz_m):
        """Displacement per unit coefficient.

        Parameters
        ----------
        xyz_m : (N, 3) array_like, m
            Points, dish frame.

        Returns
        -------
        (N, 3) ndarray
        """
        pts = _points(xyz_m)
        e = np.zeros(3)
        e[self.axis] = 1.0
        if self.kind == "translation":
            return np.broadcast_to(e, pts.shape).copy()
        return np.cross(e, pts)


@dataclass(frozen=True)
class FocalPattern:
    """Normal displacement per metre of focal-length change, to first order.

    At fixed ``(x, y)`` the surface ``z = r**2 / (4 F)`` drops by ``r**2 dF / (4 F**2)``
    when ``F`` grows (the dish flattens); along the focus-side unit normal that is
    ``-n_z r**2 dF / (4 F**2)``, ``n_z = 1 / sqrt(1 + r**2 / (4 F**2))``. This matches
    :class:`~dishsurf.structure.fields.FocalChange` to first order in ``dF``.

    Parameters
    ----------
    focal_length_m : float, m
        Design focal length ``F``.

    Examples
    --------
    >>> round(float(FocalPattern(1.0).values(2.0, 0.0)), 6)  # r = 2F: -n_z
    -0.707107
    """

    focal_length_m: float

    def __post_init__(self):
        object.__setattr__(self, "focal_length_m", _positive("focal_length_m", self.focal_length_m))

    def values(self, x_m, y_m):
        """Normal displacement per unit ``dF`` at aperture positions.

        Parameters
        ----------
        x_m, y_m : array_like, m
            Aperture positions (broadcast together).

        Returns
        -------
        ndarray, m/m
        """
        x, y = np.broadcast_arrays(np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float))
        f = self.focal_length_m
        r2 = x * x + y * y
        n_z = 1.0 / np.sqrt(1.0 + r2 / (4.0 * f * f))
        return -n_z * r2 / (4.0 * f * f)


@dataclass(frozen=True)
class ModalBasis:
    """Named 3-D displacement modes, combined linearly by a solver.

    Parameters
    ----------
    names : tuple of str
        One unique name per mode.
    fields : tuple of DeformationField
        The displacement per unit coefficient of each mode.
    units : tuple of str
        Unit of each coefficient (``"m"``, ``"rad"``).
    focal_length_m : float, m, optional
        Design focal length, for the normals used by :meth:`normal`; None for a basis
        that does not know it (then :meth:`normal` needs it passed).

    Examples
    --------
    >>> b = combine(rigid_modes(), focal_mode(10.0))
    >>> b.names
    ('tx', 'ty', 'tz', 'rx', 'ry', 'rz', 'focal')
    >>> b.normal([[0.0, 0.0, 0.0]])[b.index("tz")].tolist()
    [1.0]
    """

    names: tuple
    fields: tuple
    units: tuple
    focal_length_m: float | None = None

    def __post_init__(self):
        names, fields, units = tuple(self.names), tuple(self.fields), tuple(self.units)
        if not (len(names) == len(fields) == len(units)):
            raise InputError(
                f"names, fields and units must have one entry per mode, got "
                f"{len(names)}, {len(fields)}, {len(units)}"
            )
        if len(set(names)) != len(names):
            raise InputError(f"mode names must be unique, got {names}")
        for f in fields:
            if not isinstance(f, DeformationField):
                raise InputError(f"mode fields need a displacement(xyz_m) method, got {type(f)}")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "fields", fields)
        object.__setattr__(self, "units", units)
        if self.focal_length_m is not None:
            object.__setattr__(
                self, "focal_length_m", _positive("focal_length_m", self.focal_length_m)
            )

    def __len__(self):
        return len(self.names)

    def index(self, name):
        """Position of a mode by name.

        Parameters
        ----------
        name : str
            Mode name.

        Returns
        -------
        int
        """
        try:
            return self.names.index(name)
        except ValueError:
            raise InputError(f"no mode {name!r} in the basis") from None

    def subset(self, names):
        """The basis of some of the modes, in the order given.

        Parameters
        ----------
        names : sequence of str
            Modes to keep.

        Returns
        -------
        ModalBasis
        """
        idx = [self.index(n) for n in names]
        return ModalBasis(
            tuple(self.names[i] for i in idx),
            tuple(self.fields[i] for i in idx),
            tuple(self.units[i] for i in idx),
            self.focal_length_m,
        )

    def displacements(self, xyz_m):
        """3-D displacement of every mode at points.

        Parameters
        ----------
        xyz_m : (N, 3) array_like, m
            Points on the design surface, dish frame.

        Returns
        -------
        (M, N, 3) ndarray
            Per unit coefficient.
        """
        pts = _points(xyz_m)
        out = np.empty((len(self), pts.shape[0], 3))
        for i, f in enumerate(self.fields):
            out[i] = f.displacement(pts)
        return out

    def normal(self, xyz_m, *, focal_length_m=None):
        """Normal component (focus side) of every mode at points.

        Parameters
        ----------
        xyz_m : (N, 3) array_like, m
            Points on the design surface, dish frame.
        focal_length_m : float, m, optional
            Focal length of the design normals; the basis's own by default.

        Returns
        -------
        (M, N) ndarray
            Per unit coefficient.
        """
        f = self.focal_length_m if focal_length_m is None else focal_length_m
        if f is None:
            raise InputError("normal components need focal_length_m (the basis has none)")
        pts = _points(xyz_m)
        f = _positive("focal_length_m", f)
        # Field by field: in-surface parts are skipped (normal_component), and the
        # load modes remember their normals at the points they were asked for.
        out = np.empty((len(self.fields), len(pts)))
        for i, field in enumerate(self.fields):
            out[i] = normal_component(field, pts, f)
        return out


def rigid_modes(*, focal_length_m=None):
    """The six linearised rigid motions of the dish relative to the hub.

    Parameters
    ----------
    focal_length_m : float, m, optional
        Stored in the basis for :meth:`ModalBasis.normal`.

    Returns
    -------
    ModalBasis
        ``tx, ty, tz`` (m) and ``rx, ry, rz`` (rad, about the vertex).
    """
    fields = tuple(LinearRigidMode("translation", a) for a in range(3)) + tuple(
        LinearRigidMode("rotation", a) for a in range(3)
    )
    return ModalBasis(_RIGID_NAMES, fields, _RIGID_UNITS, focal_length_m)


def focal_mode(focal_length_m):
    """A focal-length change, linearised (see :class:`FocalPattern`).

    Parameters
    ----------
    focal_length_m : float, m
        Design focal length.

    Returns
    -------
    ModalBasis
        One mode ``focal``, coefficient ``dF`` in m.
    """
    f = _positive("focal_length_m", focal_length_m)
    return ModalBasis(("focal",), (NormalField(1.0, FocalPattern(f), focal_length_m=f),), ("m",), f)


def zernike_normal_modes(radius_m, max_order, *, focal_length_m, min_order=2):
    """Normal fields of the Zernike polynomials ``min_order <= n <= max_order``.

    Piston (n = 0) and the tilts (n = 1) are excluded by default (``min_order=2``):
    along the normals they are nearly the rigid ``tz`` and ``rx, ry`` modes, which the
    image-space solve carries with their full 3-D motion. Pass ``min_order=0`` for a
    basis used without rigid modes.

    Parameters
    ----------
    radius_m : float, m
        Radius of the Zernike disc (the aperture radius).
    max_order : int
        Largest radial order ``n``.
    focal_length_m : float, m
        Design focal length (the normals).
    min_order : int
        Smallest radial order ``n``.

    Returns
    -------
    ModalBasis
        Modes ``Z<n>,<m>`` ordered by ``n`` then ``m``; coefficient = normal RMS on the
        disc, m.

    Examples
    --------
    >>> zernike_normal_modes(1.0, 3, focal_length_m=1.0).names
    ('Z2,-2', 'Z2,0', 'Z2,2', 'Z3,-3', 'Z3,-1', 'Z3,1', 'Z3,3')
    """
    r = _positive("radius_m", radius_m)
    f = _positive("focal_length_m", focal_length_m)
    for name, v in (("max_order", max_order), ("min_order", min_order)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 0:
            raise InputError(f"{name} must be a non-negative integer, got {v!r}")
    names, fields = [], []
    for n in range(int(min_order), int(max_order) + 1):
        for m in range(-n, n + 1, 2):
            names.append(f"Z{n},{m}")
            fields.append(NormalField(1.0, ZernikePattern(n, m, r), focal_length_m=f))
    return ModalBasis(tuple(names), tuple(fields), ("m",) * len(names), f)


def zernike_tangential_modes(radius_m, max_order, *, focal_length_m, min_order=0):
    """In-surface fields: radial and azimuthal Zernike patterns within the surface.

    A camera sees the two image components of a motion, so in-surface motion that the
    basis lacks is misread as normal motion (DESIGN.md s4); these modes let the
    image-space solve carry it instead. Each Zernike ``(n, m)`` gives two modes:
    ``T<n>,<m>r`` (along the meridian in the surface) and ``T<n>,<m>a`` (azimuthal).

    Parameters
    ----------
    radius_m : float, m
        Radius of the Zernike disc.
    max_order : int
        Largest radial order ``n``.
    focal_length_m : float, m
        Design focal length (the tangent frame).
    min_order : int
        Smallest radial order ``n``.

    Returns
    -------
    ModalBasis
        Coefficients are in-surface amplitudes (m, RMS of the pattern on the disc).

    Examples
    --------
    >>> zernike_tangential_modes(1.0, 1, focal_length_m=1.0).names
    ('T0,0r', 'T0,0a', 'T1,-1r', 'T1,-1a', 'T1,1r', 'T1,1a')
    """
    r = _positive("radius_m", radius_m)
    f = _positive("focal_length_m", focal_length_m)
    for name, v in (("max_order", max_order), ("min_order", min_order)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 0:
            raise InputError(f"{name} must be a non-negative integer, got {v!r}")
    zero = ConstantPattern(0.0)
    names, fields = [], []
    for n in range(int(min_order), int(max_order) + 1):
        for m in range(-n, n + 1, 2):
            z = ZernikePattern(n, m, r)
            names += [f"T{n},{m}r", f"T{n},{m}a"]
            fields += [
                TangentialField(1.0, z, 0.0, zero, focal_length_m=f),
                TangentialField(0.0, zero, 1.0, z, focal_length_m=f),
            ]
    return ModalBasis(tuple(names), tuple(fields), ("m",) * len(names), f)


def load_modes(tel, *, seed=0):
    """The telescope's gravity responses ``A`` (side) and ``B`` (axial) as two modes.

    Built as :func:`dishsurf.simulate.loads.load_case` builds them (same optics,
    rigging elevation, hub, mirror convention and ``seed``), each scaled to unit normal
    RMS on the equal-area sample of the surface (hub excluded). They keep their
    in-surface and paraboloid parts: a load mode is the whole 3-D response. Built
    once per optics and seed (:func:`dishsurf.structure.loads.unit_gravity_modes`),
    and each remembers its values at the points it was last evaluated at.

    Parameters
    ----------
    tel : Telescope
        Its optics and frame are used.
    seed : int
        Seed of the random part of the gravity responses.

    Returns
    -------
    ModalBasis
        Modes ``gravity_A`` and ``gravity_B``; coefficient = normal RMS, m.
    """
    f = tel.optics.focal_length_m
    r = tel.optics.diameter_m / 2.0
    hub = tel.optics.hub_radius_m
    gravity = GravityLoad(
        f,
        r,
        tel.frame.rigging_elevation_deg,
        hub_radius_m=hub,
        seed=seed,
        x_axis_raises_elevation=tel.frame.x_axis_raises_elevation,
    )
    fields = unit_gravity_modes(gravity, n_points=_LOAD_SAMPLE)
    return ModalBasis(("gravity_A", "gravity_B"), fields, ("m", "m"), f)


def structure_modes(structure, focal_length_m, *, names=None):
    """The load cases of a structure model as modes, one per case.

    Each mode is the case's 3-D displacement interpolated over the surface
    (:meth:`~dishsurf.structure.model.StructureModel.field`), divided by the RMS of
    its normal component at the model's nodes, so that its coefficient is that RMS
    (m). The whole 3-D response is kept: in-surface parts are what the cameras see
    of a load as much as its normal part.

    Parameters
    ----------
    structure : dishsurf.structure.model.StructureModel
        The model.
    focal_length_m : float, m
        Design focal length (the normals).
    names : sequence of str, optional
        The cases to take, in this order (default: all of them).

    Returns
    -------
    ModalBasis
        Modes named after the cases; coefficient = normal RMS at the nodes, m.
    """
    f = _positive("focal_length_m", focal_length_m)
    names = tuple(structure.names if names is None else names)
    fields = []
    for name in names:
        rms = structure.normal_rms_m(name)
        if not rms > 0:
            raise InputError(
                f"structure case {name!r} has no normal displacement at its nodes, "
                "expected a load response that moves the surface"
            )
        fields.append(ScaledField(structure.field(name), 1.0 / rms))
    return ModalBasis(names, tuple(fields), ("m",) * len(names), f)


def cases_in_span(structure, basis, *, tolerance=0.01, relative_to=None):
    """The cases of a structure model that other modes already hold.

    A case is held when the least-squares residual of its 3-D displacement at the
    model's nodes against the 3-D displacements of ``basis`` is below ``tolerance``
    times its size (a uniform temperature change against a focal mode; a wind or
    thermal-gradient shape of low-order Zernike terms against the Zernike modes). Such
    a case added as a free mode would only take those modes' priors away. The size is
    what is left of the case after the modes of ``relative_to`` (the rigid and focal
    ones): a gravity case is mostly rigid sag, and 1 % of that would hide a shape the
    other modes cannot hold. A case that ``relative_to`` holds whole is held.

    Parameters
    ----------
    structure : dishsurf.structure.model.StructureModel
        The model.
    basis : ModalBasis
        The other modes (rigid, focal, Zernike, ...).
    tolerance : float
        Relative residual below which a case counts as held.
    relative_to : ModalBasis, optional
        Modes taken out of a case before its size is measured (default: none, the
        size is the case's whole RMS).

    Returns
    -------
    dict
        Case name -> relative residual, for the held cases only.
    """
    pts = structure.nodes_m
    d = np.stack([np.asarray(c.displacement_m, dtype=float).reshape(-1) for c in structure.cases])
    whole = np.linalg.norm(d, axis=1)
    rest = np.linalg.norm(d - _projected(d, basis, pts), axis=1)
    size = whole
    if relative_to is not None:
        size = np.linalg.norm(d - _projected(d, relative_to, pts), axis=1)
    # Nothing left after relative_to (a millionth of the whole: a focal change against
    # the linearised focal mode leaves 1e-8): held by those modes.
    gone = size <= 1e-6 * np.maximum(whole, 1e-300)
    rel = np.divide(rest, size, out=np.zeros_like(rest), where=~gone)
    return {c.name: float(r) for c, r in zip(structure.cases, rel, strict=True) if r < tolerance}


def _projected(d, basis, pts):
    """Rows of ``d`` (cases' 3-D displacements at ``pts``, flattened) on ``basis``'s span."""
    a = basis.displacements(pts).reshape(len(basis), -1).T
    a = a / np.maximum(np.linalg.norm(a, axis=0), 1e-300)
    # An orthonormal basis of the modes' span (rank-revealing: modes in m and rad,
    # near-dependent ones dropped), every case projected on it at once.
    u, sv, _ = np.linalg.svd(a, full_matrices=False)
    q = u[:, sv > sv[0] * 1e-10]
    return (d @ q) @ q.T


def combine(*bases):
    """The concatenation of bases (mode names must stay unique).

    Parameters
    ----------
    *bases : ModalBasis
        The bases, in order.

    Returns
    -------
    ModalBasis
        With the common focal length of those that have one.
    """
    for b in bases:
        if not isinstance(b, ModalBasis):
            raise InputError(f"combine takes ModalBasis objects, got {type(b).__name__}")
    focals = {b.focal_length_m for b in bases if b.focal_length_m is not None}
    if len(focals) > 1:
        raise InputError(f"bases disagree on the focal length: {sorted(focals)}")
    return ModalBasis(
        sum((b.names for b in bases), ()),
        sum((b.fields for b in bases), ()),
        sum((b.units for b in bases), ()),
        focals.pop() if focals else None,
    )


def remove_modes(values_m, xyz_m, basis):
    """A normal-deviation map minus its least-squares fit by some modes' normals.

    With ``basis = combine(rigid_modes(), focal_mode(F))`` this removes the best-fit
    paraboloid to first order (six rigid motions and the focal change).

    Parameters
    ----------
    values_m : (N,) array_like, m
        Normal deviations at the points.
    xyz_m : (N, 3) array_like, m
        The points, dish frame.
    basis : ModalBasis
        Modes whose normal components are fitted and removed (it needs a focal length).

    Returns
    -------
    (N,) ndarray, m
        The residual.
    """
    v = np.asarray(values_m, dtype=float)
    g = basis.normal(xyz_m)
    if v.shape != (g.shape[1],):
        raise InputError(f"values_m must have shape ({g.shape[1]},), got {v.shape}")
    # Columns scaled to unit norm: rotations (per rad) and translations (per m) differ
    # by the dish size, which would otherwise set lstsq's rank cut.
    a = g.T
    scale = np.linalg.norm(a, axis=0)
    scale[scale == 0.0] = 1.0
    coef, *_ = np.linalg.lstsq(a / scale, v, rcond=None)
    return v - (a / scale) @ coef
