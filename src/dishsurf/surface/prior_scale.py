"""The prior's scale, estimated from the epoch: one variance component by REML.

The motion prior (:mod:`dishsurf.surface.random_motion`) and the structure prior
(:mod:`dishsurf.surface.structure_prior`) state how much motion the modes leave out.
They are order-of-magnitude statements; where the truth holds more than they say,
the solve's sigmas miss the difference, which is bias and not noise: on qtt-stereo
scenario 5 (docs/field.md) about 0.026 mm of the 0.029 mm error at the actuators came
from the truth (noiseless offsets), against ~0.013 mm of prior share in the sigma,
and RMS(error / sigma) was 1.27. A chi-square inflation of the whole sigma cannot
mend that: it scales the noise's share too, which was right.

Here the offsets' covariance is ``F + t P``, with ``F`` the parts the pipeline knows
(the centroids' noise, the drift estimates' and turbulence's correlated errors) and
``P`` the priors' part, and the scale ``t`` maximises the restricted likelihood of the
offsets with the modal coefficients integrated out (as :func:`~dishsurf.surface.
random_motion.fit_motion_prior` does for four parameters, here one and cheap): with
``L L^T = F`` and ``L^-1 P L^-T = V diag(lam) V^T`` once, every evaluation costs
``O(n M^2)`` for ``M`` modes.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy.linalg import solve_triangular
from scipy.optimize import minimize_scalar

from dishsurf.blas_threads import one_blas_thread
from dishsurf.errors import InputError

__all__ = ["PRIOR_SCALE_BOUNDS", "fit_prior_scale", "prior_scale_note", "scaled_priors"]

# The scale is searched within these (a factor 30 on the prior's RMS either way):
# beyond them the prior is not a statement the data can correct but a wrong one.
PRIOR_SCALE_BOUNDS = (1e-3, 1e3)


def _whitened(design, offsets, fixed, prior):
    """Design, offsets and the prior's eigenpairs in the frame where F is I."""
    try:
        chol = np.linalg.cholesky(fixed)
    except np.linalg.LinAlgError:
        raise InputError("the offsets' known covariance is not positive definite") from None
    a = solve_triangular(chol, design, lower=True, check_finite=False)
    b = solve_triangular(chol, offsets, lower=True, check_finite=False)
    p = solve_triangular(chol, solve_triangular(chol, prior, lower=True).T, lower=True)
    lam, vec = np.linalg.eigh(0.5 * (p + p.T))
    return vec.T @ a, vec.T @ b, np.clip(lam, 0.0, None)


def _restricted_nll(t, a, b, lam, precision):
    """Minus the restricted log-likelihood (constants dropped) at scale ``t``."""
    d = 1.0 / (1.0 + t * lam)
    n = (a.T * d) @ a + np.diag(precision)
    g = a.T @ (d * b)
    sign, logdet_n = np.linalg.slogdet(n)
    if sign <= 0:
        return math.inf
    quad = b @ (d * b) - g @ np.linalg.solve(n, g)
    return 0.5 * (quad + logdet_n - np.sum(np.log(d)))


