"""The structure file's shape uncertainty beyond the modes' span, as a prior of the solve.

Readings are the qtt preset's (camera, target) pairs with synthetic offsets (no
rendering). The truth of the honesty test is shape errors of the gravity cases at 20 deg,
drawn by the simulator's own generator (random Fourier features,
:func:`~dishsurf.simulate.deformation.random_smooth_field`) with the statistics the file
states (30 % of each case's 3-D RMS over 13.75 m), with normal and in-surface motion
of the motion prior's statistics and noise: the prior knows the statistics, never the draw.
"""

import math

import numpy as np
import pytest
from surface_support import image_offsets, qtt_readings

from dishsurf.errors import InputError
from dishsurf.pipeline import measurement_basis
from dishsurf.simulate.deformation import random_smooth_field
from dishsurf.structure.fields import SumField, normal_component
from dishsurf.structure.model import gravity_factor
from dishsurf.surface.image_solve import (
    Readings,
    design_matrix,
    reading_jacobians,
    solve_image_space,
)
from dishsurf.surface.modes import combine, focal_mode, remove_modes, rigid_modes
from dishsurf.surface.random_motion import MotionPrior, ReadingGains
from dishsurf.surface.structure_prior import case_sigmas, structure_prior
from dishsurf.telescope import load_telescope

SIGMA_PX = 0.01
EL, EL0 = 20.0, 45.0


def _rms(v):
    return float(np.sqrt(np.mean(np.square(v))))


@pytest.fixture(scope="module")
def qtt():
    tel = load_telescope("qtt")
    f = tel.focal_length_m
    cams, xyz, target = qtt_readings(tel)
    basis = measurement_basis(tel)
    jac = reading_jacobians(cams, xyz)
    gains = ReadingGains.from_jacobians(jac, xyz, f, target)
    return {
        "tel": tel,
        "cams": cams,
        "xyz": xyz,
        "target": target,
        "basis": basis,
        "design": design_matrix(cams, xyz, basis),
        "gains": gains,
        "sigma": np.full(2 * len(xyz), SIGMA_PX),
        # Every fourth actuator (512): the statistics need no more, the test's time does.
        "act": tel.layout.actuators.xyz(f)[::4],
        "paraboloid": combine(rigid_modes(focal_length_m=f), focal_mode(f)),
    }


def _prior(q, **kw):
    model = q["tel"].structure_model
    return structure_prior(
        model,
        q["basis"],
        q["design"],
        q["gains"],
        q["sigma"],
        {"elevation_deg": EL},
        {"elevation_deg": EL0},
        **kw,
    )


def test_case_sigmas_are_the_files_statement(qtt):
    model = qtt["tel"].structure_model
    got = {c["name"]: c for c in case_sigmas(model, {"elevation_deg": EL})}
    # No wind stated: the wind cases have no shape error at this epoch.
    assert set(got) == {"gravity_A", "gravity_B"}
    for name, c in got.items():
        case = model.case(name)
        d = np.asarray(case.displacement_m)
        rms = math.sqrt(np.mean(np.sum(d**2, axis=1)))
        k = gravity_factor(case.law, EL, model.rigging_elevation_deg)
        assert c["rms_m"] == pytest.approx(case.uncertainty * abs(k) * rms, rel=1e-12)
        assert c["length_m"] == case.uncertainty_length_m
    # At the rigging elevation the gravity cases add nothing, nor their errors.
    assert case_sigmas(model, {"elevation_deg": EL0}) == []
    with pytest.raises(InputError, match="unknown key"):
        case_sigmas(model, {"elevation": EL})


def test_projection_removes_the_span_of_the_modes(qtt):
    sp = _prior(qtt)
    a, w, g_n = qtt["design"], 1.0 / qtt["sigma"], qtt["gains"].normal
    xy = qtt["gains"].xy_m

    def offsets(features):
        return np.repeat(features, 2, axis=0) * g_n[:, None]

    z, z_raw = sp.offsets(qtt["gains"]), offsets(sp.raw_features(xy))
    # A shape error inside the span (any combination of the modes' offsets): the prior
    # gives it no variance, ~1e-9 of what the whole shape error's statement gives it.
    c = np.random.default_rng(0).standard_normal((a.shape[1], 20))
    inside = a * w[:, None] @ (c / np.linalg.norm(a @ c, axis=0))
    ratio = np.linalg.norm(z.T @ (w[:, None] * inside), axis=0) / np.linalg.norm(
        z_raw.T @ (w[:, None] * inside), axis=0
    )
    assert ratio.max() < 1e-6, ratio.max()
    # What is left beyond the modes at the actuators: about half the file's RMS (most of
    # the variance lies in the span).
    act = qtt["act"][:, :2]
    left = _rms(np.linalg.norm(sp.features(act), axis=1)) / sp.rms_m
    assert 0.3 < left < 0.7, left


