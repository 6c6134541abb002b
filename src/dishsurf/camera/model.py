"""Pinhole camera with Brown–Conrady lens distortion, placed in the world.

A camera is its :class:`Intrinsics` (lens, sensor, distortion) and its :class:`Pose`
(where it sits and where it looks). Frames and pixels follow OpenCV:

- camera frame: x right, y down, z along the optical axis, into the scene;
- pixels: ``(u, v)`` with pixel centres at integers, ``(0, 0)`` the centre of the
  top-left pixel, so the sensor spans ``[-0.5, width - 0.5] x [-0.5, height - 0.5]``;
- image points are ``(N, 2)`` arrays of ``(u, v)``, world points ``(N, 3)`` arrays in
  metres.

Projection and undistortion go through OpenCV (``cv2.projectPoints``,
``cv2.undistortPointsIter``) so that calibrations made with OpenCV mean the same
thing here.

Examples
--------
A 25 mm lens on a 3.45 µm, 4096 x 3000 sensor, 2 m above the origin, looking down:

>>> import numpy as np
>>> intr = Intrinsics(focal_length_m=25e-3, pixel_size_m=3.45e-6, width_px=4096, height_px=3000)
>>> cam = Camera(intr, pose_from_aim([0.0, 0.0, 2.0], [0.0, 0.0, 0.0], up=(0, 1, 0)))
>>> uv = cam.project(np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]))
>>> np.round(uv, 3).tolist()
[[2047.5, 1499.5], [2409.819, 1499.5]]
>>> np.round(cam.unproject(uv, depth_m=2.0), 12).tolist()
[[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from dishsurf.errors import InputError
from dishsurf.validate import finite_float as _finite_float
from dishsurf.validate import positive_float as _positive_float
from dishsurf.validate import positive_int as _positive_int
from dishsurf.validate import vector3 as _vector3

__all__ = [
    "Camera",
    "Intrinsics",
    "Pose",
    "pose_from_aim",
    "pose_from_angles",
]

# Distortion vector lengths this module accepts, in OpenCV order: none; k1 k2 p1 p2;
# + k3; + k4 k5 k6 (rational model). Longer OpenCV models (thin prism, tilt) are not
# used by the cameras this package is built for.
_DISTORTION_LENGTHS = (0, 4, 5, 8)

# An optical axis closer than this (rad) to the `up` vector leaves the roll of the
# camera undefined to working precision: tiny aim changes would spin the image.
_PARALLEL_TOL_RAD = 1e-6

# Undistortion: OpenCV's fixed-point iteration first, then Newton polish. A pixel
# whose undistorted ray does not reproject within this distance (px) lies where the
# distortion polynomial folds over or diverges and has no trustworthy inverse.
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
_NEWTON_STEPS = 3
_UNDISTORT_TOL_PX = 1e-6

# Columns of cv2.projectPoints' Jacobian that hold d(u, v)/d(tvec): with rvec = 0 that
# is d(u, v)/d(camera-frame point), distortion included, computed analytically by OpenCV.
_DPDT = slice(3, 6)


# --------------------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------------------


def _points(value, name, ncols):
    """``value`` as an (N, ncols) float array; NaN allowed (it propagates)."""
    try:
        p = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected an (N, {ncols}) array of numbers") from None
    if p.ndim != 2 or p.shape[1] != ncols:
        raise InputError(f"{name}: expected shape (N, {ncols}), got {p.shape}")
    return p


def _cv_project(intr, cam_points, *, jacobian=False):
    """OpenCV projection of camera-frame points (all in front), rvec = tvec = 0.

    Returns uv (n, 2) and, when asked, d(u, v)/d(camera point) (n, 2, 3), else None.
    """
    n = cam_points.shape[0]
    if n == 0:
        return np.empty((0, 2)), np.empty((0, 2, 3))
    dist = intr.dist_coeffs if intr.distortion else None
    zero = np.zeros(3)
    # The pose was applied in numpy already (its z is needed to mask points behind
    # the camera), so OpenCV sees camera-frame points and the identity.
    uv, jac = cv2.projectPoints(
        np.ascontiguousarray(cam_points).reshape(n, 1, 3), zero, zero, intr.matrix, dist
    )
    uv = uv.reshape(n, 2)
    if not jacobian:
        return uv, None
    return uv, jac[:, _DPDT].reshape(n, 2, 3)


# --------------------------------------------------------------------------------------
# Intrinsics
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Intrinsics:
    """Lens, sensor and distortion of one camera (square pixels).

    Parameters
    ----------
    focal_length_m : float
        Focal length of the lens, m (strictly: the principal distance, lens to
        sensor, which calibration estimates).
    pixel_size_m : float
        Pixel pitch, m; pixels are square.
    width_px, height_px : int
        Sensor size in pixels.
    principal_point_px : tuple of float, optional
        ``(cx, cy)``, px, in the pixel-centre convention. Default: the sensor centre
        ``((width - 1) / 2, (height - 1) / 2)``. Stored resolved, so the attribute is
        always a tuple after construction.
    distortion : tuple of float, optional
        Brown–Conrady coefficients in OpenCV order ``(k1, k2, p1, p2[, k3[, k4, k5,
        k6]])``: 0, 4, 5 or 8 values, acting on normalised image coordinates
        (dimensionless). Empty means an ideal pinhole.

    Raises
    ------
    InputError
        A size that is not positive and finite, a non-integer pixel count, a
        non-finite principal point or coefficient, or a distortion length other than
        0, 4, 5 or 8.

    Examples
    --------
    >>> intr = Intrinsics(focal_length_m=0.05, pixel_size_m=5e-6, width_px=1000, height_px=800)
    >>> intr.fx_px, intr.principal_point_px
    (10000.0, (499.5, 399.5))
    """

    focal_length_m: float
    pixel_size_m: float
    width_px: int
    height_px: int
    principal_point_px: tuple[float, float] | None = None
    distortion: tuple[float, ...] = ()

    def __post_init__(self):
        # object.__setattr__: the dataclass is frozen, and normalising here keeps
        # equality and hashing meaningful (4000 == 4000.0, lists become tuples).
        set_ = object.__setattr__
        set_(self, "focal_length_m", _positive_float(self.focal_length_m, "focal_length_m"))
        set_(self, "pixel_size_m", _positive_float(self.pixel_size_m, "pixel_size_m"))
        set_(self, "width_px", _positive_int(self.width_px, "width_px"))
        set_(self, "height_px", _positive_int(self.height_px, "height_px"))

        if self.principal_point_px is None:
            pp = ((self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0)
        else:
            try:
                cx, cy = self.principal_point_px
            except (TypeError, ValueError):
                raise InputError(
                    f"principal_point_px = {self.principal_point_px!r}: expected (cx, cy) in px"
                ) from None
            pp = (
                _finite_float(cx, "principal_point_px[0]"),
                _finite_float(cy, "principal_point_px[1]"),
            )
        set_(self, "principal_point_px", pp)

        try:
            dist = tuple(float(k) for k in self.distortion)
        except (TypeError, ValueError):
            raise InputError(
                f"distortion = {self.distortion!r}: expected a sequence of numbers"
            ) from None
        if len(dist) not in _DISTORTION_LENGTHS:
            raise InputError(
                f"distortion has {len(dist)} values: expected 0, 4, 5 or 8 "
                "(k1, k2, p1, p2[, k3[, k4, k5, k6]])"
            )
        if not all(math.isfinite(k) for k in dist):
            raise InputError(f"distortion = {dist!r}: expected finite coefficients")
        set_(self, "distortion", dist)

    @property
    def fx_px(self) -> float:
        """Focal length in pixels, ``focal_length_m / pixel_size_m`` (= fy)."""
        return self.focal_length_m / self.pixel_size_m

    @property
    def matrix(self) -> np.ndarray:
        """Camera matrix ``K`` (3, 3), px: ``[[f, 0, cx], [0, f, cy], [0, 0, 1]]``."""
        f = self.fx_px
        cx, cy = self.principal_point_px
        return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs(self) -> np.ndarray:
        """Distortion coefficients as a float array for OpenCV (length 0, 4, 5 or 8)."""
        return np.array(self.distortion, dtype=float)

    @property
    def has_distortion(self) -> bool:
        """True when any distortion coefficient is non-zero."""
        return any(k != 0.0 for k in self.distortion)

    def project(self, points_cam_m, *, jacobian=False):
        """Pixel coordinates of camera-frame points, lens distortion included.

        Without the camera's pose: the drift model turns the camera frame itself
        (:mod:`dishsurf.camera.drift`) and projects the turned points with this.

        Parameters
        ----------
        points_cam_m : (N, 3) array_like
            Points in the camera frame (x right, y down, z forward), m.
        jacobian : bool, optional
            Also return ``d(u, v) / d(point)``, OpenCV's analytic derivative.

        Returns
        -------
        uv : (N, 2) ndarray
            ``(u, v)``, px; NaN rows for points with z <= 0 or non-finite coordinates.
        jac : (N, 2, 3) ndarray
            Only when ``jacobian``: px/m, NaN where ``uv`` is.

        Examples
        --------
        >>> intr = Intrinsics(focal_length_m=0.05, pixel_size_m=5e-6, width_px=1000, height_px=800)
        >>> intr.project([[0.0, 0.0, 10.0], [1.0, 0.0, 10.0]]).tolist()
        [[499.5, 399.5], [1499.5, 399.5]]
        """
        pc = _points(points_cam_m, "points_cam_m", 3)
        n = pc.shape[0]
        uv = np.full((n, 2), np.nan)
        jac = np.full((n, 2, 3), np.nan) if jacobian else None
        # NaN > 0 is False, so non-finite z is excluded without a warning.
        ok = (pc[:, 2] > 0.0) & np.all(np.isfinite(pc), axis=1)
        if ok.any():
            uv_ok, jac_ok = _cv_project(self, pc[ok], jacobian=jacobian)
            uv[ok] = uv_ok
            if jacobian:
                jac[ok] = jac_ok
        return (uv, jac) if jacobian else uv

    @property
    def sensor_size_m(self) -> tuple[float, float]:
        """Sensor ``(width, height)``, m: pixel count times pixel pitch."""
        return (self.width_px * self.pixel_size_m, self.height_px * self.pixel_size_m)

    @property
    def field_of_view_rad(self) -> tuple[float, float]:
        """Full ``(horizontal, vertical)`` field of view of the undistorted pinhole, rad.

        Measured from the principal point to the outer sensor edges (u = -0.5 and
        u = width - 0.5), so an off-centre principal point is accounted for; for a
        centred one this is ``2 atan(sensor / (2 focal))``.
        """
        f = self.fx_px
        cx, cy = self.principal_point_px
        h = math.atan((cx + 0.5) / f) + math.atan((self.width_px - 0.5 - cx) / f)
        v = math.atan((cy + 0.5) / f) + math.atan((self.height_px - 0.5 - cy) / f)
        return (h, v)


# --------------------------------------------------------------------------------------
# Pose
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Pose:
    """Placement of a camera in the world frame.

    Parameters
    ----------
    rotation : scipy.spatial.transform.Rotation
        A single rotation taking camera-frame vectors to the world frame: the columns
        of ``rotation.as_matrix()`` are the camera x, y, z axes expressed in the world.
    centre_m : (3,) array_like
        Optical centre in the world frame, m. Stored as a read-only float copy.

    Notes
    -----
    ``X_world = R @ X_cam + centre`` and ``X_cam = R.T @ (X_world - centre)``.
    OpenCV's extrinsics are the inverse: ``rvec`` is the rotation vector of ``R.T``
    and ``tvec = -R.T @ centre`` (see :meth:`from_opencv`, :attr:`opencv_extrinsics`).

    Poses compare by identity (``eq=False``): a Rotation has no value equality.
    ``centre_m`` is read-only; scipy's ``Rotation.apply`` refuses read-only arrays,
    so pass it ``np.array(pose.centre_m)``.

    Examples
    --------
    >>> pose = Pose(Rotation.identity(), [1.0, 2.0, 3.0])
    >>> pose.world_to_camera(np.array([[1.0, 2.0, 4.0]])).tolist()
    [[0.0, 0.0, 1.0]]
    """

    rotation: Rotation
    centre_m: np.ndarray

    def __post_init__(self):
        if not isinstance(self.rotation, Rotation) or not self.rotation.single:
            raise InputError(
                f"rotation: expected a single scipy Rotation, got {type(self.rotation).__name__}"
            )
        centre = _vector3(self.centre_m, "centre_m").copy()
        # Read-only so that the frozen dataclass is frozen in fact, not just in name.
        centre.setflags(write=False)
        object.__setattr__(self, "centre_m", centre)

    @classmethod
    def from_opencv(cls, rvec, tvec) -> Pose:
        """The pose whose OpenCV extrinsics (world to camera) are ``rvec``, ``tvec``.

        Parameters
        ----------
        rvec : (3,) array_like
            Rotation vector (Rodrigues) of the world-to-camera rotation, rad.
        tvec : (3,) array_like
            World origin in the camera frame, m.

        Returns
        -------
        Pose
        """
        r_wc = Rotation.from_rotvec(_vector3(np.ravel(rvec), "rvec"))
        t = _vector3(np.ravel(tvec), "tvec")
        # X_cam = R_wc X + t  =>  centre (X_cam = 0) is -R_wc^T t.
        return cls(r_wc.inv(), -r_wc.inv().apply(t))

    @property
    def opencv_extrinsics(self) -> tuple[np.ndarray, np.ndarray]:
        """``(rvec, tvec)``, each (3,), for OpenCV calls taking world points."""
        r_wc = self.rotation.inv()
        # np.array: scipy's apply rejects read-only buffers.
        return r_wc.as_rotvec(), -r_wc.apply(np.array(self.centre_m))

    @property
    def optical_axis(self) -> np.ndarray:
        """Camera +z in the world frame, unit vector (3,)."""
        return self.rotation.as_matrix()[:, 2]

    def world_to_camera(self, points_m) -> np.ndarray:
        """World-frame points to the camera frame.

        Parameters
        ----------
        points_m : (N, 3) array_like
            Points in the world frame, m.

        Returns
        -------
        (N, 3) ndarray
            The same points in the camera frame, m.
        """
        p = _points(points_m, "points_m", 3)
        # Row vectors: (R^T (p - c))^T = (p - c)^T R.
        return (p - self.centre_m) @ self.rotation.as_matrix()

    def camera_to_world(self, points_m) -> np.ndarray:
        """Camera-frame points to the world frame.

        Parameters
        ----------
        points_m : (N, 3) array_like
            Points in the camera frame, m.

        Returns
        -------
        (N, 3) ndarray
            The same points in the world frame, m.
        """
        p = _points(points_m, "points_m", 3)
        return p @ self.rotation.as_matrix().T + self.centre_m


def _pose_from_direction(centre, direction, roll_rad, up):
    """Pose at ``centre`` with +z along ``direction`` (validated, non-zero)."""
    z = direction / np.linalg.norm(direction)
    up = _vector3(up, "up")
    up_norm = np.linalg.norm(up)
    if up_norm == 0.0:
        raise InputError("up = (0, 0, 0): expected a non-zero direction")
    x = np.cross(z, up / up_norm)
    x_norm = np.linalg.norm(x)
    if x_norm < math.sin(_PARALLEL_TOL_RAD):
        raise InputError(
            f"the optical axis {z.round(6).tolist()} is parallel to up = {up.tolist()}: "
            "give another up vector to fix the roll"
        )
    x /= x_norm
    # y = z × x completes a right-handed frame; with x = z × up it points away from
    # up, i.e. image "up" (-y) is the projection of `up` onto the image plane.
    y = np.cross(z, x)
    base = Rotation.from_matrix(np.column_stack([x, y, z]))
    roll = _finite_float(roll_rad, "roll_rad")
    # Intrinsic rotation about the camera's own +z: compose on the right.
    return Pose(base * Rotation.from_rotvec([0.0, 0.0, roll]), centre)


def pose_from_aim(centre_m, aim_m, *, roll_rad=0.0, up=(0.0, 0.0, 1.0)) -> Pose:
    """Pose of a camera at ``centre_m`` whose optical axis passes through ``aim_m``.

    With ``roll_rad = 0`` the camera's image "up" (camera -y) is as close as possible
    to the world ``up`` vector: camera x is ``normalise(z × up)`` and y is ``z × x``.
    A camera looking along world +x with ``up = +z`` thus has x = -y_world,
    y = -z_world.

    Parameters
    ----------
    centre_m : (3,) array_like
        Optical centre in the world frame, m.
    aim_m : (3,) array_like
        A world point on the optical axis, in front of the camera, m.
    roll_rad : float, optional
        Rotation of the camera frame about its own +z, rad, right-handed (camera x
        turns toward camera y). Seen in the image (u right, v down), the scene turns
        counter-clockwise by ``roll_rad``: for +90 deg a point that was right of the
        principal point appears above it.
    up : (3,) array_like, optional
        World direction that should appear "up" in the image; need not be unit.

    Returns
    -------
    Pose

    Raises
    ------
    InputError
        If ``aim_m`` equals ``centre_m``, or the optical axis is within 1e-6 rad of
        parallel to ``up`` (the roll is then undefined: give another ``up``).

    Examples
    --------
    >>> pose = pose_from_aim([0, 0, 0], [10, 0, 0])
    >>> np.round(pose.rotation.as_matrix(), 12).tolist()
    [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]
    """
    centre = _vector3(centre_m, "centre_m")
    direction = _vector3(aim_m, "aim_m") - centre
    if not np.any(direction):
        raise InputError(f"aim_m = {np.asarray(aim_m).tolist()}: must differ from centre_m")
    return _pose_from_direction(centre, direction, roll_rad, up)


def pose_from_angles(
    centre_m, *, azimuth_rad, elevation_rad, roll_rad=0.0, up=(0.0, 0.0, 1.0)
) -> Pose:
    """Pose of a camera at ``centre_m`` looking along an azimuth and elevation.

    The optical axis is ``(cos e cos a, cos e sin a, sin e)`` in the world frame;
    roll and ``up`` then act as in :func:`pose_from_aim`.

    Parameters
    ----------
    centre_m : (3,) array_like
        Optical centre in the world frame, m.
    azimuth_rad : float
        Angle of the axis in the world xy-plane, from +x toward +y, rad.
    elevation_rad : float
        Angle of the axis above the world xy-plane, rad; negative looks down.
    roll_rad : float, optional
        Rotation about the camera's own +z, as in :func:`pose_from_aim`, rad.
    up : (3,) array_like, optional
        World direction that should appear "up" in the image.

    Returns
    -------
    Pose

    Raises
    ------
    InputError
        Non-finite angles, or an axis parallel to ``up`` (elevation ±90 deg with the
        default ``up``: give another ``up``).

    Examples
    --------
    >>> pose = pose_from_angles([0, 0, 0], azimuth_rad=np.pi / 2, elevation_rad=0.0)
    >>> np.round(pose.optical_axis, 12).tolist()
    [0.0, 1.0, 0.0]
    """
    centre = _vector3(centre_m, "centre_m")
    az = _finite_float(azimuth_rad, "azimuth_rad")
    el = _finite_float(elevation_rad, "elevation_rad")
    direction = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    return _pose_from_direction(centre, direction, roll_rad, up)


# --------------------------------------------------------------------------------------
# Camera
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Camera:
    """A calibrated camera placed in the world.

    Parameters
    ----------
    intrinsics : Intrinsics
        Lens, sensor and distortion.
    pose : Pose
        Placement in the world frame.
    id : str, optional
        Label for reports and file names.

    Examples
    --------
    >>> intr = Intrinsics(focal_length_m=0.05, pixel_size_m=5e-6, width_px=1000, height_px=800)
    >>> cam = Camera(intr, pose_from_aim([0, 0, 0], [0, 0, 10], up=(0, -1, 0)), id="hub-1")
    >>> cam.project(np.array([[0.0, 0.0, 10.0], [0.0, 0.0, -10.0]])).tolist()
    [[499.5, 399.5], [nan, nan]]
    """

    intrinsics: Intrinsics
    pose: Pose
    id: str = ""

    def __post_init__(self):
        if not isinstance(self.intrinsics, Intrinsics):
            raise InputError(
                f"intrinsics: expected Intrinsics, got {type(self.intrinsics).__name__}"
            )
        if not isinstance(self.pose, Pose):
            raise InputError(f"pose: expected Pose, got {type(self.pose).__name__}")
        if not isinstance(self.id, str):
            raise InputError(f"id = {self.id!r}: expected a string")

    # -- helpers -------------------------------------------------------------------

    def _cv_project(self, cam_points, *, jacobian=False):
        """OpenCV projection of camera-frame points (all in front), rvec = tvec = 0.

        Returns uv (n, 2) and, when asked, d(u, v)/d(camera point) (n, 2, 3).
        """
        return _cv_project(self.intrinsics, cam_points, jacobian=jacobian)

    # -- public --------------------------------------------------------------------

    def depth_m(self, points_m) -> np.ndarray:
        """Camera-frame z of world points, m (negative behind the camera).

        Parameters
        ----------
        points_m : (N, 3) array_like
            Points in the world frame, m.

        Returns
        -------
        (N,) ndarray
        """
        p = _points(points_m, "points_m", 3)
        return (p - self.pose.centre_m) @ self.pose.optical_axis

    def project(self, points_m) -> np.ndarray:
        """Pixel coordinates of world points, lens distortion included.

        Parameters
        ----------
        points_m : (N, 3) array_like
            Points in the world frame, m.

        Returns
        -------
        (N, 2) ndarray
            ``(u, v)``, px. Rows are NaN for points on or behind the camera plane
            (camera z <= 0) or with non-finite coordinates: a pinhole would mirror
            them into the image. Points outside the sensor are still projected; see
            :meth:`in_sensor`.
        """
        pc = self.pose.world_to_camera(points_m)
        uv = np.full((pc.shape[0], 2), np.nan)
        # NaN > 0 is False, so non-finite z is excluded without a warning.
        ok = (pc[:, 2] > 0.0) & np.all(np.isfinite(pc), axis=1)
        uv[ok], _ = self._cv_project(pc[ok])
        return uv

    def unproject(self, uv, *, depth_m=None) -> np.ndarray:
        """World rays or world points for pixel coordinates.

        Parameters
        ----------
        uv : (N, 2) array_like
            Pixel coordinates ``(u, v)``, px (distorted, as measured in the image).
        depth_m : float or (N,) array_like, optional
            Camera-frame z of the wanted points, m, positive. None (default) returns
            ray directions instead of points.

        Returns
        -------
        (N, 3) ndarray
            With ``depth_m`` None: unit ray directions in the world frame. Otherwise:
            world points, m. Rows are NaN for NaN input and for pixels whose
            undistortion does not reproject to within 1e-6 px (beyond the range where
            the distortion model is invertible).

        Raises
        ------
        InputError
            Wrong shapes, or a depth that is not positive and finite.

        Notes
        -----
        Undistortion runs OpenCV's fixed-point iteration (``undistortPointsIter``, up
        to 100 iterations) and then Newton steps on the OpenCV projection, so the
        result reprojects to about 1e-12 px wherever the model is invertible.
        """
        uv = _points(uv, "uv", 2)
        n = uv.shape[0]
        if depth_m is not None:
            try:
                depth = np.broadcast_to(np.asarray(depth_m, dtype=float), (n,))
            except (TypeError, ValueError):
                raise InputError(f"depth_m: expected a number or an array of {n} numbers") from None
            if not np.all(np.isfinite(depth) & (depth > 0.0)):
                raise InputError("depth_m: expected positive finite camera-frame depths")

        xy = np.full((n, 2), np.nan)
        ok = np.all(np.isfinite(uv), axis=1)
        xy[ok] = self._normalised(uv[ok])

        rays = np.column_stack([xy, np.ones(n)])
        rot = self.pose.rotation.as_matrix()
        if depth_m is None:
            rays /= np.linalg.norm(rays, axis=1, keepdims=True)
            return rays @ rot.T
        return (rays * depth[:, None]) @ rot.T + self.pose.centre_m

    def _normalised(self, uv):
        """Undistorted normalised coordinates ``(x/z, y/z)`` of finite pixels (n, 2)."""
        intr = self.intrinsics
        n = uv.shape[0]
        cx, cy = intr.principal_point_px
        f = intr.fx_px
        if n == 0 or not intr.has_distortion:
            return (uv - (cx, cy)) / f

        xy = cv2.undistortPointsIter(
            np.ascontiguousarray(uv).reshape(n, 1, 2),
            intr.matrix,
            intr.dist_coeffs,
            None,
            None,
            _UNDISTORT_CRITERIA,
        ).reshape(n, 2)
        # Newton on uv(x, y, 1) = target: the fixed-point iteration converges only
        # linearly and stalls for strong distortion; two or three Newton steps bring
        # it to rounding level.
        for _ in range(_NEWTON_STEPS):
            pts = np.column_stack([xy, np.ones(n)])
            proj, jac = self._cv_project(pts, jacobian=True)
            r = uv - proj
            a, b = jac[:, 0, 0], jac[:, 0, 1]
            c, d = jac[:, 1, 0], jac[:, 1, 1]
            det = a * d - b * c
            good = np.isfinite(det) & (np.abs(det) > 0.0)
            inv = np.where(good, 1.0 / np.where(good, det, 1.0), 0.0)
            xy = xy + np.column_stack(
                [(d * r[:, 0] - b * r[:, 1]) * inv, (a * r[:, 1] - c * r[:, 0]) * inv]
            )
        proj, _ = self._cv_project(np.column_stack([xy, np.ones(n)]))
        bad = ~(np.linalg.norm(proj - uv, axis=1) <= _UNDISTORT_TOL_PX)
        xy[bad] = np.nan
        return xy

    def projection_jacobian(self, points_m, *, include_distortion=False) -> np.ndarray:
        """Derivative of pixel coordinates with respect to world coordinates.

        Parameters
        ----------
        points_m : (N, 3) array_like
            Points in the world frame, m.
        include_distortion : bool, optional
            False (default): the undistorted pinhole, analytic. True: the full model
            with lens distortion, from OpenCV's analytic derivative of
            ``projectPoints`` (the tests check it against central differences of
            :meth:`project`).

        Returns
        -------
        (N, 2, 3) ndarray
            ``J[i, a, b] = d uv_a / d X_b`` at point i, px/m. NaN for points on or
            behind the camera plane.

        Notes
        -----
        The default excludes distortion: it is the sensitivity of an ideal pinhole,
        which is what error budgets need and differs from the full model by the
        (small) derivative of the distortion polynomial.
        """
        p = _points(points_m, "points_m", 3)
        pc = self.pose.world_to_camera(p)
        n = pc.shape[0]
        ok = (pc[:, 2] > 0.0) & np.all(np.isfinite(pc), axis=1)
        jac_c = np.full((n, 2, 3), np.nan)
        rot = self.pose.rotation.as_matrix()

        if include_distortion:
            # OpenCV's own analytic derivative (d uv / d tvec at rvec = 0 is d uv / d
            # camera point), chained with d X_cam / d X_world = R^T.
            _, jc = self._cv_project(pc[ok], jacobian=True)
            jac_c[ok] = jc @ rot.T
            return jac_c

        x, y, z = pc[ok].T
        f = self.intrinsics.fx_px
        inv_z = 1.0 / z
        jc = np.zeros((x.size, 2, 3))
        jc[:, 0, 0] = f * inv_z
        jc[:, 0, 2] = -f * x * inv_z**2
        jc[:, 1, 1] = f * inv_z
        jc[:, 1, 2] = -f * y * inv_z**2
        # d X_cam / d X_world = R^T.
        jac_c[ok] = jc @ rot.T
        return jac_c

    def in_sensor(self, uv, *, margin_px=0.0) -> np.ndarray:
        """Which pixel coordinates fall on the sensor.

        Parameters
        ----------
        uv : (N, 2) array_like
            Pixel coordinates ``(u, v)``, px.
        margin_px : float, optional
            Keep this far inside the sensor edges, px; negative widens the region.

        Returns
        -------
        (N,) ndarray of bool
            True where ``-0.5 + margin <= u <= width - 0.5 - margin`` and likewise for
            v and height (pixel centres at integers, so the edges are at -0.5). NaN
            rows are False.
        """
        uv = _points(uv, "uv", 2)
        m = _finite_float(margin_px, "margin_px")
        w, h = self.intrinsics.width_px, self.intrinsics.height_px
        u, v = uv[:, 0], uv[:, 1]
        # Comparisons with NaN are False, which is the wanted answer for NaN rows.
        return (u >= -0.5 + m) & (u <= w - 0.5 - m) & (v >= -0.5 + m) & (v <= h - 0.5 - m)
