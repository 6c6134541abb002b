"""Sub-pixel centres of target images: thresholded, background-subtracted grey centroids.

Each target is measured in a small window of every exposure:

1. background and its noise from the window's outer ring (:data:`BORDER_PX` px wide):
   median and 1.4826 x MAD, robust to a target reaching into the ring;
2. pixels more than ``threshold_sigma`` noise sigmas above the background are kept,
   the rest set to 0; of the kept pixels only one connected blob (8-connectivity)
   counts, the one nearest the window's centre among those of 2 px or more and 5 % of
   the brightest blob's flux, so that noise pixels and neighbours cannot pull the
   centroid;
3. grey-weighted centroid of that blob, weights ``I - threshold`` (continuous as a
   pixel crosses the threshold, so less pixel locking than ``I - background``);
4. the uncertainty per axis propagated from the pixel noise, and flags
   (:class:`TargetFlag`);
5. several exposures of a window are averaged over the good ones.

Why these choices (measured on simulated targets, DESIGN.md s6 and
``tests/photogrammetry/test_centroid.py``): subtracting a local background and
thresholding at 3-5 sigma gives 0.003-0.013 px RMS, where a 50 %-of-peak threshold
pixel-locks at 0.01-0.04 px; the window must be at least twice the target.
On exactly rendered, blurred 10 px discs at 1 e-/DN and 6 e- read noise (the tests):
0.0056 px RMS per axis at a 3000 DN peak, 0.017 px at 500 DN; bias over the sub-pixel
phase <= 0.001 px at 3000 DN and <= 0.003 px at 500 DN, where ``I - background``
weights give 0.002-0.007 and 0.012-0.036 px.

Pixels follow DESIGN.md s3: ``(u, v)``, pixel centres at integers, ``(0, 0)`` the
centre of the top-left pixel, arrays indexed ``[v, u]``.

Examples
--------
A 10 px disc centred at (15.3, 16.7) in a 32 x 32 window on a background of 100 DN:

>>> import numpy as np
>>> v, u = np.mgrid[0:32, 0:32]
>>> sub = (np.arange(10) + 0.5) / 10 - 0.5   # 10 x 10 samples per pixel
>>> du = u[..., None, None] + sub[None, None, None, :] - 15.3
>>> dv = v[..., None, None] + sub[None, None, :, None] - 16.7
>>> disc = ((du**2 + dv**2) <= 25.0).mean(axis=(2, 3))
>>> window = (100 + 3000 * disc).round().astype(np.uint16)
>>> res = measure_windows(window[None, None], saturation_dn=4095)
>>> print(f"{res.u_px[0]:.2f} {res.v_px[0]:.2f}", flag_names(res.flags[0]))
15.30 16.70 []
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import cv2
import numpy as np

from dishsurf.errors import InputError
from dishsurf.photogrammetry.frames import FrameSource, MissingWindow

__all__ = [
    "BORDER_PX",
    "MIN_WINDOW_PX",
    "CentroidResult",
    "TargetFlag",
    "flag_names",
    "flags_from_names",
    "measure_targets",
    "measure_windows",
    "remeasure_targets",
]

# Width of the window's outer ring that gives the background (px). Two pixels give
# ~240 samples in a 32 px window, enough for the MAD to be good to ~7 %, and leave the
# inside free for the target.
BORDER_PX = 2

# Smallest window measured: the ring on both sides and a 3 px inside.
MIN_WINDOW_PX = 2 * BORDER_PX + 3

# 1.4826 x MAD is the standard deviation of Gaussian noise.
_MAD_TO_SIGMA = 1.482602218505602

# Variance of rounding to whole DN: a noise floor, so that a noise-free (or nearly
# flat) border, whose MAD is 0, does not put the threshold at 0 DN.
_QUANTISATION_VAR_DN2 = 1.0 / 12.0

# A blob of one pixel is not a target: a hot pixel, a cosmic ray or a 4-sigma noise
# peak (3 % of empty 32 x 32 windows hold one). Two adjacent noise pixels above
# 4 sigma are ~1e-5 per window.
_MIN_BLOB_AREA_PX = 2

# A second blob with at least this fraction of the brightest blob's flux makes the
# window CONTAMINATED: a neighbour target or a reflection bright enough to be taken for
# the target in another exposure. Fragments of the target's own noisy edge stay far
# below, and so do noise blobs (a few pixels of ~5 sigma).
_SECOND_BLOB_FLUX_FRACTION = 0.05

# A blob whose second-moment diameter exceeds the expected one by this factor has
# merged with something (a neighbour, a glint): CONTAMINATED.
_MAX_SIZE_RATIO = 1.5

# Default limit of the axis ratio of the blob's second moments. A circular target seen
# at incidence i images as an ellipse of axis ratio 1/cos(i); 2 allows 60 deg.
_DEFAULT_MAX_ELONGATION = 2.0

# Planes (window x exposure) processed together: ~1 M pixels of float64, so the
# temporaries stay in the tens of MB however many windows are asked for.
_CHUNK_PIXELS = 1 << 20


class TargetFlag(enum.IntFlag):
    """Why a target's centroid may not be trusted; ``OK`` (0) when nothing is wrong.

    Combined with ``|``; stored in result arrays as plain integers. Use
    :func:`flag_names` for JSON.
    """

    OK = 0
    #: No blob above the threshold, no window (outside the sensor, no ROI holds it).
    MISSING = 1
    #: A pixel of the blob at or above the saturation level: the centroid is
    #: reported, but clipped pixels bias it.
    SATURATED = 2
    #: The window was clipped by the sensor edge, or the blob reaches into the
    #: background ring (so it may be cut off and the background is suspect).
    EDGE = 4
    #: Signal-to-noise ratio of the blob below the minimum asked for.
    FAINT = 8
    #: A second blob in the window, or the blob much larger or more elongated than
    #: expected.
    CONTAMINATED = 16
    #: Some exposures were bad and left out of the average (see
    #: ``CentroidResult.exposure_flags``); the result uses the others.
    DROPPED_EXPOSURES = 32
    #: The reference epoch's search found no unique blob for the target (none, two,
    #: or one that another target claims): it is not measured, never guessed.
    UNMATCHED = 64
    #: The epoch's image of the target differs from the reference's beyond its noise
    #: (flux, second moments or peak / flux) and is darker: part of the disc is
    #: shadowed or covered (:mod:`dishsurf.photogrammetry.integrity`).
    OCCLUDED = 128
    #: The epoch's image differs from the reference's beyond its noise and is
    #: brighter: light that is not the target's return (a glint) was added
    #: (:mod:`dishsurf.photogrammetry.integrity`).
    GLINT = 256


# Exposures with any of these are left out of a window's average when it has a good one.
_BAD = (
    TargetFlag.MISSING
    | TargetFlag.SATURATED
    | TargetFlag.EDGE
    | TargetFlag.FAINT
    | TargetFlag.CONTAMINATED
)


def flag_names(flags):
    """Names of the flags set in ``flags``, for JSON; ``[]`` when OK.

    Parameters
    ----------
    flags : int or TargetFlag
        A flags value, e.g. one element of :attr:`CentroidResult.flags`.

    Returns
    -------
    list of str
        In the order of :class:`TargetFlag`.

    Examples
    --------
    >>> flag_names(TargetFlag.SATURATED | TargetFlag.EDGE)
    ['SATURATED', 'EDGE']
    >>> flag_names(0)
    []
    """
    value = int(flags)
    unknown = value & ~sum(int(f) for f in TargetFlag)
    if value < 0 or unknown:
        raise InputError(f"flags = {flags!r}: holds bits that are not TargetFlag values")
    return [f.name for f in TargetFlag if f.value and value & f.value]


def flags_from_names(names):
    """The :class:`TargetFlag` of a list of names (the inverse of :func:`flag_names`).

    Parameters
    ----------
    names : iterable of str
        Flag names, e.g. ``["SATURATED", "EDGE"]``; empty for OK.

    Returns
    -------
    TargetFlag

    Examples
    --------
    >>> flags_from_names(["EDGE", "FAINT"]) == TargetFlag.EDGE | TargetFlag.FAINT
    True
    """
    out = TargetFlag.OK
    for name in names:
        try:
            out |= TargetFlag[name]
        except KeyError:
            known = ", ".join(f.name for f in TargetFlag)
            raise InputError(f"unknown target flag {name!r}; known: {known}") from None
    return out


@dataclass(frozen=True)
class CentroidResult:
    """Centroids of K targets (or windows), exposures averaged.

    All arrays are ``(K,)`` unless said otherwise; a target without a usable
    exposure has NaN values and the MISSING flag.

    Attributes
    ----------
    u_px, v_px : ndarray
        Centre of the target image, px: window coordinates from
        :func:`measure_windows`, sensor coordinates from :func:`measure_targets`.
    sigma_u_px, sigma_v_px : ndarray
        Standard uncertainty of the mean centre, propagated from the pixel noise:
        photon + read noise when the gain is given, else the background noise only
        (then a lower limit for bright targets, whose own photon noise it leaves out).
    flux_dn : ndarray
        Sum of ``I - background`` over the blob, DN; mean over the exposures used.
    peak_dn : ndarray
        Brightest pixel of the blob above the background, DN; mean over exposures.
    snr : ndarray
        Flux over its propagated noise, per exposure (the quantity ``min_snr``
        limits); mean over the exposures used.
    flags : ndarray of int
        :class:`TargetFlag` bits: those of the exposures used, plus
        DROPPED_EXPOSURES when bad exposures were left out.
    n_exposures_used : ndarray of int
        Exposures averaged.
    exposure_flags : ndarray of int, (K, n)
        Flags of every exposure.
    scatter_sigma_u_px, scatter_sigma_v_px : ndarray
        Standard error of the mean from the scatter of the exposures used (ddof 1),
        NaN with fewer than two. Well above ``sigma_*`` means the image moved between
        exposures (air, vibration) more than pixel noise explains.
    size_px : ndarray
        Diameter of the blob from the second moments of the centroid's weights,
        ``4 (l1 l2)^(1/4)`` with ``l1, l2`` the moment eigenvalues, px: about the
        diameter for a uniform disc, 4 sigma for a Gaussian (less, since the
        threshold cuts its wings).
    elongation : ndarray
        Axis ratio ``sqrt(l1 / l2)`` of the blob's second moments (1 for a circle).
    sigma_flux_dn : ndarray
        1-sigma of ``flux_dn`` from the pixel noise (that of ``snr``) and the ring's
        background error, of the mean.
    trace_px2, shear_a_px2, shear_b_px2 : ndarray
        The blob's second moments about its centroid (weights ``I - threshold``):
        ``m_uu + m_vv``, ``m_uu - m_vv`` and ``2 m_uv``, px^2; mean over exposures.
    sigma_trace_px2, sigma_shear_a_px2, sigma_shear_b_px2 : ndarray
        Their 1-sigma propagated from the pixel noise and the noise of the ring's
        background and threshold, of the mean.
    sigma_peak_dn : ndarray
        1-sigma of one pixel's value at the peak (the background noise, plus the
        photon noise of ``peak_dn`` when the gain is given), DN, of the mean.
    corr_flux_trace : ndarray
        Correlation of the errors of ``flux_dn`` and ``trace_px2`` (they share the
        pixels' noise and the background's error); mean over exposures.
    trefoil_a_px3, trefoil_b_px3 : ndarray
        The blob's three-fold third moment about its centroid, real and imaginary parts
        of ``sum w (du + i dv)^3 / sum w``, px^3: 0 for a disc or an ellipse; light
        added on one side (a glint) changes it; mean over exposures.
    sigma_trefoil_a_px3, sigma_trefoil_b_px3 : ndarray
        Their 1-sigma, propagated as the second moments' (the centroid's own error
        included), of the mean.
    """

    u_px: np.ndarray
    v_px: np.ndarray
    sigma_u_px: np.ndarray
    sigma_v_px: np.ndarray
    flux_dn: np.ndarray
    peak_dn: np.ndarray
    snr: np.ndarray
    flags: np.ndarray
    n_exposures_used: np.ndarray
    exposure_flags: np.ndarray
    scatter_sigma_u_px: np.ndarray
    scatter_sigma_v_px: np.ndarray
    size_px: np.ndarray
    elongation: np.ndarray
    sigma_flux_dn: np.ndarray
    trace_px2: np.ndarray
    shear_a_px2: np.ndarray
    shear_b_px2: np.ndarray
    sigma_trace_px2: np.ndarray
    sigma_shear_a_px2: np.ndarray
    sigma_shear_b_px2: np.ndarray
    sigma_peak_dn: np.ndarray
    corr_flux_trace: np.ndarray
    trefoil_a_px3: np.ndarray
    trefoil_b_px3: np.ndarray
    sigma_trefoil_a_px3: np.ndarray
    sigma_trefoil_b_px3: np.ndarray

    def __len__(self):
        """Number of targets."""
        return len(self.u_px)

    @property
    def uv_px(self):
        """``(K, 2)`` array of ``(u, v)``."""
        return np.column_stack([self.u_px, self.v_px])

    @property
    def ok(self):
        """``(K,)`` bool: no flag at all."""
        return self.flags == 0

    def flag_names(self):
        """Flag names of every target, for JSON (see :func:`flag_names`)."""
        return [flag_names(f) for f in self.flags]


# --------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------


def _number(value, name, *, positive=False, allow_inf=False, allow_none=False):
    if value is None and allow_none:
        return None
    if isinstance(value, bool):
        raise InputError(f"{name} = {value!r}: expected a number")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} = {value!r}: expected a number") from None
    if math.isnan(x) or (math.isinf(x) and not allow_inf):
        raise InputError(f"{name} = {value!r}: expected a finite number")
    if positive and not x > 0.0:
        raise InputError(f"{name} = {value!r}: expected a positive number")
    if not positive and x < 0.0:
        raise InputError(f"{name} = {value!r}: expected a number >= 0")
    return x


def _options(
    saturation_dn,
    threshold_sigma,
    min_snr,
    gain_e_per_dn,
    read_noise_e,
    expected_size_px,
    max_elongation,
):
    opts = {
        "saturation_dn": _number(saturation_dn, "saturation_dn", positive=True, allow_inf=True),
        "threshold_sigma": _number(threshold_sigma, "threshold_sigma", positive=True),
        "min_snr": _number(min_snr, "min_snr"),
        "gain_e_per_dn": _number(gain_e_per_dn, "gain_e_per_dn", positive=True, allow_none=True),
        "read_noise_e": _number(read_noise_e, "read_noise_e", allow_none=True),
        "expected_size_px": _number(
            expected_size_px, "expected_size_px", positive=True, allow_none=True
        ),
        "max_elongation": _number(max_elongation, "max_elongation", positive=True, allow_inf=True),
    }
    if opts["read_noise_e"] is not None and opts["gain_e_per_dn"] is None:
        raise InputError("read_noise_e is given without gain_e_per_dn: electrons need a gain")
    if opts["max_elongation"] < 1.0:
        raise InputError(f"max_elongation = {max_elongation!r}: expected >= 1")
    return opts


def _stack(stack):
    try:
        data = np.asarray(stack)
    except (TypeError, ValueError):
        raise InputError("stack: expected an array of pixel values") from None
    if data.ndim != 4:
        raise InputError(
            f"stack: expected shape (K windows, n exposures, height, width), got {data.shape}"
        )
    if not (np.issubdtype(data.dtype, np.integer) or np.issubdtype(data.dtype, np.floating)):
        raise InputError(f"stack: expected integer or float pixels, got {data.dtype}")
    _, n, h, w = data.shape
    if n < 1:
        raise InputError("stack: no exposures (n = 0)")
    if h < MIN_WINDOW_PX or w < MIN_WINDOW_PX:
        raise InputError(
            f"stack: windows of {w} x {h} px are too small; at least "
            f"{MIN_WINDOW_PX} x {MIN_WINDOW_PX} (a {BORDER_PX} px background ring each side)"
        )
    if np.issubdtype(data.dtype, np.floating) and not np.isfinite(data).all():
        raise InputError("stack: holds NaN or infinite pixel values")
    return data


# --------------------------------------------------------------------------------------
# Per plane (one window, one exposure)
# --------------------------------------------------------------------------------------


def _ring_mask(h, w):
    ring = np.ones((h, w), dtype=bool)
    ring[BORDER_PX : h - BORDER_PX, BORDER_PX : w - BORDER_PX] = False
    return ring


# Rings of at least this many pixels have their medians found by partition, shorter
# ones by sorting: numpy's vectorised sort wins on the ~240 values of a 32 px window's
# ring, its partition (O(n), with a fixed cost per row) from ~500 values on (1.5 us
# against 5 us per row of 560, 2.7 against 14 of 1100; measured on 10-row stacks).
_PARTITION_FROM = 512


def _row_medians(rows):
    """Median of every row of ``rows`` (P, n), exactly as ``np.median(axis=1)``."""
    n = rows.shape[1]
    k = [(n - 1) // 2, n // 2]
    if n >= _PARTITION_FROM:
        part = np.partition(rows, k, axis=1)
    else:
        part = np.sort(rows, axis=1)
    return 0.5 * (part[:, k[0]] + part[:, k[1]])


def _label_planes(above):
    """8-connected blobs of every plane of ``above`` (P, h, w), none across planes.

    Returns ``(labels, n)``: labels (P, h + 1, w) int32 (the last row of each plane
    blank), 0 outside the blobs, 1..n unique over the whole stack. OpenCV labels the
    planes stacked into one image 5-6 times faster than ``scipy.ndimage.label``
    labels the stack; the blank row below every plane keeps them apart. The blobs
    are the same; their numbering is OpenCV's, which only an exact tie of two blobs'
    distances from the centre would show (both then count, and the window is
    CONTAMINATED either way).
    """
    p_count, h, w = above.shape
    padded = np.zeros((p_count, h + 1, w), dtype=np.uint8)
    padded[:, :h] = above
    n, labels = cv2.connectedComponents(
        padded.reshape(p_count * (h + 1), w), connectivity=8, ltype=cv2.CV_32S
    )
    return labels.reshape(p_count, h + 1, w), n - 1


def _plane_sums(index, weights, p_count, n):
    """Sums of ``weights`` (counts when None) into (P, n) bins by flat ``index``."""
    return (
        np.bincount(index, weights=weights, minlength=p_count * n)
        .reshape(p_count, n)
        .astype(np.float64, copy=False)
    )


def _measure_planes(planes, opts, *, subtract_threshold=True):
    """Centroid of every plane of ``planes`` ``(P, h, w)``; a dict of ``(P,)`` arrays.

    ``subtract_threshold=False`` weights the kept pixels by ``I - background`` instead
    of ``I - threshold``; kept only so that the tests can show that it biases more.
    """
    p_count, h, w = planes.shape
    # Pixels stay in their own type (uint16 from a camera) until subtracted from the
    # background: a float64 copy of every plane first cost a pass over them.
    data = np.asarray(planes)
    ring = _ring_mask(h, w)
    u_axis = np.arange(w, dtype=np.float64)
    v_axis = np.arange(h, dtype=np.float64)

    # 1. Background and its noise from the ring.
    ring_values = data.reshape(p_count, h * w)[:, np.flatnonzero(ring)].astype(np.float64)
    bg = _row_medians(ring_values)
    mad = _row_medians(np.abs(ring_values - bg[:, None]))
    bg_var = (_MAD_TO_SIGMA * mad) ** 2
    floor = _QUANTISATION_VAR_DN2
    if opts["read_noise_e"] is not None:
        floor = max(floor, (opts["read_noise_e"] / opts["gain_e_per_dn"]) ** 2)
    bg_var = np.maximum(bg_var, floor)
    bg_sigma = np.sqrt(bg_var)

    # 2. Threshold and connected blobs.
    d = np.subtract(data, bg[:, None, None], dtype=np.float64)
    thr = opts["threshold_sigma"] * bg_sigma
    above = d > thr[:, None, None]
    labels, n_labels = _label_planes(above)
    # Per-blob sums over the labelled pixels only (a few % of all): every pixel above
    # the threshold has a label.
    labelled = np.flatnonzero(above)
    lab = labels.ravel()[labelled + labelled // (h * w) * w] - 1  # skip the blank rows
    val = d.ravel()[labelled]
    area = np.bincount(lab, minlength=n_labels)
    blob_flux = np.bincount(lab, weights=val, minlength=n_labels)
    label_plane = np.zeros(n_labels, dtype=np.int64)
    label_plane[lab] = labelled // (h * w)  # every pixel of a blob lies in its one plane
    with np.errstate(invalid="ignore", divide="ignore"):
        blob_u = np.bincount(lab, weights=val * (labelled % w), minlength=n_labels) / blob_flux
        blob_v = np.bincount(lab, weights=val * (labelled // w % h), minlength=n_labels) / blob_flux
    # Blobs that count: two pixels or more, and at least a fraction of the plane's
    # brightest blob. Of these the target is the one nearest the window's centre (where
    # the caller expects it), not the brightest: a brighter neighbour in the window
    # must not take its place. More than one makes the window CONTAMINATED.
    brightest = np.zeros(p_count)
    np.maximum.at(brightest, label_plane, blob_flux)
    counts = (area >= _MIN_BLOB_AREA_PX) & (
        blob_flux >= _SECOND_BLOB_FLUX_FRACTION * brightest[label_plane]
    )
    off_centre = np.where(counts, np.hypot(blob_u - (w - 1) / 2, blob_v - (h - 1) / 2), np.inf)
    main = np.zeros(p_count, dtype=np.int64)  # label of the target blob, 0 = none
    if n_labels:
        order = np.lexsort((off_centre, label_plane))
        first = np.ones(n_labels, dtype=bool)
        first[1:] = label_plane[order][1:] != label_plane[order][:-1]
        main[label_plane[order][first]] = order[first] + 1
    has_blob = main > 0
    main_idx = np.maximum(main - 1, 0)
    main_area = np.where(has_blob, area[main_idx] if n_labels else 0, 0)
    main_flux = np.where(has_blob, blob_flux[main_idx] if n_labels else 0.0, 0.0)
    contaminated = np.bincount(label_plane[counts], minlength=p_count) >= 2

    # 3. Grey-weighted centroid of the target blob, weights I - threshold (0 at the
    # threshold), not I - background. With I - background a pixel joins the blob with
    # a jump of `threshold` in weight as the image moves, so the centroid jumps too:
    # pixel locking, and noise the propagated sigma misses (pixels crossing the
    # threshold). I - threshold makes the weights continuous. Measured on
    # Gaussian-blurred 6-14 px discs and on Gaussians, 3-5 sigma thresholds (see
    # test_threshold_weights_bias_less_than_background_weights): bias across phases
    # <= 0.001 px instead of 0.002-0.004 at 3000 DN peak, <= 0.004 instead of 0.007-0.02
    # at 500 DN, RMS equal or lower, and the propagated sigma right to a few % instead
    # of 10-40 % low.
    # Every sum below is built from the target blob's pixels (a list, not a mask over
    # the windows: they cover a few % of them), its I - background and its count,
    # since I - threshold = (I - bg) - thr on the blob.
    in_blob = lab == main[labelled // (h * w)] - 1  # never where main == 0
    pix = labelled[in_blob]
    pv = pix // (h * w)
    in_plane = pix % (h * w)
    iv, iu = np.divmod(in_plane, w)
    d_blob = val[in_blob]
    dm_row = _plane_sums(pv * w + iu, d_blob, p_count, w)  # (P, w): over v
    dm_col = _plane_sums(pv * h + iv, d_blob, p_count, h)  # (P, h): over u
    m_row = _plane_sums(pv * w + iu, None, p_count, w)
    m_col = _plane_sums(pv * h + iv, None, p_count, h)
    uv_pix = (iu * iv).astype(np.float64)
    dm_uv = np.bincount(pv, weights=d_blob * uv_pix, minlength=p_count)
    mask_uv = np.bincount(pv, weights=uv_pix, minlength=p_count)
    cut = thr if subtract_threshold else np.zeros_like(thr)
    w_row = dm_row - cut[:, None] * m_row
    w_col = dm_col - cut[:, None] * m_col
    flux_w = w_row.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = (w_row @ u_axis) / flux_w
        v = (w_col @ v_axis) / flux_w
        m_uu = (w_row @ u_axis**2) / flux_w - u**2
        m_vv = (w_col @ v_axis**2) / flux_w - v**2
        m_uv = (dm_uv - cut * mask_uv) / flux_w - u * v

    # 4. Noise: Var(u) = sum var_i (u_i - u)^2 / W^2 with the blob's pixels fixed and
    # W the sum of weights. Pixel variance: the background's (read noise, background
    # light; measured on the ring) plus, when the gain is known, the target's photon
    # noise (I - bg) / gain DN^2.
    var_row = bg_var[:, None] * m_row
    var_col = bg_var[:, None] * m_col
    if opts["gain_e_per_dn"] is not None:
        var_row = var_row + dm_row / opts["gain_e_per_dn"]
        var_col = var_col + dm_col / opts["gain_e_per_dn"]
    var_sum = var_row.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        var_u = (var_row @ u_axis**2 - 2 * u * (var_row @ u_axis) + u**2 * var_sum) / flux_w**2
        var_v = (var_col @ v_axis**2 - 2 * v * (var_col @ v_axis) + v**2 * var_sum) / flux_w**2
        # SNR of the flux of I - background, whichever weights the centroid used.
        snr = main_flux / np.sqrt(var_sum)
    sigma_u = np.sqrt(np.maximum(var_u, 0.0))
    sigma_v = np.sqrt(np.maximum(var_v, 0.0))

    # Second moments as trace and shear, T = m_uu + m_vv, A = m_uu - m_vv, B = 2 m_uv,
    # and their noise with the blob's pixels fixed: the centre minimises T, so
    # dT/dw_i = (r_i^2 - T) / W (likewise A, B), and Var = sum var_i (dX/dw_i)^2. A
    # reference epoch's moments then say how much an epoch's may differ
    # (:mod:`dishsurf.photogrammetry.integrity`).
    trace = m_uu + m_vv
    shear_a = m_uu - m_vv
    shear_b = 2.0 * m_uv
    with np.errstate(invalid="ignore"):
        du_pix = iu - u[pv]
        dv_pix = iv - v[pv]
    var_pix = bg_var[pv]
    if opts["gain_e_per_dn"] is not None:
        var_pix = var_pix + d_blob / opts["gain_e_per_dn"]

    # The ring's estimates move every weight by one error: the median background's
    # (variance pi/2 sigma^2 / N) and, with I - threshold weights, threshold_sigma times
    # the MAD sigma's (1.3605 sigma^2 / N, the MAD's 37 % efficiency). A shift of all
    # weights changes a moment by -delta sum_i dX/dw_i: measured, it makes the trace's
    # scatter ~1.4 times the pixel noise's alone on 8-14 px discs.
    n_ring = float(ring.sum())
    level_var = (
        bg_var
        / n_ring
        * (0.5 * np.pi + (opts["threshold_sigma"] ** 2 * 1.3605 if subtract_threshold else 0.0))
    )

    def moment_sigma(value, per_pixel):
        dev = per_pixel - value[pv]
        pixel_var = np.bincount(pv, weights=var_pix * dev * dev, minlength=p_count)
        common = np.bincount(pv, weights=dev, minlength=p_count)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.sqrt(pixel_var + level_var * common**2) / flux_w, dev, common

    # Products, not powers: x**3 goes through pow(), several times slower.
    du2_pix, dv2_pix, duv_pix = du_pix * du_pix, dv_pix * dv_pix, du_pix * dv_pix
    sigma_trace, dev_trace, common_trace = moment_sigma(trace, du2_pix + dv2_pix)
    sigma_shear_a = moment_sigma(shear_a, du2_pix - dv2_pix)[0]
    sigma_shear_b = moment_sigma(shear_b, 2.0 * duv_pix)[0]
    # Trefoil: Re and Im of Z3 = sum w z^3 / W, z = du + i dv about the centroid c,
    # 0 for a disc or an ellipse. Light added at the rim is, to first order, half a
    # shift of the disc (which no shape statistic sees) plus a flux, shear and trefoil
    # change; the trefoil's is ~sqrt(2) (R / a)^2 times the centroid shift in their
    # noise units (a the radius, uniform disc), the largest of them. dZ3/dw_i holds
    # z_i^3 and, through c (dc/dw_i = d_i / W), -3 <z^2> z_i.
    w_pix = d_blob - cut[pv]
    za3 = du_pix * (du2_pix - 3.0 * dv2_pix)
    zb3 = dv_pix * (3.0 * du2_pix - dv2_pix)
    with np.errstate(invalid="ignore", divide="ignore"):
        tre_a = np.bincount(pv, weights=w_pix * za3, minlength=p_count) / flux_w
        tre_b = np.bincount(pv, weights=w_pix * zb3, minlength=p_count) / flux_w
    sa, sb = shear_a[pv], shear_b[pv]
    sigma_tre_a = moment_sigma(tre_a, za3 - 3.0 * (sa * du_pix - sb * dv_pix))[0]
    sigma_tre_b = moment_sigma(tre_b, zb3 - 3.0 * (sa * dv_pix + sb * du_pix))[0]
    # The flux and the trace share the pixels' noise and the background's error.
    bg_level_var = 0.5 * np.pi * bg_var / n_ring
    sigma_flux = np.sqrt(var_sum + bg_level_var * main_area**2)
    with np.errstate(invalid="ignore", divide="ignore"):
        cov_flux_trace = (
            np.bincount(pv, weights=var_pix * dev_trace, minlength=p_count)
            + bg_level_var * main_area * common_trace
        ) / flux_w
        corr_flux_trace = np.clip(cov_flux_trace / (sigma_flux * sigma_trace), -1.0, 1.0)

    # Shape: second-moment eigenvalues.
    half_tr = 0.5 * (m_uu + m_vv)
    root = np.sqrt(np.maximum((0.5 * (m_uu - m_vv)) ** 2 + m_uv**2, 0.0))
    l1 = half_tr + root
    l2 = np.maximum(half_tr - root, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        size = 4.0 * np.sqrt(np.sqrt(np.maximum(l1, 0.0) * l2))
        elongation = np.sqrt(l1 / l2)

    # The blob's pixels are all above the threshold (> 0): 0 for a plane without one.
    peak = np.zeros(p_count)
    if pix.size:  # pv is sorted: one maximum per run of a plane
        starts = np.flatnonzero(np.r_[True, pv[1:] != pv[:-1]])
        peak[pv[starts]] = np.maximum.reduceat(d_blob, starts)
    peak_photon_var = peak / opts["gain_e_per_dn"] if opts["gain_e_per_dn"] is not None else 0.0
    hot = data.ravel()[pix] >= opts["saturation_dn"]
    saturated = np.bincount(pv, weights=hot, minlength=p_count) > 0
    touches_ring = np.bincount(pv, weights=ring.ravel()[in_plane], minlength=p_count) > 0

    # 5. Flags.
    missing = ~has_blob | (main_area < _MIN_BLOB_AREA_PX) | ~(flux_w > 0)
    flags = np.zeros(p_count, dtype=np.int64)
    flags |= np.where(saturated, int(TargetFlag.SATURATED), 0)
    flags |= np.where(touches_ring, int(TargetFlag.EDGE), 0)
    flags |= np.where(~(snr >= opts["min_snr"]), int(TargetFlag.FAINT), 0)
    too_big = np.zeros(p_count, dtype=bool)
    if opts["expected_size_px"] is not None:
        too_big = size > _MAX_SIZE_RATIO * opts["expected_size_px"]
    with np.errstate(invalid="ignore"):
        too_long = elongation > opts["max_elongation"]
    flags |= np.where(contaminated | too_big | too_long, int(TargetFlag.CONTAMINATED), 0)
    flags = np.where(missing, int(TargetFlag.MISSING), flags)

    out = {
        "u": u,
        "v": v,
        "sigma_u": sigma_u,
        "sigma_v": sigma_v,
        "flux": main_flux,
        "peak": peak,
        "snr": snr,
        "size": size,
        "elongation": elongation,
        "sigma_flux": sigma_flux,
        "corr_flux_trace": corr_flux_trace,
        "trace": trace,
        "shear_a": shear_a,
        "shear_b": shear_b,
        "sigma_trace": sigma_trace,
        "sigma_shear_a": sigma_shear_a,
        "sigma_shear_b": sigma_shear_b,
        "sigma_peak": np.sqrt(bg_var + peak_photon_var),
        "tre_a": tre_a,
        "tre_b": tre_b,
        "sigma_tre_a": sigma_tre_a,
        "sigma_tre_b": sigma_tre_b,
    }
    if missing.any():
        for key, val in out.items():
            out[key] = np.where(missing, np.nan, val)
    out["flags"] = flags
    return out


# --------------------------------------------------------------------------------------
# Windows and exposures
# --------------------------------------------------------------------------------------


def _combine(per, k_count, n_exp):
    """Average the ``(K * n,)`` per-exposure values of ``per`` over good exposures."""
    shaped = {key: val.reshape(k_count, n_exp) for key, val in per.items()}
    eflags = shaped["flags"]
    good = (eflags & int(_BAD)) == 0
    # Windows without one good exposure fall back to every exposure with a centroid,
    # so that a saturated (or clipped, faint...) target is still reported, flagged.
    has_centroid = (eflags & int(TargetFlag.MISSING)) == 0
    no_good = ~good.any(axis=1)
    use = np.where(no_good[:, None], has_centroid, good)
    n_used = use.sum(axis=1)

    def mean(a):
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(use, a, 0.0).sum(axis=1) / n_used

    def sigma_of_mean(s):
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.sqrt(np.where(use, s**2, 0.0).sum(axis=1)) / n_used

    u, v = mean(shaped["u"]), mean(shaped["v"])
    sig_u, sig_v = sigma_of_mean(shaped["sigma_u"]), sigma_of_mean(shaped["sigma_v"])
    with np.errstate(invalid="ignore", divide="ignore"):
        dof = np.where(n_used >= 2, n_used - 1, np.nan)
        scat_u = np.sqrt(
            np.where(use, (shaped["u"] - u[:, None]) ** 2, 0.0).sum(axis=1) / dof / n_used
        )
        scat_v = np.sqrt(
            np.where(use, (shaped["v"] - v[:, None]) ** 2, 0.0).sum(axis=1) / dof / n_used
        )

    flags = np.bitwise_or.reduce(np.where(use, eflags, 0), axis=1)
    dropped = (n_used > 0) & (n_used < n_exp)
    flags |= np.where(dropped, int(TargetFlag.DROPPED_EXPOSURES), 0)
    none = n_used == 0
    flags = np.where(none, int(TargetFlag.MISSING), flags)
    return CentroidResult(
        u_px=u,
        v_px=v,
        sigma_u_px=sig_u,
        sigma_v_px=sig_v,
        flux_dn=mean(shaped["flux"]),
        peak_dn=mean(shaped["peak"]),
        snr=mean(shaped["snr"]),
        flags=flags,
        n_exposures_used=n_used,
        exposure_flags=eflags,
        scatter_sigma_u_px=scat_u,
        scatter_sigma_v_px=scat_v,
        size_px=mean(shaped["size"]),
        elongation=mean(shaped["elongation"]),
        sigma_flux_dn=sigma_of_mean(shaped["sigma_flux"]),
        trace_px2=mean(shaped["trace"]),
        shear_a_px2=mean(shaped["shear_a"]),
        shear_b_px2=mean(shaped["shear_b"]),
        sigma_trace_px2=sigma_of_mean(shaped["sigma_trace"]),
        sigma_shear_a_px2=sigma_of_mean(shaped["sigma_shear_a"]),
        sigma_shear_b_px2=sigma_of_mean(shaped["sigma_shear_b"]),
        sigma_peak_dn=sigma_of_mean(shaped["sigma_peak"]),
        corr_flux_trace=mean(shaped["corr_flux_trace"]),
        trefoil_a_px3=mean(shaped["tre_a"]),
        trefoil_b_px3=mean(shaped["tre_b"]),
        sigma_trefoil_a_px3=sigma_of_mean(shaped["sigma_tre_a"]),
        sigma_trefoil_b_px3=sigma_of_mean(shaped["sigma_tre_b"]),
    )


# The float values :func:`_measure_planes` returns for every plane.
_PER_PLANE_KEYS = (
    "u", "v", "sigma_u", "sigma_v", "flux", "peak", "snr", "size", "elongation",
    "sigma_flux", "trace", "shear_a", "shear_b", "sigma_trace", "sigma_shear_a",
    "sigma_shear_b", "sigma_peak", "corr_flux_trace", "tre_a", "tre_b", "sigma_tre_a",
    "sigma_tre_b",
)  # fmt: skip


def _measure_stack(data, opts, *, subtract_threshold=True):
    k_count, n_exp, h, w = data.shape
    planes = data.reshape(k_count * n_exp, h, w)
    per_chunk = max(1, _CHUNK_PIXELS // (h * w))
    parts = [
        _measure_planes(planes[i : i + per_chunk], opts, subtract_threshold=subtract_threshold)
        for i in range(0, planes.shape[0], per_chunk)
    ]
    if not parts:
        per = {key: np.empty(0) for key in _PER_PLANE_KEYS}
        per["flags"] = np.empty(0, dtype=np.int64)
    else:
        per = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    return _combine(per, k_count, n_exp)


def measure_windows(
    stack,
    *,
    saturation_dn,
    threshold_sigma=4.0,
    min_snr=10.0,
    gain_e_per_dn=None,
    read_noise_e=None,
    expected_size_px=None,
    max_elongation=_DEFAULT_MAX_ELONGATION,
):
    """Centroids of the targets in K windows, each with n exposures.

    Vectorised over all windows and exposures. In every exposure: background and
    noise sigma from the window's outer ring (:data:`BORDER_PX` px: median and
    1.4826 MAD), pixels above ``threshold = background + threshold_sigma * sigma``
    kept as ``I - threshold`` (the rest 0), the connected blob nearest the window's
    centre taken as the target (of blobs of 2 px or more and >= 5 % of the brightest
    one's flux; another such blob flags CONTAMINATED), its grey-weighted centroid
    and flags. The exposures of a window are then
    averaged: the good ones (no flag) only, with the DROPPED_EXPOSURES flag when some
    were left out; a window without a good exposure averages every exposure with a
    centroid and keeps their flags (a saturated target is reported, flagged).

    Parameters
    ----------
    stack : array_like, (K, n, h, w)
        Pixel values, DN (uint16 from a camera, or float), indexed
        ``[window, exposure, v, u]``; windows at least :data:`MIN_WINDOW_PX` px a
        side, and for an unbiased background at least twice the target's size.
    saturation_dn : float
        Pixel value at and above which a pixel is saturated (e.g. 4095 for a 12-bit
        camera); ``inf`` for none.
    threshold_sigma : float, optional
        Threshold above the local background, in background noise sigmas.
    min_snr : float, optional
        Exposures whose blob has a lower signal-to-noise ratio are flagged FAINT.
    gain_e_per_dn : float, optional
        Camera gain, electrons per DN. Given, the target's photon noise enters the
        uncertainties; else they hold the background noise only.
    read_noise_e : float, optional
        Read noise, electrons (needs ``gain_e_per_dn``): a floor of the background
        noise, for windows whose border is too flat to measure it.
    expected_size_px : float, optional
        Expected diameter of the target image (second-moment diameter, see
        :attr:`CentroidResult.size_px`); a blob more than 1.5 times larger is flagged
        CONTAMINATED. Not checked when None.
    max_elongation : float, optional
        A blob with a larger second-moment axis ratio is flagged CONTAMINATED.

    Returns
    -------
    CentroidResult
        Positions in window coordinates: ``(0, 0)`` the centre of the window's
        top-left pixel.

    Raises
    ------
    InputError
        When ``stack`` is not 4-D numbers, windows are too small, pixels are not
        finite, or an option is out of range.
    """
    opts = _options(
        saturation_dn,
        threshold_sigma,
        min_snr,
        gain_e_per_dn,
        read_noise_e,
        expected_size_px,
        max_elongation,
    )
    return _measure_stack(_stack(stack), opts)


# --------------------------------------------------------------------------------------
# Targets on a sensor
# --------------------------------------------------------------------------------------


def _window_px(value):
    if isinstance(value, bool):
        raise InputError(f"window_px = {value!r}: expected a whole number of pixels")
    try:
        ok = float(value) == int(value)
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok or int(value) < MIN_WINDOW_PX:
        raise InputError(
            f"window_px = {value!r}: expected a whole number of pixels >= {MIN_WINDOW_PX}"
        )
    return int(value)


_MOMENT_FIELDS = (
    "sigma_flux_dn", "trace_px2", "shear_a_px2", "shear_b_px2", "sigma_trace_px2",
    "sigma_shear_a_px2", "sigma_shear_b_px2", "sigma_peak_dn", "corr_flux_trace",
    "trefoil_a_px3", "trefoil_b_px3", "sigma_trefoil_a_px3", "sigma_trefoil_b_px3",
)  # fmt: skip


def _missing_result(k_count, n_exp):
    nan = np.full(k_count, np.nan)
    return CentroidResult(
        u_px=nan,
        v_px=nan.copy(),
        sigma_u_px=nan.copy(),
        sigma_v_px=nan.copy(),
        flux_dn=nan.copy(),
        peak_dn=nan.copy(),
        snr=nan.copy(),
        flags=np.full(k_count, int(TargetFlag.MISSING), dtype=np.int64),
        n_exposures_used=np.zeros(k_count, dtype=np.int64),
        exposure_flags=np.full((k_count, n_exp), int(TargetFlag.MISSING), dtype=np.int64),
        scatter_sigma_u_px=nan.copy(),
        scatter_sigma_v_px=nan.copy(),
        size_px=nan.copy(),
        elongation=nan.copy(),
        **{name: nan.copy() for name in _MOMENT_FIELDS},
    )


def measure_targets(source, uv_px, *, window_px, **options):
    """Centroids of K targets on one camera's sensor, reading only their windows.

    A square window of ``window_px`` is cut around each expected position (the
    nearest pixel centre at its middle) and read with :meth:`FrameSource.window`;
    nothing else of the frames is touched. A window reaching past the sensor edge is
    clipped and the target flagged EDGE; an expected position off the sensor (or
    NaN), a clipped window smaller than :data:`MIN_WINDOW_PX`, or a window that no
    readout ROI holds (:class:`~dishsurf.photogrammetry.frames.MissingWindow`) gives
    MISSING.

    Parameters
    ----------
    source : FrameSource
        All exposures of the camera in this epoch.
    uv_px : array_like, (K, 2)
        Expected ``(u, v)`` of the targets on the sensor, px (e.g. from
        ``Camera.project`` or the reference epoch's centroids).
    window_px : int
        Side of the windows, px: at least twice the target's image, plus the expected
        motion of the image.
    **options
        Keyword options of :func:`measure_windows` (``saturation_dn`` required).

    Returns
    -------
    CentroidResult
        Positions in sensor coordinates.

    Raises
    ------
    InputError
        When ``uv_px`` is not ``(K, 2)`` numbers, ``window_px`` is too small, or an
        option of :func:`measure_windows` is bad.
    """
    if not isinstance(source, FrameSource):
        raise InputError(f"source: expected a FrameSource, got {type(source).__name__}")
    size = _window_px(window_px)
    uv = _uv_rows(uv_px, "uv_px")
    # Checked once, here, so that a bad option fails before any pixel is read.
    opts = _options(
        **{
            "threshold_sigma": 4.0,
            "min_snr": 10.0,
            "gain_e_per_dn": None,
            "read_noise_e": None,
            "expected_size_px": None,
            "max_elongation": _DEFAULT_MAX_ELONGATION,
            **_known_options(options),
        }
    )
    n_exp, height, width = source.shape
    k_count = uv.shape[0]
    result = _missing_result(k_count, n_exp)
    if k_count == 0:
        return result

    centre, on_sensor = _window_centres(uv, width, height)
    lo = centre - size // 2
    hi = lo + size
    lo_c = np.maximum(lo, 0)
    hi_c = np.minimum(hi, [width, height])
    clipped = ((lo_c != lo) | (hi_c != hi)).any(axis=1)
    too_small = ((hi_c - lo_c) < MIN_WINDOW_PX).any(axis=1)

    full, full_windows, partial = [], [], []
    for k in np.flatnonzero(on_sensor & ~too_small):
        (u0, v0), (u1, v1) = lo_c[k], hi_c[k]
        try:
            pixels = source.window(int(u0), int(v0), int(u1 - u0), int(v1 - v0))
        except MissingWindow:
            continue
        if clipped[k]:
            partial.append((k, pixels))
        else:
            full.append(k)
            full_windows.append(pixels)

    fields = {name: getattr(result, name).copy() for name in result.__dataclass_fields__}

    def put(indices, res, extra_flags):
        origin = lo_c[indices].astype(np.float64)
        for name in fields:
            fields[name][indices] = getattr(res, name)
        fields["u_px"][indices] += origin[:, 0]
        fields["v_px"][indices] += origin[:, 1]
        fields["flags"][indices] |= extra_flags
        fields["exposure_flags"][indices] |= extra_flags

    if full:
        idx = np.asarray(full)
        put(idx, _measure_stack(_stack(np.stack(full_windows)), opts), 0)
    # Clipped windows differ in shape: measured one by one (rare, at the sensor edge).
    for k, pixels in partial:
        res = _measure_stack(_stack(np.asarray(pixels)[None]), opts)
        put(np.array([k]), res, int(TargetFlag.EDGE))
    # A window that cannot be cut at the edge is MISSING and EDGE both.
    edge_missing = on_sensor & too_small
    fields["flags"][edge_missing] |= int(TargetFlag.EDGE)
    fields["exposure_flags"][edge_missing] |= int(TargetFlag.EDGE)
    return CentroidResult(**fields)


def _window_centres(uv, width, height):
    """Centre pixel of each target's window (as :func:`measure_targets` cuts it), and
    whether the target is on the sensor at all."""
    finite = np.isfinite(uv).all(axis=1)
    on_sensor = (
        finite
        & (uv[:, 0] >= -0.5)
        & (uv[:, 0] <= width - 0.5)
        & (uv[:, 1] >= -0.5)
        & (uv[:, 1] <= height - 0.5)
    )
    centre = np.floor(np.where(on_sensor[:, None], uv, 0.0) + 0.5).astype(np.int64)
    return centre, on_sensor


def remeasure_targets(source, measured, measured_uv_px, uv_px, *, window_px, **options):
    """Centroids at ``uv_px``, reusing those ``measured`` at ``measured_uv_px``.

    A target whose window at ``uv_px`` is the one it was measured in (the same centre
    pixel) keeps its result, which is the one :func:`measure_targets` would give; the
    others are measured again. The reference epoch uses it when its targets were
    found in their designed windows (most are within a fraction of a pixel).

    Parameters
    ----------
    source : FrameSource
        The frames ``measured`` was taken from.
    measured : CentroidResult
        :func:`measure_targets` of ``source`` at ``measured_uv_px``, with the same
        ``window_px`` and options.
    measured_uv_px, uv_px : (K, 2) array_like
        Where each target was measured and where it is wanted, px.
    window_px : int
        Side of the windows, px.
    **options
        Keyword options of :func:`measure_windows`.

    Returns
    -------
    CentroidResult
        As ``measure_targets(source, uv_px, window_px=window_px, **options)``.

    Examples
    --------
    >>> from dishsurf.photogrammetry.frames import ArrayFrames
    >>> v, u = np.mgrid[0:64, 0:64]
    >>> frame = 100.0 + 3000.0 * ((u - 30.2) ** 2 + (v - 33.6) ** 2 <= 16.0)
    >>> src = ArrayFrames("c", frame.astype(np.uint16))
    >>> first = measure_targets(src, [[30.4, 33.8]], window_px=24, saturation_dn=65535)
    >>> print(np.round(first.uv_px, 1))  # the same centre pixel (30, 34): kept
    [[30.3 33.6]]
    >>> remeasure_targets(src, first, [[30.4, 33.8]], first.uv_px,
    ...                   window_px=24, saturation_dn=65535) is first
    True
    """
    if not isinstance(source, FrameSource):
        raise InputError(f"source: expected a FrameSource, got {type(source).__name__}")
    old = _uv_rows(measured_uv_px, "measured_uv_px")
    new = _uv_rows(uv_px, "uv_px")
    if not (len(old) == len(new) == len(measured)):
        raise InputError(
            f"measured_uv_px ({len(old)}), uv_px ({len(new)}) and measured ({len(measured)}): "
            "expected one row each per target"
        )
    _, height, width = source.shape
    c_old, on_old = _window_centres(old, width, height)
    c_new, on_new = _window_centres(new, width, height)
    again = np.flatnonzero(~(on_old & on_new & (c_old == c_new).all(axis=1)))
    if not again.size:
        return measured
    redone = measure_targets(source, new[again], window_px=window_px, **options)
    fields = {name: getattr(measured, name).copy() for name in measured.__dataclass_fields__}
    for name in fields:
        fields[name][again] = getattr(redone, name)
    return CentroidResult(**fields)


def _uv_rows(value, name):
    try:
        uv = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a (K, 2) array of numbers") from None
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise InputError(f"{name}: expected shape (K, 2), got {uv.shape}")
    return uv


_OPTION_NAMES = (
    "saturation_dn",
    "threshold_sigma",
    "min_snr",
    "gain_e_per_dn",
    "read_noise_e",
    "expected_size_px",
    "max_elongation",
)


def _known_options(options):
    unknown = sorted(set(options) - set(_OPTION_NAMES))
    if unknown:
        raise InputError(
            f"unknown option(s) {', '.join(unknown)}; measure_windows takes "
            + ", ".join(_OPTION_NAMES)
        )
    if "saturation_dn" not in options:
        raise InputError("saturation_dn is required (the camera's saturation level, DN)")
    return options
