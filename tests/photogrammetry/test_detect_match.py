"""Tests of blob detection (dishsurf.photogrammetry.detect) and target matching (.match).

Frames are made here: pixel-integrated 2-D Gaussian targets (exact, from erf) on a
100 DN background, Poisson photon noise and 6 e- read noise at 1 e-/DN, from a
seeded generator, rounded to uint16.
"""

import numpy as np
import pytest
from scipy.special import erf

from dishsurf.camera import Camera, Intrinsics, pose_from_aim
from dishsurf.errors import InputError
from dishsurf.photogrammetry.centroid import TargetFlag
from dishsurf.photogrammetry.detect import Blobs, detect_blobs, detect_in_window
from dishsurf.photogrammetry.frames import ArrayFrames, MissingWindow, RoiFrames
from dishsurf.photogrammetry.match import MatchStatus, match_targets

GAIN, READ_E, BG_DN = 1.0, 6.0, 100.0
SHAPE = (480, 640)


def gauss_frame(centres, sigmas, peaks, shape=SHAPE):
    """Noise-free frame (above background) of pixel-integrated Gaussians."""
    frame = np.zeros(shape)
    for (uc, vc), s, p in zip(centres, sigmas, peaks, strict=True):
        r = int(np.ceil(6 * s)) + 2
        u0, v0 = max(int(uc) - r, 0), max(int(vc) - r, 0)
        u1, v1 = min(int(uc) + r + 1, shape[1]), min(int(vc) + r + 1, shape[0])
        fu = np.diff(erf((np.arange(u0, u1 + 1) - 0.5 - uc) / (np.sqrt(2) * s))) / 2
        fv = np.diff(erf((np.arange(v0, v1 + 1) - 0.5 - vc) / (np.sqrt(2) * s))) / 2
        frame[v0:v1, u0:u1] += p * 2 * np.pi * s**2 * np.outer(fv, fu)
    return frame


def expose(rng, frame, *, sat_dn=4095):
    electrons = rng.poisson((BG_DN + frame) * GAIN) + rng.normal(0.0, READ_E, frame.shape)
    return np.clip(np.rint(electrons / GAIN), 0, sat_dn).astype(np.uint16)


def scattered_targets(rng, n_u=9, n_v=6, step=70.0, margin=40.0):
    """A jittered grid: targets >= 40 px apart, sizes and brightnesses varied."""
    u, v = np.meshgrid(margin + step * np.arange(n_u), margin + step * np.arange(n_v))
    centres = np.column_stack([u.ravel(), v.ravel()]) + rng.uniform(-15, 15, (u.size, 2))
    sigmas = rng.uniform(1.5, 3.0, u.size)
    peaks = rng.uniform(300, 3000, u.size)
    return centres, sigmas, peaks


# --------------------------------------------------------------------------------------
# Detection
# --------------------------------------------------------------------------------------


def test_detect_blobs_finds_every_target_and_nothing_else():
    rng = np.random.default_rng(1)
    centres, sigmas, peaks = scattered_targets(rng)
    image = expose(rng, gauss_frame(centres, sigmas, peaks))
    blobs = detect_blobs(image)
    assert isinstance(blobs, Blobs)
    assert len(blobs) == len(centres)
    m = match_targets(blobs.uv_px, centres, max_distance_px=3.0)
    assert np.all(m.status == MatchStatus.MATCHED)
    err = blobs.uv_px[m.index] - centres
    assert np.sqrt(np.mean(np.sum(err**2, axis=1))) < 0.03
    assert np.all(blobs.refined) and np.all(blobs.flags == 0)
    assert blobs.background_dn == pytest.approx(BG_DN, abs=1.0)
    assert blobs.background_sigma_dn == pytest.approx(np.sqrt(BG_DN + READ_E**2), rel=0.05)
    # Raster order of the blobs' first pixels: top-most first.
    first_row = blobs.uv_px[:, 1] - 0.5 * np.sqrt(blobs.area_px)
    assert np.corrcoef(np.arange(len(blobs)), first_row)[0, 1] > 0.9


@pytest.mark.parametrize("seed", range(5))
def test_no_false_detections_on_noise_at_5_sigma(seed):
    rng = np.random.default_rng(100 + seed)
    image = expose(rng, np.zeros(SHAPE))
    # Hot pixels: single bright pixels are not targets.
    hot = rng.integers(0, SHAPE[0], 20), rng.integers(0, SHAPE[1], 20)
    image[hot] = 3000
    assert len(detect_blobs(image)) == 0
    # And a real target among them is still found.
    image = expose(rng, gauss_frame([[200.3, 150.7]], [2.0], [2000.0]))
    image[hot] = 3000
    blobs = detect_blobs(image)
    assert len(blobs) == 1
    assert np.allclose(blobs.uv_px[0], [200.3, 150.7], atol=0.05)


