"""The hardware station (a real LWR 4+ over FRI 1.0) and the haptic master (HAPTIC/1) as Drake
systems, on the real-time I/O process (vf_drake.hardware.io_process).

`make_hardware_station(scenario_or_config, io=IoProcess(...).start())` returns a Diagram with
exactly the lwr.* ports of the simulated station (vf_drake.station), so that the teleoperation
diagram drives either:

  input  lwr.position            (7) commanded joint vector [rad], the I/O process's target
  output lwr.position_commanded  (7) the joint command on the wire in the last FRI answer [rad]
                                 (the measured joints mirrored in monitor mode, the hold in a fault)
         lwr.position_measured   (7) msrJntPos [rad] of the newest valid measurement
         lwr.velocity_estimated  (7) finite difference of msrJntPos over the KRC timestamps,
                                 low-pass filtered [rad/s]; zero in a fault
         lwr.torque_measured     (7) msrJntTrq [N m]
         lwr.tip_pose_measured   AbstractValue[RigidTransform]: X_BT from the measured joints
         lwr.status              (5) vf_drake.faults.STATUS_FIELDS: FRI state (OFF while no valid
                                 measurement is fresh) and quality, the latched fault code
                                 (IO_PROCESS when the I/O process died or stopped publishing),
                                 the answer rate, the age of the newest valid device packet [s]

The simulation-only ports (body_poses, query_object, contact_results, plant_continuous_state) do not
exist on the hardware.

`IoClient` is the station's LeafSystem: every `tick` (1 ms) a discrete update writes lwr.position
to the I/O process's command slot (not while `io.muted`: a warm-up) and copies the newest measurements and the status into its
discrete state; the outputs read that state only. The I/O process answers the KRC on its own,
whatever the diagram does. `HapticMaster` is the master interface of vf_drake.systems.master on the
same I/O process (device position and buttons in, the force out). Run the diagram with a
Simulator at target realtime rate 1.0 (`vf_drake.diagram.make_simulator(td, 1.0)`, as
`vf-drake hardware` does).
"""

from __future__ import annotations

import time

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem

from vf_drake import faults
from vf_drake.hardware import io_process as iop
from vf_drake.kinematics import TOOL_LENGTH, LwrKinematics
from vf_drake.station.ports import LWR_PORT_NAMES, export_lwr_ports, station_config
from vf_drake.systems.forward_kinematics import ForwardKinematicsSystem
from vf_drake.systems.supervisor import FAULT

NUM_JOINTS = iop.NUM_JOINTS
PORT_NAMES = LWR_PORT_NAMES  # exactly the simulated station's lwr.* ports

# The layout of IoClient's discrete state.
_Q, _V, _TAU, _SENT = (slice(i * NUM_JOINTS, (i + 1) * NUM_JOINTS) for i in range(4))
_T, _COUNT = 4 * NUM_JOINTS, 4 * NUM_JOINTS + 1
_STATUS = slice(4 * NUM_JOINTS + 2, 4 * NUM_JOINTS + 2 + faults.STATUS_SIZE)
_SIZE = 4 * NUM_JOINTS + 2 + faults.STATUS_SIZE


def read_status(io: iop.IoProcess, now: float | None = None) -> tuple[np.ndarray | None, np.ndarray]:
    """The I/O process's newest STATE slot and the lwr.status it implies at `now` (monotonic):
    the device age counted to now, IO_PROCESS when the process died or stopped publishing."""
    now = time.monotonic() if now is None else now
    x = io.state()
    status = np.array([faults.FRI_STATE_OFF, faults.FRI_QUALITY_UNACCEPTABLE,
                       faults.FaultCode.IO_PROCESS, 0.0, 1e9])
    if x is None or not io.alive() or now - x[iop.ST_HEARTBEAT] > io.config.fault_timeout:
        return x, status
    status[:] = x[iop.ST_STATUS]
    if x[iop.ST_T_DEV_RX] > 0:
        status[faults.DEVICE_AGE] = now - x[iop.ST_T_DEV_RX]
    return x, status


