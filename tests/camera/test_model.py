"""Tests of dishsurf.camera.model against independent references.

The references are written here from the textbook model (pinhole + Brown–Conrady,
rational form of OpenCV's documentation) and from cv2.projectPoints called directly,
so that a wrong convention in the module cannot be mirrored by the test.
"""

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dishsurf.camera import Camera, Intrinsics, Pose, pose_from_aim, pose_from_angles
from dishsurf.errors import InputError

# A machine-vision camera of the kind bolted to a dish hub: 12 mm lens, 3.45 µm
# pixels, 2448 x 2048 sensor.
F_M, PIX_M, W, H = 12e-3, 3.45e-6, 2448, 2048

DISTORTIONS = {
    "none": (),
    "k1k2p1p2": (-0.12, 0.04, 8e-4, -6e-4),
    "k3": (-0.15, 0.08, 1.2e-3, -9e-4, -0.02),
    "rational": (-0.3, 0.12, 1e-3, -2e-3, -0.04, 0.05, 0.02, 0.005),
}
STRONG = (-0.45, 0.25, 2e-3, -1.5e-3, -0.08)


def intrinsics(distortion=(), principal_point=(1230.25, 1019.75)):
    return Intrinsics(
        focal_length_m=F_M,
        pixel_size_m=PIX_M,
        width_px=W,
        height_px=H,
        principal_point_px=principal_point,
        distortion=distortion,
    )


def random_pose(rng):
    return Pose(Rotation.random(random_state=rng), rng.uniform(-20.0, 20.0, 3))


def points_in_view(rng, cam, n, *, depth=(2.0, 80.0), fill=1.0):
    """World points whose undistorted image falls within ``fill`` x the sensor.

    Built in the camera frame with an independent transform (R, c of the pose); the
    sensor is the module-level one.
    """
    half_w = fill * 0.5 * W * PIX_M / F_M
    half_h = fill * 0.5 * H * PIX_M / F_M
    z = rng.uniform(*depth, n)
    x = rng.uniform(-half_w, half_w, n) * z
    y = rng.uniform(-half_h, half_h, n) * z
    pc = np.column_stack([x, y, z])
    r = cam.pose.rotation.as_matrix()
    return pc @ r.T + cam.pose.centre_m, pc


def reference_project(pc, intr):
    """Pinhole + Brown–Conrady (OpenCV rational form), pure numpy, camera frame."""
    k = np.zeros(8)
    k[: len(intr.distortion)] = intr.distortion
    k1, k2, p1, p2, k3, k4, k5, k6 = k
    x = pc[:, 0] / pc[:, 2]
    y = pc[:, 1] / pc[:, 2]
    r2 = x * x + y * y
    radial = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    f = intr.focal_length_m / intr.pixel_size_m
    cx, cy = intr.principal_point_px
    return np.column_stack([f * xd + cx, f * yd + cy])


# --------------------------------------------------------------------------------------
# Intrinsics
# --------------------------------------------------------------------------------------


def test_intrinsics_properties():
    intr = Intrinsics(focal_length_m=F_M, pixel_size_m=PIX_M, width_px=W, height_px=H)
    f = F_M / PIX_M
    assert intr.fx_px == pytest.approx(f, rel=1e-15)
    assert intr.principal_point_px == ((W - 1) / 2, (H - 1) / 2)
    np.testing.assert_array_equal(
        intr.matrix, [[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]]
    )
    assert intr.sensor_size_m == pytest.approx((W * PIX_M, H * PIX_M), rel=1e-15)
    # Centred principal point: the textbook 2 atan(sensor / 2f).
    fov = intr.field_of_view_rad
    assert fov[0] == pytest.approx(2 * math.atan(W * PIX_M / (2 * F_M)), rel=1e-13)
    assert fov[1] == pytest.approx(2 * math.atan(H * PIX_M / (2 * F_M)), rel=1e-13)
    assert intr.dist_coeffs.shape == (0,)
    assert not intr.has_distortion


