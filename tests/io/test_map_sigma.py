"""A reference map's sigma in ``dishsurf measure --reference-map`` (docs/measure.md).

The map's sigma, after the same best fit, is added in quadrature to the change's; the
parts are kept apart in ``actuators.csv`` and ``summary.json`` and read back; a map
without sigma gives a note. The truth for the after-fit sigma is the spread of noisy
maps through the stroke stage itself (:func:`~dishsurf.actuators.correction.
correct_surface`), not the propagation formula.
"""

import json

import numpy as np
import pytest

from cli.epochs_support import cli, ok
from dishsurf.actuators.correction import correct_surface
from dishsurf.actuators.corrections import actuator_ids
from dishsurf.actuators.panels import influence_matrix
from dishsurf.cli.measure import _sigma_line
from dishsurf.errors import InputError
from dishsurf.io.actuator_maps import read_actuator_values
from dishsurf.io.products import read_measurement, solve_again
from dishsurf.io.reference_map import read_map_sigma
from dishsurf.pipeline import measure_epoch, panel_sample_points
from dishsurf.telescope import load_telescope

TEL = load_telescope("generic-small")
IDS = actuator_ids(TEL.layout)
MAP_SIGMA_MM = 0.04


def _write_map(path, *, sigma_mm=None, seed=5):
    rng = np.random.default_rng(seed)
    dev = rng.normal(0.0, 0.05, len(IDS))
    cols = "id,deviation_mm" + ("" if sigma_mm is None else ",sigma_mm")
    rows = [
        f"{i},{float(d)!r}" + ("" if sigma_mm is None else f",{float(s)!r}")
        for i, d, s in zip(IDS, dev, np.broadcast_to(sigma_mm or 0.0, dev.shape), strict=True)
    ]
    path.write_text("# elevation_deg=50\n" + cols + "\n" + "\n".join(rows) + "\n")
    return path


@pytest.fixture(scope="module")
def targets(epochs):
    """The readings of epoch e2 (from its products: no frames read again)."""
    return read_measurement(epochs / "old-result").targets


@pytest.fixture(scope="module")
def with_sigma(epochs, tmp_path_factory):
    """``measure --json`` with a map of 0.04 mm sigma at every actuator: out, stdout."""
    d = tmp_path_factory.mktemp("map-sigma")
    ref_map = _write_map(d / "map.csv", sigma_mm=MAP_SIGMA_MM)
    out = d / "result"
    r = ok(cli("measure", epochs / "ref", epochs / "e2", "--out", out, "--no-plot", "--json",
               "--reference-map", ref_map))  # fmt: skip
    return out, json.loads(r.stdout)


def _column(path, name):
    return read_actuator_values(path, IDS, column=name + "_mm", accept_units=True)[0] * 1e3


def test_the_sigma_is_the_hypot_of_the_change_and_the_map(with_sigma, targets):
    out, doc = with_sigma
    parts = doc["actuator_sigma"]
    assert parts["included"] == ["change", "reference_map"]
    csv = out / "actuators.csv"
    total, change, ref = (_column(csv, c) for c in ("sigma", "sigma_change", "sigma_reference_map"))
    np.testing.assert_allclose(total, np.hypot(change, ref), rtol=1e-12)
    # The change's part is what the cameras alone give (the same readings, no map).
    alone = measure_epoch(TEL, None, None, targets=targets)
    np.testing.assert_allclose(change, alone.sigma_m * 1e3, rtol=1e-9)
    # The map's part after the best fit: a few per cent below the stated 0.04 mm (the
    # fit takes ~p / A = 5 / 128 of its variance), never above it.
    assert np.all(ref <= MAP_SIGMA_MM * (1 + 1e-9))
    assert np.sqrt(np.mean(ref**2)) == pytest.approx(MAP_SIGMA_MM, rel=0.05)
    assert parts["sigma_rms_mm"] == pytest.approx(np.sqrt(np.mean(total**2)), rel=1e-9)
    assert parts["sigma_reference_map_rms_mm"] == pytest.approx(np.sqrt(np.mean(ref**2)))
    assert "reference map 0.03" in _sigma_line(parts)  # the human summary says it too


