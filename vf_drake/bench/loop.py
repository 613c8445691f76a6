"""Per-tick cost of the force path (measured pose -> closest point -> force) and of the IK tick.

Measured along the default path with the scripted master's motion, twice each: the core calls alone
(kinematics, surface, fixtures, trocar, redundancy), and one tick of the LeafSystems as the
Simulator runs them (a discrete update of the surface generator from the measured joints, then the
force through the virtual fixture and the force guard; the IK block's update from the trocar's
pose). Median and p99 over every tick; the target of the force path is p99 <= 250 us (1 kHz with
margin).
"""

from __future__ import annotations

import numpy as np

from vf_drake.bench import Timing, print_table, time_calls
from vf_drake.fixtures import GuidanceFixture
from vf_drake.scenario import load_scenario
from vf_drake.surface import reconstruct
from vf_drake.systems.forward_kinematics import ForwardKinematicsSystem
from vf_drake.systems.inverse_kinematics import InverseKinematicsSystem
from vf_drake.systems.guard import ForceGuard
from vf_drake.systems.surface_generator import SurfaceGeneratorSystem
from vf_drake.systems.supervisor import ENABLED
from vf_drake.systems.virtual_fixture import VirtualFixtureSystem
from vf_drake.task import control_points, make_mapping, make_resolver, scripted_path_motion


FORCE_PATH_TARGET_US = 250.0


def _path_samples(scenario, ticks):
    """Joint vectors and tip poses at `ticks` reference samples along the scripted task."""
    kin = make_kinematics(scenario)
    trocar = make_trocar(scenario)
    res = make_resolver(scenario, kin)
    t, p = scripted_path_motion(scenario)
    # Consecutive reference ticks from the start of the path (the IK warm-starts from the last).
    ts = np.minimum(scenario.master.approach_time + np.arange(ticks) / scenario.rates.reference_hz, t[-1])
    P = np.column_stack([np.interp(ts, t, p[:, i]) for i in range(3)])
    X = [trocar.tip_pose(x).X_BT for x in P]
    q = res.solve(X[0], np.asarray(scenario.robot.seed_q), continuous=False).q
    Q = [q]
    for Xi in X[1:]:
        sol = res.solve(Xi, Q[-1])
        Q.append(sol.q if sol.ok else Q[-1])
    # The measured tip hovers above the path, 0-40 mm, so that the force is not zero.
    lift = 0.02 + 0.02 * np.sin(2 * np.pi * ts / 5.0)  # smooth, 0-40 mm above the path
    return kin, trocar, res, np.asarray(Q), X, P, lift


