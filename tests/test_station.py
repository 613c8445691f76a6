"""The station: ports, gravity-compensated holding, step tracking, torque limits, KRC-like
interpolation, the tip pose, contact with the tissue."""


import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed
from pydrake.geometry import Meshcat, Role
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from vf_drake import models
from vf_drake.kinematics import Q0_DEFAULT, QD_MAX, TAU_MAX, LwrKinematics
from vf_drake.scenario import Scenario, load_scenario
from vf_drake.station import (
    PORT_NAMES,
    StationConfig,
    make_plant_for_control,
    make_station,
    set_station_positions,
)

CONTROLLERS = ["inverse_dynamics", "joint_impedance"]
Q0 = np.array(StationConfig().q0)
DQ = np.array([0.05, -0.05, 0.05, 0.05, -0.05, 0.05, 0.05])


def _ports(system):
    ins = [system.get_input_port(i).get_name() for i in range(system.num_input_ports())]
    outs = [system.get_output_port(i).get_name() for i in range(system.num_output_ports())]
    return ins, outs


def _run(config, reference, t_final, log=("lwr.position_commanded", "lwr.torque_measured")):
    """Simulate the station with lwr.position fixed to `reference`; returns (station, context,
    {port: logged data (7, N)}, logged times)."""
    builder = DiagramBuilder()
    station = builder.AddSystem(make_station(config))
    sinks = {name: LogVectorOutput(station.GetOutputPort(name), builder, publish_period=0.001)
             for name in log}
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    station_context = station.GetMyMutableContextFromRoot(context)
    station.GetInputPort("lwr.position").FixValue(station_context, reference)
    simulator.AdvanceTo(t_final)
    data = {n: s.FindLog(context).data() for n, s in sinks.items()}
    times = next(iter(sinks.values())).FindLog(context).sample_times()
    return station, station_context, data, times


def test_ports_and_actuators():
    """The port names (their sizes and types are the station's contract, tests/test_contracts.py),
    the plant, and the tip pose of q0."""
    station = make_station(StationConfig())
    ins, outs = _ports(station)
    assert ins == ["lwr.position"]
    assert sorted(ins + outs) == sorted(PORT_NAMES)
    plant = station.GetSubsystemByName("plant")
    assert plant.num_actuators() == 7
    assert plant.num_positions() == 7
    assert plant.time_step() == pytest.approx(0.001)
    for name in (models.SCENE_MODEL, models.INSTRUMENT_MODEL, models.LWR_MODEL):
        assert plant.HasModelInstanceNamed(name)
    context = station.CreateDefaultContext()
    X = station.GetOutputPort("lwr.tip_pose_measured").Eval(context)
    plant_context = plant.GetMyContextFromRoot(context)
    X_BT = plant.CalcRelativeTransform(plant_context, models.base_frame(plant), models.tip_frame(plant))
    np.testing.assert_allclose(X.GetAsMatrix4(), X_BT.GetAsMatrix4(), atol=1e-9)  # the plant's tip frame


def _built_from(station):
    """(plant time step [s], reference period [s], X_WB translation, controller subsystems) of a
    built simulated station, read from its systems."""
    plant = station.GetSubsystemByName("plant")
    context = plant.CreateDefaultContext()
    planner = station.GetSubsystemByName("reference_interpolator").GetSubsystemByName("ramp_planner")
    period = planner.GetUniquePeriodicDiscreteUpdateAttribute().period_sec()
    p_WB = models.base_frame(plant).CalcPoseInWorld(context).translation()
    controllers = {n for n in ("pid", "controller", "gravity_compensation") if station.HasSubsystemNamed(n)}
    return plant.time_step(), period, p_WB, controllers


def test_config_from_yaml_the_driver_by_its_type():
    config = yaml_load_typed(schema=StationConfig, data="""
reference_hz: 500.0
base_xyz: [0.1, 0.0, 0.0]
driver: !JointImpedanceDriver {stiffness: [1000, 1000, 800, 800, 300, 100, 100]}
""")
    assert config.joint_driver().stiffness[0] == 1000.0 and config.q0 == list(Q0_DEFAULT)
    station = make_station(config)
    h, period, p_WB, controllers = _built_from(station)
    assert (h, period, controllers) == (0.001, 0.002, {"gravity_compensation"})
    np.testing.assert_allclose(p_WB, [0.1, 0.0, 0.0], atol=1e-15)
    X = station.GetOutputPort("lwr.tip_pose_measured").Eval(station.CreateDefaultContext())
    np.testing.assert_allclose(X.GetAsMatrix4(), LwrKinematics().forward(Q0_DEFAULT), atol=1e-12)
    # the older spelling builds the same controller; both together are refused
    older = yaml_load_typed(schema=StationConfig, data="controller: joint_impedance")
    assert _built_from(make_station(older))[3] == {"gravity_compensation"}
    assert _built_from(make_station(StationConfig()))[3] == {"pid", "controller"}
    with pytest.raises(ValueError, match="station.driver and the older station.controller"):
        make_station(StationConfig(controller="joint_impedance", driver=config.driver))


