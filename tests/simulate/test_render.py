"""Simulated frames: geometry, photometry, noise, drift and readout of the renderer."""

import math

import numpy as np
import pytest

import dishsurf.simulate.frames as frames_module
from dishsurf.camera.drift import ARCSEC, CameraDrift
from dishsurf.camera.model import Camera, Intrinsics, pose_from_aim
from dishsurf.errors import InputError
from dishsurf.io.epoch import read_epoch, write_epoch
from dishsurf.photogrammetry.frames import RoiFrames
from dishsurf.simulate.frames import (
    MIN_ROI_PX,
    ROI_IMAGE_FACTOR,
    SensorNoise,
    expose,
    plan_from_epoch,
    render_camera,
    render_epoch,
    render_targets,
    retro_return,
    saturation_dn,
)
from dishsurf.telescope import load_telescope

F_PX = 10_000.0  # 50 mm lens, 5 um pixels


def _camera(principal_point=None):
    """400 x 300 px at the origin looking along +z; u along world x, v along world y."""
    intr = Intrinsics(
        focal_length_m=0.05,
        pixel_size_m=5e-6,
        width_px=400,
        height_px=300,
        principal_point_px=principal_point,
    )
    return Camera(intr, pose_from_aim([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], up=(0, -1, 0)), id="T")


def _tilted(theta_rad):
    """Facing the camera (-z) turned by theta toward +y."""
    return np.array([0.0, math.sin(theta_rad), -math.cos(theta_rad)])


@pytest.fixture(scope="module")
def small():
    return load_telescope("generic-small")


@pytest.fixture(scope="module")
def small_epoch(small):
    return render_epoch(small, cameras=["U01C1"], exposures=8, rng=3)


# ---------------------------------------------------------------------------- photometry


def test_brightest_target_peaks_at_peak_dn_in_truth_and_in_the_frames(small_epoch):
    imgs = [t for t in small_epoch.images if t.on_sensor]
    best = max(imgs, key=lambda t: t.peak_dn)
    assert best.peak_dn == pytest.approx(3000.0, rel=1e-9)
    assert all(t.peak_dn <= best.peak_dn for t in imgs)
    # The frames hold it: the core of the image sits at background + peak.
    frames = small_epoch.frames["U01C1"].astype(float)
    u, v = np.round(best.centroid_px).astype(int)
    core = frames[:, v - 1 : v + 2, u - 1 : u + 2].mean()
    # One pixel: sqrt(5**2 + 3100 * 0.5) / 0.5 = 79 DN; 72 of them: 9.4 DN.
    assert core == pytest.approx(3100.0, abs=40.0)


def test_flux_ratio_and_surface_brightness_follow_the_signal_model():
    cam = _camera()
    theta = math.radians(40.0)
    a = render_targets(cam, [[0.0, 0.0, 10.0]], [0.0, 0.0, -1.0], 0.05)[0]
    b = render_targets(cam, [[0.0, 0.0, 14.0]], _tilted(theta), 0.05)[0]
    # Total flux ~ cos(theta) R(theta) / Z**4 (same field position).
    expected = (math.cos(theta) * retro_return(theta) / 14.0**4) / (1.0 / 10.0**4)
    assert b.flux / a.flux == pytest.approx(expected, rel=0.01)
    # Resolved peak (surface brightness) ~ R(theta) / Z**2, exactly.
    assert b.peak / a.peak == pytest.approx(retro_return(theta) * 10.0**2 / 14.0**2, rel=1e-9)
    # Face-on, parallel to the sensor: exact area pi (a f / Z)**2, blur conserves flux.
    assert a.flux == pytest.approx(math.pi * (0.025 * F_PX / 10.0) ** 2 / 10.0**2, rel=1e-9)


def test_targets_beyond_the_return_cutoff_are_not_drawn():
    cam = _camera()
    images = render_targets(
        cam, [[0.0, 0.0, 10.0]] * 2, [_tilted(np.radians(70.0)), _tilted(np.radians(80.0))], 0.05
    )
    assert images[0].drawn and images[0].peak > 0
    assert not images[1].drawn and images[1].peak == 0.0
    assert retro_return(np.radians(75.0)) == 0.0


