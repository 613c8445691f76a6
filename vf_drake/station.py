"""The station: the simulated LWR 4+ with its instrument in the surgical scene, position controlled.

`make_station(scenario_or_config, meshcat=None, hardware=False)` returns a Diagram with the ports of
manipulation's `MakeHardwareStation` convention, the same for the simulated and (later) the FRI
hardware station, so that the teleoperation diagram does not know which one it drives:

  input  lwr.position            (7) commanded joint vector [rad], sampled at `reference_hz`
  output lwr.position_commanded  (7) the reference interpolated to the plant rate [rad]
         lwr.position_measured   (7) [rad]
         lwr.velocity_estimated  (7) [rad/s]
         lwr.torque_measured     (7) joint torque applied by the controller [N m]
         lwr.tip_pose_measured   AbstractValue[RigidTransform]: X_BT, the instrument tip T in the
                                 robot base B, from the measured joints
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
controller (`add_joint_controller`) is
  "inverse_dynamics" (default): computed torque on a control plant of the arm and instrument
    (`make_plant_for_control`), Drake's InverseDynamics fed by a PID on the joint error, gravity,
    Coriolis and inertia compensated, joint error dynamics e'' + kd e' + kp e + ki int(e) = 0 (what
    Drake's InverseDynamicsController does, with the integral in discrete state at the plant step
    so the diagram has no continuous state); the torque is clamped to the effort limits;
  "joint_impedance": the KRC's joint-impedance mode, tau = K (q_d - q) + D (v_d - v) - tau_g(q),
    with K, D as the plant's implicit PD actuators (stable at 1 ms even for the light wrist) and the
    gravity term from the control plant as feed-forward.

Contact: the instrument passes through the trocar port of the phantom's abdominal wall, so its
collisions with the phantom are filtered out, as are the arm's self collisions (the real arm has no
physical self contact to simulate) and base-table contact. The instrument can touch the tissue.
"""

# No `from __future__ import annotations`: yaml_load_typed reads the dataclass field types.

from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    CollisionFilterDeclaration,
    Meshcat,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Role,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.meshcat import ContactVisualizer, ContactVisualizerParams
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    MultibodyPlant,
    MultibodyPlantConfig,
)
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, Demultiplexer

from vf_drake import faults, models
from vf_drake.kinematics import QDD_MAX
from vf_drake.systems.position_control import (
    ReferenceInterpolator,
    add_joint_controller,
    set_joint_impedance_gains,
)

NUM_JOINTS = 7
TISSUE_GEOMETRY = "tissue"  # the scene's collision geometry the instrument may touch

# The ports every station exports, simulated or hardware (vf_drake.hardware.station).
LWR_PORT_NAMES = (
    "lwr.position",
    "lwr.position_commanded",
    "lwr.position_measured",
    "lwr.velocity_estimated",
    "lwr.torque_measured",
    "lwr.tip_pose_measured",
    "lwr.status",  # vf_drake.faults.STATUS_FIELDS (the simulated station: always good)
)
PORT_NAMES = LWR_PORT_NAMES + (
    "body_poses",
    "query_object",
    "contact_results",
    "plant_continuous_state",
)

# The tip 8 cm past the scene's trocar C = (0.50, 0, 0.40) (models.DEFAULT_TROCAR_P_BC) along the
# instrument pointing down and away from the robot, 30 deg from the vertical, elbow up (arm angle
# 0): tip at (0.540, 0, 0.331) in B, 5 cm above the tissue (z = 0.28). From LwrKinematics.inverse;
# tests/test_station.py checks that the axis passes through C.
Q0_DEFAULT = [0.0, 0.298212, 0.0, 1.253933, 0.0, -1.662273, 0.0]


@dataclass
class InverseDynamicsGains:
    """Gains of the computed-torque controller [1/s^2, 1/s^3, 1/s]: the joint error obeys
    e'' + kd e' + kp e + ki int(e) = 0. Default: critically damped at 100 rad/s (16 Hz), as stiff
    as a position-controlled arm should be (kp scales with each joint's inertia, so the light wrist
    is the softest: at 40 rad/s the tissue's reaction bent it 8 mm off the trocar) and well inside
    the 1 ms step's stability (100 rad/s x 1 ms = 0.1)."""

    kp: list[float] = field(default_factory=lambda: [10000.0] * NUM_JOINTS)
    ki: list[float] = field(default_factory=lambda: [0.0] * NUM_JOINTS)
    kd: list[float] = field(default_factory=lambda: [200.0] * NUM_JOINTS)


