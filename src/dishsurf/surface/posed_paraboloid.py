"""Orthogonal distances of a cloud from a posed paraboloid, and their Jacobian, by columns.

The rigid fit evaluates the distances of every point from a paraboloid in a pose
(``X = R X_d + T``, :mod:`dishsurf.geometry.frames`) and their derivatives with respect
to (alpha, beta, T, F) a few times per solve, and a robust fit of a million scanner
points solves several times. Written on the three coordinate columns with elementwise
arithmetic, the evaluation needs no ``(N, 3) @ (3, 3)`` products (each starts BLAS
threads for a few flops a point, which on a shared two-core machine cost more than the
arithmetic) and no per-axis normals or foot points: the foot lies in the point's
meridian plane, so only its radius ``rho`` is needed.

With ``r`` and ``z`` the point's radius and height in the dish frame, the foot radius
is the real root of ``rho^3 + 4F(2F - z) rho - 8F^2 r = 0``
(:func:`dishsurf.geometry.paraboloid.foot_point`); the unit normal there is
``c (-x u, -y u, 1)`` with ``u = rho / (2 F r)`` and ``c = 1 / sqrt(1 + rho^2 / 4F^2)``,
and the signed distance ``c (z - rho^2 / 4F - (r - rho) rho / 2F)``.
"""

from __future__ import annotations

import numpy as np

from dishsurf.geometry.paraboloid import foot_point

__all__ = ["columns", "distances", "distances_and_jacobian", "rotation", "rotation_derivatives"]


def rotation(alpha, beta):
    """``R_y(beta) R_x(alpha)``, the matrix of :func:`dishsurf.geometry.frames.pose_matrix`.

    Written out: a fit builds it hundreds of times, and the general rotation class
    costs a fraction of a millisecond a call.
    """
    ca, sa, cb, sb = np.cos(alpha), np.sin(alpha), np.cos(beta), np.sin(beta)
    return np.array([[cb, sb * sa, sb * ca], [0.0, ca, -sa], [-sb, cb * sa, cb * ca]])


def rotation_derivatives(alpha, beta):
    """d/d alpha and d/d beta of :func:`rotation` (3, 3) each."""
    ca, sa, cb, sb = np.cos(alpha), np.sin(alpha), np.cos(beta), np.sin(beta)
    d_alpha = np.array([[0.0, sb * ca, -sb * sa], [0.0, -sa, -ca], [0.0, cb * ca, -cb * sa]])
    d_beta = np.array([[-sb, cb * sa, cb * ca], [0.0, 0.0, 0.0], [-cb, -sb * sa, -sb * ca]])
    return d_alpha, d_beta


def columns(points):
    """The x, y and z columns of an (N, 3) cloud, each contiguous (one copy)."""
    pts = np.asarray(points, dtype=float)
    return tuple(np.ascontiguousarray(pts[:, k]) for k in range(3))


# Points per block of an evaluation. Each of its ~100 elementwise passes on a million
# points made a fresh 8 MB temporary, whose pages the kernel zeroes on first touch: that,
# not the arithmetic, was most of the time (an evaluation of distances and Jacobian
# 0.45 s, a multiplication into an existing array 0.6 ms). Blocks of 32,768 points keep
# the temporaries in the cache and in memory the allocator reuses.
_BLOCK = 32_768


def _blocks(n):
    """Slices of at most :data:`_BLOCK` points covering ``range(n)``."""
    return [slice(i, min(i + _BLOCK, n)) for i in range(0, n, _BLOCK)]


def _dish_columns(cols, rot, shift):
    """Dish-frame columns ``R^T (X - T)`` of the point columns (``shift = R^T T``)."""
    x, y, z = cols
    return [x * rot[0, j] + y * rot[1, j] + z * rot[2, j] - shift[j] for j in range(3)]


def _radius(x, y):
    """``sqrt(x^2 + y^2)``: a fifth of ``np.hypot``'s time, whose guard against
    overflow a dish (in metres or unit-scaled) does not need."""
    return np.sqrt(x * x + y * y)


def _frame(alpha, beta, vertex):
    """The rotation and ``R^T T``, so that the points need no shifted copy."""
    rot = rotation(alpha, beta)
    return rot, np.asarray(vertex, dtype=float) @ rot


def _foot_radius(r, z, f):
    """Radius of the closest point of the paraboloid ``z = rho^2 / 4F`` (exact).

    Two Newton steps from the point's own radius, which is within its distance of the
    foot: inside the centre of curvature (``z < 2F``) the cubic rises monotonically,
    so they cannot run off, and a last step under 1e-8 F leaves an error of order
    1e-17 F (the convergence is quadratic). The points whose steps were larger (far
    returns) or that lie beyond the centre of curvature take :func:`_closed_form`.
    """
    p = 4.0 * f * (2.0 * f - z)
    q = -8.0 * f * f * r
    rho = r.copy()
    with np.errstate(divide="ignore", invalid="ignore"):
        for _ in range(2):
            rho2 = rho * rho
            step = (rho * (rho2 + p) + q) / (3.0 * rho2 + p)
            rho -= step
    slow = ~(np.abs(step) <= 1e-8 * f) | ~(p > 0)
    if slow.any():
        rho[slow] = _closed_form(r[slow], z[slow], p[slow], q[slow], f)
    return rho, p


