"""The reference epoch under a pose error the description does not know, and defocus.

Truth: each camera stands turned by 0.1 deg (random axis) and moved by 5 mm (random
direction) from its description (``render_epoch(as_built=...)``); the measurement
knows only the description. Six qtt cameras of the outer band (90 mm lenses, 3.2 um
pixels: 0.1 deg is ~49 px), read out in windows, 2 exposures.
"""

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dishsurf.camera.defocus import blur_diameter_m
from dishsurf.camera.drift import ARCSEC, CameraDrift
from dishsurf.camera.model import Camera, Pose
from dishsurf.errors import InputError
from dishsurf.io.epoch import epoch_in_memory
from dishsurf.photogrammetry import epoch as epoch_module
from dishsurf.photogrammetry.centroid import TargetFlag, measure_targets
from dishsurf.photogrammetry.epoch import target_displacements
from dishsurf.photogrammetry.find import find_targets, found_at_designed
from dishsurf.photogrammetry.frames import RoiFrames
from dishsurf.simulate.frames import SensorNoise, render_camera, render_epoch, render_targets
from dishsurf.telescope import load_telescope

POSE_ERROR_DEG = 0.1
CENTRE_ERROR_M = 0.005


@pytest.fixture(scope="module")
def qtt():
    return load_telescope("qtt")


def _as_built(tel, ids, seed):
    rng = np.random.default_rng(seed)
    out = {}
    for cid in ids:
        cam = tel.camera(cid).camera
        axis = rng.normal(size=3)
        shift = rng.normal(size=3)
        turn = Rotation.from_rotvec(axis / np.linalg.norm(axis) * math.radians(POSE_ERROR_DEG))
        pose = Pose(
            cam.pose.rotation * turn,
            cam.pose.centre_m + CENTRE_ERROR_M * shift / np.linalg.norm(shift),
        )
        out[cid] = Camera(cam.intrinsics, pose, id=cam.id)
    return out


@pytest.fixture(scope="module")
def posed(qtt):
    ids = [mc.id for mc in qtt.cameras_mounted if mc.id[3] == "C"][:6]
    built = _as_built(qtt, ids, seed=5)
    ref = render_epoch(qtt, cameras=ids, exposures=2, as_built=built, roi=True, rng=1)
    # A small motion along the normals of the dish targets, 0.2 mm.
    tt = qtt.target_table
    disp = 2e-4 * tt.normals
    ep = render_epoch(
        qtt, cameras=ids, displacement_m=disp, exposures=2, as_built=built, plan=ref.plan, rng=2
    )
    return ids, ref, ep


def _camera_points(tel, mc):
    tt, rt = tel.target_table, tel.reference_table
    refs = tel.references_seen(mc)
    xyz = np.vstack([tt.xyz_m[mc.targets], rt.xyz_m[refs]])
    names = [tt.ids[i] for i in mc.targets] + [rt.ids[j] for j in refs]
    return xyz, names


def _visible(render, cid):
    return {t.target_id: t for t in render.images if t.camera_id == cid and t.on_sensor}


def test_search_labels_the_targets_under_a_pose_error(qtt, posed):
    ids, ref, _ = posed
    n_visible = n_right = n_wrong = n_flagged = 0
    for cid in ids:
        mc = qtt.camera(cid)
        xyz, names = _camera_points(qtt, mc)
        found = find_targets(ref.frames[cid], mc.camera, xyz, size_px=np.full(len(xyz), 40.0))
        truth = _visible(ref, cid)
        for k, name in enumerate(names):
            if name not in truth:
                continue
            n_visible += 1
            if not found.matched[k]:
                n_flagged += 1
                continue
            miss = np.hypot(*(found.uv_px[k] - np.array(truth[name].centroid_px)))
            if miss < 1.0:  # px: its own image, not a neighbour's (they are > 100 px apart)
                n_right += 1
            else:
                n_wrong += 1
        # The fitted turn is the true one (to the blobs' precision).
        assert np.degrees(np.linalg.norm(found.rotation_rad)) == pytest.approx(
            POSE_ERROR_DEG, abs=0.005
        )
    assert n_visible >= 50
    assert n_wrong == 0  # never a wrong id
    assert n_right >= 0.99 * n_visible
    assert n_right + n_flagged == n_visible


