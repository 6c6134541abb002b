"""Simulated camera frames: each hub camera's 16-bit exposures of its targets.

Geometry
    A target is a flat disc of the telescope's target diameter centred at its
    (displaced) position, its face perpendicular to its ``facing`` vector (a displaced
    target keeps its facing: the turn is negligible). Reference targets (on stable
    structure, never displaced) have no facing in the description: they are taken to
    face the camera that images them. Each disc is rendered exactly in perspective,
    lens distortion included, and only in a window around its image (the projected rim
    plus the blur support plus 2 px): the corners of every pixel are unprojected with
    the camera model (:meth:`Camera.unproject`) and the rays intersected with the disc's
    plane. A pixel whose corners all fall inside the disc is fully covered, one surely
    outside (its nearest corner farther than the radius plus half its footprint) is
    dark, and each pixel on the rim is split into ``supersample`` x ``supersample``
    sub-pixels whose footprints on the plane (quadrilaterals through their unprojected
    corners) are intersected with the disc exactly (polygon-circle area). The pixel
    value is the covered fraction of its area: exact pixel integration, not point
    sampling (8 x 8 point samples of each pixel leave centroid errors up to 0.004-0.009
    px for 65-7 px images, as large as the centroid precision being simulated; this
    leaves ~1e-5 px). A tilted disc images as an ellipse.

Blur
    A camera with an f-number and a focus distance (``CameraSpec.f_number``,
    ``focus_distance_m``) first blurs each target by its defocus: the covered fraction
    is convolved with a uniform disc of the thin-lens circle of confusion at the
    target's depth (:mod:`dishsurf.camera.defocus`; the disc pixel-integrated, 8 x 8
    sub-samples a pixel). The covered fraction of each pixel (pixel integration) is
    then blurred with a Gaussian PSF of ``psf_sigma_px`` on the pixel grid
    (``scipy.ndimage.gaussian_filter``, 4 sigma support, entirely inside the window):
    pixel integration first, optics blur second. (All are convolutions, so the order
    only matters through sampling.)

Signal
    A flash at the camera lights the retro-reflective disc, which returns the light to
    the camera. The disc's image has a uniform surface brightness (DN per fully covered
    pixel, the noiseless peak of a resolved image)

        B = scale * R(theta) / Z**2

    with ``Z`` the range camera-to-target (m), ``theta`` the incidence (angle between
    the target's facing and the direction to the camera) and the sheeting's return

        R(theta) = cos(theta)**2                             for theta <= 60 deg,
        R(theta) = cos(theta)**2 * (75 deg - theta) / 15 deg  for 60 < theta < 75 deg,
        R(theta) = 0                                         beyond (not rendered).

    The total flux is ``B`` times the image area, ``pi a**2 f**2 cos(theta) / (Z**2
    cos(alpha)**3)`` px² (disc radius ``a``, focal length ``f`` in px, field angle
    ``alpha``), i.e. ``~ cos(theta) R(theta) / Z**4`` at a given field position; there
    is no vignetting or flash fall-off across the field. ``scale`` (DN m²) is the
    camera's exposure: by default it is set so that the brightest target on the sensor
    (reference targets included) peaks at ``peak_dn`` above the background in the
    reference geometry (auto-exposure), and it is kept fixed for later epochs
    (:class:`CameraPlan`).

Noise
    Every pixel holds a uniform background of ``background_dn`` (ambient light, in
    photo-electrons like the signal). Photo-electrons are Poisson with mean
    ``(background + signal) * gain``, read noise is Gaussian (``read_noise_e`` rms),
    the sum is clipped to ``[0, full_well_e]`` and converted to DN as
    ``floor(e / gain + 0.5)``, then clipped at 65535 and stored as uint16. Saturated
    pixels therefore sit exactly at :func:`saturation_dn`. Pixels without target signal
    are drawn from the exact distribution of that final value by inverse-CDF sampling
    (32-bit uniforms), which is ~5x faster than drawing the Poisson and normal parts.
    Every exposure of an epoch has the same geometry and independent noise.

Readout
    Full frames ``(n, H, W)`` for small sensors, or square ROIs (:class:`RoiFrames`)
    around each target's reference image position, the same origins in every epoch of
    a sequence (:class:`CameraPlan`); overlapping ROIs hold the same pixel values.

Only the targets a camera is responsible for (``MountedCamera.targets``) and the
reference targets are drawn; other targets that may be in view are not.

Examples
--------
>>> from dishsurf.telescope import load_telescope
>>> tel = load_telescope("generic-small")
>>> out = render_epoch(tel, cameras=["U01C1"], exposures=2, rng=1)
>>> out.frames["U01C1"].shape, out.frames["U01C1"].dtype.name
((2, 768, 1024), 'uint16')
>>> best = max(t.peak_dn for t in out.images if t.on_sensor)
>>> round(best, 6)
3000.0
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import ndimage, special, stats

from dishsurf.camera.defocus import blur_diameter_m
from dishsurf.errors import InputError
from dishsurf.photogrammetry.frames import RoiFrames
from dishsurf.simulate.atmosphere import Air, Weather, apparent_shift_m, sight_line_jitter_px

__all__ = [
    "DEFAULT_BACKGROUND_DN",
    "DEFAULT_PEAK_DN",
    "DEFAULT_PSF_SIGMA_PX",
    "DEFAULT_SUPERSAMPLE",
    "FULL_FRAME_MAX_PX",
    "MIN_ROI_PX",
    "ROI_IMAGE_FACTOR",
    "CameraPlan",
    "EpochRender",
    "ImageTruth",
    "SensorNoise",
    "TargetImage",
    "auto_exposure_scale",
    "expose",
    "plan_from_epoch",
    "plan_readout",
    "recorded_weather_fields",
    "render_camera",
    "render_epoch",
    "render_targets",
    "retro_return",
    "roi_layout",
    "saturation_dn",
    "use_roi_by_default",
]

DEFAULT_PEAK_DN = 3000.0
DEFAULT_BACKGROUND_DN = 100.0
DEFAULT_PSF_SIGMA_PX = 0.7
# Sub-pixels per axis of the rim pixels. A sub-pixel's footprint is taken as a
# straight-edged quadrilateral on the disc's plane; the error of that (the perspective
# and the lens bend it) falls as 1/s**2: ~2e-4 px of centroid at s = 1, ~1e-5 at 4 for
# a 40 mm disc at 2 m seen at 45 deg through a 4 mm lens.
DEFAULT_SUPERSAMPLE = 4
# Sensors above this many pixels are read out as ROIs by default (a 65 Mpx camera's
# 25 exposures would be 3 GB a camera).
FULL_FRAME_MAX_PX = 4_000_000
# Default ROI side: at least this, and at least ROI_IMAGE_FACTOR times the largest
# image diameter of the camera, so that an image can move by ~ its own size.
MIN_ROI_PX = 64
ROI_IMAGE_FACTOR = 2.5

_DN_MAX = 65535
_RETURN_FULL_DEG = 60.0
_RETURN_CUTOFF_DEG = 75.0
_PSF_TRUNCATE = 4.0  # sigma; the window margin holds the whole kernel
_MARGIN_PX = 2
_RIM_POINTS = 48
# A pixel is surely outside the disc when its nearest corner is farther than the disc
# radius plus half its footprint's diagonal; 5 % spare covers the footprint's
# curvature under lens distortion.
_FOOTPRINT_SPARE = 1.05


# --------------------------------------------------------------------------------------
# Photometry and the sensor.


def retro_return(theta_rad):
    """Return of the retro-reflective sheeting against incidence, 1 at normal incidence.

    ``cos(theta)**2`` up to 60 deg, then tapered linearly to 0 at 75 deg (see the
    module docstring).

    Parameters
    ----------
    theta_rad : array_like
        Incidence, rad (angle between the target's facing and the direction to the
        camera).

    Returns
    -------
    ndarray
        Dimensionless, in [0, 1].

    Examples
    --------
    >>> retro_return(np.radians([0.0, 60.0, 67.5, 80.0])).round(4).tolist()
    [1.0, 0.25, 0.0732, 0.0]
    """
    theta = np.asarray(theta_rad, dtype=float)
    deg = np.degrees(np.abs(theta))
    taper = np.clip((_RETURN_CUTOFF_DEG - deg) / (_RETURN_CUTOFF_DEG - _RETURN_FULL_DEG), 0.0, 1.0)
    return np.where(deg < _RETURN_CUTOFF_DEG, np.cos(theta) ** 2 * taper, 0.0)


@dataclass(frozen=True)
class SensorNoise:
    """The noise parameters of one camera's sensor.

    Parameters
    ----------
    gain_e_per_dn : float
        Electrons per DN.
    read_noise_e : float
        Read noise, electrons rms.
    full_well_e : float
        Full-well capacity, electrons.
    """

    gain_e_per_dn: float = 1.0
    read_noise_e: float = 5.0
    full_well_e: float = 10_000.0

    def __post_init__(self):
        for name in ("gain_e_per_dn", "full_well_e"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"{name} = {getattr(self, name)!r}: expected a positive number")
            object.__setattr__(self, name, v)
        r = float(self.read_noise_e)
        if not (math.isfinite(r) and r >= 0):
            raise InputError(f"read_noise_e = {self.read_noise_e!r}: expected a number >= 0")
        object.__setattr__(self, "read_noise_e", r)

    @classmethod
    def from_spec(cls, spec):
        """The noise of a :class:`~dishsurf.telescope.CameraSpec`."""
        return cls(spec.gain_e_per_dn, spec.read_noise_e, spec.full_well_e)


def saturation_dn(noise):
    """The value a saturated pixel holds: the full well in DN, at most 65535.

    Parameters
    ----------
    noise : SensorNoise
        The sensor.

    Returns
    -------
    int

    Examples
    --------
    >>> saturation_dn(SensorNoise(0.5, 5.0, 20000.0)), saturation_dn(SensorNoise(2.0, 5.0, 2e5))
    (40000, 65535)
    """
    return int(min(math.floor(noise.full_well_e / noise.gain_e_per_dn + 0.5), _DN_MAX))


def _electrons_to_dn(e, noise):
    e = np.clip(e, 0.0, noise.full_well_e)
    dn = np.floor(e / noise.gain_e_per_dn + 0.5)
    return np.minimum(dn, _DN_MAX).astype(np.uint16)


@functools.lru_cache(maxsize=64)
def _background_table(lam_e, read_e, gain, full_well_e):
    """Inverse-CDF tables of the final DN of a pixel with mean ``lam_e`` electrons.

    Returns ``(d0, bounds, guide, unsure)``: value ``d0 + i`` is drawn for a 32-bit
    uniform ``u`` with ``bounds[i-1] <= u < bounds[i]``; ``guide[u >> 16]`` is the
    first candidate value ``d0 + i``, the drawn one unless ``unsure[u >> 16]`` (a
    bound falls inside that 2**16-wide bin: a few hundred bins of 65536).
    """
    noise = SensorNoise(gain, read_e, full_well_e)
    d_sat = saturation_dn(noise)
    spread = math.sqrt(lam_e)
    k = np.arange(
        max(0, math.floor(lam_e - 12 * spread - 20)), math.ceil(lam_e + 12 * spread + 20) + 1
    )
    pmf = stats.poisson.pmf(k, lam_e) if lam_e > 0 else (k == 0).astype(float)
    e_lo, e_hi = k[0] - 9 * read_e - 1, k[-1] + 9 * read_e + 1
    d_lo = int(min(max(0, math.floor(e_lo / gain) - 1), d_sat))
    d_hi = int(min(max(d_lo, math.ceil(e_hi / gain) + 1), d_sat))
    d = np.arange(d_lo, d_hi + 1)
    # D <= d  <=>  electrons < gain (d + 1/2) (negatives clip to 0, so D = 0 holds them).
    bound_e = gain * (d + 0.5)
    cdf = np.empty(d.size)
    step = max(1, 2_000_000 // k.size)
    for start in range(0, d.size, step):
        b = bound_e[start : start + step, None] - k[None, :]
        if read_e > 0:
            below = special.ndtr(b / read_e)
        else:
            below = (b > 0).astype(float)
        cdf[start : start + step] = below @ pmf
    cdf[-1] = 1.0
    bounds = np.minimum(np.floor(np.maximum.accumulate(cdf) * 2.0**32), 2.0**32)
    bounds = bounds.astype(np.uint64)
    bounds[-1] = 2**32
    bins = np.arange(65536, dtype=np.uint64) << np.uint64(16)
    first = np.searchsorted(bounds, bins, "right")
    unsure = bounds[first] <= bins + np.uint64(65535)
    return d_lo, bounds, (first + d_lo).astype(np.uint16), unsure


def _draw_background(shape, lam_e, noise, rng):
    """Final uint16 values of pixels with ``lam_e`` mean electrons and no target."""
    d0, bounds, guide, unsure = _background_table(
        float(lam_e), noise.read_noise_e, noise.gain_e_per_dn, noise.full_well_e
    )
    u = rng.integers(0, 2**32, size=int(np.prod(shape)), dtype=np.uint32)
    high = u >> np.uint32(16)
    dn = guide[high]
    # Only where a bound falls inside the guide's bin (~0.1 % of pixels) can the
    # value be higher: walk up past the bounds there (rarely more than one step).
    todo = np.flatnonzero(unsure[high])
    while todo.size:
        todo = todo[bounds[dn[todo] - d0] <= u[todo]]
        dn[todo] += 1
    return dn.reshape(shape)


def expose(signal_dn, *, exposures, background_dn, noise, rng):
    """Noisy 16-bit exposures of a noiseless signal.

    Parameters
    ----------
    signal_dn : (h, w) array_like
        Noiseless target signal above the background, DN.
    exposures : int
        Number of exposures (independent noise).
    background_dn : float
        Uniform background, DN (photo-electrons: it has photon noise).
    noise : SensorNoise
        Gain, read noise and full well of the sensor.
    rng : numpy.random.Generator
        Source of the noise.

    Returns
    -------
    (exposures, h, w) uint16 ndarray

    Examples
    --------
    >>> out = expose(np.zeros((2, 3)), exposures=4, background_dn=100.0,
    ...              noise=SensorNoise(), rng=np.random.default_rng(0))
    >>> out.shape, out.dtype.name
    ((4, 2, 3), 'uint16')
    """
    sig = np.asarray(signal_dn, dtype=float)
    if sig.ndim != 2:
        raise InputError(f"signal_dn must be 2-D (h, w), got shape {sig.shape}")
    if not (math.isfinite(background_dn) and background_dn >= 0):
        raise InputError(f"background_dn = {background_dn!r}: expected a number >= 0")
    n = int(exposures)
    if n < 1:
        raise InputError(f"exposures = {exposures!r}: expected at least 1")
    gain = noise.gain_e_per_dn
    out = _draw_background((n, *sig.shape), background_dn * gain, noise, rng)
    mask = sig > 0
    if mask.any():
        lam = np.broadcast_to((background_dn + sig[mask]) * gain, (n, int(mask.sum())))
        e = rng.poisson(lam).astype(float)
        if noise.read_noise_e > 0:
            e += noise.read_noise_e * rng.standard_normal(e.shape)
        out[:, mask] = _electrons_to_dn(e, noise)
    return out


# --------------------------------------------------------------------------------------
# Geometry: one disc's noiseless image.


@dataclass(frozen=True)
class TargetImage:
    """The noiseless image of one target at unit exposure scale (1 DN m²).

    Attributes
    ----------
    uv_px : (2,) ndarray
        Projection of the disc centre (NaN behind the camera).
    range_m : float
        Camera centre to disc centre.
    incidence_rad : float
        Angle between the facing and the direction to the camera.
    brightness_per_m2 : float
        ``R(theta) / Z**2``: the surface brightness per unit exposure scale.
    diameter_px : float
        Largest extent of the projected rim (NaN when not projectable).
    u0, v0 : int
        Sensor pixel of ``coverage[0, 0]`` (the window is cut to the sensor).
    coverage : (h, w) ndarray or None
        Blurred covered fraction of each pixel (unit surface brightness); None when
        the target is not drawn (behind the camera, facing away, or off the sensor).
    clipped : bool
        Part of the blurred image falls outside the sensor.
    blur_px : float
        Diameter of the defocus disc it was blurred with, px (0: in focus).
    """

    uv_px: np.ndarray
    range_m: float
    incidence_rad: float
    brightness_per_m2: float
    diameter_px: float
    u0: int = 0
    v0: int = 0
    coverage: np.ndarray | None = field(default=None, repr=False)
    clipped: bool = False
    blur_px: float = 0.0

    @property
    def drawn(self):
        """Whether the target left any light on the sensor."""
        return self.coverage is not None

    @property
    def peak(self):
        """Noiseless peak per unit exposure scale (0 when not drawn)."""
        return self.brightness_per_m2 * float(self.coverage.max()) if self.drawn else 0.0

    @property
    def flux(self):
        """Noiseless total signal per unit exposure scale (0 when not drawn)."""
        return self.brightness_per_m2 * float(self.coverage.sum()) if self.drawn else 0.0

    @property
    def centroid_px(self):
        """Intensity-weighted centroid ``(u, v)`` of the window on the sensor (NaN if none)."""
        if not self.drawn or not self.coverage.sum() > 0:
            return np.array([np.nan, np.nan])
        h, w = self.coverage.shape
        total = self.coverage.sum()
        u = (self.coverage.sum(axis=0) @ np.arange(w)) / total + self.u0
        v = (self.coverage.sum(axis=1) @ np.arange(h)) / total + self.v0
        return np.array([u, v])


def _plane_basis(normal):
    a = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(normal, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(normal, e1)


def _disc_hits(camera, uv, centre, normal):
    """Points where the rays of pixels ``uv`` meet the disc's plane, relative to its centre.

    NaN rows for rays that miss the front of the plane or cannot be unprojected.
    """
    rays = camera.unproject(uv)
    q = np.array(camera.pose.centre_m) - centre
    nd = rays @ normal
    t = np.full(len(uv), np.nan)
    ok = nd < 0  # NaN compares False: failed rays stay NaN
    t[ok] = -(q @ normal) / nd[ok]
    return q + t[:, None] * rays


def _edge_disc_area(a, b, radius):
    """Signed area of the triangle (0, a, b) intersected with the disc |x| <= radius.

    ``a``, ``b``: (..., 2). The edge is split where it crosses the circle: the parts
    outside contribute circular sectors, the part inside a triangle.
    """
    d = b - a
    qa = np.einsum("...i,...i->...", d, d)
    qb = np.einsum("...i,...i->...", a, d)
    qc = np.einsum("...i,...i->...", a, a) - radius * radius
    disc = qb * qb - qa * qc
    ok = (disc > 0) & (qa > 0)
    root = np.sqrt(np.where(ok, disc, 0.0))
    den = np.where(ok, qa, 1.0)
    t1 = np.where(ok, np.clip((-qb - root) / den, 0.0, 1.0), 0.0)[..., None]
    t2 = np.where(ok, np.clip((-qb + root) / den, 0.0, 1.0), 0.0)[..., None]
    p, q = a + t1 * d, a + t2 * d

    def cross(x, y):
        return x[..., 0] * y[..., 1] - x[..., 1] * y[..., 0]

    def sector(x, y):
        return 0.5 * radius * radius * np.arctan2(cross(x, y), np.einsum("...i,...i->...", x, y))

    return sector(a, p) + 0.5 * cross(p, q) + sector(q, b)


def _quad_disc_fraction(quads, radius):
    """Fraction of each quadrilateral (..., 4, 2) inside the disc about the origin.

    Exact for straight-edged footprints; non-finite corners give 0.
    """
    nxt = np.roll(quads, -1, axis=-2)
    inside = _edge_disc_area(quads, nxt, radius).sum(axis=-1)
    area = 0.5 * (quads[..., 0] * nxt[..., 1] - quads[..., 1] * nxt[..., 0]).sum(axis=-1)
    good = np.isfinite(inside) & np.isfinite(area) & (area != 0)
    frac = np.where(good, inside / np.where(good, area, 1.0), 0.0)
    return np.clip(frac, 0.0, 1.0)


_DEFOCUS_SUBSAMPLE = 8


@functools.lru_cache(maxsize=256)
def _defocus_kernel(diameter_px):
    """A uniform disc of ``diameter_px``, pixel-integrated (8 x 8 sub-samples), sum 1."""
    half = math.ceil(diameter_px / 2.0) + 1
    s = _DEFOCUS_SUBSAMPLE
    sub = (np.arange(s) + 0.5) / s - 0.5
    axis = (np.arange(-half, half + 1)[:, None] + sub[None, :]).ravel()
    inside = (axis[:, None] ** 2 + axis[None, :] ** 2) <= (diameter_px / 2.0) ** 2
    n = 2 * half + 1
    k = inside.reshape(n, s, n, s).mean(axis=(1, 3))
    if not k.sum() > 0:  # a disc smaller than a sub-sample: a point
        k = np.zeros((n, n))
        k[half, half] = 1.0
    return k / k.sum()


def _render_disc(camera, centre, normal, radius, *, sigma, supersample, blur_px=0.0):
    """Blurred coverage window of one disc cut to the sensor: (u0, v0, cov, clipped, size).

    ``blur_px``: diameter of the defocus disc convolved before the Gaussian PSF.
    """
    width, height = camera.intrinsics.width_px, camera.intrinsics.height_px
    e1, e2 = _plane_basis(normal)
    phi = np.linspace(0.0, 2.0 * np.pi, _RIM_POINTS, endpoint=False)
    rim = centre + radius * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
    uv_rim = camera.project(rim)
    if not np.all(np.isfinite(uv_rim)):
        return None
    size = float(np.ptp(uv_rim, axis=0).max())
    defocus = blur_px > 0
    pad = math.ceil(_PSF_TRUNCATE * sigma) + _MARGIN_PX
    if defocus:
        pad += math.ceil(blur_px / 2.0) + 1
    # The window reaches `pad` beyond the sensor so that the blur at the edge is right.
    u_lo = max(math.floor(uv_rim[:, 0].min()) - pad, -pad)
    u_hi = min(math.ceil(uv_rim[:, 0].max()) + pad, width - 1 + pad)
    v_lo = max(math.floor(uv_rim[:, 1].min()) - pad, -pad)
    v_hi = min(math.ceil(uv_rim[:, 1].max()) + pad, height - 1 + pad)
    if u_lo > min(u_hi, width - 1) or v_lo > min(v_hi, height - 1) or u_hi < 0 or v_hi < 0:
        return None
    nu, nv = u_hi - u_lo + 1, v_hi - v_lo + 1

    # Pixel corners on the disc's plane: whole pixels inside or outside are classified
    # from them; the rim pixels' footprints are intersected with the disc exactly.
    cu, cv = np.meshgrid(np.arange(nu + 1) + (u_lo - 0.5), np.arange(nv + 1) + (v_lo - 0.5))
    hit = _disc_hits(camera, np.column_stack([cu.ravel(), cv.ravel()]), centre, normal)
    hit = hit.reshape(nv + 1, nu + 1, 3)
    r = np.linalg.norm(hit, axis=2)
    corners = np.stack([r[:-1, :-1], r[:-1, 1:], r[1:, :-1], r[1:, 1:]])
    diag = np.maximum(
        np.linalg.norm(hit[:-1, :-1] - hit[1:, 1:], axis=2),
        np.linalg.norm(hit[:-1, 1:] - hit[1:, :-1], axis=2),
    )
    # max/min propagate NaN, and NaN compares False: such pixels count as rim pixels.
    inside = corners.max(axis=0) <= radius
    outside = corners.min(axis=0) - 0.5 * _FOOTPRINT_SPARE * diag >= radius
    cov = inside.astype(float)
    iv, iu = np.nonzero(~(inside | outside))
    if iv.size:
        s = int(supersample)
        if s == 1:
            xy = np.stack([hit @ e1, hit @ e2], axis=-1)
            quads = np.stack(
                [xy[iv, iu], xy[iv, iu + 1], xy[iv + 1, iu + 1], xy[iv + 1, iu]], axis=1
            )
            cov[iv, iu] = _quad_disc_fraction(quads, radius)
        else:
            # Sub-pixel corners of every rim pixel: (m, s + 1, s + 1).
            off = np.arange(s + 1) / s - 0.5
            su = (u_lo + iu)[:, None, None] + off[None, None, :]
            sv = (v_lo + iv)[:, None, None] + off[None, :, None]
            su, sv = np.broadcast_arrays(su, sv)
            sub = _disc_hits(camera, np.column_stack([su.ravel(), sv.ravel()]), centre, normal)
            sub = sub.reshape(iv.size, s + 1, s + 1, 3)
            xy = np.stack([sub @ e1, sub @ e2], axis=-1)
            quads = np.stack(
                [xy[:, :-1, :-1], xy[:, :-1, 1:], xy[:, 1:, 1:], xy[:, 1:, :-1]], axis=-2
            )
            cov[iv, iu] = _quad_disc_fraction(quads, radius).reshape(iv.size, -1).mean(axis=1)
    if defocus:
        # Imported here: scipy.signal costs ~0.1 s of cpu to load, and only a
        # defocused camera needs it.
        from scipy import signal

        # An odd, centred kernel with "same": the image does not move.
        cov = np.clip(
            signal.fftconvolve(cov, _defocus_kernel(float(blur_px)), mode="same"), 0, None
        )
    if sigma > 0:
        cov = ndimage.gaussian_filter(cov, sigma, mode="constant", cval=0.0, truncate=_PSF_TRUNCATE)

    # Cut to the sensor.
    a_u, b_u = max(u_lo, 0), min(u_hi, width - 1)
    a_v, b_v = max(v_lo, 0), min(v_hi, height - 1)
    cut = cov[a_v - v_lo : b_v - v_lo + 1, a_u - u_lo : b_u - u_lo + 1]
    total = cov.sum()
    kept = cut.sum()
    if not kept > 0:
        return None
    clipped = bool(kept < total * (1.0 - 1e-9))
    return a_u, a_v, np.ascontiguousarray(cut), clipped, size


def _validated_targets(xyz_m, facing, diameter_m):
    xyz = np.asarray(xyz_m, dtype=float)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or not np.all(np.isfinite(xyz)):
        raise InputError(f"target positions must be a finite (K, 3) array, got shape {xyz.shape}")
    fac = np.asarray(facing, dtype=float)
    try:
        fac = np.broadcast_to(fac, xyz.shape)
        diam = np.broadcast_to(np.asarray(diameter_m, dtype=float), (len(xyz),))
    except ValueError:
        raise InputError("facing must be (K, 3) and diameter_m K values or one") from None
    norm = np.linalg.norm(fac, axis=1)
    if not np.all(np.isfinite(norm) & (norm > 0)):
        raise InputError("facing vectors must be finite and non-zero")
    if not np.all(np.isfinite(diam) & (diam > 0)):
        raise InputError("target diameters must be positive")
    return xyz, fac / norm[:, None], diam


def render_targets(
    camera,
    xyz_m,
    facing,
    diameter_m,
    *,
    psf_sigma_px=DEFAULT_PSF_SIGMA_PX,
    supersample=DEFAULT_SUPERSAMPLE,
    f_number=None,
    focus_distance_m=None,
):
    """Noiseless images of discs seen by one camera, at unit exposure scale.

    Parameters
    ----------
    camera : dishsurf.camera.model.Camera
        The camera as it is at this epoch (drift applied).
    xyz_m : (K, 3) array_like
        Disc centres, dish frame, m.
    facing : (K, 3) or (3,) array_like
        Direction each face points (normalised here).
    diameter_m : float or (K,) array_like
        Disc diameters, m.
    psf_sigma_px : float
        Gaussian PSF sigma, px; 0 for none.
    supersample : int
        Sub-pixels per axis of the pixels on a disc's rim (their footprints are
        intersected with the disc exactly).
    f_number, focus_distance_m : float, optional
        The lens's f-number and focus distance (m): each disc is blurred by its
        circle of confusion (:func:`dishsurf.camera.defocus.blur_diameter_m`) before
        the PSF. None (either): in focus at every distance.

    Returns
    -------
    list of TargetImage
        One per disc, in order.
    """
    xyz, fac, diam = _validated_targets(xyz_m, facing, diameter_m)
    sigma = float(psf_sigma_px)
    if not (math.isfinite(sigma) and sigma >= 0):
        raise InputError(f"psf_sigma_px = {psf_sigma_px!r}: expected a number >= 0")
    if int(supersample) != supersample or supersample < 1:
        raise InputError(f"supersample = {supersample!r}: expected a positive integer")
    uv = camera.project(xyz)
    to_cam = np.array(camera.pose.centre_m) - xyz
    rng_m = np.linalg.norm(to_cam, axis=1)
    cos_inc = np.einsum("ij,ij->i", fac, to_cam) / rng_m
    theta = np.arccos(np.clip(cos_inc, -1.0, 1.0))
    bright = retro_return(theta) / rng_m**2
    intr = camera.intrinsics
    blur = (
        blur_diameter_m(
            camera.depth_m(xyz),
            focal_length_m=intr.focal_length_m,
            f_number=f_number,
            focus_distance_m=focus_distance_m,
        )
        / intr.pixel_size_m
    )
    out = []
    for k in range(len(xyz)):
        b = float(blur[k]) if np.isfinite(blur[k]) else 0.0
        common = dict(
            uv_px=uv[k], range_m=float(rng_m[k]), incidence_rad=float(theta[k]),
            brightness_per_m2=float(bright[k]), blur_px=b,
        )  # fmt: skip
        disc = None
        if bright[k] > 0 and np.all(np.isfinite(uv[k])):
            disc = _render_disc(
                camera,
                xyz[k],
                fac[k],
                diam[k] / 2.0,
                sigma=sigma,
                supersample=supersample,
                blur_px=b,
            )
        if disc is None:
            out.append(
                TargetImage(**common, diameter_px=_diameter_px(camera, xyz[k], fac[k], diam[k]))
            )
            continue
        u0, v0, cov, clipped, size = disc
        out.append(
            TargetImage(**common, diameter_px=size, u0=u0, v0=v0, coverage=cov, clipped=clipped)
        )
    return out


def _diameter_px(camera, centre, normal, diameter):
    e1, e2 = _plane_basis(normal)
    phi = np.linspace(0.0, 2.0 * np.pi, _RIM_POINTS, endpoint=False)
    rim = centre + diameter / 2 * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
    uv = camera.project(rim)
    return float(np.ptp(uv, axis=0).max()) if np.all(np.isfinite(uv)) else float("nan")


def auto_exposure_scale(images, *, peak_dn=DEFAULT_PEAK_DN, on_sensor=None):
    """Exposure scale (DN m²) that makes the brightest image peak at ``peak_dn``.

    Parameters
    ----------
    images : sequence of TargetImage
        The camera's images in the reference geometry.
    peak_dn : float
        Wanted noiseless peak above the background, DN.
    on_sensor : sequence of bool, optional
        Which images count (default: those whose centre projects onto the sensor);
        when none is drawn, the brightest drawn image counts, and with none at all the
        scale is ``peak_dn`` (1 m⁻² brightness).

    Returns
    -------
    float
    """
    if not (math.isfinite(peak_dn) and peak_dn > 0):
        raise InputError(f"peak_dn = {peak_dn!r}: expected a positive number")
    flags = [True] * len(images) if on_sensor is None else list(on_sensor)
    peaks = [im.peak for im, f in zip(images, flags, strict=True) if f and im.peak > 0]
    if not peaks:
        peaks = [im.peak for im in images if im.peak > 0]
    return float(peak_dn / max(peaks)) if peaks else float(peak_dn)


# --------------------------------------------------------------------------------------
# Readout plans and frames.


@dataclass(frozen=True, eq=False)
class CameraPlan:
    """What stays fixed for one camera over a sequence of epochs.

    Attributes
    ----------
    exposure_scale_dn_m2 : float
        Surface brightness (DN per covered pixel) of a target at 1 m with ``R = 1``.
    roi_origins : (K, 2) int ndarray or None
        ``(u0, v0)`` of each ROI; None for full frames.
    roi_size_px : int or None
        Side of the square ROIs.
    """

    exposure_scale_dn_m2: float
    roi_origins: np.ndarray | None = None
    roi_size_px: int | None = None

    def __post_init__(self):
        s = float(self.exposure_scale_dn_m2)
        if not (math.isfinite(s) and s > 0):
            raise InputError(f"exposure scale {self.exposure_scale_dn_m2!r}: expected > 0")
        object.__setattr__(self, "exposure_scale_dn_m2", s)
        if (self.roi_origins is None) != (self.roi_size_px is None):
            raise InputError("an ROI plan needs both roi_origins and roi_size_px")
        if self.roi_origins is not None:
            o = np.asarray(self.roi_origins)
            if o.size == 0:
                o = o.reshape(0, 2)
            if o.ndim != 2 or o.shape[1] != 2:
                raise InputError(f"roi_origins must be (K, 2), got shape {o.shape}")
            o = o.astype(np.int64)
            o.setflags(write=False)
            object.__setattr__(self, "roi_origins", o)
            object.__setattr__(self, "roi_size_px", int(self.roi_size_px))

    @property
    def roi(self):
        """Whether this camera is read out as ROIs."""
        return self.roi_origins is not None


def use_roi_by_default(width_px, height_px):
    """ROIs for sensors above :data:`FULL_FRAME_MAX_PX` pixels, full frames below.

    Parameters
    ----------
    width_px, height_px : int
        Sensor size.

    Returns
    -------
    bool
    """
    return width_px * height_px > FULL_FRAME_MAX_PX


def roi_layout(uv_px, diameter_px, *, width_px, height_px, roi_size_px=None):
    """Square ROIs centred on image positions, kept inside the sensor.

    Parameters
    ----------
    uv_px : (K, 2) array_like
        Image positions to centre on (reference epoch); off-sensor or NaN rows get no ROI.
    diameter_px : (K,) array_like
        Image diameters, for the default size.
    width_px, height_px : int
        Sensor size.
    roi_size_px : int, optional
        Side of the ROIs; default ``max(MIN_ROI_PX, ceil(ROI_IMAGE_FACTOR * largest
        diameter))``, at most the sensor's smaller side.

    Returns
    -------
    origins : (M, 2) int ndarray
    size : int
    """
    uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
    diam = np.asarray(diameter_px, dtype=float).reshape(-1)
    ok = (
        np.all(np.isfinite(uv), axis=1)
        & (uv[:, 0] >= -0.5)
        & (uv[:, 0] <= width_px - 0.5)
        & (uv[:, 1] >= -0.5)
        & (uv[:, 1] <= height_px - 0.5)
    )
    if roi_size_px is None:
        d = diam[ok & np.isfinite(diam)]
        size = max(MIN_ROI_PX, math.ceil(ROI_IMAGE_FACTOR * d.max())) if d.size else MIN_ROI_PX
    else:
        if int(roi_size_px) != roi_size_px or roi_size_px < 1:
            raise InputError(f"roi_size_px = {roi_size_px!r}: expected a positive integer")
        size = int(roi_size_px)
    size = min(size, width_px, height_px)
    lo = np.floor(uv[ok] - (size - 1) / 2.0 + 0.5).astype(np.int64)
    lo[:, 0] = np.clip(lo[:, 0], 0, width_px - size)
    lo[:, 1] = np.clip(lo[:, 1], 0, height_px - size)
    return lo.reshape(-1, 2), size


def _paint(canvas, u0, v0, images, scale):
    """Add the images' signal (DN) into ``canvas`` whose pixel [0, 0] is (u0, v0)."""
    h, w = canvas.shape
    for im in images:
        if not im.drawn:
            continue
        ch, cw = im.coverage.shape
        a_u, b_u = max(im.u0, u0), min(im.u0 + cw, u0 + w)
        a_v, b_v = max(im.v0, v0), min(im.v0 + ch, v0 + h)
        if a_u >= b_u or a_v >= b_v:
            continue
        part = im.coverage[a_v - im.v0 : b_v - im.v0, a_u - im.u0 : b_u - im.u0]
        canvas[a_v - v0 : b_v - v0, a_u - u0 : b_u - u0] += scale * im.brightness_per_m2 * part


