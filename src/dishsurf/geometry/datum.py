"""The dish frame realised from a survey: the datum.

A survey (:mod:`dishsurf.io.survey`) gives points in the instrument's frame. The dish
frame of DESIGN.md s3 is found in it in two steps:

1. the best-fit paraboloid of the surveyed dish targets
   (:func:`dishsurf.surface.fit.fit_paraboloid`, rigid, focal length free, robust)
   gives the axis (angles alpha, beta) and the vertex ``v``:
   ``X_inst = R_y(beta) R_x(alpha) X' + v``;
2. a named point (a target or reference id) whose dish-frame azimuth is known fixes
   the rotation ``gamma`` about the axis, which a paraboloid of revolution does not see:
   ``X_dish = R_z(-gamma) X'``.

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
a datum the fit cannot determine (points nearly on one ring or one line), a named
point that is not surveyed or lies too near the axis for its azimuth to mean
anything (``sigma / r >`` :data:`MAX_AZIMUTH_SIGMA_RAD`), and a fit whose residual
exceeds the survey's sigmas (chi-square beyond its 0.999 quantile).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from dishsurf.errors import FitError, InputError
from dishsurf.geometry.frames import pose_matrix
from dishsurf.surface.fit import fit_paraboloid

__all__ = ["MAX_AZIMUTH_SIGMA_RAD", "MIN_DISH_POINTS", "Datum", "realise_datum"]

# Six fitted parameters and one to check them (as the survey reader's minimum).
MIN_DISH_POINTS = 7

# An azimuth point nearer the axis than 100 sigma leaves the rotation about the axis
# known to worse than 10 mrad: the frame's x axis would be a guess.
MAX_AZIMUTH_SIGMA_RAD = 0.01

# The residual check refuses a datum whose chi-square lies beyond this quantile.
_CHI2_QUANTILE = 0.999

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


def _gamma(p5, point, azimuth_rad):
    """Rotation about the axis that puts ``point`` at ``azimuth_rad``."""
    q = pose_matrix(p5[0], p5[1]).T @ (point - p5[2:5])
    return float(np.angle(np.exp(1j * (np.arctan2(q[1], q[0]) - azimuth_rad))))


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
        Dish points the robust fit dropped (normal residual beyond 4 robust sigmas).
    azimuth_id : str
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
    azimuth_id: str

    def to_dish(self, points_m):
        """Instrument-frame points (N, 3) to the dish frame, m."""
        p = np.asarray(points_m, dtype=float) - self.vertex_m
        return p @ self.rotation.as_matrix().T

    def survey_in_dish(self, survey):
        """Every surveyed point in the dish frame, with its own covariance.

        Parameters
        ----------
        survey : dishsurf.io.survey.Survey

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


def _fitted(points, weights, source):
    try:
        return fit_paraboloid(points, method="rigid", weights=weights, robust=True)
    except (InputError, FitError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"{source}: datum undetermined by the dish points: {first}") from None


def _checked_residual(fit, sigma, surface_sigma_m, source):
    """Reduced chi-square, RMS residual and expected RMS; refuse beyond the quantile."""
    keep = fit.inliers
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


def realise_datum(
    survey, *, dish_ids, azimuth_id, azimuth_rad, surface_sigma_m=0.0, scale_sigma=0.0
):
    """Realise the dish frame from a survey.

    Parameters
    ----------
    survey : dishsurf.io.survey.Survey
    dish_ids : sequence of str
        Surveyed ids of targets on the reflector surface (the paraboloid's points).
    azimuth_id : str
        A surveyed id whose dish-frame azimuth is ``azimuth_rad``.
    azimuth_rad : float
        That point's azimuth in the dish frame (from +x toward +y), rad.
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
    >>> d = realise_datum(s, dish_ids=ids, azimuth_id="T0", azimuth_rad=0.0)
    >>> (np.round(d.to_dish(pts[:2]), 9) + 0.0).tolist()
    [[3.0, 0.0, 0.5625], [6.0, 0.0, 2.25]]
    """
    source = survey.source
    if azimuth_id not in survey.ids:
        raise InputError(
            f"{source}: azimuth point {azimuth_id!r} not surveyed; expected a surveyed id "
            "to fix the rotation about the axis"
        )
    rows = survey.index(list(dish_ids))
    if len(rows) < MIN_DISH_POINTS:
        raise InputError(
            f"{source}: {len(rows)} dish points; expected at least {MIN_DISH_POINTS} (6 "
            "paraboloid parameters and one to check them)"
        )
    pts, sigma = survey.xyz_m[rows], survey.sigma_m[rows]
    fit = _fitted(pts, 1.0 / sigma**2, source)
    red, rms, expected = _checked_residual(fit, sigma, surface_sigma_m, source)

    p5 = np.array([fit.rotation_x_rad, fit.rotation_y_rad, *fit.vertex_m])
    k = survey.index([azimuth_id])[0]
    point, sig_p = survey.xyz_m[k], float(survey.sigma_m[k])
    q = pose_matrix(p5[0], p5[1]).T @ (point - p5[2:5])
    radius = float(np.hypot(q[0], q[1]))
    if not sig_p / max(radius, 1e-300) <= MAX_AZIMUTH_SIGMA_RAD:
        raise InputError(
            f"{source}: azimuth point {azimuth_id!r} lies {radius:.3g} m from the axis: its "
            f"azimuth is known to {sig_p / max(radius, 1e-300):.2g} rad; expected at most "
            f"{MAX_AZIMUTH_SIGMA_RAD} rad (a point farther out)"
        )
    gamma = _gamma(p5, point, azimuth_rad)
    # Covariance of (alpha, beta, v, gamma): gamma depends on the fit and the point.
    cov5 = np.asarray(fit.covariance)[:5, :5]
    jg = np.array(
        [
            (_gamma(p5 + e * _STEP, point, azimuth_rad) - _gamma(p5 - e * _STEP, point, azimuth_rad))
            / (2 * _STEP)
            for e in np.eye(5)
        ]
    )
    jp = pose_matrix(p5[0], p5[1]) @ (np.array([-q[1], q[0], 0.0]) / radius**2)
    cov6 = np.zeros((6, 6))
    cov6[:5, :5] = cov5
    cov6[5, :5] = cov6[:5, 5] = jg @ cov5
    cov6[5, 5] = jg @ cov5 @ jg + sig_p**2 * (jp @ jp)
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
        rejected_ids=tuple(survey.ids[i] for i, ok in zip(rows, fit.inliers, strict=True) if not ok),
        azimuth_id=azimuth_id,
    )
