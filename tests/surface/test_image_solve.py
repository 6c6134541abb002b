"""Image-space modal solve against synthetic readings of the qtt preset (no rendering).

Readings are made by projecting each target of each mounted camera before and after a
known 3-D displacement, ``offset = project(P + d) - project(P)`` (plus Gaussian noise),
so the test sees the full nonlinear camera model while the solver is first order.

Surface errors are compared at the 2048 actuators after removing the best-fit
paraboloid from truth and solution alike: a linear least-squares fit of the normal
components of the 7 rigid + focal modes at the actuators is projected out of both
(:func:`dishsurf.surface.modes.remove_modes`).
"""

import math

import numpy as np
import pytest
from surface_support import image_offsets, qtt_readings

from dishsurf.errors import InputError
from dishsurf.simulate.deformation import (
    NormalField,
    RigidMotion,
    ScaledField,
    SumField,
    ZernikePattern,
    normal_component,
    random_smooth_field,
)
from dishsurf.simulate.loads import FocalChange, GravityLoad, perturbed
from dishsurf.surface.image_solve import (
    Readings,
    choose_zernike_order,
    design_matrix,
    solve_image_space,
)
from dishsurf.surface.modes import (
    LinearRigidMode,
    ModalBasis,
    combine,
    focal_mode,
    load_modes,
    remove_modes,
    rigid_modes,
    zernike_normal_modes,
)
from dishsurf.surface.random_motion import MotionPrior
from dishsurf.telescope import load_telescope

ARCSEC = math.pi / (180.0 * 3600.0)
SIGMA_PX = 0.01
MM = 1e-3


@pytest.fixture(scope="module")
def qtt():
    tel = load_telescope("qtt")
    f = tel.focal_length_m
    radius = tel.optics.diameter_m / 2.0
    cams, xyz, target = qtt_readings(tel)
    paraboloid = combine(rigid_modes(focal_length_m=f), focal_mode(f))
    loads = load_modes(tel)
    basis = combine(paraboloid, loads, zernike_normal_modes(radius, 6, focal_length_m=f))
    return {
        "tel": tel,
        "f": f,
        "radius": radius,
        "cams": cams,
        "xyz": xyz,
        "target": target,
        "paraboloid": paraboloid,
        "loads": loads,
        "basis": basis,
        "actuators": tel.layout.actuators.xyz(f),
    }


def _offsets(q, field, *, rng=None, sigma=SIGMA_PX):
    """Nonlinear image offsets of every reading, plus noise when ``rng`` is given."""
    return image_offsets(q["cams"], q["xyz"], field, rng=rng, sigma_px=sigma)


def _readings(q, offsets):
    return Readings(q["cams"], q["xyz"], offsets, SIGMA_PX, q["target"])


def _surface_error(q, truth, normal_solved):
    """RMS (m) of solved minus true actuator normals, best-fit paraboloid removed."""
    act = q["actuators"]
    true_n = remove_modes(normal_component(truth, act, q["f"]), act, q["paraboloid"])
    solved = remove_modes(normal_solved, act, q["paraboloid"])
    return float(np.sqrt(np.mean((solved - true_n) ** 2))), float(np.sqrt(np.mean(true_n**2)))


def _rigid_shift():
    return RigidMotion((0.0, 0.5 * MM, 1.0 * MM), (2.0 * ARCSEC, 0.0, 0.0))


def _zernike_truth(f, radius, rng, *, max_order=6, rms=0.1 * MM):
    parts = []
    for n in range(2, max_order + 1):
        for m in range(-n, n + 1, 2):
            a = rng.normal(0.0, rms / n)
            parts.append(NormalField(a, ZernikePattern(n, m, radius), focal_length_m=f))
    return SumField(tuple(parts))


# ------------------------------------------------------------------------- modes


def test_focal_mode_is_first_order_focal_change(qtt):
    act, f = qtt["actuators"], qtt["f"]
    exact = normal_component(FocalChange(1.0 * MM, focal_length_m=f), act, f)
    linear = 1.0 * MM * focal_mode(f).normal(act)[0]
    # Increasing F flattens the dish: the rim moves away from the focus.
    assert exact.min() < -1e-4 and linear.min() < -1e-4
    assert np.max(np.abs(linear - exact)) < 1e-3 * np.max(np.abs(exact))


