"""How a normal motion of a target shows in its camera (seeds/000 s4-s5).

For a target at ``P0`` with unit normal ``n0``, seen from the optical centre ``O``
along the optical axis ``n_c``, the paper defines (eqs. 6-14, with ``dphi = 0``):

* ``n_d = P0 - O``; ``alpha`` = angle between ``n0`` and ``-n_d`` (eq. 12, with the
  denominator ``|n0| |n_d|`` the printed ``|n_d| |n_d|`` must mean);
* ``beta = pi/2 - angle(n0, -n_c)`` (eq. 10: the printed ``n_d`` in it must be the
  optical axis ``n_c``, or the paper's numbers do not follow);
* depth ``Z_c = n_d . n_c`` (along the optical axis);
* ``dL = Z_c dl / f``: a motion ``dl`` in the image is ``dL`` in the plane parallel
  to it at the target (eq. 7);
* ``dS = dL sin(pi - alpha - beta) / sin(alpha)`` (eq. 13): the normal motion that
  reads as ``dL``; eq. 14 ``f = Z_c dl / dL`` is the focal length a budget ``dL`` needs.

Eq. 13 is exact only for targets in the camera's plane (the plane through the
optical axis and the dish axis). The exact figure projects the target moved along its
true normal through the camera model: with ``g = d(u, v)/ds`` (px per m of normal
motion), a least-squares reading over both image axes has ``sigma_s = sigma_px / |g|``,
and the eq. 13 ratio's exact counterpart is ``dS/dL = f / (pixel Z_c |g|)``.

``paper_compatible=True`` uses the paper's normal of slope ``x / (8F)`` (a quarter of
the true ``x / (2F)``; DESIGN.md s4), which its tables were computed with.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["TargetSensitivity", "paper_normal", "sensitivity"]


def paper_normal(xyz_m, focal_length_m):
    """The paper's normal: slope ``x / (8F)``, a quarter of the true one (unit vectors)."""
    xyz = np.asarray(xyz_m, dtype=float)
    n = np.column_stack(
        [-xyz[:, 0] / (8 * focal_length_m), -xyz[:, 1] / (8 * focal_length_m), np.ones(len(xyz))]
    )
    return n / np.linalg.norm(n, axis=1)[:, None]


@dataclass(frozen=True)
class TargetSensitivity:
    """Sensitivity of each (target, camera) pair; all arrays (K,).

    Attributes
    ----------
    alpha_rad, beta_rad : ndarray
        The angles of eqs. 10 and 12.
    depth_m : ndarray
        ``Z_c``, along the optical axis.
    range_m : ndarray
        Distance from the optical centre.
    ds_per_dl_eq13 : ndarray
        ``sin(pi - alpha - beta) / sin(alpha)``.
    ds_per_dl : ndarray
        The exact counterpart from projection of the true-normal motion.
    image_rate_px_per_m : ndarray
        ``|g|``: image motion per metre of motion along the true normal.
    off_plane_rad : ndarray
        Azimuth of the target out of the camera's plane, seen from the dish axis.
    """

    alpha_rad: np.ndarray
    beta_rad: np.ndarray
    depth_m: np.ndarray
    range_m: np.ndarray
    ds_per_dl_eq13: np.ndarray
    ds_per_dl: np.ndarray
    image_rate_px_per_m: np.ndarray
    off_plane_rad: np.ndarray

    def sigma_normal_m(self, centroid_px, *, exposures=1):
        """Per-epoch 1-sigma normal displacement from centroid noise (per image axis)."""
        return centroid_px / self.image_rate_px_per_m / np.sqrt(exposures)

    def camera_accuracy_m(self, ds_m, *, exact=True):
        """The ``dL`` a camera must reach for a normal accuracy ``ds_m`` (Table 2)."""
        return ds_m / (self.ds_per_dl if exact else self.ds_per_dl_eq13)

    def min_focal_length_m(self, pixel_m, centroid_px, dl_budget_m):
        """Eq. 14: ``f = Z_c dl / dL`` with ``dl`` the centroid precision in metres."""
        return self.depth_m * pixel_m * centroid_px / dl_budget_m


def _angle(a, b):
    """Angle between row vectors."""
    cos = np.einsum("ij,ij->i", a, b) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    return np.arccos(np.clip(cos, -1.0, 1.0))


def sensitivity(camera, xyz_m, focal_length_m, *, paper_compatible=False):
    """Sensitivity of targets at ``xyz_m`` (dish frame) seen by one camera.

    Parameters
    ----------
    camera : dishsurf.camera.model.Camera
        Its pose in the dish frame.
    xyz_m : (K, 3) array_like
        Target positions on the design surface.
    focal_length_m : float
        Of the dish, for the normals.
    paper_compatible : bool
        Use the paper's normal (slope x / 8F) in alpha, beta and eq. 13. The exact
        figures always use the true normal.

    Returns
    -------
    TargetSensitivity
    """
    from dishsurf.geometry.paraboloid import normals

    xyz = np.atleast_2d(np.asarray(xyz_m, dtype=float))
    true_n = normals(xyz[:, 0], xyz[:, 1], focal_length_m)
    n0 = paper_normal(xyz, focal_length_m) if paper_compatible else true_n
    centre = camera.pose.centre_m
    axis = np.broadcast_to(camera.pose.optical_axis, xyz.shape)
    nd = xyz - centre
    alpha = _angle(n0, -nd)
    beta = np.pi / 2 - _angle(n0, -axis)
    depth = nd @ camera.pose.optical_axis
    eq13 = np.sin(np.pi - alpha - beta) / np.sin(alpha)
    jac = camera.projection_jacobian(xyz)
    rate = np.linalg.norm(np.einsum("kij,kj->ki", jac, true_n), axis=1)
    f = camera.intrinsics.focal_length_m
    exact = f / (camera.intrinsics.pixel_size_m * depth * rate)
    # Out-of-plane azimuth: the camera's plane contains the dish axis and the optical
    # centre (DESIGN.md s4 puts each unit's cameras in the unit's plane).
    plane_phi = np.arctan2(centre[1], centre[0]) if np.hypot(centre[0], centre[1]) > 0 else 0.0
    off = np.angle(np.exp(1j * (np.arctan2(xyz[:, 1], xyz[:, 0]) - plane_phi)))
    return TargetSensitivity(
        alpha_rad=alpha,
        beta_rad=beta,
        depth_m=depth,
        range_m=np.linalg.norm(nd, axis=1),
        ds_per_dl_eq13=eq13,
        ds_per_dl=exact,
        image_rate_px_per_m=rate,
        off_plane_rad=off,
    )
