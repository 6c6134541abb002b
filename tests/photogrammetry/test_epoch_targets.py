"""Frames -> target displacements, end to end against rendered truth (seeds/000 s4)."""

import numpy as np
import pytest
from photogrammetry_support import epoch_pair, predicted_sigma_m

from dishsurf.errors import InputError
from dishsurf.photogrammetry.centroid import measure_targets
from dishsurf.photogrammetry.epoch import target_displacements
from dishsurf.simulate.deformation import (
    RigidMotion,
    SumField,
    parse_deformation,
    random_smooth_field,
)
from dishsurf.simulate.frames import render_epoch
from dishsurf.telescope import load_telescope


def _errors(tel, result, truth):
    tt = tel.target_table
    good = [r for r in result.rows if r.ok]
    err = np.array([r.dn_m - truth["normal_m"][tt.index(r.id)] for r in good])
    sig = np.array([r.sigma_m for r in good])
    return err, sig, good


@pytest.fixture(scope="module")
def small():
    return load_telescope("generic-small")


@pytest.fixture(scope="module")
def qtt():
    return load_telescope("qtt")


def _normal_field(tel, rms_mm, corr_m, seed):
    return parse_deformation(
        [f"normal:rms_mm={rms_mm},corr_m={corr_m}"],
        focal_length_m=tel.focal_length_m,
        radius_m=tel.optics.diameter_m / 2,
        rng=np.random.default_rng(seed),
    )


def test_centroids_of_rendered_frames_meet_the_goals(small, capsys):
    # Goal: <= 0.01 px RMS at ~3000 DN peak and a ~10 px target; <= 1/30 px at 500 DN.
    rows = []
    for peak in (3000.0, 500.0):
        render = render_epoch(small, exposures=1, peak_dn=peak, rng=np.random.default_rng(3))
        errs = []
        for mc in small.cameras_mounted:
            truth = [t for t in render.images if t.camera_id == mc.id and t.kind == "target"]
            uv = np.array([t.centroid_px for t in truth])
            from dishsurf.photogrammetry.frames import ArrayFrames

            res = measure_targets(
                ArrayFrames(mc.id, render.frames[mc.id]),
                uv,
                window_px=32,
                saturation_dn=60000,
                gain_e_per_dn=mc.spec.gain_e_per_dn,
                read_noise_e=mc.spec.read_noise_e,
            )
            bright = np.array([t.peak_dn for t in truth]) > 0.8 * peak
            errs.append((np.column_stack([res.u_px, res.v_px]) - uv)[bright & (res.flags == 0)])
        e = np.vstack(errs)
        rows.append((peak, len(e), float(np.sqrt(np.mean(e**2)))))
    with capsys.disabled():
        for peak, n, rms in rows:
            print(
                f"\nrendered centroid error at {peak:.0f} DN peak: {rms:.4f} px per axis, "
                f"{n} images"
            )
    assert rows[0][2] <= 0.01 and rows[0][1] >= 8
    assert rows[1][2] <= 1 / 30


def test_normal_motion_within_the_predicted_error_generic(small, capsys):
    field = _normal_field(small, 0.5, 3.0, 1)
    ref, ep, truth = epoch_pair(small, field, seed=10)
    result = target_displacements(small, ref, ep)
    # Centroiding each exposure and averaging agrees with centroiding their mean.
    slow = target_displacements(small, ref, ep, average_exposures=False)
    d = np.array([a.dn_m - b.dn_m for a, b in zip(result.rows, slow.rows, strict=True)])
    # (within the noise: the two estimators threshold differently)
    assert np.sqrt(np.mean(d**2)) < np.median([r.sigma_m for r in result.rows])
    err, sig, good = _errors(small, result, truth)
    predicted = predicted_sigma_m(small, result)[[r.ok for r in result.rows]]
    rms, rms_pred = np.sqrt(np.mean(err**2)), np.sqrt(np.mean(predicted**2))
    with capsys.disabled():
        print(
            f"\ngeneric-small: {len(err)} readings, error {rms * 1e3:.4f} mm RMS, predicted "
            f"{rms_pred * 1e3:.4f} mm, reported sigma {np.sqrt(np.mean(sig**2)) * 1e3:.4f} mm"
        )
    assert len(good) == len(result.rows) > 50
    assert rms <= 1.25 * rms_pred
    assert 0.7 < np.sqrt(np.mean((err / sig) ** 2)) < 1.4  # the reported sigmas are honest


@pytest.fixture(scope="module")
def qtt_normal(qtt):
    # 8 exposures instead of 25 keep the test quick; the prediction uses the same 8.
    field = _normal_field(qtt, 0.5, 15.0, 2)
    return epoch_pair(qtt, field, seed=20, exposures=8)


def test_qtt_normal_motion_within_0_02_mm(qtt, qtt_normal, capsys):
    ref, ep, truth = qtt_normal
    result = target_displacements(qtt, ref, ep)
    err, _, good = _errors(qtt, result, truth)
    predicted = predicted_sigma_m(qtt, result, exposures=8)[[r.ok for r in result.rows]]
    rms = np.sqrt(np.mean(err**2))
    with capsys.disabled():
        print(
            f"\nqtt, 8 exposures: {len(err)} of {len(result.rows)} readings, error "
            f"{rms * 1e3:.4f} mm RMS, predicted {np.sqrt(np.mean(predicted**2)) * 1e3:.4f} mm"
        )
    assert len(good) == len(result.rows) == 352
    assert rms <= 0.02e-3  # m
    assert rms <= 1.25 * np.sqrt(np.mean(predicted**2))
    assert all(c.ok and not c.reason for c in result.cameras)