class IoClient(LeafSystem):
    """The FRI side of the I/O process as a Drake system.

    input   position (7) [rad]: the command (a non-finite one is not written: the I/O process
            then holds and, after its fault timeout, faults)
    outputs position_measured, velocity_estimated, torque_measured, position_commanded (7),
            status (5)
    Discrete state: [q_msr, v_est, tau_msr, q_sent (7 each), t_krc, measurements, status (5)];
    before the first measurement q_msr = q_sent = q0.
    """

    def __init__(self, io: iop.IoProcess, q0, tick: float = 0.001, velocity_filter: float = 0.01):
        super().__init__()
        if not tick > 0 or not velocity_filter >= 0:
            raise ValueError("tick must be > 0 and velocity_filter >= 0")
        self._io = io
        self._tau_v = float(velocity_filter)
        q0 = np.asarray(q0, dtype=float).reshape(NUM_JOINTS)
        x0 = np.zeros(_SIZE)
        x0[_Q], x0[_SENT] = q0, q0
        x0[_STATUS] = [faults.FRI_STATE_OFF, faults.FRI_QUALITY_UNACCEPTABLE, 0, 0.0, 1e9]
        self._state = self.DeclareDiscreteState(x0)
        self.position_input = self.DeclareVectorInputPort("position", NUM_JOINTS)
        ticket = {self.xd_ticket()}

        def out(part):
            return lambda c, o: o.SetFromVector(c.get_discrete_state(self._state).get_value()[part])

        self.position_measured_output = self.DeclareVectorOutputPort(
            "position_measured", NUM_JOINTS, out(_Q), ticket)
        self.velocity_estimated_output = self.DeclareVectorOutputPort(
            "velocity_estimated", NUM_JOINTS, out(_V), ticket)
        self.torque_measured_output = self.DeclareVectorOutputPort(
            "torque_measured", NUM_JOINTS, out(_TAU), ticket)
        self.position_commanded_output = self.DeclareVectorOutputPort(
            "position_commanded", NUM_JOINTS, out(_SENT), ticket)
        self.status_output = self.DeclareVectorOutputPort(
            "status", faults.STATUS_SIZE, out(_STATUS), ticket)
        self.DeclarePeriodicDiscreteUpdateEvent(float(tick), 0.0, self._update)

    @property
    def io(self) -> iop.IoProcess:
        return self._io

    def _update(self, context, discrete_state) -> None:
        x = context.get_discrete_state(self._state).get_value().copy()
        if self.position_input.HasValue(context) and not self._io.muted:
            q = self.position_input.Eval(context)
            if np.all(np.isfinite(q)):
                self._io.command(q)
        s, status = read_status(self._io)
        if s is not None and s[iop.ST_N_MSR] > x[_COUNT]:
            q, t = s[iop.ST_Q_MSR], float(s[iop.ST_T_KRC])
            if x[_COUNT] > 0 and t > x[_T]:
                v_raw = (q - x[_Q]) / (t - x[_T])
                a = 1.0 if self._tau_v == 0 else 1.0 - np.exp(-(t - x[_T]) / self._tau_v)
                x[_V] = x[_V] + a * (v_raw - x[_V])
            x[_Q], x[_TAU], x[_SENT] = q, s[iop.ST_TAU_MSR], s[iop.ST_Q_SENT]
            x[_T], x[_COUNT] = t, s[iop.ST_N_MSR]
        x[_STATUS] = status
        if status[faults.FAULT_CODE] != faults.FaultCode.NONE:
            x[_V] = 0.0
        discrete_state.set_value(self._state, x)

    def refresh(self, context) -> None:
        """Take the I/O process's newest measurements and status into `context` (this system's)
        now, as the next tick would: before a run, so that the first tick of the supervisor sees
        the KRC's command mode rather than the OFF of the initial state (which it would latch as
        a fault)."""
        self._update(context, context.get_mutable_discrete_state())

    def status(self, context) -> dict:
        """The station status in `context` (this system's), by field, and its fault."""
        x = context.get_discrete_state(self._state).get_value()
        out = dict(zip(faults.STATUS_FIELDS, (float(v) for v in x[_STATUS])))
        out["fault"] = faults.status_fault(x[_STATUS], self._io.config.device_timeout).name
        out["measurements"] = int(x[_COUNT])
        return out


def _tool_length(scenario_or_config, tool_length):
    if tool_length is not None:
        return float(tool_length)
    robot = getattr(scenario_or_config, "robot", None)
    return float(getattr(robot, "tool_length", TOOL_LENGTH))


def make_hardware_station(scenario_or_config=None, meshcat=None, *, io: iop.IoProcess,
                          tick: float = 0.001, tool_length: float | None = None,
                          kin: LwrKinematics | None = None) -> Diagram:
    """The FRI station Diagram (see the module docstring for its ports).

    scenario_or_config: a Scenario or a StationConfig (its q0 is the output until the first
    measurement); meshcat: unused (the teleop diagram draws the measured joints); io: the started
    I/O process; tick: the station's update period [s]; tool_length / kin: the kinematics of the
    tip pose (default the scenario's robot.tool_length, 0.6 m)."""
    config = station_config(scenario_or_config)
    if kin is None:
        kin = LwrKinematics(tool_length=_tool_length(scenario_or_config, tool_length))
    builder = DiagramBuilder()
    client = builder.AddNamedSystem("fri", IoClient(io, config.q0, tick))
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
        status=client.status_output,
    )
    diagram = builder.Build()
    diagram.set_name("lwr_hardware_station")
    return diagram