@dataclass
class JointImpedanceGains:
    """Joint stiffness [N m/rad] and damping [N m s/rad] of the gravity-compensated impedance."""

    stiffness: list[float] = field(
        default_factory=lambda: [2000.0, 2000.0, 1000.0, 1000.0, 500.0, 200.0, 200.0]
    )
    # about 0.7 of critical at q0 (joint inertias 0.22, 2.0, 0.44, 0.48, 0.05, 0.04, 5e-4 kg m^2)
    damping: list[float] = field(default_factory=lambda: [30.0, 90.0, 30.0, 30.0, 7.0, 4.0, 0.5])


@dataclass
class StationConfig:
    """Everything `make_station` needs; loadable with `pydrake.common.yaml.yaml_load_typed`."""

    # Plant time step [s] (the KRC's 1 kHz joint control rate) and Drake contact settings.
    time_step: float = 0.001
    contact_model: str = "hydroelastic_with_fallback"
    discrete_contact_approximation: str = "lagged"
    # Drake's sampled output ports (the plant steps in an unrestricted update and stores its
    # outputs); off: the outputs are computed from the state when read, and the step is a plain
    # discrete update, about 15 % cheaper.
    use_sampled_output_ports: bool = False
    # Pose of the robot base B in the world W: translation [m] and roll-pitch-yaw [deg].
    base_xyz: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    base_rpy_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Initial joint vector [rad] (also the held reference until lwr.position moves).
    q0: list[float] = field(default_factory=lambda: list(Q0_DEFAULT))
    # "inverse_dynamics" or "joint_impedance", and the gains of each.
    controller: str = "inverse_dynamics"
    inverse_dynamics: InverseDynamicsGains = field(default_factory=InverseDynamicsGains)
    joint_impedance: JointImpedanceGains = field(default_factory=JointImpedanceGains)
    # Rate of the lwr.position reference [Hz] (FRI: 250 Hz in the paper), interpolated to the plant
    # rate; the interpolation slope is limited to velocity_limit_scale times the joint limits.
    reference_hz: float = 250.0
    velocity_limit_scale: float = 1.0
    # and its velocity changes to these accelerations [rad/s^2] (the KRC refuses references that
    # jump; this keeps a jump of the reference from saturating the drives).
    acceleration_limits: list[float] = field(default_factory=lambda: QDD_MAX.tolist())
    # Add the table, phantom and tissue (False: the arm and instrument alone).
    add_scene: bool = True
    # Meshcat: contact forces, and the proximity geometry (hidden by default).
    visualize_contacts: bool = True
    visualize_collision_geometry: bool = True

    def validate(self) -> None:
        """Raise ValueError with a clear message when a number is unusable."""
        _vector("q0", self.q0, NUM_JOINTS)
        _vector("base_xyz", self.base_xyz, 3)
        _vector("base_rpy_deg", self.base_rpy_deg, 3)
        if not self.time_step > 0:
            raise ValueError(f"time_step must be > 0 (discrete plant), got {self.time_step}")
        if not self.reference_hz > 0:
            raise ValueError(f"reference_hz must be > 0, got {self.reference_hz}")
        if self.reference_hz * self.time_step > 1.0 + 1e-9:
            raise ValueError("reference_hz must not exceed the plant rate 1/time_step")
        steps = 1.0 / (self.reference_hz * self.time_step)
        if abs(steps - round(steps)) > 1e-6:
            raise ValueError(
                f"the reference period 1/reference_hz must be a whole number of plant steps "
                f"(time_step {self.time_step} s): reference_hz {self.reference_hz} gives {steps:.3f}"
            )
        if not self.velocity_limit_scale > 0:
            raise ValueError("velocity_limit_scale must be > 0")
        if np.any(_vector("acceleration_limits", self.acceleration_limits, NUM_JOINTS) <= 0):
            raise ValueError("acceleration_limits must be > 0")
        if self.controller not in ("inverse_dynamics", "joint_impedance"):
            raise ValueError(
                f"controller must be 'inverse_dynamics' or 'joint_impedance', got {self.controller!r}"
            )
        g = self.inverse_dynamics
        for name, v in (("kp", g.kp), ("ki", g.ki), ("kd", g.kd)):
            if np.any(_vector(f"inverse_dynamics.{name}", v, NUM_JOINTS) < 0):
                raise ValueError(f"inverse_dynamics.{name} must be >= 0")
        j = self.joint_impedance
        for name, v in (("stiffness", j.stiffness), ("damping", j.damping)):
            if np.any(_vector(f"joint_impedance.{name}", v, NUM_JOINTS) < 0):
                raise ValueError(f"joint_impedance.{name} must be >= 0")

    def X_WB(self) -> RigidTransform:
        """The robot base pose in the world."""
        rpy = RollPitchYaw(np.radians(np.asarray(self.base_rpy_deg, dtype=float)))
        return RigidTransform(rpy, np.asarray(self.base_xyz, dtype=float))

    def plant_config(self) -> MultibodyPlantConfig:
        return MultibodyPlantConfig(
            time_step=self.time_step,
            contact_model=self.contact_model,
            discrete_contact_approximation=self.discrete_contact_approximation,
            use_sampled_output_ports=self.use_sampled_output_ports,
        )


