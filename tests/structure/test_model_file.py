"""The structure model as data: the ``dishsurf-structure/1`` files, read, checked, interpolated."""

import pickle
import re
from importlib.resources import files
from pathlib import Path

import numpy as np
import pytest

from dishsurf.actuators.corrections import actuator_ids
from dishsurf.cli.main import main
from dishsurf.errors import InputError
from dishsurf.geometry.paraboloid import sag
from dishsurf.structure.fields import DeformationField
from dishsurf.structure.model import (
    LoadCase,
    StructureModel,
    gravity_factor,
    law_factor,
    synthetic_structure,
)
from dishsurf.structure.model_files import read_structure, structure_files
from dishsurf.telescope import load_telescope

SHIPPED = Path(str(files("dishsurf.data"))) / "structures"
F_QTT = 36.3
R_QTT = 55.0


def _write(folder, texts):
    folder.mkdir(parents=True, exist_ok=True)
    for name, text in texts.items():
        (folder / name).write_text(text)
    return folder


def _analytic(xy):
    """A smooth 3-D field of tens of mm over the QTT aperture, m."""
    x, y = xy[:, 0] / R_QTT, xy[:, 1] / R_QTT
    dx = 10e-3 * (0.3 + x * y - 0.5 * np.cos(2.1 * x + 0.4))
    dy = 20e-3 * (np.sin(1.7 * y) * x + 0.2 * x**2)
    dz = 30e-3 * (x**2 + y**2 - 0.4 * np.sin(3 * x) * np.cos(2 * y) + 0.3 * x**3)
    return np.column_stack([dx, dy, dz])


def _fe_csv(ids, xyz_mm, disp_mm):
    rows = ["# written by an FE tool: mm, dish frame", "node_id,x,y,z,dx,dy,dz"]
    for i, p, d in zip(ids, xyz_mm, disp_mm, strict=True):
        rows.append(",".join([i, *(repr(float(v)) for v in (*p, *d))]))
    return "\n".join(rows) + "\n"


def test_an_fe_file_of_a_smooth_field_interpolates_to_1_percent_at_held_out_nodes(tmp_path):
    tel = load_telescope("qtt")
    rng = np.random.default_rng(3)
    xyz = tel.layout.actuators.xyz(F_QTT)
    xy = xyz[:, :2] + rng.normal(0.0, 0.3, (len(xyz), 2))  # irregular, ~2.5-4 m apart
    r = np.hypot(*xy.T)
    xy = xy[(r < R_QTT) & (r > 6.0)]
    nodes = np.column_stack([xy, sag(xy[:, 0], xy[:, 1], F_QTT)])
    ids = [f"N{k:04d}" for k in range(len(nodes))]
    held = rng.random(len(nodes)) < 0.1
    truth = _analytic(xy)
    keep = ~held
    kept_ids = [i for i, k in zip(ids, keep, strict=True) if k]
    csv = _fe_csv(kept_ids, nodes[keep] * 1e3, truth[keep] * 1e3)
    manifest = (
        'format = "dishsurf-structure/1"\ncoordinates_unit = "mm"\n'
        f"rigging_elevation_deg = 45.0\nfocal_length_m = {F_QTT}\n\n"
        '[[cases]]\nname = "smooth"\nfile = "smooth.csv"\ndisplacement_unit = "mm"\n'
        'law = "thermal_uniform"\nuncertainty = 0.0\n'
    )
    model = read_structure(_write(tmp_path / "s", {"smooth.csv": csv, "structure.toml": manifest}))
    got = model.field("smooth").displacement(nodes[held])
    rms = np.sqrt(np.mean(truth**2, axis=0))
    err = np.sqrt(np.mean((got - truth[held]) ** 2, axis=0)) / rms
    # Measured: 0.03-0.09 % of the field's RMS per component (rim nodes held out lie
    # outside the hull of the rest and take the local thin-plate spline).
    assert np.all(err <= 0.01), err
    assert np.all(np.isfinite(got))


def test_points_just_outside_the_nodes_give_finite_values():
    model = read_structure(SHIPPED / "qtt")
    phi = np.linspace(0.0, 2.0 * np.pi, 997)
    for r in (55.0, 55.1, 56.0, 5.0):
        x, y = r * np.cos(phi), r * np.sin(phi)
        d = model.field("gravity_A").displacement(np.column_stack([x, y, sag(x, y, F_QTT)]))
        assert np.all(np.isfinite(d))
        assert np.abs(d).max() < 0.05  # m: tens of mm at most, no blow-up


