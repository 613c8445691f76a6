"""The guards (vf_drake.systems.guard) and the scaled joint step (kinematics.scaled_step, its guard mode)."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from vf_drake.kinematics import LwrKinematics, scaled_step
from vf_drake.metrics import rcm_errors
from vf_drake.systems.guard import ForceGuard, JointGuard
from vf_drake.systems.supervisor import CLUTCHED, DISABLED, ENABLED, HOLD
from vf_drake.trocar import TrocarConstraint

P_BC = np.array([0.50, 0.0, 0.40])
Q0 = np.array([0.0, 0.298212, 0.0, 1.253933, 0.0, -1.662273, 0.0])
DT = 0.004
KIN = LwrKinematics()


def test_scaled_step_along_the_line_scales_all_joints_together():
    def alpha(q, q_target, v_step, a_step):
        step, a = scaled_step(q, np.zeros(7), q_target, KIN.q_min, KIN.q_max, v_step, a_step, 1.0, False)
        np.testing.assert_allclose(step, a * (q_target - q))  # along the line
        return a

    d = np.array([0.1, -0.05, 0.0, 0.02, 0.0, 0.0, 0.01])
    v = KIN.qd_max * DT
    assert alpha(Q0, Q0 + d, v, np.full(7, 1e3)) == pytest.approx(v[0] / 0.1)  # joint 1 binds
    # the position limits: the step stops at the first limit it meets, along its direction
    q = KIN.q_max - 0.01
    assert alpha(q, q + 0.05, np.full(7, 1.0), np.full(7, 1.0)) == pytest.approx(0.2)
    # acceleration: from rest at most a_step per step
    assert alpha(Q0, Q0 + d, np.full(7, 1.0), np.full(7, 1e-3)) == pytest.approx(1e-3 / 0.1)
    # a non-finite target: no step
    step, a = scaled_step(Q0, np.zeros(7), np.full(7, np.nan), KIN.q_min, KIN.q_max, v, v, 1.0, False)
    assert a == 0.0 and np.all(step == 0.0)


def _guard(**kw):
    g = JointGuard(KIN, Q0, DT, acceleration_limits=np.full(7, 20.0), p_BC=P_BC, **kw)
    sim = Simulator(g)
    c = sim.get_mutable_context()
    g.state_input.FixValue(c, [float(ENABLED)])
    g.q_desired_input.FixValue(c, Q0)
    sim.Initialize()
    return g, sim, c


def _run(g, sim, q_desired, ticks, state=ENABLED):
    c = sim.get_mutable_context()
    g.q_desired_input.FixValue(c, np.asarray(q_desired, dtype=float))
    g.state_input.FixValue(c, [float(state)])
    out = []
    k0 = int(np.floor(sim.get_context().get_time() / DT + 0.5 + 1e-9))  # the next tick
    for k in range(ticks):
        sim.AdvanceTo((k0 + k + 0.5) * DT)  # one tick each, half a period after it
        out.append(g.q_command_output.Eval(sim.get_context()).copy())
    return np.array(out)


def _trocar_configuration(p_BT):
    """The configuration through the trocar with its tip at p_BT, at Q0's roll, arm angle and
    branch."""
    trocar = TrocarConstraint(P_BC)
    tp = trocar.tip_pose(p_BT, trocar.roll(KIN.forward(Q0)[:3, :3]))
    sol = KIN.inverse(tp.X_BT, KIN.arm_angle(Q0), q_near=Q0)
    assert sol.ok
    return sol.q


def test_joint_guard_a_far_target_is_approached_in_scaled_steps_through_the_trocar():
    q_far = _trocar_configuration(KIN.forward(Q0)[:3, 3] + [0.003, 0.002, -0.002])
    g, sim, c = _guard()
    Q = _run(g, sim, q_far, 150)
    steps = np.abs(np.diff(np.vstack([Q0, Q]), axis=0))
    assert np.all(steps <= KIN.qd_max * DT + 1e-12)  # velocity limits, every joint, every step
    # acceleration while speeding up (the arrival is not braked: the station's ramps smooth it)
    moving = np.linalg.norm(Q - q_far, axis=1) > 0.01
    assert np.all(np.abs(np.diff(steps, axis=0))[moving[1:]] <= 20.0 * DT * DT * (1 + 1e-9))
    # one direction for all joints: every command lies on the segment from Q0 to q_far
    u = (q_far - Q0) / np.linalg.norm(q_far - Q0)
    off = (Q - Q0) - ((Q - Q0) @ u)[:, None] * u
    assert np.abs(off).max() < 1e-12
    np.testing.assert_allclose(Q[-1], q_far, atol=1e-9)
    assert rcm_errors(Q, P_BC).max() < 1e-3  # the instrument stays in the trocar


def test_joint_guard_refuses_non_finite_and_holds_the_last_safe_command_not_q0():
    g, sim, c = _guard()
    q1 = _run(g, sim, Q0 + np.full(7, 0.002), 10)[-1]
    Q = _run(g, sim, np.full(7, np.nan), 5)
    np.testing.assert_array_equal(Q, np.tile(q1, (5, 1)))
    assert g.status_output.Eval(sim.get_context())[0] >= 4  # counted: the supervisor faults


def test_joint_guard_max_joint_step_is_enforced():
    target = Q0 + np.full(7, 0.004)
    moved = {}
    for step in (1e-12, 1e-4, 1e9):
        g, sim, c = _guard(max_joint_step=step)
        moved[step] = np.abs(_run(g, sim, target, 3)[-1] - Q0).max()
    assert moved[1e-12] < 1e-11 and moved[1e-4] <= 3e-4 + 1e-12 and moved[1e9] > moved[1e-4]


def test_joint_guard_freezes_outside_enabled():
    g, sim, c = _guard()
    q_far = Q0 + np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    for state in (DISABLED, CLUTCHED, HOLD):
        Q = _run(g, sim, q_far, 10, state)
        assert np.ptp(Q[1:], axis=0).max() == 0.0  # frozen from the tick the guard sees it


def test_joint_guard_limits_tip_speed():
    q_far = _trocar_configuration(KIN.forward(Q0)[:3, 3] + [0.003, 0.002, -0.002])
    g, sim, c = _guard(max_tip_speed=0.01)
    Q = _run(g, sim, q_far, 50)
    tips = np.array([KIN.forward(q)[:3, 3] for q in np.vstack([Q0, Q])])
    assert np.linalg.norm(np.diff(tips, axis=0), axis=1).max() <= 0.01 * DT * 1.02


def test_force_guard_only_in_enabled_finite_and_clamped():
    g = ForceGuard(3.0)
    c = g.CreateDefaultContext()
    g.force_input.FixValue(c, [4.0, 0, 3.0])
    g.state_input.FixValue(c, [ENABLED])
    np.testing.assert_allclose(g.force_output.Eval(c), [2.4, 0, 1.8])
    for state in (DISABLED, CLUTCHED, HOLD, 4, 5):  # every state but ENABLED: no force
        g.state_input.FixValue(c, [float(state)])
        np.testing.assert_array_equal(g.force_output.Eval(c), np.zeros(3))
    g.state_input.FixValue(c, [ENABLED])
    g.force_input.FixValue(c, [np.nan, 0, 0])
    np.testing.assert_array_equal(g.force_output.Eval(c), np.zeros(3))
    with pytest.raises(ValueError):
        ForceGuard(0.0)


def _guarded_commands(resolver, poses, q0):
    """The IK block and the joint guard of the diagram, one reference tick per pose: the guard's
    commands (N, 7) and its scale alpha per tick."""
    from pydrake.math import RigidTransform
    from pydrake.systems.framework import DiagramBuilder

    from vf_drake.systems.inverse_kinematics import InverseKinematicsSystem

    b = DiagramBuilder()
    ik = b.AddSystem(InverseKinematicsSystem(resolver, q0, KIN.arm_angle(q0), period=DT))
    guard = b.AddSystem(JointGuard(KIN, q0, DT, acceleration_limits=np.full(7, 20.0), p_BC=P_BC,
                                   max_rcm_error=0.01))
    b.Connect(ik.q_desired_output, guard.q_desired_input)
    b.ExportInput(ik.X_BT_desired_input, "X")
    diagram = b.Build()
    sim = Simulator(diagram)
    c = sim.get_mutable_context()
    for sys_ in (ik, guard):
        sys_.state_input.FixValue(diagram.GetMutableSubsystemContext(sys_, c), [float(ENABLED)])
    Q, alpha = [], []
    for k, X in enumerate(poses):
        diagram.get_input_port(0).FixValue(sim.get_mutable_context(), RigidTransform(X))
        sim.AdvanceTo((k + 0.5) * DT)
        gc = diagram.GetSubsystemContext(guard, sim.get_context())
        Q.append(guard.q_command_output.Eval(gc).copy())
        alpha.append(guard.status_output.Eval(gc)[1])
    return np.array(Q), np.array(alpha)


def test_the_ik_acceleration_window_keeps_every_guarded_command_on_the_trocar():
    """Issue 12: on a reference that starts at full tip speed, an IK planning only within the
    velocity limits runs ahead of the acceleration-limited guard, whose straight joint-space step
    toward it leaves the trocar; with the acceleration window (`task.make_resolver` gives it) every
    IK step is one the guard passes whole (alpha = 1) and every command keeps the trocar."""
    from vf_drake.redundancy import RedundancyResolver

    trocar = TrocarConstraint(P_BC)
    tip0 = KIN.forward(Q0)[:3, 3]
    t = np.arange(1, 100) * DT
    tips = tip0 + 0.02 * np.column_stack([np.sin(12.0 * t), 1.0 - np.cos(12.0 * t), np.zeros_like(t)])
    roll = trocar.roll(KIN.forward(Q0)[:3, :3])
    poses = [trocar.tip_pose(p, roll).X_BT for p in tips]
    rcm = {}
    for acc in (None, np.full(7, 20.0)):
        res = RedundancyResolver(KIN, "min_space", acceleration_limits=acc)
        Q, alpha = _guarded_commands(res, poses, Q0)
        rcm[acc is None] = rcm_errors(Q, P_BC).max()
        if acc is not None:
            assert alpha[1:].min() > 1.0 - 1e-9  # (the first tick: the guard starts frozen)
    assert rcm[True] > 1e-4  # without it: a chord 0.1 mm or more off the trocar
    assert rcm[False] < 1e-6  # with it: within a micrometre
