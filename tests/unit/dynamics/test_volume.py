"""The volume floor: its force, its linearization in the implicit step, its solves and its effect."""

import numpy as np
import pytest

from heartsteer.dynamics import Control, SolverOptions, State, _sgs, build_model, energy, simulate
from heartsteer.dynamics import _kernels as K
from heartsteer.dynamics import _volume as V
from heartsteer.dynamics.integrators import make_integrator
from heartsteer.errors import InputError
from heartsteer.mesh._mesh import Mesh

from ._models import diagonal_blocks, hard_beat, tetra_cluster

KAPPA = 400.0
FLOOR = 0.8


def _volume_energy(model, q):
    return V.volume_energy(q, model.volume_cells, model.volume_floor, model.volume_stiffness)


def _deformed(model, seed=2, scale=1.5):
    """The cluster squeezed to 0.6 of its size and shaken: both tetrahedra below the floor."""
    rng = np.random.default_rng(seed)
    centre = model.rest_points.mean(0)
    q = centre + 0.6 * (model.rest_points - centre) + rng.normal(scale=scale, size=model.rest_points.shape)
    _, vols = _gradients(model, q)
    assert np.all(vols / (model.volume_floor / FLOOR) < FLOOR)
    return q


def _gradients(model, q):
    """∂V/∂x of each volume tetrahedron, (m, 4, 3), by the kernel's own routine."""
    g = np.empty((len(model.volume_cells), 4, 3))
    vols = np.empty(len(model.volume_cells))
    for t in range(len(model.volume_cells)):
        vols[t] = V._gradient(q, model.volume_cells, t, g[t])
    return g, vols


def test_above_the_floor_nothing_below_it_the_documented_energy():
    model = tetra_cluster(bulk_modulus=KAPPA)
    _, rest = _gradients(model, model.rest_points)
    np.testing.assert_allclose(model.volume_floor, FLOOR * rest, rtol=1e-15)
    for s in (1.0, 1.3, 0.95):          # J = s³ = 1, 2.2, 0.86: all above the floor
        f = np.zeros((5, 3))
        V.volume_forces(model.rest_points * s, model.volume_cells, model.volume_floor, model.volume_stiffness, f)
        assert np.abs(f).max() == 0.0 and _volume_energy(model, model.rest_points * s) == 0.0
    # ½ κ |V⁰| (J - φ)² for a uniform squeeze by s (J = s³) of the whole cluster.
    s = 0.8
    expected = 0.5 * KAPPA * np.abs(rest).sum() * (s**3 - FLOOR) ** 2
    assert _volume_energy(model, model.rest_points * s) == pytest.approx(expected, rel=1e-12)


def test_volume_force_is_minus_the_energy_gradient():
    model = tetra_cluster(bulk_modulus=KAPPA)
    q = _deformed(model)
    f = np.zeros((5, 3))
    V.volume_forces(q, model.volume_cells, model.volume_floor, model.volume_stiffness, f)
    h = 1e-5
    fd = np.zeros_like(q)
    for i in range(5):
        for c in range(3):
            qp, qm = q.copy(), q.copy()
            qp[i, c] += h
            qm[i, c] -= h
            fd[i, c] = -(_volume_energy(model, qp) - _volume_energy(model, qm)) / (2 * h)
    np.testing.assert_allclose(f, fd, rtol=1e-7, atol=1e-7 * np.abs(fd).max())
    # Internal forces: no net force and no net torque.
    assert np.abs(f.sum(0)).max() <= 1e-10 * np.abs(f).max()
    assert np.abs(np.cross(q, f).sum(0)).max() <= 1e-9 * np.abs(f).max() * np.abs(q).max()