def test_rigid_modes_linearise_rigid_motion(qtt):
    act = qtt["actuators"]
    w, t = np.array([3.0, -2.0, 1.0]) * ARCSEC, np.array([1.0, -0.5, 0.2]) * MM
    exact = RigidMotion(t, w).displacement(act)
    phi = rigid_modes().displacements(act)
    linear = np.einsum("m,mnk->nk", np.r_[t, w], phi)
    # Only the second-order term |w|**2 |p| / 2 is left.
    bound = np.dot(w, w) * np.max(np.linalg.norm(act, axis=1))
    assert np.max(np.abs(linear - exact)) < bound


def test_load_modes_have_unit_normal_rms_and_3d_parts(qtt):
    loads, act, f = qtt["loads"], qtt["actuators"], qtt["f"]
    rms = np.sqrt(np.mean(loads.normal(act) ** 2, axis=1))
    assert np.allclose(rms, 1.0, rtol=0.1)  # actuators are not the normalisation sample
    # The modes keep the in-surface motion of the gravity responses.
    n = NormalField(1.0, ZernikePattern(0, 0, 1.0), focal_length_m=f).displacement(act)
    d = loads.displacements(act)
    tangential = d - loads.normal(act)[..., None] * n
    assert np.all(np.sqrt(np.mean(np.sum(tangential**2, axis=2), axis=1)) > 0.05)


def test_zernike_modes_exclude_piston_and_tilt_by_default(qtt):
    z = zernike_normal_modes(qtt["radius"], 3, focal_length_m=qtt["f"])
    assert z.names[0] == "Z2,-2" and len(z) == 7
    assert zernike_normal_modes(1.0, 1, focal_length_m=1.0, min_order=0).names == (
        "Z0,0",
        "Z1,-1",
        "Z1,1",
    )


def test_combine_rejects_duplicate_names_and_focal_mismatch():
    with pytest.raises(InputError, match="unique"):
        combine(rigid_modes(), rigid_modes())
    with pytest.raises(InputError, match="focal length"):
        combine(focal_mode(10.0), zernike_normal_modes(1.0, 2, focal_length_m=11.0))


# ------------------------------------------------------------------------- solve


def test_basis_normals_equal_the_normal_part_of_the_3d_fields(qtt):
    # ModalBasis.normal goes field by field and skips in-surface parts; it must equal
    # n . d of the full 3-D displacement, for load, Zernike, rigid and in-surface modes.
    from dishsurf.geometry.paraboloid import normals
    from dishsurf.surface.modes import zernike_tangential_modes

    f = qtt["f"]
    basis = combine(qtt["basis"], zernike_tangential_modes(qtt["radius"], 2, focal_length_m=f))
    pts = qtt["actuators"][::7]
    n = normals(pts[:, 0], pts[:, 1], f)
    full = np.einsum("mnk,nk->mn", basis.displacements(pts), n)
    np.testing.assert_allclose(basis.normal(pts), full, rtol=0, atol=1e-12 * np.abs(full).max())
    assert np.abs(basis.normal(pts)[basis.index("T2,0r")]).max() < 1e-15


def test_design_matrix_matches_jacobian_times_field(qtt):
    basis = qtt["basis"]
    a = design_matrix(qtt["cams"], qtt["xyz"], basis)
    assert a.shape == (2 * len(qtt["xyz"]), len(basis))
    k = 17
    cam, p = qtt["cams"][k], qtt["xyz"][k : k + 1]
    j = cam.projection_jacobian(p, include_distortion=True)[0]
    phi = basis.fields[basis.index("Z3,1")].displacement(p)[0]
    assert np.allclose(a[2 * k : 2 * k + 2, basis.index("Z3,1")], j @ phi, rtol=1e-12)


