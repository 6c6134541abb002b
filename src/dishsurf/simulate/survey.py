"""Synthetic surveys and as-built cameras, for calibration tests and studies.

A survey instrument (laser tracker) measures the telescope's targets and references
in its own frame. :func:`simulate_survey` draws what it would report from the true
dish-frame positions: a random placement of the instrument, its scale error, the
offset of each surveyed point from the target centre the cameras see (eccentricity,
a fixed distance in a random direction in the target's plane), instrument noise, and
a few blunders (a wrong point, a fixed distance in a random direction). The sigma it
writes per point is the isotropic one that covers eccentricity and noise.

:func:`as_built_camera` turns a designed camera into a "true" one: its pose moved by
random amounts and, on request, its focal length and radial distortion changed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from dishsurf.camera.model import Camera, Intrinsics, Pose
from dishsurf.io.survey import Survey

__all__ = ["SurveyDraw", "as_built_camera", "simulate_survey", "telescope_points"]


@dataclass(frozen=True)
class SurveyDraw:
    """A simulated survey and its truth.

    Attributes
    ----------
    survey : Survey
        What the instrument reports (instrument frame).
    true_xyz_m : (N, 3) ndarray
        The target centres the cameras see, true dish frame.
    blunder_ids : tuple of str
    scale : float
        The instrument's true scale factor (1 + error).
    rotation : scipy.spatial.transform.Rotation
    shift_m : (3,) ndarray
        The instrument's placement: ``X_inst = scale * (rotation X_dish + shift)``.
    """

    survey: Survey
    true_xyz_m: np.ndarray
    blunder_ids: tuple
    scale: float
    rotation: Rotation
    shift_m: np.ndarray


def telescope_points(tel, ids):
    """Design positions and facing directions of target and reference ids.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
    ids : sequence of str

    Returns
    -------
    xyz_m, facing : (N, 3) ndarray
    """
    tt, rt = tel.target_table, tel.reference_table
    rows = {k: (tt, i) for i, k in enumerate(tt.ids)}
    rows.update({k: (rt, i) for i, k in enumerate(rt.ids)})
    xyz = np.array([rows[k][0].xyz_m[rows[k][1]] for k in ids], dtype=float)
    facing = np.array([rows[k][0].facing[rows[k][1]] for k in ids], dtype=float)
    return xyz.reshape(-1, 3), facing.reshape(-1, 3)


def _in_plane(facing, rng):
    """Random unit vectors perpendicular to each facing direction."""
    v = rng.normal(size=facing.shape)
    v -= np.einsum("ki,ki->k", v, facing)[:, None] * facing
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def simulate_survey(
    true_xyz_m,
    facing,
    ids,
    *,
    rng,
    scale_sigma=1e-5,
    eccentricity_m=0.5e-3,
    noise_m=50e-6,
    blunders=2,
    blunder_m=10e-3,
):
    """Draw a survey of the given points.

    Parameters
    ----------
    true_xyz_m, facing : (N, 3) array_like
        True target centres (dish frame, m) and the directions their faces point.
    ids : sequence of str
    rng : numpy.random.Generator
    scale_sigma : float
        1-sigma relative scale error of the instrument (1e-5: 10 ppm).
    eccentricity_m : float
        Distance of the surveyed point from the target centre, in the target plane.
    noise_m : float
        Isotropic 1-sigma instrument noise per coordinate.
    blunders : int
        Points surveyed wrong by ``blunder_m`` in a random direction.
    blunder_m : float

    Returns
    -------
    SurveyDraw
    """
    xyz = np.asarray(true_xyz_m, dtype=float)
    n = len(xyz)
    measured = xyz + eccentricity_m * _in_plane(np.asarray(facing, dtype=float), rng)
    measured += rng.normal(scale=noise_m, size=(n, 3))
    bad = rng.choice(n, size=blunders, replace=False)
    d = rng.normal(size=(blunders, 3))
    measured[bad] += blunder_m * d / np.linalg.norm(d, axis=1, keepdims=True)
    # The instrument stands somewhere near the dish, turned any way, with its scale.
    turn = Rotation.random(random_state=rng)
    shift = rng.uniform(-20.0, 20.0, 3)
    scale = 1.0 + rng.normal(scale=scale_sigma)
    inst = scale * (turn.apply(measured) + shift)
    # A fixed-length offset in a random in-plane direction: variance e^2/2 per plane
    # axis; the isotropic sigma covering it overstates the out-of-plane error.
    sigma = np.full(n, np.sqrt(eccentricity_m**2 / 2 + noise_m**2))
    survey = Survey(tuple(ids), inst, sigma, "<simulated survey>")
    return SurveyDraw(survey, xyz, tuple(ids[i] for i in sorted(bad)), scale, turn, shift)


def as_built_camera(
    design, *, rng, centre_sigma_m=5e-3, rotation_sigma_rad=2e-3, focal_scale=1.0, k1=None
):
    """A "true" camera: the designed one moved, and optionally its lens changed.

    Parameters
    ----------
    design : Camera
    rng : numpy.random.Generator
    centre_sigma_m, rotation_sigma_rad : float
        1-sigma per axis of the centre's and the rotation's departure from design.
    focal_scale : float
        Focal length of the truth over the design's.
    k1 : float, optional
        The truth's radial k1 (default: the design's).

    Returns
    -------
    Camera
    """
    pose = design.pose
    rot = Rotation.from_rotvec(rng.normal(scale=rotation_sigma_rad, size=3)) * pose.rotation
    centre = np.asarray(pose.centre_m) + rng.normal(scale=centre_sigma_m, size=3)
    intr = design.intrinsics
    dist = list(intr.distortion) + [0.0] * (4 - len(intr.distortion))
    if k1 is not None:
        dist[0] = k1
    true_intr = Intrinsics(
        focal_length_m=intr.focal_length_m * focal_scale,
        pixel_size_m=intr.pixel_size_m,
        width_px=intr.width_px,
        height_px=intr.height_px,
        principal_point_px=intr.principal_point_px,
        distortion=tuple(dist) if (k1 is not None or intr.distortion) else (),
    )
    return Camera(true_intr, Pose(rot, centre), id=design.id)
