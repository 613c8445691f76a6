"""Diagram-level tests in the style of manipulation's station tests: build the real teleoperation
diagram (MultibodyPlant LWR 4+ station included) from a YAML string, drive it, assert."""

import numpy as np
import pytest
from pydrake.systems.framework import EventStatus

from vf_drake.diagram import (
    LOG_CONSTANTS,
    LOG_SIGNALS,
    build_teleop_diagram,
    make_simulator,
    read_log,
)
from vf_drake.fixtures import force_magnitude
from vf_drake.kinematics import Q_MAX
from vf_drake.metrics import compute_metrics, joint_limit_excess, rcm_errors
from vf_drake.redundancy import LIMITS_EMPTY, Q4_LIMIT, VELOCITY
from vf_drake.scenario import load_scenario
from vf_drake.systems.master import ScriptedMaster, to_master_frame
from vf_drake.systems.supervisor import ALIGNING, DISABLED, ENABLED, FAULT, HOLD
from vf_drake.task import make_mapping
from vf_drake.trocar import BUTTON_DEADMAN


def _simulate(scenario, master, duration):
    td = build_teleop_diagram(scenario, master=master)
    sim = make_simulator(td)
    sim.AdvanceTo(duration)
    return td, read_log(td, sim.get_context())


def _master_from_B(scenario, t, p_B, buttons=None):
    mapping = make_mapping(scenario)
    p_M = to_master_frame(mapping, np.asarray(p_B, dtype=float))
    b = np.full(len(t), BUTTON_DEADMAN) if buttons is None else buttons
    return ScriptedMaster(t, p_M, np.zeros(len(t)), b)


@pytest.fixture(scope="module")
def path_run():
    """One run along the whole default path, at the default pace (the 66 s task): the one long
    simulation of the test suite, module-scoped so that several tests read its log."""
    scenario = load_scenario("default")
    td = build_teleop_diagram(scenario, master_kind="path")  # the plain path-tracing master
    sim = make_simulator(td)
    sim.AdvanceTo(scenario.master.duration)
    return td, read_log(td, sim.get_context())


def test_log_has_every_signal_and_constant(path_run):
    td, log = path_run
    n = log["t"].size
    assert n == pytest.approx(td.scenario.master.duration * 1000 + 1, abs=2)  # at the haptic rate
    np.testing.assert_allclose(np.diff(log["t"]), 1e-3, atol=1e-9)
    for name in LOG_SIGNALS:
        assert log[name].shape[0] == n, name
        assert np.all(np.isfinite(log[name].astype(float))), name
    for name in LOG_CONSTANTS:
        assert name in log
    assert log["q_command"].shape == (n, 7) and log["force"].shape == (n, 3)
    assert log["control_points"].shape == (33, 3)


def test_logged_positions_are_in_the_base_frame(path_run):
    """master_position, tip_reference and tip_measured are positions in B: with the path-tracing
    master the master mapped into B is the path, and the reference of eq 1 follows it."""
    td, log = path_run
    task = log["t"] >= td.scenario.master.approach_time + 1.0
    path = log["path"]
    gap = np.array([np.min(np.linalg.norm(path - p, axis=1)) for p in log["master_position"][task]])
    segment = np.max(np.linalg.norm(np.diff(path, axis=0), axis=1))
    assert gap.max() < segment  # on the path's polyline, within one segment of a vertex
    np.testing.assert_allclose(log["tip_reference"][task], log["master_position"][task], atol=1e-3)
    np.testing.assert_allclose(log["tip_measured"][task], log["tip_reference"][task], atol=1e-3)


def test_the_instrument_passes_through_the_trocar_along_the_default_path(path_run):
    td, log = path_run
    rcm = rcm_errors(log["q_measured"], log["trocar"], float(log["tool_length"]))
    assert rcm.max() <= 1e-3
    m = compute_metrics(log)
    assert m["rcm_error_max_mm"] <= 1.0
    assert m["ik_failures"] == 0 and log["ik_ok"].all()
    assert log["state"][0] == DISABLED and set(np.unique(log["state"])) == {DISABLED, ALIGNING, ENABLED}
    assert np.all(log["state"][log["t"] > 0.05] == ENABLED)
    # The scripted master traces the path: the measured tip follows it within a few millimetres.
    assert m["mean_distance_to_path_mm"] < 2.0
    assert m["mean_distance_to_surface_mm"] < 2.0
    track = np.linalg.norm(log["tip_reference"] - log["tip_measured"], axis=1)
    assert np.percentile(track, 99) < 2e-3


