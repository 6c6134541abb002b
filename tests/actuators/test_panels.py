"""The panel model and the stroke solve on the QTT layout (2048 actuators, 1920 panels)."""

import csv
import time

import numpy as np
import pytest
from scipy.sparse.linalg import lsqr

from dishsurf.actuators import (
    actuator_axes,
    actuator_normals,
    influence_matrix,
    locate,
    panel_surface,
    solve_strokes,
    stroke_for_deviation,
    stroke_table,
    write_stroke_csv,
)
from dishsurf.errors import InputError
from dishsurf.geometry.layout import PanelLayout
from dishsurf.telescope import load_telescope


@pytest.fixture(scope="module")
def qtt():
    t = load_telescope("qtt")
    return t.layout, t.focal_length_m


def panel_points(layout, per_panel, rng, *, panels=None, margin=0.02):
    """``per_panel`` random points inside each panel (away from its edges)."""
    p = layout.panels
    idx = np.repeat(np.arange(len(p)) if panels is None else np.asarray(panels), per_panel)
    u = rng.uniform(margin, 1 - margin, idx.size)
    v = rng.uniform(margin, 1 - margin, idx.size)
    r = p.r_inner_m[idx] + u * (p.r_outer_m[idx] - p.r_inner_m[idx])
    phi = p.phi_start_rad[idx] + v * (p.phi_end_rad[idx] - p.phi_start_rad[idx])
    return np.column_stack([r * np.cos(phi), r * np.sin(phi)]), idx, u, v


def polar(r, phi):
    return np.column_stack([np.atleast_1d(r * np.cos(phi)), np.atleast_1d(r * np.sin(phi))])


# --------------------------------------------------------------------------------------
# locate and the influence matrix


def test_locate_finds_panels_at_known_places(qtt):
    layout, _ = qtt
    p = layout.panels
    rng = np.random.default_rng(1)
    k = rng.choice(len(p), 200, replace=False)
    r = 0.5 * (p.r_inner_m[k] + p.r_outer_m[k])
    phi = 0.5 * (p.phi_start_rad[k] + p.phi_end_rad[k])
    panel, u, v = locate(layout, polar(r, phi))
    assert panel.tolist() == k.tolist()
    np.testing.assert_allclose(u, 0.5, atol=1e-12)
    np.testing.assert_allclose(v, 0.5, atol=1e-12)

    # Ring 3 (32 panels): 0.3 of the way out, 0.25 of the way across panel 5.
    r3 = 13.65 + 0.3 * (15.95 - 13.65)
    phi3 = (5 + 0.25) * 2 * np.pi / 32
    panel, u, v = locate(layout, polar(r3, phi3))
    assert p.ring[panel[0]] == 3 and p.index_in_ring[panel[0]] == 5
    assert u[0] == pytest.approx(0.3) and v[0] == pytest.approx(0.25)

    # A boundary belongs to the outer ring, the outermost one to the last ring; just
    # below 2 pi is the last panel of its ring.
    panel, u, _ = locate(layout, polar(np.array([8.65, 55.0, 30.0]), np.array([0.1, 0.1, -1e-9])))
    assert p.ring[panel].tolist() == [1, 19, 9]
    np.testing.assert_allclose(u[:2], [0.0, 1.0], atol=1e-12)
    assert p.index_in_ring[panel[2]] == 127

    # Off the panelled area: the hub, beyond the rim, not finite.
    off = np.array([[0.0, 0.0], [5.99, 0.0], [0.0, 55.01], [np.nan, 10.0]])
    panel, u, v = locate(layout, off)
    assert panel.tolist() == [-1, -1, -1, -1]
    assert np.isnan(u).all() and np.isnan(v).all()


def test_locate_with_an_azimuth_offset():
    layout = PanelLayout((1.0, 2.0, 3.0), (4, 8), azimuth_offset_rad=0.3)
    # Just after the offset is panel 0 of ring 0; just before it the last panel.
    panel, _, v = locate(layout, polar(np.array([1.5, 1.5, 2.5]), np.array([0.31, 0.29, 0.3])))
    assert layout.panels.index_in_ring[panel].tolist() == [0, 3, 0]
    assert v[2] == pytest.approx(0.0, abs=1e-12)
    assert v[1] == pytest.approx(1 - 0.01 / (np.pi / 2), abs=1e-12)


