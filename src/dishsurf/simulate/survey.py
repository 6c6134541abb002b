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
:func:`calibration_scenario` puts both together for some units of a telescope: their
as-built cameras, what each sees (image positions with centroid noise, no rendering)
and the survey of all those points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from dishsurf.camera.model import Camera, Intrinsics, Pose
from dishsurf.io.survey import Survey

__all__ = [
    "CalibrationScenario",
    "CameraView",
    "SurveyDraw",
    "as_built_camera",
    "calibration_scenario",
    "k1_for_edge_scale",
    "simulate_survey",
    "telescope_points",
]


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
        Its target and reference tables.
    ids : sequence of str
        Target or reference ids.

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
        Their ids.
    rng : numpy.random.Generator
        Source of every random draw.
    scale_sigma : float
        1-sigma relative scale error of the instrument (1e-5: 10 ppm).
    eccentricity_m : float
        Distance of the surveyed point from the target centre, in the target plane.
    noise_m : float
        Isotropic 1-sigma instrument noise per coordinate.
    blunders : int
        Points surveyed wrong by ``blunder_m`` in a random direction.
    blunder_m : float
        How far a blunder is off, m.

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
        The designed camera.
    rng : numpy.random.Generator
        Source of the random moves.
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


def k1_for_edge_scale(intrinsics, fraction):
    """Radial k1 whose scale ``1 + 3 k1 r^2`` at the sensor's long edge is ``1 + fraction``.

    ``r`` is the normalised half-width ``(width / 2) / f``: the local image scale in
    the radial direction there differs from the centre's by ``fraction``.
    """
    r_edge = (intrinsics.width_px / 2) / intrinsics.fx_px
    return fraction / (3 * r_edge**2)


@dataclass(frozen=True)
class CameraView:
    """One as-built camera and what it sees.

    Attributes
    ----------
    mounted : dishsurf.telescope.MountedCamera
        As designed.
    true : Camera
    ids : tuple of str
        Targets on its sensor (edge margin kept) and the references it sees.
    uv_px : (K, 2) ndarray
        Their true centres projected by the true camera, plus centroid noise.
    """

    mounted: object
    true: Camera
    ids: tuple
    uv_px: np.ndarray


@dataclass(frozen=True)
class CalibrationScenario:
    """A survey draw and the views of the cameras it calibrates."""

    draw: SurveyDraw
    views: tuple


def calibration_scenario(
    tel, *, units, rng, lens=None, blunder_rate=0.02, centroid_px=0.05, **survey_options
):
    """As-built cameras of some units, their views, and the survey of what they see.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        Its cameras, targets and references as designed (the truth's positions).
    units : iterable of int
        Units whose cameras are calibrated.
    rng : numpy.random.Generator
        Source of every random draw.
    lens : (float, float), optional
        ``(focal_scale, edge_fraction)``: every true lens has that focal length over
        the design's and the radial distortion of :func:`k1_for_edge_scale`.
    blunder_rate : float
        Fraction of the surveyed points that are blunders (rounded).
    centroid_px : float
        1-sigma image noise per axis, px.
    **survey_options
        Passed to :func:`simulate_survey` (scale, eccentricity, noise, blunder size).

    Returns
    -------
    CalibrationScenario
    """
    tt, rt = tel.target_table, tel.reference_table
    margin = tel.measurement.edge_margin_px
    units = set(units)
    views = []
    for m in (m for m in tel.cameras_mounted if m.unit in units):
        extra = {}
        if lens is not None:
            extra = {"focal_scale": lens[0], "k1": k1_for_edge_scale(m.camera.intrinsics, lens[1])}
        true = as_built_camera(m.camera, rng=rng, **extra)
        on = np.flatnonzero(true.in_sensor(true.project(tt.xyz_m), margin_px=margin))
        ids = tuple(tt.ids[i] for i in on) + tuple(rt.ids[i] for i in tel.references_seen(m))
        views.append((m, true, ids))
    all_ids = sorted({k for _, _, ids in views for k in ids})
    xyz, facing = telescope_points(tel, all_ids)
    draw = simulate_survey(
        xyz, facing, all_ids, rng=rng, blunders=round(blunder_rate * len(all_ids)), **survey_options
    )
    row = {k: i for i, k in enumerate(all_ids)}
    out = []
    for m, true, ids in views:
        pts = xyz[[row[k] for k in ids]]
        uv = true.project(pts) + rng.normal(scale=centroid_px, size=(len(ids), 2))
        out.append(CameraView(m, true, ids, uv))
    return CalibrationScenario(draw, tuple(out))
