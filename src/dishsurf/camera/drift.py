"""Camera drift between epochs: three small rotations and an image-scale change.

A camera on the hub turns a little as the structure warms and its lens barrel
expands (DESIGN.md s4: 1 arcsec reads as ~0.25 mm at the rim; ~2e-5 per K of scale).
The drift is the rotation of the camera about its own optical centre, written as a
rotation vector in the camera frame (x right, y down, z forward; intrinsic), and a
relative change of the focal length.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from dishsurf.camera.model import Camera, Pose

__all__ = ["ARCSEC", "CameraDrift"]

ARCSEC = np.pi / (180.0 * 3600.0)  # rad


@dataclass(frozen=True)
class CameraDrift:
    """A camera's drift since the reference epoch.

    Attributes
    ----------
    rotation_rad : (3,) tuple of float
        Rotation vector in the camera frame (about camera x, y, z), rad.
    scale : float
        Relative change of the focal length (1e-6 = 1 ppm).
    """

    rotation_rad: tuple = (0.0, 0.0, 0.0)
    scale: float = 0.0

    @property
    def rotation_arcsec(self):
        """The rotation vector in arcsec."""
        return np.asarray(self.rotation_rad, dtype=float) / ARCSEC

    @property
    def scale_ppm(self):
        """The scale change in parts per million."""
        return self.scale * 1e6

    def apply(self, camera):
        """The drifted camera: turned about its optical centre, focal length scaled.

        Parameters
        ----------
        camera : Camera
            The camera as calibrated at the reference epoch.

        Returns
        -------
        Camera
        """
        turn = Rotation.from_rotvec(np.asarray(self.rotation_rad, dtype=float))
        pose = Pose(camera.pose.rotation * turn, np.array(camera.pose.centre_m))
        intr = replace(
            camera.intrinsics, focal_length_m=camera.intrinsics.focal_length_m * (1.0 + self.scale)
        )
        return Camera(intr, pose, id=camera.id)