# ---------------------------------------------------------------------------- geometry


@pytest.mark.parametrize("pp", [None, (200.3, 150.8), (199.77, 149.12)])
def test_face_on_disc_centroid_is_the_projection_of_its_centre(pp):
    cam = _camera(pp)
    p = np.array([[0.0, 0.0, 10.0]])
    im = render_targets(cam, p, [0.0, 0.0, -1.0], 0.03)[0]
    assert not im.clipped
    np.testing.assert_allclose(im.centroid_px, cam.project(p)[0], atol=1e-3)


def test_tilted_disc_images_as_an_ellipse_of_axis_ratio_cos_theta():
    cam = _camera()
    theta = math.radians(50.0)
    sigma = 0.7
    im = render_targets(cam, [[0.0, 0.0, 10.0]], _tilted(theta), 0.08, psf_sigma_px=sigma)[0]
    c = im.coverage
    v, u = np.mgrid[: c.shape[0], : c.shape[1]]
    w = c / c.sum()
    du, dv = u - (w * u).sum(), v - (w * v).sum()
    cov = np.array([[(w * du * du).sum(), (w * du * dv).sum()], [0.0, (w * dv * dv).sum()]])
    cov[1, 0] = cov[0, 1]
    lam, vec = np.linalg.eigh(cov)
    # Pixel integration adds 1/12 px², the blur sigma².
    lam = lam - sigma**2 - 1.0 / 12.0
    assert math.sqrt(lam[0] / lam[1]) == pytest.approx(math.cos(theta), rel=0.02)
    assert 2.0 * math.sqrt(lam[1]) == pytest.approx(0.04 * F_PX / 10.0, rel=0.01)
    # Tilted about x: foreshortened along v.
    assert abs(vec[1, 0]) > 0.999


# ---------------------------------------------------------------------------- sensor


def test_saturation_clips_at_full_well_and_at_65535_and_is_detectable():
    cam = _camera()
    p = [[0.0, 0.0, 10.0]]
    noise = SensorNoise(gain_e_per_dn=0.5, read_noise_e=5.0, full_well_e=20_000.0)
    frames, images, _ = render_camera(
        cam, p, [0.0, 0.0, -1.0], 0.03, noise=noise, peak_dn=60_000.0, exposures=2, rng=0
    )
    sat = saturation_dn(noise)
    assert sat == 40_000
    assert frames.max() == sat
    v, u = np.nonzero((frames == sat).all(axis=0))
    # The whole core (15 px radius image) saturates, nothing outside the disc does.
    assert u.size > 400
    r = np.hypot(u - images[0].centroid_px[0], v - images[0].centroid_px[1])
    assert r.max() < 15.0 + 1.0
    # Off the target the frame is plain background.
    assert np.median(frames[:, :50, :50]) == pytest.approx(100.0, abs=2.0)

    deep = SensorNoise(gain_e_per_dn=2.0, read_noise_e=5.0, full_well_e=200_000.0)
    frames, _, _ = render_camera(
        cam, p, [0.0, 0.0, -1.0], 0.03, noise=deep, peak_dn=80_000.0, exposures=1, rng=0
    )
    assert saturation_dn(deep) == 65535
    assert frames.max() == 65535 and (frames == 65535).sum() > 400


def test_background_noise_matches_read_and_photon_noise(small, small_epoch):
    spec = small.camera("U01C1").spec
    frames = small_epoch.frames["U01C1"]
    _, h, w = frames.shape
    v, u = np.mgrid[:h, :w]
    far = np.ones((h, w), dtype=bool)
    for t in small_epoch.images:
        if t.camera_id == "U01C1" and t.peak_dn > 0:
            far &= np.hypot(u - t.centroid_px[0], v - t.centroid_px[1]) > 20.0
    bg = frames[:, far].astype(float)
    expected = math.sqrt(spec.read_noise_e**2 + 100.0 * spec.gain_e_per_dn) / spec.gain_e_per_dn
    assert bg.std() == pytest.approx(expected, rel=0.05)
    assert bg.mean() == pytest.approx(100.0, abs=0.2)