def fit_prior_scale(design, offsets_px, fixed_covariance, prior_covariance, precision=None):
    """REML estimate of the factor on the priors' offset covariance.

    Parameters
    ----------
    design : (n, M) ndarray
        The modal design matrix, px per coefficient.
    offsets_px : (n,) ndarray
        The offsets.
    fixed_covariance : (n, n) ndarray, px^2
        Their known covariance (noise, drift and turbulence errors), held.
    prior_covariance : (n, n) ndarray, px^2
        The priors' part (motion and structure), scaled by the estimate.
    precision : (M,) ndarray, optional
        Inverse variances of the zero-mean priors on the coefficients, 1 / unit^2
        (0: free); default all free.

    Returns
    -------
    float
        The factor ``t`` on ``prior_covariance`` (the priors' RMS scale by
        ``sqrt(t)``), within :data:`PRIOR_SCALE_BOUNDS`.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> x = np.linspace(0.0, 1.0, 400)
    >>> prior = np.exp(-((x[:, None] - x[None, :]) ** 2) / (2 * 0.05**2))
    >>> draw = np.linalg.cholesky(4.0 * prior + 1e-9 * np.eye(400)) @ rng.normal(size=400)
    >>> t = fit_prior_scale(np.ones((400, 1)), draw + rng.normal(size=400), np.eye(400), prior)
    >>> 1.5 < t < 10.0
    True
    """
    a = np.asarray(design, dtype=float)
    b = np.asarray(offsets_px, dtype=float)
    n = b.size
    if a.ndim != 2 or a.shape[0] != n:
        raise InputError(f"design must be ({n}, M) for {n} offsets, got {a.shape}")
    for name, c in (("fixed_covariance", fixed_covariance), ("prior_covariance", prior_covariance)):
        if np.shape(c) != (n, n):
            raise InputError(f"{name} must be ({n}, {n}), got {np.shape(c)}")
    p = np.zeros(a.shape[1]) if precision is None else np.asarray(precision, dtype=float)
    if p.shape != (a.shape[1],) or np.any(p < 0) or not np.all(np.isfinite(p)):
        raise InputError(f"precision must be {a.shape[1]} finite values >= 0")
    # One BLAS thread: on the shared two-core machine a second one made the
    # eigendecomposition ~25x slower under load (600 x 600: 10 s against 0.3 s).
    with one_blas_thread():
        aw, bw, lam = _whitened(a, b, np.asarray(fixed_covariance, float), prior_covariance)
    if not np.any(lam > 0):
        return 1.0  # no prior to scale
    # Free modes the data do not determine would make N singular at every t: a
    # tiny ridge relative to N's scale keeps the determinant finite and t-independent.
    ridge = 1e-12 * np.trace(aw.T @ aw) / max(a.shape[1], 1)
    prec = p + ridge
    lo, hi = (math.log(v) for v in PRIOR_SCALE_BOUNDS)
    res = minimize_scalar(
        lambda s: _restricted_nll(math.exp(s), aw, bw, lam, prec),
        bounds=(lo, hi),
        method="bounded",
        options={"xatol": 1e-3},
    )
    return float(math.exp(res.x))


def prior_scale_note(t):
    """The note of a REML scale that sits on a bound of :data:`PRIOR_SCALE_BOUNDS`, or None.

    On a bound the optimum lies beyond it (the offsets show no motion the prior
    describes, or far more): the factor is the bound's, not an estimate.

    Parameters
    ----------
    t : float
        The factor :func:`fit_prior_scale` returned.

    Returns
    -------
    str or None

    Examples
    --------
    >>> prior_scale_note(2.0) is None, prior_scale_note(1e-3)[:33]
    (True, 'prior scale 0.001 sits on its low')
    """
    lo, hi = PRIOR_SCALE_BOUNDS
    # The bounded search stops within xatol = 1e-3 of log t: 1 % covers it.
    for bound, side, meaning in (
        (lo, "low", "the offsets show less motion than the prior describes"),
        (hi, "high", "the offsets show far more motion than the prior describes"),
    ):
        if abs(math.log(float(t) / bound)) < 0.01:
            return (
                f"prior scale {bound:g} sits on its {side} bound ({meaning}): "
                "the factor is the bound's, not an estimate"
            )
    return None


def scaled_priors(motion_prior, structure_prior, t):
    """The priors with their offset covariance times ``t`` (RMS times ``sqrt(t)``).

    Parameters
    ----------
    motion_prior : MotionPrior
        Its RMS values (normal, in-surface, setting) are scaled.
    structure_prior : StructurePrior or None
        Its components' RMS and projection are scaled.
    t : float
        Factor on the covariance (> 0).

    Returns
    -------
    (MotionPrior, StructurePrior or None)
    """
    k = math.sqrt(float(t))
    motion = replace(
        motion_prior,
        normal_rms_m=motion_prior.normal_rms_m * k,
        inplane_rms_m=motion_prior.inplane_rms_m * k,
        setting_rms_m=motion_prior.setting_rms_m * k,
    )
    if structure_prior is None:
        return motion, None
    # The projection is the modes' fit of each unit coefficient's field, which
    # holds its RMS: it scales with it.
    shape = replace(
        structure_prior,
        components=tuple((s * k, fb) for s, fb in structure_prior.components),
        projection=structure_prior.projection * k,
    )
    return motion, shape
