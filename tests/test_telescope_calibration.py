"""A description's [calibration]: calibrated cameras, surveyed targets and references,
refusals of bad tables, and the geometry lineage epochs are read by."""

import copy
import tomllib

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dishsurf.errors import InputError
from dishsurf.geometry.paraboloid import normals, sag
from dishsurf.io.epoch import geometry_digest, read_epoch, write_epoch
from dishsurf.telescope import _preset_path, load_telescope, telescope_from_dict
from dishsurf.telescope_calibration import CameraCalibration

PRESET = "generic-small"  # F = 4.8 m, 8 units of one 1024 x 768 camera C1, 5.5 um pixels
F_M = 4.8
SHA = "ab" * 32
PARENT = "cd" * 32
ANCESTOR = "ef" * 32

# The true calibrated camera U03C1 (synthetic, written by hand): its centre, its
# dish-to-camera rotation, focal length, principal point and one radial coefficient.
TRUE_CENTRE = np.array([-0.05, 0.62, 2.03])
TRUE_RWC = Rotation.from_euler("xyz", [124.0, 1.5, -2.0], degrees=True)
TRUE_F_PX, TRUE_PP, TRUE_K1 = 741.0, (515.25, 380.5), -0.08


@pytest.fixture(scope="module")
def preset():
    return tomllib.loads(_preset_path(PRESET).read_text())


@pytest.fixture(scope="module")
def base(preset):
    return load_telescope(PRESET)


def _calibration(**extra):
    cal = {
        "id": "gs-2026-12-17",
        "date": "2026-12-17",
        "survey_sha256": SHA,
        "parent_geometry_digest": PARENT,
        "ancestor_geometry_digests": [ANCESTOR],
        "cameras": [
            {
                "id": "U03C1",
                "centre_m": TRUE_CENTRE.tolist(),
                "rotation_vector_rad": TRUE_RWC.as_rotvec().tolist(),
                "focal_length_px": TRUE_F_PX,
                "principal_point_px": list(TRUE_PP),
                "distortion": [TRUE_K1, 0.0, 0.0, 0.0],
                "pose_covariance": (np.eye(6) * 1e-8).tolist(),
            }
        ],
    }
    cal.update(extra)
    return cal


def _calibrated(preset, **extra):
    data = copy.deepcopy(preset)
    data["name"] = "generic-small-cal"
    data["calibration"] = _calibration(**extra)
    return telescope_from_dict(data, source="cal.toml", base_dir=_preset_path(PRESET).parent)


def _by_hand(points):
    """Pinhole + k1 projection of dish points into the true camera, px."""
    x = TRUE_RWC.apply(points - TRUE_CENTRE)
    a, b = x[:, 0] / x[:, 2], x[:, 1] / x[:, 2]
    radial = 1.0 + TRUE_K1 * (a * a + b * b)
    return np.column_stack(
        [TRUE_F_PX * a * radial + TRUE_PP[0], TRUE_F_PX * b * radial + TRUE_PP[1]]
    )


def test_a_calibrated_camera_projects_and_unprojects_where_its_row_says(preset, base):
    tel = _calibrated(preset)
    mc = tel.camera("U03C1")
    cam = mc.camera
    assert np.allclose(cam.pose.centre_m, TRUE_CENTRE, atol=1e-12)
    assert mc.calibration.pose_covariance[0][0] == pytest.approx(1e-8)
    # Points on the design surface in front of the camera.
    x, y = np.array([-0.3, 0.4, 0.1]), np.array([3.0, 3.8, 4.6])
    pts = np.column_stack([x, y, sag(x, y, F_M)])
    uv = cam.project(pts)
    assert np.abs(uv - _by_hand(pts)).max() < 1e-6  # px
    depth = cam.depth_m(pts)
    back = cam.unproject(uv, depth_m=depth)
    assert np.abs(back - pts).max() < 1e-9  # m
    # The sensor is the kind's; the other cameras keep their designed pose.
    assert (cam.intrinsics.width_px, cam.intrinsics.pixel_size_m) == (1024, 5.5e-6)
    assert cam.intrinsics.focal_length_m == pytest.approx(TRUE_F_PX * 5.5e-6, rel=1e-12)
    other, designed = tel.camera("U01C1").camera, base.camera("U01C1").camera
    assert np.allclose(other.pose.centre_m, designed.pose.centre_m, atol=0)
    assert tel.camera("U01C1").calibration is None
    assert geometry_digest(tel) != geometry_digest(base)


def test_a_row_from_a_camera_gives_back_the_same_camera(preset, base):
    tel = _calibrated(preset)
    cam = tel.camera("U03C1").camera
    row = CameraCalibration.from_camera(cam)
    again = row.camera(base.camera("U03C1").camera)
    pts = np.array([[0.0, 3.5, float(sag(0.0, 3.5, F_M))]])
    assert np.abs(again.project(pts) - cam.project(pts)).max() < 1e-9
    assert np.allclose(row.rotation_vector_rad, TRUE_RWC.as_rotvec(), atol=1e-12)