def test_area_limits_and_saturation():
    rng = np.random.default_rng(2)
    centres = [[100.0, 100.0], [300.2, 200.6], [500.5, 300.3]]
    # A small target, a saturated one, a big diffuse reflection.
    frame = gauss_frame(centres, [2.0, 2.0, 12.0], [1000.0, 9000.0, 600.0])
    image = expose(rng, frame)
    every = detect_blobs(image, saturation_dn=4095)
    assert len(every) == 3
    assert every.flags.tolist()[:2] == [0, TargetFlag.SATURATED]
    assert every.area_px[2] > 500
    capped = detect_blobs(image, max_area_px=500)
    assert np.allclose(capped.uv_px, every.uv_px[:2])
    assert len(detect_blobs(image, min_area_px=every.area_px.max() + 1)) == 0
    # Without a saturation level nothing is flagged saturated.
    assert detect_blobs(image, max_area_px=500).flags[1] == 0


def test_close_neighbours_keep_their_own_centres():
    rng = np.random.default_rng(3)
    # 14 px apart: each refinement window holds the other target too.
    centres = np.array([[200.2, 200.4], [214.1, 200.7]])
    image = expose(rng, gauss_frame(centres, [2.0, 2.0], [1500.0, 3000.0]))
    blobs = detect_blobs(image)
    assert len(blobs) == 2
    m = match_targets(blobs.uv_px, centres, max_distance_px=3.0)
    assert np.all(m.status == MatchStatus.MATCHED)
    assert np.abs(blobs.uv_px[m.index] - centres).max() < 0.05
    assert np.all(blobs.refined)
    # Flagged: the other target is in the window, bright enough to be mistaken.
    assert np.all(blobs.flags[m.index] == TargetFlag.CONTAMINATED)


def test_detect_in_window_gives_sensor_coordinates():
    rng = np.random.default_rng(4)
    u0, v0, w, h = 150, 100, 200, 150
    inside = np.array([[190.3, 140.8], [300.6, 130.1], [250.2, 200.5], [320.9, 220.4]])
    outside = np.array([[100.0, 100.0], [250.0, 60.0], [400.0, 170.0], [250.0, 290.0]])
    centres = np.vstack([inside, outside])
    frame = gauss_frame(centres, np.full(8, 2.0), np.full(8, 1500.0))
    frames = np.stack([expose(rng, frame) for _ in range(2)])
    found = detect_in_window(ArrayFrames("cam", frames), u0, v0, w, h)
    assert len(found) == len(inside)
    m = match_targets(found.uv_px, inside, max_distance_px=3.0)
    assert np.all(m.status == MatchStatus.MATCHED)
    assert np.abs(found.uv_px[m.index] - inside).max() < 0.05
    # A readout ROI source: the same window; one no ROI holds raises MissingWindow.
    roi = RoiFrames(
        "cam", np.array([[u0, v0]]), frames[None, :, v0 : v0 + h, u0 : u0 + w], 640, 480
    )
    by_roi = detect_in_window(roi, u0, v0, w, h)
    assert np.array_equal(by_roi.uv_px, found.uv_px)
    with pytest.raises(MissingWindow):
        detect_in_window(roi, 0, 0, 50, 50)


@pytest.mark.parametrize(
    ("image", "options"),
    [
        (np.zeros((2, 32, 32)), {}),
        (np.full((32, 32), np.nan), {}),
        (np.zeros((0, 0)), {}),
        (np.zeros((32, 32)), {"threshold_sigma": -1}),
        (np.zeros((32, 32)), {"min_area_px": 0}),
        (np.zeros((32, 32)), {"min_area_px": 10, "max_area_px": 5}),
        (np.zeros((32, 32)), {"window_px": 2.5}),
    ],
)
def test_detect_bad_input(image, options):
    with pytest.raises(InputError):
        detect_blobs(image, **options)


# --------------------------------------------------------------------------------------
# Matching
# --------------------------------------------------------------------------------------


