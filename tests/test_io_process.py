"""The real-time I/O process (vf_drake.hardware.io_process) in its own OS process, over real UDP
sockets on 127.0.0.1: a hand-driven KRC that follows the commands like an ideal robot, hostile
packets (forged sender, duplicated and replayed sequence numbers, NaN / 1e30 / out-of-limit
measurements, a wire cycle of 1 s, a flood, leaving command mode, silences), a hand-driven haptic
device and a second one. In every case every command on the wire is finite, within the joint
limits, within the velocity limits per cycle and within 0.1 mm of the trocar (from the commanded
joints), and the fault is latched and counted."""

import contextlib
import json
import os
import signal
import socket
import time

import numpy as np
import pytest

from vf_drake import faults, models
from vf_drake.faults import FaultCode
from vf_drake.hardware import emulators, fri, haptic
from vf_drake.hardware import io_process as iop
from vf_drake.kinematics import QD_MAX, LwrKinematics
from vf_drake.scenario import load_scenario
from vf_drake.station.hardware import read_status
from vf_drake.trocar import BUTTON_DEADMAN, TrocarConstraint, rcm_error

Q0 = np.array(emulators.Q0_DEFAULT)
SCENARIO = load_scenario("default")
KIN = LwrKinematics(tool_length=SCENARIO.robot.tool_length)
TROCAR = TrocarConstraint(np.array(SCENARIO.trocar.p_BC), tuple(SCENARIO.trocar.reference_axis))
assert np.array_equal(TROCAR.p_BC, models.DEFAULT_TROCAR_P_BC)
# the trocar as `vf-drake hardware` configures the I/O process (apps/hardware.py run_hardware: the
# scenario's): it projects the diagram's commands and steps onto it, and catches up along it
REAL_TROCAR = {"trocar": TROCAR.p_BC.tolist(), "trocar_axis": list(TROCAR.reference_axis),
               "tool_length": KIN.tool_length}


def trocar_path(duration: float, rate: float = 250.0, radius: float = 0.01, period: float = 2.0):
    """Joint vectors at `rate` whose instrument passes through the trocar: the tip on a circle of
    `radius` [m] around the tip of Q0 (eq 1 and the closed-form IK at Q0's arm angle), starting
    from rest within the acceleration limits (as the teleop mapping's filter does)."""
    X0 = KIN.forward(Q0)
    p0, psi, eta = X0[:3, 3], TROCAR.roll(X0[:3, :3]), KIN.arm_angle(Q0)
    qs, q = [], Q0
    for t in np.arange(0.0, duration, 1.0 / rate):
        a = 2 * np.pi / period * (t - 0.2 * (1.0 - np.exp(-t / 0.2)))
        p = p0 + radius * np.array([np.cos(a) - 1.0, np.sin(a), 0.0])
        sol = KIN.inverse(TROCAR.tip_pose(p, psi).X_BT, eta, q_near=q)
        assert sol.ok
        q = sol.q
        qs.append(q)
    return np.array(qs)


@contextlib.contextmanager
def running(**overrides):
    """The I/O process as `vf-drake hardware` runs it (REAL_TROCAR; `trocar=None`: without)."""
    config = iop.IoConfig(fri_host="127.0.0.1", fri_port=0, haptic_port=0,
                          **{**REAL_TROCAR, **overrides})
    io = iop.IoProcess(config).start()
    try:
        yield io
    finally:
        io.close()


class Krc:
    """A hand-driven KRC: one measurement a cycle from its own socket, the answer read within the
    cycle; its joints follow the answered command (an ideal robot) unless `follow` is False."""

    def __init__(self, io: iop.IoProcess, cycle: float):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(cycle)
        self.remote = tuple(io.addresses["fri"])
        self.io, self.cycle = io, cycle
        self.seq, self.q, self.t = 0, Q0.copy(), 0.0
        self.answers = []  # (state, jnt_pos) of each answer received
        self.follow = True
        self._commands, self._k = None, 0

    def packet(self, q=None, state=fri.InterfaceState.CMD, seq=None, cycle=None,
               quality=fri.Quality.PERFECT) -> bytes:
        m = fri.MeasurementPacket()
        m.header.send_seq = self.seq if seq is None else seq
        m.intf.timestamp = self.t
        m.intf.state, m.intf.quality = int(state), int(quality)
        m.intf.desired_msr_sample_time = m.intf.desired_cmd_sample_time = (
            self.cycle if cycle is None else cycle)
        m.data.msr_jnt_pos = self.q if q is None else np.asarray(q, dtype=float)
        return m.pack()

    def receive(self):
        out = []
        try:
            while True:
                data, _ = self.sock.recvfrom(2048)
                out.append(fri.CommandPacket.unpack(data))
                self.sock.settimeout(0.0005)
        except (TimeoutError, BlockingIOError, socket.timeout):
            pass
        finally:
            self.sock.settimeout(self.cycle)
        return out

    def run(self, n: int, state=fri.InterfaceState.CMD, commands=None, rate: float = 250.0,
            **packet):
        """n cycles; commands: joint vectors written as the diagram's command at `rate`."""
        t0 = time.perf_counter()
        if commands is not None and commands is not self._commands:
            self._commands, self._k = commands, 0  # a new path starts; the same one goes on
        for k in range(n):
            if commands is not None:
                i = min(int(self._k * self.cycle * rate), len(commands) - 1)
                self.io.command(commands[i])
                self._k += 1
            self.sock.sendto(self.packet(state=state, **packet), self.remote)
            self.seq = fri.next_seq(self.seq)
            self.t += self.cycle
            for p in self.receive():
                self.answers.append((int(state), p.cmd.jnt_pos.copy()))
                if self.follow and state == fri.InterfaceState.CMD:
                    self.q = p.cmd.jnt_pos.copy()
            dt = t0 + (k + 1) * self.cycle - time.perf_counter()
            if dt > 0:
                time.sleep(dt)

    def close(self):
        self.sock.close()


