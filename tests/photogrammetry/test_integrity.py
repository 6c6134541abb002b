"""Glints and occlusions: injected into renders, counted against the renderer's truth, flagged.

The truth of every injection is the renderer's (:mod:`dishsurf.simulate.artefacts`:
noiseless images with and without the artefact); the flags come from comparing each
epoch's flux and shape with the reference's (:mod:`dishsurf.photogrammetry.integrity`),
which never sees that truth.
"""

import numpy as np
import pytest

from dishsurf.camera.model import Camera, Intrinsics, pose_from_aim
from dishsurf.design.glints import run_glint_study
from dishsurf.errors import InputError
from dishsurf.photogrammetry import epoch as epoch_module
from dishsurf.photogrammetry.centroid import TargetFlag, measure_windows
from dishsurf.photogrammetry.frames import ArrayFrames
from dishsurf.photogrammetry.integrity import compare_to_reference
from dishsurf.simulate.artefacts import (
    edge_transmission,
    glint_spot,
    inject,
    occluder_transmission,
)
from dishsurf.simulate.frames import render_epoch, render_targets
from dishsurf.telescope import load_telescope


@pytest.fixture(scope="module")
def study():
    # 1000 glints (500 spots, 500 streaks), 1000 occlusions (500 shadow edges, 500
    # passing objects), 1000 clean trials: ~3 s.
    return run_glint_study(per_kind=500, clean=1000, seed=3)


def _summary(study):
    return "; ".join(f"{k}: {v}" for k, v in study.counts.items())


def test_glints_that_move_a_reading_are_caught(study):
    g = study.glint
    assert g.n >= 1000
    # Most glints move their reading beyond 3 sigma (the truth): a real test, not an
    # easy one.
    assert g.true_shift_over_3_sigma > 0.4 * g.n, _summary(study)
    # Limit 1 %; with the trefoil in the chi-square 0.6 % here (0.55-0.9 % over the
    # study's 3 seeds x 2000, against 0.65-1.0 % without it), held at 0.8 %.
    assert g.harmful <= 0.008 * g.n, (
        f"glints: {g.harmful} of {g.n} readings unflagged and > 3 sigma off their truth "
        f"({g.flagged} flagged, {g.by_integrity} by the integrity check); {_summary(study)}"
    )


def test_occlusions_that_move_a_reading_are_caught(study):
    o = study.occlusion
    assert o.n >= 1000
    assert o.true_shift_over_3_sigma > 0.4 * o.n, _summary(study)
    assert o.harmful <= 0.01 * o.n, (
        f"occlusions: {o.harmful} of {o.n} readings unflagged and > 3 sigma off their truth "
        f"({o.flagged} flagged, {o.by_integrity} by the integrity check); {_summary(study)}"
    )


def test_clean_readings_are_rarely_flagged(study):
    c = study.counts["clean"]
    assert c.n >= 1000
    assert c.flagged <= 0.01 * c.n, (
        f"clean: {c.flagged} of {c.n} readings flagged ({c.by_integrity} by the integrity "
        f"check); {_summary(study)}"
    )


def test_propagated_noise_of_the_statistics_matches_their_scatter_on_clean_renders(study):
    rms = study.clean_rms
    for key in ("flux", "trace", "shear", "trefoil", "peak"):
        assert 0.8 < rms[key] < 1.2, rms
    assert 5.0 < rms["chi2_mean"] < 7.0, rms  # 6 for unit Gaussians


@pytest.mark.parametrize("radius_px", [5.0, 5.5, 6.0])
def test_the_trefoil_sees_light_added_at_the_rim_beyond_the_shift_it_causes(radius_px):
    # Light at the rim is half a shift of the disc, which no shape statistic sees, plus
    # a trefoil: in noise units the trefoil moves more than the centroid (noiseless
    # frames, sigmas propagated from their photon and read noise).
    v, u = np.mgrid[0:36, 0:36]
    sub = (np.arange(8) + 0.5) / 8 - 0.5
    centre = np.array([17.3, 17.6])
    du = u[..., None, None] + sub[None, None, None, :] - centre[0]
    dv = v[..., None, None] + sub[None, None, :, None] - centre[1]
    disc = ((du**2 + dv**2) <= 25.0).mean(axis=(2, 3))  # 10 px disc
    at = centre + radius_px * np.array([np.cos(0.7), np.sin(0.7)])
    spot = glint_spot((36, 36), at, peak=0.25, sigma_px=0.7)
    opts = {"saturation_dn": 65535, "gain_e_per_dn": 1.0, "read_noise_e": 5.0}
    ref = measure_windows((100 + 3000 * disc)[None, None], **opts)
    ep = measure_windows((100 + 3000 * (disc + spot))[None, None], **opts)
    shift_z = np.hypot(*(ep.uv_px - ref.uv_px)[0]) / np.hypot(ref.sigma_u_px, ep.sigma_u_px)[0]
    assert shift_z > 3.0  # a shift that harms
    check = compare_to_reference(ref, ep)
    assert check.trefoil_z[0] > 1.1 * shift_z
    assert check.flags[0] == TargetFlag.GLINT


