"""Telescope descriptions: presets, derived geometry, validation of bad files."""

import tomllib

import numpy as np
import pytest

from dishsurf.errors import InputError
from dishsurf.telescope import PRESETS, load_telescope, resolve_telescope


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
        if tel.targets is None:  # srt, five-adjuster-small: no hub cameras
            continue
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
        # Physically impossible or implausible (issue 9, item 3).
        ("focal_length_m = 4.8", "focal_length_m = inf", r"optics.focal_length_m = inf: .*finite"),
        ("focal_length_m = 4.8", "focal_length_m = nan", r"optics.focal_length_m = nan: .*finite"),
        (
            "focal_length_m = 4.8",
            "focal_length_m = 4800.0",
            r"optics.focal_length_m = 4800: implausible for a reflector, expected 0.1 to 1000 m; "
            r"was it in mm\?",
        ),
        (
            "diameter_m = 12.0",
            "diameter_m = 12000.0",
            r"optics.diameter_m = 12000: implausible for a reflector, expected 0.3 to 1000 m",
        ),
        (
            "focal_length_m = 4.8",
            "focal_length_m = 0.0048",
            r"optics.focal_length_m = 0.0048: implausible for a reflector, expected 0.1 to 1000 m$",
        ),
        (
            "centre_m = [0.6, 0.0, 1.6]",
            "centre_m = [0.6, 0.0, -2.0]",
            r"cameras\[0\].centre_m = \[0.6, 0, -2\]: the camera is behind the dish \(z = -2 m at "
            r"r = 0.6 m\), expected a point in front of the reflecting surface",
        ),
        (
            "centre_m = [0.6, 0.0, 1.6]",
            "centre_m = [5.0, 0.0, 0.5]",
            r"cameras\[0\].centre_m = \[5, 0, 0.5\]: the camera is below the surface",
        ),
        (
            "aim_surface_radius_m = 3.0",
            "aim_m = [3.0, 0.0, 50.0]",
            r"cameras\[0\].aim_m = \(3.0, 0.0, 50.0\): the optical axis of U01C1 meets the surface "
            r"at r = 386.679 m, beyond the rim, expected an axis that meets the dish within "
            r"r = 6 m",
        ),
        (
            "aim_surface_radius_m = 3.0",
            "aim_surface_radius_m = 7.0",
            r"cameras\[0\].aim_surface_radius_m = 7.0: .* beyond the rim",
        ),
        (
            "lens_focal_length_mm = 8.0",
            "lens_focal_length_mm = 8000.0",
            r"cameras\[0\].lens_focal_length_mm = 8000: implausible .*; was it in um\?",
        ),
        (
            "pixel_size_um = 5.5",
            "pixel_size_um = 0.0055",
            r"cameras\[0\].pixel_size_um = 0.0055: implausible .*; was it in mm\?",
        ),
        (
            "radii_m = [2.0, 3.4]",
            "radii_m = [2.0, 6.4]",
            r"targets.radii_m\[1\] = 6.4: target L01T02 at r = 6.4 m is beyond the rim, expected "
            r"a target on the dish \(0.8 m <= r <= 6 m\)",
        ),
        (
            "lines = 8\nradii_m = [2.0, 3.4]",
            "table = [{id = 'A', x_m = 2.0, y_m = 0.0}, {id = 'B', x_m = 5.0, y_m = 4.0}]",
            r"targets.table\[1\] \(x_m, y_m\) = \(5, 4\): target B at r = 6.40312 m is beyond "
            r"the rim",
        ),
        (
            "lines = 8\nradii_m = [2.0, 3.4]",
            "table = [{id = 'A', x_m = 2.0, y_m = 0.0}, {id = 'A', x_m = 3.0, y_m = 0.0}]",
            r"targets.table\[1\].id = 'A': the id of targets.table\[0\] too, expected unique",
        ),
        (
            'name = "C1"\ncentre_m',
            'name = "C1"\ncentre_m = [0.6, 0.0, 1.7]\naim_surface_radius_m = 3.0\n'
            "lens_focal_length_mm = 8.0\npixel_size_um = 5.5\nsensor_px = [1024, 768]\n"
            'radius_range_m = [0.8, 6.0]\n[[cameras]]\nname = "C1"\ncentre_m',
            r"cameras\[1\].name = 'C1': the name of cameras\[0\] too, expected unique camera names",
        ),
        (
            "[units]",
            "[[reference_targets]]\nid = 'R1'\nposition_m = [0.7, 0.0, 0.3]\n"
            "[[reference_targets]]\nid = 'R1'\nposition_m = [0.7, 0.1, 0.3]\n[units]",
            r"reference_targets\[1\].id = 'R1': the id of reference_targets\[0\] too",
        ),
        (
            "[units]",
            "[[reference_targets]]\nid = 'L01T01'\nposition_m = [0.7, 0.0, 0.3]\n[units]",
            r"reference_targets\[0\].id = 'L01T01': the id of target L01T01 too",
        ),
        (
            "[units]",
            "[actuators]\nstroke_min_mm = -5000.0\nstroke_max_mm = 5000.0\n[units]",
            r"actuators.stroke_min_mm = -5000: implausible for a reflector, .*; was it in um\?",
        ),
        (
            "[units]",
            "[actuators]\nstroke_min_mm = 1.0\nstroke_max_mm = 30.0\n[units]",
            r"actuators.stroke_min_mm, stroke_max_mm = 1, 30: a travel without 0",
        ),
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


