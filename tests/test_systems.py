"""Each LeafSystem of vf_drake.systems on its own: fix the inputs, advance, assert on the outputs."""

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from vf_drake.fixtures import GuidanceFixture
from vf_drake.kinematics import IkStatus, LwrKinematics
from vf_drake.redundancy import RedundancyResolver
from vf_drake.scenario import load_scenario
from vf_drake.surface import reconstruct
from vf_drake.systems.forward_kinematics import ForwardKinematicsSystem
from vf_drake.systems.inverse_kinematics import IK_OK, IK_REASONS, InverseKinematicsSystem
from vf_drake.systems.master import ReplayMaster, ScriptedMaster, read_master_csv, write_master_csv
from vf_drake.systems.supervisor import CLUTCHED, DISABLED, ENABLED, FAULT, HOLD
from vf_drake.systems.surface_generator import SurfaceGeneratorSystem
from vf_drake.systems.trocar import TrocarSystem
from vf_drake.systems.virtual_fixture import VirtualFixtureSystem
from vf_drake.task import control_points
from vf_drake.trocar import BUTTON_CLUTCH, BUTTON_DEADMAN, MasterMapping, TrocarConstraint

P_BC = np.array([0.50, 0.0, 0.40])
Q_NEAR = np.array([0.0, 0.298212, 0.0, 1.253933, 0.0, -1.662273, 0.0])


def _run(system, context, t):
    sim = Simulator(system, context)
    sim.Initialize()
    sim.AdvanceTo(t)
    return sim.get_context()


# --- master -------------------------------------------------------------------------------------


def test_scripted_master_interpolates_and_holds_buttons():
    m = ScriptedMaster([0.0, 1.0, 2.0], [[0, 0, 0], [0.01, 0, 0], [0.01, 0.02, 0]], [0, 0.2, 0.2], [1, 1, 3])
    c = m.CreateDefaultContext()
    m.GetInputPort("force").FixValue(c, np.zeros(3))
    c.SetTime(0.5)
    np.testing.assert_allclose(m.GetOutputPort("position").Eval(c), [0.005, 0, 0])
    np.testing.assert_allclose(m.GetOutputPort("psi").Eval(c), [0.1])
    assert m.GetOutputPort("buttons").Eval(c)[0] == 1
    c.SetTime(2.5)
    np.testing.assert_allclose(m.GetOutputPort("position").Eval(c), [0.01, 0.02, 0])
    assert m.GetOutputPort("buttons").Eval(c)[0] == BUTTON_DEADMAN | BUTTON_CLUTCH
    p, psi, b = m.sample(1.5)
    np.testing.assert_allclose(p, [0.01, 0.01, 0])


@pytest.mark.parametrize(
    "args, words",
    [
        (([0, 0], [[0, 0, 0], [1, 0, 0]]), "increasing"),
        (([0, 1], [[0, 0, 0]]), "disagree"),
        (([0, 1], [[0, 0, 0], [np.nan, 0, 0]]), "NaN"),
        (([0, 1], [[0, 0, 0], [0, 0, 0]], None, [1, 0.5]), "whole numbers"),
        (([0, 1], [[0, 0, 0], [0, 0, 0]], None, [1, 1e20]), "whole numbers"),
    ],
)
def test_scripted_master_rejects_bad_samples(args, words):
    with pytest.raises(ValueError, match=words):
        ScriptedMaster(*args)


def test_master_csv_round_trip(tmp_path):
    f = tmp_path / "m.csv"
    t = np.linspace(0, 1, 5)
    p = np.column_stack([t, 2 * t, -t]) * 0.01
    write_master_csv(f, t, p, 0.1 * t, [0, 1, 1, 3, 1])
    t2, p2, psi2, b2 = read_master_csv(f)
    np.testing.assert_allclose(t2, t)
    np.testing.assert_allclose(p2, p)
    np.testing.assert_allclose(b2, [0, 1, 1, 3, 1])
    m = ReplayMaster.from_csv(f)
    assert m.duration == 1.0
    (tmp_path / "bad.csv").write_text("time,x,y,z\n0,0,0,0\n")
    with pytest.raises(ValueError, match="header"):
        ReplayMaster.from_csv(tmp_path / "bad.csv")
    with pytest.raises(ValueError, match="not found"):
        ReplayMaster.from_csv(tmp_path / "missing.csv")


