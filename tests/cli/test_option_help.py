"""Every option of every command says what it is, in which unit, and what it defaults to.

The rule, for each option of each command (``--help`` itself aside):

- its help text is not empty;
- a numeric option (int or float, alone, optional or repeated) names its unit in a
  *unit clause*: one of :data:`UNITS` right after ", ", "(" or "; " (``"Elevation of
  the epoch, deg (0-90)."``, ``"Exposures per camera, count"``); counts say
  ``count``, ratios and seeds ``dimensionless``;
- an option that is neither required nor a flag and whose default is None (typer
  then shows no default) says in its help what happens without it: the word
  ``default``.
"""

import re
import typing

import pytest
import typer

from dishsurf.cli.main import app

UNITS = (
    "m",
    "mm",
    "um",
    "km",
    "deg",
    "deg C",
    "K/m",
    "rad",
    "arcsec",
    "gon",
    "ppm",
    "px",
    "s",
    "dB",
    "GHz",
    "count",
    "dimensionless",
)
_UNIT_CLAUSE = re.compile(r"(?:, |\(|; )(?:" + "|".join(map(re.escape, UNITS)) + r")\b")

# Commands whose modules belong to other work in progress (their help texts are
# fixed there): (command path, option) -> why it is not checked yet.
NOT_YET = {}


def _commands(command, path=()):
    sub = getattr(command, "commands", None)
    if sub is None or getattr(command, "invoke_without_command", False):
        yield path, command
    for name, child in (sub or {}).items():
        yield from _commands(child, (*path, name))


def _options():
    out = []
    for path, command in _commands(typer.main.get_command(app)):
        for p in command.params:
            if p.param_type_name != "option" or p.name == "help":
                continue
            out.append(pytest.param(path, p, id=f"{' '.join(path)} {p.opts[0]}"))
    return out


def _numeric(annotation):
    args = [a for a in typing.get_args(annotation) if a is not type(None)] or [annotation]
    base = args[0]
    if typing.get_origin(base) is list:
        base = typing.get_args(base)[0]
    return base in (int, float) and base is not bool


OPTIONS = _options()


def test_the_walk_finds_every_command():
    names = {" ".join(path) for path, _ in _commands(typer.main.get_command(app))}
    assert {"fit", "simulate epoch", "design ruze", "demo", "demo fit", "measure"} <= names
    assert len(OPTIONS) > 60


def _problems(key, param):
    text = (param.help or "").strip()
    if not text:
        return [f"{key}: no help"]
    out = []
    if _numeric(param.type_descriptor.annotation) and not _UNIT_CLAUSE.search(text):
        out.append(f"{key}: no unit clause in {text!r}")
    flag = getattr(param, "is_flag", False)
    if not param.required and not flag and param.default is None and "default" not in text.lower():
        out.append(f"{key}: default None and the help does not say what it is: {text!r}")
    return out


@pytest.mark.parametrize(("path", "param"), OPTIONS)
def test_option_help_states_unit_and_default(path, param):
    key = (" ".join(path), param.opts[0])
    problems = _problems(key, param)
    if key in NOT_YET:
        assert problems, f"{key} passes now: remove it from NOT_YET"
        pytest.xfail(f"{NOT_YET[key]}: {problems[0]}")
    assert not problems, problems[0]


@pytest.mark.parametrize(
    ("text", "ok"),
    [
        ("Elevation of the epoch, deg (0-90).", True),
        ("Exposures per camera, count (default: the camera's).", True),
        ("Efficiency the surface must keep, dimensionless (0-1).", True),
        ("Number of simulated points.", False),
        ("Seed of the noise.", False),
        ("Draw footprints to this image, maybe.", False),
    ],
)
def test_the_unit_rule_itself(text, ok):
    assert bool(_UNIT_CLAUSE.search(text)) is ok
