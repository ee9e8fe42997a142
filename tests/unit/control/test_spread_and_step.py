"""Force spread (§8.7) and the exact split of a step into prediction plus response."""

from __future__ import annotations

import numpy as np

from heartsteer.control._response import CoupledResponse
from heartsteer.control._stepper import ResponseStepper
from heartsteer.control.spread import neighbour_limited_radii, spread_matrix
from heartsteer.dynamics import Control, SolverOptions, State, make_integrator

from ._models import small_sheet


def test_spread_keeps_the_total_and_skips_fixed_nodes():
    model = small_sheet()
    W = spread_matrix(model, [1, 12, 12], radius=7.5, falloff="cosine").toarray()
    np.testing.assert_allclose(W.sum(axis=0), 1.0)
    assert W[0].sum() == 0.0                       # node 0 is fixed
    assert W[12, 1] > W[13, 1] > 0 and W[24, 1] == 0.0   # falls off with distance, zero beyond
    np.testing.assert_array_equal(W[:, 1], W[:, 2])
    np.testing.assert_array_equal(spread_matrix(model, [3], radius=None).toarray()[:, 0],
                                  np.eye(25)[3])
    radii = neighbour_limited_radii(model, [6, 8, 24], 20.0, 0.5)
    # 6 and 8 are 10 mm apart; 24 is 5 sqrt 2 + 10 mm from 8 along the springs.
    np.testing.assert_allclose(radii, [5.0, 5.0, 0.5 * (5 * np.sqrt(2) + 10)])


def test_neighbour_limited_radii_equal_the_full_dijkstra_table():
    """The search stopped at the nearest other control node gives the very number the
    scipy table of all distances within the limit gives (and inf beyond it)."""
    from scipy.sparse.csgraph import dijkstra

    from heartsteer.control.spread import spring_graph

    model = small_sheet(n=9, seed=3)
    rng = np.random.default_rng(5)
    model.rest_length[:] *= rng.uniform(0.7, 1.3, len(model.rest_length))   # no ties
    graph = spring_graph(model)
    for count, radius, fraction in ((5, 12.0, 0.5), (12, 30.0, 0.5), (3, 4.0, 0.5), (30, 8.0, 0.25)):
        nodes = rng.choice(model.n_nodes, count, replace=False)
        d = dijkstra(graph, directed=False, indices=nodes, limit=radius / fraction)[:, nodes]
        d[np.arange(count), np.arange(count)] = np.inf
        expected = np.minimum(radius, fraction * d.min(axis=1))
        got = neighbour_limited_radii(model, np.concatenate([nodes, nodes[:2]]), radius, fraction)
        np.testing.assert_array_equal(got, np.concatenate([expected, expected[:2]]))


def test_geodesic_distances_are_scipys_table():
    """The bounded searches give scipy's distances to the bit, the node at exactly the limit
    included, and only the targets' columns when asked."""
    from scipy.sparse.csgraph import dijkstra

    from heartsteer.control.spread import geodesic_distances, spring_graph

    model = small_sheet(n=9, seed=4)
    rng = np.random.default_rng(6)
    model.rest_length[:] *= rng.uniform(0.7, 1.3, len(model.rest_length))
    graph = spring_graph(model)
    sources = rng.choice(model.n_nodes, 12, replace=False)
    targets = rng.choice(model.n_nodes, 20, replace=False)
    full = dijkstra(graph, directed=False, indices=sources)
    edge = float(np.sort(full[full > 0])[40])                 # a limit some node sits at exactly
    for limit in (3.0, edge, 17.0, np.inf):
        table = dijkstra(graph, directed=False, indices=sources, limit=limit)
        got = geodesic_distances(model, sources, limit).toarray()
        np.testing.assert_array_equal(got, np.where(np.isfinite(table), np.maximum(table, 1e-300), 0.0))
        some = geodesic_distances(model, sources, limit, targets=targets).toarray()
        np.testing.assert_array_equal(some[:, targets], got[:, targets])
        assert not np.delete(some, targets, axis=1).any()


