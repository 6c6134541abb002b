"""Each camera's drift-estimate error, shared by its readings, in the solve's sigmas.

Readings of the qtt preset (no rendering): a truth inside the basis (rigid motion and
Zernike terms the modes hold) so that what the sigma must account for is the noise
and the cameras' drift errors. Each draw turns every camera by an error drawn from
its drift covariance, through the full camera model
(:meth:`~dishsurf.camera.drift.CameraDrift.image_offsets`, not the solve's linear
term), and adds 0.01 px of noise.
"""

import numpy as np
import pytest
from surface_support import image_offsets, qtt_readings

from dishsurf.camera.drift import ARCSEC, CameraDrift
from dishsurf.errors import InputError
from dishsurf.simulate.deformation import (
    NormalField,
    RigidMotion,
    SumField,
    ZernikePattern,
    normal_component,
)
from dishsurf.surface.drift_errors import drift_factors
from dishsurf.surface.image_solve import Readings, solve_image_space
from dishsurf.surface.modes import (
    combine,
    focal_mode,
    remove_modes,
    rigid_modes,
    zernike_normal_modes,
)
from dishsurf.surface.random_motion import MotionPrior
from dishsurf.telescope import load_telescope

MM = 1e-3
SIGMA_PX = 0.01
# 0.3 arcsec about each axis and 1 ppm of scale: what a camera's four reference
# targets leave of its drift.
DRIFT_COV = np.diag([0.3 * ARCSEC, 0.3 * ARCSEC, 0.3 * ARCSEC, 1e-6]) ** 2


def _rms(v):
    return float(np.sqrt(np.mean(np.square(v))))


def test_drift_errors_are_in_the_sigma():
    tel = load_telescope("qtt")
    f = tel.focal_length_m
    cams, xyz, target = qtt_readings(tel)
    act = tel.layout.actuators.xyz(f)
    par = combine(rigid_modes(focal_length_m=f), focal_mode(f))
    basis = combine(par, zernike_normal_modes(55.0, 4, focal_length_m=f))
    truth = SumField(
        (
            RigidMotion((0.0, 0.3 * MM, 1.0 * MM), (1e-5, 0.0, 0.0)),
            NormalField(0.1 * MM, ZernikePattern(3, 1, 55.0), focal_length_m=f),
            NormalField(0.08 * MM, ZernikePattern(4, -2, 55.0), focal_length_m=f),
        )
    )
    clean = image_offsets(cams, xyz, truth)
    true_n = remove_modes(normal_component(truth, act, f), act, par)
    ids = sorted({c.id for c in cams})
    drift = dict.fromkeys(ids, DRIFT_COV)
    # A prior far below the noise: the reduced path, with nothing else to account for.
    prior = MotionPrior(1e-4 * MM, 12.0, 1e-4 * MM, 15.0)
    root = np.linalg.cholesky(DRIFT_COV)
    rng = np.random.default_rng(17)
    z = {"with": [], "without": []}
    for _ in range(16):
        turned = {cid: root @ rng.normal(size=4) for cid in ids}
        off = clean + rng.normal(0.0, SIGMA_PX, clean.shape)
        for cam in set(cams):
            rows = np.array([c is cam for c in cams])
            d = turned[cam.id]
            off[rows] += CameraDrift(tuple(d[:3]), float(d[3])).image_offsets(cam, xyz[rows])
        for key, cov in (("with", drift), ("without", None)):
            readings = Readings(cams, xyz, off, SIGMA_PX, target, cov)
            sol = solve_image_space(readings, basis, motion_prior=prior, method="reduced")
            err = remove_modes(sol.normal(act), act, par) - true_n
            z[key].append(err / sol.normal_sigma(act, remove=par))
    ratio = {k: _rms(np.concatenate(v)) for k, v in z.items()}
    print(f"\nRMS(error / sigma) at the actuators over 16 draws: {ratio}")
    assert 0.8 <= ratio["with"] <= 1.25
    assert ratio["without"] > 2.0