@pytest.mark.parametrize("body, words", [
    ("t,x,y,z,psi,buttons\n0,0,0,0,0,1\n0.1,0,abc,0,0,1\n", r"row 3, column y: not a number: 'abc'"),
    ("t,x,y,z,psi,buttons\n0,0,0,0,0,1e20\n", r"row 2, column buttons: must be a whole number"),
    ("t,x,y,z,psi,buttons\n0,0,0,0,0,1.5\n", r"row 2, column buttons"),
    ("t,x,y,z,psi,buttons\n0,0,0,0,0,-1\n", r"row 2, column buttons"),
    ("t,x,y,z,psi,buttons\n0,0,0,0,0,1\n0.1,0,0,nan,0,1\n", r"row 3, column z: not finite"),
    ("t,x,y,z,psi,buttons\n0,0,0,0,0,1\n0,0,0,0,0,1\n", r"row 3, column t: must increase"),
    ("t,x,y,z,psi,buttons\n0,0,0,0,0\n", r"row 2: 5 values, expected 6"),
])
def test_master_csv_errors_name_the_row_and_column(tmp_path, body, words):
    f = tmp_path / "m.csv"
    f.write_text(body)
    with pytest.raises(ValueError, match=words):
        read_master_csv(f)


def test_master_csv_accepts_a_utf8_bom(tmp_path):
    f = tmp_path / "m.csv"
    f.write_bytes("\ufefft,x,y,z,psi,buttons\r\n0,0.01,0,0,0,1\r\n1,0.02,0,0,0,3\r\n".encode("utf-8"))
    t, p, psi, b = read_master_csv(f)
    np.testing.assert_allclose(p[:, 0], [0.01, 0.02])
    np.testing.assert_array_equal(b, [1, 3])
    f.write_bytes(b"\xff\xfe" + "t,x,y,z,psi,buttons".encode("utf-16-le"))
    with pytest.raises(ValueError, match="not UTF-8"):
        read_master_csv(f)


# --- trocar -------------------------------------------------------------------------------------


def _trocar_system(period=1e-3):
    trocar = TrocarConstraint(P_BC)
    R_BM = np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0.0]])
    mapping = MasterMapping(2.0, R_BM, np.array([0.59, 0.0, 0.30]))
    return TrocarSystem(trocar, mapping, [0.59, 0.0, 0.30], 0.0, period), mapping


def _set_master(sys, c, p_M, state, psi=0.0):
    """The master's command and the supervisor's state."""
    sys.position_input.FixValue(c, np.asarray(p_M, dtype=float))
    sys.psi_input.FixValue(c, [psi])
    sys.state_input.FixValue(c, [float(state)])


def test_trocar_follows_the_master_with_eq1_and_holds_unless_enabled():
    sys, mapping = _trocar_system()
    c = sys.CreateDefaultContext()
    _set_master(sys, c, [0, 0, 0], ENABLED)
    c = _run(sys, c, 0.0105)
    _set_master(sys, c, [0.01, -0.005, 0.002], ENABLED, psi=0.3)
    c = _run(sys, c, 0.0205)
    p = sys.p_BT_desired_output.Eval(c)
    np.testing.assert_allclose(p, mapping.to_slave([0.01, -0.005, 0.002]))
    X = sys.X_BT_desired_output.Eval(c).GetAsMatrix4()
    np.testing.assert_allclose(X, TrocarConstraint(P_BC).tip_pose(p, 0.3).X_BT, atol=1e-12)
    assert sys.status_output.Eval(c)[0] == 0  # nothing refused
    # Disabled (or clutched): the master moves, the reference holds.
    for state in (DISABLED, CLUTCHED):
        _set_master(sys, c, [0.03, 0.02, 0.0], state)
        c = _run(sys, c, c.get_time() + 0.01)
        np.testing.assert_allclose(sys.p_BT_desired_output.Eval(c), p)
    # Enabled again: re-registered, no jump; then relative motion.
    _set_master(sys, c, [0.03, 0.02, 0.0], ENABLED)
    c = _run(sys, c, 0.0505)
    np.testing.assert_allclose(sys.p_BT_desired_output.Eval(c), p, atol=1e-12)
    _set_master(sys, c, [0.031, 0.02, 0.0], ENABLED)
    c = _run(sys, c, 0.0605)
    np.testing.assert_allclose(sys.p_BT_desired_output.Eval(c) - p, mapping.R_BM @ [0.002, 0, 0], atol=1e-12)


