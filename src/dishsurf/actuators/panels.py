"""The panel model: how actuator strokes move the surface, and the strokes that correct it.

Each panel is carried by the actuators at its four corners (shared with the
neighbouring panels). The model is first order in the strokes:

* a stroke ``s`` along a unit axis ``a`` at a corner whose design normal is ``n``
  moves the surface at that corner by ``s * (a . n)`` along the normal (the
  in-surface part of the motion, ``s * |a - (a . n) n|``, changes the surface only
  to second order and is ignored);
* the normal displacement anywhere on a panel is the bilinear interpolation of its
  four corner normal displacements in the panel's (radius, azimuth) coordinates
  ``u = (r - r_in) / (r_out - r_in)`` and ``v = (phi - phi_start) / (phi_end -
  phi_start)``, with weights ``(1 - u)(1 - v)``, ``(1 - u) v``, ``u v`` and
  ``u (1 - v)`` for the inner-start, inner-end, outer-end and outer-start corners.

A panel is stiff but not rigid: bilinear interpolation is what four supports
impose on a thin shell to first order, and it keeps neighbouring panels continuous
across their shared edges. The interpolated quantity is the corner's *normal*
displacement, so at an interior point the actuator contributes ``(a . n_corner) *
weight``: the normal at the corner, not at the point, because the corner's normal
motion is what the bilinear model interpolates (using the point's normal would mix
in the in-surface motion, a second-order effect, and would break the rule that equal
normal corner displacements lift a panel uniformly). With axes along the design
normals ``a . n_corner = 1`` and the weights of a point sum to one.

Layouts given as tables (:class:`~dishsurf.geometry.layout.TableLayout`) have any
number ``k >= 3`` of adjusters per panel. A ring-sector panel with exactly four
adjusters at its corners keeps the bilinear model (the same numbers as the ring
rule). Every other panel is a *rigid plate*: its normal displacement is the plane
``c0 + c1 x + c2 y`` (piston and two tilts, in the aperture plane) fitted by least
squares to its adjusters' normal displacements, so a point's weights are ``[1, x,
y] @ pinv(V)`` with ``V`` the rows ``[1, x_j, y_j]`` of the adjusters; they sum to
one. Rigid rather than a plate with bending because bending needs the panel's
stiffness and how its supports hold it, which a table does not say; the price is
that a panel with k > 3 adjusters has k - 3 stroke combinations that do not move it
in the model (the regulariser sets them smoothest), and a panel's bending is left as
misfit.

Signs (DESIGN.md s3): ``dn > 0`` means the surface sits in front of the design
surface (toward the focus); a stroke > 0 moves a corner toward the focus along its
axis; the correcting strokes ``s`` make ``influence @ s + deviation = 0``.
All lengths are metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.linalg import lapack
from scipy.optimize import lsq_linear
from scipy.sparse.linalg import splu

from dishsurf.blas_threads import one_blas_thread
from dishsurf.errors import FitError, InputError
from dishsurf.geometry.paraboloid import normals

__all__ = [
    "StrokeSolution",
    "actuator_axes",
    "actuator_normals",
    "influence_matrix",
    "locate",
    "panel_surface",
    "solve_strokes",
]

# Points this close outside the inner or outer boundary are on it: radii computed
# from coordinates round, and a rim point should not fall off the dish.
_EDGE_TOL_M = 1e-9
# Axes closer than this to the tangent plane (|a . n| below it, ~89.94 deg from the
# normal) cannot move the surface by a usable amount.
_MIN_AXIS_FACTOR = 1e-3
# Ridge of the regulariser relative to its first differences: strokes far from any
# data decay toward zero over ~1 / sqrt(ridge) = 30 actuator spacings, while next to
# data they follow their neighbours.
_RIDGE = 1e-3
# Refinements of the Tikhonov solution (iterated Tikhonov). Each one shrinks the
# regularisation bias of a data mode with weight theta by mu / (theta + mu): with the
# default regularisation an interior actuator keeps ~(1e-3)**6 of its bias, one on
# the outer edge (two panels, theta ~ 20 mu) ~(1/20)**6, 1e-8; modes the data do not
# see keep the regularised (smooth) values.
_REFINEMENTS = 5


@dataclass(frozen=True)
class StrokeSolution:
    """Correcting strokes and what they leave.

    Attributes
    ----------
    strokes_m : (A,) ndarray
        Stroke of each actuator (> 0 toward the focus along its axis), m.
    sigma_m : (A,) ndarray
        Standard deviation of each stroke propagated from the point sigmas (of the
        unbounded estimate), m; NaN without ``sigma_m``.
    clipped : (A,) bool ndarray
        The stroke sits at a stroke limit.
    determined : (A,) bool ndarray
        At least one point with positive weight lies on a panel of the actuator.
    residual_m : (N,) ndarray
        Normal deviation after the correction, ``deviation + influence @ strokes``;
        points off the panels keep their deviation.
    rms_before_m, rms_after_m : float
        RMS of the deviation and of the residual over the points on the panels.
    axis_factor : (A,) ndarray
        ``a . n`` of each actuator: its axis on its design normal.
    """

    strokes_m: np.ndarray
    sigma_m: np.ndarray
    clipped: np.ndarray
    determined: np.ndarray
    residual_m: np.ndarray
    rms_before_m: float
    rms_after_m: float
    axis_factor: np.ndarray


def actuator_normals(layout, focal_length_m):
    """Design-surface unit normals at the actuators (toward the focus).

    Parameters
    ----------
    layout : dishsurf.geometry.layout.PanelLayout
        The panels and their corner actuators.
    focal_length_m : float
        Focal length of the paraboloid, m.

    Returns
    -------
    (A, 3) ndarray
    """
    xyz = layout.actuators.xyz(focal_length_m)
    return normals(xyz[:, 0], xyz[:, 1], focal_length_m)


def actuator_axes(layout, focal_length_m, *, axis="normal"):
    """Unit axes of the actuators for a telescope's ``[actuators] axis``.

    A table layout's own per-actuator axes (``layout.axis_kinds``) win over ``axis``.

    Parameters
    ----------
    layout : dishsurf.geometry.layout.PanelLayout
        The panels and their corner actuators.
    focal_length_m : float
        Focal length of the paraboloid, m.
    axis : {"normal", "axial"}
        Along the design normal at each actuator, or along the dish axis (+z).

    Returns
    -------
    (A, 3) ndarray
    """
    kinds = getattr(layout, "axis_kinds", None)
    if kinds is not None:
        axial = np.array([k == "axial" for k in kinds])
        out = actuator_normals(layout, focal_length_m)
        out[axial] = [0.0, 0.0, 1.0]
        return out
    if axis == "normal":
        return actuator_normals(layout, focal_length_m)
    if axis == "axial":
        return np.tile([0.0, 0.0, 1.0], (len(layout.actuators), 1))
    raise InputError(f"actuator axis must be 'normal' or 'axial', got {axis!r}")


def _points(xy_m):
    xy = np.asarray(xy_m, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise InputError(f"points must be an (N, 2) array of x, y in m, got shape {xy.shape}")
    return xy


def locate(layout, xy_m):
    """The panel each point lies on, and the point's place on it.

    Parameters
    ----------
    layout : dishsurf.geometry.layout.PanelLayout
        The panels.
    xy_m : (N, 2) array_like
        Points in the dish frame (x, y), m.

    Returns
    -------
    panel : (N,) int ndarray
        Row of ``layout.panels``, -1 off the panelled area (more than 1 nm inside
        the inner boundary or outside the outer one, or not finite).
    u, v : (N,) ndarray
        Fractions of the panel's radial and azimuth spans in [0, 1] (NaN off it).

    Notes
    -----
    A point on a ring boundary belongs to the outer ring, except on the outermost
    boundary; a point on a panel edge in azimuth belongs to the later panel.
    """
    xy = _points(xy_m)
    if getattr(layout, "kind", "rings") == "tables":
        return _locate_table(layout.panels, xy)
    b = np.asarray(layout.boundaries_m, dtype=float)
    counts = np.asarray(layout.panels_per_ring, dtype=int)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    r = np.hypot(xy[:, 0], xy[:, 1])
    n_points = len(xy)
    panel = np.full(n_points, -1)
    u = np.full(n_points, np.nan)
    v = np.full(n_points, np.nan)
    on = np.isfinite(r) & (r >= b[0] - _EDGE_TOL_M) & (r <= b[-1] + _EDGE_TOL_M)
    ring = np.searchsorted(b, r[on], side="right") - 1
    # The outermost boundary closes the last ring; within the tolerance inside the
    # inner boundary is the first.
    ring = np.clip(ring, 0, len(counts) - 1)
    n = counts[ring]
    phi = np.arctan2(xy[on, 1], xy[on, 0])
    t = np.mod(phi - layout.azimuth_offset_rad, 2 * np.pi) * (n / (2 * np.pi))
    # mod can round up to exactly 2 pi: that point is at the end of the last panel.
    k = np.minimum(np.floor(t).astype(int), n - 1)
    panel[on] = first[ring] + k
    u[on] = np.clip((r[on] - b[ring]) / (b[ring + 1] - b[ring]), 0.0, 1.0)
    v[on] = np.clip(t - k, 0.0, 1.0)
    return panel, u, v


def _locate_table(panels, xy):
    """:func:`locate` for a table layout: the first panel (in table order) holding a
    point; ``u, v`` of sector panels, NaN on polygons."""
    from scipy.spatial import cKDTree

    n_points = len(xy)
    panel = np.full(n_points, -1)
    u = np.full(n_points, np.nan)
    v = np.full(n_points, np.nan)
    finite = np.flatnonzero(np.all(np.isfinite(xy), axis=1))
    if not finite.size:
        return panel, u, v
    tree = cKDTree(xy[finite])
    near = tree.query_ball_point(panels.centre_m, panels.extent_m + 10 * _EDGE_TOL_M)
    for i, cand in enumerate(near):
        if not cand:
            continue
        idx = finite[np.asarray(cand)]
        idx = idx[panel[idx] < 0]
        if not idx.size:
            continue
        p = xy[idx]
        if panels.sector[i]:
            inside, ui, vi = _in_sector(panels, i, p)
            u[idx[inside]], v[idx[inside]] = ui[inside], vi[inside]
        else:
            inside = _in_polygon(panels.outline_m[i], p)
        panel[idx[inside]] = i
    return panel, u, v


def _in_sector(panels, i, p):
    r_in, r_out = panels.r_inner_m[i], panels.r_outer_m[i]
    a, width = panels.phi_start_rad[i], panels.phi_end_rad[i] - panels.phi_start_rad[i]
    r = np.hypot(p[:, 0], p[:, 1])
    t = np.mod(np.arctan2(p[:, 1], p[:, 0]) - a, 2 * np.pi)
    tol = _EDGE_TOL_M / np.maximum(r, _EDGE_TOL_M)
    t = np.where(t > 2 * np.pi - tol, t - 2 * np.pi, t)  # just before the start edge
    inside = (r >= r_in - _EDGE_TOL_M) & (r <= r_out + _EDGE_TOL_M)
    inside &= (t >= -tol) & (t <= width + tol)
    return inside, np.clip((r - r_in) / (r_out - r_in), 0, 1), np.clip(t / width, 0, 1)


def _in_polygon(outline, p):
    """Even-odd rule: a horizontal ray from each point crosses the edges an odd number
    of times when the point is inside."""
    x0, y0 = outline.T
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    px, py = p[:, 0:1], p[:, 1:2]
    crosses = (y0 > py) != (y1 > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = x0 + (py - y0) * (x1 - x0) / (y1 - y0)
    return np.count_nonzero(crosses & (px < x_at), axis=1) % 2 == 1


def _plate_weights(adj_xy, p):
    """Rigid-plate weights (n, k) of points ``p`` on a panel with adjusters ``adj_xy``."""
    c = adj_xy.mean(axis=0)
    vander = np.column_stack([np.ones(len(adj_xy)), adj_xy - c])
    return np.column_stack([np.ones(len(p)), p - c]) @ np.linalg.pinv(vander)


def _table_weights(layout, panel, u, v, xy):
    """Rows, columns and weights of the influence of a table layout's points."""
    panels = layout.panels
    act = layout.actuators
    act_xy = np.column_stack(
        [act.radius_m * np.cos(act.azimuth_rad), act.radius_m * np.sin(act.azimuth_rad)]
    )
    rows, cols, vals = [], [], []
    on = np.flatnonzero(panel >= 0)
    order = on[np.argsort(panel[on], kind="stable")]
    starts = np.flatnonzero(np.diff(np.r_[-1, panel[order]]))
    for pts in np.split(order, starts[1:]):
        if not pts.size:
            continue
        i = panel[pts[0]]
        adj = panels.adjusters[i]
        if panels.bilinear[i]:
            uu, vv = u[pts], v[pts]
            w = np.column_stack([(1 - uu) * (1 - vv), (1 - uu) * vv, uu * vv, uu * (1 - vv)])
        else:
            w = _plate_weights(act_xy[adj], xy[pts])
        rows.append(np.repeat(pts, len(adj)))
        cols.append(np.tile(adj, len(pts)))
        vals.append(w.ravel())
    if not rows:
        return np.zeros(0, int), np.zeros(0, int), np.zeros(0)
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)


