"""The ``[calibration]`` block of a telescope description: what a survey measured.

A bundle adjustment of a survey gives every camera its own pose and lens and every
target and reference target its surveyed place. A description holds that in one
block, beside the design it calibrates::

    [calibration]
    id = "qtt-2026-12-17"
    date = 2026-12-17
    survey_sha256 = "<64 hex digits: SHA-256 of the survey file>"
    parent_geometry_digest = "<geometry_digest of the description calibrated>"
    ancestor_geometry_digests = []    # the parent's own lineage, nearest first
    off_surface_tolerance_m = 0.01

    [[calibration.cameras]]           # one row per calibrated camera, by mounted id
    id = "U01C1"
    centre_m = [6.0, 0.0, 8.5]        # optical centre, dish frame
    rotation_vector_rad = [...]       # OpenCV rvec: dish frame -> camera frame
    focal_length_px = 18750.0
    principal_point_px = [2047.5, 1499.5]
    distortion = [k1, k2, p1, p2, k3]
    pose_covariance = [[...], ...]    # optional 6 x 6: rvec (rad), then centre (m)

    [[calibration.targets]]           # surveyed dish targets, by target id
    id = "L01T03"
    xyz_m = [...]
    sigma_m = 1e-4

    [[calibration.references]]        # surveyed reference targets, by id
    id = "U01C1R1"
    xyz_m = [...]
    sigma_m = 1e-4

The orientation is OpenCV's rotation vector of the dish-to-camera rotation (what
``cv2.solvePnP`` and ``cv2.calibrateCamera`` return as ``rvec``, and
:attr:`dishsurf.camera.model.Pose.opencv_extrinsics` gives): a rotation vector is
inverted exactly by ``Rotation.from_rotvec``, with none of the gimbal lock of
azimuth, elevation and roll. The focal length is in pixels, what a calibration
estimates; the sensor (size, pixel pitch) stays the camera kind's.

The lineage: ``parent_geometry_digest`` is the
:func:`dishsurf.io.epoch.geometry_digest` of the description before this calibration
(the geometry its survey's epochs were taken with), ``ancestor_geometry_digests``
the earlier ones. An epoch of any of these geometries is read with the calibrated
description, with a note (:func:`dishsurf.io.epoch.read_epoch`).
"""

from __future__ import annotations

import datetime as _dt
import re
from typing import Annotated

import numpy as np
from pydantic import ConfigDict, Field, model_validator
from pydantic.dataclasses import dataclass
from scipy.spatial.transform import Rotation

from dishsurf.camera.model import Camera, Intrinsics, Pose

__all__ = [
    "Calibration",
    "CameraCalibration",
    "SurveyedPoint",
]

_CONFIG = ConfigDict(extra="forbid", allow_inf_nan=False)
Vector3 = tuple[float, float, float]
_HEX64 = re.compile(r"[0-9a-f]{64}")
# A survey puts a target on its panel to a millimetre; a centimetre off the design
# surface is a wrong id, a wrong frame or a target knocked off, not a deformation.
_OFF_SURFACE_TOLERANCE_M = 0.01
# A covariance that is symmetric and positive semi-definite to rounding.
_COV_RTOL = 1e-9


def _hex64(value, key):
    if not _HEX64.fullmatch(value):
        raise ValueError(f"{key} = {value!r}: expected 64 lower-case hex digits (a SHA-256)")