def test_intrinsics_off_centre_fov_and_distortion_array():
    intr = intrinsics(DISTORTIONS["k3"], principal_point=(-0.5, 99.5))
    f = intr.fx_px
    # Principal point on the left edge: the whole width lies on one side.
    assert intr.field_of_view_rad[0] == pytest.approx(math.atan(W / f), rel=1e-13)
    assert intr.field_of_view_rad[1] == pytest.approx(
        math.atan(100 / f) + math.atan((H - 100) / f), rel=1e-13
    )
    np.testing.assert_array_equal(intr.dist_coeffs, DISTORTIONS["k3"])
    assert intr.dist_coeffs.dtype == np.float64
    assert intr.has_distortion


def test_intrinsics_normalises_fields_for_equality():
    a = Intrinsics(
        focal_length_m=F_M, pixel_size_m=PIX_M, width_px=W, height_px=float(H), distortion=[0] * 4
    )
    b = Intrinsics(
        focal_length_m=F_M,
        pixel_size_m=PIX_M,
        width_px=np.int64(W),
        height_px=H,
        principal_point_px=((W - 1) / 2, (H - 1) / 2),
        distortion=(0.0, 0.0, 0.0, 0.0),
    )
    assert a == b
    assert hash(a) == hash(b)
    assert isinstance(a.height_px, int)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"focal_length_m": 0.0}, "focal_length_m"),
        ({"focal_length_m": -0.01}, "focal_length_m"),
        ({"focal_length_m": float("nan")}, "focal_length_m"),
        ({"focal_length_m": "twelve"}, "focal_length_m"),
        ({"pixel_size_m": 0.0}, "pixel_size_m"),
        ({"pixel_size_m": float("inf")}, "pixel_size_m"),
        ({"width_px": 0}, "width_px"),
        ({"width_px": 100.5}, "width_px"),
        ({"width_px": True}, "width_px"),
        ({"height_px": -3}, "height_px"),
        ({"principal_point_px": (1.0, float("nan"))}, "principal_point_px[1]"),
        ({"principal_point_px": (1.0, 2.0, 3.0)}, "principal_point_px"),
        ({"distortion": (0.1, 0.2)}, "distortion"),
        ({"distortion": (0.1,) * 6}, "distortion"),
        ({"distortion": (0.1, 0.2, 0.0, float("nan"))}, "distortion"),
    ],
)
def test_invalid_intrinsics_raise_input_error_naming_the_field(kwargs, field):
    args = {"focal_length_m": F_M, "pixel_size_m": PIX_M, "width_px": W, "height_px": H}
    args.update(kwargs)
    with pytest.raises(InputError) as info:
        Intrinsics(**args)
    message = str(info.value)
    assert message.startswith(field)
    assert "\n" not in message


# --------------------------------------------------------------------------------------
# Pose
# --------------------------------------------------------------------------------------


def test_pose_transforms_are_inverse_and_match_the_definition():
    rng = np.random.default_rng(1)
    pose = random_pose(rng)
    pw = rng.normal(size=(50, 3)) * 10
    pc = pose.world_to_camera(pw)
    r = pose.rotation.as_matrix()
    # Definition: X_cam = R^T (X_world - c), written independently.
    np.testing.assert_allclose(pc, np.einsum("ji,nj->ni", r, pw - pose.centre_m), atol=1e-12)
    np.testing.assert_allclose(pose.camera_to_world(pc), pw, atol=1e-12)
    np.testing.assert_allclose(pose.optical_axis, r[:, 2], atol=0)
    assert np.linalg.norm(pose.optical_axis) == pytest.approx(1.0, abs=1e-15)


def test_pose_centre_is_read_only_copy():
    centre = np.array([1.0, 2.0, 3.0])
    pose = Pose(Rotation.identity(), centre)
    centre[0] = 99.0
    assert pose.centre_m[0] == 1.0
    with pytest.raises(ValueError, match="read-only"):
        pose.centre_m[0] = 5.0


@pytest.mark.parametrize(
    ("rotation", "centre", "field"),
    [
        (np.eye(3), (0, 0, 0), "rotation"),
        (Rotation.random(2, random_state=0), (0, 0, 0), "rotation"),
        (Rotation.identity(), (0, 0), "centre_m"),
        (Rotation.identity(), (0, 0, float("nan")), "centre_m"),
    ],
)
def test_invalid_pose_raises(rotation, centre, field):
    with pytest.raises(InputError, match=f"^{field}"):
        Pose(rotation, centre)


