"""Invert a complex beam map into a map of the normal surface error.

The chain, for a :class:`~dishsurf.holography.beammap.BeamMap` (or scattered
:class:`~dishsurf.holography.gridding.BeamSamples`, gridded after step 2):

1. *Near field*: a source nearer than ``2 D^2 / lambda`` is refused unless the map
   was corrected for it (``near_field_corrected``) or is to be (``near_field_correct``:
   step 4b).
2. *Drift*: the boresight samples' unwrapped phase, interpolated linearly in time,
   is divided out of every sample (the reference receiver's phase drift). Scattered
   samples are then gridded onto their raster (:func:`~dishsurf.holography.gridding.grid_samples`).
3. *Orientation*: the data's :class:`MapConvention` (phase sign, axes) is undone.
4. *Aperture*: ``A(x, y) = sum V(u, v) exp(-j k (u x + v y))`` by FFT, the inverse
   of ``V = sum A exp(+j k (u x + v y))`` (:mod:`~dishsurf.holography.beammap`).
   4b. *Near-field correction*: a source at ``R`` adds the path
   ``sqrt(R^2 + r^2) - R`` (``r^2 / 2R - r^4 / 8R^3 ...``) and the feed was refocused
   for it by ``d_R`` (:func:`near_field_refocus_m`), adding ``d_R`` times the focus
   term's shape; both are known, and their phase is removed before the fit. The focus
   term alone would take the quadratic part but not the quartic ``~ r^4 / 8 F^2 R``
   that is left after refocusing.
5. *Terms*: piston, pointing ``(p_u, p_v)``, axial focus ``d_z`` and (prime focus)
   lateral feed ``(d_x, d_y)`` are fitted to the phase, weighted by ``|A|^2`` (the
   inverse of the phase noise's variance), and removed. Their phase shapes are
   ``-k (p_u x + p_v y)``, ``-k d_z [(1 - a^2) / (1 + a^2) + (1 - b^2) / (1 + b^2)]``
   and ``+k (d_x x + d_y y) / (F (1 + a^2))``, ``a = r / 2F``, ``b = r / 2F_eff``
   (the ``b`` term with a subreflector; :mod:`dishsurf.simulate.beams` derives them).
6. *Surface*: seed 002's (1): a normal error ``eps`` toward the focus shortens the
   path by ``2 eps cos(alpha)``, ``cos(alpha) = 1 / sqrt(1 + r^2 / 4F^2)`` (the
   ray down the axis meets the normal at ``alpha``, half the angle the ray makes
   at the focus), a phase advance ``phi = 2 k eps cos(alpha)``, so

       eps = lambda / (4 pi) sqrt(1 + r^2 / 4F^2) phi,   half-path = lambda phi / (4 pi).

7. *Masks*: the description's plane-wave blockage widened by ``margin_m`` (a
   resolution element by default) and an amplitude floor.
8. *Figures*: RMS normal and half-path error; the ``|A|``-weighted half-path RMS and
   its Ruze efficiency at the map's frequency; the resolution ``lambda / (n du)``
   (the map's extent); the predicted sigma per pixel: complex noise ``sigma_c`` per
   sample (``peak / SNR``) becomes ``n sigma_c`` in every aperture pixel, a phase
   sigma ``n sigma_c / (sqrt 2 |A|)``.

One map cannot separate the subreflector's errors from the primary's: both change
the path of the same ray, and the map shows their sum as the primary's.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dishsurf.errors import InputError
from dishsurf.holography.aperture import (
    aperture_axes,
    aperture_mask,
    defocus_axial,
    require_on_axis,
)
from dishsurf.holography.beammap import BeamMap
from dishsurf.holography.gridding import BeamSamples, grid_samples
from dishsurf.surface.metrics import rms, ruze_efficiency

__all__ = [
    "TERMS",
    "HoloResult",
    "feed_phase",
    "invert",
    "near_field_path_m",
    "near_field_refocus_m",
    "without_terms",
]

#: The removed terms, in the fit's order (units in the names).
TERMS = ("piston_rad", "pointing_u", "pointing_v", "defocus_m", "feed_x_m", "feed_y_m")


@dataclass(frozen=True)
class HoloResult:
    """A surface map from holography.

    Attributes
    ----------
    x_m, y_m : (n,) ndarray, m
        Aperture axes (dish frame x, y).
    normal_m : (n, n) ndarray, m
        Normal error (toward the focus > 0), NaN outside ``mask``.
    half_path_m : (n, n) ndarray, m
        ``normal_m / sqrt(1 + r^2 / 4F^2)``.
    sigma_normal_m : (n, n) ndarray, m
        Predicted 1-sigma of ``normal_m`` from the noise and the illumination.
    amplitude : (n, n) ndarray
        ``|A|`` over its peak inside the dish.
    mask : (n, n) bool ndarray
        Pixels kept.
    removed : dict
        The fitted terms (:data:`TERMS`): piston rad, pointing as direction cosines,
        focus offsets m (the defocus times the convention's sign); 0 if not fitted.
    terms : tuple of str
        The terms fitted (the lateral feed only for prime focus by default).
    resolution_m, wavelength_m, frequency_hz : float
    rms_normal_m, rms_half_path_m, weighted_half_path_rms_m, ruze_efficiency : float
    gridding : dict or None
        For scattered samples: the gridding's ``iterations``, ``residual_rms`` and
        ``support_radius_m`` (:func:`~dishsurf.holography.gridding.grid_samples`).
    near_field_distance_m : float or None
        The source distance whose near-field path was removed.
    """

    x_m: np.ndarray
    y_m: np.ndarray
    normal_m: np.ndarray
    half_path_m: np.ndarray
    sigma_normal_m: np.ndarray
    amplitude: np.ndarray
    mask: np.ndarray
    removed: dict = field(default_factory=dict)
    terms: tuple = TERMS
    resolution_m: float = np.nan
    wavelength_m: float = np.nan
    frequency_hz: float = np.nan
    rms_normal_m: float = np.nan
    rms_half_path_m: float = np.nan
    weighted_half_path_rms_m: float = np.nan
    ruze_efficiency: float = np.nan
    gridding: dict | None = None
    near_field_distance_m: float | None = None

    def summary(self):
        """The figures as one JSON-ready dict, units in the names."""
        r = self.removed
        extra = {}
        if self.gridding is not None:
            g = self.gridding
            extra["gridding_iterations"] = g["iterations"]
            extra["gridding_residual_rms"] = g["residual_rms"]
        if self.near_field_distance_m is not None:
            extra["near_field_corrected_for_m"] = self.near_field_distance_m
        return {
            "frequency_ghz": self.frequency_hz / 1e9,
            "wavelength_mm": self.wavelength_m * 1e3,
            "map_size": int(self.normal_m.shape[0]),
            "resolution_m": self.resolution_m,
            "pixels_kept": int(self.mask.sum()),
            "rms_normal_um": self.rms_normal_m * 1e6,
            "rms_half_path_um": self.rms_half_path_m * 1e6,
            "weighted_half_path_rms_um": self.weighted_half_path_rms_m * 1e6,
            "ruze_efficiency": self.ruze_efficiency,
            "median_sigma_normal_um": float(np.nanmedian(self.sigma_normal_m[self.mask])) * 1e6,
            "pointing_u_arcsec": float(np.degrees(r["pointing_u"]) * 3600),
            "pointing_v_arcsec": float(np.degrees(r["pointing_v"]) * 3600),
            "defocus_mm": r["defocus_m"] * 1e3,
            "feed_x_mm": r["feed_x_m"] * 1e3,
            "feed_y_mm": r["feed_y_m"] * 1e3,
            **extra,
        }


def _calibrated(beam):
    """The map with the boresight phase drift divided out (in the data's own raster)."""
    values = beam.values
    b, tb = beam.boresight, beam.boresight_time
    if b.size == 0:
        return values
    if np.any(np.abs(b) == 0):
        raise InputError("boresight samples of zero amplitude: expected the source's voltage")
    order = np.argsort(tb)
    phase = np.unwrap(np.angle(b[order]))
    drift = np.interp(beam.time, tb[order], phase)
    return values * np.exp(-1j * drift)


def _oriented(values, conv):
    """The map in this package's convention (axes as (v, u), exp(+j omega t))."""
    if conv.phase_sign < 0:
        values = np.conj(values)
    if conv.swap_uv:
        values = values.T
    # Negating an axis of a centred DFT grid: index k -> -k (mod n).
    if conv.u_sign < 0:
        values = np.roll(values[:, ::-1], 1, axis=1)
    if conv.v_sign < 0:
        values = np.roll(values[::-1, :], 1, axis=0)
    return values


def _basis(tel, gx, gy, k):
    """Phase per unit of each term (:data:`TERMS`), (..., 6)."""
    f = tel.focal_length_m
    a2 = (gx**2 + gy**2) / (4.0 * f * f)
    axial = (1.0 - a2) / (1.0 + a2)
    sec = tel.optics.secondary
    if sec is not None:
        b2 = (gx**2 + gy**2) / (4.0 * sec.effective_focal_length_m**2)
        axial = axial + (1.0 - b2) / (1.0 + b2)
    lateral = k / (f * (1.0 + a2))
    cols = [np.ones_like(gx), -k * gx, -k * gy, -k * axial, lateral * gx, lateral * gy]
    return np.stack(cols, axis=-1)


def near_field_refocus_m(tel, distance_m):
    """The axial feed (or subreflector) move that refocuses for a source at R, m.

    The focus term's path is ``d_z (1 - r^2 / 2F^2 - r^2 / 2F_eff^2 + ...)``; the move
    that cancels the spherical wave's ``r^2 / 2R`` is ``1 / (R (1/F^2 + 1/F_eff^2))``
    (``F^2 / R`` at prime focus, the lens equation's image shift).
    """
    curvature = 1.0 / tel.focal_length_m**2
    sec = tel.optics.secondary
    if sec is not None:
        curvature += 1.0 / sec.effective_focal_length_m**2
    return 1.0 / (float(distance_m) * curvature)


def feed_phase(tel, gx, gy, coefficients_rad):
    """A feed's phase pattern ``c2 theta^2 + c4 theta^4`` over the aperture, rad.

    ``theta = 2 atan(r / 2 F)`` is the angle off the feed's axis of the ray to the
    aperture point at radius ``r`` (``F`` the effective focal length behind a
    subreflector: the feed sees the equivalent paraboloid).

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        Its focal lengths.
    gx, gy : ndarray, m
        Aperture points.
    coefficients_rad : (2,) float, rad
        ``c2`` and ``c4``.

    Returns
    -------
    ndarray of the points' shape, rad
    """
    try:
        c2, c4 = (float(c) for c in coefficients_rad)
    except (TypeError, ValueError):
        raise InputError(
            f"feed_phase_rad = {coefficients_rad!r}: expected two numbers c2, c4 (rad)"
        ) from None
    if not (np.isfinite(c2) and np.isfinite(c4)):
        raise InputError(f"feed_phase_rad = {coefficients_rad!r}: expected finite numbers")
    sec = tel.optics.secondary
    f = tel.focal_length_m if sec is None else sec.effective_focal_length_m
    theta = 2.0 * np.arctan(np.hypot(gx, gy) / (2.0 * f))
    return c2 * theta**2 + c4 * theta**4


def near_field_path_m(tel, gx, gy, distance_m):
    """The known excess path of a source at ``distance_m`` with the feed refocused, m.

    ``sqrt(R^2 + r^2) - R`` plus the refocus ``d_R`` times the focus term's shape
    (:func:`~dishsurf.holography.aperture.defocus_axial`); the constant ``d_R`` is
    dropped (a piston).
    """
    r = np.hypot(gx, gy)
    big_r = float(distance_m)
    d_r = near_field_refocus_m(tel, big_r)
    # r^2 / (sqrt(R^2 + r^2) + R) is sqrt(R^2 + r^2) - R without the cancellation.
    return r**2 / (np.sqrt(big_r**2 + r**2) + big_r) + d_r * (defocus_axial(tel, r) - 1.0)


def _initial_tilt(field, mask, dx, k):
    """Pointing from the mean phase step between neighbours (no unwrapping needed)."""
    both_x = mask[:, 1:] & mask[:, :-1]
    both_y = mask[1:, :] & mask[:-1, :]
    sx = np.sum((field[:, 1:] * np.conj(field[:, :-1]))[both_x])
    sy = np.sum((field[1:, :] * np.conj(field[:-1, :]))[both_y])
    return -np.angle(sx) / (k * dx), -np.angle(sy) / (k * dx)


def _fit_terms(field, basis, mask, weights, start, iterations=4):
    """Weighted least squares of the terms on the wrapped residual phase, iterated."""
    a = basis[mask] * np.sqrt(weights[mask])[:, None]
    p = np.asarray(start, float)
    for _ in range(iterations):
        res = np.angle(field[mask] * np.exp(-1j * (basis[mask] @ p)))
        step, *_ = np.linalg.lstsq(a, res * np.sqrt(weights[mask]), rcond=None)
        p = p + step
    return p


def invert(
    tel,
    beam,
    *,
    amplitude_floor_db=20.0,
    margin_m=None,
    near_field_corrected=False,
    near_field_correct=False,
    lateral=None,
    feed_phase_rad=None,
):
    """The surface map of a beam map.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        Its optics: F, D, blockage, subreflector.
    beam : BeamMap or BeamSamples
        The map (or scattered samples, gridded onto their raster), its boresight
        references and its convention.
    amplitude_floor_db : float, dB
        Pixels whose ``|A|`` is more than this below the dish's peak are masked
        (amplitude dB, ``20 log10``).
    margin_m : float, m, optional
        Widening of the blockage mask; default one resolution element.
    near_field_corrected : bool
        The map was already corrected for a source within the far field.
    near_field_correct : bool
        Remove the near-field path of the map's ``source_distance_m`` (the feed
        refocused for it) before the term fit.
    lateral : bool, optional
        Fit the lateral feed terms; default for prime focus only.
    feed_phase_rad : (2,) float, rad, optional
        The feed's own phase pattern, measured on a range, removed before the term
        fit: ``phi(theta) = c2 theta^2 + c4 theta^4`` (``theta = 2 atan(r / 2 F)``,
        ``F`` effective behind a subreflector). Without it the pattern is read as
        surface: its ``theta^2`` part mostly as focus, the rest as a ring pattern.

    Returns
    -------
    HoloResult

    Raises
    ------
    InputError
        A description off the parent's axis (:func:`.aperture.require_on_axis`), a
        near-field source not corrected, a correction without a distance (or of a
        map already corrected), an aperture period that does not hold the dish,
        scattered samples that do not cover their raster.
    """
    if not isinstance(beam, BeamMap | BeamSamples):
        raise InputError(f"expected a BeamMap or BeamSamples, got {type(beam).__name__}")
    require_on_axis(tel)
    d = tel.optics.diameter_m
    _check_near_field(beam, d, near_field_corrected, near_field_correct)
    gridding = None
    if isinstance(beam, BeamSamples):
        beam, gridding = grid_samples(beam, d, values=_calibrated(beam))
    lam = beam.wavelength_m
    values = _oriented(_calibrated(beam), beam.convention)
    n_v, n_u = values.shape
    u, v = (beam.v, beam.u) if beam.convention.swap_uv else (beam.u, beam.v)
    du, dv = u[1] - u[0], v[1] - v[0]
    x, y = aperture_axes(n_u, du, lam), aperture_axes(n_v, dv, lam)
    dx = x[1] - x[0]
    if min(lam / du, lam / dv) <= d:
        raise InputError(
            f"the map's step {du:.3g} gives an aperture period of {lam / du:.3g} m, not more than "
            f"the diameter {d:g} m: expected a step below lambda / D = {lam / d:.3g}"
        )
    field = np.fft.fftshift(np.fft.fft2(np.fft.ifftshift(values)))
    gx, gy = np.meshgrid(x, y)
    if near_field_correct:
        field = field * np.exp(
            2j * np.pi / lam * near_field_path_m(tel, gx, gy, beam.source_distance_m)
        )
    if feed_phase_rad is not None:
        field = field * np.exp(1j * feed_phase(tel, gx, gy, feed_phase_rad))
    r = np.hypot(gx, gy)
    k = 2.0 * np.pi / lam
    margin = max(dx, y[1] - y[0]) if margin_m is None else float(margin_m)
    geometric = aperture_mask(tel.optics, x, y, margin_m=margin)
    amp = np.abs(field)
    peak = amp[r <= d / 2].max()
    mask = geometric & (amp >= peak * 10.0 ** (-amplitude_floor_db / 20.0))
    if mask.sum() < 10:
        raise InputError(f"only {int(mask.sum())} aperture pixels above the amplitude floor")
    basis = _basis(tel, gx, gy, k)
    fit_lateral = tel.optics.secondary is None if lateral is None else bool(lateral)
    if not fit_lateral:
        basis = basis[..., :4]
    weights = amp**2
    start = np.zeros(basis.shape[-1])
    start[1:3] = _initial_tilt(field, mask, dx, k)
    params = _fit_terms(field, basis, mask, weights, start)
    phase = np.angle(field * np.exp(-1j * (basis @ params)))
    secant = np.sqrt(1.0 + r**2 / (4.0 * tel.focal_length_m**2))
    half = np.where(mask, phase / (2.0 * k), np.nan)
    normal = half * secant
    sigma_c = _noise_per_sample(beam, values, field, r, d, dx)
    # Complex noise sigma_c per sample sums to sqrt(n_u n_v) sigma_c in every pixel;
    # its part across the field's phasor is a phase error of that over sqrt(2) |A|.
    sigma_phase = np.sqrt(n_u * n_v) * sigma_c / (np.sqrt(2.0) * np.maximum(amp, 1e-300))
    sigma = np.where(mask, sigma_phase / (2.0 * k) * secant, np.nan)
    removed = dict.fromkeys(TERMS, 0.0)
    removed.update(zip(TERMS, (float(p) for p in params), strict=False))
    removed["defocus_m"] *= beam.convention.defocus_sign
    w_half = rms(half[mask], weights=amp[mask])
    return HoloResult(
        x_m=x,
        y_m=y,
        normal_m=normal,
        half_path_m=half,
        sigma_normal_m=sigma,
        amplitude=amp / peak,
        mask=mask,
        removed=removed,
        terms=TERMS[: basis.shape[-1]],
        resolution_m=float(dx),
        wavelength_m=float(lam),
        frequency_hz=float(beam.frequency_hz),
        rms_normal_m=rms(normal[mask]),
        rms_half_path_m=rms(half[mask]),
        weighted_half_path_rms_m=w_half,
        ruze_efficiency=float(ruze_efficiency(w_half, lam)),
        gridding=gridding,
        near_field_distance_m=float(beam.source_distance_m) if near_field_correct else None,
    )


def _check_near_field(beam, d, corrected, correct):
    """Refuse a near-field map left uncorrected, and a correction that cannot apply."""
    lam = beam.wavelength_m
    far = 2.0 * d * d / lam
    dist = beam.source_distance_m
    if correct and dist is None:
        raise InputError(
            "a near-field correction needs the source distance: expected the map's "
            "source_distance_m"
        )
    if correct and corrected:
        raise InputError(
            "the map is already corrected for the near field: expected one correction, not two"
        )
    if dist is not None and dist < far and not (corrected or correct):
        raise InputError(
            f"source at {dist:g} m is within the far field (2 D^2 / lambda = {far:.4g} m): "
            f"expected a far-field map, or a near-field correction (--near-field-correct)"
        )


def without_terms(tel, result, normal_m):
    """``normal_m`` less its best fit of the terms the inversion removed.

    A truth compared with :attr:`HoloResult.normal_m` must lose the same piston,
    pointing and focus terms first; the fit uses the result's mask and weights.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description the result was inverted with.
    result : HoloResult
        Its mask, amplitude and axes.
    normal_m : (n, n) ndarray, m
        A normal map on the result's grid (NaN where unknown).

    Returns
    -------
    (n, n) ndarray, m
        NaN outside the result's mask and where ``normal_m`` is NaN.
    """
    gx, gy = np.meshgrid(result.x_m, result.y_m)
    k = 2.0 * np.pi / result.wavelength_m
    basis = _basis(tel, gx, gy, k)[..., : len(result.terms)]
    secant = np.sqrt(1.0 + (gx**2 + gy**2) / (4.0 * tel.focal_length_m**2))
    keep = result.mask & np.isfinite(normal_m)
    shapes = basis[keep] * (secant[keep] / (2.0 * k))[:, None]
    w = result.amplitude[keep]  # sqrt of the inversion's |A|^2 weights
    coef, *_ = np.linalg.lstsq(shapes * w[:, None], normal_m[keep] * w, rcond=None)
    out = np.full(np.shape(normal_m), np.nan)
    out[keep] = normal_m[keep] - shapes @ coef
    return out


def _noise_per_sample(beam, values, field, r, d, dx):
    """RMS of the complex noise per map sample: ``peak / SNR`` when the SNR is known,
    else from the aperture plane beyond the rim (noise there, and the map's leakage)."""
    if beam.snr is not None:
        return float(np.abs(values).max() / beam.snr)
    outside = r > d / 2.0 + 3.0 * dx
    if not outside.any():
        return np.nan
    n = np.sqrt(values.size)
    return float(np.sqrt(np.mean(np.abs(field[outside]) ** 2)) / n)
