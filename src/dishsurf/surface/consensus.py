"""A start for the paraboloid fit that survives real clouds: sample consensus (MSAC).

An algebraic fit of all points lets whatever is far from the dish choose the axis: a
cluster of returns from a feed leg 60 m away outweighs 55,000 millimetre-good points.
Sample consensus asks instead which paraboloid most points agree with:

1. Draw small random subsets (:data:`SAMPLE_SIZE` points) from a scoring subsample.
2. Fit each a general quadric (10 terms, SVD); along each of its three eigenvectors
   (both signs) the paraboloid of revolution is linear in its unknowns
   (``z = c (x^2 + y^2) + a x + b y + d``); the candidate that fits the subset best is
   the subset's hypothesis.
3. Score it by the truncated quadratic (MSAC) cost of the orthogonal distances of the
   scoring subsample, ``sum(min(d^2, t^2))``, with ``t`` a fixed fraction of the
   cloud's size (:data:`THRESHOLD_OF_SIZE`).
4. Each new best hypothesis is polished (LO-RANSAC): the same axis-candidate fit on
   its inliers, twice. Sampling stops when, at the best inlier fraction, another
   all-inlier subset would have been drawn with probability :data:`CONFIDENCE`.

The answer is a pose, a focal length and the points within the threshold: the start
and the first retained set of the rigid fit's robust reweighting and rejection. The
draws come from a seeded generator, so the same cloud and seed give the same start.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dishsurf.errors import FitError
from dishsurf.geometry.frames import DishPose, axis_angles
from dishsurf.geometry.paraboloid import normal_distance
from dishsurf.surface.posed_paraboloid import columns, rotation
from dishsurf.surface.posed_paraboloid import distances as column_distances

__all__ = ["CONFIDENCE", "SAMPLE_SIZE", "THRESHOLD_OF_SIZE", "Consensus", "consensus_start"]

# Points per hypothesis: a general quadric has nine degrees of freedom; three more
# make the eigenvectors less sensitive to millimetre noise on a 100 m dish, at little
# cost in the chance of an all-inlier subset (0.97^12 = 0.69).
SAMPLE_SIZE = 12
# Probability that some drawn subset was all inliers, at the best fraction seen.
CONFIDENCE = 0.999
# The inlier band of the consensus, as a fraction of the cloud's robust size (the
# median distance of the points from their median): wide enough for a hypothesis of
# twelve noisy points (centimetres on a 100 m dish), narrow against a feed leg.
THRESHOLD_OF_SIZE = 2e-3
_MIN_SAMPLES, _MAX_SAMPLES = 30, 600
_SCORE_POINTS = 3000


@dataclass(frozen=True)
class Consensus:
    """The consensus paraboloid of a cloud.

    Attributes
    ----------
    alpha, beta : float, rad
        Pose angles (:mod:`dishsurf.geometry.frames`).
    vertex : (3,) ndarray
        The vertex, in the cloud's units.
    focal_length : float
        In the cloud's units.
    inliers : (N,) bool ndarray
        Points within ``threshold`` of the consensus paraboloid.
    threshold : float
        The inlier band, in the cloud's units.
    samples : int
        Subsets drawn.
    """

    alpha: float
    beta: float
    vertex: np.ndarray
    focal_length: float
    inliers: np.ndarray
    threshold: float
    samples: int

    @property
    def start(self):
        """(alpha, beta, vertex, focal_length): a start of the rigid fit."""
        return (self.alpha, self.beta, self.vertex, self.focal_length)

    def distances(self, points):
        """Signed orthogonal distances (N,) of points from the consensus paraboloid."""
        pose = DishPose(self.alpha, self.beta, self.vertex)
        return normal_distance(pose.to_dish(points), self.focal_length)


def _quadric_axes(points):
    """The three eigenvectors of the quadratic part of the algebraic general quadric."""
    centre = points.mean(axis=0)
    scale = np.sqrt(((points - centre) ** 2).sum(axis=1).mean())
    x, y, z = ((points - centre) / scale).T
    design = np.column_stack([x * x, y * y, z * z, x * y, x * z, y * z, x, y, z, np.ones_like(x)])
    # The smallest eigenvector of the 10 x 10 normal matrix: the same null vector as
    # the SVD of the design (in the unit-scaled frame its conditioning is ample for a
    # start) at a fraction of the cost on thousands of points.
    q = np.linalg.eigh(design.T @ design)[1][:, 0]
    quad = np.array(
        [[q[0], q[3] / 2, q[4] / 2], [q[3] / 2, q[1], q[5] / 2], [q[4] / 2, q[5] / 2, q[2]]]
    )
    return np.linalg.eigh(quad)[1].T


def _along_axis(points, axis):
    """(alpha, beta, vertex, F, RMS axial misfit) of the paraboloid with this axis."""
    alpha, beta = axis_angles(axis)
    rot = rotation(alpha, beta)
    x, y, z = (points @ rot).T
    design = np.column_stack([x * x + y * y, x, y, np.ones_like(x)])
    coef, *_ = np.linalg.lstsq(design, z, rcond=None)
    c, a, b, d = coef
    if not c > 0:
        return None
    misfit = float(np.sqrt(np.mean((design @ coef - z) ** 2)))
    x0, y0 = -a / (2 * c), -b / (2 * c)
    vertex = rot @ np.array([x0, y0, d - c * (x0 * x0 + y0 * y0)])
    return alpha, beta, vertex, 1.0 / (4.0 * c), misfit


def _hypothesis(points):
    """The best paraboloid along the quadric's axis candidates, or None.

    Along an axis and along its opposite the fit is one fit with the curvature's sign
    flipped (``x^2 + y^2`` and the plane of ``x, y`` stay), and any orthonormal ``x, y``
    across the axis give the same fit: for each eigenvector the other two. So the three
    axes are fitted together in the eigenvectors' frame, and only the best of them again
    on the side where it curves like a dish (:func:`_along_axis`, which gives the pose
    and focal length).
    """
    try:
        axes = _quadric_axes(points)
    except np.linalg.LinAlgError:  # a degenerate subset
        return None
    q = (points @ axes.T).T  # (3, N): the points along each eigenvector
    across = ((1, 2), (2, 0), (0, 1))
    x, y = (np.stack([q[pair[m]] for pair in across]) for m in (0, 1))
    z = q
    design = np.stack([x * x + y * y, x, y, np.ones_like(x)], axis=-1)
    coef = _least_squares(design, z)
    misfit = np.mean((np.einsum("ank,ak->an", design, coef) - z) ** 2, axis=1)
    for k in np.argsort(misfit, kind="stable"):
        c = coef[k, 0]
        h = _along_axis(points, np.sign(c) * axes[k]) if np.isfinite(misfit[k]) and c else None
        if h is not None:
            return h[:4]
    return None


def _least_squares(design, z):
    """Least-squares solutions (K, M) of a stack of problems (K, N, M) and (K, N), by SVD.

    Singular values under ``eps max(N, M)`` of the largest are dropped, as
    ``np.linalg.lstsq`` does: a degenerate subset gives the minimum-norm solution.
    """
    u, s, vt = np.linalg.svd(design, full_matrices=False)
    kept = s > np.finfo(float).eps * max(design.shape[1:]) * s[:, :1]
    inv = np.divide(1.0, s, out=np.zeros_like(s), where=kept)
    return np.einsum("akj,ak->aj", vt, inv * np.einsum("ank,an->ak", u, z))


def _distances(h, cols):
    return column_distances(cols, *h)[0]


def _size(points):
    """The median distance of the points from their median (the robust size).

    Column by column and the norms by ``einsum``: on a million points a fifth of the
    time of the median and norm along the axes of the (N, 3) array, the same numbers.
    """
    median = np.array([np.median(points[:, j]) for j in range(3)])
    off = points - median
    return float(np.median(np.sqrt(np.einsum("ij,ij->i", off, off))))


def _msac_cost(d, t):
    return float(np.minimum(d * d, t * t).sum())


def _polish(h, points, cols, t):
    """Refit the hypothesis on its own inliers (local optimisation of LO-RANSAC)."""
    for _ in range(2):
        inside = np.abs(_distances(h, cols)) < t
        if np.count_nonzero(inside) < 2 * SAMPLE_SIZE:
            break
        refit = _hypothesis(points[inside])
        if refit is None:
            break
        h = refit
    return h


def consensus_start(points, *, seed=0, threshold=None):
    """The paraboloid most points agree with, by MSAC with local optimisation.

    Parameters
    ----------
    points : (N, 3) ndarray
        The cloud, ideally centred and scaled to unit size (any rigid pose).
    seed : int
        Seed of the subset draws: the same cloud and seed give the same answer.
    threshold : float, optional
        The inlier band, in the cloud's units (default :data:`THRESHOLD_OF_SIZE`
        times the median distance of the points from their median).

    Returns
    -------
    Consensus

    Raises
    ------
    FitError
        When no subset curves like a dish (a plane, a saddle).

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> x, y = rng.uniform(-5, 5, (2, 500))
    >>> pts = np.column_stack([x, y, (x**2 + y**2) / 16.0])
    >>> pts[:25] += [0.0, 0.0, 30.0]  # a far cluster
    >>> c = consensus_start(pts)
    >>> round(c.focal_length, 6), int(c.inliers.sum())
    (4.0, 475)
    """
    rng = np.random.default_rng(seed)
    n = len(points)
    size = _size(points)
    t = THRESHOLD_OF_SIZE * size if threshold is None else float(threshold)
    score = points if n <= _SCORE_POINTS else points[rng.choice(n, _SCORE_POINTS, replace=False)]
    score_cols = columns(score)  # once: every hypothesis is scored on them
    best, best_cost, best_fraction, needed, k = None, np.inf, 0.0, _MAX_SAMPLES, 0
    while k < max(_MIN_SAMPLES, min(needed, _MAX_SAMPLES)):
        k += 1
        h = _hypothesis(score[rng.choice(len(score), SAMPLE_SIZE, replace=False)])
        if h is None:
            continue
        d = _distances(h, score_cols)
        cost = _msac_cost(d, t)
        if not cost < best_cost:
            continue
        h = _polish(h, score, score_cols, t)
        d = _distances(h, score_cols)
        best, best_cost = h, min(cost, _msac_cost(d, t))
        best_fraction = float(np.mean(np.abs(d) < t))
        p_good = best_fraction**SAMPLE_SIZE
        needed = (
            int(np.ceil(np.log(1 - CONFIDENCE) / np.log1p(-p_good)))
            if 0 < p_good < 1
            else _MIN_SAMPLES
        )
    if best is None:
        raise FitError(
            "found no paraboloid start: no subset of the points curves like a dish "
            "(a plane, a saddle or too few points?)"
        )
    alpha, beta, vertex, f = best
    # The whole cloud by coordinate columns (no (N, 3) products or temporaries).
    inliers = np.abs(column_distances(columns(points), alpha, beta, vertex, f)[0]) < t
    return Consensus(alpha, beta, np.asarray(vertex), float(f), inliers, t, k)
