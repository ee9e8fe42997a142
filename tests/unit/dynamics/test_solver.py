"""The implicit step's linear solvers and set-up kernels against dense linear algebra."""

from dataclasses import replace

import numpy as np
import pytest

from heartsteer.dynamics import Control, SolverOptions, State, _sgs, build_model, simulate
from heartsteer.dynamics import _kernels as K
from heartsteer.dynamics.integrators import make_integrator
from heartsteer.errors import InputError
from heartsteer.mesh import thin_shell
from heartsteer.mesh._mesh import Mesh, SpringKind

from ._models import diagonal_blocks, tetra_cluster

#: The kernels' arguments for no volume term.
_NO_VOLUME = (np.zeros((0, 4), np.int64), np.zeros((0, 4, 3)))


def _spring_system(seed=1, n=14, pairs=45, fixed=(3,)):
    """A random SPD system of the engine's form: masses plus spring blocks S_s."""
    rng = np.random.default_rng(seed)
    index = np.array(sorted({tuple(sorted(rng.choice(n, 2, replace=False))) for _ in range(pairs)}),
                     np.int64)
    s = len(index)
    springs = np.zeros((s, 5))
    springs[:, 0] = rng.uniform(0.0, 0.5, s)     # beta
    springs[:, 1] = rng.uniform(0.1, 3.0, s)     # alpha
    normal = rng.normal(size=(s, 3))
    springs[:, 2:] = normal / np.linalg.norm(normal, axis=1)[:, None]
    diag = rng.uniform(0.2, 2.0, n)
    free = np.ones(n, bool)
    free[list(fixed)] = False
    A = np.diag(np.repeat(diag, 3))
    for k, (i, j) in enumerate(index):
        S = springs[k, 0] * np.eye(3) + springs[k, 1] * np.outer(springs[k, 2:], springs[k, 2:])
        A[3 * i:3 * i + 3, 3 * i:3 * i + 3] += S
        A[3 * j:3 * j + 3, 3 * j:3 * j + 3] += S
        A[3 * i:3 * i + 3, 3 * j:3 * j + 3] -= S
        A[3 * j:3 * j + 3, 3 * i:3 * i + 3] -= S
    block = diagonal_blocks(A, n)
    dinv = np.zeros((n, 3, 3))
    K.invert_blocks(block, free, dinv)
    dof = np.repeat(free, 3)
    sys = dict(n=n, index=index, springs=springs, diag=diag, free=free, block=block, dinv=dinv,
               ptr=_sgs.upper_rows(index, n), cols=index[:, 1].astype(np.int32),
               A=A[np.ix_(dof, dof)])
    return sys, rng


def _dense_sgs(A):
    """(D + L) D⁻¹ (D + U) with D the 3×3 diagonal blocks of A."""
    m = A.shape[0] // 3
    D = np.zeros_like(A)
    L = np.zeros_like(A)
    for a in range(m):
        for b in range(a + 1):
            blk = A[3 * a:3 * a + 3, 3 * b:3 * b + 3]
            (D if a == b else L)[3 * a:3 * a + 3, 3 * b:3 * b + 3] = blk
    return (D + L) @ np.linalg.inv(D) @ (D + L.T)


def test_gauss_seidel_preconditioner_matches_dense():
    sys, rng = _spring_system()
    n, free = sys["n"], sys["free"]
    r = rng.normal(size=(n, 3))
    r[~free] = 0.0
    out = np.zeros((n, 3))
    _sgs.sgs_apply(sys["ptr"], sys["cols"], sys["springs"], sys["block"], sys["dinv"], r, out,
                   np.zeros((6, n, 3)))
    expected = np.linalg.solve(_dense_sgs(sys["A"]), r[free].ravel())
    # Two triangular solves of a well-conditioned system: round-off only.
    np.testing.assert_allclose(out[free].ravel(), expected, rtol=0, atol=1e-13 * np.abs(expected).max())
    assert np.all(out[~free] == 0.0)