def _shifted(im, duv):
    """``im`` moved on the sensor by ``duv`` px: whole pixels by its origin, the rest by
    bilinear interpolation, which moves the intensity centroid by exactly the fraction
    (and widens the image by ``f (1 - f)`` px^2 of variance per axis, ``f`` the fraction;
    an exposure's image is smeared by the air's faster motion too)."""
    if not im.drawn:
        return im
    whole = np.floor(duv)
    fu, fv = (float(x) for x in duv - whole)
    c = np.pad(im.coverage, ((0, 1), (0, 1)))
    c = (1.0 - fu) * c + fu * np.roll(c, 1, axis=1)
    c = (1.0 - fv) * c + fv * np.roll(c, 1, axis=0)
    return replace(im, u0=im.u0 + int(whole[0]), v0=im.v0 + int(whole[1]), coverage=c)


def _jittered_frames(camera, images, plan, shifts, **kw):
    """Frames whose exposure ``t`` draws every image moved by ``shifts[t]`` (n, K, 2) px."""
    parts = [
        _camera_frames(camera, [_shifted(im, d) for im, d in zip(images, dt, strict=True)],
                       plan, exposures=1, **kw)
        for dt in shifts
    ]  # fmt: skip
    if not plan.roi:
        return np.concatenate(parts, axis=0)
    windows = np.concatenate([p.windows for p in parts], axis=1)
    return RoiFrames(
        camera.id, plan.roi_origins.copy(), windows, parts[0].width_px, parts[0].height_px
    )