def _truth(tel, rng):
    """Shape errors of the file's stated statistics at EL, and normal and in-surface
    motion of the default motion prior's (0.05 mm over 12 m, 0.1 mm over 15 m).

    The load cases themselves are left out: they are free modes of the solve, fitted
    whatever their amplitude. The gravity cases' errors share a length, so one field of
    their RMS added in quadrature has their statistics.
    """
    f = tel.focal_length_m
    cases = case_sigmas(tel.structure_model, {"elevation_deg": EL})
    assert len({c["length_m"] for c in cases}) == 1
    fields = [
        random_smooth_field(
            rng,
            rms_m=math.sqrt(sum(c["rms_m"] ** 2 for c in cases)),
            correlation_length_m=cases[0]["length_m"],
            radius_m=55.0,
            focal_length_m=f,
        ),
        random_smooth_field(
            rng,
            rms_m=0.1e-3,
            correlation_length_m=15.0,
            radius_m=55.0,
            focal_length_m=f,
            components="tangential",
        ),
        random_smooth_field(
            rng, rms_m=0.05e-3, correlation_length_m=12.0, radius_m=55.0, focal_length_m=f
        ),
    ]
    return SumField(tuple(fields))


def _readings(q, field, rng):
    uv = image_offsets(q["cams"], q["xyz"], field, rng=rng, sigma_px=SIGMA_PX)
    return Readings(q["cams"], q["xyz"], uv, SIGMA_PX, q["target"])


@pytest.fixture(scope="module")
def draws(qtt):
    """Three seeded truths solved with the default prior and with the structure prior."""
    tel, act, par = qtt["tel"], qtt["act"], qtt["paraboloid"]
    prior = MotionPrior.for_aperture(55.0)
    sp = _prior(qtt)
    out = {"default": [], "structure": []}
    for seed in range(3):
        rng = np.random.default_rng(10 + seed)
        truth = _truth(tel, rng)
        readings = _readings(qtt, truth, rng)
        true_normal = normal_component(truth, act, tel.focal_length_m)
        for name, kw in (("default", {}), ("structure", {"structure_prior": sp})):
            sol = solve_image_space(
                readings, qtt["basis"], motion_prior=prior, method="dense", **kw
            )
            err = remove_modes(sol.normal(act) - true_normal, act, par)
            out[name].append((err, sol.normal_sigma(act, remove=par)))
        if seed == 0:
            out["first"] = (readings, sol)
    out["prior"], out["structure_prior"] = prior, sp
    return out


def test_dense_and_reduced_solves_agree(qtt, draws):
    readings, dense = draws["first"]
    sp = draws["structure_prior"]
    reduced = solve_image_space(
        readings,
        qtt["basis"],
        motion_prior=draws["prior"],
        structure_prior=sp,
        method="reduced",
    )
    act, par = qtt["act"], qtt["paraboloid"]
    sd, sr = dense.normal_sigma(act, remove=par), reduced.normal_sigma(act, remove=par)
    assert _rms(dense.normal(act) - reduced.normal(act)) < 0.02 * _rms(sd)
    assert np.max(np.abs(sr / sd - 1.0)) < 0.02
    with pytest.raises(InputError, match="motion_prior"):
        solve_image_space(readings, qtt["basis"], structure_prior=sp)


def test_structure_prior_sigmas_are_honest_and_error_not_worse(draws):
    def pooled(name):
        err = np.concatenate([e for e, _ in draws[name]])
        z = np.concatenate([e / s for e, s in draws[name]])
        return _rms(err), _rms(z)

    err_default, z_default = pooled("default")
    err_structure, z_structure = pooled("structure")
    assert 0.6 <= z_structure <= 1.5, z_structure
    # Against a truth of the file's statistics the default prior (0.05 mm over 12 m)
    # states far too little: its sigmas under-report (2.96 when written). The structure
    # prior must not be worse than it by more than 10 %; when written it was 2.6 times
    # better (0.027 against 0.070 mm RMS at the actuators) with RMS(error / sigma) 0.95.
    assert err_structure <= 1.1 * err_default, (err_structure, err_default)
    assert z_default > z_structure, (z_default, z_structure)
