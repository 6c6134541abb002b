"""``dishsurf fit CLOUD --telescope T --strokes OUT.csv`` as a user runs it."""

import csv
from importlib.resources import files

import numpy as np
import pytest
from typer.testing import CliRunner

from dishsurf.actuators.correction import paraboloid_terms
from dishsurf.actuators.corrections import CSV_COLUMNS
from dishsurf.actuators.panels import influence_matrix
from dishsurf.cli.main import app
from dishsurf.geometry.frames import DishPose
from dishsurf.geometry.paraboloid import normals, sag
from dishsurf.telescope import load_telescope

OFFSET_M = 0.2e-3


def run(*args):
    result = CliRunner().invoke(app, [str(a) for a in args])
    return result.exit_code, result.stdout, result.stderr


@pytest.fixture(scope="module")
def small():
    return load_telescope("generic-small")


BUMP_CENTRE_M = 4.1 * np.array([np.cos(np.pi / 4), np.sin(np.pi / 4)])
BUMP_RADIUS_M = 2.5


def _bump(xy):
    """0.2 mm along the normal at the centre, raised-cosine to zero 2.5 m away: over
    about ten of generic-small's 96 panels (not a bilinear shape)."""
    d = np.hypot(xy[:, 0] - BUMP_CENTRE_M[0], xy[:, 1] - BUMP_CENTRE_M[1])
    return np.where(d < BUMP_RADIUS_M, OFFSET_M * np.cos(np.pi * d / (2 * BUMP_RADIUS_M)) ** 2, 0)


@pytest.fixture(scope="module")
def offset_cloud(small, tmp_path_factory):
    """generic-small with a 0.2 mm bump, in a scanner frame (tilted, shifted), 6000
    points, 0.01 mm noise."""
    rng = np.random.default_rng(31)
    f = small.focal_length_m
    b = small.panels.boundaries_m
    r = np.sqrt(rng.uniform(b[0] ** 2, b[-1] ** 2, 6000))
    phi = rng.uniform(0, 2 * np.pi, r.size)
    x, y = r * np.cos(phi), r * np.sin(phi)
    on = np.column_stack([x, y, sag(x, y, f)])
    dn = _bump(on)
    dish = on + dn[:, None] * normals(x, y, f) + rng.normal(0, 0.01e-3, on.shape)
    pts = DishPose(0.01, -0.02, np.array([0.3, 0.2, 1.0])).from_dish(dish)
    path = tmp_path_factory.mktemp("cloud") / "cloud.csv"
    np.savetxt(path, pts, delimiter=",", header="x,y,z", comments="")
    return path, on, dn


def _read(path):
    """The table's column names and rows, after its ``# key=value`` lines."""
    with path.open() as fh:
        rows = [r for r in csv.reader(fh) if not r[0].startswith("#")]
    return rows[0], rows[1:]


def test_strokes_cancel_a_bump(small, offset_cloud, tmp_path):
    path, on, dn = offset_cloud
    out = tmp_path / "strokes.csv"
    code, stdout, stderr = run("fit", path, "--telescope", "generic-small", "--strokes", out)
    assert code == 0, stderr
    assert "128 actuators" in stdout and f"written to {out}" in stdout
    assert [p.name for p in tmp_path.iterdir()] == ["strokes.csv"]  # no temporary left
    header, rows = _read(out)
    assert tuple(header) == CSV_COLUMNS
    assert len(rows) == 128
    stroke_m = np.array([float(r[header.index("stroke_mm")]) for r in rows]) * 1e-3
    # What the strokes must cancel: the bump less its best-fit paraboloid (the rigid
    # terms the placing fit and the stage take out).
    f = small.focal_length_m
    coef, *_ = np.linalg.lstsq(paraboloid_terms(on, f).T, dn, rcond=None)
    deviation = dn - paraboloid_terms(on, f).T @ coef
    left = deviation + influence_matrix(small.layout, f, on[:, :2]) @ stroke_m
    rms = lambda v: float(np.sqrt(np.mean(v**2)))  # noqa: E731
    # The panel model holds ~88 % of this bump (misfit ~3 um RMS of 28 um).
    assert rms(left) < 0.15 * rms(deviation)
    assert np.max(np.abs(left)) < 0.15 * OFFSET_M
    # Under the bump the strokes push back by most of it; far from it they carry
    # only the best-fit paraboloid.
    act = small.layout.actuators.xyz(f)
    far = np.hypot(*(act[:, :2] - BUMP_CENTRE_M).T) > BUMP_RADIUS_M + 1.5
    assert stroke_m.min() < -0.5 * OFFSET_M
    np.testing.assert_allclose(
        stroke_m[far], (paraboloid_terms(act, f).T @ coef)[far], atol=0.01e-3
    )


def test_dish_frame_and_sigma_options(offset_cloud, tmp_path):
    _, on, dn = offset_cloud
    pts = on + dn[:, None] * normals(on[:, 0], on[:, 1], 4.8)
    dish = tmp_path / "dish.csv"
    np.savetxt(dish, pts, delimiter=",", header="x,y,z", comments="")
    out = tmp_path / "s.csv"
    code, stdout, stderr = run(
        "fit", dish, "-t", "generic-small", "--strokes", out, "--dish-frame", "--sigma-mm", "0.01"
    )
    assert code == 0, stderr
    assert "as given (dish frame)" in stdout and "pointing" in stdout
    header, rows = _read(out)
    sigma_mm = np.array([float(r[header.index("sigma_mm")]) for r in rows])
    assert np.all(np.isfinite(sigma_mm)) and np.all(sigma_mm > 0)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--strokes", "{tmp}/s.csv"], "need --telescope"),
        (["--sigma-mm", "0.1"], "need --telescope"),
        (["--telescope", "no-such-dish", "--strokes", "{tmp}/s.csv"], "no-such-dish"),
        (["--telescope", "{tmp}/nopanels.toml", "--strokes", "{tmp}/s.csv"], "panel boundaries"),
        (["--telescope", "generic-small", "--strokes", "{cloud}"], "that is the input"),
        (["--telescope", "generic-small", "--sigma-mm", "-1"], "--sigma-mm must be > 0"),
    ],
)
def test_bad_input_gets_one_line_and_exit_2(offset_cloud, tmp_path, extra, message):
    path, *_ = offset_cloud
    # A telescope without actuators: no panel rings.
    text = (files("dishsurf.data") / "telescopes" / "generic-small.toml").read_text()
    lines = [
        'name = "no-panels"'
        if ln.startswith('name = "generic-small"')
        else "boundaries_m = []"
        if ln.startswith("boundaries_m")
        else "panels_per_ring = []"
        if ln.startswith("panels_per_ring")
        else ln
        for ln in text.splitlines()
    ]
    (tmp_path / "nopanels.toml").write_text("\n".join(lines) + "\n")
    before = path.read_bytes()
    args = [a.format(tmp=tmp_path, cloud=path) for a in extra]
    code, _, stderr = run("fit", path, *args)
    assert code == 2
    assert len(stderr.strip().splitlines()) == 1 and stderr.startswith("error: ")
    assert message in stderr
    assert not (tmp_path / "s.csv").exists()
    assert path.read_bytes() == before
