"""Finding a camera's targets in the reference epoch when its pose is uncertain.

The designed images (``Camera.project`` of the designed targets) are off by the
camera's pose error: 0.1 deg of pointing moves every image of a 90 mm lens with
3.2 um pixels by ~49 px, more than its measurement window. So the reference epoch
is searched, not windowed:

1. Around every designed image a square region is searched for blobs
   (:func:`.detect.detect_in_window`, the mean of the exposures), its half-side the
   image motion the stated pose uncertainty can cause plus the image's own size;
   regions are cut to the sensor (and, for a camera read out in windows, to its
   readout ROIs). Blobs found twice (overlapping regions) are kept once; a blob
   near a region's border that is not the sensor's is left out (it may be cut).
2. A pose error moves all images nearly together: the common shift is the one,
   among all target-to-blob vectors, that brings the most designed images onto a
   blob (within a tolerance that holds the rest of the pose's effect: the roll
   about the optical axis and the parallax of near against far targets).
3. The targets matched uniquely at that shift fix the camera's pose: three
   rotations and the centre, fitted to their blobs by least squares with the stated
   uncertainties as a prior (so that a few or one-range targets still give a
   determined fit).
4. The targets are projected with the fitted pose and matched again, tightly
   (:func:`.match.match_targets`, a unique blob within a few px); then once more
   after a refit to all of those matches.

A target without a unique blob in the last match is left unmatched with its
reason (:class:`~.match.MatchStatus`), never guessed: a wrong id moves a point to
another place on the dish.

Most cameras stand where they were described to within a few pixels of image, and
for them the search is not needed: :func:`found_at_designed` takes the centroids
measured in windows at the designed images (which the reference epoch measures
anyway) and accepts them when every designed image on the sensor holds one clean
blob within the tight match distance. A pose error large enough to put one target's
image on another's designed image empties the window of the target at the far end
of the pattern (nothing moves onto it), so a wrong id cannot pass; any window that
fails sends the camera to the search.

Examples
--------
>>> from dishsurf.telescope import load_telescope
>>> from dishsurf.simulate.frames import render_epoch
>>> from dishsurf.photogrammetry.frames import ArrayFrames
>>> tel = load_telescope("generic-small")
>>> mc = tel.camera("U01C1")
>>> out = render_epoch(tel, cameras=["U01C1"], exposures=1, rng=1)
>>> xyz = tel.target_table.xyz_m[mc.targets]
>>> found = find_targets(ArrayFrames(mc.id, out.frames[mc.id]), mc.camera, xyz,
...                      size_px=np.full(len(xyz), 13.0))
>>> bool(np.all(found.matched))
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from dishsurf.errors import InputError
from dishsurf.photogrammetry.centroid import BORDER_PX, TargetFlag
from dishsurf.photogrammetry.detect import detect_in_window
from dishsurf.photogrammetry.frames import MissingWindow, RoiFrames
from dishsurf.photogrammetry.match import MatchStatus, match_targets

__all__ = [
    "DEFAULT_CENTRE_UNCERTAINTY_M",
    "DEFAULT_POSE_UNCERTAINTY_DEG",
    "FoundTargets",
    "find_targets",
    "found_at_designed",
    "search_radius_px",
]

#: Pointing error of a camera against its description that the search covers, deg
#: (a bound, any axis): a camera set up with a level and a survey, not calibrated.
DEFAULT_POSE_UNCERTAINTY_DEG = 0.2
#: Error of a camera's optical centre that the search covers, m (a bound).
DEFAULT_CENTRE_UNCERTAINTY_M = 0.01
_DEFAULT_POSE_RAD = math.radians(DEFAULT_POSE_UNCERTAINTY_DEG)

# Besides the pose, the designed images are off by the dish's own state at the
# reference epoch (mm) and the lens model; the tight match allows this much.
_TIGHT_PX = 4.0
# The fit's blob positions are good to about this (blob centroids, deformation).
_FIT_SIGMA_PX = 1.0
# Blobs closer than this fraction of the smallest image are one blob found twice.
_SAME_BLOB = 0.5
# A designed window whose centroid has one of these has no clean blob of its own:
# none, one cut by the window or the sensor, a second blob, or one too faint for the
# search's threshold. Its camera is searched.
_NOT_FOUND = TargetFlag.MISSING | TargetFlag.EDGE | TargetFlag.CONTAMINATED | TargetFlag.FAINT
# Fewer matched images than this fix no pose, and prove nothing about the ids.
_MIN_CONFIRMED = 3


@dataclass(frozen=True)
class FoundTargets:
    """Which blob of the reference epoch is which target.

    Attributes
    ----------
    uv_px : (K, 2) ndarray
        The matched blob's centre, px; NaN where unmatched.
    status : (K,) int ndarray
        :class:`~dishsurf.photogrammetry.match.MatchStatus` of each target.
    predicted_uv_px : (K, 2) ndarray
        The targets projected with the fitted pose, px.
    rotation_rad : (3,) ndarray
        Fitted turn of the camera from its description (rotation vector, camera
        frame, intrinsic: as :class:`~dishsurf.camera.drift.CameraDrift` turns it).
    centre_offset_m : (3,) ndarray
        Fitted offset of its optical centre, dish frame, m.
    shift_px : (2,) ndarray
        The common image shift of step 2.
    n_blobs : int
        Blobs found in the search regions.
    """

    uv_px: np.ndarray
    status: np.ndarray
    predicted_uv_px: np.ndarray
    rotation_rad: np.ndarray
    centre_offset_m: np.ndarray
    shift_px: np.ndarray
    n_blobs: int

    @property
    def matched(self):
        """``(K,)`` bool: the target has its blob."""
        return self.status == int(MatchStatus.MATCHED)

    def reasons(self):
        """Status names of every target."""
        return [MatchStatus(int(s)).name for s in self.status]


def search_radius_px(camera, xyz_m, *, pose_uncertainty_rad, centre_uncertainty_m):
    """How far the stated pose uncertainty can move each target's image, px.

    ``f_px * tan(pose) * (1 + tan(field)^2)`` for the pointing (a turn moves an
    image at field angle ``alpha`` by ``f / cos^2(alpha)`` per radian) plus
    ``f_px * centre / depth`` for the centre.

    Parameters
    ----------
    camera : Camera
        The described camera.
    xyz_m : (K, 3) ndarray
        Targets, m.
    pose_uncertainty_rad, centre_uncertainty_m : float
        The bounds.

    Returns
    -------
    (K,) ndarray
    """
    f_px = camera.intrinsics.fx_px
    pc = camera.pose.world_to_camera(xyz_m)
    with np.errstate(invalid="ignore", divide="ignore"):
        tan2 = (pc[:, 0] ** 2 + pc[:, 1] ** 2) / pc[:, 2] ** 2
        return f_px * (
            math.tan(pose_uncertainty_rad) * (1.0 + tan2) + centre_uncertainty_m / pc[:, 2]
        )


def _regions(source, centres, half):
    """Search rectangles ``(u0, v0, u1, v1)`` (exclusive ends) cut to the readout.

    Also whether each side is the sensor's edge (a blob there is cut by the sensor,
    not by the region, and is kept).
    """
    _, height, width = source.shape
    out = []
    rois = None
    if isinstance(source, RoiFrames):
        h, w = source.windows.shape[2:]
        o = np.asarray(source.origins, dtype=np.int64).reshape(-1, 2)
        rois = np.column_stack([o, o + [w, h]])
    for (u, v), r in zip(centres, half, strict=True):
        box = np.array(
            [max(0, math.floor(u - r)), max(0, math.floor(v - r)),
             min(width, math.ceil(u + r) + 1), min(height, math.ceil(v + r) + 1)]
        )  # fmt: skip
        if rois is None:
            cuts = [box]
        else:  # every readout window the square meets, whole (they are small)
            meet = np.all(np.maximum(box[:2], rois[:, :2]) < np.minimum(box[2:], rois[:, 2:]), 1)
            cuts = list(rois[meet])
        for c in cuts:
            if c[2] - c[0] >= 16 and c[3] - c[1] >= 16:
                out.append(c)
    if not out:
        return np.zeros((0, 4), dtype=np.int64)
    return np.unique(np.array(out, dtype=np.int64), axis=0)


def _blobs(source, regions, *, margin_px, merge_px, options):
    """Blob centres of all regions, each blob once, ``(M, 2)``."""
    _, height, width = source.shape
    found, inner = [], []
    for u0, v0, u1, v1 in regions:
        try:
            b = detect_in_window(source, int(u0), int(v0), int(u1 - u0), int(v1 - v0), **options)
        except MissingWindow:
            continue
        uv = b.uv_px[np.isfinite(b.uv_px).all(axis=1)]
        # Distance to the nearest side that is not the sensor's edge.
        sides = np.column_stack(
            [
                np.where(u0 > 0, uv[:, 0] - u0, np.inf),
                np.where(v0 > 0, uv[:, 1] - v0, np.inf),
                np.where(u1 < width, u1 - 1 - uv[:, 0], np.inf),
                np.where(v1 < height, v1 - 1 - uv[:, 1], np.inf),
            ]
        )
        keep = sides.min(axis=1) >= margin_px
        found.append(uv[keep])
        inner.append(sides.min(axis=1)[keep])
    if not found:
        return np.zeros((0, 2))
    uv = np.vstack(found)
    depth = np.concatenate(inner)
    # Of a blob found in several regions, keep the sighting deepest inside one.
    kept = []
    for k in np.argsort(-depth, kind="stable"):
        if all(np.hypot(*(uv[k] - uv[j])) >= merge_px for j in kept):
            kept.append(k)
    return uv[np.sort(np.asarray(kept, dtype=np.int64))]


def _common_shift(blobs, pred, search, tol):
    """The target-to-blob vector that puts the most predictions onto a blob."""
    ok = np.isfinite(pred).all(axis=1)
    if not len(blobs) or not ok.any():
        return np.zeros(2)
    tree = cKDTree(blobs)
    p = pred[ok]
    best, best_key = np.zeros(2), (0, -np.inf)
    for k, near in enumerate(tree.query_ball_point(p, search[ok])):
        for j in near:
            d = blobs[j] - p[k]
            dist, _ = tree.query(p + d, distance_upper_bound=tol)
            hit = np.isfinite(dist)
            key = (int(hit.sum()), -float(dist[hit].sum()))
            if key > best_key:
                best, best_key = d, key
    return best


def _project(camera, params, xyz):
    """Pixels of ``xyz`` seen by the camera turned by ``params[:3]`` (rotation vector,
    camera frame) and moved by ``params[3:]`` (m), and ``d(u, v)/d(params)`` for a
    small further turn and move: ``(uv (N, 2), jac (N, 2, 6))``.

    The camera point is ``X = R^T (p - c)``; a further turn ``exp([d]x)`` on the right
    gives ``dX/dd = [X]x``, a move of the centre ``dX/dc = -R^T``.
    """
    rot = (camera.pose.rotation * Rotation.from_rotvec(params[:3])).as_matrix()
    x = (xyz - (np.asarray(camera.pose.centre_m) + params[3:])) @ rot
    uv, j = camera.intrinsics.project(x, jacobian=True)
    skew = np.zeros((len(x), 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -x[:, 2], x[:, 1], -x[:, 0]
    skew -= skew.transpose(0, 2, 1)
    jac = np.concatenate([j @ skew, -j @ rot.T], axis=2)
    return uv, jac


def _fit_pose(camera, xyz, uv, prior_sigma, start, *, iterations=3):
    """Turn and move that project ``xyz`` onto ``uv``, with the uncertainties as a prior.

    Gauss-Newton on the design matrix of :func:`_project` (px over ``_FIT_SIGMA_PX``)
    stacked over the prior's rows (``params / prior_sigma``).
    """
    params = np.array(start, dtype=float)
    if not len(xyz):
        return params
    for _ in range(iterations):
        pred, jac = _project(camera, params, xyz)
        ok = np.isfinite(pred).all(axis=1)
        a = np.vstack([jac[ok].reshape(-1, 6) / _FIT_SIGMA_PX, np.diag(1.0 / prior_sigma)])
        r = np.concatenate([(uv[ok] - pred[ok]).ravel() / _FIT_SIGMA_PX, -params / prior_sigma])
        step = np.linalg.lstsq(a, r, rcond=None)[0]
        turn = Rotation.from_rotvec(params[:3]) * Rotation.from_rotvec(step[:3])
        params = np.r_[turn.as_rotvec(), params[3:] + step[3:]]
    return params


def _tight_px(size):
    """Distance of the tight match, px: the prediction's error plus a quarter image."""
    return _TIGHT_PX + 0.25 * float(np.nanmax(size, initial=0.0))


