"""Reference maps and actuator positions: good files read, bad ones refused in one line."""

import warnings

import numpy as np
import pytest

from dishsurf.actuators.corrections import actuator_ids
from dishsurf.errors import DishsurfWarning, InputError
from dishsurf.io.actuator_maps import read_actuator_values
from dishsurf.telescope import load_telescope

TEL = load_telescope("generic-small")
IDS = actuator_ids(TEL.layout)
TRAVEL = (TEL.actuators.stroke_min_mm, TEL.actuators.stroke_max_mm)


def _map(values_mm, *, column="deviation_mm", meta="# elevation_deg=50\n", ids=IDS):
    return (
        meta + f"id,{column}\n" + "".join(f"{i},{v}\n" for i, v in zip(ids, values_mm, strict=True))
    )


def _write(tmp_path, text, name="map.csv", encoding="utf-8"):
    path = tmp_path / name
    path.write_bytes(text.encode(encoding) if isinstance(text, str) else text)
    return path


def _values():
    return np.round(np.linspace(-0.4, 0.4, len(IDS)), 4)


def _refused(path, match, **kwargs):
    kwargs.setdefault("column", "deviation_mm")
    before = path.read_bytes()
    with pytest.raises(InputError, match=match) as err:
        read_actuator_values(path, IDS, **kwargs)
    message = str(err.value)
    assert "\n" not in message and path.name in message
    assert path.read_bytes() == before
    return message


def test_a_good_map_reads_in_metres_with_its_metadata(tmp_path):
    path = _write(tmp_path, "# time_utc=2026-12-01T00:00:00Z\n" + _map(_values()))
    values, meta = read_actuator_values(path, IDS, column="deviation_mm")
    assert np.allclose(values, _values() * 1e-3, rtol=0, atol=1e-12)  # m
    assert meta == {"time_utc": "2026-12-01T00:00:00Z", "elevation_deg": "50"}


@pytest.mark.parametrize("value", ["50 deg", "50deg", "50 degrees", "50°", " 50 "])
def test_a_metadata_number_may_carry_its_keys_unit(tmp_path, value):
    text = _map(_values(), meta=f"# elevation_deg={value}\n")
    for encoding in ("utf-8", "latin-1"):
        path = _write(tmp_path, text, encoding=encoding)
        _, meta = read_actuator_values(path, IDS, column="deviation_mm")
        assert float(meta["elevation_deg"]) == 50.0


@pytest.mark.parametrize(
    ("meta", "match"),
    [
        (
            "# elevation_deg=50 rad",
            r"map.csv line 1: elevation_deg is '50 rad', expected a number in deg",
        ),
        (
            "# elevation_deg=fifty",
            r"line 1: elevation_deg is 'fifty', expected a finite number in deg",
        ),
        ("# elevation_deg=nan", r"line 1: .*expected a finite number"),
        ("# elevation_deg=95", r"line 1: elevation_deg is '95', expected 0 to 90 deg"),
        ("# time_utc=yesterday", r"line 1: time_utc is 'yesterday', expected an ISO 8601 time"),
        (
            "# elevation_deg=50\n# elevation_deg=51",
            r"line 2: elevation_deg again, with another value \(first on line 1\)",
        ),
    ],
)
def test_bad_metadata_is_refused_naming_the_line(tmp_path, meta, match):
    _refused(_write(tmp_path, _map(_values(), meta=meta + "\n")), match)


def test_bom_crlf_and_latin1_read_alike(tmp_path):
    text = "# operator: José, 20 °C\n" + _map(_values())
    expected, _ = read_actuator_values(
        _write(tmp_path, _map(_values())), IDS, column="deviation_mm"
    )
    for data in (
        b"\xef\xbb\xbf" + text.encode(),
        text.replace("\n", "\r\n").encode(),
        text.encode("latin-1"),
        b"\xef\xbb\xbf" + text.replace("\n", "\r\n").encode(),
    ):
        values, meta = read_actuator_values(
            _write(tmp_path, data, "x.csv"), IDS, column="deviation_mm"
        )
        assert np.array_equal(values, expected) and meta["elevation_deg"] == "50"


def test_micrometres_written_as_millimetres_are_refused(tmp_path):
    # 0.64 mm written in um: strokes of +-640 "mm".
    path = _write(tmp_path, _map(np.linspace(-640, 640, len(IDS)), column="position_mm"))
    message = _refused(
        path,
        r"map.csv line 3: position_mm of B00-000 is -640 mm, more than any actuator",
        column="position_mm",
    )
    assert "were the values in um? (then name the column position_um)" in message
    # Named as what they are, they read.
    path.write_text(path.read_text().replace("position_mm", "position_um"))
    values, _ = read_actuator_values(path, IDS, column="position_mm", travel_mm=TRAVEL)
    assert values.max() == pytest.approx(0.64e-3)


