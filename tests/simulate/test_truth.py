"""The simulated true structure: outside the model, and outside_basis proves it."""

import math

import numpy as np
import pytest

from dishsurf.errors import InputError
from dishsurf.geometry.paraboloid import normals, sag
from dishsurf.pipeline import measurement_basis
from dishsurf.simulate.truth import (
    TrueStructure,
    outside_basis,
    scenario_truth,
    true_structure,
)
from dishsurf.structure.fields import SumField, normal_component
from dishsurf.structure.patterns import normalisation_sample
from dishsurf.telescope import load_telescope


@pytest.fixture(scope="module")
def qtt():
    return load_telescope("qtt")


@pytest.fixture(scope="module")
def basis(qtt):
    return measurement_basis(qtt)


@pytest.fixture(scope="module")
def actuators(qtt):
    return qtt.layout.actuators.xyz(qtt.focal_length_m)


@pytest.fixture(scope="module")
def structure(qtt):
    return true_structure(qtt)


def _rms(v):
    return float(np.sqrt(np.mean(np.square(v))))


def _sample(qtt):
    r = qtt.optics.diameter_m / 2
    x, y = normalisation_sample(r, inner_radius_m=qtt.optics.hub_radius_m)
    return np.column_stack([x, y, sag(x, y, qtt.focal_length_m)])


def test_the_true_gravity_is_not_in_the_span_of_the_model(qtt, basis, actuators, structure):
    ob = outside_basis(structure.gravity_change(60.0), basis, actuators, qtt.focal_length_m)
    # Measured at 60 deg, p = 0.3: 0.034 mm RMS, 9.0 % of 0.378 mm after the best fit
    # (seed 1; seeds 2, 3: 21.1 %, 9.6 %).
    assert ob.fraction > 0.06
    assert ob.outside_rms_m > 0.02e-3  # m
    # Without the shape error the other tables and seed still leave a part outside
    # (41.9 % of 0.070 mm; seeds 2, 3: 32.3 %, 27.3 %).
    plain = true_structure(qtt, shape_error=0.0)
    assert (
        outside_basis(plain.gravity_change(60.0), basis, actuators, qtt.focal_length_m).fraction
        > 0.2
    )


def test_the_model_itself_is_inside_the_basis(qtt, basis, actuators):
    # The model's own tables and seed 0, no shape error: outside_basis finds nothing.
    from dishsurf.structure.loads import GravityLoad

    g = GravityLoad(
        qtt.focal_length_m,
        qtt.optics.diameter_m / 2,
        qtt.frame.rigging_elevation_deg,
        hub_radius_m=qtt.optics.hub_radius_m,
        seed=0,
        x_axis_raises_elevation=qtt.frame.x_axis_raises_elevation,
    )
    ob = outside_basis(g.at(60.0), basis, actuators, qtt.focal_length_m)
    assert ob.after_fit_rms_m > 0.1e-3
    assert ob.fraction < 1e-6


def test_the_shape_error_has_the_stated_size_and_split(qtt, structure):
    pts = _sample(qtt)
    f = qtt.focal_length_m
    a, _ = structure.responses_without_error
    e = structure._errors["A"].field()
    d = e.displacement(pts)
    rms_e = _rms(np.linalg.norm(d, axis=1))
    rms_case = _rms(np.linalg.norm(a.displacement(pts), axis=1))
    assert rms_e == pytest.approx(0.3 * rms_case, rel=0.03)
    n = normals(pts[:, 0], pts[:, 1], f)
    dn = np.einsum("ij,ij->i", d, n)
    in_surface = _rms(np.linalg.norm(d - dn[:, None] * n, axis=1))
    assert in_surface == pytest.approx(math.sqrt(1 - structure.normal_share) * rms_e, rel=0.03)
    assert _rms(dn) == pytest.approx(math.sqrt(structure.normal_share) * rms_e, rel=0.03)


def test_the_true_gravity_is_mirror_symmetric(qtt, structure):
    rng = np.random.default_rng(3)
    r = qtt.optics.diameter_m / 2
    x, y = rng.uniform(-r, r, (2, 200)) * 0.7
    f = qtt.focal_length_m
    p = np.column_stack([x, y, sag(x, y, f)])
    q = p * np.array([-1.0, 1.0, 1.0])
    m = np.array([-1.0, 1.0, 1.0])
    for field in (*structure.responses, structure.gravity_change(20.0)):
        np.testing.assert_allclose(field.displacement(q), field.displacement(p) * m, atol=1e-12)


def test_no_gravity_part_at_the_reference_elevation(qtt, structure):
    rng = np.random.default_rng(0)
    assert structure.gravity_change(30.0, 30.0) is None
    f = scenario_truth(
        qtt,
        elevation_deg=30.0,
        reference_elevation_deg=30.0,
        rng=rng,
        structure=structure,
        inplane_rms_m=0.0,
        rigid=False,
    )
    assert isinstance(f, SumField) and f.fields == ()
    pts = qtt.target_table.xyz_m
    assert np.abs(f.displacement(pts)).max() == 0.0


def test_scenario_parts(qtt, structure):
    pts = qtt.target_table.xyz_m
    f = qtt.focal_length_m
    base = dict(elevation_deg=45.0, structure=structure, inplane_rms_m=0.0, rigid=False)
    # Rigid: the stated 1 mm axial, 0.3 mm lateral at the vertex.
    rigid = scenario_truth(qtt, rng=np.random.default_rng(0), **{**base, "rigid": True})
    np.testing.assert_allclose(rigid.displacement(np.zeros((1, 3)))[0], [0, 0.3e-3, 1e-3])
    # Setting changes: normal only, of about the stated RMS at the actuators.
    s = scenario_truth(qtt, rng=np.random.default_rng(0), setting_rms_m=0.1e-3, **base)
    act = qtt.layout.actuators.xyz(f)
    assert _rms(normal_component(s, act, f)) == pytest.approx(0.1e-3, rel=0.1)
    # Thermal and wind carry their own shape error beside the law.
    law = structure.thermal_law.at(0.0, front_to_back_k=2.0).displacement(pts)
    true = structure.thermal(0.0, front_to_back_k=2.0).displacement(pts)
    assert 0.1 < _rms(true - law) / _rms(law) < 0.6
    wl = structure.wind_law.at(10.0, 30.0).displacement(pts)
    wt = structure.wind(10.0, 30.0).displacement(pts)
    assert 0.1 < _rms(wt - wl) / _rms(wl) < 0.6


def test_bad_input_is_refused(qtt):
    with pytest.raises(InputError, match="in_surface"):
        true_structure(qtt, in_surface="mine")
    with pytest.raises(InputError, match="shape_error"):
        TrueStructure(36.3, 55.0, 6.0, 45.0, shape_error=-1)
    with pytest.raises(InputError, match="rng"):
        scenario_truth(qtt, elevation_deg=20.0, rng=1)
