"""The teleoperation Diagram: the architecture of Fig. 1, one LeafSystem per block.

`build_teleop_diagram(scenario)` wires, top to bottom:

    master ─position,psi─▶ trocar ─X_BT_desired─▶ forbidden_region ─X_BT_desired─▶
    inverse_kinematics ─q_desired─▶ joint_guard ─q_command─▶ station (lwr.position)
    ─lwr.tip_pose_measured─▶ tip_position ─p_BT─▶ surface_generator
    ─tip_position,closest_point─▶ virtual_fixture ─force─▶ force_guard ─force─▶ master
    master ─buttons,position─▶ supervisor ◀─ lwr.status, the IK's, trocar's and guard's status;
    station ─lwr.position_measured─▶ inverse_kinematics (latched outside ENABLED);
    supervisor ─state─▶ trocar, inverse_kinematics, joint_guard, force_guard (who may move), and
    the master if it has a state input (the device's fault flag)

plus one VectorLogSink per logged signal (sampled at the haptic rate) and, given a Meshcat, the
scene drawing and `VfVisualizer` of vf_drake.visualization.

The forward kinematics of Fig. 1 (measured joints -> measured tip pose) is computed once, by the
station (its `tip_pose` ForwardKinematicsSystem, exported as lwr.tip_pose_measured), and the
diagram's `forward_kinematics` is that block. A replacement, `forward_kinematics=system`, is
wired at the top level from lwr.position_measured, and its tip_pose_measured is read instead of
the station's (which is then never evaluated).

Timing: blocks with state update on periodic events at offset 0 and publish their state (a block
reads its inputs as they were before the tick), so the master -> trocar -> IK chain has one
reference period of latency per stage. The force path is direct feedthrough of the measured tip
(the surface generator keeps only its warm-start hint in state), so a log row's signals are of
one instant. The trocar block runs at the reference rate: only the IK reads it; the supervisor
at the haptic rate (no button press is missed).

Port table (name, size, unit, frame). Rates: H = haptic (`rates.haptic_hz`, 1 kHz), R = reference
(`rates.reference_hz`, 250 Hz), P = plant step (1 ms); "ft" = direct feedthrough.

  block (system name)      port                      dir  size  unit / frame      rate
  master                   position                  out  3     m, M (after the   R
                                                                teleop mapping)
                           psi                       out  1     rad               R
                           buttons                   out  1     bits: 1 deadman, 2 clutch
                           force                     in   3     N, M
                           state                     in   1     the supervisor's (optional:
                                                                HapticMaster's fault flag)
  supervisor               buttons, position         in   1, 3  (from the master)
                           station_status            in   5     lwr.status (faults)
                           ik_status, trocar_status, in   3,1,2 the blocks' counters
                           guard_status
                           state                     out  1     0 DISABLED, 1 ENABLED,
                                                                2 CLUTCHED, 3 HOLD,
                                                                4 ALIGNING, 5 FAULT   H
                           status                    out  4     [state, reason, fault,
                                                                transitions]      H
  trocar                   position, psi, state      in   3,1,1 (master, supervisor)
                           p_BT_held                 in   3     (held_kinematics: HOLD
                                                                re-registers onto the command)
                           X_BT_desired              out  RigidTransform, B   (eq 1)   R
                           p_BT_desired              out  3     m, B              R
                           status                    out  1     references refused R
  forbidden_region         X_BT_desired              in   RigidTransform, B
                           X_BT_desired, p_BT_desired out RigidTransform, 3: the tip
                                                                retracted along its axis  ft
                           p_BT_master               out  3     m, B: the master
                                                                mapped into B     R
  inverse_kinematics       X_BT_desired              in   RigidTransform, B
                           q_measured                in   7     rad (lwr.position_measured,
                                                                latched once outside ENABLED;
                                                                optional)
                           q_desired                 out  7     rad               R
                           eta                       out  1     rad (arm angle)   R
                           status                    out  3     [ok, reason code
                                                                (IkStatus), failures]  R
  held_kinematics          q_measured                in   7     rad (the guard's q_command)
                           p_BT_measured             out  3     m, B              ft
  joint_guard              q_desired, state          in   7, 1  rad; the supervisor's
                           q_command                 out  7     rad (one scaled   ft
                                                                step; frozen outside ENABLED)
                           status                    out  2     [refused, scale]  R
  station                  lwr.position              in   7     rad (the command)
                           lwr.position_commanded    out  7     rad (interpolated) P
                           lwr.position_measured     out  7     rad               P
                           lwr.velocity_estimated    out  7     rad/s             P
                           lwr.torque_measured       out  7     N m               P
                           lwr.tip_pose_measured     out  RigidTransform, B       P
                           lwr.status                out  5     faults.STATUS_FIELDS P
  forward_kinematics       q_measured                in   7     rad (in the station,
                                                                or lwr.position_measured)
                           tip_pose_measured         out  RigidTransform, B       ft
                           p_BT_measured             out  3     m, B              ft
                           p_BF_measured             out  3     m, B (flange)     ft
  tip_position             tip_pose                  in   RigidTransform, B
                           p_BT                      out  3     m, B              ft
  surface_generator        p_BT                      in   3     m, B
                           closest_point             out  3     m, B              ft
                           distance                  out  1     m, signed (+ above) ft
                           normal                    out  3     unit, B           ft
                           inside                    out  1     1 inside the hull ft
                           tip_position              out  3     m, B (the input)  ft
                           ok                        out  1     1 valid           ft
  virtual_fixture          p_BT, closest_point       in   3, 3  m, B
                           force_B                   out  3     N, B (eq 9)       ft
                           force                     out  3     N, M (scaled)     ft
  force_guard              force                     in   3     N, M
                           state                     in   1     teleop state
                           force                     out  3     N, M (0 when disengaged
                                                                or clutched; clamped) ft
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, Multiplexer

from vf_drake import faults
from vf_drake.fixtures import ForbiddenRegion, GuidanceFixture
from vf_drake.kinematics import LwrKinematics
from vf_drake.masters import build_master
from vf_drake.scenario import Scenario, StationConfig, validate
from vf_drake.station import make_station
from vf_drake.surface import Surface, reconstruct
from vf_drake.systems.contracts import BLOCKS, check_block
from vf_drake.systems.forbidden_region import ForbiddenRegionSystem
from vf_drake.systems.forward_kinematics import ForwardKinematicsSystem, TipPosition
from vf_drake.systems.guard import ForceGuard, JointGuard
from vf_drake.systems.inverse_kinematics import InverseKinematicsSystem
from vf_drake.systems.log_sink import RingLog
from vf_drake.systems.supervisor import Supervisor
from vf_drake.systems.surface_generator import SurfaceGeneratorSystem
from vf_drake.systems.trocar import TrocarSystem
from vf_drake.systems.virtual_fixture import VirtualFixtureSystem
from vf_drake.task import (
    control_points,
    initial_configuration,
    make_kinematics,
    make_mapping,
    make_resolver,
    make_trocar,
    target_path,
)
from vf_drake.trocar import MasterMapping, TrocarConstraint
from vf_drake.visualization import VfVisualizer, draw_scene

# The signals of a log (DESIGN.md), in order, and the constants stored beside them.
LOG_SIGNALS = (
    "master_position",
    "tip_reference",
    "tip_measured",
    "q_command",
    "q_measured",
    "eta",
    "force",
    "vf_force",
    "distance_to_surface",
    "closest_point",
    "ik_ok",
    "state",
)
# Beyond DESIGN.md's list: the supervisor's reason of its last transition and its fault code
# (vf_drake.systems.supervisor.REASONS, vf_drake.faults.FaultCode), and the guard's step scale.
LOG_EXTRA_SIGNALS = ("supervisor_status", "guard_status")
LOG_CONSTANTS = ("trocar", "f_max", "d_f", "tool_length", "control_points", "path")


@dataclass
class TeleopDiagram:
    """What `build_teleop_diagram` returns: the Diagram, its blocks by name, and the run's setup."""

    diagram: Diagram
    scenario: Scenario
    systems: dict  # block name -> system (the names of the module docstring's port table)
    loggers: dict  # log signal -> (sink, first column, columns)
    constants: dict  # the log's constants (LOG_CONSTANTS and a few more)
    kinematics: LwrKinematics
    surface: Surface
    mapping: MasterMapping
    trocar: TrocarConstraint
    resolver: object  # the IK's resolver: solve(X_BT, q_previous, continuous=True) -> IkSolution
    q_initial: np.ndarray  # (7,) [rad] the initial configuration
    vf_enabled: bool  # the virtual fixture's force reaches the master
    hardware: bool  # the FRI station (True) or the simulated one
    station_config: StationConfig  # what the station was built from
    meshcat: Meshcat | None = None

    def __getitem__(self, name):
        return self.systems[name]

    def log(self, root_context) -> dict:
        """The logged signals (sampled at the haptic rate) and the constants, as numpy arrays.

        Every signal is (N, n) except the scalar ones (eta, distance_to_surface, ik_ok, state),
        which are (N,); `t` is (N,).
        """
        out = {}
        t = None
        for name, (sink, start, size) in self.loggers.items():
            log = sink.FindLog(root_context)
            data = log.data()[start : start + size].T.copy()
            if t is None:
                t = log.sample_times().copy()
            out[name] = data[:, 0] if size == 1 else data
        out = {"t": t, **out}
        out.update({k: np.asarray(v) for k, v in self.constants.items()})
        return out


