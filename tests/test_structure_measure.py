"""A measurement and its structure model: which one, which cases, what is recorded.

On the session's generic-small epochs (``epochs`` in tests/conftest.py): the preset's
model by default, ``structure="none"``, a model given by path, a telescope file with and
without ``[structure]`` and ``[motion_prior]``, the products and ``solve_again``, the
command line, and a case named like a mode of the solve.
"""

import json
import re
import shutil
from importlib.resources import files

import numpy as np
import pytest

from cli.epochs_support import cli, ok
from dishsurf.actuators.corrections import actuator_ids
from dishsurf.errors import InputError
from dishsurf.io.actuator_maps import read_actuator_values
from dishsurf.io.epoch import read_epoch
from dishsurf.io.products import read_measurement, solve_again
from dishsurf.photogrammetry.epoch import target_displacements
from dishsurf.pipeline import measure_epoch, measurement_basis
from dishsurf.structure.model_files import read_structure
from dishsurf.surface.random_motion import MotionPrior
from dishsurf.telescope import load_telescope

PRESET_TOML = files("dishsurf.data") / "telescopes" / "generic-small.toml"
PRESET_MODEL = files("dishsurf.data") / "structures" / "generic-small"
THERMAL = ("thermal_uniform", "thermal_gradient_x", "thermal_gradient_y", "thermal_front_back")
NO_MODEL = "no structure model: the surface is measured with rigid, focal and Zernike modes"


@pytest.fixture(scope="module")
def tel():
    return load_telescope("generic-small")


@pytest.fixture(scope="module")
def targets(tel, epochs):
    """The readings of e2 against ref, taken once: every solve here starts from them."""
    return target_displacements(tel, read_epoch(epochs / "ref"), read_epoch(epochs / "e2"))


@pytest.fixture(scope="module")
def default(tel, targets):
    """e2 measured with the telescope's own structure model (the preset's)."""
    return measure_epoch(tel, None, None, targets=targets)


def generate(out, seed=3):
    """``dishsurf structure generate`` of generic-small into ``out``; returns ``out``."""
    ok(cli("structure", "generate", "--telescope", "generic-small", "--seed", seed, "--out", out))
    return out


@pytest.fixture(scope="module")
def seed3(tmp_path_factory):
    """A generic-small structure model of another seed (read-only: copy it to change it)."""
    return generate(tmp_path_factory.mktemp("structure") / "seed3")


def without_section(text, section):
    """A TOML text without its ``[section]`` table (up to the next table)."""
    out, skipping = [], False
    for line in text.splitlines(keepends=True):
        if line.startswith("["):
            skipping = line.strip() == f"[{section}]"
        if not skipping:
            out.append(line)
    return "".join(out)


def telescope_file(folder, *, structure=None, motion_prior=None):
    """A copy of the generic-small preset named "mydish", its two sections replaced.

    ``structure`` / ``motion_prior``: None keeps the preset's table, "" drops it,
    other text replaces it.
    """
    text = PRESET_TOML.read_text().replace('name = "generic-small"', 'name = "mydish"', 1)
    for section, body in (("structure", structure), ("motion_prior", motion_prior)):
        if body is not None:
            text = without_section(text, section) + (f"\n[{section}]\n{body}\n" if body else "")
    path = folder / "mydish.toml"
    path.write_text(text)
    return path


def written_strokes(out, tel):
    """The strokes of a measurement folder's actuators.csv, mm."""
    ids = actuator_ids(tel.layout)
    strokes_m, _ = read_actuator_values(out / "actuators.csv", ids, column="stroke_mm")
    return strokes_m * 1e3


def one_line(text):
    return " ".join(text.split())


# ------------------------------------------------------------------ which model is used


def test_the_presets_model_is_used_by_default(tel, default):
    preset = read_structure(PRESET_MODEL)
    record = default.structure
    assert record["sha256"] == preset.sha256 == tel.structure_model.sha256
    assert record["path"] == str(preset.path)
    assert record["description"] == preset.description
    used, held = record["cases_used"], record["cases_held_by_other_modes"]
    assert {"gravity_A", "gravity_B"} <= set(used)
    assert set(THERMAL) <= set(held)
    # Every case is either a mode or held by the others, never both.
    assert sorted(used + held) == sorted(preset.names) and not set(used) & set(held)
    names = measurement_basis(tel).names
    assert set(used) <= set(names) and not set(held) & set(names)
    assert default.summary()["structure"] == record
    note = next(n for n in default.notes if n.startswith("structure cases held"))
    assert all(case in note for case in THERMAL)
    assert not any(n.startswith("no structure model") for n in default.notes)


