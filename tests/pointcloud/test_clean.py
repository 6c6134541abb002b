"""Tests of dishsurf.pointcloud.clean: non-finite rows and plausible extents."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from dishsurf.errors import InputError
from dishsurf.pointcloud import check_extent, drop_nonfinite

# --------------------------------------------------------------------------- drop_nonfinite


def test_drop_nonfinite_removes_rows_with_any_bad_coordinate():
    points = np.array([[0, 0, 1], [np.nan, 0, 0], [1, 2, 3], [0, np.inf, 0], [0, 0, -np.inf]])
    finite, kept = drop_nonfinite(points)
    np.testing.assert_array_equal(finite, [[0, 0, 1], [1, 2, 3]])
    np.testing.assert_array_equal(kept, [True, False, True, False, False])
    assert kept.dtype == bool


def test_drop_nonfinite_does_not_mutate_and_returns_a_copy():
    points = np.array([[1.0, 2.0, 3.0], [np.nan, 1.0, 1.0]])
    before = points.copy()
    finite, _ = drop_nonfinite(points)
    finite[0, 0] = 42.0
    np.testing.assert_array_equal(points, before)


def test_drop_nonfinite_accepts_read_only_and_integer_input():
    points = np.arange(9).reshape(3, 3)
    points.flags.writeable = False
    finite, kept = drop_nonfinite(points)
    assert finite.dtype == np.float64 and kept.all()
    np.testing.assert_array_equal(finite, points)


def test_drop_nonfinite_accepts_lists_and_empty():
    finite, kept = drop_nonfinite([[1, 2, 3]])
    np.testing.assert_array_equal(finite, [[1, 2, 3]])
    finite, kept = drop_nonfinite(np.empty((0, 3)))
    assert finite.shape == (0, 3) and kept.shape == (0,)


def test_drop_nonfinite_refuse_message():
    points = np.zeros((1000, 3))
    points[[17, 400, 999], [0, 2, 1]] = [np.nan, np.inf, -np.inf]
    with pytest.raises(InputError) as info:
        drop_nonfinite(points, refuse=True)
    message = str(info.value)
    assert message.startswith(
        "3 of 1000 points have NaN or inf coordinates (first at row 17, counting from 0);"
    )
    assert "\n" not in message


def test_drop_nonfinite_refuse_passes_clean_input():
    points = np.ones((4, 3))
    finite, kept = drop_nonfinite(points, refuse=True)
    np.testing.assert_array_equal(finite, points)
    assert kept.all()


@pytest.mark.parametrize(
    ("bad", "shape"),
    [
        (np.zeros(3), "(3,)"),
        (np.zeros((4, 2)), "(4, 2)"),
        (np.zeros((2, 3, 1)), "(2, 3, 1)"),
        (np.array([["a", "b", "c"]]), "(1, 3)"),
        (np.zeros((2, 3), dtype=complex), "(2, 3)"),
        (np.zeros((2, 3), dtype=bool), "(2, 3)"),
    ],
)
def test_drop_nonfinite_refuses_non_points(bad, shape):
    with pytest.raises(
        InputError, match=re.escape(f"(N, 3) array of real numbers, got shape {shape} of dtype")
    ):
        drop_nonfinite(bad)


def test_drop_nonfinite_refuses_ragged_lists():
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        drop_nonfinite([[1, 2, 3], [4, 5]])


special_floats = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False, width=64),
    st.sampled_from([np.nan, np.inf, -np.inf]),
)


@given(
    hnp.arrays(
        np.float64,
        hnp.array_shapes(min_dims=2, max_dims=2, min_side=0, max_side=40).map(
            lambda shape: (shape[0], 3)
        ),
        elements=special_floats,
    )
)
def test_drop_nonfinite_property(points):
    before = points.copy()
    finite, kept = drop_nonfinite(points)
    expected_kept = np.array([all(np.isfinite(v) for v in row) for row in points], dtype=bool)
    np.testing.assert_array_equal(kept, expected_kept)
    # Kept rows are exactly the finite ones, in their original order.
    np.testing.assert_array_equal(finite, points[[i for i, k in enumerate(expected_kept) if k]])
    assert np.isfinite(finite).all()
    np.testing.assert_array_equal(points, before)


# --------------------------------------------------------------------------- check_extent


def test_check_extent_accepts_a_dish():
    rng = np.random.default_rng(1)
    dish = rng.uniform(-6.0, 6.0, size=(100, 3))
    assert check_extent(dish) is None


def test_check_extent_mm_read_as_m():
    points = np.array([[0.0, 0.0, 0.0], [110000.0, 5.0, 3.0]])
    with pytest.raises(InputError) as info:
        check_extent(points, units="m")
    assert str(info.value) == (
        "the points span 110000 m with --units m, more than any reflector (2000 m): were "
        "millimetres read as metres? (use --units mm) (--accept-units to take them as they are)"
    )


def test_check_extent_m_read_as_mm():
    points = np.array([[0.0, 0.0, 0.0], [0.0005, 0.0001, 0.0002]])
    with pytest.raises(InputError) as info:
        check_extent(points, units="mm")
    assert str(info.value) == (
        "the points span 0.0005 m with --units mm, less than any reflector (0.3 m): were "
        "metres read as --units mm? (--accept-units to take them as they are)"
    )


def test_check_extent_refuses_a_25_mm_dish_unless_accepted():
    # A 25 m dish whose metres were given as --units mm (issue 9): a "dish" of 25 mm.
    rng = np.random.default_rng(3)
    points = rng.uniform(-0.0125, 0.0125, size=(50, 3))
    with pytest.raises(InputError, match=r"^s.csv: the points span 0.02\d+ m, less than any"):
        check_extent(points, source="s.csv")
    check_extent(points, accept_units=True)
    with pytest.raises(InputError, match="at one position"):
        check_extent(np.zeros((3, 3)), accept_units=True)


def test_messages_name_the_file_when_given():
    with pytest.raises(InputError, match=r"^s.csv: 1 of 2 points have NaN"):
        drop_nonfinite([[0.0, 0.0, 1.0], [np.nan, 0.0, 0.0]], refuse=True, source="s.csv")


def test_check_extent_uses_largest_side():
    points = np.array([[0.0, 0.0, 0.0], [1999.0, 0.0, 0.0], [0.0, 2001.0, 0.0]])
    with pytest.raises(InputError, match="span 2001 m"):
        check_extent(points)


def test_check_extent_bounds_are_inclusive_and_configurable():
    points = np.array([[0.0, 0.0, 0.0], [2000.0, 0.0, 0.0]])
    check_extent(points)  # exactly max_m passes
    check_extent(points, max_m=5000.0)
    with pytest.raises(InputError, match=r"more than any reflector \(100 m\)"):
        check_extent(points, max_m=100.0)
    with pytest.raises(InputError, match=r"less than any reflector \(3000 m\)"):
        check_extent(points, min_m=3000.0, max_m=1e4)


def test_check_extent_ignores_nonfinite_rows_and_does_not_mutate():
    points = np.array([[0.0, 0.0, 0.0], [np.nan, 1e9, 0.0], [5.0, 5.0, 1.0], [np.inf, 0, 0]])
    before = points.copy()
    assert check_extent(points) is None
    np.testing.assert_array_equal(points, before)


def test_check_extent_single_point():
    with pytest.raises(InputError, match="all 1 finite points are at one position"):
        check_extent([[1.0, 2.0, 3.0]])


def test_check_extent_without_finite_points():
    with pytest.raises(InputError, match="none of the 2 points is finite"):
        check_extent(np.full((2, 3), np.nan))
    with pytest.raises(InputError, match="no points"):
        check_extent(np.empty((0, 3)))


@pytest.mark.parametrize(("min_m", "max_m"), [(0.0, 1.0), (2.0, 1.0), (1e-3, np.inf)])
def test_check_extent_bad_bounds(min_m, max_m):
    with pytest.raises(InputError, match="0 < min_m < max_m"):
        check_extent(np.eye(3), min_m=min_m, max_m=max_m)


def test_check_extent_refuses_non_points():
    with pytest.raises(InputError, match=r"got shape \(2, 2\)"):
        check_extent(np.eye(2))