def test_pose_opencv_round_trip():
    rng = np.random.default_rng(2)
    rvec, tvec = rng.normal(size=3), rng.normal(size=3) * 5
    pose = Pose.from_opencv(rvec, tvec)
    r_wc, _ = cv2.Rodrigues(rvec)
    # X_cam = R_wc X + t, from OpenCV's own Rodrigues.
    pw = rng.normal(size=(10, 3))
    np.testing.assert_allclose(pose.world_to_camera(pw), pw @ r_wc.T + tvec, atol=1e-12)
    rvec2, tvec2 = pose.opencv_extrinsics
    np.testing.assert_allclose(cv2.Rodrigues(rvec2)[0], r_wc, atol=1e-14)
    np.testing.assert_allclose(tvec2, tvec, atol=1e-12)


def test_pose_from_aim_horizontal_along_x():
    pose = pose_from_aim([0.0, 0.0, 0.0], [5.0, 0.0, 0.0])
    r = pose.rotation.as_matrix()
    np.testing.assert_allclose(r[:, 0], [0, -1, 0], atol=1e-15)  # x_cam = -y_world
    np.testing.assert_allclose(r[:, 1], [0, 0, -1], atol=1e-15)  # y_cam = -z_world (down)
    np.testing.assert_allclose(r[:, 2], [1, 0, 0], atol=1e-15)  # z_cam = +x_world
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-14)


def test_pose_from_aim_image_up_is_closest_to_world_up():
    rng = np.random.default_rng(3)
    for _ in range(20):
        centre, aim, up = rng.normal(size=(3, 3))
        pose = pose_from_aim(centre, aim, up=up)
        r = pose.rotation.as_matrix()
        z = (aim - centre) / np.linalg.norm(aim - centre)
        np.testing.assert_allclose(r[:, 2], z, atol=1e-14)
        # The projection of `up` onto the image plane, normalised, is camera -y.
        up_perp = up - (up @ z) * z
        np.testing.assert_allclose(-r[:, 1], up_perp / np.linalg.norm(up_perp), atol=1e-12)
        assert r[:, 0] @ up == pytest.approx(0.0, abs=1e-12)


def test_aim_point_projects_to_principal_point():
    rng = np.random.default_rng(4)
    for name in DISTORTIONS:
        intr = intrinsics(DISTORTIONS[name])
        for _ in range(10):
            centre, aim = rng.uniform(-30, 30, (2, 3))
            cam = Camera(intr, pose_from_aim(centre, aim, roll_rad=rng.uniform(-3, 3)))
            # "Exactly" up to rounding of the rotation (about 1e-16 x f).
            np.testing.assert_allclose(
                cam.project(aim[None]), [intr.principal_point_px], rtol=0, atol=1e-9
            )


def test_positive_roll_turns_the_scene_counter_clockwise_in_the_image():
    intr = intrinsics()
    centre, aim = np.array([0.0, 0.0, 0.0]), np.array([10.0, 0.0, 0.0])
    plain = Camera(intr, pose_from_aim(centre, aim))
    rolled = Camera(intr, pose_from_aim(centre, aim, roll_rad=math.pi / 2))
    cx, cy = intr.principal_point_px
    # Looking along +x with z up, world -y is to the right of the image.
    point = np.array([[10.0, -1.0, 0.0]])
    du = plain.project(point)[0] - (cx, cy)
    assert du[0] > 100 and du[1] == pytest.approx(0.0, abs=1e-9)
    # After +90 deg roll the same point is above the principal point (smaller v).
    moved = rolled.project(point)[0] - (cx, cy)
    np.testing.assert_allclose(moved, [0.0, -du[0]], atol=1e-9)
    # And the camera's x axis turned toward its old y (world down).
    np.testing.assert_allclose(rolled.pose.rotation.as_matrix()[:, 0], [0, 0, -1], atol=1e-15)


