"""Tests of dishsurf.pointcloud.readers: tables, npy, PTX, total-station data, dispatch."""

from __future__ import annotations

import math
import os
import warnings
from pathlib import Path

import numpy as np
import pytest

from dishsurf.errors import DishsurfWarning, InputError
from dishsurf.pointcloud import (
    PointSet,
    read_npy,
    read_points,
    read_ptx,
    read_table,
    read_total_station,
)

XYZ = np.array([[1.5, -2.25, 3.0], [4.0, 5.125, -6.5], [0.0, 0.001, 1e3]])


def write(tmp_path: Path, name: str, text: str) -> Path:
    """Write `text` to tmp_path/name and return the path."""
    path = tmp_path / name
    path.write_text(text)
    return path


def rows(points: np.ndarray, sep: str) -> str:
    """Points as text lines with full float precision."""
    return "".join(sep.join(f"{v:.17g}" for v in p) + "\n" for p in points)


# --------------------------------------------------------------------------- tables


@pytest.mark.parametrize("sep", [",", ";", "\t", " ", "   ", " \t "], ids=repr)
@pytest.mark.parametrize("header", [True, False])
def test_table_delimiters_with_and_without_header(tmp_path, sep, header):
    head = sep.join(["x", "y", "z"]) + "\n" if header else ""
    path = write(tmp_path, "p.csv", head + rows(XYZ, sep))
    result = read_table(path)
    np.testing.assert_array_equal(result.points_m, XYZ)
    assert result.ids is None
    assert result.source == str(path)


def test_table_comma_fields_may_carry_spaces(tmp_path):
    path = write(tmp_path, "p.csv", "x, y, z\n 1.0 , 2.0, 3.0\n4,5,6\n")
    np.testing.assert_array_equal(read_table(path).points_m, [[1, 2, 3], [4, 5, 6]])


def test_table_explicit_delimiter_overrides_detection(tmp_path):
    # Fields joined by '|' would be one field each with the automatic choice.
    path = write(tmp_path, "p.txt", "1|2|3\n4|5|6\n")
    np.testing.assert_array_equal(read_table(path, delimiter="|").points_m, [[1, 2, 3], [4, 5, 6]])


def test_table_skips_comments_and_blank_lines(tmp_path):
    text = "# exported by X\n// units: m\n\n   # indented comment\nx y z\n1 2 3\n\n4 5 6\n"
    path = write(tmp_path, "p.xyz", text)
    np.testing.assert_array_equal(read_table(path).points_m, [[1, 2, 3], [4, 5, 6]])


def test_table_single_numeric_row_is_data_not_header(tmp_path):
    path = write(tmp_path, "p.xyz", "1 2 3\n")
    np.testing.assert_array_equal(read_table(path).points_m, [[1, 2, 3]])


def test_table_text_id_column_becomes_ids(tmp_path):
    path = write(tmp_path, "p.csv", "P001,1,2,3\nP002,4,5,6\n")
    result = read_table(path)
    np.testing.assert_array_equal(result.points_m, [[1, 2, 3], [4, 5, 6]])
    assert result.ids == ("P001", "P002")


def test_table_id_column_with_header_and_quotes(tmp_path):
    path = write(tmp_path, "p.csv", '"name","X","Y","Z"\n"P1",1,2,3\n"P2",4,5,6\n')
    result = read_table(path)
    assert result.ids == ("P1", "P2")
    np.testing.assert_array_equal(result.points_m, [[1, 2, 3], [4, 5, 6]])


def test_table_finds_xyz_by_header_in_any_order(tmp_path):
    text = "id;Z [m];intensity;X_m;Y_m\nA;3;0.5;1;2\nB;6;0.7;4;5\n"
    result = read_table(write(tmp_path, "p.csv", text))
    np.testing.assert_array_equal(result.points_m, [[1, 2, 3], [4, 5, 6]])
    assert result.ids == ("A", "B")


def test_table_without_xyz_names_uses_first_three_numeric_columns(tmp_path):
    text = "name,east,north,height,quality\nP1,1,2,3,9\nP2,4,5,6,9\n"
    np.testing.assert_array_equal(
        read_table(write(tmp_path, "p.csv", text)).points_m, [[1, 2, 3], [4, 5, 6]]
    )


def test_table_ambiguous_xyz_header_is_refused(tmp_path):
    path = write(tmp_path, "p.csv", "x_m,x_mm,y,z\n1,1000,2,3\n")
    with pytest.raises(InputError, match=r"'x_m', 'x_mm'.*columns="):
        read_table(path)


@pytest.mark.parametrize("columns", [("E", "n", "H"), ("e", "N", "h"), (1, 2, 3)])
def test_table_column_selection(tmp_path, columns):
    text = "x,E,N,H\n9,1,2,3\n9,4,5,6\n"
    result = read_table(write(tmp_path, "p.csv", text), columns=columns)
    np.testing.assert_array_equal(result.points_m, [[1, 2, 3], [4, 5, 6]])