def test_match_assigns_ids_through_a_shuffle():
    rng = np.random.default_rng(5)
    truth = scattered_targets(rng)[0]
    order = rng.permutation(len(truth))
    detected = truth[order] + rng.normal(0, 0.05, truth.shape)
    predicted = truth + rng.uniform(-2, 2, truth.shape)
    m = match_targets(detected, predicted, max_distance_px=6.0)
    assert np.all(m.status == MatchStatus.MATCHED)
    assert np.array_equal(order[m.index], np.arange(len(truth)))
    assert np.array_equal(m.target_of_detected()[m.index], np.arange(len(truth)))
    assert np.all(m.distance_px < 3.0)
    assert set(m.reasons()) == {"MATCHED"}


def test_match_refuses_ambiguous_pairs():
    predicted = np.array([[100.0, 100.0], [200.0, 100.0], [204.0, 100.0], [300.0, 100.0]])
    detected = np.array(
        [
            [101.0, 100.5],  # target 0 ...
            [98.0, 97.0],  # ... and a second blob 4 px from it
            [202.0, 100.0],  # one blob between targets 1 and 2
            [330.0, 100.0],  # far from target 3
            [np.nan, np.nan],  # a failed centroid: ignored
        ]
    )
    m = match_targets(detected, predicted, max_distance_px=5.0)
    assert m.index.tolist() == [-1, -1, -1, -1]
    assert m.reasons() == ["AMBIGUOUS", "SHARED", "SHARED", "NO_CANDIDATE"]
    assert np.all(np.isnan(m.distance_px))
    assert m.target_of_detected().tolist() == [-1] * 5
    # A tighter radius resolves what is unambiguous at that scale.
    tight = match_targets(detected, predicted, max_distance_px=1.5)
    assert tight.index.tolist() == [0, -1, -1, -1]
    assert tight.reasons()[0] == "MATCHED"
    assert tight.distance_px[0] == pytest.approx(np.hypot(1.0, 0.5))


def test_match_edge_cases():
    pred = np.array([[10.0, 10.0], [np.nan, 5.0]])
    m = match_targets(np.zeros((0, 2)), pred, max_distance_px=3.0)
    assert m.index.tolist() == [-1, -1]
    assert m.reasons() == ["NO_CANDIDATE", "NO_CANDIDATE"]
    m = match_targets([[10.5, 10.0]], pred, max_distance_px=3.0)
    assert m.index.tolist() == [0, -1]
    assert m.reasons() == ["MATCHED", "NO_CANDIDATE"]
    assert len(match_targets([[1.0, 2.0]], np.zeros((0, 2)), max_distance_px=3.0).index) == 0
    for bad in (
        {"detected_uv": np.zeros((3, 3)), "predicted_uv": pred, "max_distance_px": 1.0},
        {"detected_uv": np.zeros((3, 2)), "predicted_uv": pred, "max_distance_px": 0.0},
        {"detected_uv": np.zeros((3, 2)), "predicted_uv": "x", "max_distance_px": 1.0},
    ):
        with pytest.raises(InputError):
            match_targets(**bad)


def test_reference_epoch_projected_targets_get_their_ids():
    # A camera on the hub looking at a patch of reflector; the targets' designed
    # positions, projected with a slightly wrong aim (the pose is only known to ~0.1
    # deg before calibration), are matched to the blobs of a rendered frame.
    intr = Intrinsics(focal_length_m=8e-3, pixel_size_m=5.86e-6, width_px=640, height_px=480)
    aim = np.array([0.0, 0.0, 6.0])
    camera = Camera(intr, pose_from_aim([0.0, 0.0, 0.0], aim, up=(0, 1, 0)))
    gx, gy = np.meshgrid(np.linspace(-1.1, 1.1, 9), np.linspace(-0.8, 0.8, 7))
    points = np.column_stack([gx.ravel(), gy.ravel(), 6.0 + 0.02 * (gx**2 + gy**2).ravel()])
    truth = camera.project(points)
    rng = np.random.default_rng(6)
    image = expose(rng, gauss_frame(truth, np.full(len(truth), 2.0), np.full(len(truth), 1500.0)))
    blobs = detect_blobs(image)
    assert len(blobs) == len(points)
    aim_off = aim + np.array([0.006, -0.004, 0.0])  # ~0.07 deg
    predicted = Camera(intr, pose_from_aim([0.0, 0.0, 0.0], aim_off, up=(0, 1, 0))).project(points)
    assert 1.0 < np.abs(predicted - truth).max() < 6.0
    m = match_targets(blobs.uv_px, predicted, max_distance_px=10.0)
    assert np.all(m.status == MatchStatus.MATCHED)
    ids = m.target_of_detected()
    assert np.abs(blobs.uv_px - truth[ids]).max() < 0.05