def test_the_designed_windows_lose_the_targets_the_search_finds(qtt, posed):
    ids, ref, _ = posed
    n_visible = n_right = 0
    for cid in ids:
        mc = qtt.camera(cid)
        xyz, names = _camera_points(qtt, mc)
        # The old reference step: centroids in windows at the designed images.
        res = measure_targets(
            ref.frames[cid], mc.camera.project(xyz), window_px=108, saturation_dn=2e4
        )
        truth = _visible(ref, cid)
        for k, name in enumerate(names):
            if name in truth:
                n_visible += 1
                good = (res.flags[k] & ~int(TargetFlag.DROPPED_EXPOSURES)) == 0
                miss = np.hypot(
                    res.u_px[k] - truth[name].centroid_px[0],
                    res.v_px[k] - truth[name].centroid_px[1],
                )
                n_right += bool(good and miss < 1.0)
    assert n_right < 0.5 * n_visible


def test_epoch_readings_after_the_search_are_right(qtt, posed):
    ids, ref, ep = posed
    reference = epoch_in_memory(qtt.name, ref.frames)
    epoch = epoch_in_memory(qtt.name, ep.frames)
    result = _measure_only(qtt, ids, reference, epoch)
    good = [r for r in result.rows if r.ok]
    assert len(good) >= 0.99 * len(result.rows) > 20
    err = np.array([r.dn_m - 2e-4 for r in good])  # m: the true normal motion
    sig = np.array([r.sigma_m for r in good])
    assert np.all(np.abs(err) < 5 * sig + 5e-6)  # m
    for c in result.cameras:
        assert c.pose_error_deg == pytest.approx(POSE_ERROR_DEG, abs=0.005)
        assert c.unmatched == ()
    assert result.timings_s["reference_search_s"] > 0
    # The old path (no search) on the same frames: the readings are lost or wrong.
    old = _measure_only(
        qtt, ids, reference, epoch, pose_uncertainty_deg=0.0, centre_uncertainty_m=0.0
    )
    right = [r for r in old.rows if r.ok and abs(r.dn_m - 2e-4) < 5 * r.sigma_m + 5e-6]
    assert len(right) < 0.5 * len(old.rows)


def _measure_only(tel, ids, reference, epoch, **kw):
    """target_displacements over the given cameras of ``tel`` (the others not rendered)."""
    keep = set(ids)
    failed = {mc.id: "not rendered" for mc in tel.cameras_mounted if mc.id not in keep}
    reference = dataclasses.replace(reference, failed={**reference.failed, **failed})
    epoch = dataclasses.replace(epoch, failed={**epoch.failed, **failed})
    result = target_displacements(tel, reference, epoch, **kw)
    rows = tuple(r for r in result.rows if r.camera in keep)
    cams = tuple(c for c in result.cameras if c.id in keep)
    return dataclasses.replace(result, rows=rows, cameras=cams)


def test_a_target_without_its_blob_is_flagged_not_guessed(qtt, posed):
    ids, ref, _ = posed
    cid = ids[0]
    mc = qtt.camera(cid)
    xyz, names = _camera_points(qtt, mc)
    src = ref.frames[cid]
    truth = _visible(ref, cid)
    gone = names[1]
    u, v = truth[gone].centroid_px
    windows = src.windows.copy()
    # Paint the target out of every readout window holding it.
    for k, (u0, v0) in enumerate(src.origins):
        a_u, a_v = round(u) - u0 - 40, round(v) - v0 - 40
        sl = np.s_[max(a_v, 0) : max(a_v + 81, 0), max(a_u, 0) : max(a_u + 81, 0)]
        windows[k][:, sl[0], sl[1]] = np.median(windows[k])
    blank = RoiFrames(cid, src.origins, windows, src.width_px, src.height_px)
    found = find_targets(blank, mc.camera, xyz, size_px=np.full(len(xyz), 40.0))
    k = names.index(gone)
    assert found.reasons()[k] == "NO_CANDIDATE"
    assert np.all(np.isnan(found.uv_px[k]))
    others = [j for j, n in enumerate(names) if n in truth and n != gone]
    assert found.matched[others].all()


# --------------------------------------------------------------------------------------
# Depth of field.

F_NUMBER, FOCUS_M = 8.0, 40.0


def _thin_lens_px(depth_m, cam):
    f = cam.intrinsics.focal_length_m
    aperture = f / F_NUMBER
    return (
        aperture
        * abs(depth_m - FOCUS_M)
        / depth_m
        * f
        / (FOCUS_M - f)
        / cam.intrinsics.pixel_size_m
    )