def test_influence_rows_are_bilinear_weights_of_the_four_corners(qtt):
    layout, f = qtt
    xy, idx, u, v = panel_points(layout, 3, np.random.default_rng(2))
    g = influence_matrix(layout, f, np.vstack([xy, [[0.0, 0.0], [70.0, 0.0]]]))
    assert g.shape == (len(xy) + 2, 2048)
    counts = np.diff(g.indptr)
    assert (counts[:-2] == 4).all() and (counts[-2:] == 0).all()
    np.testing.assert_allclose(np.asarray(g.sum(axis=1)).ravel()[:-2], 1.0, atol=1e-14)
    # The four columns are the panel's corners, with the weights of (u, v).
    i = 123
    corners = layout.panels.corners[idx[i]]
    expected = [(1 - u[i]) * (1 - v[i]), (1 - u[i]) * v[i], u[i] * v[i], u[i] * (1 - v[i])]
    np.testing.assert_allclose(g[i, corners].toarray().ravel(), expected, atol=1e-12)


def test_influence_at_a_corner_and_with_tilted_axes(qtt):
    layout, f = qtt
    act = layout.actuators
    j = 700
    g = influence_matrix(layout, f, polar(act.radius_m[j], act.azimuth_rad[j]))
    # At the corner only its actuator moves the surface (to round-off in u, v).
    row = g.toarray().ravel()
    assert row[j] == pytest.approx(1.0, abs=1e-12)
    assert np.abs(np.delete(row, j)).max() < 1e-12
    # Axes 0.5 deg off the normal (toward the azimuth direction): a . n = cos 0.5 deg
    # everywhere, so the rows sum to it.
    n = actuator_normals(layout, f)
    tangent = np.column_stack([-np.sin(act.azimuth_rad), np.cos(act.azimuth_rad), 0 * act.radius_m])
    tilt = np.radians(0.5)
    axes = np.cos(tilt) * n + np.sin(tilt) * tangent
    xy, _, _, _ = panel_points(layout, 2, np.random.default_rng(3))
    g = influence_matrix(layout, f, xy, axes=axes)
    np.testing.assert_allclose(np.asarray(g.sum(axis=1)).ravel(), np.cos(tilt), atol=1e-12)
    # Axial axes: a . n is the cosine of the normal's angle to the axis at the corner.
    g = influence_matrix(
        layout,
        f,
        polar(act.radius_m[j], act.azimuth_rad[j]),
        axes=actuator_axes(layout, f, axis="axial"),
    )
    assert g[0, j] == pytest.approx(n[j, 2])
    with pytest.raises(InputError):
        influence_matrix(layout, f, xy, axes=tangent)
    with pytest.raises(InputError):
        influence_matrix(layout, f, xy[:, :1])


def test_panel_surface_is_influence_times_strokes(qtt):
    layout, f = qtt
    rng = np.random.default_rng(4)
    xy, _, _, _ = panel_points(layout, 1, rng)
    s = rng.normal(0, 1e-3, 2048)
    np.testing.assert_allclose(panel_surface(layout, f, s, xy), influence_matrix(layout, f, xy) @ s)
    # Equal strokes lift every panel uniformly.
    np.testing.assert_allclose(panel_surface(layout, f, np.full(2048, 2e-3), xy), 2e-3, rtol=1e-12)
    with pytest.raises(InputError):
        panel_surface(layout, f, s[:-1], xy)


# --------------------------------------------------------------------------------------
# the solve


def test_deviation_made_by_strokes_is_cancelled(qtt):
    layout, f = qtt
    rng = np.random.default_rng(5)
    xy, _, _, _ = panel_points(layout, 20, rng)
    s_true = rng.normal(0.0, 1e-3, 2048)
    d = -(influence_matrix(layout, f, xy) @ s_true)
    sol = solve_strokes(layout, f, xy, d)
    assert sol.determined.all() and not sol.clipped.any()
    err = np.max(np.abs(sol.strokes_m - s_true))
    print(f"\nexact case: max stroke error {err:.2e} m, rms after {sol.rms_after_m:.2e} m")
    assert err < 1e-9
    assert sol.rms_before_m == pytest.approx(np.sqrt(np.mean(d**2)))
    assert sol.rms_after_m < 1e-12
    np.testing.assert_allclose(sol.residual_m, 0.0, atol=1e-11)
    assert np.isnan(sol.sigma_m).all()


