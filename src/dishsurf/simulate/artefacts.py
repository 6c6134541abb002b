"""Glints and partial occlusions injected into rendered target images, with their truth.

A flash glints off a wet panel beside a target, or off the target's own wet face; a feed
leg's shadow or a passing person hides part of a disc. Either moves the centroid of the
target's image with no flag from the centroiding alone. This module adds them to the
noiseless images of :func:`dishsurf.simulate.frames.render_targets`
(:class:`~dishsurf.simulate.frames.TargetImage`, coverage in units of the disc's surface
brightness) and records, for each, which target, which kind and the true centroid shift
it causes against the clean image.

Kinds
    ``glint-spot``: a specular point, a pixel-integrated Gaussian of the PSF's sigma, on
    the disc or up to 2 px beyond its rim; peak log-uniform in 0.03-10 times the disc's
    surface brightness.
    ``glint-streak``: a bright line of the PSF's width beside the disc, 3 px to a
    diameter long, its nearest point 1 px inside to 3 px outside the rim; peak
    log-uniform in 0.03-3 times the disc's.
    ``shadow-edge``: a straight shadow edge across the disc at a uniform distance within
    the radius from its centre, in a random direction; the far side is dark.
    ``occluder``: a dark round object (0.3-2 target radii) anywhere from the disc's
    centre to just touching its rim: covers part or all of the disc.

Approximations, stated: the occluders' edges are blurred by the PSF and multiply the
already blurred disc image, where an exact render would blur the masked disc (the two
differ only where the edge crosses the rim, within ~1 PSF sigma); glints add light that
the retro-reflective return does not (they are not retro-reflected, so they ignore the
target's incidence). The truth is the intensity-weighted centroid of the whole noiseless
window, as :attr:`TargetImage.centroid_px` measures it.

Examples
--------
>>> import numpy as np
>>> from dishsurf.camera.model import Camera, Intrinsics, pose_from_aim
>>> from dishsurf.simulate.frames import render_targets
>>> cam = Camera(Intrinsics(focal_length_m=0.05, pixel_size_m=5e-6, width_px=400,
...              height_px=300), pose_from_aim([0, 0, 0], [0, 0, 1], up=(0, -1, 0)), id="T")
>>> clean = render_targets(cam, [[0.0, 0.0, 10.0]], [0.0, 0.0, -1.0], 0.01)[0]
>>> dirty, truth = inject(clean, "shadow-edge", rng=np.random.default_rng(2))
>>> truth.kind, 0.0 < truth.flux_ratio < 1.0, bool(np.hypot(*truth.shift_px) > 0.01)
('shadow-edge', True, True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.special import erf, erfc

from dishsurf.errors import InputError
from dishsurf.simulate.frames import DEFAULT_PSF_SIGMA_PX, expose

__all__ = [
    "GLINT_KINDS",
    "KINDS",
    "OCCLUSION_KINDS",
    "ArtefactWindows",
    "Injection",
    "edge_transmission",
    "glint_spot",
    "glint_streak",
    "inject",
    "occluder_transmission",
    "render_windows",
]

GLINT_KINDS = ("glint-spot", "glint-streak")
OCCLUSION_KINDS = ("shadow-edge", "occluder")
KINDS = GLINT_KINDS + OCCLUSION_KINDS

# Ranges of the random parameters (module docstring). Log-uniform brightness: a glint
# is as likely to be 10 times too faint to matter as 10 times too bright to miss.
_SPOT_PEAK = (0.03, 10.0)  # x the disc's surface brightness
_STREAK_PEAK = (0.03, 3.0)
_SPOT_BEYOND_RIM_PX = 2.0
_STREAK_GAP_PX = (-1.0, 3.0)  # nearest point of the streak from the rim, px
_OCCLUDER_RADII = (0.3, 2.0)  # x the target's image radius
# Sub-pixels per axis for the streak's pixel integration.
_STREAK_SUBSAMPLE = 4


@dataclass(frozen=True)
class Injection:
    """The truth of one injected artefact.

    Attributes
    ----------
    target : int
        Index of the target (in the list of images given).
    kind : str
        One of :data:`KINDS`.
    shift_px : (2,) ndarray
        Noiseless centroid ``(u, v)`` of the image with the artefact minus that of the
        clean image, px; NaN when nothing of the target is left.
    flux_ratio : float
        Noiseless flux with the artefact over the clean flux.
    """

    target: int
    kind: str
    shift_px: np.ndarray
    flux_ratio: float


def _grid(shape):
    h, w = shape
    return np.mgrid[0:h, 0:w].astype(float)[::-1]  # (u, v), each (h, w)


def glint_spot(shape, centre_uv, *, peak, sigma_px=DEFAULT_PSF_SIGMA_PX):
    """A point glint: a pixel-integrated Gaussian of sigma ``sigma_px``.

    Parameters
    ----------
    shape : (h, w)
        Window shape, px.
    centre_uv : (2,) array_like
        Spot centre in window pixels (pixel centres at integers).
    peak : float
        Surface brightness at the centre before pixel integration (the coverage unit).
    sigma_px : float
        Gaussian sigma, px (> 0).

    Returns
    -------
    (h, w) ndarray
        Added signal; its sum is ``2 pi sigma^2 peak`` when it lies inside.
    """
    if not sigma_px > 0:
        raise InputError(f"sigma_px = {sigma_px!r}: expected a positive number")
    h, w = shape
    s = math.sqrt(2.0) * sigma_px

    def profile(n, c):
        edges = np.arange(n + 1) - 0.5 - c
        return 0.5 * np.diff(erf(edges / s))

    gu, gv = profile(w, centre_uv[0]), profile(h, centre_uv[1])
    return 2.0 * math.pi * sigma_px**2 * peak * np.outer(gv, gu)


def glint_streak(shape, start_uv, end_uv, *, peak, sigma_px=DEFAULT_PSF_SIGMA_PX):
    """A line glint from ``start_uv`` to ``end_uv`` with a Gaussian cross-section.

    Each pixel is the mean of :data:`_STREAK_SUBSAMPLE` ^ 2 samples of
    ``peak exp(-d^2 / (2 sigma^2))``, ``d`` the distance to the segment.

    Parameters
    ----------
    shape : (h, w)
        Window shape, px.
    start_uv, end_uv : (2,) array_like
        Ends of the segment, window px.
    peak : float
        Brightness on the line (the coverage unit).
    sigma_px : float
        Gaussian sigma across it, px (> 0).

    Returns
    -------
    (h, w) ndarray
    """
    if not sigma_px > 0:
        raise InputError(f"sigma_px = {sigma_px!r}: expected a positive number")
    n = _STREAK_SUBSAMPLE
    h, w = shape
    a, b = np.asarray(start_uv, float), np.asarray(end_uv, float)
    out = np.zeros((h, w))
    # Only the segment's box grown by 5 sigma holds light (exp(-12.5) ~ 4e-6 beyond).
    lo = np.clip(np.floor(np.minimum(a, b) - 5.0 * sigma_px), 0, [w, h]).astype(int)
    hi = np.clip(np.ceil(np.maximum(a, b) + 5.0 * sigma_px) + 1, 0, [w, h]).astype(int)
    if np.any(hi <= lo):
        return out
    sub = (np.arange(n) + 0.5) / n - 0.5
    v, u = np.mgrid[lo[1] : hi[1], lo[0] : hi[0]].astype(float)
    su = u[..., None, None] + sub[None, None, None, :]
    sv = v[..., None, None] + sub[None, None, :, None]
    ab = b - a
    t = ((su - a[0]) * ab[0] + (sv - a[1]) * ab[1]) / max(float(ab @ ab), 1e-12)
    t = np.clip(t, 0.0, 1.0)
    d2 = (su - a[0] - t * ab[0]) ** 2 + (sv - a[1] - t * ab[1]) ** 2
    out[lo[1] : hi[1], lo[0] : hi[0]] = peak * np.exp(-d2 / (2.0 * sigma_px**2)).mean(axis=(2, 3))
    return out


def edge_transmission(shape, point_uv, direction_uv, *, blur_px=DEFAULT_PSF_SIGMA_PX):
    """Light let through by a straight shadow edge: 1 on the lit side, 0 in the shadow.

    Parameters
    ----------
    shape : (h, w)
        Window shape, px.
    point_uv : (2,) array_like
        A point of the edge, window px.
    direction_uv : (2,) array_like
        Direction into the shadow, across the edge (normalised here).
    blur_px : float
        Gaussian blur of the edge, px (> 0).

    Returns
    -------
    (h, w) ndarray in [0, 1]
    """
    d = np.asarray(direction_uv, float)
    d = d / np.linalg.norm(d)
    gu, gv = _grid(shape)
    into = (gu - point_uv[0]) * d[0] + (gv - point_uv[1]) * d[1]
    return 0.5 * erfc(into / (math.sqrt(2.0) * blur_px))


def occluder_transmission(shape, centre_uv, radius_px, *, blur_px=DEFAULT_PSF_SIGMA_PX):
    """Light let through around a dark round object: 0 inside, 1 well outside.

    Parameters
    ----------
    shape : (h, w)
        Window shape, px.
    centre_uv : (2,) array_like
        Object centre, window px.
    radius_px : float
        Its radius, px.
    blur_px : float
        Gaussian blur of its edge, px (> 0).

    Returns
    -------
    (h, w) ndarray in [0, 1]
    """
    gu, gv = _grid(shape)
    r = np.hypot(gu - centre_uv[0], gv - centre_uv[1])
    return 0.5 * erfc((radius_px - r) / (math.sqrt(2.0) * blur_px))


def _padded(image, margin):
    """The image with its coverage padded by ``margin`` px of zeros on every side."""
    cov = np.pad(image.coverage, margin)
    return replace(image, coverage=cov, u0=image.u0 - margin, v0=image.v0 - margin)


def _log_uniform(rng, lo_hi):
    lo, hi = lo_hi
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def _unit(rng):
    phi = rng.uniform(0.0, 2.0 * np.pi)
    return np.array([np.cos(phi), np.sin(phi)])


def _artefact(kind, shape, centre, radius, rng, sigma):
    """``(added, transmission)`` of one random artefact around a disc in a window."""
    if kind == "glint-spot":
        at = centre + _unit(rng) * (radius + _SPOT_BEYOND_RIM_PX) * math.sqrt(rng.uniform())
        return glint_spot(shape, at, peak=_log_uniform(rng, _SPOT_PEAK), sigma_px=sigma), 1.0
    if kind == "glint-streak":
        out = _unit(rng)
        near = centre + out * (radius + rng.uniform(*_STREAK_GAP_PX))
        along = np.array([-out[1], out[0]]) * rng.uniform(3.0, max(3.0, 2.0 * radius))
        offset = rng.uniform(-1.0, 0.0)  # where along the streak its nearest point lies
        start, end = near + offset * along, near + (1.0 + offset) * along
        peak = _log_uniform(rng, _STREAK_PEAK)
        return glint_streak(shape, start, end, peak=peak, sigma_px=sigma), 1.0
    if kind == "shadow-edge":
        into = _unit(rng)
        point = centre + into * rng.uniform(-radius, radius)
        return 0.0, edge_transmission(shape, point, into, blur_px=sigma)
    if kind == "occluder":
        r_obj = radius * rng.uniform(*_OCCLUDER_RADII)
        at = centre + _unit(rng) * rng.uniform(0.0, radius + r_obj)
        return 0.0, occluder_transmission(shape, at, r_obj, blur_px=sigma)
    raise InputError(f"kind = {kind!r}: expected one of {', '.join(KINDS)}")


def inject(image, kind, *, rng, target=0, psf_sigma_px=DEFAULT_PSF_SIGMA_PX):
    """One random artefact of ``kind`` added to a rendered target image.

    Parameters
    ----------
    image : TargetImage
        A drawn image from :func:`~dishsurf.simulate.frames.render_targets`.
    kind : str
        One of :data:`KINDS`.
    rng : numpy.random.Generator
        Source of the artefact's random parameters.
    target : int, optional
        The target's index, recorded in the truth.
    psf_sigma_px : float, optional
        The PSF the image was rendered with: a glint's width and an edge's blur, px.

    Returns
    -------
    tuple
        ``(TargetImage, Injection)``: the image with the artefact (its window grown by
        the image's diameter plus 4 px each side, so that a glint beside it fits) and
        the truth.

    Raises
    ------
    InputError
        When the image is not drawn or ``kind`` is unknown.
    """
    if kind not in KINDS:
        raise InputError(f"kind = {kind!r}: expected one of {', '.join(KINDS)}")
    if not getattr(image, "drawn", False) or not image.coverage.sum() > 0:
        raise InputError("image: expected a drawn TargetImage (render_targets), got none")
    radius = 0.5 * float(image.diameter_px)
    grown = _padded(image, math.ceil(2.0 * radius) + 4)
    centre = grown.centroid_px - [grown.u0, grown.v0]
    added, transmission = _artefact(
        kind, grown.coverage.shape, centre, radius, rng, float(psf_sigma_px)
    )
    cov = grown.coverage * transmission + added
    dirty = replace(grown, coverage=cov)
    clean_flux = float(grown.coverage.sum())
    ratio = float(cov.sum()) / clean_flux
    # Nothing left of the target (a fully covering occluder): no centroid to shift.
    shift = dirty.centroid_px - grown.centroid_px if ratio > 1e-6 else np.full(2, np.nan)
    return dirty, Injection(int(target), kind, shift, ratio)


@dataclass(frozen=True)
class ArtefactWindows:
    """Noisy windows of a reference and an epoch, the epoch's with artefacts.

    Attributes
    ----------
    reference, epoch : (N, 1, h, w) uint16 ndarray
        One exposure of each window, for
        :func:`~dishsurf.photogrammetry.centroid.measure_windows`.
    true_offset_px : (N, 2) ndarray
        Clean epoch centroid minus clean reference centroid (the renderer's truth of
        the reading), px.
    injections : tuple
        :class:`Injection` of each window, None for a clean one.
    """

    reference: np.ndarray
    epoch: np.ndarray
    true_offset_px: np.ndarray
    injections: tuple


def _cut(image, u0, v0, size, scale):
    """The image's signal (DN) in the ``size`` px window whose [0, 0] is (u0, v0)."""
    out = np.zeros((size, size))
    ch, cw = image.coverage.shape
    a_u, b_u = max(image.u0, u0), min(image.u0 + cw, u0 + size)
    a_v, b_v = max(image.v0, v0), min(image.v0 + ch, v0 + size)
    if a_u < b_u and a_v < b_v:
        part = image.coverage[a_v - image.v0 : b_v - image.v0, a_u - image.u0 : b_u - image.u0]
        out[a_v - v0 : b_v - v0, a_u - u0 : b_u - u0] = scale * image.brightness_per_m2 * part
    return out


def render_windows(
    reference_images,
    epoch_images,
    trials,
    *,
    exposure_scale_dn_m2,
    window_px,
    background_dn,
    noise,
    rng,
    psf_sigma_px=DEFAULT_PSF_SIGMA_PX,
):
    """Window-level renders of targets in two epochs, artefacts injected in the epoch.

    Each trial is one window around a target's clean reference image, cut at the same
    sensor pixels in both epochs (as the epoch is measured around the reference
    positions), with independent noise in each.

    Parameters
    ----------
    reference_images, epoch_images : sequence of TargetImage
        The clean images of the same targets in the two epochs (``render_targets``).
    trials : sequence of (int, str or None)
        ``(target index, kind)`` per window; kind None for a clean window.
    exposure_scale_dn_m2 : float
        DN m^2 of the camera's exposure (``auto_exposure_scale``).
    window_px : int
        Side of the windows, px.
    background_dn : float
        Uniform background, DN.
    noise : SensorNoise
        The sensor.
    rng : numpy.random.Generator
        Source of the artefacts and of the noise.
    psf_sigma_px : float, optional
        As the images were rendered with.

    Returns
    -------
    ArtefactWindows
    """
    size = int(window_px)
    if size < 1:
        raise InputError(f"window_px = {window_px!r}: expected a positive whole number")
    signals, offsets, truths = [], [], []
    for k, kind in trials:
        clean_ref, clean_ep = reference_images[k], epoch_images[k]
        c_ref = clean_ref.centroid_px
        u0, v0 = (np.floor(c_ref + 0.5) - size // 2).astype(int)
        dirty, truth = clean_ep, None
        if kind is not None:
            dirty, truth = inject(clean_ep, kind, rng=rng, target=k, psf_sigma_px=psf_sigma_px)
        signals.append(_cut(clean_ref, u0, v0, size, exposure_scale_dn_m2))
        signals.append(_cut(dirty, u0, v0, size, exposure_scale_dn_m2))
        offsets.append(clean_ep.centroid_px - c_ref)
        truths.append(truth)
    n = len(truths)
    # All windows side by side in one strip: one call draws their independent noise.
    strip = np.concatenate(signals, axis=1) if n else np.zeros((size, 0))
    pixels = expose(strip, exposures=1, background_dn=background_dn, noise=noise, rng=rng)
    pixels = pixels.reshape(size, 2 * n, size).transpose(1, 0, 2).reshape(n, 2, 1, size, size)
    return ArtefactWindows(
        np.ascontiguousarray(pixels[:, 0]),
        np.ascontiguousarray(pixels[:, 1]),
        np.asarray(offsets, dtype=float).reshape(-1, 2),
        tuple(truths),
    )