def _device_timeout(station_options) -> float:
    """The device timeout [s] the supervisor applies to lwr.status: the hardware I/O process's
    configured one (station_options io), else faults.DEVICE_TIMEOUT_S."""
    io = (station_options or {}).get("io")
    return float(getattr(getattr(io, "config", None), "device_timeout", faults.DEVICE_TIMEOUT_S))


def build_teleop_diagram(
    scenario: Scenario,
    *,
    master=None,
    trocar=None,
    inverse_kinematics=None,
    station=None,
    forward_kinematics=None,
    surface_generator=None,
    virtual_fixture=None,
    master_kind: str | None = None,
    master_file: str | None = None,
    cost: str | None = None,
    vf_enabled: bool | None = None,
    meshcat=None,
    log: bool = True,
    hardware: bool = False,
    station_options: dict | None = None,
    log_ring: int | None = None,
    log_chunk=None,
) -> TeleopDiagram:
    """The teleoperation Diagram of Fig. 1 for `scenario` (see the module docstring).

    master: a system with the master interface (vf_drake.systems.master), or None for the
    scenario's (`master_kind`/`master_file` override it); cost: overrides `ik.cost`; vf_enabled:
    overrides `virtual_fixture.enabled` (False: no force to the master, eq 9 still computed and
    logged); meshcat: draw the robot, scene and fixtures; log: add the loggers; hardware: the
    FRI station instead of the simulated one (`make_station(..., hardware=True)`), with
    station_options for it (`make_hardware_station`: io, tick; its tip pose is of the scenario's
    kinematics); log_ring: keep only the last log_ring samples (a RingLog, bounded memory)
    instead of the whole run, handing each chunk of samples to log_chunk(t, data) (e.g.
    `log_chunk_signals` into a `metrics.StreamedLog`); None: Drake's VectorLogSink, the whole run
    in memory.

    master, trocar, inverse_kinematics, station, forward_kinematics, surface_generator,
    virtual_fixture: a replacement system for that block (None: the project's own), with the
    ports of its contract (vf_drake.systems.contracts.CONTRACTS; a missing or mismatched port is a
    ValueError naming the block and the port). The safety chain (supervisor, forbidden region,
    joint and force guards) stays between the blocks whatever is replaced. The initial
    configuration is robot.initial_q, else the scenario's resolver's for the master's initial
    command, whatever IK is used (a master that starts out of reach: robot.seed_q's
    trocar-consistent start, `task.initial_configuration`); vf_enabled configures the project's fixture only; a replacement station takes neither
    hardware nor station_options.
    """
    replacements = {"master": master, "trocar": trocar, "inverse_kinematics": inverse_kinematics,
                    "station": station, "forward_kinematics": forward_kinematics,
                    "surface_generator": surface_generator, "virtual_fixture": virtual_fixture}
    for name in BLOCKS:  # refused before anything is built
        if replacements[name] is not None:
            check_block(name, replacements[name])
    if station is not None and (hardware or station_options):
        raise ValueError("station: a replacement station takes neither hardware nor station_options")
    if virtual_fixture is not None and vf_enabled is not None:
        raise ValueError("virtual_fixture: vf_enabled configures the project's fixture, not a replacement")

    s = scenario
    validate(s)  # a scenario built or changed in code: its values in their homes (scenario.ALIASES)
    kin = make_kinematics(s)
    constraint = make_trocar(s)
    mapping = make_mapping(s)
    points = control_points(s)
    path = target_path(s)
    surface = reconstruct(points)
    resolver = make_resolver(s, kin, cost)
    vf = s.virtual_fixture
    # A replacement fixture's force always reaches the master (through the force guard).
    vf_on = True if virtual_fixture is not None else vf.enabled if vf_enabled is None else bool(vf_enabled)
    haptic_period = 1.0 / s.rates.haptic_hz
    reference_period = 1.0 / s.rates.reference_hz

    builder = DiagramBuilder()

    # Master (the surgeon's device) and its initial command.
    if master is None:
        master = build_master(s, master_kind, file=master_file)
    builder.AddNamedSystem("master", master)
    master_context = master.CreateDefaultContext()
    p_M0 = master.GetOutputPort("position").Eval(master_context)
    psi0 = float(master.GetOutputPort("psi").Eval(master_context)[0])
    p_BT0 = mapping.to_slave(p_M0)

    # Trocar constraint (eq 1) and the inverse kinematics (eqs 2-8, 10-16).
    safety = s.safety
    forbidden = ForbiddenRegion(surface, constraint, safety.max_penetration, safety.workspace_radius)
    q0 = initial_configuration(s, kin, resolver, constraint, p_BT0, psi0, forbidden)
    tip0 = kin.forward(q0)[:3, 3]
    if s.robot.initial_q is not None or np.linalg.norm(tip0 - p_BT0) > 1e-6:
        p_BT0 = tip0  # the arm's start (robot.initial_q, or seed_q's for a master out of reach)
    trocar_sys = builder.AddNamedSystem(
        "trocar",
        trocar or TrocarSystem(constraint, mapping, p_BT0, psi0, period=reference_period,
                               max_step=s.safety.max_tip_speed * reference_period),
    )
    ik = builder.AddNamedSystem(
        "inverse_kinematics",
        inverse_kinematics
        or InverseKinematicsSystem(resolver, q0, kin.arm_angle(q0), period=reference_period),
    )
    joint_guard = builder.AddNamedSystem(
        "joint_guard",
        JointGuard(kin, q0, reference_period, margin=safety.joint_margin,
                   acceleration_limits=s.station.acceleration_limits,
                   max_joint_step=safety.max_joint_step, max_tip_speed=safety.max_tip_speed,
                   p_BC=constraint.p_BC, max_rcm_error=safety.max_rcm_error),
    )
    region = builder.AddNamedSystem(
        "forbidden_region",
        ForbiddenRegionSystem(forbidden),
    )
    supervisor = builder.AddNamedSystem(
        "supervisor",
        Supervisor(haptic_period, align_time=safety.align_time, hold_time=safety.hold_time,
                   device_timeout=_device_timeout(station_options)),
    )

    # The station: the simulated LWR 4+ with its instrument in the scene, position controlled.
    options = dict(station_options or {})
    # Built from the scenario (plant_config, station, rates, robot) and the initial configuration.
    station_config = s.station_config(q0)
    own_station = station is None
    station = builder.AddNamedSystem(
        "station", station or make_station(s, meshcat=meshcat, hardware=hardware, kin=kin, q0=q0,
                                           **options)
    )

    # The measured tip pose (forward kinematics), surface generator and virtual fixture (the 1 kHz
    # force path). The tip pose is the station's lwr.tip_pose_measured (its ForwardKinematicsSystem
    # of the scenario's kinematics), or a replacement block's from the measured joints.
    if forward_kinematics is None:
        fk = station.GetSubsystemByName("tip_pose") if own_station else None
        tip_pose = station.GetOutputPort("lwr.tip_pose_measured")
    else:
        fk = builder.AddNamedSystem("forward_kinematics", forward_kinematics)
        builder.Connect(station.GetOutputPort("lwr.position_measured"), fk.GetInputPort("q_measured"))
        tip_pose = fk.GetOutputPort("tip_pose_measured")
    tip_position = builder.AddNamedSystem("tip_position", TipPosition())
    builder.Connect(tip_pose, tip_position.tip_pose_input)
    sg = builder.AddNamedSystem(
        "surface_generator",
        surface_generator or SurfaceGeneratorSystem(surface, haptic_period, kin.forward(q0)[:3, 3]),
    )
    fixture = builder.AddNamedSystem(
        "virtual_fixture",
        virtual_fixture
        or VirtualFixtureSystem(GuidanceFixture(vf.f_max, vf.d_f), mapping, vf.force_scale, vf_on),
    )
    force_guard = builder.AddNamedSystem("force_guard", ForceGuard(s.safety.max_force))

    # Every connection by port name: a replacement block has its contract's ports.
    def connect(source, output_name, sink, input_name):
        builder.Connect(source.GetOutputPort(output_name), sink.GetInputPort(input_name))

    connect(master, "position", trocar_sys, "position")
    connect(master, "psi", trocar_sys, "psi")
    # The supervisor sees the buttons at the haptic rate and decides who follows.
    connect(master, "buttons", supervisor, "buttons")
    connect(master, "position", supervisor, "position")
    if station.HasOutputPort("lwr.status"):
        connect(station, "lwr.status", supervisor, "station_status")
    connect(ik, "status", supervisor, "ik_status")
    connect(trocar_sys, "status", supervisor, "trocar_status")
    connect(joint_guard, "status", supervisor, "guard_status")
    for block in (trocar_sys, ik, joint_guard, force_guard):
        connect(supervisor, "state", block, "state")
    if master.HasInputPort("state"):  # a device with a fault flag (HapticMaster): the supervisor's
        connect(supervisor, "state", master, "state")
    # The tip reference kept out of the tissue and within the workspace, along its axis (eq 1 kept).
    connect(trocar_sys, "X_BT_desired", region, "X_BT_desired")
    connect(region, "X_BT_desired", ik, "X_BT_desired")
    # In HOLD the trocar block re-registers onto the tip of the held (last safe) command.
    held_fk = builder.AddNamedSystem("held_kinematics", ForwardKinematicsSystem(kin))
    connect(joint_guard, "q_command", held_fk, "q_measured")
    connect(held_fk, "p_BT_measured", trocar_sys, "p_BT_held")
    connect(ik, "q_desired", joint_guard, "q_desired")
    # Outside ENABLED the IK latches once onto the measured joints (no command toward where the
    # arm was told to go after a fault is cleared); a replacement IK without the port is frozen.
    if ik.HasInputPort("q_measured"):
        connect(station, "lwr.position_measured", ik, "q_measured")
    connect(joint_guard, "q_command", station, "lwr.position")
    builder.Connect(tip_position.p_BT_output, sg.GetInputPort("p_BT"))
    connect(sg, "tip_position", fixture, "p_BT")
    connect(sg, "closest_point", fixture, "closest_point")
    connect(fixture, "force", force_guard, "force")
    connect(force_guard, "force", master, "force")

    systems = {
        "master": master,
        "trocar": trocar_sys,
        "forbidden_region": region,
        "inverse_kinematics": ik,
        "joint_guard": joint_guard,
        "supervisor": supervisor,
        "held_kinematics": held_fk,
        "station": station,
        "tip_position": tip_position,
        "surface_generator": sg,
        "virtual_fixture": fixture,
        "force_guard": force_guard,
    }

    if fk is not None:  # the station's own (a replacement station may have none) or the replacement
        systems["forward_kinematics"] = fk

    loggers = {}
    if log:
        sources = {
            "master_position": trocar_sys.GetOutputPort("p_BT_master"),  # in B, as tip_reference
            "tip_reference": region.p_BT_desired_output,  # after the forbidden region
            "tip_measured": sg.GetOutputPort("tip_position"),
            "q_command": joint_guard.q_command_output,
            "q_measured": station.GetOutputPort("lwr.position_measured"),
            "eta": ik.GetOutputPort("eta"),
            "force": force_guard.force_output,
            "vf_force": fixture.GetOutputPort("force_B"),
            "distance_to_surface": sg.GetOutputPort("distance"),
            "closest_point": sg.GetOutputPort("closest_point"),
            "ik_ok": ik.GetOutputPort("status"),
            "state": supervisor.state_output,
            "supervisor_status": supervisor.status_output,
            "guard_status": joint_guard.status_output,
        }
        # One Multiplexer and one sink for every signal: a sink per signal costs a publish event
        # each at the haptic rate (a third of the diagram's time with twelve of them).
        names = LOG_SIGNALS + LOG_EXTRA_SIGNALS
        sizes = [sources[name].size() for name in names]
        mux = builder.AddNamedSystem("log_mux", Multiplexer(sizes))
        for i, name in enumerate(names):
            builder.Connect(sources[name], mux.get_input_port(i))
        if log_ring is None:
            sink = LogVectorOutput(mux.get_output_port(0), builder, haptic_period)
            sink.set_name("log")
        else:
            sink = builder.AddNamedSystem("log", RingLog(
                sum(sizes), haptic_period, ring=log_ring, chunk=min(1000, log_ring),
                on_chunk=log_chunk))
            builder.Connect(mux.get_output_port(0), sink.data_input)
        # name -> (sink, first column, columns); the ik_ok column group is the IK's 3-wide status,
        # which read_log splits.
        start = 0
        for name, size in zip(names, sizes):
            loggers["ik_status" if name == "ik_ok" else name] = (sink, start, size)
            start += size

    if meshcat is not None:
        X_WB = station_config.X_WB()
        draw_scene(meshcat, X_WB=X_WB, surface=surface, control_points=points, path=path,
                   trocar=constraint.p_BC)
        viz = builder.AddNamedSystem("vf_visualizer", VfVisualizer(meshcat, kin, X_WB=X_WB))
        connect(sg, "tip_position", viz, "tip_position")
        connect(sg, "closest_point", viz, "closest_point")
        connect(fixture, "force_B", viz, "force")
        connect(station, "lwr.position_measured", viz, "q")
        systems["vf_visualizer"] = viz

    diagram = builder.Build()
    diagram.set_name("teleop")
    constants = {
        "trocar": np.asarray(constraint.p_BC, dtype=float),
        "f_max": float(vf.f_max),
        "d_f": float(vf.d_f),
        "tool_length": float(s.robot.tool_length),
        "control_points": points,
        "path": path,
        # Beyond DESIGN.md's list: the base pose (for replay), the start of the task proper (after
        # the scripted approach; metrics leave the approach out) and the name of the scenario.
        "X_WB": station_config.X_WB().GetAsMatrix4(),
        "task_start": float(getattr(master, "task_start", 0.0)),
        "scenario": s.name,
    }
    td = TeleopDiagram(
        diagram=diagram,
        scenario=s,
        systems=systems,
        loggers=loggers,
        constants=constants,
        kinematics=kin,
        surface=surface,
        mapping=mapping,
        trocar=constraint,
        q_initial=q0,
        meshcat=meshcat,
        resolver=resolver,
        vf_enabled=vf_on,
        hardware=bool(hardware),
        station_config=station_config,
    )
    return td