def test_logged_force_is_eq9_toward_the_logged_closest_point(path_run):
    td, log = path_run
    d = log["closest_point"] - log["tip_measured"]
    delta = np.linalg.norm(d, axis=1)
    f_max, d_f = float(log["f_max"]), float(log["d_f"])
    expected = force_magnitude(delta, f_max, d_f)[:, None] * d / np.maximum(delta, 1e-12)[:, None]
    np.testing.assert_allclose(log["vf_force"], expected, atol=1e-9)
    assert np.linalg.norm(log["vf_force"], axis=1).max() > 2.0  # the approach from 30 mm above
    # Sent to the master: rotated into M and scaled (engaged throughout this run).
    R_BM = td.mapping.R_BM
    scale = td.scenario.virtual_fixture.force_scale
    engaged = log["state"] == ENABLED
    np.testing.assert_allclose(
        log["force"][engaged], scale * log["vf_force"][engaged] @ R_BM, atol=1e-9
    )
    assert np.all(log["force"][~engaged] == 0.0)
    # The closest point is the surface's: the distance logged is its signed distance.
    np.testing.assert_allclose(np.abs(log["distance_to_surface"]), delta, atol=1e-9)


def test_tip_tracks_a_fixed_reference_within_1mm():
    scenario = load_scenario(data="rates: {reference_hz: 250}")
    start = np.array([0.59, 0.0, 0.31])
    goal = start + [0.01, -0.008, -0.006]
    master = _master_from_B(scenario, [0.0, 0.1, 0.4], [start, start, goal])
    td, log = _simulate(scenario, master, 1.5)
    np.testing.assert_allclose(log["tip_reference"][-1], goal, atol=1e-12)
    steady = log["t"] > 1.2
    err = np.linalg.norm(log["tip_measured"][steady] - goal, axis=1)
    assert err.max() < 1e-3


def test_a_released_deadman_holds_the_slave():
    scenario = load_scenario()
    start = np.array([0.59, 0.0, 0.31])
    t = [0.0, 0.2, 0.21, 0.8]
    p = [start, start, start + [0.02, 0.02, -0.01], start + [0.03, -0.02, -0.01]]
    buttons = np.array([BUTTON_DEADMAN, 0, 0, 0])  # released at 0.2 s, then the master moves
    td, log = _simulate(scenario, _master_from_B(scenario, t, p, buttons), 0.8)
    held = log["t"] > 0.25
    assert np.all(log["state"][held] == DISABLED)
    np.testing.assert_allclose(log["tip_reference"][held], np.broadcast_to(start, (held.sum(), 3)), atol=1e-12)
    assert np.ptp(log["q_command"][held], axis=0).max() < 1e-12
    assert np.linalg.norm(log["tip_measured"][held] - start, axis=1).max() < 1e-3
    # No force on a released master.
    assert np.all(log["force"][held] == 0.0)


def test_an_unreachable_reference_holds_the_last_valid_configuration():
    """The master pushes the tip along +x of B beyond where joint 4 runs out of range, waits, then
    comes back 3 cm. The IK solves up to the boundary, then fails, holds its last joint vector and
    reports why; the trocar block re-registers onto the held configuration (HOLD), so the slave
    waits at the boundary and follows the master's way back at once."""
    scenario = load_scenario()
    start = np.array([0.59, 0.0, 0.30])
    far = start + [0.10, 0.0, 0.0]
    back = far - [0.03, 0.0, 0.0]
    master = _master_from_B(scenario, [0.0, 2.0, 2.4, 3.0], [start, far, far, back])
    td, log = _simulate(scenario, master, 3.3)
    t, ok = log["t"], log["ik_ok"]
    failing = np.flatnonzero(~ok)
    assert failing.size > 0 and ok[0] and ok[-1]
    reasons = set(np.unique(log["ik_reason"][failing]))
    assert reasons <= {Q4_LIMIT, LIMITS_EMPTY, VELOCITY}, reasons
    assert log["ik_failures"][-1] > 0
    assert np.any(log["state"] == HOLD)
    # Held exactly: at a failing sample the command is the one of the sample before.
    for i in failing[:50]:
        np.testing.assert_array_equal(log["q_command"][i], log["q_command"][i - 1])
    assert np.all(np.isfinite(log["q_command"])) and np.all(np.isfinite(log["q_measured"]))
    # The slave stops at the boundary: the reference never runs away beyond the measured tip.
    pushing = (t > 1.5) & (t < 2.4)
    x_wall = log["tip_measured"][pushing, 0].max()
    assert x_wall < far[0] - 0.02
    assert log["tip_reference"][:, 0].max() < x_wall + 1e-3
    waiting = (t > 2.1) & (t < 2.4)
    assert np.ptp(log["tip_measured"][waiting, 0]) < 1e-3
    # The way back is followed relative to the boundary, through the trocar.
    np.testing.assert_allclose(log["tip_reference"][-1, 0], x_wall - 0.03, atol=2e-3)
    assert np.linalg.norm(log["tip_measured"][-1] - log["tip_reference"][-1]) < 2e-3
    assert rcm_errors(log["q_measured"], log["trocar"]).max() < 1e-3


