"""Is it a paraboloid at all? The judgement of a well-determined fit.

A least-squares fit always returns a paraboloid, and a determined one (a small
condition number, finite sigmas) for many clouds that are no dish: a hemisphere, a
cylinder, a box of points, or a dish hidden under returns of other structures that
chose the axis. Three questions, each with a stated threshold, decide:

``inlier fraction``
    The fraction of the points the fit retained (robust mode), below
    :data:`INLIER_FRACTION_LIMIT`: the paraboloid describes a minority of the cloud.
``RMS against the extent``
    The RMS orthogonal residual over the largest extent of the retained points,
    beyond :data:`RMS_OF_EXTENT_LIMIT`: the points do not lie on the surface. Real
    reflectors sit at 1e-5 (a 100 m dish at 1 mm) to 2e-4 (a 1 m dish at 0.2 mm).
``radius against F``
    The largest distance of a retained point from the fitted axis over the focal
    length, beyond :data:`RADIUS_OF_FOCAL_LENGTH_LIMIT`: the points lie on the far
    flank of a narrow paraboloid, which mimics a cylinder or a cone, not a dish.
    A reflector's rim sits within about 2 F of its axis (f/D = 0.25 puts the rim at
    2 F; an off-axis 100 m section of F = 60 m reaches 1.7 F); 8 F is a rim angle of
    152 deg seen from the focus.
``residual structure``
    The residual fitted, over the aperture in the fitted dish frame, by every
    polynomial term up to degree four (15 terms: its own quadric, coma-like and
    spherical content). Its smooth part is not a paraboloid when it is both beyond
    :data:`STRUCTURE_OF_EXTENT_LIMIT` of the extent and beyond
    :data:`STRUCTURE_OF_NOISE_LIMIT` times the rest of the residual: the misfit is
    systematic, a wrong shape rather than a noisy or a deformed dish (a 100 m dish
    may carry millimetres of gravity astigmatism, 5e-4 of it is 5 cm).
"""

from __future__ import annotations

from contextlib import nullcontext
from dataclasses import dataclass

import numpy as np

from dishsurf.blas_threads import one_blas_thread

__all__ = [
    "INLIER_FRACTION_LIMIT",
    "RADIUS_OF_FOCAL_LENGTH_LIMIT",
    "RMS_OF_EXTENT_LIMIT",
    "STRUCTURE_OF_EXTENT_LIMIT",
    "STRUCTURE_OF_NOISE_LIMIT",
    "ShapeJudgement",
    "judge_paraboloid",
]

INLIER_FRACTION_LIMIT = 0.5
RMS_OF_EXTENT_LIMIT = 2e-3
RADIUS_OF_FOCAL_LENGTH_LIMIT = 8.0
STRUCTURE_OF_EXTENT_LIMIT = 5e-4
STRUCTURE_OF_NOISE_LIMIT = 2.0
_STRUCTURE_DEGREE = 4


@dataclass(frozen=True)
class ShapeJudgement:
    """Whether a fitted cloud is a paraboloid, with the numbers behind it.

    Attributes
    ----------
    reason : str or None
        Why it is not a paraboloid (one line), or None when it is.
    inlier_fraction : float
        Retained points over all points.
    extent_m : float
        Largest coordinate range of the retained points.
    rms_of_extent : float
        RMS orthogonal residual of the retained points over ``extent_m``.
    radius_of_focal_length : float
        Largest distance of a retained point from the fitted axis, over F.
    structure_rms_m, rest_rms_m : float
        RMS of the residual's smooth (degree <= 4) part and of the rest.
    """

    reason: str | None
    inlier_fraction: float
    extent_m: float
    rms_of_extent: float
    radius_of_focal_length: float
    structure_rms_m: float
    rest_rms_m: float

    @property
    def is_paraboloid(self):
        """True when no test found it otherwise."""
        return self.reason is None


# Points per block of the residual structure's normal equations.
_BLOCK = 32_768
# Clouds judged with one OpenBLAS thread (as dishsurf.surface.fit's).
_ONE_BLAS_THREAD_POINTS = 5_000