def test_undetermined_actuators_follow_their_neighbours(qtt):
    layout, f = qtt
    p = layout.panels
    rng = np.random.default_rng(6)
    # A hole: panels 40-49 of rings 10-12 carry no points.
    hole = (p.ring >= 10) & (p.ring <= 12) & (p.index_in_ring >= 40) & (p.index_in_ring < 50)
    xy, _, _, _ = panel_points(layout, 12, rng, panels=np.flatnonzero(~hole))
    s_true = rng.normal(0.0, 1e-3, 2048)
    d = -(influence_matrix(layout, f, xy) @ s_true)
    sol = solve_strokes(layout, f, xy, d)
    touched = np.unique(p.corners[~hole])
    assert sol.determined.tolist() == np.isin(np.arange(2048), touched).tolist()
    free = np.flatnonzero(~sol.determined)
    assert len(free) == 2 * 9  # boundaries 11 and 12, the hole's inner azimuths
    err = np.max(np.abs(sol.strokes_m[sol.determined] - s_true[sol.determined]))
    assert err < 1e-9
    # Free strokes are finite and lie within their neighbours' range (a smooth
    # extension: first differences with a small ridge toward zero).
    assert np.isfinite(sol.strokes_m[free]).all()
    edges = np.concatenate(
        [p.corners[:, [0, 1]], p.corners[:, [1, 2]], p.corners[:, [2, 3]], p.corners[:, [3, 0]]]
    )
    for j in free:
        nb = np.unique(np.concatenate([edges[edges[:, 0] == j, 1], edges[edges[:, 1] == j, 0]]))
        lo, hi = sol.strokes_m[nb].min(), sol.strokes_m[nb].max()
        assert min(lo, 0.0) - 1e-12 <= sol.strokes_m[j] <= max(hi, 0.0) + 1e-12
    # A uniform lift stays uniform across the hole (up to the ridge).
    flat = solve_strokes(layout, f, xy, np.full(len(xy), -1e-3))
    np.testing.assert_allclose(flat.strokes_m[free], 1e-3, rtol=1e-3)
    table = stroke_table(layout, sol, limits_m=(-15e-3, 15e-3))
    assert [table.flags[j] for j in free] == ["undetermined"] * len(free)
    assert sum(1 for fl in table.flags if fl) == len(free)


def zernike_raw(xy):
    rho = np.hypot(xy[:, 0], xy[:, 1]) / 55.0
    phi = np.arctan2(xy[:, 1], xy[:, 0])
    return (
        1.0 * rho**2 * np.cos(2 * phi)  # astigmatism
        + 0.7 * (3 * rho**3 - 2 * rho) * np.sin(phi)  # coma
        + 0.5 * rho**3 * np.cos(3 * phi)  # trefoil
        + 0.6 * (6 * rho**4 - 6 * rho**2 + 1)  # spherical
        + 0.3 * rho**4 * np.cos(4 * phi + 0.4)  # tetrafoil
    )


def zernike_like(xy, rms_m):
    z = zernike_raw(xy)
    return rms_m * (z - z.mean()) / z.std()


def test_smooth_deviation_leaves_the_bilinear_fitting_error(qtt):
    layout, f = qtt
    xy, _, _, _ = panel_points(layout, 20, np.random.default_rng(7), margin=0.0)
    z = zernike_raw(xy)
    mean, scale = z.mean(), 0.5e-3 / z.std()
    d = (z - mean) * scale
    sol = solve_strokes(layout, f, xy, d)
    print(
        f"\nsmooth 0.5 mm field, 20 points/panel: rms before {sol.rms_before_m * 1e3:.4f} mm, "
        f"after {sol.rms_after_m * 1e6:.3f} um (peak {np.abs(sol.residual_m).max() * 1e6:.2f} um)"
    )
    assert sol.rms_before_m == pytest.approx(0.5e-3, rel=1e-9)
    # Bilinear panels follow a smooth field to a few um out of 500 um...
    assert sol.rms_after_m < 0.01 * sol.rms_before_m
    # ...and what is left is the model's own least-squares fitting error: an
    # independent iterative least-squares fit leaves the same residual.
    g = influence_matrix(layout, f, xy)
    s_ls = lsqr(g, -d, atol=1e-14, btol=1e-14, iter_lim=20000)[0]
    np.testing.assert_allclose(sol.residual_m, d + g @ s_ls, atol=1e-9)
    # The strokes cancel the field at the corners, to the fitting error.
    act = layout.actuators
    at_corners = (zernike_raw(polar(act.radius_m, act.azimuth_rad)) - mean) * scale
    miss = np.abs(sol.strokes_m + at_corners).max()
    print(f"largest corner miss {miss * 1e6:.2f} um")
    assert miss < 10e-6