def _vector(name: str, v, n: int) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"station {name} must be {n} finite numbers, got {v!r}")
    return a


def _station_config(scenario_or_config) -> StationConfig:
    """The StationConfig of a Scenario (its `.station`), or the StationConfig itself."""
    config = getattr(scenario_or_config, "station", scenario_or_config)
    if config is None:
        config = StationConfig()
    if not isinstance(config, StationConfig):
        raise ValueError(
            f"make_station needs a StationConfig or a Scenario with .station, got "
            f"{type(scenario_or_config).__name__}"
        )
    config.validate()
    return config


# --- systems ------------------------------------------------------------------------------------


class TipPose(LeafSystem):
    """X_BT, the tip pose in the robot base, from a joint vector, on the control plant.

    Input `position` (7) [rad]; output `tip_pose` AbstractValue[RigidTransform]. The plant context
    is a scratch buffer (overwritten from the input on every evaluation), not state.
    """

    def __init__(self, control_plant: MultibodyPlant):
        super().__init__()
        self._plant = control_plant
        self._plant_context = control_plant.CreateDefaultContext()
        self._B = control_plant.GetFrameByName(models.BASE_FRAME)
        self._T = control_plant.GetFrameByName(models.TIP_FRAME)
        self.position_input = self.DeclareVectorInputPort("position", NUM_JOINTS)
        self.tip_pose_output = self.DeclareAbstractOutputPort(
            "tip_pose", lambda: AbstractValue.Make(RigidTransform()), self._calc,
            prerequisites_of_calc={self.position_input.ticket()},
        )

    def _calc(self, context, output) -> None:
        self._plant.SetPositions(self._plant_context, self.position_input.Eval(context))
        output.set_value(self._plant.CalcRelativeTransform(self._plant_context, self._B, self._T))


def set_station_positions(station: Diagram, station_context, q) -> None:
    """Start the station at rest at joint vector q [rad]: the arm's positions, zero velocity, and
    the interpolated command (hold lwr.position at q too, or the arm moves to the reference)."""
    q = _vector("q", q, NUM_JOINTS)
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


def make_plant_for_control(scenario_or_config=None, time_step: float = 0.0) -> MultibodyPlant:
    """The finalized arm + instrument plant without the scene (the controller's model, and the
    reference for forward kinematics); continuous (time_step 0) by default."""
    config = _station_config(scenario_or_config)
    plant = MultibodyPlant(time_step)
    _add_robot(plant, config)
    plant.Finalize()
    return plant


def _filter_collisions(plant, scene_graph, robot_instances, scene_instance) -> None:
    """No contact between the robot's own links (arm and instrument), nor between the robot and
    the scene's rigid parts (the phantom, whose trocar port the instrument passes through, the
    table, the pedestal); the robot-tissue contact stays.

    The scene's rigid parts then touch nothing (anchored geometry never collides with anchored
    geometry), so their proximity role is removed rather than filtered: the same contacts, without
    paying for them in the broad phase at every plant step. They keep their illustration role."""
    robot_bodies = [plant.get_body(i) for m in robot_instances for i in plant.GetBodyIndices(m)]
    robot = plant.CollectRegisteredGeometries(robot_bodies)
    scene_graph.collision_filter_manager().Apply(CollisionFilterDeclaration().ExcludeWithin(robot))
    if scene_instance is None:
        return
    inspector = scene_graph.model_inspector()
    for i in plant.GetBodyIndices(scene_instance):
        for g in plant.GetCollisionGeometriesForBody(plant.get_body(i)):
            if not inspector.GetName(g).split("::")[-1].startswith(TISSUE_GEOMETRY):
                scene_graph.RemoveRole(plant.get_source_id(), g, Role.kProximity)