def test_the_map_sigma_after_the_fit_is_the_spread_of_noisy_maps(targets):
    # Map noise of a stated, uneven sigma (larger outside) through the stroke stage
    # as the measurement hands it the map: at the actuators and on the panel samples.
    f = TEL.focal_length_m
    act = TEL.layout.actuators
    sigma = 1e-5 * (1.0 + 3.0 * act.radius_m / act.radius_m.max())  # m
    m = measure_epoch(
        TEL, None, None, targets=targets, reference_map=np.zeros(len(IDS)),
        reference_map_sigma_m=sigma,
    )  # fmt: skip
    xy = panel_sample_points(TEL.layout, per_side=2)
    xyz = np.column_stack([xy, (xy**2).sum(1) / (4.0 * f)])
    g = influence_matrix(TEL.layout, f, xy)
    rng = np.random.default_rng(3)
    draws = []
    for _ in range(60):
        noise = rng.normal(0.0, sigma)
        c = correct_surface(TEL, xyz, g @ noise, actuator_deviation_m=noise)
        draws.append(c.actuator_deviation_m)
    spread = np.std(draws, axis=0, ddof=1)
    # 60 draws: each actuator's spread to ~9 %, the pooled ratio to ~1.5 %.
    ratio = np.sqrt(np.mean(spread**2) / np.mean(m.sigma_reference_map_m**2))
    assert ratio == pytest.approx(1.0, abs=0.04), ratio
    np.testing.assert_allclose(spread, m.sigma_reference_map_m, rtol=0.35)
    # The change's part is the cameras' alone, whatever the map's sigma.
    np.testing.assert_allclose(m.sigma_m, np.hypot(m.sigma_change_m, m.sigma_reference_map_m))


def test_the_predicted_residual_carries_the_map_sigma(targets):
    zero = np.zeros(len(IDS))
    s = MAP_SIGMA_MM * 1e-3
    without = measure_epoch(TEL, None, None, targets=targets, reference_map=zero)
    with_map = measure_epoch(
        TEL, None, None, targets=targets, reference_map=zero,
        reference_map_sigma_m=np.full(len(IDS), s),
    )  # fmt: skip
    np.testing.assert_array_equal(with_map.deviation_m, without.deviation_m)
    # The corrected surface copies the map's error: its half-path variance adds to the
    # prediction. Half-path factor squared 1 / (1 + r^2 / 4F^2): 1 at the vertex, 0.72
    # at generic-small's rim; the fit takes ~4 % of the map's variance.
    added = with_map.residual_half_path_rms_m**2 - without.residual_half_path_rms_m**2
    rim = 1.0 / (1.0 + (TEL.optics.diameter_m / 2) ** 2 / (4 * TEL.focal_length_m**2))
    assert 0.9 * rim * s**2 < added < 1.0 * s**2
    np.testing.assert_allclose(
        with_map.strokes.sigma_mm, np.hypot(without.sigma_m, with_map.sigma_reference_map_m) * 1e3
    )
    assert np.all(with_map.beam.pointing_sigma_arcsec > without.beam.pointing_sigma_arcsec)


def test_the_parts_read_back_and_solve_again(with_sigma):
    out, _ = with_sigma
    products = read_measurement(out)
    assert products.summary["actuator_sigma"]["included"] == ["change", "reference_map"]
    again = solve_again(products, TEL)
    ref = _column(out / "actuators.csv", "sigma_reference_map")
    np.testing.assert_allclose(again.sigma_reference_map_m * 1e3, ref, rtol=1e-9)
    # The table reads back as a map whose sigma is the total.
    total = read_map_sigma(out / "actuators.csv", IDS) * 1e3
    np.testing.assert_allclose(total, again.sigma_m * 1e3, rtol=1e-9)


def test_a_map_without_sigma_gets_a_note(epochs, tmp_path):
    ref_map = _write_map(tmp_path / "map.csv")
    out = tmp_path / "result"
    r = ok(cli("measure", epochs / "ref", epochs / "e2", "--out", out, "--no-plot", "--json",
               "--reference-map", ref_map))  # fmt: skip
    doc = json.loads(r.stdout)
    note = "the map's own uncertainty is not included"
    assert sum(note in line for line in r.stderr.splitlines()) == 1
    assert any(note in n for n in doc["notes"])
    assert doc["actuator_sigma"]["included"] == ["change"]
    assert doc["actuator_sigma"]["sigma_reference_map_rms_mm"] is None
    assert "change since the reference epoch alone" in _sigma_line(doc["actuator_sigma"])
    lines = [x for x in (out / "actuators.csv").read_text().splitlines() if x[0] != "#"]
    at = lines[0].split(",").index("sigma_reference_map_mm")
    assert all(row.split(",")[at] == "nan" for row in lines[1:])


def test_a_stroke_table_without_sigmas_reads_as_a_map_without_sigma(tmp_path):
    path = tmp_path / "strokes.csv"
    path.write_text("id,deviation_mm,sigma_mm\n" + "".join(f"{i},0.1,nan\n" for i in IDS))
    assert read_map_sigma(path, IDS) is None
    path.write_text("id,deviation_mm,sigma_mm\n" + "".join(f"{i},0.1,-0.01\n" for i in IDS))
    with pytest.raises(InputError, match="expected >= 0"):
        read_map_sigma(path, IDS)
