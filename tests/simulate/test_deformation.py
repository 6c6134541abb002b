"""Tests of the generic deformation fields."""

import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dishsurf.errors import InputError
from dishsurf.geometry.paraboloid import normals, sag
from dishsurf.simulate.deformation import (
    ConstantPattern,
    NormalField,
    RandomSmoothPattern,
    RigidMotion,
    ScaledField,
    SumField,
    TangentialField,
    ZernikePattern,
    describe,
    from_description,
    in_surface_component,
    normal_component,
    normalisation_sample,
    parse_deformation,
    random_smooth_field,
    rotation_matrix,
)

F = 12.0
R = 20.0


def surface_points(n, radius=R, seed=1):
    rng = np.random.default_rng(seed)
    r = radius * np.sqrt(rng.uniform(0.0, 1.0, n))
    t = rng.uniform(0.0, 2 * np.pi, n)
    x, y = r * np.cos(t), r * np.sin(t)
    return np.column_stack([x, y, sag(x, y, F)])


# ------------------------------------------------------------------------ rigid motion


def test_rigid_motion_matches_scipy_rotation_and_translation():
    pts = surface_points(50)
    rotvec = np.array([0.3, -0.2, 0.7])
    t = np.array([0.01, -0.02, 0.5])
    pivot = np.array([1.0, 2.0, 3.0])
    d = RigidMotion(t, rotvec, pivot).displacement(pts)
    expected = Rotation.from_rotvec(rotvec).apply(pts - pivot) + pivot + t - pts
    np.testing.assert_allclose(d, expected, rtol=0, atol=1e-13)
    np.testing.assert_allclose(
        rotation_matrix(rotvec), Rotation.from_rotvec(rotvec).as_matrix(), atol=1e-15
    )


def test_rigid_motion_small_rotation_keeps_digits():
    # An arcsecond tilt: R - I is computed without cancellation, so the displacement is
    # accurate relative to its own (micrometre) size, which I + K + K^2/2 also gives.
    w = np.array([0.0, 1.0, 0.0]) * math.pi / (180 * 3600)
    pts = np.array([[10.0, 0.0, sag(10.0, 0.0, F)]])
    d = RigidMotion(rotation_rad=w).displacement(pts)[0]
    k = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    series = (k + k @ k / 2 + k @ k @ k / 6) @ pts[0]
    np.testing.assert_allclose(d, series, rtol=1e-12, atol=1e-20)