def assert_safe_wire(answers, cycle: float, trocar: bool = True):
    """Every command finite and within the limits; in command mode within the velocity limits per
    cycle and (trocar) within 0.1 mm of the trocar."""
    assert answers, "no answer on the wire"
    prev = None
    for state, q in answers:
        assert np.all(np.isfinite(q)), q
        assert np.all(q >= KIN.q_min) and np.all(q <= KIN.q_max), q
        if state == fri.InterfaceState.CMD:
            if prev is not None:
                assert np.all(np.abs(q - prev) <= QD_MAX * cycle + 2e-6), np.abs(q - prev) / cycle
            if trocar:
                X = KIN.forward(q)
                assert rcm_error(KIN.forward_flange(q)[:3, 3], X[:3, 3], TROCAR.p_BC) <= 1e-4
        prev = q


def status(io):
    s = io.state()
    return s[iop.ST_STATUS]


@contextlib.contextmanager
def krc_running(**overrides):
    with running(**overrides) as io:
        krc = Krc(io, io.config.fri_cycle)
        try:
            yield krc, io
        finally:
            krc.close()


@pytest.fixture
def krc_io():
    """The I/O process and a hand-driven KRC; a fault timeout of 1 s, not 250 ms (this test
    process is no real-time KRC: on a loaded machine it may stall); the timeout tests set it."""
    with krc_running(fault_timeout=1.0) as pair:
        yield pair


def start_command_mode(krc, path):
    """Monitor mode (mirrored), then command mode following the first samples of path (the
    diagram armed: a stale command is a fault)."""
    krc.run(10, state=fri.InterfaceState.MON)
    krc.io.armed = True
    for state, q in krc.answers:
        np.testing.assert_allclose(q, Q0, atol=1e-6)  # the mirror
    krc.run(25, commands=path)


def test_monitor_then_command_mode_follows_the_trocar_path(krc_io):
    krc, io = krc_io
    path = trocar_path(1.0)
    start_command_mode(krc, path)
    krc.run(200, commands=path)
    assert_safe_wire(krc.answers, krc.cycle)
    stats = io.stop()
    assert stats["fault"] == "NONE" and stats["faults"] == {}, stats["fault_events"]
    assert stats["answered"] == 235 and stats["command_mode_measurements"] == 225
    assert 0.85 <= stats["command_mode_s"] <= 2 * 0.9  # by the arrival stamps
    # it follows: the ideal robot is within a few cycles of the last command
    assert np.max(np.abs(krc.q - path[224])) < 0.05  # a few cycles behind
    assert stats["latency_ms"]["p50"] < 4.0
    # where each late answer's time went, the process's memory and its faults during the loop
    assert len(stats["late_answers"]) == round(stats["answered"] * (1 - stats["answer_rate"]))
    assert all(a >= 0 and b >= 0 for _, a, b in stats["late_answers"])
    r = stats["resources"]
    assert 0 < r["rss_mb"] <= r["peak_rss_mb"] and r["major_faults"] >= 0


def test_forged_sender_duplicates_and_replays_are_dropped(krc_io):
    krc, io = krc_io
    path = trocar_path(0.5)
    start_command_mode(krc, path)
    forged = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    forged.bind(("127.0.0.1", 0))
    forged.settimeout(0.01)
    q_far = krc.q + np.radians([57.0, 0, 0, 28.0, 0, 0, 0])
    io.command(path[min(int(krc._k * krc.cycle * 250), len(path) - 1)])  # the diagram goes on
    for k in range(100):  # what made the old remote command a 57 deg step
        forged.sendto(krc.packet(q=q_far, seq=krc.seq + k), krc.remote)
    with pytest.raises((TimeoutError, socket.timeout)):
        forged.recvfrom(2048)  # never answered
    forged.close()
    krc.sock.sendto(krc.packet(seq=krc.seq - 1), krc.remote)  # a duplicate
    krc.sock.sendto(krc.packet(seq=krc.seq - 20), krc.remote)  # a replay
    assert krc.receive() == []
    krc.run(50, commands=path)
    assert_safe_wire(krc.answers, krc.cycle)
    stats = io.stop()
    assert stats["dropped"] == {"fri.foreign_source": 100, "fri.stale_sequence": 2}
    assert stats["fault"] == "NONE"


@pytest.mark.parametrize("bad", ["nan", "1e30", "limit", "cycle"])
def test_a_bad_measurement_is_a_fault_never_a_reference(krc_io, bad):
    krc, io = krc_io
    path = trocar_path(1.0)
    start_command_mode(krc, path)
    krc.run(25, commands=path)
    q = krc.q.copy()
    kw = {}
    if bad == "nan":
        q[2] = np.nan
    elif bad == "1e30":
        q[0] = 1e30
    elif bad == "limit":
        q[1] = KIN.q_max[1] + 0.1
    else:
        kw = {"cycle": 1.0}
    krc.sock.sendto(krc.packet(q=q, **kw), krc.remote)
    krc.seq += 1
    bad_answer = krc.receive()
    krc.run(60, commands=path)  # the diagram goes on commanding: the remote holds
    assert status(io)[faults.FAULT_CODE] == FaultCode.BAD_MEASUREMENT
    answers = krc.answers + [(fri.InterfaceState.CMD, p.cmd.jnt_pos) for p in bad_answer]
    assert_safe_wire(krc.answers, krc.cycle)
    assert np.all(np.isfinite([a for _, a in answers]))
    # held: the last answers stand still (after braking within the acceleration limits)
    last = np.array([a for _, a in krc.answers[-10:]])
    assert np.ptp(last, axis=0).max() < 1e-6
    stats = io.stop()
    assert stats["fault"] == "BAD_MEASUREMENT" and stats["faults"]["BAD_MEASUREMENT"] == 1
    assert stats["fault_detail"]


