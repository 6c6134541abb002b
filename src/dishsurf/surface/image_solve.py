"""Image-space solve: every target's image offsets to one modal deformation.

Converting each target's image offset to a normal displacement first throws away what
the image says about in-surface and rigid motion (a rigid axial shift of the dish
relative to the hub, seen at a slant, reads as a wrong normal displacement). Here all
image offsets, both axes of every camera, go into one weighted linear least-squares
problem for the coefficients ``c`` of a :class:`~dishsurf.surface.modes.ModalBasis`
(rigid motion relative to the hub, focal change, surface shapes)::

    offset_k  ~=  J_k  sum_m c_m phi_m(P_k)        (2 rows per reading k)

with ``J_k = d(u, v)/d(xyz)`` of the camera of reading ``k`` at the target ``P_k``
(:meth:`dishsurf.camera.model.Camera.projection_jacobian`, distortion included). The
model is first order in the displacement; for millimetre motions at metres the
neglected term is ~1e-4 of the offset.

Combinations of modes the cameras cannot tell apart (singular values of the
column-scaled, weighted design matrix below ``rcond`` times the largest) are reported
in :attr:`ImageSolution.null_space` and left at zero (the minimum-norm solution in
scaled coordinates); nearly degenerate pairs show as large correlations
(:meth:`ImageSolution.correlation`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import solve_triangular

from dishsurf.camera.model import Camera
from dishsurf.errors import InputError
from dishsurf.geometry.paraboloid import normals
from dishsurf.surface.drift_errors import drift_factors, drift_offset_covariance
from dishsurf.surface.mixed_solve import solve_mixed
from dishsurf.surface.modes import (
    ModalBasis,
    combine,
    focal_mode,
    load_modes,
    rigid_modes,
    zernike_normal_modes,
)
from dishsurf.surface.prior_scale import fit_prior_scale, scaled_priors
from dishsurf.surface.random_motion import KrigedNormal, MotionPrior, ReadingGains
from dishsurf.surface.turbulence_errors import check_turbulence, turbulence_offset_covariance

__all__ = [
    "ImageSolution",
    "OrderChoice",
    "Readings",
    "choose_zernike_order",
    "design_matrix",
    "reading_jacobians",
    "solve_image_space",
]

_DEFAULT_RCOND = 1e-10
_METHODS = ("auto", "dense", "reduced")
# "auto" takes the reduced (mixed-model) solve from this many offset components up:
# below it the dense factorisation is as fast and exact (benchmarks/bench_solve_scale.py).
AUTO_REDUCED_FROM = 1000


def _readonly(a, dtype=float):
    a = np.array(a, dtype=dtype)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class Readings:
    """Image offsets of targets: one row per (camera, target) reading.

    Parameters
    ----------
    cameras : tuple of Camera
        The camera of each reading (K).
    xyz_m : (K, 3) ndarray, m
        Design position of each reading's target, dish frame.
    offset_px : (K, 2) ndarray, px
        Measured image offset ``(du, dv)`` of each reading (after drift removal).
    sigma_px : (K, 2) ndarray, px, optional
        1-sigma of each offset component; None when the solver is given it.
    target : (K,) int ndarray, optional
        Target label of each reading (readings of one target share it), used to keep
        a target's readings in one cross-validation fold; by default readings with
        the same ``xyz_m`` share a label.
    drift_covariance : dict, optional
        ``camera.id`` -> (4, 4) or (7, 7) covariance of that camera's drift estimate
        ``(rx, ry, rz, scale)`` (rad^2; unit scale), and ``(tx, ty, tz)`` (m^2) when
        the translation was fitted, whose error every reading of the camera shares
        (:mod:`dishsurf.surface.drift_errors`); NaN entries or a missing camera: no
        term.
    turbulence : (float, float), optional
        ``(sigma_px, correlation_angle_rad)``: each offset's jitter (already in its
        ``sigma_px``) correlates with the same axis of another reading of its camera
        by ``exp(-theta^2 / 2 theta_c^2)`` (:mod:`dishsurf.surface.turbulence_errors`);
        both solves carry it (the reduced one as a factor per camera).
    """

    cameras: tuple
    xyz_m: np.ndarray
    offset_px: np.ndarray
    sigma_px: np.ndarray | None = None
    target: np.ndarray | None = None
    drift_covariance: dict | None = None
    turbulence: tuple | None = None

    def __post_init__(self):
        cams = tuple(self.cameras)
        k = len(cams)
        for c in cams:
            if not isinstance(c, Camera):
                raise InputError(f"readings need Camera objects, got {type(c).__name__}")
        xyz = np.asarray(self.xyz_m, dtype=float)
        uv = np.asarray(self.offset_px, dtype=float)
        if xyz.shape != (k, 3) or uv.shape != (k, 2):
            raise InputError(
                f"readings need xyz_m (K, 3) and offset_px (K, 2) for K = {k} cameras, got "
                f"{xyz.shape} and {uv.shape}"
            )
        if not (np.all(np.isfinite(xyz)) and np.all(np.isfinite(uv))):
            raise InputError("reading positions and offsets must be finite")
        object.__setattr__(self, "cameras", cams)
        object.__setattr__(self, "xyz_m", _readonly(xyz))
        object.__setattr__(self, "offset_px", _readonly(uv))
        if self.sigma_px is not None:
            object.__setattr__(self, "sigma_px", _readonly(_sigmas(self.sigma_px, k)))
        if self.target is None:
            _, labels = np.unique(xyz, axis=0, return_inverse=True)
            target = labels.reshape(-1)
        else:
            target = np.asarray(self.target)
            if target.shape != (k,):
                raise InputError(f"target must have shape ({k},), got {target.shape}")
        object.__setattr__(self, "target", _readonly(target, dtype=target.dtype))
        if self.drift_covariance is not None and not hasattr(self.drift_covariance, "items"):
            raise InputError(
                "drift_covariance must map camera ids to (4, 4) or (7, 7) covariances, got "
                f"{type(self.drift_covariance).__name__}"
            )
        if self.turbulence is not None:
            object.__setattr__(self, "turbulence", check_turbulence(self.turbulence))

    def __len__(self):
        return len(self.cameras)

    @classmethod
    def from_rows(cls, rows):
        """Readings from ``(camera, xyz (3,), offset uv (2,), sigma uv (2,))`` rows.

        Parameters
        ----------
        rows : iterable of tuple
            One row per reading; ``sigma`` may be a scalar.

        Returns
        -------
        Readings
        """
        rows = list(rows)
        if not rows:
            raise InputError("readings: got no rows")
        if any(len(r) != 4 for r in rows):
            raise InputError("readings rows must be (camera, xyz, offset_uv, sigma_uv)")
        cams, xyz, uv, sig = zip(*rows, strict=True)
        sig = np.array([np.broadcast_to(np.asarray(s, dtype=float), (2,)) for s in sig])
        return cls(cams, np.array(xyz, dtype=float), np.array(uv, dtype=float), sig)

    def drift_offset_covariance(self):
        """Each camera's drift error over its readings' offsets, plus the turbulence
        shared between its sight lines, px^2 (2K, 2K); None when neither is given."""
        factors = drift_factors(self.cameras, self.drift_covariance)
        return _correlated(self, factors)

    def select(self, mask):
        """The readings where ``mask`` is True.

        Parameters
        ----------
        mask : (K,) bool array_like
            Readings to keep.

        Returns
        -------
        Readings
        """
        m = np.asarray(mask, dtype=bool)
        if m.shape != (len(self),):
            raise InputError(f"mask must have shape ({len(self)},), got {m.shape}")
        return Readings(
            tuple(c for c, keep in zip(self.cameras, m, strict=True) if keep),
            self.xyz_m[m],
            self.offset_px[m],
            None if self.sigma_px is None else self.sigma_px[m],
            self.target[m],
            self.drift_covariance,
            self.turbulence,
        )


def _correlated(readings, factors):
    """Drift plus turbulence covariance between the offsets (2K, 2K), or None."""
    out = None
    if factors:
        out = drift_offset_covariance(readings.cameras, readings.xyz_m, factors)
    if readings.turbulence is not None and readings.turbulence[0] > 0:
        t = turbulence_offset_covariance(readings.cameras, readings.xyz_m, readings.turbulence)
        out = t if out is None else out + t
    return out


def _sigmas(sigma_px, k):
    try:
        s = np.broadcast_to(np.asarray(sigma_px, dtype=float), (k, 2)).copy()
    except (TypeError, ValueError):
        raise InputError(f"sigma_px must broadcast to ({k}, 2), got {sigma_px!r}") from None
    if not np.all(np.isfinite(s) & (s > 0)):
        raise InputError("sigma_px must be positive and finite")
    return s


def design_matrix(cameras, xyz_m, basis):
    """Image offsets per unit mode coefficient, for every reading.

    Parameters
    ----------
    cameras : sequence of Camera
        The camera of each reading (K).
    xyz_m : (K, 3) array_like, m
        Target position of each reading, dish frame.
    basis : ModalBasis
        The modes.

    Returns
    -------
    (2K, M) ndarray, px per coefficient unit
        Row ``2k`` is the u offset of reading ``k``, row ``2k + 1`` its v offset:
        ``J_k @ phi_m(P_k)``.
    """
    cams = tuple(cameras)
    pts = np.asarray(xyz_m, dtype=float)
    if pts.ndim != 2 or pts.shape != (len(cams), 3):
        raise InputError(f"xyz_m must have shape ({len(cams)}, 3), got {pts.shape}")
    if not isinstance(basis, ModalBasis):
        raise InputError(f"basis must be a ModalBasis, got {type(basis).__name__}")
    return _design(reading_jacobians(cams, pts), pts, basis)


def _design(jac, pts, basis):
    phi = basis.displacements(pts)  # (M, K, 3)
    return np.einsum("kab,mkb->kam", jac, phi).reshape(2 * len(pts), len(basis))


def reading_jacobians(cameras, xyz_m):
    """Projection Jacobian ``d(u, v)/d(xyz)`` of every reading at its target.

    Parameters
    ----------
    cameras : sequence of Camera
        The camera of each reading (K).
    xyz_m : (K, 3) ndarray, m
        Target position of each reading.

    Returns
    -------
    (K, 2, 3) ndarray, px/m
    """
    cams = tuple(cameras)
    pts = np.asarray(xyz_m, dtype=float)
    jac = np.empty((len(cams), 2, 3))
    # One Jacobian call per distinct camera: cameras see tens of targets each.
    groups = {}
    for i, c in enumerate(cams):
        groups.setdefault(id(c), (c, []))[1].append(i)
    for cam, rows in groups.values():
        jac[rows] = cam.projection_jacobian(pts[rows], include_distortion=True)
    if not np.all(np.isfinite(jac)):
        raise InputError("a reading's target is on or behind its camera's image plane")
    return jac


@dataclass(frozen=True, eq=False)
class ImageSolution:
    """Result of :func:`solve_image_space`.

    Attributes
    ----------
    basis : ModalBasis
        The modes solved for.
    coefficients : (M,) ndarray
        Coefficient of each mode (units ``basis.units``); zero along undetermined
        combinations (minimum norm in column-scaled coordinates).
    covariance : (M, M) ndarray
        1-sigma covariance from the stated offset sigmas (not rescaled by the
        chi-square), pseudo-inverse: undetermined combinations contribute nothing.
    chi2 : float
        Weighted sum of squared residuals.
    dof : int
        ``2K - rank``.
    singular_values : (M,) ndarray
        Of the weighted, column-scaled design matrix, descending.
    rank : int
        Number of singular values above ``rcond`` times the largest.
    condition_number : float
        Largest over smallest singular value (inf when one is zero).
    null_space : (M - rank, M) ndarray
        Unit combinations of coefficients (in coefficient units, normalised) that the
        readings do not determine; empty when ``degenerate`` is False.
    weakest : (M,) ndarray
        The best-determined-last combination (smallest singular value), normalised in
        coefficient units: which modes trade off against each other.
    residuals_px : (K, 2) ndarray, px
        Measured minus modelled (modal) offset of each reading.
    kriged : KrigedNormal, MixedPosterior or None
        With a motion prior: the unmodelled normal motion predicted from the
        residuals (added by :meth:`normal`, :meth:`displacement` and
        :meth:`normal_sigma`); ``chi2`` is then the generalised one (noise and prior
        covariance) and ``covariance`` accounts for the prior.
    method : str
        ``"dense"`` or ``"reduced"``: the path that solved.
    prior_scale : float
        The factor the priors' offset covariance was solved with (1: as given;
        ``solve_image_space(prior_scale="reml")``: estimated from the offsets).
    """

    basis: ModalBasis
    coefficients: np.ndarray
    covariance: np.ndarray
    chi2: float
    dof: int
    singular_values: np.ndarray
    rank: int
    condition_number: float
    null_space: np.ndarray
    weakest: np.ndarray
    residuals_px: np.ndarray
    kriged: object = None
    method: str = "dense"
    prior_scale: float = 1.0

    @property
    def degenerate(self):
        """True when some combination of modes is not determined by the readings."""
        return self.rank < len(self.basis)

    @property
    def reduced_chi2(self):
        """``chi2 / dof`` (NaN without degrees of freedom)."""
        return self.chi2 / self.dof if self.dof > 0 else math.nan

    def coefficient(self, name):
        """Coefficient and its 1-sigma of one mode.

        Parameters
        ----------
        name : str
            Mode name.

        Returns
        -------
        tuple of float
        """
        i = self.basis.index(name)
        return float(self.coefficients[i]), float(math.sqrt(max(self.covariance[i, i], 0.0)))

    def correlation(self, name_a, name_b):
        """Correlation coefficient of two modes' estimates.

        Parameters
        ----------
        name_a, name_b : str
            Mode names.

        Returns
        -------
        float
            NaN when either variance is zero.
        """
        i, j = self.basis.index(name_a), self.basis.index(name_b)
        c = self.covariance
        den = math.sqrt(max(c[i, i], 0.0) * max(c[j, j], 0.0))
        return float(c[i, j] / den) if den > 0 else math.nan

    def displacement(self, xyz_m):
        """Solved 3-D displacement at points.

        Parameters
        ----------
        xyz_m : (N, 3) array_like, m
            Points on the design surface, dish frame.

        Returns
        -------
        (N, 3) ndarray, m
        """
        pts = np.asarray(xyz_m, dtype=float)
        out = np.einsum("m,mnk->nk", self.coefficients, self.basis.displacements(pts))
        if self.kriged is not None:
            n = normals(pts[:, 0], pts[:, 1], self.basis.focal_length_m)
            out = out + self.kriged.mean(pts[:, :2])[:, None] * n
        return out

    def normal(self, xyz_m):
        """Solved normal displacement (focus side) at points.

        Parameters
        ----------
        xyz_m : (N, 3) array_like, m
            Points on the design surface, dish frame (e.g. the actuators).

        Returns
        -------
        (N,) ndarray, m
        """
        pts = np.asarray(xyz_m, dtype=float)
        out = self.coefficients @ self.basis.normal(pts)
        if self.kriged is not None:
            out = out + self.kriged.mean(pts[:, :2])
        return out

    def normal_sigma(self, xyz_m, *, remove=None):
        """1-sigma of :meth:`normal` from the coefficient covariance.

        Parameters
        ----------
        xyz_m : (N, 3) array_like, m
            Points on the design surface, dish frame (e.g. the actuators).
        remove : ModalBasis, optional
            Modes whose least-squares fit to the normal motion at these points is
            removed first (e.g. the best-fit paraboloid): the sigma is that of what
            is left, so their uncertainty (a rigid shift the cameras see poorly)
            does not count.

        Returns
        -------
        (N,) ndarray, m
            Within the model: without a motion prior, truncation error is not
            included; with one, the unmodelled motion it states is. Undetermined
            combinations contribute nothing.
        """
        pts = np.asarray(xyz_m, dtype=float)
        g = self.basis.normal(pts)
        rows = None
        if remove is not None:
            rows = remove.normal(pts, focal_length_m=self.basis.focal_length_m)
        if self.kriged is not None:
            var = self.kriged.variance(pts[:, :2], g, self.covariance, remove_rows=rows)
            return np.sqrt(var)
        if rows is not None:
            g = g - (g @ np.linalg.pinv(rows)) @ rows
        var = np.einsum("mn,mk,kn->n", g, self.covariance, g)
        return np.sqrt(np.clip(var, 0.0, None))

    def functional_covariance(self, xyz_m, weights):
        """Covariance of linear combinations of the solved normal motion at points.

        Parameters
        ----------
        xyz_m : (N, 3) array_like, m
            Points on the design surface, dish frame.
        weights : (R, N) array_like
            Each row a linear combination of :meth:`normal` at the points (e.g. the
            pseudo-inverse of the best-fit paraboloid's terms, whose rows give its
            coefficients: the pointing and the feed correction).

        Returns
        -------
        (R, R) ndarray
            From the stated sigmas and the motion prior (not rescaled by the
            chi-square); the diagonal for unit rows is :meth:`normal_sigma` squared.
        """
        pts = np.asarray(xyz_m, dtype=float)
        q = np.atleast_2d(np.asarray(weights, dtype=float))
        if pts.ndim != 2 or pts.shape[1] != 3 or q.shape[1] != len(pts):
            raise InputError(
                f"weights must have shape (R, {len(pts)}) for {len(pts)} points, got {q.shape}"
            )
        g = self.basis.normal(pts)
        if self.kriged is not None:
            return self.kriged.projected_covariance(pts[:, :2], g, self.covariance, q)
        gq = g @ q.T
        return gq.T @ self.covariance @ gq


def _cholesky(total):
    """Lower Cholesky factor of the offsets' total covariance, or a clear error."""
    try:
        return np.linalg.cholesky(total)
    except np.linalg.LinAlgError:
        raise InputError(
            "the offsets' covariance (noise plus motion prior) is not positive definite: "
            "the prior is too large against the offset sigmas for double precision"
        ) from None