@pytest.mark.parametrize("margin_deg", [0.0, None])
def test_the_measured_arm_stays_within_the_joint_limits_at_an_ik_hold_next_to_one(margin_deg):
    """The master pushes the tip 10 cm along +x of B in 2 s: joint 4 runs into its limit at about
    0.25 rad/s and the IK holds there, its command stopping at once next to the limit. With the
    default safety.joint_margin the command stays that far inside the limits, the station's
    interpolation brakes within them, and the measured arm, which tracks a braking command with a
    small lag, stays within the joint limits; with no margin it passes joint 4's limit."""
    scenario = load_scenario()
    if margin_deg is not None:
        scenario.safety.joint_margin = np.radians(margin_deg)
    margin = scenario.safety.joint_margin
    start = np.array([0.59, 0.0, 0.30])
    master = _master_from_B(scenario, [0.0, 2.0, 3.0], [start, start + [0.10, 0.0, 0.0], start + [0.10, 0.0, 0.0]])
    td, log = _simulate(scenario, master, 3.0)
    q, q_cmd = log["q_measured"], log["q_command"]
    assert np.any(log["state"] == HOLD) and log["ik_failures"][-1] > 0
    assert np.abs(q_cmd).max(axis=0)[3] > Q_MAX[3] - margin - np.radians(0.1)  # the command reached the limit
    assert np.all(np.abs(q_cmd) <= Q_MAX - margin + 1e-12)
    excess, beyond = joint_limit_excess(q)
    if margin > 0:
        assert beyond == 0 and excess < 0.0
        assert compute_metrics(log)["joint_limit_samples_beyond"] == 0
    else:
        assert beyond > 0 and np.argmax(np.abs(q).max(axis=0) - Q_MAX) == 3  # joint 4, by the tracking lag
    assert rcm_errors(q, log["trocar"]).max() < 1e-3


def test_no_vf_sends_no_force_but_logs_eq9():
    scenario = load_scenario()
    td = build_teleop_diagram(scenario, vf_enabled=False, cost="joint_velocity")
    sim = make_simulator(td)
    sim.AdvanceTo(0.3)
    log = read_log(td, sim.get_context())
    assert np.all(log["force"] == 0.0)
    assert np.linalg.norm(log["vf_force"], axis=1).max() > 1.0
    assert td.resolver.cost.name == "joint_velocity"


def test_bad_options_raise_value_error():
    scenario = load_scenario()
    with pytest.raises(ValueError, match="cost"):
        build_teleop_diagram(scenario, cost="fastest")
    with pytest.raises(ValueError, match="master"):
        build_teleop_diagram(scenario, master_kind="replay")
    low = load_scenario(data="trocar: {p_BC: [0.60, 0.0, 0.20]}")  # the trocar under the tissue
    with pytest.raises(ValueError, match="invalid"):
        build_teleop_diagram(low)


def test_warm_up_runs_on_a_throwaway_context():
    """warm_up compiles the kernels on its own context: a simulator made after it starts at t = 0
    with the initial configuration; a hardware diagram is refused (it would command the robot)."""
    from vf_drake.diagram import warm_up

    td = build_teleop_diagram(load_scenario("default"), log=False)
    warm_up(td)
    sim = make_simulator(td)
    assert sim.get_context().get_time() == 0.0
    q = td["station"].GetOutputPort("lwr.position_measured").Eval(
        td["station"].GetMyContextFromRoot(sim.get_context()))
    np.testing.assert_allclose(q, td.q_initial, atol=1e-12)
    td.hardware = True
    with pytest.raises(ValueError, match="hardware"):
        warm_up(td)


