"""Best-fit paraboloids of measured reflector points, by every method of the seeds.

Every method answers the same question, where the best-fit paraboloid is and how far
each point lies from it, and returns a :class:`SurfaceFit`:

``rigid``
    Rigid-body fit (seeds/003 s1.3): the five pose parameters of a paraboloid of
    revolution (two rotations, the vertex) and its focal length, minimising true
    orthogonal distances (the paper's algebraic residual of its eq. 17 as an option).
    It finds its own start from any pose.
``fixed-focal``
    The same with the focal length given (seeds/003 s1.4).
``quadric``
    The eigenvalue method (seeds/003 s1.2): an algebraic fit of a quadric with
    eigenvalues (1, 1, 0), then completion of the square in the rotated frame. Its
    vertex is reported in the measurement frame; the paper's rotated-frame translation
    is kept in ``extra``.
``linear``
    Small-deformation normal-deviation fit (seeds/003 s1.1): one linear solve for the
    rotations, vertex shift and focal change about the design paraboloid, valid only
    for small motions, as the paper says.
``zpoly``
    The six-term polynomial ``z = c0 + c1 x + c2 y + c3 xy + c4 x^2 + c5 y^2``
    (seeds/000 eq. 3), whose axis stays along the measurement z.

Pose convention (:mod:`dishsurf.geometry.frames`): ``X_meas = R_y(beta) R_x(alpha)
X_dish + T``, active rotations, ``T`` the vertex.

Residuals are signed normal distances (m, positive toward the focus) of every input
point, rejected ones included; RMS values are over the retained points. Parameter
uncertainties are 1 sigma from the Jacobian and the residual variance.

The solvers work on the cloud centred on its mean and scaled to unit RMS radius, so a
cloud on a site grid fits as it would at the origin; every result is mapped back to the
input frame (``linear`` excepted, whose design vertex is the input frame's origin). A
fit that is undetermined (no degrees of freedom, a condition number beyond
:data:`CONDITION_LIMIT`, a sigma that is not finite, a focal length not bounded above)
raises :class:`~dishsurf.errors.FitError` rather than return numbers.
"""

from __future__ import annotations

import warnings
from contextlib import nullcontext
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
from scipy.optimize import least_squares

from dishsurf.blas_threads import one_blas_thread
from dishsurf.errors import DishsurfWarning, FitError, InputError
from dishsurf.geometry.frames import DishPose, axis_angles, pose_matrix, pose_matrix_derivatives
from dishsurf.geometry.paraboloid import normal_distance
from dishsurf.surface.posed_paraboloid import _blocks, columns, distances_and_jacobian
from dishsurf.surface.posed_paraboloid import distances as column_distances

__all__ = [
    "CONDITION_LIMIT",
    "FOCAL_LENGTH_RELATIVE_SIGMA_LIMIT",
    "METHODS",
    "SurfaceFit",
    "fit_paraboloid",
]

METHODS = ("rigid", "fixed-focal", "quadric", "linear", "zpoly")

# Names of the geometric parameters every paraboloid result reports, in this order.
_GEOMETRY = ("rotation_x", "rotation_y", "vertex_x", "vertex_y", "vertex_z", "focal_length")


def _readonly(a):
    a = np.array(a, dtype=float if np.asarray(a).dtype != bool else bool)
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class SurfaceFit:
    """The result of a best-fit paraboloid.

    Attributes
    ----------
    method : str
        One of :data:`METHODS`.
    param_names : tuple of str
        Names of the parameters the method itself solved for.
    params, param_sigmas : ndarray
        Their values and 1-sigma uncertainties (SI: m, rad).
    covariance : ndarray
        Their covariance matrix.
    focal_length_m, focal_length_sigma_m : float
        The fitted focal length (for ``zpoly``: of the mean curvature at the vertex;
        for ``fixed-focal``: the given value, sigma 0).
    rotation_x_rad, rotation_y_rad : float
        alpha and beta of the pose convention.
    rotation_sigma_rad : (2,) ndarray
    vertex_m, vertex_sigma_m : (3,) ndarray
        The vertex in the input frame, which is also the pose translation.
    axis : (3,) ndarray
        Unit vector from vertex to focus in the input frame.
    residuals_m : (N,) ndarray
        Signed normal residual of every input point (rejected ones included).
    half_path_factors : (N,) ndarray
        Per point, the factor that turns its normal residual into a half-path error.
    inliers : (N,) bool ndarray
        The points the fit retained.
    rms_normal_m, rms_axial_m, rms_half_path_m : float
        (Weighted) RMS of the retained residuals in each measure.
    iterations : int
    converged : bool
    condition_number : float
        Of the column-scaled Jacobian in the solvers' centred, scaled frame (so it
        does not depend on where the cloud sits): large values mean nearly dependent
        parameters (the rotation about the centre of curvature of a shallow dish).
        Beyond :data:`CONDITION_LIMIT` the fit is undetermined.
    message : str
    extra : mapping
        Method-specific values (e.g. the ``zpoly`` coefficients, in the input frame).
    determined : bool
        False only for a result returned with ``strict=False`` that is undetermined
        (its uncertainties are then not meaningful).
    """

    method: str
    param_names: tuple
    params: np.ndarray
    param_sigmas: np.ndarray
    covariance: np.ndarray
    focal_length_m: float
    focal_length_sigma_m: float
    rotation_x_rad: float
    rotation_y_rad: float
    rotation_sigma_rad: np.ndarray
    vertex_m: np.ndarray
    vertex_sigma_m: np.ndarray
    axis: np.ndarray
    residuals_m: np.ndarray
    half_path_factors: np.ndarray
    inliers: np.ndarray
    rms_normal_m: float
    rms_axial_m: float
    rms_half_path_m: float
    iterations: int
    converged: bool
    condition_number: float
    message: str
    extra: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))
    determined: bool = True

    @property
    def translation_m(self):
        """The pose translation, which is the vertex (3,), m."""
        return self.vertex_m

    @property
    def focus_m(self):
        """The focus in the input frame (3,), m."""
        return self.vertex_m + self.focal_length_m * self.axis

    @property
    def pose(self):
        """The fitted :class:`~dishsurf.geometry.frames.DishPose`."""
        return DishPose(self.rotation_x_rad, self.rotation_y_rad, self.vertex_m)

    @property
    def n_points(self):
        """Number of points handed to the fit."""
        return int(self.residuals_m.size)

    @property
    def n_rejected(self):
        """Number of points the robust mode dropped."""
        return int(self.inliers.size - np.count_nonzero(self.inliers))

    @property
    def rejected_indices(self):
        """Indices (into the input) of the dropped points."""
        return np.flatnonzero(~self.inliers)

    def to_dish_frame(self, points):
        """Input-frame points (N, 3) to the fitted dish frame (vertex origin, +z axis)."""
        return self.pose.to_dish(points)


# --------------------------------------------------------------------------------------
# Surfaces: what a solution is, and the distance of points from it.


@dataclass(frozen=True)
class _Paraboloid:
    alpha: float
    beta: float
    vertex: np.ndarray
    focal_length: float

    def distances(self, points):
        """Signed normal distance (N,) and half-path factor (N,) of each point."""
        return self.column_distances(columns(points))

    def column_distances(self, cols):
        """The same of the points' coordinate columns (three (N,) arrays)."""
        return column_distances(cols, self.alpha, self.beta, self.vertex, self.focal_length)


@dataclass(frozen=True)
class _ZPolynomial:
    coefficients: np.ndarray  # c0..c5

    def distances(self, points):
        c = self.coefficients
        x, y, z = points[:, 0], points[:, 1], points[:, 2]
        height = c[0] + c[1] * x + c[2] * y + c[3] * x * y + c[4] * x * x + c[5] * y * y
        gx = c[1] + c[3] * y + 2.0 * c[4] * x
        gy = c[2] + c[3] * x + 2.0 * c[5] * y
        cos_tilt = 1.0 / np.sqrt(1.0 + gx * gx + gy * gy)
        # Distance along the normal to first order in the height residual; the
        # neglected term is ~ residual^2 * curvature, below 1e-9 m for mm residuals.
        sign = np.sign(c[4] + c[5]) or 1.0
        return sign * (z - height) * cos_tilt, cos_tilt