def test_pose_from_aim_errors():
    with pytest.raises(InputError, match="aim_m"):
        pose_from_aim([1, 2, 3], [1, 2, 3])
    with pytest.raises(InputError, match="another up"):
        pose_from_aim([0, 0, 0], [0, 0, -5])
    with pytest.raises(InputError, match="another up"):
        pose_from_aim([0, 0, 0], [1e-8, 0, 5])
    with pytest.raises(InputError, match=r"^up"):
        pose_from_aim([0, 0, 0], [1, 0, 0], up=(0, 0, 0))
    with pytest.raises(InputError, match=r"^roll_rad"):
        pose_from_aim([0, 0, 0], [1, 0, 0], roll_rad=float("nan"))
    # Looking straight down is fine once another `up` is given.
    pose = pose_from_aim([0, 0, 0], [0, 0, -5], up=(1, 0, 0))
    np.testing.assert_allclose(pose.optical_axis, [0, 0, -1], atol=1e-15)


def test_pose_from_angles_matches_pose_from_aim():
    rng = np.random.default_rng(5)
    for _ in range(20):
        az, el, roll = rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3)
        centre = rng.normal(size=3)
        direction = [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
        a = pose_from_angles(centre, azimuth_rad=az, elevation_rad=el, roll_rad=roll)
        b = pose_from_aim(centre, centre + 7.0 * np.array(direction), roll_rad=roll)
        np.testing.assert_allclose(a.optical_axis, direction, atol=1e-14)
        np.testing.assert_allclose(a.rotation.as_matrix(), b.rotation.as_matrix(), atol=1e-14)
        np.testing.assert_array_equal(a.centre_m, centre)


def test_pose_from_angles_looking_down_has_negative_z_axis():
    pose = pose_from_angles([0, 0, 10], azimuth_rad=0.0, elevation_rad=-math.pi / 4)
    np.testing.assert_allclose(pose.optical_axis, [0.5**0.5, 0, -(0.5**0.5)], atol=1e-15)
    with pytest.raises(InputError, match="another up"):
        pose_from_angles([0, 0, 0], azimuth_rad=0.3, elevation_rad=math.pi / 2)
    with pytest.raises(InputError, match=r"^azimuth_rad"):
        pose_from_angles([0, 0, 0], azimuth_rad=None, elevation_rad=0.0)


# --------------------------------------------------------------------------------------
# Projection
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(DISTORTIONS))
def test_project_matches_numpy_reference(name):
    rng = np.random.default_rng(10)
    intr = intrinsics(DISTORTIONS[name])
    for _ in range(5):
        cam = Camera(intr, random_pose(rng))
        pw, _ = points_in_view(rng, cam, 2000, fill=1.2)
        # Camera-frame points from the pose's definition, independently of the module.
        r = cam.pose.rotation.as_matrix()
        pc = (pw - cam.pose.centre_m) @ r
        np.testing.assert_allclose(cam.project(pw), reference_project(pc, intr), rtol=0, atol=1e-9)


@pytest.mark.parametrize("name", list(DISTORTIONS))
def test_project_matches_cv2_with_random_rvec_tvec(name):
    rng = np.random.default_rng(11)
    intr = intrinsics(DISTORTIONS[name])
    for _ in range(5):
        rvec, tvec = rng.normal(size=3), rng.normal(size=3) * 3
        r_wc = Rotation.from_rotvec(rvec)
        # The pose built by hand from OpenCV extrinsics: R = R_wc^T, c = -R_wc^T t.
        pose = Pose(r_wc.inv(), -r_wc.inv().apply(tvec))
        cam = Camera(intr, pose)
        pw, _ = points_in_view(rng, cam, 1000)
        expected, _ = cv2.projectPoints(pw, rvec, tvec, intr.matrix, intr.dist_coeffs)
        np.testing.assert_allclose(cam.project(pw), expected.reshape(-1, 2), rtol=0, atol=1e-9)
        # And the class method agrees with the hand-built pose.
        cam2 = Camera(intr, Pose.from_opencv(rvec, tvec))
        np.testing.assert_allclose(cam2.project(pw), cam.project(pw), rtol=0, atol=1e-9)