def test_dense_and_reduced_carry_the_same_drift_term():
    tel = load_telescope("qtt")
    f = tel.focal_length_m
    cams, xyz, target = qtt_readings(tel)
    act = tel.layout.actuators.xyz(f)
    basis = combine(rigid_modes(focal_length_m=f), focal_mode(f))
    rng = np.random.default_rng(2)
    off = rng.normal(0.0, SIGMA_PX, (len(cams), 2))
    drift = {c.id: DRIFT_COV for c in cams}
    drift[cams[0].id] = np.full((4, 4), np.nan)  # not determined: no term
    readings = Readings(cams, xyz, off, SIGMA_PX, target, drift)
    prior = MotionPrior(0.05 * MM, 12.0, 0.1 * MM, 15.0)
    sig = {
        m: solve_image_space(readings, basis, motion_prior=prior, method=m).normal_sigma(act)
        for m in ("dense", "reduced")
    }
    np.testing.assert_allclose(sig["reduced"], sig["dense"], rtol=1e-3)
    plain = solve_image_space(
        Readings(cams, xyz, off, SIGMA_PX, target), basis, motion_prior=prior, method="dense"
    ).normal_sigma(act)
    assert np.all(sig["dense"] >= plain * (1 - 1e-9)) and np.mean(sig["dense"] / plain) > 1.05
    # The override argument wins over the readings' own.
    none = solve_image_space(
        readings, basis, motion_prior=prior, method="dense", drift_covariance={}
    ).normal_sigma(act)
    np.testing.assert_allclose(none, plain, rtol=1e-9)


def test_drift_covariance_checks():
    cams = qtt_readings(load_telescope("qtt"))[0][:2]
    with pytest.raises(InputError, match=r"must be \(4, 4\)"):
        drift_factors(cams, {cams[0].id: np.eye(3)})
    with pytest.raises(InputError, match="positive semi-definite"):
        drift_factors(cams, {cams[0].id: -np.eye(4)})
    with pytest.raises(InputError, match="map camera ids"):
        drift_factors(cams, [np.eye(4)])
    assert drift_factors(cams, {cams[0].id: np.full((4, 4), np.nan)}) == {}
    rank3 = np.diag([1.0, 1.0, 1.0, 0.0])
    assert drift_factors(cams, {cams[0].id: rank3})[cams[0].id].shape == (4, 3)


def test_dense_and_reduced_carry_a_translation_term_alike():
    # Cameras with a (7, 7) drift covariance (translation fitted) beside cameras with
    # a (4, 4) one: both solve paths give the same sigmas, and the translation's
    # error widens them.
    tel = load_telescope("qtt")
    f = tel.focal_length_m
    cams, xyz, target = qtt_readings(tel)
    keep = slice(None, None, 3)  # a third of the readings keeps it quick
    cams, xyz, target = tuple(cams[keep]), xyz[keep], np.asarray(target)[keep]
    act = tel.layout.actuators.xyz(f)
    basis = combine(rigid_modes(focal_length_m=f), focal_mode(f))
    off = np.random.default_rng(2).normal(0.0, SIGMA_PX, (len(cams), 2))
    seven = np.zeros((7, 7))
    seven[:4, :4] = DRIFT_COV
    seven[4:, 4:] = np.diag([20e-6, 20e-6, 50e-6]) ** 2  # m
    ids = sorted({c.id for c in cams})
    drift = {cid: (seven if k % 2 else DRIFT_COV) for k, cid in enumerate(ids)}
    prior = MotionPrior(0.05 * MM, 12.0, 0.1 * MM, 15.0)
    sig = {
        m: solve_image_space(
            Readings(cams, xyz, off, SIGMA_PX, target, drift), basis, motion_prior=prior, method=m
        ).normal_sigma(act)
        for m in ("dense", "reduced")
    }
    np.testing.assert_allclose(sig["reduced"], sig["dense"], rtol=1e-3)
    four = solve_image_space(
        Readings(cams, xyz, off, SIGMA_PX, target, dict.fromkeys(ids, DRIFT_COV)),
        basis,
        motion_prior=prior,
        method="dense",
    ).normal_sigma(act)
    assert np.all(sig["dense"] >= four * (1 - 1e-9)) and np.mean(sig["dense"] / four) > 1.002
