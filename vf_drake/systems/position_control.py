"""Slave position control (Sect. II, Fig. 1): the joint position control of the simulated arm.

On the real LWR 4+ the KUKA controller (KRC) closes the joint position loop at 1 kHz on the
reference the FRI sends at 250 Hz; the simulated station (vf_drake.station.make_station) builds the
same from these parts:

  ReferenceInterpolator  a Diagram: RampPlanner (this LeafSystem, at the reference rate) and Drake's
                         LinearSystem integrating its ramp at the plant step; the reference ramped
                         to the plant rate within the joint velocity and acceleration limits
  add_inverse_dynamics_controller  computed torque on the station's plant (Drake's InverseDynamics
                         and a discrete PID), all Drake systems
  add_joint_impedance_controller   joint impedance (the plant's PD actuators and gravity
                         compensation); set_joint_impedance_gains: its PD gains (before Finalize)
The station (vf_drake.station.simulated) picks one by the type of its driver config.
"""

from __future__ import annotations

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import PdControllerGains
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LinearSystem, Multiplexer, Saturation

from vf_drake import models
from vf_drake.kinematics import brake_within_limits, scaled_step


class ReferenceInterpolator(Diagram):
    """KRC-like interpolation of a reference sampled every `period` T to a command at the plant
    step h (T a whole multiple of h).

    At each sample time t_k the planner takes the newest reference sample u_k and plans a linear
    ramp toward it that starts one plant step later, at t_k + h, from where the current ramp ends
    then, q_s = q_cmd(t_k) + h v_(k-1); with e = u_k - q_s:
        q_cmd(t_k + h + j h) = q_s + v_k j h,   j = 0 .. T/h,   v_cmd = v_k on [t_k + h, t_k + T + h),
        v_k = v_(k-1) + r (s e / T - v_(k-1)),
    s, r in (0, 1] the largest factors, common to all joints, with |s e_i / T| <= v_max_i and
    <= v_brake_i(|e_i|), and |v_k,i - v_(k-1),i| <= a_max_i T (v_brake(d) = a_max (sqrt(T^2 +
    2 d / a_max) - T), the fastest speed that can still stop within d): the joints slow down
    together, so the command stays on the line between the samples (each on the trocar
    constraint) rather than each joint lagging on its own. With unlimited acceleration and
    velocity this is a first-order hold of one sample and one plant step of latency (the ramp
    reaches u_k at t_k + T + h); the limits keep a jump of the reference from commanding more than
    the joint velocity and acceleration limits. The velocity output is always the slope of the
    command's next plant step.

    Position limits (`position_limits` (lo, hi), as the station gives them: the arm's joint
    limits less `station.joint_margin`, the limits the guard keeps the command within): the ramp
    never leaves them. Each tick the step is braked for them (`kinematics.brake_within_limits`,
    also inside scaled_step's ramp): a joint moving toward a limit at distance d may move at most
    as fast as it can still stop there at a_max, all joints scaled together so that the step keeps
    its direction. A reference that stops at once next to a limit (the command in an IK hold,
    which may stop at once) is thus overshot by the ramp only within the limits; the margin leaves
    room for the arm's tracking error beyond them.

    Two parts, so that nothing runs in Python at the plant rate: `ramp_planner` (v_k, a discrete
    update at the sample times) and `integrator`, Drake's LinearSystem q_cmd += h v_cmd at every
    plant step (C++; at t_k it still reads v_(k-1), whence the plant step of latency).
    Input `position` (n); outputs `position` (n), `velocity` (n), `state` (2n, [q; v]).
    """

    def __init__(self, q0, period: float, velocity_limits, acceleration_limits=None,
                 step: float = 0.001, position_limits=None):
        super().__init__()
        q0 = np.asarray(q0, dtype=float)
        n = q0.size
        if not (step > 0 and period > 0):
            raise ValueError("period and step must be positive")
        if abs(period / step - round(period / step)) > 1e-9:
            raise ValueError(f"the reference period {period} must be a whole multiple of the step {step}")
        builder = DiagramBuilder()
        planner = builder.AddNamedSystem(
            "ramp_planner", RampPlanner(n, period, step, velocity_limits, acceleration_limits, position_limits)
        )
        integrator = builder.AddNamedSystem("integrator", LinearSystem(
            A=np.eye(n), B=step * np.eye(n), C=np.eye(n), D=np.zeros((n, n)), time_period=step
        ))
        mux = builder.AddNamedSystem("state", Multiplexer([n, n]))
        builder.Connect(planner.velocity_output, integrator.get_input_port())
        builder.Connect(integrator.get_output_port(), planner.commanded_input)
        builder.Connect(integrator.get_output_port(), mux.get_input_port(0))
        builder.Connect(planner.velocity_output, mux.get_input_port(1))
        builder.ExportInput(planner.reference_input, "position")
        for name, port in (("position", integrator.get_output_port()),
                           ("velocity", planner.velocity_output), ("state", mux.get_output_port())):
            builder.ExportOutput(port, name)
        integrator.configure_default_state(q0)  # at rest at q0 (the planner's v starts at 0)
        builder.BuildInto(self)
        self.reference_input = self.GetInputPort("position")
        self.position_output = self.GetOutputPort("position")
        self.velocity_output = self.GetOutputPort("velocity")
        self.state_output = self.GetOutputPort("state")
        self._planner, self._integrator = planner, integrator

    def set_initial_position(self, context, q) -> None:
        """Start at rest at q (the command until the first reference sample); `context` is this
        system's own."""
        q = np.asarray(q, dtype=float)
        self.GetMutableSubsystemContext(self._integrator, context).SetDiscreteState(q)
        self.GetMutableSubsystemContext(self._planner, context).SetDiscreteState(np.zeros(q.size))