def _camera_frames(camera, images, plan, *, exposures, background_dn, noise, rng):
    width, height = camera.intrinsics.width_px, camera.intrinsics.height_px
    scale = plan.exposure_scale_dn_m2
    if not plan.roi:
        canvas = np.zeros((height, width))
        _paint(canvas, 0, 0, images, scale)
        return expose(
            canvas, exposures=exposures, background_dn=background_dn, noise=noise, rng=rng
        )
    size = plan.roi_size_px
    origins = plan.roi_origins
    windows = np.empty((len(origins), exposures, size, size), dtype=np.uint16)
    for k, (u0, v0) in enumerate(origins):
        canvas = np.zeros((size, size))
        _paint(canvas, int(u0), int(v0), images, scale)
        windows[k] = expose(
            canvas, exposures=exposures, background_dn=background_dn, noise=noise, rng=rng
        )
        # One sensor pixel read twice (overlapping ROIs) holds one value.
        for j in range(k):
            du, dv = int(origins[j, 0] - u0), int(origins[j, 1] - v0)
            a_u, b_u = max(0, du), min(size, du + size)
            a_v, b_v = max(0, dv), min(size, dv + size)
            if a_u < b_u and a_v < b_v:
                windows[k][:, a_v:b_v, a_u:b_u] = windows[j][
                    :, a_v - dv : b_v - dv, a_u - du : b_u - du
                ]
    return RoiFrames(camera.id, origins.copy(), windows, width, height)