def _axis_factor(layout, focal_length_m, axes):
    """``a . n`` per actuator, exactly 1 for the default (normal) axes."""
    n_act = len(layout.actuators)
    if axes is None:
        return np.ones(n_act)
    a = np.asarray(axes, dtype=float)
    if a.shape != (n_act, 3):
        raise InputError(f"axes must be an ({n_act}, 3) array of unit vectors, got {a.shape}")
    length = np.linalg.norm(a, axis=1)
    if not np.all(np.isfinite(length) & (length > 0)):
        raise InputError("actuator axes must be finite, non-zero vectors")
    factor = np.einsum("ij,ij->i", a, actuator_normals(layout, focal_length_m)) / length
    if np.any(factor < _MIN_AXIS_FACTOR):
        worst = int(np.argmin(factor))
        raise InputError(
            f"actuator {worst} axis is {np.degrees(np.arccos(np.clip(factor[worst], -1, 1))):.2f}"
            " deg from its normal: axes must point to the focus side, off the tangent plane"
        )
    return factor


def influence_matrix(layout, focal_length_m, xy_m, *, axes=None):
    """Normal displacement at points per unit stroke of each actuator.

    Parameters
    ----------
    layout : dishsurf.geometry.layout.PanelLayout
        The panels and their corner actuators.
    focal_length_m : float
        Focal length of the paraboloid, m.
    xy_m : (N, 2) array_like
        Points in the dish frame (x, y), m.
    axes : (A, 3) array_like, optional
        Actuator axes (normalised here); by default the design normals at the
        actuators (``a . n = 1``).

    Returns
    -------
    scipy.sparse.csr_matrix, shape (N, A)
        Row ``i`` holds the bilinear weights of the point's four panel corners times
        each corner actuator's ``a . n_corner`` (the module docstring says why the
        corner's normal); rows of points off the panels are empty. Dimensionless
        (m of normal displacement per m of stroke).
    """
    xy = _points(xy_m)
    panel, u, v = locate(layout, xy)
    factor = _axis_factor(layout, focal_length_m, axes)
    if getattr(layout, "kind", "rings") == "tables":
        rows, cols, w = _table_weights(layout, panel, u, v, xy)
        g = sp.coo_matrix(
            (w * factor[cols], (rows, cols)), shape=(len(xy), len(layout.actuators))
        ).tocsr()
        g.eliminate_zeros()
        return g
    rows = np.flatnonzero(panel >= 0)
    u, v = u[rows], v[rows]
    w = np.column_stack([(1 - u) * (1 - v), (1 - u) * v, u * v, u * (1 - v)])
    cols = layout.panels.corners[panel[rows]]
    g = sp.coo_matrix(
        ((w * factor[cols]).ravel(), (np.repeat(rows, 4), cols.ravel())),
        shape=(len(xy), len(layout.actuators)),
    ).tocsr()  # sums duplicate corners (a ring of one panel) and sorts the rows
    g.eliminate_zeros()  # points on an edge touch only that edge's corners
    return g