@dataclass(frozen=True)
class _Solution:
    surface: object
    param_names: tuple
    params: np.ndarray
    covariance: np.ndarray
    geometry: np.ndarray  # the six _GEOMETRY values
    geometry_covariance: np.ndarray
    iterations: int
    converged: bool
    condition_number: float
    null_direction: np.ndarray  # of the column-scaled Jacobian of `params`
    message: str
    extra: dict


# --------------------------------------------------------------------------------------
# Linear algebra shared by the methods.


def _covariance(jac, residuals, n_dof):
    """Parameter covariance ``s^2 (J^T J)^-1`` via the SVD, condition number, null direction.

    ``jac`` and ``residuals`` are already weighted. The condition number is that of
    the column-scaled Jacobian, so it does not depend on the units of the parameters;
    the null direction is its right singular vector of the smallest singular value
    (in column-scaled units), which names the parameters that are nearly dependent.
    Directions the data do not constrain get an infinite or NaN variance, which
    :func:`fit_paraboloid` refuses as undetermined.
    """
    return _covariance_of_gram(jac.T @ jac, float(residuals @ residuals), n_dof, lambda: jac)


def _covariance_of_gram(gram, rss, n_dof, jacobian):
    """:func:`_covariance` from the weighted Gram matrix ``J^T J`` (6, 6) and residual
    sum of squares; ``jacobian()`` gives the weighted Jacobian for the SVD."""
    norms = np.sqrt(np.diag(gram))
    norms[norms == 0] = 1.0
    # The singular values from the 6 x 6 Gram matrix: on a million points a fraction
    # of the SVD's cost, and as exact while the condition number stays below 1e5
    # (the Gram matrix squares it; double precision then keeps 1e-6 of the smallest
    # singular value). Beyond, where it decides whether a fit is determined, the SVD.
    lam, vecs = np.linalg.eigh(gram / np.outer(norms, norms))
    if lam[0] > 1e-10 * lam[-1]:
        s, vt = np.sqrt(lam[::-1]), vecs[:, ::-1].T
    else:
        _, s, vt = np.linalg.svd(jacobian() / norms, full_matrices=False)
    cond = float(s[0] / s[-1]) if s[-1] > 0 else np.inf
    variance = rss / n_dof if n_dof > 0 else np.nan
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv_s2 = np.where(s > s[0] * 1e-15, 1.0 / (s * s), np.inf)
        cov = (vt.T * inv_s2) @ vt / np.outer(norms, norms) * variance
    return cov, cond, vt[-1]


def _propagate(func, x, cov, *, rel_step=1e-7):
    """Covariance of ``func(x)`` by first-order propagation (central differences)."""
    x = np.asarray(x, dtype=float)
    y0 = np.asarray(func(x), dtype=float)
    jac = np.empty((y0.size, x.size))
    for k in range(x.size):
        h = rel_step * max(1.0, abs(x[k]))
        up, down = x.copy(), x.copy()
        up[k] += h
        down[k] -= h
        jac[:, k] = (np.asarray(func(up)) - np.asarray(func(down))) / (2.0 * h)
    return jac @ cov @ jac.T


def _pose_jacobian(points, alpha, beta, vertex, grad_dish, d_focal):
    """Jacobian of a residual with respect to (alpha, beta, T, F).

    The residual depends on the measured points only through their dish-frame
    coordinates ``X_d = R^T (X - T)``; ``grad_dish`` (N, 3) is its gradient with
    respect to ``X_d`` and ``d_focal`` (N,) its derivative with respect to F.
    """
    r = pose_matrix(alpha, beta)
    dr_da, dr_db = pose_matrix_derivatives(alpha, beta)
    rel = points - vertex
    jac = np.empty((points.shape[0], 6))
    jac[:, 0] = np.einsum("ij,ij->i", rel @ dr_da, grad_dish)
    jac[:, 1] = np.einsum("ij,ij->i", rel @ dr_db, grad_dish)
    jac[:, 2:5] = -grad_dish @ r.T
    jac[:, 5] = d_focal
    return jac


def _orthogonal_model(points, alpha, beta, vertex, focal_length):
    """Orthogonal distances and their Jacobian (the envelope theorem: the foot point
    moves, but to first order only the normal component of a motion counts)."""
    return distances_and_jacobian(columns(points), alpha, beta, vertex, focal_length)


def _algebraic_model(points, alpha, beta, vertex, focal_length):
    """The paper's residual of eq. 17, ``x^2 + y^2 - 4 F z`` in the dish frame."""
    xd = DishPose(alpha, beta, vertex).to_dish(points)
    v = xd[:, 0] ** 2 + xd[:, 1] ** 2 - 4.0 * focal_length * xd[:, 2]
    grad = np.column_stack([2.0 * xd[:, 0], 2.0 * xd[:, 1], np.full(len(xd), -4.0 * focal_length)])
    return v, _pose_jacobian(points, alpha, beta, vertex, grad, -4.0 * xd[:, 2])


def _normalised_angles(alpha, beta):
    """The same axis with alpha in [-pi/2, pi/2] and beta in (-pi, pi].

    (alpha, beta) and (pi - alpha, beta + pi) give one axis (the rotation about it,
    which a paraboloid of revolution ignores, differs by a half turn). Returns the
    angles and whether alpha changed sign (for the covariance).
    """
    alpha = float(np.angle(np.exp(1j * alpha)))
    flip = abs(alpha) > np.pi / 2
    if flip:
        alpha, beta = np.pi - alpha if alpha > 0 else -np.pi - alpha, beta + np.pi
    return float(np.angle(np.exp(1j * alpha))), float(np.angle(np.exp(1j * beta))), flip


# --------------------------------------------------------------------------------------
# The start: a pose from the algebraic quadric, found from any orientation.


def _general_quadric_axes(points):
    """Candidate axis directions from an algebraic fit of a general quadric.

    The quadratic part of a paraboloid of revolution is ``lambda (I - a a^T)``: the
    axis ``a`` is the eigenvector of the (near-)zero eigenvalue. With noise or a small
    patch that is not always the smallest, so all three are returned, with the
    direction of least spread of the cloud as a fourth.
    """
    centre = points.mean(axis=0)
    scale = np.sqrt(((points - centre) ** 2).sum(axis=1).mean())
    x, y, z = ((points - centre) / scale).T
    design = np.column_stack([x * x, y * y, z * z, x * y, x * z, y * z, x, y, z, np.ones_like(x)])
    _, _, vt = np.linalg.svd(design, full_matrices=False)
    q = vt[-1]
    quad = np.array(
        [[q[0], q[3] / 2, q[4] / 2], [q[3] / 2, q[1], q[5] / 2], [q[4] / 2, q[5] / 2, q[2]]]
    )
    _, vecs = np.linalg.eigh(quad)
    _, _, pt = np.linalg.svd(points - centre, full_matrices=False)
    return [vecs[:, 0], vecs[:, 1], vecs[:, 2], pt[2]]


def _pose_along_axis(points, axis, weights):
    """Vertex and focal length of the paraboloid with this axis direction.

    In a frame whose z is the axis, a paraboloid of revolution is linear in its
    unknowns: ``z = c (x^2 + y^2) + a x + b y + d``.
    """
    alpha, beta = axis_angles(axis)
    xr = points @ pose_matrix(alpha, beta)
    x, y, z = xr.T
    design = np.column_stack([x * x + y * y, x, y, np.ones_like(x)])
    sw = np.sqrt(weights)
    (c, a, b, d), *_ = np.linalg.lstsq(design * sw[:, None], z * sw, rcond=None)
    if not c > 0:
        return None
    x0, y0 = -a / (2 * c), -b / (2 * c)
    vertex_rot = np.array([x0, y0, d - c * (x0 * x0 + y0 * y0)])
    return alpha, beta, pose_matrix(alpha, beta) @ vertex_rot, 1.0 / (4.0 * c)