def _weighted(readings, sigma_px):
    if not isinstance(readings, Readings):
        readings = Readings.from_rows(readings)
    k = len(readings)
    if sigma_px is not None:
        sig = _sigmas(sigma_px, k)
    elif readings.sigma_px is not None:
        sig = np.asarray(readings.sigma_px)
    else:
        raise InputError("offset sigmas are needed: give sigma_px or readings with sigma_px")
    return readings, sig


def _solve(a, b, w, rcond):
    """Weighted, column-scaled SVD solve; returns the pieces an ImageSolution needs."""
    aw = a * w[:, None]
    bw = b * w
    # Columns scaled to unit norm so that the rank cut compares modes in rad, m of
    # translation and m of RMS shape on one footing.
    scale = np.linalg.norm(aw, axis=0)
    scale[scale == 0.0] = 1.0
    u, s, vt = np.linalg.svd(aw / scale, full_matrices=False)
    if vt.shape[0] < vt.shape[1]:
        # Fewer rows than modes: the modes beyond the rows are undetermined too, and
        # the null space must hold them (zero singular values).
        vt = np.linalg.svd(aw / scale, full_matrices=True)[2]
        s = np.concatenate([s, np.zeros(vt.shape[0] - s.size)])
        u = np.hstack([u, np.zeros((u.shape[0], vt.shape[0] - u.shape[1]))])
    keep = s > rcond * s[0] if s.size and s[0] > 0 else np.zeros(s.shape, dtype=bool)
    inv = np.zeros_like(s)
    inv[keep] = 1.0 / s[keep]
    x = vt.T @ (inv * (u.T @ bw))
    coef = x / scale
    cov = (vt.T * inv**2) @ vt / np.outer(scale, scale)
    resid_w = bw - (aw / scale) @ x
    null = vt[~keep] / scale
    null = null / np.linalg.norm(null, axis=1, keepdims=True) if null.size else null
    weakest = vt[-1] / scale
    weakest = weakest / np.linalg.norm(weakest)
    cond = float(s[0] / s[-1]) if s[-1] > 0 else math.inf
    return coef, cov, float(resid_w @ resid_w), s, int(keep.sum()), cond, null, weakest