def test_step_terms_are_the_documented_linearization():
    """``volume_terms`` adds F + K̃ w + (∂F/∂q - K̃) p, the Gauss–Newton blocks b c g_a g_aᵀ,
    their product with x0, and tetg with tetg tetgᵀ = b c G Gᵀ."""
    model = tetra_cluster(bulk_modulus=KAPPA)
    rng = np.random.default_rng(5)
    q = _deformed(model)
    w, p, x0 = (rng.normal(size=(5, 3)) for _ in range(3))
    free = np.array([True, True, False, True, True])
    x0[~free] = 0.0
    packed = np.zeros((5, 15))
    packed[:, 0:3], packed[:, 6:9], packed[:, 9:12], packed[:, 12:15] = q, w, p, x0
    b = 0.3
    g_out, block, ax = np.zeros((5, 3)), np.zeros((5, 6)), np.zeros((5, 3))
    tetg, active = np.zeros((2, 4, 3)), np.zeros((2, 4), np.int64)
    cells, c, floor = model.volume_cells, model.volume_stiffness, model.volume_floor
    assert V.volume_terms(packed, cells, floor, c, b, free, g_out, block, ax, active, tetg) == 2
    np.testing.assert_array_equal(active, cells)

    G, vols = _gradients(model, q)
    F = np.zeros((5, 3))
    V.volume_forces(q, cells, floor, c, F)
    # Dense Gauss–Newton matrix -K̃ = Σ c G Gᵀ and the full Jacobian -∂F/∂q by differences.
    Kgn = np.zeros((15, 15))
    for t in range(2):
        idx = (3 * cells[t][:, None] + np.arange(3)).ravel()
        Kgn[np.ix_(idx, idx)] += c[t] * np.outer(G[t].ravel(), G[t].ravel())
    h = 1e-6
    J = np.zeros((15, 15))
    for k in range(15):
        qp, qm = q.copy().ravel(), q.copy().ravel()
        qp[k] += h
        qm[k] -= h
        fp, fm = np.zeros((5, 3)), np.zeros((5, 3))
        V.volume_forces(qp.reshape(5, 3), cells, floor, c, fp)
        V.volume_forces(qm.reshape(5, 3), cells, floor, c, fm)
        J[:, k] = (fp - fm).ravel() / (2 * h)
    expected = F.ravel() - Kgn @ w.ravel() + (J + Kgn) @ p.ravel()
    np.testing.assert_allclose(g_out.ravel(), expected, rtol=1e-6, atol=1e-6 * np.abs(expected).max())

    bK = b * Kgn
    dense_tetg = np.zeros((15, 15))
    for t in range(2):
        idx = (3 * cells[t][:, None] + np.arange(3)).ravel()
        dense_tetg[np.ix_(idx, idx)] += np.outer(tetg[t].ravel(), tetg[t].ravel())
    np.testing.assert_allclose(dense_tetg, bK, rtol=1e-12, atol=1e-12 * np.abs(bK).max())
    for i in range(5):
        blk = bK[3 * i:3 * i + 3, 3 * i:3 * i + 3]
        packed_blk = [blk[0, 0], blk[0, 1], blk[0, 2], blk[1, 1], blk[1, 2], blk[2, 2]]
        np.testing.assert_allclose(block[i], packed_blk if free[i] else 0.0, rtol=1e-12, atol=1e-12)
    own = np.array([bK[3 * i:3 * i + 3, 3 * i:3 * i + 3] for i in range(5)])
    ax_expected = (bK @ x0.ravel()).reshape(5, 3)
    np.testing.assert_allclose(ax[free], ax_expected[free], rtol=1e-12, atol=1e-12 * np.abs(ax_expected).max())
    assert np.all(ax[~free] == 0.0) and own.shape == (5, 3, 3)
    # Above the floor the pass adds nothing and zeroes the blocks.
    packed[:, 0:3] = model.rest_points
    g2, block2, ax2 = np.zeros((5, 3)), np.zeros((5, 6)), np.zeros((5, 3))
    assert V.volume_terms(packed, cells, floor, c, b, free, g2, block2, ax2, active, tetg) == 0
    assert not g2.any() and not block2.any() and not ax2.any()
    # One tetrahedron below: it alone is listed, first.
    packed[:, 0:3] = model.rest_points
    packed[4, 0:3] = model.rest_points[1:4].mean(0) + 0.1 * (model.rest_points[4] - model.rest_points[1:4].mean(0))
    assert V.volume_terms(packed, cells, floor, c, b, free, g2, block2, ax2, active, tetg) == 1
    np.testing.assert_array_equal(active[0], cells[1])