class RampPlanner(LeafSystem):
    """The ramp velocity v_k of ReferenceInterpolator, every `period`, from the reference sample
    (input `reference`) and the current command (input `commanded`) integrated with plant step
    `step`. State v (the output). position_limits: (lo, hi) (n each) [rad] the ramp stays within
    (ReferenceInterpolator), None: none."""

    def __init__(self, n: int, period: float, step: float, velocity_limits, acceleration_limits=None,
                 position_limits=None):
        super().__init__()
        self._period, self._step = float(period), float(step)
        self._v_max = np.asarray(velocity_limits, dtype=float).reshape(n)
        self._a_max = (np.full(n, np.inf) if acceleration_limits is None
                       else np.asarray(acceleration_limits, dtype=float).reshape(n))
        if np.any(self._v_max <= 0) or np.any(self._a_max <= 0):
            raise ValueError("velocity and acceleration limits must be positive")
        if position_limits is None:
            self._lo, self._hi = np.full(n, -np.inf), np.full(n, np.inf)
        else:
            lo, hi = (np.asarray(x, dtype=float).reshape(n) for x in position_limits)
            if not np.all(lo < hi):
                raise ValueError("position_limits: lower limits must be below the upper limits")
            self._lo, self._hi = lo, hi
        self._v = self.DeclareDiscreteState(n)
        self.reference_input = self.DeclareVectorInputPort("reference", n)
        self.commanded_input = self.DeclareVectorInputPort("commanded", n)
        self.velocity_output = self.DeclareStateOutputPort("velocity", self._v)
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._update)

    def _update(self, context, discrete_state) -> None:
        v_prev = context.get_discrete_state(self._v).get_value()
        q_start = self.commanded_input.Eval(context) + self._step * v_prev  # the current ramp's end
        T = self._period
        u = self.reference_input.Eval(context)
        e = u - q_start
        if (np.all(np.abs(e) <= T * self._v_max * (1 + 1e-9))
                and np.all(np.abs(e - T * v_prev) <= T * T * self._a_max * (1 + 1e-9) + 1e-15)):
            # a sample reachable within the limits (the joint guard's command, whose steps grow
            # within the acceleration limits): reached exactly, the first-order hold, with no
            # braking lag (a ramp that lags cuts a chord across the samples' trocar-consistent
            # path), unless a joint must brake for a position limit (as scaled_step's ramp does)
            step = e
            brake_within_limits(q_start, step, self._lo, self._hi, T * T * self._a_max)
        else:
            step, _ = scaled_step(q_start, T * v_prev, u, self._lo,
                                  self._hi, T * self._v_max, T * T * self._a_max, np.inf, True)
        discrete_state.set_value(self._v, step / T)


