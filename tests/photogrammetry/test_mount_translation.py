"""A camera mount's translation: fitted from references at two depths, stated otherwise.

Truths: drifted cameras built by :meth:`CameraDrift.apply` (a camera moved and turned,
projected through the full model, distortion included) with centroid noise drawn
here; the fit is the linearised Gauss-Newton on :meth:`CameraDrift.image_offsets`.
"""

from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2

from dishsurf.camera.drift import ARCSEC, CameraDrift
from dishsurf.camera.model import Camera, Intrinsics, pose_from_aim
from dishsurf.photogrammetry.drift import estimate_drift, translation_leak
from dishsurf.photogrammetry.epoch import camera_readings
from dishsurf.pipeline import measure_epoch
from dishsurf.simulate.readings import simulate_targets
from dishsurf.simulate.scenarios import random_drift, random_mount_shift
from dishsurf.telescope import load_telescope

SIGMA_PX = 0.02  # px per axis of an offset (two epochs)


TWO_DEPTHS = (
    Path(__file__).resolve().parents[2] / "docs" / "examples" / "qtt-stereo-two-depths.toml"
)


@pytest.fixture(scope="module")
def stereo():
    """qtt-stereo with references at 1.5 m and 4 m (the study variant)."""
    return load_telescope(TWO_DEPTHS)


@pytest.fixture(scope="module")
def qtt():
    return load_telescope("qtt")


def _refs(tel, camera_id):
    mc = tel.camera(camera_id)
    return mc, tel.reference_table.xyz_m[tel.references_seen(mc)]


def test_jacobian_of_the_translation_matches_central_differences():
    intr = Intrinsics(
        focal_length_m=0.06,
        pixel_size_m=3.2e-6,
        width_px=4096,
        height_px=3000,
        distortion=(-0.08, 0.02, 3e-4, -2e-4, 0.001),
    )
    cam = Camera(intr, pose_from_aim([6.0, 0.0, 8.5], [20.0, 1.0, 2.0], up=(0, 0, 1)))
    rng = np.random.default_rng(3)
    xyz = cam.unproject(
        rng.uniform([200, 200], [3900, 2800], (12, 2)), depth_m=rng.uniform(2, 40, 12)
    )
    p0 = np.r_[np.array([0.8, -1.1, 2.0]) * ARCSEC, 20e-6, 3e-6, -5e-6, 8e-6]
    _, jac = CameraDrift.from_parameters(p0).image_offsets(
        cam, xyz, jacobian=True, translation=True
    )
    assert jac.shape == (12, 2, 7)
    for k in range(4, 7):
        up, down = p0.copy(), p0.copy()
        up[k] += 1e-7
        down[k] -= 1e-7
        numeric = (
            CameraDrift.from_parameters(up).image_offsets(cam, xyz)
            - CameraDrift.from_parameters(down).image_offsets(cam, xyz)
        ) / 2e-7
        assert np.abs(jac[:, :, k] - numeric).max() < 1e-6 * np.abs(numeric).max()


def test_two_depths_recover_rotation_scale_and_translation_within_their_sigma(stereo):
    # The variant's references at 1.5 m and 4 m; 30 noisy draws of one drift with a
    # 20 um shift. The Mahalanobis distance of (fit - truth) in the fit's own (7, 7)
    # covariance follows chi2(7): its mean is 7 and the worst of 30 stays below the
    # 99.9 % point; a sigma that were 1.5 x too small would put the mean near 16.
    mc, refs = _refs(stereo, "U03BL")
    cam = mc.camera
    truth = CameraDrift((0.8 * ARCSEC, -1.1 * ARCSEC, 2.0 * ARCSEC), 15e-6, (12e-6, -14e-6, 8e-6))
    p_true = np.r_[truth.rotation_rad, truth.scale, truth.translation_m]
    clean = truth.apply(cam).project(refs) - cam.project(refs)
    rng = np.random.default_rng(7)
    d2, t_err = [], []
    for _ in range(30):
        du = clean + rng.normal(0.0, SIGMA_PX, clean.shape)
        est = estimate_drift(cam, refs, du, np.full_like(du, SIGMA_PX))
        assert est.ok and est.translation_fitted and est.covariance.shape == (7, 7)
        p = np.r_[est.drift.rotation_rad, est.drift.scale, est.drift.translation_m]
        e = p - p_true
        d2.append(e @ np.linalg.solve(est.covariance, e))
        t_err.append(np.abs(e[4:6]) / np.sqrt(np.diag(est.covariance)[4:6]))
    assert 4.5 < np.mean(d2) < 10.0
    assert max(d2) < chi2.ppf(0.999, 7)
    # Determined, not just allowed: the lateral shift's sigma is a few um.
    assert np.sqrt(np.diag(est.covariance)[4:6]).max() < 5e-6  # m
    assert np.max(t_err) < 4.0