def test_a_flood_does_not_move_the_command_faster(krc_io):
    krc, io = krc_io
    path = trocar_path(1.0)
    start_command_mode(krc, path)
    krc.run(25, commands=path)
    before = krc.answers[-1][1]
    t0 = time.perf_counter()
    for _ in range(100):  # 100 packets of the locked KRC, advancing, in one cycle
        krc.sock.sendto(krc.packet(), krc.remote)
        krc.seq += 1
    spent = time.perf_counter() - t0  # (longer than a cycle when this machine is loaded)
    time.sleep(krc.cycle)
    flood = krc.receive()
    assert len(flood) >= 90
    steps = [np.max(np.abs(p.cmd.jnt_pos - before) / (QD_MAX * krc.cycle)) for p in flood]
    # at most one step per half cycle of real time, however many packets
    assert max(steps) <= 2.0 * (np.ceil(spent / krc.cycle) + 1) + 1e-3
    stats = io.stop()
    assert stats["flood_answers"] >= 100 - 2 * (np.ceil(spent / krc.cycle) + 1)
    assert stats["fault"] == "NONE"
    # the time in command mode by the arrival stamps: the flood's 100 packets add (almost) none
    n = stats["command_mode_measurements"]
    assert n >= 150 and stats["command_mode_s"] <= 2 * krc.cycle * (n - 100) + spent


def test_steps_are_paced_by_the_arrival_not_by_this_process_wake_up(krc_io):
    """The I/O process answers a measurement 0.6 cycle late (SIGSTOPped meanwhile), the next
    arrives on time: both answers step (a repeat would be a stop for one cycle, an acceleration
    spike on the wire); and the answers sent together after a stall of 3 cycles make one step,
    not three."""
    krc, io = krc_io
    path = trocar_path(1.0)
    start_command_mode(krc, path)
    krc.run(25, commands=path)  # moving at speed
    T, pid = krc.cycle, io.pid
    step_max = QD_MAX * T + 2e-6
    qualifying = 0
    for _ in range(8):
        krc.run(3, commands=path)
        before = krc.answers[-1][1]
        os.kill(pid, signal.SIGSTOP)
        t0 = time.perf_counter()
        krc.sock.sendto(krc.packet(), krc.remote)
        krc.seq += 1
        time.sleep(0.6 * T)
        os.kill(pid, signal.SIGCONT)
        first = krc.receive()  # (within a cycle of the send)
        krc.q = first[-1].cmd.jnt_pos.copy() if first else krc.q  # the ideal robot follows
        time.sleep(max(t0 + T - time.perf_counter(), 0.0))
        t1 = time.perf_counter()
        krc.sock.sendto(krc.packet(), krc.remote)
        krc.seq += 1
        second = krc.receive()
        krc.q = second[-1].cmd.jnt_pos.copy() if second else krc.q
        in_time = time.perf_counter() - t1 < 0.9 * T and t1 - t0 < 1.2 * T
        if len(first) == 1 and len(second) == 1 and in_time:
            qualifying += 1
            a, b = first[0].cmd.jnt_pos, second[0].cmd.jnt_pos
            assert np.max(np.abs(a - before)) > 1e-5 and np.max(np.abs(b - a)) > 1e-5
            assert np.all(np.abs(b - a) <= step_max) and np.all(np.abs(a - before) <= step_max)
            assert np.all(np.abs((b - a) - (a - before)) <= 20.0 * T ** 2 + 4e-6)
        krc.answers += [(fri.InterfaceState.CMD, p.cmd.jnt_pos.copy()) for p in first + second]
    assert qualifying >= 2
    # a stall of the I/O process over three measurements: one step in all three answers
    before = krc.answers[-1][1]
    os.kill(pid, signal.SIGSTOP)
    for _ in range(3):
        krc.sock.sendto(krc.packet(), krc.remote)
        krc.seq += 1
        time.sleep(T)
    os.kill(pid, signal.SIGCONT)
    batch = krc.receive()
    assert len(batch) == 3
    for p in batch:
        assert np.all(np.abs(p.cmd.jnt_pos - before) <= step_max)
    assert io.stop()["fault"] == "NONE"


def test_leaving_command_mode_and_silences():
    with krc_running() as (krc, io):
        _leaving_command_mode_and_silences(krc, io)


def _leaving_command_mode_and_silences(krc, io):
    path = trocar_path(0.5)
    start_command_mode(krc, path)
    krc.run(10, state=fri.InterfaceState.MON, commands=path)  # the KRC falls back to monitor
    for state, q in krc.answers[-5:]:
        assert state == fri.InterfaceState.MON
    assert status(io)[faults.FAULT_CODE] == FaultCode.FRI_NOT_COMMAND
    time.sleep(0.2)  # 200 ms of silence: the status says OFF (disengage), not yet a timeout
    s = status(io)
    assert s[faults.FRI_STATE] == faults.FRI_STATE_OFF
    assert faults.status_fault(s) != FaultCode.NONE
    krc.run(5, state=fri.InterfaceState.MON)
    time.sleep(0.35)  # longer than the fault timeout
    stats = io.stop()
    assert stats["faults"]["FRI_NOT_COMMAND"] == 1 and stats["faults"]["KRC_TIMEOUT"] == 1
    assert stats["fault"] == "FRI_NOT_COMMAND"  # the first one is reported
    assert_safe_wire(krc.answers, krc.cycle)


def test_stale_command_holds_then_faults():
    with krc_running() as (krc, io):
        _stale_command_holds_then_faults(krc, io)


def _stale_command_holds_then_faults(krc, io):
    path = trocar_path(1.0)
    start_command_mode(krc, path)
    krc.run(25, commands=path)
    krc.run(45)  # no command from the diagram: hold after 20 ms (braking within the limits)
    held = np.array([a for _, a in krc.answers[-8:]])
    assert np.ptp(held, axis=0).max() < 1e-6
    assert status(io)[faults.FAULT_CODE] == FaultCode.NONE  # holding, no fault yet
    krc.run(30)  # 120 ms more
    assert status(io)[faults.FAULT_CODE] == FaultCode.COMMAND_STALE
    assert_safe_wire(krc.answers, krc.cycle)
    io.clear_fault()  # cleared: it follows fresh commands again
    time.sleep(0.01)
    assert status(io)[faults.FAULT_CODE] == FaultCode.NONE