def solve_image_space(
    readings,
    basis,
    *,
    sigma_px=None,
    rcond=_DEFAULT_RCOND,
    prior_sigma=None,
    motion_prior=None,
    drift_covariance=None,
    method="auto",
    structure_prior=None,
    prior_scale=None,
):
    """Weighted least-squares modal coefficients from image offsets.

    Parameters
    ----------
    readings : Readings or sequence of tuple
        The readings, or rows ``(camera, xyz (3,), offset uv (2,), sigma uv (2,))``.
    basis : ModalBasis
        The modes (typically rigid + focal + load + Zernike modes).
    sigma_px : float or (K, 2) array_like, px, optional
        1-sigma of each offset component; overrides the readings' own.
    rcond : float
        Singular values of the weighted, column-scaled design matrix below ``rcond``
        times the largest count as undetermined.
    prior_sigma : dict, optional
        Mode name -> 1-sigma of a zero-mean prior on its coefficient (a pseudo-
        observation row). Combinations the cameras barely see (in-surface modes that
        cancel normal ones in every image) are then held near zero instead of
        taking huge values; modes without an entry are free.
    motion_prior : MotionPrior, optional
        Normal and in-surface motion beyond the basis as Gaussian random fields
        (:mod:`dishsurf.surface.random_motion`): their image-offset covariance joins
        the noise (a generalised least-squares solve), and the unmodelled normal
        motion is predicted from the residuals. None: the offsets' noise only.
    drift_covariance : dict, optional
        ``camera.id`` -> (4, 4) covariance of the camera's drift estimate; overrides
        the readings' own (:attr:`Readings.drift_covariance`). Each camera's drift
        error is then one error shared by its readings.
    method : {"auto", "dense", "reduced"}
        ``"dense"``: the exact generalised least squares over the (2K x 2K) offset
        covariance. ``"reduced"``: the mixed-model solve with the random fields in
        reduced bases and per-target terms eliminated
        (:mod:`dishsurf.surface.mixed_solve`; needs a motion prior). ``"auto"``:
        reduced from :data:`AUTO_REDUCED_FROM` offset components up when there is a
        motion prior, else dense.
    structure_prior : StructurePrior, optional
        The structure file's shape errors beyond the span of ``basis``
        (:func:`~dishsurf.surface.structure_prior.structure_prior`): further normal
        motion beside the motion prior's, of low rank (needs a motion prior).
    prior_scale : float or "reml", optional
        Factor on the priors' (motion and structure) offset covariance. ``"reml"``:
        estimated from the offsets by restricted maximum likelihood, the noise, drift
        and turbulence covariance held (:func:`~dishsurf.surface.prior_scale.
        fit_prior_scale`; one dense factorisation and eigendecomposition of the
        offsets' covariance more, 1.3 s at 1408 offset components): the sigmas then
        carry as much unmodelled motion as the offsets show, not as the prior says.
        None: the priors as given (1). Needs a motion prior.

    Returns
    -------
    ImageSolution
    """
    readings, sig = _weighted(readings, sigma_px)
    rc = float(rcond)
    if not (math.isfinite(rc) and 0.0 <= rc < 1.0):
        raise InputError(f"rcond must be within [0, 1), got {rcond!r}")
    if not isinstance(basis, ModalBasis):
        raise InputError(f"basis must be a ModalBasis, got {type(basis).__name__}")
    if motion_prior is not None:
        if not isinstance(motion_prior, MotionPrior):
            raise InputError(
                f"motion_prior must be a MotionPrior, got {type(motion_prior).__name__}"
            )
        if basis.focal_length_m is None:
            raise InputError("a motion prior needs a basis that knows its focal length")
    if structure_prior is not None and motion_prior is None:
        raise InputError("a structure prior rides on the motion prior: give a motion_prior too")
    method = _method(method, 2 * len(readings), motion_prior)
    if drift_covariance is None:
        drift_covariance = readings.drift_covariance
    factors = drift_factors(readings.cameras, drift_covariance)
    jac = reading_jacobians(readings.cameras, readings.xyz_m)
    a = _design(jac, readings.xyz_m, basis)
    b = np.asarray(readings.offset_px).reshape(-1)
    scale = 1.0
    if prior_scale is not None:
        scale = _prior_scale(
            prior_scale,
            readings,
            sig,
            factors,
            jac,
            a,
            b,
            basis,
            prior_sigma,
            motion_prior,
            structure_prior,
        )
        motion_prior, structure_prior = scaled_priors(motion_prior, structure_prior, scale)
    if method == "reduced":
        sol = _solve_reduced(
            readings, sig, jac, a, basis, prior_sigma, motion_prior, factors, rc, structure_prior
        )
        return replace(sol, prior_scale=scale)
    w = 1.0 / sig.reshape(-1)
    n_obs = b.size
    raw_a, raw_b, chol = a, b, None
    correlated = _correlated(readings, factors)
    if motion_prior is not None or correlated is not None:
        total = np.diag(sig.reshape(-1) ** 2)
        if correlated is not None:
            total += correlated
        if motion_prior is not None:
            gains = ReadingGains.from_jacobians(
                jac, readings.xyz_m, basis.focal_length_m, readings.target
            )
            total += gains.offset_covariance(motion_prior)
            if structure_prior is not None:
                z = structure_prior.offsets(gains)
                total += z @ z.T
        chol = _cholesky(total)
        # Whitened: the generalised problem becomes an ordinary one with unit weights.
        a = solve_triangular(chol, a, lower=True, check_finite=False)
        b = solve_triangular(chol, b, lower=True, check_finite=False)
        w = np.ones(n_obs)
    whitened_a = a
    if prior_sigma:
        idx = [basis.index(name) for name in prior_sigma]
        rows = np.zeros((len(idx), len(basis)))
        rows[np.arange(len(idx)), idx] = 1.0
        a = np.vstack([a, rows])
        b = np.concatenate([b, np.zeros(len(idx))])
        w = np.concatenate([w, 1.0 / np.asarray(list(prior_sigma.values()), dtype=float)])
    coef, cov, chi2, s, rank, cond, null, weakest = _solve(a, b, w, rc)
    resid = raw_b - raw_a @ coef
    kriged = None
    if chol is not None and motion_prior is not None:
        weights = solve_triangular(chol.T, solve_triangular(chol, resid, lower=True), lower=False)
        kriged = KrigedNormal(motion_prior, gains, chol, weights, whitened_a, structure_prior)
    return ImageSolution(
        basis=basis,
        coefficients=_readonly(coef),
        covariance=_readonly(cov),
        chi2=chi2,
        dof=int(n_obs - rank + (len(prior_sigma) if prior_sigma else 0)),
        singular_values=_readonly(s),
        rank=rank,
        condition_number=cond,
        null_space=_readonly(null.reshape(-1, len(basis))),
        weakest=_readonly(weakest),
        residuals_px=_readonly(resid.reshape(-1, 2)),
        kriged=kriged,
        method="dense",
        prior_scale=scale,
    )