def test_strokes_beyond_the_limits_are_bounded_and_flagged(qtt):
    layout, f = qtt
    rng = np.random.default_rng(8)
    xy, _, _, _ = panel_points(layout, 20, rng)
    s_true = rng.normal(0.0, 1e-3, 2048)
    over = rng.choice(2048, 12, replace=False)
    s_true[over] = np.where(rng.random(12) < 0.5, -20e-3, 20e-3)
    g = influence_matrix(layout, f, xy)
    d = -(g @ s_true)
    limits = (-15e-3, 15e-3)
    sol = solve_strokes(layout, f, xy, d, limits_m=limits)
    assert np.flatnonzero(sol.clipped).tolist() == sorted(over.tolist())
    assert np.all(np.abs(sol.strokes_m) <= 15e-3)
    np.testing.assert_allclose(np.abs(sol.strokes_m[over]), 15e-3, rtol=0, atol=1e-15)
    # The bounded solve lets the neighbours take up part of what the limited actuators
    # cannot do: better than clipping the exact strokes.
    clipped_rms = np.sqrt(np.mean((d + g @ np.clip(s_true, *limits)) ** 2))
    print(f"\nbounded rms {sol.rms_after_m * 1e6:.2f} um, clipping {clipped_rms * 1e6:.2f} um")
    assert sol.rms_after_m < 0.95 * clipped_rms
    table = stroke_table(layout, sol, limits_m=limits)
    assert all(table.flags[j] == "clipped" for j in over)


def test_sigma_shrinks_with_more_points_and_matches_monte_carlo(qtt):
    layout, f = qtt
    rng = np.random.default_rng(9)
    noise = 30e-6
    sig = {}
    for k in (5, 20):
        xy, _, _, _ = panel_points(layout, k, rng)
        sol = solve_strokes(layout, f, xy, np.zeros(len(xy)), sigma_m=np.full(len(xy), noise))
        sig[k] = sol.sigma_m
    ratio = np.median(sig[20] / sig[5])
    print(
        f"\nstroke sigma, median: 5 points/panel {np.median(sig[5]) * 1e6:.2f} um, "
        f"20 points/panel {np.median(sig[20]) * 1e6:.2f} um (ratio {ratio:.3f})"
    )
    assert 0.4 < ratio < 0.6  # ~ sqrt(5 / 20)
    assert np.all(sig[20] < sig[5] * 1.05)
    # The propagated sigma is the spread of the strokes under that noise.
    draws = np.array(
        [solve_strokes(layout, f, xy, rng.normal(0.0, noise, len(xy))).strokes_m for _ in range(60)]
    )
    mc = draws.std(axis=0, ddof=1)
    assert 0.9 < np.median(mc / sig[20]) < 1.1
    # Weights that are not 1 / sigma**2 still propagate (sandwich): doubling all
    # weights changes nothing.
    sol_w = solve_strokes(
        layout,
        f,
        xy,
        np.zeros(len(xy)),
        sigma_m=np.full(len(xy), noise),
        weights=np.full(len(xy), 2.0),
    )
    np.testing.assert_allclose(sol_w.sigma_m, sig[20], rtol=1e-6)


def test_full_dish_with_forty_thousand_points(qtt):
    layout, f = qtt
    rng = np.random.default_rng(10)
    r = np.sqrt(rng.uniform(6.0**2, 55.0**2, 40_000))
    xy = polar(r, rng.uniform(0, 2 * np.pi, r.size))
    d = zernike_like(xy, 0.5e-3) + rng.normal(0, 20e-6, r.size)
    t0 = time.perf_counter()
    sol = solve_strokes(layout, f, xy, d)
    dt = time.perf_counter() - t0
    t0 = time.perf_counter()
    sol_s = solve_strokes(layout, f, xy, d, sigma_m=np.full(r.size, 20e-6))
    dt_s = time.perf_counter() - t0
    print(
        f"\n40000 points, 2048 actuators: solve {dt * 1e3:.0f} ms, with sigma {dt_s * 1e3:.0f} ms;"
        f" rms {sol.rms_before_m * 1e3:.3f} -> {sol.rms_after_m * 1e6:.2f} um,"
        f" {int((~sol.determined).sum())} undetermined"
    )
    assert sol.rms_after_m < 25e-6  # the noise plus the bilinear fitting error
    np.testing.assert_allclose(sol_s.strokes_m, sol.strokes_m, atol=1e-12)
    assert np.all(np.isfinite(sol_s.sigma_m[sol.determined]))


def test_solve_rejects_bad_input(qtt):
    layout, f = qtt
    xy = polar(np.array([10.0, 20.0]), np.array([0.1, 0.2]))
    with pytest.raises(InputError):
        solve_strokes(layout, f, xy, [0.0])
    with pytest.raises(InputError):
        solve_strokes(layout, f, xy, [0.0, np.nan])
    with pytest.raises(InputError):
        solve_strokes(layout, f, xy, [0.0, 0.0], weights=[1.0, -1.0])
    with pytest.raises(InputError):
        solve_strokes(layout, f, xy, [0.0, 0.0], regularisation=0.0)
    with pytest.raises(InputError):
        solve_strokes(layout, f, [[0.0, 0.0]], [1e-3])