def render_camera(
    camera,
    xyz_m,
    facing,
    diameter_m,
    *,
    noise,
    plan=None,
    roi=False,
    roi_size_px=None,
    exposures=1,
    peak_dn=DEFAULT_PEAK_DN,
    background_dn=DEFAULT_BACKGROUND_DN,
    psf_sigma_px=DEFAULT_PSF_SIGMA_PX,
    supersample=DEFAULT_SUPERSAMPLE,
    f_number=None,
    focus_distance_m=None,
    rng=None,
):
    """Frames of one camera: noiseless images, exposure, readout and noise.

    Parameters
    ----------
    camera : dishsurf.camera.model.Camera
        The camera at this epoch (drift applied).
    xyz_m : (K, 3) array_like
        Disc centres, m.
    facing : (K, 3) or (3,) array_like
        Directions the faces point.
    diameter_m : float or (K,) array_like
        Disc diameters, m.
    noise : SensorNoise
        The sensor's gain, read noise and full well.
    plan : CameraPlan, optional
        Exposure scale and ROIs to reuse; default: auto-exposure on these images and
        ROIs around these image positions (when ``roi``).
    roi : bool
        Read out ROIs instead of full frames (ignored when ``plan`` is given).
    roi_size_px : int, optional
        ROI side (see :func:`roi_layout`); ignored when ``plan`` is given.
    exposures : int
        Number of exposures.
    peak_dn : float
        Auto-exposure target, DN above the background.
    background_dn : float
        Background, DN.
    psf_sigma_px : float
        Gaussian PSF sigma, px.
    supersample : int
        Sub-pixels per axis on the rims.
    f_number, focus_distance_m : float, optional
        Depth of field (see :func:`render_targets`); None: in focus.
    rng : numpy.random.Generator or int, optional
        Noise source (or its seed).

    Returns
    -------
    frames : (n, H, W) uint16 ndarray or RoiFrames
    images : list of TargetImage
    plan : CameraPlan
    """
    rng = np.random.default_rng(rng)
    images = render_targets(
        camera,
        xyz_m,
        facing,
        diameter_m,
        psf_sigma_px=psf_sigma_px,
        supersample=supersample,
        f_number=f_number,
        focus_distance_m=focus_distance_m,
    )
    if plan is None:
        plan = _plan_from_images(camera, images, roi=roi, roi_size_px=roi_size_px, peak_dn=peak_dn)
    frames = _camera_frames(
        camera, images, plan, exposures=exposures, background_dn=background_dn, noise=noise, rng=rng
    )
    return frames, images, plan