def test_trocar_counts_rejected_references():
    sys, mapping = _trocar_system()
    c = sys.CreateDefaultContext()
    _set_master(sys, c, [0, 0, 0], ENABLED)
    c = _run(sys, c, 0.0205)
    _set_master(sys, c, [0, 0.1, 0], ENABLED)  # 0.2 m up in B: above the trocar
    c = _run(sys, c, 0.0305)
    assert sys.status_output.Eval(c)[0] == 10  # refused at each of the 10 ticks, held
    np.testing.assert_allclose(sys.p_BT_desired_output.Eval(c), [0.59, 0, 0.30])
    # A NaN from the master never moves the slave.
    _set_master(sys, c, [np.nan, 0, 0], ENABLED)
    c = _run(sys, c, 0.0405)
    assert np.all(np.isfinite(sys.p_BT_desired_output.Eval(c)))


def test_trocar_limits_the_reference_step():
    trocar = TrocarConstraint(P_BC)
    mapping = MasterMapping(2.0, np.eye(3), np.array([0.59, 0.0, 0.30]))
    sys = TrocarSystem(trocar, mapping, [0.59, 0.0, 0.30], 0.0, 1e-3, max_step=1e-3)
    c = sys.CreateDefaultContext()
    _set_master(sys, c, [0, 0, 0], ENABLED)
    c = _run(sys, c, 0.0005)
    _set_master(sys, c, [0.01, 0, 0], ENABLED)  # a 20 mm jump of the slave reference
    c = _run(sys, c, 0.0055)  # 5 ticks: 5 mm
    np.testing.assert_allclose(sys.p_BT_desired_output.Eval(c), [0.595, 0.0, 0.30], atol=1e-12)
    c = _run(sys, c, 0.0305)
    np.testing.assert_allclose(sys.p_BT_desired_output.Eval(c), [0.61, 0.0, 0.30], atol=1e-12)


def test_trocar_reregisters_onto_the_held_command_in_hold():
    sys, mapping = _trocar_system()
    c = sys.CreateDefaultContext()
    _set_master(sys, c, [0, 0, 0], ENABLED)
    held = np.array([0.60, 0.01, 0.30])
    sys.p_BT_held_input.FixValue(c, held)
    c = _run(sys, c, 0.0105)
    _set_master(sys, c, [0.02, 0, 0], HOLD)  # the supervisor holds (the IK failed)
    c = _run(sys, c, 0.0205)
    np.testing.assert_allclose(sys.p_BT_desired_output.Eval(c), held)
    # Following again: the master's further motion moves the slave relative to the held tip.
    _set_master(sys, c, [0.02, 0, 0], ENABLED)
    c = _run(sys, c, 0.0305)
    _set_master(sys, c, [0.021, 0, 0], ENABLED)
    c = _run(sys, c, 0.0405)
    np.testing.assert_allclose(
        sys.p_BT_desired_output.Eval(c), held + mapping.R_BM @ [0.002, 0, 0], atol=1e-12
    )


def test_trocar_rejects_an_invalid_initial_reference():
    with pytest.raises(ValueError, match="eq \\(1\\)"):
        TrocarSystem(TrocarConstraint(P_BC), MasterMapping(), [0.5, 0.0, 0.6])


# --- inverse kinematics -------------------------------------------------------------------------


def _ik_system():
    kin = LwrKinematics()
    res = RedundancyResolver(kin, "min_space", eps_theta=0.3, elbow_target=(-0.1, 0, 0.7105))
    X0 = TrocarConstraint(P_BC).tip_pose([0.59, 0.0, 0.30]).X_BT
    q0 = res.solve(X0, Q_NEAR, continuous=False).q
    return InverseKinematicsSystem(res, q0, kin.arm_angle(q0), 1 / 250), kin, q0


def test_ik_tracks_a_reachable_pose():
    sys, kin, q0 = _ik_system()
    X = TrocarConstraint(P_BC).tip_pose([0.5902, 0.0001, 0.2999]).X_BT
    c = sys.CreateDefaultContext()
    sys.X_BT_desired_input.FixValue(c, RigidTransform(X))
    c = _run(sys, c, 0.0041)
    q = sys.q_desired_output.Eval(c)
    np.testing.assert_allclose(kin.forward(q), X, atol=1e-9)
    ok, code, failures = sys.status_output.Eval(c)
    assert ok == 1 and code == IK_OK and failures == 0
    assert sys.eta_output.Eval(c)[0] == pytest.approx(kin.arm_angle(q), abs=1e-9)