def _prior(pose_uncertainty_rad, centre_uncertainty_m):
    return np.r_[
        np.full(3, max(pose_uncertainty_rad, 1e-9)), np.full(3, max(centre_uncertainty_m, 1e-6))
    ]


def found_at_designed(
    camera,
    xyz_m,
    measured,
    *,
    size_px,
    pose_uncertainty_rad=_DEFAULT_POSE_RAD,
    centre_uncertainty_m=DEFAULT_CENTRE_UNCERTAINTY_M,
):
    """The targets as found at their designed images, or None when they must be searched.

    Accepted when every target whose designed image lies on the sensor (or near
    enough to reach onto it) has, in the
    window centred there, a centroid without MISSING, EDGE, CONTAMINATED or FAINT
    within the tight match distance (``4 px + size / 4``) of the designed image, no
    two of them on one blob, and at least three of them. Then no search can do
    better: each window holds one blob, the one nearest the target's designed image,
    and a pose error large enough to give a target its neighbour's blob would leave
    the window of the target at the pattern's far end empty. The pose is then one
    linear least-squares step from the description (the images moved by a few px at
    most), with the uncertainties as its prior.

    Parameters
    ----------
    camera : Camera
        The camera as described.
    xyz_m : (K, 3) ndarray
        Designed positions of its targets (reference targets included), m.
    measured : CentroidResult
        Centroids measured in windows centred on ``camera.project(xyz_m)``.
    size_px : (K,) ndarray
        Expected diameter of each image, px.
    pose_uncertainty_rad, centre_uncertainty_m : float
        The prior of the pose fit (as :func:`find_targets`).

    Returns
    -------
    FoundTargets or None
        None: some designed window failed, search (:func:`find_targets`).

    Examples
    --------
    >>> from dishsurf.telescope import load_telescope
    >>> from dishsurf.simulate.frames import render_epoch
    >>> from dishsurf.photogrammetry.centroid import measure_targets
    >>> from dishsurf.photogrammetry.frames import ArrayFrames
    >>> tel = load_telescope("generic-small")
    >>> mc = tel.camera("U01C1")
    >>> out = render_epoch(tel, cameras=["U01C1"], exposures=1, rng=1)
    >>> xyz = tel.target_table.xyz_m[mc.targets]
    >>> src = ArrayFrames(mc.id, out.frames[mc.id])
    >>> res = measure_targets(src, mc.camera.project(xyz), window_px=40, saturation_dn=4095)
    >>> found = found_at_designed(mc.camera, xyz, res, size_px=np.full(len(xyz), 13.0))
    >>> bool(found.matched.all())
    True
    """
    _validated(pose_uncertainty_rad, centre_uncertainty_m)
    xyz = np.asarray(xyz_m, dtype=float).reshape(-1, 3)
    size = np.broadcast_to(np.asarray(size_px, dtype=float), (len(xyz),))
    if len(measured) != len(xyz):
        raise InputError(
            f"measured: {len(measured)} centroids for {len(xyz)} targets; expected one each"
        )
    pred, jac = _project(camera, np.zeros(6), xyz)
    tight = _tight_px(size)
    # An image within this of the sensor may still reach onto it: it must be found
    # (near the edge it is cut, EDGE, and the camera is searched).
    seen = camera.in_sensor(pred, margin_px=-(tight + 0.5 * float(np.nanmax(size, initial=0.0))))
    uv = measured.uv_px
    clean = (np.asarray(measured.flags) & int(_NOT_FOUND)) == 0
    with np.errstate(invalid="ignore"):
        near = np.hypot(*(uv - pred).T) <= tight
    if not np.all(clean[seen] & near[seen]) or seen.sum() < _MIN_CONFIRMED:
        return None
    merge = max(2.0, _SAME_BLOB * float(np.nanmin(size, initial=4.0)))
    if cKDTree(uv[seen]).query_pairs(merge):
        return None
    # One linear step from the description: the images moved by a few px, so the
    # step's second-order error is ~(1e-4 rad)^2 of the focal length, far below a px.
    prior = _prior(pose_uncertainty_rad, centre_uncertainty_m)
    a = np.vstack([jac[seen].reshape(-1, 6) / _FIT_SIGMA_PX, np.diag(1.0 / prior)])
    r = np.concatenate([(uv[seen] - pred[seen]).ravel() / _FIT_SIGMA_PX, np.zeros(6)])
    params = np.linalg.lstsq(a, r, rcond=None)[0]
    status = np.where(seen, int(MatchStatus.MATCHED), int(MatchStatus.NO_CANDIDATE))
    return FoundTargets(
        uv_px=np.where(seen[:, None], uv, np.nan),
        status=status.astype(np.int64),
        predicted_uv_px=pred + jac @ params,
        rotation_rad=params[:3].copy(),
        centre_offset_m=params[3:].copy(),
        shift_px=np.mean(uv[seen] - pred[seen], axis=0),
        n_blobs=int(seen.sum()),
    )


