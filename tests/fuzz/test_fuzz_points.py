"""Point readers (CSV/TXT tables, PTX, total-station polar) under mutations of real files."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from _mutate import PROFILE, assert_one_line_naming, mutated
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import dish_points
from dishsurf.errors import DishsurfWarning, InputError
from dishsurf.pointcloud import check_extent, drop_nonfinite, read_points

_RNG = np.random.default_rng(9)
_POINTS, _ = dish_points(_RNG, 40, 4.8, 12.0, error_m=0.2e-3)


def _csv():
    rows = "".join(f"P{k:03d},{x:.6f},{y:.6f},{z:.6f}\n" for k, (x, y, z) in enumerate(_POINTS))
    return ("# laser tracker, site grid\nid,x [m],y [m],z [m]\n" + rows).encode()


def _txt():
    rows = "".join(f"{x * 1e3:.3f} {y * 1e3:.3f} {z * 1e3:.3f}\n" for x, y, z in _POINTS)
    return ("// total station export, mm\n" + rows).encode()


def _ptx():
    out = []
    rot = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    for matrix_rot, t, pts in (
        (np.eye(3), (0, 0, 0), _POINTS[:20]),
        (rot, (10, 20, 3), _POINTS[20:]),
    ):
        matrix = np.eye(4)
        matrix[:3, :3], matrix[3, :3] = matrix_rot, t
        out += ["5", "4", " ".join(f"{v:.6f}" for v in t)]
        out += [" ".join(f"{v:.6f}" for v in matrix_rot[k]) for k in range(3)]
        out += [" ".join(f"{v:.6f}" for v in matrix[k]) for k in range(4)]
        for k, (x, y, z) in enumerate(pts):
            point = "0 0 0" if k == 3 else f"{x:.6f} {y:.6f} {z:.6f}"
            out.append(point + (" 0.5" if k % 2 else " 0.5 120 130 140"))
    return ("\n".join(out) + "\n").encode()


def _polar(unit):
    station = np.array([-20.0, -15.0, -2.0])
    d = _POINTS - station
    s = np.linalg.norm(d, axis=1)
    full = 360.0 if unit == "deg" else 400.0
    hz = np.mod(np.degrees(np.arctan2(d[:, 0], d[:, 1])), 360.0) * full / 360.0
    v = np.degrees(np.arccos(d[:, 2] / s)) * full / 360.0
    rows = "".join(f"{a:.6f}\t{b:.6f}\t{c:.5f}\n" for a, b, c in zip(hz, v, s, strict=True))
    return (f"Hz [{unit}]\tV [{unit}]\tSD [m]\n" + rows).encode()


SEEDS = {
    "table.csv": (_csv(), {}),
    "scan.txt": (_txt(), {"units": "mm"}),
    "scan.ptx": (_ptx(), {}),
    "polar.txt": (_polar("deg"), {"format": "polar"}),
    "polar_gon.txt": (
        _polar("gon"),
        {"format": "polar", "angle_unit": "gon", "vertical": "zenith"},
    ),
}
# Faults of a whole file, which have no line to name.
WHOLE_FILE = (
    "is empty",
    "no data rows",
    "has no header line",
    "holds no points",
    "none of the",
    "the header has columns",
    "named",
    "column index",
    "the points span",
    "points have NaN or inf",
    "at one position",
)


def _read_like_fit(path, options, refuse):
    """What ``dishsurf fit`` does with a file before fitting."""
    ps = read_points(path, **options)
    pts, kept = drop_nonfinite(ps.points_m, refuse=refuse, source=str(path))
    assert pts.shape == (int(kept.sum()), 3) and np.isfinite(pts).all()
    if len(pts):
        check_extent(pts, source=str(path))
    return ps


@pytest.mark.parametrize("name", sorted(SEEDS))
def test_a_good_seed_reads(tmp_path, name):
    data, options = SEEDS[name]
    path = tmp_path / name
    path.write_bytes(data)
    ps = _read_like_fit(path, options, refuse=True)
    assert len(ps.points_m) == (38 if name.endswith("ptx") else 40)


@pytest.mark.parametrize("name", sorted(SEEDS))
@settings(PROFILE)
@given(data=st.data())
def test_mutated_point_files_read_or_are_refused_in_one_line(tmp_path_factory, name, data):
    seed, options = SEEDS[name]
    bad = data.draw(mutated(seed), label="file")
    refuse = data.draw(st.booleans(), label="refuse_nonfinite")
    path = tmp_path_factory.mktemp("fuzz") / name
    path.write_bytes(bad)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DishsurfWarning)
        try:
            _read_like_fit(path, options, refuse)
        except InputError as exc:
            assert_one_line_naming(exc, str(path), whole_file=WHOLE_FILE)
    assert path.read_bytes() == bad