def _system_with_tets(seed=4):
    """A spring system of the engine's form plus the cluster's volume blocks, and its dense matrix."""
    model = tetra_cluster(bulk_modulus=KAPPA)
    rng = np.random.default_rng(seed)
    n = 5
    index = model.spring_index
    s = len(index)
    springs = np.zeros((s, 5))
    springs[:, 0] = rng.uniform(0.0, 0.5, s)
    springs[:, 1] = rng.uniform(0.1, 3.0, s)
    normal = rng.normal(size=(s, 3))
    springs[:, 2:] = normal / np.linalg.norm(normal, axis=1)[:, None]
    diag = rng.uniform(0.2, 2.0, n)
    free = np.array([True, True, True, False, True])
    G, _ = _gradients(model, _deformed(model))
    tetg = 0.2 * G * np.sqrt(model.volume_stiffness)[:, None, None]   # strong coupling
    A = np.diag(np.repeat(diag, 3))
    for k, (i, j) in enumerate(index):
        S = springs[k, 0] * np.eye(3) + springs[k, 1] * np.outer(springs[k, 2:], springs[k, 2:])
        for a, bb, sign in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
            A[3 * a:3 * a + 3, 3 * bb:3 * bb + 3] += sign * S
    for t, cell in enumerate(model.volume_cells):
        idx = (3 * cell[:, None] + np.arange(3)).ravel()
        A[np.ix_(idx, idx)] += np.outer(tetg[t].ravel(), tetg[t].ravel())
    block = diagonal_blocks(A, n)
    dinv = np.zeros((n, 3, 3))
    K.invert_blocks(block, free, dinv)
    dof = np.repeat(free, 3)
    return dict(n=n, index=index, springs=springs, diag=diag, free=free, block=block, dinv=dinv,
                ptr=_sgs.upper_rows(index, n), cols=index[:, 1].astype(np.int32), tets=model.volume_cells,
                tetg=tetg, A=A[np.ix_(dof, dof)], coupling=np.abs(tetg).max() ** 2 / springs[:, 1].max()), rng


def test_products_include_the_volume_blocks():
    sys, rng = _system_with_tets()
    n, free = sys["n"], sys["free"]
    assert sys["coupling"] > 1.0            # the volume blocks outweigh the springs
    x = rng.normal(size=(n, 3))
    x[~free] = 0.0
    expected = sys["A"] @ x[free].ravel()
    y = np.zeros((n, 3))
    xy = _sgs.matvec_rows(x, sys["diag"], sys["ptr"], sys["cols"], sys["springs"], free, y, sys["tets"],
                          sys["tetg"])
    np.testing.assert_allclose(y[free].ravel(), expected, rtol=0, atol=1e-12 * np.abs(expected).max())
    assert xy == pytest.approx(float(x[free].ravel() @ expected), rel=1e-12)
    sp = sys["springs"]
    y2 = np.zeros((n, 3))
    K.matvec(x, sys["diag"], sys["index"], sp[:, 1].copy(), sp[:, 0].copy(), sp[:, 2:].copy(), free, y2,
             sys["tets"], sys["tetg"])
    np.testing.assert_allclose(y2[free].ravel(), expected, rtol=0, atol=1e-12 * np.abs(expected).max())
    assert np.all(y[~free] == 0.0) and np.all(y2[~free] == 0.0)


@pytest.mark.parametrize("solver", ["sgs", "jacobi_packed", "jacobi"])
def test_cg_with_a_volume_term_converges_to_the_dense_solution(solver):
    sys, rng = _system_with_tets()
    n, free, sp = sys["n"], sys["free"], sys["springs"]
    b = rng.normal(size=(n, 3))
    b[~free] = 0.0
    x = rng.normal(size=(n, 3))
    tets, tetg = sys["tets"], sys["tetg"]
    if solver == "sgs":
        it, res = _sgs.pcg_sgs(sys["ptr"], sys["cols"], sp, sys["diag"], sys["block"], sys["dinv"], free, b, x,
                               1e-12, 0.0, 0.0, 200, np.zeros((10, n, 3)), tets, tetg)
    elif solver == "jacobi_packed":
        it, res = _sgs.pcg_jacobi(sys["ptr"], sys["cols"], sp, sys["diag"], free, sys["dinv"], b, x,
                                  1e-12, 0.0, 0.0, 200, np.zeros((4, n, 3)), np.zeros((0, 3)), tets, tetg)
    else:
        it, res = K.pcg(sys["diag"], sys["index"], sp[:, 1].copy(), sp[:, 0].copy(), sp[:, 2:].copy(), free,
                        sys["dinv"], b, x, 1e-12, 0.0, 0.0, 200, np.zeros((4, n, 3)), tets, tetg)
    A, bf = sys["A"], b[free].ravel()
    exact = np.linalg.solve(A, bf)
    assert 0 < it < 200 and res <= 1e-12
    assert np.linalg.norm(bf - A @ x[free].ravel()) <= 1e-12 * np.linalg.norm(bf)
    np.testing.assert_allclose(x[free].ravel(), exact, rtol=0, atol=1e-9 * np.abs(exact).max())


