"""Motion beyond the modes as random fields: covariance, kriging, the GLS solve, REML.

Readings are synthetic (no rendering): every target of every mounted qtt camera,
offsets ``project(P + d) - project(P)`` plus Gaussian noise, as in
``test_image_solve.py``. Errors are at the 2048 actuators after the best-fit
paraboloid is removed from truth and solution alike.
"""

import numpy as np
import pytest
from surface_support import image_offsets, qtt_scene

from dishsurf.errors import InputError
from dishsurf.geometry.paraboloid import normals
from dishsurf.simulate.deformation import (
    RigidMotion,
    SumField,
    normal_component,
    random_smooth_field,
    tangent_frame,
)
from dishsurf.surface.image_solve import (
    Readings,
    design_matrix,
    reading_jacobians,
    solve_image_space,
)
from dishsurf.surface.modes import (
    combine,
    remove_modes,
    zernike_normal_modes,
)
from dishsurf.surface.random_motion import MotionPrior, ReadingGains, fit_motion_prior

MM = 1e-3
SIGMA_PX = 0.01


@pytest.fixture(scope="module")
def qtt():
    return qtt_scene()


def _readings(q, field, rng):
    offsets = image_offsets(q["cams"], q["xyz"], field, rng=rng, sigma_px=SIGMA_PX)
    return Readings(q["cams"], q["xyz"], offsets, SIGMA_PX)


def _after_best_fit(q, values):
    return remove_modes(values, q["actuators"], q["paraboloid"])


def _error(q, truth, sol):
    act = q["actuators"]
    e = _after_best_fit(q, sol.normal(act)) - _after_best_fit(
        q, normal_component(truth, act, q["f"])
    )
    return e


def _sigma_after_best_fit(q, sol):
    act = q["actuators"]
    return sol.normal_sigma(act, remove=q["paraboloid"])


def _rms(v):
    return float(np.sqrt(np.mean(np.square(v))))


def _field(q, rng, *, normal_mm, inplane_mm, length_m):
    kw = {"radius_m": q["radius"], "focal_length_m": q["f"], "correlation_length_m": length_m}
    parts = [RigidMotion((0.0, 0.3 * MM, 1.0 * MM), (1e-5, 0.0, 0.0))]
    if normal_mm:
        parts.append(random_smooth_field(rng, rms_m=normal_mm * MM, **kw))
    if inplane_mm:
        parts.append(random_smooth_field(rng, rms_m=inplane_mm * MM, components="tangential", **kw))
    return SumField(tuple(parts))


def test_offset_covariance_is_the_projected_3d_covariance(qtt):
    # Against the definition: cov(d_k, d_l) = s_n^2 c_n n_k n_l^T
    #   + s_t^2 / 2 c_t (e_r,k e_r,l^T + e_phi,k e_phi,l^T), seen through J_k and J_l.
    idx = np.array([0, 5, 40, 41, 200, 333])
    cams = tuple(qtt["cams"][i] for i in idx)
    xyz = qtt["xyz"][idx]
    f = qtt["f"]
    prior = MotionPrior(0.07 * MM, 9.0, 0.12 * MM, 14.0)
    jac = reading_jacobians(cams, xyz)
    cov = ReadingGains.from_jacobians(jac, xyz, f).offset_covariance(prior)
    n = normals(xyz[:, 0], xyz[:, 1], f)
    e_r, e_p = tangent_frame(xyz[:, 0], xyz[:, 1], f)
    expected = np.zeros_like(cov)
    for k in range(len(idx)):
        for j in range(len(idx)):
            d2 = np.sum((xyz[k, :2] - xyz[j, :2]) ** 2)
            c_n = np.exp(-d2 / (2 * 9.0**2)) * 0.07**2 * MM**2
            c_t = np.exp(-d2 / (2 * 14.0**2)) * 0.12**2 * MM**2 / 2
            c3 = c_n * np.outer(n[k], n[j]) + c_t * (
                np.outer(e_r[k], e_r[j]) + np.outer(e_p[k], e_p[j])
            )
            expected[2 * k : 2 * k + 2, 2 * j : 2 * j + 2] = jac[k] @ c3 @ jac[j].T
    np.testing.assert_allclose(cov, expected, rtol=1e-10, atol=1e-12 * np.abs(expected).max())
    assert np.linalg.eigvalsh(cov).min() > -1e-9 * np.abs(cov).max()


