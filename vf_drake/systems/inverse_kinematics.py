"""Slave inverse kinematics block (Sect. II-C): desired tip pose -> desired joint vector.

    inputs   X_BT_desired (RigidTransform) [m, B]; state (1) the supervisor's state (optional:
             unconnected = ENABLED); q_measured (7) [rad] the station's measured joints
             (optional: unconnected = frozen at the last command)
    outputs  q_desired (7) [rad], eta (1) [rad], status (3): [ok (1/0), reason code, failures]

At the reference rate (250 Hz by default, `rates.reference_hz`) it calls the redundancy resolver
(`vf_drake.redundancy.RedundancyResolver.solve(X_BT, q_previous)`: closed-form IK of eqs 2-4 over
the arm angle eta, optimising one of the costs 5-8 under the singularity constraints 10-16). On
failure it holds the last valid joint vector and arm angle and reports why: `status[1]` is the
solver's `IkSolution.code` (a vf_drake.kinematics.IkStatus; IK_REASONS gives its text), or this
block's INVALID_POSE / NOT_FINITE. The output is never NaN. Recovery: a resolver with `approach`
(RedundancyResolver.approach) is called through it, so when the target is farther than one tick
(after a hold, or a target that jumped) q steps toward it within the velocity limits along poses
of the same trocar (status still not ok, counted as a failure, until the target is reached)
instead of holding for ever. Outside ENABLED it does not run (the resolver would
move the elbow with the tip still): q and eta are held, the status too. With q_measured connected
(the diagram connects lwr.position_measured), at the first tick in DISABLED or FAULT (the operator
disengaged: deadman released, any fault) the command, the plan and the arm angle are latched once
to the measured joints (clipped into the joint limits, against a tracking overshoot) and their arm
angle, the step is zero and the status is [1, MEASURED_HOLD, failures]; they are held there, never
following the measurement, through ALIGNING until the next tick in ENABLED, which starts from them
(a non-finite measurement is not latched: the last command is held). So after a disengagement the
command is where the arm is, not where it was told to go. In HOLD and CLUTCHED (the operator still
engaged) the command is frozen at the last one, as without q_measured.
Acceleration window: with a resolver that has acceleration limits (`RedundancyResolver(...,
acceleration_limits=...)`, as `task.make_resolver` builds it with `station.acceleration_limits`, the
joint guard's), the block keeps two configurations. The plan is the resolver's as above (its
velocity window; the status is the plan's). The command q (the q_desired output) follows it in
steps the joint guard passes whole (`kinematics.step_window`: each joint's step grows by at most
a_max dt^2, it may stop at once): the resolver's solution at the target within that acceleration
window (within the window limited both ways if it can, which the station's interpolation follows
without a braking lag), or when the plan is farther, the step of `approach` toward the plan's tip pose within it,
along poses of the trocar. So every command is trocar-consistent and the guard's command is the
command itself a tick later, never a joint-space chord toward a plan that ran ahead. A lag of the
command behind the plan is not a failure (the guard lagged in the same way before); once the command
reaches the plan's tip pose the plan is the command again. Outside ENABLED the plan is the command
and the step is zero (the guard restarts from rest too); after a hold the step is zero.

Discrete state: q (7), eta (1), status (3) [ok, reason code, failure count], each group the value of
its output port; the command's previous step dq (7) [rad]; the plan (7) [rad]; latched (1): 1 once
latched to the measured joints in this disengagement.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from vf_drake.kinematics import REASONS, IkStatus
from vf_drake.systems.supervisor import DISABLED, ENABLED, FAULT

# The status port's reason codes are vf_drake.kinematics.IkStatus (the closed-form IK's, the
# resolver's and this block's own: INVALID_POSE, NOT_FINITE); REASONS gives their texts.
IK_OK = IkStatus.OK
IK_REASONS = REASONS


# The states in which the operator is disengaged: the IK latches onto the measured joints (with
# q_measured connected). HOLD and CLUTCHED keep the operator engaged: frozen at the last command.
_DISENGAGED = (float(DISABLED), float(FAULT))


class InverseKinematicsSystem(LeafSystem):
    """The resolver at the reference rate, holding the last valid solution on failure.

    resolver: object with solve(X_BT (4,4), q_previous (7,)) -> IkSolution (.q, .ok, .code, .eta);
    q_initial (7,) [rad]: the configuration held until the first solution; period [s].
    """

    def __init__(self, resolver, q_initial, eta_initial: float = 0.0, period: float = 1.0 / 250.0):
        super().__init__()
        if not period > 0:
            raise ValueError(f"period must be > 0, got {period}")
        q0 = np.asarray(q_initial, dtype=float)
        if q0.shape != (7,) or not np.isfinite(q0).all():
            raise ValueError(f"q_initial must be 7 finite numbers, got {q_initial!r}")
        self._resolver = resolver
        # the step toward a target farther than one tick, when the resolver can make it
        self._solve = getattr(resolver, "approach", resolver.solve)
        # the acceleration window, when the resolver has one (it is then given the previous step)
        self._windowed = getattr(resolver, "acceleration_limits", None) is not None
        self.X_BT_desired_input = self.DeclareAbstractInputPort(
            "X_BT_desired", AbstractValue.Make(RigidTransform())
        )
        # One discrete state group per output: the ports are the state itself (no Python call).
        self._q = self.DeclareDiscreteState(q0)
        self._eta = self.DeclareDiscreteState([float(eta_initial)])
        self._status = self.DeclareDiscreteState([1.0, float(IK_OK), 0.0])
        self.state_input = self.DeclareVectorInputPort("state", 1)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.q_desired_output = self.DeclareStateOutputPort("q_desired", self._q)
        self.eta_output = self.DeclareStateOutputPort("eta", self._eta)
        self.status_output = self.DeclareStateOutputPort("status", self._status)
        self._dq = self.DeclareDiscreteState(np.zeros(7))
        self._plan = self.DeclareDiscreteState(q0)
        self.q_measured_input = self.DeclareVectorInputPort("q_measured", 7)
        self._latched = self.DeclareDiscreteState([0.0])

    def solve(self, X_BT: np.ndarray, q_previous: np.ndarray, dq_previous=None):
        """One tick of the resolver outside a simulation: (q, eta, ok, code) for X_BT, never NaN;
        eta is None when q is q_previous held. dq_previous (7,): the previous step, for the
        acceleration window of a resolver that has one (None: its velocity window only)."""
        try:
            if not np.isfinite(X_BT).all():
                raise ValueError("X_BT has NaN or inf")
            if dq_previous is not None and self._windowed:
                sol = self._solve(X_BT, q_previous, dq_previous=dq_previous)
            else:
                sol = self._solve(X_BT, q_previous)
        except ValueError:
            return q_previous, None, False, IkStatus.INVALID_POSE
        q = np.asarray(sol.q, dtype=float)
        if q.shape != (7,) or not np.isfinite(q).all() or not np.isfinite(sol.eta):
            return q_previous, None, False, IkStatus.NOT_FINITE
        if not sol.ok:  # a hold (q_previous), or approach's step toward a target beyond one tick
            if np.array_equal(q, q_previous):
                return q_previous, None, False, IkStatus(sol.code)
            return q, float(sol.eta), False, IkStatus(sol.code)
        return q, float(sol.eta), True, IkStatus.OK

    def _direct(self, X, q_previous, dq_previous):
        """The resolver's solution at X within the acceleration window, or None (no approach):
        acceleration limited both ways if it can (the station's interpolation then follows it
        exactly), else the guard's window (a joint may stop at once)."""
        if not np.isfinite(X).all():
            return None
        for stop in (False, True):
            try:
                sol = self._resolver.solve(X, q_previous, dq_previous=dq_previous, stop=stop)
            except ValueError:
                return None
            if sol.ok and np.isfinite(sol.q).all() and np.isfinite(sol.eta):
                return sol
        return None

    def _latch(self, context, discrete_state) -> None:
        """Latch the command, the plan and the arm angle to the measured joints, step zero."""
        discrete_state.set_value(self._latched, np.ones(1))
        q_m = np.array(self.q_measured_input.Eval(context), dtype=float)
        if not np.isfinite(q_m).all():
            return  # nothing to latch to: the last command is held
        kin = getattr(self._resolver, "kin", None)
        if kin is not None:  # an arm a tracking overshoot beyond a limit: from within the limits
            q_m = np.clip(q_m, kin.q_min, kin.q_max)
        discrete_state.set_value(self._q, q_m)
        discrete_state.set_value(self._plan, q_m)
        discrete_state.set_value(self._dq, np.zeros(7))
        if kin is not None:
            discrete_state.set_value(self._eta, np.array([float(kin.arm_angle(q_m))]))
        failures = context.get_discrete_state(self._status).get_value()[2]
        discrete_state.set_value(self._status, np.array([1.0, float(IkStatus.MEASURED_HOLD), failures]))

    def _update(self, context, discrete_state) -> None:
        state = context.get_discrete_state()
        dq_prev = state.get_value(self._dq)
        q_prev = state.get_value(self._q)
        mode = self.state_input.Eval(context)[0] if self.state_input.HasValue(context) else ENABLED
        if mode != ENABLED:
            if self.q_measured_input.HasValue(context) and (
                    mode in _DISENGAGED or state.get_value(self._latched)[0] > 0.5):
                if state.get_value(self._latched)[0] < 0.5:
                    self._latch(context, discrete_state)
                return  # latched: held at the measured joints of the disengagement
            if self._windowed and (dq_prev.any() or not np.array_equal(state.get_value(self._plan), q_prev)):
                discrete_state.set_value(self._dq, np.zeros(7))  # restart from rest, the plan here
                discrete_state.set_value(self._plan, q_prev)
            return  # frozen: no elbow motion either
        if state.get_value(self._latched)[0] > 0.5:
            discrete_state.set_value(self._latched, np.zeros(1))  # engaged again: from there
        X = self.X_BT_desired_input.Eval(context).GetAsMatrix4()
        failures = context.get_discrete_state(self._status).get_value()[2]
        if not self._windowed:
            q, eta, ok, code = self.solve(X, q_prev)
            if eta is not None:  # a solution, or the step toward the target
                discrete_state.set_value(self._q, q)
                discrete_state.set_value(self._eta, np.array([eta]))
        else:
            q_plan = state.get_value(self._plan)
            sol = self._direct(X, q_prev, dq_prev)
            if sol is not None:  # the target within the acceleration window: command = plan
                q, eta, ok, code, plan = sol.q, sol.eta, True, IkStatus.OK, sol.q
            else:
                p, eta_p, ok, code = self.solve(X, q_plan)  # the plan (its velocity window)
                if eta_p is None and np.array_equal(q_plan, q_prev):  # held, and the command is there
                    q, eta, plan = q_prev, None, q_plan
                else:  # the command toward the plan's tip pose
                    target = X if ok else self._resolver.kin.forward(p)
                    q, eta, reached, _ = self.solve(target, q_prev, dq_prev)
                    plan = q if reached else p
            discrete_state.set_value(self._plan, plan)
            if eta is not None:
                discrete_state.set_value(self._dq, q - q_prev)
                discrete_state.set_value(self._q, q)
                discrete_state.set_value(self._eta, np.array([eta]))
            elif dq_prev.any():
                discrete_state.set_value(self._dq, np.zeros(7))  # held: from rest
        if ok:
            discrete_state.set_value(self._status, np.array([1.0, float(IK_OK), failures]))
        else:  # without a step q and eta are held (the state keeps its values)
            discrete_state.set_value(self._status, np.array([0.0, float(code), failures + 1.0]))
