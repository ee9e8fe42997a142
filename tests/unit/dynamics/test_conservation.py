"""Free fall, momentum and energy of the thin shell (nothing fixed)."""

import numpy as np
import pytest

from heartsteer.dynamics import SolverOptions, State, build_model, energy, simulate
from heartsteer.mesh import thin_shell
from heartsteer.mesh._mesh import SpringKind

G = 9810.0


def _shell_model(*, gravity=(0.0, 0.0, -G), zeta=0.05):
    mesh = thin_shell()
    stiffness = {SpringKind.STRUCTURAL: 2e4, SpringKind.SHEAR: 5e3, SpringKind.BENDING: 1e3}
    return build_model(mesh, density=1e-3, stiffness=stiffness, damping_ratio=zeta, gravity=gravity)


def _perturbed(model, seed=3, v0=(0.0, 0.0, 0.0)):
    rng = np.random.default_rng(seed)
    q = model.rest_points + rng.normal(scale=0.3, size=model.rest_points.shape)
    v = np.tile(np.asarray(v0, float), (model.n_nodes, 1)) + rng.normal(scale=5.0, size=q.shape)
    return State.at_rest(model, q=q, v=v)


@pytest.mark.parametrize("integrator", ["bdf2", "backward_euler"])
def test_free_fall_centre_of_mass(integrator):
    model = _shell_model()
    assert not model.fixed.any()
    state = _perturbed(model, v0=(0.0, 0.0, 50.0))
    m = model.mass
    z0 = np.sum(m * state.q[:, 2]) / m.sum()
    vz0 = np.sum(m * state.v[:, 2]) / m.sum()
    duration = 0.3
    traj = simulate(model, dt=1e-3, duration=duration, integrator=integrator, state=state,
                    solver=SolverOptions(rtol=1e-10))
    com_z = traj.positions[:, :, 2] @ m / m.sum()
    t = traj.time
    expected = z0 + vz0 * t - 0.5 * G * t**2
    drop = abs(expected[-1] - z0)
    err = np.max(np.abs(com_z - expected))
    if integrator == "bdf2":
        # Internal forces cancel exactly; BDF2 integrates the constant acceleration exactly,
        # apart from the O(h^2) error of its backward-Euler start.
        assert err <= 1e-4 * drop
    else:
        # Backward Euler is first order here: its error is exactly g h t / 2.
        assert err == pytest.approx(0.5 * G * 1e-3 * duration, rel=1e-6)


def test_momentum_conserved_without_gravity():
    model = _shell_model(gravity=(0.0, 0.0, 0.0))
    state = _perturbed(model, v0=(10.0, -4.0, 2.0))
    p0 = (model.mass[:, None] * state.v).sum(axis=0)
    traj = simulate(model, dt=1e-3, duration=0.2, state=state, solver=SolverOptions(rtol=1e-12))
    p = np.einsum("n,tnk->tk", model.mass, traj.velocities)
    scale = np.sum(model.mass * np.linalg.norm(state.v, axis=1))
    assert np.max(np.abs(p - p0)) <= 1e-9 * scale


def test_damped_oscillation_never_gains_energy():
    model = _shell_model(gravity=(0.0, 0.0, 0.0), zeta=0.05)
    state = _perturbed(model)
    state.v[:] -= (model.mass[:, None] * state.v).sum(0) / model.mass.sum()
    traj = simulate(model, dt=2e-3, duration=0.5, state=state)
    e = np.array([energy(model, q, v)["total"] for q, v in zip(traj.positions, traj.velocities)])
    # BDF2 plus viscous springs: energy decreases monotonically up to round-off.
    assert np.all(np.diff(e) <= 1e-9 * e[0])
    assert e[-1] < 0.5 * e[0]
