"""The slave position control of the simulated station: the KRC-like reference interpolation."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from vf_drake.kinematics import scaled_step
from vf_drake.systems.position_control import ReferenceInterpolator


def test_reference_interpolator_first_order_hold():
    """Linear interpolation between successive samples, one sample and one plant step late,
    velocity = slope of the next step; the ramp moves at the plant step."""
    period, step = 0.004, 0.001
    interp = ReferenceInterpolator(np.zeros(2), period, [100.0, 100.0], step=step)
    simulator = Simulator(interp)
    context = simulator.get_mutable_context()
    u = interp.reference_input.FixValue(context, [0.0, 0.0])
    simulator.AdvanceTo(0.002)
    u.GetMutableData().set_value([0.04, -0.08])  # a new sample from t = 0.004
    for k in range(3, 13):  # the plant steps, t = k ms
        t = k * step
        simulator.AdvanceTo(t)
        # AdvanceTo(t) stops before the update events at t: q and v are what the plant step at t
        # reads; the ramp toward the sample taken at 4 ms runs from 5 to 9 ms
        q = interp.position_output.Eval(context)
        v = interp.velocity_output.Eval(context)
        s = np.clip(t - period - step, 0.0, period) / period
        assert np.allclose(q, s * np.array([0.04, -0.08]), atol=1e-12)
        expected_v = [10.0, -20.0] if period < t - 1e-12 <= 2 * period else [0.0, 0.0]
        assert np.allclose(v, expected_v)
    assert np.allclose(interp.state_output.Eval(context), [0.04, -0.08, 0.0, 0.0])


def ramp_velocity(e, v_prev, T, v_max, a_max):
    """The interpolator's ramp velocity for the error e (kinematics.scaled_step, ramp mode)."""
    n = len(e)
    step, _ = scaled_step(np.zeros(n), T * v_prev, e, np.full(n, -np.inf), np.full(n, np.inf),
                          T * v_max, T * T * a_max, np.inf, True)
    return step / T


def test_ramp_velocity_limits_all_joints_together():
    """The first-order hold's velocity e / T, scaled by one factor for every joint, so that the
    direction is kept; the change from the previous velocity likewise."""
    T = 0.004
    v_max = np.array([1.0, 2.0, 4.0])
    a_max = np.array([np.inf, np.inf, np.inf])
    e = np.array([0.01, -0.004, 0.002])  # e / T = [2.5, -1, 0.5]: joint 0 is 2.5x over its limit
    v = ramp_velocity(e, np.zeros(3), T, v_max, a_max)
    np.testing.assert_allclose(v, e / T / 2.5)
    assert np.all(np.abs(v) <= v_max + 1e-12)
    # acceleration: the change from v_prev is scaled as a whole
    a_max = np.array([10.0, 100.0, 100.0])
    v = ramp_velocity(e, np.zeros(3), T, v_max, a_max)
    assert np.all(np.abs(v) <= a_max * T + 1e-12)
    np.testing.assert_allclose(v / np.linalg.norm(v), e / np.linalg.norm(e))
    # ... in both directions: from full speed toward a reversed target
    v = ramp_velocity(-e, v_max * np.array([1.0, -0.5, 0.25]), T, v_max, a_max)
    assert np.all(np.abs(v - v_max * np.array([1.0, -0.5, 0.25])) <= a_max * T + 1e-12)
    # within the limits: exactly the first-order hold
    small = np.array([1e-4, -2e-4, 3e-4])
    np.testing.assert_allclose(ramp_velocity(small, small / T, T, v_max, np.full(3, np.inf)), small / T)
    # a non-finite error holds (zero velocity), never a NaN
    assert np.all(ramp_velocity(np.array([np.nan, 0.0, 0.0]), np.zeros(3), T, v_max, a_max) == 0.0)


def test_interpolator_rejects_a_period_that_is_not_whole_steps():
    with pytest.raises(ValueError, match="whole multiple"):
        ReferenceInterpolator(np.zeros(2), 0.0035, [1.0, 1.0], step=0.001)


def test_ramp_stays_within_the_position_limits_when_the_reference_stops_at_once():
    """A reference moving at 0.26 rad/s that stops at once 0.05 deg before the limit (the guard's
    command in HOLD next to joint 4's limit), a second joint far from its limits moving with it:
    without position limits the acceleration-limited ramp overshoots the limit; with them it
    brakes in time and never leaves them, within the velocity and acceleration limits, both
    joints braked together (the velocity keeps its direction), and settles on the sample."""
    period, step, v, a_max = 0.004, 0.001, 0.26, 20.0
    hi = np.radians(120.0)
    stop = np.array([hi - np.radians(0.05), 0.0])
    rate = np.array([v, -0.5 * v])

    def peak(position_limits):
        interp = ReferenceInterpolator(stop - 40 * period * rate, period, [2.2, 2.2], [a_max, a_max], step=step,
                                       position_limits=position_limits)
        simulator = Simulator(interp)
        context = simulator.get_mutable_context()
        u = interp.reference_input.FixValue(context, interp.position_output.Eval(context))
        q, qd = [], []
        for k in range(1, 80):
            u.GetMutableData().set_value(stop - max(40 - k, 0) * period * rate)
            for j in range(4):
                simulator.AdvanceTo(k * period + j * step + 0.5 * step)
                q.append(interp.position_output.Eval(context).copy())
                qd.append(interp.velocity_output.Eval(context).copy())
        return np.array(q), np.array(qd)

    q, _ = peak(None)
    assert q[:, 0].max() > hi  # the overshoot this guards against
    q, qd = peak(([-hi, -3.0], [hi, 3.0]))
    assert q[:, 0].max() <= hi
    assert np.all(np.abs(qd) <= 2.2 + 1e-12)
    assert np.all(np.abs(np.diff(qd, axis=0)) <= a_max * period + 1e-9)
    moving = np.abs(qd[:, 0]) > 1e-3 * v
    np.testing.assert_allclose(qd[moving, 1] / qd[moving, 0], -0.5, rtol=1e-6)
    np.testing.assert_allclose(q[-1], stop, atol=1e-9)