def test_a_scenarios_station_takes_step_rate_and_base_from_their_homes():
    s = load_scenario(data="plant_config: {time_step: 0.0005}\nrates: {reference_hz: 500}\n"
                           "robot: {p_WB: [0.1, 0.0, 0.0]}\n")
    h, period, p_WB, _ = _built_from(make_station(s))
    assert (h, period) == (0.0005, 0.002)
    np.testing.assert_allclose(p_WB, [0.1, 0.0, 0.0], atol=1e-15)
    # the older keys land in their homes; a contradiction is refused naming both
    old = load_scenario(data="rates: {plant_time_step: 0.0005}\nstation: {base_xyz: [0.1, 0, 0]}\n")
    assert old.plant_config.time_step == 0.0005 and old.robot.p_WB == [0.1, 0.0, 0.0]
    assert old.rates.plant_time_step is None and old.station.base_xyz is None
    with pytest.raises(ValueError, match=r"rates.plant_time_step .* plant_config.time_step"):
        load_scenario(data="rates: {plant_time_step: 0.0005}\nplant_config: {time_step: 0.001}\n")
    with pytest.raises(ValueError, match=r"station.base_xyz = \[0.1, 0.0, 0.0\] disagrees with robot.p_WB"):
        make_station(Scenario(station=StationConfig(base_xyz=[0.1, 0.0, 0.0])))


@pytest.mark.parametrize("bad", [
    dict(controller="pid"), dict(q0=[0.0] * 6), dict(time_step=0.0), dict(reference_hz=2000.0),
    dict(base_rpy_deg=[0, float("nan"), 0]),
])
def test_invalid_config_raises(bad):
    with pytest.raises(ValueError):
        make_station(StationConfig(**bad))


def test_default_q0_through_the_trocar():
    """q0 puts the instrument through the scene's trocar, tip below it, pointing down."""
    X = LwrKinematics().forward(Q0)
    p, z = X[:3, 3], X[:3, 2]
    w = models.default_trocar() - p
    assert np.linalg.norm(w - (w @ z) * z) < 1e-5
    assert z[2] < -0.5
    assert models.TISSUE_HEIGHT + 0.02 < p[2] < models.DEFAULT_TROCAR_P_BC[2] - 0.05


def test_control_plant_matches_kinematics():
    plant = make_plant_for_control()
    assert plant.num_positions() == 7 and not plant.HasModelInstanceNamed(models.SCENE_MODEL)
    context = plant.CreateDefaultContext()
    kin = LwrKinematics()
    rng = np.random.default_rng(0)
    for q in [Q0, *rng.uniform(-1.5, 1.5, (5, 7))]:
        plant.SetPositions(context, q)
        X = plant.CalcRelativeTransform(context, models.base_frame(plant), models.tip_frame(plant))
        assert np.allclose(X.GetAsMatrix4(), kin.forward(q), atol=1e-9)
    assert np.allclose(plant.GetVelocityUpperLimits(), QD_MAX)
    assert np.allclose(plant.GetEffortUpperLimits(), TAU_MAX)


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_holds_q0_against_gravity(controller):
    station, context, data, _ = _run(StationConfig(controller=controller), Q0, 1.0)
    q = station.GetOutputPort("lwr.position_measured").Eval(context)
    assert np.abs(q - Q0).max() < 1e-3
    p = station.GetOutputPort("lwr.tip_pose_measured").Eval(context).translation()
    assert np.linalg.norm(p - LwrKinematics().forward(Q0)[:3, 3]) < 1e-3
    assert np.all(np.abs(data["lwr.position_commanded"] - Q0[:, None]) < 1e-12)


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_step_tracked_within_limits(controller):
    q1 = Q0 + DQ
    station, context, data, t = _run(StationConfig(controller=controller), q1, 1.5)
    q = station.GetOutputPort("lwr.position_measured").Eval(context)
    assert np.abs(q - q1).max() < 1e-3
    v = station.GetOutputPort("lwr.velocity_estimated").Eval(context)
    assert np.abs(v).max() < 1e-2
    tau = data["lwr.torque_measured"]
    effort = make_plant_for_control().GetEffortUpperLimits()
    assert np.all(np.abs(tau) < 0.99 * effort[:, None])  # never saturated
    # the commanded position ramps to the step at most at the velocity limits
    steps = np.abs(np.diff(data["lwr.position_commanded"], axis=1))
    assert np.all(steps <= QD_MAX[:, None] * 0.001 + 1e-12)