def test_latin1_and_bom_files(tmp_path):
    path = tmp_path / "t.toml"
    path.write_bytes(b"\xef\xbb\xbf" + BASE.replace("\n", "\r\n").encode())
    assert load_telescope(path).summary()["cameras"] == 4
    path.write_bytes(("# Dish at 20 \u00b0C\n" + BASE).encode("latin-1"))
    with pytest.raises(InputError, match=r"t.toml line 1: byte 0xb0 is not UTF-8") as err:
        load_telescope(path)
    assert "\n" not in str(err.value)


def test_a_file_named_like_a_preset_is_never_swapped_for_it(tmp_path, monkeypatch):
    preset = resolve_telescope("generic-small")
    assert preset.preset == "generic-small" and str(preset) == "preset generic-small"
    text = preset.path.read_text()
    # An exact copy is the preset: fine, and it says it was the file.
    copy = tmp_path / "copy.toml"
    copy.write_text(text)
    assert load_telescope(copy).summary() == load_telescope("generic-small").summary()
    assert str(resolve_telescope(copy)) == f"file {copy}"
    # Edited but still named like the preset: refused.
    edited = tmp_path / "edited.toml"
    edited.write_text(text.replace("focal_length_m = 4.8", "focal_length_m = 4.9"))
    with pytest.raises(
        InputError, match=r"edited.toml: name = 'generic-small' is the name of a preset, but "
    ):
        load_telescope(edited)
    # A bare name that is a preset and a file here: ambiguous; ./name and preset:name decide.
    monkeypatch.chdir(tmp_path)
    (tmp_path / "qtt").mkdir()  # an output folder named after a telescope is no rival
    assert resolve_telescope("qtt").preset == "qtt"
    (tmp_path / "generic-small").write_text(BASE)
    with pytest.raises(InputError, match=r"'generic-small' is both a preset and the file"):
        load_telescope("generic-small")
    assert load_telescope("./generic-small").name == "t"
    assert str(resolve_telescope("./generic-small")) == "file generic-small"
    assert load_telescope("preset:generic-small").name == "generic-small"
    with pytest.raises(InputError, match="no preset 'gbt'"):
        load_telescope("preset:gbt")


def test_validate_says_what_it_loaded_and_leaves_the_file_alone(tmp_path):
    from typer.testing import CliRunner

    from dishsurf.cli.main import app

    path = _write(tmp_path, BASE)
    before = path.read_bytes()
    result = CliRunner().invoke(app, ["telescope", "validate", str(path)])
    assert result.exit_code == 0, result.stderr
    assert result.stdout.startswith(f"ok: t (file {path}): 24 panels")
    bad = _write(tmp_path, BASE.replace("diameter_m = 12.0", "diameter_m = 12000.0"))
    before = bad.read_bytes()
    result = CliRunner().invoke(app, ["telescope", "validate", str(bad)])
    assert result.exit_code == 2
    assert result.stderr.startswith("error: t.toml: optics.diameter_m = 12000: implausible")
    assert result.stderr.count("\n") == 1 and bad.read_bytes() == before
    result = CliRunner().invoke(app, ["telescope", "validate", "qtt"])
    assert result.exit_code == 0 and result.stdout.startswith("ok: qtt (preset qtt): ")


def test_counts_typed_1000_times_too_large_are_refused_before_memory_runs_out():
    """A fuzzed description with ``lines`` x 1000 once asked for 48 million targets and
    exhausted 24 GiB; such counts are refused in one line."""
    from dishsurf.telescope import telescope_from_dict

    data = tomllib.loads(resolve_telescope("qtt-paper").path.read_text())
    data["targets"]["lines"] *= 1000
    with pytest.raises(InputError, match="expected at most 20000") as err:
        telescope_from_dict(data, source="typo.toml").target_table  # noqa: B018
    assert "\n" not in str(err.value)
    data = tomllib.loads(resolve_telescope("generic-small").path.read_text())
    data["panels"]["panels_per_ring"] = [p * 100000 for p in data["panels"]["panels_per_ring"]]
    with pytest.raises(InputError, match="panels_per_ring sums to"):
        telescope_from_dict(data, source="typo.toml")
