"""The sensitivity of seeds/000 s4-s5 against the paper's tables and exact projection."""

import numpy as np
import pytest

from dishsurf.design import paper
from dishsurf.design.sensitivity import sensitivity
from dishsurf.design.tables import design_tables
from dishsurf.telescope import load_telescope


@pytest.fixture(scope="module")
def tel():
    return load_telescope("qtt-paper")


def _plane_rows(rows):
    return {f"T{int(r.id[4:])}": r for r in rows if r.in_plane and r.camera.startswith("U01")}


def test_paper_compatible_reproduces_table_1(tel):
    rows = _plane_rows(design_tables(tel, paper_compatible=True)[0])
    assert set(rows) == set(paper.TABLE_1)
    for key, (radius, alpha, ds) in paper.TABLE_1.items():
        r = rows[key]
        assert r.radius_m == pytest.approx(radius)
        assert np.degrees(r.alpha_rad) == pytest.approx(alpha, abs=0.001)  # deg
        assert 0.05 * r.ds_per_dl_eq13 == pytest.approx(ds, abs=1e-5)  # mm


def test_paper_compatible_reproduces_table_3_read_as_dl(tel):
    cams = {
        c.id[3:]: c for c in design_tables(tel, paper_compatible=True)[1] if c.id.startswith("U01")
    }
    for name, (_, f_mm, _, far, _near, f_min) in paper.TABLE_3.items():
        c = cams[name]
        assert c.focal_length_m * 1e3 == f_mm
        assert c.min_focal_length_m * 1e3 == pytest.approx(f_min, abs=0.05)
        assert c.dl_farthest_m * 1e3 == pytest.approx(far, abs=5e-5)
    assert cams["C1"].dl_nearest_m * 1e3 == pytest.approx(0.0106, abs=5e-5)
    # The paper's 0.0294 mm for camera 2's nearest target is T7's depth (33.09 m);
    # T6, nearer at 27.33 m, gives 0.0243 mm (docs/design.md).
    assert cams["C2"].dl_nearest_m * 1e3 == pytest.approx(0.0243, abs=5e-5)


def test_table_2_is_not_the_reciprocal_of_table_1_in_the_paper(tel):
    rows = _plane_rows(design_tables(tel, paper_compatible=True)[0])
    ours = np.array([0.05 / rows[k].ds_per_dl_eq13 for k in paper.TABLE_2])
    printed = np.array(list(paper.TABLE_2.values()))
    off = np.abs(printed / ours - 1)
    assert 0.02 < off.max() < 0.03  # up to 2.6 % off, as DESIGN.md s4 found


def test_true_normal_eq13_agrees_with_exact_projection_in_the_plane(tel):
    rows, _ = design_tables(tel)
    plane = [r for r in rows if r.in_plane]
    off = [r for r in rows if not r.in_plane]
    assert plane and off
    for r in plane:
        assert r.ds_per_dl_eq13 == pytest.approx(r.ds_per_dl, rel=1e-3)
    # Off the plane (the +-11.25 deg lines) eq. 13 misses: -12 % at T1, ~1 % at T2-T5.
    t1 = next(r for r in off if r.id.endswith("T01"))
    assert t1.ds_per_dl_eq13 / t1.ds_per_dl - 1 == pytest.approx(-0.12, abs=0.005)
    t2 = next(r for r in off if r.id.endswith("T02"))
    assert abs(t2.ds_per_dl_eq13 / t2.ds_per_dl - 1) < 0.015


def test_image_rate_matches_finite_differences(tel):
    mc = tel.camera("U01C2")
    tt = tel.target_table
    xyz, n = tt.xyz_m[mc.targets], tt.normals[mc.targets]
    s = sensitivity(mc.camera, xyz, tel.focal_length_m)
    h = 1e-5  # m
    duv = mc.camera.project(xyz + h * n) - mc.camera.project(xyz - h * n)
    assert np.allclose(np.linalg.norm(duv, axis=1) / (2 * h), s.image_rate_px_per_m, rtol=1e-6)


def test_predicted_sigma_matches_a_monte_carlo_of_centroid_noise(tel):
    # Centroid noise sigma_px per axis, least squares over both axes for the normal
    # motion s: the spread of s must be the predicted sigma.
    mc = tel.camera("U01C1")
    tt = tel.target_table
    k = mc.targets[2]
    s = sensitivity(mc.camera, tt.xyz_m[[k]], tel.focal_length_m)
    jac = mc.camera.projection_jacobian(tt.xyz_m[[k]])[0]
    g = jac @ tt.normals[k]
    rng = np.random.default_rng(1)
    noise = rng.normal(0, 1 / 30, (20000, 2))
    estimates = noise @ g / (g @ g)
    assert np.std(estimates) == pytest.approx(s.sigma_normal_m(1 / 30)[0], rel=0.02)
