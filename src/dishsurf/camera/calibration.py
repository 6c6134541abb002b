"""Camera calibration from surveyed points: one camera's bundle adjustment (resection).

Per camera, the image positions ``uv_i`` (px) of labelled targets and references
whose dish-frame positions ``X_i`` a survey gave (with covariances ``S_i``, m^2)
determine its pose (6 parameters) and, optionally, its focal length, principal point
and radial distortion ``k1, k2`` (5 more), starting from the designed camera.

Model. ``uv_i = project(X_i; pose, intrinsics) + e_i`` through
:meth:`dishsurf.camera.model.Camera.project` (OpenCV's ``projectPoints``), with the
rotation parameterised as a small world-frame rotation vector ``dtheta`` applied to the
designed rotation (``R = exp(dtheta) R0``) and the optical centre ``c`` (m) directly.

Survey uncertainty. The survey points are not exact. Each enters one camera's fit
once, so eliminating it as a parameter with its prior is, to first order, the same as
inflating its image covariance by the projected survey covariance:
``C_i = diag(sigma_u^2, sigma_v^2) + J_i S_i J_i^T`` with ``J_i = d uv / d X`` (the
Schur complement of a point parameter seen in one image). That keeps 6 (or 11)
parameters instead of 6 + 3K, so it is used here; ``J_i`` is recomputed at the
estimate before the final step. Residuals are whitened by the Cholesky factor of
``C_i``.

Solve. :func:`scipy.optimize.least_squares`, plain from the design to get close, then
with a robust loss (``soft_l1``, scale 2 sigma) to find the solution without letting
a blunder pull it (with intrinsics, the pose alone is searched first); then a plain
Gauss-Newton step (linear loss) from there gives the covariance
``(J^T J)^{-1}`` of the whitened problem (not scaled by the reduced chi-square: the
sigmas are taken as stated, and the reduced chi-square is reported to judge them).

Blunders. After each solve every point's studentised residual
``w_i^T (I - H_ii)^{-1} w_i`` (``H`` the hat matrix; chi-square with 2 degrees of
freedom for a good point) is compared with :data:`BLUNDER_SIGMA` squared (5 sigma, a
false alarm probability of 4e-6 per point); the worst point beyond it is named
(its id), excluded, and the fit repeated, until none is left.

Datum. The survey's dish frame is realised with an error common to every point
(:class:`dishsurf.surface.datum.Datum`): a small rigid motion ``(omega, t)`` and a
scale error. It moves the camera as a whole, ``dtheta = omega``,
``dc = omega x c + t + ds c``, so its covariance is added to the pose covariance
through that Jacobian rather than to the points.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from dishsurf.camera.model import Camera, Intrinsics, Pose
from dishsurf.errors import InputError

__all__ = [
    "BLUNDER_SIGMA",
    "INTRINSIC_NAMES",
    "POSE_NAMES",
    "CameraFit",
    "calibrate_camera",
    "pose_error",
]

POSE_NAMES = (
    "rotation_x_rad",
    "rotation_y_rad",
    "rotation_z_rad",
    "centre_x_m",
    "centre_y_m",
    "centre_z_m",
)
INTRINSIC_NAMES = ("focal_length_m", "cx_px", "cy_px", "k1", "k2")

# A point whose studentised residual exceeds this many sigmas (chi-square, 2 dof,
# beyond 25: probability 3.7e-6 for a good point) is a blunder.
BLUNDER_SIGMA = 5.0

# Robust loss of the search: soft L1 on whitened residuals, quadratic within 2 sigma.
_LOSS, _LOSS_SCALE = "soft_l1", 2.0

# Relative tolerances of the robust search and of the Gauss-Newton step: the search
# only has to land in the basin the step then polishes.
_SEARCH_TOL, _TOL = 1e-6, 1e-12


@dataclass(frozen=True)
class CameraFit:
    """One camera's calibration.

    Attributes
    ----------
    camera : Camera
        The estimated camera (dish frame).
    parameter_names : tuple of str
        :data:`POSE_NAMES` (+ :data:`INTRINSIC_NAMES` when intrinsics were fitted).
    covariance : (P, P) ndarray
        Of those parameters (rad, m, px, dimensionless), the datum's share included
        in the pose block. The rotation is the small world-frame rotation from the
        estimate to the truth's neighbourhood (see :func:`pose_error`).
    ids : tuple of str
        Every point handed in, in order.
    residuals_px : (K, 2) ndarray
        ``uv - project(X)`` of every point with the final camera, blunders included.
    normalised_residuals : (K,) ndarray
        Per point, in sigmas of its inflated covariance: the studentised residual of
        the points used, the whitened residual of the blunders.
    used : (K,) bool ndarray
        Points kept in the final fit.
    blunder_ids : tuple of str
        Points excluded as blunders, in the order they were found.
    reduced_chi2 : float
        Of the final fit (whitened residuals squared over degrees of freedom).
    dof : int
    converged : bool
        False when the solver did not converge, a lens bound is active, or a point
        beyond the blunder rule could not be excluded (too few points would be left).
    """

    camera: Camera
    parameter_names: tuple
    covariance: np.ndarray
    ids: tuple
    residuals_px: np.ndarray
    normalised_residuals: np.ndarray
    used: np.ndarray
    blunder_ids: tuple
    reduced_chi2: float
    dof: int
    converged: bool

    @property
    def pose_covariance(self):
        """The 6x6 pose block (rotation rad, centre m)."""
        return self.covariance[:6, :6]

    def opencv_pose_covariance(self):
        """The pose covariance in the description's terms: (rvec rad, centre m), 6x6.

        ``rvec`` is OpenCV's rotation vector of the world-to-camera rotation ``R^T``
        (:attr:`dishsurf.camera.model.Pose.opencv_extrinsics`). The fit's rotation is
        the world-frame ``dtheta`` of ``R = exp(dtheta) R_est``, so ``R^T = R_est^T
        exp(-dtheta)`` and ``d rvec = -J_r(rvec)^-1 dtheta``, ``J_r`` the right
        Jacobian of SO(3) (``J_r(v) = J_l(-v)``).

        Returns
        -------
        (6, 6) ndarray
        """
        rvec, _ = self.camera.pose.opencv_extrinsics
        jac = np.eye(6)
        jac[:3, :3] = -np.linalg.inv(_left_jacobian(-np.asarray(rvec, dtype=float)))
        return jac @ self.pose_covariance @ jac.T

    @property
    def sigmas(self):
        """1-sigma of each parameter, in :attr:`parameter_names` order."""
        return np.sqrt(np.diag(self.covariance))


def pose_error(estimated, true):
    """Difference of two poses as ``(dtheta, dc)`` (6,): rad, m.

    ``dtheta`` is the rotation vector of ``R_est R_true^T`` (world frame) and
    ``dc = c_est - c_true``: the parameters of :attr:`CameraFit.covariance`.

    Parameters
    ----------
    estimated, true : Pose
        The estimate and the truth, same world frame.

    Returns
    -------
    (6,) ndarray
    """
    dtheta = (estimated.rotation * true.rotation.inv()).as_rotvec()
    return np.concatenate([dtheta, np.asarray(estimated.centre_m) - true.centre_m])


def _cross(c):
    """Cross-product matrices ``[c]x`` of (3,) or (K, 3) vectors: ``[c]x v = c x v``."""
    c = np.asarray(c, dtype=float)
    out = np.zeros(c.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -c[..., 2], c[..., 1]
    out[..., 1, 0], out[..., 1, 2] = c[..., 2], -c[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -c[..., 1], c[..., 0]
    return out


def _left_jacobian(v):
    """Left Jacobian of SO(3) at rotation vector ``v``: exp(v + dv) = exp(J dv) exp(v)."""
    theta = float(np.linalg.norm(v))
    k = _cross(v)
    if theta < 1e-8:
        return np.eye(3) + 0.5 * k
    return (
        np.eye(3)
        + (1.0 - np.cos(theta)) / theta**2 * k
        + (theta - np.sin(theta)) / theta**3 * (k @ k)
    )


class _Problem:
    """The designed camera, the observations and the parameter vector's meaning.

    Parameters ``x``: rotation vector ``dtheta`` of ``R = exp(dtheta) R0`` (world
    frame), the centre (m), then (with intrinsics) ``f`` (px), ``cx, cy`` (px), k1, k2.
    ``R0`` is moved to the latest estimate before each solve (:meth:`recentred`), so
    that the covariance's rotation is a small rotation about the estimate.
    """

    def __init__(self, design, uv, sigma, xyz, cov, fit_intrinsics):
        self.design, self.uv, self.sigma, self.xyz, self.cov = design, uv, sigma, xyz, cov
        self.fit_intrinsics = fit_intrinsics
        intr = design.intrinsics
        self.dist = list(intr.distortion) + [0.0] * (4 - len(intr.distortion))
        self.r0 = design.pose.rotation.as_matrix()
        x0 = [0.0, 0.0, 0.0, *design.pose.centre_m]
        if fit_intrinsics:
            x0 += [intr.fx_px, *intr.principal_point_px, *self.dist[:2]]
        self.x0 = np.array(x0, dtype=float)

    def bounds(self):
        """Bounds of the search: none on the pose; the lens within generous limits.

        A focal length within a factor of two of the design, the principal point on the
        sensor, ``|k1|, |k2| <= 10``: beyond these the search has left any lens.
        """
        n = self.x0.size
        lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
        if self.fit_intrinsics:
            intr = self.design.intrinsics
            lo[6:], hi[6:] = (
                (0.5 * intr.fx_px, -0.5, -0.5, -10.0, -10.0),
                (
                    2.0 * intr.fx_px,
                    intr.width_px - 0.5,
                    intr.height_px - 0.5,
                    10.0,
                    10.0,
                ),
            )
        return lo, hi

    def rotation(self, x):
        # cv2.Rodrigues: the same exponential map as scipy's, at a fraction of the call cost.
        return cv2.Rodrigues(np.ascontiguousarray(x[:3], dtype=float))[0] @ self.r0

    def recentred(self, x):
        """The same estimate with its rotation moved into ``R0`` (``dtheta = 0``)."""
        self.r0 = self.rotation(x)
        x = np.array(x, dtype=float)
        x[:3] = 0.0
        return x

    def intrinsics(self, x):
        intr = self.design.intrinsics
        if not self.fit_intrinsics:
            return intr
        return Intrinsics(
            focal_length_m=x[6] * intr.pixel_size_m,
            pixel_size_m=intr.pixel_size_m,
            width_px=intr.width_px,
            height_px=intr.height_px,
            principal_point_px=(x[7], x[8]),
            distortion=(x[9], x[10], *self.dist[2:]),
        )

    def camera(self, x):
        pose = Pose(Rotation.from_matrix(self.rotation(x)), x[3:6])
        return Camera(self.intrinsics(x), pose, id=self.design.id)

    def whitening(self, x):
        """Per point the inverse Cholesky factor of the inflated image covariance."""
        jac = self.camera(x).projection_jacobian(self.xyz, include_distortion=True)
        c = np.einsum("kab,kbc,kdc->kad", jac, self.cov, jac)
        c[:, 0, 0] += self.sigma[:, 0] ** 2
        c[:, 1, 1] += self.sigma[:, 1] ** 2
        return np.linalg.inv(np.linalg.cholesky(c))

    def _camera_points(self, x, rows):
        rel = self.xyz[rows] - x[3:6]
        return rel, rel @ self.rotation(x)

    def residuals(self, x, rows, white):
        _, pc = self._camera_points(x, rows)
        r = self.uv[rows] - self.intrinsics(x).project(pc)
        return np.einsum("kab,kb->ka", white[rows], r).ravel()

    def jacobian(self, x, rows, white):
        """d(whitened residuals)/dx, analytic for the pose, central differences else."""
        rel, pc = self._camera_points(x, rows)
        intr = self.intrinsics(x)
        _, duv = intr.project(pc, jacobian=True)
        rt = self.rotation(x).T
        # X_cam = R^T (X - c): d/d(dtheta) = R^T [X - c]x J_l(dtheta), d/dc = -R^T.
        d_rot = np.einsum("ij,kjl->kil", rt, _cross(rel))
        d_rot = d_rot @ _left_jacobian(x[:3])
        cols = [np.einsum("kab,kbp->kap", duv, d_rot), np.einsum("kab,bp->kap", duv, -rt)]
        if self.fit_intrinsics:
            steps = np.array([1e-3, 1e-3, 1e-3, 1e-6, 1e-6]) * np.maximum(1.0, np.abs(x[6:]))
            for i, h in enumerate(steps):
                up, down = x.copy(), x.copy()
                up[6 + i] += h
                down[6 + i] -= h
                d = (self.intrinsics(up).project(pc) - self.intrinsics(down).project(pc)) / (2 * h)
                cols.append(d[:, :, None])
        jac = -np.concatenate(cols, axis=2)
        return np.einsum("kab,kbp->kap", white[rows], jac).reshape(2 * rows.size, -1)


def _solve(prob, x, rows, *, loss, tol=_TOL):
    x = prob.recentred(x)
    white = prob.whitening(x)
    # Plain least squares on the pose alone goes to MINPACK's Levenberg-Marquardt,
    # several times quicker per step than the trust-region loop; bounds (the lens)
    # and robust losses need the trust-region method.
    plain = loss == "linear" and not prob.fit_intrinsics
    return least_squares(
        prob.residuals,
        x,
        jac=prob.jacobian,
        args=(rows, white),
        method="lm" if plain else "trf",
        bounds=(-np.inf, np.inf) if plain else prob.bounds(),
        loss=loss,
        f_scale=_LOSS_SCALE,
        x_scale="jac",
        xtol=tol,
        ftol=tol,
        gtol=tol,
    )


def _studentised(jac, res):
    """Per point ``w^T (I - H_ii)^-1 w`` from the whitened Jacobian and residuals."""
    n = res.size // 2
    q, _ = np.linalg.qr(jac)
    qb = q.reshape(n, 2, -1)
    h = np.einsum("kap,kbp->kab", qb, qb)
    w = res.reshape(n, 2)
    m = np.linalg.pinv(np.eye(2)[None] - h, hermitian=True)
    return np.einsum("ka,kab,kb->k", w, m, w)


def _inputs(ids, uv_px, sigma_px, points_m, points_cov_m2):
    ids = tuple(ids)
    k = len(ids)
    try:
        uv = np.asarray(uv_px, dtype=float).reshape(k, 2)
        xyz = np.asarray(points_m, dtype=float).reshape(k, 3)
        cov = np.asarray(points_cov_m2, dtype=float).reshape(k, 3, 3)
        sigma = np.asarray(sigma_px, dtype=float)
        sigma = np.broadcast_to(sigma.reshape(k, 1) if sigma.ndim == 1 else sigma, (k, 2))
    except ValueError:
        raise InputError(
            f"{k} ids: expected uv_px (K, 2), sigma_px (K,) or (K, 2), points_m (K, 3) and "
            "points_cov_m2 (K, 3, 3) for the same K"
        ) from None
    if len(set(ids)) != k:
        raise InputError("ids: expected each point once")
    if not (np.isfinite(uv).all() and np.isfinite(xyz).all() and np.isfinite(cov).all()):
        raise InputError("uv_px, points_m, points_cov_m2: expected finite values")
    if not (np.isfinite(sigma).all() and (sigma > 0).all()):
        raise InputError("sigma_px: expected positive finite pixel sigmas")
    return ids, uv, np.array(sigma), xyz, cov


def _datum_share(centre, datum, n_params):
    """Covariance the datum's common error adds to the parameters (P, P)."""
    out = np.zeros((n_params, n_params))
    if datum is None:
        return out
    jac = np.zeros((6, 6))
    jac[:3, :3] = np.eye(3)
    jac[3:, :3] = -_cross(centre)
    jac[3:, 3:] = np.eye(3)
    out[:6, :6] = jac @ datum.covariance @ jac.T
    out[3:6, 3:6] += datum.scale_sigma**2 * np.outer(centre, centre)
    return out