@dataclass(frozen=True, config=_CONFIG)
class CameraCalibration:
    """One camera's calibrated pose and lens, keyed by its mounted id (``U01C1``)."""

    id: str
    centre_m: Vector3
    rotation_vector_rad: Vector3
    focal_length_px: Annotated[float, Field(gt=0)]
    principal_point_px: tuple[float, float]
    distortion: tuple[float, ...] = ()
    pose_covariance: tuple[tuple[float, ...], ...] | None = None

    @model_validator(mode="after")
    def _checked(self):
        if len(self.distortion) not in (0, 4, 5, 8):
            raise ValueError(
                f"distortion takes 0, 4, 5 or 8 OpenCV coefficients, got {len(self.distortion)}"
            )
        if self.pose_covariance is not None:
            cov = np.asarray(self.pose_covariance, dtype=float)
            if cov.shape != (6, 6) or any(len(r) != 6 for r in self.pose_covariance):
                raise ValueError(
                    "pose_covariance must be 6 x 6 (rotation vector in rad, then centre in m)"
                )
            scale = max(float(np.abs(cov).max()), 1e-300)
            if np.abs(cov - cov.T).max() > _COV_RTOL * scale:
                raise ValueError("pose_covariance must be symmetric")
            if np.linalg.eigvalsh(cov).min() < -_COV_RTOL * scale:
                raise ValueError("pose_covariance must be positive semi-definite")
        return self

    @classmethod
    def from_camera(cls, camera, *, pose_covariance=None):
        """The row of a calibrated :class:`~dishsurf.camera.model.Camera`.

        Parameters
        ----------
        camera : dishsurf.camera.model.Camera
            Its ``id`` is the mounted camera's id.
        pose_covariance : (6, 6) array_like, optional
            Covariance of (rotation vector rad, centre m).

        Returns
        -------
        CameraCalibration
        """
        rvec, _ = camera.pose.opencv_extrinsics
        k = camera.intrinsics
        cov = None if pose_covariance is None else np.asarray(pose_covariance, dtype=float)
        return cls(
            id=camera.id,
            centre_m=tuple(float(v) for v in camera.pose.centre_m),
            rotation_vector_rad=tuple(float(v) for v in rvec),
            focal_length_px=float(k.fx_px),
            principal_point_px=tuple(float(v) for v in k.principal_point_px),
            distortion=tuple(float(v) for v in k.distortion),
            pose_covariance=None if cov is None else tuple(tuple(map(float, r)) for r in cov),
        )

    def camera(self, designed):
        """The calibrated camera: this row's pose and lens on the designed sensor.

        Parameters
        ----------
        designed : dishsurf.camera.model.Camera
            The camera as designed (its sensor size and pixel pitch are kept).

        Returns
        -------
        dishsurf.camera.model.Camera
        """
        k = designed.intrinsics
        intrinsics = Intrinsics(
            focal_length_m=self.focal_length_px * k.pixel_size_m,
            pixel_size_m=k.pixel_size_m,
            width_px=k.width_px,
            height_px=k.height_px,
            principal_point_px=self.principal_point_px,
            distortion=self.distortion,
        )
        # The rvec turns dish into camera; the pose holds camera to dish.
        rotation = Rotation.from_rotvec(np.asarray(self.rotation_vector_rad, dtype=float)).inv()
        return Camera(intrinsics, Pose(rotation, self.centre_m), id=designed.id)


@dataclass(frozen=True, config=_CONFIG)
class SurveyedPoint:
    """A target or reference target where the survey put it (dish frame)."""

    id: str
    xyz_m: Vector3
    sigma_m: Annotated[float, Field(ge=0)]


@dataclass(frozen=True, config=_CONFIG)
class Calibration:
    """A survey's calibration of the cameras, targets and reference targets.

    See the module docstring for the layout and the lineage.
    """

    id: Annotated[str, Field(min_length=1)]
    date: _dt.date
    survey_sha256: str
    parent_geometry_digest: str
    ancestor_geometry_digests: tuple[str, ...] = ()
    off_surface_tolerance_m: Annotated[float, Field(gt=0)] = _OFF_SURFACE_TOLERANCE_M
    cameras: tuple[CameraCalibration, ...] = ()
    targets: tuple[SurveyedPoint, ...] = ()
    references: tuple[SurveyedPoint, ...] = ()

    @model_validator(mode="after")
    def _checked(self):
        _hex64(self.survey_sha256, "survey_sha256")
        _hex64(self.parent_geometry_digest, "parent_geometry_digest")
        for k, d in enumerate(self.ancestor_geometry_digests):
            _hex64(d, f"ancestor_geometry_digests[{k}]")
        for key in ("cameras", "targets", "references"):
            seen = {}
            for k, row in enumerate(getattr(self, key)):
                if row.id in seen:
                    raise ValueError(
                        f"{key}[{k}].id = {row.id!r}: the id of {key}[{seen[row.id]}] "
                        "too, expected one row per id"
                    )
                seen[row.id] = k
        return self

    @property
    def lineage(self):
        """Geometry digests this calibration descends from: the parent first."""
        return (self.parent_geometry_digest, *self.ancestor_geometry_digests)

    def camera_row(self, camera_id):
        """The row of a mounted camera id, or None."""
        return next((c for c in self.cameras if c.id == camera_id), None)
