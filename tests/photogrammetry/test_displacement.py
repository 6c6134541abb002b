"""Image offsets -> normal displacements, against exact synthetic truth (no frames)."""

import numpy as np
import pytest

from dishsurf.camera.drift import ARCSEC, CameraDrift
from dishsurf.photogrammetry.displacement import read_normal, solve_3d
from dishsurf.photogrammetry.drift import correct_offsets, estimate_drift
from dishsurf.telescope import load_telescope


@pytest.fixture(scope="module")
def paper():
    return load_telescope("qtt-paper")


def _line(tel, camera_id):
    mc = tel.camera(camera_id)
    tt = tel.target_table
    rows = [i for i in mc.targets if tt.line[i] == 0]
    return mc.camera, tt.xyz_m[rows], tt.normals[rows], [tt.ids[i] for i in rows]


def _offsets(camera, xyz, d):
    return camera.project(xyz + d) - camera.project(xyz)


def test_exact_reading_recovers_normal_motion(paper):
    cam, xyz, n, _ = _line(paper, "U01C1")
    s = np.array([0.5e-3, -0.2e-3, 1e-3, 0.05e-3, -0.7e-3])
    du = _offsets(cam, xyz, s[:, None] * n)
    r = read_normal(cam, xyz, n, du, np.full_like(du, 1 / 30))
    assert np.allclose(r.dn_m, s, atol=1e-10)  # m
    assert np.abs(r.perp_px).max() < 1e-6
    # sigma = centroid noise / |g| for equal noise on both axes.
    assert np.allclose(r.sigma_m, (1 / 30) / np.linalg.norm(r.rate_px_per_m, axis=1))


def test_paper_method_with_the_true_normal_agrees_in_the_plane(paper):
    cam, xyz, n, _ = _line(paper, "U01C2")
    s = np.full(len(xyz), 0.3e-3)
    du = _offsets(cam, xyz, s[:, None] * n)
    r = read_normal(cam, xyz, n, du, np.ones_like(du), method="paper", focal_length_m=36.3)
    assert np.allclose(r.dn_m, s, rtol=2e-3)
    # With the paper's normal the same offsets read differently (its tables' gap).
    rp = read_normal(
        cam,
        xyz,
        n,
        du,
        np.ones_like(du),
        method="paper",
        focal_length_m=36.3,
        paper_compatible=True,
    )
    assert np.all(rp.dn_m < r.dn_m)


def test_in_surface_and_rigid_motion_bias_one_camera(paper, capsys):
    # DESIGN.md s4: radial in-surface motion is misread as normal motion by ~4.9 at
    # T1, 0.87 at T3 and 0.43 at T10; a 1 mm axial shift of the dish reads ~1.57 mm at T1.
    tt = paper.target_table
    factors, axial = {}, {}
    for cam_id in ("U01C1", "U01C2"):
        cam, xyz, n, ids = _line(paper, cam_id)
        radial = np.column_stack([xyz[:, 0], xyz[:, 1], np.zeros(len(xyz))])
        radial /= np.linalg.norm(radial, axis=1)[:, None]
        t_in = radial - (radial * n).sum(axis=1)[:, None] * n  # in-surface, outward
        t_in /= np.linalg.norm(t_in, axis=1)[:, None]
        r = read_normal(cam, xyz, n, _offsets(cam, xyz, 1e-3 * t_in), np.ones((len(xyz), 2)))
        a = read_normal(
            cam,
            xyz,
            n,
            _offsets(cam, xyz, np.tile([0, 0, 1e-3], (len(xyz), 1))),
            np.ones((len(xyz), 2)),
        )
        for k, i in enumerate(ids):
            factors[i], axial[i] = r.dn_m[k] / 1e-3, a.dn_m[k] / 1e-3
    with capsys.disabled():
        print("\nradial in-surface 1 mm reads (mm):", {k: round(v, 3) for k, v in factors.items()})
        print("axial 1 mm shift reads (mm):", {k: round(v, 3) for k, v in axial.items()})
    assert abs(factors["L01T01"]) == pytest.approx(4.9, rel=0.05)
    assert abs(factors["L01T03"]) == pytest.approx(0.87, rel=0.05)
    assert abs(factors["L01T10"]) == pytest.approx(0.43, rel=0.05)
    assert axial["L01T01"] == pytest.approx(1.57, rel=0.02)
    assert tt is not None


def test_two_cameras_solve_the_motion_in_3d(paper):
    tt = paper.target_table
    k = tt.index("L02T03")  # on the line between units 1 and 2: seen from both
    cams = [paper.camera("U01C1").camera, paper.camera("U02C1").camera]
    d = np.array([0.3e-3, -0.2e-3, 0.4e-3])
    offs = [_offsets(c, tt.xyz_m[[k]], d)[0] for c in cams]
    r = solve_3d(cams, tt.xyz_m[k], tt.normals[k], offs, [np.full(2, 1 / 30)] * 2)
    assert np.allclose(r.displacement_m, d, atol=1e-9)
    assert r.dn_m == pytest.approx(tt.normals[k] @ d, abs=1e-10)
    assert r.chi2 < 1e-6


def test_drift_is_estimated_from_references_and_removed():
    tel = load_telescope("qtt")
    mc = tel.camera("U01C0")
    cam = mc.camera
    refs = tel.reference_table.xyz_m[tel.references_seen(mc)]
    assert len(refs) >= 4
    truth = CameraDrift((0.8 * ARCSEC, -1.1 * ARCSEC, 2.0 * ARCSEC), 15e-6)
    drifted = truth.apply(cam)
    du_ref = drifted.project(refs) - cam.project(refs)
    est = estimate_drift(cam, refs, du_ref, np.full_like(du_ref, 0.01))
    assert est.ok
    assert np.allclose(est.drift.rotation_arcsec, truth.rotation_arcsec, atol=1e-4)
    assert est.drift.scale_ppm == pytest.approx(15.0, abs=1e-3)
    tt = tel.target_table
    xyz = tt.xyz_m[mc.targets]
    du_targets = drifted.project(xyz) - cam.project(xyz)
    assert np.abs(du_targets).max() > 0.1  # px, 3 x the centroid noise: it would read as motion
    assert np.abs(correct_offsets(cam, est.drift, xyz, du_targets)).max() < 1e-4


def test_cameras_at_one_centre_do_not_solve_in_3d():
    # qtt's B0 and C0 share the optical centre: T6 is a cross-check of two normal
    # readings, not a 3-D solve.
    tel = load_telescope("qtt")
    tt = tel.target_table
    k = tt.index("L01T06")
    cams = [tel.camera("U01B0").camera, tel.camera("U01C0").camera]
    offs = [_offsets(c, tt.xyz_m[[k]], np.array([1e-4, 0, 1e-4]))[0] for c in cams]
    r = solve_3d(cams, tt.xyz_m[k], tt.normals[k], offs, [np.full(2, 1 / 30)] * 2)
    assert not r.determined and np.isnan(r.dn_m)
