"""Scenario: everything a teleoperation run depends on, as dataclasses loaded from YAML.

The model is RussTedrake/manipulation's `Scenario` (manipulation/station.py): a tree of plain
dataclasses with defaults, read with `pydrake.common.yaml.yaml_load_typed`, so that a scenario file
only states what differs from the defaults. All positions are in the robot base frame B [m] unless
the field name says otherwise (`p_WB` is the base in the world W).

    scenario = load_scenario("default")            # models/scenarios/default.yaml
    scenario = load_scenario(data="rates: {reference_hz: 1000}")   # a YAML string over the defaults
    points = control_points(scenario)              # (33, 3) control points on the tissue, in B
    path = target_path(scenario)                   # (N, 3) polyline drawn on the tissue, in B

The tissue is an elastic sheet stretched across the abdominal cavity at kidney height; it is
modelled as the height field `tissue_height` (a gentle dome over a rectangle), from which the control
points (the eABOS input) and the target path are sampled, unless the scenario lists them explicitly.
"""

import dataclasses
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Union

import numpy as np
import yaml
from pydrake.common.yaml import yaml_load_typed
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import MultibodyPlantConfig
from pydrake.systems.analysis import GetIntegrationSchemes, SimulatorConfig

from vf_drake import models
from vf_drake.kinematics import D_BS, D_EW, D_SE, D_WF, NUM_JOINTS, Q0_DEFAULT, Q_MAX, QDD_MAX, TOOL_LENGTH
from vf_drake.surgeon import SurgeonConfig

__all__ = [
    "RobotConfig",
    "TrocarConfig",
    "TissueConfig",
    "PathConfig",
    "VirtualFixtureConfig",
    "IkConfig",
    "RatesConfig",
    "MasterConfig",
    "MASTER_KINDS",
    "SafetyConfig",
    "StationConfig",
    "InverseDynamicsDriver",
    "JointImpedanceDriver",
    "StationDriver",
    "Scenario",
    "load_scenario",
    "scenario_path",
    "list_scenarios",
]

# The command's distance inside the joint limits [rad] (safety.joint_margin, the station's
# joint_margin): 0.2 deg, above the simulated arm's tracking overshoot (README, Safety).
JOINT_MARGIN = math.radians(0.2)


@dataclass
class InverseDynamicsDriver:
    """The computed-torque controller of the simulated station (Drake's InverseDynamics on the
    control plant, fed by a discrete PID), with its gains [1/s^2, 1/s^3, 1/s]: the joint error
    obeys e'' + kd e' + kp e + ki int(e) = 0. Default: critically damped at 100 rad/s (16 Hz), as
    stiff as a position-controlled arm should be (kp scales with each joint's inertia, so the light
    wrist is the softest: at 40 rad/s the tissue's reaction bent it 8 mm off the trocar) and well
    inside the 1 ms step's stability (100 rad/s x 1 ms = 0.1)."""

    kp: list[float] = field(default_factory=lambda: [10000.0] * NUM_JOINTS)
    ki: list[float] = field(default_factory=lambda: [0.0] * NUM_JOINTS)
    kd: list[float] = field(default_factory=lambda: [200.0] * NUM_JOINTS)


@dataclass
class JointImpedanceDriver:
    """The KRC's joint-impedance mode in the simulated station: joint stiffness [N m/rad] and
    damping [N m s/rad] as the plant's PD actuators, plus gravity compensation."""

    stiffness: list[float] = field(
        default_factory=lambda: [2000.0, 2000.0, 1000.0, 1000.0, 500.0, 200.0, 200.0]
    )
    # about 0.7 of critical at q0 (joint inertias 0.22, 2.0, 0.44, 0.48, 0.05, 0.04, 5e-4 kg m^2)
    damping: list[float] = field(default_factory=lambda: [30.0, 90.0, 30.0, 30.0, 7.0, 4.0, 0.5])


# The driver configs of `station.driver` (YAML: `driver: !JointImpedanceDriver {stiffness: ...}`),
# as manipulation's `model_drivers`: the station builds the controller of the type it is given.
StationDriver = Union[InverseDynamicsDriver, JointImpedanceDriver]
# `station.controller`, the older spelling of the driver's type, and its gains sections.
CONTROLLERS = {"inverse_dynamics": InverseDynamicsDriver, "joint_impedance": JointImpedanceDriver}


