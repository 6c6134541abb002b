"""The dishsurf-beammap/1 file: bit-identical round trips (text, FITS) and refusals."""

import numpy as np
import pytest

from dishsurf.errors import InputError
from dishsurf.holography import BeamMap, MapConvention
from dishsurf.io.beam_map import (
    BEAMMAP_FORMAT,
    BeamMapRecord,
    beam_map_text,
    read_beam_map,
    write_beam_map,
)


def _record(rng, *, ref=True, n_u=8, n_v=6):
    u = (np.arange(n_u) - n_u // 2) * 1.3e-3
    v = (np.arange(n_v) - n_v // 2) * 0.7e-3
    values = rng.normal(size=(n_v, n_u)) + 1j * rng.normal(size=(n_v, n_u))
    beam = BeamMap(
        values,
        u,
        v,
        11.7e9 + rng.random(),
        rng.normal(size=3) + 1j * rng.normal(size=3),
        np.array([0.0, 17.0, n_u * n_v - 0.5]),
        snr=float(rng.uniform(10, 1e4)),
        source_distance_m=float(rng.uniform(1e6, 4e7)),
        convention=MapConvention(phase_sign=-1, v_sign=-1, swap_uv=True, defocus_sign=-1),
    )
    return BeamMapRecord(
        beam,
        telescope="generic-small",
        time_utc="2026-12-01T03:04:05.250000+00:00",
        elevation_deg=float(rng.uniform(5, 85)),
        centre_az_deg=float(rng.uniform(0, 360)),
        sample_time_s=float(rng.uniform(0.01, 1)),
        source="beacon 11.7 GHz",
        reference_amplitude=rng.random((n_v, n_u)) if ref else None,
    )


def _same(a, b):
    for key in ("values", "u", "v", "boresight", "boresight_time"):
        x, y = getattr(a.beam, key), getattr(b.beam, key)
        assert x.dtype == y.dtype and np.array_equal(x, y), key  # bit-identical
    for key in ("frequency_hz", "snr", "source_distance_m", "convention"):
        assert getattr(a.beam, key) == getattr(b.beam, key), key
    for key in ("telescope", "time_utc", "elevation_deg", "centre_az_deg", "sample_time_s"):
        assert getattr(a, key) == getattr(b, key), key
    assert a.source == b.source
    if a.reference_amplitude is None:
        assert b.reference_amplitude is None
    else:
        assert np.array_equal(a.reference_amplitude, b.reference_amplitude)


@pytest.mark.parametrize("name", ["beam.txt", "beam.csv", "beam.fits"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_round_trips_are_bit_identical(tmp_path, name, seed):
    rec = _record(np.random.default_rng(seed), ref=seed != 1)
    path = write_beam_map(tmp_path / name, rec)
    back = read_beam_map(path)
    _same(rec, back)
    # And again: writing what was read gives the same bytes.
    again = write_beam_map(tmp_path / f"again-{name}", back)
    assert again.read_bytes() == path.read_bytes()


def test_fits_is_fits(tmp_path):
    from astropy.io import fits

    path = write_beam_map(tmp_path / "b.fits", _record(np.random.default_rng(3)))
    with fits.open(path) as hdul:
        assert hdul[0].header["format"] == BEAMMAP_FORMAT
        assert hdul["SAMPLES"].columns.names[:6] == ["kind", "u", "v", "time_index", "re", "im"]


def test_amplitude_phase_columns_and_any_row_order(tmp_path):
    rec = _record(np.random.default_rng(4), ref=False)
    text = beam_map_text(rec).splitlines()
    head = [line for line in text if line.startswith("#")]
    rows = [line.split(",") for line in text if not line.startswith("#")][1:]
    polar = ["kind,v,u,time_index,amplitude,phase_deg"]
    for kind, u, v, t, re, im in rows:
        z = complex(float(re), float(im))
        polar.append(f"{kind},{v},{u},{t},{abs(z)!r},{float(np.degrees(np.angle(z)))!r}")
    # Rows reversed: the reader places every sample by its (u, v).
    path = tmp_path / "polar.txt"
    path.write_text("\n".join(head + [polar[0]] + polar[:0:-1]) + "\n")
    back = read_beam_map(path)
    assert np.allclose(back.beam.values, rec.beam.values, rtol=1e-14, atol=1e-14)
    order = np.argsort(back.beam.boresight_time)  # boresight rows keep the file's order
    assert np.array_equal(back.beam.boresight_time[order], rec.beam.boresight_time)
    assert np.allclose(back.beam.boresight[order], rec.beam.boresight, rtol=1e-14, atol=1e-14)


def _edited(tmp_path, old, new, *, count=1):
    text = beam_map_text(_record(np.random.default_rng(5))).replace(old, new, count)
    path = tmp_path / "bad.txt"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("# elevation_deg=", "# elevation deg ", r"bad\.txt: key elevation_deg missing"),
        ("# frequency_hz=", "# frequency_ghz=", r"line 4: frequency_ghz is in the wrong unit"),
        ("# sample_time_s=", "# sample_time_ms=", r"sample_time_ms is in the wrong unit"),
        ("dishsurf-beammap/1\n", "dishsurf-beammap/2\n", r"format 'dishsurf-beammap/2'"),
        ("# elevation_deg=", "# elevation_deg=9", r"elevation_deg is '9.*expected 0 to 90"),
        ("# time_utc=2026-12-01T03:04:05.250000+00:00", "# time_utc=2026-12-01T03:04:05",
         r"time_utc .* expected an ISO 8601 UTC time"),
        ("# phase_sign=-1", "# phase_sign=2", r"phase_sign is '2', expected \+1 or -1"),
        ("# sampling=grid", "# sampling=scattered",
         r"key raster_n_u missing, expected with sampling 'scattered'"),
        ("# sampling=grid", "# sampling=spiral", r"sampling 'spiral', expected 'grid' or"),
        ("# sampling=grid", "# sampling=grid\n# raster_n_u=8", r"raster_n_u with sampling 'grid'"),
        ("map,", "map,nan", r"bad\.txt line \d+: column u is 'nan-?", ),
        ("re,im", "re,imag", r"column 'imag', expected"),
        ("# snr=", "# colour=", r"colour is not a key of dishsurf-beammap/1"),
    ],
)  # fmt: skip
def test_refusals_name_the_file_and_place(tmp_path, old, new, message):
    path = _edited(tmp_path, old, new)
    with pytest.raises(InputError, match=message) as info:
        read_beam_map(path)
    assert "\n" not in str(info.value)


def test_nan_values_and_ragged_rasters_are_refused(tmp_path):
    rec = _record(np.random.default_rng(6), ref=False)
    lines = beam_map_text(rec).splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("map,"))
    cells = lines[first].split(",")
    nan = lines[:first] + [",".join(cells[:4] + ["nan"] + cells[5:])] + lines[first + 1 :]
    (tmp_path / "nan.txt").write_text("\n".join(nan))
    with pytest.raises(InputError, match=rf"nan\.txt line {first + 1}: column re is 'nan'"):
        read_beam_map(tmp_path / "nan.txt")
    ragged = lines[:first] + lines[first + 1 :]  # one sample missing
    (tmp_path / "ragged.txt").write_text("\n".join(ragged))
    with pytest.raises(InputError, match=r"ragged\.txt: ragged raster: 47 map samples .*1 cells"):
        read_beam_map(tmp_path / "ragged.txt")
    twice = lines + [lines[first]]
    (tmp_path / "twice.txt").write_text("\n".join(twice))
    with pytest.raises(InputError, match=r"twice\.txt: ragged raster: .*1 repeated"):
        read_beam_map(tmp_path / "twice.txt")


def test_uneven_axes_and_short_rows_are_refused(tmp_path):
    rec = _record(np.random.default_rng(7), ref=False)
    text = beam_map_text(rec)
    u0 = repr(float(rec.beam.u[0]))
    (tmp_path / "uneven.txt").write_text(text.replace(f"map,{u0},", "map,-0.0099,"))
    with pytest.raises(InputError, match=r"uneven\.txt: map axis u must be evenly spaced"):
        read_beam_map(tmp_path / "uneven.txt")
    short = text.replace("\nmap,", "\nmap,0.0\nmap,", 1)
    (tmp_path / "short.txt").write_text(short)
    with pytest.raises(InputError, match=r"short\.txt line \d+: 2 fields, expected 6"):
        read_beam_map(tmp_path / "short.txt")


def test_a_damaged_fits_file_is_refused_in_one_line(tmp_path):
    path = write_beam_map(tmp_path / "b.fits", _record(np.random.default_rng(8)))
    data = path.read_bytes()
    (tmp_path / "cut.fits").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"cut\.fits") as info:
        read_beam_map(tmp_path / "cut.fits")
    assert "\n" not in str(info.value)