def _prior_scale(
    choice, readings, sig, factors, jac, a, b, basis, prior_sigma, motion_prior, structure
):
    """The factor on the priors' covariance that ``prior_scale`` asks for."""
    if motion_prior is None:
        raise InputError("prior_scale scales the motion prior: give a motion_prior too")
    if isinstance(choice, str):
        if choice != "reml":
            raise InputError(f"prior_scale must be a positive number or 'reml', got {choice!r}")
    else:
        t = float(choice)
        if not (math.isfinite(t) and t > 0):
            raise InputError(f"prior_scale must be a positive number or 'reml', got {choice!r}")
        return t
    fixed = np.diag(sig.reshape(-1) ** 2)
    correlated = _correlated(readings, factors)
    if correlated is not None:
        fixed += correlated
    gains = ReadingGains.from_jacobians(jac, readings.xyz_m, basis.focal_length_m, readings.target)
    prior = gains.offset_covariance(motion_prior)
    if structure is not None:
        z = structure.offsets(gains)
        prior += z @ z.T
    precision = np.zeros(len(basis))
    for name, s in (prior_sigma or {}).items():
        precision[basis.index(name)] = 1.0 / float(s) ** 2
    return fit_prior_scale(a, b, fixed, prior, precision)


def _method(method, n_obs, motion_prior):
    """The solve path ``method`` asks for, with "auto" resolved."""
    if method not in _METHODS:
        raise InputError(f"method must be one of {', '.join(_METHODS)}, got {method!r}")
    if method == "auto":
        return "reduced" if motion_prior is not None and n_obs >= AUTO_REDUCED_FROM else "dense"
    if method == "reduced" and motion_prior is None:
        raise InputError("method='reduced' needs a motion prior (its fields are the reduction)")
    return method