def test_exact_recovery_noise_free_inside_basis(qtt):
    basis = qtt["basis"]
    rng = np.random.default_rng(1)
    scale = np.array([1e-3 if u == "m" else 1e-5 for u in basis.units])
    c_true = scale * rng.uniform(0.2, 1.0, len(basis)) * rng.choice([-1.0, 1.0], len(basis))
    # First-order offsets, built from the truth field and each camera's Jacobian
    # directly (not through design_matrix), so the solve must invert exactly.
    truth = SumField(tuple(ScaledField(f, c) for f, c in zip(basis.fields, c_true, strict=True)))
    d = truth.displacement(qtt["xyz"])
    uv = np.array(
        [
            cam.projection_jacobian(p[None], include_distortion=True)[0] @ dk
            for cam, p, dk in zip(qtt["cams"], qtt["xyz"], d, strict=True)
        ]
    )
    sol = solve_image_space(_readings(qtt, uv), basis)
    assert not sol.degenerate
    assert np.max(np.abs(sol.coefficients - c_true) / np.abs(c_true)) < 1e-9
    assert sol.chi2 < 1e-12
    assert np.max(np.abs(sol.residuals_px)) < 1e-9


def test_inside_basis_actuator_normals_within_30_um(qtt):
    f, radius, basis = qtt["f"], qtt["radius"], qtt["basis"]
    rng = np.random.default_rng(2)
    a_mode, b_mode = qtt["loads"].fields
    # Rigid shift, focal change, both gravity responses (which carry in-surface
    # motion of their own) and a Zernike shape to order 6: all inside the basis.
    truth = SumField(
        (
            _rigid_shift(),
            FocalChange(1.0 * MM, focal_length_m=f),
            ScaledField(a_mode, 0.4 * MM),
            ScaledField(b_mode, -0.3 * MM),
            _zernike_truth(f, radius, rng),
        )
    )
    sol = solve_image_space(_readings(qtt, _offsets(qtt, truth, rng=rng)), basis)
    err, true_rms = _surface_error(qtt, truth, sol.normal(qtt["actuators"]))
    sigma = sol.normal_sigma(qtt["actuators"])
    print(
        f"\ninside basis: actuator normal error {err / MM:.4f} mm RMS "
        f"(truth {true_rms / MM:.3f} mm after paraboloid; median normal_sigma "
        f"{np.median(sigma) / MM:.4f} mm; reduced chi2 {sol.reduced_chi2:.2f}; "
        f"cond {sol.condition_number:.0f})"
    )
    assert err < 0.03 * MM
    assert 0.8 < sol.reduced_chi2 < 1.25
    tz, tz_sigma = sol.coefficient("tz")
    assert abs(tz - 1.0 * MM) < 4 * tz_sigma
    rx, rx_sigma = sol.coefficient("rx")
    assert abs(rx - 2.0 * ARCSEC) < 4 * rx_sigma + 0.05 * ARCSEC


def test_outside_basis_error_is_reported_and_bounded(qtt):
    f, radius, basis, tel = qtt["f"], qtt["radius"], qtt["basis"], qtt["tel"]
    rng = np.random.default_rng(3)
    gravity = GravityLoad(
        f,
        radius,
        tel.frame.rigging_elevation_deg,
        hub_radius_m=tel.optics.hub_radius_m,
        x_axis_raises_elevation=tel.frame.x_axis_raises_elevation,
    )
    base = (_rigid_shift(), FocalChange(1.0 * MM, focal_length_m=f))
    inner = tel.optics.hub_radius_m
    cases = {
        "gravity at 15 deg perturbed 20 %": perturbed(gravity.at(15.0), fraction=0.2, rng=rng),
        "random smooth normal 0.1 mm (L = R/3)": random_smooth_field(
            rng,
            rms_m=0.1 * MM,
            correlation_length_m=radius / 3.0,
            radius_m=radius,
            focal_length_m=f,
            inner_radius_m=inner,
        ),
        "random smooth normal 0.1 mm + tangential 0.1 mm (L = R/3)": random_smooth_field(
            rng,
            rms_m=0.1 * MM,
            correlation_length_m=radius / 3.0,
            radius_m=radius,
            focal_length_m=f,
            components="3d",
            inner_radius_m=inner,
        ),
    }
    print()
    for label, shape in cases.items():
        truth = SumField((*base, shape))
        sol = solve_image_space(_readings(qtt, _offsets(qtt, truth, rng=rng)), basis)
        err, true_rms = _surface_error(qtt, truth, sol.normal(qtt["actuators"]))
        print(
            f"outside basis, {label}: actuator normal error {err / MM:.4f} mm RMS of "
            f"{true_rms / MM:.4f} mm (reduced chi2 {sol.reduced_chi2:.1f})"
        )
        # Not exact, but most of the surface error is found.
        assert err < 0.6 * true_rms