def _closed_form(r, z, p, q, f):
    """The foot cubic's root in closed form.

    Inside the centre of curvature (``z < 2F``, every surface point and any return
    near it) the cubic has one real root, the hyperbolic closed form; a point beyond
    it is left to :func:`dishsurf.geometry.paraboloid.foot_point`. One Newton step
    polishes the last bits, as there.
    """
    inside = p > 0
    rho = np.empty_like(r)
    pi, qi = p[inside], q[inside]
    s = np.sqrt(pi / 3.0)
    ri = -2.0 * s * np.sinh(np.arcsinh(1.5 * qi / (pi * s)) / 3.0)
    rho[inside] = ri - (ri * (ri * ri + pi) + qi) / (3.0 * ri * ri + pi)
    out = ~inside
    if out.any():
        meridian = np.column_stack([r[out], np.zeros(np.count_nonzero(out)), z[out]])
        rho[out] = foot_point(meridian, f)[:, 0]
    return rho


def distances(cols, alpha, beta, vertex, f):
    """Signed orthogonal distance (N,) and half-path factor (N,) of each point.

    Parameters
    ----------
    cols : tuple of three (N,) ndarray
        The points' coordinate columns (:func:`columns`).
    alpha, beta : float, rad
        Pose angles.
    vertex : (3,) array_like
        The vertex (pose translation), in the points' units.
    f : float
        Focal length, in the points' units.

    Returns
    -------
    dn, factor : (N,) ndarray
        Distances (positive toward the focus) and the axial cosine of the normal.

    Examples
    --------
    >>> cols = columns([[0.0, 0.0, 0.001], [2.0, 0.0, 1.0]])
    >>> dn, factor = distances(cols, 0.0, 0.0, [0.0, 0.0, 0.0], 1.0)
    >>> dn.round(12).tolist(), factor.round(6).tolist()
    ([0.001, 0.0], [1.0, 0.707107])
    """
    rot, shift = _frame(alpha, beta, vertex)
    n = len(cols[0])
    dn, factor = np.empty(n), np.empty(n)
    for b in _blocks(n):
        x, y, z = _dish_columns([col[b] for col in cols], rot, shift)
        dn[b], factor[b] = _distance(_radius(x, y), z, f)[:2]
    return dn, factor


def _distance(r, z, f):
    rho, p = _foot_radius(r, z, f)
    c = 1.0 / np.sqrt(1.0 + (rho / (2.0 * f)) ** 2)
    dn = c * (z - rho * rho / (4.0 * f) - (r - rho) * rho / (2.0 * f))
    return dn, c, rho, p


def distances_and_jacobian(cols, alpha, beta, vertex, f, *, factors=False):
    """Distances (N,) and their Jacobian (N, 6) with respect to (alpha, beta, T, F).

    With ``factors`` also the half-path factors (N,) of :func:`distances`, between the
    two: ``(dn, factor, jacobian)``.

    The foot point moves with the parameters, but to first order only the normal
    component of a motion counts (the envelope theorem): ``d dn / d X_d = n``, so a
    rotation contributes ``n . (dR^T R) X_d``, the vertex ``-R n`` and the focal length
    ``n_z rho^2 / 4F^2``. ``A = dR^T R`` is antisymmetric and the normal lies in the
    point's meridian plane, so ``n . A X_d = (c_u z - c) (A_02 x + A_12 y)``. The
    Jacobian is Fortran-ordered, as MINPACK wants it.
    """
    rot, shift = _frame(alpha, beta, vertex)
    # n . (dR^T R) X_d needs only the (0, 2) and (1, 2) entries of each A = dR^T R.
    a = [d_rot.T @ rot for d_rot in rotation_derivatives(alpha, beta)]
    n = len(cols[0])
    dn, c = np.empty(n), np.empty(n)
    jac = np.empty((6, n)).T
    for b in _blocks(n):
        dn[b], c[b] = _block_jacobian([col[b] for col in cols], rot, shift, a, f, jac[b])
    return (dn, c, jac) if factors else (dn, jac)


def _block_jacobian(cols, rot, shift, a, f, jac):
    """Distances and half-path factors of one block of points; its Jacobian into
    ``jac`` (M, 6), whose columns are contiguous."""
    xd = _dish_columns(cols, rot, shift)
    r = _radius(xd[0], xd[1])
    dn, c, rho, p = _distance(r, xd[2], f)
    # rho / r tends to 8F^2 / p on the axis, where the meridian is undefined.
    ratio = np.divide(rho, r, out=8.0 * f * f / np.where(p > 0, p, np.inf), where=r > 0)
    cu = -c * ratio / (2.0 * f)
    n = (cu * xd[0], cu * xd[1], c)
    g = cu * xd[2] - c
    for col in (0, 1):
        np.multiply(g, a[col][0, 2] * xd[0] + a[col][1, 2] * xd[1], out=jac[:, col])
    for m in range(3):
        out = np.multiply(n[0], -rot[m, 0], out=jac[:, 2 + m])
        out -= rot[m, 1] * n[1]
        out -= rot[m, 2] * n[2]
    np.multiply(c / (4.0 * f * f), rho * rho, out=jac[:, 5])
    return dn, c