def test_table_column_selection_keeps_the_given_order(tmp_path):
    path = write(tmp_path, "p.txt", "1 2 3 4\n5 6 7 8\n")
    np.testing.assert_array_equal(
        read_table(path, columns=[3, 0, 1]).points_m, [[4, 1, 2], [8, 5, 6]]
    )


@pytest.mark.parametrize(
    ("columns", "message"),
    [
        ((0, 1), "three column"),
        ("xyz", "three column"),
        ((0, 1, 9), "column index 9 is out of range"),
        ((0, 1, -1), "column index -1 is out of range"),
        ((0, 1, 1), "three different columns"),
        ((0, "y", 2), "three ints or three names"),
        ((0.0, 1, 2), "three ints or three names"),
        (("x", "y", "w"), "no column named 'w'"),
    ],
)
def test_table_bad_column_selection(tmp_path, columns, message):
    path = write(tmp_path, "p.csv", "x,y,z,q\n1,2,3,4\n")
    with pytest.raises(InputError, match=message):
        read_table(path, columns=columns)


def test_table_column_names_need_a_header(tmp_path):
    path = write(tmp_path, "p.csv", "1,2,3\n")
    with pytest.raises(InputError, match="no header line, so columns must be 0-based indices"):
        read_table(path, columns=("x", "y", "z"))


def test_table_mm_are_converted_to_metres(tmp_path):
    mm = np.array([[1234.5678, -0.001, 1e6], [0.1, 2.5, -3333.25]])
    result = read_table(write(tmp_path, "p.csv", rows(mm, ",")), units="MM")
    np.testing.assert_allclose(result.points_m, mm / 1000.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(result.points_m[0], [1.2345678, -1e-6, 1000.0], rtol=0, atol=1e-12)


def test_table_metres_are_read_exactly(tmp_path):
    result = read_table(write(tmp_path, "p.csv", rows(XYZ, ",")), units="m")
    assert result.points_m.dtype == np.float64
    np.testing.assert_array_equal(result.points_m, XYZ)


def test_table_nan_and_inf_are_kept(tmp_path):
    text = "x,y,z\nnan,1,2\n3,NaN,inf\n-inf,4,5\n6,7,8\n"
    points = read_table(write(tmp_path, "p.csv", text)).points_m
    assert points.shape == (4, 3)
    assert np.isnan(points[0, 0]) and np.isnan(points[1, 1])
    assert points[1, 2] == np.inf and points[2, 0] == -np.inf
    np.testing.assert_array_equal(points[3], [6, 7, 8])


def test_table_unparseable_value_names_file_line_and_column(tmp_path):
    # Lines 1-2 comments, 3 blank, 4 header, 5-6 data, 7 the bad one.
    text = "# scan of dish A\n// second comment\n\nx,y,z\n1,2,3\n4,5,6\n7,8,abc\n9,9,9\n"
    path = write(tmp_path, "points.csv", text)
    with pytest.raises(InputError) as info:
        read_table(path)
    message = str(info.value)
    assert message == f"{path} line 7: column 3 ('z') is 'abc', expected a number"
    assert "\n" not in message


def test_table_unparseable_value_far_into_a_large_file(tmp_path):
    # The fast parser fails; the precise rescan must still find the exact line.
    lines = ["x y z"] + [f"{i} {i + 1} {i + 2}" for i in range(20_000)]
    lines[15_000] = "1.0 2..0 3.0"
    path = write(tmp_path, "big.txt", "# header comment\n" + "\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"big\.txt line 15002: column 2 \('y'\) is '2\.\.0'"):
        read_table(path)


def test_table_unparseable_value_without_header(tmp_path):
    path = write(tmp_path, "p.txt", "1 2 3\n4 five 6\n")
    with pytest.raises(InputError, match=r"p\.txt line 2: column 2 is 'five', expected a number$"):
        read_table(path)


def test_table_underscore_digits_are_not_numbers(tmp_path):
    # Python's float() takes "1_000"; a data file with it is malformed.
    path = write(tmp_path, "p.txt", "1 2 3\n1_000 2 3\n")
    with pytest.raises(InputError, match="line 2: column 1 is '1_000'"):
        read_table(path)


def test_table_decimal_comma_gets_a_hint(tmp_path):
    path = write(tmp_path, "p.csv", "x;y;z\n1,5;2,5;3,5\n")
    with pytest.raises(InputError, match=r"line 2: column 1 \('x'\) is '1,5'.*'\.' decimal point"):
        read_table(path)


def test_table_empty_field_is_reported(tmp_path):
    path = write(tmp_path, "p.csv", "1,2,3\n4,,6\n")
    with pytest.raises(InputError, match="line 2: column 2 is empty, expected a number"):
        read_table(path)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "x,y,z\n1,2,3\n# c\n4,5\n",
            r"line 4: 2 fields separated by ',', expected 3 like the header",
        ),
        (
            "1 2 3\n4 5 6\n7 8 9 10\n",
            r"line 3: 4 fields separated by whitespace, expected 3 like line 1",
        ),
    ],
)
def test_table_wrong_field_count(tmp_path, text, message):
    with pytest.raises(InputError, match=message):
        read_table(write(tmp_path, "p.csv", text))