def _solve_reduced(
    readings, sig, jac, a, basis, prior_sigma, motion_prior, factors, rcond, structure=None
):
    """:func:`solve_image_space` by the mixed model (:func:`~dishsurf.surface.mixed_solve.
    solve_mixed`)."""
    precision = np.zeros(len(basis))
    for name, s in (prior_sigma or {}).items():
        precision[basis.index(name)] = 1.0 / float(s) ** 2
    out = solve_mixed(
        jac, readings, sig, a, basis, precision, motion_prior, factors, rcond, structure=structure
    )
    resid = np.asarray(readings.offset_px).reshape(-1) - a @ out["coefficients"]
    return ImageSolution(
        basis=basis,
        coefficients=_readonly(out["coefficients"]),
        covariance=_readonly(out["covariance"]),
        chi2=out["chi2"],
        dof=out["dof"],
        singular_values=_readonly(out["singular_values"]),
        rank=out["rank"],
        condition_number=out["condition_number"],
        null_space=_readonly(np.asarray(out["null_space"]).reshape(-1, len(basis))),
        weakest=_readonly(out["weakest"]),
        residuals_px=_readonly(resid.reshape(-1, 2)),
        kriged=out["kriged"],
        method="reduced",
    )


@dataclass(frozen=True)
class OrderChoice:
    """Result of :func:`choose_zernike_order`.

    Attributes
    ----------
    order : int
        The Zernike order with the lowest cross-validation error.
    orders : tuple of int
        The orders tried.
    cv_rms : tuple of float
        Cross-validation error of each order: RMS over held-out offset components
        of residual / sigma (1 for a perfect model with the stated noise).
    n_modes : tuple of int
        Modes in the basis at each order.
    """

    order: int
    orders: tuple
    cv_rms: tuple
    n_modes: tuple