@dataclass
class StationConfig:
    """Everything `make_station` needs; loadable with `pydrake.common.yaml.yaml_load_typed`.

    Standing alone (make_station(StationConfig(...))) every field has the default below. Inside a
    Scenario the fields of SCENARIO_STATION_FIELDS are the scenario's (plant_config, rates, robot,
    the initial configuration): they are left out (None) there and `vf_drake.station.station_config`
    fills them in; a scenario that gives one anyway must give its home's value."""

    # Plant time step [s] (the KRC's 1 kHz joint control rate) and Drake contact settings (a
    # scenario's plant_config).
    time_step: Optional[float] = 0.001
    contact_model: Optional[str] = "hydroelastic_with_fallback"
    discrete_contact_approximation: Optional[str] = "lagged"
    # Drake's sampled output ports (the plant steps in an unrestricted update and stores its
    # outputs); off: the outputs are computed from the state when read, and the step is a plain
    # discrete update, about 15 % cheaper.
    use_sampled_output_ports: Optional[bool] = False
    # Pose of the robot base B in the world W: translation [m] and roll-pitch-yaw [deg] (a
    # scenario's robot.p_WB, robot.rpy_WB_deg).
    base_xyz: Optional[list[float]] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    base_rpy_deg: Optional[list[float]] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Initial joint vector [rad] (also the held reference until lwr.position moves); a scenario's
    # is its initial configuration (robot.initial_q, or the IK's for the master's start).
    q0: Optional[list[float]] = field(default_factory=lambda: list(Q0_DEFAULT))
    # The joint controller, by its config type (None: InverseDynamicsDriver(), or the older
    # spelling below).
    driver: Optional[StationDriver] = None
    # The older spelling of the driver: "inverse_dynamics" or "joint_impedance", and the gains of
    # each (None: the driver's defaults); not together with `driver`.
    controller: Optional[str] = None
    inverse_dynamics: Optional[InverseDynamicsDriver] = None
    joint_impedance: Optional[JointImpedanceDriver] = None
    # Rate of the lwr.position reference [Hz] (FRI: 250 Hz in the paper; a scenario's
    # rates.reference_hz), interpolated to the plant rate; the interpolation slope is limited to
    # velocity_limit_scale times the joint limits.
    reference_hz: Optional[float] = 250.0
    velocity_limit_scale: float = 1.0
    # and its velocity changes to these accelerations [rad/s^2] (the KRC refuses references that
    # jump; this keeps a jump of the reference from saturating the drives).
    acceleration_limits: list[float] = field(default_factory=lambda: QDD_MAX.tolist())
    # The interpolation's position limits sit this far [rad] inside the model's joint limits (a
    # scenario's safety.joint_margin: the limits the guard keeps the command within), so that the
    # arm, which runs up to about a_max / kp ahead of a command braking at a_max and yields a little
    # to steady loads, stays within the model's limits.
    joint_margin: Optional[float] = JOINT_MARGIN
    # The simulated arm's hard stops sit this far [deg] beyond the model's joint limits (the
    # limits the guard keeps the command within, as the KRC's software limits come before the
    # real arm's mechanical stops); 0: the stops at the limits.
    joint_stop_margin_deg: float = 1.0
    # The trocar port holds the instrument compliantly, as a cannula does: a spring-damper at the
    # cannula point C on the instrument, lateral to its axis (trocar.cannula_force) [N/m, N s/m];
    # 0: off (the default). C in the robot base B [m]; None: a scenario's trocar.p_BC (a station
    # standing alone: no cannula).
    cannula_stiffness: float = 0.0
    cannula_damping: float = 0.0
    cannula_p_BC: Optional[list[float]] = None
    # Add the table, phantom and tissue (False: the arm and instrument alone).
    add_scene: bool = True
    # Meshcat: contact forces, and the proximity geometry (hidden by default).
    visualize_contacts: bool = True
    visualize_collision_geometry: bool = True

    def joint_driver(self) -> StationDriver:
        """The driver config the station builds its controller from (`driver`, else the one
        `controller` names with its gains section, else InverseDynamicsDriver())."""
        if self.driver is not None:
            return self.driver
        kind = self.controller or "inverse_dynamics"
        given = getattr(self, kind)
        return given if given is not None else CONTROLLERS[kind]()

    def validate(self) -> None:
        """Raise ValueError with a clear message when a number is unusable."""
        for name in SCENARIO_STATION_FIELDS:
            if getattr(self, name) is None:
                raise ValueError(f"station.{name} is not set (in a scenario it comes from "
                                 f"{SCENARIO_STATION_FIELDS[name]}: use vf_drake.station.station_config)")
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
        if not 0.0 <= self.joint_margin <= 0.2:
            raise ValueError(f"joint_margin must be in [0, 0.2] rad, got {self.joint_margin}")
        if not 0.0 <= self.joint_stop_margin_deg <= 10.0:
            raise ValueError(f"joint_stop_margin_deg must be in [0, 10] deg, got {self.joint_stop_margin_deg}")
        if np.any(_vector("acceleration_limits", self.acceleration_limits, NUM_JOINTS) <= 0):
            raise ValueError("acceleration_limits must be > 0")
        if self.controller is not None and self.controller not in CONTROLLERS:
            raise ValueError(
                f"station.controller must be 'inverse_dynamics' or 'joint_impedance', got {self.controller!r}"
            )
        older = [n for n in ("controller", *CONTROLLERS) if getattr(self, n) is not None]
        if self.driver is not None and older:
            raise ValueError(f"station.driver and the older station.{', station.'.join(older)}: "
                             f"give the driver only")
        if self.driver is None:
            for kind in CONTROLLERS:
                if getattr(self, kind) is not None and kind != (self.controller or "inverse_dynamics"):
                    raise ValueError(f"station.{kind} gains are given but station.controller is "
                                     f"{self.controller or 'inverse_dynamics'!r}")
        d = self.joint_driver()
        if isinstance(d, InverseDynamicsDriver):
            for name in ("kp", "ki", "kd"):
                if np.any(_vector(f"driver.{name}", getattr(d, name), NUM_JOINTS) < 0):
                    raise ValueError(f"station.driver.{name} (InverseDynamicsDriver) must be >= 0")
        elif isinstance(d, JointImpedanceDriver):
            for name in ("stiffness", "damping"):
                if np.any(_vector(f"driver.{name}", getattr(d, name), NUM_JOINTS) < 0):
                    raise ValueError(f"station.driver.{name} (JointImpedanceDriver) must be >= 0")
        else:
            raise ValueError(f"station.driver must be one of {', '.join(t.__name__ for t in CONTROLLERS.values())}, "
                             f"got {type(d).__name__}")

    def X_WB(self) -> RigidTransform:
        """The robot base pose in the world."""
        rpy = RollPitchYaw(np.radians(np.asarray(self.base_rpy_deg, dtype=float)))
        return RigidTransform(rpy, np.asarray(self.base_xyz, dtype=float))

    def plant_config(self) -> MultibodyPlantConfig:
        """The plant's config from time_step and the contact fields (a scenario's station is
        built from the scenario's whole plant_config instead)."""
        return MultibodyPlantConfig(
            time_step=self.time_step,
            contact_model=self.contact_model,
            discrete_contact_approximation=self.discrete_contact_approximation,
            use_sampled_output_ports=self.use_sampled_output_ports,
        )