def calibrate_camera(
    design,
    ids,
    uv_px,
    sigma_px,
    points_m,
    points_cov_m2,
    *,
    intrinsics=False,
    datum=None,
    blunder_sigma=BLUNDER_SIGMA,
):
    """Estimate one camera's pose (and intrinsics) from surveyed points it sees.

    Parameters
    ----------
    design : Camera
        The designed camera: the start values, and the fixed intrinsics when
        ``intrinsics`` is False (its p1, p2 and higher terms stay fixed always).
    ids : sequence of str
        Labels of the K points (targets and references).
    uv_px : (K, 2) array_like
        Their measured image positions, px.
    sigma_px : float, (K,) or (K, 2) array_like
        1-sigma of the image positions, px.
    points_m : (K, 3) array_like
        Their surveyed positions, dish frame, m.
    points_cov_m2 : (K, 3, 3) array_like
        Covariances of the surveyed positions, m^2 (the points' own errors; the
        datum's common error goes in ``datum``).
    intrinsics : bool, optional
        Also fit the focal length, principal point and k1, k2.
    datum : dishsurf.surface.datum.Datum, optional
        The frame's realisation, whose covariance is added to the pose's.
    blunder_sigma : float, optional
        The blunder threshold N (studentised residual, sigmas).

    Returns
    -------
    CameraFit

    Raises
    ------
    InputError
        Inconsistent shapes, non-finite values, or fewer points than the parameters
        need (4 for a pose, 6 with intrinsics: two equations a point, and at least one
        degree of freedom left to check the fit).

    Examples
    --------
    >>> import numpy as np
    >>> from dishsurf.camera.model import Intrinsics, pose_from_aim
    >>> intr = Intrinsics(focal_length_m=0.05, pixel_size_m=5e-6, width_px=2000, height_px=1500)
    >>> true = Camera(intr, pose_from_aim([0.0, 0.0, 10.0], [0.0, 0.0, 0.0], up=(0, 1, 0)))
    >>> design = Camera(intr, pose_from_aim([0.01, 0.0, 10.0], [0.0, 0.02, 0.0], up=(0, 1, 0)))
    >>> g = np.linspace(-1.5, 1.5, 4)
    >>> xyz = np.array([[x, y, 0.1 * (x + y)] for x in g for y in g])
    >>> cal = calibrate_camera(design, [f"T{i}" for i in range(16)], true.project(xyz),
    ...                        0.1, xyz, np.zeros((16, 3, 3)))
    >>> bool(np.allclose(cal.camera.pose.centre_m, [0, 0, 10], atol=1e-9))
    True
    """
    ids, uv, sigma, xyz, cov = _inputs(ids, uv_px, sigma_px, points_m, points_cov_m2)
    prob = _Problem(design, uv, sigma, xyz, cov, bool(intrinsics))
    n_params = prob.x0.size
    needed = n_params // 2 + 1
    if len(ids) < needed:
        raise InputError(
            f"camera {design.id or '?'}: {len(ids)} points; expected at least {needed} "
            f"({n_params} parameters and a degree of freedom to check them)"
        )
    used = np.ones(len(ids), dtype=bool)
    blunders, x = [], _pose_first(prob)
    # Plain least squares first: from the design it is there in a few steps, where the
    # robust search from the design crawls; the robust search then starts close.
    x = _solve(prob, x, np.arange(len(ids)), loss="linear", tol=_SEARCH_TOL).x
    while True:
        rows = np.flatnonzero(used)
        x = _solve(prob, x, rows, loss=_LOSS, tol=_SEARCH_TOL).x
        sol = _solve(prob, x, rows, loss="linear")
        x = sol.x
        t = _studentised(sol.jac, sol.fun)
        worst = int(np.argmax(t))
        # A point beyond the rule that cannot go (too few would be left) stays, and
        # the result says it did not converge.
        stuck = t[worst] > blunder_sigma**2 and rows.size - 1 < needed
        if t[worst] <= blunder_sigma**2 or stuck:
            break
        used[rows[worst]] = False
        blunders.append(ids[rows[worst]])
    return _result(prob, sol, used, ids, blunders, datum, ok=not stuck)