def panel_surface(layout, focal_length_m, strokes_m, xy_m, *, axes=None):
    """Normal displacement that strokes produce at points (``influence @ strokes``).

    Parameters
    ----------
    layout : dishsurf.geometry.layout.PanelLayout
        The panels and their corner actuators.
    focal_length_m : float
        Focal length of the paraboloid, m.
    strokes_m : (A,) array_like
        Stroke of each actuator, m (> 0 toward the focus along its axis).
    xy_m : (N, 2) array_like
        Points in the dish frame (x, y), m.
    axes : (A, 3) array_like, optional
        Actuator axes; by default the design normals.

    Returns
    -------
    (N,) ndarray, m
        Zero off the panels.
    """
    s = np.asarray(strokes_m, dtype=float)
    if s.shape != (len(layout.actuators),):
        raise InputError(f"strokes must have one value per actuator ({len(layout.actuators)})")
    return influence_matrix(layout, focal_length_m, xy_m, axes=axes) @ s


def _neighbour_differences(layout):
    """First differences (E, A) along the panel edges between actuators.

    A table layout's bilinear panels join their corners in order as the rings do;
    its other panels join every pair of their adjusters.
    """
    if getattr(layout, "kind", "rings") == "tables":
        pairs = np.concatenate(
            [
                _panel_pairs(a, b)
                for a, b in zip(layout.panels.adjusters, layout.panels.bilinear, strict=True)
            ]
        )
    else:
        c = layout.panels.corners
        pairs = np.concatenate([c[:, [0, 1]], c[:, [1, 2]], c[:, [2, 3]], c[:, [3, 0]]])
    pairs = np.unique(np.sort(pairs, axis=1), axis=0)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    e = np.arange(len(pairs))
    return sp.csr_matrix(
        (np.repeat([[1.0, -1.0]], len(pairs), axis=0).ravel(), (np.repeat(e, 2), pairs.ravel())),
        shape=(len(pairs), len(layout.actuators)),
    )