def _structure(fit, dish):
    """RMS of the degree-4 polynomial part of the residual over the aperture, and the rest.

    ``dish`` holds the retained points in the fitted dish frame. The least-squares fit
    of the 15 terms goes by its normal equations, accumulated block by block, and both
    RMS from them (``|D c|^2 = c^T G c``; the rest by the expanded square, whose terms
    are all of the rest's size or larger): on a million points a tenth of the time of
    the SVD of the (N, 15) design, which also took 120 MB. On the unit disk the terms'
    Gram matrix has a condition number of some 1e4, so the normal equations lose four of
    the sixteen digits, far more than an RMS needs.
    """
    xy = dish[:, :2]
    centre = xy.mean(axis=0)
    off = xy - centre
    radius = float(np.sqrt(np.max(np.einsum("ij,ij->i", off, off)))) or 1.0
    r = fit.residuals_m[fit.inliers]
    n_terms = (_STRUCTURE_DEGREE + 1) * (_STRUCTURE_DEGREE + 2) // 2
    gram, rhs, rr = np.zeros((n_terms, n_terms)), np.zeros(n_terms), 0.0
    for start in range(0, len(r), _BLOCK):
        block = slice(start, start + _BLOCK)
        u, v = (off[block] / radius).T
        design = np.column_stack(
            [
                u**i * v**j
                for i in range(_STRUCTURE_DEGREE + 1)
                for j in range(_STRUCTURE_DEGREE + 1 - i)
            ]
        )
        gram += design.T @ design
        rhs += design.T @ r[block]
        rr += float(r[block] @ r[block])
    coef = np.linalg.lstsq(gram, rhs, rcond=None)[0]
    smooth2 = float(coef @ gram @ coef)
    rest2 = max(rr - 2.0 * float(coef @ rhs) + smooth2, 0.0)
    return float(np.sqrt(smooth2 / len(r))), float(np.sqrt(rest2 / len(r)))


def judge_paraboloid(fit, points):
    """Judge whether a fit's cloud is a paraboloid (see the module docstring).

    Parameters
    ----------
    fit : SurfaceFit
        A fit of ``points`` (any method with a paraboloid of revolution: rigid,
        fixed-focal, quadric, linear).
    points : (N, 3) ndarray, m
        The points that were fitted.

    Returns
    -------
    ShapeJudgement

    Examples
    --------
    >>> from dishsurf.surface.fit import fit_paraboloid
    >>> rng = np.random.default_rng(0)
    >>> x, y = rng.uniform(-5, 5, (2, 400))
    >>> dish = np.column_stack([x, y, (x**2 + y**2) / 16 + rng.normal(0, 1e-4, 400)])
    >>> judge_paraboloid(fit_paraboloid(dish), dish).is_paraboloid
    True
    >>> import warnings
    >>> box = rng.uniform(-5, 5, (400, 3))
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("ignore")  # the fit is undetermined, too
    ...     fit = fit_paraboloid(box, strict=False)
    >>> judge_paraboloid(fit, box).reason.split(":")[0]
    'not a paraboloid'
    """
    # Products of tall arrays, a few flops a point: one OpenBLAS thread, as the fit.
    with one_blas_thread() if len(points) >= _ONE_BLAS_THREAD_POINTS else nullcontext():
        return _judged(fit, points)


def _judged(fit, points):
    keep = fit.inliers
    fraction = float(np.mean(keep))
    kept = points[keep]
    # Column by column: a reduction along axis 0 of an (N, 3) array is ten times slower.
    extent = max(float(np.ptp(kept[:, j])) for j in range(3))
    rms_of_extent = fit.rms_normal_m / extent
    dish = fit.to_dish_frame(kept)
    radius = float(np.max(np.hypot(dish[:, 0], dish[:, 1]))) / fit.focal_length_m
    smooth, rest = _structure(fit, dish)
    reason = None
    if fraction < INLIER_FRACTION_LIMIT:
        reason = (
            f"only {fraction:.0%} of the points lie on the fitted paraboloid "
            f"(under {INLIER_FRACTION_LIMIT:.0%})"
        )
    elif rms_of_extent > RMS_OF_EXTENT_LIMIT:
        reason = (
            f"the RMS residual {fit.rms_normal_m * 1e3:.4g} mm is {rms_of_extent:.2g} of the "
            f"{extent:.4g} m extent (beyond {RMS_OF_EXTENT_LIMIT:g}): the points do not lie "
            "on one paraboloid"
        )
    elif radius > RADIUS_OF_FOCAL_LENGTH_LIMIT:
        reason = (
            f"the points lie up to {radius:.3g} focal lengths (F = {fit.focal_length_m:.4g} m) "
            f"from the fitted axis (beyond {RADIUS_OF_FOCAL_LENGTH_LIMIT:g}): the far flank of "
            "a narrow paraboloid, the shape of a cylinder or a cone"
        )
    elif smooth > STRUCTURE_OF_EXTENT_LIMIT * extent and smooth > STRUCTURE_OF_NOISE_LIMIT * rest:
        reason = (
            f"the residual has a smooth low-order shape of {smooth * 1e3:.4g} mm RMS "
            f"({smooth / extent:.2g} of the {extent:.4g} m extent, beyond "
            f"{STRUCTURE_OF_EXTENT_LIMIT:g}, and {smooth / max(rest, 1e-300):.3g} times the "
            f"rest, beyond {STRUCTURE_OF_NOISE_LIMIT:g}): another shape"
        )
    if reason is not None:
        reason = f"not a paraboloid: {reason}"
    return ShapeJudgement(reason, fraction, extent, rms_of_extent, radius, smooth, rest)