def test_rendered_defocus_matches_the_thin_lens(qtt):
    mc = qtt.camera("U01C0")
    cam = mc.camera
    point = cam.pose.centre_m + 4.0 * cam.pose.optical_axis
    im = render_targets(
        cam, point[None], -cam.pose.optical_axis, 1e-5, psf_sigma_px=0.0,
        f_number=F_NUMBER, focus_distance_m=FOCUS_M,
    )[0]  # fmt: skip
    c = im.coverage
    _, u = np.mgrid[0 : c.shape[0], 0 : c.shape[1]]
    mu = (c * u).sum() / c.sum()
    # A uniform disc of diameter D has a second moment D^2 / 16 per axis.
    diameter = 4.0 * math.sqrt((c * (u - mu) ** 2).sum() / c.sum())
    expected = _thin_lens_px(4.0, cam)
    assert expected == pytest.approx(71.3, abs=0.5)
    assert diameter == pytest.approx(expected, rel=0.10)
    assert not im.clipped


def test_centroid_of_a_blurred_reference_is_unbiased(qtt):
    mc = qtt.camera("U01C0")
    cam = mc.camera
    rt = qtt.reference_table
    p = rt.xyz_m[qtt.references_seen(mc)[:1]]
    frames, images, _ = render_camera(
        cam, p, cam.pose.centre_m - p, rt.diameter_m[0], noise=SensorNoise.from_spec(mc.spec),
        roi=True, roi_size_px=200, exposures=24, f_number=F_NUMBER,
        focus_distance_m=FOCUS_M, rng=3,
    )  # fmt: skip
    truth = images[0].centroid_px
    assert images[0].blur_px > 60
    res = [
        measure_targets(
            RoiFrames(cam.id, frames.origins, frames.windows[:, [n]], cam.intrinsics.width_px,
                      cam.intrinsics.height_px),
            truth[None], window_px=176, saturation_dn=2e4, gain_e_per_dn=0.5, read_noise_e=3.0,
        )
        for n in range(frames.windows.shape[1])
    ]  # fmt: skip
    assert all(r.flags[0] == 0 for r in res)
    uv = np.array([r.uv_px[0] for r in res])
    sigma = np.array([[r.sigma_u_px[0], r.sigma_v_px[0]] for r in res])
    bias = uv.mean(axis=0) - truth
    se = sigma.mean(axis=0) / math.sqrt(len(res))
    assert np.all(np.abs(bias) < 3 * se)
    # The reported sigma says the scatter (within the sampling of 24 draws).
    assert np.all(uv.std(axis=0, ddof=1) < 1.6 * sigma.mean(axis=0))


def test_blurred_references_are_found_and_read_the_drift(qtt):
    # Every lens at f/8 focused at 40 m: the references 4 m out blur to ~71 px.
    lens = dataclasses.replace(
        qtt,
        cameras=tuple(
            dataclasses.replace(s, f_number=F_NUMBER, focus_distance_m=FOCUS_M) for s in qtt.cameras
        ),
    )
    ids = [mc.id for mc in lens.cameras_mounted if mc.id[3] == "C"][:2]
    built = _as_built(lens, ids, seed=7)
    drift = {cid: CameraDrift((2 * ARCSEC, -1.5 * ARCSEC, 1 * ARCSEC)) for cid in ids}
    ref = render_epoch(lens, cameras=ids, exposures=4, as_built=built, roi=True, rng=4)
    assert min(t.peak_dn for t in ref.images if t.kind == "reference" and t.on_sensor) > 0
    ep = render_epoch(
        lens, cameras=ids, exposures=4, as_built=built, drift=drift, plan=ref.plan, rng=5
    )
    result = _measure_only(
        lens, ids, epoch_in_memory(lens.name, ref.frames), epoch_in_memory(lens.name, ep.frames)
    )
    assert all(r.ok for r in result.rows)
    for c in result.cameras:
        assert c.unmatched == ()
        assert c.n_references == len(lens.references_seen(lens.camera(c.id))) >= 4
        # The drift read from the blurred references (the pose error is not drift).
        assert np.allclose(c.drift_rot_arcsec, (2.0, -1.5, 1.0), atol=0.5)  # arcsec


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"f_number": 0.0, "focus_distance_m": 40.0}, "f_number"),
        ({"f_number": 8.0, "focus_distance_m": 0.05}, "beyond the focal length"),
    ],
)
def test_bad_lens_settings_are_refused_in_one_line(kwargs, match):
    with pytest.raises(InputError, match=match) as err:
        blur_diameter_m(4.0, focal_length_m=0.09, **kwargs)
    assert "\n" not in str(err.value)