# --- the station --------------------------------------------------------------------------------


def make_station(scenario_or_config=None, meshcat: Meshcat | None = None,
                 hardware: bool = False, **hardware_options) -> Diagram:
    """The station Diagram (see the module docstring for its ports).

    hardware: the FRI station of vf_drake.hardware.station (the FRI client, lwr.position in, the
    measured joints and torques out, the tip pose from the measured joints; not the
    simulation-only ports); hardware_options go to its `make_hardware_station` (fri_config,
    remote, tool_length, kin)."""
    config = _station_config(scenario_or_config)
    if hardware:
        from vf_drake.hardware.station import make_hardware_station

        return make_hardware_station(config, meshcat, **hardware_options)
    if hardware_options:
        raise ValueError(f"options of the hardware station for the simulated one: {sorted(hardware_options)}")
    return _make_simulated_station(config, meshcat)


def _make_simulated_station(config: StationConfig, meshcat: Meshcat | None) -> Diagram:
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(config.plant_config(), builder)
    plant.set_name("plant")
    robot_instances = _add_robot(plant, config)
    arm = robot_instances[0]
    if config.controller == "joint_impedance":
        set_joint_impedance_gains(plant, arm, config.joint_impedance)
    scene = models.add_scene(plant, Parser(plant)) if config.add_scene else None
    plant.Finalize()
    _filter_collisions(plant, scene_graph, robot_instances, scene)
    if plant.num_actuated_dofs() != NUM_JOINTS or plant.num_positions(arm) != NUM_JOINTS:
        raise RuntimeError(f"the station expects a 7-joint arm, got {plant.num_positions(arm)}")
    q0 = np.asarray(config.q0, dtype=float)
    plant.SetDefaultPositions(arm, q0)

    control_plant = make_plant_for_control(config)
    v_max = config.velocity_limit_scale * control_plant.GetVelocityUpperLimits()
    interpolator = builder.AddNamedSystem(
        "reference_interpolator",
        ReferenceInterpolator(q0, 1.0 / config.reference_hz, v_max, config.acceleration_limits,
                              step=config.time_step),
    )
    torque = add_joint_controller(builder, plant, arm, control_plant, config, interpolator.state_output)

    demux = builder.AddNamedSystem("state_demux", Demultiplexer([NUM_JOINTS, NUM_JOINTS]))
    builder.Connect(plant.get_state_output_port(arm), demux.get_input_port())
    tip = builder.AddNamedSystem("tip_pose", TipPose(control_plant))
    builder.Connect(demux.get_output_port(0), tip.position_input)

    _export_lwr_ports(
        builder,
        position=interpolator.reference_input,
        position_commanded=interpolator.position_output,
        position_measured=demux.get_output_port(0),
        velocity_estimated=demux.get_output_port(1),
        torque_measured=torque,
        tip_pose_measured=tip.tip_pose_output,
        status=builder.AddNamedSystem(
            "status", ConstantVectorSource(faults.SIMULATED_STATUS)).get_output_port(),
    )
    builder.ExportOutput(plant.get_body_poses_output_port(), "body_poses")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
    builder.ExportOutput(plant.get_contact_results_output_port(), "contact_results")
    builder.ExportOutput(plant.get_state_output_port(), "plant_continuous_state")

    if meshcat is not None:
        _add_visualization(builder, plant, scene_graph, meshcat, config)
    diagram = builder.Build()
    diagram.set_name("lwr_station")
    return diagram


def _export_lwr_ports(builder: DiagramBuilder, *, position, position_commanded, position_measured,
                      velocity_estimated, torque_measured, tip_pose_measured, status) -> None:
    """The lwr.* ports, shared by the simulated and the hardware station."""
    builder.ExportInput(position, "lwr.position")
    builder.ExportOutput(position_commanded, "lwr.position_commanded")
    builder.ExportOutput(position_measured, "lwr.position_measured")
    builder.ExportOutput(velocity_estimated, "lwr.velocity_estimated")
    builder.ExportOutput(torque_measured, "lwr.torque_measured")
    builder.ExportOutput(tip_pose_measured, "lwr.tip_pose_measured")
    builder.ExportOutput(status, "lwr.status")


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
