"""Stroke sigmas: the fast propagation against an independent dense one.

The strokes of the unbounded solve are linear in the deviations, ``s = A d``, so the
truth here is ``A`` itself, dense (A x N, built with dense solves from the solve's
definition and checked column by column against the solve), and the variance
``(A * A) @ sigma**2`` of independent samples. Also the dense
``A x A`` inverse-and-product computation the solve used before, kept as a second
reference.
"""

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.linalg import lapack

from dishsurf.actuators import influence_matrix, solve_strokes
from dishsurf.actuators.panels import (
    _REFINEMENTS,
    _RIDGE,
    _bfs_levels,
    _BlockTridiagonal,
    _neighbour_differences,
)
from dishsurf.telescope import load_telescope

RTOL = 1e-10


def _dense_reference(m, mu_reg, h_sigma, refinements=5):
    """The former implementation: ``P = sum_i (M^-1 mu R)^i M^-1``, dense, A x A."""
    m = m.toarray()
    factor, info = lapack.dpotrf(m, lower=False, clean=True)
    assert info == 0
    m_inv, info = lapack.dpotri(factor, lower=False)
    assert info == 0
    m_inv = np.triu(m_inv) + np.triu(m_inv, 1).T
    p = m_inv
    for _ in range(refinements):
        p = m_inv + m_inv @ (mu_reg @ p)
    return np.einsum("ij,ij->i", (h_sigma @ p).T, p)


def _samples(tel, n, rng, *, turn=2 * np.pi):
    """``n`` points spread over the actuators' annulus, within azimuths [0, turn)."""
    xy = tel.layout.actuators.xyz(tel.focal_length_m)[:, :2]
    r_act = np.hypot(xy[:, 0], xy[:, 1])
    r = np.sqrt(rng.uniform(r_act.min() ** 2, r_act.max() ** 2, n))
    phi = rng.uniform(0.0, turn, n)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi)])


def _dense_stroke_map(layout, f, xy, weights, regularisation=1e-3):
    """``A`` (A, N) of ``s = A d``, dense, from the solve's definition: ``M = G^T W G
    + mu R``, ``s_0 = -M^-1 G^T W d``, ``s_k = s_0 + M^-1 mu R s_{k-1}``, 5 times."""
    g = influence_matrix(layout, f, xy).toarray()
    b = -(g.T * weights)
    h = b @ -g
    data = np.diag(h)
    mu = regularisation * data[data > 0].mean()
    d = _neighbour_differences(layout).toarray()
    mu_r = mu * (d.T @ d + _RIDGE * np.eye(len(h)))
    m = h + mu_r
    s0 = np.linalg.solve(m, b)
    s = s0
    for _ in range(_REFINEMENTS):
        s = s0 + np.linalg.solve(m, mu_r @ s)
    return s


@pytest.mark.parametrize(
    ("name", "n", "turn", "rtol"),
    [
        ("generic-small", 600, 2 * np.pi, RTOL),  # rings, every actuator seen
        ("generic-small", 300, 0.8 * np.pi, RTOL),  # most left to the regulariser
        # Rigid plates of five adjusters: two stroke modes per panel the data do not
        # see, which the refinements grow and H_sigma then cancels, so rounding is
        # ~1e-9 of the variance here in any method (the former dense one differs from
        # this truth by 9e-10).
        ("five-adjuster-small", 500, 2 * np.pi, 1e-8),
    ],
)
def test_sigma_is_the_spread_of_the_linear_stroke_map(name, n, turn, rtol):
    tel = load_telescope(name)
    layout, f = tel.layout, tel.focal_length_m
    rng = np.random.default_rng(21)
    xy = _samples(tel, n, rng, turn=turn)
    sigma = 10e-6 * (1.0 + 3.0 * rng.uniform(size=n))
    weights = rng.uniform(0.5, 2.0, n) / sigma**2  # not 1 / sigma**2: the sandwich
    got = solve_strokes(layout, f, xy, np.zeros(n), sigma_m=sigma, weights=weights).sigma_m
    a = _dense_stroke_map(layout, f, xy, weights)
    truth = np.sqrt((a * a) @ sigma**2)
    np.testing.assert_allclose(got, truth, rtol=rtol)
    assert np.all(truth > 0)
    # The map is the solve's: a few of its columns are the strokes of unit deviations.
    for j in rng.choice(n, 3, replace=False):
        unit = solve_strokes(layout, f, xy, np.eye(n)[j], weights=weights).strokes_m
        np.testing.assert_allclose(unit, a[:, j], rtol=1e-6, atol=1e-9 * np.abs(a).max())


