"""Scanner stations registered into one frame by common targets.

A laser scanner measures from several stations (the feed arm, masts at the rim, the
ground), each cloud in its own frame. Targets (spheres, checkerboards) seen from two or
more stations tie the frames: each station's target centres, fitted from its own scan,
are a set of labelled points with a stated uncertainty. The first station's frame is the
common frame (the datum); every other station gets a rigid transform into it::

    X_common = R_k X_k + t_k

Route: a start by weighted Kabsch (:meth:`scipy.spatial.transform.Rotation.align_vectors`)
station by station, each against the targets already placed, then one least-squares
adjustment of all transforms and all tie-target positions together (a network: targets
seen by stations 2 and 3 but not by 1 still tie 2 to 3). Residuals are normalised by
the stated target sigmas, so the chi-square says whether those sigmas hold.

Blunders (a target moved between scans, a wrong label) are found by data snooping: the
observation with the largest normalised residual is dropped while its chi-square (3
degrees of freedom) exceeds the Bonferroni limit at p = 0.001 over all observations,
and the adjustment is repeated. A target seen from only two stations shares its error
equally between them: it is named, with both stations, as ``ambiguous``.

Messages number the stations from 1, as the command line does; indices in the results
(``Registration.transform``, ``blunders``) count from 0.

Rigid, not a similarity: a scanner's range scale error is a property of the instrument
(a few ppm), identical at every station of one instrument, and so leaves the stations
consistent with each other; it scales the focal length the fit finds, which the fit
reports.

Examples
--------
>>> rng = np.random.default_rng(0)
>>> X = rng.uniform(-40, 40, (6, 3))
>>> R = Rotation.from_rotvec([0.0, 0.0, 0.3]).as_matrix()
>>> ids = [f"T{i}" for i in range(6)]
>>> reg = register_stations([
...     StationTargets(ids, X, np.full(6, 1e-3)),
...     StationTargets(ids, (X - [1.0, 2.0, 0.0]) @ R, np.full(6, 1e-3)),
... ])
>>> bool(np.allclose(reg.transform(1, (X - [1.0, 2.0, 0.0]) @ R), X))
True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from dishsurf.errors import InputError

__all__ = ["MIN_COMMON_TARGETS", "Registration", "StationTargets", "register_stations"]

# Three targets not on one line fix a rigid transform; a fourth gives a residual to check.
MIN_COMMON_TARGETS = 3
# Blunder test: an observation's chi-square (3 dof) against this tail, Bonferroni over
# all observations.
_BLUNDER_P = 1e-3
# Targets spread less than this many sigmas off their best line leave the roll about
# that line undetermined.
_LINE_SIGMAS = 10.0


@dataclass(frozen=True)
class StationTargets:
    """One station's target centres in its own frame.

    Attributes
    ----------
    ids : sequence of str
        Target labels, shared between stations.
    xyz_m : (N, 3) ndarray
        Centres in the station's frame, m.
    sigma_m : (N,) ndarray
        Isotropic 1-sigma of each centre, m.
    """

    ids: tuple
    xyz_m: np.ndarray
    sigma_m: np.ndarray


@dataclass(frozen=True)
class Registration:
    """Rigid transforms of every station into the first station's frame.

    Attributes
    ----------
    rotations : (K, 3, 3) ndarray
        ``R_k``: station k's axes in the common frame (identity for station 0).
    translations_m : (K, 3) ndarray
        ``t_k``, m.
    covariances : (K, 6, 6) ndarray
        Covariance of (small rotation vector in rad, translation in m) of each
        transform, from the stated target sigmas (not scaled by the chi-square).
    target_ids : tuple of str
        Tie targets (seen by two or more stations, blunders removed).
    target_xyz_m : (J, 3) ndarray
        Their adjusted positions in the common frame, m.
    residuals : list of dict
        Per kept observation: station, id, residual vector in m and normalised norm.
    chi_square : float
    dof : int
    blunders : tuple of dict
        Dropped observations: station, id, normalised residual, and ``ambiguous``
        when the target had only two observations.
    parameter_covariance : (6 (K - 1), 6 (K - 1)) ndarray
        The joint covariance of every station's (rotation vector, translation) but
        the first, in station order (the blocks of ``covariances`` and the
        correlations between stations, which share targets).
    """

    rotations: np.ndarray
    translations_m: np.ndarray
    covariances: np.ndarray
    target_ids: tuple
    target_xyz_m: np.ndarray
    residuals: list
    chi_square: float
    dof: int
    blunders: tuple
    parameter_covariance: np.ndarray

    def perturbed(self, delta):
        """The registration moved by small parameter changes (for error propagation).

        Parameters
        ----------
        delta : (6 (K - 1),) array_like
            Per station but the first: a rotation vector (rad, applied on the left,
            in the common frame) and a translation (m).

        Returns
        -------
        list of (R, t)
            Each station's transform.
        """
        d = np.concatenate([np.zeros(6), np.asarray(delta, float)]).reshape(-1, 6)
        return [
            (Rotation.from_rotvec(dk[:3]).as_matrix() @ R, t + dk[3:])
            for R, t, dk in zip(self.rotations, self.translations_m, d, strict=True)
        ]

    def transform(self, station, points_m):
        """Points of a station's frame in the common frame.

        Parameters
        ----------
        station : int
            Station index (0 is the common frame).
        points_m : (N, 3) array_like
            Points in that station's frame, m.

        Returns
        -------
        (N, 3) ndarray
        """
        return (
            np.asarray(points_m, float) @ self.rotations[station].T + self.translations_m[station]
        )

    def chi_square_range(self, level=0.99):
        """The central interval of chi-square that the residual should fall in."""
        lo, hi = chi2.ppf([(1 - level) / 2, (1 + level) / 2], self.dof)
        return float(lo), float(hi)

    def summary(self):
        """A JSON-ready report (mm, arcsec, counts)."""
        per_station = []
        for k in range(len(self.rotations)):
            res = [r for r in self.residuals if r["station"] == k]
            rms = np.sqrt(np.mean([np.sum(r["residual_m"] ** 2) for r in res])) if res else 0.0
            sig = np.sqrt(np.clip(np.diag(self.covariances[k]), 0, None))
            per_station.append(
                {
                    "station": k,
                    "n_targets": len(res),
                    "rms_residual_mm": float(rms * 1e3),
                    "rotation_vector_deg": Rotation.from_matrix(self.rotations[k])
                    .as_rotvec(degrees=True)
                    .tolist(),
                    "translation_m": self.translations_m[k].tolist(),
                    "rotation_sigma_arcsec": (np.degrees(sig[:3]) * 3600).tolist(),
                    "translation_sigma_mm": (sig[3:] * 1e3).tolist(),
                }
            )
        lo, hi = self.chi_square_range()
        return {
            "method": "common targets: Kabsch start, joint least-squares adjustment",
            "n_tie_targets": len(self.target_ids),
            "chi_square": self.chi_square,
            "dof": self.dof,
            "chi_square_99pct_range": [lo, hi],
            "stations": per_station,
            "blunders": [
                {k: (float(v) if k == "normalised_residual" else v) for k, v in b.items()}
                for b in self.blunders
            ],
        }


def _check(stations):
    if len(stations) < 2:
        raise InputError(f"registration needs at least two stations, got {len(stations)}")
    for k, s in enumerate(stations):
        xyz = np.asarray(s.xyz_m, float)
        sigma = np.asarray(s.sigma_m, float)
        if xyz.ndim != 2 or xyz.shape[1] != 3 or not (len(xyz) == len(s.ids) == sigma.size):
            raise InputError(f"station {k + 1}: expected one (x, y, z) and one sigma per target id")
        if len(set(s.ids)) != len(s.ids):
            raise InputError(f"station {k + 1}: a target id appears twice; expected each once")
        if not (np.isfinite(xyz).all() and (sigma > 0).all()):
            raise InputError(f"station {k + 1}: target coordinates must be finite and sigmas > 0")


def _spread_ok(points, sigma):
    """Whether points fix a rotation: not all within a few sigmas of one line."""
    c = points - points.mean(axis=0)
    s = np.linalg.svd(c, compute_uv=False)
    return len(points) >= MIN_COMMON_TARGETS and s[1] / np.sqrt(len(points)) > _LINE_SIGMAS * sigma


def _kabsch(a, b, w):
    """R, t with a ~ R b + t (weighted)."""
    ca, cb = np.average(a, 0, w), np.average(b, 0, w)
    rot, _ = Rotation.align_vectors(a - ca, b - cb, weights=w)
    R = rot.as_matrix()
    return R, ca - R @ cb


def _start(stations):
    """Kabsch transforms, each station against the targets placed so far."""
    K = len(stations)
    R = [np.eye(3)] + [None] * (K - 1)
    t = [np.zeros(3)] + [None] * (K - 1)
    placed = dict(zip(stations[0].ids, np.asarray(stations[0].xyz_m, float), strict=True))
    while any(r is None for r in R):
        best = None
        for k in (k for k in range(K) if R[k] is None):
            s = stations[k]
            rows = [i for i, q in enumerate(s.ids) if q in placed]
            if best is None or len(rows) > len(best[1]):
                best = (k, rows)
        k, rows = best
        s = stations[k]
        xyz, sig = np.asarray(s.xyz_m, float), np.asarray(s.sigma_m, float)
        if not rows or not _spread_ok(xyz[rows], float(np.max(sig[rows]))):
            raise InputError(
                f"station {k + 1} shares {len(rows)} target(s) with the stations registered "
                f"before it; expected at least {MIN_COMMON_TARGETS} not on one line"
            )
        a = np.array([placed[s.ids[i]] for i in rows])
        R[k], t[k] = _kabsch(a, xyz[rows], 1.0 / sig[rows] ** 2)
        for i, q in enumerate(s.ids):
            placed.setdefault(q, R[k] @ xyz[i] + t[k])
    return np.array(R), np.array(t)


def _observations(stations, dropped):
    """Tie observations: (station, id, xyz, sigma) of targets seen twice or more."""
    obs = [
        (k, q, np.asarray(s.xyz_m[i], float), float(s.sigma_m[i]))
        for k, s in enumerate(stations)
        for i, q in enumerate(s.ids)
        if (k, q) not in dropped
    ]
    count = {}
    for _, q, _, _ in obs:
        count[q] = count.get(q, 0) + 1
    return [o for o in obs if count[o[1]] >= 2], count


def _adjust(stations, R0, t0, obs):
    """Joint least squares of station transforms and tie-target positions."""
    K = len(stations)
    ids = sorted({o[1] for o in obs})
    col = {q: j for j, q in enumerate(ids)}
    st = np.array([o[0] for o in obs])
    tj = np.array([col[o[1]] for o in obs])
    x = np.array([o[2] for o in obs])
    w = 1.0 / np.array([o[3] for o in obs])
    X0 = np.zeros((len(ids), 3))
    n = np.zeros(len(ids))
    for o in obs:
        X0[col[o[1]]] += R0[o[0]] @ o[2] + t0[o[0]]
        n[col[o[1]]] += 1
    X0 /= n[:, None]

    def unpack(p):
        d = p[: 6 * (K - 1)].reshape(K - 1, 6)
        R = np.concatenate([R0[:1], Rotation.from_rotvec(d[:, :3]).as_matrix() @ R0[1:]])
        t = np.concatenate([t0[:1], t0[1:] + d[:, 3:]])
        return R, t, p[6 * (K - 1) :].reshape(-1, 3)

    def residual(p):
        R, t, X = unpack(p)
        pred = np.einsum("nij,nj->ni", R[st], x) + t[st]
        return ((pred - X[tj]) * w[:, None]).ravel()

    p0 = np.concatenate([np.zeros(6 * (K - 1)), X0.ravel()])
    sol = least_squares(residual, p0, method="lm", x_scale="jac")
    R, t, X = unpack(sol.x)
    J = sol.jac
    # Station parameters are a small rotation and a translation in the common frame
    # about the start; their covariance from the normal equations, target positions
    # marginalised.
    cov = np.linalg.pinv(J.T @ J)
    covs = np.zeros((K, 6, 6))
    for k in range(1, K):
        sl = slice(6 * (k - 1), 6 * k)
        covs[k] = cov[sl, sl]
    r = sol.fun.reshape(-1, 3)
    n = 6 * (K - 1)
    return R, t, covs, cov[:n, :n], ids, X, r, x, w


def register_stations(stations):
    """Register scanner stations into the first station's frame by common targets.

    Parameters
    ----------
    stations : sequence of StationTargets
        Per station, its target centres in its own frame; station 0 is the datum.

    Returns
    -------
    Registration

    Raises
    ------
    InputError
        Fewer than two stations, malformed targets, or a station that shares fewer
        than :data:`MIN_COMMON_TARGETS` targets (not on one line) with the others.
    """
    _check(stations)
    R0, t0 = _start(stations)
    dropped, blunders = set(), []
    while True:
        obs, count = _observations(stations, dropped)
        R, t, covs, joint, ids, X, r, _, w = _adjust(stations, R0, t0, obs)
        q = np.sum(r**2, axis=1)
        dof = 3 * len(obs) - 6 * (len(stations) - 1) - 3 * len(ids)
        limit = chi2.isf(_BLUNDER_P / max(len(obs), 1), 3)
        worst = int(np.argmax(q))
        if q[worst] <= limit or dof <= 3:
            break
        k, tid = obs[worst][0], obs[worst][1]
        dropped.add((k, tid))
        blunders.append(
            {
                "station": k,
                "id": tid,
                "normalised_residual": float(np.sqrt(q[worst])),
                "ambiguous": count[tid] == 2,
            }
        )
        R0, t0 = R, t
    residuals = [
        {
            "station": o[0],
            "id": o[1],
            "residual_m": r[i] / w[i],
            "normalised": float(np.sqrt(q[i])),
        }
        for i, o in enumerate(obs)
    ]
    for k in range(len(stations)):
        kept = sum(o[0] == k for o in obs)
        if kept < MIN_COMMON_TARGETS:
            named = ", ".join(b["id"] for b in blunders) or "none"
            raise InputError(
                f"station {k + 1} keeps {kept} tie target(s) after removing blunders ({named}); "
                f"expected at least {MIN_COMMON_TARGETS}"
            )
    return Registration(
        rotations=R,
        translations_m=t,
        covariances=covs,
        target_ids=tuple(ids),
        target_xyz_m=X,
        residuals=residuals,
        chi_square=float(np.sum(q)),
        dof=int(dof),
        blunders=tuple(blunders),
        parameter_covariance=joint,
    )
