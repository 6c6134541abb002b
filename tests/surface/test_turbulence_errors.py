"""Turbulence carried through the solve: its covariance, and honest sigmas with it on."""

import math
from dataclasses import replace

import numpy as np
import pytest

from dishsurf.errors import InputError
from dishsurf.pipeline import measure_epoch, truth_best_fit
from dishsurf.simulate.atmosphere import Air, Weather
from dishsurf.simulate.readings import simulate_targets
from dishsurf.surface.image_solve import Readings
from dishsurf.surface.turbulence_errors import turbulence_design, turbulence_offset_covariance
from dishsurf.telescope import load_telescope


@pytest.fixture(scope="module")
def small():
    return load_telescope("generic-small")


def test_covariance_correlates_one_cameras_lines_by_their_angle(small):
    a, b = (mc.camera for mc in small.cameras_mounted[:2])
    centre = np.asarray(a.pose.centre_m)
    look = small.target_table.xyz_m[small.cameras_mounted[0].targets[0]] - centre
    look /= np.linalg.norm(look)
    side = np.cross(look, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    theta = math.radians(2.0)
    p = centre + 10.0 * np.array([look, math.cos(theta) * look + math.sin(theta) * side])
    xyz = np.vstack([p, small.target_table.xyz_m[:1]])
    cov = turbulence_offset_covariance((a, a, b), xyz, (0.2, math.radians(4.0)))
    want = 0.2**2 * math.exp(-0.5 * 0.5**2)
    assert cov[0, 2] == pytest.approx(want, rel=1e-9)  # px^2, u with u
    assert cov[1, 3] == pytest.approx(want, rel=1e-9)  # v with v
    assert cov[0, 3] == 0.0 and cov[0, 0] == 0.0  # not across axes; diagonal in sigmas
    assert not np.any(cov[:4, 4:])  # another camera's reading: independent


def test_readings_keep_their_turbulence(small):
    cams = tuple(mc.camera for mc in small.cameras_mounted[:1]) * 2
    xyz = small.target_table.xyz_m[small.cameras_mounted[0].targets[:2]]
    r = Readings(cams, xyz, np.zeros((2, 2)), 0.1, turbulence=(0.05, 0.1))
    assert r.select([True, True]).turbulence == (0.05, 0.1)
    assert r.drift_offset_covariance()[0, 2] > 0
    with pytest.raises(InputError, match="turbulence"):
        Readings(cams, xyz, np.zeros((2, 2)), 0.1, turbulence=(0.05, -1.0))


def _lift(xyz):
    # 0.3 mm axial and a 0.2 mm tilt over 3 m: rigid motion the basis holds, so the
    # z below is about the noise model (turbulence, its correlation, drift) alone.
    out = np.zeros_like(xyz)
    out[:, 2] = 0.3e-3 + 0.2e-3 * xyz[:, 0] / 3.0
    return out


def test_turbulent_draws_report_honest_sigmas(small):
    # Jitter 0.3 px per exposure against 0.033 px of centroid noise, correlated over
    # 10 deg between a camera's lines, 8 exposures at rho = 0.61, estimated from the
    # scatter; the solve carries the correlation (dense).
    weather = Weather(turbulence_px=0.3, correlation_angle_rad=math.radians(10.0))
    fit = truth_best_fit(small, _lift)
    z = []
    for seed in range(5):
        targets = simulate_targets(
            small, _lift, rng=seed, exposures=8, air=Air(now=weather, reference=weather)
        )
        assert targets.weather["turbulence_px_now"] == pytest.approx(0.3, rel=0.25)
        m = measure_epoch(
            small,
            None,
            None,
            targets=targets,
            solve_method="dense",
            zernike_order=4,
            motion_prior=None,
        )
        z.append((m.deviation_m - fit.actuator_deviation_m) / m.sigma_m)
    rms = float(np.sqrt(np.mean(np.concatenate(z) ** 2)))
    assert 0.5 < rms < 1.5


def test_refraction_alone_needs_no_scatter_estimate(small):
    # Still air but a gradient: two exposures are enough (there is no jitter to
    # estimate from their scatter), and the readings carry no turbulence.
    weather = Weather(vertical_gradient_k_per_m=0.1)
    targets = simulate_targets(small, _lift, rng=0, exposures=2, air=Air(now=weather))
    assert "turbulence_offset_px" not in targets.weather
    assert len(targets.rows) > 0


def test_design_factor_is_the_dense_covariance(small):
    mcs = small.cameras_mounted[:2]
    cams = tuple(mc.camera for mc in mcs for _ in mc.targets)
    xyz = np.vstack([small.target_table.xyz_m[mc.targets] for mc in mcs])
    turb = (0.2, math.radians(20.0))
    blocks, column, width, var = turbulence_design(cams, xyz, turb)
    k = len(cams)
    full = np.zeros((2 * k, width))
    for i in range(k):
        full[2 * i : 2 * i + 2, column[i] : column[i] + blocks.shape[2]] = blocks[i]
    cov = full @ full.T
    dense = turbulence_offset_covariance(cams, xyz, turb)
    off = ~np.eye(2 * k, dtype=bool)
    assert np.allclose(cov[off], dense[off], atol=1e-12)  # px^2
    assert np.allclose(var, 0.2**2, rtol=1e-6)  # the factor carries the whole jitter


def _bowl(xyz):
    # Rigid lift and tilt plus a 0.1 mm bowl: within the order-4 basis.
    return _lift(xyz) + np.column_stack([0 * xyz[:, :2], 0.1e-3 * (xyz[:, 1] / 3.0) ** 2])


def test_reduced_solve_carries_the_correlation_as_the_dense_one(small):
    # Jitter 0.3 px correlated over 20 deg between a camera's lines (a camera sees
    # its targets over ~60 deg): the correlation moves the dense solve's estimates
    # by ~1.4 sigma and its sigmas by 13-54 %; the reduced solve must follow it.
    weather = Weather(turbulence_px=0.3, correlation_angle_rad=math.radians(20.0))
    targets = simulate_targets(
        small, _bowl, rng=2, exposures=8, air=Air(now=weather, reference=weather)
    )
    kw = dict(targets=targets, zernike_order=4)
    dense = measure_epoch(small, None, None, solve_method="dense", **kw)
    reduced = measure_epoch(small, None, None, solve_method="reduced", **kw)
    assert reduced.solution.method == "reduced"
    diff = np.abs(reduced.deviation_m - dense.deviation_m) / dense.sigma_m
    assert diff.max() < 0.1
    assert np.allclose(reduced.sigma_m, dense.sigma_m, rtol=0.1)
    # The check can fail: without the correlation the dense solve moves well beyond.
    kw["targets"] = replace(targets, weather={})
    alone = measure_epoch(small, None, None, solve_method="dense", **kw)
    assert (np.abs(alone.deviation_m - dense.deviation_m) / dense.sigma_m).max() > 0.5
    assert np.abs(alone.sigma_m / dense.sigma_m - 1).max() > 0.1