def test_none_measures_without_a_model(tel, targets, default):
    m = measure_epoch(tel, None, None, targets=targets, structure="none")
    summary = m.summary()
    assert m.structure is None and summary["structure"] is None
    assert any(n.startswith(NO_MODEL) for n in summary["notes"])
    names = measurement_basis(tel, structure="none").names
    assert not set(tel.structure_model.names) & set(names)
    assert {"tx", "focal", "Z2,0"} <= set(names)
    # The gravity modes matter on these epochs: without them the strokes move.
    assert np.max(np.abs(m.strokes.stroke_mm - default.strokes.stroke_mm)) > 1e-3


def test_a_model_given_by_path_is_used(tel, targets, default, seed3):
    model = read_structure(seed3)
    m = measure_epoch(tel, None, None, targets=targets, structure=seed3)
    assert m.structure["sha256"] == model.sha256 != default.structure["sha256"]
    assert m.structure["path"] == str((seed3 / "structure.toml").resolve())
    assert {"gravity_A", "gravity_B"} <= set(m.structure["cases_used"])
    s, s0 = m.strokes.stroke_mm, default.strokes.stroke_mm
    assert np.all(np.isfinite(s)) and np.all(np.isfinite(m.deviation_m))
    # Another model is another answer (0.14 mm at most, 0.04 mm RMS when written).
    assert np.max(np.abs(s - s0)) > 1e-3
    # The manifest itself, or the model already read, give the same solve.
    for same in (seed3 / "structure.toml", model):
        again = measure_epoch(tel, None, None, targets=targets, structure=same)
        assert again.structure["sha256"] == model.sha256
        np.testing.assert_allclose(again.strokes.stroke_mm, s, rtol=0, atol=1e-12)


def test_a_copy_of_a_model_records_its_own_path(tel, targets, seed3, tmp_path):
    measure_epoch(tel, None, None, targets=targets, structure=seed3)
    copy = tmp_path / "copy"
    shutil.copytree(seed3, copy)
    m = measure_epoch(tel, None, None, targets=targets, structure=copy)
    assert m.structure["sha256"] == read_structure(seed3).sha256
    assert m.structure["path"] == str((copy / "structure.toml").resolve())


# --------------------------------------------------------------- the telescope's file


def test_a_telescope_without_structure_measures_without_a_model(tmp_path, targets):
    mine = load_telescope(telescope_file(tmp_path, structure=""))
    assert mine.structure.file is None and mine.structure_model is None
    m = measure_epoch(mine, None, None, targets=targets)
    assert m.structure is None
    assert any(n.startswith(NO_MODEL) for n in m.notes)
    assert not any("[motion_prior]" in n for n in m.notes)  # the preset's prior is kept


def test_a_relative_structure_file_is_the_telescope_folders(tmp_path, targets, seed3):
    shutil.copytree(seed3, tmp_path / "model")
    mine = load_telescope(telescope_file(tmp_path, structure='file = "model"'))
    assert mine.structure.file == str((tmp_path / "model").resolve())
    m = measure_epoch(mine, None, None, targets=targets)
    assert m.structure["sha256"] == read_structure(seed3).sha256


def test_a_missing_structure_file_is_refused_in_one_line(tmp_path):
    path = telescope_file(tmp_path, structure='file = "missing"')
    with pytest.raises(InputError) as err:
        load_telescope(path)
    message = str(err.value)
    assert "structure.file = 'missing'" in message and "mydish.toml" in message
    assert "\n" not in message


def test_without_motion_prior_qtts_scaled_one_is_used_and_said(tmp_path, targets):
    mine = load_telescope(telescope_file(tmp_path, motion_prior=""))
    assert mine.motion_prior is None
    m = measure_epoch(mine, None, None, targets=targets)
    summary = m.summary()
    assert any(
        n.startswith("the telescope states no [motion_prior]: QTT's, scaled by the radius (6 m")
        for n in summary["notes"]
    )
    assert summary["motion_prior"] == pytest.approx(MotionPrior.for_aperture(6.0).as_dict_mm())


def test_a_stated_motion_prior_is_the_one_used(tmp_path, targets):
    stated = {
        "normal_rms_mm": 0.007,
        "normal_length_m": 2.0,
        "inplane_rms_mm": 0.02,
        "inplane_length_m": 2.5,
        "setting_rms_mm": 0.001,
    }
    body = "\n".join(f"{k} = {v!r}" for k, v in stated.items())
    mine = load_telescope(telescope_file(tmp_path, motion_prior=body))
    m = measure_epoch(mine, None, None, targets=targets)
    assert m.summary()["motion_prior"] == pytest.approx(stated, rel=1e-12)
    assert not any("[motion_prior]" in n for n in m.notes)


# ----------------------------------------------------------- products and solve again


