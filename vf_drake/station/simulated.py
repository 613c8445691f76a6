"""The simulated station: the LWR 4+ with its instrument in the surgical scene, position controlled.

`make_simulated_station(scenario_or_config, meshcat=None)` (what `make_station(..., hardware=False)`
builds) returns a Diagram with the ports of vf_drake.station.ports, those of the FRI station too,
so that the teleoperation diagram does not know which one it drives:

  input  lwr.position            (7) commanded joint vector [rad], sampled at `reference_hz`
  output lwr.position_commanded  (7) the reference interpolated to the plant rate [rad]
         lwr.position_measured   (7) [rad]
         lwr.velocity_estimated  (7) [rad/s]
         lwr.torque_measured     (7) joint torque applied by the controller [N m]
         lwr.tip_pose_measured   AbstractValue[RigidTransform]: X_BT, the instrument tip T in the
                                 robot base B, from the measured joints (ForwardKinematicsSystem)
         lwr.status              (faults.STATUS_SIZE) the station's status (vf_drake.faults): the
                                 simulated station exports faults.SIMULATED_STATUS (command mode,
                                 perfect quality, no fault)
         body_poses, query_object, contact_results, plant_continuous_state (simulation only data:
                                 the plant's and scene graph's ports)

The real arm is position controlled by the KUKA controller (KRC) at 1 kHz from a reference that the
FRI sends at 250 Hz, interpolating between successive reference samples. The slave position
control of vf_drake.systems.position_control does the same here: `ReferenceInterpolator` starts,
each reference period, a linear ramp from the commanded position to the newest sample (one sample
and one plant step of latency, a first-order hold), its slope limited by the joint velocity limits
and its changes of slope by acceleration limits, all joints together, so that the commanded
position is continuous at the plant rate and the velocity reference is its derivative. The joint
controller is the one of the station's driver config type (StationConfig.joint_driver()), as
manipulation's station picks its model drivers by isinstance:
  InverseDynamicsDriver (default): computed torque on a control plant of the arm and instrument
    (`make_plant_for_control`), Drake's InverseDynamics fed by a PID on the joint error, gravity,
    Coriolis and inertia compensated, joint error dynamics e'' + kd e' + kp e + ki int(e) = 0 (what
    Drake's InverseDynamicsController does, with the integral in discrete state at the plant step
    so the diagram has no continuous state); the torque is clamped to the effort limits;
  JointImpedanceDriver: the KRC's joint-impedance mode, tau = K (q_d - q) + D (v_d - v) - tau_g(q),
    with K, D as the plant's implicit PD actuators (stable at 1 ms even for the light wrist) and the
    gravity term from the control plant as feed-forward.

Contact: the instrument passes through the trocar port of the phantom's abdominal wall, so its
collisions with the phantom are filtered out, as are the arm's self collisions (the real arm has no
physical self contact to simulate) and base-table contact. The instrument can touch the tissue;
the arm's links, outside the phantom, cannot (`_filter_collisions`).
Cannula: with `station.cannula_stiffness` > 0 the trocar port holds the instrument compliantly, as a
cannula does (`CannulaForce`: a spring-damper at the cannula point C, `station.cannula_p_BC`, a
scenario's trocar.p_BC, on the instrument's axis point nearest it, lateral to the axis; off by
default).

Joint stops: the plant's joint position limits (Drake's SAP solver holds them as limit constraints)
are the arm's hard stops, `station.joint_stop_margin_deg` (1 deg) beyond the model's limits, the
software limits that the joint guard keeps the command within (as on the real arm, whose KRC
software limits come before its mechanical stops). A joint commanded to its software limit (the
default run parks joint 7 there) thus rests on its command, not on a stop: SAP adds a limit
constraint only when a joint comes within two steps of motion of its stop, so no constraint is
solved at every step for a stop that the command never reaches. The interpolation itself stays
`station.joint_margin` (a scenario's safety.joint_margin) inside the model's limits, braking for
them with all joints together, so that the arm's tracking error behind a command that stops next
to a limit leaves the measured joints within the model's limits.
"""

from __future__ import annotations

import numpy as np
from pydrake.geometry import (
    CollisionFilterDeclaration,
    Meshcat,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Role,
)
from pydrake.multibody.meshcat import ContactVisualizer, ContactVisualizerParams
from pydrake.multibody.parsing import Parser
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialForce, SpatialVelocity
from pydrake.multibody.plant import AddMultibodyPlant, ExternallyAppliedSpatialForce, MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, Demultiplexer