def test_points_behind_or_on_camera_plane_give_nan():
    intr = intrinsics(DISTORTIONS["k3"])
    cam = Camera(intr, pose_from_aim([0, 0, 0], [0, 0, 10], up=(0, -1, 0)))
    pw = np.array(
        [
            [0.1, 0.2, 5.0],  # in front
            [0.1, 0.2, -5.0],  # behind: a pinhole would mirror it into the image
            [0.1, 0.2, 0.0],  # on the camera plane
            [np.nan, 0.0, 1.0],  # not a point
            [-0.3, 0.1, 1e-3],  # just in front, far outside the sensor: still projected
        ]
    )
    uv = cam.project(pw)
    assert np.all(np.isfinite(uv[[0, 4]]))
    assert np.all(np.isnan(uv[1:4]))
    np.testing.assert_allclose(uv[0], reference_project(pw[:1], intr)[0], atol=1e-9)
    assert not cam.in_sensor(uv[4:])[0]
    np.testing.assert_array_equal(cam.depth_m(pw[:3]), [5.0, -5.0, 0.0])
    jac = cam.projection_jacobian(pw)
    assert np.all(np.isnan(jac[1:4])) and np.all(np.isfinite(jac[[0, 4]]))


def test_project_empty_and_bad_shape():
    cam = Camera(intrinsics(DISTORTIONS["k3"]), pose_from_aim([0, 0, 0], [1, 0, 0]))
    assert cam.project(np.empty((0, 3))).shape == (0, 2)
    assert cam.unproject(np.empty((0, 2))).shape == (0, 3)
    assert cam.projection_jacobian(np.empty((0, 3)), include_distortion=True).shape == (0, 2, 3)
    with pytest.raises(InputError, match=r"^points_m: expected shape \(N, 3\)"):
        cam.project(np.zeros(3))
    with pytest.raises(InputError, match=r"^uv"):
        cam.unproject(np.zeros((4, 3)))


def test_project_many_points_vectorised():
    rng = np.random.default_rng(12)
    intr = intrinsics(DISTORTIONS["rational"])
    cam = Camera(intr, random_pose(rng))
    pw, pc = points_in_view(rng, cam, 100_000)
    np.testing.assert_allclose(cam.project(pw), reference_project(pc, intr), rtol=0, atol=1e-9)


def test_depth_is_camera_z():
    rng = np.random.default_rng(13)
    cam = Camera(intrinsics(), random_pose(rng))
    pw, pc = points_in_view(rng, cam, 100)
    np.testing.assert_allclose(cam.depth_m(pw), pc[:, 2], rtol=1e-13)


# --------------------------------------------------------------------------------------
# Back-projection
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("distortion", [*DISTORTIONS.values(), STRONG])
def test_unproject_round_trip_with_depth(distortion):
    rng = np.random.default_rng(20)
    intr = intrinsics(distortion)
    cam = Camera(intr, random_pose(rng))
    # Up to 20 % past the sensor edge, where distortion is strongest.
    pw, pc = points_in_view(rng, cam, 5000, fill=1.2)
    uv = cam.project(pw)
    back = cam.unproject(uv, depth_m=pc[:, 2])
    # The Newton polish brings even STRONG (k1 = -0.45) to ~1e-13 m at 80 m range;
    # 1e-9 m leaves room for other platforms' rounding.
    np.testing.assert_allclose(back, pw, rtol=0, atol=1e-9)
    # Scalar depth: all points on one plane z_cam = 10 m, still on their rays.
    flat = cam.unproject(uv, depth_m=10.0)
    np.testing.assert_allclose(cam.depth_m(flat), 10.0, rtol=1e-12)
    np.testing.assert_allclose(cam.project(flat), uv, rtol=0, atol=1e-8)


@pytest.mark.parametrize("distortion", [(), DISTORTIONS["rational"]])
def test_unproject_rays_are_unit_world_directions(distortion):
    rng = np.random.default_rng(21)
    cam = Camera(intrinsics(distortion), random_pose(rng))
    pw, _ = points_in_view(rng, cam, 500)
    rays = cam.unproject(cam.project(pw))
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-15)
    expected = pw - cam.pose.centre_m
    expected /= np.linalg.norm(expected, axis=1, keepdims=True)
    np.testing.assert_allclose(rays, expected, rtol=0, atol=1e-13)