def _normal_route(q, offsets, max_order=6):
    """Per-reading normal s = g.du / g.g (g = J n), averaged per target, then a
    Zernike fit (piston and tilts included) at the targets, evaluated at actuators."""
    f, radius, xyz = q["f"], q["radius"], q["xyz"]
    n = NormalField(1.0, ZernikePattern(0, 0, 1.0), focal_length_m=f).displacement(xyz)
    s = np.empty(len(xyz))
    for k, (cam, p) in enumerate(zip(q["cams"], xyz, strict=True)):
        g = cam.projection_jacobian(p[None], include_distortion=True)[0] @ n[k]
        s[k] = g @ offsets[k] / (g @ g)
    labels, inverse = np.unique(q["target"], return_inverse=True)
    s_target = np.bincount(inverse, weights=s) / np.bincount(inverse)
    p_target = q["tel"].target_table.xyz_m[labels]
    z = zernike_normal_modes(radius, max_order, focal_length_m=f, min_order=0)
    coef, *_ = np.linalg.lstsq(z.normal(p_target).T, s_target, rcond=None)
    return coef @ z.normal(q["actuators"]), s


def test_normal_route_is_biased_by_rigid_shift(qtt):
    f, basis = qtt["f"], qtt["basis"]
    truth = _rigid_shift()  # no surface error at all after the best-fit paraboloid
    offsets = _offsets(qtt, truth, rng=np.random.default_rng(4))
    sol = solve_image_space(_readings(qtt, offsets), basis)
    err_image, _ = _surface_error(qtt, truth, sol.normal(qtt["actuators"]))
    normal_at_act, _ = _normal_route(qtt, offsets)
    err_normal, _ = _surface_error(qtt, truth, normal_at_act)
    # What the normal route reads for a pure 1 mm axial shift, against the truth n_z.
    axial = RigidMotion((0.0, 0.0, 1.0 * MM))
    _, s_axial = _normal_route(qtt, _offsets(qtt, axial))
    n_z = normal_component(axial, qtt["xyz"], f)
    print(
        f"\nrigid shift (1 mm z, 0.5 mm y, 2 arcsec x): actuator normal error after "
        f"paraboloid, image route {err_image / MM:.4f} mm RMS, per-target-normal route "
        f"{err_normal / MM:.4f} mm RMS"
        f"\n1 mm axial shift read along the normals: {s_axial.min() / MM:.2f}-"
        f"{s_axial.max() / MM:.2f} mm (truth {n_z.min() / MM:.2f}-{n_z.max() / MM:.2f} mm)"
    )
    assert err_image < 0.01 * MM
    assert err_normal > 5.0 * err_image
    assert np.max(np.abs(s_axial - n_z)) > 0.05 * MM


def test_degeneracy_is_reported_with_min_norm_solution(qtt):
    f = qtt["f"]
    twin = ModalBasis(("tz_twin",), (LinearRigidMode("translation", 2),), ("m",), f)
    basis = combine(rigid_modes(focal_length_m=f), focal_mode(f), twin)
    truth = RigidMotion((0.0, 0.0, 1.0 * MM))
    sol = solve_image_space(_readings(qtt, _offsets(qtt, truth)), basis)
    assert sol.degenerate and sol.rank == len(basis) - 1
    null = sol.null_space[0]
    i, j = basis.index("tz"), basis.index("tz_twin")
    assert abs(abs(null[i]) - math.sqrt(0.5)) < 1e-6 and abs(null[i] + null[j]) < 1e-6
    # Minimum norm: the shift is shared equally between the twins.
    assert sol.coefficients[i] == pytest.approx(0.5 * MM, rel=1e-3)
    assert sol.coefficients[j] == pytest.approx(0.5 * MM, rel=1e-3)