def test_rigid_pure_translation_and_default_pivot():
    pts = surface_points(10)
    d = RigidMotion((0.0, 0.0, 1e-3)).displacement(pts)
    np.testing.assert_array_equal(d, np.tile([0.0, 0.0, 1e-3], (10, 1)))
    # Rotation about the vertex by default: the vertex does not move.
    d0 = RigidMotion(rotation_rad=(0.1, 0.2, 0.3)).displacement([[0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(d0, [[0.0, 0.0, 0.0]])


def test_rigid_rejects_bad_vectors():
    with pytest.raises(InputError, match="translation_m"):
        RigidMotion((1.0, 2.0))
    with pytest.raises(InputError, match="rotation_rad"):
        RigidMotion(rotation_rad=(np.nan, 0, 0))


# ----------------------------------------------------------------------- normal field


def test_normal_field_is_along_normal_with_pattern_value():
    pts = surface_points(200)
    pattern = ZernikePattern(3, -1, R)
    field = NormalField(2e-4, pattern, focal_length_m=F)
    d = field.displacement(pts)
    n = normals(pts[:, 0], pts[:, 1], F)
    value = 2e-4 * pattern.values(pts[:, 0], pts[:, 1])
    np.testing.assert_allclose(d, value[:, None] * n, rtol=0, atol=1e-18)
    # Parallel to the normal: the cross product vanishes.
    np.testing.assert_allclose(np.cross(d, n), 0.0, atol=1e-18)
    np.testing.assert_allclose(normal_component(field, pts, F), value, atol=1e-18)
    assert np.max(in_surface_component(field, pts, F)) < 1e-18


def test_sum_and_scaled_fields_add():
    pts = surface_points(30)
    a = NormalField(1e-3, ConstantPattern(), focal_length_m=F)
    b = RigidMotion((0.0, 1e-3, 0.0))
    total = SumField((a, ScaledField(b, -2.0)))
    np.testing.assert_allclose(
        total.displacement(pts), a.displacement(pts) - 2.0 * b.displacement(pts), atol=1e-18
    )
    np.testing.assert_array_equal(SumField().displacement(pts), np.zeros_like(pts))
    with pytest.raises(InputError, match="displacement"):
        SumField((a, "not a field"))


def test_field_rejects_bad_points():
    field = NormalField(1e-3, ConstantPattern(), focal_length_m=F)
    with pytest.raises(InputError, match="shape"):
        field.displacement(np.zeros((4, 2)))


# ---------------------------------------------------------------------------- zernike


def test_zernike_orthonormal_on_disc():
    # Gauss-Legendre in rho (weight rho d rho) and a uniform rule in theta are exact for
    # these polynomials up to n = 8, so the Gram matrix is the identity to rounding:
    # tolerance 1e-11.
    radius = 3.0
    nodes, weights = np.polynomial.legendre.leggauss(20)
    rho = 0.5 * (nodes + 1.0)
    w_rho = 0.5 * weights * rho
    n_theta = 40
    theta = 2 * np.pi * np.arange(n_theta) / n_theta
    rr, tt = np.meshgrid(rho * radius, theta, indexing="ij")
    w = (w_rho[:, None] * np.full(n_theta, 2 * np.pi / n_theta)[None, :]) / np.pi
    modes = [(n, m) for n in range(9) for m in range(-n, n + 1, 2)]
    values = np.array(
        [ZernikePattern(n, m, radius).values(rr * np.cos(tt), rr * np.sin(tt)) for n, m in modes]
    )
    gram = np.einsum("aij,bij,ij->ab", values, values, w)
    np.testing.assert_allclose(gram, np.eye(len(modes)), atol=1e-11)


def test_zernike_known_values_and_validation():
    # Defocus sqrt3 (2 rho^2 - 1); tilt 2 rho cos theta.
    z = ZernikePattern(2, 0, 2.0)
    assert z.values(0.0, 0.0) == pytest.approx(-math.sqrt(3))
    assert ZernikePattern(1, 1, 2.0).values(1.0, 0.0) == pytest.approx(1.0)
    assert ZernikePattern(1, -1, 2.0).values(0.0, 1.0) == pytest.approx(1.0)
    for n, m in [(2, 1), (1, 3), (-1, 1)]:
        with pytest.raises(InputError, match="Zernike"):
            ZernikePattern(n, m, 1.0)
    with pytest.raises(InputError, match="radius_m"):
        ZernikePattern(2, 0, 0.0)


# ---------------------------------------------------------------------- random fields


def test_random_normal_rms_exact_on_sample_and_close_on_fresh_sample():
    field = random_smooth_field(
        np.random.default_rng(3), rms_m=3e-4, correlation_length_m=4.0, radius_m=R, focal_length_m=F
    )
    x, y = normalisation_sample(R)
    pts = np.column_stack([x, y, sag(x, y, F)])
    rms = np.sqrt(np.mean(normal_component(field, pts, F) ** 2))
    assert rms == pytest.approx(3e-4, rel=1e-12)
    fresh = surface_points(40_000, seed=11)
    rms_fresh = np.sqrt(np.mean(normal_component(field, fresh, F) ** 2))
    assert rms_fresh == pytest.approx(3e-4, rel=0.03)


@pytest.mark.parametrize("components", ["tangential", "3d"])
def test_random_tangential_and_3d_rms_per_component_set(components):
    field = random_smooth_field(
        np.random.default_rng(4),
        rms_m=2e-4,
        correlation_length_m=5.0,
        radius_m=R,
        focal_length_m=F,
        components=components,
    )
    x, y = normalisation_sample(R)
    pts = np.column_stack([x, y, sag(x, y, F)])
    tang = np.sqrt(np.mean(in_surface_component(field, pts, F) ** 2))
    norm = np.sqrt(np.mean(normal_component(field, pts, F) ** 2))
    assert tang == pytest.approx(2e-4, rel=1e-12)
    if components == "3d":
        assert norm == pytest.approx(2e-4, rel=1e-12)
    else:
        assert norm < 1e-12 * 2e-4


def test_tangential_field_has_no_normal_component():
    pts = surface_points(500)
    field = TangentialField(
        1e-3, ZernikePattern(2, 2, R), 2e-3, ZernikePattern(3, 1, R), focal_length_m=F
    )
    d = field.displacement(pts)
    dn = normal_component(field, pts, F)
    assert np.max(np.abs(dn)) <= 1e-12 * np.max(np.linalg.norm(d, axis=1))
    np.testing.assert_allclose(
        in_surface_component(field, pts, F), np.linalg.norm(d, axis=1), rtol=1e-12
    )


def test_random_field_correlation_length():
    # Stated covariance exp(-d^2 / 2L^2): 0.61 at d = L, 0.14 at d = 2L. One draw of 200
    # modes scatters by ~1/sqrt(2M) = 0.05 around it, so average 8 draws; tolerance 0.08.
    length = 2.0
    rng = np.random.default_rng(5)
    base = surface_points(4000, radius=15.0, seed=6)[:, :2]
    corr = {1.0: [], 2.0: []}
    for _ in range(8):
        p = RandomSmoothPattern.draw(rng, correlation_length_m=length, radius_m=15.0)
        f0 = p.values(base[:, 0], base[:, 1])
        direction = rng.uniform(0, 2 * np.pi, base.shape[0])
        for mult in corr:
            shifted = base + mult * length * np.column_stack([np.cos(direction), np.sin(direction)])
            f1 = p.values(shifted[:, 0], shifted[:, 1])
            corr[mult].append(np.mean(f0 * f1) / np.mean(f0 * f0))
    assert np.mean(corr[1.0]) == pytest.approx(math.exp(-0.5), abs=0.08)
    assert np.mean(corr[2.0]) == pytest.approx(math.exp(-2.0), abs=0.08)


def test_random_field_deterministic_for_seed():
    kwargs = dict(rms_m=1e-4, correlation_length_m=3.0, radius_m=R, focal_length_m=F)
    pts = surface_points(100)
    a = random_smooth_field(np.random.default_rng(9), components="3d", **kwargs)
    b = random_smooth_field(np.random.default_rng(9), components="3d", **kwargs)
    c = random_smooth_field(np.random.default_rng(10), components="3d", **kwargs)
    np.testing.assert_array_equal(a.displacement(pts), b.displacement(pts))
    assert not np.allclose(a.displacement(pts), c.displacement(pts))


def test_random_field_is_smooth():
    # The gradient RMS of this covariance is sqrt(2) rms / L; finite differences over
    # h = L/1000 stay under a few times that, and halving h changes the slope by O(h^2).
    rms, length = 1e-3, 4.0
    p = RandomSmoothPattern.draw(np.random.default_rng(12), correlation_length_m=length, radius_m=R)
    xy = surface_points(2000)[:, :2]
    h = length / 1000

    def slope(step):
        return (p.values(xy[:, 0] + step, xy[:, 1]) - p.values(xy[:, 0] - step, xy[:, 1])) / (
            2 * step
        )

    g1, g2 = rms * slope(h), rms * slope(h / 2)
    assert np.max(np.abs(g1)) < 6 * rms / length
    assert np.sqrt(np.mean(g1**2)) == pytest.approx(rms / length, rel=0.35)
    assert np.max(np.abs(g1 - g2)) < 1e-4 * rms / length


def test_random_field_rejects_bad_options():
    rng = np.random.default_rng(0)
    ok = dict(rms_m=1e-4, correlation_length_m=3.0, radius_m=R, focal_length_m=F)
    with pytest.raises(InputError, match="components"):
        random_smooth_field(rng, components="axial", **ok)
    with pytest.raises(InputError, match="correlation_length_m"):
        random_smooth_field(rng, **{**ok, "correlation_length_m": -1.0})
    with pytest.raises(InputError, match="rng"):
        random_smooth_field(42, **ok)


# ---------------------------------------------------------------------- specs and truth


def test_parse_round_trip_through_describe_and_json():
    specs = [
        "normal:rms_mm=0.3,corr_m=15",
        "tangential:rms_mm=0.2,corr_m=15",
        "zernike:n=2,m=0,rms_mm=0.5",
        "rigid:dx_mm=0,dy_mm=0,dz_mm=1,rx_arcsec=0,ry_arcsec=2,rz_arcsec=0",
        "none",
    ]
    field = parse_deformation(specs, focal_length_m=F, radius_m=R, rng=np.random.default_rng(1))
    desc = describe(field)
    kinds = [d["kind"] for d in desc["parameters"]["fields"]]
    assert kinds == ["normal", "tangential", "normal", "rigid"]
    normal, tangential, zernike, rigid = desc["parameters"]["fields"]
    assert normal["parameters"]["amplitude_m"] == pytest.approx(3e-4)
    assert normal["parameters"]["pattern"]["parameters"]["correlation_length_m"] == 15.0
    assert tangential["parameters"]["radial_amplitude_m"] == pytest.approx(2e-4 / math.sqrt(2))
    assert zernike["parameters"]["pattern"]["parameters"]["n"] == 2
    assert zernike["parameters"]["amplitude_m"] == pytest.approx(5e-4)
    assert rigid["parameters"]["translation_m"] == pytest.approx([0.0, 0.0, 1e-3])
    assert rigid["parameters"]["rotation_rad"][1] == pytest.approx(2 * math.pi / (180 * 3600))
    rebuilt = from_description(json.loads(json.dumps(desc)))
    pts = surface_points(300)
    np.testing.assert_array_equal(rebuilt.displacement(pts), field.displacement(pts))


def test_parse_single_and_empty():
    rng = np.random.default_rng(0)
    one = parse_deformation(["zernike:n=1,m=1,rms_mm=1"], focal_length_m=F, radius_m=R, rng=rng)
    assert isinstance(one, NormalField)
    assert one.pattern == ZernikePattern(1, 1, R)
    for specs in ([], ["none"]):
        empty = parse_deformation(specs, focal_length_m=F, radius_m=R, rng=rng)
        assert empty == SumField()


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("wobble:rms_mm=1", "accepted: none, normal"),
        ("normal:rms_mm=1,corr_m=2,sigma=3", "accepted: rms_mm, corr_m"),
        ("normal:rms_mm=1", "needs corr_m"),
        ("normal:rms_mm=x,corr_m=2", "must be a number"),
        ("normal:rms_mm=-1,corr_m=2", "non-negative"),
        ("zernike:n=2.5,m=0,rms_mm=1", "integer"),
        ("zernike:n=2,m=1,rms_mm=1", "Zernike"),
        ("rigid:dz_mm", "needs a value"),
        ("rigid:dz_mm=1,dz_mm=2", "twice"),
        ("rigid:dz_mm=inf", "finite"),
        ("none:x=1", "accepted: none"),
    ],
)
def test_parse_rejects_bad_specs(spec, message):
    with pytest.raises(InputError, match=message):
        parse_deformation([spec], focal_length_m=F, radius_m=R, rng=np.random.default_rng(0))


def test_parse_rejects_bare_string():
    with pytest.raises(InputError, match="list"):
        parse_deformation("none", focal_length_m=F, radius_m=R, rng=np.random.default_rng(0))


def test_from_description_rejects_unknown_kind():
    with pytest.raises(InputError, match="accepted"):
        from_description({"kind": "warp", "parameters": {}})


def test_random_pattern_values_are_the_formula_whatever_was_asked_before():
    # The cosine sums are remembered by a digest of modes and points: asking for other
    # points of the same count, other modes on the same points, or the first again
    # must each give the formula's values (and what is handed back is the caller's).
    rng = np.random.default_rng(21)
    p = RandomSmoothPattern.draw(rng, correlation_length_m=3.0, radius_m=R)
    q = RandomSmoothPattern(p.wavevectors_per_m, p.phases_rad + 0.5, p.scale, 3.0)
    a, b = surface_points(1500, seed=2)[:, :2], surface_points(1500, seed=3)[:, :2]

    def formula(pattern, xy):
        arg = xy @ pattern.wavevectors_per_m.T + pattern.phases_rad
        return pattern.scale * np.sqrt(2.0 / len(pattern.phases_rad)) * np.cos(arg).sum(axis=1)

    for pattern, xy in ((p, a), (p, b), (q, a), (p, a), (q, b)):
        got = pattern.values(xy[:, 0], xy[:, 1])
        np.testing.assert_allclose(got, formula(pattern, xy), rtol=0, atol=1e-12)
        got[:] = 0.0  # the caller's own array: the next call must not see this
    np.testing.assert_allclose(p.values(a[:, 0], a[:, 1]), formula(p, a), rtol=0, atol=1e-12)
