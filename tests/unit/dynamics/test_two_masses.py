"""Two masses on a spring against the analytic damped oscillator."""

import numpy as np
import pytest

from heartsteer.dynamics import State, simulate

from ._models import two_masses


def _zero_crossings(t, x):
    s = np.flatnonzero(np.sign(x[:-1]) != np.sign(x[1:]))
    return t[s] - x[s] * (t[s + 1] - t[s]) / (x[s + 1] - x[s])


def _peaks(t, x):
    """Local maxima of |x|, refined by a parabola through three samples."""
    a = np.abs(x)
    i = np.flatnonzero((a[1:-1] > a[:-2]) & (a[1:-1] >= a[2:])) + 1
    y0, y1, y2 = a[i - 1], a[i], a[i + 1]
    d = 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2)
    return t[i] + d * (t[1] - t[0]), y1 - 0.25 * (y0 - y2) * d


@pytest.mark.parametrize("integrator", ["bdf2", "backward_euler"])
def test_frequency_and_decay_match_analytic(integrator):
    """BDF2 at h = T/2000 keeps the oscillator's own period and decay (its dissipation, O((ωh)³),
    is negligible). Backward Euler's is O(ωh): at h = T/200 it maps each eigenvalue s of the
    continuous system to z = 1/(1 - h s) per step, which gives the decay and period it must show
    (the decay 1.8 times the physical one)."""
    k, m, zeta = 1000.0, 1.0, 0.02
    model = two_masses(k=k, m1=m, m2=m, zeta=zeta)
    mu = m / 2
    w0 = np.sqrt(k / mu)
    wd = w0 * np.sqrt(1 - zeta**2)
    q0 = model.rest_points.copy()
    q0[1, 0] += 1.0
    h = 2 * np.pi / w0 / (2000 if integrator == "bdf2" else 200)
    if integrator == "bdf2":
        decay_expected, period_expected = zeta * w0, 2 * np.pi / wd
    else:
        z = 1.0 / (1.0 - h * complex(-zeta * w0, wd))
        decay_expected, period_expected = -np.log(abs(z)) / h, 2 * np.pi * h / np.angle(z)
        assert decay_expected > 1.5 * zeta * w0  # the scheme's own damping is not negligible here
    duration = 0.6
    traj = simulate(model, dt=h, duration=duration, integrator=integrator,
                    state=State.at_rest(model, q=q0))
    x = traj.positions[:, 1, 0] - traj.positions[:, 0, 0] - 10.0
    zc = _zero_crossings(traj.time, x)
    period = 2 * np.mean(np.diff(zc))
    assert abs(period - period_expected) / period_expected <= 0.005
    tp, ap = _peaks(traj.time, x)
    decay = -np.polyfit(tp, np.log(ap), 1)[0]
    assert abs(decay - decay_expected) / decay_expected <= 0.005


def test_bdf2_trajectory_close_to_analytic():
    k, m, zeta = 1000.0, 1.0, 0.02
    model = two_masses(k=k, m1=m, m2=m, zeta=zeta)
    w0 = np.sqrt(k / (m / 2))
    wd = w0 * np.sqrt(1 - zeta**2)
    q0 = model.rest_points.copy()
    q0[1, 0] += 1.0
    traj = simulate(model, dt=1e-4, duration=0.5, state=State.at_rest(model, q=q0))
    t = traj.time
    exact = np.exp(-zeta * w0 * t) * (np.cos(wd * t) + zeta / np.sqrt(1 - zeta**2) * np.sin(wd * t))
    x = traj.positions[:, 1, 0] - traj.positions[:, 0, 0] - 10.0
    assert np.max(np.abs(x - exact)) < 1e-3  # mm, for a 1 mm amplitude
    # The centre of mass does not move.
    com = traj.positions.mean(axis=1)
    assert np.max(np.abs(com - com[0])) < 1e-9