def test_sigma_matches_the_former_dense_computation():
    tel = load_telescope("generic-small")
    rng = np.random.default_rng(22)
    xy = _samples(tel, 600, rng, turn=1.5 * np.pi)
    sigma = 20e-6 * (1.0 + rng.uniform(size=len(xy)))
    import dishsurf.actuators.panels as panels

    seen = {}
    fast = panels._stroke_variance

    def spy(m, mu_reg, h_sigma):
        seen["args"] = (m, mu_reg, h_sigma)
        return fast(m, mu_reg, h_sigma)

    panels._stroke_variance = spy
    try:
        got = solve_strokes(tel.layout, tel.focal_length_m, xy, np.zeros(len(xy)), sigma_m=sigma)
    finally:
        panels._stroke_variance = fast
    ref = np.sqrt(_dense_reference(*seen["args"]))
    np.testing.assert_allclose(got.sigma_m, ref, rtol=RTOL)


def _random_spd(rng, sizes):
    """A sparse SPD matrix of disconnected grid-like parts (one per size), shuffled."""
    blocks = []
    for k in sizes:
        side = int(np.ceil(np.sqrt(k)))
        i = np.arange(k)
        right = i[(i % side < side - 1) & (i + 1 < k)]
        down = i[i + side < k]
        rows = np.concatenate([right, down, right[: len(right) // 2]])
        cols = np.concatenate(
            [right + 1, down + side, np.minimum(right[: len(right) // 2] + side + 1, k - 1)]
        )
        keep = rows != cols
        off = sp.coo_matrix((-rng.uniform(0.1, 1.0, keep.sum()), (rows[keep], cols[keep])), (k, k))
        off = off + off.T
        diag = np.asarray(abs(off).sum(axis=1)).ravel() + rng.uniform(1e-3, 1.0, k)
        blocks.append(off + sp.diags(diag))
    m = sp.block_diag(blocks).tocsr()
    shuffle = rng.permutation(m.shape[0])
    return m[shuffle][:, shuffle]


def test_block_tridiagonal_solve_of_disconnected_parts():
    rng = np.random.default_rng(23)
    m = _random_spd(rng, [60, 1, 35, 7])
    order, starts = _bfs_levels(m)
    assert sorted(order) == list(range(m.shape[0])) and starts[-1] == m.shape[0]
    # In level order every entry joins equal or neighbouring levels.
    level = np.searchsorted(starts, np.argsort(order), side="right") - 1
    coo = m.tocoo()
    assert np.all(np.abs(level[coo.row] - level[coo.col]) <= 1)
    rhs = rng.standard_normal((m.shape[0], 5))
    solver = _BlockTridiagonal(m)
    x = np.empty_like(rhs)
    x[solver.order] = solver.solve(rhs[solver.order])
    np.testing.assert_allclose(x, np.linalg.solve(m.toarray(), rhs), rtol=1e-10, atol=1e-12)
    # The inverse itself, with the shortcuts of a symmetric result and an identity.
    inv = solver.solve(np.eye(m.shape[0]), symmetric=True, identity=True)
    dense = np.linalg.inv(m.toarray())[np.ix_(solver.order, solver.order)]
    np.testing.assert_allclose(inv, dense, rtol=1e-10, atol=1e-12)