@pytest.mark.parametrize(
    ("lam_e", "read_e", "gain"), [(100.0, 5.0, 1.0), (3.0, 0.0, 0.5), (40_000.0, 12.0, 2.0)]
)
def test_the_background_draw_is_the_inverse_cdf_of_its_table(lam_e, read_e, gain):
    # The guide's shortcut (walk only in bins a bound falls in) must give exactly the
    # inverse CDF of the uniforms it draws, on the same stream.
    noise = SensorNoise(gain_e_per_dn=gain, read_noise_e=read_e, full_well_e=60_000.0)
    got = frames_module._draw_background((3, 50, 70), lam_e, noise, np.random.default_rng(4))
    d0, bounds, _, unsure = frames_module._background_table(lam_e, read_e, gain, 60_000.0)
    u = np.random.default_rng(4).integers(0, 2**32, size=got.size, dtype=np.uint32)
    want = d0 + np.searchsorted(bounds, u.astype(np.uint64), side="right")
    assert got.dtype == np.uint16 and np.array_equal(got.ravel(), want)
    assert 0 < unsure.sum() < 0.02 * unsure.size


def test_noise_under_a_target_is_poisson_plus_read_noise():
    noise = SensorNoise(gain_e_per_dn=0.5, read_noise_e=5.0, full_well_e=20_000.0)
    out = expose(
        np.full((40, 40), 2000.0),
        exposures=20,
        background_dn=100.0,
        noise=noise,
        rng=np.random.default_rng(1),
    ).astype(float)
    expected = math.sqrt(5.0**2 + 2100.0 * 0.5) / 0.5
    assert out.std() == pytest.approx(expected, rel=0.05)
    assert out.mean() == pytest.approx(2100.0, abs=1.0)


# ---------------------------------------------------------------------------- drift


def test_drift_moves_images_as_the_drifted_camera_projects(small):
    mc = small.camera("U01C1")
    drift = CameraDrift((300 * ARCSEC, -500 * ARCSEC, 400 * ARCSEC), 1e-3)
    ref = render_epoch(small, cameras=["U01C1"], exposures=1, rng=0)
    moved = render_epoch(
        small, cameras=["U01C1"], drift={"U01C1": drift}, plan=ref.plan, exposures=8, rng=1
    )
    drifted = drift.apply(mc.camera)
    xyz = small.target_table.xyz_m[mc.targets]
    predicted = drifted.project(xyz) - mc.camera.project(xyz)
    frames = moved.frames["U01C1"].astype(float).mean(axis=0) - 100.0
    checked = 0
    for k, (r, m) in enumerate(zip(ref.images[: len(xyz)], moved.images[: len(xyz)], strict=True)):
        if not (r.on_sensor and m.on_sensor and m.peak_dn > 0):
            continue
        checked += 1
        np.testing.assert_allclose(m.uv_px, drifted.project(xyz[k : k + 1])[0], atol=1e-9)
        shift = np.subtract(m.centroid_px, r.centroid_px)
        assert np.hypot(*predicted[k]) > 1.0  # a real move, not rounding
        np.testing.assert_allclose(shift, predicted[k], atol=0.01)
        if m.peak_dn < 900.0:
            continue  # the faint rim targets need more than 8 exposures for 0.04 px
        # The pixels agree with the truth: centroid of the noisy window.
        u0, v0 = np.round(m.centroid_px).astype(int)
        win = frames[v0 - 10 : v0 + 11, u0 - 10 : u0 + 11]
        vv, uu = np.mgrid[v0 - 10 : v0 + 11, u0 - 10 : u0 + 11]
        est = np.array([(win * uu).sum(), (win * vv).sum()]) / win.sum()
        np.testing.assert_allclose(est, m.centroid_px, atol=0.04)
    assert checked >= 6


