"""Which detected blob is which target: unique nearest-neighbour matching.

On the reference epoch the designed targets are projected into each camera
(``Camera.project``) and matched to the blobs :func:`.detect.detect_blobs` found;
each matched blob then carries its target's id through all later epochs.

A pair is accepted only when it is unambiguous: the target has exactly one blob
within ``max_distance_px`` and that blob has no other target within the same
distance. Nothing is guessed: a target with two candidate blobs, or a blob two
targets could claim, is left unmatched with its reason (:class:`MatchStatus`), since
a wrong id moves a surface point to another place on the dish, which no later step
can detect. ``max_distance_px`` should cover the prediction error (pose,
calibration, dish deformation) and stay below half the image spacing of
neighbouring targets.

Examples
--------
>>> import numpy as np
>>> predicted = np.array([[100.0, 100.0], [200.0, 100.0], [300.0, 100.0]])
>>> detected = np.array([[301.5, 99.0], [100.8, 100.4], [202.0, 101.0], [204.0, 98.0]])
>>> m = match_targets(detected, predicted, max_distance_px=5.0)
>>> m.index.tolist()
[1, -1, 0]
>>> m.reasons()
['MATCHED', 'AMBIGUOUS', 'MATCHED']
>>> m.target_of_detected().tolist()
[2, 0, -1, -1]
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from dishsurf.errors import InputError
from dishsurf.validate import positive_float

__all__ = ["MatchStatus", "TargetMatch", "match_targets"]


class MatchStatus(enum.IntEnum):
    """Outcome of matching one predicted target."""

    #: One blob within the distance, and no other target near that blob.
    MATCHED = 0
    #: No blob within the distance, or no predicted position (NaN).
    NO_CANDIDATE = 1
    #: Two or more blobs within the distance of the target.
    AMBIGUOUS = 2
    #: Its one blob is also within the distance of another target.
    SHARED = 3


@dataclass(frozen=True)
class TargetMatch:
    """Assignment of K predicted targets to M detected blobs.

    Attributes
    ----------
    index : ndarray of int, (K,)
        Index into the detected blobs of each target's blob, -1 when unmatched.
    distance_px : ndarray, (K,)
        Distance from prediction to its blob, px; NaN when unmatched.
    status : ndarray of int, (K,)
        :class:`MatchStatus` of each target.
    n_detected : int
        M, the number of blobs offered.
    """

    index: np.ndarray
    distance_px: np.ndarray
    status: np.ndarray
    n_detected: int

    def reasons(self):
        """Status names of every target, for JSON and messages."""
        return [MatchStatus(int(s)).name for s in self.status]

    def target_of_detected(self):
        """``(M,)`` target index of every detected blob, -1 for blobs of no target."""
        out = np.full(self.n_detected, -1, dtype=np.int64)
        hit = self.index >= 0
        out[self.index[hit]] = np.flatnonzero(hit)
        return out


def _uv(value, name):
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected an (N, 2) array of numbers") from None
    if a.ndim == 1 and a.size == 0:
        a = a.reshape(0, 2)
    if a.ndim != 2 or a.shape[1] != 2:
        raise InputError(f"{name}: expected shape (N, 2), got {a.shape}")
    return a


def _neighbours(tree, points, radius):
    """Nearest index into ``tree`` and count (0, 1, 2 = two or more) within ``radius``."""
    if tree is None or points.shape[0] == 0:
        return np.zeros(points.shape[0], dtype=np.int64), np.zeros(points.shape[0], np.int64)
    dist, idx = tree.query(points, k=2, distance_upper_bound=radius)
    count = np.isfinite(dist).sum(axis=1)
    return idx[:, 0], count


def match_targets(detected_uv, predicted_uv, *, max_distance_px):
    """Give each predicted target its detected blob, where the pairing is unique.

    Parameters
    ----------
    detected_uv : array_like, (M, 2)
        Blob centres ``(u, v)``, px; rows with NaN are ignored.
    predicted_uv : array_like, (K, 2)
        Predicted target positions ``(u, v)``, px, e.g. ``Camera.project`` of the
        designed targets; NaN rows (not on the sensor) get NO_CANDIDATE.
    max_distance_px : float
        Largest accepted distance between prediction and blob, and the radius within
        which a second blob (or a second target) makes the pairing ambiguous.

    Returns
    -------
    TargetMatch

    Raises
    ------
    InputError
        When an array is not ``(N, 2)`` numbers or the distance is not positive.
    """
    det = _uv(detected_uv, "detected_uv")
    pred = _uv(predicted_uv, "predicted_uv")
    radius = positive_float(max_distance_px, "max_distance_px")

    det_ok = np.flatnonzero(np.isfinite(det).all(axis=1))
    pred_ok = np.flatnonzero(np.isfinite(pred).all(axis=1))
    det_tree = cKDTree(det[det_ok]) if det_ok.size else None
    pred_tree = cKDTree(pred[pred_ok]) if pred_ok.size else None
    # Counted within the same radius both ways: targets per blob and blobs per target.
    near_det, n_det = _neighbours(det_tree, pred[pred_ok], radius)
    _, n_pred = _neighbours(pred_tree, det[det_ok], radius)

    k_count = pred.shape[0]
    index = np.full(k_count, -1, dtype=np.int64)
    distance = np.full(k_count, np.nan)
    status = np.full(k_count, int(MatchStatus.NO_CANDIDATE), dtype=np.int64)
    status[pred_ok[n_det >= 2]] = MatchStatus.AMBIGUOUS
    one = n_det == 1
    shared = np.zeros(pred_ok.size, dtype=bool)
    shared[one] = n_pred[near_det[one]] >= 2
    status[pred_ok[one & shared]] = MatchStatus.SHARED
    ok = one & ~shared
    rows = pred_ok[ok]
    index[rows] = det_ok[near_det[ok]]
    distance[rows] = np.hypot(*(det[index[rows]] - pred[rows]).T)
    status[rows] = MatchStatus.MATCHED
    return TargetMatch(index=index, distance_px=distance, status=status, n_detected=det.shape[0])
