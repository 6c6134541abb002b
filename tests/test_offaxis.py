"""Off-axis apertures: the ``[aperture]`` block, the ``offaxis-100`` preset, and a
cloud of an off-axis section turned into strokes through the shared stage."""

import csv
from importlib.resources import files

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from dishsurf.actuators.correction import (
    beam_deviation_factor,
    correct_cloud,
    correct_surface,
    paraboloid_terms,
)
from dishsurf.cli.main import app
from dishsurf.errors import InputError
from dishsurf.geometry.paraboloid import normals, sag
from dishsurf.io.telescope_toml import telescope_dict, write_telescope
from dishsurf.telescope import load_telescope

PRESETS = files("dishsurf.data") / "telescopes"
CENTRE_M = np.array([54.0, 0.0])
RADIUS_M = 50.0


@pytest.fixture(scope="module")
def offaxis():
    return load_telescope("offaxis-100")


def _small(tmp_path, *, centre="[5.0, 0.0]", extra="", actuator_shift_m=0.0, outline_shift_m=0.0):
    """A small off-axis description: F = 3 m, a 2.1 m-radius circle centred 5 m off
    the axis, twelve square rigid panels of 0.9 m (four adjusters at shared corners)."""
    step, cx = 0.9, 5.0
    edges = np.arange(-2, 3) * step
    corners = {}
    panels = []
    for i in range(4):
        for j in range(4):
            quad = [(i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)]
            xy = [(cx + edges[a], edges[b]) for a, b in quad]
            if max(np.hypot(x - cx, y) for x, y in xy) > 2.1:
                continue
            for q in quad:
                corners.setdefault(q, f"A{q[0]}{q[1]}")
            outline = "; ".join(f"{x + outline_shift_m:.6f} {y:.6f}" for x, y in xy)
            panels.append((f"P{i}{j}", " ".join(corners[q] for q in quad), outline))
    rows = ["id,adjusters,outline_xy_m"] + [f'{p},{a},"{o}"' for p, a, o in panels]
    (tmp_path / "p.csv").write_text("\n".join(rows) + "\n")
    acts = ["id,x_m,y_m"] + [
        f"{k},{cx + edges[a] + actuator_shift_m:.6f},{edges[b]:.6f}"
        for (a, b), k in corners.items()
    ]
    (tmp_path / "a.csv").write_text("\n".join(acts) + "\n")
    text = f"""name = "small-offaxis"
[optics]
focal_length_m = 3.0
diameter_m = 4.2
{extra}
[aperture]
centre_m = {centre}
[panels]
table = "p.csv"
[actuators]
table = "a.csv"
"""
    path = tmp_path / "small.toml"
    path.write_text(text)
    return path


def test_the_preset_has_the_public_panel_count_and_an_off_axis_circle(offaxis):
    lay = offaxis.layout
    assert offaxis.off_axis and np.array_equal(offaxis.aperture_centre_m, CENTRE_M)
    assert len(lay.panels) == 2004 and len(lay.actuators) == 2209
    hoops = {i.split("-")[0] for i in lay.panels.ids}
    assert len(hoops) == 44
    # The tables are symmetric about the plane of symmetry (azimuth 0).
    xy = np.round(lay.actuators.xyz(60.0)[:, :2], 6) + 0.0
    assert {tuple(p) for p in xy} == {(x, -y + 0.0) for x, y in xy}
    # Zone boundaries (radius: the finer grid's step, deg): where the grids nest the
    # actuators on it are that step apart; where they do not, the two grids' corners
    # fall half a step apart (each zone has its own actuators there).
    for r, step_deg, nested in ((11.25, 6.8132, False), (20.25, 3.4066, True),
                                (40.5, 1.7033, False), (81.0, 0.85165, True)):  # fmt: skip
        act = lay.actuators
        az = np.sort(np.unwrap(act.azimuth_rad[np.isclose(act.radius_m, r)]))
        gap = np.degrees(np.diff(az)).min() / step_deg
        assert gap == pytest.approx(1.0 if nested else 0.5, abs=1e-3), r
    # Every panel corner in the circle; the bilinear model on every (sector) panel.
    act_xy = lay.actuators.xyz(60.0)[:, :2]
    assert np.hypot(*(act_xy - CENTRE_M).T).max() <= RADIUS_M + 1e-6
    assert lay.panels.bilinear.all()
    # The panels cover most of the circle (edge cells whose corners leave it are left
    # out): sector areas against pi R^2.
    p = lay.panels
    area = 0.5 * (p.r_outer_m**2 - p.r_inner_m**2) * (p.phi_end_rad - p.phi_start_rad)
    assert 0.94 < area.sum() / (np.pi * RADIUS_M**2) < 1.0