# ---------------------------------------------------------------------------- readout


def test_roi_readout_keeps_its_origins_and_holds_the_moved_images(tmp_path):
    tel = load_telescope("qtt")
    cam = "U01A0"
    ref = render_epoch(tel, cameras=[cam], exposures=3, rng=0)
    fr = ref.frames[cam]
    assert isinstance(fr, RoiFrames)
    drawn = [t for t in ref.images if t.peak_dn > 0]
    size = fr.windows.shape[-1]
    mc = tel.camera(cam)
    rows = mc.targets
    images = render_targets(
        mc.camera, tel.target_table.xyz_m[rows], tel.target_table.facing[rows], 0.035
    )
    diam = max(t.diameter_px for t in images)
    assert 20.0 < diam < 100.0
    assert size == max(MIN_ROI_PX, math.ceil(ROI_IMAGE_FACTOR * diam))
    assert fr.windows.shape == (len(drawn), 3, size, size)

    disp = np.tile([0.0, 0.0, 3e-3], (len(tel.target_table), 1))
    later = render_epoch(tel, cameras=[cam], displacement_m=disp, plan=ref.plan, exposures=3, rng=1)
    lf = later.frames[cam]
    np.testing.assert_array_equal(lf.origins, fr.origins)
    for a, b in zip(ref.images, later.images, strict=True):
        if a.peak_dn == 0:
            continue
        moved = np.hypot(*np.subtract(b.centroid_px, a.centroid_px))
        # Dish targets moved by 3 mm; the drift references on the hub stay put.
        assert moved > 1.0 if a.kind == "target" else moved == 0.0
        assert b.roi == a.roi and b.roi is not None and not b.clipped
        u, v = np.round(b.centroid_px).astype(int)
        core = lf.window(u - 2, v - 2, 5, 5).astype(float)
        assert core.mean() > 100.0 + 0.5 * b.peak_dn

    # Written and read back, the plan is the same.
    write_epoch(
        tmp_path,
        telescope_name=tel.name,
        meta={"elevation_deg": 45.0, "reference": True},
        frames=ref.frames,
        camera_meta={
            c: {"exposure_scale_dn_m2": p.exposure_scale_dn_m2} for c, p in ref.plan.items()
        },
    )
    back = plan_from_epoch(read_epoch(tmp_path))
    np.testing.assert_array_equal(back[cam].roi_origins, ref.plan[cam].roi_origins)
    assert back[cam].roi_size_px == size
    assert back[cam].exposure_scale_dn_m2 == ref.plan[cam].exposure_scale_dn_m2


def test_overlapping_rois_hold_the_same_pixels():
    cam = _camera()
    p = [[0.0, 0.0, 10.0], [0.02, 0.01, 10.0]]  # 20 px and 10 px apart
    frames, _, plan = render_camera(
        cam, p, [0.0, 0.0, -1.0], 0.01, noise=SensorNoise(), roi=True, exposures=2, rng=0
    )
    (u0, v0), (u1, v1) = plan.roi_origins
    s = plan.roi_size_px
    assert s == MIN_ROI_PX and abs(u1 - u0) < s and abs(v1 - v0) < s
    a = frames.windows[0][:, max(0, v1 - v0) :, max(0, u1 - u0) :]
    b = frames.windows[1][:, max(0, v0 - v1) :, max(0, u0 - u1) :]
    h, w = min(a.shape[1], b.shape[1]), min(a.shape[2], b.shape[2])
    np.testing.assert_array_equal(a[:, :h, :w], b[:, :h, :w])


def test_same_seed_same_frames_and_bad_displacement_is_an_input_error(small, small_epoch):
    again = render_epoch(small, cameras=["U01C1"], exposures=8, rng=3)
    np.testing.assert_array_equal(again.frames["U01C1"], small_epoch.frames["U01C1"])
    with pytest.raises(InputError, match="displacement_m"):
        render_epoch(small, cameras=["U01C1"], displacement_m=np.zeros((3, 3)))