def test_the_interpolated_field_is_a_deformation_field_and_reproduces_the_nodes():
    model = read_structure(SHIPPED / "generic-small")
    for c, f in zip(model.cases, model.fields(), strict=True):
        assert isinstance(f, DeformationField)
        np.testing.assert_allclose(
            f.displacement(model.nodes_m), c.displacement_m, rtol=0, atol=1e-12
        )  # m


def _small_model(**kw):
    tel = load_telescope("generic-small")
    f = tel.focal_length_m
    return synthetic_structure(
        tel.layout.actuators.xyz(f),
        actuator_ids(tel.layout),
        focal_length_m=f,
        radius_m=tel.optics.diameter_m / 2,
        hub_radius_m=tel.optics.hub_radius_m,
        rigging_elevation_deg=tel.frame.rigging_elevation_deg,
        **kw,
    )


def test_round_trip_through_the_files_keeps_every_digit(tmp_path):
    model = _small_model(seed=4)
    back = read_structure(_write(tmp_path / "s", structure_files(model)))
    assert back.names == model.names and back.node_ids == model.node_ids
    np.testing.assert_array_equal(back.nodes_m, model.nodes_m)
    for a, b in zip(model.cases, back.cases, strict=True):
        np.testing.assert_allclose(b.displacement_m, a.displacement_m, rtol=1e-12, atol=0)
        assert (a.law, a.uncertainty, a.wind_direction_deg) == (
            b.law,
            b.uncertainty,
            b.wind_direction_deg,
        )
        np.testing.assert_allclose(
            back.field(a.name).displacement(model.nodes_m), a.displacement_m, rtol=0, atol=1e-12
        )
    assert back.source["seed"] == 4 and len(back.sha256) == 64
    assert back == model  # same content


def test_a_model_pickles_and_stays_usable():
    model = read_structure(SHIPPED / "generic-small")
    pts = model.nodes_m[:5] + 0.01
    before = model.field("wind_0").displacement(pts)
    copy = pickle.loads(pickle.dumps(model))
    np.testing.assert_array_equal(copy.field("wind_0").displacement(pts), before)
    field = pickle.loads(pickle.dumps(model.field("gravity_B")))
    assert np.all(np.isfinite(field.displacement(pts)))


def test_repeated_evaluation_is_remembered():
    model = read_structure(SHIPPED / "generic-small")
    pts = model.nodes_m + 0.001
    a = model.field("gravity_A").displacement(pts)
    a[:] = 0.0  # the caller's copy: the remembered values stay
    np.testing.assert_array_equal(
        model.field("gravity_A").displacement(pts), model.field("gravity_A").displacement(pts)
    )
    assert np.any(model.field("gravity_A").displacement(pts))


def test_the_shipped_files_are_what_the_generator_makes():
    for name in ("qtt", "generic-small"):
        tel = load_telescope(name)
        f = tel.focal_length_m
        fresh = synthetic_structure(
            tel.layout.actuators.xyz(f),
            actuator_ids(tel.layout),
            focal_length_m=f,
            radius_m=tel.optics.diameter_m / 2,
            hub_radius_m=tel.optics.hub_radius_m,
            rigging_elevation_deg=tel.frame.rigging_elevation_deg,
            x_axis_raises_elevation=tel.frame.x_axis_raises_elevation,
            seed=0,
        )
        shipped = read_structure(SHIPPED / name)
        assert shipped.names == fresh.names and shipped.node_ids == fresh.node_ids
        np.testing.assert_allclose(shipped.nodes_m, fresh.nodes_m, rtol=1e-12, atol=1e-12)
        for a, b in zip(shipped.cases, fresh.cases, strict=True):
            scale = np.abs(b.displacement_m).max()
            np.testing.assert_allclose(
                a.displacement_m, b.displacement_m, rtol=0, atol=1e-12 * scale
            )


def test_the_laws():
    assert gravity_factor("gravity_cos", 45.0, 45.0) == 0.0
    assert law_factor(
        "gravity_cos", elevation_deg=90.0, rigging_elevation_deg=45.0
    ) == pytest.approx(-np.sqrt(0.5))
    assert law_factor("thermal_uniform", delta_t_k=3.0) == 3.0
    assert law_factor("thermal_gradient_x", gradient_k_per_m=(0.1, 0.2)) == 0.1
    assert law_factor("thermal_front_back", front_to_back_k=-2.0) == -2.0
    with pytest.raises(InputError, match="unknown law"):
        law_factor("snow")