@pytest.mark.parametrize("disengage", ["deadman", "fault"])
def test_a_disengagement_latches_the_ik_at_the_measured_joints_and_reengages_from_there(disengage):
    """The deadman released, or a fault (a bad buttons word from the master, cleared later), while
    the arm moves: the IK's command is the measured joints of the disengagement (not its last
    command), constant while disengaged (the clearing too); pressed again, the IK and the guard
    continue from there without a jump or a refusal."""
    scenario = load_scenario()
    start = np.array([0.59, 0.0, 0.31])
    a = np.array([0.02, -0.015, -0.01])
    t = [0.0, 0.05, 0.2, 0.2001, 0.3, 0.45, 0.7]
    p = [start, start, start + 0.6 * a, start + a, start + a, start + a, start + 1.3 * a]
    D = BUTTON_DEADMAN
    # at 0.2 s (the arm moving) released, or a bad buttons word (a fault); pressed at 0.45 s
    buttons = np.array([D, D, D, 0, 0, D, D])
    master = ScriptedMaster(t, to_master_frame(make_mapping(scenario), np.asarray(p)), np.zeros(7),
                            buttons)
    if disengage == "fault":  # a bad buttons word, as from a bad device packet (the script refuses it)
        master._buttons[3] = 1.5
    td = build_teleop_diagram(scenario, master=master, log=False)
    sim = make_simulator(td)
    ik, sup, guard = td["inverse_kinematics"], td["supervisor"], td["joint_guard"]
    station = td["station"]
    rows = []

    def monitor(root):
        rows.append((root.get_time(),
                     sup.state_output.Eval(sup.GetMyContextFromRoot(root))[0],
                     ik.q_desired_output.Eval(ik.GetMyContextFromRoot(root)).copy(),
                     station.GetOutputPort("lwr.position_measured").Eval(
                         station.GetMyContextFromRoot(root)).copy(),
                     guard.q_command_output.Eval(guard.GetMyContextFromRoot(root)).copy(),
                     guard.status_output.Eval(guard.GetMyContextFromRoot(root))[0]))
        return EventStatus.Succeeded()

    sim.set_monitor(monitor)
    sim.AdvanceTo(0.35)
    if disengage == "fault":
        assert sup.state(sup.GetMyContextFromRoot(sim.get_context())) == FAULT
        sup.clear_fault(sup.GetMyContextFromRoot(sim.get_context()))
    sim.AdvanceTo(0.7)
    tt = np.array([r[0] for r in rows])
    state = np.array([r[1] for r in rows])
    q_ik = np.array([r[2] for r in rows])
    q_msr = np.array([r[3] for r in rows])
    q_cmd = np.array([r[4] for r in rows])
    i_off = np.flatnonzero((state != ENABLED) & (tt > 0.1))[0]  # the disengagement
    i_on = np.flatnonzero((state == ENABLED) & (tt > tt[i_off]))[0]  # engaged again
    off = slice(i_off + 6, i_on)  # after the IK's next reference tick
    latched = q_ik[i_off + 6]
    # the IK's command was moving and is now the measured joints read at its first tick outside
    # ENABLED (within a reference period of the disengagement), not its last command
    k = np.flatnonzero(np.abs(q_msr[i_off : i_off + 6] - latched).max(axis=1) < 1e-12)
    assert k.size, "the latched command is no measured joint vector of the disengagement"
    assert np.abs(q_ik[i_off - 1] - latched).max() > 1e-6
    np.testing.assert_array_equal(q_ik[off], np.broadcast_to(latched, q_ik[off].shape))
    assert np.ptp(q_msr[off], axis=0).max() > 1e-7  # the arm settled on while the IK stayed put
    # engaged again: the IK starts from the latched joints, the guard passes every step
    on = slice(i_on, None)
    v_step = td.kinematics.qd_max / scenario.rates.reference_hz
    assert np.all(np.abs(np.diff(q_ik[i_on - 1 :], axis=0)) <= v_step + 1e-12)
    assert np.all(np.abs(np.diff(q_cmd, axis=0)) <= v_step + 1e-12)
    assert rows[-1][5] == 0  # no guard refusal
    assert np.all(state[on] != FAULT)  # no fault
    assert (FAULT in state[i_off:i_on]) == (disengage == "fault")
    assert np.abs(q_cmd[-1] - q_ik[-1]).max() < 1e-3  # the guard caught up with the IK
