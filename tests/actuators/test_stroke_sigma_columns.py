"""``actuators.csv``'s sigma columns on axial actuators: ``sigma_mm`` is the deviation's
(what a reference map's reader takes it for), ``stroke_sigma_mm`` the stroke's.

The truth: the deviation's sigma given to the solve, and ``a . n = n_z =
1 / sqrt(1 + r^2 / 4F^2)`` for an axial actuator, from the paraboloid's geometry.
"""

import csv
import io

import numpy as np
import pytest

from dishsurf.actuators.correction import correct_surface
from dishsurf.actuators.corrections import CSV_COLUMNS, stroke_csv_text
from dishsurf.errors import InputError
from dishsurf.geometry.paraboloid import sag
from dishsurf.io.reference_map import read_map_sigma
from dishsurf.telescope import load_telescope


def _table(tel, seed=0):
    """A correction of a smooth deviation with a given per-actuator sigma, its CSV."""
    rng = np.random.default_rng(seed)
    f, r_max = tel.focal_length_m, tel.optics.diameter_m / 2
    rho = r_max * np.sqrt(rng.uniform(0.02, 0.98, 3000))
    th = rng.uniform(0, 2 * np.pi, rho.size)
    x, y = rho * np.cos(th), rho * np.sin(th)
    xyz = np.column_stack([x, y, sag(x, y, f)])
    n_act = len(tel.layout.actuators)
    sigma = 1e-5 * (1 + rng.uniform(size=n_act))  # the deviation's, m
    c = correct_surface(tel, xyz, 1e-4 * np.cos(x / 7.0), actuator_sigma_m=sigma)
    return c, sigma, stroke_csv_text(c.strokes, header={"elevation_deg": 50.0})


@pytest.fixture(scope="module")
def srt():
    return load_telescope("srt")


def _columns(text):
    rows = list(csv.DictReader(io.StringIO("".join(
        ln for ln in io.StringIO(text) if not ln.startswith("#")))))  # fmt: skip
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0] if k.endswith("_mm")}


def test_sigma_mm_is_the_deviations_and_stroke_sigma_mm_the_strokes(srt, tmp_path):
    c, sigma, text = _table(srt)
    assert text.splitlines()[1].split(",") == list(CSV_COLUMNS)
    col = _columns(text)
    act = srt.layout.actuators.xyz(srt.focal_length_m)
    n_z = 1 / np.sqrt(1 + (act[:, 0] ** 2 + act[:, 1] ** 2) / (4 * srt.focal_length_m**2))
    # On the SRT (F = 22.344 m, D = 64 m) a . n falls to 0.81 at the rim: the two
    # sigmas differ by up to 23 %, not by rounding.
    assert n_z.min() < 0.85
    np.testing.assert_allclose(col["sigma_mm"], sigma * 1e3, rtol=1e-12)
    np.testing.assert_allclose(col["stroke_sigma_mm"], sigma * 1e3 / n_z, rtol=1e-9)
    # A reference map's reader gets the deviation's sigma back.
    path = tmp_path / "actuators.csv"
    path.write_text(text)
    ids = c.strokes.ids
    np.testing.assert_allclose(read_map_sigma(path, ids), sigma, rtol=1e-12)


def test_an_old_stroke_table_is_refused_on_axial_actuators_and_read_on_normal_ones(srt, tmp_path):
    """Before stroke_sigma_mm the file's sigma_mm was the stroke's."""

    def old(text):
        # The old layout: no stroke_sigma_mm, its values in sigma_mm.
        lines, out = text.splitlines(), []
        head = next(i for i, ln in enumerate(lines) if not ln.startswith("#"))
        cols = lines[head].split(",")
        k, s = cols.index("stroke_sigma_mm"), cols.index("sigma_mm")
        for i, ln in enumerate(lines):
            f = ln.split(",")
            if i > head:
                f[s] = f[k]
            out.append(ln if i < head else ",".join(f[:k] + f[k + 1 :]))
        return "\n".join(out) + "\n"

    c, _, text = _table(srt)
    path = tmp_path / "old.csv"
    path.write_text(old(text))
    with pytest.raises(InputError, match=r"without stroke_sigma_mm.*the stroke's") as exc:
        read_map_sigma(path, c.strokes.ids)
    assert "\n" not in str(exc.value)
    qtt = load_telescope("qtt")  # axes along the normals: the two sigmas agree
    c, sigma, text = _table(qtt, seed=1)
    path.write_text(old(text))
    np.testing.assert_allclose(read_map_sigma(path, c.strokes.ids), sigma, rtol=1e-12)
