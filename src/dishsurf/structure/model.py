"""The structure model as data: a telescope's own finite-element response, read and interpolated.

A real telescope hands over its structural response as a folder in the format
``dishsurf-structure/1`` (``docs/structure.md``): a manifest ``structure.toml`` and one
CSV per load case, each the 3-D displacement (dish frame) of the same set of surface
nodes under a unit load. :func:`dishsurf.structure.model_files.read_structure` reads and
checks such a folder into a :class:`StructureModel`;
:func:`~dishsurf.structure.model_files.structure_files` gives the texts of one (the
command line writes them, :mod:`dishsurf.cli.structure`); :func:`synthetic_structure`
makes one from the built-in load laws (:mod:`dishsurf.structure.loads`).

The laws
    Each case is scaled by a factor of the observing condition (:func:`law_factor`):

    ==================== ============================== ===========================
    law                  factor                         the case is the response to
    ==================== ============================== ===========================
    ``gravity_cos``      ``cos el - cos el0``           unit side load along +y (A)
    ``gravity_sin``      ``sin el - sin el0``           unit axial load along -z (B)
    ``thermal_uniform``  ``dT``, K                      1 K uniform change
    ``thermal_gradient_x`` ``dT/dx``, K/m               1 K/m gradient along +x
    ``thermal_gradient_y`` ``dT/dy``, K/m               1 K/m gradient along +y
    ``thermal_front_back`` front minus back, K          1 K front-to-back difference
    ``wind``             ``v**2``, (m/s)**2             1 (m/s)**2 from its direction
    ==================== ============================== ===========================

    ``el0`` is the rigging elevation, where the panels were set (the gravity cases
    add nothing there). A wind case holds the response to wind whose windward edge
    is at ``wind_direction_deg`` (azimuth in the aperture plane from +x toward +y);
    wind from another direction is not in general a combination of the cases given.

Uncertainty
    ``uncertainty`` is the 1-sigma relative error of a case's shape, as a fraction
    of the case's RMS, correlated over ``uncertainty_length_m``: how far the FE model
    is trusted. It is carried, not used here; a measurement can take the part of it
    its modes cannot hold as a prior (:mod:`dishsurf.surface.structure_prior`).

Interpolation
    :meth:`StructureModel.field` is a case as a deformation field over the whole
    surface, interpolated on the nodes' ``(x, y)`` (a point's ``z`` is not used, as
    in :mod:`dishsurf.structure.fields`). All cases' components are interpolated
    together by one :class:`scipy.interpolate.CloughTocher2DInterpolator` (a C1
    piecewise cubic on the Delaunay triangulation of the nodes), built once per
    model on first use; points outside the nodes' convex hull (the rim between rim
    nodes, beyond it) take a local thin-plate spline of the 40 nearest nodes
    (:class:`scipy.interpolate.RBFInterpolator`, ``degree=1``), so they are finite.
    Measured on the 2048 QTT actuator points jittered by 0.3 m, 10 % held out, a
    smooth analytic field of tens of mm (``tests/structure/test_model_file.py``):
    held-out error 0.04-0.07 % of the field's RMS per component (0.03-0.05 % inside
    the hull, 0.1-0.5 % at held-out rim nodes, which lie outside the hull of the
    rest). On the shipped QTT model (2048 nodes, 8 cases, 24 components) the build
    takes 0.03-0.04 s and an evaluation at 10,000 points 0.05-0.1 s on the 2-core
    machine. A global thin-plate spline on all the nodes
    (``RBFInterpolator(kernel="thin_plate_spline", degree=1)``) was as accurate
    (0.04-0.09 %) but took 0.3-0.7 s for the same evaluation, 4-10 times as long in
    the same runs, and a measurement evaluates its modes at every point set.
    The values at the last 8 point sets are remembered (as
    :class:`~dishsurf.structure.loads.RememberingField` does), so that repeated
    evaluation at the same targets costs nothing.

    The interpolated field is the backup structure's smooth field. The panels
    follow their actuators (the panel model), so the surface itself differs from it
    between the adjusters.

Examples
--------
>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> x, y = rng.uniform(-5.0, 5.0, (2, 40))
>>> nodes = np.column_stack([x, y, (x**2 + y**2) / 20.0])
>>> model = StructureModel(
...     node_ids=tuple(f"N{i}" for i in range(40)),
...     nodes_m=nodes,
...     cases=(LoadCase("lift", "thermal_uniform", np.tile([0.0, 0.0, 1e-4], (40, 1))),),
...     rigging_elevation_deg=45.0,
...     focal_length_m=5.0,
... )
>>> model.names
('lift',)
>>> np.round(model.field("lift").displacement([[0.5, 0.5, 0.025]]), 9).tolist()
[[0.0, 0.0, 0.0001]]
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
import re
import threading
from collections import OrderedDict
from dataclasses import KW_ONLY, dataclass

import numpy as np

from dishsurf.errors import InputError
from dishsurf.geometry.paraboloid import normal_distance, normals

__all__ = [
    "DEFAULT_SURFACE_TOLERANCE_M",
    "FORMAT",
    "LAWS",
    "MANIFEST",
    "MIN_NODES",
    "InterpolatedCase",
    "LoadCase",
    "StructureModel",
    "gravity_factor",
    "law_factor",
    "synthetic_structure",
]

FORMAT = "dishsurf-structure/1"
MANIFEST = "structure.toml"
#: How far a node may sit off the design paraboloid (along the normal) by default, m.
DEFAULT_SURFACE_TOLERANCE_M = 0.05
#: Fewest nodes a model may have: an interpolation over fewer is not a structure.
MIN_NODES = 10
#: law -> unit of its factor (what one unit of the case's load is).
LAWS = {
    "gravity_cos": "cos el - cos el0 (dimensionless)",
    "gravity_sin": "sin el - sin el0 (dimensionless)",
    "thermal_uniform": "K",
    "thermal_gradient_x": "K/m",
    "thermal_gradient_y": "K/m",
    "thermal_front_back": "K",
    "wind": "(m/s)**2",
}
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_.-]*$")
_SAME_NODE_M = 1e-6
_REMEMBER_SETS = 8
_REMEMBER_MAX_POINTS = 20_000
_FALLBACK_NEIGHBOURS = 40


# --------------------------------------------------------------------------- helpers


def _number(where, name, value, *, low=None, high=None, positive=False):
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise InputError(f"{where}: {name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"{where}: {name} must be finite, got {value!r}")
    if positive and not v > 0:
        raise InputError(f"{where}: {name} must be positive, got {value!r}")
    if (low is not None and v < low) or (high is not None and v > high):
        raise InputError(f"{where}: {name} must be within {low:g}-{high:g}, got {value!r}")
    return v


def _frozen_array(a):
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


def _elevation_rad(name, value):
    return math.radians(_number("gravity law", name, value, low=0.0, high=90.0))


def gravity_factor(law, elevation_deg, rigging_elevation_deg):
    """The factor of a gravity case at an elevation.

    Parameters
    ----------
    law : {"gravity_cos", "gravity_sin"}
        The case's law.
    elevation_deg : float, deg
        Elevation, 0-90.
    rigging_elevation_deg : float, deg
        Rigging elevation ``el0``, 0-90.

    Returns
    -------
    float
        ``cos el - cos el0`` or ``sin el - sin el0``.

    Examples
    --------
    >>> round(gravity_factor("gravity_sin", 90.0, 45.0), 6)
    0.292893
    """
    el = _elevation_rad("elevation_deg", elevation_deg)
    el0 = _elevation_rad("rigging_elevation_deg", rigging_elevation_deg)
    if law == "gravity_cos":
        return math.cos(el) - math.cos(el0)
    if law == "gravity_sin":
        return math.sin(el) - math.sin(el0)
    raise InputError(f"gravity_factor: expected law gravity_cos or gravity_sin, got {law!r}")


def law_factor(
    law,
    *,
    elevation_deg=None,
    rigging_elevation_deg=None,
    delta_t_k=0.0,
    gradient_k_per_m=(0.0, 0.0),
    front_to_back_k=0.0,
    wind_speed_m_s=0.0,
):
    """The factor a case of a law is scaled by in an observing condition.

    Parameters
    ----------
    law : str
        One of :data:`LAWS`.
    elevation_deg, rigging_elevation_deg : float, deg
        Elevation and rigging elevation; needed by the gravity laws only.
    delta_t_k : float, K
        Uniform temperature change since the rigging (``thermal_uniform``).
    gradient_k_per_m : (2,) float, K/m
        ``(dT/dx, dT/dy)`` across the aperture (``thermal_gradient_x``/``_y``).
    front_to_back_k : float, K
        Front minus back temperature of the backup structure (``thermal_front_back``).
    wind_speed_m_s : float, m/s
        Wind speed (``wind``: the factor is its square).

    Returns
    -------
    float

    Examples
    --------
    >>> law_factor("wind", wind_speed_m_s=10.0)
    100.0
    >>> law_factor("thermal_gradient_y", gradient_k_per_m=(0.0, 0.02))
    0.02
    """
    where = f"law {law}"
    if law in ("gravity_cos", "gravity_sin"):
        if elevation_deg is None or rigging_elevation_deg is None:
            raise InputError(f"{where}: needs elevation_deg and rigging_elevation_deg")
        return gravity_factor(law, elevation_deg, rigging_elevation_deg)
    if law == "thermal_uniform":
        return _number(where, "delta_t_k", delta_t_k)
    if law in ("thermal_gradient_x", "thermal_gradient_y"):
        g = tuple(gradient_k_per_m)
        if len(g) != 2:
            raise InputError(f"{where}: gradient_k_per_m must be (dT/dx, dT/dy), got {g!r}")
        return _number(where, "gradient_k_per_m", g[0 if law.endswith("x") else 1])
    if law == "thermal_front_back":
        return _number(where, "front_to_back_k", front_to_back_k)
    if law == "wind":
        return _number(where, "wind_speed_m_s", wind_speed_m_s) ** 2
    raise InputError(f"unknown law {law!r}: expected one of {', '.join(LAWS)}")


# ------------------------------------------------------------------------ load case


@dataclass(frozen=True, eq=False)
class LoadCase:
    """One load case: the displacement of every node under a unit load of its law.

    Parameters
    ----------
    name : str
        Unique within a model, identifier-like (letters, digits, ``_ . -``).
    law : str
        One of :data:`LAWS`; says what one unit of load is.
    displacement_m : (N, 3) array_like, m
        Displacement of the nodes (dish frame), in the model's node order.
    uncertainty : float
        1-sigma relative shape error, a fraction of the case's RMS (0: exact).
    uncertainty_length_m : float or None, m
        Correlation length of that error; required when ``uncertainty > 0``.
    wind_direction_deg : float or None, deg
        Azimuth of the windward edge (from +x toward +y); required for law
        ``wind``, None for every other law.

    Examples
    --------
    >>> LoadCase("t", "thermal_uniform", [[0.0, 0.0, 1e-5]] * 3).displacement_m.shape
    (3, 3)
    """

    name: str
    law: str
    displacement_m: np.ndarray
    uncertainty: float = 0.0
    uncertainty_length_m: float | None = None
    wind_direction_deg: float | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not _NAME.match(self.name):
            raise InputError(
                f"case name {self.name!r}: expected an identifier-like name "
                "(letters, digits, _ . -, not starting with a digit)"
            )
        where = f"case {self.name}"
        if self.law not in LAWS:
            raise InputError(
                f"{where}: unknown law {self.law!r}; expected one of {', '.join(LAWS)}"
            )
        try:
            d = np.array(self.displacement_m, dtype=float)
        except (TypeError, ValueError):
            raise InputError(
                f"{where}: displacement_m must be an (N, 3) array of numbers"
            ) from None
        if d.ndim != 2 or d.shape[1] != 3:
            raise InputError(f"{where}: displacement_m must be (N, 3), got shape {d.shape}")
        if not np.all(np.isfinite(d)):
            raise InputError(f"{where}: displacement_m holds NaN or infinite values")
        object.__setattr__(self, "displacement_m", _frozen_array(d))
        u = _number(where, "uncertainty", self.uncertainty, low=0.0, high=1e6)
        object.__setattr__(self, "uncertainty", u)
        if self.uncertainty_length_m is not None:
            length = _number(
                where, "uncertainty_length_m", self.uncertainty_length_m, positive=True
            )
            object.__setattr__(self, "uncertainty_length_m", length)
        elif u > 0:
            raise InputError(f"{where}: uncertainty {u:g} needs an uncertainty_length_m")
        if self.law == "wind":
            if self.wind_direction_deg is None:
                raise InputError(f"{where}: law wind needs wind_direction_deg")
            object.__setattr__(
                self,
                "wind_direction_deg",
                _number(where, "wind_direction_deg", self.wind_direction_deg),
            )
        elif self.wind_direction_deg is not None:
            raise InputError(
                f"{where}: wind_direction_deg is for law wind only, not {self.law}; drop it"
            )

    def __eq__(self, other):
        if not isinstance(other, LoadCase):
            return NotImplemented
        return _case_key(self) == _case_key(other)

    def __hash__(self):
        return hash(_case_key(self))


def _case_key(c):
    return (
        c.name,
        c.law,
        c.displacement_m.shape,
        c.displacement_m.tobytes(),
        c.uncertainty,
        c.uncertainty_length_m,
        c.wind_direction_deg,
    )


# ------------------------------------------------------------------ structure model


def _check_nodes(node_ids, nodes, focal_length_m, tolerance_m, where):
    """Validated node ids and (N, 3) coordinates; refusals name ``where``."""
    ids = tuple(node_ids)
    if not all(isinstance(i, str) and i.strip() for i in ids):
        raise InputError(f"{where}: node ids must be non-empty strings")
    try:
        pts = np.array(nodes, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{where}: node coordinates must be an (N, 3) array of numbers") from None
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"{where}: node coordinates must be (N, 3), got shape {pts.shape}")
    if len(ids) != len(pts):
        raise InputError(f"{where}: {len(ids)} node ids for {len(pts)} nodes")
    if not np.all(np.isfinite(pts)):
        k = int(np.flatnonzero(~np.all(np.isfinite(pts), axis=1))[0])
        raise InputError(f"{where}: node {ids[k]} has a NaN or infinite coordinate")
    if len(ids) < MIN_NODES:
        raise InputError(f"{where}: {len(ids)} nodes; expected at least {MIN_NODES}")
    seen = {}
    for k, i in enumerate(ids):
        if i in seen:
            raise InputError(f"{where}: node id {i} appears twice")
        seen[i] = k
    from scipy.spatial import cKDTree

    pairs = cKDTree(pts).query_pairs(_SAME_NODE_M, output_type="ndarray")
    if len(pairs):
        a, b = sorted(pairs[0])
        raise InputError(
            f"{where}: nodes {ids[a]} and {ids[b]} have the same coordinates "
            f"(within {_SAME_NODE_M:g} m)"
        )
    off = np.abs(normal_distance(pts, focal_length_m))
    k = int(np.argmax(off))
    if off[k] > tolerance_m:
        raise InputError(
            f"{where}: node {ids[k]} lies {off[k]:.4g} m off the design paraboloid "
            f"(F = {focal_length_m:g} m) along its normal; expected within "
            f"surface_tolerance_m = {tolerance_m:g} m (the worst node; "
            f"{int(np.sum(off > tolerance_m))} beyond)"
        )
    xy = pts[:, :2] - pts[:, :2].mean(axis=0)
    s = np.linalg.svd(xy, compute_uv=False)
    if not s[-1] > 1e-9 * max(s[0], 1e-300):
        raise InputError(f"{where}: the nodes lie on a line in (x, y); expected them over the dish")
    return ids, pts


@dataclass(frozen=True, eq=False)
class StructureModel:
    """A structure's response to unit loads at a set of surface nodes.

    Parameters
    ----------
    node_ids : tuple of str
        Node ids, unique.
    nodes_m : (N, 3) array_like, m
        Node positions on (or within ``surface_tolerance_m`` of) the design surface,
        dish frame.
    cases : tuple of LoadCase
        At least one; names unique; each with N rows, in node order.
    rigging_elevation_deg : float, deg
        Elevation ``el0`` at which the panels were set, 0-90.
    focal_length_m : float, m
        Design focal length the nodes are checked against.
    description : str
        Free text.
    source : dict
        Where the model came from (generator, seed, date, ...): str, int, float or
        bool values.
    path : str or None
        The manifest read, or None for a model built in memory.
    sha256 : str or None
        Hex SHA-256 of the manifest's bytes followed by each case file's bytes in
        the manifest's case order; None for a model built in memory.
    telescope : str
        Informational name of the telescope.
    surface_tolerance_m : float, m
        How far a node may sit off the design paraboloid along the normal.
    """

    node_ids: tuple
    nodes_m: np.ndarray
    cases: tuple
    rigging_elevation_deg: float
    focal_length_m: float
    _: KW_ONLY
    description: str = ""
    source: dict = dataclasses.field(default_factory=dict)
    path: str | None = None
    sha256: str | None = None
    telescope: str = ""
    surface_tolerance_m: float = DEFAULT_SURFACE_TOLERANCE_M

    def __post_init__(self):
        where = "structure model" if self.path is None else str(self.path)
        f = _number(where, "focal_length_m", self.focal_length_m, positive=True)
        object.__setattr__(self, "focal_length_m", f)
        tol = _number(where, "surface_tolerance_m", self.surface_tolerance_m, positive=True)
        object.__setattr__(self, "surface_tolerance_m", tol)
        el0 = _number(where, "rigging_elevation_deg", self.rigging_elevation_deg, low=0, high=90)
        object.__setattr__(self, "rigging_elevation_deg", el0)
        ids, pts = _check_nodes(self.node_ids, self.nodes_m, f, tol, where)
        object.__setattr__(self, "node_ids", ids)
        object.__setattr__(self, "nodes_m", _frozen_array(pts))
        cases = tuple(self.cases)
        if not cases:
            raise InputError(f"{where}: no load cases; expected at least one")
        names = set()
        for c in cases:
            if not isinstance(c, LoadCase):
                raise InputError(f"{where}: cases must be LoadCase objects, got {type(c).__name__}")
            if c.name in names:
                raise InputError(f"{where}: two cases are named {c.name}")
            names.add(c.name)
            if c.displacement_m.shape != pts.shape:
                raise InputError(
                    f"{where}: case {c.name} has {len(c.displacement_m)} rows for {len(pts)} nodes"
                )
        object.__setattr__(self, "cases", cases)
        for name in ("description", "telescope"):
            if not isinstance(getattr(self, name), str):
                raise InputError(f"{where}: {name} must be text, got {getattr(self, name)!r}")
        source = dict(self.source or {})
        for k, v in source.items():
            if not isinstance(k, str) or not isinstance(v, str | int | float | bool):
                raise InputError(
                    f"{where}: source values must be text, numbers or booleans; {k!r} is {v!r}"
                )
        object.__setattr__(self, "source", source)
        self._reset()

    def _reset(self):
        object.__setattr__(self, "_lock", threading.Lock())
        object.__setattr__(self, "_interpolant", None)
        object.__setattr__(self, "_memo", OrderedDict())

    # Pickling: the fields only; the lock does not pickle and the interpolant and the
    # memo are only a faster way to the same values (rebuilt on first use).
    def __getstate__(self):
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def __setstate__(self, state):
        for k, v in state.items():
            object.__setattr__(self, k, v)
        self._reset()

    def __eq__(self, other):
        if not isinstance(other, StructureModel):
            return NotImplemented
        return self._key == other._key

    def __hash__(self):
        return hash(self._key)

    @functools.cached_property
    def _key(self):
        h = hashlib.sha256()
        h.update("\0".join(self.node_ids).encode())
        h.update(self.nodes_m.tobytes())
        for c in self.cases:
            h.update(repr(_case_key(c)[:3] + _case_key(c)[4:]).encode())
            h.update(c.displacement_m.tobytes())
        meta = (self.rigging_elevation_deg, self.focal_length_m, self.surface_tolerance_m)
        h.update(
            repr((meta, self.description, self.telescope, sorted(self.source.items()))).encode()
        )
        return h.hexdigest()

    @property
    def names(self):
        """The case names, in order."""
        return tuple(c.name for c in self.cases)

    def case(self, name):
        """The case called ``name``.

        Parameters
        ----------
        name : str
            The case's name.

        Returns
        -------
        LoadCase
        """
        for c in self.cases:
            if c.name == name:
                return c
        raise InputError(f"no case {name!r} in the structure model; it has {', '.join(self.names)}")

    def field(self, name):
        """A case interpolated over the surface, as a deformation field.

        Parameters
        ----------
        name : str
            The case.

        Returns
        -------
        InterpolatedCase
            ``displacement(xyz_m) -> (N, 3)`` m, for points on or near the surface.
        """
        self.case(name)
        return InterpolatedCase(self, name)

    def fields(self):
        """Every case interpolated over the surface, in case order.

        Returns
        -------
        tuple of InterpolatedCase
        """
        return tuple(InterpolatedCase(self, c.name) for c in self.cases)

    def normal_rms_m(self, name):
        """RMS over the nodes of a case's normal component, m.

        Parameters
        ----------
        name : str
            The case's name.

        Returns
        -------
        float
        """
        d = self.case(name).displacement_m
        n = normals(self.nodes_m[:, 0], self.nodes_m[:, 1], self.focal_length_m)
        return float(np.sqrt(np.mean(np.einsum("ij,ij->i", n, d) ** 2)))

    # -- interpolation

    def _build(self):
        from scipy.interpolate import CloughTocher2DInterpolator, RBFInterpolator

        xy = self.nodes_m[:, :2]
        values = np.concatenate([c.displacement_m for c in self.cases], axis=1)  # (N, 3C)
        inside = CloughTocher2DInterpolator(xy, values)
        outside = RBFInterpolator(
            xy,
            values,
            kernel="thin_plate_spline",
            degree=1,
            neighbors=min(_FALLBACK_NEIGHBOURS, len(xy)),
        )
        return inside, outside

    def _interpolants(self):
        with self._lock:
            if self._interpolant is None:
                object.__setattr__(self, "_interpolant", self._build())
            return self._interpolant

    def _all_cases_at(self, pts):
        """(M, C, 3) displacement of every case at points ``pts`` (M, 3)."""
        if len(pts) <= _REMEMBER_MAX_POINTS:
            key = (pts.shape, pts.tobytes())
            with self._lock:
                found = self._memo.get(key)
                if found is not None:
                    self._memo.move_to_end(key)
                    return found
        inside, outside = self._interpolants()
        xy = pts[:, :2]
        v = inside(xy)
        out = np.isnan(v[:, 0])
        if out.any():
            v[out] = outside(xy[out])
        v = v.reshape(len(pts), len(self.cases), 3)
        v.flags.writeable = False
        if len(pts) <= _REMEMBER_MAX_POINTS:
            with self._lock:
                self._memo[key] = v
                while len(self._memo) > _REMEMBER_SETS:
                    self._memo.popitem(last=False)
        return v


def _surface_points(xyz_m):
    pts = np.ascontiguousarray(xyz_m, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"surface points must be an (N, 3) array, got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise InputError("surface points must be finite")
    return pts


@dataclass(frozen=True)
class InterpolatedCase:
    """One case of a :class:`StructureModel` interpolated over the surface.

    A :class:`~dishsurf.structure.fields.DeformationField`; the interpolant (shared by
    all the model's cases) is built on first use and kept on the model.

    Parameters
    ----------
    model : StructureModel
    name : str
        The case.
    """

    model: StructureModel
    name: str

    def __post_init__(self):
        object.__setattr__(self, "_index", self.model.names.index(self.name))

    def __getstate__(self):
        return {"model": self.model, "name": self.name}

    def __setstate__(self, state):
        object.__setattr__(self, "model", state["model"])
        object.__setattr__(self, "name", state["name"])
        self.__post_init__()

    def displacement(self, xyz_m):
        """Displacement of points on or near the surface.

        Parameters
        ----------
        xyz_m : (N, 3) array_like, m
            Points (dish frame); only ``x, y`` are used.

        Returns
        -------
        (N, 3) ndarray, m
        """
        pts = _surface_points(xyz_m)
        return np.array(self.model._all_cases_at(pts)[:, self._index, :])

    def normal_component(self, xyz_m, focal_length_m):
        """Normal component ``n . d`` at surface points, m.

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
        pts = _surface_points(xyz_m)
        n = normals(pts[:, 0], pts[:, 1], float(focal_length_m))
        return np.einsum("ij,ij->i", n, self.displacement(pts))


# ----------------------------------------------------------------------- generator


def synthetic_structure(
    nodes_m,
    node_ids,
    *,
    focal_length_m,
    radius_m,
    hub_radius_m,
    rigging_elevation_deg,
    x_axis_raises_elevation=True,
    seed=0,
    uncertainty=0.3,
    uncertainty_length_m=None,
    wind_directions_deg=(0.0, 90.0),
    telescope="",
):
    """A structure model of the built-in load laws (:mod:`dishsurf.structure.loads`).

    Cases: ``gravity_A`` (law ``gravity_cos``) and ``gravity_B`` (``gravity_sin``),
    the components of ``GravityLoad(..., seed=seed)``; ``thermal_uniform`` (1 K),
    ``thermal_gradient_x`` and ``_y`` (1 K/m), ``thermal_front_back`` (1 K) of
    ``ThermalLoad``; ``wind_<az>`` of ``WindLoad.at(1.0, az)`` per direction
    (1 (m/s)**2). Each is evaluated at the nodes.

    Parameters
    ----------
    nodes_m : (N, 3) array_like, m
        Nodes on the design surface (dish frame).
    node_ids : sequence of str
        Their ids.
    focal_length_m, radius_m, hub_radius_m : float, m
        Design focal length, aperture radius, hub radius.
    rigging_elevation_deg : float, deg
        Rigging elevation.
    x_axis_raises_elevation : bool
        The frame setting of the telescope (``GravityLoad``).
    seed : int
        Seed of the gravity responses' random parts.
    uncertainty : float
        Relative 1-sigma shape uncertainty given to every case.
    uncertainty_length_m : float, m, optional
        Its correlation length; ``radius_m / 4`` by default.
    wind_directions_deg : sequence of float, deg
        Directions of the wind cases.
    telescope : str
        Informational name.

    Returns
    -------
    StructureModel
        ``source`` records the generator, seed and load parameters.

    Examples
    --------
    >>> import numpy as np
    >>> phi = np.linspace(0.0, 2.0 * np.pi, 24, endpoint=False)
    >>> r = np.repeat([2.0, 4.0, 6.0], 8)
    >>> x, y = r * np.cos(phi), r * np.sin(phi)
    >>> m = synthetic_structure(
    ...     np.column_stack([x, y, (x**2 + y**2) / 19.2]), [f"N{i}" for i in range(24)],
    ...     focal_length_m=4.8, radius_m=6.0, hub_radius_m=0.8, rigging_elevation_deg=50.0)
    >>> m.names
    ('gravity_A', 'gravity_B', 'thermal_uniform', 'thermal_gradient_x', 'thermal_gradient_y', \
'thermal_front_back', 'wind_0', 'wind_90')
    """
    from dishsurf.structure.loads import GravityLoad, ThermalLoad, WindLoad

    pts = np.asarray(nodes_m, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"nodes_m must be (N, 3), got shape {pts.shape}")
    gravity = GravityLoad(
        focal_length_m,
        radius_m,
        rigging_elevation_deg,
        hub_radius_m=hub_radius_m,
        seed=seed,
        x_axis_raises_elevation=x_axis_raises_elevation,
    )
    length = gravity.correlation_length_m if uncertainty_length_m is None else uncertainty_length_m
    thermal = ThermalLoad(focal_length_m, radius_m)
    wind = WindLoad(focal_length_m, radius_m)
    a, b = gravity.components
    shapes = [
        ("gravity_A", "gravity_cos", a, None),
        ("gravity_B", "gravity_sin", b, None),
        ("thermal_uniform", "thermal_uniform", thermal.at(1.0), None),
        (
            "thermal_gradient_x",
            "thermal_gradient_x",
            thermal.at(0.0, gradient_k_per_m=(1, 0)),
            None,
        ),
        (
            "thermal_gradient_y",
            "thermal_gradient_y",
            thermal.at(0.0, gradient_k_per_m=(0, 1)),
            None,
        ),
        ("thermal_front_back", "thermal_front_back", thermal.at(0.0, front_to_back_k=1.0), None),
    ]
    for az in wind_directions_deg:
        az = _number("synthetic_structure", "wind_directions_deg", az)
        shapes.append((f"wind_{az:g}".replace("-", "m"), "wind", wind.at(1.0, az), az))
    cases = tuple(
        LoadCase(
            name,
            law,
            f.displacement(pts),
            uncertainty=uncertainty,
            uncertainty_length_m=length,
            wind_direction_deg=az,
        )
        for name, law, f, az in shapes
    )
    return StructureModel(
        node_ids=tuple(str(i) for i in node_ids),
        nodes_m=pts,
        cases=cases,
        rigging_elevation_deg=rigging_elevation_deg,
        focal_length_m=focal_length_m,
        description=(
            "synthetic structure: the built-in load laws of dishsurf.structure.loads "
            "evaluated at the nodes"
        ),
        source={
            "generator": "dishsurf.structure.model.synthetic_structure",
            "seed": int(seed),
            "radius_m": float(radius_m),
            "hub_radius_m": float(hub_radius_m),
            "x_axis_raises_elevation": bool(x_axis_raises_elevation),
        },
        telescope=str(telescope),
    )