from vf_drake import faults, models
from vf_drake.kinematics import NUM_JOINTS, LwrKinematics
from vf_drake.scenario import InverseDynamicsDriver, JointImpedanceDriver, Scenario, StationConfig
from vf_drake.station.ports import export_lwr_ports, plant_config, station_config
from vf_drake.systems.forward_kinematics import ForwardKinematicsSystem
from vf_drake.trocar import cannula_force
from vf_drake.systems.position_control import (
    ReferenceInterpolator,
    add_inverse_dynamics_controller,
    add_joint_impedance_controller,
    set_joint_impedance_gains,
)
from vf_drake.validation import as_vector

TISSUE_GEOMETRY = "tissue"  # the scene's collision geometry the instrument may touch


# --- systems ------------------------------------------------------------------------------------


def set_station_positions(station: Diagram, station_context, q) -> None:
    """Start the station at rest at joint vector q [rad]: the arm's positions, zero velocity, and
    the interpolated command (hold lwr.position at q too, or the arm moves to the reference)."""
    q = as_vector(q, NUM_JOINTS, "q")
    plant = station.GetSubsystemByName("plant")
    plant_context = plant.GetMyMutableContextFromRoot(station_context)
    arm = plant.GetModelInstanceByName(models.LWR_MODEL)
    plant.SetPositions(plant_context, arm, q)
    plant.SetVelocities(plant_context, arm, np.zeros(NUM_JOINTS))
    interpolator = station.GetSubsystemByName("reference_interpolator")
    interpolator.set_initial_position(
        interpolator.GetMyMutableContextFromRoot(station_context), q
    )


# --- models -------------------------------------------------------------------------------------


def _add_robot(plant: MultibodyPlant, config: StationConfig):
    """The LWR with its instrument, base welded at X_WB. Returns the robot's model instances."""
    arm = models.add_lwr(plant, Parser(plant), X_WB=config.X_WB(), with_instrument=True)
    return [arm, plant.GetModelInstanceByName(models.INSTRUMENT_MODEL)]


def _set_joint_stops(plant: MultibodyPlant, arm, margin: float) -> None:
    """The arm's hard stops `margin` [rad] beyond the model's joint limits (before Finalize)."""
    for i in plant.GetJointIndices(arm):
        joint = plant.get_mutable_joint(i)
        if joint.num_positions() == 1:
            joint.set_position_limits(joint.position_lower_limits() - margin,
                                      joint.position_upper_limits() + margin)


def make_plant_for_control(scenario_or_config=None, time_step: float = 0.0) -> MultibodyPlant:
    """The finalized arm + instrument plant without the scene (the controller's model; tests check
    LwrKinematics against it); continuous (time_step 0) by default."""
    config = station_config(scenario_or_config)
    plant = MultibodyPlant(time_step)
    _add_robot(plant, config)
    plant.Finalize()
    return plant


def _filter_collisions(plant, scene_graph, robot_instances, scene_instance) -> None:
    """No contact between the robot's own links (arm and instrument), nor between the robot and
    the scene's rigid parts (the phantom, whose trocar port the instrument passes through, the
    table, the pedestal); the instrument-tissue contact stays.

    What then touches nothing has its proximity role removed rather than filtered: the same
    contacts, without paying for them in the broad phase at every plant step (the geometry keeps
    its illustration role). That is the scene's rigid parts (anchored geometry never collides with
    anchored geometry) and the arm's links: their one possible partner, the tissue, lies inside
    the phantom below the trocar, which only the instrument passes (the flange stays 0.25-0.45 m
    above the phantom, models/scene.sdf); an arm link could only reach the tissue through the
    phantom's wall, a collision with the phantom that is not simulated either way."""
    robot_bodies = [plant.get_body(i) for m in robot_instances for i in plant.GetBodyIndices(m)]
    robot = plant.CollectRegisteredGeometries(robot_bodies)
    scene_graph.collision_filter_manager().Apply(CollisionFilterDeclaration().ExcludeWithin(robot))
    if scene_instance is None:
        return
    source = plant.get_source_id()
    arm = robot_instances[0]
    for i in plant.GetBodyIndices(arm):
        for g in plant.GetCollisionGeometriesForBody(plant.get_body(i)):
            scene_graph.RemoveRole(source, g, Role.kProximity)
    inspector = scene_graph.model_inspector()
    for i in plant.GetBodyIndices(scene_instance):
        for g in plant.GetCollisionGeometriesForBody(plant.get_body(i)):
            if not inspector.GetName(g).split("::")[-1].startswith(TISSUE_GEOMETRY):
                scene_graph.RemoveRole(source, g, Role.kProximity)