def test_in_memory_models_are_checked():
    nodes = _small_model().nodes_m
    ids = tuple(f"N{i}" for i in range(len(nodes)))
    case = LoadCase("a", "thermal_uniform", np.zeros_like(nodes))
    with pytest.raises(InputError, match="no load cases"):
        StructureModel(ids, nodes, (), 45.0, 4.8)
    with pytest.raises(InputError, match="two cases are named a"):
        StructureModel(ids, nodes, (case, case), 45.0, 4.8)
    with pytest.raises(InputError, match="at least 10"):
        StructureModel(
            ids[:5],
            nodes[:5],
            (LoadCase("a", "wind", np.zeros((5, 3)), wind_direction_deg=0),),
            45.0,
            4.8,
        )
    with pytest.raises(InputError, match="needs wind_direction_deg"):
        LoadCase("w", "wind", np.zeros((3, 3)))


# --- refusals: one line naming the file and the problem ------------------------------


def _replace_line(text, old, new):
    assert old in text, old
    return text.replace(old, new, 1)


def _csv_line(text, k):
    """The k-th data row of a case CSV (0-based)."""
    return [ln for ln in text.splitlines() if ln and not ln.startswith(("#", "node_id"))][k]


def _break_units(t):
    t["structure.toml"] = _replace_line(
        t["structure.toml"], 'coordinates_unit = "m"', 'coordinates_unit = "cm"'
    )


def _break_disp_unit(t):
    t["structure.toml"] = _replace_line(
        t["structure.toml"], 'displacement_unit = "m"', 'displacement_unit = "inch"'
    )


def _break_missing_file(t):
    del t["thermal_uniform.csv"]


def _break_missing_column(t):
    t["gravity_A.csv"] = t["gravity_A.csv"].replace("node_id,x,y,z,dx,dy,dz", "node_id,x,y,z,dx,dy")


def _break_nan(t):
    row = _csv_line(t["gravity_B.csv"], 7)
    t["gravity_B.csv"] = t["gravity_B.csv"].replace(row, ",".join([*row.split(",")[:-1], "nan"]))


def _break_duplicate_node(t):
    rows = [_csv_line(t["gravity_A.csv"], k) for k in (3, 4)]
    t["gravity_A.csv"] = t["gravity_A.csv"].replace(
        rows[1], rows[0].split(",")[0] + "," + rows[1].split(",", 1)[1]
    )


def _break_duplicate_coordinates(t):
    rows = [_csv_line(t["gravity_A.csv"], k) for k in (3, 4)]
    a, b = rows[0].split(","), rows[1].split(",")
    t["gravity_A.csv"] = t["gravity_A.csv"].replace(rows[1], ",".join([b[0], *a[1:4], *b[4:]]))


def _break_off_surface(t):
    row = _csv_line(t["gravity_A.csv"], 9)
    cells = row.split(",")
    cells[3] = repr(float(cells[3]) + 0.3)
    t["gravity_A.csv"] = t["gravity_A.csv"].replace(row, ",".join(cells))


def _break_node_sets(t):
    row = _csv_line(t["wind_0.csv"], 5)
    t["wind_0.csv"] = t["wind_0.csv"].replace(row + "\n", "")


def _break_renamed_node(t):
    row = _csv_line(t["wind_0.csv"], 5)
    t["wind_0.csv"] = t["wind_0.csv"].replace(row, "ZZ9," + row.split(",", 1)[1])


def _break_law(t):
    t["structure.toml"] = _replace_line(
        t["structure.toml"], 'law = "thermal_uniform"', 'law = "thermal_linear"'
    )


def _break_wind(t):
    t["structure.toml"] = _replace_line(t["structure.toml"], "wind_direction_deg = 0.0\n", "")


def _break_format(t):
    t["structure.toml"] = t["structure.toml"].replace(
        "dishsurf-structure/1", "dishsurf-structure/9"
    )


def _break_no_cases(t):
    t["structure.toml"] = t["structure.toml"].split("[[cases]]")[0]


def _break_case_names(t):
    t["structure.toml"] = _replace_line(
        t["structure.toml"], 'name = "gravity_B"', 'name = "gravity_A"'
    )