def test_the_circle_is_the_published_100_by_110_m_surface(offaxis):
    # The GBT's "100 m x 110 m" is the size of the surface, not of its aperture: the
    # 100 m circle seen along the parent's axis, lifted onto the paraboloid, spans
    # 100 m across and ~110 m along the plane of symmetry (the chord from the low
    # edge to the high one). So a circular outline is the right one, not an ellipse.
    f_m = offaxis.optics.focal_length_m
    half = offaxis.optics.diameter_m / 2.0
    low, high = CENTRE_M[0] - half, CENTRE_M[0] + half
    along = np.hypot(high - low, sag(high, 0.0, f_m) - sag(low, 0.0, f_m))
    across = np.hypot(2.0 * half, sag(low + half, half, f_m) - sag(low + half, -half, f_m))
    assert across == pytest.approx(100.0)
    assert along == pytest.approx(110.0, abs=0.5)


def test_metrics_are_about_the_aperture_centre(offaxis):
    xy = np.array([[54.0, 0.0], [104.0, 0.0], [54.0, -50.0]])
    assert offaxis.aperture_radius_m(xy) == pytest.approx([0.0, 50.0, 50.0], abs=1e-12)
    z = offaxis.zernike(2, 0)  # defocus about the centre: -sqrt(3) there, +sqrt(3) at the rim
    assert z.values(xy[:, 0], xy[:, 1]) == pytest.approx(np.sqrt(3) * np.array([-1, 1, 1]))
    # The off-axis BDF is below the on-axis one of the same aperture (rays far from
    # the parent's axis turn less): 0.80 against 0.96 for F/D = 0.6 on axis.
    assert 0.75 < beam_deviation_factor(offaxis) < 0.85


def test_on_axis_descriptions_are_unchanged_by_an_explicit_centre(tmp_path):
    """``[aperture] centre_m = [0, 0]`` gives the same layout and the same correction,
    to the bit, as no block; a preset written back has no ``aperture`` key."""
    for name in ("five-adjuster-panels.csv", "five-adjuster-actuators.csv"):
        (tmp_path / name).write_text((PRESETS / name).read_text())
    text = (
        (PRESETS / "five-adjuster-small.toml")
        .read_text()
        .replace('name = "five-adjuster-small"', 'name = "mine"')
    )
    (tmp_path / "mine.toml").write_text(text + "\n[aperture]\ncentre_m = [0.0, 0.0]\n")
    mine, preset = load_telescope(tmp_path / "mine.toml"), load_telescope("five-adjuster-small")
    assert not mine.off_axis
    xyz = preset.layout.actuators.xyz(preset.focal_length_m)
    dev = 1e-4 * np.sin(xyz[:, 0]) * np.cos(2 * xyz[:, 1])
    a, b = correct_surface(mine, xyz, dev), correct_surface(preset, xyz, dev)
    assert np.array_equal(a.strokes.stroke_mm, b.strokes.stroke_mm)
    assert a.residual_half_path_rms_m == b.residual_half_path_rms_m
    assert mine.aperture_radius_m(xyz).tobytes() == np.hypot(xyz[:, 0], xyz[:, 1]).tobytes()
    assert "aperture" not in telescope_dict(load_telescope("srt"))


def test_an_off_axis_description_round_trips_through_toml(tmp_path):
    tel = load_telescope(_small(tmp_path))
    out = write_telescope(tel, tmp_path / "copy.toml")
    assert load_telescope(out) == tel
    assert "centre_m = [5.0, 0.0]" in out.read_text()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"extra": "hub_radius_m = 0.5"}, "no hub"),
        ({"centre": "[5000.0, 0.0]"}, "from the parent's axis"),
        ({"actuator_shift_m": 0.3}, "beyond the rim"),
        ({"outline_shift_m": 0.1}, "expected within the rim"),
    ],
)
def test_bad_off_axis_descriptions_are_refused_in_one_line(tmp_path, kwargs, message):
    with pytest.raises(InputError) as exc:
        load_telescope(_small(tmp_path, **kwargs))
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_the_small_off_axis_description_loads_and_refuses_the_ring_rule(tmp_path):
    path = _small(tmp_path)
    assert len(load_telescope(path).layout.panels) == 12
    text = path.read_text().replace(
        '[panels]\ntable = "p.csv"', "[panels]\nboundaries_m = [1.0, 2.0]\npanels_per_ring = [4]"
    )
    path.write_text(text.replace('[actuators]\ntable = "a.csv"\n', ""))
    with pytest.raises(InputError, match="ring rule"):
        load_telescope(path)


