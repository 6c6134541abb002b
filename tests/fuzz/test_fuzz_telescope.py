"""Telescope descriptions under mutations: of the preset files' text, and of their fields."""

from __future__ import annotations

import copy
import math
import tomllib

import pytest
from _mutate import PROFILE, assert_one_line_naming, mutated
from hypothesis import given, settings
from hypothesis import strategies as st

from dishsurf.errors import InputError
from dishsurf.telescope import (
    PRESETS,
    Telescope,
    load_telescope,
    resolve_telescope,
    telescope_from_dict,
)


def _leaves(node, path=()):
    """Every (path, value) below a parsed TOML document, tables and arrays included."""
    yield path, node
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _leaves(v, (*path, i))


TEXT = {name: resolve_telescope(name).path.read_bytes() for name in PRESETS}
DATA = {name: tomllib.loads(TEXT[name].decode()) for name in PRESETS}
SECTIONS = (
    "name",
    "title",
    "notes",
    "optics",
    "frame",
    "panels",
    "actuators",
    "units",
    "targets",
    "reference_targets",
    "cameras",
    "camera_defaults",
    "measurement",
)
# Every key the presets use: naming one (an unknown or a missing one) names the place.
KEYS = SECTIONS + tuple(
    sorted(
        {str(p[-1]) for d in DATA.values() for p, _ in _leaves(d) if p and isinstance(p[-1], str)}
    )
)


def _sane(tel):
    assert isinstance(tel, Telescope)
    s = tel.summary()
    assert s["panels"] > 0 and s["actuators"] > 0 and s["targets"] > 0
    assert 0.1 <= tel.focal_length_m <= 1000 and 0.3 <= tel.optics.diameter_m <= 1000


# ---- the file's text: TOML syntax, encodings, lines deleted or doubled -----------------


def _text_fuzz(name):
    """The text fuzz of one preset: the full count on generic-small, a quarter on the
    QTT presets (0.1 s a load)."""
    share = 1 if name == "generic-small" else 4

    @settings(PROFILE.__class__(PROFILE, max_examples=max(PROFILE.max_examples // share, 25)))
    @given(data=st.data())
    def run(tmp_path_factory, data):
        _one_text_mutation(tmp_path_factory, name, data)

    return run


@pytest.mark.parametrize("name", ["generic-small", "qtt-paper", "qtt"])
def test_mutated_telescope_files_load_or_are_refused_in_one_line(tmp_path_factory, name):
    _text_fuzz(name)(tmp_path_factory)


def _one_text_mutation(tmp_path_factory, name, data):
    bad = data.draw(mutated(TEXT[name]), label="file")
    path = tmp_path_factory.mktemp("fuzz") / f"{name}-edited.toml"
    path.write_bytes(bad)
    try:
        _sane(load_telescope(path))
    except InputError as exc:
        assert_one_line_naming(
            exc, path.name, fields=KEYS, whole_file=("not valid TOML", "unknown field")
        )
    assert path.read_bytes() == bad


# ---- the parsed fields: deleted, wrong type or sign, x1000, NaN/inf, duplicates -------


def _replacements(value):
    out = ["x", True, None, [1.0, 2.0], {"a": 1}, math.nan, math.inf, -math.inf, 0, -1]
    if isinstance(value, bool):
        return out
    if isinstance(value, int | float):
        out += [value * 1000, value / 1000, -value, int(value) if math.isfinite(value) else 0]
    if isinstance(value, list) and value:
        out += [value[:-1], value + value[-1:], value[::-1], []]
    if isinstance(value, str):
        out += ["", value + value, 3]
    return out


@st.composite
def _mutated_fields(draw, data):
    data = copy.deepcopy(data)
    for _ in range(draw(st.integers(1, 3))):
        leaves = [(p, v) for p, v in _leaves(data) if p]
        path, value = draw(st.sampled_from(leaves))
        parent = data
        for part in path[:-1]:
            parent = parent[part]
        key = path[-1]
        op = draw(st.sampled_from(("delete", "replace", "duplicate", "unknown_key")))
        if op == "delete":
            del parent[key]
        elif op == "duplicate" and isinstance(parent, list):
            parent.append(copy.deepcopy(parent[key]))  # a second camera/target with its id
        elif op == "unknown_key" and isinstance(value, dict):
            value[draw(st.sampled_from(("focal_length", "diamter_m", "x", "id")))] = 1.0
        else:
            new = draw(st.sampled_from(_replacements(value)))
            if new is None:
                del parent[key]
            else:
                parent[key] = new
    return data


@pytest.mark.parametrize("name", ["generic-small", "qtt-paper"])
@settings(PROFILE)
@given(data=st.data())
def test_mutated_telescope_fields_are_refused_naming_the_key(name, data):
    bad = data.draw(_mutated_fields(DATA[name]), label="fields")
    try:
        _sane(telescope_from_dict(bad, source="fuzz.toml"))
    except InputError as exc:
        assert_one_line_naming(exc, "fuzz.toml", fields=KEYS, whole_file=("unknown field",))