# --- haptic master --------------------------------------------------------------------------------

_P = slice(0, 3)
_BUTTONS, _CONNECTED, _HFAULT, _SEQ, _TDEV, _HCOUNT = range(3, 9)
_HSIZE = 9


class HapticMaster(LeafSystem):
    """A real haptic device over HAPTIC/1 on the I/O process, with the master interface:

    outputs position (3) [m, M], psi (1) [rad: the Falcon has no roll, the constant `psi`],
            buttons (1) (bit 0 deadman, bit 1 clutch; 0 before the first packet, when the newest
            valid packet is older than the device timeout and in any fault, so that the slave
            holds)
    inputs  force (3) [N, M], written every tick; zero with the fault flag whenever the station
            status is not good (faults.status_fault: any fault, the KRC not in command mode, a
            device timeout) or the supervisor is in FAULT; the I/O process clips it to its force
            limit
            state (1) the supervisor's state (optional: unconnected = the station status only):
            a fault the supervisor latched alone (a guard refusal, a KRC silent beyond the
            command timeout but not the fault timeout) raises the device's fault flag too
    Discrete state: [position (3), buttons, connected, fault, device seq, t_device, packets];
    the position holds its last value when the device is silent. Before the first tick it is p0,
    by default the device's position at construction (the diagram registers the master-to-slave
    mapping on the master's initial output: build it once the device is connected).
    """

    def __init__(self, io: iop.IoProcess, period: float = 0.001, psi: float = 0.0, p0=None,
                 force_enabled: bool = True):
        super().__init__()
        if not period > 0:
            raise ValueError("period must be > 0")
        self._io = io
        self._force_enabled = bool(force_enabled)
        x0 = np.zeros(_HSIZE)
        if p0 is None:
            s = io.state()
            p0 = s[iop.ST_P_DEV] if s is not None else np.zeros(3)
        x0[_P] = np.asarray(p0, dtype=float).reshape(3)
        self._state = self.DeclareDiscreteState(x0)
        self.force_input = self.DeclareVectorInputPort("force", 3)
        self.state_input = self.DeclareVectorInputPort("state", 1)
        ticket = {self.xd_ticket()}
        self.position_output = self.DeclareVectorOutputPort(
            "position", 3, lambda c, o: o.SetFromVector(self._x(c)[_P]), ticket)
        self.psi_output = self.DeclareVectorOutputPort(
            "psi", 1, lambda c, o: o.SetFromVector([float(psi)]), {self.nothing_ticket()})
        self.buttons_output = self.DeclareVectorOutputPort(
            "buttons", 1, lambda c, o: o.SetFromVector([self._x(c)[_BUTTONS]]), ticket)
        self.DeclarePeriodicDiscreteUpdateEvent(float(period), 0.0, self._update)

    def _x(self, context) -> np.ndarray:
        return context.get_discrete_state(self._state).get_value()

    def _update(self, context, discrete_state) -> None:
        x = self._x(context).copy()
        force = self.force_input.Eval(context) if self.force_input.HasValue(context) else np.zeros(3)
        s, status = read_status(self._io)
        timeout = self._io.config.device_timeout  # the configured device timeout [s]
        fault = faults.status_fault(status, timeout)
        connected = s is not None and s[iop.ST_N_DEV] > 0 and status[faults.DEVICE_AGE] <= timeout
        if connected:
            x[_P], x[_SEQ], x[_TDEV] = s[iop.ST_P_DEV], s[iop.ST_DEV_SEQ], s[iop.ST_T_DEV]
            x[_HCOUNT] = s[iop.ST_N_DEV]
        device_fault = fault in (faults.FaultCode.DEVICE_TIMEOUT,
                                 faults.FaultCode.BAD_DEVICE_PACKET, faults.FaultCode.IO_PROCESS)
        x[_BUTTONS] = s[iop.ST_BUTTONS] if connected and not device_fault else 0.0
        # any fault, leaving command mode included, or the supervisor's
        bad = fault != faults.FaultCode.NONE or (
            self.state_input.HasValue(context) and self.state_input.Eval(context)[0] == FAULT)
        x[_CONNECTED], x[_HFAULT] = float(connected), float(bad)
        if not self._io.muted:
            self._io.force(np.zeros(3) if bad else force, enabled=self._force_enabled, fault=bad)
        discrete_state.set_value(self._state, x)

    def status(self, context) -> dict:
        x = self._x(context)
        return {"connected": bool(x[_CONNECTED]), "fault": bool(x[_HFAULT]),
                "seq": int(x[_SEQ]), "t_device": float(x[_TDEV]), "received": int(x[_HCOUNT])}
