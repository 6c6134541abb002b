"""The structure file's stated shape uncertainty as a prior on the motion beyond the modes.

A ``dishsurf-structure/1`` file states, per load case, a 1-sigma relative shape error
``u`` (a fraction of the case's RMS) correlated over ``uncertainty_length_m``
(:mod:`dishsurf.structure.model`). At an epoch the case acts with its law's factor
``k`` (the change since the reference epoch), so its shape error is a smooth field of
RMS ``s = u |k| RMS(case)``, RMS over the nodes of the 3-D displacement, as the file
defines it. It is taken as normal motion (the file gives no split; the cameras read
normal motion, and the surface needs it) with the Gaussian covariance
``s**2 exp(-d**2 / (2 L**2))`` of the simulator's shape errors and of the motion prior.

Most of such a field lies in the span of the modes: the load case itself, the
Zernike terms and the rigid motion hold its smooth part, whatever its amplitude.
Only the part the modes cannot hold is added here. In the reduced basis of the field
(:mod:`dishsurf.surface.field_basis`) the shape error is ``e(x) = n s phi(x) a`` with
``a ~ N(0, I)``; its image offsets ``z a`` (``z = g_n s phi(T)``, ``g_n`` the readings'
image motion per unit normal motion) are fitted by the modes as the solve fits them,
``G = (A^T W A + P)^+ A^T W z`` (``A`` the modes' offsets, ``W`` the noise weights,
``P`` the modes' priors). The modes take ``G a``; what is left is a 3-D field of ``R``
unit coefficients::

    d_perp(x) = n s phi(x) - sum_m phi_m(x) G_m          (per unit a)

whose offsets ``z - A G`` are W-orthogonal to the modes' (exactly without priors: a
shape error inside the span gets no variance) and whose normal part
``psi(x) = s phi(x) - b(x)^T G`` (``b`` the modes' normal motion) is what the modes'
extension of their fit misses at any point. Its covariance is low rank,
``psi(x) psi(x')^T``: the dense solve adds ``(z - A G)(z - A G)^T`` to the offsets'
covariance, and the mixed-model solve takes the ``R`` coefficients as further
random unknowns beside the normal field's.

In universal kriging a covariance inside the span of the trend barely changes the
prediction (the free modes absorb it), so this prior and the naive one (the whole
field beside the motion prior) give nearly the same numbers; what matters is the
amplitude and the length of the part beyond the span (docs/accuracy.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dishsurf.errors import InputError
from dishsurf.geometry.paraboloid import normals, sag
from dishsurf.structure.fields import tangent_frame
from dishsurf.structure.model import law_factor
from dishsurf.surface.field_basis import field_basis
from dishsurf.surface.modes import ModalBasis

__all__ = ["CONDITION_KEYS", "StructurePrior", "case_sigmas", "structure_prior"]

# Rank cut of the modes' weighted least-squares fit (column-scaled singular values,
# as the solve's).
_RCOND = 1e-10
# Keys of an observing condition (those of structure.model.law_factor besides the
# elevations).
CONDITION_KEYS = (
    "elevation_deg",
    "delta_t_k",
    "gradient_k_per_m",
    "front_to_back_k",
    "wind_speed_m_s",
    "wind_azimuth_deg",
)


@dataclass(frozen=True, eq=False)
class StructurePrior:
    """The structure's shape errors beyond the span of the modes, as a low-rank field.

    Attributes
    ----------
    basis : ModalBasis
        The modes whose span is removed (with a focal length).
    components : tuple of (float, FieldBasis)
        RMS (m) and reduced basis of each correlation length's field.
    projection : (M, R) ndarray, m per unit coefficient
        ``G``: the modes' weighted fit of each unit coefficient's field at the targets.
    cases : tuple of dict
        Per case used: name, RMS of its shape error here (m) and its length (m).
    """

    basis: ModalBasis
    components: tuple
    projection: np.ndarray
    cases: tuple

    def __len__(self):
        return self.projection.shape[1]

    @property
    def rms_m(self):
        """RMS of the whole shape error (before the projection), m."""
        return math.sqrt(sum(s**2 for s, _ in self.components))

    def raw_features(self, xy_m):
        """``s phi(x)``: the shape error at points per unit coefficient, (N, R) m."""
        xy = np.asarray(xy_m, dtype=float)[:, :2]
        return np.hstack([s * fb.features(xy) for s, fb in self.components])

    def frame_features(self, xy_m):
        """The 3-D field beyond the modes at points per unit coefficient, in the
        surface's frame: normal, radial and azimuthal components, (3, N, R) m.

        ``n s phi(x) - sum_m phi_m(x) G_m``: the shape error less the modes' fit of
        it, whose in-surface motion (the rigid and load modes have some) comes along.
        """
        xy = np.asarray(xy_m, dtype=float)[:, :2]
        f = self.basis.focal_length_m
        xyz = np.column_stack([xy, sag(xy[:, 0], xy[:, 1], f)])
        frame = (normals(xy[:, 0], xy[:, 1], f), *tangent_frame(xy[:, 0], xy[:, 1], f))
        modes = self.basis.displacements(xyz)  # (M, N, 3)
        out = np.stack([-np.einsum("mnk,nk->nm", modes, e) @ self.projection for e in frame])
        out[0] += self.raw_features(xy)
        return out

    def features(self, xy_m):
        """``psi(x)``: the normal motion beyond the modes per unit coefficient, (N, R) m.

        Parameters
        ----------
        xy_m : (N, 2) array_like, m
            Aperture-plane points.
        """
        xy = np.asarray(xy_m, dtype=float)[:, :2]
        f = self.basis.focal_length_m
        xyz = np.column_stack([xy, sag(xy[:, 0], xy[:, 1], f)])
        return self.raw_features(xy) - self.basis.normal(xyz).T @ self.projection

    def offsets(self, gains):
        """``Z``: the readings' image offsets per unit coefficient, (2K, R) px.

        The shape error's offsets less the modes' fit of them: W-orthogonal to the
        modes' offsets (exactly when the modes have no priors).
        """
        fn, fr, fp = (np.repeat(c, 2, axis=0) for c in self.frame_features(gains.xy_m))
        return (
            fn * gains.normal[:, None] + fr * gains.radial[:, None] + fp * gains.azimuthal[:, None]
        )

    def summary(self):
        """For reports: the whole RMS (mm), the rank and the cases."""
        return {
            "rms_mm": self.rms_m * 1e3,
            "rank": len(self),
            "cases": [
                {"name": c["name"], "rms_mm": c["rms_m"] * 1e3, "length_m": c["length_m"]}
                for c in self.cases
            ],
        }


def _conditions(values, where):
    out = dict(values or {})
    unknown = set(out) - set(CONDITION_KEYS)
    if unknown:
        raise InputError(
            f"{where}: unknown key {sorted(unknown)[0]!r}; expected some of "
            + ", ".join(CONDITION_KEYS)
        )
    return out


def _factor(case, cond, rigging_deg, n_wind):
    """The case's law factor in a condition (0 where the condition states nothing)."""
    law = case.law
    if law.startswith("gravity"):
        el = cond.get("elevation_deg", rigging_deg)
        return law_factor(law, elevation_deg=el, rigging_elevation_deg=rigging_deg)
    if law == "wind":
        v2 = law_factor(law, wind_speed_m_s=cond.get("wind_speed_m_s", 0.0))
        az = cond.get("wind_azimuth_deg")
        if az is None:
            # No direction: the wind's variance shared by the wind cases.
            return v2 / math.sqrt(n_wind)
        return v2 * max(0.0, math.cos(math.radians(float(az) - case.wind_direction_deg)))
    kw = {k: cond[k] for k in ("delta_t_k", "gradient_k_per_m", "front_to_back_k") if k in cond}
    return law_factor(law, **kw)