def _initial_paraboloid(points, weights, focal_length=None):
    """Best of the candidate starts, judged by the weighted RMS orthogonal distance."""
    best, best_cost = None, np.inf
    for axis in _general_quadric_axes(points):
        for sign in (1.0, -1.0):
            start = _pose_along_axis(points, sign * axis, weights)
            if start is None:
                continue
            alpha, beta, vertex, f = start
            if focal_length is not None:
                f = focal_length
            dn = normal_distance(DishPose(alpha, beta, vertex).to_dish(points), f)
            cost = float(np.sum(weights * dn * dn))
            if np.isfinite(cost) and cost < best_cost:
                best, best_cost = (alpha, beta, vertex, f), cost
    if best is None:
        raise FitError(
            "found no paraboloid start: the points do not curve like a dish in any "
            "direction (a plane, a saddle or too few points?)"
        )
    return best


# --------------------------------------------------------------------------------------
# The methods. Each takes the retained points and weights and returns a _Solution.


_SUBSAMPLE = 20_000  # points used to find the start of a large cloud
# Points on which a large cloud's robust rejection settles before the whole cloud's
# last rounds: the robust scale to 1.5 % (1 / sqrt(2 n) of a MAD), the surface to
# well within the threshold (a ten-thousandth of the points' spread).
_REJECTION_SUBSAMPLE = 10_000

# Tolerances of the iterative solvers (relative, in the solvers' unit-scale frame).
# 1e-10 stops one step before the rounding floor: the parameters are then within
# 1e-10 of the optimum (far inside any sigma), and whether to stop no longer depends on
# the rounding of the cloud. At 1e-12 the last evaluations chased rounding noise, so a
# moved cloud took 3, 4 or 5 evaluations for the same answer.
_TOLERANCE = 1e-10


def _gauss_newton(evaluate, p0, max_iterations):
    """Gauss-Newton steps from a start next to the optimum (the previous round's).

    Stops when the next step would lower the sum of squares by under
    :data:`_TOLERANCE` of it (on a million points, a hundredth of a sigma of every
    parameter; that step is still taken). Returns the parameters, the evaluations and
    the weighted residuals and Jacobian of the last one, or None when a step did not
    lower the cost: the start was not close, and Levenberg-Marquardt takes over.
    """
    p = np.array(p0, dtype=float)
    r, j = evaluate(p)
    cost = float(r @ r)
    # Next to the optimum it takes two to four steps; more mean a flat valley.
    limit = min(max_iterations, 10)
    for nfev in range(1, limit + 1):
        try:
            step, decrease = _gauss_newton_step(r, j)
        except np.linalg.LinAlgError:
            return None
        p_next = p + step
        if not decrease > _TOLERANCE * cost:
            return p_next, nfev, r, j
        if nfev == limit:
            return None
        r_next, j_next = evaluate(p_next)
        cost_next = float(r_next @ r_next)
        if not cost_next < cost:
            return None
        p, r, j, cost = p_next, r_next, j_next, cost_next
    return None


def _gauss_newton_step(r, j):
    """The Gauss-Newton step (column-scaled normal equations) and its predicted decrease."""
    return _normal_step(j.T @ j, j.T @ r)


def _normal_step(gram, grad):
    """:func:`_gauss_newton_step` from ``J^T J`` and ``J^T r``."""
    d = np.sqrt(np.diag(gram))
    d[d == 0] = 1.0
    step = -np.linalg.solve(gram / np.outer(d, d), grad / d) / d
    return step, -float(grad @ step)


def _soft_l1(evaluate, p0, f_scale, max_iterations):
    """The soft-L1 fit (scipy's loss ``2 f^2 (sqrt(1 + (r / f)^2) - 1)``) by reweighting.

    Each evaluation weights the residuals by ``(1 + (r / f)^2)^(-1/2)``, the loss's
    derivative, and takes a Gauss-Newton step of the weighted problem, until the step
    would lower the weighted sum of squares by under 1e-8 of it (the fit only starts
    the rejection). Returns (parameters, evaluations), or None when the robust cost
    rose or it did not settle: the trust-region solver takes over.
    """
    p, cost = np.array(p0, dtype=float), np.inf
    for nfev in range(1, min(max_iterations, 30) + 1):
        r, j = evaluate(p)
        z = (r / f_scale) ** 2
        new_cost = float(np.sum(np.sqrt(1.0 + z) - 1.0))
        if not new_cost <= cost:
            return None
        sw = (1.0 + z) ** -0.25
        try:
            step, decrease = _gauss_newton_step(r * sw, j * sw[:, None])
        except np.linalg.LinAlgError:
            return None
        p, cost = p + step, new_cost
        if not decrease > 1e-8 * float(np.sum((r * sw) ** 2)):
            return p, nfev
    return None