def _as_bright_as(images, kinds, scale, peak_dn):
    """Reference targets dimmed (or brightened) to peak at ``peak_dn`` like the targets.

    A reference dot a few metres from the camera would saturate at the exposure of
    targets tens of metres away; a real one is made with a matching reflectance.
    """
    out = []
    for im, kind in zip(images, kinds, strict=True):
        if kind == "reference" and im.drawn and im.peak > 0:
            im = replace(im, brightness_per_m2=im.brightness_per_m2 * peak_dn / (scale * im.peak))
        out.append(im)
    return out


def _plan_from_images(camera, images, *, roi, roi_size_px, peak_dn, is_target=None):
    uv = np.array([im.uv_px for im in images]).reshape(-1, 2)
    on = camera.in_sensor(uv)
    # The exposure is set on the dish targets; the reference targets, close to the
    # camera, are made as bright by their own design (_as_bright_as).
    if is_target is not None and np.any(on & is_target):
        on = on & is_target
    scale = auto_exposure_scale(images, peak_dn=peak_dn, on_sensor=on)
    if not roi:
        return CameraPlan(scale)
    seen = np.array([im.brightness_per_m2 > 0 for im in images], dtype=bool)
    uv_roi = np.where(seen[:, None], uv, np.nan)
    # An ROI holds the blurred image, not only the sharp one.
    diam = np.array([im.diameter_px + im.blur_px for im in images])
    origins, size = roi_layout(
        uv_roi,
        diam,
        width_px=camera.intrinsics.width_px,
        height_px=camera.intrinsics.height_px,
        roi_size_px=roi_size_px,
    )
    return CameraPlan(scale, origins, size)