def _pose_first(prob):
    """Start values: the designed camera, its pose first searched alone.

    With the intrinsics free from the first step, a search from a designed pose some
    millimetres off can trade focal length for distance and wander off; the pose alone
    is well determined, and the full search then starts near its answer.
    """
    if not prob.fit_intrinsics:
        return prob.x0
    d = prob.design
    alone = _Problem(d, prob.uv, prob.sigma, prob.xyz, prob.cov, False)
    every = np.arange(len(prob.uv))
    xp = _solve(alone, alone.x0, every, loss="linear", tol=_SEARCH_TOL).x
    xp = _solve(alone, xp, every, loss=_LOSS, tol=_SEARCH_TOL).x
    prob.r0 = alone.rotation(xp)
    x = prob.x0.copy()
    x[:3], x[3:6] = 0.0, xp[3:6]
    return x


def _result(prob, sol, used, ids, blunders, datum, *, ok):
    x, rows = sol.x, np.flatnonzero(used)
    camera = prob.camera(x)
    jtj = sol.jac.T @ sol.jac
    cov = np.linalg.inv(jtj) + _datum_share(x[3:6], datum, x.size)
    names = POSE_NAMES + (INTRINSIC_NAMES if prob.fit_intrinsics else ())
    if prob.fit_intrinsics:
        # The fit's focal length is in px; report it in metres.
        scale = np.ones(x.size)
        scale[6] = prob.design.intrinsics.pixel_size_m
        cov = cov * np.outer(scale, scale)
    white = prob.whitening(x)
    all_rows = np.arange(len(ids))
    norm = np.sqrt(np.einsum("ka,ka->k", *[prob.residuals(x, all_rows, white).reshape(-1, 2)] * 2))
    norm[rows] = np.sqrt(_studentised(sol.jac, sol.fun))
    dof = 2 * rows.size - x.size
    return CameraFit(
        camera=camera,
        parameter_names=names,
        covariance=cov,
        ids=ids,
        residuals_px=prob.uv - camera.project(prob.xyz),
        normalised_residuals=norm,
        used=used,
        blunder_ids=tuple(blunders),
        reduced_chi2=float(sol.fun @ sol.fun / max(dof, 1)),
        dof=dof,
        converged=ok and bool(sol.success) and not np.any(sol.active_mask),
    )
