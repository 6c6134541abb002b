"""Camera drift between epochs: three small rotations and an image-scale change.

A camera on the hub turns a little as the structure warms and its lens barrel
expands (DESIGN.md s4: 1 arcsec reads as ~0.25 mm at the rim; ~2e-5 per K of scale).
The drift is the rotation of the camera about its own optical centre, written as a
rotation vector in the camera frame (x right, y down, z forward; intrinsic), and a
relative change of the focal length.

:meth:`CameraDrift.image_offsets` gives the image motion of fixed points that a drift
causes, and its derivative with respect to the four drift parameters in closed form:
a drifted camera with the turn ``T = exp([w]x)`` sees a point of camera-frame
coordinates ``X`` at ``X' = T^T X``, so with the right Jacobian ``J_r(w)`` of the
rotation vector, ``dX'/dw = [X']x J_r(w)``; the focal length enters the pixels
linearly, ``du/ds = f (u' - c) / f'``.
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

    def image_offsets(self, camera, xyz_m, *, jacobian=False):
        """Image motion ``drifted(P) - camera(P)`` of world points, and its derivative.

        Equal (to rounding) to ``self.apply(camera).project(P) - camera.project(P)``,
        without building the drifted camera.

        Parameters
        ----------
        camera : Camera
            The camera as calibrated at the reference epoch.
        xyz_m : (N, 3) array_like
            World points, m.
        jacobian : bool, optional
            Also return the derivative with respect to ``(rx, ry, rz, scale)`` at this
            drift, analytic (the drift estimate's Gauss-Newton steps use it).

        Returns
        -------
        offsets : (N, 2) ndarray
            px; NaN rows for points behind either camera.
        jac : (N, 2, 4) ndarray
            Only when ``jacobian``: px/rad for the rotations, px per unit scale.

        Examples
        --------
        >>> from dishsurf.camera.model import Intrinsics, pose_from_aim
        >>> intr = Intrinsics(focal_length_m=0.05, pixel_size_m=5e-6, width_px=1000, height_px=800)
        >>> cam = Camera(intr, pose_from_aim([0, 0, 0], [0, 0, 10], up=(0, -1, 0)))
        >>> drift = CameraDrift((0.0, 1e-4, 0.0))  # a turn about camera y
        >>> np.round(drift.image_offsets(cam, [[0.0, 0.0, 10.0]]), 6).tolist()
        [[-1.0, 0.0]]
        """
        rot = np.asarray(self.rotation_rad, dtype=float)
        pc = camera.pose.world_to_camera(xyz_m)
        turn = Rotation.from_rotvec(rot).as_matrix()
        pd = pc @ turn  # row vectors: (T^T X)^T = X^T T
        intr = camera.intrinsics
        drifted = replace(intr, focal_length_m=intr.focal_length_m * (1.0 + self.scale))
        base = intr.project(pc)
        if not jacobian:
            return drifted.project(pd) - base
        uv, d_uv = drifted.project(pd, jacobian=True)
        jac = np.empty((pc.shape[0], 2, 4))
        jac[:, :, :3] = d_uv @ _skew(pd) @ _right_jacobian(rot)
        jac[:, :, 3] = (uv - drifted.principal_point_px) * (intr.fx_px / drifted.fx_px)
        return uv - base, jac


def _skew(v):
    """``[v]x`` of every row of ``v`` (N, 3): ``[v]x a = v x a``, (N, 3, 3)."""
    out = np.zeros((*v.shape[:-1], 3, 3))
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    out[..., 0, 1], out[..., 0, 2] = -z, y
    out[..., 1, 0], out[..., 1, 2] = z, -x
    out[..., 2, 0], out[..., 2, 1] = -y, x
    return out


def _right_jacobian(w):
    """Right Jacobian of the rotation vector: ``exp(w + d) ~= exp(w) exp(J_r(w) d)``.

    ``J_r = I - (1 - cos t) / t**2 [w]x + (t - sin t) / t**3 [w]x**2``, ``t = |w|``;
    by its series below 1e-4 rad (drifts are arcsec), where the closed form cancels.
    """
    t = float(np.linalg.norm(w))
    k = _skew(w)
    if t < 1e-4:
        a, b = 0.5 - t * t / 24.0, 1.0 / 6.0 - t * t / 120.0
    else:
        a, b = (1.0 - np.cos(t)) / t**2, (t - np.sin(t)) / t**3
    return np.eye(3) - a * k + b * (k @ k)
