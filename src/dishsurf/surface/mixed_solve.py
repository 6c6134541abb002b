"""The image-space solve as a mixed model: a few hundred global unknowns, local ones per target.

The dense generalised least-squares solve (:func:`dishsurf.surface.image_solve.
solve_image_space` with ``method="dense"``) factors the (2K x 2K) covariance of all
offsets: 2 GB and ~1e12 flops at 8192 readings. Here the same model is written with
its random parts as unknowns of their own::

    b = A c  +  Z_n a_n + Z_r a_r + Z_p a_p  +  D z  +  G_t l_t  +  e

* ``c``: the modal coefficients (free, or a zero-mean prior per mode);
* ``a_n, a_r, a_p``: the normal, radial and azimuthal in-surface fields in their
  reduced (Nystrom / Karhunen-Loeve) bases (:mod:`dishsurf.surface.field_basis`),
  ``N(0, I)``;
* ``z``: each camera's drift-estimate error, whitened (:mod:`dishsurf.surface.
  drift_errors`), ``N(0, I)``, and with turbulence its jitter shared between its
  sight lines, whitened (:func:`~dishsurf.surface.turbulence_errors.
  turbulence_design`), in one block per camera;
* ``l_t``: per target, its own normal term (the setting change, variance
  ``setting_rms**2``, plus what the normal field's reduced basis misses there) and
  in-surface terms (what the in-surface basis misses), seen only by that target's
  two to four offset components: eliminated analytically, target by target, into a
  block-diagonal ``W = N + G P G^T`` of 2 x 2 or 4 x 4 blocks;
* ``e``: the offsets' noise.

The whitened normal equations ``(X^T W^-1 X + Lambda) theta = X^T W^-1 b`` are
~1000 x 1000 whatever the number of targets; the random unknowns are eliminated
first by Cholesky, and the modes' Schur complement is solved with the same column-
scaled rank cut as the dense path. Predictions at any points go through the
posterior covariance of the unknowns, never a (2K x N) matrix.

Where a target has two views from different places, its offsets fix the in-surface
field coefficients near it (the explicit ``a_r, a_p``); elsewhere their prior
fills in. At a prediction point within :data:`~dishsurf.surface.random_motion.
COINCIDENT_TOLERANCE_M` of a target, the target's own normal term (its setting
change) is predicted from its offsets and added.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_factor, cho_solve, solve_triangular
from scipy.spatial import cKDTree

from dishsurf.errors import InputError
from dishsurf.geometry.paraboloid import normals
from dishsurf.structure.fields import tangent_frame
from dishsurf.surface.drift_errors import drift_design
from dishsurf.surface.field_basis import field_basis
from dishsurf.surface.random_motion import COINCIDENT_TOLERANCE_M, MotionPrior
from dishsurf.surface.turbulence_errors import turbulence_design

__all__ = ["MixedPosterior", "solve_mixed"]

# The normal equations square the design's condition number: the mode rank cut is at
# least 1e-7 in singular value (1e-14 in eigenvalue), above double-precision noise.
_MIN_RCOND = 1e-7


@dataclass(frozen=True, eq=False)
class MixedPosterior:
    """The normal motion beyond the modes, predicted from the mixed-model solve.

    Plays the part of :class:`~dishsurf.surface.random_motion.KrigedNormal` in an
    :class:`~dishsurf.surface.image_solve.ImageSolution` (``kriged``): the same
    :meth:`mean`, :meth:`variance` and :meth:`projected_covariance`.

    Attributes
    ----------
    prior : MotionPrior
    normal_basis : FieldBasis or None
        Reduced basis of the normal field (None without one).
    normal_coefficients : (R_n,) ndarray
        Posterior mean of its whitened coefficients.
    covariance : (P, P) ndarray
        Posterior covariance of the global unknowns, ordered drift, radial,
        azimuthal, modes, normal field: all of them when :attr:`local_rows` is set,
        else only the last ``M + R_n`` (what the normal motion away from targets
        depends on).
    n_unknowns : int
        Global unknowns of the solve (drift, fields, modes).
    n_modes : int
    target_xy_m : (T, 2) ndarray
        Aperture position of each target.
    local_mean : (T,) ndarray, m
        Posterior mean of each target's own normal term (zero without setting).
    local_rows : (T, P) ndarray or None
        Its dependence on the global unknowns (None without setting).
    local_variance : (T,) ndarray, m^2
        Its variance given the global unknowns.
    structure : StructurePrior or None
        The structure file's shape errors beyond the modes: its coefficients follow
        the normal field's in :attr:`normal_coefficients`.
    """

    prior: MotionPrior
    normal_basis: object
    normal_coefficients: np.ndarray
    covariance: np.ndarray
    n_unknowns: int
    n_modes: int
    target_xy_m: np.ndarray
    local_mean: np.ndarray
    local_rows: np.ndarray | None
    local_variance: np.ndarray
    structure: object = None

    def _normal_features(self, xy):
        if self.normal_basis is None:
            phi, res = np.zeros((len(xy), 0)), np.zeros(len(xy))
        else:
            phi = self.normal_basis.features(xy)
            res = self.normal_basis.residual_variance(xy, phi)
            s = self.prior.normal_rms_m
            phi, res = s * phi, s**2 * res
        if self.structure is not None:
            phi = np.hstack([phi, self.structure.features(xy)])
        return phi, res

    def _coincident(self, xy):
        """Indices of the points at a target and of that target."""
        if self.local_rows is None or not len(xy):
            return np.zeros(0, int), np.zeros(0, int)
        d, j = cKDTree(self.target_xy_m).query(xy, distance_upper_bound=COINCIDENT_TOLERANCE_M)
        hit = np.flatnonzero(np.isfinite(d))
        return hit, j[hit]

    def mean(self, xy_m):
        """Predicted normal motion beyond the modes at points, (N,) m."""
        xy = np.asarray(xy_m, dtype=float)[:, :2]
        phi, _ = self._normal_features(xy)
        out = phi @ self.normal_coefficients
        hit, tgt = self._coincident(xy)
        out[hit] += self.local_mean[tgt]
        return out

    def _features(self, xy, trend_rows):
        """The points' rows over the unknowns, in two parts, and their own variance.

        ``fq`` (N, q) over the trailing (modes, normal field) unknowns, for every
        point; ``extra`` (n_hit, P) over all unknowns, added for the points at a
        target (its own term's dependence on everything); ``indep`` (N,) the
        variance independent of the unknowns.
        """
        phi, res = self._normal_features(xy)
        fq = np.hstack([np.asarray(trend_rows, dtype=float).T, phi])
        indep = self.prior.setting_rms_m**2 + res
        hit, tgt = self._coincident(xy)
        extra = np.zeros((0, self.covariance.shape[0]))
        if hit.size:
            extra = self.local_rows[tgt]
            indep[hit] = self.local_variance[tgt]
        return fq, hit, extra, indep

    def _padded(self, fq):
        out = np.zeros((fq.shape[0], self.covariance.shape[0]))
        out[:, -fq.shape[1] :] = fq
        return out

    def _times(self, fq, hit, extra, right):
        """``F @ right`` for right (P, J), F the points' full rows."""
        out = fq @ right[-fq.shape[1] :]
        if hit.size:
            out[hit] += extra @ right
        return out

    def _left(self, w, fq, hit, extra):
        """``w @ F`` for w (R, N): (R, P)."""
        out = np.zeros((w.shape[0], self.covariance.shape[0]))
        out[:, -fq.shape[1] :] = w @ fq
        if hit.size:
            out += w[:, hit] @ extra
        return out

    def variance(self, xy_m, trend_rows, coefficient_covariance=None, *, remove_rows=None):
        """Posterior variance of the normal motion at points (modes + beyond), m^2.

        Parameters
        ----------
        xy_m : (N, 2) array_like, m
            Aperture-plane points.
        trend_rows : (M, N) ndarray
            The modes' normal motion at the points.
        coefficient_covariance : ignored
            The modes' covariance is the block of :attr:`covariance` (accepted for
            the interface of :class:`KrigedNormal`).
        remove_rows : (R, N) ndarray, optional
            Normal motion of modes whose least-squares fit over these points is
            removed before the variance is taken (the best-fit paraboloid).

        Returns
        -------
        (N,) ndarray
        """
        xy = np.asarray(xy_m, dtype=float)[:, :2]
        fq, hit, extra, indep = self._features(xy, trend_rows)
        q = fq.shape[1]
        sig = self.covariance
        var = np.sum((fq @ sig[-q:, -q:]) * fq, axis=1)
        if hit.size:
            full = extra + self._padded(fq[hit])
            var[hit] = np.sum((full @ sig) * full, axis=1)
        if remove_rows is not None:
            r = np.asarray(remove_rows, dtype=float)
            b = np.linalg.pinv(r)  # (N, R)
            m = self._left(r, fq, hit, extra)
            sm = sig @ m.T
            cross = self._times(fq, hit, extra, sm)
            var = var - 2.0 * np.sum(cross * b, axis=1) + np.sum((b @ (m @ sm)) * b, axis=1)
            # diag((I - P) D (I - P)) for the independent part D, P = B R.
            rd = (r * indep) @ r.T
            indep = indep * (1.0 - 2.0 * np.sum(b * r.T, axis=1)) + np.sum((b @ rd) * b, axis=1)
        return np.clip(var + indep, 0.0, None)

    def projected_covariance(self, xy_m, trend_rows, coefficient_covariance, weights):
        """Covariance of linear combinations of the normal motion at points, m^2.

        Parameters
        ----------
        xy_m : (N, 2) array_like, m
            Aperture-plane points.
        trend_rows : (M, N) ndarray
            The modes' normal motion at the points.
        coefficient_covariance : ignored
            As in :meth:`variance`.
        weights : (R, N) ndarray
            Each row a linear combination of the normal motion at the points.

        Returns
        -------
        (R, R) ndarray
        """
        xy = np.asarray(xy_m, dtype=float)[:, :2]
        w = np.asarray(weights, dtype=float)
        fq, hit, extra, indep = self._features(xy, trend_rows)
        qf = self._left(w, fq, hit, extra)
        out = qf @ self.covariance @ qf.T + (w * indep) @ w.T
        return 0.5 * (out + out.T)


def _target_groups(labels):
    """Targets grouped by their number of readings: (targets, reading indices (T_m, m))."""
    order = np.argsort(labels, kind="stable")
    counts = np.bincount(labels)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    for m in np.unique(counts):
        tg = np.flatnonzero(counts == m)
        yield tg, order[starts[tg][:, None] + np.arange(m)[None, :]]


def _fields(prior, target_xyz, basis, rtol, structure=None):
    """Each target's 3-D displacement per global unknown (T, 3, P_x), the normal field's
    basis, and the local terms' prior variances (normal, in-surface), (T,) each.

    Unknowns: radial field, azimuthal field, modes, normal field (the prior's, then
    the structure prior's).
    """
    xy = target_xyz[:, :2]
    f = basis.focal_length_m
    n = normals(xy[:, 0], xy[:, 1], f)
    e_r, e_p = tangent_frame(xy[:, 0], xy[:, 1], f)
    radius = float(np.max(np.hypot(xy[:, 0], xy[:, 1])))
    t = len(xy)
    v_n = np.full(t, prior.setting_rms_m**2)
    v_t = np.zeros(t)
    phi_n = phi_t = np.zeros((t, 0))
    n_basis = None
    if prior.normal_rms_m > 0:
        n_basis = field_basis(prior.normal_length_m, radius, rtol=rtol)
        phi = n_basis.features(xy)
        v_n = v_n + prior.normal_rms_m**2 * n_basis.residual_variance(xy, phi)
        phi_n = prior.normal_rms_m * phi
    if prior.inplane_rms_m > 0:
        t_basis = field_basis(prior.inplane_length_m, radius, rtol=rtol)
        phi = t_basis.features(xy)
        s = prior.inplane_rms_m / np.sqrt(2.0)
        v_t = s**2 * t_basis.residual_variance(xy, phi)
        phi_t = s * phi
    modes = np.transpose(basis.displacements(target_xyz), (1, 2, 0))  # (T, 3, M)
    parts = [
        e_r[:, :, None] * phi_t[:, None, :],
        e_p[:, :, None] * phi_t[:, None, :],
        modes,
        n[:, :, None] * phi_n[:, None, :],
    ]
    n_normal = phi_n.shape[1]
    if structure is not None:
        # The structure prior's field: its normal part is predicted with the normal
        # field's; its in-surface part (the modes' fit of it) only moves the images.
        fn, fr, fp = structure.frame_features(xy)
        parts.append(
            n[:, :, None] * fn[:, None, :]
            + e_r[:, :, None] * fr[:, None, :]
            + e_p[:, :, None] * fp[:, None, :]
        )
        n_normal += fn.shape[1]
    frame = np.stack([n, e_r, e_p], axis=2)  # (T, 3, 3), columns n, e_r, e_phi
    return np.concatenate(parts, axis=2), n_basis, n_normal, frame, v_n, v_t


def _targets(jac, sig2, b, labels, frame, v_n, v_t, drift):
    """Each target's offsets reduced to the information on its 3-D displacement.

    With the target's own terms (prior ``P`` in its normal / in-surface frame) and the
    noise in ``W_t = N + J P J^T``: ``Q_t = J^T W^-1 J`` (3 x 3; rank 3 where the target
    has parallax), ``y_t = J^T W^-1 b``, a square root ``S_t`` of ``Q_t``, and the
    drift terms' share. Yields per group of targets with the same number of readings.
    """
    blocks, column, _ = drift
    pvar = np.column_stack([v_n, v_t, v_t])
    for tg, idx in _target_groups(labels):
        t_m, m = idx.shape
        rows = (2 * idx[:, :, None] + np.arange(2)).reshape(t_m, 2 * m)
        jr = jac[idx].reshape(t_m, 2 * m, 3)
        p_xyz = np.einsum("tai,ti,tbi->tab", frame[tg], pvar[tg], frame[tg])
        w = np.einsum("tia,tab,tjb->tij", jr, p_xyz, jr)
        w[:, np.arange(2 * m), np.arange(2 * m)] += sig2[rows]
        try:
            chol = np.linalg.cholesky(w)
        except np.linalg.LinAlgError:
            raise InputError(
                "a target's offsets' covariance (noise plus its own terms) is not positive definite"
            ) from None
        w_inv = np.linalg.inv(w)
        mj = w_inv @ jr  # (T_m, 2m, 3)
        q = np.transpose(jr, (0, 2, 1)) @ mj
        wb = (w_inv @ b[rows][:, :, None])[:, :, 0]
        # Each reading's drift block on the diagonal: (T_m, 2m, nd m), nd = 4 or 7.
        nd = blocks.shape[2]
        d_full = np.zeros((t_m, m, 2, m, nd))
        d_full[:, np.arange(m), :, np.arange(m), :] = np.transpose(blocks[idx], (1, 0, 2, 3))
        d_full = np.transpose(d_full.reshape(t_m, 2 * m, nd * m), (0, 2, 1))  # D^T
        if m == 1:
            root = np.linalg.solve(chol, jr)  # L^-1 J, (T_m, 2, 3)
        else:
            lam, vec = np.linalg.eigh(q)
            root = np.sqrt(np.clip(lam, 0.0, None))[:, :, None] * np.transpose(vec, (0, 2, 1))
        yield {
            "targets": tg,
            "readings": idx,
            "q": q,
            "y": np.einsum("tia,ti->ta", mj, b[rows]),
            "bwb": float(np.einsum("ti,ti->", b[rows], wb)),
            "root": root,
            # Drift: per reading D_k^T (W^-1 J)_k (nd x 3), D_k^T (W^-1 b)_k, and the pairs'
            # D_i^T (W^-1)_ij D_j.
            "dmj": (d_full @ mj).reshape(t_m, m, nd, 3),
            "dwb": (d_full @ wb[:, :, None]).reshape(t_m, m, nd),
            "dwd": np.transpose(
                (d_full @ w_inv @ np.transpose(d_full, (0, 2, 1))).reshape(t_m, m, nd, m, nd),
                (0, 1, 3, 2, 4),
            ),
            "column": column[idx],
        }


def _with_turbulence(drift, readings, sig2):
    """The drift's design with each camera's jitter factor beside it, and the offsets'
    own variances less the part the factor carries.

    The jitter's unknowns (:func:`~dishsurf.surface.turbulence_errors.
    turbulence_design`) join their camera's drift unknowns as further ``N(0, I)``
    columns of one block per camera, so that every step of the drift's elimination
    carries them too.
    """
    blocks, column, _ = drift
    t_blocks, t_column, _, t_var = turbulence_design(
        readings.cameras, readings.xyz_m, readings.turbulence
    )
    own = sig2 - np.repeat(t_var, 2)
    if np.any(own <= 1e-12 * sig2):
        raise InputError(
            "the turbulence sigma must be part of the offsets' sigmas (each at least "
            f"{readings.turbulence[0]:.3g} px), got smaller ones"
        )
    width = blocks.shape[2] + t_blocks.shape[2]
    # One block per (drift camera, jitter camera) pair: the same camera in both.
    keys = list(zip(column.tolist(), t_column.tolist(), strict=True))
    start = {key: width * i for i, key in enumerate(dict.fromkeys(keys))}
    merged = np.concatenate([blocks, t_blocks], axis=2)
    return (merged, np.array([start[key] for key in keys]), width * len(start)), own


def _scatter_drift(h, g, groups, f_t, labels, n_drift):
    """Add the drift unknowns' terms to the normal matrix ``h`` and right side ``g``."""
    k = labels.size
    nd = groups[0]["dwb"].shape[2] if groups else 4  # drift unknowns per camera
    dmj, dwb, column = np.zeros((k, nd, 3)), np.zeros((k, nd)), np.full(k, -1)
    block = np.arange(nd)
    for gr in groups:
        idx, col = gr["readings"], gr["column"]
        dmj[idx], dwb[idx], column[idx] = gr["dmj"], gr["dwb"], col
        # Pairs of readings of one target: D_i^T (W^-1)_ij D_j.
        m = col.shape[1]
        for i in range(m):
            for j in range(m):
                both = (col[:, i] >= 0) & (col[:, j] >= 0)
                ci = col[both, i][:, None, None] + block[None, :, None]
                cj = col[both, j][:, None, None] + block[None, None, :]
                np.add.at(h, (ci, cj), gr["dwd"][both, i, j])
    p_x = f_t.shape[2]
    for c0 in np.unique(column[column >= 0]):
        rows = np.flatnonzero(column == c0)
        cols = c0 + block
        g[cols] += dwb[rows].sum(axis=0)
        # D^T W^-1 J F over the camera's readings: the drift against fields and modes.
        left = np.transpose(dmj[rows], (1, 0, 2)).reshape(nd, -1)
        h[cols, n_drift:] += left @ f_t[labels[rows]].reshape(-1, p_x)


def _mode_solve(s_m, g_m, rcond):
    """Column-scaled, rank-cut solve of the modes' normal matrix (the dense path's SVD)."""
    scale = np.sqrt(np.clip(np.diag(s_m), 0.0, None))
    scale[scale == 0.0] = 1.0
    lam, vec = np.linalg.eigh(s_m / np.outer(scale, scale))
    order = np.argsort(lam)[::-1]
    lam, vec = np.clip(lam[order], 0.0, None), vec[:, order]
    s = np.sqrt(lam)
    cut = max(rcond, _MIN_RCOND)
    keep = s > cut * s[0] if s.size and s[0] > 0 else np.zeros(s.shape, dtype=bool)
    inv = np.zeros_like(s)
    inv[keep] = 1.0 / lam[keep]
    cov = (vec * inv) @ vec.T / np.outer(scale, scale)
    vt = vec.T
    null = vt[~keep] / scale
    null = null / np.linalg.norm(null, axis=1, keepdims=True) if null.size else null
    weakest = vt[-1] / scale
    weakest = weakest / np.linalg.norm(weakest)
    cond = float(s[0] / s[-1]) if s[-1] > 0 else np.inf
    return cov @ g_m, cov, s, int(keep.sum()), cond, null, weakest


def solve_mixed(
    jac,
    readings,
    sig,
    design,
    basis,
    precision,
    prior,
    factors,
    rcond,
    *,
    rtol=1e-6,
    structure=None,
):
    """The mixed-model image-space solve (see the module docstring).

    Parameters
    ----------
    jac : (K, 2, 3) ndarray
        Projection Jacobians of the readings.
    readings : Readings
        Cameras, targets, offsets and target labels.
    sig : (K, 2) ndarray, px
        Offset sigmas.
    design : (2K, M) ndarray
        Modal design matrix.
    basis : ModalBasis
        The modes (with a focal length).
    precision : (M,) ndarray
        Inverse variance of each mode's zero-mean prior (0: free).
    prior : MotionPrior
        The random fields and the setting change.
    factors : dict
        Drift-covariance square roots by camera id
        (:func:`~dishsurf.surface.drift_errors.drift_factors`).
    rcond : float
        Rank cut of the modes (at least 1e-7 here).
    rtol : float
        Eigenvalue cut of the field bases.
    structure : StructurePrior, optional
        Further normal-field unknowns: the structure file's shape errors beyond the
        modes (:mod:`dishsurf.surface.structure_prior`).

    Returns
    -------
    dict
        The pieces of an :class:`~dishsurf.surface.image_solve.ImageSolution`.
    """
    labels = np.unique(readings.target, return_inverse=True)[1].reshape(-1)
    n_t = int(labels.max()) + 1
    target_xyz = np.zeros((n_t, 3))
    np.add.at(target_xyz, labels, readings.xyz_m)
    target_xyz /= np.bincount(labels, minlength=n_t)[:, None]
    f_t, n_basis, n_normal, frame, v_n, v_t = _fields(prior, target_xyz, basis, rtol, structure)
    sig2 = sig.reshape(-1) ** 2
    b = np.asarray(readings.offset_px).reshape(-1)
    m = design.shape[1]
    drift = drift_design(readings.cameras, readings.xyz_m, factors)
    if readings.turbulence is not None and readings.turbulence[0] > 0:
        drift, sig2 = _with_turbulence(drift, readings, sig2)
    n_drift = drift[2]
    p_x = f_t.shape[2]
    p = n_drift + p_x
    h = np.zeros((p, p))
    g = np.zeros(p)
    groups = list(_targets(jac, sig2, b, labels, frame, v_n, v_t, drift))
    # The fields' and modes' information: sum over targets of F_t^T Q_t F_t, through
    # the roots S_t (S_t^T S_t = Q_t), 2 or 3 rows per target.
    rows = np.concatenate([(gr["root"] @ f_t[gr["targets"]]).reshape(-1, p_x) for gr in groups])
    h[n_drift:, n_drift:] = rows.T @ rows
    bwb = 0.0
    for gr in groups:
        g[n_drift:] += gr["y"].reshape(-1) @ f_t[gr["targets"]].reshape(-1, p_x)
        bwb += gr["bwb"]
    if n_drift:
        _scatter_drift(h, g, groups, f_t, labels, n_drift)
        h[n_drift:, :n_drift] = h[:n_drift, n_drift:].T
    n_r = (p_x - m - n_normal) // 2
    modes = np.arange(n_drift + 2 * n_r, n_drift + 2 * n_r + m)
    rand = np.setdiff1d(np.arange(p), modes)
    prec = np.ones(p)
    prec[modes] = precision
    h[np.arange(p), np.arange(p)] += prec
    cho = cho_factor(h[np.ix_(rand, rand)], lower=True, check_finite=False)
    e = cho_solve(cho, h[np.ix_(rand, modes)], check_finite=False)
    s_m = h[np.ix_(modes, modes)] - h[np.ix_(modes, rand)] @ e
    coef, cov_m, s, rank, cond, null, weakest = _mode_solve(
        0.5 * (s_m + s_m.T), g[modes] - e.T @ g[rand], rcond
    )
    u = cho_solve(cho, g[rand] - h[np.ix_(rand, modes)] @ coef, check_finite=False)
    theta = np.empty(p)
    theta[modes], theta[rand] = coef, u
    cov = _posterior_covariance(cho, e, cov_m, modes, rand, n_normal, prior.setting_rms_m > 0)
    # Generalised chi-square: |W^-1/2 (b - X theta)|^2 plus the priors' terms.
    chi2 = float(bwb - 2.0 * theta @ g + theta @ h @ theta)
    local = _local(groups, f_t, theta, frame, v_n, n_drift, prior.setting_rms_m > 0)
    posterior = MixedPosterior(
        prior=prior,
        normal_basis=n_basis,
        normal_coefficients=theta[p - n_normal :],
        covariance=cov,
        n_unknowns=p,
        n_modes=m,
        target_xy_m=target_xyz[:, :2],
        local_mean=local[0],
        local_rows=local[1],
        local_variance=local[2],
        structure=structure,
    )
    return {
        "coefficients": coef,
        "covariance": cov_m,
        "chi2": chi2,
        "dof": int(b.size - rank + np.count_nonzero(precision)),
        "singular_values": s,
        "rank": rank,
        "condition_number": cond,
        "null_space": null,
        "weakest": weakest,
        "kriged": posterior,
    }


def _posterior_covariance(cho, e, cov_m, modes, rand, n_normal, full):
    """Posterior covariance of the unknowns: all of them when the targets' own terms are
    predicted (they depend on every unknown), else only the trailing modes and normal
    field, which is all a point away from targets depends on.

    With ``H_RR = L L^T`` (random unknowns, the normal field last) the trailing block of
    ``H_RR^-1`` is ``L_nn^-T L_nn^-1``: no full inverse is needed for it.
    """
    ec = e @ cov_m
    if full:
        p = modes.size + rand.size
        cov = np.empty((p, p))
        h_inv = cho_solve(cho, np.eye(rand.size), check_finite=False)
        cov[np.ix_(rand, rand)] = h_inv + ec @ e.T
        cov[np.ix_(rand, modes)] = -ec
        cov[np.ix_(modes, rand)] = -ec.T
        cov[np.ix_(modes, modes)] = cov_m
        return cov
    m = modes.size
    cov = np.empty((m + n_normal, m + n_normal))
    cov[:m, :m] = cov_m
    if n_normal:
        l_nn = np.tril(cho[0][-n_normal:, -n_normal:])
        l_inv = solve_triangular(l_nn, np.eye(n_normal), lower=True, check_finite=False)
        e_n, ec_n = e[-n_normal:], ec[-n_normal:]
        cov[m:, m:] = l_inv.T @ l_inv + ec_n @ e_n.T
        cov[m:, :m] = -ec_n
        cov[:m, m:] = -ec_n.T
    return cov


def _local(groups, f_t, theta, frame, v_n, n_drift, predicted):
    """Each target's own normal term: posterior mean, rows over the unknowns, variance.

    Given the global unknowns it is ``v_n n^T (y - Q F theta - sum_k (W^-1 J)_k^T D_k
    z)``, variance ``v_n - v_n**2 n^T Q n``; without a setting change it is the normal
    field's ~1e-6 residual, and not predicted (None rows).
    """
    n_t = len(v_n)
    if not predicted:
        return np.zeros(n_t), None, v_n
    p = theta.size
    mean = np.zeros(n_t)
    rows = np.zeros((n_t, p))
    var = v_n.copy()
    n = frame[:, :, 0]
    for gr in groups:
        tg = gr["targets"]
        qn = np.einsum("tab,tb->ta", gr["q"], n[tg])  # Q n (Q symmetric)
        r = np.zeros((tg.size, p))
        r[:, n_drift:] = -np.einsum("ta,tap->tp", qn, f_t[tg])
        mean[tg] = np.einsum("ta,ta->t", n[tg], gr["y"])
        if n_drift:
            col = gr["column"]
            # n^T (W^-1 J)_k^T D_k = (D_k^T (W^-1 J)_k n)^T, per reading.
            dn = np.einsum("tmij,tj->tmi", gr["dmj"], n[tg])
            for i in range(col.shape[1]):
                ok = col[:, i] >= 0
                ci = col[ok, i][:, None] + np.arange(gr["dmj"].shape[2])
                np.add.at(r, (np.flatnonzero(ok)[:, None], ci), -dn[ok, i])
        mean[tg] += r @ theta
        var[tg] = v_n[tg] - v_n[tg] ** 2 * np.einsum("ta,ta->t", n[tg], qn)
        mean[tg] *= v_n[tg]
        rows[tg] = v_n[tg][:, None] * r
    return mean, rows, np.clip(var, 0.0, None)