# ------------------------------------------------------------------------ the injections


def _camera():
    intr = Intrinsics(focal_length_m=0.05, pixel_size_m=5e-6, width_px=400, height_px=300)
    return Camera(intr, pose_from_aim([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], up=(0, -1, 0)), id="T")


@pytest.fixture(scope="module")
def disc():
    # 10 px disc face-on at the sensor centre.
    return render_targets(_camera(), [[0.0, 0.0, 10.0]], [0.0, 0.0, -1.0], 0.01)[0]


def test_a_spot_holds_its_stated_light_and_edges_let_through_half_on_the_line():
    spot = glint_spot((21, 21), (10.3, 9.6), peak=2.0, sigma_px=0.7)
    assert spot.sum() == pytest.approx(2 * np.pi * 0.7**2 * 2.0, rel=1e-6)
    _, u = np.mgrid[0:21, 0:21]
    # (pixel integration biases the centre by ~2e-5 px at sigma 0.7 px)
    assert (spot * u).sum() / spot.sum() == pytest.approx(10.3, abs=1e-4)  # px
    edge = edge_transmission((21, 21), (10.0, 10.0), (1.0, 0.0))
    assert edge[:, 10] == pytest.approx(0.5) and edge[:, 0].min() > 0.999
    assert edge[:, 20].max() < 1e-3
    obj = occluder_transmission((21, 21), (10.0, 10.0), 4.0)
    assert obj[10, 10] < 1e-6 and obj[10, 14] == pytest.approx(0.5)