def _validated(pose_uncertainty_rad, centre_uncertainty_m):
    for name, value in (
        ("pose_uncertainty", pose_uncertainty_rad),
        ("centre_uncertainty_m", centre_uncertainty_m),
    ):
        if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
            raise InputError(f"{name} = {value!r}: expected a number >= 0")


def find_targets(
    source,
    camera,
    xyz_m,
    *,
    size_px,
    pose_uncertainty_rad=_DEFAULT_POSE_RAD,
    centre_uncertainty_m=DEFAULT_CENTRE_UNCERTAINTY_M,
    threshold_sigma=5.0,
):
    """Find and label a camera's targets in its reference epoch (see the module text).

    Parameters
    ----------
    source : FrameSource
        The camera's reference frames (all exposures; they are averaged).
    camera : Camera
        The camera as described (its pose off by up to the uncertainties).
    xyz_m : (K, 3) ndarray
        Designed positions of its targets (reference targets included), m.
    size_px : (K,) ndarray
        Expected diameter of each image, px, blur included.
    pose_uncertainty_rad : float
        Largest pointing error the search covers, rad, any axis.
    centre_uncertainty_m : float
        Largest error of the optical centre it covers, m.
    threshold_sigma : float
        Detection threshold, noise sigmas above the region's median.

    Returns
    -------
    FoundTargets

    Raises
    ------
    InputError
        A negative or non-finite uncertainty.
    """
    _validated(pose_uncertainty_rad, centre_uncertainty_m)
    xyz = np.asarray(xyz_m, dtype=float).reshape(-1, 3)
    size = np.broadcast_to(np.asarray(size_px, dtype=float), (len(xyz),))
    pred = camera.project(xyz)
    reach = search_radius_px(
        camera,
        xyz,
        pose_uncertainty_rad=pose_uncertainty_rad,
        centre_uncertainty_m=centre_uncertainty_m,
    )
    reach = np.nan_to_num(reach, nan=0.0) + _TIGHT_PX
    margin = 0.5 * float(np.nanmax(size, initial=0.0)) + BORDER_PX + 2
    seen = np.isfinite(pred).all(axis=1)
    regions = _regions(source, pred[seen], reach[seen] + 2 * margin)
    merge = max(2.0, _SAME_BLOB * float(np.nanmin(size, initial=4.0)))
    blobs = _blobs(
        source,
        regions,
        margin_px=margin,
        merge_px=merge,
        # The blobs' own centroids: the matched ones are measured again in their windows.
        options={"threshold_sigma": threshold_sigma, "refine": False},
    )

    # What a common shift leaves: the roll about the axis and the near-far parallax.
    pc = camera.pose.world_to_camera(xyz)
    cx, cy = camera.intrinsics.matrix[0, 2], camera.intrinsics.matrix[1, 2]
    off_axis = np.hypot(pred[seen, 0] - cx, pred[seen, 1] - cy)
    depth = pc[seen, 2]
    roll = math.tan(pose_uncertainty_rad) * float(off_axis.max(initial=0.0))
    parallax = (
        camera.intrinsics.fx_px
        * centre_uncertainty_m
        * (1.0 / depth.min() - 1.0 / depth.max() if depth.size else 0.0)
    )
    loose = 2.0 * (roll + parallax) + _TIGHT_PX + 0.5 * float(np.nanmax(size, initial=0.0))

    shift = _common_shift(blobs, pred, reach, loose)
    first = match_targets(blobs, pred + shift, max_distance_px=loose)
    prior = _prior(pose_uncertainty_rad, centre_uncertainty_m)
    params = np.zeros(6)
    hit = first.index >= 0
    params = _fit_pose(camera, xyz[hit], blobs[first.index[hit]], prior, params)
    tight = _tight_px(size)
    predicted = _project(camera, params, xyz)[0]
    final = match_targets(blobs, predicted, max_distance_px=tight)
    hit = final.index >= 0
    params = _fit_pose(camera, xyz[hit], blobs[final.index[hit]], prior, params)
    predicted = _project(camera, params, xyz)[0]
    final = match_targets(blobs, predicted, max_distance_px=tight)
    uv = np.full((len(xyz), 2), np.nan)
    hit = final.index >= 0
    uv[hit] = blobs[final.index[hit]]
    return FoundTargets(
        uv_px=uv,
        status=np.asarray(final.status, dtype=np.int64),
        predicted_uv_px=predicted,
        rotation_rad=params[:3].copy(),
        centre_offset_m=params[3:].copy(),
        shift_px=np.asarray(shift, dtype=float),
        n_blobs=len(blobs),
    )