def run(*, ticks: int = 4000, scenario: str = "default") -> dict:
    """Time one tick of each block of the control loop, `ticks` ticks along the scenario's path."""
    from pydrake.math import RigidTransform
    from pydrake.systems.framework import DiagramBuilder

    if ticks < 10:
        raise ValueError("--ticks must be at least 10")
    s = load_scenario(scenario)
    kin, trocar, res, Q, X, P, lift = _path_samples(s, ticks)
    surface = reconstruct(control_points(s))
    vf = s.virtual_fixture
    fixture = GuidanceFixture(vf.f_max, vf.d_f)
    mapping = make_mapping(s)

    # --- core calls, as the blocks make them -------------------------------------------------
    tips = P + lift[:, None] * np.array([0.0, 0.0, 1.0])
    # Joint vectors whose tip is lifted: the IK of the lifted tip through the trocar.
    Q_lift = []
    for i, p in enumerate(tips):
        sol = res.solve(trocar.tip_pose(p).X_BT, Q[i], continuous=False)
        Q_lift.append(sol.q if sol.ok else Q[i])
    Q_lift = np.asarray(Q_lift)
    state = {"hint": None}

    def force_path_core(q):
        p = kin.forward(q)[:3, 3]
        cp = surface.closest_point(p, state["hint"])
        state["hint"] = cp.hint
        f_B = fixture.force(p, cp.point)
        return mapping.force_to_master(f_B, vf.force_scale)

    core = time_calls("force path, core calls", force_path_core, [(q,) for q in Q_lift])
    state["hint"] = None
    fk_t = time_calls("  forward kinematics", kin.forward, [(q,) for q in Q_lift])
    cp_list = []

    def closest(p):
        cp = surface.closest_point(p, state["hint"])
        state["hint"] = cp.hint
        cp_list.append(cp.point)
        return cp

    cp_t = time_calls("  closest point (warm start)", closest, [(p,) for p in tips], warmup=0)
    f_t = time_calls("  eq (9) force", fixture.force, [(p, c) for p, c in zip(tips, cp_list)])

    # --- the LeafSystems, one tick as the Simulator runs it ----------------------------------
    builder = DiagramBuilder()
    fk = builder.AddSystem(ForwardKinematicsSystem(kin))
    sg = builder.AddSystem(SurfaceGeneratorSystem(surface, 1.0 / s.rates.haptic_hz, tips[0]))
    vfs = builder.AddSystem(VirtualFixtureSystem(fixture, mapping, vf.force_scale, True))
    guard = builder.AddSystem(ForceGuard(s.safety.max_force))
    builder.Connect(fk.p_BT_measured_output, sg.p_BT_input)
    builder.Connect(sg.tip_position_output, vfs.p_BT_input)
    builder.Connect(sg.closest_point_output, vfs.closest_point_input)
    builder.Connect(vfs.force_output, guard.force_input)
    builder.ExportInput(fk.q_measured_input, "q_measured")
    builder.ExportInput(guard.state_input, "state")
    builder.ExportOutput(guard.force_output, "force")
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    q_port = diagram.get_input_port(0)
    diagram.get_input_port(1).FixValue(ctx, [float(ENABLED)])
    force_port = diagram.get_output_port(0)
    xd = diagram.AllocateDiscreteVariables()

    def force_path_systems(q):
        q_port.FixValue(ctx, q)
        diagram.CalcForcedDiscreteVariableUpdate(ctx, xd)
        ctx.SetDiscreteState(xd)
        return force_port.Eval(ctx)

    systems = time_calls("force path, LeafSystems tick", force_path_systems, [(q,) for q in Q_lift])

    # --- the IK tick ---------------------------------------------------------------------------
    prev = {"q": Q[0]}

    def ik_core(Xi):
        sol = res.solve(Xi, prev["q"])
        if sol.ok:
            prev["q"] = sol.q
        return sol

    ik_t = time_calls("IK tick, resolver.solve", ik_core, [(Xi,) for Xi in X], warmup=0)
    tp_t = time_calls("trocar eq (1)", trocar.tip_pose, [(p,) for p in P])
    ik_sys = InverseKinematicsSystem(res, Q[0], kin.arm_angle(Q[0]), 1.0 / s.rates.reference_hz)
    ictx = ik_sys.CreateDefaultContext()
    ixd = ik_sys.AllocateDiscreteVariables()

    def ik_system(Xi):
        ik_sys.X_BT_desired_input.FixValue(ictx, RigidTransform(Xi))
        ik_sys.CalcForcedDiscreteVariableUpdate(ictx, ixd)
        ictx.SetDiscreteState(ixd)

    ik_sys_t = time_calls("IK tick, LeafSystem", ik_system, [(Xi,) for Xi in X], warmup=0)
    ik_ok = float(ik_sys.status_output.Eval(ictx)[0])
    ik_failures = int(ik_sys.status_output.Eval(ictx)[2])

    timings = [core, fk_t, cp_t, f_t, systems, ik_t, tp_t, ik_sys_t]
    print_table(f"vf-drake bench loop: {ticks} ticks along the {s.name} path", timings)
    ok = systems.p99 * 1e6 <= FORCE_PATH_TARGET_US
    print(f"\n  force path p99 {systems.p99 * 1e6:.1f} us (LeafSystems), target <= "
          f"{FORCE_PATH_TARGET_US:.0f} us: {'met' if ok else 'NOT met'}")
    print(f"  IK block: {ik_failures} failures in {len(X)} ticks (last ok: {bool(ik_ok)})")
    out = {t.name.strip(): t.as_dict() for t in timings}
    out["force_path_p99_us"] = systems.p99 * 1e6
    out["force_path_median_us"] = systems.median * 1e6
    out["ik_tick_p99_us"] = ik_sys_t.p99 * 1e6
    out["ik_tick_median_us"] = ik_sys_t.median * 1e6
    out["force_path_target_met"] = bool(ok)
    out["ik_failures"] = ik_failures
    return out


__all__ = ["run", "Timing"]