def test_a_shadow_moves_the_centroid_away_from_itself_by_its_lost_light(disc):
    rng = np.random.default_rng(4)
    for _ in range(20):
        dirty, truth = inject(disc, "shadow-edge", rng=rng)
        assert 0.0 <= truth.flux_ratio <= 1.0
        lost = disc.coverage.sum() * (1 - truth.flux_ratio)
        assert dirty.coverage.sum() == pytest.approx(disc.coverage.sum() - lost)
        if truth.flux_ratio > 0.05:
            # The centroid of what is left: clean centroid minus the lost light's pull.
            removed = (
                np.pad(disc.coverage, (dirty.coverage.shape[0] - disc.coverage.shape[0]) // 2)
                - dirty.coverage
            )
            v, u = np.mgrid[0 : removed.shape[0], 0 : removed.shape[1]]
            at = np.array([(removed * u).sum(), (removed * v).sum()]) / removed.sum()
            at += [dirty.u0, dirty.v0]
            toward = at - disc.centroid_px
            assert np.dot(truth.shift_px, toward) < 0  # away from the shadow


def test_an_object_over_the_whole_disc_leaves_no_centroid(disc):
    rng = np.random.default_rng(0)
    seen_full = False
    for _ in range(200):
        dirty, truth = inject(disc, "occluder", rng=rng)
        if truth.flux_ratio < 1e-6:
            seen_full = True
            assert np.isnan(truth.shift_px).all()
            cov = dirty.coverage / disc.coverage.max()
            win = rng.poisson(100 + 3000 * cov).astype(np.uint16)[None, None]
            res = measure_windows(win, saturation_dn=65535, gain_e_per_dn=1.0)
            assert res.flags[0] & TargetFlag.MISSING
    assert seen_full


def test_bad_kinds_and_undrawn_images_are_refused(disc):
    rng = np.random.default_rng(0)
    with pytest.raises(InputError, match="kind"):
        inject(disc, "rain", rng=rng)
    behind = render_targets(_camera(), [[0.0, 0.0, -10.0]], [0.0, 0.0, 1.0], 0.01)[0]
    with pytest.raises(InputError, match="drawn"):
        inject(behind, "glint-spot", rng=rng)


# ----------------------------------------------------------------------------- the check


def _windows(rng, n, brightness):
    v, u = np.mgrid[0:32, 0:32]
    disc = np.clip(5.5 - np.hypot(u - 15.6, v - 16.2), 0.0, 1.0)
    return rng.poisson(100 + brightness[:, None, None] * disc, size=(n, 32, 32)).astype(np.uint16)[
        :, None
    ]


def test_a_brighter_flash_on_every_target_is_no_glint():
    rng = np.random.default_rng(2)
    opts = {"saturation_dn": 65535, "gain_e_per_dn": 1.0, "read_noise_e": 0.0}
    b = np.full(20, 2500.0)
    ref = measure_windows(_windows(rng, 20, b), **opts)
    ep = measure_windows(_windows(rng, 20, 1.05 * b), **opts)
    check = compare_to_reference(ref, ep)
    assert check.flux_scale == pytest.approx(1.05, abs=0.005)
    assert not check.flags.any()
    # Told the flash was the same, all are too bright.
    assert (compare_to_reference(ref, ep, flux_scale=1.0).flags == TargetFlag.GLINT).all()


def test_bad_input_to_the_check_is_refused():
    rng = np.random.default_rng(2)
    opts = {"saturation_dn": 65535}
    ref = measure_windows(_windows(rng, 3, np.full(3, 2000.0)), **opts)
    ep = measure_windows(_windows(rng, 2, np.full(2, 2000.0)), **opts)
    with pytest.raises(InputError, match="same targets"):
        compare_to_reference(ref, ep)
    with pytest.raises(InputError, match="CentroidResult"):
        compare_to_reference(ref, "ep")
    with pytest.raises(InputError, match="chi2_limit"):
        compare_to_reference(ref, ref, chi2_limit=0)
    with pytest.raises(InputError, match="flux_floor"):
        compare_to_reference(ref, ref, flux_floor=2.0)


def test_old_flags_keep_their_values():
    old = ["OK", "MISSING", "SATURATED", "EDGE", "FAINT", "CONTAMINATED", "DROPPED_EXPOSURES"]
    assert [int(TargetFlag[n]) for n in old] == [0, 1, 2, 4, 8, 16, 32]
    assert int(TargetFlag.OCCLUDED) == 128 and int(TargetFlag.GLINT) == 256


def test_a_glint_in_an_epoch_flags_that_reading_and_not_the_others():
    # One camera of generic-small, rendered twice (independent noise); a bright spot
    # put on the rim of one target's image in the epoch: its row is flagged glint.
    tel = load_telescope("generic-small")
    mc = tel.camera("U01C1")
    ref = render_epoch(tel, cameras=[mc.id], exposures=2, rng=1)
    ep = render_epoch(tel, cameras=[mc.id], exposures=2, rng=2)
    frames = ep.frames[mc.id].astype(float)
    truth = [t for t in ep.images if t.kind == "target" and t.on_sensor and not t.clipped]
    hit = max(truth, key=lambda t: t.peak_dn)
    radius = (
        0.5
        * 0.04
        * mc.camera.intrinsics.focal_length_m
        / (mc.camera.intrinsics.pixel_size_m * hit.range_m)
    )
    c = np.array(hit.centroid_px)
    u0, v0 = (np.floor(c) - 15).astype(int)
    spot = glint_spot((31, 31), c - [u0, v0] + [radius, 0.0], peak=0.5 * hit.peak_dn)
    frames[:, v0 : v0 + 31, u0 : u0 + 31] += spot
    rows, _, _ = epoch_module._measure_camera(
        tel, mc, ArrayFrames(mc.id, ref.frames[mc.id]),
        ArrayFrames(mc.id, np.round(frames).astype(np.uint16)),
        method="exact", paper_compatible=False, drift=True, average=True, options={},
        clock=epoch_module._no_clock,
    )  # fmt: skip
    by_id = {r.id: r for r in rows}
    assert "glint" in by_id[hit.target_id].flags, by_id[hit.target_id]
    others = [r for r in rows if r.id != hit.target_id]
    assert sum("glint" in r.flags or "occluded" in r.flags for r in others) <= 1
