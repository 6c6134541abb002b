"""Tests of the gravity, thermal and wind load cases."""

import json
import math

import numpy as np
import pytest

from dishsurf.errors import InputError
from dishsurf.geometry.paraboloid import normal_distance, normals, sag
from dishsurf.simulate.deformation import (
    NormalField,
    RigidMotion,
    ScaledField,
    SumField,
    TangentialField,
    normal_component,
)
from dishsurf.simulate.loads import (
    STEEL_EXPANSION_PER_K,
    FocalChange,
    GravityLoad,
    ThermalLoad,
    WindLoad,
    describe,
    from_description,
    load_case,
    perturbed,
)
from dishsurf.surface.fit import fit_paraboloid
from dishsurf.telescope import load_telescope

# A QTT-like dish.
F = 36.3
R = 55.0
HUB = 6.0
EL0 = 45.0
MIRROR_X = np.array([-1.0, 1.0, 1.0])


@pytest.fixture(scope="module")
def gravity():
    return GravityLoad(F, R, EL0, hub_radius_m=HUB)


def annulus_points(n, seed=3):
    rng = np.random.default_rng(seed)
    r = np.sqrt(rng.uniform(HUB**2, R**2, n))
    t = rng.uniform(0.0, 2 * np.pi, n)
    x, y = r * np.cos(t), r * np.sin(t)
    return np.column_stack([x, y, sag(x, y, F)])


def rms(v):
    return float(np.sqrt(np.mean(np.square(v))))


def rms_before_after(field, pts):
    """Normal RMS of the field, and RMS residual of a rigid best-fit paraboloid."""
    before = rms(normal_component(field, pts, F))
    fit = fit_paraboloid(pts + field.displacement(pts), method="rigid")
    return before, rms(fit.residuals_m)


def coefficients(field):
    """Every amplitude of a field tree, in walk order."""
    if isinstance(field, SumField):
        return [c for f in field.fields for c in coefficients(f)]
    if isinstance(field, ScaledField):
        return coefficients(field.field)
    if isinstance(field, FocalChange):
        return [field.delta_f_m]
    if isinstance(field, NormalField):
        return [field.amplitude_m]
    if isinstance(field, TangentialField):
        return [field.radial_amplitude_m, field.azimuthal_amplitude_m]
    if isinstance(field, RigidMotion):
        return [*field.translation_m, *field.rotation_rad]
    raise AssertionError(type(field))


# --------------------------------------------------------------------------- gravity


@pytest.mark.parametrize("elevation", [0.0, 15.0, 60.0, 90.0])
def test_gravity_normal_component_is_mirror_symmetric(gravity, elevation):
    pts = annulus_points(2000)
    field = gravity.at(elevation)
    here = normal_component(field, pts, F)
    there = normal_component(field, pts * MIRROR_X, F)
    assert np.abs(here).max() > 1e-4  # a real, mm-scale deformation
    np.testing.assert_allclose(there, here, rtol=0, atol=1e-12 * np.abs(here).max())


def test_gravity_components_are_mirror_symmetric_in_3d(gravity):
    # d(Mp) = M d(p): x displacement odd, y and z even (in-surface and rigid parts too).
    pts = annulus_points(2000)
    for part in gravity.components:
        d = part.displacement(pts)
        dm = part.displacement(pts * MIRROR_X)
        np.testing.assert_allclose(dm, d * MIRROR_X, rtol=0, atol=1e-12 * np.abs(d).max())
        # The in-surface part is present: the displacement is not only normal.
        n = normals(pts[:, 0], pts[:, 1], F)
        tangential = d - normal_component(part, pts, F)[:, None] * n
        assert rms(np.linalg.norm(tangential, axis=1)) > 1e-4


def test_gravity_is_zero_at_the_rigging_elevation(gravity):
    pts = annulus_points(500)
    d = gravity.at(EL0).displacement(pts)
    assert np.all(d == 0.0)
    assert gravity.deviation_rms_m(EL0) == 0.0
    assert gravity.deviation_rms_m(EL0, best_fit=True) == 0.0
    assert np.abs(gravity.at(EL0 + 1.0).displacement(pts)).max() > 1e-6


