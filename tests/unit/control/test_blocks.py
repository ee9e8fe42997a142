"""The per-path numba kernels against the numpy expressions they replace."""

import numpy as np

from heartsteer.control import _blocks
from heartsteer.control._blocks import clamp_forces


def test_batched_products_and_norms_match_numpy():
    rng = np.random.default_rng(1)
    m, b, x = rng.normal(size=(40, 3, 3)), rng.normal(size=(40, 3, 3)), rng.normal(size=(40, 3))
    np.testing.assert_allclose(_blocks.matvec(m, x, np.empty((40, 3))), np.einsum("pij,pj->pi", m, x),
                               rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(_blocks.matmul(m, b, np.empty((40, 3, 3))), m @ b, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(_blocks.row_norms(x, np.empty(40)), np.linalg.norm(x, axis=1), rtol=1e-15)
    y = x.copy()
    np.testing.assert_allclose(_blocks.matvec(m, y, y), np.einsum("pij,pj->pi", m, x), rtol=1e-14, atol=1e-14)
    total, most = _blocks.squares_sum_max(x)
    sq = np.sum(x * x, axis=1)
    np.testing.assert_allclose([total, most], [sq.sum(), sq.max()], rtol=1e-14)
    assert _blocks.squares_sum_max(np.zeros((0, 3))) == (0.0, 0.0)


def test_clamp_matches_the_formula():
    rng = np.random.default_rng(2)
    f, G = rng.normal(size=(50, 3)) * 10.0, rng.normal(size=(50, 3, 3))
    shift = rng.uniform(0.0, 20.0, 50)
    norm = np.linalg.norm(f, axis=1)
    moved = np.linalg.norm(np.einsum("pij,pj->pi", G, f), axis=1)
    for max_force, max_shift in ((None, None), (8.0, None), (None, shift), (8.0, shift), (8.0, 5.0)):
        scale = np.ones(50)
        if max_force is not None:
            scale = np.minimum(scale, np.where(norm > max_force, max_force / norm, 1.0))
        if max_shift is not None:
            scale = np.minimum(scale, np.where(moved > max_shift, max_shift / moved, 1.0))
        got = clamp_forces(f, G, max_force=max_force, max_shift=max_shift)
        np.testing.assert_allclose(got, f * scale[:, None], rtol=1e-14)


def test_node_model_matches_the_packed_blocks():
    rng = np.random.default_rng(3)
    n = 12
    block = rng.normal(size=(n, 6))
    dinv = rng.normal(size=(n, 3, 3))
    nodes = np.array([3, 7, 7, 0])
    own = np.array([1.0, 0.5, 0.0, 0.25])
    base, inverse = np.empty((4, 3, 3)), np.empty((4, 3, 3))
    _blocks.node_model(block, dinv, nodes, own, 0.02, base, inverse)
    scale = 0.02 ** 2 * own
    D = block[nodes][:, [0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(4, 3, 3)
    np.testing.assert_array_equal(base, dinv[nodes] * scale[:, None, None])
    np.testing.assert_array_equal(inverse, D / np.where(scale > 0, scale, np.inf)[:, None, None])


def test_free_step_and_warm_start_match_their_formulas():
    rng = np.random.default_rng(4)
    n, P = 20, 6
    q, q_prev, v, v_prev, v_prev2 = (rng.normal(size=(n, 3)) for _ in range(5))
    active = np.array([0, 2, 3, 5])
    nodes = np.array([4, 9, 1, 17])
    dvc, dvc2, moved = rng.normal(size=(P, 3)), rng.normal(size=(P, 3)), rng.normal(size=(4, 3))
    a = 2e-3 / 3
    out = np.empty((4, 3))
    free = v[nodes] - v_prev[nodes] - dvc[active]
    np.testing.assert_array_equal(_blocks.free_step(q, q_prev, v, v_prev, nodes, active, dvc, a, 0, out),
                                  q[nodes] + a * v[nodes])
    np.testing.assert_array_equal(_blocks.free_step(q, q_prev, v, v_prev, nodes, active, dvc, a, 1, out),
                                  (4.0 * q[nodes] - q_prev[nodes]) / 3.0 + a * (v[nodes] + free))
    np.testing.assert_array_equal(_blocks.free_step(q, q_prev, v, v_prev, nodes, active, dvc, a, 2, out),
                                  q[nodes] + a * (v[nodes] + free))
    free2 = v_prev[nodes] - v_prev2[nodes] - dvc2[active]
    for history, expected in ((0, 0.0), (1, free), (2, 2.0 * free - free2)):
        got = _blocks.warm_start(v, v_prev, v_prev2, nodes, active, dvc, dvc2, moved, a, history, out)
        np.testing.assert_array_equal(got, expected + moved / a)


def test_spread_kernel_is_scipys_product():
    import scipy.sparse as sp

    from heartsteer.control._blocks import spread_forces

    rng = np.random.default_rng(5)
    rows, cols = rng.integers(0, 30, 80), rng.integers(0, 7, 80)      # repeats included
    W = sp.csc_matrix((rng.uniform(0.0, 1.0, 80), (rows, cols)), shape=(30, 7))
    f = rng.normal(size=(7, 3))
    np.testing.assert_array_equal(spread_forces(W, f), W @ f)
    np.testing.assert_array_equal(spread_forces(W.tocsr(), f), W @ f)
