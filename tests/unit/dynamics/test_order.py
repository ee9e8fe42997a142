"""Convergence order on a smooth nonlinear problem."""

import numpy as np
import pytest

from heartsteer.dynamics import State, simulate

from ._models import tetra_cluster

DURATION = 0.2


def _initial(model):
    rng = np.random.default_rng(7)
    q0 = model.rest_points + rng.normal(scale=0.8, size=model.rest_points.shape)
    v0 = rng.normal(scale=20.0, size=q0.shape)
    return State.at_rest(model, q=q0, v=v0)


@pytest.fixture(scope="module")
def reference():
    model = tetra_cluster()
    traj = simulate(model, dt=DURATION / 40960, duration=DURATION, state=_initial(model))
    return model, traj.positions[-1]


@pytest.mark.parametrize("integrator,order,tol", [("bdf2", 4.0, 1.0), ("backward_euler", 2.0, 0.5)])
def test_halving_h_divides_error(reference, integrator, order, tol):
    model, q_ref = reference
    errors = []
    for n in (320, 640, 1280):
        traj = simulate(model, dt=DURATION / n, duration=DURATION, integrator=integrator,
                        state=_initial(model))
        errors.append(np.max(np.linalg.norm(traj.positions[-1] - q_ref, axis=1)))
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all(np.abs(ratios - order) <= tol), (errors, ratios)