@pytest.mark.parametrize("solver", ["sgs", "jacobi", "jacobi_packed"])
def test_cg_converges_to_the_dense_solution(solver):
    sys, rng = _spring_system(seed=4)
    n, free = sys["n"], sys["free"]
    b = rng.normal(size=(n, 3))
    b[~free] = 0.0
    x = rng.normal(size=(n, 3))           # a warm start, fixed rows included (ignored)
    x_fixed = x[~free].copy()
    if solver == "sgs":
        it, res = _sgs.pcg_sgs(sys["ptr"], sys["cols"], sys["springs"], sys["diag"],
                               sys["block"], sys["dinv"], free, b, x, 1e-12, 0.0, 0.0, 200,
                               np.zeros((10, n, 3)), *_NO_VOLUME)
    elif solver == "jacobi_packed":
        it, res = _sgs.pcg_jacobi(sys["ptr"], sys["cols"], sys["springs"], sys["diag"], free,
                                  sys["dinv"], b, x, 1e-12, 0.0, 0.0, 200, np.zeros((4, n, 3)),
                                  np.zeros((0, 3)), *_NO_VOLUME)
    else:
        sp = sys["springs"]
        it, res = K.pcg(sys["diag"], sys["index"], sp[:, 1].copy(), sp[:, 0].copy(),
                        sp[:, 2:].copy(), free, sys["dinv"], b, x, 1e-12, 0.0, 0.0, 200,
                        np.zeros((4, n, 3)), *_NO_VOLUME)
    A, bf = sys["A"], b[free].ravel()
    exact = np.linalg.solve(A, bf)
    true_res = np.linalg.norm(bf - A @ x[free].ravel()) / np.linalg.norm(bf)
    assert 0 < it < 200 and res <= 1e-12
    assert true_res <= 1e-12                         # the reported stop is the true residual
    cond = np.linalg.cond(A)
    assert np.abs(x[free].ravel() - exact).max() <= 10 * cond * 1e-12 * np.abs(exact).max()
    np.testing.assert_array_equal(x[~free], x_fixed)


def test_row_product_matches_dense():
    sys, rng = _spring_system(seed=7)
    n, free = sys["n"], sys["free"]
    x = rng.normal(size=(n, 3))
    x[~free] = 0.0
    y = np.zeros((n, 3))
    xy = _sgs.matvec_rows(x, sys["diag"], sys["ptr"], sys["cols"], sys["springs"], free, y, *_NO_VOLUME)
    expected = sys["A"] @ x[free].ravel()
    np.testing.assert_allclose(y[free].ravel(), expected, rtol=0, atol=1e-13 * np.abs(expected).max())
    assert np.all(y[~free] == 0.0)
    assert xy == pytest.approx(float(x[free].ravel() @ expected), rel=1e-13)


def test_gauss_seidel_needs_fewer_iterations_than_jacobi():
    sys, rng = _spring_system(seed=5, n=40, pairs=200, fixed=())
    n, free, sp = sys["n"], sys["free"], sys["springs"]
    b = rng.normal(size=(n, 3))
    x1, x2 = np.zeros((n, 3)), np.zeros((n, 3))
    it_sgs, _ = _sgs.pcg_sgs(sys["ptr"], sys["cols"], sp, sys["diag"], sys["block"],
                             sys["dinv"], free, b, x1, 1e-10, 0.0, 0.0, 500, np.zeros((10, n, 3)), *_NO_VOLUME)
    it_jac, _ = K.pcg(sys["diag"], sys["index"], sp[:, 1].copy(), sp[:, 0].copy(), sp[:, 2:].copy(),
                      free, sys["dinv"], b, x2, 1e-10, 0.0, 0.0, 500, np.zeros((4, n, 3)), *_NO_VOLUME)
    assert it_sgs < it_jac, (it_sgs, it_jac)
    np.testing.assert_allclose(x1, x2, rtol=0, atol=1e-8 * np.abs(x2).max())


def test_position_stop_bounds_the_preconditioned_residual():
    sys, rng = _spring_system(seed=6)
    n, free = sys["n"], sys["free"]
    b = rng.normal(size=(n, 3))
    b[~free] = 0.0
    x = np.zeros((n, 3))
    ztol = 1e-4
    it, _ = _sgs.pcg_sgs(sys["ptr"], sys["cols"], sys["springs"], sys["diag"], sys["block"],
                         sys["dinv"], free, b, x, 1e-14, 0.0, ztol, 200, np.zeros((10, n, 3)), *_NO_VOLUME)
    r = np.zeros((n, 3))
    r[free] = (b[free].ravel() - sys["A"] @ x[free].ravel()).reshape(-1, 3)
    z = np.zeros((n, 3))
    _sgs.sgs_apply(sys["ptr"], sys["cols"], sys["springs"], sys["block"], sys["dinv"], r, z,
                   np.zeros((6, n, 3)))
    zmax = np.linalg.norm(z, axis=1).max()
    # It stopped on the position test (the residual test asks for 1e-14), and the
    # quantity it tested, max |M⁻¹ r|, is below the tolerance (up to round-off).
    assert zmax <= ztol * (1 + 1e-6)
    assert it < 200