def test_record_checks_its_provenance():
    rec = _record(np.random.default_rng(9), ref=False)
    with pytest.raises(InputError, match="elevation_deg"):
        BeamMapRecord(rec.beam, "t", rec.time_utc, 95.0, 0.0, 0.1, "s")
    with pytest.raises(InputError, match="reference_amplitude"):
        BeamMapRecord(rec.beam, "t", rec.time_utc, 45.0, 0.0, 0.1, "s", np.ones((2, 2)))


def _scattered(rng, *, near=False):
    from dishsurf.holography.gridding import BeamSamples, raster_axis

    m = 90
    axis = raster_axis(8, 1.1e-3)
    u, v = rng.uniform(-4.4e-3, 3.3e-3, m), rng.uniform(-4.4e-3, 3.3e-3, m)
    beam = BeamSamples(
        u, v, rng.normal(size=m) + 1j * rng.normal(size=m), axis, axis, 12e9,
        time=np.sort(rng.uniform(0, 100, m)), boresight=np.ones(2, complex),
        boresight_time=np.array([-0.5, 100.5]), source_distance_m=3000.0 if near else None,
        convention=MapConvention(u_sign=-1),
    )  # fmt: skip
    return BeamMapRecord(
        beam, telescope="generic-small", time_utc="2026-12-01T03:00:00Z", elevation_deg=10.0,
        centre_az_deg=90.0, sample_time_s=0.05, source="tower", reference_amplitude=rng.random(m),
        near_field_corrected=near,
    )  # fmt: skip