# --- the station --------------------------------------------------------------------------------


def make_simulated_station(scenario_or_config=None, meshcat: Meshcat | None = None, *,
                           kin: LwrKinematics | None = None, q0=None) -> Diagram:
    """The simulated station Diagram (see the module docstring for its ports) of a Scenario (its
    plant_config, station section, rates and robot) or a StationConfig; kin: the kinematics of
    lwr.tip_pose_measured (default the model's instrument, ``models.instrument_length``); q0: the
    initial joint vector [rad] (default the config's; see `station_config`). A Scenario's
    robot.tool_length and kin's must be the model's instrument length (ValueError otherwise)."""
    if isinstance(scenario_or_config, Scenario):
        models.check_tool_length(scenario_or_config.robot.tool_length)
    if kin is not None:
        models.check_tool_length(kin.tool_length)
    config = station_config(scenario_or_config, q0)
    driver = config.joint_driver()
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(plant_config(scenario_or_config, config), builder)
    plant.set_name("plant")
    robot_instances = _add_robot(plant, config)
    arm = robot_instances[0]
    _set_joint_stops(plant, arm, np.radians(config.joint_stop_margin_deg))
    if isinstance(driver, JointImpedanceDriver):
        set_joint_impedance_gains(plant, arm, driver.stiffness, driver.damping)
    scene = models.add_scene(plant, Parser(plant)) if config.add_scene else None
    plant.Finalize()
    _filter_collisions(plant, scene_graph, robot_instances, scene)
    if plant.num_actuated_dofs() != NUM_JOINTS or plant.num_positions(arm) != NUM_JOINTS:
        raise RuntimeError(f"the station expects a 7-joint arm, got {plant.num_positions(arm)}")
    q0 = np.asarray(config.q0, dtype=float)
    plant.SetDefaultPositions(arm, q0)
    kin = LwrKinematics(tool_length=models.instrument_length()) if kin is None else kin

    control_plant = make_plant_for_control(config)
    v_max = config.velocity_limit_scale * control_plant.GetVelocityUpperLimits()
    interpolator = builder.AddNamedSystem(
        "reference_interpolator",
        ReferenceInterpolator(q0, 1.0 / config.reference_hz, v_max, config.acceleration_limits,
                              step=config.time_step,
                              position_limits=(control_plant.GetPositionLowerLimits() + config.joint_margin,
                                               control_plant.GetPositionUpperLimits() - config.joint_margin)),
    )
    desired = interpolator.state_output
    if isinstance(driver, InverseDynamicsDriver):
        torque = add_inverse_dynamics_controller(
            builder, plant, arm, control_plant, desired, kp=driver.kp, ki=driver.ki, kd=driver.kd,
            time_step=config.time_step)
    elif isinstance(driver, JointImpedanceDriver):
        torque = add_joint_impedance_controller(builder, plant, arm, control_plant, desired)
    else:  # StationConfig.validate refuses other types
        raise ValueError(f"no controller for the driver {type(driver).__name__}")

    demux = builder.AddNamedSystem("state_demux", Demultiplexer([NUM_JOINTS, NUM_JOINTS]))
    builder.Connect(plant.get_state_output_port(arm), demux.get_input_port())
    tip = builder.AddNamedSystem("tip_pose", ForwardKinematicsSystem(kin))
    builder.Connect(demux.get_output_port(0), tip.q_measured_input)

    export_lwr_ports(
        builder,
        position=interpolator.reference_input,
        position_commanded=interpolator.position_output,
        position_measured=demux.get_output_port(0),
        velocity_estimated=demux.get_output_port(1),
        torque_measured=torque,
        tip_pose_measured=tip.tip_pose_measured_output,
        status=builder.AddNamedSystem(
            "status", ConstantVectorSource(faults.SIMULATED_STATUS)).get_output_port(),
    )
    builder.ExportOutput(plant.get_body_poses_output_port(), "body_poses")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
    builder.ExportOutput(plant.get_contact_results_output_port(), "contact_results")
    builder.ExportOutput(plant.get_state_output_port(), "plant_continuous_state")

    if config.cannula_stiffness > 0 or config.cannula_damping > 0:
        if config.cannula_p_BC is None:
            raise ValueError("station.cannula_p_BC is not set (a scenario's trocar.p_BC): the cannula needs its point")
        p_WC = config.X_WB().multiply(as_vector(config.cannula_p_BC, 3, "station.cannula_p_BC"))
        cannula = builder.AddNamedSystem("cannula", CannulaForce(
            plant.GetBodyByName(models.INSTRUMENT_LINK).index(), p_WC, config.cannula_stiffness,
            config.cannula_damping))
        builder.Connect(plant.get_body_poses_output_port(), cannula.body_poses_input)
        builder.Connect(plant.get_body_spatial_velocities_output_port(), cannula.body_velocities_input)
        builder.Connect(cannula.force_output, plant.get_applied_spatial_force_input_port())

    if meshcat is not None:
        _add_visualization(builder, plant, scene_graph, meshcat, config)
    return SimulatedStation(builder, control_plant)