def _solve_rigid(
    points,
    weights,
    *,
    focal_length,
    residual,
    start,
    max_iterations,
    loss="linear",
    f_scale=1.0,
    polish=False,
):
    """The rigid (or fixed-focal) fit; ``polish``: the start is next to the optimum,
    try Gauss-Newton steps before Levenberg-Marquardt (see :func:`_gauss_newton`)."""
    fixed = focal_length is not None
    if start is None and len(points) > 2 * _SUBSAMPLE:
        # A large cloud: converge on an even subsample first, so the full cloud
        # needs only the last one or two iterations.
        sub = slice(None, None, len(points) // _SUBSAMPLE)
        pre = _solve_rigid(
            points[sub],
            weights[sub],
            focal_length=focal_length,
            residual=residual,
            start=None,
            max_iterations=max_iterations,
            loss=loss,
            f_scale=f_scale,
        )
        start, polish = _start_of(pre), loss == "linear"
    if start is None:
        alpha, beta, vertex, f0 = _initial_paraboloid(points, weights, focal_length)
    else:
        alpha, beta, vertex, f0 = start
        f0 = focal_length if fixed else f0
    cols = columns(points)
    if residual == "orthogonal":

        def model(*pose):
            return distances_and_jacobian(cols, *pose)
    else:

        def model(*pose):
            return _algebraic_model(points, *pose)

    sw = np.sqrt(weights)

    def unpack(p):
        return p[0], p[1], p[2:5], (focal_length if fixed else p[5])

    cache = {}

    def evaluate(p):
        # least_squares asks for fun and jac at the same p: compute both once.
        key = p.tobytes()
        if key not in cache:
            cache.clear()
            dn, j = model(*unpack(p))
            cache[key] = (sw * dn, sw[:, None] * (j[:, :5] if fixed else j))
        return cache[key]

    p0 = np.r_[alpha, beta, vertex, [] if fixed else [f0]]
    newton = None
    if polish and loss == "linear" and residual == "orthogonal":
        newton = _gauss_newton(evaluate, p0, max_iterations)
    elif polish and loss == "soft_l1" and residual == "orthogonal":
        reweighted = _soft_l1(evaluate, p0, f_scale, max_iterations)
        if reweighted is not None:
            newton = (*reweighted, None, None)
    if newton is not None:
        p, nfev, r_last, j_last = newton
        status, message = 1, "Gauss-Newton steps from the previous solution converged"
    else:
        sol = _least_squares(evaluate, p0, loss, f_scale, max_iterations)
        p, nfev, status, message = sol.x, sol.nfev, sol.status, sol.message
        r_last = j_last = None
    last = None if r_last is None else (lambda n_dof: _covariance(j_last, r_last, n_dof))
    return _rigid_solution(
        p, unpack(p), nfev, status > 0, message, last, cols, sw, len(points), residual
    )


def _rigid_solution(p, pose, nfev, converged, message, last, cols, sw, n_points, residual):
    """The _Solution of the rigid (or fixed-focal) parameters ``p``.

    ``pose`` is (alpha, beta, vertex, F) of ``p``; ``last(n_dof)`` the covariance,
    condition number and null direction (:func:`_covariance`) of the last evaluation,
    a hundredth of a sigma from ``p`` (or None: they are evaluated at ``p``);
    ``n_points`` the points with weight.
    """
    fixed = p.size == 5
    a, b, t, f = pose
    a, b, flipped = _normalised_angles(a, b)
    if not f > 0:
        raise FitError(f"the fit ended with a focal length of {f:.6g} m, which is not a dish")
    if last is not None and not flipped:
        # Uncertainties from the last evaluation, a hundredth of a sigma away (a turn
        # of an angle by 2 pi leaves the Jacobian as it is; a flip of the axis not).
        cov, cond, null = last(n_points - p.size)
    else:
        # Uncertainties always from the orthogonal distances, whatever was minimised.
        dn, j = distances_and_jacobian(cols, a, b, t, f)
        r_w, j_w = sw * dn, sw[:, None] * (j[:, :5] if fixed else j)
        cov, cond, null = _covariance(j_w, r_w, n_points - p.size)
    p = p.copy()
    p[:2] = a, b
    geometry = np.r_[a, b, t, f]
    geometry_cov = np.zeros((6, 6))
    geometry_cov[: p.size, : p.size] = cov
    names = _GEOMETRY[:5] if fixed else _GEOMETRY
    return _Solution(
        surface=_Paraboloid(a, b, np.asarray(t, dtype=float), f),
        param_names=names,
        params=p,
        covariance=cov,
        geometry=geometry,
        geometry_covariance=geometry_cov,
        iterations=int(nfev),
        converged=bool(converged),
        condition_number=cond,
        null_direction=null,
        message=str(message),
        extra={"residual": residual},
    )


def _least_squares(evaluate, p0, loss, f_scale, max_iterations):
    """scipy's Levenberg-Marquardt (trust-region reflective for a robust loss)."""
    return least_squares(
        lambda p: evaluate(p)[0],
        p0,
        jac=lambda p: evaluate(p)[1],
        method="lm" if loss == "linear" else "trf",
        loss=loss,
        f_scale=f_scale,
        x_scale="jac",
        xtol=_TOLERANCE,
        ftol=_TOLERANCE,
        gtol=_TOLERANCE,
        max_nfev=max_iterations,
    )


def _quadric_to_geometry(q):
    """(alpha, beta, b1, b2, b3, c) of ``x_r^2 + y_r^2 + b.X_r + c = 0`` to the pose.

    ``X_r = R^T X``. Completing the square gives the vertex in the rotated frame and
    ``4 F = -b3``; a negative F means the axis points the other way (a half turn
    about x, which flips y_r and z_r).
    """
    alpha, beta, b1, b2, b3, c = q
    if b3 > 0:
        alpha, b2, b3 = alpha + np.pi, -b2, -b3
    f = -b3 / 4.0
    x0, y0 = -b1 / 2.0, -b2 / 2.0
    vertex_rot = np.array([x0, y0, -(c - x0 * x0 - y0 * y0) / b3])
    vertex = pose_matrix(alpha, beta) @ vertex_rot
    alpha, beta, _ = _normalised_angles(alpha, beta)
    return np.r_[alpha, beta, vertex, f], vertex_rot


def _solve_quadric(points, weights, *, max_iterations, **_):
    alpha, beta, vertex, f = _initial_paraboloid(points, weights)
    # The start's paraboloid written as a quadric in its rotated frame.
    vr = pose_matrix(alpha, beta).T @ vertex
    q0 = np.array(
        [alpha, beta, -2 * vr[0], -2 * vr[1], -4 * f, vr[0] ** 2 + vr[1] ** 2 + 4 * f * vr[2]]
    )
    sw = np.sqrt(weights)

    def fun(q):
        xr = points @ pose_matrix(q[0], q[1])
        return sw * (xr[:, 0] ** 2 + xr[:, 1] ** 2 + xr @ q[2:5] + q[5])

    def jac(q):
        xr = points @ pose_matrix(q[0], q[1])
        dr_da, dr_db = pose_matrix_derivatives(q[0], q[1])
        grad = np.column_stack([2 * xr[:, 0] + q[2], 2 * xr[:, 1] + q[3], np.full(len(xr), q[4])])
        j = np.column_stack(
            [
                np.einsum("ij,ij->i", points @ dr_da, grad),
                np.einsum("ij,ij->i", points @ dr_db, grad),
                xr,
                np.ones(len(xr)),
            ]
        )
        return sw[:, None] * j

    sol = least_squares(
        fun,
        q0,
        jac=jac,
        method="lm",
        x_scale="jac",
        xtol=_TOLERANCE,
        ftol=_TOLERANCE,
        gtol=_TOLERANCE,
        max_nfev=max_iterations,
    )
    q = sol.x
    cov, cond, null = _covariance(sol.jac, sol.fun, len(points) - q.size)
    geometry, vertex_rot = _quadric_to_geometry(q)
    geometry_cov = _propagate(lambda v: _quadric_to_geometry(v)[0], q, cov)
    a, b, t, f = geometry[0], geometry[1], geometry[2:5], geometry[5]
    return _Solution(
        surface=_Paraboloid(a, b, t, f),
        param_names=("rotation_x", "rotation_y", "b1", "b2", "b3", "c"),
        params=q,
        covariance=cov,
        geometry=geometry,
        geometry_covariance=geometry_cov,
        iterations=int(sol.nfev),
        converged=bool(sol.status > 0),
        condition_number=cond,
        null_direction=null,
        message=str(sol.message),
        extra={"translation_rotated_frame_m": vertex_rot},
    )


def _solve_linear(points, weights, *, focal_length, **_):
    if focal_length is None:
        raise InputError("the linear method needs the design focal length (--focal-length)")
    sw = np.sqrt(weights)
    # One Gauss-Newton step from the design paraboloid in the input frame: the
    # first-order model of seeds/003 eq. 5, written with exact normals.
    dn0, j = _orthogonal_model(points, 0.0, 0.0, np.zeros(3), focal_length)
    step, *_ = np.linalg.lstsq(sw[:, None] * j, -sw * dn0, rcond=None)
    geometry = np.r_[step[:5], focal_length + step[5]]
    predicted = dn0 + j @ step
    cov, cond, null = _covariance(sw[:, None] * j, sw * predicted, len(points) - 6)
    surface = _Paraboloid(geometry[0], geometry[1], geometry[2:5], geometry[5])
    actual = surface.distances(points)[0]
    predicted_rms = float(np.sqrt(np.average(predicted**2, weights=weights)))
    error = float(np.sqrt(np.average((actual - predicted) ** 2, weights=weights)))
    # The linearisation holds when its neglected second-order terms are small
    # against the residuals it predicts; otherwise the answer is not the best fit.
    valid = error <= 0.1 * predicted_rms + 1e-7
    return _Solution(
        surface=surface,
        param_names=_GEOMETRY,
        params=geometry,
        covariance=cov,
        geometry=geometry,
        geometry_covariance=cov,
        iterations=1,
        converged=valid,
        condition_number=cond,
        null_direction=null,
        message="linear solve"
        if valid
        else (
            f"the first-order model is off by {error * 1e3:.3g} mm RMS against "
            f"{predicted_rms * 1e3:.3g} mm of residual: the motion is too large for the "
            "linear method; use the rigid method"
        ),
        extra={"predicted_rms_m": predicted_rms, "linearisation_error_m": error},
    )


def _zpoly_geometry(c):
    """Vertex (the stationary point), focal length of the mean curvature, axis sign."""
    hess = np.array([[2 * c[4], c[3]], [c[3], 2 * c[5]]])
    xy = np.linalg.solve(hess, -np.asarray(c[1:3]))
    x, y = xy
    z = c[0] + c[1] * x + c[2] * y + c[3] * x * y + c[4] * x * x + c[5] * y * y
    f = 1.0 / (2.0 * (c[4] + c[5]))
    return np.array([x, y, z, abs(f)])


def _solve_zpoly(points, weights, **_):
    x, y, z = points.T
    design = np.column_stack([np.ones_like(x), x, y, x * y, x * x, y * y])
    sw = np.sqrt(weights)
    # Scale the columns so that lstsq and the covariance see a well-conditioned matrix.
    norms = np.linalg.norm(design * sw[:, None], axis=0)
    sol, *_ = np.linalg.lstsq(design * sw[:, None] / norms, z * sw, rcond=None)
    c = sol / norms
    resid = sw * (z - design @ c)
    cov, cond, null = _covariance(design * sw[:, None], resid, len(points) - 6)
    if not abs(c[4] + c[5]) > 0 or abs(4 * c[4] * c[5] - c[3] ** 2) == 0:
        raise FitError("the six-term polynomial has no vertex: the points are not dish-shaped")
    vertex_f = _zpoly_geometry(c)
    vcov = _propagate(_zpoly_geometry, c, cov)
    axis_up = (c[4] + c[5]) > 0
    geometry = np.r_[0.0 if axis_up else np.pi, 0.0, vertex_f]
    geometry_cov = np.zeros((6, 6))
    geometry_cov[2:, 2:] = vcov
    return _Solution(
        surface=_ZPolynomial(c),
        param_names=("c0", "c1", "c2", "c3", "c4", "c5"),
        params=c,
        covariance=cov,
        geometry=geometry,
        geometry_covariance=geometry_cov,
        iterations=1,
        converged=True,
        condition_number=cond,
        null_direction=null,
        message="linear solve",
        extra={
            "coefficients": c,
            "astigmatism_per_m": float(np.hypot(c[4] - c[5], c[3])),
        },
    )


_SOLVERS = {
    "rigid": _solve_rigid,
    "fixed-focal": _solve_rigid,
    "quadric": _solve_quadric,
    "linear": _solve_linear,
    "zpoly": _solve_zpoly,
}
_N_PARAMS = {"rigid": 6, "fixed-focal": 5, "quadric": 6, "linear": 6, "zpoly": 6}

# Beyond this condition number of the column-scaled Jacobian (in the centred, scaled
# frame the solvers work in) a fit is undetermined: J^T J then has a condition number
# beyond 1e16, the end of double precision, and two or more parameters are one and the
# same to the data. Real dishes sit far below it: about 40 for the QTT, 1e3 at f/D = 2,
# 1e4 for a patch of 2 % of the diameter; a noisy plane or a cloud fitted far from the
# origin without centring lands at 1e11 to 1e16.
CONDITION_LIMIT = 1e8

# A focal length is undetermined when its 1-sigma uncertainty exceeds a third of it:
# the 3-sigma interval of the curvature 1 / (4F) then includes zero, so F has no upper
# bound (the points are as good a plane as a paraboloid).
FOCAL_LENGTH_RELATIVE_SIGMA_LIMIT = 1.0 / 3.0


# --------------------------------------------------------------------------------------
# The frame the solvers work in, and back.
#
# The solvers see ``(X - centre) / scale``: the cloud centred on its mean and scaled to
# unit RMS radius. A cloud on a site grid (kilometres from the origin) or in
# millimetre-sized numbers then poses the same numerical problem as one at the origin
# in metres: the start's design matrices, the Jacobians and the condition number do not
# depend on where the cloud sits. Results are mapped back to the user's frame exactly
# (the vertex by ``centre + scale * v``, lengths by ``scale``, covariances by the
# Jacobian of that map). ``linear`` is the exception: its question is the small motion
# of the dish from the design paraboloid whose vertex is the origin of the input frame,
# so that origin is part of the question and the method works in the input frame.


@dataclass(frozen=True)
class _Normalised:
    """A surface found in the solvers' frame, measured in the user's."""

    surface: object
    centre: np.ndarray
    scale: float

    def distances(self, points):
        if isinstance(self.surface, _Paraboloid):
            # Column by column: no (N, 3) temporaries of the shifted cloud.
            cols = tuple((points[:, k] - self.centre[k]) / self.scale for k in range(3))
            dn, factor = self.surface.column_distances(cols)
        else:
            dn, factor = self.surface.distances((points - self.centre) / self.scale)
        return dn * self.scale, factor


def _solver_frame(points, method):
    """Centre (3,) and scale of the solvers' frame for these (retained) points."""
    if method == "linear":
        return np.zeros(3), 1.0
    centre = points.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((points - centre) ** 2, axis=1))))
    return centre, scale