BROKEN = {
    "unit": (_break_units, r"coordinates_unit 'cm' is not a unit; expected"),
    "displacement unit": (_break_disp_unit, r"displacement_unit 'inch' is not a unit"),
    "missing case file": (_break_missing_file, r"case file thermal_uniform\.csv .* does not exist"),
    "missing column": (_break_missing_column, r"gravity_A\.csv: line 2: missing column dz"),
    "nan": (
        _break_nan,
        r"gravity_B\.csv: line \d+ \(node B\d\d-\d{3}\): dz is nan; expected a finite",
    ),
    "duplicate node": (
        _break_duplicate_node,
        r"gravity_A\.csv: line \d+: node id B00-003 appears twice",
    ),
    "duplicate coordinates": (_break_duplicate_coordinates, r"have the same coordinates"),
    "off surface": (
        _break_off_surface,
        r"gravity_A\.csv: node B00-009 lies 0\.\d+ m off the design",
    ),
    "node sets": (_break_node_sets, r"wind_0\.csv: its node set differs .*B00-005 .* is missing"),
    "renamed node": (
        _break_renamed_node,
        r"wind_0\.csv: its node set differs .*node ZZ9 is not in",
    ),
    "law": (_break_law, r"unknown law 'thermal_linear'; expected one of gravity_cos"),
    "wind without direction": (_break_wind, r"law wind needs wind_direction_deg"),
    "format": (_break_format, r"expected format = 'dishsurf-structure/1'"),
    "no cases": (_break_no_cases, r"no \[\[cases\]\]"),
    "case names": (_break_case_names, r"the case name 'gravity_A' is used twice"),
}


@pytest.fixture(scope="module")
def good_texts():
    return structure_files(_small_model())


@pytest.mark.parametrize("problem", BROKEN)
def test_a_bad_file_is_refused_in_one_line(problem, good_texts, tmp_path):
    texts = dict(good_texts)
    brk, pattern = BROKEN[problem]
    brk(texts)
    folder = _write(tmp_path / "bad", texts)
    with pytest.raises(InputError) as info:
        read_structure(folder)
    message = str(info.value)
    assert "\n" not in message
    assert str(folder) in message  # names the file
    assert re.search(pattern, message), message


def test_too_few_nodes_are_refused(good_texts, tmp_path):
    texts = {k: v for k, v in good_texts.items()}
    for name in list(texts):
        if name.endswith(".csv"):
            lines = texts[name].splitlines()
            texts[name] = "\n".join(lines[:7]) + "\n"  # comment, header, 5 nodes
    with pytest.raises(InputError, match="5 nodes; expected at least 10"):
        read_structure(_write(tmp_path / "few", texts))


def test_thermal_only_is_allowed(good_texts, tmp_path):
    head, *cases = good_texts["structure.toml"].split("[[cases]]")
    keep = [c for c in cases if "thermal_" in c]
    texts = {k: v for k, v in good_texts.items() if k.startswith("thermal")}
    texts["structure.toml"] = head + "".join("[[cases]]" + c for c in keep)
    model = read_structure(_write(tmp_path / "thermal", texts) / "structure.toml")
    assert all(n.startswith("thermal") for n in model.names) and len(model.names) == 4


# --- command line ---------------------------------------------------------------------


def test_generate_then_check(tmp_path, capsys):
    out = tmp_path / "gs"
    assert main(["structure", "generate", "--telescope", "generic-small", "--out", str(out)]) == 0
    line = capsys.readouterr().out.strip()
    assert "\n" not in line and "8 cases at 128 nodes" in line
    assert (out / "structure.toml").is_file()
    # A second write needs --force.
    assert main(["structure", "generate", "--telescope", "generic-small", "--out", str(out)]) == 2
    assert "pass --force" in capsys.readouterr().err
    assert main(["structure", "generate", "-t", "generic-small", "--out", str(out), "--force"]) == 0
    capsys.readouterr()
    assert main(["structure", "check", str(out)]) == 0
    text = capsys.readouterr().out
    assert "gravity_A" in text and "normal RMS" in text and "sha256 " in text
    assert read_structure(out).sha256 in text


def test_check_refuses_a_bad_file_in_one_line_with_exit_2(good_texts, tmp_path, capsys):
    texts = dict(good_texts)
    _break_nan(texts)
    folder = _write(tmp_path / "bad", texts)
    assert main(["structure", "check", str(folder)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "dz is nan" in lines[0]
    assert "Traceback" not in captured.err