def test_ik_holds_the_last_valid_configuration_on_failure():
    sys, kin, q0 = _ik_system()
    c = sys.CreateDefaultContext()
    # Unreachable: a tip 1.5 m away (eq 1 would refuse it; the IK must refuse it too).
    X = np.eye(4)
    X[:3, 3] = [1.5, 0.0, 0.3]
    sys.X_BT_desired_input.FixValue(c, RigidTransform(X))
    c = _run(sys, c, 0.0121)
    np.testing.assert_array_equal(sys.q_desired_output.Eval(c), q0)
    ok, code, failures = sys.status_output.Eval(c)
    assert ok == 0 and failures == 4  # ticks at 0, 4, 8, 12 ms
    sol = sys._resolver.solve(X, q0)  # the block reports the resolver's own code, as a number
    assert not sol.ok and code == sol.code != IK_OK and IK_REASONS[int(code)] == sol.reason


def test_ik_recovers_after_a_hold_by_stepping_toward_the_target():
    """A target 25 mm (about 30 ticks at the velocity limits) from the held configuration: the block
    steps toward it within the velocity limits, keeping the trocar (approach), reports not ok while
    it catches up, then tracks it exactly; a resolver without approach holds instead."""
    sys, kin, q0 = _ik_system()
    trocar = TrocarConstraint(P_BC)
    X = trocar.tip_pose([0.59, 0.025, 0.30], 0.2).X_BT
    assert not sys._resolver.solve(X, q0).ok  # beyond one tick
    c = sys.CreateDefaultContext()
    sys.X_BT_desired_input.FixValue(c, RigidTransform(X))
    simulator = Simulator(sys, c)
    q, qs, oks = q0, [], []
    dq = sys._resolver._dq
    for k in range(1, 80):
        simulator.AdvanceTo(k / 250 - 1e-6)
        q_new = sys.q_desired_output.Eval(c).copy()
        assert np.all(np.abs(q_new - q) <= dq * (1 + 1e-9)) and kin.within_limits(q_new)
        Xq = kin.forward(q_new)
        assert np.linalg.norm(np.cross(P_BC - Xq[:3, 3], Xq[:3, 2])) < 1e-9  # on the trocar's axis
        oks.append(sys.status_output.Eval(c)[0] == 1)
        qs.append(q_new)
        q = q_new
    first = oks.index(True)
    assert 5 < first < 70 and all(oks[first:])
    assert not np.array_equal(qs[0], q0)  # it moved from the first tick on
    np.testing.assert_allclose(kin.forward(q), X, atol=1e-9)
    assert sys.status_output.Eval(c)[2] == first  # the catching-up ticks are counted

    class SolveOnly:  # no approach: the block holds q_previous, as before
        def __init__(self, res):
            self.solve = res.solve

    held = InverseKinematicsSystem(SolveOnly(sys._resolver), q0)
    q_h, eta_h, ok_h, _ = held.solve(X, q0)
    assert not ok_h and eta_h is None and np.array_equal(q_h, q0)


def test_ik_outside_enabled_latches_once_onto_the_measured_joints():
    sys, kin, q0 = _ik_system()
    X = TrocarConstraint(P_BC).tip_pose([0.5902, 0.0001, 0.2999]).X_BT
    c = sys.CreateDefaultContext()
    sys.X_BT_desired_input.FixValue(c, RigidTransform(X))
    sys.state_input.FixValue(c, [float(DISABLED)])
    # unconnected q_measured: frozen at the last command, as before
    c = _run(sys, c, 0.0121)
    np.testing.assert_array_equal(sys.q_desired_output.Eval(c), q0)
    q_m = q0 + 0.002
    sys.q_measured_input.FixValue(c, q_m)
    c = _run(sys, c, 0.0241)
    np.testing.assert_array_equal(sys.q_desired_output.Eval(c), q_m)
    assert sys.eta_output.Eval(c)[0] == pytest.approx(kin.arm_angle(q_m), abs=1e-12)
    ok, code, failures = sys.status_output.Eval(c)
    assert ok == 1 and code == IkStatus.MEASURED_HOLD and failures == 0
    sys.q_measured_input.FixValue(c, q0 + 0.004)  # latched, never following the measurement
    c = _run(sys, c, 0.0401)
    np.testing.assert_array_equal(sys.q_desired_output.Eval(c), q_m)
    sys.state_input.FixValue(c, [float(ENABLED)])  # engaged: the IK runs from the latched joints
    c = _run(sys, c, 0.0441)
    q = sys.q_desired_output.Eval(c)
    assert not np.array_equal(q, q_m) and np.abs(q - q_m).max() <= kin.qd_max.max() / 250 + 1e-12
    assert sys.status_output.Eval(c)[1] != IkStatus.MEASURED_HOLD
    sys.state_input.FixValue(c, [float(HOLD)])  # still engaged: frozen at the last command
    c = _run(sys, c, 0.0521)
    np.testing.assert_array_equal(sys.q_desired_output.Eval(c), q)
    sys.state_input.FixValue(c, [float(FAULT)])  # the next disengagement latches again
    c = _run(sys, c, 0.0601)
    np.testing.assert_array_equal(sys.q_desired_output.Eval(c), q0 + 0.004)