def test_upper_rows_rejects_unsorted_springs():
    assert len(_sgs.upper_rows(np.array([[0, 1], [0, 2], [1, 2]]), 3)) == 4
    assert len(_sgs.upper_rows(np.array([[0, 2], [0, 1], [1, 2]]), 3)) == 4   # sorted by i only
    assert len(_sgs.upper_rows(np.array([[1, 2], [0, 1]]), 3)) == 0           # not by i
    assert len(_sgs.upper_rows(np.array([[1, 0]]), 3)) == 0                   # i > j


def test_build_model_orders_each_spring():
    pts = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0]], float)
    mesh = Mesh(points=pts, cells=np.zeros((0, 3), np.int64),
                springs=np.array([[2, 0], [1, 0], [2, 1]]), spring_kind=np.zeros(3, np.int8))
    model = build_model(mesh, density=1.0, mass=[1.0, 1.0, 1.0], stiffness={0: 10.0})
    np.testing.assert_array_equal(model.spring_index, [[0, 1], [0, 2], [1, 2]])
    integ = make_integrator("bdf2", model, SolverOptions(preconditioner="sgs"))
    assert integ.preconditioner == "sgs"
    # A hand-made model with an unsorted spring list falls back to block Jacobi.
    flipped = model.with_(spring_index=model.spring_index[:, ::-1].copy())
    assert make_integrator("bdf2", flipped, SolverOptions(preconditioner="sgs")).preconditioner == "jacobi"


def test_bad_solver_options():
    with pytest.raises(InputError, match="preconditioner"):
        SolverOptions(preconditioner="ilu")
    with pytest.raises(InputError, match="extrapolation_order"):
        SolverOptions(extrapolation_order=4)


def test_extrapolated_warm_start_is_exact_for_a_polynomial():
    """Δv a cubic in the step index: the degree-3 warm start is exact, lower degrees are not."""
    rng = np.random.default_rng(2)
    n = 6
    coef = rng.normal(size=(4, n, 3))

    def dv(k):
        return coef[0] + coef[1] * k + coef[2] * k**2 + coef[3] * k**3

    v = [np.zeros((n, 3))]
    for k in range(5):
        v.append(v[-1] + dv(k))            # v[k + 1] - v[k] = dv(k)
    # The state after five steps: v_n = v[5], v_prev = v[4], ..., v_prev4 = v[1]; next Δv = dv(5).
    q = rng.normal(size=(n, 3))
    out = {name: np.zeros((n, 3)) for name in ("w", "p", "dv", "rhs")}
    errors = []
    for order in range(4):
        packed = np.zeros((n, 15))
        free = np.arange(n) != 0
        K.predict(q, q, v[5], v[4], v[3], v[2], v[1], np.ones(n), 0.01, 1 / 3, True, order,
                  free, out["w"], out["p"], out["dv"], out["rhs"], packed)
        errors.append(np.abs(out["dv"] - dv(5)).max())
        # The packed rows the spring pass reads: q, v, w, p and the warm start (fixed rows 0).
        np.testing.assert_array_equal(packed[:, :12], np.hstack([q, v[5], out["w"], out["p"]]))
        np.testing.assert_array_equal(packed[free, 12:], out["dv"][free])
        assert np.all(packed[~free, 12:] == 0.0)
    assert errors[3] <= 1e-11 * np.abs(dv(5)).max()
    assert min(errors[:3]) > 1e-3 * np.abs(dv(5)).max()


def _shell():
    stiffness = {SpringKind.STRUCTURAL: 2e4, SpringKind.SHEAR: 5e3, SpringKind.BENDING: 1e3}
    return build_model(thin_shell(), density=1e-3, stiffness=stiffness, damping_ratio=0.05,
                       gravity=(0.0, 0.0, -9810.0))