@pytest.mark.parametrize("elevation", [0.0, 10.0, 30.0, 75.0, 90.0])
def test_gravity_follows_the_cos_sin_law(gravity, elevation):
    pts = annulus_points(300)
    a, b = (f.displacement(pts) for f in gravity.components)
    el, el0 = np.radians(elevation), np.radians(EL0)
    expected = (np.cos(el) - np.cos(el0)) * a + (np.sin(el) - np.sin(el0)) * b
    d = gravity.at(elevation).displacement(pts)
    np.testing.assert_allclose(d, expected, rtol=0, atol=1e-15 * np.abs(expected).max())
    # Linearity in the load: three elevations fix A and B, a fourth follows from them.
    els = np.radians([0.0, 90.0])
    basis = np.array([[np.cos(e) - np.cos(el0), np.sin(e) - np.sin(el0)] for e in els])
    c = np.linalg.solve(basis.T, [np.cos(el) - np.cos(el0), np.sin(el) - np.sin(el0)])
    combo = c[0] * gravity.at(0.0).displacement(pts) + c[1] * gravity.at(90.0).displacement(pts)
    np.testing.assert_allclose(d, combo, rtol=0, atol=1e-12 * np.abs(a).max())


def test_gravity_magnitudes_for_a_qtt_like_dish(gravity):
    pts = annulus_points(3000)
    for elevation in (0.0, 90.0):
        before, after = rms_before_after(gravity.at(elevation), pts)
        assert 1.0e-3 <= before <= 2.0e-3, (elevation, before)
        assert 0.2e-3 <= after <= 0.5e-3, (elevation, after)
        # The helper measures the same thing on its own sample.
        assert gravity.deviation_rms_m(elevation) == pytest.approx(before, rel=0.05)
        assert gravity.deviation_rms_m(elevation, best_fit=True) == pytest.approx(after, rel=0.05)
    # Near the rigging elevation the deformation is smaller.
    assert gravity.deviation_rms_m(60.0) < 0.3 * gravity.deviation_rms_m(90.0)


def test_gravity_is_deterministic_for_a_seed_and_varies_with_it():
    pts = annulus_points(200)
    one = GravityLoad(F, R, EL0, seed=5).at(0.0).displacement(pts)
    again = GravityLoad(F, R, EL0, seed=5).at(0.0).displacement(pts)
    other = GravityLoad(F, R, EL0, seed=6).at(0.0).displacement(pts)
    np.testing.assert_array_equal(one, again)
    assert np.abs(one - other).max() > 1e-6


def test_gravity_mirrors_in_y_when_the_other_end_raises_elevation():
    pts = annulus_points(500)
    mirror_y = np.array([1.0, -1.0, 1.0])
    plain = GravityLoad(F, R, EL0, hub_radius_m=HUB).at(0.0)
    flipped = GravityLoad(F, R, EL0, hub_radius_m=HUB, x_axis_raises_elevation=False).at(0.0)
    d = plain.displacement(pts)
    np.testing.assert_allclose(
        flipped.displacement(pts * mirror_y), d * mirror_y, rtol=0, atol=1e-12 * np.abs(d).max()
    )


def test_gravity_rejects_bad_input():
    with pytest.raises(InputError, match="elevation_deg"):
        GravityLoad(F, R, 95.0)
    with pytest.raises(InputError, match="elevation_deg"):
        GravityLoad(F, R, EL0).at(-5.0)
    with pytest.raises(InputError, match="random_share"):
        GravityLoad(F, R, EL0, random_share=1.5)
    with pytest.raises(InputError, match="seed"):
        GravityLoad(F, R, EL0, seed=1.5)


# --------------------------------------------------------------------------- thermal


def test_focal_change_lands_exactly_on_the_new_paraboloid():
    pts = annulus_points(500)
    df = 4e-3
    moved = pts + FocalChange(df, focal_length_m=F).displacement(pts)
    assert np.abs(normal_distance(moved, F + df)).max() < 1e-12
    assert np.abs(normal_distance(moved, F)).max() > 1e-3


