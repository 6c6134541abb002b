"""Rendered frames in the air: the jitter the renderer draws, and the pipeline's estimate."""

import math

import numpy as np
import pytest

from dishsurf.io.epoch import epoch_in_memory
from dishsurf.photogrammetry.epoch import target_displacements
from dishsurf.photogrammetry.turbulence import ar1_variance_factor, exposure_series
from dishsurf.pipeline import _readings
from dishsurf.simulate.atmosphere import Weather, apparent_shift_m
from dishsurf.simulate.frames import render_epoch
from dishsurf.telescope import load_telescope

JITTER_PX = 0.1  # per exposure, 1-sigma per axis
EXPOSURES = 8


@pytest.fixture(scope="module")
def small():
    return load_telescope("generic-small")


@pytest.fixture(scope="module")
def pair(small):
    w = Weather(turbulence_px=JITTER_PX)
    rng = np.random.default_rng(7)
    ref = render_epoch(small, exposures=EXPOSURES, roi=True, rng=rng, air=w)
    ep = render_epoch(small, exposures=EXPOSURES, plan=ref.plan, rng=rng, air=w)
    meta = {"elevation_deg": small.frame.rigging_elevation_deg}
    return w, ref, ep, [epoch_in_memory(small.name, e.frames, meta=meta) for e in (ref, ep)]


def _scatter(small, epoch):
    """Every camera's per-exposure centroids at the truth's images, and their noise."""
    out = []
    for mc in small.cameras_mounted:
        uv = np.array([t.uv_px for t in epoch.images if t.camera_id == mc.id])
        out.append(exposure_series(epoch.frames[mc.id], uv, window_px=24, saturation_dn=65535.0,
                                   gain_e_per_dn=mc.spec.gain_e_per_dn,
                                   read_noise_e=mc.spec.read_noise_e))  # fmt: skip
    return out


def test_rendered_scatter_is_the_stated_jitter(small, pair):
    # The demeaned sum of squares of the per-exposure centroids against its
    # expectation under the stated level and time correlation (not the estimator's).
    w, ref, _, _ = pair
    from dishsurf.photogrammetry.turbulence import _moments

    series = _scatter(small, ref)
    cols = np.hstack([s for s, _ in series])
    white2 = np.mean([wh**2 for _, wh in series])
    v = np.sum((cols - cols.mean(axis=0)) ** 2) / cols.shape[1]
    level = math.sqrt((v - white2 * (EXPOSURES - 1)) / _moments(EXPOSURES, w.rho)[0])
    assert level == pytest.approx(JITTER_PX, rel=0.2)  # px
    assert white2 < (0.3 * JITTER_PX) ** 2  # the jitter dominates the scatter


def test_pipeline_estimates_the_rendered_jitter(small, pair):
    w, _, _, (reference, epoch) = pair
    targets = target_displacements(
        small, reference, epoch, turbulence_angle_rad=w.correlation_angle_rad
    )
    readings = _readings(small, targets)[0]
    want = JITTER_PX * math.sqrt(2 * ar1_variance_factor(w.rho, EXPOSURES) / EXPOSURES)
    assert readings.turbulence[0] == pytest.approx(want, rel=0.25)  # px, offset's jitter
    assert readings.turbulence[1] == w.correlation_angle_rad
    assert targets.weather["turbulence_px_now"] == pytest.approx(JITTER_PX, rel=0.25)


def test_refraction_draws_the_disc_where_it_is_seen(small):
    # Each image's centroid moves by the apparent shift's projection (the renderer's
    # truth, from the refracted disc); gradients exaggerated for the 3 m sight lines.
    w = Weather(vertical_gradient_k_per_m=20.0, radial_gradient_k_per_m=10.0)
    mc = small.cameras_mounted[0]
    still = render_epoch(small, cameras=[mc.id], exposures=1, rng=0)
    bent = render_epoch(small, cameras=[mc.id], exposures=1, rng=0, air=w, plan=still.plan)
    xyz = small.target_table.xyz_m[mc.targets]
    cam = mc.camera
    want = cam.project(xyz + apparent_shift_m(w, cam.pose.centre_m, xyz)) - cam.project(xyz)
    got = np.array([b.centroid_px for b in bent.images[: len(xyz)]]) - np.array(
        [s.centroid_px for s in still.images[: len(xyz)]]
    )
    assert np.abs(want).max() > 0.01  # px: a visible bend
    assert np.allclose(got, want, atol=2e-3)  # px


def test_still_air_renders_bit_for_bit(small):
    mc = small.cameras_mounted[0]
    a = render_epoch(small, cameras=[mc.id], exposures=2, rng=3)
    b = render_epoch(small, cameras=[mc.id], exposures=2, rng=3, air=None)
    assert np.array_equal(a.frames[mc.id], b.frames[mc.id])


def test_a_scenario_epoch_records_the_sensors_reading(small):
    # The epoch of a rendered scenario pair is drawn in the true air and records
    # what its sensors read (with their sigma), not the truth; its frames are those
    # the bare truth would render.
    from dishsurf.design.accuracy import _render_pair_in
    from dishsurf.simulate.atmosphere import Air
    from dishsurf.simulate.scenarios import random_drift

    class _Still:
        def displacement(self, xyz):
            return np.zeros_like(xyz)

    air = Air(
        now=Weather(vertical_gradient_k_per_m=0.3),
        recorded_now=Weather(vertical_gradient_k_per_m=0.25),
        recorded_reference=Weather(radial_gradient_k_per_m=0.01),
        gradient_sigma_k_per_m=0.05,
    )
    cams = [small.cameras_mounted[0].id]
    drift = random_drift(small, np.random.default_rng(1))
    ref, ep = _render_pair_in(small, _Still(), air, exposures=1, rng=np.random.default_rng(2),
                              drift=drift)  # fmt: skip
    assert ep.weather["vertical_gradient_k_per_m"] == 0.25  # K/m, recorded, not 0.3
    assert ep.weather["gradient_sigma_k_per_m"] == 0.05
    assert ref.weather["radial_gradient_k_per_m"] == 0.01
    bare = render_epoch(small, cameras=cams, plan=ref.plan, exposures=1, rng=0, air=air.now)
    whole = render_epoch(small, cameras=cams, plan=ref.plan, exposures=1, rng=0, air=air)
    assert np.array_equal(bare.frames[cams[0]], whole.frames[cams[0]])