# --------------------------------------------------------------------------------------
# A whole epoch of a telescope.


@dataclass(frozen=True)
class ImageTruth:
    """The truth of one target in one camera at one epoch.

    Attributes
    ----------
    camera_id, target_id : str
    kind : str
        ``"target"`` or ``"reference"``.
    uv_px : (2,) tuple of float
        Projection of the disc centre by the (drifted) camera.
    centroid_px : (2,) tuple of float
        Noiseless intensity-weighted centroid of its rendered window on the sensor
        (what a centroid estimator should recover); NaN when not drawn.
    peak_dn, flux_dn : float
        Noiseless peak and total signal above the background, DN.
    on_sensor : bool
        The centre projects onto the sensor.
    clipped : bool
        Part of the image is cut off by the sensor edge or (ROI readout) by its ROI.
    roi : int or None
        Index of the ROI holding the image centre (ROI readout).
    range_m, incidence_deg : float
    """

    camera_id: str
    target_id: str
    kind: str
    uv_px: tuple
    centroid_px: tuple
    peak_dn: float
    flux_dn: float
    on_sensor: bool
    clipped: bool
    roi: int | None
    range_m: float
    incidence_deg: float

    def as_dict(self):
        """JSON-ready: NaN becomes None, units in the key names."""

        def num(x):
            return float(x) if math.isfinite(x) else None

        return {
            "camera": self.camera_id,
            "target": self.target_id,
            "kind": self.kind,
            "uv_px": [num(x) for x in self.uv_px],
            "centroid_px": [num(x) for x in self.centroid_px],
            "peak_dn": num(self.peak_dn),
            "flux_dn": num(self.flux_dn),
            "on_sensor": self.on_sensor,
            "clipped": self.clipped,
            "roi": self.roi,
            "range_m": num(self.range_m),
            "incidence_deg": num(self.incidence_deg),
        }