def _panel_pairs(adj, bilinear):
    if bilinear:
        return np.column_stack([adj, np.roll(adj, -1)])
    i, j = np.triu_indices(len(adj), 1)
    return np.column_stack([adj[i], adj[j]])


def _vector(values, n, name, *, positive=False, nonnegative=False):
    x = np.asarray(values, dtype=float)
    if x.shape != (n,):
        raise InputError(f"{name} must have one value per point ({n}), got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise InputError(f"{name} must be finite")
    if positive and not np.all(x > 0):
        raise InputError(f"{name} must be > 0")
    if nonnegative and np.any(x < 0):
        raise InputError(f"{name} must be >= 0")
    return x


def _limits(limits_m, n_act):
    lo, hi = (np.broadcast_to(np.asarray(x, dtype=float), (n_act,)) for x in limits_m)
    if not np.all(lo < hi):
        raise InputError("stroke limits must be (low, high) with low < high")
    return lo, hi


def solve_strokes(
    layout,
    focal_length_m,
    xy_m,
    deviation_m,
    *,
    weights=None,
    sigma_m=None,
    regularisation=1e-3,
    limits_m=None,
    axes=None,
):
    """Strokes that cancel a measured normal deviation, all actuators at once.

    The strokes minimise the weighted misfit ``sum w (G s + d)**2`` of the panel
    model ``G`` (:func:`influence_matrix`) to the deviation ``d``. Shared corners
    couple the panels, so the whole dish is one sparse system. Actuators the data
    leave free (no point on their panels, or too few points on a panel to fix its
    four corners) are set by the regulariser

    .. math:: \\mu\\,(\\|D s\\|^2 + 10^{-3} \\|s\\|^2),
              \\quad \\mu = \\lambda\\,\\overline{\\mathrm{diag}(G^T W G)},

    with ``D`` the first differences between actuators joined by a panel edge and
    the mean over the determined actuators (so ``lambda`` is relative to the data
    weight one actuator gets): free strokes follow their neighbours and, far from
    any data, decay toward zero. The Tikhonov solution is refined five times
    (iterated Tikhonov, one sparse LU factorisation), which removes the bias of the
    regulariser from the modes the data determine: the result approaches the
    smoothest of the least-squares solutions.

    Parameters
    ----------
    layout : dishsurf.geometry.layout.PanelLayout
        The panels and their corner actuators.
    focal_length_m : float
        Focal length of the paraboloid, m.
    xy_m : (N, 2) array_like
        Measured points in the dish frame (x, y), m. Points off the panels are kept
        in the residual but cannot be corrected.
    deviation_m : (N,) array_like
        Normal deviation at the points (> 0 toward the focus), m.
    weights : (N,) array_like, optional
        Weight of each point's squared misfit (>= 0); by default ``1 / sigma**2``
        with ``sigma_m``, else 1.
    sigma_m : (N,) array_like, optional
        Standard deviation of each deviation, m (> 0). Propagated to the strokes
        (with any weights) through the linear estimator, exactly: six block-tridiagonal
        solves with A right sides each (a dense A x A matrix), ~0.5-1 s for qtt's 2048
        actuators on one core (``benchmarks/bench_strokes.py``; ~50 ms without).
    regularisation : float
        ``lambda`` above (> 0).
    limits_m : tuple of (float or (A,) array_like), optional
        ``(low, high)`` stroke limits, m. When the unbounded strokes break them the
        problem is solved again with the bounds (``scipy.optimize.lsq_linear``), the
        regulariser then pulling toward the unbounded strokes, so that neighbours of
        a limited actuator take up what it cannot do.
    axes : (A, 3) array_like, optional
        Actuator axes; by default the design normals.

    Returns
    -------
    StrokeSolution
    """
    xy = _points(xy_m)
    n_points = len(xy)
    n_act = len(layout.actuators)
    d = _vector(deviation_m, n_points, "deviation_m")
    sigma = None if sigma_m is None else _vector(sigma_m, n_points, "sigma_m", positive=True)
    if weights is not None:
        w = _vector(weights, n_points, "weights", nonnegative=True)
    else:
        w = np.ones(n_points) if sigma is None else sigma**-2
    if not (np.isfinite(regularisation) and regularisation > 0):
        raise InputError(f"regularisation must be > 0, got {regularisation}")
    factor = _axis_factor(layout, focal_length_m, axes)
    g = influence_matrix(layout, focal_length_m, xy, axes=axes)
    wg = sp.diags(w) @ g
    h = (g.T @ wg).tocsc()
    data_weight = h.diagonal()
    determined = data_weight > 0
    if not determined.any():
        raise InputError("no point with a positive weight lies on a panel")
    mu = regularisation * float(np.mean(data_weight[determined]))
    diff = _neighbour_differences(layout)
    reg = (diff.T @ diff + _RIDGE * sp.identity(n_act)).tocsc()
    m = (h + mu * reg).tocsc()
    lu = splu(m, permc_spec="MMD_AT_PLUS_A")
    rhs = -(wg.T @ d)
    s = lu.solve(rhs)
    for _ in range(_REFINEMENTS):
        s = lu.solve(rhs + mu * (reg @ s))

    sigma_s = np.full(n_act, np.nan)
    if sigma is not None:
        sigma_s = np.sqrt(_stroke_variance(m, mu * reg, wg.T @ sp.diags(sigma**2) @ wg))

    clipped = np.zeros(n_act, dtype=bool)
    if limits_m is not None:
        lo, hi = _limits(limits_m, n_act)
        if np.any((s < lo) | (s > hi)):
            s, clipped = _bounded(g, w, d, diff, mu, s, lo, hi)

    residual = d + g @ s
    on = np.diff(g.indptr) > 0  # not empty: some point determines an actuator
    return StrokeSolution(
        strokes_m=s,
        sigma_m=sigma_s,
        clipped=clipped,
        determined=determined,
        residual_m=residual,
        rms_before_m=float(np.sqrt(np.mean(d[on] ** 2))),
        rms_after_m=float(np.sqrt(np.mean(residual[on] ** 2))),
        axis_factor=factor,
    )


def _stroke_variance(lu_matrix, mu_reg, h_sigma):
    """Diagonal of the covariance of the refined estimate, ``P H_sigma P``.

    The estimate is ``s = P G^T W d`` with ``P = sum_i (M^-1 mu R)^i M^-1`` (one
    term per pass), ``M = H + mu R``; ``P`` is symmetric. It is built as the solve
    builds ``s``: ``P_0 = M^-1``, ``P_k = M^-1 (I + mu R P_{k-1})``, each ``M^-1`` a
    block-tridiagonal solve (:class:`_BlockTridiagonal`) on all ``A`` columns at
    once, ~``3 w A^2`` flops a pass for levels of ``w`` actuators (qtt: w ~ 53,
    A = 2048), where a dense product takes ``2 A^3`` (26x that). ``P`` itself is dense
    (A x A): the variance of one stroke needs a whole row of it.
    """
    # Hundreds of small products: a second BLAS thread on a busy core makes them
    # ~10x slower (dishsurf.blas_threads), so one whatever the caller's setting.
    with one_blas_thread():
        solver = _BlockTridiagonal(lu_matrix)
        order = solver.order
        mu_reg_p = mu_reg.tocsr()[order][:, order]
        p = solver.solve(np.eye(len(order)), symmetric=True, identity=True)
        for _ in range(_REFINEMENTS):
            rhs = mu_reg_p @ p
            rhs[np.diag_indices_from(rhs)] += 1.0
            p = solver.solve(rhs, symmetric=True)
    hp = h_sigma.tocsr()[order][:, order] @ p  # = H_sigma P, P symmetric
    var = np.empty(len(order))
    var[order] = np.einsum("ij,ij->j", hp, p)
    return np.maximum(var, 0.0)


def _bfs_levels(pattern):
    """Actuators in breadth-first levels of the coupling graph, and level starts.

    Entries of the matrix join only equal or neighbouring levels, so in this order
    it is block tridiagonal. Each connected part starts from the far end of a first
    search (a pseudo-peripheral node), which makes many narrow levels.
    """
    from scipy.sparse.csgraph import connected_components

    pattern = sp.csr_matrix(pattern)
    pattern = sp.csr_matrix((np.ones(pattern.nnz), pattern.indices, pattern.indptr), pattern.shape)
    n = pattern.shape[0]
    _, part = connected_components(pattern, directed=False)
    order, starts = [], []
    for c in range(part.max() + 1):
        nodes = np.flatnonzero(part == c)
        far = _bfs_depth(pattern, nodes[0])[nodes]
        depth = _bfs_depth(pattern, nodes[np.argmax(far)])[nodes]
        by_depth = np.argsort(depth, kind="stable")
        widths = np.bincount(depth)
        starts.append(sum(map(len, order)) + np.concatenate([[0], np.cumsum(widths)[:-1]]))
        order.append(nodes[by_depth])
    return np.concatenate(order), np.concatenate(starts + [[n]])


def _bfs_depth(pattern, root):
    """Breadth-first depth of every node from ``root`` (-1 where unreachable)."""
    from scipy.sparse.csgraph import shortest_path

    d = shortest_path(pattern, directed=False, unweighted=True, indices=root)
    return np.where(np.isfinite(d), d, -1).astype(int)


class _BlockTridiagonal:
    """Inverse of a sparse symmetric matrix applied to many columns, in level blocks.

    In the breadth-first level order (:func:`_bfs_levels`) the matrix is block
    tridiagonal, with sparse couplings ``C_k`` of level ``k`` to level ``k - 1``. Its
    block ``L D L^T`` factorisation has ``L_{k,k-1} = C_k D_{k-1}^-1`` and the Schur
    complements ``D_k = M_kk - C_k D_{k-1}^-1 C_k^T`` (dense, kept as their inverses).
    A solve is then one dense product with ``D_k^-1`` per level each way, on all
    columns at once (level-3 BLAS), and a sparse product with ``C_k``: ~``4 w^2``
    flops per entry of the right side for levels of ``w`` actuators, where a sparse
    solver works a column at a time (SuperLU: ~10 s for the 2048 columns of qtt).
    """

    def __init__(self, matrix):
        self.order, self._starts = _bfs_levels(matrix)
        mp = matrix.tocsr()[self.order][:, self.order]
        s = self._starts
        # D_k^-1; C_k (sparse, the rows of level k) and its transpose.
        self._inv, self._coupling, self._coupling_t = [], [None], [None]
        for k in range(len(s) - 1):
            d = mp[s[k] : s[k + 1], s[k] : s[k + 1]].toarray()
            if k:
                c = mp[s[k] : s[k + 1], s[k - 1] : s[k]].tocsr()
                self._coupling.append(c)
                self._coupling_t.append(c.T.tocsr())
                d -= c @ (c @ self._inv[-1]).T  # C D^-1 C^T, D^-1 symmetric
            self._inv.append(_inverse_spd(d))

    def solve(self, rhs, *, symmetric=False, identity=False):
        """``matrix^-1 @ rhs`` for a dense ``rhs`` (A, A or K) in level order, in place.

        ``symmetric``: the result is known to be symmetric, so the back substitution
        stops, for the columns of level ``j``, at level ``j`` (a quarter of the work)
        and the rest is mirrored. ``identity``: ``rhs`` is the identity, so the forward
        substitution skips its zero upper block triangle (half of it).
        """
        x = rhs
        s = self._starts
        n_levels = len(s) - 1
        n_cols = x.shape[1]
        for k in range(n_levels):  # L z = b, then u = D^-1 z
            rows = slice(s[k], s[k + 1])
            cols = slice(0, s[k + 1] if identity else n_cols)
            if k:
                x[rows, cols] -= self._coupling[k] @ x[s[k - 1] : s[k], cols]
            x[rows, cols] = self._inv[k] @ x[rows, cols]
        for k in range(n_levels - 2, -1, -1):  # L^T x = u
            rows = slice(s[k], s[k + 1])
            cols = slice(0, s[k + 1] if symmetric else n_cols)
            below = self._coupling_t[k + 1] @ x[s[k + 1] : s[k + 2], cols]
            x[rows, cols] -= self._inv[k] @ below
        if symmetric:  # the block upper triangle from the lower one
            for k in range(n_levels - 1):
                x[s[k] : s[k + 1], s[k + 1] :] = x[s[k + 1] :, s[k] : s[k + 1]].T
        return x


def _inverse_spd(block):
    """Inverse of a dense symmetric positive definite block (Cholesky)."""
    factor, info = lapack.dpotrf(block, lower=True, clean=True)
    if info == 0:
        inv, info = lapack.dpotri(factor, lower=True)
    if info != 0:
        raise FitError("the stroke normal equations are not positive definite")
    return np.tril(inv) + np.tril(inv, -1).T  # potri fills the lower triangle only


def _bounded(g, w, d, diff, mu, s_free, lo, hi):
    """The bounded solve: data misfit plus the regulariser about the unbounded strokes."""
    n_act = g.shape[1]
    c = sp.vstack([diff, np.sqrt(_RIDGE) * sp.identity(n_act)]).tocsr()
    sw = np.sqrt(w)
    a = sp.vstack([sp.diags(sw) @ g, np.sqrt(mu) * c]).tocsr()
    b = np.concatenate([-sw * d, np.sqrt(mu) * (c @ s_free)])
    res = lsq_linear(a, b, bounds=(lo, hi), method="trf", tol=1e-12, lsmr_tol="auto")
    s = np.clip(res.x, lo, hi)
    # trf keeps its iterates strictly inside the bounds: snap those it found active.
    s[res.active_mask < 0] = lo[res.active_mask < 0]
    s[res.active_mask > 0] = hi[res.active_mask > 0]
    return s, res.active_mask != 0