@pytest.mark.parametrize("dt", [1e-3, 1e-2])
def test_preconditioners_give_the_same_trajectory(dt):
    model = _shell()
    rng = np.random.default_rng(3)
    state = State.at_rest(model, v=rng.normal(scale=20.0, size=model.rest_points.shape))
    runs = {}
    for pre in ("jacobi", "sgs", "auto"):
        traj = simulate(model, dt=dt, duration=0.1, state=state,
                        solver=SolverOptions(rtol=1e-10, preconditioner=pre))
        runs[pre] = traj
    scale = np.abs(runs["jacobi"].positions - model.rest_points).max()
    for pre in ("sgs", "auto"):
        # Both solve every step to |r| <= 1e-10 |b|: trajectories agree far below the motion.
        assert np.abs(runs[pre].positions - runs["jacobi"].positions).max() <= 1e-6 * scale
    assert runs["sgs"].cg_iterations.sum() < runs["jacobi"].cg_iterations.sum()


@pytest.mark.parametrize("preconditioner", ["jacobi", "sgs"])
def test_warm_start_hint_changes_only_the_cg_start(preconditioner):
    """A step given its nodes' Δv (Control.warm_nodes/warm_dv) lands where the step without
    the hint does, to the solver tolerance, whatever the hint; the exact Δv as hint leaves
    CG nothing to do there, and the hinted nodes do not choose the next warm start's degree."""
    model = _shell()
    rng = np.random.default_rng(4)
    h = 1e-3
    opts = SolverOptions(rtol=1e-10, preconditioner=preconditioner)
    base = make_integrator("bdf2", model, opts)
    state = State.at_rest(model, v=rng.normal(scale=20.0, size=model.rest_points.shape))
    for _ in range(5):
        base.step(model, state, state, h)
    nodes = np.flatnonzero(~model.fixed)[::7]
    forces = np.zeros((model.n_nodes, 3))
    forces[nodes] = rng.normal(scale=50.0, size=(len(nodes), 3))
    ref = state.copy()
    integ = make_integrator("bdf2", model, opts)
    integ.extrapolation_order = base.extrapolation_order
    integ.step(model, state, ref, h, Control(forces))
    exact_dv = ref.v - state.v
    scale = np.abs(ref.q - state.q).max()
    for hint in (exact_dv[nodes], exact_dv[nodes] + rng.normal(scale=1.0, size=(len(nodes), 3))):
        hinted = make_integrator("bdf2", model, opts)
        hinted.extrapolation_order = base.extrapolation_order
        out = state.copy()
        hinted.step(model, state, out, h, Control(forces, nodes, hint))
        assert np.abs(out.q - ref.q).max() <= 1e-7 * scale
        assert np.abs(out.v - ref.v).max() <= 1e-7 * np.abs(exact_dv).max()
    every = np.flatnonzero(~model.fixed)
    hinted = make_integrator("bdf2", model, opts)
    hinted.extrapolation_order = base.extrapolation_order
    hinted.step(model, state, state.copy(), h, Control(forces, every, exact_dv[every]))
    assert hinted.last_iterations <= 1 < integ.last_iterations
    # The hinted nodes' error of the extrapolation does not pick the degree.
    out = np.zeros(4)
    skip = np.zeros(model.n_nodes, bool)
    skip[nodes] = True
    v = [rng.normal(size=(model.n_nodes, 3)) for _ in range(5)]
    dv = v[0] - v[1]
    K.extrapolation_errors(v[0], v[1], v[2], v[3], v[4], dv, 3, True, out, skip)
    d1 = (v[0] - v[1])[~skip]
    np.testing.assert_allclose(out[0], np.sqrt(np.max(np.sum((d1 - dv[~skip]) ** 2, axis=1))))


def test_steps_are_bit_reproducible():
    model = tetra_cluster(gravity=(0.0, -9810.0, 0.0))
    a = simulate(model, dt=5e-3, duration=0.2, solver=SolverOptions(preconditioner="sgs"))
    b = simulate(model, dt=5e-3, duration=0.2, solver=SolverOptions(preconditioner="sgs"))
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.cg_iterations, b.cg_iterations)


