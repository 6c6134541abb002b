"""Is an epoch's image of a target still the reference's? Glints and occlusions from flux and shape.

A target's image changes little between its reference epoch and an epoch: the disc
moves by a fraction of a pixel, its tilt and range barely change. A glint (the flash off
a wet panel or the target's wet face) adds light; a feed leg's shadow or a passing
person takes some away. Either shifts the centroid while the window still holds one
blob, so the centroiding alone cannot tell. Here each target's epoch measurement is
compared with its reference one, each quantity against its noise (the two epochs'
propagated sigmas in quadrature, times the factor by which the scatter on clean renders
exceeds it, :data:`FLUX_NOISE_FACTOR` ...):

``flux``
    ``z_F = (F_e - s F_r) / sigma``, ``F`` the blob's flux (``I - background``) with
    its photon, read and background-estimate noise
    (:attr:`CentroidResult.sigma_flux_dn`); ``s`` the median ratio ``F_e / F_r`` of
    the camera's unflagged targets (at least :data:`MIN_TARGETS_FOR_SCALE`, else 1),
    so that a flash of another energy is not an artefact.
``trace``
    ``z_T`` of the change of ``m_uu + m_vv`` (the size).
``shear``
    ``z_A, z_B`` of the changes of ``m_uu - m_vv`` and ``2 m_uv`` (ellipticity and
    orientation); ``shear_z = sqrt(z_A^2 + z_B^2)``.
``peak``
    ``z_P``: the relative change of peak / flux over the peak pixel's noise
    (:attr:`CentroidResult.sigma_peak_dn`): a glint on the disc's face raises the peak
    much more than the flux.
``trefoil``
    ``z_Ca, z_Cb`` of the changes of the three-fold third moment ``sum w (du + i
    dv)^3 / W`` (:attr:`CentroidResult.trefoil_a_px3`); ``trefoil_z = sqrt(z_Ca^2 +
    z_Cb^2)``. Light added at the rim is, to first order, half a shift of the disc
    (which no statistic of the shape can see) plus changes of flux, shear and trefoil;
    the trefoil's is ~1.4 times the centroid shift in their noise units, so a faint
    glint just beyond the rim, which moves the centroid by 3-4 sigma and the flux and
    second moments by 2-3 sigma each, moves it by more.

All but the peak make ``chi2 = (z_F^2 - 2 rho z_F z_T + z_T^2) / (1 - rho^2) + z_A^2 +
z_B^2 + z_Ca^2 + z_Cb^2`` (6 degrees of freedom; ``rho`` the flux-trace correlation,
:attr:`CentroidResult.corr_flux_trace`): a glint beside a disc moves all of them a
little, more than any one alone shows. A target with ``chi2 >`` :data:`CHI2_LIMIT` or
``|z_P| >`` :data:`PEAK_LIMIT_SIGMA` is flagged GLINT when its flux rose and OCCLUDED
when it fell (:class:`~dishsurf.photogrammetry.centroid.TargetFlag`), and its reading
is not used. The factors and the limits were set, and what they catch counted, on
window renders with injected artefacts (:mod:`dishsurf.design.glints`,
``scripts/study_glints.py``; figures in ``docs/photogrammetry.md``).

Examples
--------
Two identical measurements pass; a 10 % brighter flux, with a propagated 0.3 %, fails:

>>> import numpy as np
>>> from dishsurf.photogrammetry.centroid import measure_windows
>>> rng = np.random.default_rng(0)
>>> v, u = np.mgrid[0:32, 0:32]
>>> disc = np.clip(5.5 - np.hypot(u - 15.6, v - 16.2), 0.0, 1.0)
>>> def frame(b):
...     return rng.poisson(100 + b * disc, size=(1, 1, 32, 32)).astype(np.uint16)
>>> opts = {"saturation_dn": 65535, "gain_e_per_dn": 1.0, "read_noise_e": 0.0}
>>> ref = measure_windows(frame(3000), **opts)
>>> check = compare_to_reference(ref, measure_windows(frame(3000), **opts))
>>> int(check.flags[0])
0
>>> check = compare_to_reference(ref, measure_windows(frame(3300), **opts))
>>> flag_names(check.flags[0])
['GLINT']
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dishsurf.errors import InputError
from dishsurf.photogrammetry.centroid import CentroidResult, TargetFlag, flag_names

__all__ = [
    "CHI2_LIMIT",
    "FLUX_FLOOR",
    "FLUX_NOISE_FACTOR",
    "MIN_TARGETS_FOR_SCALE",
    "PEAK_LIMIT_SIGMA",
    "PEAK_NOISE_FACTOR",
    "SHEAR_NOISE_FACTOR",
    "TRACE_FLOOR",
    "TRACE_NOISE_FACTOR",
    "TREFOIL_NOISE_FACTOR",
    "IntegrityCheck",
    "compare_to_reference",
    "flag_names",
]

# The scatter of each statistic on clean renders over its propagated sigma
# (dishsurf.design.glints: 8-14 px discs, 700-3000 DN peaks, one exposure; three seeds
# of 1000 clean trials gave flux 1.05-1.10, trace 1.04-1.10, shear 0.99-1.02 per
# component without these factors; three of 2000 with them, 0.95-1.03). The flux of
# I - background jumps by ~threshold as a rim pixel crosses it, which the propagation
# leaves out; the peak is the largest of the flat top's pixels, which scatters less
# than one pixel does.
FLUX_NOISE_FACTOR = 1.08
TRACE_NOISE_FACTOR = 1.05
SHEAR_NOISE_FACTOR = 1.0
PEAK_NOISE_FACTOR = 0.47
# The trefoil's clean scatter is its propagated sigma's: 0.99-1.05 over three seeds.
TREFOIL_NOISE_FACTOR = 1.0

# Limit of the chi-square (6 degrees of freedom): 0.15 % of unit Gaussians exceed 22.
# On clean window renders (dishsurf.design.glints, 3 seeds x 4000) 0.03-0.18 % of
# readings are flagged in all (centroid flags, this and the peak test); 18 would flag
# 0.45-0.73 % there and catch more glints, but on a whole qtt epoch (the demo's) the
# trefoil scatters 1.10 times its sigma with a tail to 4.6 sigma (the dish's motion
# changes the images' shape), and 18 flagged 2 of its 352 clean dish readings, 22 none.
CHI2_LIMIT = 22.0
# Limit of |peak_z|: it adds ~0.1 % of clean readings.
PEAK_LIMIT_SIGMA = 4.0

# Fractions of the flux and of the trace by which a target's clean image may change
# between epochs, added to their noise in quadrature: the dish's own motion changes the
# range Z (flux ~ Z^-4, trace ~ Z^-2) and the incidence. 1 mm at 2 m is 0.2 % of flux;
# generic-small's gravity scenarios (test_readings) change fluxes by 0.4-1 % RMS and
# traces by 0.4-1 % RMS, correlated, which flagged 7 % of readings without floors.
FLUX_FLOOR = 0.003
TRACE_FLOOR = 0.003

# Fewer usable targets than this and the flux scale between the epochs is taken as 1:
# a median of a handful could itself be an artefact's.
MIN_TARGETS_FOR_SCALE = 5


@dataclass(frozen=True)
class IntegrityCheck:
    """Each target's epoch image against its reference image.

    Attributes
    ----------
    flags : (K,) int ndarray
        GLINT or OCCLUDED where a test failed, else 0 (also 0 where either epoch has no
        centroid: MISSING says it already).
    flux_z, trace_z, shear_z, peak_z, trefoil_z : (K,) ndarray
        The four statistics (module docstring) in units of their clean scatter; NaN
        where not computed. ``shear_z`` and ``trefoil_z`` are >= 0, the others signed
        (epoch minus reference).
    chi2 : (K,) ndarray
        ``flux_z^2 + trace_z^2 + shear_z^2 + trefoil_z^2`` (flux and trace
        decorrelated), 6 degrees of freedom.
    flux_scale : float
        The ratio ``s`` the fluxes were compared with.
    """

    flags: np.ndarray
    flux_z: np.ndarray
    trace_z: np.ndarray
    shear_z: np.ndarray
    peak_z: np.ndarray
    chi2: np.ndarray
    flux_scale: float
    trefoil_z: np.ndarray


def _limit(value, name):
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} = {value!r}: expected a positive number") from None
    if not x > 0:
        raise InputError(f"{name} = {value!r}: expected a positive number")
    return x


def _fraction(value, name):
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} = {value!r}: expected a fraction >= 0") from None
    if not 0 <= x < 1:
        raise InputError(f"{name} = {value!r}: expected a fraction in [0, 1)")
    return x


def _flux_scale(reference, epoch, usable):
    ratio = epoch.flux_dn[usable] / reference.flux_dn[usable]
    ratio = ratio[np.isfinite(ratio) & (ratio > 0)]
    return float(np.median(ratio)) if ratio.size >= MIN_TARGETS_FOR_SCALE else 1.0


def _difference_z(e, r, sigma_e, sigma_r, factor, floor=None):
    with np.errstate(invalid="ignore", divide="ignore"):
        sigma = factor * np.hypot(sigma_e, sigma_r)
        if floor is not None:
            sigma = np.hypot(sigma, floor)
        return (e - r) / sigma


def compare_to_reference(
    reference,
    epoch,
    *,
    chi2_limit=CHI2_LIMIT,
    peak_limit_sigma=PEAK_LIMIT_SIGMA,
    flux_floor=FLUX_FLOOR,
    trace_floor=TRACE_FLOOR,
    flux_scale=None,
):
    """Flag targets whose epoch image differs from their reference image beyond its noise.

    Parameters
    ----------
    reference, epoch : CentroidResult
        The same K targets measured in the reference epoch and in the epoch.
    chi2_limit : float, optional
        Limit of ``chi2`` (module docstring).
    peak_limit_sigma : float, optional
        Limit of ``|z_P|``.
    flux_floor, trace_floor : float, optional
        Fractions of the flux and of the trace added in quadrature to their noise: how
        much a clean image may change with the dish's motion.
    flux_scale : float, optional
        Expected ``F_epoch / F_reference`` (e.g. a known flash energy ratio); None: the
        median over the targets without flags, when at least
        :data:`MIN_TARGETS_FOR_SCALE`, else 1.

    Returns
    -------
    IntegrityCheck

    Raises
    ------
    InputError
        When the two results are not CentroidResults of the same length, or a limit or
        the scale is not a positive number.
    """
    for name, res in (("reference", reference), ("epoch", epoch)):
        if not isinstance(res, CentroidResult):
            raise InputError(f"{name}: expected a CentroidResult, got {type(res).__name__}")
    if len(reference) != len(epoch):
        raise InputError(
            f"reference and epoch hold {len(reference)} and {len(epoch)} targets: "
            "expected the same targets in both"
        )
    chi2_max = _limit(chi2_limit, "chi2_limit")
    peak_max = _limit(peak_limit_sigma, "peak_limit_sigma")
    flux_floor = _fraction(flux_floor, "flux_floor")
    trace_floor = _fraction(trace_floor, "trace_floor")
    r, e = reference, epoch
    r_flags, e_flags = np.asarray(r.flags, dtype=np.int64), np.asarray(e.flags, dtype=np.int64)
    has = ((r_flags | e_flags) & int(TargetFlag.MISSING)) == 0
    if flux_scale is None:
        s = _flux_scale(r, e, (r_flags == 0) & (e_flags == 0))
    else:
        s = _limit(flux_scale, "flux_scale")
    flux_z = _difference_z(
        e.flux_dn, s * r.flux_dn, e.sigma_flux_dn, s * r.sigma_flux_dn, FLUX_NOISE_FACTOR,
        flux_floor * s * r.flux_dn,
    )  # fmt: skip
    trace_z = _difference_z(
        e.trace_px2, r.trace_px2, e.sigma_trace_px2, r.sigma_trace_px2, TRACE_NOISE_FACTOR,
        trace_floor * r.trace_px2,
    )  # fmt: skip
    a_z = _difference_z(
        e.shear_a_px2, r.shear_a_px2, e.sigma_shear_a_px2, r.sigma_shear_a_px2, SHEAR_NOISE_FACTOR
    )
    b_z = _difference_z(
        e.shear_b_px2, r.shear_b_px2, e.sigma_shear_b_px2, r.sigma_shear_b_px2, SHEAR_NOISE_FACTOR
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        # Relative change of peak / flux; the peak pixel's noise dominates the flux's.
        ratio = (e.peak_dn / e.flux_dn) / (r.peak_dn / r.flux_dn) - 1.0
        peak_z = ratio / (
            PEAK_NOISE_FACTOR * np.hypot(e.sigma_peak_dn / e.peak_dn, r.sigma_peak_dn / r.peak_dn)
        )
    ca_z = _difference_z(
        e.trefoil_a_px3, r.trefoil_a_px3, e.sigma_trefoil_a_px3, r.sigma_trefoil_a_px3,
        TREFOIL_NOISE_FACTOR,
    )  # fmt: skip
    cb_z = _difference_z(
        e.trefoil_b_px3, r.trefoil_b_px3, e.sigma_trefoil_b_px3, r.sigma_trefoil_b_px3,
        TREFOIL_NOISE_FACTOR,
    )  # fmt: skip
    nan = np.nan
    flux_z, trace_z, peak_z = (np.where(has, z, nan) for z in (flux_z, trace_z, peak_z))
    shear_z = np.where(has, np.hypot(a_z, b_z), nan)
    trefoil_z = np.where(has, np.hypot(ca_z, cb_z), nan)
    # Flux and trace errors are correlated (~0.2 on 8-14 px discs): whitened.
    rho = np.clip(0.5 * (e.corr_flux_trace + r.corr_flux_trace), -0.95, 0.95)
    chi2 = (
        (flux_z**2 - 2 * rho * flux_z * trace_z + trace_z**2) / (1 - rho**2)
        + shear_z**2
        + trefoil_z**2
    )
    with np.errstate(invalid="ignore"):
        failed = (chi2 > chi2_max) | (np.abs(peak_z) > peak_max)
        brighter = flux_z > 0
    flags = np.where(
        failed, np.where(brighter, int(TargetFlag.GLINT), int(TargetFlag.OCCLUDED)), 0
    ).astype(np.int64)
    return IntegrityCheck(flags, flux_z, trace_z, shear_z, peak_z, chi2, s, trefoil_z)