def test_table_header_with_spaces_in_names_gets_a_hint(tmp_path):
    path = write(tmp_path, "p.txt", "x [mm] y [mm] z [mm]\n1 2 3\n")
    with pytest.raises(InputError, match=r"line 2: 3 fields.*expected 6.*header names contain"):
        read_table(path)


@pytest.mark.parametrize("text", ["# only a comment\n\n// another\n", "x,y,z\n"])
def test_table_without_data_rows(tmp_path, text):
    with pytest.raises(InputError, match="no data rows"):
        read_table(write(tmp_path, "p.csv", text))


def test_table_with_too_few_numeric_columns(tmp_path):
    with pytest.raises(InputError, match="line 1: only 2 of the 3 fields"):
        read_table(write(tmp_path, "p.csv", "P1,1,2\n"))


@pytest.mark.parametrize("units", ["km", "M ", "", None])
def test_bad_units(tmp_path, units):
    path = write(tmp_path, "p.csv", "1,2,3\n")
    with pytest.raises(InputError) as info:
        read_table(path, units=units)
    assert str(info.value) == f"units must be 'm' or 'mm', got {units!r}"


def test_bad_units_message_is_exact(tmp_path):
    with pytest.raises(InputError) as info:
        read_table(write(tmp_path, "p.csv", "1,2,3\n"), units="km")
    assert str(info.value) == "units must be 'm' or 'mm', got 'km'"


@pytest.mark.parametrize("delimiter", ["ab", "1", ".", ""])
def test_bad_delimiter(tmp_path, delimiter):
    with pytest.raises(InputError, match="delimiter must"):
        read_table(write(tmp_path, "p.csv", "1,2,3\n"), delimiter=delimiter)


def test_table_header_unit_disagreeing_with_units_warns(tmp_path):
    path = write(tmp_path, "p.csv", "x [mm],y [mm],z [mm]\n1000,2000,3000\n")
    with pytest.warns(DishsurfWarning, match=r"says mm but units='m'"):
        result = read_table(path)
    np.testing.assert_array_equal(result.points_m, [[1000, 2000, 3000]])


