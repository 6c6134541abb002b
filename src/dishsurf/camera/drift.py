"""Camera drift between epochs: three small rotations, an image-scale change, a shift.

A camera on the hub turns a little as the structure warms and its lens barrel
expands (DESIGN.md s4: 1 arcsec reads as ~0.25 mm at the rim; ~2e-5 per K of scale).
The drift is the rotation of the camera about its own optical centre, written as a
rotation vector in the camera frame (x right, y down, z forward; intrinsic), and a
relative change of the focal length. A mount also shifts as the hub warms (~2 um/K):
the translation of the optical centre, in the reference camera's frame. Seen from
references at one depth a shift ``t`` reads as a turn of ``t / Z_ref`` and is left out
of the fit; references at two depths determine it
(:func:`dishsurf.photogrammetry.drift.estimate_drift`).

:meth:`CameraDrift.image_offsets` gives the image motion of fixed points that a drift
causes, and its derivative with respect to the four drift parameters in closed form:
a drifted camera with the turn ``T = exp([w]x)`` sees a point of camera-frame
coordinates ``X`` at ``X' = T^T X``, so with the right Jacobian ``J_r(w)`` of the
rotation vector, ``dX'/dw = [X']x J_r(w)``; the focal length enters the pixels
linearly, ``du/ds = f (u' - c) / f'``; a shift ``t`` of the centre gives
``X' = T^T (X - t)``, so ``dX'/dt = -T^T``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from dishsurf.camera.model import Camera, Pose

__all__ = ["ARCSEC", "N_DRIFT", "N_DRIFT_TRANSLATION", "CameraDrift"]

ARCSEC = np.pi / (180.0 * 3600.0)  # rad
# Parameters of the drift model: (rx, ry, rz, scale), then (tx, ty, tz) when it holds
# the shift; the first four keep their place so that a (4, 4) covariance is the
# leading block of a (7, 7) one.
N_DRIFT = 4
N_DRIFT_TRANSLATION = 7


@dataclass(frozen=True)
class CameraDrift:
    """A camera's drift since the reference epoch.

    Attributes
    ----------
    rotation_rad : (3,) tuple of float
        Rotation vector in the camera frame (about camera x, y, z), rad.
    scale : float
        Relative change of the focal length (1e-6 = 1 ppm).
    translation_m : (3,) tuple of float
        Shift of the optical centre, in the reference camera's frame (x right, y down,
        z forward), m.
    """

    rotation_rad: tuple = (0.0, 0.0, 0.0)
    scale: float = 0.0
    translation_m: tuple = (0.0, 0.0, 0.0)

    @classmethod
    def from_parameters(cls, p):
        """The drift of a parameter vector ``(rx, ry, rz, scale[, tx, ty, tz])``.

        Parameters
        ----------
        p : (4,) or (7,) array_like
            rad, rad, rad, 1[, m, m, m].

        Returns
        -------
        CameraDrift
        """
        p = np.asarray(p, dtype=float).ravel()
        t = tuple(float(v) for v in p[4:7]) if p.size == N_DRIFT_TRANSLATION else (0.0,) * 3
        return cls(tuple(float(v) for v in p[:3]), float(p[3]), t)

    def with_shift(self, camera, shift_m):
        """This drift with a shift of the camera's centre given in the world frame added.

        Parameters
        ----------
        camera : Camera
            The camera as calibrated at the reference epoch (its axes turn the shift
            into the camera frame ``translation_m`` is written in).
        shift_m : (3,) array_like
            Shift of the optical centre, world (dish) frame, m.

        Returns
        -------
        CameraDrift

        Examples
        --------
        >>> from dishsurf.camera.model import Intrinsics, pose_from_aim
        >>> intr = Intrinsics(focal_length_m=0.05, pixel_size_m=5e-6, width_px=1000, height_px=800)
        >>> cam = Camera(intr, pose_from_aim([0, 0, 0], [0, 0, 10], up=(0, -1, 0)))
        >>> d = CameraDrift().with_shift(cam, [0.0, 0.0, 1e-6])  # along the optical axis
        >>> np.round(d.translation_um, 9).tolist()
        [0.0, 0.0, 1.0]
        """
        t_cam = camera.pose.rotation.inv().apply(np.asarray(shift_m, dtype=float))
        t = np.asarray(self.translation_m, dtype=float) + t_cam
        return replace(self, translation_m=tuple(float(v) for v in t))

    @property
    def translation_um(self):
        """The shift of the optical centre in um (reference camera frame)."""
        return np.asarray(self.translation_m, dtype=float) * 1e6

    @property
    def rotation_arcsec(self):
        """The rotation vector in arcsec."""
        return np.asarray(self.rotation_rad, dtype=float) / ARCSEC

    @property
    def scale_ppm(self):
        """The scale change in parts per million."""
        return self.scale * 1e6

    def apply(self, camera):
        """The drifted camera: shifted, turned about its optical centre, focal length scaled.

        Parameters
        ----------
        camera : Camera
            The camera as calibrated at the reference epoch.

        Returns
        -------
        Camera
        """
        turn = Rotation.from_rotvec(np.asarray(self.rotation_rad, dtype=float))
        shift = camera.pose.rotation.apply(np.asarray(self.translation_m, dtype=float))
        pose = Pose(camera.pose.rotation * turn, np.array(camera.pose.centre_m) + shift)
        intr = replace(
            camera.intrinsics, focal_length_m=camera.intrinsics.focal_length_m * (1.0 + self.scale)
        )
        return Camera(intr, pose, id=camera.id)

    def image_offsets(self, camera, xyz_m, *, jacobian=False, translation=False):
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
        translation : bool, optional
            The derivative also with respect to ``(tx, ty, tz)`` (the offsets hold
            the translation either way).

        Returns
        -------
        offsets : (N, 2) ndarray
            px; NaN rows for points behind either camera.
        jac : (N, 2, 4) or (N, 2, 7) ndarray
            Only when ``jacobian``: px/rad for the rotations, px per unit scale, px/m
            for the translation.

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
        pd = (pc - np.asarray(self.translation_m, dtype=float)) @ turn  # (T^T (X - t))^T
        intr = camera.intrinsics
        drifted = replace(intr, focal_length_m=intr.focal_length_m * (1.0 + self.scale))
        base = intr.project(pc)
        if not jacobian:
            return drifted.project(pd) - base
        uv, d_uv = drifted.project(pd, jacobian=True)
        jac = np.empty((pc.shape[0], 2, N_DRIFT_TRANSLATION if translation else N_DRIFT))
        jac[:, :, :3] = d_uv @ _skew(pd) @ _right_jacobian(rot)
        jac[:, :, 3] = (uv - drifted.principal_point_px) * (intr.fx_px / drifted.fx_px)
        if translation:
            jac[:, :, 4:] = -d_uv @ turn.T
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