# --------------------------------------------------------------------------------------
# corrections


def test_stroke_for_deviation_with_a_tilted_axis():
    tilt = np.radians(0.5)
    n = np.array([0.0, -0.3, 1.0]) / np.hypot(0.3, 1.0)
    side = np.array([1.0, 0.0, 0.0])
    axis = np.cos(tilt) * n + np.sin(tilt) * side
    dn = np.array([1e-3, -0.4e-3, 0.0])
    s = stroke_for_deviation(dn, axis, n)
    np.testing.assert_allclose(s, -dn / np.cos(tilt), rtol=1e-14)
    assert s[0] < -1e-3  # a tilted axis needs a longer stroke
    # Vectorised over axes and normals.
    s2 = stroke_for_deviation(dn, np.tile(axis, (3, 1)), np.tile(n, (3, 1)))
    np.testing.assert_allclose(s2, s)
    with pytest.raises(InputError):
        stroke_for_deviation(1e-3, side, n)


def test_tilted_axes_in_the_solve_give_longer_strokes(qtt):
    layout, f = qtt
    act = layout.actuators
    n = actuator_normals(layout, f)
    tangent = np.column_stack([-np.sin(act.azimuth_rad), np.cos(act.azimuth_rad), 0 * act.radius_m])
    tilt = np.radians(0.5)
    axes = np.cos(tilt) * n + np.sin(tilt) * tangent
    rng = np.random.default_rng(11)
    xy, _, _, _ = panel_points(layout, 8, rng)
    s_normal = rng.normal(0.0, 1e-3, 2048)
    d = -(influence_matrix(layout, f, xy) @ s_normal)
    sol = solve_strokes(layout, f, xy, d, axes=axes)
    corner_dn = -s_normal  # the deviation at each corner
    np.testing.assert_allclose(sol.strokes_m, stroke_for_deviation(corner_dn, axes, n), atol=1e-9)
    table = stroke_table(layout, sol, limits_m=(-15e-3, 15e-3))
    np.testing.assert_allclose(table.deviation_mm, corner_dn * 1e3, atol=1e-6)


def test_stroke_table_and_csv(qtt, tmp_path):
    layout, f = qtt
    rng = np.random.default_rng(12)
    xy, _, _, _ = panel_points(layout, 10, rng)
    s_true = rng.normal(0.0, 1e-3, 2048)
    d = -(influence_matrix(layout, f, xy) @ s_true)
    sol = solve_strokes(layout, f, xy, d, sigma_m=np.full(len(xy), 30e-6))
    now = np.full(2048, 14.5e-3)
    table = stroke_table(layout, sol, actuators_now_m=now, limits_m=(-15e-3, 15e-3))
    assert len(table) == 2048
    assert table.ids[0] == "B00-000" and table.ids[32] == "B01-000" and table.ids[-1] == "B20-127"
    assert len(set(table.ids)) == 2048
    np.testing.assert_allclose(table.deviation_mm, -table.stroke_mm)
    np.testing.assert_allclose(table.position_mm, np.minimum(14.5 + s_true * 1e3, 15.0), atol=1e-6)
    pushed = s_true > 0.5e-3
    assert all(("clipped" in fl) == p for fl, p in zip(table.flags, pushed, strict=True))
    path = write_stroke_csv(tmp_path / "strokes.csv", table)
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == [
        "id",
        "ring",
        "azimuth_deg",
        "radius_m",
        "deviation_mm",
        "sigma_mm",
        "stroke_mm",
        "stroke_sigma_mm",
        "position_mm",
        "flags",
    ]
    assert len(rows) == 2048
    j = 1500
    assert rows[j]["id"] == table.ids[j] and int(rows[j]["ring"]) == layout.actuators.boundary[j]
    assert float(rows[j]["stroke_mm"]) == pytest.approx(s_true[j] * 1e3, abs=1e-4)
    # Axes along the normals: the deviation's sigma is the stroke's.
    assert float(rows[j]["sigma_mm"]) == pytest.approx(sol.sigma_m[j] * 1e3, abs=1e-4)
    assert float(rows[j]["stroke_sigma_mm"]) == float(rows[j]["sigma_mm"])
    assert float(rows[j]["radius_m"]) == pytest.approx(layout.actuators.radius_m[j])
