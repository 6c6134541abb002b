"""write_telescope: every preset, and a calibrated description, round-trips through TOML."""

import shutil
import tomllib

import numpy as np
import pytest
from pydantic import TypeAdapter

from dishsurf.camera.model import Camera, Pose
from dishsurf.errors import InputError
from dishsurf.io.epoch import geometry_digest
from dishsurf.io.telescope_toml import telescope_dict, write_telescope
from dishsurf.telescope import (
    PRESETS,
    Telescope,
    _preset_path,
    load_telescope,
    telescope_from_dict,
)

DUMP = TypeAdapter(Telescope).dump_python


@pytest.mark.parametrize("name", PRESETS)
def test_every_preset_round_trips(name, tmp_path):
    tel = load_telescope(name)
    path = write_telescope(tel, tmp_path / f"{name}.toml")
    # Same name as the preset: accepted because it describes the same telescope.
    again = load_telescope(path)
    assert DUMP(again) == DUMP(tel)
    assert geometry_digest(again) == geometry_digest(tel)
    # The files it names are the package's, wherever the copy lives.
    doc = tomllib.loads(path.read_text())
    for section, key in (("structure", "file"), ("panels", "table"), ("actuators", "table")):
        if key in doc.get(section, {}):
            assert doc[section][key].startswith("dishsurf:"), (section, doc[section][key])
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"{name}.toml"]  # no temporaries


def test_tables_beside_the_file_are_named_relative_to_it(tmp_path):
    src = _preset_path("five-adjuster-small").parent
    for f in (
        "five-adjuster-small.toml",
        "five-adjuster-panels.csv",
        "five-adjuster-actuators.csv",
    ):
        shutil.copy(src / f, tmp_path / f)
    text = (tmp_path / "five-adjuster-small.toml").read_text()
    (tmp_path / "mine.toml").write_text(
        text.replace('name = "five-adjuster-small"', 'name = "mine"')
    )
    tel = load_telescope(tmp_path / "mine.toml")
    out = write_telescope(tel, tmp_path / "copy.toml")
    doc = tomllib.loads(out.read_text())
    assert doc["panels"]["table"] == "five-adjuster-panels.csv"
    assert DUMP(load_telescope(out)) == DUMP(tel)


def _calibration(tel):
    """generic-small with U02C1 moved 4 cm and turned, one target and one reference
    surveyed, a pose covariance and a two-step lineage."""
    from dishsurf.telescope_calibration import CameraCalibration

    cam = tel.camera("U02C1").camera
    row = CameraCalibration.from_camera(cam, pose_covariance=np.diag([1e-8] * 3 + [1e-6] * 3))
    k = tel.target_table.ids.index("L03T01")
    return {
        "id": "gs-cal-1",
        "date": "2026-12-17",
        "survey_sha256": "0f" * 32,
        "parent_geometry_digest": geometry_digest(tel),
        "ancestor_geometry_digests": ["1e" * 32],
        "cameras": [
            {
                **TypeAdapter(CameraCalibration).dump_python(row),
                "centre_m": (np.asarray(cam.pose.centre_m) + [0.04, 0.0, -0.01]).tolist(),
                "rotation_vector_rad": (np.asarray(row.rotation_vector_rad) + 0.01).tolist(),
                "distortion": [-0.1, 0.02, 1e-4, -2e-4, 0.003],
            }
        ],
        "targets": [
            {"id": "L03T01", "xyz_m": (tel.target_table.xyz_m[k] + 0.002).tolist(), "sigma_m": 1e-4}
        ],
        "references": [{"id": "R1", "xyz_m": [0.71, 0.01, 0.29], "sigma_m": 2e-4}],
    }


def test_a_calibrated_description_round_trips(tmp_path):
    base = load_telescope("generic-small")
    data = tomllib.loads(_preset_path("generic-small").read_text())
    data["name"] = "gs-calibrated"
    data["calibration"] = _calibration(base)
    # A dict is validated and written as given (relative to the file's folder).
    data["structure"]["file"] = "dishsurf:structures/generic-small"
    path = write_telescope(data, tmp_path / "cal.toml")
    tel = load_telescope(path)
    assert tel.calibration.date.isoformat() == "2026-12-17"
    assert geometry_digest(tel) != geometry_digest(base)
    assert tel.geometry_lineage[0] == geometry_digest(base)
    # And the validated model written back gives itself.
    again = load_telescope(write_telescope(tel, tmp_path / "again.toml"))
    assert DUMP(again) == DUMP(tel)
    assert geometry_digest(again) == geometry_digest(tel)
    assert again.camera("U02C1").calibration.pose_covariance[5][5] == 1e-6
    assert telescope_dict(tel, tmp_path)["calibration"]["id"] == "gs-cal-1"


def test_a_bad_dict_is_refused_in_one_line_and_nothing_is_written(tmp_path):
    data = tomllib.loads(_preset_path("generic-small").read_text())
    data["optics"]["focal_length_m"] = -4.8
    with pytest.raises(InputError) as err:
        write_telescope(data, tmp_path / "bad.toml")
    assert "optics.focal_length_m" in str(err.value) and "\n" not in str(err.value)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(InputError, match="expected a Telescope or a dict"):
        write_telescope("generic-small", tmp_path / "x.toml")


def test_a_preset_named_file_describing_something_else_is_still_refused(tmp_path):
    tel = load_telescope("generic-small")
    doc = telescope_dict(tel, tmp_path)
    doc["optics"]["edge_taper_db"] = 11.0
    path = write_telescope(doc, tmp_path / "gs.toml")
    with pytest.raises(InputError, match="differs from the preset"):
        load_telescope(path)
    # Validated on its own it is fine.
    assert telescope_from_dict(doc).optics.edge_taper_db == 11.0


def test_calibrating_twice_keeps_the_whole_lineage(tmp_path):
    from dishsurf.io.telescope_toml import calibrated_dict

    base = load_telescope("generic-small")
    data = telescope_dict(base, tmp_path)
    data["name"] = "gs-field"
    first = load_telescope(write_telescope(data, tmp_path / "field.toml"))
    cam = first.camera("U04C1").camera
    moved = Pose(cam.pose.rotation, cam.pose.centre_m + 0.02)  # 2 cm along each axis
    k = first.target_table.ids.index("L02T03")
    survey = {"L02T03": (first.target_table.xyz_m[k] + 1e-3, 1e-4)}
    doc = calibrated_dict(
        first,
        calibration_id="c1",
        date="2026-12-01",
        survey_sha256="aa" * 32,
        cameras=[Camera(cam.intrinsics, moved, id="U04C1")],
        targets=survey,
        folder=tmp_path,
    )
    one = load_telescope(write_telescope(doc, tmp_path / "c1.toml"))
    assert np.allclose(one.camera("U04C1").camera.pose.centre_m, cam.pose.centre_m + 0.02)
    assert np.allclose(one.target_table.xyz_m[k], survey["L02T03"][0], atol=0)
    assert one.geometry_lineage == (geometry_digest(first),)
    doc2 = calibrated_dict(
        one, calibration_id="c2", date="2026-12-17", survey_sha256="bb" * 32, folder=tmp_path
    )
    two = load_telescope(write_telescope(doc2, tmp_path / "c2.toml"))
    assert two.geometry_lineage == (geometry_digest(one), geometry_digest(first))
    # c2 calibrates nothing itself: back to the design, the same geometry as the first.
    assert geometry_digest(two) == geometry_digest(first)
    with pytest.raises(InputError, match="survey_sha256"):
        calibrated_dict(one, calibration_id="c3", date="2026-12-18", survey_sha256="x")