@pytest.mark.parametrize("delta_t", [-10.0, 3.0, 10.0])
def test_thermal_focal_change_is_alpha_dt_f(delta_t):
    pts = annulus_points(2000)
    load = ThermalLoad(F, R)
    expected = STEEL_EXPANSION_PER_K * delta_t * F
    assert load.focal_change_m(delta_t) == pytest.approx(expected, rel=1e-15)
    fit = fit_paraboloid(pts + load.at(delta_t).displacement(pts), method="rigid")
    assert fit.focal_length_m - F == pytest.approx(expected, rel=1e-6)
    assert np.abs(fit.vertex_m).max() < 1e-9  # the vertex stays on the hub by default


def test_thermal_vertex_shift_follows_the_support_offset():
    pts = annulus_points(1000)
    load = ThermalLoad(F, R, support_offset_m=10.0)
    fit = fit_paraboloid(pts + load.at(5.0).displacement(pts), method="rigid")
    assert fit.vertex_m[2] == pytest.approx(STEEL_EXPANSION_PER_K * 5.0 * 10.0, rel=1e-6)


def test_thermal_gradient_magnitude_and_linearity():
    pts = annulus_points(3000)
    load = ThermalLoad(F, R)
    g = 3.0 / (2 * R)  # 3 K across the diameter
    before, after = rms_before_after(load.at(0.0, gradient_k_per_m=(g, 0.0)), pts)
    assert before == pytest.approx(3.0 * 0.08e-3, rel=0.1)
    assert 0.1e-3 <= after <= 0.3e-3
    # Linear in the gradient, and a y gradient is the x one turned by 90 deg.
    dx = normal_component(load.at(0.0, gradient_k_per_m=(g, 0.0)), pts, F)
    dx2 = normal_component(load.at(0.0, gradient_k_per_m=(2 * g, 0.0)), pts, F)
    np.testing.assert_allclose(dx2, 2 * dx, rtol=1e-12, atol=1e-18)
    turned = pts @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]).T
    dy = normal_component(load.at(0.0, gradient_k_per_m=(0.0, g)), turned, F)
    np.testing.assert_allclose(dy, dx, rtol=0, atol=1e-12 * np.abs(dx).max())


def test_thermal_front_to_back_is_mostly_refocus():
    pts = annulus_points(2000)
    before, after = rms_before_after(ThermalLoad(F, R).at(0.0, front_to_back_k=2.0), pts)
    assert before == pytest.approx(0.2e-3, rel=0.1)
    assert 0.3 * before < after < 0.9 * before


def test_thermal_rejects_bad_gradient():
    with pytest.raises(InputError, match="gradient_k_per_m"):
        ThermalLoad(F, R).at(1.0, gradient_k_per_m=(1.0, 2.0, 3.0))


# ------------------------------------------------------------------------------ wind


def test_wind_scales_with_speed_squared():
    pts = annulus_points(500)
    load = WindLoad(F, R)
    d10 = load.at(10.0, 30.0).displacement(pts)
    d20 = load.at(20.0, 30.0).displacement(pts)
    np.testing.assert_allclose(d20, 4.0 * d10, rtol=1e-12, atol=1e-20)
    assert np.all(load.at(0.0, 30.0).displacement(pts) == 0.0)
    # The stated RMS over the full disc: 0.1 mm at 10 m/s.
    x = np.linspace(-R, R, 401)
    xx, yy = np.meshgrid(x, x)
    inside = np.hypot(xx, yy) <= R
    disc = np.column_stack([xx[inside], yy[inside], sag(xx[inside], yy[inside], F)])
    assert rms(normal_component(load.at(10.0, 0.0), disc, F)) == pytest.approx(1e-4, rel=0.02)


def test_wind_shape_turns_with_the_azimuth_and_is_asymmetric():
    pts = annulus_points(500)
    load = WindLoad(F, R)
    psi = np.radians(70.0)
    c, s = np.cos(psi), np.sin(psi)
    turned = pts @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T
    d0 = normal_component(load.at(10.0, 0.0), pts, F)
    d70 = normal_component(load.at(10.0, 70.0), turned, F)
    np.testing.assert_allclose(d70, d0, rtol=0, atol=1e-12 * np.abs(d0).max())
    # Windward (+x for azimuth 0) edge pushed in, more than the lee edge.
    edge = np.array([[R, 0.0, sag(R, 0.0, F)], [-R, 0.0, sag(R, 0.0, F)]])
    windward, lee = normal_component(load.at(10.0, 0.0), edge, F)
    assert windward < 0 and windward < lee