def test_node_terms_match_the_numpy_composer():
    from heartsteer.config import load_config
    from heartsteer.dynamics import Control
    from heartsteer.scenes import build_scene

    model = build_scene(load_config(scene="heart", overrides={"mesh": {"resolution": 0.15}})).model
    assert len(model.anchor_nodes) and model.drag
    integ = make_integrator("bdf2", model)
    rng = np.random.default_rng(0)
    n = model.n_nodes
    q = model.rest_points + rng.normal(scale=0.5, size=(n, 3))
    v, w = rng.normal(scale=10.0, size=(n, 3)), rng.normal(scale=0.1, size=(n, 3))
    u = rng.normal(size=(n, 3))
    a, b = 2e-3 / 3, 4e-6 / 9
    forces, diag, block = np.zeros((n, 3)), np.zeros(n), np.full((n, 6), np.nan)
    K.node_terms(q, v, w, model.mass, model.gravity, model.drag, model.anchor_nodes,
                 model.anchor_points, model.anchor_stiffness, model.anchor_damping, u, a, b,
                 forces, diag, block)
    expected = np.zeros((n, 3))
    integ.node_forces(q, v, Control(u), expected)
    expected[model.anchor_nodes] -= model.anchor_stiffness * w[model.anchor_nodes]
    d = model.mass * (1.0 + a * model.drag)
    d[model.anchor_nodes] += a * model.anchor_damping + b * model.anchor_stiffness
    np.testing.assert_array_equal(forces, expected)
    np.testing.assert_array_equal(diag, d)
    np.testing.assert_array_equal(block[:, [0, 3, 5]], np.repeat(d[:, None], 3, axis=1))
    assert np.all(block[:, [1, 2, 4]] == 0.0)


def test_auto_switches_to_gauss_seidel_at_large_steps():
    from heartsteer.config import load_config
    from heartsteer.scenes import build_scene

    scene = build_scene(load_config(scene="heart", overrides={"mesh": {"resolution": 0.3}}))
    model = scene.model
    used = {}
    for dt in (1e-3, 1e-2):
        # Inversion checks off: the generator's coarse meshes can invert a tetrahedron in
        # systole (see bench/step.py); only the solver's choices matter here, on the
        # residual test alone (the position test ends most solves after one iteration).
        solver = replace(scene.solver, preconditioner="auto", check_inversion_every=0,
                         position_tol=0.0)
        integ = make_integrator("bdf2", model, solver)
        state = State.at_rest(model)
        seen = []
        for _ in range(60):
            integ.step(model, state, state, dt)
            seen.append((integ.last_preconditioner, integ.last_iterations))
        used[dt] = seen
    # From rest, the first step is hard (block Jacobi, ~18 iterations); Gauss–Seidel then
    # carries the start-up transient until its solves are cheap, and block Jacobi the rest.
    assert used[1e-3][0][0] == "jacobi" and used[1e-3][1][0] == "sgs"
    assert {p for p, _ in used[1e-3][40:]} == {"jacobi"}
    assert max(it for _, it in used[1e-3][40:]) < 8
    # At 10 ms every solve after the first needs more than 2 Gauss–Seidel iterations.
    assert {p for p, _ in used[1e-2][1:]} == {"sgs"}


def _linearize_reference(q, v, w, p, index, rest, k, kd, a, b):
    """The formula of :func:`heartsteer.dynamics._kernels.linearize`, spring by spring in numpy."""
    i, j = index[:, 0], index[:, 1]
    d = q[i] - q[j]
    length = np.linalg.norm(d, axis=1)
    n = d / length[:, None]
    u = v[i] - v[j]
    dvn = np.einsum("sk,sk->s", u, n)
    mag = k * (length - rest) + kd * dvn
    c_true = 1.0 - rest / length
    c = np.maximum(c_true, 0.0)
    e = w[i] - w[j]
    en = (1.0 - c) * np.einsum("sk,sk->s", e, n)
    pd = p[i] - p[j]
    qv = pd - np.einsum("sk,sk->s", pd, n)[:, None] * n
    kd_l = kd / length
    gq = np.einsum("sk,sk->s", u, qv)
    cq = k * (c_true - c) + kd_l * dvn
    t = (mag[:, None] * n + k[:, None] * (c[:, None] * e + en[:, None] * n) + cq[:, None] * qv
         + (kd_l * gq)[:, None] * n)
    g = np.zeros_like(q)
    np.add.at(g, i, -t)
    np.add.at(g, j, t)
    alpha = a * kd + b * k * (1.0 - c)
    beta = b * k * c
    S = beta[:, None, None] * np.eye(3) + alpha[:, None, None] * n[:, :, None] * n[:, None, :]
    blocks = np.zeros((len(q), 3, 3))
    np.add.at(blocks, i, S)
    np.add.at(blocks, j, S)
    return g, alpha, beta, n, blocks[:, [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]]


