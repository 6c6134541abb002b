"""Finding target images on a whole frame (the reference epoch) or in a readout window.

Detection runs where no position is known yet: on the reference epoch, whose blobs
are then matched to the projected design targets (:mod:`.match`). Later epochs
measure around known positions with :func:`.centroid.measure_targets` and need no
detection; so does a large sensor read out in windows, where
:func:`detect_in_window` looks inside one window.

The frame's background is its median and its noise 1.4826 x MAD, robust while the
targets cover a small part of the frame; pixels more than ``threshold_sigma`` noise
sigmas above it form connected blobs (8-connectivity), and each blob of an allowed
area is measured again with the windowed centroid of :mod:`.centroid` (local
background, 4 sigma, I - threshold weights), which is far less biased than the
component's own centroid.

Examples
--------
Two Gaussian targets on a noise-free frame:

>>> import numpy as np
>>> v, u = np.mgrid[0:96, 0:128]
>>> frame = 100.0 + sum(
...     2000.0 * np.exp(-((u - uc) ** 2 + (v - vc) ** 2) / (2 * 2.0**2))
...     for uc, vc in [(30.25, 40.5), (90.0, 60.75)]
... )
>>> blobs = detect_blobs(frame)
>>> np.round(blobs.uv_px, 2).tolist()
[[30.25, 40.5], [90.0, 60.75]]
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from dishsurf.errors import InputError
from dishsurf.photogrammetry.centroid import (
    BORDER_PX,
    TargetFlag,
    measure_targets,
)
from dishsurf.photogrammetry.frames import ArrayFrames, FrameSource
from dishsurf.validate import positive_float

__all__ = ["Blobs", "detect_blobs", "detect_in_window"]

_MAD_TO_SIGMA = 1.482602218505602
_QUANTISATION_SIGMA_DN = math.sqrt(1.0 / 12.0)

# Refinement windows: at least twice the blob's extent (DESIGN.md s6) plus the
# background ring on both sides, rounded up to a multiple of this so that blobs of
# similar size share one vectorised call.
_WINDOW_STEP_PX = 8
_MIN_WINDOW_PX = 16

# A refined centre farther than this from the blob's own centroid belongs to another
# blob that is brighter inside the refinement window: the blob's centroid is kept.
_MAX_REFINE_SHIFT_PX = 1.0

_EIGHT = np.ones((3, 3), dtype=bool)


@dataclass(frozen=True)
class Blobs:
    """Blobs found on a frame, in raster order of their first pixel.

    Attributes
    ----------
    uv_px : ndarray, (M, 2)
        Centres ``(u, v)``, px, frame (or sensor) coordinates.
    area_px : ndarray of int, (M,)
        Pixels above the detection threshold.
    peak_dn : ndarray, (M,)
        Brightest pixel above the frame's background, DN.
    flux_dn : ndarray, (M,)
        Sum of pixel value minus background over the blob's detected pixels, DN.
    flags : ndarray of int, (M,)
        :class:`~dishsurf.photogrammetry.centroid.TargetFlag` of the windowed centroid.
    refined : ndarray of bool, (M,)
        True where ``uv_px`` is the windowed centroid; False where that failed or
        jumped to another blob (then also CONTAMINATED) and the blob's own
        background-weighted centroid is given.
    background_dn, background_sigma_dn : float
        The frame's background level and noise.
    """

    uv_px: np.ndarray
    area_px: np.ndarray
    peak_dn: np.ndarray
    flux_dn: np.ndarray
    flags: np.ndarray
    refined: np.ndarray
    background_dn: float
    background_sigma_dn: float

    def __len__(self):
        """Number of blobs."""
        return len(self.area_px)


def _image(image):
    try:
        img = np.asarray(image)
    except (TypeError, ValueError):
        raise InputError("image: expected a 2-D array of pixel values") from None
    if img.ndim != 2:
        raise InputError(f"image: expected a 2-D array (height, width), got shape {img.shape}")
    if not (np.issubdtype(img.dtype, np.integer) or np.issubdtype(img.dtype, np.floating)):
        raise InputError(f"image: expected integer or float pixels, got {img.dtype}")
    if img.size == 0:
        raise InputError("image: is empty")
    if np.issubdtype(img.dtype, np.floating) and not np.isfinite(img).all():
        raise InputError("image: holds NaN or infinite pixel values")
    return img


def _whole(value, name, minimum):
    if isinstance(value, bool):
        raise InputError(f"{name} = {value!r}: expected a whole number >= {minimum}")
    try:
        ok = float(value) == int(value)
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok or int(value) < minimum:
        raise InputError(f"{name} = {value!r}: expected a whole number >= {minimum}")
    return int(value)


def _area(value, name, *, allow_none=False):
    if value is None and allow_none:
        return None
    return _whole(value, name, 1)


def detect_blobs(
    image,
    *,
    threshold_sigma=5.0,
    min_area_px=4,
    max_area_px=None,
    saturation_dn=None,
    window_px=None,
    refine=True,
):
    """Blobs above the background of a whole frame, with windowed sub-pixel centres.

    Parameters
    ----------
    image : array_like, (H, W)
        One frame, DN, indexed ``[v, u]``.
    threshold_sigma : float, optional
        Detection threshold above the frame's median, in sigmas of its noise
        (1.4826 MAD). At 5 sigma a frame of 10^7 pixels has ~3 noise pixels above it,
        none of them in a blob of ``min_area_px`` >= 2.
    min_area_px, max_area_px : int, optional
        Blobs with fewer (more) pixels above the threshold are dropped: noise and hot
        pixels; large reflections. ``max_area_px`` None: no upper limit.
    saturation_dn : float, optional
        Saturation level for the SATURATED flag of the refined centroids; None: no
        check.
    window_px : int, optional
        Side of the refinement windows; default per blob, twice its extent plus the
        background ring, at least 16 px.
    refine : bool, optional
        Measure each blob again with the windowed centroid (the default); False: the
        blob's own background-weighted centroid (``refined`` False, no flags), ~2x
        faster, for a caller that only needs to know which blob is where.

    Returns
    -------
    Blobs

    Raises
    ------
    InputError
        When ``image`` is not a finite 2-D array or an option is out of range.
    """
    img = _image(image)
    thr_sigma = positive_float(threshold_sigma, "threshold_sigma")
    min_area = _area(min_area_px, "min_area_px")
    max_area = _area(max_area_px, "max_area_px", allow_none=True)
    if max_area is not None and max_area < min_area:
        raise InputError(f"max_area_px = {max_area} is below min_area_px = {min_area}")
    window = None if window_px is None else _area(window_px, "window_px")
    saturation = math.inf if saturation_dn is None else saturation_dn

    data = img.astype(np.float64, copy=False)
    bg = float(np.median(data))
    sigma = max(_MAD_TO_SIGMA * float(np.median(np.abs(data - bg))), _QUANTISATION_SIGMA_DN)
    d = data - bg
    labels, n_labels = ndimage.label(d > thr_sigma * sigma, structure=_EIGHT)

    # Per-blob sums over the labelled pixels only.
    flat = np.flatnonzero(labels)
    lab = labels.ravel()[flat] - 1
    vv, uu = np.divmod(flat, img.shape[1])
    val = d.ravel()[flat]
    area = np.bincount(lab, minlength=n_labels)
    flux = np.bincount(lab, weights=val, minlength=n_labels)
    keep = area >= min_area
    if max_area is not None:
        keep &= area <= max_area
    ids = np.flatnonzero(keep)
    with np.errstate(invalid="ignore", divide="ignore"):
        u_c = np.bincount(lab, weights=val * uu, minlength=n_labels)[ids] / flux[ids]
        v_c = np.bincount(lab, weights=val * vv, minlength=n_labels)[ids] / flux[ids]
    peak = np.full(n_labels, -np.inf)
    np.maximum.at(peak, lab, val)  # over the labelled pixels only: ndimage.maximum sorts all
    peak = peak[ids]
    boxes = ndimage.find_objects(labels)
    extent = np.array(
        [
            max(boxes[i][0].stop - boxes[i][0].start, boxes[i][1].stop - boxes[i][1].start)
            for i in ids
        ],
        dtype=np.int64,
    ).reshape(-1)

    uv = np.column_stack([u_c, v_c])
    flags = np.zeros(ids.size, dtype=np.int64)
    refined = np.zeros(ids.size, dtype=bool)
    if ids.size and refine:
        if window is None:
            need = np.maximum(2 * extent + 2 * BORDER_PX, _MIN_WINDOW_PX)
            sizes = -(-need // _WINDOW_STEP_PX) * _WINDOW_STEP_PX
        else:
            sizes = np.full(ids.size, window)
        source = ArrayFrames("detect_blobs", img)
        for size in np.unique(sizes):
            group = np.flatnonzero(sizes == size)
            res = measure_targets(
                source, uv[group], window_px=int(size), saturation_dn=saturation, min_snr=0.0
            )
            shift = np.hypot(res.u_px - uv[group, 0], res.v_px - uv[group, 1])
            good = np.isfinite(shift) & (shift <= _MAX_REFINE_SHIFT_PX)
            flags[group] = np.where(
                good,
                res.flags,
                (res.flags & ~int(TargetFlag.MISSING)) | int(TargetFlag.CONTAMINATED),
            )
            refined[group] = good
            uv[group[good]] = res.uv_px[good]
    return Blobs(
        uv_px=uv,
        area_px=area[ids],
        peak_dn=peak,
        flux_dn=flux[ids],
        flags=flags,
        refined=refined,
        background_dn=bg,
        background_sigma_dn=sigma,
    )


def detect_in_window(source, u0, v0, width, height, **options):
    """Blobs inside one window of a camera's frames, in sensor coordinates.

    For sensors read out in windows (or too large to search whole): the window's
    exposures are averaged (lower noise) and searched with :func:`detect_blobs`; the
    window's median is its background, so it should be mostly background.

    Parameters
    ----------
    source : FrameSource
        The camera's frames.
    u0, v0 : int
        Top-left pixel of the window on the sensor.
    width, height : int
        Size of the window, px; it must lie inside the sensor (and, for an ROI
        source, inside one readout ROI).
    **options
        Keyword options of :func:`detect_blobs`.

    Returns
    -------
    Blobs
        Positions in sensor coordinates.

    Raises
    ------
    InputError
        When the window is not inside the sensor, or an option is bad.
    MissingWindow
        When an ROI source holds no such window.
    """
    if not isinstance(source, FrameSource):
        raise InputError(f"source: expected a FrameSource, got {type(source).__name__}")
    u0, v0 = _whole(u0, "u0", 0), _whole(v0, "v0", 0)
    width, height = _whole(width, "width", 1), _whole(height, "height", 1)
    pixels = np.asarray(source.window(u0, v0, width, height))
    blobs = detect_blobs(pixels.mean(axis=0), **options)
    return dataclasses.replace(blobs, uv_px=blobs.uv_px + np.array([u0, v0], dtype=np.float64))