def test_the_command_on_the_wire_is_checked_last(krc_io):
    krc, io = krc_io
    path = trocar_path(1.0)
    start_command_mode(krc, path)
    io.command(np.full(7, np.nan))  # a non-finite command from the diagram
    krc.run(5)
    assert status(io)[faults.FAULT_CODE] == FaultCode.COMMAND_REJECTED
    io.clear_fault()
    # the robot stops following: the command would drift beyond max_deviation from the measured
    krc.follow = False
    far = Q0 + 0.5
    far = np.minimum(far, KIN.q_max - 0.01)
    krc.run(100, commands=[far])
    stats = io.stop()
    assert stats["faults"]["COMMAND_REJECTED"] >= 2 and stats["rejected_commands"] >= 1
    for _, q in krc.answers:
        assert np.max(np.abs(q - krc.q)) <= io.config.max_deviation + 1e-6
    assert_safe_wire(krc.answers, krc.cycle, trocar=False)


def test_one_millisecond_cycle():
    with running(fri_cycle=0.001, fault_timeout=1.0) as io:  # (see krc_io)
        krc = Krc(io, 0.001)
        path = trocar_path(1.0)
        krc.run(20, state=fri.InterfaceState.MON)
        krc.run(600, commands=path)
        assert_safe_wire(krc.answers, 0.001)
        stats = io.stop()
        krc.close()
    assert stats["fault"] == "NONE", stats["fault_events"]
    assert stats["answered"] >= 600
    # the step is the configured cycle's: 1 ms, not the 4 ms default
    steps = np.array([np.max(np.abs(b[1] - a[1]) / QD_MAX) for a, b in
                      zip(krc.answers[20:], krc.answers[21:])])
    assert steps.max() <= 0.001 + 2e-6


def test_config_refuses_bad_values():
    for kw in ({"max_deviation": np.nan}, {"max_deviation": 0.0}, {"max_deviation": -1.0},
               {"fri_cycle": 0.0}, {"fri_cycle": 0.0005}, {"fri_cycle": 0.2},
               {"command_timeout": 0.3}, {"krc_address": "not-an-ip"},
               {"trocar": [0.5, 0.0]}, {"trocar": [0.5, np.nan, 0.4]}, {"catch_up_step": 0.0},
               {"tool_length": -0.6}, {"cpu_wakeup_latency_us": -1.0},
               {"cpu_wakeup_latency_us": np.nan}, {"cpu_wakeup_latency_us": 1e10}):
        with pytest.raises(ValueError):
            iop.IoConfig(**kw).validate()


def test_the_cpu_wakeup_latency_is_held_for_the_process_life(tmp_path):
    """The I/O process holds the PM QoS request (/dev/cpu_dma_latency open, the bound written)
    and says so; None does not ask; a refusal is a note, never fatal."""
    qos = os.path.realpath(iop.PM_QOS_DEVICE)
    with running(cpu_wakeup_latency_us=0.0) as io:
        held = [os.readlink(f"/proc/{io.pid}/fd/{fd}") for fd in os.listdir(f"/proc/{io.pid}/fd")]
        note = [n for n in io.notes if "wake-up latency" in n]
        assert len(note) == 1, io.notes
        if os.access(iop.PM_QOS_DEVICE, os.W_OK):
            assert note[0].startswith("CPU wake-up latency held at <= 0 us"), note
            assert qos in held
        else:  # not root: refused, reported, the process runs
            assert note[0].startswith("cannot hold"), note
    with running(cpu_wakeup_latency_us=None) as io:  # None: not asked
        held = [os.readlink(f"/proc/{io.pid}/fd/{fd}") for fd in os.listdir(f"/proc/{io.pid}/fd")]
        assert qos not in held and not any("wake-up latency" in n for n in io.notes), io.notes
    fds = list(iop._pm_qos_fds)
    notes = iop.request_realtime(0, None, wakeup_latency_us=None)  # None: not asked
    assert not any("wake-up" in n for n in notes) and iop._pm_qos_fds == fds
    refused = iop.hold_wakeup_latency(5.0, device=str(tmp_path / "no-such-device"))
    assert refused.startswith("cannot hold the CPU wake-up latency at 5 us"), refused
    assert iop._pm_qos_fds == fds
    cfg = iop.IoConfig(cpu_wakeup_latency_us=None).validate()
    assert cfg.cpu_wakeup_latency_us is None


class Device:
    def __init__(self, io):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.remote = tuple(io.addresses["haptic"])
        self.seq = 0

    def send(self, p=(0.01, 0.0, 0.0), buttons=BUTTON_DEADMAN, seq=None, reserved=0):
        s = self.seq if seq is None else seq
        self.sock.sendto(haptic.DevicePacket(s, 0.001 * s, np.asarray(p, float), buttons,
                                             reserved).pack(), self.remote)
        if seq is None:
            self.seq += 1

    def force(self):
        try:
            return haptic.ControllerPacket.unpack(self.sock.recvfrom(256)[0])
        except (TimeoutError, socket.timeout):
            return None