def test_ik_never_outputs_nan():
    sys, kin, q0 = _ik_system()
    q, eta, ok, code = sys.solve(np.full((4, 4), np.nan), q0)
    assert not ok and code == IkStatus.INVALID_POSE
    np.testing.assert_array_equal(q, q0)

    class Broken:
        def solve(self, X, q):
            return type("S", (), {"q": np.full(7, np.nan), "ok": True, "reason": "", "eta": 0.0})()

    broken = InverseKinematicsSystem(Broken(), q0)
    q, eta, ok, code = broken.solve(np.eye(4), q0)
    assert not ok and code == IkStatus.NOT_FINITE and np.all(np.isfinite(q))


# --- forward kinematics, surface generator, virtual fixture, safety -----------------------------


def test_forward_kinematics_matches_the_core():
    kin = LwrKinematics()
    sys = ForwardKinematicsSystem(kin)
    c = sys.CreateDefaultContext()
    q = Q_NEAR + 0.1
    sys.q_measured_input.FixValue(c, q)
    np.testing.assert_allclose(sys.tip_pose_measured_output.Eval(c).GetAsMatrix4(), kin.forward(q))
    np.testing.assert_allclose(sys.p_BT_measured_output.Eval(c), kin.forward(q)[:3, 3])
    np.testing.assert_allclose(sys.p_BF_measured_output.Eval(c), kin.points(q).flange)


@pytest.fixture(scope="module")
def surface():
    return reconstruct(control_points(load_scenario("default")))


def test_surface_generator_closest_point_with_warm_start(surface):
    sys = SurfaceGeneratorSystem(surface, 1e-3)
    c = sys.CreateDefaultContext()
    p = np.array([0.58, 0.01, 0.31])
    sys.p_BT_input.FixValue(c, p)
    c = _run(sys, c, 0.0025)
    cp = surface.closest_point(p)
    np.testing.assert_allclose(sys.closest_point_output.Eval(c), cp.point, atol=1e-9)
    assert sys.distance_output.Eval(c)[0] == pytest.approx(cp.signed_distance, abs=1e-9)
    assert sys.distance_output.Eval(c)[0] > 0  # above the tissue
    np.testing.assert_allclose(sys.normal_output.Eval(c), cp.normal, atol=1e-9)
    np.testing.assert_allclose(sys.tip_position_output.Eval(c), p)
    assert sys.inside_output.Eval(c)[0] == 1 and sys.ok_output.Eval(c)[0] == 1
    # A NaN tip keeps the last answer and reports it.
    sys.p_BT_input.FixValue(c, [np.nan, 0, 0])
    c = _run(sys, c, 0.0045)
    assert sys.ok_output.Eval(c)[0] == 0
    np.testing.assert_allclose(sys.closest_point_output.Eval(c), cp.point, atol=1e-9)


def test_virtual_fixture_is_eq9_rotated_and_scaled():
    R_BM = np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0.0]])
    mapping = MasterMapping(2.0, R_BM, np.zeros(3))
    fixture = GuidanceFixture(4.0, 0.04)
    sys = VirtualFixtureSystem(fixture, mapping, force_scale=0.5)
    c = sys.CreateDefaultContext()
    p, cp = np.array([0.6, 0.0, 0.32]), np.array([0.6, 0.0, 0.29])
    sys.p_BT_input.FixValue(c, p)
    sys.closest_point_input.FixValue(c, cp)
    f_B = sys.force_B_output.Eval(c)
    delta = 0.03
    expected = 4 * 0.04**3 * 4.0 * delta / (3 * 0.04**4 + delta**4) * np.array([0, 0, -1.0])
    np.testing.assert_allclose(f_B, expected, atol=1e-12)
    np.testing.assert_allclose(sys.force_output.Eval(c), 0.5 * R_BM.T @ expected, atol=1e-12)
    off = VirtualFixtureSystem(fixture, mapping, enabled=False)
    c = off.CreateDefaultContext()
    off.p_BT_input.FixValue(c, p)
    off.closest_point_input.FixValue(c, cp)
    np.testing.assert_allclose(off.force_B_output.Eval(c), expected, atol=1e-12)
    np.testing.assert_array_equal(off.force_output.Eval(c), np.zeros(3))
    off.p_BT_input.FixValue(c, [np.nan, 0, 0])
    np.testing.assert_array_equal(off.force_B_output.Eval(c), np.zeros(3))
