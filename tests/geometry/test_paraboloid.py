import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize_scalar

from dishsurf.geometry import paraboloid as pb


def brute_force_distance(point, f):
    """Distance to the paraboloid by a bounded 1-D search in the meridian plane."""
    r, z = np.hypot(point[0], point[1]), point[2]

    def d2(rho):
        # The distance itself, not its square: at a zero minimum it is V-shaped,
        # which the bounded search resolves to machine precision.
        return np.hypot(rho - r, rho * rho / (4 * f) - z)

    # Coarse scan for the basin, then a bounded refinement: no closed form used.
    # The foot radius is below r + 2 sqrt(F |z|) + 4F (it lies inside the circle
    # through the point centred on the surface point below it).
    reach = 2 * r + 4 * f + 4 * np.sqrt(f * abs(z))
    grid = np.linspace(-reach, reach, 40001)
    k = int(np.argmin(d2(grid)))
    h = grid[1] - grid[0]
    # Search the offset from the best grid node: Brent's tolerance is relative to |x|.
    res = minimize_scalar(
        lambda u: d2(grid[k] + u), bounds=(-h, h), method="bounded", options={"xatol": 1e-15}
    )
    return res.fun


def test_sag_and_normals_follow_the_convention():
    f = 36.3
    assert pb.sag(55.0, 0.0, f) == pytest.approx(55.0**2 / (4 * f))
    n = pb.normals(10.0, 0.0, f)
    assert np.linalg.norm(n) == pytest.approx(1.0)
    assert n[2] > 0 and n[0] < 0  # toward the focus, tilted inward
    # Normal is perpendicular to the surface tangent along x.
    tangent = np.array([1.0, 0.0, 10.0 / (2 * f)])
    assert abs(n @ tangent) < 1e-15


def test_deviation_conversions_are_inverse_and_match_geometry():
    f, r, dn = 36.3, 50.0, 1e-3
    dz = pb.axial_from_normal(dn, r, f)
    assert dz == pytest.approx(dn * np.sqrt(1 + r**2 / (4 * f * f)))
    assert pb.normal_from_axial(dz, r, f) == pytest.approx(dn)
    assert pb.half_path_from_normal(dn, r, f) == pytest.approx(dn / np.sqrt(1 + r**2 / (4 * f * f)))
    # An axial shift dz of a surface point is dz * cos(tilt) along the normal, to
    # first order: the curvature term is ~ dz^2 sin^2 / (2 * radius of curvature).
    p = np.array([[r, 0.0, pb.sag(r, 0.0, f) + dz]])
    assert pb.normal_distance(p, f)[0] == pytest.approx(dn, abs=1e-8)  # m


@settings(max_examples=200, deadline=None)
@given(
    f=st.floats(1.0, 100.0),
    r=st.floats(0.0, 300.0),
    dz=st.floats(-50.0, 50.0),
)
def test_foot_point_matches_brute_force(f, r, dz):
    z = r * r / (4 * f) + dz
    point = np.array([r * 0.6, r * 0.8, z])
    dn, foot, n = pb.normal_distance(point[None, :], f, return_foot=True)
    assert foot[0, 2] == pytest.approx(pb.sag(foot[0, 0], foot[0, 1], f), rel=1e-12, abs=1e-12)
    brute = brute_force_distance(point, f)
    # The search resolves ~1e-10 m; the closed form is never farther than it finds.
    assert abs(dn[0]) == pytest.approx(brute, rel=1e-9, abs=1e-10 * max(1.0, z, r))  # m
    assert abs(dn[0]) <= brute * (1 + 1e-12) + 1e-12
    # The foot is where the offset is along the normal.
    offset = point - foot[0]
    assert np.linalg.norm(np.cross(offset, n[0])) <= 1e-7 * max(1.0, np.linalg.norm(offset))


def test_sign_is_positive_toward_the_focus():
    f = 10.0
    pts = np.array([[3.0, 4.0, pb.sag(3.0, 4.0, f) + 0.01], [3.0, 4.0, pb.sag(3.0, 4.0, f) - 0.01]])
    d = pb.normal_distance(pts, f)
    assert d[0] > 0 > d[1]


def test_points_beyond_the_centre_of_curvature():
    # On the axis above 2F there are three stationary points; the nearest is off-axis.
    f = 1.0
    d = pb.normal_distance(np.array([[1e-9, 0.0, 5.0]]), f)[0]
    rho = np.sqrt(4 * f * (5.0 - 2 * f))  # foot radius from the cubic with r -> 0
    expected = np.hypot(rho, rho * rho / (4 * f) - 5.0)
    assert d == pytest.approx(expected, rel=1e-9)


def test_vectorised_over_ten_million_points_is_practical():
    # Correctness at scale (the speed goal lives in benchmarks/): no NaN, tiny residual.
    rng = np.random.default_rng(1)
    n = 10**7 // 4
    x, y = rng.uniform(-55, 55, (2, n))
    dn = rng.uniform(-5e-3, 5e-3, n)
    pts = np.column_stack([x, y, pb.sag(x, y, 36.3)]) + dn[:, None] * pb.normals(x, y, 36.3)
    d = pb.normal_distance(pts, 36.3)
    assert np.max(np.abs(d - dn)) < 1e-11  # m
