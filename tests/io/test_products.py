"""Products of a measurement: the schema, read back, solved again, strokes as a map."""

import json

import numpy as np
import pytest

from cli.epochs_support import cli, ok
from dishsurf.actuators.corrections import CSV_COLUMNS, actuator_ids
from dishsurf.errors import InputError
from dishsurf.io.actuator_maps import read_actuator_values
from dishsurf.io.products import (
    MEASUREMENT_FORMAT,
    OPTION_KEYS,
    PROVENANCE_KEYS,
    SIGMA_PART_COLUMNS,
    TARGET_COLUMNS,
    read_measurement,
    solve_again,
)
from dishsurf.telescope import load_telescope


@pytest.fixture(scope="module")
def measured(epochs, tmp_path_factory):
    """A measurement with a reference map and a fitted Zernike order, and its folder."""
    d = tmp_path_factory.mktemp("products")
    ids = actuator_ids(load_telescope("generic-small").layout)
    rng = np.random.default_rng(5)
    ref_map = d / "map.csv"
    ref_map.write_text(
        "# elevation_deg=50\nid,deviation_mm\n"
        + "".join(
            f"{i},{float(v)!r}\n" for i, v in zip(ids, rng.normal(0, 0.05, len(ids)), strict=True)
        )
    )
    out = d / "result"
    ok(
        cli(
            "measure",
            epochs / "ref",
            epochs / "e2",
            "--out",
            out,
            "--no-plot",
            "--reference-map",
            ref_map,
            "--zernike-order",
            "4",
        )
    )
    return out, ref_map


def test_summary_follows_the_schema(measured, epochs):
    out, ref_map = measured
    doc = json.loads((out / "summary.json").read_text())
    assert doc["format"] == MEASUREMENT_FORMAT
    prov = doc["provenance"]
    assert tuple(prov) == PROVENANCE_KEYS
    assert set(prov["options"]) == set(OPTION_KEYS)
    e2 = json.loads((epochs / "e2" / "epoch.json").read_text())
    assert prov["epoch"]["content_id"] == e2["content_id"]
    assert prov["geometry_digest"] == e2["geometry_digest"]
    assert prov["reference_map"]["path"] == str(ref_map)
    assert prov["options"]["zernike_order"] == 4
    assert prov["software"]["dishsurf"]
    header = (out / "targets.csv").read_text().splitlines()[0]
    assert tuple(header.split(",")) == TARGET_COLUMNS


def test_solved_again_from_the_products_gives_the_same_strokes(measured):
    out, _ = measured
    products = read_measurement(out)
    tel = load_telescope("generic-small")
    again = solve_again(products, tel)
    ids = actuator_ids(tel.layout)
    written, _ = read_actuator_values(out / "actuators.csv", ids, column="stroke_mm")
    np.testing.assert_allclose(again.strokes.stroke_mm * 1e-3, written, rtol=0, atol=1e-12)
    assert again.summary()["zernike_order"] == products.summary["zernike_order"]
    # The pointing and feed with their sigmas repeat too (the same solve).
    for key in ("pointing_xel_arcsec", "pointing_el_sigma_arcsec", "feed_correction_sigma_mm"):
        np.testing.assert_allclose(again.summary()[key], products.summary[key], rtol=1e-9)


def test_the_drift_covariance_reads_back(measured):
    out, _ = measured
    doc = json.loads((out / "summary.json").read_text())
    products = read_measurement(out)
    for entry, cam in zip(doc["cameras"], products.targets.cameras, strict=True):
        cov = np.array(entry["drift_covariance"], dtype=float)
        assert cov.shape == (4, 4)
        np.testing.assert_array_equal(cam.drift_covariance, cov)
        # Its diagonal, in the units of the names: arcsec and ppm.
        np.testing.assert_allclose(
            entry["drift_sigma_rot_arcsec"], np.sqrt(np.diag(cov)[:3]) * 180 / np.pi * 3600
        )
        assert 0 < entry["drift_sigma_rot_arcsec"][0] < 10


def test_stroke_table_reads_back_as_a_reference_map(measured):
    out, _ = measured
    ids = actuator_ids(load_telescope("generic-small").layout)
    values, meta = read_actuator_values(out / "actuators.csv", ids, column="deviation_mm")
    assert np.isfinite(values).all()
    assert float(meta["elevation_deg"]) == 50.0 and meta["time_utc"] and meta["source"]
    lines = (out / "actuators.csv").read_text().splitlines()
    assert tuple(lines[3].split(",")) == CSV_COLUMNS + SIGMA_PART_COLUMNS


def test_a_changed_input_is_refused_when_solving_again(measured, tmp_path):
    out, ref_map = measured
    products = read_measurement(out)
    original = ref_map.read_bytes()
    try:
        ref_map.write_bytes(original.replace(b"# elevation_deg=50", b"# elevation_deg=51"))
        with pytest.raises(InputError, match="changed since the measurement"):
            solve_again(products, load_telescope("generic-small"))
    finally:
        ref_map.write_bytes(original)


def test_incomplete_folder_is_not_read(measured, tmp_path):
    with pytest.raises(InputError, match=r"not a complete measurement \(no summary.json\)"):
        read_measurement(tmp_path)


@pytest.mark.parametrize("scale", ["4", "reml"])
def test_a_scaled_prior_is_solved_again_the_same(epochs, tmp_path, scale):
    # The motion prior recorded is the one the solve used (after the scale); solved
    # again it needs no scale of its own.
    out = tmp_path / "scaled"
    ok(cli("measure", epochs / "ref", epochs / "e2", "--out", out, "--no-plot",
           "--prior-scale", scale))  # fmt: skip
    products = read_measurement(out)
    tel = load_telescope("generic-small")
    again = solve_again(products, tel)
    ids = actuator_ids(tel.layout)
    written, _ = read_actuator_values(out / "actuators.csv", ids, column="stroke_mm")
    np.testing.assert_allclose(again.strokes.stroke_mm * 1e-3, written, rtol=0, atol=1e-12)
    assert again.summary()["prior_scale"] == 1.0
