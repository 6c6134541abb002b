"""Motion the modes do not hold, as Gaussian random fields seen through the cameras.

No finite basis holds a real dish's deformation: a finite-element model's load cases
are off by tens of per cent, and a Zernike series stops at some order. What is left is
smooth on scales of a few panels and comes in two kinds the cameras see differently:

* **normal** motion left out of the basis, which a camera reads almost like normal
  motion of the basis; the data can then carry it (it is interpolated, "kriged");
* **in-surface** motion, which a hub camera cannot tell from normal motion at one
  target (both move the image along the same line). Left out of the model it is
  misread as normal motion; modelled as a random field it becomes correlated noise
  in the offsets, which the solve weights down and which widens the uncertainty
  where it cannot be told apart.

:class:`MotionPrior` states both fields by an RMS and a correlation length (a
Gaussian covariance, as :func:`dishsurf.simulate.deformation.random_smooth_field`
draws a truth). Their image-offset covariance is::

    C[(k,a), (l,b)] = s_n**2 c_n(k,l) g_n[k,a] g_n[l,b]
                    + s_t**2 / 2 c_t(k,l) (g_r[k,a] g_r[l,b] + g_p[k,a] g_p[l,b])

with ``g_n = J_k n_k``, ``g_r = J_k e_r``, ``g_p = J_k e_phi`` (a reading's image
motion per unit normal, radial and azimuthal in-surface motion at its target) and
``c(k,l) = exp(-|x_k - x_l|**2 / (2 L**2))`` over the aperture-plane distance. With
this covariance beside the offsets' noise, :func:`dishsurf.surface.image_solve.
solve_image_space` becomes a generalised least-squares solve (universal kriging, the
modes as the trend).

The RMS and lengths are a statement about the structure; they can also be estimated
from one epoch's offsets by restricted maximum likelihood (:func:`fit_motion_prior`).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_factor, cho_solve, solve_triangular
from scipy.optimize import minimize
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from dishsurf.errors import DishsurfWarning, InputError
from dishsurf.geometry.paraboloid import normals
from dishsurf.structure.fields import tangent_frame
from dishsurf.validate import positive_float

__all__ = [
    "COINCIDENT_TOLERANCE_M",
    "KrigedNormal",
    "MotionPrior",
    "ReadingGains",
    "fit_motion_prior",
]

# A point this close to a target (aperture plane) is the target's own point: its
# setting change is the target's, predicted from the target's offsets. Targets at
# actuators sit at the actuator's (x, y) to rounding; distinct points are centimetres
# apart at least.
COINCIDENT_TOLERANCE_M = 1e-3

# The structure's unmodelled motion scales with the dish; these are for a 110 m dish
# (order-of-magnitude choices, see MotionPrior.for_aperture).
_REFERENCE_RADIUS_M = 55.0


def _non_negative(value, name):
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} = {value!r}: expected a number >= 0") from None
    if not (math.isfinite(x) and x >= 0.0):
        raise InputError(f"{name} = {value!r}: expected a finite number >= 0")
    return x


@dataclass(frozen=True)
class MotionPrior:
    """Unmodelled normal and in-surface motion: RMS and correlation length of each.

    Parameters
    ----------
    normal_rms_m : float, m
        RMS of the normal motion beyond the basis (0: none).
    normal_length_m : float, m
        Its correlation length ``L`` (covariance ``exp(-d**2 / (2 L**2))``).
    inplane_rms_m : float, m
        RMS of the in-surface displacement magnitude (half of its mean square radial,
        half azimuthal; 0: none).
    inplane_length_m : float, m
        Its correlation length.
    setting_rms_m : float, m
        RMS of independent normal motion at each point (panel and actuator setting
        errors, steps, a gain off by a few per cent): shared with no neighbour, so
        not interpolated; it adds to the sigma everywhere except at a target (within
        :data:`COINCIDENT_TOLERANCE_M`), where the target's offsets estimate it and
        the solve predicts it.

    Examples
    --------
    >>> MotionPrior.for_aperture(55.0).normal_length_m
    12.0
    """

    normal_rms_m: float = 0.05e-3
    normal_length_m: float = 12.0
    inplane_rms_m: float = 0.1e-3
    inplane_length_m: float = 15.0
    setting_rms_m: float = 0.0

    def __post_init__(self):
        for name in ("normal_rms_m", "inplane_rms_m", "setting_rms_m"):
            object.__setattr__(self, name, _non_negative(getattr(self, name), name))
        for name in ("normal_length_m", "inplane_length_m"):
            object.__setattr__(self, name, positive_float(getattr(self, name), name))

    @classmethod
    def for_aperture(cls, radius_m):
        """The default prior scaled to a dish of this radius.

        For a 110 m dish: 0.05 mm RMS of normal motion beyond the modes over 12 m and
        0.1 mm of in-surface motion over 15 m, about a fifth of the random and
        in-surface parts of the gravity response in :mod:`dishsurf.structure.loads`
        (what a load model off by ~20 % leaves); no setting error (state it when
        the panels' setting errors are known: on simulated qtt epochs, 0.02 mm of
        it raised the error where there was none from 0.015 to 0.018 mm, and cut
        the aliasing of 0.1 mm of per-panel errors from 0.065 to 0.048 mm). Lengths
        and RMS scale with the radius. These are order-of-magnitude choices;
        :func:`fit_motion_prior` estimates the first four from an epoch.

        Parameters
        ----------
        radius_m : float, m
            Aperture radius.

        Returns
        -------
        MotionPrior
        """
        s = positive_float(radius_m, "radius_m") / _REFERENCE_RADIUS_M
        return cls(0.05e-3 * s, 12.0 * s, 0.1e-3 * s, 15.0 * s)

    def as_dict_mm(self):
        """The prior with RMS in mm and lengths in m (for reports)."""
        return {
            "normal_rms_mm": self.normal_rms_m * 1e3,
            "normal_length_m": self.normal_length_m,
            "inplane_rms_mm": self.inplane_rms_m * 1e3,
            "inplane_length_m": self.inplane_length_m,
            "setting_rms_mm": self.setting_rms_m * 1e3,
        }


@dataclass(frozen=True, eq=False)
class ReadingGains:
    """Image motion of each reading per unit normal, radial and azimuthal motion.

    Attributes
    ----------
    xy_m : (K, 2) ndarray
        Aperture-plane position of each reading's target.
    normal, radial, azimuthal : (2K,) ndarray, px/m
        ``J_k n_k``, ``J_k e_r``, ``J_k e_phi`` flattened as the offsets are
        (u then v of each reading).
    target : (K,) ndarray
        Target label of each reading: readings of one target share its setting
        error.
    """

    xy_m: np.ndarray
    normal: np.ndarray
    radial: np.ndarray
    azimuthal: np.ndarray
    target: np.ndarray

    @classmethod
    def from_jacobians(cls, jacobians, xyz_m, focal_length_m, target=None):
        """Gains from each reading's projection Jacobian ``(K, 2, 3)`` at its target.

        ``target`` labels the readings' targets; by default readings at exactly the
        same position share a label.
        """
        xyz = np.asarray(xyz_m, dtype=float)
        x, y = xyz[:, 0], xyz[:, 1]
        n = normals(x, y, focal_length_m)
        e_r, e_phi = tangent_frame(x, y, focal_length_m)
        if target is None:
            target = np.unique(xyz, axis=0, return_inverse=True)[1].reshape(-1)

        def gain(e):
            return np.einsum("kab,kb->ka", jacobians, e).reshape(-1)

        return cls(xyz[:, :2].copy(), gain(n), gain(e_r), gain(e_phi), np.asarray(target))

    def offset_covariance(self, prior):
        """Covariance of the readings' image offsets from the unmodelled motion, px^2.

        Parameters
        ----------
        prior : MotionPrior
            The unmodelled motion.

        Returns
        -------
        (2K, 2K) ndarray
        """
        d2 = _squared_distances(self.xy_m, self.xy_m)
        out = np.zeros((2 * len(self.xy_m),) * 2)
        if prior.normal_rms_m > 0:
            c = _expanded(np.exp(-d2 / (2 * prior.normal_length_m**2)))
            out += prior.normal_rms_m**2 * c * np.outer(self.normal, self.normal)
        if prior.inplane_rms_m > 0:
            c = _expanded(np.exp(-d2 / (2 * prior.inplane_length_m**2)))
            tang = np.outer(self.radial, self.radial) + np.outer(self.azimuthal, self.azimuthal)
            out += 0.5 * prior.inplane_rms_m**2 * c * tang
        if prior.setting_rms_m > 0:
            # Readings of one target (two cameras) share its setting error; by label,
            # not by distance (rounding makes a point's distance to itself > 0).
            same = _expanded((self.target[:, None] == self.target[None, :]).astype(float))
            out += prior.setting_rms_m**2 * same * np.outer(self.normal, self.normal)
        return out

    def normal_cross_covariance(self, prior, xy_m):
        """Covariance of the unmodelled normal motion at points with every offset.

        Parameters
        ----------
        prior : MotionPrior
            The unmodelled motion.
        xy_m : (N, 2) array_like, m
            Aperture-plane points.

        Returns
        -------
        (2K, N) ndarray, px m
            The normal field's, plus at a point within :data:`COINCIDENT_TOLERANCE_M`
            of a target the setting change it shares with that target's readings.
        """
        xy = np.asarray(xy_m, dtype=float)[:, :2]
        d2 = _squared_distances(self.xy_m, xy)
        c = prior.normal_rms_m**2 * np.exp(-d2 / (2 * prior.normal_length_m**2))
        if prior.setting_rms_m > 0:
            # A point at a target shares the target's setting change (all its readings).
            same = self._same_target(xy)
            c = c + prior.setting_rms_m**2 * same
        return np.repeat(c, 2, axis=0) * self.normal[:, None]

    def _same_target(self, xy):
        """(K, N) 1 where point n is at the target of reading k (within the tolerance)."""
        labels, inverse = np.unique(self.target, return_inverse=True)
        inverse = inverse.reshape(-1)
        centre = np.zeros((len(labels), 2))
        np.add.at(centre, inverse, self.xy_m)
        centre /= np.bincount(inverse, minlength=len(labels))[:, None]
        d, j = cKDTree(centre).query(xy, distance_upper_bound=COINCIDENT_TOLERANCE_M)
        out = np.zeros((len(self.xy_m), len(xy)))
        hit = np.flatnonzero(np.isfinite(d))
        if hit.size:
            out[:, hit] = inverse[:, None] == j[hit][None, :]
        return out


def _squared_distances(a, b):
    return cdist(a, b, "sqeuclidean")


def _expanded(c):
    """A (K, K) reading covariance repeated over both image axes, (2K, 2K)."""
    return np.repeat(np.repeat(c, 2, axis=0), 2, axis=1)


@dataclass(frozen=True, eq=False)
class KrigedNormal:
    """The unmodelled normal motion predicted from the offsets' residual (kriging).

    Built by :func:`dishsurf.surface.image_solve.solve_image_space`; its mean and
    variance go into :meth:`ImageSolution.normal` and :meth:`ImageSolution.normal_sigma`.

    Attributes
    ----------
    prior : MotionPrior
    gains : ReadingGains
    cholesky : (2K, 2K) ndarray
        Lower Cholesky factor of the offsets' total covariance (noise + prior).
    weights : (2K,) ndarray, 1/px
        Total covariance times the residual of the modal fit, solved: ``S^-1 r``.
    whitened_design : (2K, M) ndarray
        ``L^-1 A`` (for the trend's share of the variance).
    structure : StructurePrior or None
        The structure file's shape errors beyond the modes
        (:mod:`dishsurf.surface.structure_prior`), a low-rank normal field beside the
        prior's; its covariance is in ``cholesky``.
    """

    prior: MotionPrior
    gains: ReadingGains
    cholesky: np.ndarray
    weights: np.ndarray
    whitened_design: np.ndarray
    structure: object = None

    def _structure_features(self, xy):
        """The structure field's features at points, (N, R) m (R = 0 without one)."""
        if self.structure is None:
            return np.zeros((len(xy), 0))
        return self.structure.features(xy)

    def _structure_offsets(self):
        """``Z``: the structure field's offsets per unit coefficient, (2K, R) px."""
        if self.structure is None:
            return np.zeros((2 * len(self.gains.xy_m), 0))
        return self.structure.offsets(self.gains)

    def _cross(self, xy):
        """Covariance of the unmodelled normal motion at points with every offset."""
        c = self.gains.normal_cross_covariance(self.prior, xy)
        if self.structure is not None:
            c = c + self._structure_offsets() @ self._structure_features(xy).T
        return c

    def mean(self, xy_m):
        """Predicted unmodelled normal motion at points, (N,) m."""
        xy = np.asarray(xy_m, dtype=float)[:, :2]
        # c^T w with c = s^2 k(x, x_k) g_n: sum each reading's two axes first.
        per_reading = (self.gains.normal * self.weights).reshape(-1, 2).sum(axis=1)
        out = np.zeros(len(xy))
        if self.structure is not None:
            out += self._structure_features(xy) @ (self._structure_offsets().T @ self.weights)
        if self.prior.normal_rms_m > 0:
            d2 = _squared_distances(xy, self.gains.xy_m)
            k = np.exp(-d2 / (2 * self.prior.normal_length_m**2))
            out += self.prior.normal_rms_m**2 * (k @ per_reading)
        if self.prior.setting_rms_m > 0:
            # A point at a target: that target's setting change, from its readings.
            out += self.prior.setting_rms_m**2 * (per_reading @ self.gains._same_target(xy))
        return out

    def variance(self, xy_m, trend_rows, coefficient_covariance, *, remove_rows=None):
        """Posterior variance of the normal motion at points (trend + kriged part), m^2.

        Parameters
        ----------
        xy_m : (N, 2) array_like, m
            Aperture-plane points.
        trend_rows : (M, N) ndarray
            The modes' normal motion at the points.
        coefficient_covariance : (M, M) ndarray
            Of the modal coefficients.
        remove_rows : (R, N) ndarray, optional
            Normal motion of modes whose least-squares fit over these points is
            removed before the variance is taken (the best-fit paraboloid).

        Returns
        -------
        (N,) ndarray
            The diagonal of ``(I - P) S_f (I - P)``, with ``S_f`` the universal-
            kriging covariance ``s_n^2 K - c^T S^-1 c + u^T Cov u``, ``u = h -
            A^T S^-1 c``, and ``P`` the projection onto the removed modes (none
            by default).
        """
        xy = np.asarray(xy_m, dtype=float)[:, :2]
        c = self._cross(xy)
        lc = solve_triangular(self.cholesky, c, lower=True, check_finite=False)
        u = trend_rows - self.whitened_design.T @ lc
        cov_u = coefficient_covariance @ u
        var = self.prior.normal_rms_m**2 - np.sum(lc * lc, axis=0) + np.sum(u * cov_u, axis=0)
        var = var + np.sum(self._structure_features(xy) ** 2, axis=1)
        # Each point's own setting change (independent, covariance s^2 I): its prior
        # here; at a target the cross-covariance above holds it, and the kriging term
        # takes off what the target's offsets tell.
        setting = np.full(len(xy), self.prior.setting_rms_m**2)
        if remove_rows is not None:
            # diag((I - P) S (I - P)) = diag S - 2 diag(P S) + diag(P S P), with
            # P = B R and everything through the few rows R S.
            r = np.asarray(remove_rows, dtype=float)
            b = np.linalg.pinv(r)  # (N, R)
            rs = self._rows_times_kernel(r, xy) - (r @ lc.T) @ lc + (r @ u.T) @ cov_u
            var = var - 2.0 * np.sum(b.T * rs, axis=0) + np.einsum("nj,jk,nk->n", b, rs @ r.T, b)
            # For s^2 I the same algebra gives s^2 (1 - diag P).
            setting = setting * (1.0 - np.sum(b * r.T, axis=1))
        return np.clip(var + setting, 0.0, None)

    def projected_covariance(self, xy_m, trend_rows, coefficient_covariance, weights):
        """Covariance of linear combinations of the normal motion at points, m^2.

        Parameters
        ----------
        xy_m : (N, 2) array_like, m
            Aperture-plane points.
        trend_rows : (M, N) ndarray
            The modes' normal motion at the points.
        coefficient_covariance : (M, M) ndarray
            Of the modal coefficients.
        weights : (R, N) ndarray
            Each row a linear combination ``q @ normal`` (e.g. the least-squares
            coefficients of the best-fit paraboloid's terms over these points).

        Returns
        -------
        (R, R) ndarray
            ``Q S Q^T`` with ``S`` the posterior covariance of :meth:`variance`
            (trend and kriged part, each point's own setting change included).
        """
        xy = np.asarray(xy_m, dtype=float)[:, :2]
        q = np.asarray(weights, dtype=float)
        # Everything through the R combinations first: L^-1 (c q^T), not (L^-1 c) q^T.
        cq = self._cross(xy) @ q.T
        lcq = solve_triangular(self.cholesky, cq, lower=True, check_finite=False)
        uq = trend_rows @ q.T - self.whitened_design.T @ lcq
        out = self._kernel_quadratic(q, xy) - lcq.T @ lcq
        out += uq.T @ coefficient_covariance @ uq
        out += self.prior.setting_rms_m**2 * (q @ q.T)
        return 0.5 * (out + out.T)

    def _kernel_quadratic(self, rows, xy):
        """``rows @ (s_n^2 K(xy, xy)) @ rows^T``, (R, R).

        With the structure field's ``(rows psi)(rows psi)^T`` added. The prior's
        field is exact up to 2048 points; beyond, through the field's reduced basis
        (:func:`~dishsurf.surface.field_basis.field_basis`, the kernel to ~2e-6 of
        ``s_n^2``, what it misses kept per point): the best fit's terms over a qtt
        epoch's 7680 panel samples would take 59 million kernel values (~1 s) instead
        of 7680 times a few hundred.
        """
        rs = rows @ self._structure_features(xy)
        if len(xy) <= 2048:
            return self._rows_times_kernel(rows, xy, structure=False) @ rows.T + rs @ rs.T
        from dishsurf.surface.field_basis import field_basis

        basis = field_basis(self.prior.normal_length_m, float(np.hypot(*xy.T).max()))
        phi = basis.features(xy)
        rp = rows @ phi
        miss = basis.residual_variance(xy, phi)
        return self.prior.normal_rms_m**2 * (rp @ rp.T + (rows * miss) @ rows.T) + rs @ rs.T

    def _rows_times_kernel(self, rows, xy, chunk=2048, *, structure=True):
        """``rows @ (s_n^2 K(xy, xy) + psi psi^T)`` in column blocks (K is never held
        whole); the structure field's term only with ``structure``."""
        out = np.empty((rows.shape[0], len(xy)))
        two_l2 = 2 * self.prior.normal_length_m**2
        for start in range(0, len(xy), chunk):
            cols = slice(start, start + chunk)
            k = np.exp(-_squared_distances(xy, xy[cols]) / two_l2)
            out[:, cols] = self.prior.normal_rms_m**2 * (rows @ k)
        if structure and self.structure is not None:
            f = self._structure_features(xy)
            out += (rows @ f) @ f.T
        return out


def fit_motion_prior(
    design,
    offsets_px,
    sigma_px,
    gains,
    *,
    prior_rows=None,
    start,
    max_evaluations=300,
    extra_covariance=None,
):
    """Restricted maximum-likelihood estimate of a :class:`MotionPrior` from one epoch.

    The four parameters (log RMS and log length of each field; the setting error
    is held at ``start``'s) maximise the
    restricted likelihood of the offsets under the model ``b = A c + e``, ``e ~
    N(0, diag(sigma^2) + C(prior))``, with the modal coefficients ``c`` integrated out
    (which keeps the RMS from being underestimated by what the modes absorb).

    Parameters
    ----------
    design : (2K, M) ndarray
        The modal design matrix (px per coefficient).
    offsets_px, sigma_px : (2K,) ndarray
        Offsets and their noise sigmas.
    gains : ReadingGains
        Of the readings.
    prior_rows : (M,) ndarray, optional
        Inverse variances of the zero-mean priors on the coefficients (0: free).
    start : MotionPrior
        Starting point.
    max_evaluations : int
        Of the likelihood (Nelder-Mead).
    extra_covariance : (2K, 2K) ndarray, optional
        Further known covariance of the offsets, px^2 (e.g. the cameras' drift errors,
        :func:`~dishsurf.surface.drift_errors.drift_offset_covariance`), held fixed.

    Returns
    -------
    MotionPrior
    """
    b = np.asarray(offsets_px, dtype=float)
    noise = np.asarray(sigma_px, dtype=float) ** 2
    p = np.zeros(design.shape[1]) if prior_rows is None else np.asarray(prior_rows, float)
    # The setting error is held at the starting value (it trades with the noise), in
    # the same form as the solve's covariance (shared by a target's readings).
    fixed = np.diag(noise) + gains.offset_covariance(
        MotionPrior(0.0, start.normal_length_m, 0.0, start.inplane_length_m, start.setting_rms_m)
    )
    if extra_covariance is not None:
        # Known correlated errors (each camera's drift estimate, which the solve carries
        # as its own term): held, so that the fields are not widened to hold them too.
        fixed = fixed + np.asarray(extra_covariance, dtype=float)
    # Lengths are kept between half the targets' mean spacing and twice the aperture
    # radius: shorter fields are noise, longer ones are modes.
    extent = float(np.max(np.hypot(gains.xy_m[:, 0], gains.xy_m[:, 1])))
    spacing = extent * math.sqrt(math.pi / max(len(gains.xy_m), 1))
    length_bounds = (math.log(0.5 * spacing), math.log(2.0 * extent))
    rms_bounds = (math.log(1e-9), math.log(1e-2))
    bounds = [rms_bounds, length_bounds, rms_bounds, length_bounds]

    def nll(x):
        rn, ln, rt, lt = np.exp(x)
        s = fixed + gains.offset_covariance(MotionPrior(rn, ln, rt, lt))
        try:
            c = cho_factor(s, lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            return np.inf
        sa = cho_solve(c, design, check_finite=False)
        sb = cho_solve(c, b, check_finite=False)
        n = design.T @ sa + np.diag(p)
        try:
            cn = cho_factor(n, check_finite=False)
        except np.linalg.LinAlgError:
            return np.inf
        coef = cho_solve(cn, design.T @ sb, check_finite=False)
        quad = b @ sb - coef @ (design.T @ sb)
        logdet = 2 * np.sum(np.log(np.diag(c[0]))) + 2 * np.sum(np.log(np.diag(cn[0])))
        return 0.5 * (quad + logdet)

    start_values = [
        start.normal_rms_m,
        start.normal_length_m,
        start.inplane_rms_m,
        start.inplane_length_m,
    ]
    low, high = zip(*bounds, strict=True)
    x0 = np.clip(np.log(np.maximum(start_values, 1e-9)), low, high)
    res = minimize(
        nll,
        x0,
        method="Nelder-Mead",
        bounds=bounds,
        options={"maxfev": int(max_evaluations), "xatol": 0.03, "fatol": 0.1},
    )
    if not res.success:
        warnings.warn(
            f"the motion prior's likelihood fit stopped before converging ({res.message}); "
            "the estimate is the best point found",
            DishsurfWarning,
            stacklevel=2,
        )
    rn, ln, rt, lt = np.exp(res.x)
    return MotionPrior(float(rn), float(ln), float(rt), float(lt), start.setting_rms_m)