def test_kriging_recovers_normal_motion_beyond_the_basis(qtt):
    # A random normal field with a 10 m correlation length: far beyond Zernike order 6.
    rng = np.random.default_rng(11)
    truth = _field(qtt, rng, normal_mm=0.1, inplane_mm=0.0, length_m=10.0)
    readings = _readings(qtt, truth, rng)
    plain = solve_image_space(readings, qtt["basis"])
    prior = MotionPrior(0.1 * MM, 10.0, 0.0, 10.0)
    kriged = solve_image_space(readings, qtt["basis"], motion_prior=prior)
    e_plain, e_kriged = _error(qtt, truth, plain), _error(qtt, truth, kriged)
    true_rms = _rms(_after_best_fit(qtt, normal_component(truth, qtt["actuators"], qtt["f"])))
    sig = _sigma_after_best_fit(qtt, kriged)
    print(
        f"\nnormal field 0.1 mm, L = 10 m ({true_rms / MM:.3f} mm after best fit): "
        f"modes only {_rms(e_plain) / MM:.4f} mm, with the motion prior "
        f"{_rms(e_kriged) / MM:.4f} mm (sigma {_rms(sig) / MM:.4f} mm, "
        f"chi2 {plain.reduced_chi2:.1f} -> {kriged.reduced_chi2:.2f})"
    )
    assert _rms(e_kriged) < 0.6 * _rms(e_plain)
    assert 0.5 < kriged.reduced_chi2 < 1.5  # the covariance explains the misfit
    # With the right prior the stated sigma is the size of the error.
    assert 0.5 < _rms(sig) / _rms(e_kriged) < 2.0


def test_inplane_motion_is_no_longer_read_as_normal_motion(qtt):
    # In-surface motion with no normal part: the modes-only solve reads it as normal.
    rng = np.random.default_rng(12)
    truth = _field(qtt, rng, normal_mm=0.0, inplane_mm=0.15, length_m=15.0)
    readings = _readings(qtt, truth, rng)
    plain = solve_image_space(readings, qtt["basis"])
    prior = MotionPrior(0.02 * MM, 12.0, 0.15 * MM, 15.0)
    gls = solve_image_space(readings, qtt["basis"], motion_prior=prior)
    e_plain, e_gls = _error(qtt, truth, plain), _error(qtt, truth, gls)
    sig = _sigma_after_best_fit(qtt, gls)
    print(
        f"\nin-surface field 0.15 mm, L = 15 m: normal error modes only "
        f"{_rms(e_plain) / MM:.4f} mm, with the motion prior {_rms(e_gls) / MM:.4f} mm "
        f"(sigma {_rms(sig) / MM:.4f} mm)"
    )
    assert _rms(e_gls) < 0.7 * _rms(e_plain)
    # Not over-confident; conservative, since where in-surface and normal motion
    # cannot be told apart the prior's full normal variance stays.
    assert 0.7 < _rms(sig) / _rms(e_gls) < 5.0


def test_restricted_likelihood_recovers_the_field_size(qtt):
    rng = np.random.default_rng(13)
    truth = _field(qtt, rng, normal_mm=0.08, inplane_mm=0.0, length_m=12.0)
    readings = _readings(qtt, truth, rng)
    a = design_matrix(readings.cameras, readings.xyz_m, qtt["basis"])
    jac = reading_jacobians(readings.cameras, readings.xyz_m)
    gains = ReadingGains.from_jacobians(jac, readings.xyz_m, qtt["f"])
    est = fit_motion_prior(
        a,
        readings.offset_px.reshape(-1),
        np.full(a.shape[0], SIGMA_PX),
        gains,
        start=MotionPrior(0.03 * MM, 6.0, 0.03 * MM, 20.0),
    )
    print(f"\nREML estimate of a 0.08 mm, 12 m normal field: {est.as_dict_mm()}")
    assert 0.08 / 1.5 < est.normal_rms_m / MM < 0.08 * 1.5
    assert 12.0 / 1.5 < est.normal_length_m < 12.0 * 1.5
    assert est.inplane_rms_m < 0.5 * est.normal_rms_m  # none was put in


