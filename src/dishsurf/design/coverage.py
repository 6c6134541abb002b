"""Which camera sees which target, how well, and what that buys (seeds/000 s5).

For every camera and each target it is responsible for: where the target lands on
the sensor (off it, or within the edge margin), the incidence angle on the target's
face (retro-reflective sheeting returns little beyond ~60 deg), its foreshortened
image size, the image spacing to its nearest neighbour, and the per-epoch normal
error the centroid noise gives (:mod:`dishsurf.design.sensitivity`). A target seen
validly by several cameras combines them (inverse-variance); the prediction over the
dish is the RMS of the per-target sigmas.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dishsurf.design.sensitivity import sensitivity

__all__ = ["CameraCoverage", "Coverage", "coverage"]


@dataclass(frozen=True)
class CameraCoverage:
    """One camera's view of its assigned targets (arrays over those targets).

    Attributes
    ----------
    id : str
    targets : (K,) int ndarray
        Rows of the target table.
    uv_px : (K, 2) ndarray
        Image positions (NaN behind the camera).
    on_sensor : (K,) bool ndarray
        Inside the sensor by at least the edge margin.
    on_sensor_edge : (K,) bool ndarray
        Inside the sensor but within the edge margin.
    incidence_rad : (K,) ndarray
        Angle between the target's face normal and the direction to the camera.
    image_major_px, image_minor_px : (K,) ndarray
        Image diameter of the target and its foreshortened width.
    spacing_px : (K,) ndarray
        Distance to the nearest other target image on this sensor.
    sigma_normal_m : (K,) ndarray
        Per-epoch 1-sigma normal displacement (centroid noise, exposures averaged).
    valid : (K,) bool ndarray
        On the sensor, in front, incidence within the maximum.
    fov_needed_rad : (2,) ndarray
        Horizontal and vertical field spanned by the assigned targets.
    fov_rad : (2,) ndarray
        The camera's field of view.
    exposures : int
    """

    id: str
    targets: np.ndarray
    uv_px: np.ndarray
    on_sensor: np.ndarray
    on_sensor_edge: np.ndarray
    incidence_rad: np.ndarray
    image_major_px: np.ndarray
    image_minor_px: np.ndarray
    spacing_px: np.ndarray
    sigma_normal_m: np.ndarray
    valid: np.ndarray
    fov_needed_rad: np.ndarray
    fov_rad: np.ndarray
    exposures: int


@dataclass(frozen=True)
class Coverage:
    """Coverage of a whole telescope.

    Attributes
    ----------
    cameras : tuple of CameraCoverage
    n_valid_cameras : (T,) int ndarray
        Per target, how many cameras see it validly.
    sigma_normal_m : (T,) ndarray
        Per target, the combined per-epoch sigma (inf when no camera sees it).
    max_incidence_rad : float
        The description's limit.
    epoch_time_s : float
        Exposure time of an epoch (cameras expose in parallel).
    """

    cameras: tuple
    n_valid_cameras: np.ndarray
    sigma_normal_m: np.ndarray
    max_incidence_rad: float
    epoch_time_s: float

    @property
    def unseen(self):
        """Rows of targets no camera sees validly."""
        return np.flatnonzero(self.n_valid_cameras == 0)

    @property
    def predicted_rms_normal_m(self):
        """RMS over all targets of the per-epoch sigma (inf if any target is unseen)."""
        return float(np.sqrt(np.mean(self.sigma_normal_m**2)))

    @property
    def predicted_rms_seen_m(self):
        """The same over the targets that are seen."""
        s = self.sigma_normal_m[np.isfinite(self.sigma_normal_m)]
        return float(np.sqrt(np.mean(s**2))) if s.size else float("inf")


def _field_angles(camera, xyz):
    """Horizontal and vertical angles of points off the optical axis (camera frame)."""
    c = camera.pose.world_to_camera(xyz)
    return np.arctan2(c[:, 0], c[:, 2]), np.arctan2(c[:, 1], c[:, 2])


def _spacing(uv_own, uv_all):
    """Distance from each own image to the nearest other image on the sensor."""
    if len(uv_own) == 0:
        return np.zeros(0)
    d = np.linalg.norm(uv_own[:, None, :] - uv_all[None, :, :], axis=2)
    d[d < 1e-9] = np.inf  # itself
    d[~np.isfinite(d)] = np.inf
    return d.min(axis=1) if d.shape[1] else np.full(len(uv_own), np.inf)


def _camera_coverage(tel, mounted):
    m = tel.measurement
    tt = tel.target_table
    cam = mounted.camera
    idx = mounted.targets
    xyz = tt.xyz_m[idx]
    uv = cam.project(xyz)
    margin = m.edge_margin_px
    inside = cam.in_sensor(uv)
    on = cam.in_sensor(uv, margin_px=margin)
    to_camera = cam.pose.centre_m - xyz
    rng = np.linalg.norm(to_camera, axis=1)
    cos_inc = np.einsum("ij,ij->i", tt.facing[idx], to_camera) / rng
    incidence = np.arccos(np.clip(cos_inc, -1.0, 1.0))
    intr = cam.intrinsics
    major = intr.focal_length_m * tel.targets.diameter_m / (intr.pixel_size_m * rng)
    minor = major * np.clip(cos_inc, 0.0, None)
    # Every target that lands on this sensor can crowd an assigned one.
    uv_all = cam.project(tt.xyz_m)
    uv_all = uv_all[cam.in_sensor(uv_all)]
    sens = sensitivity(cam, xyz, tel.focal_length_m)
    sigma = sens.sigma_normal_m(m.centroid_precision_px, exposures=mounted.spec.exposures)
    valid = on & (incidence <= np.radians(m.max_incidence_deg)) & (sens.depth_m > 0)
    h, v = _field_angles(cam, xyz) if len(xyz) else (np.zeros(1), np.zeros(1))
    return CameraCoverage(
        id=mounted.id,
        targets=idx,
        uv_px=uv,
        on_sensor=on,
        on_sensor_edge=inside & ~on,
        incidence_rad=incidence,
        image_major_px=major,
        image_minor_px=minor,
        spacing_px=_spacing(uv[inside], uv_all) if inside.any() else np.zeros(0),
        sigma_normal_m=sigma,
        valid=valid,
        fov_needed_rad=np.array([np.ptp(h), np.ptp(v)]),
        fov_rad=np.asarray(intr.field_of_view_rad, dtype=float),
        exposures=mounted.spec.exposures,
    )


def coverage(tel):
    """Coverage of every target by every camera of a telescope description.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description: targets, cameras and the measurement settings.

    Returns
    -------
    Coverage
    """
    cams = tuple(_camera_coverage(tel, mc) for mc in tel.cameras_mounted)
    n = len(tel.target_table)
    count = np.zeros(n, dtype=int)
    inv_var = np.zeros(n)
    for c in cams:
        count[c.targets[c.valid]] += 1
        np.add.at(inv_var, c.targets[c.valid], 1.0 / c.sigma_normal_m[c.valid] ** 2)
    with np.errstate(divide="ignore"):
        sigma = np.where(inv_var > 0, 1.0 / np.sqrt(inv_var), np.inf)
    exposures = max((c.exposures for c in cams), default=0)
    return Coverage(
        cameras=cams,
        n_valid_cameras=count,
        sigma_normal_m=sigma,
        max_incidence_rad=np.radians(tel.measurement.max_incidence_deg),
        epoch_time_s=exposures * tel.measurement.exposure_interval_s,
    )