def test_prediction_plus_response_is_the_engine_step_with_the_force():
    model = small_sheet()
    tight = SolverOptions(rtol=1e-13, max_iterations=5000)
    stepper = ResponseStepper(model, "bdf2", tight)
    integ = make_integrator("bdf2", model, tight)
    rng = np.random.default_rng(2)
    state = State.at_rest(model)
    for _ in range(6):
        forces = rng.normal(size=(model.n_nodes, 3)) * 50.0
        pred = stepper.predict(state, 1e-3)
        x = np.zeros_like(forces)
        stepper.respond(forces, x)
        combined = stepper.apply(pred, x)
        ref = state.copy()
        integ.step(model, state, ref, 1e-3, Control(forces))
        assert np.abs(combined.q - ref.q).max() <= 1e-10
        assert np.abs(combined.v - ref.v).max() <= 1e-7
        state = ref
    # q moves by a² A⁻¹ u: a = 2h/3 for BDF2 (c = 4/9), h at the first step.
    assert stepper.a == 2e-3 / 3
    # From zero, the response solve needs no first product and gives the same numbers.
    x0, x1 = np.zeros_like(forces), np.zeros_like(forces)
    stepper.predict(state, 1e-3)
    it0 = stepper.respond(forces, x0, rtol=1e-3, atol=0.0)
    it1 = stepper.respond(forces, x1, rtol=1e-3, atol=0.0, zero_start=True)
    np.testing.assert_array_equal(x0, x1)
    assert it0 == it1 > 0
    # In place, the step is the same to the bit and leaves the arrays it replaced alone.
    before = state.copy()
    q_old = state.q
    out = stepper.step(state, 1e-3, forces)
    inplace = stepper.step(before, 1e-3, forces, in_place=True)
    assert inplace is before and inplace.step == out.step and q_old is state.q
    for name in ("q", "v", "q_prev", "v_prev", "v_prev2"):
        np.testing.assert_array_equal(getattr(inplace, name), getattr(out, name))