def case_sigmas(model, conditions, reference_conditions=None):
    """Each case's shape-error RMS at an epoch against its reference, m.

    Parameters
    ----------
    model : StructureModel
        The structure file.
    conditions, reference_conditions : dict
        The epoch's and the reference's observing conditions: ``elevation_deg``,
        ``delta_t_k``, ``gradient_k_per_m``, ``front_to_back_k``, ``wind_speed_m_s``,
        ``wind_azimuth_deg``; a key left out is no load of that kind (the rigging
        elevation for gravity).

    Returns
    -------
    list of dict
        ``name``, ``rms_m`` (``u |k - k_ref| RMS(case)``, > 0) and ``length_m`` of the
        cases with a shape error at this epoch.
    """
    cond = _conditions(conditions, "conditions")
    ref = _conditions(reference_conditions, "reference_conditions")
    el0 = model.rigging_elevation_deg
    n_wind = max(1, sum(c.law == "wind" for c in model.cases))
    out = []
    for case in model.cases:
        if case.uncertainty <= 0:
            continue
        k = _factor(case, cond, el0, n_wind) - _factor(case, ref, el0, n_wind)
        d = np.asarray(case.displacement_m)
        rms = float(np.sqrt(np.mean(np.sum(d**2, axis=1))))
        s = case.uncertainty * abs(k) * rms
        if s > 0:
            out.append({"name": case.name, "rms_m": s, "length_m": case.uncertainty_length_m})
    return out


