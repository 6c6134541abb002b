"""The paraboloid of revolution in the dish frame.

Dish frame (DESIGN.md s3): origin at the vertex, +z along the axis toward the focus,
design surface ``z = (x**2 + y**2) / (4 F)``. The unit normal points to the focus side,
``n ~ (-x / (2F), -y / (2F), 1)``, and a normal deviation ``dn > 0`` means the surface
sits in front of the design surface (toward the focus).

Three measures of one small deviation at radius ``r`` are in use:

* normal ``dn``: along the surface normal (what a point-to-surface distance is);
* axial ``dz = dn * sqrt(1 + r**2 / (4 F**2))``: along the dish axis;
* half-path ``dh = dn / sqrt(1 + r**2 / (4 F**2))``: half the change of the optical
  path of a ray from the focus, the quantity in Ruze's law.

All lengths are metres.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "axial_from_normal",
    "foot_point",
    "half_path_factor",
    "half_path_from_normal",
    "normal_distance",
    "normal_from_axial",
    "normals",
    "sag",
]


def sag(x, y, focal_length):
    """Height of the design surface above the vertex plane.

    Parameters
    ----------
    x, y : array_like, m
        Position in the dish frame.
    focal_length : float, m
        Focal length F of the paraboloid.

    Returns
    -------
    ndarray, m
        ``(x**2 + y**2) / (4 F)``.

    Examples
    --------
    >>> float(sag(2.0, 0.0, 1.0))
    1.0
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    return (x * x + y * y) / (4.0 * focal_length)


def normals(x, y, focal_length):
    """Unit normals of the design surface, pointing to the focus side.

    Parameters
    ----------
    x, y : array_like, m
        Position in the dish frame (broadcast together, shape S).
    focal_length : float, m
        Focal length F of the paraboloid.

    Returns
    -------
    ndarray, shape S + (3,)
        ``(-x / (2F), -y / (2F), 1)`` normalised.

    Examples
    --------
    >>> normals(0.0, 0.0, 10.0).tolist()
    [-0.0, -0.0, 1.0]
    """
    x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    gx = -x / (2.0 * focal_length)
    gy = -y / (2.0 * focal_length)
    n = np.stack([gx, gy, np.ones_like(gx)], axis=-1)
    return n / np.sqrt(1.0 + gx * gx + gy * gy)[..., None]


def half_path_factor(r, focal_length):
    """Cosine of the angle between the normal and the axis at radius ``r``.

    ``1 / sqrt(1 + r**2 / (4 F**2))``: multiply a normal deviation by it for the
    half-path error, divide by it for the axial error.
    """
    r = np.asarray(r, dtype=float)
    return 1.0 / np.sqrt(1.0 + (r / (2.0 * focal_length)) ** 2)


def axial_from_normal(dn, r, focal_length):
    """Axial deviation ``dz = dn * sqrt(1 + r**2 / (4 F**2))`` (m)."""
    return np.asarray(dn, dtype=float) / half_path_factor(r, focal_length)


def normal_from_axial(dz, r, focal_length):
    """Normal deviation from an axial one, the inverse of :func:`axial_from_normal` (m)."""
    return np.asarray(dz, dtype=float) * half_path_factor(r, focal_length)


def half_path_from_normal(dn, r, focal_length):
    """Half-path (effective) error ``dn / sqrt(1 + r**2 / (4 F**2))`` (m)."""
    return np.asarray(dn, dtype=float) * half_path_factor(r, focal_length)