def _length_scales(n, scale):
    """Per-parameter factor of the geometry (alpha, beta, T, F): angles stay, lengths scale."""
    return np.r_[1.0, 1.0, np.full(n - 2, scale)]


def _quadric_to_user(q, centre, scale):
    """Quadric parameters of the solvers' frame to the user's, and the map's Jacobian.

    With ``X_r = R^T X`` and ``k = R^T centre``, ``x'_r^2 + y'_r^2 + b'.X'_r + c' = 0``
    for ``X' = (X - centre) / scale`` is, times ``scale^2``,
    ``x_r^2 + y_r^2 + b.X_r + c = 0`` with ``b = s b' - 2 (k_x, k_y, 0)`` and
    ``c = s^2 c' + k_x^2 + k_y^2 - s b'.k``.
    """
    alpha, beta, bq, cq = q[0], q[1], np.asarray(q[2:5]), q[5]
    k = pose_matrix(alpha, beta).T @ centre
    dr_da, dr_db = pose_matrix_derivatives(alpha, beta)
    dk = np.column_stack([dr_da.T @ centre, dr_db.T @ centre])  # (3, 2)
    mask = np.array([1.0, 1.0, 0.0])
    b = scale * bq - 2.0 * mask * k
    c = scale * scale * cq + k[0] ** 2 + k[1] ** 2 - scale * bq @ k
    jac = np.zeros((6, 6))
    jac[0, 0] = jac[1, 1] = 1.0
    jac[2:5, 0:2] = -2.0 * mask[:, None] * dk
    jac[2:5, 2:5] = scale * np.eye(3)
    jac[5, 0:2] = 2.0 * (k[0] * dk[0] + k[1] * dk[1]) - scale * bq @ dk
    jac[5, 2:5] = -scale * k
    jac[5, 5] = scale * scale
    return np.r_[alpha, beta, b, c], jac


def _zpoly_to_user(c, centre, scale):
    """Coefficients of ``z' = P'(x', y')`` in the solvers' frame to the user's, and the map.

    ``z = z0 + s P'((x - x0) / s, (y - y0) / s)`` expanded: linear in ``c'``.
    """
    x0, y0, z0 = centre
    s = scale
    m = np.zeros((6, 6))
    m[0] = [s, -x0, -y0, x0 * y0 / s, x0 * x0 / s, y0 * y0 / s]
    m[1] = [0.0, 1.0, 0.0, -y0 / s, -2.0 * x0 / s, 0.0]
    m[2] = [0.0, 0.0, 1.0, -x0 / s, 0.0, -2.0 * y0 / s]
    m[3, 3] = m[4, 4] = m[5, 5] = 1.0 / s
    return m @ np.asarray(c) + np.r_[z0, 0.0, 0.0, 0.0, 0.0, 0.0], m


def _to_user_frame(method, sol, centre, scale):
    """A :class:`_Solution` of the solvers' frame as one of the user's frame."""
    if method == "linear":
        return sol
    d = _length_scales(6, scale)
    geometry = sol.geometry * d
    geometry[2:5] += centre
    geometry_cov = sol.geometry_covariance * np.outer(d, d)
    extra = dict(sol.extra)
    if method in ("rigid", "fixed-focal"):
        n = sol.params.size
        params = geometry[:n].copy()
        cov = sol.covariance * np.outer(d[:n], d[:n])
    elif method == "quadric":
        params, jac = _quadric_to_user(sol.params, centre, scale)
        cov = jac @ sol.covariance @ jac.T
        # The paper's rotated-frame translation R^T T, with the R that completed the
        # square (the axis flipped when b3 > 0).
        flip = np.pi if sol.params[4] > 0 else 0.0
        rot = pose_matrix(sol.params[0] + flip, sol.params[1])
        extra["translation_rotated_frame_m"] = rot.T @ centre + scale * np.asarray(
            extra["translation_rotated_frame_m"]
        )
    else:  # zpoly
        params, jac = _zpoly_to_user(sol.params, centre, scale)
        cov = jac @ sol.covariance @ jac.T
        extra["coefficients"] = params
        extra["astigmatism_per_m"] = float(np.hypot(params[4] - params[5], params[3]))
    return _Solution(
        surface=_Normalised(sol.surface, centre, scale),
        param_names=sol.param_names,
        params=params,
        covariance=cov,
        geometry=geometry,
        geometry_covariance=geometry_cov,
        iterations=sol.iterations,
        converged=sol.converged,
        condition_number=sol.condition_number,
        null_direction=sol.null_direction,
        message=sol.message,
        extra=extra,
    )


