"""panel_sample_points on ring and table layouts: per_side**2 points inside each panel."""

import numpy as np
import pytest

from dishsurf.geometry.layout_tables import read_layout_tables
from dishsurf.pipeline import panel_sample_points
from dishsurf.telescope import load_telescope


def _inside_convex(outline, p):
    """Strictly inside a counter-clockwise convex outline (cross products > 0)."""
    a, b = outline, np.roll(outline, -1, axis=0)
    e = b - a
    cross = e[:, 0][None] * (p[:, None, 1] - a[None, :, 1]) - e[:, 1][None] * (
        p[:, None, 0] - a[None, :, 0]
    )
    return np.all(cross > 0, axis=1)


def _inside_sectors(panels, xy):
    """(P, n) whether each panel's points lie strictly inside its ring sector."""
    r = np.hypot(xy[..., 0], xy[..., 1])
    start, end = panels.phi_start_rad[:, None], panels.phi_end_rad[:, None]
    t = np.mod(np.arctan2(xy[..., 1], xy[..., 0]) - start, 2 * np.pi)
    return (
        (r > panels.r_inner_m[:, None])
        & (r < panels.r_outer_m[:, None])
        & (t > 0)
        & (t < end - start)
    )


@pytest.mark.parametrize("name", ["five-adjuster-small", "srt", "offaxis-100"])
def test_every_panel_gets_its_points_inside_its_outline(name):
    layout = load_telescope(name).layout
    p, n = layout.panels, 3
    xy = panel_sample_points(layout, per_side=n).reshape(len(p), n * n, 2)
    inside = _inside_sectors(p, xy)
    for i in np.flatnonzero(~p.sector):
        inside[i] = _inside_convex(p.outline_m[i], xy[i])
    assert inside.all(), (name, p.ids[int(np.argmin(inside.all(axis=1)))])
    # Spread: no two points of a panel closer than a tenth of its size.
    gaps = np.linalg.norm(xy[:, :, None] - xy[:, None], axis=-1) + np.eye(n * n)[None] * 1e9
    assert np.all(gaps.min(axis=(1, 2)) > 0.1 * p.extent_m)


def test_a_pentagon_panel_is_sampled_inside_and_around_it(tmp_path):
    corners = np.array([[np.cos(a), np.sin(a)] for a in np.radians(90 + 72 * np.arange(5))])
    corners = 0.5 * corners + [2.0, 0.0]  # a regular pentagon of circumradius 0.5 m
    (tmp_path / "p.csv").write_text(
        "id,adjusters,outline_xy_m\nP1,A0 A1 A2 A3 A4,"
        + "; ".join(f"{x:.6f} {y:.6f}" for x, y in corners)
        + "\n"
    )
    (tmp_path / "a.csv").write_text(
        "id,x_m,y_m\n"
        + "".join(f"A{k},{0.8 * x + 0.4:.6f},{0.8 * y:.6f}\n" for k, (x, y) in enumerate(corners))
    )
    layout = read_layout_tables(tmp_path / "p.csv", tmp_path / "a.csv")
    xy = panel_sample_points(layout, per_side=4)
    assert xy.shape == (16, 2)
    assert _inside_convex(layout.panels.outline_m[0], xy).all()
    # Spread round the panel: the points' centroid near the pentagon's centre (2, 0) m,
    # and every fifth of the way round holds some.
    assert np.hypot(*(xy.mean(axis=0) - [2.0, 0.0])) < 0.05  # m
    around = np.floor(np.mod(np.arctan2(xy[:, 1], xy[:, 0] - 2.0), 2 * np.pi) / (0.4 * np.pi))
    assert set(around.astype(int)) == set(range(5))


def test_a_ring_layout_gives_the_cell_centres_as_before():
    layout = load_telescope("qtt").layout
    p = layout.panels
    f = (np.arange(3) + 0.5) / 3
    u, v = np.meshgrid(f, f, indexing="ij")
    r = p.r_inner_m[:, None] + (p.r_outer_m - p.r_inner_m)[:, None] * u.ravel()[None]
    phi = p.phi_start_rad[:, None] + (p.phi_end_rad - p.phi_start_rad)[:, None] * v.ravel()[None]
    before = np.column_stack([(r * np.cos(phi)).ravel(), (r * np.sin(phi)).ravel()])
    assert np.array_equal(panel_sample_points(layout, per_side=3), before)