def test_motion_prior_checks_and_scaling():
    p = MotionPrior.for_aperture(55.0)
    assert (p.normal_rms_m, p.normal_length_m) == pytest.approx((0.05 * MM, 12.0))
    half = MotionPrior.for_aperture(27.5)
    assert half.inplane_length_m == pytest.approx(7.5)
    assert half.inplane_rms_m == pytest.approx(0.05 * MM)
    with pytest.raises(InputError, match="normal_rms_m"):
        MotionPrior(-1e-4)
    with pytest.raises(InputError, match="inplane_length_m"):
        MotionPrior(inplane_length_m=0.0)
    with pytest.raises(InputError, match="radius_m"):
        MotionPrior.for_aperture(float("nan"))


def test_solve_rejects_a_wrong_prior_type(qtt):
    rng = np.random.default_rng(0)
    readings = _readings(qtt, _field(qtt, rng, normal_mm=0, inplane_mm=0, length_m=1), rng)
    with pytest.raises(InputError, match="MotionPrior"):
        solve_image_space(readings, qtt["basis"], motion_prior=(0.1, 10.0))
    # A prior of metres against sigmas of 1e-12 px: no factorisation in double precision.
    with pytest.raises(InputError, match="not positive definite"):
        solve_image_space(
            readings, qtt["basis"], sigma_px=1e-12, motion_prior=MotionPrior(1.0, 1e3, 1.0, 1e3)
        )