def test_blocked_linearize_matches_the_formula():
    rng = np.random.default_rng(8)
    n_nodes, n_springs = 60, 301          # more than two blocks, the last one partial
    index = np.array(sorted({tuple(sorted(rng.choice(n_nodes, 2, replace=False)))
                             for _ in range(400)})[:n_springs], np.int64)
    q = rng.normal(scale=10.0, size=(n_nodes, 3))
    v, w, p = (rng.normal(scale=s, size=(n_nodes, 3)) for s in (5.0, 0.1, 0.1))
    rest0 = np.linalg.norm(q[index[:, 0]] - q[index[:, 1]], axis=1) * rng.uniform(0.8, 1.2, len(index))
    strain = rng.uniform(-0.2, 0.2, len(index))
    act = 0.7
    k, kd = rng.uniform(10.0, 100.0, len(index)), rng.uniform(0.0, 2.0, len(index))
    a, b = 2e-3 / 3, 4e-6 / 9
    g, block = np.zeros((n_nodes, 3)), np.zeros((n_nodes, 6))
    springs = np.zeros((len(index), 5))
    x0 = rng.normal(size=(n_nodes, 3))
    ax = np.zeros((n_nodes, 3))
    K.linearize(np.hstack([q, v, w, p, x0]), index, rest0, strain, act, k, kd, a, b, g, springs,
                block, ax)
    rest = rest0 * (1.0 + act * strain)
    assert np.any(rest > np.linalg.norm(q[index[:, 0]] - q[index[:, 1]], axis=1))  # some compressed
    g_ref, alpha, beta, normal, block_ref = _linearize_reference(q, v, w, p, index, rest, k, kd, a, b)
    # The springs' part of A x0: S_s (x0_i - x0_j) at i, its negative at j.
    i, j = index[:, 0], index[:, 1]
    e = x0[i] - x0[j]
    t = beta[:, None] * e + (alpha * np.einsum("sk,sk->s", e, normal))[:, None] * normal
    ax_ref = np.zeros_like(x0)
    np.add.at(ax_ref, i, t)
    np.add.at(ax_ref, j, -t)
    for got, want in ((g, g_ref), (springs[:, 1], alpha), (springs[:, 0], beta),
                      (springs[:, 2:], normal), (block, block_ref), (ax, ax_ref)):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.abs(want).max())


def test_extrapolation_errors_rank_the_degrees():
    """On a cubic Δv sequence degree 3 is exact; on a sequence with noise, low degrees win."""
    rng = np.random.default_rng(9)
    n = 8
    coef = rng.normal(size=(4, n, 3))
    dv = [coef[0] + coef[1] * k + coef[2] * k**2 + coef[3] * k**3 for k in range(6)]
    v = [np.zeros((n, 3))]
    for k in range(5):
        v.append(v[-1] + dv[k])
    out = np.zeros(4)
    for use_max in (True, False):
        K.extrapolation_errors(v[5], v[4], v[3], v[2], v[1], dv[5], 3, use_max, out, np.zeros(0, bool))
        assert out[3] <= 1e-10 * np.abs(dv[5]).max() and np.all(out[:3] > 1e-3)
    # A constant Δv plus noise: the degree-0 prediction is the best.
    noisy = [np.ones((n, 3)) + 0.01 * rng.normal(size=(n, 3)) for _ in range(6)]
    v = [np.zeros((n, 3))]
    for k in range(5):
        v.append(v[-1] + noisy[k])
    K.extrapolation_errors(v[5], v[4], v[3], v[2], v[1], noisy[5], 3, False, out, np.zeros(0, bool))
    assert np.argmin(out) == 0 and out[3] > 5 * out[0]
    # Degrees above max_order are left at zero.
    K.extrapolation_errors(v[5], v[4], v[3], v[2], v[1], noisy[5], 1, False, out, np.zeros(0, bool))
    assert out[2] == 0.0 and out[3] == 0.0 and out[1] > 0.0