def test_interpolation_continuous_and_rate_limited():
    """A reference that jumps far is ramped within the velocity and acceleration limits, all joints
    together along the straight line to it (the binding joint at its limit), continuously at the
    plant rate, and reaches it."""
    config = StationConfig(add_scene=False)
    q_far = Q0 + 0.7 * np.sign(DQ)
    station, context, data, t = _run(config, q_far, 0.8, log=("lwr.position_commanded",))
    cmd = data["lwr.position_commanded"]
    steps = np.abs(np.diff(cmd, axis=1))
    assert np.all(steps <= QD_MAX[:, None] * 0.001 + 1e-12)
    assert np.isclose((steps / (QD_MAX[:, None] * 0.001)).max(), 1.0, rtol=1e-6)  # at the limit
    # along the line from Q0 to q_far: the joints are synchronised, not each at its own speed
    u = (q_far - Q0) / np.linalg.norm(q_far - Q0)
    d = cmd - Q0[:, None]
    assert np.abs(d - np.outer(u, u @ d)).max() < 1e-9
    velocity = np.diff(cmd, axis=1) / 0.001
    a_max = np.array(config.acceleration_limits)
    assert np.all(np.abs(np.diff(velocity, axis=1)) <= a_max[:, None] * 0.004 + 1e-9)
    assert np.allclose(cmd[:, -1], q_far, atol=1e-12)  # and arrives
    q = station.GetOutputPort("lwr.position_measured").Eval(context)
    assert np.abs(q - q_far).max() < 1e-3


def test_hard_stops_beyond_the_software_limits():
    """The plant's joint limits (the hard stops SAP enforces) are joint_stop_margin_deg beyond the
    model's (the guard's) limits; a bad margin is refused."""
    kin = LwrKinematics()
    for margin in (1.0, 0.0):
        plant = make_station(StationConfig(joint_stop_margin_deg=margin)).GetSubsystemByName("plant")
        arm = plant.GetModelInstanceByName(models.LWR_MODEL)
        lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
        idx = [plant.get_joint(i).position_start() for i in plant.GetJointIndices(arm)
               if plant.get_joint(i).num_positions() == 1]
        np.testing.assert_allclose(lo[idx], kin.q_min - np.radians(margin), rtol=0, atol=1e-12)
        np.testing.assert_allclose(hi[idx], kin.q_max + np.radians(margin), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="joint_stop_margin_deg"):
        make_station(StationConfig(joint_stop_margin_deg=-1.0))


def test_the_interpolation_stays_joint_margin_inside_the_limits():
    """The interpolated command stays station.joint_margin inside the joint limits (a scenario's
    safety.joint_margin, the guard's), even for a reference at the limit; a bad margin is refused."""
    kin = LwrKinematics()
    s = load_scenario(data="safety: {joint_margin: 0.01}\n")
    assert s.station_config().joint_margin == 0.01
    station = make_station(s)
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    q = np.asarray(s.station_config().q0, dtype=float)
    q[6] = kin.q_max[6] - 0.1
    set_station_positions(station, context, q)
    q[6] = kin.q_max[6]
    station.GetInputPort("lwr.position").FixValue(context, q)
    simulator.AdvanceTo(0.4)
    q = station.GetOutputPort("lwr.position_commanded").Eval(context)
    assert q[6] == pytest.approx(kin.q_max[6] - 0.01, abs=1e-9)
    with pytest.raises(ValueError, match="joint_margin"):
        make_station(StationConfig(joint_margin=-0.1))


def test_only_the_instrument_and_the_tissue_have_proximity_geometry():
    """The contact the station can have: the instrument on the tissue (the rest touches nothing)."""
    station = make_station(StationConfig())
    plant, scene_graph = station.GetSubsystemByName("plant"), station.GetSubsystemByName("scene_graph")
    inspector = scene_graph.model_inspector()
    owner = {g: plant.GetModelInstanceName(plant.GetBodyFromFrameId(inspector.GetFrameId(g)).model_instance())
             for g in inspector.GetAllGeometryIds(Role.kProximity)}
    assert set(owner.values()) == {models.INSTRUMENT_MODEL, models.SCENE_MODEL}
    tissue = [g for g, model in owner.items() if model == models.SCENE_MODEL]
    assert [inspector.GetName(g).split("::")[-1] for g in tissue] == ["tissue"]


def test_reference_period_must_be_whole_plant_steps():
    with pytest.raises(ValueError, match="whole number of plant steps"):
        make_station(StationConfig(reference_hz=300.0))