def test_probed_response_predicts_the_displacement():
    model = small_sheet()
    stepper = ResponseStepper(model, "bdf2", SolverOptions(rtol=1e-12, max_iterations=5000))
    state = State.at_rest(model)
    state = stepper.predict(state, 1e-3)
    stepper.predict(state, 1e-3)
    nodes = np.array([12, 14])
    W = spread_matrix(model, nodes, radius=None)
    resp = CoupledResponse(model, nodes, W, radius=12.0)
    resp.probe(stepper, rtol=1e-12)
    f = np.array([[100.0, -50.0, 30.0], [0.0, 80.0, -20.0]])
    x = np.zeros((model.n_nodes, 3))
    stepper.respond(np.asarray(W @ f), x, rtol=1e-12, atol=0.0)
    np.testing.assert_allclose(resp.apply(np.arange(2), f), stepper.a * x[nodes], rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(resp.solve(np.arange(2), stepper.a * x[nodes]), f, rtol=1e-6, atol=1e-6)


def test_diagonal_probe_shares_colours_beyond_the_pair_reach():
    """Diagonal mode needs each node's own block only: sources farther apart than their pair
    reach share a probe (fewer colours than the coupled mode's), and the blocks are those of
    probing each node alone, to what the response beyond its reach leaves."""
    from heartsteer.control.spread import geodesic_distances

    model = small_sheet(n=13, anchors=())
    stepper = ResponseStepper(model, "bdf2", SolverOptions(rtol=1e-12, max_iterations=5000))
    state = stepper.predict(State.at_rest(model), 1e-3)
    stepper.predict(state, 1e-3)
    nodes = np.array([r * 13 + c for r in (1, 6, 11) for c in (1, 6, 11)])   # 25 mm apart
    reach = np.full(len(nodes), 10.0)                   # two spring lengths
    reach[4] = 14.0
    W = spread_matrix(model, nodes, radius=None)
    diagonal = CoupledResponse(model, nodes, W, radius=reach, mode="diagonal")
    coupled = CoupledResponse(model, nodes, W, radius=reach)
    assert diagonal.n_probes < coupled.n_probes
    d = geodesic_distances(model, nodes, 30.0).tocsc()[:, nodes].toarray()
    d[d == 0.0] = np.inf                                    # beyond the limit
    same = (diagonal.colour[:, None] == diagonal.colour[None, :]) & ~np.eye(len(nodes), dtype=bool)
    assert np.all(d[same] > (reach[:, None] + reach[None, :])[same])
    alone = CoupledResponse(model, nodes, W, radius=reach, mode="diagonal")
    alone.colour = np.arange(len(nodes))
    for resp in (diagonal, alone):
        resp.probe(stepper, rtol=1e-12)
    change = np.abs(diagonal.blocks - alone.blocks).max() / np.abs(alone.blocks).max()
    print(f"colours {diagonal.n_probes // 3} against {coupled.n_probes // 3}; largest block change {change:.1e}")
    assert change <= 5e-3


def test_diagonal_response_by_the_neumann_series_matches_the_solves():
    """``series_tol``: diagonal mode sums each node's own block from the Neumann series of
    the step's block-Jacobi splitting instead of solving. Each block is within the series'
    own remainder estimate of the solved one (to 1e-12), patches of several nodes and a
    node next to the fixed one included, with no geodesic colouring and no CG iteration;
    asked for more than the series gives, it solves."""
    from heartsteer.control import _response

    model = small_sheet(n=9)
    stepper = ResponseStepper(model, "bdf2", SolverOptions(rtol=1e-12, max_iterations=5000))
    state = stepper.predict(State.at_rest(model), 1e-3)
    stepper.predict(state, 1e-3)
    nodes = np.array([1, 20, 40, 58, 76])                 # 1 is next to the fixed node 0
    W = spread_matrix(model, nodes, radius=7.5)           # patches of several nodes
    assert np.all(np.asarray(W[nodes, np.arange(5)]).ravel() < 1.0)
    solved = CoupledResponse(model, nodes, W, radius=15.0, mode="diagonal")
    solved.probe(stepper, rtol=1e-12)
    assert solved.probed_by == "cg"
    iterations = stepper.response_iterations
    series = CoupledResponse(model, nodes, W, radius=15.0, mode="diagonal", series_tol=1e-2)
    assert series.colour is None                          # nothing measured yet, nothing coloured
    series.probe(stepper)
    assert series.probed_by == "series" and series.colour is None
    assert stepper.response_iterations == iterations      # no solve
    error = np.linalg.norm(series.blocks - solved.blocks, axis=(1, 2)) / np.linalg.norm(solved.blocks, axis=(1, 2))
    print(f"series: remainder {series.series_remainder:.1e}, error {error.max():.1e}")
    assert series.series_remainder <= 1e-2
    assert np.all(error <= series.series_remainder)
    assert error.max() > 1e-9                             # a sum, not the solve
    np.testing.assert_allclose(np.einsum("pij,pjk->pik", series.blocks, series.diag_inverse),
                               np.broadcast_to(np.eye(3), (5, 3, 3)), atol=1e-9)
    # the correction is what the tracked blocks start from, as after a solve: on the same
    # matrix tracking gives the series' blocks back
    summed = series.blocks.copy()
    series.track(stepper, stepper.a)
    np.testing.assert_allclose(series.blocks, summed, rtol=1e-9, atol=1e-18)
    # more than the highest power gives: the solves, coloured then
    strict = CoupledResponse(model, nodes, W, radius=15.0, mode="diagonal", series_tol=1e-12)
    strict.probe(stepper, rtol=1e-12)
    assert strict.probed_by == "cg" and strict.colour is not None
    np.testing.assert_allclose(strict.blocks, solved.blocks, rtol=1e-12)
    assert _response.SERIES_HALF_ORDERS[-1] >= 3


def test_neumann_own_blocks_sum_the_series_exactly():
    """The kernel's k-th partial sums are those of ``Σ_k (D⁻¹N)^k D⁻¹`` formed densely."""
    from heartsteer.control import _blocks

    model = small_sheet(n=5)
    stepper = ResponseStepper(model, "bdf2", SolverOptions(rtol=1e-12, max_iterations=5000))
    stepper.predict(State.at_rest(model), 1e-3)
    ws, n, free = stepper.system, model.n_nodes, ~model.fixed
    A = np.zeros((3 * n, 3 * n))
    for i in range(n):
        b = ws.block[i]
        A[3 * i:3 * i + 3, 3 * i:3 * i + 3] = [[b[0], b[1], b[2]], [b[1], b[3], b[4]], [b[2], b[4], b[5]]]
    for s, (i, j) in enumerate(model.spring_index):
        be, al, nv = ws.springs[s, 0], ws.springs[s, 1], ws.springs[s, 2:5]
        S = be * np.eye(3) + al * np.outer(nv, nv)
        A[3 * i:3 * i + 3, 3 * j:3 * j + 3] -= S
        A[3 * j:3 * j + 3, 3 * i:3 * i + 3] -= S
    keep = np.repeat(free, 3)
    A = A[keep][:, keep]
    D = np.zeros_like(A)
    for k in range(0, len(A), 3):
        D[k:k + 3, k:k + 3] = A[k:k + 3, k:k + 3]
    Dinv = np.linalg.inv(D)
    B = Dinv @ (D - A)
    nodes = np.array([6, 12, 13])
    W = spread_matrix(model, nodes, radius=5.5).tocsc()
    Wf = np.kron(W.toarray(), np.eye(3))[keep]
    pos = np.cumsum(free) - 1                                  # row of each free node in A
    a = stepper.a
    ptr, spring, other = _blocks.node_springs(model.spring_index, n)
    for m in (1, 2, 3):
        out, tail = np.zeros((3, 3, 3)), np.zeros(3)
        _blocks.neumann_own_blocks(ptr, spring, other, ws.springs, ws.dinv, free, W.indptr.astype(np.int64),
                                   W.indices.astype(np.int64), W.data, nodes, m, a, out, tail)
        total = sum(np.linalg.matrix_power(B, k) for k in range(2 * m + 1)) @ Dinv @ Wf
        for p, c in enumerate(nodes):
            r = 3 * pos[c]
            np.testing.assert_allclose(out[p], a * a * total[r:r + 3, 3 * p:3 * p + 3], rtol=1e-10, atol=1e-20)
        assert np.all(tail > 0) and np.all(tail < 1)


def test_diagonal_response_is_probed_once_then_tracks_the_nodes_own_block():
    """``response: diagonal``: at its probe the blocks are the probed ones; later it follows the
    step's matrix without a solve. Over the next half beat of the sheet (its springs' rest
    lengths and stiffness change) the tracked blocks stay closer to a fresh probe than the
    probed ones would (over longer spans the patch's rotation wears the correction out)."""
    model = small_sheet()
    opts = SolverOptions(rtol=1e-12, max_iterations=5000)
    stepper = ResponseStepper(model, "bdf2", opts)
    nodes = np.array([6, 18])
    W = spread_matrix(model, nodes, radius=7.5)          # patches of several nodes: W_cc < 1
    assert np.all(np.asarray(W[nodes, [0, 1]]).ravel() < 0.6)
    state = State.at_rest(model)
    state = stepper.predict(state, 1e-3)
    stepper.predict(state, 1e-3)
    diag = CoupledResponse(model, nodes, W, radius=15.0, mode="diagonal")
    assert diag.needs_probe and diag.uncoupled
    diag.probe(stepper, rtol=1e-12)
    assert not diag.needs_probe
    full = CoupledResponse(model, nodes, W, radius=15.0)
    full.probe(stepper, rtol=1e-12)
    np.testing.assert_allclose(diag.blocks, full.blocks, rtol=1e-9, atol=1e-18)
    probed = diag.blocks.copy()
    diag.track(stepper, stepper.a)                       # same matrix: the same blocks
    np.testing.assert_allclose(diag.blocks, full.blocks, rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(np.einsum("pij,pjk->pik", diag.blocks, diag.diag_inverse),
                               np.broadcast_to(np.eye(3), (2, 3, 3)), atol=1e-9)
    for rnd in range(2):
        for _ in range(10 if rnd == 0 else 15):
            state = stepper.step(state, 1e-3)
        iterations = stepper.response_iterations
        diag.track(stepper, stepper.a)
        assert stepper.response_iterations == iterations    # no solve
        full.probe(stepper, rtol=1e-12)
        scale = np.abs(full.blocks).max()
        tracked = np.abs(diag.blocks - full.blocks).max() / scale
        stale = np.abs(probed - full.blocks).max() / scale
        assert tracked < 0.7 * stale and tracked < 0.06, (tracked, stale)