def test_unproject_nan_rows_and_non_invertible_pixels():
    # k1 = -0.5 alone: r_d = r (1 - r^2 / 2) peaks at r_d = 0.544 (r = 0.816); a pixel
    # further out than that from the principal point has no undistorted ray.
    intr = intrinsics((-0.5, 0.0, 0.0, 0.0))
    cam = Camera(intr, pose_from_aim([0, 0, 0], [0, 0, 1], up=(0, -1, 0)))
    cx, cy = intr.principal_point_px
    f = intr.fx_px
    uv = np.array([[cx + 0.3 * f, cy], [np.nan, cy], [cx + 0.6 * f, cy]])
    rays = cam.unproject(uv)
    assert np.all(np.isfinite(rays[0]))
    assert np.all(np.isnan(rays[1:]))
    # The invertible one: x_d = 0.3 = x (1 - x^2/2), solved independently.
    roots = np.roots([-0.5, 0.0, 1.0, -0.3])
    x = min(r.real for r in roots if abs(r.imag) < 1e-12 and r.real > 0)
    np.testing.assert_allclose(rays[0], np.array([x, 0, 1]) / math.hypot(x, 1), atol=1e-13)


def test_unproject_bad_depth():
    cam = Camera(intrinsics(), pose_from_aim([0, 0, 0], [1, 0, 0]))
    uv = np.array([[100.0, 200.0], [300.0, 400.0]])
    for depth in (0.0, -1.0, [1.0, np.nan], [1.0, 2.0, 3.0], "far"):
        with pytest.raises(InputError, match=r"^depth_m"):
            cam.unproject(uv, depth_m=depth)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    k1=st.floats(-0.3, 0.3),
    k2=st.floats(-0.1, 0.1),
    p=st.tuples(st.floats(-2e-3, 2e-3), st.floats(-2e-3, 2e-3)),
    k3=st.floats(-0.05, 0.05),
    depth=st.floats(0.5, 500.0),
)
def test_round_trip_property(seed, k1, k2, p, k3, depth):
    rng = np.random.default_rng(seed)
    intr = intrinsics((k1, k2, *p, k3))
    cam = Camera(intr, random_pose(rng))
    # Pixels over the whole sensor, then back out to depth and in again.
    uv = np.column_stack([rng.uniform(-0.5, W - 0.5, 50), rng.uniform(-0.5, H - 0.5, 50)])
    pw = cam.unproject(uv, depth_m=depth)
    assert np.all(np.isfinite(pw))
    np.testing.assert_allclose(cam.project(pw), uv, rtol=0, atol=1e-8)
    np.testing.assert_allclose(cam.depth_m(pw), depth, rtol=1e-12)
    # And the world-point direction: project -> unproject at true depth.
    np.testing.assert_allclose(cam.unproject(cam.project(pw), depth_m=depth), pw, atol=1e-9)


# --------------------------------------------------------------------------------------
# Jacobian
# --------------------------------------------------------------------------------------


def central_differences(cam, pw, rel_step=1e-6):
    """d uv / d X by central differences of cam.project, step rel_step x depth."""
    h = rel_step * cam.depth_m(pw)
    jac = np.empty((len(pw), 2, 3))
    for b in range(3):
        step = np.zeros_like(pw)
        step[:, b] = h
        jac[:, :, b] = (cam.project(pw + step) - cam.project(pw - step)) / (2 * h[:, None])
    return jac


def test_analytic_jacobian_matches_finite_differences():
    rng = np.random.default_rng(30)
    cam = Camera(intrinsics(), random_pose(rng))
    pw, _ = points_in_view(rng, cam, 300, fill=1.3)
    jac = cam.projection_jacobian(pw)
    fd = central_differences(cam, pw)
    scale = np.abs(fd).max(axis=(1, 2), keepdims=True)
    np.testing.assert_array_less(np.abs(jac - fd) / scale, 1e-6)