def choose_zernike_order(
    readings,
    tel,
    *,
    orders=range(2, 11),
    folds=5,
    rng,
    sigma_px=None,
    include_loads=True,
    loads=None,
    rcond=_DEFAULT_RCOND,
    motion_prior=None,
    prior_sigma=None,
):
    """Zernike order of the image-space basis chosen by K-fold cross-validation.

    The basis at order ``n`` is rigid + focal (+ load) modes + Zernike normal modes
    ``2 <= order <= n``. Targets (all readings of a target together, so that a
    target seen by two cameras does not vouch for itself) are dealt at random into
    ``folds`` folds; each fold is predicted from a fit to the others.

    Parameters
    ----------
    readings : Readings or sequence of tuple
        The readings.
    tel : Telescope
        Focal length, aperture radius and (for the load modes) the frame.
    orders : iterable of int
        Zernike orders to try (each >= 1).
    folds : int
        Number of folds, >= 2.
    rng : numpy.random.Generator or int
        Source of the fold assignment.
    sigma_px : float or (K, 2) array_like, px, optional
        Offset sigmas, as for :func:`solve_image_space`.
    include_loads : bool
        Whether load modes are in every basis.
    loads : ModalBasis, optional
        The load modes (e.g. a structure model's,
        :func:`~dishsurf.surface.modes.structure_modes`); default: the built-in
        synthetic gravity modes (:func:`~dishsurf.surface.modes.load_modes`).
    rcond : float
        Rank cut, as for :func:`solve_image_space` (plain fit only).
    motion_prior : MotionPrior, optional
        Cross-validate the generalised fit :func:`solve_image_space` makes with this
        prior: each held-out offset is predicted by the modes plus the kriged
        unmodelled motion (normal and in-surface) from the training offsets.
    prior_sigma : dict, optional
        Zero-mean priors on coefficients (mode name -> 1-sigma), as for
        :func:`solve_image_space`; names not in a basis are ignored.

    Returns
    -------
    OrderChoice
    """
    readings, sig = _weighted(readings, sigma_px)
    orders = tuple(int(o) for o in orders)
    if not orders or min(orders) < 1:
        raise InputError(f"orders must be a non-empty set of integers >= 1, got {orders}")
    if isinstance(folds, bool) or not isinstance(folds, int | np.integer) or folds < 2:
        raise InputError(f"folds must be an integer >= 2, got {folds!r}")
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(rng)
    f = tel.focal_length_m
    parts = [rigid_modes(focal_length_m=f), focal_mode(f)]
    if include_loads:
        parts.append(load_modes(tel) if loads is None else loads)
    fixed = combine(*parts)
    zern = zernike_normal_modes(tel.optics.diameter_m / 2.0, max(orders), focal_length_m=f)
    full = combine(fixed, zern)
    # One design matrix at the largest order; lower orders are leading column subsets
    # because the Zernike modes come ordered by n.
    jac = reading_jacobians(readings.cameras, readings.xyz_m)
    a = _design(jac, readings.xyz_m, full)
    b = np.asarray(readings.offset_px).reshape(-1)
    w = 1.0 / sig.reshape(-1)
    labels = np.unique(readings.target, return_inverse=True)[1].reshape(-1)
    n_targets = labels.max() + 1
    if n_targets < folds:
        raise InputError(f"cross-validation needs at least {folds} targets, got {n_targets}")
    fold_of_target = rng.permutation(np.arange(n_targets) % folds)
    fold = np.repeat(fold_of_target[labels], 2)  # both image axes of a reading together
    n_rad = [int(name[1:].split(",")[0]) for name in zern.names]
    columns = [
        np.r_[np.arange(len(fixed)), len(fixed) + np.flatnonzero(np.array(n_rad) <= order)]
        for order in orders
    ]
    precision = np.array(
        [
            0.0 if not prior_sigma or n not in prior_sigma else prior_sigma[n] ** -2.0
            for n in full.names
        ]
    )
    if motion_prior is None:
        sq = _cv_plain(a, b, w, fold, folds, columns, precision, rcond)
    else:
        gains = ReadingGains.from_jacobians(jac, readings.xyz_m, f, readings.target)
        sq = _cv_generalised(
            a,
            b,
            w,
            fold,
            folds,
            columns,
            precision,
            gains,
            motion_prior,
            readings.drift_offset_covariance(),
        )
    cv = [math.sqrt(v / b.size) for v in sq]
    best = orders[int(np.argmin(cv))]
    return OrderChoice(best, orders, tuple(cv), tuple(int(c.size) for c in columns))