def test_surveyed_targets_and_references_stay_where_surveyed(preset, base):
    design = base.target_table
    k = design.ids.index("L05T02")
    off = 3e-3 * design.normals[k]  # 3 mm off the surface, within the 10 mm tolerance
    target = (design.xyz_m[k] + off).tolist()
    ref_id = "U03C1R2"  # a reference of the calibrated camera
    ref_xyz = [0.31, 0.52, 1.47]
    tel = _calibrated(
        preset,
        targets=[{"id": "L05T02", "xyz_m": target, "sigma_m": 2e-4}],
        references=[{"id": ref_id, "xyz_m": ref_xyz, "sigma_m": 3e-4}],
    )
    tt = tel.target_table
    assert np.allclose(tt.xyz_m[k], target, atol=0)
    assert tt.sigma_m[k] == 2e-4 and np.isnan(tt.sigma_m[k + 1])
    n = normals(np.array([target[0]]), np.array([target[1]]), F_M)[0]
    assert np.allclose(tt.normals[k], n)
    others = np.arange(len(tt)) != k
    assert np.array_equal(tt.xyz_m[others], design.xyz_m[others])
    rt, rd = tel.reference_table, base.reference_table
    j = rt.ids.index(ref_id)
    assert np.allclose(rt.xyz_m[j], ref_xyz, atol=0)
    # The calibrated camera moved, its other references did not move with it.
    rest = [i for i, r in enumerate(rt.ids) if r != ref_id]
    assert np.array_equal(rt.xyz_m[rest], rd.xyz_m[rest])


def test_a_surveyed_rim_target_just_beyond_the_rim_is_kept(preset, base):
    # Survey noise puts a rim target a fraction of a millimetre beyond the rim: kept
    # (within the off-surface tolerance); 2 cm beyond is refused.
    design = base.target_table
    k = int(np.argmax(design.radius_m))
    rim = base.optics.diameter_m / 2
    for beyond, ok in ((1e-4, True), (2e-2, False)):
        scale = (rim + beyond) / design.radius_m[k]
        x, y = design.xyz_m[k, :2] * scale
        row = {"id": design.ids[k], "xyz_m": [x, y, float(sag(x, y, F_M))], "sigma_m": 1e-4}
        if ok:
            tel = _calibrated(preset, targets=[row])
            assert tel.target_table.radius_m[k] > rim
        else:
            with pytest.raises(InputError, match="beyond the rim"):
                _calibrated(preset, targets=[row])


@pytest.mark.parametrize(
    ("extra", "says"),
    [
        ({"cameras": [{**_calibration()["cameras"][0], "id": "U09C1"}]}, "no such mounted camera"),
        ({"targets": [{"id": "L99T01", "xyz_m": [0, 3, 0.5], "sigma_m": 1e-4}]}, "no such target"),
        (
            {"references": [{"id": "Q1", "xyz_m": [0, 0, 1], "sigma_m": 1e-4}]},
            "no such reference target",
        ),
        (
            # L01T02 sits at (3.4, 0) m; 5 cm above the surface is beyond 10 mm.
            {
                "targets": [
                    {"id": "L01T02", "xyz_m": [3.4, 0.0, 3.4**2 / 19.2 + 0.05], "sigma_m": 0}
                ]
            },
            "off the design surface",
        ),
        ({"survey_sha256": "abc"}, "64 lower-case hex digits"),
        ({"cameras": _calibration()["cameras"] * 2}, "expected one row per id"),
        (
            {"cameras": [{**_calibration()["cameras"][0], "distortion": [0.1, 0.0, 0.0]}]},
            "0, 4, 5 or 8",
        ),
        (
            {
                "cameras": [
                    {
                        **_calibration()["cameras"][0],
                        "pose_covariance": (np.eye(6) + np.eye(6, k=1)).tolist(),
                    }
                ]
            },
            "symmetric",
        ),
        (
            {"cameras": [{**_calibration()["cameras"][0], "centre_m": [0.0, 0.6, -1.0]}]},
            "calibration.cameras[0].centre_m",
        ),
    ],
)
def test_bad_calibration_tables_are_refused_in_one_line(preset, extra, says):
    with pytest.raises(InputError) as err:
        _calibrated(preset, **extra)
    message = str(err.value)
    assert says in message and "\n" not in message


def _epoch(folder, name, digest):
    frames = {"U01C1": np.zeros((1, 768, 1024), dtype=np.uint16)}
    write_epoch(
        folder,
        telescope_name=name,
        meta={"elevation_deg": 45.0},
        frames=frames,
        geometry_digest=digest,
    )
    return folder


def test_epochs_of_the_lineage_are_read_with_a_note_others_refused(preset, tmp_path):
    tel = _calibrated(preset)
    for digest, which in ((PARENT, "the parent"), (ANCESTOR, "ancestor 1")):
        ep = read_epoch(_epoch(tmp_path / which.replace(" ", "-"), tel.name, digest), telescope=tel)
        assert len(ep.notes) == 1 and which in ep.notes[0] and "gs-2026-12-17" in ep.notes[0]
        assert "U01C1" in ep.sources
    own = read_epoch(_epoch(tmp_path / "own", tel.name, geometry_digest(tel)), telescope=tel)
    assert own.notes == ()
    with pytest.raises(InputError, match="another camera and target geometry"):
        read_epoch(_epoch(tmp_path / "other", tel.name, "12" * 32), telescope=tel)