def test_haptic_peer_lock_sequence_and_validation():
    with running(force_limit=2.0, device_timeout=0.3) as io:
        dev, other = Device(io), Device(io)
        io.force([0.0, 0.0, 5.0])
        dev.send()
        f = dev.force()
        assert f.flags == haptic.FLAG_FORCE_ENABLED and f.force == pytest.approx([0, 0, 2.0])
        s = io.state()
        np.testing.assert_allclose(s[iop.ST_P_DEV], [0.01, 0, 0])
        assert s[iop.ST_BUTTONS] == BUTTON_DEADMAN
        for _ in range(20):  # a second sender takes nothing over and gets no force
            other.send(p=(0.05, 0.05, 0.05))
        assert other.force() is None
        dev.send(seq=0)  # a duplicate
        assert dev.force() is None
        np.testing.assert_allclose(io.state()[iop.ST_P_DEV], [0.01, 0, 0])
        dev.send(p=(np.nan, 0, 0))  # NaN: a fault, zero force with the fault flag
        f = dev.force()
        assert f.flags == haptic.FLAG_FAULT and np.all(f.force == 0.0)
        assert status(io)[faults.FAULT_CODE] == FaultCode.BAD_DEVICE_PACKET
        dev.send(p=(1e30, 0, 0))
        dev.send(buttons=0x80)
        dev.send(reserved=1)  # HAPTIC/1's reserved word must be 0
        dev.force(), dev.force(), dev.force()
        np.testing.assert_allclose(io.state()[iop.ST_P_DEV], [0.01, 0, 0])  # never used
        time.sleep(0.4)  # silent: a device timeout
        stats = io.stop()
    assert stats["faults"]["BAD_DEVICE_PACKET"] == 4 and stats["faults"]["DEVICE_TIMEOUT"] == 1
    assert [d for _, code, d in stats["fault_events"] if code == "BAD_DEVICE_PACKET"][-1] == \
        "reserved word 0x1 (HAPTIC/1: 0)"
    assert stats["dropped"] == {"haptic.foreign_source": 20, "haptic.stale_sequence": 1}


def test_a_torn_state_read_is_the_last_copy_not_a_dead_io_process():
    """A read of the STATE slot that finds the writer mid-write (its CPU stolen inside the write)
    returns the last consistent copy: the station's status is not IO_PROCESS for it, only once the
    heartbeat is older than the fault timeout (before, one such read ended a run)."""
    with running(fault_timeout=0.5, command_timeout=0.1) as io:
        t_end = time.monotonic() + 5.0
        while (io.state() is None) and time.monotonic() < t_end:
            time.sleep(0.01)
        os.kill(io.pid, signal.SIGSTOP)  # the writer stops, as if mid-write
        try:
            last = io.state()
            seq = io.slots["state"]._seq
            s0 = seq[0]
            seq[0] = s0 + 1.0  # odd: a write in progress, for every try of the read
            assert io.slots["state"].read() is None
            np.testing.assert_array_equal(io.state(), last)
            assert read_status(io)[1][faults.FAULT_CODE] != FaultCode.IO_PROCESS
            time.sleep(0.6)  # the heartbeat ages past the fault timeout: now it is the process's
            assert read_status(io)[1][faults.FAULT_CODE] == FaultCode.IO_PROCESS
            seq[0] = s0
        finally:
            os.kill(io.pid, signal.SIGCONT)


def test_against_the_krc_emulator_and_a_dead_io_process():
    with running() as io:
        emu = emulators.KrcEmulator(emulators.KrcEmulatorConfig(
            cycle=0.004, remote_port=io.addresses["fri"][1], duration=1.5, command_after=0.1,
            command_quality=fri.Quality.OK, fallback_quality=fri.Quality.BAD))
        emu.start()
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            s = io.state()
            if s is not None and s[iop.ST_N_MSR] > 0:
                io.command(s[iop.ST_Q_SENT] if s[iop.ST_STATUS][0] == 2 else s[iop.ST_Q_MSR])
            time.sleep(0.004)
        stats = emu.join(3.0)
        assert stats["nonfinite_commands"] == 0 and "CMD" in [s for _, s in stats["transitions"]]
        assert stats["answer_rate"] > 0.8
        # the cycles not answered within the cycle, each by its send time
        assert len(stats["misses"]) == round(stats["sent"] * (1 - stats["answer_rate_in_cycle"]))
        assert read_status(io)[1][faults.FAULT_CODE] != FaultCode.IO_PROCESS
        io._worker.kill()  # the I/O process dies: the station's status says so
        io._worker.wait(2.0)
        assert read_status(io)[1][faults.FAULT_CODE] == FaultCode.IO_PROCESS


def test_catch_up_after_a_hold_stays_on_the_trocar():
    """The diagram stalls 160 ms (the I/O process holds after 20 ms) and comes back 400 ms further
    along its path (its tip 11 mm away): the command catches up through trocar-consistent
    configurations (IoConfig.trocar), every command on the wire within 0.1 mm of the trocar (the
    straight joint-space line, without a trocar configured, leaves it by about 1.8 mm here)."""
    with krc_running(fault_timeout=1.0) as (krc, io):
        path = trocar_path(2.0)
        start_command_mode(krc, path)
        krc.run(50, commands=path)
        krc.run(40)  # no fresh command: a hold
        resume = path[krc._k + 40 + 60:].copy()  # the diagram's command after the stall
        krc.run(450, commands=resume)  # to the path's end and a while at it
        assert_safe_wire(krc.answers, krc.cycle)
        stats = io.stop()
    assert stats["fault"] == "NONE", stats["fault_events"]
    assert stats["catch_up_cycles"] > 10 and stats["catch_up_fallbacks"] == 0
    assert stats["trocar_error_max_mm"] < 0.1
    assert np.max(np.abs(krc.q - resume[-1])) < 0.02  # caught up


def test_catch_up_after_a_krc_silence_at_speed_stays_on_the_trocar():
    """The KRC falls silent for 200 ms while the robot follows the path and the diagram's command
    goes on: the catch-up starts with the ramp at speed, and still every command on the wire is
    within 0.1 mm of the trocar (a look-ahead growing with the ramp's stopping distance made the
    catch-up speed up to the velocity limit and its chords leave the trocar by up to 1.2 mm)."""
    with krc_running(fault_timeout=1.0) as (krc, io):
        path = trocar_path(3.0)
        start_command_mode(krc, path)
        krc.run(200, commands=path)  # moving along the path at its full speed
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < 0.2:  # the KRC silent; the diagram's command goes on
            krc._k += 1
            io.command(path[min(int(krc._k * krc.cycle * 250.0), len(path) - 1)])
            time.sleep(krc.cycle)
        krc.run(150, commands=path)
        assert_safe_wire(krc.answers, krc.cycle)
        stats = io.stop()
    assert stats["catch_up_cycles"] > 10 and stats["trocar_error_max_mm"] < 0.1, (
        stats["catch_up_cycles"], stats["trocar_error_max_mm"])


