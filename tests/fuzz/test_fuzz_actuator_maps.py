"""Actuator maps (reference maps, positions) under mutations of files the program writes."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from _mutate import PROFILE, assert_one_line_naming, mutated
from hypothesis import given, settings
from hypothesis import strategies as st

from dishsurf.actuators.corrections import StrokeTable, actuator_ids, write_stroke_csv
from dishsurf.errors import DishsurfWarning, InputError
from dishsurf.io.actuator_maps import read_actuator_values
from dishsurf.telescope import load_telescope

TEL = load_telescope("generic-small")
IDS = actuator_ids(TEL.layout)
TRAVEL = (TEL.actuators.stroke_min_mm, TEL.actuators.stroke_max_mm)


def _actuators_csv(tmp_path):
    """An actuators.csv as ``dishsurf measure`` writes it (read back as positions)."""
    rng = np.random.default_rng(4)
    act = TEL.layout.actuators
    n = len(IDS)
    stroke = rng.normal(0.0, 0.3, n)
    table = StrokeTable(
        ids=IDS,
        ring=np.asarray(act.boundary, dtype=int),
        azimuth_deg=np.degrees(act.azimuth_rad),
        radius_m=np.asarray(act.radius_m, dtype=float),
        deviation_mm=-stroke,
        sigma_mm=np.full(n, 0.02),
        stroke_mm=stroke,
        position_mm=np.clip(stroke + 1.0, *TRAVEL),
        flags=tuple("clipped" if k % 17 == 0 else "" for k in range(n)),
    )
    return write_stroke_csv(tmp_path / "actuators.csv", table).read_bytes()


def _reference_map():
    values = np.round(np.random.default_rng(5).normal(0.0, 0.2, len(IDS)), 4)
    text = (
        "# reference map from holography\n# elevation_deg=50 deg\n"
        "# time_utc=2026-12-01T03:00:00Z\nid,deviation_mm\n"
        + "".join(f"{i},{v}\n" for i, v in zip(IDS, values, strict=True))
    )
    return text.encode()


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    return {
        "actuators.csv": (_actuators_csv(tmp_path_factory.mktemp("seed")), "position_mm", TRAVEL),
        "reference_map.csv": (_reference_map(), "deviation_mm", None),
    }


def _read(path, column, travel, accept_units):
    values, meta = read_actuator_values(
        path, IDS, column=column, travel_mm=travel, accept_units=accept_units
    )
    assert values.shape == (len(IDS),) and np.isfinite(values).all()
    assert all(isinstance(k, str) and isinstance(v, str) for k, v in meta.items())
    if "elevation_deg" in meta:
        assert 0.0 <= float(meta["elevation_deg"]) <= 90.0  # what measure does with it
    if not accept_units:
        assert np.abs(values).max() <= 0.1  # m
        if travel is not None:
            assert (values >= travel[0] * 1e-3).all() and (values <= travel[1] * 1e-3).all()
    return values


def test_the_seeds_read(seeds, tmp_path):
    for name, (data, column, travel) in seeds.items():
        path = tmp_path / name
        path.write_bytes(data)
        _read(path, column, travel, False)


@pytest.mark.parametrize("name", ["actuators.csv", "reference_map.csv"])
@settings(PROFILE)
@given(data=st.data())
def test_mutated_actuator_maps_read_or_are_refused_in_one_line(seeds, tmp_path_factory, name, data):
    seed, column, travel = seeds[name]
    bad = data.draw(mutated(seed), label="file")
    accept = data.draw(st.booleans(), label="accept_units")
    path = tmp_path_factory.mktemp("fuzz") / name
    path.write_bytes(bad)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DishsurfWarning)
        try:
            _read(path, column, travel, accept)
        except InputError as exc:
            assert_one_line_naming(
                exc, name, fields=(column.rpartition("_")[0],), whole_file=("no header line",)
            )
    assert path.read_bytes() == bad