def test_one_depth_leaves_the_translation_undetermined_and_states_its_error(qtt):
    # qtt's references all sit 4 m out: the shift is not fitted, the covariance keeps
    # the (4, 4) of rotations and scale, and each camera states what a shift of the
    # assumed bound can leave. Against a noiseless epoch with exactly that shift (and
    # nothing else moving) no reading exceeds the stated error, and shifts along the
    # camera's x and y axes come within a factor 3 of it.
    shift_m = 10e-6
    for cid in ("U01A0", "U01B1", "U01C0"):
        mc, refs = _refs(qtt, cid)
        cam = mc.camera
        est = estimate_drift(cam, refs, np.zeros((len(refs), 2)), np.full((len(refs), 2), 0.01))
        assert est.ok and not est.translation_fitted and est.covariance.shape == (4, 4)
        xyz = qtt.target_table.xyz_m[mc.targets]
        worst = 0.0
        for axis in np.eye(3)[:2]:
            moved = (
                CameraDrift().with_shift(cam, cam.pose.rotation.apply(axis) * shift_m).apply(cam)
            )
            rows, res, _ = camera_readings(
                qtt,
                mc,
                moved.project(xyz) - cam.project(xyz),
                np.full((len(xyz), 2), 0.01),
                np.zeros(len(xyz), dtype=int),
                reference_offsets_px=moved.project(refs) - cam.project(refs),
                reference_sigma_px=np.full((len(refs), 2), 0.01),
                assumed_shift_m=shift_m,
            )
            assert not res.translation_fitted and res.drift_covariance.shape == (4, 4)
            assert res.assumed_shift_m == shift_m
            dn = np.array([r.dn_m for r in rows])
            assert np.nanmax(np.abs(dn)) <= res.shift_error_m * 1.01
            worst = max(worst, np.nanmax(np.abs(dn)))
        assert worst > res.shift_error_m / 3
        assert worst > 10e-6  # m: a 10 um shift reads as tens of um


def test_translation_leak_vanishes_where_the_references_are_the_targets():
    # References at the targets' own depth: a shift reads as a turn there (to the
    # field's second order), and next to nothing is left at the targets; references a
    # third as far leave f t (1/Z_ref - 1/Z) / pixel, 2000 px per m here.
    intr = Intrinsics(focal_length_m=0.05, pixel_size_m=5e-6, width_px=1000, height_px=800)
    cam = Camera(intr, pose_from_aim([0, 0, 0], [0, 0, 10], up=(0, -1, 0)))
    uv = np.array([[100, 100], [900, 100], [100, 700], [900, 700], [500, 400]], dtype=float)
    at_ten = cam.unproject(uv, depth_m=np.full(5, 10.0))
    targets = cam.unproject(uv[:3] + 50, depth_m=np.full(3, 10.0))
    sig = np.full((5, 2), 0.01)
    near = np.abs(translation_leak(cam, at_ten / 3, sig, targets))
    assert near[:, :, :2].max() == pytest.approx(2000.0, rel=0.01)  # px/m
    assert np.abs(translation_leak(cam, at_ten, sig, targets)).max() < 1e-3 * 2000.0


def _actuator_error(tel, fit_translation, shift_m, seed):
    rng = np.random.default_rng(seed)
    drift = random_drift(tel, rng)
    shifts = random_mount_shift(tel, rng, shift_m)
    targets = simulate_targets(
        tel,
        None,
        rng=rng,
        drift=drift,
        exposures=4,
        mount_translation_m=shifts,
        fit_translation=fit_translation,
    )
    m = measure_epoch(tel, None, None, targets=targets, zernike_order=0)
    return float(np.sqrt(np.mean(m.deviation_m**2))), targets


BOUND_M = 0.03e-3  # the actuator goal, RMS


def test_a_reduced_draw_with_a_10_um_shift_holds_the_goal_only_with_the_term(stereo):
    # Reduced draw: the two-depth variant, no dish motion (the truth at every actuator is zero),
    # drifted cameras, every mount shifted 10 um in a random direction, four
    # exposures, the solve without its Zernike modes (measured: 15 um RMS with the
    # term, 80 um without). With the translation fitted the error stays within
    # 0.03 mm; with rotations and scale alone the shift reads as surface.
    with_term, t = _actuator_error(stereo, True, 10e-6, seed=4)
    without, _ = _actuator_error(stereo, False, 10e-6, seed=4)
    assert all(c.translation_fitted for c in t.cameras)
    assert with_term < BOUND_M < without


def test_one_distance_per_reference_or_the_description_is_refused(tmp_path):
    from dishsurf.errors import InputError
    from dishsurf.telescope import _preset_path

    text = (
        _preset_path("generic-small")
        .read_text()
        .replace('name = "generic-small"', 'name = "two-depths"')
    )
    good = text.replace(
        "reference_distance_m = 1.0", "reference_distances_m = [1.0, 1.0, 0.5, 0.5]"
    )
    (tmp_path / "good.toml").write_text(good)
    tel = load_telescope(tmp_path / "good.toml")
    mc = tel.cameras_mounted[0]
    own = [i for i, r in enumerate(tel.reference_table.ids) if r.startswith(mc.id)]
    rng = np.linalg.norm(tel.reference_table.xyz_m[own] - mc.camera.pose.centre_m, axis=1)
    np.testing.assert_allclose(rng, [1.0, 1.0, 0.5, 0.5], atol=1e-9)  # m
    (tmp_path / "bad.toml").write_text(
        text.replace("reference_distance_m = 1.0", "reference_distances_m = [1.0, 0.5]")
    )
    with pytest.raises(InputError, match="reference_distances_m gives 2 distances for 4"):
        load_telescope(tmp_path / "bad.toml")
