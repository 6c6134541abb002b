"""The image motion of a drifted camera and its analytic derivative (camera/drift.py)."""

import numpy as np
import pytest

from dishsurf.camera.drift import ARCSEC, CameraDrift
from dishsurf.camera.model import Camera, Intrinsics, pose_from_aim
from dishsurf.photogrammetry.drift import estimate_drift
from dishsurf.telescope import load_telescope

DISTORTION = (-0.08, 0.02, 3e-4, -2e-4, 0.001)


def _camera(distortion=DISTORTION):
    intr = Intrinsics(
        focal_length_m=0.06,
        pixel_size_m=3.2e-6,
        width_px=4096,
        height_px=3000,
        principal_point_px=(2050.3, 1497.8),
        distortion=distortion,
    )
    return Camera(intr, pose_from_aim([6.0, 0.0, 8.5], [20.0, 1.0, 2.0], up=(0, 0, 1)))


def _points(cam, n=12, seed=3):
    # World points spread over the field of view, 10-40 m in front of the camera.
    rng = np.random.default_rng(seed)
    uv = rng.uniform([200, 200], [3900, 2800], (n, 2))
    return cam.unproject(uv, depth_m=rng.uniform(10.0, 40.0, n))


@pytest.mark.parametrize("distortion", [(), DISTORTION])
def test_offsets_equal_those_of_the_drifted_camera(distortion):
    cam = _camera(distortion)
    xyz = _points(cam)
    drift = CameraDrift((40 * ARCSEC, -25 * ARCSEC, 60 * ARCSEC), 35e-6)
    expected = drift.apply(cam).project(xyz) - cam.project(xyz)
    got = drift.image_offsets(cam, xyz)
    assert np.abs(expected).max() > 1.0  # px: a drift that shows
    assert np.allclose(got, expected, rtol=0, atol=1e-9)  # px


@pytest.mark.parametrize(
    "rotation_arcsec",
    [(0.0, 0.0, 0.0), (0.8, -1.1, 2.0), (300.0, -500.0, 400.0)],  # the last: J_r matters
)
def test_analytic_jacobian_matches_central_differences(rotation_arcsec):
    cam = _camera()
    xyz = _points(cam)
    p0 = np.r_[np.array(rotation_arcsec) * ARCSEC, 20e-6]
    _, jac = CameraDrift(tuple(p0[:3]), p0[3]).image_offsets(cam, xyz, jacobian=True)
    step = 1e-6
    for k in range(4):
        up, down = p0.copy(), p0.copy()
        up[k] += step
        down[k] -= step
        numeric = (
            CameraDrift(tuple(up[:3]), up[3]).image_offsets(cam, xyz)
            - CameraDrift(tuple(down[:3]), down[3]).image_offsets(cam, xyz)
        ) / (2 * step)
        scale = np.abs(numeric).max()
        assert np.abs(jac[:, :, k] - numeric).max() < 1e-6 * scale


def test_points_behind_the_camera_give_nan_rows():
    cam = _camera()
    behind = np.array([[6.0, 0.0, 8.5]]) - 10.0 * cam.pose.optical_axis
    off, jac = CameraDrift((ARCSEC, 0.0, 0.0)).image_offsets(cam, behind, jacobian=True)
    assert np.isnan(off).all() and np.isnan(jac).all()


def test_drift_estimate_recovers_a_large_drift_on_qtt_references():
    # 100 arcsec is far outside the linear range of a first-order model: the
    # Gauss-Newton steps with the analytic Jacobian still converge to the truth.
    tel = load_telescope("qtt")
    mc = tel.camera("U05B1")
    cam = mc.camera
    refs = tel.reference_table.xyz_m[tel.references_seen(mc)]
    truth = CameraDrift((100 * ARCSEC, -60 * ARCSEC, 30 * ARCSEC), -40e-6)
    du = truth.apply(cam).project(refs) - cam.project(refs)
    est = estimate_drift(cam, refs, du, np.full_like(du, 0.01), iterations=4)
    assert est.ok
    assert np.allclose(est.drift.rotation_arcsec, truth.rotation_arcsec, atol=1e-6)
    assert est.drift.scale_ppm == pytest.approx(-40.0, abs=1e-6)
    assert est.residual_rms_px < 1e-9