def test_a_negative_pose_uncertainty_is_refused(qtt, posed):
    ids, ref, _ = posed
    mc = qtt.camera(ids[0])
    xyz, _ = _camera_points(qtt, mc)
    with pytest.raises(InputError, match="expected a number >= 0"):
        find_targets(ref.frames[ids[0]], mc.camera, xyz, size_px=30.0, pose_uncertainty_rad=-1.0)


# --------------------------------------------------------------------------------------
# Cameras where described (to a few px of image): no search.

SMALL_POSE_ERROR_DEG = 0.004  # ~2 px of image on the outer band's 90 mm lenses


@pytest.fixture(scope="module")
def near(qtt):
    ids = [mc.id for mc in qtt.cameras_mounted if mc.id[3] == "C"][6:9]
    rng = np.random.default_rng(11)
    built = {}
    for cid in ids:
        cam = qtt.camera(cid).camera
        axis = rng.normal(size=3)
        turn = Rotation.from_rotvec(
            axis / np.linalg.norm(axis) * math.radians(SMALL_POSE_ERROR_DEG)
        )
        built[cid] = Camera(cam.intrinsics, Pose(cam.pose.rotation * turn, cam.pose.centre_m))
    ref = render_epoch(qtt, cameras=ids, exposures=2, as_built=built, roi=True, rng=3)
    return ids, ref, built


def _designed(tel, mc, src):
    xyz, names = _camera_points(tel, mc)
    # 64 px: twice these images and more, inside the 90 px readout windows.
    res = measure_targets(
        src, mc.camera.project(xyz), window_px=64, saturation_dn=2e4, gain_e_per_dn=0.5
    )
    return xyz, names, res


def test_designed_windows_that_hold_every_target_need_no_search(qtt, near):
    ids, ref, _ = near
    n_visible = 0
    for cid in ids:
        mc = qtt.camera(cid)
        xyz, names, res = _designed(qtt, mc, ref.frames[cid])
        found = found_at_designed(mc.camera, xyz, res, size_px=np.full(len(xyz), 40.0))
        assert found is not None
        truth = _visible(ref, cid)
        for k, name in enumerate(names):
            if name in truth:
                n_visible += 1
                assert found.matched[k]
                miss = np.hypot(*(found.uv_px[k] - np.array(truth[name].centroid_px)))
                assert miss < 0.1  # px: its own image, measured
        # The one linear step gives the small turn (deg) the search would have fitted.
        assert np.degrees(np.linalg.norm(found.rotation_rad)) == pytest.approx(
            SMALL_POSE_ERROR_DEG, abs=0.0005
        )
    assert n_visible >= 25


def test_designed_windows_under_a_large_pose_error_send_the_camera_to_the_search(qtt, posed):
    ids, ref, _ = posed
    for cid in ids:
        mc = qtt.camera(cid)
        xyz, _, res = _designed(qtt, mc, ref.frames[cid])
        assert found_at_designed(mc.camera, xyz, res, size_px=np.full(len(xyz), 40.0)) is None


def test_readings_without_the_search_equal_those_after_it(qtt, near, monkeypatch):
    ids, ref, built = near
    tt = qtt.target_table
    ep = render_epoch(
        qtt, cameras=ids, displacement_m=2e-4 * tt.normals, exposures=2, as_built=built,
        plan=ref.plan, rng=4,
    )  # fmt: skip
    reference = epoch_in_memory(qtt.name, ref.frames)
    epoch = epoch_in_memory(qtt.name, ep.frames)
    fast = _measure_only(qtt, ids, reference, epoch)
    assert fast.timings_s["reference_search_s"] < 0.05 * len(ids)  # s: no search ran
    monkeypatch.setattr(epoch_module, "found_at_designed", lambda *a, **k: None)
    searched = _measure_only(qtt, ids, reference, epoch)
    a = {(r.camera, r.id): r for r in fast.rows}
    b = {(r.camera, r.id): r for r in searched.rows}
    assert a.keys() == b.keys() and len(a) >= 15
    for key, r in a.items():
        assert r.flags == b[key].flags
        # The same blobs, each measured in a window at most one pixel apart.
        assert abs(r.dn_m - b[key].dn_m) < 0.2 * r.sigma_m  # m
    for c, d in zip(fast.cameras, searched.cameras, strict=True):
        assert c.pose_error_deg == pytest.approx(d.pose_error_deg, abs=0.0005)  # deg