def test_products_record_the_model_and_solve_again_refuses_a_changed_one(epochs, tmp_path, tel):
    # Seed 4: content of its own (a copy of another model would share its SHA-256).
    model_dir = generate(tmp_path / "model", seed=4)
    model = read_structure(model_dir)
    out = tmp_path / "result"
    ok(
        cli(
            "measure",
            epochs / "ref",
            epochs / "e2",
            "--out",
            out,
            "--no-plot",
            "--structure",
            model_dir,
        )
    )
    doc = json.loads((out / "summary.json").read_text())
    record = doc["provenance"]["structure_model"]
    assert record["path"] == str((model_dir / "structure.toml").resolve())
    assert record["sha256"] == model.sha256
    assert {"gravity_A", "gravity_B"} <= set(record["cases_used"])
    assert doc["structure"] == record
    products = read_measurement(out)
    written = written_strokes(out, tel)
    again = solve_again(products, tel)
    assert again.structure["sha256"] == model.sha256
    # mm here, written in m at full precision: 1e-9 mm is 1e-12 m.
    np.testing.assert_allclose(again.strokes.stroke_mm, written, rtol=0, atol=1e-9)
    # Solving with the telescope's own model instead would not reproduce them.
    own = measure_epoch(tel, None, None, targets=products.targets)
    assert np.max(np.abs(own.strokes.stroke_mm - written)) > 1e-3

    # One digit of one displacement changed: refused, not silently solved.
    case = model_dir / "gravity_A.csv"
    lines = case.read_text().splitlines(keepends=True)
    row = lines[2].rstrip("\n")
    digit = row[-1]
    assert digit.isdigit()
    lines[2] = row[:-1] + ("5" if digit != "5" else "6") + "\n"
    case.write_text("".join(lines))
    assert read_structure(model_dir).sha256 != model.sha256  # still a valid model
    with pytest.raises(InputError, match="changed since the measurement"):
        solve_again(products, tel)
    shutil.rmtree(model_dir)
    with pytest.raises(InputError, match="named in the provenance is gone"):
        solve_again(products, tel)


# ------------------------------------------------------------------ the command line