def _undetermined(method, sol, n_dof):
    """Why a solution is not a result (one line), or None when it is determined."""
    if n_dof <= 0:
        return (
            f"the {method} fit is undetermined: {n_dof + len(sol.params)} points leave "
            f"no degrees of freedom for its {len(sol.params)} parameters"
        )
    if not sol.condition_number <= CONDITION_LIMIT:
        weak = [
            name
            for name, v in zip(sol.param_names, sol.null_direction, strict=True)
            if abs(v) >= 0.3
        ]
        return (
            f"the {method} fit is undetermined: condition number "
            f"{sol.condition_number:.2g} is beyond {CONDITION_LIMIT:.0e} "
            f"({', '.join(weak)} nearly dependent: a flat or too small patch?)"
        )
    sigmas = np.sqrt(np.abs(np.diag(sol.covariance)))
    gsig = np.sqrt(np.abs(np.diag(sol.geometry_covariance)))
    values = np.r_[sol.params, sigmas, sol.geometry, gsig]
    if not np.isfinite(values).all():
        bad = [n for n, v in zip(sol.param_names, sigmas, strict=True) if not np.isfinite(v)]
        what = f"the sigma of {', '.join(bad)} is" if bad else "the result has values that are"
        return f"the {method} fit is undetermined: {what} not finite"
    f, sf = sol.geometry[5], gsig[5]
    if method != "fixed-focal" and not sf <= FOCAL_LENGTH_RELATIVE_SIGMA_LIMIT * f:
        return (
            f"the {method} fit is undetermined: F = {f:.4g} m +- {sf:.2g} m, a curvature "
            "within 3 sigma of a plane (a flat or too small patch?)"
        )
    return None


# --------------------------------------------------------------------------------------
# Validation at the boundary.


def _validated_points(points):
    pts = np.asarray(points, dtype=float) if not isinstance(points, np.ndarray) else points
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"points must be an (N, 3) array of x, y, z, got shape {pts.shape}")
    if not np.issubdtype(pts.dtype, np.number):
        raise InputError(f"points must be numeric, got dtype {pts.dtype}")
    pts = pts.astype(float, copy=False)
    if not np.isfinite(pts).all():
        bad = int(np.count_nonzero(~np.isfinite(pts).all(axis=1)))
        raise InputError(
            f"{bad} of {len(pts)} points have NaN or inf coordinates; drop them first "
            "(dishsurf.pointcloud.drop_nonfinite)"
        )
    return pts


def _validated_weights(weights, n):
    if weights is None:
        return np.ones(n)
    w = np.asarray(weights, dtype=float)
    if w.shape != (n,):
        raise InputError(f"weights must have one value per point, shape ({n},), got {w.shape}")
    if not (np.isfinite(w).all() and (w >= 0).all() and w.sum() > 0):
        raise InputError("weights must be finite, >= 0 and not all zero")
    return w


# Clouds from which a fit runs with one OpenBLAS thread (:func:`_blas_threads_for`).
_ONE_BLAS_THREAD_POINTS = 5_000


def _blas_threads_for(n):
    """One OpenBLAS thread for a fit of ``n`` points when it is large.

    The fit's BLAS calls are products of (N, 6) Jacobians and columns, a few flops a
    point each: a second thread gains nothing on them, and on a loaded two-core machine
    its spinning made the robust fit of 56,000 points twice and of 10^6 points three
    times as slow (0.55 s against 0.27 s, 5.6 s against 1.6 s at load 7). Below
    :data:`_ONE_BLAS_THREAD_POINTS` the fit takes milliseconds and setting the count
    (about 0.7 ms) would be a noticeable part of it.
    """
    return one_blas_thread() if n >= _ONE_BLAS_THREAD_POINTS else nullcontext()


def _check_shape(points, n_params):
    n = len(points)
    if n <= n_params:
        # Zero or negative degrees of freedom: even where the points fix the surface,
        # nothing is left to say how well.
        raise FitError(
            f"{n} points cannot determine {n_params} parameters and their uncertainties; "
            f"need at least {n_params + 1}"
        )
    centred = points - points.mean(axis=0)
    # The singular values of the centred cloud as the lengths of its projections on
    # the eigenvectors of its 3 x 3 scatter matrix: N x 9 flops where the SVD of the
    # N x 3 cloud took some twenty times as long, and as exact where it decides (the
    # scatter's smallest eigenvalue is lost under 1e-16 of the largest, but a plane's
    # thickness along an eigenvector good to that angle is measured to 1e-16 of it).
    axes = np.linalg.eigh(centred.T @ centred)[1][:, ::-1]
    s = np.linalg.norm(centred @ axes, axis=0)
    if s[0] == 0:
        raise InputError("all points coincide: there is no surface to fit")
    if s[1] <= 1e-9 * s[0]:
        raise InputError("the points lie on a line: a paraboloid is not determined")
    if s[2] <= 1e-9 * s[0]:
        raise InputError(
            "the points lie in one plane (a flat patch or a single ring): "
            "a paraboloid is not determined"
        )


# --------------------------------------------------------------------------------------
# The public entry point.