def read_log(td: TeleopDiagram, root_context) -> dict:
    """The run's log (DESIGN.md): signals at the haptic rate and the constants (with a ring-buffer
    log, `build_teleop_diagram(log_ring=...)`, the last samples only)."""
    out = td.log(root_context)
    ordered = log_signals(out)
    for name in LOG_CONSTANTS + tuple(k for k in td.constants if k not in LOG_CONSTANTS):
        ordered[name] = out[name]
    return ordered


def log_signals(out: dict) -> dict:
    """The logged signals in DESIGN.md's names and order, from the loggers' columns by name
    (`t`, the LOG_SIGNALS with the IK's 3-wide `ik_status`, LOG_EXTRA_SIGNALS): ik_status split
    into ik_ok, ik_reason, ik_failures; state as integers; the supervisor's reason and fault code,
    the guard's refusals and scale. No constants."""
    status = np.asarray(out["ik_status"])
    supervisor = np.asarray(out["supervisor_status"])
    guard = np.asarray(out["guard_status"])
    ordered = {"t": out["t"]}
    for name in LOG_SIGNALS:
        ordered[name] = out[name] if name != "ik_ok" else status[:, 0] > 0.5
    ordered["state"] = np.asarray(out["state"]).astype(int)
    ordered["ik_reason"] = status[:, 1].astype(int)
    ordered["ik_failures"] = status[:, 2].astype(int)
    ordered["supervisor_reason"] = supervisor[:, 1].astype(int)
    ordered["fault_code"] = supervisor[:, 2].astype(int)
    ordered["guard_refusals"] = guard[:, 0].astype(int)
    ordered["guard_scale"] = guard[:, 1]
    return ordered