def test_a_targets_readings_share_its_setting_error(qtt):
    # Two cameras reading one target: their offsets share the target's setting error
    # (by label, whatever rounding does to the distance of a point to itself).
    xyz = qtt["xyz"]
    _, inverse, counts = np.unique(xyz, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    twice = np.flatnonzero(inverse == np.flatnonzero(counts == 2)[0])
    other = np.flatnonzero(counts[inverse] == 1)[:2]
    idx = np.r_[twice, other]
    assert np.array_equal(xyz[idx[0]], xyz[idx[1]])
    cams = tuple(qtt["cams"][i] for i in idx)
    jac = reading_jacobians(cams, xyz[idx])
    gains = ReadingGains.from_jacobians(jac, xyz[idx], qtt["f"])
    s = 0.03 * MM
    cov = gains.offset_covariance(MotionPrior(0.0, 5.0, 0.0, 5.0, setting_rms_m=s))
    g = gains.normal.reshape(-1, 2)
    np.testing.assert_allclose(cov[0:2, 2:4], s**2 * np.outer(g[0], g[1]), rtol=1e-12)
    np.testing.assert_allclose(cov[4:6, 4:6], s**2 * np.outer(g[2], g[2]), rtol=1e-12)
    assert np.all(cov[0:4, 4:8] == 0.0) and np.all(cov[4:6, 6:8] == 0.0)


def test_mean_and_variance_equal_the_dense_universal_kriging_formulas(qtt):
    # The solve whitens, and the variance with the best fit removed goes through a few
    # rows; here everything is written out densely and compared (the qtt targets sit at
    # actuators, so some points share a target's setting change).
    rng = np.random.default_rng(21)
    keep = rng.choice(len(qtt["xyz"]), 80, replace=False)
    cams = tuple(qtt["cams"][i] for i in keep)
    xyz = qtt["xyz"][keep]
    f = qtt["f"]
    basis = combine(qtt["paraboloid"], zernike_normal_modes(qtt["radius"], 3, focal_length_m=f))
    truth = _field(qtt, rng, normal_mm=0.1, inplane_mm=0.1, length_m=15.0)
    offsets = image_offsets(cams, xyz, truth, rng=rng, sigma_px=SIGMA_PX)
    prior = MotionPrior(0.08 * MM, 14.0, 0.1 * MM, 16.0, setting_rms_m=0.02 * MM)
    sol = solve_image_space(Readings(cams, xyz, offsets, SIGMA_PX), basis, motion_prior=prior)

    a = design_matrix(cams, xyz, basis)
    b = offsets.reshape(-1)
    gains = ReadingGains.from_jacobians(reading_jacobians(cams, xyz), xyz, f)
    s = SIGMA_PX**2 * np.eye(len(b)) + gains.offset_covariance(prior)
    s_inv = np.linalg.inv(s)
    cov_beta = np.linalg.inv(a.T @ s_inv @ a)
    beta = cov_beta @ a.T @ s_inv @ b
    pts = qtt["actuators"][::40]
    d2 = np.sum((pts[:, None, :2] - xyz[None, :, :2]) ** 2, axis=-1)
    # A point at a target shares that target's setting change (0.02 mm) with its readings.
    at_target = (d2 < 1e-6).astype(float)
    assert at_target.any()
    c_point = 0.08**2 * MM**2 * np.exp(-d2 / (2 * 14.0**2)) + (0.02 * MM) ** 2 * at_target
    c = np.repeat(c_point, 2, axis=1) * gains.normal
    h = basis.normal(pts)
    mean = h.T @ beta + c @ s_inv @ (b - a @ beta)
    u = h - a.T @ s_inv @ c.T
    dd = np.sum((pts[:, None, :2] - pts[None, :, :2]) ** 2, axis=-1)
    k = 0.08**2 * MM**2 * np.exp(-dd / (2 * 14.0**2)) + (0.02 * MM) ** 2 * np.eye(len(pts))
    post = k - c @ s_inv @ c.T + u.T @ cov_beta @ u
    r = qtt["paraboloid"].normal(pts)
    proj = np.eye(len(pts)) - np.linalg.pinv(r) @ r
    removed = np.diag(proj @ post @ proj.T)

    np.testing.assert_allclose(sol.normal(pts), mean, rtol=0, atol=1e-4 * np.abs(mean).max())
    np.testing.assert_allclose(
        sol.normal_sigma(pts) ** 2, np.diag(post), rtol=1e-4, atol=1e-6 * np.diag(post).max()
    )
    np.testing.assert_allclose(
        sol.normal_sigma(pts, remove=qtt["paraboloid"]) ** 2,
        removed,
        rtol=1e-4,
        atol=1e-6 * removed.max(),
    )
    # Linear combinations (the best-fit paraboloid's coefficients) from the same dense
    # posterior covariance.
    q = np.linalg.pinv(r.T)
    np.testing.assert_allclose(
        sol.functional_covariance(pts, q),
        q @ post @ q.T,
        rtol=1e-4,
        atol=1e-6 * np.abs(q @ post @ q.T).max(),
    )
    plain = solve_image_space(Readings(cams, xyz, offsets, SIGMA_PX), basis)
    g = basis.normal(pts) @ q.T
    np.testing.assert_allclose(plain.functional_covariance(pts, q), g.T @ plain.covariance @ g)
    with pytest.raises(InputError, match="weights must have shape"):
        sol.functional_covariance(pts, q[:, :-1])


def test_kernel_quadratic_form_beyond_2048_points_is_the_exact_one(qtt):
    # Beyond 2048 points (a qtt epoch's 7680 panel samples) the quadratic form goes
    # through the field's reduced basis; it must equal the exact one.
    rng = np.random.default_rng(5)
    keep = rng.choice(len(qtt["xyz"]), 60, replace=False)
    cams = tuple(qtt["cams"][i] for i in keep)
    xyz = qtt["xyz"][keep]
    basis = qtt["paraboloid"]
    offsets = image_offsets(
        cams,
        xyz,
        _field(qtt, rng, normal_mm=0.1, inplane_mm=0.0, length_m=15.0),
        rng=rng,
        sigma_px=SIGMA_PX,
    )
    sol = solve_image_space(
        Readings(cams, xyz, offsets, SIGMA_PX), basis, motion_prior=MotionPrior(), method="dense"
    )
    r = 53.0 * np.sqrt(rng.uniform(0.0, 1.0, 3000))
    phi = rng.uniform(0.0, 2 * np.pi, 3000)
    xy = np.column_stack([r * np.cos(phi), r * np.sin(phi)])
    q = rng.normal(size=(5, len(xy))) / len(xy)
    exact = sol.kriged._rows_times_kernel(q, xy) @ q.T
    np.testing.assert_allclose(
        sol.kriged._kernel_quadratic(q, xy), exact, atol=1e-5 * np.abs(exact).max()
    )