def set_joint_impedance_gains(plant: MultibodyPlant, arm, stiffness, damping) -> None:
    """Joint impedance as the plant's implicit PD actuators (stable at the KRC's stiffness even for
    the light wrist links, unlike an explicit PD at 1 ms); before Finalize. stiffness [N m/rad],
    damping [N m s/rad], one per joint."""
    for name, k, d in zip(models.LWR_ACTUATORS, stiffness, damping):
        plant.GetJointActuatorByName(name, arm).set_controller_gains(PdControllerGains(p=k, d=d))


def add_inverse_dynamics_controller(builder: DiagramBuilder, plant: MultibodyPlant, arm,
                                    control_plant: MultibodyPlant, desired_state, *, kp, ki, kd,
                                    time_step: float):
    """Computed torque: Drake's InverseDynamics on the control plant fed by a PID on the joint
    error toward `desired_state` ([q; v] reference), gains kp, ki, kd (7 each) [1/s^2, 1/s^3,
    1/s], the integral in discrete state at the plant step `time_step` [s], the torque clamped to
    the effort limits. Returns the output port of the joint torque the arm applies."""
    state = plant.get_state_output_port(arm)
    n, h = len(models.LWR_ACTUATORS), float(time_step)
    # The joint error [x_d; x] -> desired acceleration kp e + kd e' + ki z, with the integral z of e
    # in discrete state (forward Euler at the plant step): Drake's InverseDynamicsController with
    # its PidController's continuous integrator replaced by a discrete one, so that the diagram has
    # no continuous state to integrate (all C++).
    eye, zero = np.eye(n), np.zeros((n, n))
    kp, kd, ki = (np.diag(np.asarray(k, dtype=float)) for k in (kp, kd, ki))
    pid = builder.AddNamedSystem("pid", LinearSystem(
        A=eye, B=h * np.hstack([eye, zero, -eye, zero]), C=ki,
        D=np.hstack([kp, kd, -kp, -kd]), time_period=h,
    ))
    errors = builder.AddNamedSystem("pid_inputs", Multiplexer([2 * n, 2 * n]))
    builder.Connect(desired_state, errors.get_input_port(0))
    builder.Connect(state, errors.get_input_port(1))
    builder.Connect(errors.get_output_port(), pid.get_input_port())
    c = builder.AddNamedSystem("controller", InverseDynamics(control_plant))
    builder.Connect(state, c.get_input_port_estimated_state())
    builder.Connect(pid.get_output_port(), c.get_input_port_desired_acceleration())
    effort = control_plant.GetEffortUpperLimits()
    saturation = builder.AddNamedSystem("torque_limit", Saturation(-effort, effort))
    builder.Connect(c.get_output_port_generalized_force(), saturation.get_input_port())
    builder.Connect(saturation.get_output_port(), plant.get_actuation_input_port(arm))
    return saturation.get_output_port()


def add_joint_impedance_controller(builder: DiagramBuilder, plant: MultibodyPlant, arm,
                                   control_plant: MultibodyPlant, desired_state):
    """Joint impedance: the plant's PD actuators (their gains set before Finalize by
    `set_joint_impedance_gains`) track `desired_state`, plus gravity compensation from the control
    plant (the plant clamps the sum to the effort limits). Returns the output port of the joint
    torque the arm applies."""
    state = plant.get_state_output_port(arm)
    gravity = builder.AddNamedSystem("gravity_compensation", InverseDynamics(
        control_plant, InverseDynamics.InverseDynamicsMode.kGravityCompensation
    ))
    builder.Connect(state, gravity.get_input_port_estimated_state())
    builder.Connect(gravity.get_output_port_generalized_force(), plant.get_actuation_input_port(arm))
    builder.Connect(desired_state, plant.get_desired_state_input_port(arm))
    return plant.get_net_actuation_output_port(arm)