def test_metres_written_as_millimetres_are_refused(tmp_path):
    path = _write(tmp_path, _map(_values() * 1e-3))
    _refused(path, r"map.csv: every deviation_mm is below 0.001 mm .*were the values in m\?")
    with pytest.warns(DishsurfWarning, match="accepted as given"):
        values, _ = read_actuator_values(path, IDS, column="deviation_mm", accept_units=True)
    assert np.allclose(values, _values() * 1e-6)


def test_an_all_zero_map_is_fine(tmp_path):
    values, _ = read_actuator_values(
        _write(tmp_path, _map(np.zeros(len(IDS)))), IDS, column="deviation_mm"
    )
    assert not values.any()


def test_a_position_beyond_the_travel_is_refused_unless_accepted(tmp_path):
    v = np.zeros(len(IDS))
    v[7] = 5.5  # generic-small travels -5 to +5 mm
    path = _write(tmp_path, _map(v, column="position_mm", meta=""))
    _refused(
        path,
        r"map.csv line 9: position_mm of B00-007 is 5.5 mm, beyond the actuators' travel of "
        r"-5 to 5 mm "
        r"\(1 of 128 actuators are\); accept them with --accept-units",
        column="position_mm",
        travel_mm=TRAVEL,
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        values, _ = read_actuator_values(
            path, IDS, column="position_mm", travel_mm=TRAVEL, accept_units=True
        )
    assert values[7] == pytest.approx(5.5e-3)
    assert [w.category for w in caught] == [DishsurfWarning]
    assert "beyond the actuators' travel" in str(caught[0].message)
    # Without a travel (today's callers), only the unit check applies.
    values, _ = read_actuator_values(path, IDS, column="position_mm")
    assert values[7] == pytest.approx(5.5e-3)


def test_a_duplicate_id_is_refused_naming_both_lines(tmp_path):
    ids = list(IDS)
    ids[5] = ids[2]
    path = _write(tmp_path, _map(_values(), ids=ids, meta=""))
    _refused(
        path,
        r"map.csv line 7: actuator B00-002 again \(first on line 4\), expected each actuator once",
    )


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda t: t.replace("B00-003,", "B99-003,"), r"line 5: unknown actuator id 'B99-003'"),
        (
            lambda t: t.replace("B00-003,", "B00-003,x"),
            r"line 5: deviation_mm is 'x-0.3811', expected a number",
        ),
        (lambda t: t.replace("B00-003,-0.3811", "B00-003,"), r"line 5: deviation_mm is empty"),
        (
            lambda t: t.replace("B00-003,-0.3811", "B00-003,inf"),
            r"line 5: deviation_mm is 'inf', expected a finite",
        ),
        (
            lambda t: t.replace("B00-003,-0.3811", "B00-003,-0,3830"),
            r"line 5: 3 fields, expected 2 like the header on line 1; dishsurf expects a '.'",
        ),
        (
            lambda t: t.replace("deviation_mm", "dev"),
            r"line 1: the header is 'id', 'dev', expected 'id' and one of 'deviation_mm'",
        ),
        (
            lambda t: t.replace("id,deviation_mm", "id,deviation_mm,deviation_um"),
            r"line 1: two value columns",
        ),
        (lambda t: t.replace("id,deviation_mm", "id,id"), r"line 1: column 'id' twice"),
        (
            lambda t: "\n".join(t.splitlines()[:-3]) + "\n",
            r"map.csv: 3 of 128 actuators have no deviation_mm \(the first is B04-029\)",
        ),
        (lambda t: "# only a comment\n", r"map.csv: no header line"),
        (lambda t: t.replace("B00-003,", "B00-\x00003,"), r"line 5: a NUL byte"),
    ],
)
def test_a_bad_row_is_refused_naming_the_line(tmp_path, edit, match):
    text = _map(_values(), meta="")
    _refused(_write(tmp_path, edit(text)), match)


def test_missing_file_and_bad_column(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_actuator_values(tmp_path / "none.csv", IDS, column="deviation_mm")
    with pytest.raises(InputError, match="column must be a name ending in _mm"):
        read_actuator_values(_write(tmp_path, _map(_values())), IDS, column="deviation")