def test_table_header_unit_agreeing_with_units_is_silent(tmp_path):
    path = write(tmp_path, "p.csv", "x_mm,y_mm,z_mm\n1000,2000,3000\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = read_table(path, units="mm")
    np.testing.assert_array_equal(result.points_m, [[1, 2, 3]])


def test_table_crlf_and_bom(tmp_path):
    path = tmp_path / "p.csv"
    path.write_bytes(b"\xef\xbb\xbfx,y,z\r\n1,2,3\r\n4,5,bad\r\n")
    with pytest.raises(InputError, match=r"line 3: column 3 \('z'\) is 'bad'"):
        read_table(path)


def test_table_latin1_header(tmp_path):
    path = tmp_path / "p.csv"
    path.write_bytes("Punkt,x,y,z\nP\xb01,1,2,3\n".encode("latin-1"))
    result = read_table(path)
    assert result.ids == ("P°1",)
    np.testing.assert_array_equal(result.points_m, [[1, 2, 3]])


# --------------------------------------------------------------------------- PointSet


def test_pointset_array_is_read_only_copy():
    source = XYZ.copy()
    result = PointSet(source, "here")
    assert not result.points_m.flags.writeable
    with pytest.raises(ValueError, match="read-only"):
        result.points_m[0, 0] = 1.0
    source[0, 0] = 99.0  # the caller's array stays theirs and does not leak in
    assert result.points_m[0, 0] == XYZ[0, 0]
    assert source.flags.writeable


def test_reader_output_is_read_only(tmp_path):
    points = read_table(write(tmp_path, "p.csv", "1,2,3\n")).points_m
    with pytest.raises(ValueError, match="read-only"):
        points[0, 0] = 0.0


@pytest.mark.parametrize("bad", [np.zeros(3), np.zeros((2, 4)), [[1, 2], [3]], [["a", "b", "c"]]])
def test_pointset_refuses_bad_points(bad):
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        PointSet(bad, "here")


def test_pointset_repr_is_a_short_summary():
    result = PointSet(np.zeros((100_000, 3)), "scan.csv", ids=tuple(map(str, range(100_000))))
    assert repr(result) == "PointSet(100000 points from 'scan.csv', with ids, n_no_return=0)"


def test_pointset_checks_ids_length():
    with pytest.raises(InputError, match="2 ids for 3 points"):
        PointSet(XYZ, "here", ids=("a", "b"))


# --------------------------------------------------------------------------- npy


@pytest.mark.parametrize("dtype", [np.float64, np.float32, np.int32])
def test_npy_plain_array(tmp_path, dtype):
    data = np.array([[1, 2, 3], [4, 5, 6]], dtype=dtype)
    np.save(tmp_path / "p.npy", data)
    result = read_npy(tmp_path / "p.npy")
    assert result.points_m.dtype == np.float64
    np.testing.assert_array_equal(result.points_m, data)


def test_npy_mm(tmp_path):
    np.save(tmp_path / "p.npy", XYZ)
    result = read_npy(tmp_path / "p.npy", units="mm")
    np.testing.assert_allclose(result.points_m, XYZ / 1000.0, rtol=0, atol=1e-12)


def test_npy_structured_array(tmp_path):
    data = np.zeros(2, dtype=[("i", "f4"), ("Z", "f8"), ("y", "f8"), ("x", "i4")])
    data["x"], data["y"], data["Z"], data["i"] = [1, 4], [2, 5], [3, 6], [0.5, 0.5]
    np.save(tmp_path / "p.npy", data)
    np.testing.assert_array_equal(read_npy(tmp_path / "p.npy").points_m, [[1, 2, 3], [4, 5, 6]])


@pytest.mark.parametrize(
    ("data", "shape"),
    [
        (np.zeros(6), "(6,)"),
        (np.zeros((4, 2)), "(4, 2)"),
        (np.zeros((3, 5)), "(3, 5)"),
        (np.zeros((2, 3, 1)), "(2, 3, 1)"),
        (np.zeros((2, 3), dtype=complex), "(2, 3)"),
    ],
)
def test_npy_wrong_shape(tmp_path, data, shape):
    np.save(tmp_path / "p.npy", data)
    with pytest.raises(InputError) as info:
        read_npy(tmp_path / "p.npy")
    assert f"shape {shape}" in str(info.value)
    assert "expected (N, 3)" in str(info.value)


def test_npy_structured_without_xyz(tmp_path):
    np.save(tmp_path / "p.npy", np.zeros(2, dtype=[("a", "f8"), ("b", "f8"), ("c", "f8")]))
    with pytest.raises(InputError, match="fields a, b, c, expected shape \\(N,\\) with fields x"):
        read_npy(tmp_path / "p.npy")


def test_npy_object_array_is_refused_without_unpickling(tmp_path):
    np.save(tmp_path / "p.npy", np.array([[1, 2, None]], dtype=object), allow_pickle=True)
    with pytest.raises(InputError) as info:
        read_npy(tmp_path / "p.npy")
    message = str(info.value)
    assert "shape (1, 3) and dtype object" in message
    assert "expected (N, 3)" in message


def test_npy_empty_array(tmp_path):
    np.save(tmp_path / "p.npy", np.zeros((0, 3)))
    with pytest.raises(InputError, match="holds no points"):
        read_npy(tmp_path / "p.npy")


def test_npy_garbage_file(tmp_path):
    with pytest.raises(InputError, match=r"not a readable \.npy array"):
        read_npy(write(tmp_path, "p.npy", "1,2,3\n"))


# --------------------------------------------------------------------------- PTX

IDENTITY = np.eye(4)
# Rotation by +90 deg about z (x goes to y) in PTX row-vector form, then a translation.
ROT_Z90 = np.array(
    [[0.0, 1.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [10.0, 20.0, 30.0, 1.0]]
)


def ptx_scan(points: list[str], matrix: np.ndarray, cols: int | None = None) -> str:
    """One PTX scan: header (1 row of `cols`) and the given point lines."""
    cols = len(points) if cols is None else cols
    rows_ = 1 if cols else 0
    position = " ".join(f"{v:.6f}" for v in matrix[3, :3])
    axes = [" ".join(f"{v:.6f}" for v in matrix[k, :3]) for k in range(3)]
    mat = [" ".join(f"{v:.6f}" for v in matrix[k]) for k in range(4)]
    return "\n".join([str(cols), str(rows_), position, *axes, *mat, *points]) + "\n"


def test_ptx_two_scans_with_transforms_and_no_returns(tmp_path):
    scan1 = ptx_scan(["1 2 3 0.5", "0 0 0 0.5", "-1.5 0.25 4 0.1"], IDENTITY)
    scan2 = ptx_scan(
        ["1 0 0 0.3 10 20 30", "0 0 0 0.5 0 0 0", "0 2 0.5 0.9 1 2 3", "0 0 1 0.2 0 0 0"],
        ROT_Z90,
    )
    result = read_ptx(write(tmp_path, "s.ptx", scan1 + scan2))
    expected = [
        [1, 2, 3],
        [-1.5, 0.25, 4],
        [10, 21, 30],  # (1, 0, 0) rotated to (0, 1, 0), then translated
        [8, 20, 30.5],  # (0, 2, 0.5) rotated to (-2, 0, 0.5), then translated
        [10, 20, 31],  # (0, 0, 1) is a real return: only exactly (0, 0, 0) is dropped
    ]
    np.testing.assert_allclose(result.points_m, expected, rtol=0, atol=1e-12)
    assert result.n_no_return == 2
    assert result.ids is None


def test_ptx_grid_of_rows_times_columns(tmp_path):
    text = ptx_scan(["1 1 1 0", "2 2 2 0", "3 3 3 0", "4 4 4 0", "5 5 5 0", "6 6 6 0"], IDENTITY)
    text = "3\n2\n" + text.split("\n", 2)[2]  # 3 columns x 2 rows
    result = read_ptx(write(tmp_path, "s.ptx", text))
    assert result.points_m.shape == (6, 3)


def test_ptx_transform_matches_general_formula(tmp_path):
    angle = 0.3
    c, s = math.cos(angle), math.sin(angle)
    matrix = np.array([[c, s, 0, 0], [-s, c, 0, 0], [0, 0, 1, 0], [1.5, -2.5, 0.75, 1]])
    matrix = np.round(matrix, 6)  # what the file will hold
    scanner = np.array([[1.0, 2.0, 3.0], [-4.0, 0.5, 2.0]])
    text = ptx_scan([f"{x} {y} {z} 0.5" for x, y, z in scanner], matrix)
    result = read_ptx(write(tmp_path, "s.ptx", text))
    homogeneous = np.column_stack([scanner, np.ones(2)])
    np.testing.assert_allclose(result.points_m, (homogeneous @ matrix)[:, :3], atol=1e-12)


def test_ptx_mm(tmp_path):
    result = read_ptx(
        write(tmp_path, "s.ptx", ptx_scan(["1000 2000 3000 0.5"], ROT_Z90)), units="mm"
    )
    np.testing.assert_allclose(result.points_m, [[-1.99, 1.02, 3.03]], rtol=0, atol=1e-12)


def test_ptx_truncated_scan(tmp_path):
    text = ptx_scan(["1 2 3 0.5", "4 5 6 0.5"], IDENTITY, cols=3)  # promises 3 points, has 2
    with pytest.raises(InputError, match=r"s\.ptx line 12: scan 1 is truncated.*line 1"):
        read_ptx(write(tmp_path, "s.ptx", text))


def test_ptx_truncated_scan_followed_by_another(tmp_path):
    first = ptx_scan(["1 2 3 0.5"] * 3, IDENTITY, cols=14)  # promises 14, has 3
    second = ptx_scan(["1 2 3 0.5"] * 20, IDENTITY)
    # Point lines run into the next header: its first line (line 14) has 1 field.
    with pytest.raises(InputError, match=r"line 14: 1 fields, expected 4 or 7.*scan 1"):
        read_ptx(write(tmp_path, "s.ptx", first + second))


def test_ptx_truncated_header(tmp_path):
    text = "\n".join(ptx_scan(["1 2 3 0.5"], IDENTITY).split("\n")[:6]) + "\n"
    with pytest.raises(InputError, match="line 6: the file ends inside the header of scan 1"):
        read_ptx(write(tmp_path, "s.ptx", text))


def test_ptx_transposed_matrix_is_refused(tmp_path):
    text = ptx_scan(["1 2 3 0.5"], ROT_Z90.T)
    with pytest.raises(InputError, match=r"lines 7-10: the transform of scan 1 .*transposed"):
        read_ptx(write(tmp_path, "s.ptx", text))


def test_ptx_non_rigid_matrix_is_refused(tmp_path):
    scaled = np.diag([2.0, 2.0, 2.0, 1.0])
    with pytest.raises(InputError, match="not a rotation plus translation"):
        read_ptx(write(tmp_path, "s.ptx", ptx_scan(["1 2 3 0.5"], scaled)))


def test_ptx_bad_point_value(tmp_path):
    text = ptx_scan(["1 2 3 0.5", "4 x 6 0.5"], IDENTITY)
    with pytest.raises(InputError, match=r"s\.ptx line 12: column 2 is 'x', expected a number"):
        read_ptx(write(tmp_path, "s.ptx", text))


def test_ptx_bad_header_count(tmp_path):
    text = "abc\n" + ptx_scan(["1 2 3 0.5"], IDENTITY).split("\n", 1)[1]
    with pytest.raises(InputError, match="line 1: 'abc' is not the number of columns"):
        read_ptx(write(tmp_path, "s.ptx", text))


def test_ptx_only_no_returns(tmp_path):
    text = ptx_scan(["0 0 0 0.5", "0 0 0 0.5"], IDENTITY)
    with pytest.raises(InputError, match="none of the 2 points has a return"):
        read_ptx(write(tmp_path, "s.ptx", text))


# --------------------------------------------------------------------------- total station


def test_polar_deg_zenith_known_point(tmp_path):
    path = write(tmp_path, "ts.txt", "90 90 10\n0 0 5\n180 45 2\n")
    points = read_total_station(path).points_m
    half = math.sqrt(2.0)
    expected = [[10, 0, 0], [0, 0, 5], [0, -half, half]]
    np.testing.assert_allclose(points, expected, rtol=0, atol=1e-12)


def test_polar_gon_elevation_known_point(tmp_path):
    # 30 deg = 100/3 gon; 100 gon = 90 deg.
    path = write(tmp_path, "ts.txt", f"0 {100 / 3!r} 2\n100 0 3\n")
    points = read_total_station(path, angle_unit="GON", vertical="elevation").points_m
    np.testing.assert_allclose(points, [[0, math.sqrt(3.0), 1], [3, 0, 0]], rtol=0, atol=1e-12)


def test_polar_header_names_pick_columns_and_ids(tmp_path):
    text = "Point,SD [m],Hz [deg],V [deg]\nA,10,90,90\nB,2,0,60\n"
    result = read_total_station(write(tmp_path, "ts.csv", text))
    expected = [[10, 0, 0], [0, 2 * math.sin(math.radians(60)), 1]]
    np.testing.assert_allclose(result.points_m, expected, rtol=0, atol=1e-12)
    assert result.ids == ("A", "B")


def test_polar_explicit_columns_and_distance_mm(tmp_path):
    path = write(tmp_path, "ts.txt", "7 10000 90 90\n")
    result = read_total_station(path, columns=(2, 3, 1), distance_units="mm")
    np.testing.assert_allclose(result.points_m, [[10, 0, 0]], rtol=0, atol=1e-12)


@pytest.mark.parametrize(("angle_unit", "per_degree"), [("deg", 1.0), ("gon", 400.0 / 360.0)])
def test_polar_round_trip(tmp_path, angle_unit, per_degree):
    rng = np.random.default_rng(20240611)
    xyz = rng.uniform(-60.0, 60.0, size=(500, 3))
    s = np.linalg.norm(xyz, axis=1)
    alpha = np.degrees(np.arctan2(xyz[:, 0], xyz[:, 1])) % 360.0  # bearing from +y to +x
    zenith = np.degrees(np.arccos(xyz[:, 2] / s))
    polar = np.column_stack([alpha * per_degree, zenith * per_degree, s])
    path = write(tmp_path, "ts.txt", "hz,v,sd\n" + rows(polar, ","))
    result = read_total_station(path, angle_unit=angle_unit, vertical="zenith")
    np.testing.assert_allclose(result.points_m, xyz, rtol=0, atol=1e-9)


def test_polar_round_trip_elevation(tmp_path):
    rng = np.random.default_rng(7)
    xyz = rng.uniform(-5.0, 5.0, size=(200, 3))
    s = np.linalg.norm(xyz, axis=1)
    alpha = np.degrees(np.arctan2(xyz[:, 0], xyz[:, 1]))
    elevation = np.degrees(np.arcsin(xyz[:, 2] / s))
    path = write(tmp_path, "ts.txt", rows(np.column_stack([alpha, elevation, s * 1000]), " "))
    result = read_total_station(path, vertical="elevation", distance_units="mm")
    np.testing.assert_allclose(result.points_m, xyz, rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("angle_unit", "rad", "angle_unit must be 'deg' or 'gon', got 'rad'"),
        ("vertical", "nadir", "vertical must be 'zenith' or 'elevation', got 'nadir'"),
        ("distance_units", "ft", "distance_units must be 'm' or 'mm', got 'ft'"),
    ],
)
def test_polar_bad_options(tmp_path, option, value, message):
    path = write(tmp_path, "ts.txt", "0 90 1\n")
    with pytest.raises(InputError) as info:
        read_total_station(path, **{option: value})
    assert str(info.value) == message


def test_polar_negative_distance(tmp_path):
    path = write(tmp_path, "ts.txt", "# station 1\n0 90 1\n0 90 -2.5\n")
    with pytest.raises(InputError, match=r"line 3: slope distance is -2.5 m, expected > 0"):
        read_total_station(path)


def test_polar_zero_distance(tmp_path):
    path = write(tmp_path, "ts.txt", "0 90 1\n0 90 0\n")
    before = path.read_bytes()
    with pytest.raises(InputError) as info:
        read_total_station(path, distance_units="mm")
    assert str(info.value) == (
        f"{path} line 2: slope distance is 0 mm, expected > 0 (a point the instrument measured)"
    )
    assert path.read_bytes() == before


@pytest.mark.parametrize(
    ("text", "options", "message"),
    [
        (
            "hz v sd\n10 90 5\n20 380 5\n",
            {},
            r"line 3: vertical angle \('v'\) is 380 deg, expected 0 to 360 deg for vertical "
            r"angles with vertical='zenith' \(1 of 2 rows are outside\); in gon\? pass "
            r"angle_unit='gon'$",
        ),
        (
            "10 90 5\n370 90 5\n",
            {},
            r"line 2: horizontal angle is 370 deg, expected -360 to 360 deg for horizontal angles "
            r"\(1 of 2 rows are outside\); in gon\? pass angle_unit='gon'$",
        ),
        (
            "10 90 5\n450 90 5\n",
            {"angle_unit": "gon"},
            r"line 2: horizontal angle is 450 gon, expected -400 to 400 gon for horizontal angles",
        ),
        (
            "10 85 5\n20 95 5\n",
            {"vertical": "elevation"},
            r"line 2: vertical angle is 95 deg, expected -90 to 90 deg for vertical angles with "
            r"vertical='elevation' \(1 of 2 rows are outside\); zenith angles\? pass "
            r"vertical='zenith'$",
        ),
        (
            "10 -105 5\n",
            {"vertical": "elevation", "angle_unit": "gon"},
            r"line 1: vertical angle is -105 gon, expected -100 to 100 gon",
        ),
        ("10 -1 5\n", {}, r"line 1: vertical angle is -1 deg, expected 0 to 360 deg"),
    ],
)
def test_polar_impossible_angles_are_refused_naming_the_line(tmp_path, text, options, message):
    path = write(tmp_path, "ts.txt", text)
    with pytest.raises(InputError, match=message) as info:
        read_total_station(path, **options)
    assert str(info.value).startswith(str(path)) and "\n" not in str(info.value)


def test_polar_bom_crlf_and_latin1_read_alike(tmp_path):
    text = "Hz [\u00b0];V [\u00b0];SD [m]\n10.5;80.25;12.5\n200.125;95.5;30.25\n"
    expected = read_total_station(write(tmp_path, "a.txt", text)).points_m
    for k, data in enumerate(
        (
            b"\xef\xbb\xbf" + text.encode(),
            text.replace("\n", "\r\n").encode(),
            text.encode("latin-1"),
        )
    ):
        path = tmp_path / f"b{k}.txt"
        path.write_bytes(data)
        np.testing.assert_array_equal(read_total_station(path).points_m, expected)


def test_polar_face_two_readings_and_nonfinite_angles_are_kept(tmp_path):
    # Face II: Hz + 180 deg, V = 360 deg - V(face I): the same point.
    path = write(tmp_path, "ts.txt", "30 80 10\n210 280 10\nnan 90 10\n10 inf 10\n")
    result = read_total_station(path)
    np.testing.assert_allclose(result.points_m[0], result.points_m[1], rtol=0, atol=1e-12)
    assert (~np.isfinite(result.points_m[2:])).any(axis=1).all()  # dropped later, as today


def test_polar_parse_error_uses_table_messages(tmp_path):
    path = write(tmp_path, "ts.txt", "hz v sd\n0 90 1\n0 9O 1\n")
    with pytest.raises(InputError, match=r"line 3: column 2 \('v'\) is '9O', expected a number"):
        read_total_station(path)


def test_polar_header_saying_elevation_warns_for_zenith(tmp_path):
    path = write(tmp_path, "ts.csv", "Hz,Elevation,SD\n0,0,1\n")
    with pytest.warns(DishsurfWarning, match="vertical='elevation'"):
        points = read_total_station(path).points_m
    np.testing.assert_allclose(points, [[0, 0, 1]], atol=1e-12)  # read as zenith, as asked


def test_polar_header_saying_gon_warns_for_deg(tmp_path):
    path = write(tmp_path, "ts.csv", "Hz [gon],V [gon],SD [m]\n0,100,1\n")
    with pytest.warns(DishsurfWarning, match="angle_unit='gon'"):
        read_total_station(path)


def test_polar_nan_stays_nan_without_runtime_warning(tmp_path):
    path = write(tmp_path, "ts.txt", "inf 90 1\n0 nan 1\n0 90 2\n")
    points = read_total_station(path).points_m
    assert not np.isfinite(points[0]).all() and not np.isfinite(points[1]).all()
    np.testing.assert_allclose(points[2], [0, 2, 0], atol=1e-12)


# --------------------------------------------------------------------------- read_points


@pytest.mark.parametrize("name", ["p.csv", "p.TXT", "p.xyz", "p.asc", "p.dat"])
def test_read_points_tables_by_extension(tmp_path, name):
    result = read_points(write(tmp_path, name, "1 2 3\n"), units="mm")
    np.testing.assert_allclose(result.points_m, [[0.001, 0.002, 0.003]], rtol=0, atol=1e-15)


def test_read_points_npy_and_ptx_by_extension(tmp_path):
    np.save(tmp_path / "p.npy", XYZ)
    np.testing.assert_array_equal(read_points(tmp_path / "p.npy").points_m, XYZ)
    ptx = write(tmp_path, "s.PTX", ptx_scan(["1 2 3 0.5", "0 0 0 0.5"], IDENTITY))
    result = read_points(ptx)
    np.testing.assert_array_equal(result.points_m, [[1, 2, 3]])
    assert result.n_no_return == 1


def test_read_points_polar_must_be_asked_for(tmp_path):
    path = write(tmp_path, "ts.txt", "90 90 10\n")
    np.testing.assert_array_equal(read_points(path).points_m, [[90, 90, 10]])
    polar = read_points(path, format="polar", units="m", vertical="zenith")
    np.testing.assert_allclose(polar.points_m, [[10, 0, 0]], atol=1e-12)


def test_read_points_format_overrides_extension(tmp_path):
    path = write(tmp_path, "p.export", "1;2;3\n")
    result = read_points(path, format="table", columns=(2, 1, 0), delimiter=";")
    np.testing.assert_array_equal(result.points_m, [[3, 2, 1]])


def test_read_points_unknown_extension(tmp_path):
    path = write(tmp_path, "p.las", "1 2 3\n")
    with pytest.raises(InputError, match=r"unknown file type '\.las'.*\.csv.*\.npy.*\.ptx"):
        read_points(path)


def test_read_points_unknown_format(tmp_path):
    with pytest.raises(
        InputError, match="format must be one of 'table', 'npy', 'ptx', 'polar', got 'las'"
    ):
        read_points(write(tmp_path, "p.csv", "1 2 3\n"), format="las")


def test_read_points_option_for_another_format(tmp_path):
    path = write(tmp_path, "p.csv", "1 2 3\n")
    with pytest.raises(InputError, match="'angle_unit' does not apply to format 'table'"):
        read_points(path, angle_unit="gon")
    np.save(tmp_path / "p.npy", XYZ)
    with pytest.raises(InputError, match="columns does not apply to npy"):
        read_points(tmp_path / "p.npy", columns=(0, 1, 2))
    with pytest.raises(InputError, match="distance unit as units="):
        read_points(path, format="polar", distance_units="mm")


@pytest.mark.parametrize(
    "reader", [read_points, read_table, read_npy, read_ptx, read_total_station]
)
def test_missing_file(tmp_path, reader):
    path = tmp_path / "nothing.csv"
    with pytest.raises(InputError) as info:
        reader(path)
    assert str(info.value) == f"no such file: {path}"


@pytest.mark.parametrize("reader", [read_points, read_table, read_npy, read_ptx])
def test_directory_is_refused(tmp_path, reader):
    directory = tmp_path / "scan.csv"
    directory.mkdir()
    with pytest.raises(InputError, match="is a directory"):
        reader(directory)


@pytest.mark.parametrize("name", ["p.csv", "p.npy", "p.ptx"])
@pytest.mark.parametrize("content", ["", "  \n\n"])
def test_empty_file(tmp_path, name, content):
    path = write(tmp_path, name, content)
    with pytest.raises(InputError, match=r"empty|no data rows|not a readable"):
        read_points(path)


def test_empty_file_message(tmp_path):
    path = write(tmp_path, "p.csv", "")
    with pytest.raises(InputError) as info:
        read_points(path)
    assert str(info.value) == f"{path} is empty, expected point data"


@pytest.mark.skipif(
    not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root can read any file"
)
def test_unreadable_file(tmp_path):
    path = write(tmp_path, "p.csv", "1 2 3\n")
    path.chmod(0)
    try:
        with pytest.raises(InputError, match="cannot read"):
            read_points(path)
    finally:
        path.chmod(0o600)


def test_unreadable_file_reported_as_input_error(tmp_path, monkeypatch):
    # Works as root too, where chmod cannot make a file unreadable.
    path = write(tmp_path, "p.csv", "1 2 3\n")

    def refuse(self):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "read_bytes", refuse)
    with pytest.raises(InputError) as info:
        read_points(path)
    assert str(info.value) == f"cannot read {path}: Permission denied"