def _initial(model):
    """Squeezed to J ≈ 0.6 and shaken: the cluster springs back through the floor."""
    rng = np.random.default_rng(7)
    centre = model.rest_points.mean(0)
    q0 = centre + 0.85 * (model.rest_points - centre) + rng.normal(scale=0.8, size=model.rest_points.shape)
    v0 = rng.normal(scale=20.0, size=q0.shape)
    return State.at_rest(model, q=q0, v=v0)


def test_bdf2_stays_second_order_with_a_volume_term():
    model = tetra_cluster(bulk_modulus=KAPPA)
    duration = 0.2
    ref = simulate(model, dt=duration / 20480, duration=duration, state=_initial(model)).positions[-1]
    errors = []
    for n in (320, 640, 1280):
        traj = simulate(model, dt=duration / n, duration=duration, state=_initial(model))
        errors.append(np.max(np.linalg.norm(traj.positions[-1] - ref, axis=1)))
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all(np.abs(ratios - 4.0) <= 1.0), (errors, ratios)
    # The volume term moves the motion: without it the cluster ends elsewhere.
    plain = simulate(tetra_cluster(), dt=duration / 1280, duration=duration, state=_initial(model))
    assert np.max(np.linalg.norm(plain.positions[-1] - ref, axis=1)) > 100 * errors[-1]


@pytest.mark.parametrize("integrator", ["bdf2", "symplectic_euler"])
def test_energy_is_conserved_without_damping(integrator):
    """No damping, no drag: the springs' and the volume term's energy and the kinetic energy
    trade without loss to the scheme's accuracy (BDF2's numerical dissipation is O(h²))."""
    model = tetra_cluster(zeta=0.0, bulk_modulus=KAPPA)
    state = _initial(model)
    e0 = energy(model, state.q, state.v)["total"]
    traj = simulate(model, dt=1e-5, duration=0.05, integrator=integrator, state=state)
    e1 = energy(model, traj.positions[-1], traj.velocities[-1])["total"]
    assert abs(e1 - e0) <= 2e-3 * e0
    assert energy(model, state.q, state.v)["springs"] > energy(tetra_cluster(zeta=0.0), state.q, state.v)["springs"]


def _sliver(bulk_modulus):
    """A flat tetrahedron (a wide base, its apex 2 mm above it) on a base held fixed."""
    pts = np.array([[0, 0, 0], [12, 0, 0], [6, 10, 0], [6, 3.5, 2.0]], float)
    springs = np.array([[i, j] for i in range(4) for j in range(i + 1, 4)])
    fixed = np.array([True, True, True, False])
    mesh = Mesh(points=pts, cells=np.array([[0, 1, 2, 3]]), springs=springs,
                spring_kind=np.zeros(len(springs), np.int8), fixed=fixed, name="sliver")
    return build_model(mesh, density=1.0, mass=[1.0] * 4, stiffness={0: 1000.0}, damping_ratio=1.0,
                       drag=20.0, bulk_modulus=bulk_modulus)


def test_a_pressed_sliver_inverts_with_springs_alone_and_keeps_its_volume_with_the_term():
    """The springs resist the apex sinking into the base only to second order: their
    vertical push peaks near 130 µN (3 k (4 - h²) h / 2R², R ≈ 6 mm) and then gives way,
    the apex passing through to the mirrored rest shape. Below the floor (h < 1.6 mm) the
    volume term resists to first order, about 10 κ (1.6 - h) µN with κ in Pa: the apex
    stops 150 / 10κ = 0.0075 mm below the floor."""
    force = np.zeros((4, 3))
    force[3, 2] = -150.0                       # pressing the apex toward its base

    def ctl(k, state):
        return Control(forces=force)

    ratios = {}
    for kappa in (0.0, 2000.0):
        model = _sliver(kappa)
        traj = simulate(model, dt=1e-3, duration=1.0, control=ctl,
                        solver=SolverOptions(rtol=1e-10, check_inversion_every=0))
        ratios[kappa] = traj.positions[-1][3, 2] / 2.0    # the apex's height over its rest height
    assert ratios[0.0] < -0.5
    assert FLOOR - 0.01 < ratios[2000.0] < FLOOR


