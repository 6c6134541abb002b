"""Survey files: what is read back, and every refusal in one line."""

import numpy as np
import pytest

from dishsurf.errors import InputError
from dishsurf.io.survey import MIN_SURVEY_POINTS, Survey, read_survey, write_survey

IDS = tuple(f"L01T{i:02d}" for i in range(1, 11))


def _rows(n=8, unit="mm", header="id,x,y,z,sigma"):
    lines = [] if unit is None else [f"# unit: {unit}"]
    lines.append(header)
    lines += [f"{IDS[i]},{1000.0 * i},{-2.5 * i},{0.25 * i},0.1" for i in range(n)]
    return lines


def _file(tmp_path, lines):
    path = tmp_path / "survey.csv"
    path.write_text("\n".join(lines) + "\n")
    return path


def _refusal(tmp_path, lines):
    with pytest.raises(InputError) as exc:
        read_survey(_file(tmp_path, lines), known_ids=IDS)
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


@pytest.mark.parametrize(("unit", "metres"), [("mm", 1e-3), ("m", 1.0)])
def test_values_are_read_in_metres(tmp_path, unit, metres):
    s = read_survey(_file(tmp_path, ["# surveyed 2026-12-01", *_rows(unit=unit)]), known_ids=IDS)
    assert s.ids == IDS[:8]
    np.testing.assert_allclose(s.xyz_m[3], np.array([3000.0, -7.5, 0.75]) * metres, rtol=1e-15)
    np.testing.assert_allclose(s.sigma_m, 0.1 * metres, rtol=1e-15)


def test_write_then_read_gives_the_same_points(tmp_path):
    rng = np.random.default_rng(0)
    s = Survey(IDS, rng.uniform(-60, 60, (10, 3)), rng.uniform(1e-5, 1e-3, 10))
    for unit in ("m", "mm"):
        path = tmp_path / f"s-{unit}.csv"
        write_survey(path, s, unit=unit)
        back = read_survey(path, known_ids=IDS)
        assert back.ids == s.ids
        np.testing.assert_allclose(back.xyz_m, s.xyz_m, atol=1e-14)  # m
        np.testing.assert_allclose(back.sigma_m, s.sigma_m, atol=1e-14)  # m


def test_unknown_ids_are_named(tmp_path):
    lines = _rows() + [f"X{i},0,0,0,0.1" for i in range(5)]
    msg = _refusal(tmp_path, lines)
    assert "'X0', 'X1', 'X2' and 2 more" in msg and "unknown ids" in msg


@pytest.mark.parametrize("unit", ["in", "cm", "MM", ""])
def test_other_units_are_refused(tmp_path, unit):
    msg = _refusal(tmp_path, _rows(unit=unit))
    assert "'# unit: m' or '# unit: mm'" in msg


def test_missing_unit_is_refused(tmp_path):
    assert "no unit given" in _refusal(tmp_path, _rows(unit=None))


def test_duplicate_ids_are_refused(tmp_path):
    lines = _rows()
    lines.append(lines[-1])
    assert "duplicate ids 'L01T08'" in _refusal(tmp_path, lines)


def test_nan_is_refused(tmp_path):
    lines = _rows()
    lines[3] = "L01T02,nan,0,0,0.1"
    assert "'L01T02' has a NaN" in _refusal(tmp_path, lines)


def test_too_few_points_states_the_minimum(tmp_path):
    msg = _refusal(tmp_path, _rows(n=MIN_SURVEY_POINTS - 1))
    assert f"at least {MIN_SURVEY_POINTS}" in msg and "6 paraboloid parameters" in msg


@pytest.mark.parametrize(
    "lines",
    [
        _rows(header="id,x,y,z"),
        [*_rows()[:2], "L01T01,1,2,3"],
        [*_rows()[:2], "L01T01,1,2,3,0"],
        [*_rows()[:2], "L01T01,1,two,3,0.1"],
    ],
    ids=["columns", "fields", "zero-sigma", "not-a-number"],
)
def test_malformed_rows_are_refused(tmp_path, lines):
    _refusal(tmp_path, lines)