def fit_paraboloid(
    points,
    *,
    method="rigid",
    focal_length=None,
    weights=None,
    robust=False,
    rejection_sigma=4.0,
    residual="orthogonal",
    start=None,
    max_iterations=200,
    strict=True,
    seed=0,
):
    """Fit the best paraboloid to measured points.

    The solvers work on the cloud centred on its mean and scaled to unit RMS radius,
    so a cloud on a site grid (offsets of kilometres) gives the same answer, to
    rounding, as the same cloud at the origin; results are in the input frame.
    ``linear`` is the exception (it linearises about the design paraboloid at the
    input frame's origin) and ``zpoly`` keeps its axis along the input z, so it is
    invariant under translations but not tilts.

    Parameters
    ----------
    points : (N, 3) array_like, m
        Measured points in any frame, all finite.
    method : {"rigid", "fixed-focal", "quadric", "linear", "zpoly"}
        See the module docstring.
    focal_length : float, m, optional
        Required by "fixed-focal" (the fixed value) and "linear" (the design value
        about which it linearises); refused by the methods that fit F.
    weights : (N,) array_like, optional
        Relative weights, ~ 1 / sigma_i^2 (the residual variance sets the scale).
    robust : bool
        Reject outliers: start from the sample consensus of the cloud
        (:func:`~dishsurf.surface.consensus.consensus_start`: its paraboloid is the
        start of the rigid methods, its inliers the first retained set), then iterate
        fit, robust scale (1.4826 MAD) and rejection of points beyond
        ``rejection_sigma`` times it, until the retained set is stable.
    rejection_sigma : float
        Threshold of the robust mode, in robust standard deviations.
    residual : {"orthogonal", "algebraic"}
        What the rigid methods minimise: true orthogonal distances, or the paper's
        algebraic residual of its eq. 17. Reported residuals are always orthogonal.
    start : tuple (alpha, beta, vertex, focal_length), optional
        Start of the rigid methods, in the input frame; by default found from the data.
    max_iterations : int
        Limit on function evaluations of the iterative methods.
    strict : bool
        Raise :class:`~dishsurf.errors.FitError` when the fit did not converge or is
        undetermined, rather than warn and return a result with ``converged=False``
        or ``determined=False``.
    seed : int
        Seed of the consensus draws of the robust mode (the same cloud and seed give
        the same fit).

    Returns
    -------
    SurfaceFit

    Raises
    ------
    InputError
        Bad points, weights or options; a degenerate cloud (line, plane, single ring).
    FitError
        No start found, no convergence, a non-dish result, or an undetermined one
        (with ``strict``): no degrees of freedom left, a condition number beyond
        :data:`CONDITION_LIMIT`, a sigma that is not finite, or a focal length whose
        sigma exceeds :data:`FOCAL_LENGTH_RELATIVE_SIGMA_LIMIT` of it.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> x, y = rng.uniform(-5, 5, (2, 200))
    >>> pts = np.column_stack([x, y, (x**2 + y**2) / (4 * 4.0)])
    >>> fit = fit_paraboloid(pts)
    >>> round(fit.focal_length_m, 6), fit.rms_normal_m < 1e-9
    (4.0, True)
    >>> site = fit_paraboloid(pts + [5000.0, 5000.0, 1800.0])  # a site grid
    >>> round(site.focal_length_m, 6), site.vertex_m.round(6).tolist()
    (4.0, [5000.0, 5000.0, 1800.0])
    """
    if method not in _SOLVERS:
        raise InputError(f"unknown fit method {method!r}; expected one of {', '.join(METHODS)}")
    if residual not in ("orthogonal", "algebraic"):
        raise InputError(f"residual must be 'orthogonal' or 'algebraic', got {residual!r}")
    if focal_length is not None and not (np.isfinite(focal_length) and focal_length > 0):
        raise InputError(f"focal length must be a positive number of metres, got {focal_length}")
    if method in ("rigid", "quadric", "zpoly") and focal_length is not None:
        raise InputError(
            f"the {method} method fits the focal length, so it takes none; give it to "
            "method 'fixed-focal' to hold it fixed or 'linear' as the design value"
        )
    if method == "fixed-focal" and focal_length is None:
        raise InputError("the fixed-focal method needs a focal length (--focal-length)")
    if not rejection_sigma > 0:
        raise InputError(f"rejection_sigma must be > 0, got {rejection_sigma}")
    pts = _validated_points(points)
    w = _validated_weights(weights, len(pts))
    # A large cloud's products of N x 6 Jacobians: a second OpenBLAS thread, spinning
    # on a shared two-core machine, takes the core the elementwise arithmetic needs.
    with _blas_threads_for(len(pts)):
        n_params = _N_PARAMS[method]
        keep = w > 0
        kept = pts if keep.all() else pts[keep]  # no copy of a cloud without zero weights
        _check_shape(kept, n_params)
        centre, scale = _solver_frame(kept, method)
        local = (pts - centre) / scale
        if start is not None:
            a0, b0, t0, f0 = start
            start = (a0, b0, (np.asarray(t0, dtype=float) - centre) / scale, f0 / scale)
        options = {
            "focal_length": None if focal_length is None else focal_length / scale,
            "residual": residual,
            "start": start,
            "max_iterations": max_iterations,
            "loss": "linear",
        }
        if robust:
            keep, options["start"] = _consensus(
                method, local, keep, n_params, options["start"], seed
            )
            solution, keep, rounds, distances = _robust_solve(
                method, local, w, keep, n_params, rejection_sigma, options
            )
        else:
            solution, rounds = _SOLVERS[method](local[keep], w[keep], **options), 1
            distances = None
        if not solution.converged and strict:
            if method == "linear":
                raise FitError(f"the linear fit is not valid here: {solution.message}")
            raise FitError(
                f"the {method} fit did not converge within {max_iterations} evaluations "
                f"({solution.message}); the result is not usable"
            )
        if not solution.converged:
            warnings.warn(
                f"the {method} fit did not converge: {solution.message}",
                DishsurfWarning,
                stacklevel=2,
            )
        solution = _to_user_frame(method, solution, centre, scale)
        problem = _undetermined(method, solution, int(np.count_nonzero(keep)) - n_params)
        if problem is not None and strict:
            raise FitError(f"{problem}; the result is not usable")
        if problem is not None:
            warnings.warn(problem, DishsurfWarning, stacklevel=2)
        if distances is not None:
            # The last round's distances, in the solvers' frame: to the user's.
            distances = (distances[0] * scale, distances[1])
        return _result(
            method, solution, pts, w, keep, rounds, determined=problem is None, distances=distances
        )


def _consensus(method, local, keep, n_params, start, seed):
    """First retained set (and, for the rigid methods, the start) from sample consensus.

    A cloud too small for subsets (under four of them) keeps its points and start.
    """
    from dishsurf.surface.consensus import SAMPLE_SIZE, consensus_start

    if np.count_nonzero(keep) < 4 * SAMPLE_SIZE:
        return keep, start
    cons = consensus_start(local if keep.all() else local[keep], seed=seed)
    first = keep.copy()
    first[keep] = cons.inliers
    if np.count_nonzero(first) <= n_params:
        raise FitError(
            f"not a paraboloid: only {np.count_nonzero(first)} of {np.count_nonzero(keep)} "
            f"points agree with any paraboloid, too few for {n_params} parameters and "
            "their uncertainties"
        )
    if start is None and method in ("rigid", "fixed-focal"):
        start = cons.start
    return first, start


def _robust_scale(r):
    """1.4826 times the median absolute deviation: sigma for Gaussian inliers."""
    return 1.4826 * float(np.median(np.abs(r - np.median(r))))


def _start_of(solution):
    s = solution.surface
    return (s.alpha, s.beta, s.vertex, s.focal_length)


