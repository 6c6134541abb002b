"""The simulated actuator plant on table layouts: any panels, own axes, bending plates."""

import numpy as np
import pytest

from dishsurf.geometry.paraboloid import normals
from dishsurf.pipeline import panel_sample_points
from dishsurf.simulate.plant import Plant
from dishsurf.telescope import load_telescope

IDEAL = dict(gain_error=0.0, axis_error_deg=0.0, step_m=0.0)


@pytest.fixture(scope="module")
def five():
    return load_telescope("five-adjuster-small")


@pytest.fixture(scope="module")
def srt():
    return load_telescope("srt")


def _panel_planes(layout, xy, rng):
    """A lift and tilt per panel (normal displacement a + b x + c y), at points, m."""
    coef = rng.normal(0.0, [1e-3, 2e-4, 2e-4], (len(layout.panels), 3))  # m, m/m, m/m
    per_point = np.repeat(np.arange(len(layout.panels)), len(xy) // len(layout.panels))
    return coef, coef[per_point, 0] + np.sum(coef[per_point, 1:] * xy, axis=1)


def test_a_table_plant_moves_actuators_with_gain_steps_and_tilted_axes(five, srt):
    for tel in (five, srt):
        layout, f = tel.layout, tel.focal_length_m
        plant = Plant(layout, f, gain_error=0.03, axis_error_deg=0.5, step_m=5e-6, rng=1)
        s = np.full(len(layout.actuators), 1e-3)  # 1 mm, 200 whole steps
        plant.apply(s)
        xyz = layout.actuators.xyz(f)
        moved = plant.target_displacement(xyz)
        assert np.allclose(plant.commanded_m, 1e-3, atol=0)
        length = np.linalg.norm(moved, axis=1)
        assert np.all(np.abs(length - 1e-3) <= 0.03e-3 + 1e-15)  # m: gain within 3 %
        assert np.std(length) > 5e-6  # m: the gains differ
        # Nominal axes: five-adjuster's the design normal, srt's the dish axis (its table).
        nominal = (
            normals(xyz[:, 0], xyz[:, 1], f) if tel is five else np.tile([0, 0, 1.0], (len(s), 1))
        )
        tilt = np.degrees(np.arccos(np.clip(np.sum(plant.axes * nominal, axis=1), -1, 1)))
        assert tilt.max() <= 0.5 + 1e-9 and tilt.max() > 0.3  # deg


def test_a_lift_and_tilt_of_each_five_adjuster_panel_is_followed_exactly(five):
    layout, f = five.layout, five.focal_length_m
    xy = panel_sample_points(layout, per_side=3)
    coef, truth = _panel_planes(layout, xy, np.random.default_rng(2))
    act_xy = layout.actuators.xyz(f)[:, :2]
    s = np.zeros(len(act_xy))
    for i, adj in enumerate(layout.panels.adjusters):
        s[adj] = coef[i, 0] + act_xy[adj] @ coef[i, 1:]
    for bending in (0.0, 1.0):  # a plane has no residual to bend
        plant = Plant(layout, f, **IDEAL, bending=bending, rng=0)
        plant.apply(s)
        assert np.allclose(plant.surface_normal_m(xy), truth, atol=1e-12)  # m


def test_a_five_adjuster_panel_bends_through_its_adjusters(five):
    layout, f = five.layout, five.focal_length_m
    act_xy = layout.actuators.xyz(f)[:, :2]
    s = np.random.default_rng(3).normal(0.0, 1e-3, len(act_xy))
    plant = Plant(layout, f, **IDEAL, bending=1.0, rng=0)
    plant.apply(s)
    # c = 1: the spline meets every adjuster (the normal axes make d = s exactly).
    assert np.allclose(plant.surface_normal_m(act_xy), s, atol=1e-12)  # m
    rigid = Plant(layout, f, **IDEAL, plate_bending=False, rng=0)
    rigid.apply(s)
    got = rigid.surface_normal_m(act_xy)
    for adj in layout.panels.adjusters:  # the least-squares plane through the five
        a = np.column_stack([np.ones(len(adj)), act_xy[adj]])
        plane = a @ np.linalg.lstsq(a, s[adj], rcond=None)[0]
        assert np.allclose(got[adj], plane, atol=1e-12)  # m
    assert np.sqrt(np.mean((got - s) ** 2)) > 0.2e-3  # m: the bending is a real model error


def test_an_srt_panel_twist_bulges_its_centre_and_leaves_its_edges(srt):
    layout, f = srt.layout, srt.focal_length_m
    p = layout.panels
    i = p.ids.index("P03-010")
    adj = p.adjusters[i]  # inner-start, inner-end, outer-end, outer-start
    s = np.zeros(len(layout.actuators))
    s[adj] = [1e-3, -1e-3, 1e-3, -1e-3]  # a pure twist, m
    plant = Plant(layout, f, **IDEAL, bending=0.5, rng=0)
    plant.apply(s)
    xyz = layout.actuators.xyz(f)[adj]
    d = s[adj] * normals(xyz[:, 0], xyz[:, 1], f)[:, 2]  # axial strokes, normal motion
    r = 0.5 * (p.r_inner_m[i] + p.r_outer_m[i])
    phi = 0.5 * (p.phi_start_rad[i] + p.phi_end_rad[i])
    centre = plant.surface_normal_m([[r * np.cos(phi), r * np.sin(phi)]])[0]
    assert centre == pytest.approx(d.mean() + 0.5 * (d[0] + d[2] - d[1] - d[3]) / 4, abs=1e-12)
    # Half way along the inner edge (shared with the ring inside): the mean of its two
    # corners, no bulge, so that neighbouring panels meet.
    r0 = p.r_inner_m[i]
    edge = plant.surface_normal_m([[r0 * np.cos(phi), r0 * np.sin(phi)]])[0]
    assert edge == pytest.approx(0.5 * (d[0] + d[1]), abs=1e-12)  # m
