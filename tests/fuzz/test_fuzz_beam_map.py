"""Beam-map files (dishsurf-beammap/1, text and FITS) under mutations of files the
program wrote."""

from __future__ import annotations

import numpy as np
import pytest
from _mutate import PROFILE, assert_one_line_naming, mutated
from hypothesis import given, settings
from hypothesis import strategies as st

from dishsurf.errors import InputError
from dishsurf.holography import BeamMap
from dishsurf.io.beam_map import BeamMapRecord, beam_map_fits_bytes, beam_map_text, read_beam_map

# Keys and columns a refusal may name instead of a line.
FIELDS = (
    "format",
    "key",
    "column",
    "raster",
    "map axis",
    "beam map",
    "boresight",
    "frequency_hz",
    "snr",
    "reference_amplitude",
    "sampling",
    "FITS",
    "table",
    "sample",
    "raster_",
)


def _record():
    rng = np.random.default_rng(12)
    u = (np.arange(6) - 3) * 1e-3
    values = rng.normal(size=(6, 6)) + 1j * rng.normal(size=(6, 6))
    beam = BeamMap(values, u, u, 12e9, np.array([1 + 0.5j, 0.9 + 0.6j]), np.array([0.0, 36.0]))
    return BeamMapRecord(
        beam,
        telescope="generic-small",
        time_utc="2026-12-01T03:00:00Z",
        elevation_deg=50.0,
        centre_az_deg=180.0,
        sample_time_s=0.1,
        source="beacon",
        reference_amplitude=rng.random((6, 6)),
    )


def _scattered():
    from dishsurf.holography.gridding import BeamSamples, raster_axis

    rng = np.random.default_rng(13)
    axis = raster_axis(6, 1e-3)
    u, v = rng.uniform(-3e-3, 2e-3, 40), rng.uniform(-3e-3, 2e-3, 40)
    beam = BeamSamples(u, v, rng.normal(size=40) + 1j * rng.normal(size=40), axis, axis, 12e9)
    return BeamMapRecord(
        beam, telescope="generic-small", time_utc="2026-12-01T03:00:00Z", elevation_deg=50.0,
        centre_az_deg=180.0, sample_time_s=0.1, source="tower", near_field_corrected=True,
    )  # fmt: skip


@pytest.fixture(scope="module")
def seeds():
    rec = _record()
    return {
        "beam.txt": beam_map_text(rec).encode(),
        "beam.fits": beam_map_fits_bytes(rec),
        "scattered.txt": beam_map_text(_scattered()).encode(),
    }


def _check(rec):
    b = rec.beam
    assert b.values.ndim in (1, 2) and np.all(np.isfinite(b.values))
    assert b.frequency_hz > 0 and 0.0 <= rec.elevation_deg <= 90.0
    assert rec.sample_time_s > 0 and rec.telescope and rec.source


def test_the_seeds_read(seeds, tmp_path):
    for name, data in seeds.items():
        (tmp_path / name).write_bytes(data)
        _check(read_beam_map(tmp_path / name))


@pytest.mark.parametrize("name", ["beam.txt", "beam.fits", "scattered.txt"])
@settings(PROFILE)
@given(data=st.data())
def test_mutated_beam_maps_read_or_are_refused_in_one_line(seeds, tmp_path_factory, name, data):
    bad = data.draw(mutated(seeds[name]), label="file")
    path = tmp_path_factory.mktemp("fuzz") / name
    path.write_bytes(bad)
    try:
        _check(read_beam_map(path))
    except InputError as exc:
        assert_one_line_naming(exc, name, fields=FIELDS, whole_file=("no header line", "NUL"))
    assert path.read_bytes() == bad
