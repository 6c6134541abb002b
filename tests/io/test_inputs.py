"""The inputs of a measurement, read and checked in one place."""

import pytest

from dishsurf.actuators.corrections import actuator_ids
from dishsurf.errors import InputError
from dishsurf.io.inputs import read_measurement_inputs


def test_inputs_with_a_map_from_another_elevation_say_so(epochs, tmp_path):
    got = read_measurement_inputs(epochs / "ref", epochs / "e2")
    assert got.telescope.name == "generic-small" and got.notes == ()
    ids = actuator_ids(got.telescope.layout)
    holo = tmp_path / "holo.csv"
    holo.write_text("# elevation_deg=20\nid,deviation_mm\n" + "".join(f"{i},0.1\n" for i in ids))
    got = read_measurement_inputs(epochs / "ref", epochs / "e2", reference_map=holo)
    assert got.reference_map_m.max() == pytest.approx(1e-4)  # m
    assert got.reference_map_path == holo
    assert got.notes == (
        "the reference map was measured at 20 deg elevation, the reference epoch at 50 deg: "
        "gravity differs between them",
    )


def test_positions_beyond_the_travel_are_refused(epochs, tmp_path):
    ids = actuator_ids(read_measurement_inputs(epochs / "ref", epochs / "e2").telescope.layout)
    now = tmp_path / "now.csv"
    now.write_text("id,position_mm\n" + "".join(f"{i},9.0\n" for i in ids))  # travel +-5 mm
    with pytest.raises(InputError, match=r"now\.csv.*travel"):
        read_measurement_inputs(epochs / "ref", epochs / "e2", actuators_now=now)


def test_a_swapped_pair_is_refused(epochs):
    with pytest.raises(InputError, match="swapped"):
        read_measurement_inputs(epochs / "e2", epochs / "ref")