def _truth(x, y):
    """Two Gaussian bumps and a ripple across the aperture (not the panel model's
    family, not a paraboloid's), m along the normal."""
    b1 = 0.4e-3 * np.exp(-((x - 40) ** 2 + (y - 15) ** 2) / (2 * 9.0**2))
    b2 = -0.3e-3 * np.exp(-((x - 75) ** 2 + (y + 20) ** 2) / (2 * 12.0**2))
    return b1 + b2 + 0.1e-3 * np.cos(2 * np.pi * y / 35.0)


@pytest.fixture(scope="module")
def deformed_cloud():
    """16000 points over the aperture, 30 um normal noise, in a scanner frame turned
    37 deg about the parent's axis (which the placing fit cannot see), tilted and
    moved."""
    rng = np.random.default_rng(3)
    rho = RADIUS_M * np.sqrt(rng.uniform(size=16000))
    th = rng.uniform(0, 2 * np.pi, rho.size)
    x, y = CENTRE_M[0] + rho * np.cos(th), rho * np.sin(th)
    dn = _truth(x, y) + rng.normal(0, 30e-6, x.size)
    dish = np.column_stack([x, y, sag(x, y, 60.0)]) + dn[:, None] * normals(x, y, 60.0)
    scan = Rotation.from_euler("zyx", [37, 20, -5], degrees=True).apply(dish) + [3, -7, 12]
    return scan, dish


def test_a_known_deformation_is_recovered_at_the_actuators(offaxis, deformed_cloud):
    scan, dish = deformed_cloud
    c = correct_cloud(offaxis, scan).correction
    # The cloud was turned back onto the aperture: the samples sit over the truth's
    # points to 0.02 deg of azimuth (4 cm at the far rim; 0.005 deg measured).
    turn = np.arctan2(c.sample_xyz_m[:, 1], c.sample_xyz_m[:, 0]) - np.arctan2(
        dish[:, 1], dish[:, 0]
    )
    assert abs(np.degrees(np.mean(turn))) < 0.02
    act = c.actuator_xyz_m
    truth = _truth(act[:, 0], act[:, 1])
    a = paraboloid_terms(act, 60.0).T
    beyond = truth - a @ np.linalg.lstsq(a, truth, rcond=None)[0]
    diff = c.actuator_deviation_m - truth
    rest = diff - a @ np.linalg.lstsq(a, diff, rcond=None)[0]  # up to a paraboloid's terms
    ok = ~c.uncovered
    # 106 um of the truth lies beyond the paraboloid at the actuators; the strokes
    # recover it to 35 um RMS at the covered actuators (28.8 um measured: the noise
    # over ~8 points a panel, and the bilinear panels' misfit to the bumps).
    assert np.sqrt(np.mean(beyond**2)) == pytest.approx(106e-6, abs=2e-6)
    assert np.sqrt(np.mean(rest[ok] ** 2)) < 35e-6
    assert np.percentile(np.abs(rest[ok]), 95) < 60e-6


def test_fit_strokes_on_the_preset_from_the_command_line(deformed_cloud, tmp_path):
    cloud = tmp_path / "cloud.csv"
    np.savetxt(cloud, deformed_cloud[0][::4], delimiter=",", header="x,y,z", comments="")
    out = tmp_path / "s.csv"
    args = ["fit", str(cloud), "--robust", "--telescope", "offaxis-100", "--strokes", str(out)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.stderr
    assert (
        "2209 actuators" in result.stdout and "turned onto the off-axis aperture" in result.stdout
    )
    with open(out) as fh:
        rows = list(csv.DictReader(ln for ln in fh if not ln.startswith("#")))
    assert len(rows) == 2209 and rows[0]["id"].startswith("A")


def test_an_off_centre_zernike_field_keeps_its_centre_in_a_description():
    from dishsurf.structure.description import describe, from_description
    from dishsurf.structure.fields import NormalField
    from dishsurf.structure.zernike import ZernikePattern

    field = NormalField(1e-3, ZernikePattern(2, 2, 50.0, centre_m=(54.0, 0.0)), focal_length_m=60.0)
    back = from_description(describe(field))
    x, y = np.array([54.0, 80.0, 30.0]), np.array([0.0, 10.0, -40.0])
    assert np.array_equal(back.pattern.values(x, y), field.pattern.values(x, y))
    centred = describe(NormalField(1e-3, ZernikePattern(2, 2, 50.0), focal_length_m=60.0))
    assert "centre_m" not in centred["parameters"]["pattern"]["parameters"]