def test_instrument_on_the_tissue_does_not_explode():
    """Commanded 1 cm into the tissue: one soft contact, bounded force, at rest."""
    kin = LwrKinematics()
    X = kin.forward(Q0)
    depth = (X[2, 3] - models.TISSUE_HEIGHT + 0.01) / -X[2, 2]
    X[:3, 3] += depth * X[:3, 2]
    sol = kin.inverse(X, kin.arm_angle(Q0), q_near=Q0)
    assert sol.ok
    for controller in CONTROLLERS:
        station, context, data, _ = _run(StationConfig(controller=controller), sol.q, 1.5)
        contacts = station.GetOutputPort("contact_results").Eval(context)
        assert contacts.num_point_pair_contacts() + contacts.num_hydroelastic_contacts() >= 1
        v = station.GetOutputPort("lwr.velocity_estimated").Eval(context)
        assert np.all(np.isfinite(v)) and np.abs(v).max() < 1e-2
        for i in range(contacts.num_point_pair_contacts()):
            assert np.linalg.norm(contacts.point_pair_contact_info(i).contact_force()) < 50.0
        assert np.all(np.isfinite(data["lwr.torque_measured"]))


def test_set_station_positions_starts_at_rest_elsewhere():
    q1 = Q0 + DQ
    station = make_station(StationConfig())
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    set_station_positions(station, context, q1)
    station.GetInputPort("lwr.position").FixValue(context, q1)
    assert np.allclose(station.GetOutputPort("lwr.position_commanded").Eval(context), q1)
    simulator.AdvanceTo(0.5)
    q = station.GetOutputPort("lwr.position_measured").Eval(context)
    assert np.abs(q - q1).max() < 1e-6


def test_no_contact_at_q0_through_the_phantom():
    """The instrument passes the phantom's port: no contact at all at the default pose."""
    station, context, _, _ = _run(StationConfig(), Q0, 0.1)
    contacts = station.GetOutputPort("contact_results").Eval(context)
    assert contacts.num_point_pair_contacts() == 0
    assert contacts.num_hydroelastic_contacts() == 0


def test_with_meshcat_no_browser():
    meshcat = Meshcat()
    station = make_station(StationConfig(), meshcat=meshcat)
    simulator = Simulator(station)
    station.GetInputPort("lwr.position").FixValue(simulator.get_mutable_context(), Q0)
    simulator.AdvanceTo(0.05)
    station.ForcedPublish(simulator.get_context())
    assert meshcat.HasPath("/drake/illustration")


def test_the_compliant_cannula_pushes_the_instrument_back_onto_the_trocar_axis():
    """station.cannula_stiffness (issue 12: the trocar port may hold the instrument compliantly):
    off by default; on, the force on the instrument is lateral to its axis, toward the trocar,
    k times the RCM error, and zero on the axis. The fields are validated."""
    from vf_drake.metrics import rcm_errors
    from vf_drake.scenario import validate

    for bad in ("cannula_stiffness: -1.0", "cannula_damping: 1.0e9", "cannula_p_BC: [0.5, .nan, 0.4]"):
        with pytest.raises(ValueError, match="station.cannula"):
            validate(load_scenario(data=f"station: {{{bad}}}"))
    s = load_scenario(data="station: {cannula_stiffness: 2000.0, cannula_damping: 20.0}")
    assert "cannula" not in [sys.get_name() for sys in make_station(load_scenario()).GetSystems()]
    kin = LwrKinematics(tool_length=s.robot.tool_length)
    p_BC = np.asarray(s.trocar.p_BC)
    for dq1 in (0.0, 0.01):  # on the trocar (seed_q), then joint 1 turned: the axis leaves it
        q = np.asarray(s.robot.seed_q, dtype=float) + [dq1, 0, 0, 0, 0, 0, 0]
        station = make_station(s, q0=q)
        context = station.CreateDefaultContext()
        cannula = station.GetSubsystemByName("cannula")
        F = cannula.force_output.Eval(cannula.GetMyContextFromRoot(context))[0].F_Bq_W
        f = F.translational()
        e = rcm_errors(q[None], p_BC)[0]
        z = kin.forward(q)[:3, 2]  # the base is the world here (robot.p_WB 0)
        assert np.linalg.norm(f) == pytest.approx(2000.0 * e, rel=1e-6, abs=1e-6)
        assert abs(f @ z) < 1e-9 * max(1.0, np.linalg.norm(f))
        if dq1:
            assert np.linalg.norm(f) > 5.0  # about 5 mm off: 10 N
            X = kin.forward(q)
            d = p_BC - X[:3, 3]
            toward = d - (d @ z) * z  # from the axis toward C
            assert f @ toward > 0