# The StationConfig fields whose values a Scenario holds elsewhere (their one home), and the
# older scenario keys read into a home at load (each then left None).
SCENARIO_STATION_FIELDS = {
    "time_step": "plant_config.time_step",
    "contact_model": "plant_config.contact_model",
    "discrete_contact_approximation": "plant_config.discrete_contact_approximation",
    "use_sampled_output_ports": "plant_config.use_sampled_output_ports",
    "reference_hz": "rates.reference_hz",
    "base_xyz": "robot.p_WB",
    "base_rpy_deg": "robot.rpy_WB_deg",
    "q0": "robot.initial_q",
    "joint_margin": "safety.joint_margin",
}
ALIASES = {f"station.{k}": v for k, v in SCENARIO_STATION_FIELDS.items()}
ALIASES["rates.plant_time_step"] = "plant_config.time_step"


def _scenario_station() -> StationConfig:
    """A scenario's station section: the fields the scenario holds elsewhere left out."""
    return StationConfig(**dict.fromkeys(SCENARIO_STATION_FIELDS))


def _vector(name: str, v, n: int) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"station.{name} must be {n} finite numbers, got {v!r}")
    return a


@dataclass
class RobotConfig:
    """The LWR 4+ and its instrument."""

    # Pose of the robot base B in the world W: position [m] and roll-pitch-yaw [deg].
    p_WB: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    rpy_WB_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Length of the instrument from the flange F to its tip T [m] (the paper's 600 mm bar). A
    # simulation has the instrument of models/instrument.urdf: its length (vf_drake.models.instrument_length).
    tool_length: float = TOOL_LENGTH
    # Initial joint vector [rad]; None: solved by the IK for the master's start position.
    initial_q: Optional[list[float]] = None
    # The configuration the initial IK solution is sought near [rad].
    seed_q: list[float] = field(
        default_factory=lambda: list(Q0_DEFAULT)
    )


@dataclass
class TrocarConfig:
    """The incision point C (the remote centre of motion) and eq (1)'s reference axis."""

    p_BC: list[float] = field(default_factory=lambda: list(models.DEFAULT_TROCAR_P_BC))
    # The axis z_0 of eq (1) the instrument direction is measured from (pointing into the body).
    reference_axis: list[float] = field(default_factory=lambda: [0.0, 0.0, -1.0])
    # Smallest insertion of the tip beyond the trocar along the instrument [m].
    min_depth: float = 0.02


@dataclass
class TissueConfig:
    """The target anatomy: a dome-shaped height field over a rectangle, at kidney height."""

    # Centre of the tissue rectangle at its rim height, in B [m].
    p_BO: list[float] = field(default_factory=lambda: [0.60, 0.0, round(models.TISSUE_HEIGHT + 0.008, 9)])
    # Half sizes of the rectangle along x and y of B [m].
    half_size: list[float] = field(default_factory=lambda: [0.045, 0.10])
    # Height of the dome at the centre above the rim [m].
    dome_height: float = 0.008
    # Number of control points sampled on the tissue (eABOS input; 33 in the paper).
    control_point_count: int = 33
    # Explicit control points (N x 3, in B); when non-empty they replace the sampled ones.
    control_points: list[list[float]] = field(default_factory=list)
    # Seed of the jitter of the sampled control points.
    seed: int = 0


@dataclass
class PathConfig:
    """The target path drawn on the tissue, traced by the scripted master."""

    # Waypoints in the tissue rectangle, relative to its centre, (x, y) in B [m]; the path is the
    # smooth curve through them, lifted onto the tissue.
    waypoints_xy: list[list[float]] = field(
        default_factory=lambda: [
            [-0.025, -0.080],
            [0.025, -0.050],
            [-0.020, -0.010],
            [0.025, 0.030],
            [-0.025, 0.060],
            [0.020, 0.080],
        ]
    )
    # Spacing of the resampled polyline [m].
    spacing: float = 0.002
    # Offset of the path along the vertical above the tissue [m] (0: drawn on it).
    lift: float = 0.0
    # Explicit path (N x 3, in B); when non-empty it replaces the waypoint curve.
    points: list[list[float]] = field(default_factory=list)


@dataclass
class VirtualFixtureConfig:
    """Eq (9) and the force sent to the master."""

    enabled: bool = True
    f_max: float = 4.0  # F_m [N] (paper: 4 N)
    d_f: float = 0.04  # d_F [m] (paper: 40 mm)
    # Factor from the eq (9) force in B to the force displayed by the master [-].
    force_scale: float = 1.0


@dataclass
class IkConfig:
    """Redundancy resolution (eqs 5-8, 10-16)."""

    # "min_space" (7, the paper's), "joint_velocity" (5), "joint_limits" (6), "obstacles" (8).
    cost: str = "min_space"
    # Keyword parameters of `RedundancyResolver` (numbers only), for every cost. eps_theta is the
    # singular margin on |q2|, |q4|, |q6| [rad] (the resolver's default 0.1 lets cost 7 pin the
    # arm next to the shoulder singularity, where joints 1 and 3 spin at their velocity limits).
    params: dict[str, float] = field(default_factory=lambda: {"eps_theta": 0.2})
    # The attractor E-hat of cost (7) [m]. The paper puts it on the z_0 axis; exactly there the
    # optimum sits on the singular margin and the elbow's turn about z_0 asks joints 1 and 3 for
    # their velocity limits, so the default is 10 cm behind the axis at the height d1 + d3.
    attractor: Optional[list[float]] = field(default_factory=lambda: [-0.10, 0.0, 0.7105])
    # The resolver keeps every joint within velocity_scale * qd_max * dt of its previous value:
    # below 1 it leaves the station's (acceleration-limited) interpolation room to track, so
    # the instrument stays in the trocar; beyond it the IK fails and the slave holds.
    velocity_scale: float = 0.5
    # Obstacle positions of cost (8) [m] (default: two points beside the arm, left and right).
    obstacles: list[list[float]] = field(
        default_factory=lambda: [[0.30, 0.30, 0.60], [0.30, -0.30, 0.60]]
    )


@dataclass
class RatesConfig:
    """Update rates [Hz] (the plant time step is plant_config.time_step)."""

    reference_hz: float = 250.0  # the reference joint vector (IK), 250 Hz in the paper
    haptic_hz: float = 1000.0  # master sampling, trocar mapping and the force path
    # The older key of plant_config.time_step [s]: read into it at load (then None).
    plant_time_step: Optional[float] = None


# The master kinds of `master.kind` and `--master` (vf_drake.masters.build_master builds them).
MASTER_KINDS = ("scripted", "path", "meshcat", "replay")


@dataclass
class MasterConfig:
    """The master device and its mapping to the slave (eq 1's scale lambda_p and registration)."""

    # "scripted" (the simulated surgeon), "path" (traces the target path exactly), "meshcat"
    # (interactive, in the browser) or "replay" (a CSV of t,x,y,z,psi,buttons in M).
    kind: str = "scripted"
    file: Optional[str] = None
    # p_BT = p_offset + scale * R_BM @ p_M.
    scale: float = 2.0
    rpy_BM_deg: list[float] = field(default_factory=lambda: [90.0, 0.0, 90.0])
    # None: the centroid of the target path (the master's origin maps onto the middle of the task).
    p_offset: Optional[list[float]] = None
    # Scripted master: total task time [s], time to approach the path start from above [s], the
    # start height above the path start [m], and the instrument roll psi [rad].
    duration: float = 66.0
    approach_time: float = 3.0
    start_height: float = 0.03
    psi: float = 0.0
    # The rate limit of the teleop mapping: the fastest slave reference motion [m/s in B] (the
    # default task needs about 7 mm/s).
    max_speed: float = 0.05
    # The simulated surgeon of `--master scripted` (vf_drake.surgeon: parameters and sources).
    surgeon: SurgeonConfig = field(default_factory=SurgeonConfig)


@dataclass
class SafetyConfig:
    """Limits enforced before anything reaches the robot or the master (DESIGN.md, "The safety
    chain": the supervisor, the forbidden region and the guards of vf_drake.systems)."""

    max_force: float = 6.0  # force sent to the master is clamped to this norm [N]
    max_tip_speed: float = 0.25  # the tip reference and the commanded tip move at most this fast [m/s]
    max_joint_step: float = 0.05  # largest change of the commanded joint vector per IK tick [rad]
    # The command stays this far inside the joint limits [rad]: the resolver plans within these
    # shrunk limits, the guard keeps the command within them and the simulated station's
    # interpolation brakes within them (station.joint_margin), so that the measured arm's tracking
    # error has room before the limits (0: the LWR's limits, which the measured arm then passes
    # by a few hundredths of a degree when the command stops next to one).
    joint_margin: float = JOINT_MARGIN
    # The most the tip reference may go below the reconstructed surface [m] (the forbidden region).
    max_penetration: float = 0.002
    # The tip reference stays within this distance of the trocar [m] (the workspace).
    workspace_radius: float = 0.25
    # The guard refuses a command whose instrument axis passes farther than this from the trocar [m].
    max_rcm_error: float = 0.001
    # The supervisor's time in ALIGNING before ENABLED and in HOLD before following again [s].
    align_time: float = 0.02
    hold_time: float = 0.02


@dataclass
class Scenario:
    """A complete teleoperation scenario (see the module docstring)."""

    name: str = "default"
    robot: RobotConfig = field(default_factory=RobotConfig)
    trocar: TrocarConfig = field(default_factory=TrocarConfig)
    tissue: TissueConfig = field(default_factory=TissueConfig)
    path: PathConfig = field(default_factory=PathConfig)
    virtual_fixture: VirtualFixtureConfig = field(default_factory=VirtualFixtureConfig)
    ik: IkConfig = field(default_factory=IkConfig)
    rates: RatesConfig = field(default_factory=RatesConfig)
    master: MasterConfig = field(default_factory=MasterConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    # The plant (Drake's MultibodyPlantConfig, applied by the station): the time step [s] (1 ms,
    # the KRC's joint control rate) and the contact model; by default a standalone station's
    # (StationConfig: 1 ms, hydroelastic with fallback, lagged, no sampled output ports).
    plant_config: MultibodyPlantConfig = field(default_factory=lambda: StationConfig().plant_config())
    # The simulated station (vf_drake.station): the driver, limits, scene and drawing. Its time
    # step, contact settings, reference rate, base pose and q0 are the scenario's (plant_config,
    # rates, robot, the initial configuration; SCENARIO_STATION_FIELDS), not set here.
    station: StationConfig = field(default_factory=_scenario_station)
    # Drake's SimulatorConfig, applied with ApplySimulatorConfig. The diagram has no continuous
    # state (the plant is discrete and the joint controller's integral is discrete state): the
    # Simulator steps from one periodic event to the next, so the integrator (scheme, max_step_size,
    # accuracy) is never called and Drake's defaults do.
    simulator_config: SimulatorConfig = field(default_factory=SimulatorConfig)

    def station_config(self, q0=None) -> StationConfig:
        """The station's StationConfig: the `station` section with the fields the scenario holds
        elsewhere filled in from their homes (SCENARIO_STATION_FIELDS); q0 [rad]: the initial
        configuration (default robot.initial_q, else robot.seed_q, where the initial IK starts).
        ValueError if the station section holds one of those fields at another value."""
        _check_aliases(self)
        if q0 is None:
            q0 = self.robot.initial_q if self.robot.initial_q is not None else self.robot.seed_q
        pc = self.plant_config
        return dataclasses.replace(
            self.station,
            time_step=pc.time_step,
            contact_model=pc.contact_model,
            discrete_contact_approximation=pc.discrete_contact_approximation,
            use_sampled_output_ports=pc.use_sampled_output_ports,
            reference_hz=self.rates.reference_hz,
            base_xyz=[float(v) for v in self.robot.p_WB],
            base_rpy_deg=[float(v) for v in self.robot.rpy_WB_deg],
            q0=[float(v) for v in q0],
            joint_margin=float(self.safety.joint_margin),
            cannula_p_BC=([float(v) for v in self.trocar.p_BC] if self.station.cannula_p_BC is None
                          else self.station.cannula_p_BC),
        )


# ---------------------------------------------------------------------------------------------
# Loading


def _scenarios_dir() -> Path:
    """models/scenarios (vf_drake.models.models_dir: the checkout's models/ or the wheel's copy)."""
    return models.models_dir() / "scenarios"


def list_scenarios() -> list[str]:
    """Names of the scenarios shipped with the package."""
    return sorted(p.stem for p in _scenarios_dir().glob("*.yaml"))


def scenario_path(name_or_file: str) -> Path:
    """The YAML file of a scenario given by name ("default") or by a path to a file."""
    p = Path(os.path.expanduser(name_or_file))
    if p.suffix in (".yaml", ".yml") and p.is_file():
        return p
    candidate = _scenarios_dir() / f"{name_or_file}.yaml"
    if candidate.is_file():
        return candidate
    raise ValueError(
        f"unknown scenario {name_or_file!r}: not a YAML file and not one of {list_scenarios()}"
    )


def load_scenario(name_or_file: str | None = None, *, data: str | None = None) -> Scenario:
    """Load a scenario by name or file, then apply the YAML string `data` over it.

    With neither argument, the dataclass defaults. Raises ValueError for an unknown name, a YAML
    that does not match the schema, or numbers that are out of range (see `validate`).
    """
    scenario = Scenario()
    where = "the YAML string"
    try:
        if name_or_file is not None:
            path = scenario_path(name_or_file)
            where = str(path)
            scenario = apply_yaml(scenario, path.read_text())
            if scenario.name == "default" and path.stem != "default":
                scenario.name = path.stem
        if data is not None:
            where = "the YAML string"
            scenario = apply_yaml(scenario, data)
    # pydrake reports schema mismatches as RuntimeError, a value of the wrong type as ValueError
    # or TypeError, PyYAML a file that is not YAML as YAMLError: one line each, naming the file
    except (RuntimeError, ValueError, TypeError, yaml.YAMLError, UnicodeDecodeError) as e:
        if isinstance(e, ValueError) and str(e).startswith("unknown scenario"):
            raise
        text = " ".join(str(e).split())
        raise ValueError(f"invalid scenario in {where}: {text}") from None
    validate(scenario)
    return scenario


def _get(obj, path: str):
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def _set(obj, path: str, value) -> None:
    *parents, last = path.split(".")
    for part in parents:
        obj = getattr(obj, part)
    setattr(obj, last, value)


def _keys(text: str):
    """The YAML `text` as plain dicts and lists, its tags (`!JointImpedanceDriver`) ignored: which
    keys a layer states."""

    class Loader(yaml.SafeLoader):
        pass

    def untagged(loader, _suffix, node):
        if isinstance(node, yaml.MappingNode):
            return loader.construct_mapping(node)
        return loader.construct_sequence(node) if isinstance(node, yaml.SequenceNode) else None

    Loader.add_multi_constructor("!", untagged)
    return yaml.load(text, Loader=Loader)


def _given(raw, path: str) -> bool:
    """Whether the parsed YAML `raw` states the key `path` (dotted)."""
    for part in path.split("."):
        if not isinstance(raw, dict) or part not in raw:
            return False
        raw = raw[part]
    return True


def _same(a, b) -> bool:
    if a is None or b is None:
        return a is b
    if isinstance(a, (str, bool)) or isinstance(b, (str, bool)):
        return a == b
    try:
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    except (TypeError, ValueError):
        return False
    return a.shape == b.shape and bool(np.all(a == b))


def _read_aliases(scenario: Scenario, raw) -> None:
    """The older keys of ALIASES that one YAML layer states (not null), read into their homes
    (then None); a layer that states both an older key and its home with different values is
    refused."""
    for alias, home in ALIASES.items():
        value = _get(scenario, alias)
        if not _given(raw, alias) or value is None:
            continue
        if _given(raw, home) and not _same(value, _get(scenario, home)):
            raise ValueError(f"{alias} ({value!r}) and {home} ({_get(scenario, home)!r}) disagree; "
                             f"{alias} is the older key of {home}: give {home} only")
        _set(scenario, home, value)
        _set(scenario, alias, None)


def apply_yaml(scenario: Scenario, data: str) -> Scenario:
    """The YAML document `data` over `scenario` (yaml_load_typed), its older keys read into their
    homes (ALIASES); not validated."""
    out = yaml_load_typed(schema=Scenario, data=data, defaults=scenario)
    _read_aliases(out, _keys(data))
    return out


def _check_aliases(s: Scenario) -> None:
    """A scenario built in code may hold an older key (ALIASES) only at its home's value (or, for
    the station's, at a standalone StationConfig's default)."""
    station_default = StationConfig()
    for alias, home in ALIASES.items():
        value = _get(s, alias)
        if value is None or _same(value, _get(s, home)):
            continue
        if alias.startswith("station.") and _same(value, getattr(station_default, alias[8:])):
            continue
        raise ValueError(f"scenario {alias} = {value!r} disagrees with {home} = {_get(s, home)!r}: "
                         f"a scenario holds this value in {home} only")


def _vec(name, v, n):
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"scenario {name} must be {n} numbers, got {v!r}") from None
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"scenario {name} must be {n} finite numbers, got {v!r}")
    return a