def test_a_fast_stream_is_followed_not_caught_up():
    """The diagram's stream swinging the elbow (the arm angle at a fixed tip, joint 1 at about
    1.1 rad/s, as the redundancy resolution does at a run's start) lags the ramp by its stopping
    distance (about 0.035 rad here): followed as it is, not taken for a catch-up (a fixed
    look-ahead of catch_up_step did, and capped joint 1 at sqrt(2 a_max catch_up_step), 0.6
    rad/s: the lag grew to 0.2 rad in a dry run). A target farther (after a hold) is caught up
    through a configuration on the trocar catch_up_step ahead (a look-ahead of the reach left the
    trocar: test_catch_up_after_a_krc_silence_at_speed_stays_on_the_trocar)."""
    X0 = KIN.forward(Q0)
    pose = TROCAR.tip_pose(X0[:3, 3], TROCAR.roll(X0[:3, :3])).X_BT
    qs, q = [], Q0
    for eta in 0.6 * np.arange(0.0, 0.6, 0.004):  # 0.6 rad/s, 250 per second
        sol = KIN.inverse(pose, eta, q_near=q)
        assert sol.ok
        q = sol.q
        qs.append(q)
    path = np.array(qs)
    loop = iop.IoLoop(iop.IoConfig(fri_host="127.0.0.1", fri_port=0, haptic_port=0,
                                   **REAL_TROCAR), iop.make_buffer(
                                       bytearray(8 * (1 + iop.buffer_size()))))
    try:
        k = 60
        loop.q_sent[:], loop.dq_sent[:] = path[k], path[k] - path[k - 1]
        assert abs(loop.dq_sent[0]) / loop.T > 1.0  # joint 1 [rad/s]
        lag = path[k + 8]  # 32 ms ahead
        assert np.max(np.abs(lag - path[k])) > 0.03
        assert loop._on_trocar(lag) is lag and loop.catch_up_cycles == 0
        far = path[k + 40]  # after a hold
        via = loop._on_trocar(far)
        assert loop.catch_up_cycles == 1 and loop.catch_up_fallbacks == 0
        ahead = np.max(np.abs(via - path[k]))  # catch_up_step ahead on the path, not the reach
        assert 0.5 * loop.config.catch_up_step < ahead <= 1.5 * loop.config.catch_up_step
        X = KIN.forward(via)
        assert rcm_error(KIN.forward_flange(via)[:3, 3], X[:3, 3], TROCAR.p_BC) < 1e-9
    finally:
        loop.close()


def test_where_misses_went_against_the_steal_of_each_cpu():
    """`bench hardware`'s evidence: a miss whose window saw its CPU stolen is counted as such,
    against how often any cycle's window is stolen; the rate over the unstolen cycles."""
    from vf_drake.bench.hardware import where_misses_went

    t = np.arange(0.0, 10.0, 0.005)
    steal = np.zeros((t.size, 2))
    steal[t >= 5.0, 1] += 0.008  # the I/O process's CPU (1) stolen for 8 ms at 5 s
    steal[t >= 8.0, 0] += 0.004  # the emulator's (0) for 4 ms at 8 s
    samples = {"steal_source": "sched_debug", "t": t.tolist(), "steal": steal.tolist(),
               "procs": [[None, None]] * t.size, "rt_throttled": [[0, 0]] * t.size,
               "other_rt": [[1.0, [[99, "python", 1, 80], [98, "emu", 0, 70]]], [2.0, []]]}
    misses = [4.995 + 0.001 * k for k in range(6)] + [7.9985, 2.0]  # (the steal: 4.995-5 s)
    e = where_misses_went(samples, misses, 0.001, io_cpu=1, krc_cpu=0)
    assert e["misses"] == 8
    assert e["misses_io_cpu_stolen"] == 6 and e["misses_emulator_cpu_stolen_only"] == 1
    assert e["misses_without_steal"] == 1 and e["steal_ms_per_cpu"] == pytest.approx([4.0, 8.0])
    assert 0 < e["cycles_io_cpu_stolen"] < 0.002 and 0 < e["cycles_emulator_cpu_stolen"] < 0.002
    # one miss in about 9,400 cycles of the span (0.5 s after its start to 0.1 s before its end)
    assert 1 - 1 / 9300 < e["answered_in_cycle_without_steal"] < 1 - 1 / 9500
    # another session's I/O process at the same priority on the remote's CPU, one second of two
    assert e["other_rt_on_io_cpu_s"] == 1 and e["other_rt_on_io_cpu"] == ["python[99] FIFO 80"]


def test_cpu_sampler_reads_steal_and_a_process_schedule():
    from vf_drake.bench import cpu_sampler

    calls = []

    def stop(timeout):
        time.sleep(timeout)
        calls.append(timeout)
        return len(calls) >= 4

    out = cpu_sampler.sample(0.01, [str(os.getpid())], stop)
    assert out["steal_source"] in ("sched_debug", "proc_stat") and len(out["t"]) == 4
    assert len(out["other_rt"]) == 1 and all(r[0] != os.getpid() for r in out["other_rt"][0][1])
    assert len(out["steal"][0]) == len(os.sched_getaffinity(0)) or len(out["steal"][0]) >= 1
    assert all(b >= a - 1e-6 for a, b in zip(out["steal"][0], out["steal"][-1]))  # cumulative
    run, delay, vol, inv = out["procs"][-1][0]
    assert run > 0 and delay >= 0 and vol >= 0 and inv >= 0
    json.dumps(out)  # what the sampler's process prints


def _pacing(arrivals, cycle=0.004):
    """Which of the arrival times (kernel stamps, time.time() clock, in the future: every answer
    in time) step in an IoLoop's pacing (_step_due; a step spends one token, as _answer does)."""
    loop = iop.IoLoop(iop.IoConfig(fri_host="127.0.0.1", fri_port=0, haptic_port=0,
                                   fri_cycle=cycle),
                      iop.make_buffer(bytearray(8 * (1 + iop.buffer_size()))))
    try:
        stepped = []
        for t in arrivals:
            due = loop._step_due(t)
            if due:
                loop._step_budget -= 1.0
            stepped.append(due)
        return np.array(stepped)
    finally:
        loop.close()