@pytest.mark.parametrize("name", ["s.txt", "s.fits"])
def test_scattered_samples_round_trip_bit_identical(tmp_path, name):
    rec = _scattered(np.random.default_rng(8), near=name.endswith("fits"))
    back = read_beam_map(write_beam_map(tmp_path / name, rec))
    for key in ("u", "v", "values", "time", "raster_u", "raster_v", "boresight"):
        x, y = getattr(rec.beam, key), getattr(back.beam, key)
        assert x.dtype == y.dtype and np.array_equal(x, y), key
    for key in ("frequency_hz", "source_distance_m", "convention"):
        assert getattr(rec.beam, key) == getattr(back.beam, key), key
    assert back.near_field_corrected == rec.near_field_corrected
    assert np.array_equal(back.reference_amplitude, rec.reference_amplitude)
    text = beam_map_text(rec)
    assert "# sampling=scattered\n# raster_n_u=8\n" in text


def test_scattered_raster_keys_are_checked(tmp_path):
    text = beam_map_text(_scattered(np.random.default_rng(9)))
    for old, new, message in [
        ("# raster_n_u=8", "# raster_n_u=7", r"raster_n_u is 7, expected an even count"),
        ("# raster_step_v=0.0011", "# raster_step_v=-1", r"raster_step_v is '-1'"),
    ]:
        path = tmp_path / "s.txt"
        path.write_text(text.replace(old, new))
        with pytest.raises(InputError, match=message):
            read_beam_map(path)