# ------------------------------------------------------------------------- load case


def test_load_case_sums_the_loads_for_a_telescope():
    tel = load_telescope("qtt-paper")
    pts = annulus_points(300)
    field = load_case(
        tel,
        elevation_deg=20.0,
        delta_t_k=4.0,
        gradient_k_per_m=(0.01, -0.02),
        wind_m_s=8.0,
        wind_azimuth_deg=45.0,
        scale=0.5,
    )
    r = tel.optics.diameter_m / 2
    parts = (
        GravityLoad(F, r, tel.frame.rigging_elevation_deg, hub_radius_m=tel.optics.hub_radius_m)
        .at(20.0)
        .displacement(pts),
        ThermalLoad(F, r).at(4.0, gradient_k_per_m=(0.01, -0.02)).displacement(pts),
        WindLoad(F, r).at(8.0, 45.0).displacement(pts),
    )
    expected = 0.5 * sum(parts)
    np.testing.assert_allclose(field.displacement(pts), expected, rtol=0, atol=1e-15)
    rigged = load_case(tel, elevation_deg=tel.frame.rigging_elevation_deg)
    assert np.all(rigged.displacement(pts) == 0.0)


def test_descriptions_round_trip_through_json(gravity):
    pts = annulus_points(200)
    tel = load_telescope("qtt-paper")
    field = load_case(tel, elevation_deg=10.0, delta_t_k=2.0, wind_m_s=5.0)
    rebuilt = from_description(json.loads(json.dumps(describe(field))))
    np.testing.assert_array_equal(rebuilt.displacement(pts), field.displacement(pts))
    for load in (gravity, ThermalLoad(F, R, support_offset_m=3.0), WindLoad(F, R)):
        again = from_description(json.loads(json.dumps(describe(load))))
        assert again == load
    np.testing.assert_array_equal(
        from_description(describe(gravity)).at(0.0).displacement(pts),
        gravity.at(0.0).displacement(pts),
    )
    with pytest.raises(InputError):
        from_description({"kind": "gravity_load", "parameters": {"radius_m": 1.0}})


# ------------------------------------------------------------------------- perturbed


def test_perturbed_changes_every_coefficient_within_the_fraction(gravity):
    field = gravity.at(0.0)
    base = np.array(coefficients(field))
    new = np.array(coefficients(perturbed(field, fraction=0.2, rng=np.random.default_rng(1))))
    nonzero = base != 0
    ratio = new[nonzero] / base[nonzero]
    assert np.all(np.abs(ratio - 1.0) <= 0.2 + 1e-15)
    assert np.all(ratio != 1.0)
    assert np.ptp(ratio) > 0.2  # really spread over the range, not one common factor
    np.testing.assert_array_equal(new[~nonzero], 0.0)


def test_perturbed_is_deterministic_for_a_seed(gravity):
    pts = annulus_points(200)
    field = gravity.at(90.0)
    one = perturbed(field, rng=np.random.default_rng(7)).displacement(pts)
    two = perturbed(field, rng=np.random.default_rng(7)).displacement(pts)
    three = perturbed(field, rng=8).displacement(pts)
    np.testing.assert_array_equal(one, two)
    assert np.abs(one - three).max() > 1e-6
    assert np.abs(one - field.displacement(pts)).max() > 1e-6
    same = perturbed(field, fraction=0.0, rng=1).displacement(pts)
    np.testing.assert_array_equal(same, field.displacement(pts))


def test_perturbed_rejects_bad_options():
    f = FocalChange(1e-3, focal_length_m=F)
    with pytest.raises(InputError, match="fraction"):
        perturbed(f, fraction=1.5, rng=0)
    with pytest.raises(InputError, match="rng"):
        perturbed(f, rng="seed")
    assert math.isfinite(perturbed(f, rng=0).delta_f_m)