class CannulaForce(LeafSystem):
    """The compliant cannula: a spring-damper at the cannula point C [m, W] on the instrument body
    (its frame F, axis z_F), lateral to the axis (`trocar.cannula_force`, stiffness [N/m], damping
    [N s/m]). Inputs body_poses, body_spatial_velocities (the plant's); output spatial_forces
    (the plant's applied spatial force input). Stateless."""

    def __init__(self, body_index, p_WC, stiffness: float, damping: float):
        super().__init__()
        self._body = body_index
        self._p_WC = np.asarray(p_WC, dtype=float)
        self._k, self._c = float(stiffness), float(damping)
        self.body_poses_input = self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self.body_velocities_input = self.DeclareAbstractInputPort(
            "body_spatial_velocities", AbstractValue.Make([SpatialVelocity()]))
        self.force_output = self.DeclareAbstractOutputPort(
            "spatial_forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]), self._calc)

    def force(self, X_WF, V_WF):
        """(p_FP_F (3,) the point of application in F, f_W (3,) [N]) for the instrument's pose
        X_WF and spatial velocity V_WF."""
        R = X_WF.rotation().matrix()
        p_FP_W, f_W = cannula_force(X_WF.translation(), R[:, 2], V_WF.translational(), V_WF.rotational(),
                                    self._p_WC, self._k, self._c)
        return R.T @ p_FP_W, f_W

    def _calc(self, context, output) -> None:
        i = int(self._body)
        X = self.body_poses_input.Eval(context)[i]
        V = self.body_velocities_input.Eval(context)[i]
        p_FP, f_W = self.force(X, V)
        F = ExternallyAppliedSpatialForce()
        F.body_index = self._body
        F.p_BoBq_B = p_FP
        F.F_Bq_W = SpatialForce(np.zeros(3), f_W)
        output.set_value([F])


class SimulatedStation(Diagram):
    """The simulated station's Diagram (built by `make_simulated_station`). It holds the control
    plant, which the joint controller's InverseDynamics only points to (pydrake binds no owning
    constructor), for as long as the station lives."""

    def __init__(self, builder: DiagramBuilder, control_plant: MultibodyPlant):
        super().__init__()
        builder.BuildInto(self)
        self.set_name("lwr_station")
        self.control_plant = control_plant


def _add_visualization(builder, plant, scene_graph, meshcat: Meshcat, config: StationConfig):
    MeshcatVisualizer.AddToBuilder(
        builder, scene_graph, meshcat,
        MeshcatVisualizerParams(role=Role.kIllustration, prefix="illustration"),
    )
    if config.visualize_collision_geometry:
        MeshcatVisualizer.AddToBuilder(
            builder, scene_graph, meshcat,
            MeshcatVisualizerParams(role=Role.kProximity, prefix="proximity",
                                    visible_by_default=False),
        )
    if config.visualize_contacts:
        ContactVisualizer.AddToBuilder(
            builder, plant, meshcat, ContactVisualizerParams(newtons_per_meter=50.0)
        )
