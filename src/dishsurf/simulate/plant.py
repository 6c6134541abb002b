"""A simulated actuator plant: what the actuators really do to the panels.

The stroke solve (:mod:`dishsurf.actuators.panels`) assumes ideal actuators: a stroke
``s`` moves its corner by exactly ``s`` along the design normal, and the panel between
its four corners follows the bilinear interpolation of their normal motions. The
:class:`Plant` breaks each of those assumptions in a way the solver does not know:

* **gain**: each actuator executes ``g_i`` times the stroke, ``g_i`` drawn uniform in
  ``1 +- gain_error``;
* **axis**: each actuator moves along its own unit axis, tilted from the design normal
  by an angle drawn uniform in ``[0, axis_error_deg]`` toward a uniformly random
  direction in the tangent plane (the corner moves off the normal too);
* **steps**: each commanded stroke is rounded to a whole number of ``step_m`` steps
  before the gain applies (a stroke below half a step does nothing);
* **plate bending** (optional): the panel surface between the corners is the bilinear
  interpolation of the corner normal displacements *plus* a bending term

  .. math:: c\\,(d_{is} + d_{oe} - d_{ie} - d_{os})\\; 4\\,u(1-u)\\,v(1-v),

  with ``d`` the corner normal displacements (inner-start, outer-end, inner-end,
  outer-start), ``u, v`` the panel's radial and azimuth fractions and ``c`` =
  ``bending`` (0.5 by default, i.e. a bulge of 1/8 of the corner twist at the panel
  centre). This is a *stand-in*, not a plate or shell solution: it is zero on every
  panel edge (neighbours stay continuous), zero for corner motions without twist
  (a lift or a tilt of the panel stays exact), and grows with the twist, the corner
  motion a doubly curved panel resists by bending rather than following bilinearly.
  Its size is chosen to be a visible model error, not derived from a panel's
  stiffness.

  A table layout's bilinear panels (four adjusters at the corners of a sector) bend
  the same way. Its other panels (any outline, k >= 3 adjusters) are, to the stroke
  solve, rigid plates: the least-squares plane through their adjusters' normal
  displacements (:func:`~dishsurf.actuators.panels.influence_matrix`). The plant
  adds ``c`` times the thin-plate spline (minimal bending energy, with a linear
  part) through the adjusters' residuals from that plane: zero for a lift or a tilt
  (the residuals vanish; three adjusters always fit a plane), growing with the
  adjusters' departure from a plane, through every adjuster for ``c = 1``. Such a
  panel's edges move on their own (it shares no adjuster with its neighbours). A
  stand-in too, not a plate solution.

Actuator axes: a ring layout's are the design normals at the corners; a table
layout's its own (``axis`` column: the normal or the dish axis,
:func:`~dishsurf.actuators.panels.actuator_axes`). The true axes tilt from these.

Signs and units follow :mod:`dishsurf.actuators.panels`: a stroke > 0 moves a corner
toward the focus; normal displacements > 0 are toward the focus; metres throughout.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import RBFInterpolator
from scipy.spatial import cKDTree

from dishsurf.actuators.panels import actuator_axes, actuator_normals, influence_matrix, locate
from dishsurf.errors import InputError

__all__ = ["Plant"]

# A target farther than this from every actuator (in x, y) is not on a panel corner.
_CORNER_TOL_M = 0.05


def _tangent_basis(n):
    """Two unit vectors perpendicular to each unit normal (rows of ``n``)."""
    ref = np.where(np.abs(n[:, [0]]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = np.cross(n, ref)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(n, e1)
    return e1, e2


def _plate_bending(adj_xy, d, p):
    """Thin-plate spline through the adjusters' residuals from their best-fit plane.

    Parameters
    ----------
    adj_xy : (k, 2) ndarray, m
        The panel's adjusters.
    d : (k,) ndarray, m
        Their normal displacements.
    p : (n, 2) ndarray, m
        Points on the panel.

    Returns
    -------
    (n,) ndarray, m
    """
    design = np.column_stack([np.ones(len(adj_xy)), adj_xy - adj_xy.mean(axis=0)])
    residual = d - design @ np.linalg.lstsq(design, d, rcond=None)[0]
    if not np.any(residual):
        return np.zeros(len(p))
    spline = RBFInterpolator(adj_xy, residual, kernel="thin_plate_spline", degree=1)
    return spline(p)


class Plant:
    """Actuators with gain and axis errors, whole steps and bending panels.

    Parameters
    ----------
    layout : dishsurf.geometry.layout.PanelLayout or TableLayout
        The panels and their actuators (rings, or tables of any panels).
    focal_length_m : float
        Focal length of the design paraboloid, m.
    gain_error : float
        Each actuator's gain is drawn uniform in ``1 +- gain_error``.
    axis_error_deg : float
        Each actuator's axis is tilted from its nominal axis (module docstring) by up
        to this, deg.
    step_m : float
        Commanded strokes are executed in whole steps of this, m (0: continuous).
    plate_bending : bool
        Add the bending term of the module docstring to the panel surfaces.
    bending : float
        ``c`` of the bending term.
    rng : numpy.random.Generator or int
        Source (or seed) of the gains and axes.

    Attributes
    ----------
    gain : (A,) ndarray
    axes : (A, 3) ndarray
        The true unit axes.
    stroke_m : (A,) ndarray
        Executed stroke along each true axis so far (gain and steps included).
    commanded_m : (A,) ndarray
        Sum of the commanded strokes so far (what the operator believes the
        positions are).
    """

    def __init__(
        self,
        layout,
        focal_length_m,
        *,
        gain_error=0.03,
        axis_error_deg=0.5,
        step_m=5e-6,
        plate_bending=True,
        bending=0.5,
        rng,
    ):
        if isinstance(rng, int | np.integer) and not isinstance(rng, bool):
            rng = np.random.default_rng(int(rng))
        if not isinstance(rng, np.random.Generator):
            raise InputError(f"rng must be a numpy.random.Generator or a seed, got {type(rng)}")
        if not (0 <= gain_error < 1):
            raise InputError(f"gain_error must be within [0, 1), got {gain_error!r}")
        if not (0 <= axis_error_deg < 90):
            raise InputError(f"axis_error_deg must be within [0, 90), got {axis_error_deg!r}")
        if not step_m >= 0:
            raise InputError(f"step_m must be >= 0, got {step_m!r}")
        self.layout = layout
        self.focal_length_m = float(focal_length_m)
        self.step_m = float(step_m)
        self.bending = float(bending) if plate_bending else 0.0
        self.normals = actuator_normals(layout, self.focal_length_m)
        nominal = self._nominal_axes()
        n_act = len(self.normals)
        self.gain = 1.0 + rng.uniform(-gain_error, gain_error, n_act)
        tilt = np.radians(axis_error_deg) * rng.uniform(0.0, 1.0, n_act)
        psi = rng.uniform(0.0, 2 * np.pi, n_act)
        e1, e2 = _tangent_basis(nominal)
        side = np.cos(psi)[:, None] * e1 + np.sin(psi)[:, None] * e2
        self.axes = np.cos(tilt)[:, None] * nominal + np.sin(tilt)[:, None] * side
        self.stroke_m = np.zeros(n_act)
        self.commanded_m = np.zeros(n_act)
        self._tree = cKDTree(layout.actuators.xyz(self.focal_length_m)[:, :2])

    def _nominal_axes(self):
        """The axes the stroke solve assumes: a table layout's own, else the normals."""
        if getattr(self.layout, "kind", "rings") == "tables":
            return actuator_axes(self.layout, self.focal_length_m)
        return self.normals

    @property
    def displacement_m(self):
        """Current 3-D displacement of every actuator's corner, (A, 3) m."""
        return self.stroke_m[:, None] * self.axes

    @property
    def corner_normal_m(self):
        """Current normal displacement of every corner (on its design normal), (A,) m."""
        return np.einsum("ij,ij->i", self.displacement_m, self.normals)

    def apply(self, commanded_stroke_m):
        """Execute commanded strokes (increments from the current positions).

        Parameters
        ----------
        commanded_stroke_m : (A,) array_like
            Stroke of each actuator, m (> 0 toward the focus).

        Returns
        -------
        (A, 3) ndarray, m
            The 3-D displacement of each corner this command produced (whole steps,
            true gain, true axis). The positions accumulate in :attr:`stroke_m`.
        """
        s = np.asarray(commanded_stroke_m, dtype=float)
        if s.shape != self.stroke_m.shape or not np.all(np.isfinite(s)):
            raise InputError(f"strokes must be {len(self.stroke_m)} finite values, got {s.shape}")
        executed = np.round(s / self.step_m) * self.step_m if self.step_m > 0 else s.copy()
        executed = executed * self.gain
        self.commanded_m = self.commanded_m + s
        self.stroke_m = self.stroke_m + executed
        return executed[:, None] * self.axes

    def surface_normal_m(self, xy_m):
        """Normal displacement of the panel surfaces at points, (N,) m (0 off the panels).

        Bilinear in the corner normal displacements (a rigid plate on a table
        layout's other panels) plus the bending stand-in of the module docstring.
        """
        xy = np.asarray(xy_m, dtype=float)
        if getattr(self.layout, "kind", "rings") == "tables":
            return self._table_surface(xy)
        panel, u, v = locate(self.layout, xy)
        out = np.zeros(len(xy))
        on = panel >= 0
        u, v = u[on], v[on]
        d = self.corner_normal_m[self.layout.panels.corners[panel[on]]]  # (n, 4)
        w = np.column_stack([(1 - u) * (1 - v), (1 - u) * v, u * v, u * (1 - v)])
        twist = d[:, 0] + d[:, 2] - d[:, 1] - d[:, 3]
        out[on] = np.sum(w * d, axis=1) + self.bending * twist * 4 * u * (1 - u) * v * (1 - v)
        return out

    def _table_surface(self, xy):
        """:meth:`surface_normal_m` of a table layout, panel by panel."""
        d = self.corner_normal_m
        out = influence_matrix(self.layout, self.focal_length_m, xy) @ d  # the solver's model
        if self.bending == 0.0:
            return out
        panels = self.layout.panels
        panel, u, v = locate(self.layout, xy)
        on = np.flatnonzero(panel >= 0)
        bilinear = on[panels.bilinear[panel[on]]]
        if bilinear.size:
            corners = np.zeros((len(panels), 4), dtype=int)  # rows of bilinear panels only
            rows = np.flatnonzero(panels.bilinear)
            corners[rows] = np.stack([panels.adjusters[i] for i in rows])
            c = d[corners[panel[bilinear]]]  # inner-start, inner-end, outer-end, outer-start
            uu, vv = u[bilinear], v[bilinear]
            twist = c[:, 0] + c[:, 2] - c[:, 1] - c[:, 3]
            out[bilinear] += self.bending * twist * 4 * uu * (1 - uu) * vv * (1 - vv)
        plates = on[~panels.bilinear[panel[on]]]
        plates = plates[np.argsort(panel[plates], kind="stable")]
        act_xy = self.layout.actuators.xyz(self.focal_length_m)[:, :2]
        for at in np.split(plates, np.flatnonzero(np.diff(panel[plates])) + 1):
            adj = panels.adjusters[panel[at[0]]] if at.size else ()
            if len(adj) > 3:  # three adjusters always fit their plane
                out[at] += self.bending * _plate_bending(act_xy[adj], d[adj], xy[at])
        return out

    def target_displacement(self, xyz_targets_m):
        """3-D displacement of targets on panel corners: their corner's, (T, 3) m."""
        xyz = np.asarray(xyz_targets_m, dtype=float)
        if xyz.ndim != 2 or xyz.shape[1] != 3:
            raise InputError(f"targets must be an (T, 3) array, got shape {xyz.shape}")
        dist, idx = self._tree.query(xyz[:, :2])
        if np.any(dist > _CORNER_TOL_M):
            worst = int(np.argmax(dist))
            raise InputError(
                f"target {worst} is {dist[worst]:.3f} m from the nearest actuator: "
                "the plant moves targets on panel corners only"
            )
        return self.displacement_m[idx]