# ---------------------------------------------------------------- as `dishsurf fit` runs them


def _fit_cli(*args):
    from typer.testing import CliRunner

    from dishsurf.cli.main import app

    result = CliRunner().invoke(app, ["fit", *map(str, args)])
    return result.exit_code, result.stderr


@pytest.mark.parametrize(
    ("text", "args", "message"),
    [
        (
            "hz v sd\n10 90 5\n20 380 5\n",
            ("--format", "polar"),
            "line 3: vertical angle ('v') is 380",
        ),
        ("hz v sd\n10 90 5\n20 95 0\n", ("--format", "polar"), "line 3: slope distance is 0 m"),
        (
            "hz v sd\n10 85 5\n20 95 5\n",
            ("--format", "polar", "--vertical", "elevation"),
            "line 3: vertical angle ('v') is 95 deg, expected -90 to 90 deg",
        ),
    ],
)
def test_fit_refuses_impossible_polar_data_in_one_line(tmp_path, text, args, message):
    path = write(tmp_path, "ts.txt", text)
    before = path.read_bytes()
    code, err = _fit_cli(path, *args)
    assert code == 2
    assert err.startswith(f"error: {path} {message}") and err.count("\n") == 1, err
    assert path.read_bytes() == before


def test_fit_refuses_metres_given_as_mm(tmp_path):
    # A 25 m dish in metres, read with --units mm: a "dish" of 25 mm (issue 9).
    rng = np.random.default_rng(11)
    r, phi = 12.5 * np.sqrt(rng.uniform(0, 1, 200)), rng.uniform(0, 2 * np.pi, 200)
    x, y = r * np.cos(phi), r * np.sin(phi)
    xyz = np.column_stack([x, y, (x**2 + y**2) / (4 * 8.75)])
    path = write(tmp_path, "s.csv", "x,y,z\n" + rows(xyz, ","))
    before = path.read_bytes()
    code, err = _fit_cli(path, "--units", "mm")
    assert code == 2
    assert "the points span 0.02" in err and "less than any reflector (0.3 m)" in err
    assert err.count("\n") == 1 and path.read_bytes() == before
    code, err = _fit_cli(path)
    assert code == 0, err