def _range(name, v, lo, hi, unit="", lo_open=False):
    """v as a float within [lo, hi] ((lo, hi] with lo_open), else a ValueError naming the field."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"scenario {name} must be a number, got {v!r}") from None
    if not (math.isfinite(x) and (x > lo if lo_open else x >= lo) and x <= hi):
        left = "(" if lo_open else "["
        raise ValueError(f"scenario {name} must be in {left}{lo:g}, {hi:g}]{unit}, got {v!r}")
    return x


# The arm's reach from the shoulder S (on z0, d1 above B) to the flange, without the instrument.
def _reach_from_shoulder(p, tool_length):
    d = np.asarray(p, dtype=float) - np.array([0.0, 0.0, D_BS])
    return np.linalg.norm(d, axis=-1), D_SE + D_EW + D_WF + tool_length


def _points(name, v, min_rows, tool_length):
    try:
        pts = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"scenario {name} must be a list of [x, y, z] numbers") from None
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < min_rows:
        raise ValueError(f"scenario {name} must be a list of at least {min_rows} [x, y, z]")
    bad = np.flatnonzero(~np.all(np.isfinite(pts), axis=1))
    if bad.size:
        raise ValueError(f"scenario {name}[{bad[0]}] must be finite, got {pts[bad[0]].tolist()}")
    dist, reach = _reach_from_shoulder(pts, tool_length)
    far = np.flatnonzero(dist > reach)
    if far.size:
        raise ValueError(f"scenario {name}[{far[0]}] = {pts[far[0]].tolist()} is beyond the arm's "
                         f"reach ({dist[far[0]]:.3f} m from the shoulder > {reach:.3f} m)")
    return pts


def validate(s: Scenario) -> None:
    """Raise ValueError naming the field if a number of the scenario is unusable or implausible.

    Every field has bounds: rates within what the controller supports (reference 100-1000 Hz,
    as FRI's 1-10 ms cycles), forces and distances positive and physically plausible, the
    initial joints within the limits, control points, path and trocar finite and within the
    arm's reach, the simulator's integration scheme one Drake knows."""
    _vec("robot.p_WB", s.robot.p_WB, 3)
    _vec("robot.rpy_WB_deg", s.robot.rpy_WB_deg, 3)
    seed = _vec("robot.seed_q", s.robot.seed_q, 7)
    tool = _range("robot.tool_length", s.robot.tool_length, 0.0, 1.5, " m", lo_open=True)
    for name, q in (("robot.seed_q", seed),
                    ("robot.initial_q", None if s.robot.initial_q is None else
                     _vec("robot.initial_q", s.robot.initial_q, 7))):
        if q is not None and np.any(np.abs(q) > Q_MAX):
            i = int(np.argmax(np.abs(q) - Q_MAX))
            raise ValueError(f"scenario {name} joint {i + 1} = {q[i]:.4f} rad is outside the joint "
                             f"limits +-{Q_MAX[i]:.4f} rad")
    p_BC = _vec("trocar.p_BC", s.trocar.p_BC, 3)
    dist, reach = _reach_from_shoulder(p_BC, tool - s.trocar.min_depth)
    if dist > reach:
        raise ValueError(f"scenario trocar.p_BC = {list(s.trocar.p_BC)} is not reachable: "
                         f"{dist:.3f} m from the shoulder, the instrument inserted {s.trocar.min_depth} m "
                         f"through it reaches {reach:.3f} m")
    a = _vec("trocar.reference_axis", s.trocar.reference_axis, 3)
    if np.linalg.norm(a) < 1e-9:
        raise ValueError("scenario trocar.reference_axis must not be zero")
    _range("trocar.min_depth", s.trocar.min_depth, 0.0, 0.3, " m")
    _vec("tissue.p_BO", s.tissue.p_BO, 3)
    hs = _vec("tissue.half_size", s.tissue.half_size, 2)
    for i, h in enumerate(hs):
        _range(f"tissue.half_size[{i}]", h, 0.0, 0.5, " m", lo_open=True)
    _range("tissue.dome_height", s.tissue.dome_height, -0.1, 0.1, " m")
    if s.tissue.control_points:
        _points("tissue.control_points", s.tissue.control_points, 4, tool)
    else:
        _range("tissue.control_point_count", s.tissue.control_point_count, 9, 10000)
        _points("tissue.p_BO", [s.tissue.p_BO], 1, tool)
    if s.path.points:
        _points("path.points", s.path.points, 2, tool)
    elif len(s.path.waypoints_xy) < 2 or any(len(w) != 2 for w in s.path.waypoints_xy):
        raise ValueError("scenario path.waypoints_xy must be at least 2 [x, y] pairs")
    _range("path.spacing", s.path.spacing, 1e-4, 0.05, " m")
    _range("path.lift", s.path.lift, -0.05, 0.1, " m")
    vf = s.virtual_fixture
    _range("virtual_fixture.f_max", vf.f_max, 0.0, 20.0, " N")
    _range("virtual_fixture.d_f", vf.d_f, 1e-3, 0.5, " m")
    _range("virtual_fixture.force_scale", vf.force_scale, 0.0, 10.0)
    _check_aliases(s)
    r = s.rates
    _range("rates.reference_hz", r.reference_hz, 100.0, 1000.0, " Hz")
    _range("rates.haptic_hz", r.haptic_hz, 100.0, 10000.0, " Hz")
    h = _range("plant_config.time_step", s.plant_config.time_step, 1e-4, 2e-3, " s")
    if r.reference_hz > r.haptic_hz:
        raise ValueError(
            f"scenario rates.reference_hz ({r.reference_hz}) must not exceed rates.haptic_hz "
            f"({r.haptic_hz})"
        )
    steps = 1.0 / (r.reference_hz * h)
    if abs(steps - round(steps)) > 1e-6:
        raise ValueError(f"scenario rates.reference_hz ({r.reference_hz}): the reference period must "
                         f"be a whole number of plant steps (plant_config.time_step {h} s), got {steps:.3f}")
    try:
        s.station_config().validate()
    except ValueError as e:
        raise ValueError(f"scenario station: {e}") from None
    m = s.master
    if m.kind not in MASTER_KINDS:
        raise ValueError(f"scenario master.kind must be one of {', '.join(MASTER_KINDS)}, got {m.kind!r}")
    if m.kind == "replay" and not m.file:
        raise ValueError("scenario master.kind 'replay' needs master.file (a CSV of t,x,y,z,psi,buttons)")
    _range("master.scale", m.scale, 0.05, 20.0, lo_open=False)
    _vec("master.rpy_BM_deg", m.rpy_BM_deg, 3)
    if m.p_offset is not None:
        _points("master.p_offset", [_vec("master.p_offset", m.p_offset, 3)], 1, tool)
    _range("master.duration", m.duration, 0.0, 86400.0, " s", lo_open=True)
    if not 0 <= m.approach_time < m.duration:
        raise ValueError("scenario master needs 0 <= approach_time < duration")
    _range("master.start_height", m.start_height, 0.0, 0.2, " m")
    _range("master.psi", m.psi, -2 * math.pi, 2 * math.pi, " rad")
    _range("master.max_speed", m.max_speed, 0.0, 1.0, " m/s", lo_open=True)
    _range("ik.velocity_scale", s.ik.velocity_scale, 0.0, 1.0, lo_open=True)
    sf = s.safety
    _range("safety.max_force", sf.max_force, 0.0, 20.0, " N", lo_open=True)
    _range("safety.max_tip_speed", sf.max_tip_speed, 0.0, 1.0, " m/s", lo_open=True)
    _range("safety.max_joint_step", sf.max_joint_step, 1e-4, 0.5, " rad")
    _range("safety.joint_margin", sf.joint_margin, 0.0, 0.2, " rad")
    _range("safety.max_penetration", sf.max_penetration, 0.0, 0.02, " m")
    _range("safety.workspace_radius", sf.workspace_radius, 0.02, 1.0, " m")
    _range("safety.max_rcm_error", sf.max_rcm_error, 1e-4, 0.01, " m")
    _range("safety.align_time", sf.align_time, 0.0, 1.0, " s")
    _range("safety.hold_time", sf.hold_time, 0.0, 1.0, " s")
    _validate_more(s, tool)
    scheme = s.simulator_config.integration_scheme
    if scheme not in GetIntegrationSchemes():
        raise ValueError(f"scenario simulator_config.integration_scheme must be one of "
                         f"{', '.join(GetIntegrationSchemes())}, got {scheme!r}")
    _range("simulator_config.max_step_size", s.simulator_config.max_step_size, 0.0, 1.0, " s",
           lo_open=True)


def _validate_more(s: Scenario, tool: float) -> None:
    """The bounds of the poses, the IK's extra inputs, the simulated surgeon (master.surgeon) and
    the station (its controller gains within the stability of the plant step)."""
    for name, v, bound in (("robot.p_WB", s.robot.p_WB, 10.0), ("robot.rpy_WB_deg", s.robot.rpy_WB_deg, 360.0),
                           ("master.rpy_BM_deg", s.master.rpy_BM_deg, 360.0)):
        a = _vec(name, v, 3)
        if np.any(np.abs(a) > bound):
            raise ValueError(f"scenario {name} must be within +-{bound:g}, got {list(v)}")
    _range("tissue.seed", s.tissue.seed, 0, 2**32 - 1)
    if s.ik.attractor is not None:
        a = _vec("ik.attractor", s.ik.attractor, 3)
        if np.linalg.norm(a) > 2.0:
            raise ValueError(f"scenario ik.attractor must be within 2 m of the base, got {list(s.ik.attractor)}")
    if s.ik.obstacles:
        _points("ik.obstacles", s.ik.obstacles, 1, tool)
    for k, v in s.ik.params.items():
        _range(f"ik.params.{k}", v, -1e3, 1e3)
    # the simulated surgeon; its hand (mass-spring-damper) integrated stably at the haptic rate
    sg = s.master.surgeon
    sg.validate("scenario master.surgeon")
    if math.sqrt(sg.hand_stiffness / sg.hand_mass) / s.rates.haptic_hz > 0.5:
        raise ValueError(f"scenario master.surgeon.hand_stiffness / hand_mass = {sg.hand_stiffness / sg.hand_mass:g} "
                         f"1/s^2 is too stiff for rates.haptic_hz {s.rates.haptic_hz:g} (sqrt(k/m) / rate <= 0.5)")
    _validate_station(s.station, float(s.plant_config.time_step))


def _validate_station(st: StationConfig, dt: float) -> None:
    """Upper bounds of the station's numbers (StationConfig.validate checks their signs); dt the
    plant step [s] (the contact settings are the scenario's plant_config, checked by Drake)."""
    _range("station.velocity_limit_scale", st.velocity_limit_scale, 0.0, 1.0, lo_open=True)
    _range("station.cannula_stiffness", st.cannula_stiffness, 0.0, 1.0e5, " N/m")
    _range("station.cannula_damping", st.cannula_damping, 0.0, 1.0e3, " N s/m")
    if st.cannula_p_BC is not None:
        _vec("station.cannula_p_BC", st.cannula_p_BC, 3)
    acc = _vec("station.acceleration_limits", st.acceleration_limits, NUM_JOINTS)
    if np.any(acc <= 0) or np.any(acc > 200.0):
        raise ValueError(f"scenario station.acceleration_limits must be in (0, 200] rad/s^2, got {list(st.acceleration_limits)}")
    d = st.joint_driver()
    if isinstance(d, InverseDynamicsDriver):  # s^3 + kd s^2 + kp s + ki stable (kd kp > ki), sqrt(kp) dt <= 0.5
        kp, ki, kd = (_vec(f"station.driver.{n}", getattr(d, n), NUM_JOINTS) for n in ("kp", "ki", "kd"))
        if np.any(kp > (0.5 / dt) ** 2):
            raise ValueError(f"scenario station.driver.kp must be at most (0.5 / time_step)^2 = {(0.5 / dt) ** 2:g} "
                             f"1/s^2 (stable at the plant step), got {list(d.kp)}")
        if np.any(kd > 1.0 / dt):
            raise ValueError(f"scenario station.driver.kd must be at most 1 / time_step = {1 / dt:g} 1/s, got {list(d.kd)}")
        if np.any(ki > 0) and np.any(ki >= kp * kd):
            raise ValueError(f"scenario station.driver.ki must be below kp kd (a stable PID), got {list(d.ki)}")
    elif isinstance(d, JointImpedanceDriver):
        for n, hi, unit in (("stiffness", 5000.0, "N m/rad"), ("damping", 500.0, "N m s/rad")):
            v = _vec(f"station.driver.{n}", getattr(d, n), NUM_JOINTS)
            if np.any(v > hi):
                raise ValueError(f"scenario station.driver.{n} must be at most {hi:g} {unit}, got {list(getattr(d, n))}")


def replace(scenario: Scenario, **changes) -> Scenario:
    """A copy of `scenario` with top-level fields replaced (dataclasses.replace, deep-copied)."""
    import copy

    return dataclasses.replace(copy.deepcopy(scenario), **changes)
