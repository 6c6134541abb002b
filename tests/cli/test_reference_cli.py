"""``dishsurf reference renew`` as a user runs it, on the shared generic-small epochs."""

import json

import numpy as np
from epochs_support import cli, ok

from dishsurf.actuators.corrections import actuator_ids
from dishsurf.io.actuator_maps import read_actuator_values
from dishsurf.io.inputs import read_measurement_inputs
from dishsurf.io.reference_map import read_map_sigma
from dishsurf.telescope import load_telescope


def _refused(result, message):
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1, result.output
    assert lines[0].startswith("error: ") and message in lines[0], lines[0]


def test_renew_writes_a_map_measure_reads_and_its_lineage(epochs, tmp_path):
    ids = actuator_ids(load_telescope("generic-small").layout)
    old = tmp_path / "old.csv"
    old.write_text(
        "# elevation_deg=50\nid,deviation_mm,sigma_mm\n" + "".join(f"{i},0.05,0.02\n" for i in ids)
    )
    out = tmp_path / "new.csv"
    args = ["reference", "renew", epochs / "ref", epochs / "e2", "--reference-map", old]
    result = ok(cli(*args, "--out", out, "--json", "--replaced-target", "L01T01"))
    record = json.loads(result.stdout)
    assert record["format"] == "dishsurf-renewal/1"
    ref_id = json.loads((epochs / "ref" / "epoch.json").read_text())["content_id"]
    assert record["old_reference"]["content_id"] == ref_id
    assert {"id": "L01T01", "reason": "given"} in record["tie"]["replaced_targets"]
    assert json.loads((tmp_path / "new.renewal.json").read_text()) == record
    # What --reference-map reads; the sigma holds the old map's 0.02 mm and the tie's.
    deviation, meta = read_actuator_values(out, ids, column="deviation_mm")
    sigma = read_map_sigma(out, ids)
    assert meta["renewed_from"] == ref_id and float(meta["elevation_deg"]) == 50.0
    assert np.all(np.isfinite(deviation)) and np.all(sigma >= 0.02e-3 - 1e-9)  # m
    # Measuring with it against another reference than the one it describes says so.
    wrong = read_measurement_inputs(epochs / "ref", epochs / "e3", reference_map=out).notes
    right = read_measurement_inputs(epochs / "e2", epochs / "e3", reference_map=out).notes
    assert any("the reference map describes epoch" in n for n in wrong)
    assert not any("describes epoch" in n for n in right)
    # Renewing from another epoch than the one the map describes is refused.
    again = ["reference", "renew", epochs / "ref", epochs / "e3", "--reference-map", out]
    _refused(cli(*again, "--out", tmp_path / "n2.csv"), "the map describes epoch")
    assert not (tmp_path / "n2.csv").exists()


def test_unknown_ids_and_outputs_over_inputs_are_refused(epochs, tmp_path):
    args = ["reference", "renew", epochs / "ref", epochs / "e2"]
    _refused(cli(*args, "--out", tmp_path / "m.csv", "--replaced-target", "Z9"), "no such target")
    _refused(cli(*args, "--out", tmp_path / "m.csv", "--serviced-camera", "C9"), "no such camera")
    _refused(cli(*args, "--out", epochs / "ref" / "m.csv"), "inside the input folder")
    assert not (tmp_path / "m.csv").exists()