def test_the_steps_pacing_never_repeats_a_command_for_jitter_within_025_of_a_cycle():
    """Measurements early or late by up to 0.24 of a cycle (the bound: (STEP_BURST - 1) / 2),
    however often (alternating, random, late-then-early pairs), with the KRC's clock within
    CLOCK_TOLERANCE of ours: every one steps; after a silence, the first measurement steps too."""
    T, n, J = 0.004, 5000, 0.24
    assert J < (iop.STEP_BURST - 1) / 2
    t0 = time.time() + 1e3
    k = np.arange(n)
    rng = np.random.default_rng(0)
    for clock in (1.0, 1.0 - 5e-4, 1.0 + 5e-4):
        for jitter in (J * (-1.0) ** k, rng.uniform(-J, J, n),
                       np.where(k % 10 == 3, J, np.where(k % 10 == 4, -J, 0.0))):
            assert _pacing(t0 + (k * clock + jitter) * T).all()
    silence = np.r_[np.arange(100), np.arange(110, 200)] * T
    assert _pacing(t0 + silence).all()


def test_the_steps_pacing_holds_a_flood_and_a_fast_krc_to_one_step_a_cycle():
    """Ten measurements a cycle for 1000 cycles, or a KRC 1 % faster than its cycle: at most one
    step a cycle of arrival time (times 1 + CLOCK_TOLERANCE) after a head start of
    STEP_BURST - 1."""
    T = 0.004
    t0 = time.time() + 1e3
    flood = t0 + np.sort(np.random.default_rng(1).uniform(0.0, 1000 * T, 10000))
    steps = _pacing(flood).sum()
    assert 990 <= steps <= 1000 * (1 + iop.CLOCK_TOLERANCE) + iop.STEP_BURST, steps
    fast = t0 + np.arange(1000) * 0.99 * T
    steps = _pacing(fast).sum()
    assert 980 <= steps <= 990 * (1 + iop.CLOCK_TOLERANCE) + iop.STEP_BURST, steps
    assert _pacing(np.full(5, t0)).sum() == 1  # five at one instant: one step
    # answers not in time (sent a cycle after their measurement arrived) never step
    assert not _pacing(time.time() - 1.0 + np.arange(10) * T).any()


TRACE = """\
# tracer: nop
          <idle>-0       [001] dN.2. 100.000000: sched_wakeup: comm=python3 pid=42 prio=19 target_cpu=001
          <idle>-0       [001] d..2. 100.000010: sched_switch: prev_comm=swapper/1 prev_pid=0 prev_prio=120 prev_state=R ==> next_comm=python3 next_pid=42 next_prio=19
         python3-42      [001] d..2. 100.000100: sched_switch: prev_comm=python3 prev_pid=42 prev_prio=19 prev_state=S ==> next_comm=hog next_pid=7 next_prio=9
             hog-7       [001] dN.2. 100.001000: sched_wakeup: comm=python3 pid=42 prio=19 target_cpu=001
             hog-7       [001] d..2. 100.004000: sched_switch: prev_comm=hog prev_pid=7 prev_prio=9 prev_state=S ==> next_comm=kworker/1:0 next_pid=9 next_prio=120
     kworker/1:0-9       [001] d..2. 100.004500: sched_switch: prev_comm=kworker/1:0 prev_pid=9 prev_prio=120 prev_state=I ==> next_comm=python3 next_pid=42 next_prio=19
         python3-42      [001] d..2. 100.005000: sched_switch: prev_comm=python3 prev_pid=42 prev_prio=19 prev_state=R ==> next_comm=hog next_pid=7 next_prio=9
             hog-7       [001] d..2. 100.005200: sched_switch: prev_comm=hog prev_pid=7 prev_prio=9 prev_state=S ==> next_comm=python3 next_pid=42 next_prio=19
"""


def test_sched_trace_says_who_ran_while_a_process_waited():
    """bench.sched_trace on an ftrace excerpt: pid 42 woke at 100.001 s and ran at 100.0045 s
    (3 ms of 'hog', then 0.5 ms of a kworker), then was preempted by 'hog' for 0.2 ms."""
    from vf_drake.bench import sched_trace

    w = sorted(sched_trace.waits(TRACE.splitlines(), [42])[42], key=lambda x: -x[0])
    assert len(w) == 3
    wait, since, cpu, who = w[0]
    assert wait == pytest.approx(3.5e-3) and since == pytest.approx(100.001) and cpu == 1
    assert who[0][0] == "hog:7" and who[0][1] == pytest.approx(3e-3)
    assert who[1][0] == "kworker/1:0:9" and who[1][1] == pytest.approx(5e-4)
    assert w[1][0] == pytest.approx(2e-4) and w[1][3] == [("hog:7", pytest.approx(2e-4))]
    assert w[2][0] == pytest.approx(1e-5)  # the first wake-up, from idle


def test_every_command_on_the_wire_is_on_the_trocar_whatever_the_diagram_sends():
    """The diagram's commands off the trocar by up to 0.64 mm (each the joint-space chord point
    halfway to the path 0.16 s ahead: the joint guard passes such steps up to
    safety.max_rcm_error, 1 mm), streamed at 0.71x real time (a diagram behind real time), a
    100 ms stall (a hold) and the catch-up: the I/O process projects targets and steps onto the
    trocar, so every command on the wire is within 0.1 mm of it (before, the wire followed the
    diagram: 0.6 mm off)."""
    with krc_running(fault_timeout=1.0) as (krc, io):
        path = trocar_path(1.6)
        off = 0.5 * (path[:-40] + path[40:])
        rate = 0.71 * 250.0
        krc.run(10, state=fri.InterfaceState.MON)
        io.armed = True
        krc.run(125, commands=off, rate=rate)
        krc.run(25)  # no fresh command: a hold
        resume = off[int(krc._k * krc.cycle * rate) + 10:].copy()
        krc.run(150, commands=resume, rate=rate)
        assert_safe_wire(krc.answers, krc.cycle)
        stats = io.stop()
    assert stats["fault"] == "NONE", stats["fault_events"]
    assert stats["target_trocar_error_max_mm"] > 0.3  # the diagram's commands were off it
    assert stats["trocar_error_max_mm"] < 0.1 and stats["trocar_projections"] > 0
    assert stats["trocar_projection_failures"] == 0


