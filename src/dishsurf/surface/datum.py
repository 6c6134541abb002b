"""The dish frame realised from a survey: the datum.

A survey (:mod:`dishsurf.io.survey`) gives points in the instrument's frame. The dish
frame of DESIGN.md s3 is found in it in two steps:

1. the best-fit paraboloid of the surveyed dish targets
   (:func:`dishsurf.surface.fit.fit_paraboloid`, rigid, focal length free, weights
   ``1 / sigma^2``; robust first, then again without the points beyond
   :data:`BLUNDER_SIGMA` of their sigma) gives the axis (angles alpha, beta) and the
   vertex ``v``:
   ``X_inst = R_y(beta) R_x(alpha) X' + v``;
2. named points (target or reference ids) whose dish-frame azimuths are known fix
   the rotation ``gamma`` about the axis, which a paraboloid of revolution does not see:
   ``X_dish = R_z(-gamma) X'``. Each point ``i`` at radius ``r_i`` from the axis gives
   ``gamma_i`` with 1-sigma ``sigma_i / r_i``; ``gamma`` is their weighted mean. The
   point farthest from the others' mean, beyond :data:`AZIMUTH_BLUNDER_SIGMA` sigmas,
   is dropped as a blunder and the rest checked again; two that disagree are refused,
   and one alone cannot be checked (name three or more to catch a blunder on one).

So ``X_dish = Q (X_inst - v)`` with ``Q = R_z(-gamma) (R_y(beta) R_x(alpha))^T``.

Uncertainty. The datum's error moves every point of the survey together, so it is
kept apart from the points' own errors: :attr:`Datum.covariance` is the 6x6
covariance of the small rigid motion ``(omega, t)`` (rad, m; dish axes) by which the
realised frame may differ from the true one, ``X_realised = X_true + omega x X_true +
t``. It comes from the fit's covariance of (alpha, beta, v) (scaled by the fit's own
residual variance: in-surface errors of a target do not move the paraboloid) and the
named point's sigma across its radius; the instrument's scale uncertainty, which the
free focal length absorbs, is carried as ``scale_sigma``.

Refusals (one-line :class:`~dishsurf.errors.InputError`): fewer than 7 dish points,
a datum the fit cannot determine (points nearly on one ring or one line), no azimuth
point, an azimuth point that is not surveyed, or whose azimuth means nothing (the
combined ``sigma_gamma >`` :data:`MAX_AZIMUTH_SIGMA_RAD`, points at the axis), azimuth
points that disagree, and a fit whose residual exceeds the survey's sigmas
(chi-square beyond its 0.999 quantile).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from dishsurf.errors import FitError, InputError
from dishsurf.geometry.frames import pose_matrix
from dishsurf.surface.fit import fit_paraboloid

__all__ = [
    "AZIMUTH_BLUNDER_SIGMA",
    "BLUNDER_SIGMA",
    "MAX_AZIMUTH_SIGMA_RAD",
    "MAX_BLUNDER_SHARE",
    "MIN_DISH_POINTS",
    "Datum",
    "realise_datum",
]

# Six fitted parameters and one to check them (as the survey reader's minimum).
MIN_DISH_POINTS = 7

# Azimuth points that leave the rotation about the axis known to worse than 10 mrad
# (one point nearer the axis than 100 sigma) make the frame's x axis a guess.
MAX_AZIMUTH_SIGMA_RAD = 0.01

# A dish point this many sigmas off the paraboloid, or an azimuth point this many
# from the others' mean, is a blunder (the cameras' rule,
# dishsurf.camera.calibration.BLUNDER_SIGMA).
BLUNDER_SIGMA = 5.0
AZIMUTH_BLUNDER_SIGMA = BLUNDER_SIGMA

# More dish points than this share beyond the blunder rule say the sigmas are wrong,
# not the points.
MAX_BLUNDER_SHARE = 0.1

# The residual check refuses a datum whose chi-square lies beyond this quantile.
_CHI2_QUANTILE = 0.999

# A point this near the axis (m) counts as this far: it keeps the arithmetic finite,
# and such a point is refused by MAX_AZIMUTH_SIGMA_RAD anyway.
_AT_AXIS_M = 1e-9

# Step of the numerical derivatives of the frame by its parameters (rad, m): far
# above rounding, far below any nonlinearity of a rotation.
_STEP = 1e-7


def _frame(p):
    """``Q`` (3, 3) and ``v`` (3,) of parameters ``(alpha, beta, vx, vy, vz, gamma)``."""
    q = Rotation.from_euler("z", -p[5]).as_matrix() @ pose_matrix(p[0], p[1]).T
    return q, np.asarray(p[2:5], dtype=float)


def _motion_jacobian(p):
    """d(omega, t)/d(parameters) (6, 6) of the frame change ``p -> p + dp``.

    With ``X_d = Q (X - v)`` and ``X_d' = Q' (X - v')``: ``X_d' = Q' Q^T X_d + Q' (v - v')``,
    so ``omega = rotvec(Q' Q^T)`` and ``t = Q' (v - v')``.
    """
    q0, v0 = _frame(p)
    jac = np.empty((6, 6))
    for k in range(6):
        cols = []
        for sign in (1.0, -1.0):
            dp = np.array(p, dtype=float)
            dp[k] += sign * _STEP
            q1, v1 = _frame(dp)
            omega = Rotation.from_matrix(q1 @ q0.T).as_rotvec()
            cols.append(np.concatenate([omega, q1 @ (v0 - v1)]))
        jac[:, k] = (cols[0] - cols[1]) / (2 * _STEP)
    return jac


def _axis_frame(p5, points):
    """Points (K, 3) in the axis frame ``X' = M^T (X - v)`` of fit parameters ``p5``."""
    return (np.asarray(points) - p5[2:5]) @ pose_matrix(p5[0], p5[1])


def _gammas(p5, points, azimuths):
    """Per point the rotation about the axis that puts it at its azimuth (K,), rad.

    Wrapped to within pi of the first point's, so that a mean means something.
    """
    q = _axis_frame(p5, points)
    g = np.arctan2(q[:, 1], q[:, 0]) - azimuths
    return g[0] + np.angle(np.exp(1j * (g - g[0])))


def _gamma(p5, points, azimuths, weights):
    """The weighted mean rotation about the axis, rad."""
    return float(np.sum(weights * _gammas(p5, points, azimuths)) / np.sum(weights))


@dataclass(frozen=True)
class Datum:
    """The dish frame in the instrument's frame.

    Attributes
    ----------
    rotation : scipy.spatial.transform.Rotation
        ``Q``: instrument-frame vectors to the dish frame.
    vertex_m : (3,) ndarray
        The vertex in the instrument frame, m.
    covariance : (6, 6) ndarray
        Of the rigid motion ``(omega_rad, t_m)`` between realised and true dish frame
        (dish axes), see the module docstring.
    focal_length_m : float
        Of the fitted paraboloid (absorbs the instrument's scale error).
    scale_sigma : float
        Relative 1-sigma scale uncertainty of the instrument (as given).
    rms_residual_m, expected_rms_m : float
        RMS normal residual of the retained dish points and what the sigmas expect.
    reduced_chi2 : float
    dish_ids : tuple of str
        The dish points used.
    rejected_ids : tuple of str
        Dish points off the paraboloid by more than :data:`BLUNDER_SIGMA` sigmas
        (their stated sigma and ``surface_sigma_m``), then azimuth points that
        disagreed with the others.
    azimuth_ids : tuple of str
        The points that fixed the rotation about the axis.
    """

    rotation: Rotation
    vertex_m: np.ndarray
    covariance: np.ndarray
    focal_length_m: float
    scale_sigma: float
    rms_residual_m: float
    expected_rms_m: float
    reduced_chi2: float
    dish_ids: tuple
    rejected_ids: tuple
    azimuth_ids: tuple

    def to_dish(self, points_m):
        """Instrument-frame points (N, 3) to the dish frame, m."""
        p = np.asarray(points_m, dtype=float) - self.vertex_m
        return p @ self.rotation.as_matrix().T

    def survey_in_dish(self, survey):
        """Every surveyed point in the dish frame, with its own covariance.

        Parameters
        ----------
        survey : dishsurf.io.survey.Survey
            The survey this datum was realised from.

        Returns
        -------
        xyz_m : (N, 3) ndarray
        cov_m2 : (N, 3, 3) ndarray
            ``sigma^2 I`` per point (an isotropic covariance turns into itself); the
            datum's common error is :attr:`covariance`, not in these.
        """
        cov = survey.sigma_m[:, None, None] ** 2 * np.eye(3)[None]
        return self.to_dish(survey.xyz_m), cov

    def transform_matrix(self):
        """The 4x4 homogeneous transform instrument -> dish."""
        q = self.rotation.as_matrix()
        out = np.eye(4)
        out[:3, :3] = q
        out[:3, 3] = -q @ self.vertex_m
        return out


def _fitted(points, sigma, surface_sigma_m, source):
    """The paraboloid of the dish points, blunders (by the survey's sigmas) left out.

    The robust fit finds the paraboloid a blunder cannot pull; its own rejection (4
    robust sigmas of the residuals) would also drop good points of a skewed residual
    distribution, so the blunders are decided here by the stated sigmas
    (:data:`BLUNDER_SIGMA`) and the fit repeated without them.
    """
    sd = np.sqrt(sigma**2 + surface_sigma_m**2)
    first = _undetermined_as_input(
        source, lambda: fit_paraboloid(points, method="rigid", weights=1.0 / sd**2, robust=True)
    )
    keep = np.abs(first.residuals_m) <= BLUNDER_SIGMA * sd
    _few_blunders(first.residuals_m, keep, sd, source)
    start = (first.rotation_x_rad, first.rotation_y_rad, first.vertex_m, first.focal_length_m)
    weights = np.where(keep, 1.0 / sd**2, 0.0)
    fit = _undetermined_as_input(
        source, lambda: fit_paraboloid(points, method="rigid", weights=weights, start=start)
    )
    return fit, keep


def _undetermined_as_input(source, fit):
    """Run a fit; its refusal or failure becomes one line about the datum."""
    try:
        return fit()
    except (InputError, FitError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"{source}: datum undetermined by the dish points: {first}") from None


def _few_blunders(residuals, keep, sd, source):
    """Refuse when blunders are too many to be blunders: the sigmas are wrong."""
    n, bad = keep.size, int(np.count_nonzero(~keep))
    if bad > max(1, MAX_BLUNDER_SHARE * n):
        robust = 1.4826 * float(np.median(np.abs(residuals - np.median(residuals))))
        raise InputError(
            f"{source}: datum residual {robust * 1e3:.3f} mm (robust RMS) exceeds the "
            f"survey's sigmas {float(np.sqrt(np.mean(sd**2))) * 1e3:.3f} mm: {bad} of {n} "
            "dish points lie "
            f"beyond {BLUNDER_SIGMA:g} sigma; expected a few blunders at most"
        )


def _checked_residual(fit, keep, sigma, surface_sigma_m, source):
    """Reduced chi-square, RMS residual and expected RMS; refuse beyond the quantile."""
    var = sigma[keep] ** 2 + surface_sigma_m**2
    r = fit.residuals_m[keep]
    dof = int(keep.sum()) - 6
    red = float(np.sum(r**2 / var) / dof)
    rms, expected = float(np.sqrt(np.mean(r**2))), float(np.sqrt(np.mean(var)))
    limit = float(chi2.ppf(_CHI2_QUANTILE, dof) / dof)
    if red > limit:
        raise InputError(
            f"{source}: datum residual {rms * 1e3:.3f} mm RMS exceeds the survey's sigmas "
            f"{expected * 1e3:.3f} mm (reduced chi-square {red:.2f} > {limit:.2f}); expected "
            "dish points on one paraboloid within their sigmas"
        )
    return red, rms, expected


def realise_datum(survey, *, dish_ids, azimuth, surface_sigma_m=0.0, scale_sigma=0.0):
    """Realise the dish frame from a survey.

    Parameters
    ----------
    survey : dishsurf.io.survey.Survey
        The points in the instrument's frame.
    dish_ids : sequence of str
        Surveyed ids of targets on the reflector surface (the paraboloid's points).
    azimuth : mapping of str to float
        Surveyed ids and their azimuths in the dish frame (from +x toward +y), rad: one
        fixes the rotation about the axis, two or more also check each other.
    surface_sigma_m : float, optional
        The reflector's own RMS departure from a paraboloid at the targets, m, added
        to the survey sigmas in the residual check (0: a perfect surface).
    scale_sigma : float, optional
        Relative 1-sigma scale uncertainty of the instrument (1e-5 for 10 ppm).

    Returns
    -------
    Datum

    Raises
    ------
    InputError
        See the module docstring.

    Examples
    --------
    >>> import numpy as np
    >>> from dishsurf.io.survey import Survey
    >>> r, phi = np.meshgrid([3.0, 6.0, 9.0], np.radians(np.arange(0, 360, 30)))
    >>> x, y = (r * np.cos(phi)).ravel(), (r * np.sin(phi)).ravel()
    >>> pts = np.column_stack([x, y, (x**2 + y**2) / (4 * 4.0)]) + [10.0, 20.0, 1.0]
    >>> ids = tuple(f"T{i}" for i in range(len(x)))
    >>> s = Survey(ids, pts, np.full(len(x), 1e-4))
    >>> d = realise_datum(s, dish_ids=ids, azimuth={"T0": 0.0})
    >>> (np.round(d.to_dish(pts[:2]), 9) + 0.0).tolist()
    [[3.0, 0.0, 0.5625], [6.0, 0.0, 2.25]]
    """
    source = survey.source
    az_ids = tuple(azimuth)
    if not az_ids:
        raise InputError(
            f"{source}: no azimuth point; expected a surveyed id with its dish-frame azimuth "
            "to fix the rotation about the axis"
        )
    missing = [k for k in az_ids if k not in survey.ids]
    if missing:
        raise InputError(
            f"{source}: azimuth point {missing[0]!r} not surveyed; expected a surveyed id "
            "to fix the rotation about the axis"
        )
    rows = survey.index(list(dish_ids))
    if len(rows) < MIN_DISH_POINTS:
        raise InputError(
            f"{source}: {len(rows)} dish points; expected at least {MIN_DISH_POINTS} (6 "
            "paraboloid parameters and one to check them)"
        )
    pts, sigma = survey.xyz_m[rows], survey.sigma_m[rows]
    fit, keep = _fitted(pts, sigma, surface_sigma_m, source)
    red, rms, expected = _checked_residual(fit, keep, sigma, surface_sigma_m, source)

    p5 = np.array([fit.rotation_x_rad, fit.rotation_y_rad, *fit.vertex_m])
    rejected = [survey.ids[i] for i, ok in zip(rows, keep, strict=True) if not ok]
    az_ids = _agreeing(p5, fit, survey, azimuth, [k for k in az_ids if k not in rejected], source)
    rejected += [k for k in azimuth if k not in az_ids and k not in rejected]
    ka = survey.index(list(az_ids))
    points, sig_p = survey.xyz_m[ka], survey.sigma_m[ka]
    azimuths = np.array([float(azimuth[k]) for k in az_ids])
    gamma, cov6 = _rotation_about_axis(p5, points, sig_p, azimuths, az_ids, fit, source)
    p = np.concatenate([p5, [gamma]])
    jm = _motion_jacobian(p)
    q_mat, vertex = _frame(p)
    return Datum(
        rotation=Rotation.from_matrix(q_mat),
        vertex_m=vertex,
        covariance=jm @ cov6 @ jm.T,
        focal_length_m=fit.focal_length_m,
        scale_sigma=float(scale_sigma),
        rms_residual_m=rms,
        expected_rms_m=expected,
        reduced_chi2=red,
        dish_ids=tuple(survey.ids[i] for i in rows),
        rejected_ids=tuple(rejected),
        azimuth_ids=az_ids,
    )


def _offsets(p5, cov5, points, azimuths, weights):
    """Each azimuth point's distance from the others' weighted mean, in sigmas (K,).

    The difference's variance includes the fit's (alpha, beta, v): a vertex off to
    one side turns points on opposite sides of the axis opposite ways.
    """
    g = _gammas(p5, points, azimuths)
    jac = np.column_stack(
        [
            (_gammas(p5 + e * _STEP, points, azimuths) - _gammas(p5 - e * _STEP, points, azimuths))
            / (2 * _STEP)
            for e in np.eye(5)
        ]
    )
    cov = jac @ cov5 @ jac.T + np.diag(1.0 / weights)
    out = np.empty(len(g))
    for i in range(len(g)):
        a = -weights / np.sum(np.delete(weights, i))
        a[i] = 1.0
        out[i] = abs(a @ g) / np.sqrt(a @ cov @ a)
    return out


def _agreeing(p5, fit, survey, azimuth, ids, source):
    """The azimuth points left when the worst beyond the blunder rule is dropped in turn.

    Two points that disagree cannot say which is wrong: refused.
    """
    if not ids:
        raise InputError(
            f"{source}: every azimuth point was rejected by the paraboloid fit; expected "
            "at least one surveyed correctly"
        )
    cov5 = np.asarray(fit.covariance)[:5, :5]
    ids = list(ids)
    while len(ids) > 1:
        k = survey.index(ids)
        points = survey.xyz_m[k]
        q = _axis_frame(p5, points)
        weights = (np.maximum(np.hypot(q[:, 0], q[:, 1]), _AT_AXIS_M) / survey.sigma_m[k]) ** 2
        off = _offsets(p5, cov5, points, np.array([azimuth[i] for i in ids]), weights)
        worst = int(np.argmax(off))
        if off[worst] <= AZIMUTH_BLUNDER_SIGMA:
            break
        if len(ids) == 2:
            raise InputError(
                f"{source}: azimuth points {ids[0]!r} and {ids[1]!r} disagree by "
                f"{off[worst]:.1f} sigma (limit {AZIMUTH_BLUNDER_SIGMA:g}); expected a third "
                "to say which is wrong"
            )
        ids.pop(worst)
    return tuple(ids)


def _rotation_about_axis(p5, points, sig_p, azimuths, ids, fit, source):
    """``gamma`` and the covariance (6, 6) of ``(alpha, beta, v, gamma)``."""
    q = _axis_frame(p5, points)
    radius = np.maximum(np.hypot(q[:, 0], q[:, 1]), _AT_AXIS_M)
    weights = (radius / sig_p) ** 2
    sigma_gamma = 1.0 / np.sqrt(np.sum(weights))
    if not sigma_gamma <= MAX_AZIMUTH_SIGMA_RAD:
        raise InputError(
            f"{source}: azimuth points {', '.join(ids)} lie {radius.max():.3g} m or less from "
            f"the axis: the rotation about it is known to {sigma_gamma:.2g} rad; expected at "
            f"most {MAX_AZIMUTH_SIGMA_RAD} rad (points farther out)"
        )
    gamma = _gamma(p5, points, azimuths, weights)
    cov5 = np.asarray(fit.covariance)[:5, :5]
    jg = np.array(
        [
            (
                _gamma(p5 + e * _STEP, points, azimuths, weights)
                - _gamma(p5 - e * _STEP, points, azimuths, weights)
            )
            / (2 * _STEP)
            for e in np.eye(5)
        ]
    )
    # d gamma_i / d X_i = M (-q_y, q_x, 0) / r^2, weighted into the mean.
    jp = (np.column_stack([-q[:, 1], q[:, 0], np.zeros(len(q))]) / radius[:, None] ** 2) @ (
        pose_matrix(p5[0], p5[1]).T
    )
    share = (weights / np.sum(weights))[:, None] * jp
    cov6 = np.zeros((6, 6))
    cov6[:5, :5] = cov5
    cov6[5, :5] = cov6[:5, 5] = jg @ cov5
    cov6[5, 5] = jg @ cov5 @ jg + np.sum(sig_p**2 * np.einsum("ki,ki->k", share, share))
    return gamma, cov6