@dataclass(frozen=True)
class EpochRender:
    """One simulated epoch.

    Attributes
    ----------
    frames : dict
        Camera id -> ``(n, H, W)`` uint16 ndarray (full frames) or :class:`RoiFrames`.
    images : tuple of ImageTruth
        Every (camera, target) pair, cameras in telescope order.
    plan : dict
        Camera id -> :class:`CameraPlan`: pass it to the later epochs of a sequence.
    weather : dict
        The ``epoch.json`` weather fields (:data:`dishsurf.io.epoch.WEATHER_FIELDS`)
        of the air the epoch was drawn in, as its sensors recorded it
        (:func:`recorded_weather_fields`); empty without ``air``.
    """

    frames: dict
    images: tuple
    plan: dict
    weather: dict = field(default_factory=dict)


def _camera_targets(tel, mc):
    """Ids, kinds, design positions, facing and diameters a camera draws."""
    tt = tel.target_table
    rows = np.asarray(mc.targets, dtype=int)
    ids = [tt.ids[i] for i in rows]
    kinds = ["target"] * len(rows)
    xyz = [tt.xyz_m[rows]]
    fac = [tt.facing[rows]]
    diam = [np.full(len(rows), tel.targets.diameter_m)]
    centre = np.array(mc.camera.pose.centre_m)
    table = tel.reference_table
    for j in tel.references_seen(mc):
        p = table.xyz_m[j]
        ids.append(table.ids[j])
        kinds.append("reference")
        xyz.append(p[None])
        # A reference target faces the camera imaging it (a small dot on a bracket).
        fac.append((centre - p)[None])
        diam.append([table.diameter_m[j]])
    return ids, kinds, rows, np.vstack(xyz), np.vstack(fac), np.concatenate(diam)


def _roi_index(plan, uv):
    if not plan.roi or not np.all(np.isfinite(uv)):
        return None
    o = plan.roi_origins
    s = plan.roi_size_px
    inside = (
        (o[:, 0] - 0.5 <= uv[0])
        & (uv[0] < o[:, 0] + s - 0.5)
        & (o[:, 1] - 0.5 <= uv[1])
        & (uv[1] < o[:, 1] + s - 0.5)
    )
    hit = np.flatnonzero(inside)
    return int(hit[0]) if hit.size else None


def _clipped_by_roi(plan, im, k):
    if k is None:
        return True
    u0, v0 = plan.roi_origins[k]
    s = plan.roi_size_px
    h, w = im.coverage.shape
    a_u, b_u = max(im.u0, u0), min(im.u0 + w, u0 + s)
    a_v, b_v = max(im.v0, v0), min(im.v0 + h, v0 + s)
    if a_u >= b_u or a_v >= b_v:
        return True
    part = im.coverage[a_v - im.v0 : b_v - im.v0, a_u - im.u0 : b_u - im.u0].sum()
    return bool(part < im.coverage.sum() * (1.0 - 1e-9))


def plan_readout(
    telescope,
    *,
    roi=None,
    roi_size_px=None,
    peak_dn=DEFAULT_PEAK_DN,
    psf_sigma_px=DEFAULT_PSF_SIGMA_PX,
    supersample=DEFAULT_SUPERSAMPLE,
    cameras=None,
):
    """Exposure scales and ROIs of every camera from the reference geometry.

    The reference geometry is the undisplaced dish seen by the undrifted cameras;
    :func:`render_epoch` uses this plan when none is given, so every epoch of a
    sequence simulated with the same options shares it.

    Parameters
    ----------
    telescope : dishsurf.telescope.Telescope
        The telescope.
    roi : bool, optional
        ROIs or full frames; default by sensor size (:func:`use_roi_by_default`).
    roi_size_px : int, optional
        ROI side (default: see :func:`roi_layout`).
    peak_dn : float
        Auto-exposure target, DN above background.
    psf_sigma_px : float
        Gaussian PSF sigma, px.
    supersample : int
        Sub-pixels per axis on the rims.
    cameras : sequence of str, optional
        Camera ids (default: all).

    Returns
    -------
    dict
        Camera id -> :class:`CameraPlan`.
    """
    out = {}
    for mc in _selected(telescope, cameras):
        _, _, _, xyz, fac, diam = _camera_targets(telescope, mc)
        images = render_targets(
            mc.camera, xyz, fac, diam, psf_sigma_px=psf_sigma_px, supersample=supersample,
            **_lens(mc.spec),
        )  # fmt: skip
        out[mc.id] = _plan_from_images(
            mc.camera, images, roi=_roi_for(mc, roi), roi_size_px=roi_size_px, peak_dn=peak_dn
        )
    return out


def _lens(spec):
    """The depth-of-field keywords of :func:`render_targets` from a camera spec."""
    return {
        "f_number": getattr(spec, "f_number", None),
        "focus_distance_m": getattr(spec, "focus_distance_m", None),
    }


def _roi_for(mc, roi):
    if roi is not None:
        return bool(roi)
    return use_roi_by_default(mc.camera.intrinsics.width_px, mc.camera.intrinsics.height_px)


def _selected(tel, cameras):
    if cameras is None:
        return tel.cameras_mounted
    wanted = list(cameras)
    known = {mc.id for mc in tel.cameras_mounted}
    unknown = [c for c in wanted if c not in known]
    if unknown:
        raise InputError(f"no camera {unknown[0]!r} in telescope {tel.name}")
    return tuple(mc for mc in tel.cameras_mounted if mc.id in set(wanted))


