"""The fast paths of the centroiding: exact medians, labels, integer exposure means."""

import numpy as np
import pytest
from scipy import ndimage

from dishsurf.photogrammetry.centroid import (
    _PARTITION_FROM,
    _label_planes,
    _row_medians,
    measure_targets,
    measure_windows,
    remeasure_targets,
)
from dishsurf.photogrammetry.frames import ArrayFrames, MeanFrames


@pytest.mark.parametrize("n", [7, 240, _PARTITION_FROM - 1, _PARTITION_FROM, 1104, 1105])
def test_row_medians_equal_numpy_median_by_sort_and_by_partition(n):
    rng = np.random.default_rng(n)
    rows = np.round(rng.normal(1000.0, 30.0, (9, n)))  # DN: many equal values
    assert np.array_equal(_row_medians(rows), np.median(rows, axis=1))


def test_labels_keep_planes_apart_and_equal_scipy_blobs():
    rng = np.random.default_rng(4)
    above = rng.random((5, 23, 31)) < 0.3
    # A blob on the last row of plane 0 and one on the first row of plane 1 stay two.
    above[0, -1, 5:9] = True
    above[1, 0, 5:9] = True
    labels, n = _label_planes(above)
    structure = np.zeros((3, 3, 3), dtype=bool)
    structure[1] = True
    ref, n_ref = ndimage.label(above, structure=structure)
    assert n == n_ref
    ours = labels[:, :-1]  # the blank row under each plane
    assert not labels[:, -1].any()
    # The same partition of the pixels: every scipy blob is exactly one of ours.
    pairs = set(zip(ref[above].tolist(), ours[above].tolist(), strict=True))
    assert len(pairs) == n_ref
    assert np.array_equal(ours > 0, above)
    assert ours[0, -1, 5] != ours[1, 0, 5]


def test_mean_of_integer_exposures_is_the_float_mean_bit_for_bit():
    rng = np.random.default_rng(7)
    frames = rng.integers(0, 65536, (25, 40, 50), dtype=np.uint16)
    mean = MeanFrames("C", ArrayFrames("C", frames)).window(3, 4, 30, 20)
    expected = frames[:, 4:24, 3:33].mean(axis=0, dtype=np.float64)[None]
    assert mean.dtype == np.float64 and mean.shape == (1, 20, 30)
    assert np.array_equal(mean, expected)
    # Float pixels take numpy's mean.
    floats = frames.astype(np.float32) + 0.25
    assert np.array_equal(
        MeanFrames("C", ArrayFrames("C", floats)).window(0, 0, 50, 40),
        floats.mean(axis=0, dtype=np.float64)[None],
    )


def _disc(h, w, u0, v0, radius, peak, background=100.0):
    v, u = np.mgrid[0:h, 0:w]
    return background + peak * ((u - u0) ** 2 + (v - v0) ** 2 <= radius**2)


def test_blob_sums_give_the_centroid_of_a_disc_in_a_large_window():
    # 120 px windows (a ring of 944 values: medians by partition), one with a second
    # blob of ~15 % of the disc's flux farther out: the disc is the target, and the
    # second blob flags its window.
    planes = np.stack(
        [
            _disc(120, 120, 59.3, 61.7, 14, 3000.0),
            _disc(120, 120, 40.0, 70.2, 9, 2000.0) + _disc(120, 120, 95, 20, 4, 1500.0) - 100,
        ]
    )
    res = measure_windows(planes[:, None], saturation_dn=60000.0)
    # Noise-free flat discs: every blob pixel has the same weight, so the centroid is
    # the mean position of the disc's pixels.
    v, u = np.mgrid[0:120, 0:120]
    for k, (u0, v0, radius) in enumerate([(59.3, 61.7, 14), (40.0, 70.2, 9)]):
        inside = (u - u0) ** 2 + (v - v0) ** 2 <= radius**2
        assert res.u_px[k] == pytest.approx(u[inside].mean(), abs=1e-9)
        assert res.v_px[k] == pytest.approx(v[inside].mean(), abs=1e-9)
    assert res.flags[0] == 0 and res.flags[1] != 0  # CONTAMINATED by the second blob
    assert res.peak_dn[0] == pytest.approx(3000.0)
    assert res.size_px[0] == pytest.approx(2 * 14, rel=0.05)