def _robust_solve(method, pts, w, keep, n_params, k, options):
    """Iterate fit -> robust scale -> rejection until the retained set is stable.

    Rejection works on ``sqrt(w) * dn``, the residuals in units of each point's
    sigma. For the iterative methods a first pass with a soft-L1 loss at the robust
    scale keeps gross outliers from dragging the fit before any is rejected; the
    answer is always a plain least-squares fit of the retained points.

    A large cloud (rigid methods) settles its rejection on an even subsample of
    :data:`_REJECTION_SUBSAMPLE` points first: the subsample places the surface and
    sets the robust scale nearly as well as the whole cloud (to 1.5 %), so
    the whole cloud then needs only the last one or two rounds, each started from
    the previous solution (one or two solver steps).
    """
    # Column by column: a reduction along axis 0 of an (N, 3) array is ten times slower.
    floor = 1e-12 * max(float(np.ptp(pts[:, j])) for j in range(3))
    rigid = method in ("rigid", "fixed-focal")
    if not (rigid and np.count_nonzero(keep) > 2 * _REJECTION_SUBSAMPLE):
        solution, fitted_on = _first_pass(method, pts, w, keep, floor, options)
        return _rejection_rounds(
            method, pts, w, keep, solution, fitted_on, n_params, k, floor, options
        )
    sub = slice(None, None, len(pts) // _REJECTION_SUBSAMPLE)
    solution, fitted_on = _first_pass(
        method, pts[sub], w[sub], keep[sub], floor, options, polish=True
    )
    solution, sub_keep, sub_rounds, _ = _rejection_rounds(
        method, pts[sub], w[sub], keep[sub], solution, fitted_on, n_params, k, floor, options
    )
    if options["residual"] == "orthogonal":
        whole = _whole_cloud_rounds(pts, w, sub, sub_keep, solution, n_params, k, floor)
        if whole is not None:
            solution, keep, rounds, distances = whole
            return solution, keep, sub_rounds + rounds, distances
    # The whole cloud's first rejection at the subsample's solution and scale.
    distances = solution.surface.distances(pts)
    r = np.sqrt(w) * distances[0]
    keep = _rejected(r, r[sub][sub_keep], w, k, floor)
    solution, keep, rounds, distances = _rejection_rounds(
        method, pts, w, keep, solution, None, n_params, k, floor, options, distances
    )
    return solution, keep, sub_rounds + rounds, distances


def _whole_cloud_rounds(pts, w, sub, sub_keep, solution, n_params, k, floor):
    """The whole cloud's last rejection rounds from the subsample's solution.

    Every evaluation covers the whole cloud, the rejected points at zero weight, so
    the rejection of the next round needs no evaluation of its own: the distances at
    the answer are the last evaluation's plus its Jacobian times the last step (a
    hundredth of a sigma: what is left is of the second order in it, far under a
    nanometre). Each round's first Gauss-Newton step uses the previous round's last
    Jacobian, evaluated a hundredth of a sigma away. A stable set thus costs two
    evaluations of the whole cloud, and each round that changes it one or two more,
    where the plain rounds took one more distance evaluation each and recomputed the
    Jacobian at every start.

    Returns (solution, retained set, rounds, (distances, half-path factors)) as
    :func:`_rejection_rounds` (the solution's ``iterations``: the whole cloud's
    evaluations; a set that did not settle in 20 rounds warns and keeps the last fit),
    or None when a step did not lower the cost (the plain rounds, with
    Levenberg-Marquardt behind them, take over).
    """
    cols, sw = columns(pts), np.sqrt(w)
    s = solution.surface
    fixed = solution.params.size == 5
    focal = s.focal_length

    def evaluate(p):
        pose = (p[0], p[1], p[2:5], focal if fixed else p[5])
        dn, factor, jac = distances_and_jacobian(cols, *pose, factors=True)
        return dn, factor, jac[:, :5] if fixed else jac

    p = np.r_[s.alpha, s.beta, s.vertex, [] if fixed else [focal]]
    dn, factor, jac = evaluate(p)
    nfev, fitted_on, last = 1, None, None
    r = sw * dn
    keep = _rejected(r, r[sub][sub_keep], w, k, floor)
    rounds = 0
    for _ in range(20):
        rounds += 1
        r = sw * dn
        new_keep = _rejected(r, r[keep], w, k, floor)
        if np.count_nonzero(new_keep) <= n_params:
            raise FitError(
                f"robust rejection left {np.count_nonzero(new_keep)} points, too few for "
                f"{n_params} parameters and their uncertainties"
            )
        if fitted_on is not None and np.array_equal(new_keep, fitted_on):
            break
        keep = fitted_on = new_keep
        stepped = _whole_cloud_steps(evaluate, p, dn, factor, jac, sw * keep)
        if stepped is None:
            return None
        p, dn, factor, jac, last, steps = stepped
        nfev += steps
    else:
        warnings.warn("robust rejection did not settle in 20 rounds", DishsurfWarning, stacklevel=4)
    pose = (p[0], p[1], p[2:5], focal if fixed else p[5])
    message = "Gauss-Newton steps from the previous solution converged"
    n_kept = np.count_nonzero(keep)
    solution = _rigid_solution(
        p, pose, nfev, True, message, last, cols, sw * keep, n_kept, "orthogonal"
    )
    return solution, keep, rounds, (dn, factor)


def _whole_cloud_steps(evaluate, p, dn, factor, jac, sw):
    """Gauss-Newton steps of the weights ``sw`` (zero: rejected) from ``p``, whose
    distances, factors and (possibly a step old) Jacobian are given; stops as
    :func:`_gauss_newton`. Returns (parameters, their distances, factors, the last
    Jacobian, the covariance of the last evaluation as ``last`` of
    :func:`_rigid_solution`, evaluations), or None when a step did not lower the cost."""
    gram, grad, cost = _normal_equations(jac, dn, sw)
    for nfev in range(0, 10):
        try:
            step, decrease = _normal_step(gram, grad)
        except np.linalg.LinAlgError:
            return None
        if not decrease > _TOLERANCE * cost:

            def last(n_dof, gram=gram, cost=cost, jac=jac):
                return _covariance_of_gram(gram, cost, n_dof, lambda: sw[:, None] * jac)

            # The distances at the answer to first order in the last step.
            return p + step, dn + jac @ step, factor, jac, last, nfev
        dn_next, factor, jac = evaluate(p + step)
        gram, grad, cost_next = _normal_equations(jac, dn_next, sw)
        if not cost_next < cost:
            return None
        p, dn, cost = p + step, dn_next, cost_next
    return None


def _normal_equations(jac, dn, sw):
    """``J^T W J``, ``J^T W r`` and ``r^T W r`` of the weights ``sw^2``, block by block
    (no weighted copy of a million-point Jacobian, 48 MB)."""
    k = jac.shape[1]
    gram, grad, cost = np.zeros((k, k)), np.zeros(k), 0.0
    for b in _blocks(len(dn)):
        j, r = jac[b] * sw[b, None], dn[b] * sw[b]
        gram += j.T @ j
        grad += j.T @ r
        cost += float(r @ r)
    return gram, grad, cost


def _first_pass(method, pts, w, keep, floor, options, polish=False):
    """The first fit of the retained points, and the set it was fitted on (None:
    a soft-L1 fit that is not yet the least-squares answer of any set).

    ``polish``: the start is the consensus of a large cloud, near the optimum, so
    both fits try Gauss-Newton steps first. A small cloud keeps the plain solvers,
    whose path its tests know (a noisy plane's flat valley included).
    """
    solver = _SOLVERS[method]
    if method not in ("rigid", "fixed-focal"):
        return solver(pts[keep], w[keep], **options), keep
    polish = polish and options["start"] is not None
    solution = solver(pts[keep], w[keep], **options, polish=polish)
    dn = solution.surface.distances(pts[keep])[0]
    scale = max(_robust_scale(np.sqrt(w[keep]) * dn), floor)
    opts = dict(options, start=_start_of(solution), loss="soft_l1", f_scale=scale, polish=polish)
    return solver(pts[keep], w[keep], **opts), None


def _rejected(r, r_scale, w, k, floor):
    """Points within ``k`` robust sigmas (of ``r_scale``, about its median) of zero misfit."""
    centre = float(np.median(r_scale))
    scale = max(1.4826 * float(np.median(np.abs(r_scale - centre))), floor)
    return (np.abs(r - centre) <= k * scale) & (w > 0)


def _rejection_rounds(
    method, pts, w, keep, solution, fitted_on, n_params, k, floor, options, distances=None
):
    """Reject at the robust scale of the retained set and refit, until the set is stable.

    Returns the solution, the retained set, the rounds and the solution's (distances,
    half-path factors) of all points (None when it did not settle).
    """
    solver = _SOLVERS[method]
    sw = np.sqrt(w)
    for rounds in range(1, 21):
        if distances is None:
            distances = solution.surface.distances(pts)
        r = sw * distances[0]
        new_keep = _rejected(r, r[keep], w, k, floor)
        if np.count_nonzero(new_keep) <= n_params:
            raise FitError(
                f"robust rejection left {np.count_nonzero(new_keep)} points, too few for "
                f"{n_params} parameters and their uncertainties"
            )
        if fitted_on is not None and np.array_equal(new_keep, fitted_on):
            return solution, keep, rounds, distances
        keep, distances = new_keep, None
        opts = options
        if method in ("rigid", "fixed-focal"):
            opts = dict(options, start=_start_of(solution), polish=True)
        solution, fitted_on = solver(pts[keep], w[keep], **opts), keep
    warnings.warn("robust rejection did not settle in 20 rounds", DishsurfWarning, stacklevel=4)
    return solution, keep, rounds, None


def _result(method, solution, pts, w, keep, rounds, *, determined=True, distances=None):
    dn, factor = solution.surface.distances(pts) if distances is None else distances
    wk = w[keep]

    def wrms(v):
        return float(np.sqrt(np.average(v[keep] ** 2, weights=wk)))

    gsig = np.sqrt(np.clip(np.diag(solution.geometry_covariance), 0, None))
    g = solution.geometry
    extra = dict(solution.extra, robust_rounds=rounds)
    if method == "fixed-focal":
        gsig[5] = 0.0
    return SurfaceFit(
        method=method,
        param_names=tuple(solution.param_names),
        params=_readonly(solution.params),
        param_sigmas=_readonly(np.sqrt(np.clip(np.diag(solution.covariance), 0, None))),
        covariance=_readonly(solution.covariance),
        focal_length_m=float(g[5]),
        focal_length_sigma_m=float(gsig[5]),
        rotation_x_rad=float(g[0]),
        rotation_y_rad=float(g[1]),
        rotation_sigma_rad=_readonly(gsig[:2]),
        vertex_m=_readonly(g[2:5]),
        vertex_sigma_m=_readonly(gsig[2:5]),
        axis=_readonly(pose_matrix(g[0], g[1])[:, 2]),
        residuals_m=_readonly(dn),
        half_path_factors=_readonly(factor),
        inliers=_readonly(keep),
        rms_normal_m=wrms(dn),
        rms_axial_m=wrms(dn / factor),
        rms_half_path_m=wrms(dn * factor),
        iterations=solution.iterations,
        converged=solution.converged,
        condition_number=solution.condition_number,
        message=solution.message,
        extra=MappingProxyType(extra),
        determined=determined,
    )