def log_chunk_signals(td: TeleopDiagram, t: np.ndarray, data: np.ndarray) -> dict:
    """`log_signals` of rows of the log multiplexer (data (N, columns) at times t (N,)): what a
    RingLog's on_chunk hands on, named for a file (`vf_drake.metrics.StreamedLog`)."""
    out = {"t": t}
    for name, (_sink, start, size) in td.loggers.items():
        out[name] = data[:, start] if size == 1 else data[:, start : start + size]
    return log_signals(out)


def warm_up(td: TeleopDiagram, duration: float = 0.012) -> None:
    """Run every block of a simulated diagram for `duration` [s] on a throwaway context, so that
    the numba kernels are compiled (the first run after an install or an edit) or loaded from their
    cache before a timed run. Not for a hardware diagram: it would command the robot."""
    if td.hardware:
        raise ValueError("warm_up runs the diagram: not with the hardware station")
    make_simulator(td, 0.0).AdvanceTo(duration)


def make_simulator(td: TeleopDiagram, realtime_rate: float | None = None) -> Simulator:
    """A Simulator of the diagram with the scenario's `simulator_config` applied
    (ApplySimulatorConfig, as Drake's hardware_sim), its target_realtime_rate replaced by
    `realtime_rate` when given; initialised."""
    simulator = Simulator(td.diagram)
    config = copy.copy(td.scenario.simulator_config)
    if realtime_rate is not None:
        config.target_realtime_rate = float(realtime_rate)
    ApplySimulatorConfig(config, simulator)
    simulator.Initialize()
    return simulator