def test_remeasured_targets_equal_a_fresh_measurement_where_their_windows_move():
    rng = np.random.default_rng(5)
    centres = [(20.3, 30.6), (60.7, 25.2), (95.1, 70.4), (30.0, 80.5)]
    frame = sum(_disc(110, 130, u, v, 5.0, 2500.0, background=0.0) for u, v in centres)
    frames = rng.poisson(100.0 + frame, size=(3, 110, 130)).astype(np.uint16)
    src = MeanFrames("C", ArrayFrames("C", frames))
    opts = {"window_px": 24, "saturation_dn": 65535, "gain_e_per_dn": 3.0}
    designed = np.array(centres) + [[0.1, -0.1], [1.2, 0.0], [0.0, -0.8], [0.3, 0.2]]
    first = measure_targets(src, designed, **opts)
    # Two stay in their windows, one window moves, one target is lost (NaN).
    wanted = first.uv_px.copy()
    wanted[3] = np.nan
    again = remeasure_targets(src, first, designed, wanted, **opts)
    fresh = measure_targets(src, wanted, **opts)
    # (equal to rounding: a window measured alone or beside others sums in another order)
    for name in fresh.__dataclass_fields__:
        a, b = getattr(again, name), getattr(fresh, name)
        assert np.allclose(a, b, rtol=1e-12, atol=1e-12, equal_nan=True), name
    # Nothing moved: the same result, not measured again.
    assert remeasure_targets(src, first, designed, designed, **opts) is first


def _trefoil_blob(h, w):
    """Three overlapping discs at 120 deg about (u, v) = (31.4, 29.8): a trefoil shape."""
    angles = np.radians([90.0, 210.0, 330.0])
    return sum(
        _disc(h, w, 31.4 + 4.0 * np.cos(a), 29.8 + 4.0 * np.sin(a), 4.5, 1.0, background=0.0)
        for a in angles
    )


def test_integer_pixels_give_the_float_pixels_results_bit_for_bit():
    rng = np.random.default_rng(11)
    blob = _trefoil_blob(64, 64) > 0
    stack = rng.poisson(100.0 + 2500.0 * blob, size=(2, 3, 64, 64)).astype(np.uint16)
    opts = {"saturation_dn": 65535, "gain_e_per_dn": 3.0}
    ints = measure_windows(stack, **opts)
    floats = measure_windows(stack.astype(np.float64), **opts)
    for name in ints.__dataclass_fields__:
        a, b = np.asarray(getattr(ints, name)), np.asarray(getattr(floats, name))
        assert np.array_equal(a, b, equal_nan=True), name


def test_trefoil_is_the_mean_cube_of_the_offsets_on_a_flat_blob():
    # Noise-free and flat: every blob pixel weighs the same, so Z3 = mean z^3 with
    # z = (u - u_c) + i (v - v_c), computed here with complex powers.
    blob = _trefoil_blob(64, 64) > 0
    res = measure_windows((100.0 + 2000.0 * blob)[None, None], saturation_dn=65535)
    v, u = np.mgrid[0:64, 0:64]
    z = (u[blob] - u[blob].mean()) + 1j * (v[blob] - v[blob].mean())
    z3 = np.mean(z**3)
    assert abs(z3) > 10.0  # px^3: a shape the trefoil sees
    assert res.trefoil_a_px3[0] == pytest.approx(z3.real, abs=1e-9)
    assert res.trefoil_b_px3[0] == pytest.approx(z3.imag, abs=1e-9)