def test_qtt_drift_on_and_removed_within_0_03_mm(qtt, capsys):
    field = _normal_field(qtt, 0.5, 15.0, 3)
    ref, ep, truth = epoch_pair(qtt, field, seed=30, exposures=8, drift_arcsec=2.0, drift_ppm=20.0)
    on = target_displacements(qtt, ref, ep)
    off = target_displacements(qtt, ref, ep, drift=False)
    err_on, _, _ = _errors(qtt, on, truth)
    err_off, _, _ = _errors(qtt, off, truth)
    rot_err = [
        np.abs(np.asarray(c.drift_rot_arcsec) - truth["drift"][c.id].rotation_arcsec).max()
        for c in on.cameras
    ]
    with capsys.disabled():
        print(
            f"\nqtt with 2 arcsec / 20 ppm drift: error {np.sqrt(np.mean(err_on**2)) * 1e3:.4f} mm "
            f"RMS removed, {np.sqrt(np.mean(err_off**2)) * 1e3:.3f} mm if left in; worst "
            f"rotation error {max(rot_err):.3f} arcsec"
        )
    assert np.sqrt(np.mean(err_on**2)) <= 0.03e-3
    assert np.sqrt(np.mean(err_off**2)) > 5 * np.sqrt(np.mean(err_on**2))


def test_in_surface_and_rigid_motion_bias_a_single_camera_reading(qtt, capsys):
    # Part 2 removes this; here it is measured. 0.3 mm RMS in-surface motion and a
    # 1 mm axial shift of the dish relative to the hub.
    f = qtt.focal_length_m
    r = qtt.optics.diameter_m / 2
    rng = np.random.default_rng(4)
    cases = {
        "in-surface 0.3 mm RMS": random_smooth_field(
            rng,
            rms_m=0.3e-3,
            correlation_length_m=15,
            radius_m=r,
            focal_length_m=f,
            components="tangential",
        ),
        "axial shift 1 mm": RigidMotion(translation_m=(0.0, 0.0, 1e-3)),
    }
    out = {}
    for name, field in cases.items():
        ref, ep, truth = epoch_pair(qtt, field, seed=40, exposures=4)
        res = target_displacements(qtt, ref, ep)
        tt = qtt.target_table
        err = np.array([x.dn_m - truth["normal_m"][tt.index(x.id)] for x in res.rows])
        flagged = sum("not-normal" in x.flags for x in res.rows)
        out[name] = (np.sqrt(np.mean(err**2)), np.abs(err).max(), flagged, len(res.rows))
    with capsys.disabled():
        for name, (rms, worst, flagged, n) in out.items():
            print(
                f"\n{name}: normal reading off by {rms * 1e3:.3f} mm RMS, {worst * 1e3:.3f} mm "
                f"worst; {flagged} of {n} readings flagged not-normal"
            )
    assert out["axial shift 1 mm"][0] > 0.05e-3  # a bias far above the noise
    assert out["in-surface 0.3 mm RMS"][0] > 0.05e-3
    assert isinstance(SumField(), SumField)


def test_a_failed_camera_is_marked_and_the_epoch_goes_on(small, qtt_normal):
    ref, ep, _ = epoch_pair(small, None, seed=50, exposures=1)
    ep.failed["U03C1"] = "no frame file U03C1.tif"
    del ep.sources["U03C1"]
    result = target_displacements(small, ref, ep)
    cams = {c.id: c for c in result.cameras}
    assert not cams["U03C1"].ok and "no frame file" in cams["U03C1"].reason
    assert all(c.ok for k, c in cams.items() if k != "U03C1")
    assert not any(r.camera == "U03C1" for r in result.rows)


def test_saturated_and_vanished_targets_are_flagged(small):
    ref, ep, truth = epoch_pair(small, None, seed=60, exposures=1)
    mc = small.cameras_mounted[0]
    frames = ep.sources[mc.id].data.copy()
    images = [t for t in truth["epoch"].images if t.camera_id == mc.id and t.kind == "target"]
    u, v = np.round(images[0].centroid_px).astype(int)
    frames[:, v - 3 : v + 4, u - 3 : u + 4] = 65535  # saturated
    u, v = np.round(images[1].centroid_px).astype(int)
    frames[:, v - 12 : v + 13, u - 12 : u + 13] = 100  # vanished (covered)
    from dishsurf.photogrammetry.frames import ArrayFrames

    ep.sources[mc.id] = ArrayFrames(mc.id, frames)
    rows = {r.id: r for r in target_displacements(small, ref, ep).rows if r.camera == mc.id}
    assert "saturated" in rows[images[0].target_id].flags
    assert "missing" in rows[images[1].target_id].flags
    assert sum(r.ok for r in rows.values()) == len(rows) - 2


def test_epochs_that_do_not_belong_together_are_refused(small, qtt):
    ref, ep, _ = epoch_pair(small, None, seed=70, exposures=1)
    with pytest.raises(InputError, match="telescope"):
        target_displacements(qtt, ref, ep)
    ep.meta["cameras"] = ep.meta["cameras"][:-1]
    with pytest.raises(InputError, match="do not belong together"):
        target_displacements(small, ref, ep)