def _largest_real_root(p, q):
    """Largest real root of the depressed cubic ``t**3 + p t + q = 0``, vectorised.

    Closed forms without cancellation (hyperbolic for one real root, trigonometric
    for three), then one Newton step to polish the last bits.
    """
    p, q = np.broadcast_arrays(np.asarray(p, dtype=float), np.asarray(q, dtype=float))
    t = np.empty_like(p)
    pos = p > 0
    neg = p < 0
    zero = ~(pos | neg)
    if pos.any():
        # p > 0: exactly one real root, t = -2 sqrt(p/3) sinh(asinh(3q/(2p) sqrt(3/p)) / 3).
        pp, qq = p[pos], q[pos]
        s = np.sqrt(pp / 3.0)
        t[pos] = -2.0 * s * np.sinh(np.arcsinh(1.5 * qq / (pp * s)) / 3.0)
    if neg.any():
        pn, qn = p[neg], q[neg]
        s = np.sqrt(-pn / 3.0)
        arg = 1.5 * qn / (pn * s)  # = (3q / 2p) sqrt(-3/p)
        three = np.abs(arg) <= 1.0
        tn = np.empty_like(pn)
        # Three real roots: the largest is the k = 0 branch of the cosine form.
        tn[three] = 2.0 * s[three] * np.cos(np.arccos(arg[three]) / 3.0)
        one = ~three
        # One real root with p < 0: the cosh form, sign following -q.
        tn[one] = -2.0 * np.sign(qn[one]) * s[one] * np.cosh(np.arccosh(np.abs(arg[one])) / 3.0)
        t[neg] = tn
    if zero.any():
        t[zero] = np.cbrt(-q[zero])
    slope = 3.0 * t * t + p
    ok = slope != 0
    t[ok] -= (t[ok] * (t[ok] * t[ok] + p[ok]) + q[ok]) / slope[ok]
    return t


def foot_point(points, focal_length):
    """Closest point on the paraboloid to each point (exact, closed form).

    With ``r`` and ``z`` the point's radius and height in the dish frame, the foot
    radius ``rho`` minimises ``(rho - r)**2 + (rho**2 / (4F) - z)**2``; setting the
    derivative to zero gives the cubic

    .. math:: \\rho^3 + 4F(2F - z)\\,\\rho - 8F^2 r = 0,

    which has one real root for ``z < 2F`` (inside the centre of curvature of the
    vertex) and up to three beyond; the closest point is always the largest root,
    on the point's own side of the axis.

    Parameters
    ----------
    points : (N, 3) array_like, m
        Points in the dish frame.
    focal_length : float, m
        Focal length F of the paraboloid.

    Returns
    -------
    (N, 3) ndarray, m
        The foot points on the surface, in the same meridian plane as each point.

    Examples
    --------
    >>> foot_point([[0.0, 0.0, -1.0]], 2.0).tolist()
    [[0.0, 0.0, 0.0]]
    """
    pts = np.asarray(points, dtype=float)
    x, y, z = pts[..., 0], pts[..., 1], pts[..., 2]
    r = np.hypot(x, y)
    f = float(focal_length)
    rho = _largest_real_root(4.0 * f * (2.0 * f - z), -8.0 * f * f * r)
    # On the axis the meridian plane is undefined: below 2F the foot is the vertex
    # (rho = 0); above it every meridian is equally near, so +x is taken.
    on_axis = r < np.finfo(float).tiny  # subnormal radii lose their direction
    safe_r = np.where(on_axis, 1.0, r)
    foot = np.empty_like(pts)
    foot[..., 0] = np.where(on_axis, rho, x * rho / safe_r)
    foot[..., 1] = np.where(on_axis, 0.0, y * rho / safe_r)
    foot[..., 2] = rho * rho / (4.0 * f)
    return foot


def normal_distance(points, focal_length, *, return_foot=False):
    """Signed orthogonal distance from each point to the paraboloid.

    Positive in front of the surface (on the focus side), so that it is the normal
    deviation ``dn`` of DESIGN.md s3.

    Parameters
    ----------
    points : (N, 3) array_like, m
        Points in the dish frame.
    focal_length : float, m
        Focal length F of the paraboloid.
    return_foot : bool, optional
        Also return the foot points and the unit normals there.

    Returns
    -------
    dn : (N,) ndarray, m
    foot : (N, 3) ndarray, m
        Only with ``return_foot``.
    normal : (N, 3) ndarray
        Only with ``return_foot``: the unit normal at each foot point.

    Examples
    --------
    >>> round(float(normal_distance([[0.0, 0.0, 0.001]], 10.0)[0]), 12)
    0.001
    """
    pts = np.asarray(points, dtype=float)
    foot = foot_point(pts, focal_length)
    n = normals(foot[..., 0], foot[..., 1], focal_length)
    dn = np.einsum("...k,...k->...", pts - foot, n)
    if return_foot:
        return dn, foot, n
    return dn