def test_the_command_on_the_wire_keeps_the_limit_margin(monkeypatch):
    """`vf-drake hardware` gives the I/O process the scenario's safety.joint_margin as its
    limit_margin (the simulated chain's command margin); over the wire a diagram's command just
    inside a joint limit stops that margin short of it."""
    from vf_drake.apps import hardware as app
    from vf_drake.scenario import load_scenario

    class Built(Exception):
        pass

    def capture(config):
        raise Built(config)

    monkeypatch.setattr(app.iop, "IoProcess", capture)
    with pytest.raises(Built) as built:
        app.run_hardware(duration=1.0)
    margin = built.value.args[0].limit_margin
    assert margin == load_scenario("default").safety.joint_margin > 0
    monkeypatch.undo()
    with krc_running(fault_timeout=1.0, limit_margin=margin) as (krc, io):
        krc.q = Q0.copy()
        krc.q[0] = KIN.q_max[0] - 0.01  # near joint 1's upper limit
        krc.run(10, state=fri.InterfaceState.MON)
        io.armed = True
        target = krc.q.copy()
        target[0] = KIN.q_max[0] - 0.001  # within the limits, beyond the margin
        krc.run(100, commands=[target])
        stats = io.stop()
    q1 = np.array([q[0] for state, q in krc.answers if state == fri.InterfaceState.CMD])
    # as sent (float32): never beyond the margin, and up to it
    assert q1.max() <= KIN.q_max[0] - margin and q1.max() > KIN.q_max[0] - margin - 1e-3, stats
    assert_safe_wire(krc.answers, krc.cycle, trocar=False)
    # landing on the margin is no fault (its float32 on the wire once rounded past it: rejected)
    assert stats["fault"] == "NONE" and stats["rejected_commands"] == 0, stats["fault_events"]


def test_a_mirror_between_the_margin_and_the_limit_is_no_fault():
    """limit_margin keeps the commands inside the joint limits; in monitor mode the measured joints
    within the limits but inside the margin band are mirrored as they are, no fault."""
    margin = np.radians(0.2)
    with krc_running(fault_timeout=1.0, limit_margin=margin) as (krc, io):
        krc.q = Q0.copy()
        krc.q[3] = KIN.q_max[3] - 0.5 * margin
        krc.run(20, state=fri.InterfaceState.MON)
        stats = io.stop()
    assert stats["fault"] == "NONE" and stats["rejected_commands"] == 0, stats["fault_events"]
    for state, q in krc.answers:
        np.testing.assert_array_equal(q, krc.q.astype(np.float32))


def test_the_supervisors_fault_raises_the_device_fault_flag():
    """HapticMaster with the supervisor's state connected: with a good station status (the KRC in
    command mode, the device fresh) a HAPTIC/1 peer on 127.0.0.1 gets the force without the fault
    flag while the supervisor is ENABLED, and zero force with the fault flag once it is in FAULT
    (a fault only the supervisor latched)."""
    from pydrake.systems.analysis import Simulator

    from vf_drake.station.hardware import HapticMaster
    from vf_drake.systems.supervisor import ENABLED, FAULT

    with krc_running(fault_timeout=1.0, command_timeout=0.5, device_timeout=0.5) as (krc, io):
        dev = Device(io)
        try:
            krc.run(10, state=fri.InterfaceState.MON)
            io.armed = True
            dev.send()
            assert dev.force() is not None
            master = HapticMaster(io, period=0.001)
            context = master.CreateDefaultContext()
            master.GetInputPort("force").FixValue(context, [0.0, 0.0, 1.0])
            simulator = Simulator(master, context)

            def run(state, n=25):
                master.GetInputPort("state").FixValue(context, [float(state)])
                replies = []
                for _ in range(n):
                    krc.run(1, commands=[Q0])
                    simulator.AdvanceTo(context.get_time() + 0.002)
                    dev.send()
                    reply = dev.force()
                    if reply is not None:
                        replies.append(reply)
                return replies

            engaged = run(ENABLED)
            assert faults.status_fault(status(io), 0.5) == FaultCode.NONE
            assert not master.status(context)["fault"]
            last = engaged[-1]
            assert not last.flags & 2 and np.allclose(last.force, [0.0, 0.0, 1.0]), engaged[-5:]
            faulted = run(FAULT)
            assert faults.status_fault(status(io), 0.5) == FaultCode.NONE  # the supervisor's alone
            assert master.status(context)["fault"]
            last = faulted[-1]
            assert last.flags & 2 and np.all(last.force == 0.0), faulted[-5:]
        finally:
            dev.sock.close()


def test_arrival_gaps_reports_the_silences_by_the_arrival_stamps():
    g = iop.ArrivalGaps(timeout=0.2)
    assert g.figures() == {"max_ms": 0.0, "timeout_ms": 200.0, "over_timeout": 0, "first": [],
                           "open_ms": None}
    t0 = time.time() - 10.0
    for t in (t0, t0 + 0.004, t0 + 0.008, t0 + 0.3, t0 + 0.304, t0 + 0.5):
        g.add(t)
    f = g.figures()
    assert f["max_ms"] == pytest.approx(292.0, abs=1e-3) and f["over_timeout"] == 1
    assert f["first"] == [(round(t0 + 0.3, 6), pytest.approx(292.0, abs=1e-3))]
    # the newest packet is 9.5 s old: a silence not ended
    assert f["open_ms"] == pytest.approx(9500.0, abs=100.0)
    g.add(time.time())
    assert g.figures()["open_ms"] is None and g.figures()["over_timeout"] == 2