def test_cli_refuses_a_missing_structure_in_one_line(epochs, tmp_path):
    r = cli(
        "measure",
        epochs / "ref",
        epochs / "e2",
        "--out",
        tmp_path / "x",
        "--no-plot",
        "--structure",
        "/no/such/dir",
    )
    assert r.exit_code == 2, r.output
    err = r.stderr.strip()
    assert "--structure /no/such/dir" in err and "no such file or folder" in err
    assert "Traceback" not in r.output and len(err.splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_cli_structure_none_says_so_and_solves_again_without_one(epochs, tmp_path, tel):
    out = tmp_path / "result"
    r = ok(
        cli(
            "measure",
            epochs / "ref",
            epochs / "e2",
            "--out",
            out,
            "--no-plot",
            "--structure",
            "none",
        )
    )
    assert f"note: {NO_MODEL}" in one_line(r.stderr)
    assert "model: no structure model, Zernike to order 6" in one_line(r.stdout)
    doc = json.loads((out / "summary.json").read_text())
    assert doc["provenance"]["structure_model"] is None and doc["structure"] is None
    again = solve_again(read_measurement(out), tel)
    assert again.structure is None
    np.testing.assert_allclose(again.strokes.stroke_mm, written_strokes(out, tel), atol=1e-9)


def test_cli_default_names_the_cases_used(epochs, tmp_path):
    r = ok(cli("measure", epochs / "ref", epochs / "e2", "--out", tmp_path / "r", "--no-plot"))
    text = one_line(r.stdout)
    assert re.search(r"model: structure \S+ \(gravity_A, gravity_B, wind_0, wind_90\)", text)
    assert "note: structure cases held by the other modes" in one_line(r.stderr)


# ------------------------------------------------------- a case named like a solve mode


@pytest.mark.parametrize("mode", ["focal", "rz"])
def test_a_case_named_like_a_mode_is_refused(epochs, tmp_path, tel, targets, seed3, mode):
    model_dir = tmp_path / "model"
    shutil.copytree(seed3, model_dir)
    manifest = model_dir / "structure.toml"
    text = manifest.read_text()
    assert 'name = "gravity_A"\nfile = "gravity_A.csv"' in text
    manifest.write_text(
        text.replace(
            'name = "gravity_A"\nfile = "gravity_A.csv"', f'name = "{mode}"\nfile = "{mode}.csv"'
        )
    )
    (model_dir / "gravity_A.csv").rename(model_dir / f"{mode}.csv")
    assert mode in read_structure(model_dir).names  # a valid model, but not for the solve
    with pytest.raises(InputError) as err:
        measure_epoch(tel, None, None, targets=targets, structure=model_dir)
    message = str(err.value)
    assert f"structure case {mode!r} has the name of a mode of the solve" in message
    assert "\n" not in message
    r = cli(
        "measure",
        epochs / "ref",
        epochs / "e2",
        "--out",
        tmp_path / "x",
        "--no-plot",
        "--structure",
        model_dir,
    )
    assert r.exit_code == 2, r.output
    errors = [line for line in r.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and f"structure case {mode!r}" in errors[0]
    assert "Traceback" not in r.output


# ---------------------------------------------------------------- review findings


def test_a_model_that_does_not_span_the_dish_is_refused(tel, targets):
    from dishsurf.geometry.paraboloid import sag
    from dishsurf.structure.model import StructureModel

    model = tel.structure_model
    nodes = model.nodes_m.copy()
    nodes[:, :2] *= 0.5  # a dish of half the radius (or a unit mix-up), on the surface
    nodes[:, 2] = sag(nodes[:, 0], nodes[:, 1], model.focal_length_m)
    small = StructureModel(
        model.node_ids, nodes, model.cases, model.rigging_elevation_deg, model.focal_length_m
    )
    with pytest.raises(InputError, match="nodes reach 3 m from the axis") as exc:
        measure_epoch(tel, None, None, targets=targets, structure=small)
    assert "\n" not in str(exc.value)


def test_a_case_of_rigid_sag_and_a_local_bump_is_not_held(tel):
    from dishsurf.geometry.paraboloid import normals
    from dishsurf.pipeline import resolve_structure
    from dishsurf.structure.model import LoadCase, StructureModel
    from dishsurf.surface.modes import cases_in_span, combine, focal_mode, rigid_modes

    model = resolve_structure(tel)
    p = model.nodes_m
    f = model.focal_length_m
    bump = 1e-3 * np.exp(-((p[:, 0] - 3.0) ** 2 + (p[:, 1] - 2.0) ** 2) / (2 * 0.8**2))
    d = np.tile([0.0, 10e-3, 0.0], (len(p), 1)) + bump[:, None] * normals(p[:, 0], p[:, 1], f)
    case = LoadCase("sag_and_bump", "gravity_cos", d)
    one = StructureModel(model.node_ids, p, (case,), model.rigging_elevation_deg, f)
    others = measurement_basis(tel, structure="none")
    # Against its whole RMS (mostly the 10 mm sag) the bump is under 1 %: the old test
    # held the case. Against what the rigid and focal modes leave, it is not held.
    assert "sag_and_bump" in cases_in_span(one, others)
    rigid = combine(rigid_modes(focal_length_m=f), focal_mode(f))
    assert cases_in_span(one, others, relative_to=rigid) == {}


def test_a_manifest_value_of_the_wrong_type_is_refused_in_one_line(tmp_path, seed3):
    for old, new in (('name = "gravity_A"', 'name = ["a"]'), ('law = "gravity_cos"', "law = [1]")):
        folder = tmp_path / new.split()[0]
        shutil.copytree(seed3, folder)
        manifest = folder / "structure.toml"
        manifest.write_text(manifest.read_text().replace(old, new, 1))
        result = cli("structure", "check", folder)
        assert result.exit_code == 2, result.output
        assert "Traceback" not in result.output
        with pytest.raises(InputError):
            read_structure(folder)


def test_a_telescope_reads_its_model_again_after_an_edit(tmp_path, seed3):
    shutil.copytree(seed3, tmp_path / "model")
    tel = load_telescope(telescope_file(tmp_path, structure='file = "model"'))
    before = tel.structure_model.sha256
    case = tmp_path / "model" / "gravity_A.csv"
    lines = case.read_text().splitlines(keepends=True)
    lines[-1] = lines[-1].rstrip("\n") + "0\n"  # one more digit on the last number
    case.write_text("".join(lines))
    assert tel.structure_model.sha256 != before


def test_generate_writes_the_model_a_telescope_names(tmp_path):
    path = telescope_file(tmp_path, structure='file = "mine"')
    ok(cli("structure", "generate", "--telescope", path, "--out", tmp_path / "mine"))
    assert load_telescope(path).structure_model.names[:2] == ("gravity_A", "gravity_B")


@pytest.mark.parametrize("text", ['""', '"dishsurf:"'])
def test_an_empty_structure_file_is_refused(tmp_path, text):
    with pytest.raises(InputError, match="names no folder"):
        load_telescope(telescope_file(tmp_path, structure=f"file = {text}"))


def test_products_of_the_built_in_modes_are_refused_with_the_reason():
    from dishsurf.io.products import _structure_again

    with pytest.raises(InputError, match="earlier dishsurf"):
        _structure_again({"kind": "built-in synthetic gravity modes", "sha256": None})
