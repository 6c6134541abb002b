"""The fit's JSON: strict JSON, non-finite numbers as null, units in the names."""

import json

import numpy as np
import pytest

from conftest import dish_points
from dishsurf.io.fit_json import fit_json_text, fit_summary
from dishsurf.io.strict_json import finite_or_none, json_text
from dishsurf.surface.fit import fit_paraboloid


def _strict_loads(text):
    """json.loads that fails on NaN, Infinity and -Infinity (which are not JSON)."""
    return json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} is not JSON"))


def test_json_text_turns_every_non_finite_number_into_null_at_any_depth():
    doc = {
        "a": np.array([[1.0, np.nan], [np.inf, -np.inf]]),
        "b": {"c": [np.float32(np.nan), (np.int64(3), np.bool_(True))]},
        "d": float("inf"),
        "e": "text",
        "f": None,
    }
    data = _strict_loads(json_text(doc))
    assert data == {
        "a": [[1.0, None], [None, None]],
        "b": {"c": [None, [3, True]]},
        "d": None,
        "e": "text",
        "f": None,
    }
    assert json_text({"x": 1.5}, indent=1) == '{\n "x": 1.5\n}'


def test_finite_or_none_keeps_finite_values_exactly():
    assert finite_or_none(np.float64(0.1)) == 0.1
    assert finite_or_none(np.array(2.5)) == 2.5
    assert type(finite_or_none(np.int32(7))) is int


def test_a_determined_fit_has_every_sigma_and_no_nulls():
    pts, _ = dish_points(np.random.default_rng(1), 300, 8.75, 25.0, error_m=0.3e-3)
    fit = fit_paraboloid(pts)
    data = _strict_loads(fit_json_text(fit))
    assert data["determined"] is True
    assert data["focal_length_sigma_m"] > 0
    assert all(p["sigma"] > 0 for p in data["parameters"].values())
    assert data == _strict_loads(json.dumps(fit_summary(fit), allow_nan=False))


def test_an_undetermined_fit_has_null_sigmas_and_stays_strict_json():
    rng = np.random.default_rng(1)
    plane = np.column_stack([rng.uniform(-10, 10, (300, 2)), rng.normal(0, 0.3e-3, 300)])
    with pytest.warns(UserWarning, match="undetermined"):
        fit = fit_paraboloid(plane, strict=False)
    text = fit_json_text(fit)
    assert "NaN" not in text and "Infinity" not in text
    data = _strict_loads(text)
    assert data["determined"] is False
    for key in ("focal_length_sigma_m", "rotation_x_sigma_rad", "rotation_y_sigma_rad"):
        assert data[key] is None
    assert data["vertex_sigma_m"] == [None, None, None]
    # fit_summary itself is JSON-ready: json.dumps with allow_nan=False accepts it.
    json.dumps(fit_summary(fit), allow_nan=False)