def structure_prior(
    model,
    basis,
    design,
    gains,
    sigma_px,
    conditions,
    reference_conditions=None,
    *,
    precision=None,
):
    """The structure file's shape errors beyond the modes' span at these readings.

    Parameters
    ----------
    model : StructureModel
        The structure file (its cases' ``uncertainty`` and ``uncertainty_length_m``).
    basis : ModalBasis
        The solve's modes (with a focal length).
    design : (2K, M) ndarray, px per coefficient
        The modes' image offsets at the readings
        (:func:`~dishsurf.surface.image_solve.design_matrix`).
    gains : ReadingGains
        Of the readings.
    sigma_px : (2K,) array_like, px
        The offsets' noise sigmas: the weights of the modes' fit.
    conditions, reference_conditions : dict
        As for :func:`case_sigmas`.
    precision : (M,) array_like, optional
        Inverse variances of the modes' zero-mean priors (0: free), as the solve has.

    Returns
    -------
    StructurePrior or None
        None when no case has a shape error at this epoch.
    """
    if not isinstance(basis, ModalBasis) or basis.focal_length_m is None:
        raise InputError("structure_prior needs a ModalBasis that knows its focal length")
    a = np.asarray(design, dtype=float)
    w = 1.0 / np.asarray(sigma_px, dtype=float).reshape(-1)
    if a.shape != (w.size, len(basis)) or gains.normal.shape != w.shape:
        raise InputError(
            f"design must be ({w.size}, {len(basis)}) for {w.size} offsets, got {a.shape}"
        )
    p = np.zeros(len(basis)) if precision is None else np.asarray(precision, dtype=float)
    cases = case_sigmas(model, conditions, reference_conditions)
    if not cases:
        return None
    # Cases of one length make one field (variances add); the kernel is the same.
    by_length = {}
    for c in cases:
        by_length[c["length_m"]] = by_length.get(c["length_m"], 0.0) + c["rms_m"] ** 2
    radius = float(np.max(np.hypot(gains.xy_m[:, 0], gains.xy_m[:, 1])))
    comps = tuple((math.sqrt(v), field_basis(length, radius)) for length, v in by_length.items())
    raw = StructurePrior(basis, comps, np.zeros((len(basis), 0)), ()).raw_features(gains.xy_m)
    # The field's offsets, and the modes' fit to them as the solve makes it (weighted,
    # the modes' priors as rows, column-scaled, rank-cut).
    z = np.repeat(raw, 2, axis=0) * gains.normal[:, None]
    rows = np.diag(np.sqrt(p))[p > 0]
    lhs = np.vstack([a * w[:, None], rows])
    rhs = np.vstack([z * w[:, None], np.zeros((len(rows), z.shape[1]))])
    scale = np.linalg.norm(lhs, axis=0)
    scale[scale == 0.0] = 1.0
    g = np.linalg.lstsq(lhs / scale, rhs, rcond=_RCOND)[0] / scale[:, None]
    g.flags.writeable = False
    return StructurePrior(basis, comps, g, tuple(cases))