def _prior_rows(precision):
    """Pseudo-observation rows of the zero-mean priors (weight 1), one per priored mode."""
    return np.diag(np.sqrt(precision))[precision > 0]


def _cv_plain(a, b, w, fold, folds, columns, precision, rcond):
    """Sum of squared weighted held-out residuals of the weighted fit, per basis."""
    out = []
    for cols in columns:
        sub = a[:, cols]
        rows = _prior_rows(precision[cols])
        sq = 0.0
        for k in range(folds):
            test = fold == k
            aa = np.vstack([sub[~test], rows])
            bb = np.concatenate([b[~test], np.zeros(len(rows))])
            ww = np.concatenate([w[~test], np.ones(len(rows))])
            coef = _solve(aa, bb, ww, rcond)[0]
            r = (b[test] - sub[test] @ coef) * w[test]
            sq += float(r @ r)
        out.append(sq)
    return out


def _cv_generalised(a, b, w, fold, folds, columns, precision, gains, prior, drift_cov=None):
    """As :func:`_cv_plain` for the generalised fit with a motion prior.

    A held-out offset is predicted by the modes plus the kriged prior motion and drift
    errors (their covariance with the training offsets), and its residual weighted by
    its noise.
    """
    prior_cov = gains.offset_covariance(prior)
    if drift_cov is not None:
        prior_cov = prior_cov + drift_cov
    noise = 1.0 / w**2
    sq = np.zeros(len(columns))
    for k in range(folds):
        test = fold == k
        tr = ~test
        chol = _cholesky(prior_cov[np.ix_(tr, tr)] + np.diag(noise[tr]))
        cross = prior_cov[np.ix_(test, tr)]
        lb = solve_triangular(chol, b[tr], lower=True, check_finite=False)
        for i, cols in enumerate(columns):
            la = solve_triangular(chol, a[np.ix_(tr, cols)], lower=True, check_finite=False)
            # The same rank-aware solve as the plain path, prior rows appended.
            rows = _prior_rows(precision[cols])
            coef = _solve(
                np.vstack([la, rows]),
                np.concatenate([lb, np.zeros(len(rows))]),
                np.ones(len(lb) + len(rows)),
                _DEFAULT_RCOND,
            )[0]
            resid = lb - la @ coef
            alpha = solve_triangular(chol.T, resid, lower=False, check_finite=False)
            r = (b[test] - a[np.ix_(test, cols)] @ coef - cross @ alpha) * w[test]
            sq[i] += float(r @ r)
    return list(sq)