@pytest.mark.parametrize("name", ["k1k2p1p2", "k3", "rational"])
def test_jacobian_with_distortion(name):
    rng = np.random.default_rng(31)
    intr = intrinsics(DISTORTIONS[name])
    cam = Camera(intr, random_pose(rng))
    pw, _ = points_in_view(rng, cam, 300, fill=1.1)
    full = cam.projection_jacobian(pw, include_distortion=True)
    fd = central_differences(cam, pw)
    scale = np.abs(fd).max(axis=(1, 2), keepdims=True)
    np.testing.assert_array_less(np.abs(full - fd) / scale, 1e-6)
    # The default excludes distortion: it equals the pinhole camera's Jacobian...
    pinhole = Camera(intrinsics(), cam.pose)
    np.testing.assert_allclose(cam.projection_jacobian(pw), pinhole.projection_jacobian(pw))
    # ...which differs measurably from the distorted one near the sensor edge.
    assert np.max(np.abs(full - cam.projection_jacobian(pw)) / scale) > 1e-3


def test_jacobian_null_direction_is_the_ray():
    # Moving a point along its own ray does not move its image.
    rng = np.random.default_rng(32)
    cam = Camera(intrinsics(), random_pose(rng))
    pw, _ = points_in_view(rng, cam, 50)
    ray = pw - cam.pose.centre_m
    moved = np.einsum("nab,nb->na", cam.projection_jacobian(pw), ray)
    assert np.abs(moved).max() < 1e-9


# --------------------------------------------------------------------------------------
# Sensor bounds
# --------------------------------------------------------------------------------------


def test_in_sensor_edges_follow_pixel_centre_convention():
    cam = Camera(intrinsics(), pose_from_aim([0, 0, 0], [1, 0, 0]))
    e = 1e-9
    uv = np.array(
        [
            [-0.5, -0.5],  # outer corner of pixel (0, 0): inside
            [-0.5 - e, 10.0],
            [W - 0.5, H - 0.5],  # outer corner of the last pixel: inside
            [W - 0.5 + e, 10.0],
            [10.0, H - 0.5 + e],
            [10.0, -0.5 - e],
            [0.0, 0.0],
            [np.nan, 5.0],
            [5.0, np.nan],
        ]
    )
    np.testing.assert_array_equal(
        cam.in_sensor(uv), [True, False, True, False, False, False, True, False, False]
    )
    # A margin pulls every edge in by that much.
    inner = cam.in_sensor(
        np.array([[1.5, 100.0], [1.5 - e, 100.0], [W - 2.5, H - 2.5]]), margin_px=2
    )
    np.testing.assert_array_equal(inner, [True, False, True])
    assert cam.in_sensor(np.array([[-1.0, -1.0]]), margin_px=-0.5)[0]
    assert cam.in_sensor(np.empty((0, 2))).shape == (0,)


def test_camera_validates_its_parts():
    with pytest.raises(InputError, match=r"^intrinsics"):
        Camera("not intrinsics", pose_from_aim([0, 0, 0], [1, 0, 0]))
    with pytest.raises(InputError, match=r"^pose"):
        Camera(intrinsics(), None)
    with pytest.raises(InputError, match=r"^id"):
        Camera(intrinsics(), pose_from_aim([0, 0, 0], [1, 0, 0]), id=3)


def test_unproject_converges_near_the_distortion_fold():
    # k1 = -0.5: at x = 0.78 the fixed-point iteration contracts only by ~0.87 a step,
    # so 100 OpenCV iterations leave ~1e-6; the Newton polish must finish the job.
    intr = intrinsics((-0.5, 0.0, 0.0, 0.0))
    cam = Camera(intr, pose_from_aim([0, 0, 0], [0, 0, 1], up=(0, -1, 0)))
    pc = np.array([[0.78, 0.0, 1.0], [0.0, -0.8, 1.0], [0.55, 0.55, 1.0]])
    back = cam.unproject(cam.project(pc), depth_m=1.0)
    np.testing.assert_allclose(back, pc, rtol=0, atol=1e-12)