def render_epoch(
    telescope,
    *,
    displacement_m=None,
    drift=None,
    plan=None,
    roi=None,
    roi_size_px=None,
    exposures=None,
    peak_dn=DEFAULT_PEAK_DN,
    background_dn=DEFAULT_BACKGROUND_DN,
    psf_sigma_px=DEFAULT_PSF_SIGMA_PX,
    supersample=DEFAULT_SUPERSAMPLE,
    cameras=None,
    as_built=None,
    air=None,
    rng=None,
):
    """Render every camera's frames of one epoch.

    Parameters
    ----------
    telescope : dishsurf.telescope.Telescope
        The telescope (targets, cameras and their sensors).
    displacement_m : (T, 3) array_like, optional
        Displacement of every target of ``telescope.target_table`` since the
        reference, dish frame, m (default none). Reference targets never move.
    drift : dict, optional
        Camera id -> :class:`~dishsurf.camera.drift.CameraDrift`; a camera renders with
        ``drift.apply(camera)`` (turned, scaled, and its mount shifted by ``translation_m``).
    plan : dict, optional
        Camera id -> :class:`CameraPlan` fixed over the sequence (from the reference
        epoch's :attr:`EpochRender.plan` or :func:`plan_from_epoch`); cameras without
        one get :func:`plan_readout`'s. A plan's readout (ROIs or full) wins over ``roi``.
    roi : bool, optional
        ROIs or full frames; default by sensor size (:func:`use_roi_by_default`).
    roi_size_px : int, optional
        ROI side for new plans (default: see :func:`roi_layout`).
    exposures : int, optional
        Exposures per camera (default: each camera spec's ``exposures``).
    peak_dn : float
        Auto-exposure target for new plans, DN above background.
    background_dn : float
        Background, DN.
    psf_sigma_px : float
        Gaussian PSF sigma, px.
    supersample : int
        Sub-pixels per axis on the rims.
    cameras : sequence of str, optional
        Camera ids to render (default: all).
    as_built : dict, optional
        Camera id -> :class:`~dishsurf.camera.model.Camera`: the camera as it really
        stands (a pose error the description does not know); it renders every epoch,
        ``drift`` on top, and sets new plans (exposure, ROIs). The targets, the
        reference targets included, stay where the description puts them. Default:
        the description's camera.
    air : dishsurf.simulate.atmosphere.Weather or Air, optional
        The air of this epoch (an ``Air``: its ``now``); default none (no
        refraction at all, not even the pressure's fall with height that any
        ``Weather`` holds, and frames bit for bit as without the option). Refraction
        draws every disc (targets and reference targets) where the camera sees it
        (:func:`~dishsurf.simulate.atmosphere.apparent_shift_m`); turbulence moves
        every image in every exposure by the jitter of simulated readings
        (:func:`~dishsurf.simulate.atmosphere.sight_line_jitter_px`, drawn from
        ``rng`` before the camera's noise). The truths' positions and centroids are
        the refracted ones, without the jitter.
    rng : numpy.random.Generator or int, optional
        Noise source (or its seed); cameras draw from it in telescope order.

    Returns
    -------
    EpochRender
    """
    rng = np.random.default_rng(rng)
    tt = telescope.target_table
    if displacement_m is None:
        disp = np.zeros_like(tt.xyz_m)
    else:
        disp = np.asarray(displacement_m, dtype=float)
        if disp.shape != tt.xyz_m.shape or not np.all(np.isfinite(disp)):
            raise InputError(
                f"displacement_m must be finite with shape {tt.xyz_m.shape} (one row per "
                f"target), got {disp.shape}"
            )
    if exposures is not None and (int(exposures) != exposures or exposures < 1):
        raise InputError(f"exposures = {exposures!r}: expected a positive integer")
    drift = dict(drift or {})
    plan = dict(plan or {})
    as_built = dict(as_built or {})
    weather = _weather_of(air)
    still = not np.any(disp)
    frames, truths, plans = {}, [], {}
    for mc in _selected(telescope, cameras):
        ids, kinds, rows, xyz, fac, diam = _camera_targets(telescope, mc)
        moved = xyz.copy()
        moved[: len(rows)] += disp[rows]
        d = drift.get(mc.id)
        built = as_built.get(mc.id, mc.camera)
        cam = d.apply(built) if d is not None else built
        lens = _lens(mc.spec)
        if weather is not None:
            moved = moved + apparent_shift_m(weather, cam.pose.centre_m, moved)
        images = render_targets(
            cam, moved, fac, diam, psf_sigma_px=psf_sigma_px, supersample=supersample, **lens
        )
        p = plan.get(mc.id)
        if p is None:
            if still and d is None:
                ref_images = images
            else:
                ref_images = render_targets(
                    built, xyz, fac, diam, psf_sigma_px=psf_sigma_px, supersample=supersample,
                    **lens,
                )  # fmt: skip
            p = _plan_from_images(
                built,
                ref_images,
                roi=_roi_for(mc, roi),
                roi_size_px=roi_size_px,
                peak_dn=peak_dn,
                is_target=np.array([k == "target" for k in kinds], dtype=bool),
            )
        images = _as_bright_as(images, kinds, p.exposure_scale_dn_m2, peak_dn)
        n = mc.spec.exposures if exposures is None else int(exposures)
        kw = dict(background_dn=background_dn, noise=SensorNoise.from_spec(mc.spec), rng=rng)
        if weather is not None and weather.turbulence_px > 0:
            shifts = sight_line_jitter_px(rng, cam.pose.centre_m, moved, n, weather)
            frames[mc.id] = _jittered_frames(cam, images, p, shifts, **kw)
        else:
            frames[mc.id] = _camera_frames(cam, images, p, exposures=n, **kw)
        plans[mc.id] = p
        on = cam.in_sensor(np.array([im.uv_px for im in images]).reshape(-1, 2))
        scale = p.exposure_scale_dn_m2
        for k, im in enumerate(images):
            roi_k = _roi_index(p, im.uv_px)
            clipped = im.clipped or (p.roi and im.drawn and _clipped_by_roi(p, im, roi_k))
            truths.append(
                ImageTruth(
                    camera_id=mc.id,
                    target_id=ids[k],
                    kind=kinds[k],
                    uv_px=tuple(float(x) for x in im.uv_px),
                    centroid_px=tuple(float(x) for x in im.centroid_px),
                    peak_dn=scale * im.peak,
                    flux_dn=scale * im.flux,
                    on_sensor=bool(on[k]),
                    clipped=bool(clipped),
                    roi=roi_k,
                    range_m=im.range_m,
                    incidence_deg=math.degrees(im.incidence_rad),
                )
            )
    return EpochRender(frames, tuple(truths), plans, recorded_weather_fields(air))


def recorded_weather_fields(air):
    """The ``epoch.json`` weather fields of an epoch drawn in ``air``, as recorded.

    The gradients the sensors read (an :class:`~dishsurf.simulate.atmosphere.Air`'s
    ``recorded_now``, with their error, else the truth) and their 1-sigma per
    component (``gradient_sigma_k_per_m``; 0 for a bare ``Weather``): what the
    measurement corrects refraction by
    (:func:`~dishsurf.photogrammetry.refraction.recorded_weather`, which takes the
    local vertical from the epoch's ``elevation_deg``: draw a vertical gradient along
    :func:`~dishsurf.photogrammetry.refraction.local_up` of it). The turbulence is
    not recorded: the measurement estimates it from the exposures. The recorded air's
    ``temperature_c`` and ``pressure_hpa`` go with them (``dn/dT`` scales as
    ``P / T^2``).

    Parameters
    ----------
    air : Weather or Air or None
        As :func:`render_epoch` takes it.

    Returns
    -------
    dict
        Empty for None.

    Examples
    --------
    >>> recorded_weather_fields(Weather(vertical_gradient_k_per_m=0.1))["vertical_gradient_k_per_m"]
    0.1
    """
    weather = _weather_of(air)
    if weather is None:
        return {}
    recorded, sigma = weather, 0.0
    if isinstance(air, Air):
        recorded, sigma = air.recorded_now or air.now, air.gradient_sigma_k_per_m
    return {
        "vertical_gradient_k_per_m": float(recorded.vertical_gradient_k_per_m),
        "radial_gradient_k_per_m": float(recorded.radial_gradient_k_per_m),
        "gradient_sigma_k_per_m": float(sigma),
        "temperature_c": float(recorded.temperature_c),
        "pressure_hpa": float(recorded.pressure_hpa),
    }


def _weather_of(air):
    """The :class:`~dishsurf.simulate.atmosphere.Weather` of ``air`` (an Air's now), or None."""
    if air is None:
        return None
    if isinstance(air, Air):
        return air.now
    if not isinstance(air, Weather):
        raise InputError(f"air must be an atmosphere.Weather or Air, got {type(air).__name__}")
    return air


def plan_from_epoch(epoch):
    """The plans of a written reference epoch (:func:`dishsurf.io.epoch.read_epoch`).

    Parameters
    ----------
    epoch : dishsurf.io.epoch.Epoch
        A simulated epoch: its ``epoch.json`` camera entries carry
        ``exposure_scale_dn_m2``; ROI cameras give their origins and ROI size.

    Returns
    -------
    dict
        Camera id -> :class:`CameraPlan`, for the cameras that were read.

    Raises
    ------
    InputError
        A camera entry without an exposure scale (not a simulated epoch).
    """
    out = {}
    for cam_id, src in epoch.sources.items():
        entry = epoch.cameras.get(cam_id, {})
        scale = entry.get("exposure_scale_dn_m2")
        if not isinstance(scale, int | float) or isinstance(scale, bool):
            raise InputError(
                f"camera {cam_id} of {epoch.path}: no exposure_scale_dn_m2 "
                "(only simulated epochs carry it)"
            )
        if isinstance(src, RoiFrames):
            out[cam_id] = CameraPlan(float(scale), np.asarray(src.origins), src.windows.shape[-1])
        else:
            out[cam_id] = CameraPlan(float(scale))
    return out
