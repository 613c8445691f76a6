"""The hardware station (a real LWR 4+ over FRI 1.0) and the haptic master (HAPTIC/1) as Drake systems.

`make_hardware_station(scenario_or_config, ...)` (what `make_station(..., hardware=True)` builds)
returns a Diagram with exactly the lwr.* ports of the simulated station (vf_drake.station.ports), so
that the teleoperation diagram drives either:

  input  lwr.position            (7) commanded joint vector [rad]
  output lwr.position_commanded  (7) the joint command sent in the last FRI answer [rad] (the
                                 measured joints mirrored in monitor mode, the hold position in a
                                 fault)
         lwr.position_measured   (7) msrJntPos [rad]
         lwr.velocity_estimated  (7) finite difference of msrJntPos over the KRC timestamps,
                                 low-pass filtered [rad/s]
         lwr.torque_measured     (7) msrJntTrq [N m]
         lwr.tip_pose_measured   AbstractValue[RigidTransform]: X_BT from the measured joints
                                 (vf_drake.kinematics.LwrKinematics.forward)

The simulation-only ports (body_poses, query_object, contact_results, plant_continuous_state) do not
exist on the hardware.

`FriClient` does the FRI I/O in a periodic discrete update (every `tick`, 1 ms by default): it
hands lwr.position to the FriRemote, which answers every pending measurement packet (validated:
never a NaN, a joint outside its limits or a step beyond the velocity limits), and stores the newest
measurement in its discrete state; the outputs read that state only. `HapticMaster` does the same
for HAPTIC/1 and has the master interface of vf_drake.systems.master. Run the diagram with a
Simulator at target realtime rate 1.0 (`vf_drake.diagram.make_simulator(td, 1.0)`, as
`vf-drake hardware` does).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, LeafSystem

from vf_drake.hardware import fri, haptic
from vf_drake.kinematics import NUM_JOINTS, TOOL_LENGTH, LwrKinematics
from vf_drake.scenario import Scenario
from vf_drake.station.ports import LWR_PORT_NAMES, export_lwr_ports, station_config
from vf_drake.systems.forward_kinematics import ForwardKinematicsSystem

PORT_NAMES = LWR_PORT_NAMES  # exactly the simulated station's lwr.* ports


@dataclass
class FriConfig:
    """Where and how the PC talks FRI to the KRC."""

    host: str = "0.0.0.0"  # the PC's address on the KRC's network
    port: int = fri.DEFAULT_REMOTE_PORT  # 49938
    tick: float = 0.001  # period of the I/O update [s] (at most the FRI cycle)
    timeout_cycles: int = 50  # no measurement for this many FRI cycles is a fault (hold)
    limit_margin: float = 0.0  # commands closer than this to a joint limit are refused [rad]
    # commands further than this from the measured joints are refused (hold) [rad]: the robot must
    # start near the diagram's initial configuration
    max_deviation: float = 0.2
    velocity_limit_scale: float = 1.0  # command steps limited to this times the joint limits
    velocity_filter: float = 0.01  # time constant of the velocity estimate's low-pass [s]
    # In the update, wait up to this long [s] for a measurement when none is pending (answering it
    # on arrival: the KRC's packets then pace the diagram); 0: never wait (answers one tick late).
    receive_wait: float = 0.001
    answer_in_thread: bool = False  # answer from a background thread (the diagram only sets the
    # command and reads the newest measurement), for diagrams slower than the FRI cycle


# The layout of FriClient's discrete state.
_Q, _V, _TAU, _SENT = (slice(i * NUM_JOINTS, (i + 1) * NUM_JOINTS) for i in range(4))
_T, _STATE, _QUALITY, _FLAGS, _FAULT, _COUNT = range(4 * NUM_JOINTS, 4 * NUM_JOINTS + 6)
_SIZE = 4 * NUM_JOINTS + 6


class FriClient(LeafSystem):
    """FRI I/O as a Drake system, on a `fri.FriRemote`.

    input   position (7) [rad]: the command for command mode
    outputs position_measured, velocity_estimated, torque_measured, position_commanded (7)
    Discrete state: [q_msr, v_est, tau_msr, q_sent (7 each), t_krc, interface state, quality,
    answer flags, fault, measurements received]; before the first measurement q_msr = q_sent = q0.
    """

    def __init__(self, remote: fri.FriRemote, q0, tick: float = 0.001,
                 velocity_filter: float = 0.01, answer_in_thread: bool = False,
                 receive_wait: float = 0.0):
        super().__init__()
        if not tick > 0 or not velocity_filter >= 0:
            raise ValueError("tick must be > 0 and velocity_filter >= 0")
        self._remote = remote
        self._tau_v = float(velocity_filter)
        self._threaded = bool(answer_in_thread)
        self._wait = max(float(receive_wait), 0.0)
        q0 = np.asarray(q0, dtype=float).reshape(NUM_JOINTS)
        x0 = np.zeros(_SIZE)
        x0[_Q], x0[_SENT] = q0, q0
        x0[_STATE], x0[_QUALITY] = fri.InterfaceState.OFF, fri.Quality.INVALID
        self._state = self.DeclareDiscreteState(x0)
        self.position_input = self.DeclareVectorInputPort("position", NUM_JOINTS)
        state = {self.xd_ticket()}
        self.position_measured_output = self.DeclareVectorOutputPort(
            "position_measured", NUM_JOINTS, lambda c, o: self._out(c, o, _Q), state)
        self.velocity_estimated_output = self.DeclareVectorOutputPort(
            "velocity_estimated", NUM_JOINTS, lambda c, o: self._out(c, o, _V), state)
        self.torque_measured_output = self.DeclareVectorOutputPort(
            "torque_measured", NUM_JOINTS, lambda c, o: self._out(c, o, _TAU), state)
        self.position_commanded_output = self.DeclareVectorOutputPort(
            "position_commanded", NUM_JOINTS, lambda c, o: self._out(c, o, _SENT), state)
        self.DeclarePeriodicDiscreteUpdateEvent(float(tick), 0.0, self._update)
        if self._threaded:
            remote.start()

    @property
    def remote(self) -> fri.FriRemote:
        return self._remote

    def _out(self, context, output: BasicVector, part: slice) -> None:
        output.SetFromVector(context.get_discrete_state(self._state).get_value()[part])

    def _update(self, context, discrete_state) -> None:
        x = context.get_discrete_state(self._state).get_value().copy()
        self._remote.set_command(self.position_input.Eval(context))
        if self._threaded:
            cycle = self._remote.latest
            if cycle is not None and x[_COUNT] > 0 and cycle.measurement.intf.timestamp <= x[_T]:
                cycle = None  # nothing new since the last tick
        else:
            # wait for a measurement only while the robot is connected (not before, nor in a fault)
            connected = x[_COUNT] > 0 and self._remote.fault == fri.RemoteFault.NONE
            cycle = self._remote.poll(self._wait if connected else 0.0)
        self._remote.check_timeout()
        if cycle is not None:
            m = cycle.measurement
            q = m.data.msr_jnt_pos
            t = float(m.intf.timestamp)
            if x[_COUNT] > 0 and t > x[_T]:
                v_raw = (q - x[_Q]) / (t - x[_T])
                a = 1.0 if self._tau_v == 0 else 1.0 - np.exp(-(t - x[_T]) / self._tau_v)
                x[_V] = x[_V] + a * (v_raw - x[_V])
            x[_Q], x[_TAU], x[_SENT] = q, m.data.msr_jnt_trq, cycle.q_sent
            x[_T], x[_STATE], x[_QUALITY] = t, m.intf.state, m.intf.quality
            x[_FLAGS] = cycle.flags
            x[_COUNT] += 1
        x[_FAULT] = int(self._remote.fault)
        if x[_FAULT]:
            x[_V] = 0.0
            if self._remote.latest is not None:
                x[_SENT] = self._remote.latest.q_sent
        discrete_state.set_value(self._state, x)

    def status(self, context) -> dict:
        """The FRI status in `context` (this system's): interface state, quality, fault, counts."""
        x = context.get_discrete_state(self._state).get_value()
        return {
            "state": fri.InterfaceState(int(x[_STATE])).name,
            "quality": fri.Quality(int(x[_QUALITY])).name,
            "fault": fri.RemoteFault(int(x[_FAULT])).name,
            "flags": int(x[_FLAGS]),
            "received": int(x[_COUNT]),
            "t_krc": float(x[_T]),
        }

    def close(self) -> None:
        self._remote.close()


def _tool_length(scenario_or_config, tool_length) -> float:
    if tool_length is not None:
        return float(tool_length)
    if isinstance(scenario_or_config, Scenario):
        return float(scenario_or_config.robot.tool_length)
    return TOOL_LENGTH


def make_hardware_station(scenario_or_config=None, meshcat=None, *, fri_config: FriConfig | None = None,
                          remote: fri.FriRemote | None = None, tool_length: float | None = None,
                          kin: LwrKinematics | None = None) -> Diagram:
    """The FRI station Diagram (see the module docstring for its ports).

    scenario_or_config: a Scenario or a StationConfig (its q0 is the output until the first
    measurement); meshcat: unused (the teleop diagram draws the measured joints); fri_config: the
    FRI socket and timing (default FriConfig()); remote:
    an already bound FriRemote (else one from fri_config);
    tool_length / kin: the kinematics of the tip pose (default the scenario's robot.tool_length,
    0.6 m)."""
    config = station_config(scenario_or_config)
    f = fri_config or FriConfig()
    if kin is None:
        kin = LwrKinematics(tool_length=_tool_length(scenario_or_config, tool_length))
    if remote is None:
        remote = fri.FriRemote(f.host, f.port, q_min=kin.q_min, q_max=kin.q_max,
                               v_max=f.velocity_limit_scale * fri.LWR_V_MAX,
                               limit_margin=f.limit_margin, max_deviation=f.max_deviation,
                               timeout_cycles=f.timeout_cycles)
    builder = DiagramBuilder()
    client = builder.AddNamedSystem(
        "fri", FriClient(remote, config.q0, f.tick, f.velocity_filter, f.answer_in_thread,
                            f.receive_wait))
    fk = builder.AddNamedSystem("tip_pose", ForwardKinematicsSystem(kin))
    builder.Connect(client.position_measured_output, fk.q_measured_input)
    export_lwr_ports(
        builder,
        position=client.position_input,
        position_commanded=client.position_commanded_output,
        position_measured=client.position_measured_output,
        velocity_estimated=client.velocity_estimated_output,
        torque_measured=client.torque_measured_output,
        tip_pose_measured=fk.tip_pose_measured_output,
    )
    diagram = builder.Build()
    diagram.set_name("lwr_hardware_station")
    return diagram


# --- haptic master --------------------------------------------------------------------------------

_P = slice(0, 3)
_BUTTONS, _CONNECTED, _HFAULT, _SEQ, _TDEV, _HCOUNT = range(3, 9)
_HSIZE = 9


class HapticMaster(LeafSystem):
    """A real haptic device over HAPTIC/1 (`haptic.HapticBridge`), with the master interface:

    outputs position (3) [m, M], psi (1) [rad: the Falcon has no roll, the constant `psi`],
            buttons (1) (bit 0 deadman, bit 1 clutch; 0 before the first packet and on a timeout,
            so that the slave holds)
    input   force (3) [N, M], sent every tick (clipped to the bridge's limit, zero on a NaN or a
            timeout)
    Discrete state: [position (3), buttons, connected, fault, device seq, t_device, packets];
    the position holds its last value on a timeout. Before the first packet it is p0, by default
    the device's position at construction if a packet has come (the diagram registers the
    master-to-slave mapping on the master's initial output: build it once the device is
    connected), else zero.
    """

    def __init__(self, bridge: haptic.HapticBridge, period: float = 0.001, psi: float = 0.0,
                 p0=None, force_enabled: bool = True):
        super().__init__()
        if not period > 0:
            raise ValueError("period must be > 0")
        self._bridge = bridge
        self._force_enabled = bool(force_enabled)
        x0 = np.zeros(_HSIZE)
        if p0 is None:  # the device's position now if it is connected (no jump at the first tick)
            bridge.poll(0.0)
            p0 = bridge.state().position
        x0[_P] = np.asarray(p0, dtype=float).reshape(3)
        self._state = self.DeclareDiscreteState(x0)
        self.force_input = self.DeclareVectorInputPort("force", 3)
        ticket = {self.xd_ticket()}
        self.position_output = self.DeclareVectorOutputPort(
            "position", 3, lambda c, o: o.SetFromVector(self._x(c)[_P]), ticket)
        self.psi_output = self.DeclareVectorOutputPort(
            "psi", 1, lambda c, o: o.SetFromVector([float(psi)]), {self.nothing_ticket()})
        self.buttons_output = self.DeclareVectorOutputPort(
            "buttons", 1, lambda c, o: o.SetFromVector([self._x(c)[_BUTTONS]]), ticket)
        self.DeclarePeriodicDiscreteUpdateEvent(float(period), 0.0, self._update)

    @property
    def bridge(self) -> haptic.HapticBridge:
        return self._bridge

    def _x(self, context) -> np.ndarray:
        return context.get_discrete_state(self._state).get_value()

    def _update(self, context, discrete_state) -> None:
        x = self._x(context).copy()
        force = self.force_input.Eval(context) if self.force_input.HasValue(context) else np.zeros(3)
        self._bridge.poll(0.0)
        s = self._bridge.state()
        if s.connected:
            x[_P], x[_SEQ], x[_TDEV] = s.position, s.seq, s.t_device
        x[_BUTTONS] = s.buttons  # 0 on a timeout: deadman released
        x[_CONNECTED], x[_HFAULT] = float(s.connected), float(s.fault)
        x[_HCOUNT] = self._bridge.stats.received
        self._bridge.send_force(force, enabled=self._force_enabled)
        discrete_state.set_value(self._state, x)

    def status(self, context) -> dict:
        x = self._x(context)
        return {"connected": bool(x[_CONNECTED]), "fault": bool(x[_HFAULT]),
                "seq": int(x[_SEQ]), "t_device": float(x[_TDEV]), "received": int(x[_HCOUNT])}

    def close(self) -> None:
        self._bridge.close()