def test_bad_bulk_modulus_and_a_flat_tetrahedron_are_refused():
    with pytest.raises(InputError, match="bulk_modulus"):
        tetra_cluster(bulk_modulus=-1.0)
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    springs = np.array([[i, j] for i in range(4) for j in range(i + 1, 4)])
    mesh = Mesh(points=pts, cells=np.array([[0, 1, 2, 3]]), springs=springs,
                spring_kind=np.zeros(len(springs), np.int8), name="flat")
    with pytest.raises(InputError, match="zero volume"):
        build_model(mesh, density=1.0, mass=[1.0] * 4, stiffness={0: 1.0}, bulk_modulus=1.0)
    # A surface mesh has no tetrahedra: the term is silently absent.
    assert len(tetra_cluster().volume_cells) == 0


def test_preconditioners_give_the_same_trajectory_with_a_volume_term():
    model = tetra_cluster(bulk_modulus=KAPPA)
    runs = {pre: simulate(model, dt=5e-3, duration=0.2, state=_initial(model),
                          solver=SolverOptions(rtol=1e-12, preconditioner=pre))
            for pre in ("jacobi", "sgs")}
    scale = np.abs(runs["jacobi"].positions - model.rest_points).max()
    assert np.abs(runs["sgs"].positions - runs["jacobi"].positions).max() <= 1e-8 * scale
    integ = make_integrator("bdf2", model, SolverOptions(preconditioner="sgs"))
    assert integ.preconditioner == "sgs"


def _heart_beat(gain: float, bulk_ratio: float) -> tuple[float, float, object]:
    return hard_beat(gain, material={"bulk_ratio": bulk_ratio})


def test_the_floor_keeps_a_hard_beating_heart_from_squeezing_its_walls_and_leaves_the_beat():
    """A heart beating 1.4 times harder than the generic one squeezes some tetrahedra to
    0.48 of their volume; with the floor they stay above 0.75, and the LV ejects as much
    (72 %). At 1.5 times the plain heart inverts an element; the floored one beats."""
    from heartsteer.errors import DivergenceError

    plain, ef_plain, _ = _heart_beat(1.4, 0.0)
    floored, ef, scene = _heart_beat(1.4, 1.0)
    assert plain < 0.55 and floored > 0.72, (plain, floored)
    assert abs(ef - ef_plain) < 0.02, (ef, ef_plain)
    with pytest.raises(DivergenceError, match="inverted"):
        _heart_beat(1.5, 0.0)
    harder, ef_harder, _ = _heart_beat(1.5, 1.0)
    assert harder > 0.7 and ef_harder > ef
    m = scene.model
    assert len(m.volume_cells) == len(scene.mesh.cells)
    _, rest = _gradients(m, m.rest_points)
    np.testing.assert_allclose(m.volume_floor, 0.8 * rest, rtol=1e-15)
    np.testing.assert_allclose(m.volume_stiffness, 2.0e4 / np.abs(rest), rtol=1e-12)   # κ = 1 × E


def test_bulk_ratio_needs_a_youngs_modulus_and_follows_the_pilot_stiffness_scale():
    from heartsteer.config import load_config
    from heartsteer.errors import ConfigError
    from heartsteer.scenes import build_scene, pilot_overrides

    with pytest.raises(ConfigError, match="bulk_ratio"):
        build_scene(load_config(scene="skirt", overrides={"material": {"bulk_ratio": 1.0}}))
    cfg = load_config(scene="heart", overrides={"mesh": {"resolution": 0.6}, "material": {"bulk_ratio": 2.0,
                                                                                           "volume_floor": 0.9}})
    from heartsteer.config import deep_merge

    coeffs = {"systole": 0.35, "relaxation": 0.6, "lv_free_wall": 1.0, "septum": 1.0, "rv_free_wall": 1.0,
              "apex_to_base": 0.0, "stiffness_scale": 1.5}
    stiff = build_scene(deep_merge(cfg, pilot_overrides(coeffs, cfg))).model
    base = build_scene(cfg).model
    np.testing.assert_allclose(stiff.volume_stiffness, 1.5 * base.volume_stiffness, rtol=1e-12)
    _, rest = _gradients(base, base.rest_points)
    np.testing.assert_allclose(base.volume_floor, 0.9 * rest, rtol=1e-15)
