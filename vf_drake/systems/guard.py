"""The guards: nothing unsafe reaches the robot or the master (DESIGN.md, "The safety chain").

JointGuard  the one guard on the final joint command, simulation and hardware alike.
    inputs   q_desired (7) [rad] (the IK's), state (1) the supervisor's state
    outputs  q_command (7) [rad], direct feedthrough of q_desired and the guard's state;
             status (2) [commands refused so far, scale alpha of the last step]
    The command moves from the last safe command q_last by one scaled step alpha (q_desired -
    q_last), alpha in [0, 1] the same for all joints (`kinematics.scaled_step`): within the
    joint limits less `margin`, the velocity limits and the acceleration limits per reference
    period, at most `max_joint_step` per period, the tip no faster than `max_tip_speed`. A scaled
    step keeps its direction, so the instrument stays in the trocar (per-joint clipping would
    not). Refused, holding q_last (never the start configuration), and counted: a non-finite
    q_desired, and a step that would move the instrument axis more than `max_rcm_error` off
    the trocar (beyond where it is). Outside ENABLED the command is frozen (q_last), from the
    reference tick at which the guard sees the state.
    Discrete state, updated at the reference rate: q_last (7), its step (7), frozen (1), and the
    status group.

ForceGuard  the force to the master.
    inputs   force (3) [N, M], state (1) the supervisor's state
    output   force (3) [N, M]: zero outside ENABLED or when not finite, its norm at most max_force
    Stateless (direct feedthrough).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from vf_drake.kinematics import scaled_step
from vf_drake.systems.supervisor import ENABLED
from vf_drake.trocar import frame_rcm_error

_ZERO3 = np.zeros(3)
_ENABLED = float(ENABLED)


class JointGuard(LeafSystem):
    """The guard on the final joint command (see the module docstring).

    kin: LwrKinematics (limits, velocity limits, forward kinematics); q_initial (7,): the first
    safe command [rad]; period: the reference period [s]; margin [rad] off the position limits;
    acceleration_limits (7,) [rad/s^2]; max_joint_step [rad per period]; max_tip_speed [m/s];
    p_BC (3,) the trocar [m, B] and max_rcm_error [m] (None: no trocar check).
    """

    def __init__(self, kin, q_initial, period: float, *, margin: float = 0.0, acceleration_limits=None,
                 max_joint_step: float = 0.05, max_tip_speed: float = 0.25, p_BC=None,
                 max_rcm_error: float = 0.001):
        super().__init__()
        q0 = np.asarray(q_initial, dtype=float)
        if q0.shape != (7,) or not np.isfinite(q0).all():
            raise ValueError(f"q_initial must be 7 finite numbers, got {q_initial!r}")
        for name, v in (("period", period), ("max_joint_step", max_joint_step),
                        ("max_tip_speed", max_tip_speed), ("max_rcm_error", max_rcm_error)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        if not (math.isfinite(margin) and margin >= 0):
            raise ValueError(f"margin must be finite and >= 0, got {margin}")
        self._kin = kin
        self._lo = np.asarray(kin.q_min, dtype=float) + margin
        self._hi = np.asarray(kin.q_max, dtype=float) - margin
        if np.any(self._lo >= self._hi):
            raise ValueError(f"margin {margin} rad leaves no room within the joint limits")
        self._v_step = np.asarray(kin.qd_max, dtype=float) * period
        acc = np.full(7, np.inf) if acceleration_limits is None else np.asarray(acceleration_limits, float)
        if acc.shape != (7,) or np.any(~(acc > 0)):
            raise ValueError(f"acceleration_limits must be 7 numbers > 0, got {acceleration_limits!r}")
        self._a_step = acc * period * period
        self._max_step = float(max_joint_step)
        self._tip_step = float(max_tip_speed) * period
        self._p_BC = None if p_BC is None else np.asarray(p_BC, dtype=float)
        self._max_rcm = float(max_rcm_error)
        self._tf, self._tf_last = np.empty(15), np.empty(15)  # scratch: tip_frame of q, q_last
        self.q_desired_input = self.DeclareVectorInputPort("q_desired", 7)
        self.state_input = self.DeclareVectorInputPort("state", 1)
        self._x = self.DeclareDiscreteState(np.concatenate([q0, np.zeros(7), [1.0]]))
        self._status = self.DeclareDiscreteState([0.0, 1.0])
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        # [q_command (7), alpha, refused]: computed once per input, read by the output and the update
        self._command = self.DeclareCacheEntry(
            description="guarded command", value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(np.zeros(9)), calc=self._calc_cached),
            prerequisites_of_calc={self.q_desired_input.ticket(), self.discrete_state_ticket(self._x)},
        )
        self.q_command_output = self.DeclareVectorOutputPort(
            "q_command", 7, self._calc_command, prerequisites_of_calc={self._command.ticket()},
        )
        self.status_output = self.DeclareStateOutputPort("status", self._status)

    def command(self, x, q_desired):
        """(q_command, alpha, refused) for the guard state x (15,) and q_desired (7,)."""
        q_last = x[:7]
        if x[14] > 0.5:  # frozen (not ENABLED)
            return q_last, 0.0, False
        if not math.isfinite(float(q_desired @ q_desired)):
            return q_last, 0.0, True
        _, alpha = scaled_step(q_last, x[7:14], q_desired, self._lo, self._hi, self._v_step,
                               self._a_step, self._max_step, False)
        if alpha <= 0.0:
            return q_last, 0.0, False
        q = q_last + alpha * (q_desired - q_last)
        tf, tf_last = self._kin.tip_frame(q, self._tf), self._kin.tip_frame(q_last, self._tf_last)
        dp = tf[:3] - tf_last[:3]
        n = math.sqrt(float(dp @ dp))
        if n > self._tip_step:  # the tip step is about linear in alpha: scale once more
            alpha *= self._tip_step / n
            q = q_last + alpha * (q_desired - q_last)
            tf = self._kin.tip_frame(q, self._tf)
        if self._p_BC is not None:
            e = frame_rcm_error(tf, self._p_BC)
            if e > self._max_rcm and e > frame_rcm_error(tf_last, self._p_BC) + 1e-6:
                return q_last, 0.0, True
        return q, alpha, False

    def _calc_cached(self, context, value) -> None:
        x = context.get_discrete_state(self._x).get_value()
        q, alpha, refused = self.command(x, self.q_desired_input.Eval(context))
        v = value.get_mutable_value()
        v[:7] = q
        v[7] = alpha
        v[8] = 1.0 if refused else 0.0

    def _calc_command(self, context, output: BasicVector) -> None:
        output.SetFromVector(self._command.Eval(context)[:7])

    def _update(self, context, discrete_state) -> None:
        x = context.get_discrete_state(self._x).get_value()
        c = self._command.Eval(context)
        q, alpha, refused = c[:7], float(c[7]), c[8] > 0.5
        state = self.state_input.Eval(context)[0] if self.state_input.HasValue(context) else _ENABLED
        new = np.empty(15)
        new[:7] = q
        new[7:14] = q - x[:7]
        new[14] = 0.0 if state == _ENABLED else 1.0
        if new[14] > 0.5:
            new[7:14] = 0.0  # frozen: restart from rest
        discrete_state.set_value(self._x, new)
        s = context.get_discrete_state(self._status).get_value()
        discrete_state.set_value(self._status, np.array([s[0] + (1.0 if refused else 0.0), alpha]))


class ForceGuard(LeafSystem):
    """Force to the master: only in ENABLED, finite and at most `max_force` [N]."""

    def __init__(self, max_force: float):
        super().__init__()
        if not (np.isfinite(max_force) and max_force > 0):
            raise ValueError(f"max_force must be finite and > 0, got {max_force}")
        self._max = float(max_force)
        self._buf = np.empty(3)
        self.force_input = self.DeclareVectorInputPort("force", 3)
        self.state_input = self.DeclareVectorInputPort("state", 1)
        inputs = {self.force_input.ticket(), self.state_input.ticket()}
        self.force_output = self.DeclareVectorOutputPort("force", 3, self._calc, prerequisites_of_calc=inputs)

    def _calc(self, context, output: BasicVector) -> None:
        if self.state_input.Eval(context)[0] != _ENABLED:
            output.SetFromVector(_ZERO3)
            return
        # into a scratch buffer (overwritten before it is read, never state)
        _limit_force(self.force_input.Eval(context), self._max, self._buf)
        output.SetFromVector(self._buf)


@njit(cache=True)
def _limit_force(f, max_force, out):
    """f (3,) [N] into out with its norm at most max_force; zero if not finite."""
    n2 = f[0] * f[0] + f[1] * f[1] + f[2] * f[2]
    if not math.isfinite(n2):
        s = 0.0
        f = np.zeros(3)
    elif n2 > max_force * max_force:
        s = max_force / math.sqrt(n2)
    else:
        s = 1.0
    for i in range(3):
        out[i] = s * f[i]
