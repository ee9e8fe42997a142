"""The one interpolant of a stored trajectory (heartsteer.dynamics.motion) and its users."""

from __future__ import annotations

import numpy as np

from heartsteer.control.targets import PilotMotion
from heartsteer.dynamics.motion import interpolate
from heartsteer.registration import PilotSampler

RNG = np.random.default_rng(7)
TIME = np.cumsum(np.r_[0.0, RNG.uniform(0.005, 0.02, 12)])  # uneven samples, s
COEF = RNG.normal(size=(4, 5, 3))  # a cubic in time per node and axis


def _cubic(t):
    t = np.asarray(t, float)[:, None, None]
    return COEF[0] + COEF[1] * t + COEF[2] * t**2 + COEF[3] * t**3


def _cubic_velocity(t):
    t = np.asarray(t, float)[:, None, None]
    return COEF[1] + 2 * COEF[2] * t + 3 * COEF[3] * t**2


def test_cubic_hermite_reproduces_a_cubic_and_the_samples_exactly():
    q, v = _cubic(TIME), _cubic_velocity(TIME)
    times = np.linspace(TIME[0], TIME[-1], 97)
    got = interpolate(TIME, q, v, times)
    np.testing.assert_allclose(got, _cubic(times), rtol=0, atol=1e-12)
    assert np.array_equal(interpolate(TIME, q, v, TIME), q)  # to the bit at the samples


def test_without_velocities_it_is_linear_and_times_are_clamped():
    q = _cubic(TIME)
    mid = 0.5 * (TIME[3] + TIME[4])
    s = (mid - TIME[3]) / (TIME[4] - TIME[3])
    np.testing.assert_allclose(interpolate(TIME, q, None, [mid])[0], (1 - s) * q[3] + s * q[4], rtol=0, atol=1e-15)
    outside = interpolate(TIME, q, _cubic_velocity(TIME), [TIME[0] - 1.0, TIME[-1] + 1.0])
    assert np.array_equal(outside, q[[0, -1]])


def test_snap_makes_a_time_near_a_sample_that_sample():
    q, v = _cubic(TIME), _cubic_velocity(TIME)
    near = TIME[5] + 1e-13
    assert not np.array_equal(interpolate(TIME, q, v, [near])[0], q[5])
    assert np.array_equal(interpolate(TIME, q, v, [near], snap=1e-12)[0], q[5])


def test_the_controller_and_the_registration_evaluate_the_same_interpolant():
    """PilotMotion (every step, per node or all at once) and PilotSampler (the frames) give the same bits."""
    dt = 1e-3
    time = np.arange(9) * 5 * dt
    q, v = RNG.normal(size=(9, 6, 3)), RNG.normal(size=(9, 6, 3))
    motion, sampler = PilotMotion(time, q, v, dt), PilotSampler(time, q, v)
    for step in range(motion.n_steps + 1):
        t = float(motion.time_of(step))
        ref = interpolate(time, q, v, [t], snap=1e-9 * dt)[0]
        assert np.array_equal(motion.all_at_step(step), ref)
        assert np.array_equal(motion.at_steps(np.arange(6), [step])[0], ref)
        assert np.array_equal(motion.at_times([4, 1], [t])[0], ref[[4, 1]])
    for t in np.linspace(time[0], time[-1], 23):
        assert np.array_equal(sampler(float(t)), interpolate(time, q, v, [t])[0])