def test_fewer_offsets_than_modes_report_every_undetermined_combination(qtt):
    # Two readings (4 offsets) against the 7 rigid + focal modes: 3 or more combinations
    # are undetermined, and the null space holds all of them.
    f = qtt["f"]
    basis = combine(rigid_modes(focal_length_m=f), focal_mode(f))
    two = Readings(qtt["cams"][:2], qtt["xyz"][:2], np.zeros((2, 2)), SIGMA_PX)
    sol = solve_image_space(two, basis)
    assert sol.degenerate and sol.rank <= 4
    assert sol.null_space.shape == (len(basis) - sol.rank, len(basis))
    a = design_matrix(two.cameras, two.xyz_m, basis)
    assert np.abs(a @ sol.null_space.T).max() < 1e-6 * np.abs(a).max()


def test_axial_translation_and_focal_change_correlate(qtt):
    # All qtt cameras sit at one height on the hub: an axial shift and a focal change
    # move the targets' images alike.
    zero = _readings(qtt, np.zeros((len(qtt["xyz"]), 2)))
    print()
    for label, basis in (
        ("rigid + focal + loads", combine(qtt["paraboloid"], qtt["loads"])),
        ("+ Zernike 2-6", qtt["basis"]),
    ):
        sol = solve_image_space(zero, basis)
        corr = sol.correlation("tz", "focal")
        tz_sigma, focal_sigma = sol.coefficient("tz")[1], sol.coefficient("focal")[1]
        print(
            f"{label}: correlation(tz, focal) = {corr:.3f}; sigma tz {tz_sigma * 1e6:.1f} um,"
            f" sigma dF {focal_sigma * 1e6:.1f} um at {SIGMA_PX} px; cond "
            f"{sol.condition_number:.0f}"
        )
        assert abs(corr) > 0.5 and not sol.degenerate


def test_cross_validation_picks_sensible_order(qtt):
    f, radius, tel = qtt["f"], qtt["radius"], qtt["tel"]
    rng = np.random.default_rng(5)
    truth = SumField(
        (
            _rigid_shift(),
            FocalChange(0.5 * MM, focal_length_m=f),
            _zernike_truth(f, radius, rng, max_order=4, rms=0.2 * MM),
        )
    )
    readings = _readings(qtt, _offsets(qtt, truth, rng=rng))
    choice = choose_zernike_order(readings, tel, orders=range(2, 9), folds=5, rng=6)
    curve = ", ".join(f"{o}: {c:.2f}" for o, c in zip(choice.orders, choice.cv_rms, strict=True))
    print(f"\ncross-validation (truth Zernike to order 4): picked {choice.order}; {curve}")
    assert choice.order in (4, 5)
    cv = dict(zip(choice.orders, choice.cv_rms, strict=True))
    assert cv[choice.order] < 0.5 * cv[3]
    assert cv[choice.order] < 1.5  # close to the noise floor (1 by construction)
    # The generalised fit (a small motion prior) cross-validated the same way agrees.
    prior = MotionPrior(0.005 * MM, 10.0, 0.005 * MM, 10.0)
    gls = choose_zernike_order(readings, tel, orders=range(3, 7), rng=6, motion_prior=prior)
    print(f"generalised: picked {gls.order}; " + ", ".join(f"{c:.2f}" for c in gls.cv_rms))
    assert gls.order in (4, 5)
    assert min(gls.cv_rms) < 0.5 * gls.cv_rms[0]


def test_input_errors(qtt):
    with pytest.raises(InputError, match="offset_px"):
        Readings(qtt["cams"], qtt["xyz"], np.zeros((3, 2)))
    r = Readings(qtt["cams"], qtt["xyz"], np.zeros((len(qtt["xyz"]), 2)))
    with pytest.raises(InputError, match="sigma"):
        solve_image_space(r, qtt["paraboloid"])
    with pytest.raises(InputError, match="sigma_px"):
        solve_image_space(r, qtt["paraboloid"], sigma_px=-1.0)
    rows = [(qtt["cams"][0], qtt["xyz"][0], (0.1, 0.2), 0.01)] * 3
    assert len(Readings.from_rows(rows)) == 3
