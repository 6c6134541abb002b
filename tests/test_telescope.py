"""Telescope descriptions: presets, derived geometry, validation of bad files."""

import numpy as np
import pytest

from dishsurf.errors import InputError
from dishsurf.telescope import PRESETS, load_telescope


def test_presets_load_with_the_expected_counts():
    assert {"qtt-paper", "qtt", "generic-small"} <= set(PRESETS)
    paper = load_telescope("qtt-paper").summary()
    assert (paper["panels"], paper["actuators"], paper["targets"], paper["cameras"]) == (
        1920,
        2048,
        320,
        32,
    )
    qtt = load_telescope("qtt").summary()
    assert (qtt["panels"], qtt["actuators"], qtt["targets"]) == (1920, 2048, 320)
    small = load_telescope("generic-small").summary()
    assert small["cameras"] == 8 and small["targets"] == 48


def test_targets_sit_on_panel_corners():
    for name in PRESETS:
        tel = load_telescope(name)
        act = tel.layout.actuators.xyz(tel.focal_length_m)
        d = np.linalg.norm(tel.target_table.xyz_m[:, None] - act[None], axis=2).min(axis=1)
        assert d.max() < 1e-9, name


def test_qtt_paper_cameras_reproduce_the_paper_pointing():
    tel = load_telescope("qtt-paper")
    c1, c2 = tel.camera("U01C1").camera, tel.camera("U01C2").camera
    assert np.allclose(c1.pose.centre_m, [6.0, 0.0, 8.5])
    # seeds/000 s5.1: camera 1 depression 26.87 deg, camera 2 elevation 7.42 deg (ours
    # 26.869 and 7.426: the paper's last digit is truncated or its T8 rounded).
    assert np.degrees(np.arcsin(-c1.pose.optical_axis[2])) == pytest.approx(26.87, abs=0.005)
    assert np.degrees(np.arcsin(c2.pose.optical_axis[2])) == pytest.approx(7.42, abs=0.01)
    # Unit 2 is unit 1 turned by 22.5 deg.
    c = tel.camera("U02C1").camera.pose.centre_m
    assert np.degrees(np.arctan2(c[1], c[0])) == pytest.approx(22.5)


def test_each_unit_sees_thirty_targets_twenty_own_ten_shared():
    tel = load_telescope("qtt-paper")
    per_unit = {}
    for mc in tel.cameras_mounted:
        per_unit.setdefault(mc.unit, set()).update(mc.targets.tolist())
        assert len(mc.targets) == 15
    assert all(len(v) == 30 for v in per_unit.values())
    counts = np.bincount(np.concatenate([mc.targets for mc in tel.cameras_mounted]), minlength=320)
    assert np.count_nonzero(counts == 2) == 160 and np.count_nonzero(counts == 1) == 160


def test_tilted_targets_face_toward_the_hub():
    tel = load_telescope("qtt")
    tt = tel.target_table
    k = tt.index("L01T10")
    tilt = np.degrees(np.arccos(np.clip(tt.facing[k] @ tt.normals[k], -1, 1)))
    assert tilt == pytest.approx(20.0)
    assert tt.facing[k][0] < tt.normals[k][0] < 0  # leans further toward the axis
    assert np.allclose(np.linalg.norm(tt.facing, axis=1), 1.0)


BASE = """
name = "t"
[optics]
focal_length_m = 4.8
diameter_m = 12.0
hub_radius_m = 0.8
[panels]
boundaries_m = [0.8, 2.0, 3.4]
panels_per_ring = [8, 16]
[units]
count = 4
[targets]
lines = 8
radii_m = [2.0, 3.4]
[[cameras]]
name = "C1"
centre_m = [0.6, 0.0, 1.6]
aim_surface_radius_m = 3.0
lens_focal_length_mm = 8.0
pixel_size_um = 5.5
sensor_px = [1024, 768]
radius_range_m = [0.8, 6.0]
"""


def _write(tmp_path, text):
    path = tmp_path / "t.toml"
    path.write_text(text)
    return path


def test_a_good_file_loads(tmp_path):
    tel = load_telescope(_write(tmp_path, BASE))
    assert tel.summary()["cameras"] == 4


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        (
            "focal_length_m = 4.8",
            "focal_length_m = -4.8",
            r"optics.focal_length_m = -4.8: .*greater than 0",
        ),
        ("focal_length_m = 4.8", "focal_lenght_m = 4.8", r"optics.focal_lenght_m"),
        ("panels_per_ring = [8, 16]", "panels_per_ring = [8, 12]", "divide"),
        ("panels_per_ring = [8, 16]", "panels_per_ring = [8]", "need 2 panel counts"),
        (
            "lens_focal_length_mm = 8.0",
            'lens_focal_length_mm = "long"',
            r"cameras\[0\].lens_focal_length_mm = 'long'",
        ),
        (
            "aim_surface_radius_m = 3.0",
            "aim_surface_radius_m = 3.0\naim_m = [1, 0, 0]",
            "exactly one pointing",
        ),
        ("radius_range_m = [0.8, 6.0]", "radius_range_m = [6.0, 0.8]", "inner < outer"),
        ("boundaries_m = [0.8, 2.0, 3.4]", "boundaries_m = [0.8, 2.0, 7.4]", "outside the surface"),
        ("lines = 8", "", "needs both lines and radii_m"),
        ("count = 4", "count = 0", r"units.count = 0"),
        ("[optics]", "[optics\n", "not valid TOML"),
    ],
)
def test_a_bad_file_names_the_field_and_what_was_expected(tmp_path, old, new, message):
    assert old in BASE
    with pytest.raises(InputError, match=message) as err:
        load_telescope(_write(tmp_path, BASE.replace(old, new, 1)))
    assert "t.toml" in str(err.value) and "\n" not in str(err.value)


def test_unknown_names_and_missing_files():
    with pytest.raises(InputError, match="qtt-paper"):
        load_telescope("gbt")
    with pytest.raises(InputError, match="no such file"):
        load_telescope("missing.toml")
    with pytest.raises(InputError, match="no camera"):
        load_telescope("qtt-paper").camera("U99C9")
