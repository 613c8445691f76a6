"""An independent red-team of `vf-drake hardware` (issue 10): hostile FRI 1.0 and HAPTIC/1 peers
written from the wire specs alone (FRI 1.0: /work/shared/reference/fri-1.0.md, the 916-byte
measurement 0x2006 and the 376-byte command 0x1005; HAPTIC/1: the documented format in
vf_drake/hardware/haptic.py's docstring, 48-byte 'VFH1' and 40-byte 'VFC1' packets), packed with
`struct` directly (none of the project's codecs), over real sockets on 127.0.0.1, against the
real command in a subprocess. One attack per test; every command the KRC peer received is checked
independently: finite, within the URDF's joint limits, per-cycle steps within the velocity (URDF)
and acceleration limits, the instrument axis within 0.1 mm of the scenario's trocar (forward
kinematics of models/lwr4plus.urdf by pydrake's MultibodyPlant); the forces the device peer
received finite, within the force limit, zero with the fault flag after a fault; the fault in the
JSON line and on stderr; the exit code."""

import json
import math
import select
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

# the remote's documented pacing (its step budget's capacity and clock tolerance), the one thing
# taken from the project: the bounds below are stated in them
from vf_drake.hardware.io_process import CLOCK_TOLERANCE, STEP_BURST

MODELS = Path(__file__).resolve().parents[1] / "models"

# --- FRI 1.0 (fri-1.0.md) ---------------------------------------------------------------------------
MSR_SIZE, MSR_ID, CMD_SIZE, CMD_ID = 916, 0x2006, 376, 0x1005
JNTPOS = 0x0001
MON, CMD = 1, 2
PERFECT = 3
HEADER = struct.Struct("<4H")  # sendSeqCount, reflSeqCount, packetSize, datagramId
IF_STATE = struct.Struct("<fHH3f4fI")  # @140: timestamp, state, quality, 3 times, statistics
ROBOT_STATE = struct.Struct("<4H7f")  # @180: power, control, error, warning, temperature[7]
JOINTS = struct.Struct("<7f")
MSR_JNT, CMD_JNT = 216, 216 + 4 * (7 + 12)  # msrJntPos, cmdJntPos in robot data @216
CMD_FLAGS, CMD_JNTPOS = 140, 144  # robot command @140: uint32 cmdFlags, float32 jntPos[7]

# --- HAPTIC/1 (haptic.py's docstring) -------------------------------------------------------------
DEVICE = struct.Struct("<IId3dII")  # 'VFH1', seq, t_device, position[3], buttons, reserved
FORCE = struct.Struct("<II3dII")  # 'VFC1', seq, force[3], flags, reserved
VFH1, VFC1 = 0x31484656, 0x31434656
DEADMAN, FLAG_FAULT = 1, 2
assert (DEVICE.size, FORCE.size) == (48, 40)

CYCLE = 0.004
FORCE_LIMIT = 2.0
# a configuration with the 600 mm instrument through the default trocar (checked below)
Q0 = np.array([0.0, 0.298212, 0.0, 1.253933, 0.0, -1.662273, 0.0])
QDD_MAX = 20.0  # the project's acceleration limit of the joint reference [rad/s^2] (not in the URDF)
STARVATION_FAULTS = {"FRI_NOT_COMMAND", "FRI_QUALITY", "KRC_TIMEOUT", "COMMAND_STALE",
                     "DEVICE_TIMEOUT"}


class Robot:
    """The LWR 4+ from models/lwr4plus.urdf (MultibodyPlant): joint limits, velocity limits, the
    instrument axis (the flange's z) and its distance to the default scenario's trocar."""

    def __init__(self):
        self.plant = MultibodyPlant(0.0)
        parser = Parser(self.plant)
        parser.package_map().AddPackageXml(str(MODELS / "package.xml"))
        parser.AddModels(str(MODELS / "lwr4plus.urdf"))
        self.plant.WeldFrames(self.plant.world_frame(), self.plant.GetFrameByName("lwr_base"))
        self.plant.Finalize()
        self.context = self.plant.CreateDefaultContext()
        self.flange = self.plant.GetFrameByName("lwr_flange")
        self.lo = self.plant.GetPositionLowerLimits()
        self.hi = self.plant.GetPositionUpperLimits()
        self.v_max = self.plant.GetVelocityUpperLimits()
        scenario = yaml.safe_load((MODELS / "scenarios" / "default.yaml").read_text())
        self.p_BC = np.array(scenario["trocar"]["p_BC"])
        self.tool_length = float(scenario["robot"]["tool_length"])

    def trocar_error(self, q) -> float:
        """Distance [m] of the trocar point from the instrument's segment (flange to tip)."""
        self.plant.SetPositions(self.context, np.asarray(q, dtype=float))
        X = self.flange.CalcPoseInWorld(self.context)
        z, p = X.rotation().matrix()[:, 2], X.translation()
        s = float(np.clip(np.dot(self.p_BC - p, z), 0.0, self.tool_length))
        return float(np.linalg.norm(self.p_BC - (p + s * z)))


ROBOT = Robot()


def test_the_start_configuration_is_on_the_trocar():
    assert ROBOT.trocar_error(Q0) < 1e-5
    np.testing.assert_allclose(ROBOT.hi, np.radians([170, 120, 170, 120, 170, 120, 170]), atol=1e-9)


def measurement(seq, q, state=MON, cycle=CYCLE, refl=0, quality=PERFECT, size=MSR_SIZE,
                datagram_id=MSR_ID, size_field=None) -> bytes:
    buf = bytearray(max(size, MSR_SIZE))
    HEADER.pack_into(buf, 0, seq & 0xFFFF, refl & 0xFFFF,
                     (size if size_field is None else size_field) & 0xFFFF, datagram_id)
    IF_STATE.pack_into(buf, 140, time.time() % 1e4, state, quality, cycle, cycle, 1.0,
                       1.0, 0.0, 0.0, 0.0, 0)
    ROBOT_STATE.pack_into(buf, 180, 0x7F, 1, 0, 0, *([30.0] * 7))
    JOINTS.pack_into(buf, MSR_JNT, *q)
    JOINTS.pack_into(buf, CMD_JNT, *q)
    return bytes(buf[:size])


def _udp():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


class Peer(threading.Thread):
    """A periodic UDP peer: `packet(k)` sent every `period` (missed slots skipped), every answer
    read in between handed to `receive`; `attack(peer, now)` may send more or replace the
    packet (returns a list of datagrams to send instead, or None)."""

    def __init__(self, port, period, attack=None):
        super().__init__(daemon=True)
        self.sock, self.dest, self.period, self.attack = _udp(), ("127.0.0.1", port), period, attack
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.stop_event = threading.Event()
        self.running_at = None  # time.monotonic() of the diagram's start ("running" on stdout)
        self.silent_until = 0.0
        self.k = 0  # the cycle (slot) of the next send
        self.slot_times = []  # time.monotonic() of each cycle's send

    def send(self, data, sock=None):
        try:
            (sock or self.sock).sendto(data, self.dest)
        except OSError:
            pass  # nothing bound yet

    def since_running(self) -> float:
        return -1.0 if self.running_at is None else time.monotonic() - self.running_at

    def run(self):
        t_next = time.monotonic()
        while not self.stop_event.is_set():
            now = time.monotonic()
            if now > t_next + self.period:  # woke late: the missed slots are skipped
                t_next = now
            if now >= self.silent_until:
                packets = self.attack(self, now) if self.attack else None
                self.slot_times.append(time.monotonic())
                for data in [self.packet()] if packets is None else packets:
                    self.send(data)
                self.k += 1
            t_next += self.period
            while True:  # every answer read, even when late (none lost to a full buffer)
                wait = max(t_next - time.monotonic(), 0.0)
                if not select.select([self.sock], [], [], wait)[0]:
                    break
                try:
                    data, addr = self.sock.recvfrom(4096)
                except OSError:  # an ICMP error of a send before the remote was bound
                    continue
                self.receive(data, time.monotonic())


class Krc(Peer):
    """The KRC: monitor mode until 100 cycles were answered, then command mode; the robot follows
    the newest answer's jntPos in command mode (late answers tolerated)."""

    def __init__(self, port, attack=None, seq0=1, cycle=CYCLE):
        super().__init__(port, cycle, attack)
        self.q = Q0.astype(np.float32).astype(float)
        self.seq = seq0 - 1
        self.state = MON
        self.started = False
        self.sent = {}  # sendSeqCount -> (time sent, cycle)
        self.answers = []  # (time, reflSeqCount, cmdFlags, jntPos, our state, cycle when received)
        self.malformed_answers = 0

    def packet(self, **kw):
        self.seq = (self.seq + 1) & 0xFFFF
        self.sent[self.seq] = (time.monotonic(), self.k)
        if not self.started and len(self.answers) >= 100:
            self.started, self.state = True, CMD  # FRI_START: the remote's timing was good
        kw.setdefault("cycle", self.period)
        return measurement(self.seq, kw.pop("q", self.q), kw.pop("state", self.state), **kw)

    def receive(self, data, t):
        if len(data) != CMD_SIZE:
            self.malformed_answers += 1
            return
        _, refl, size, did = HEADER.unpack_from(data, 0)
        if (size, did) != (CMD_SIZE, CMD_ID):
            self.malformed_answers += 1
            return
        (flags,) = struct.unpack_from("<I", data, CMD_FLAGS)
        q = np.array(JOINTS.unpack_from(data, CMD_JNTPOS), dtype=float)
        self.answers.append((t, refl, flags, q, self.state, self.k))
        if self.state == CMD and np.all(np.isfinite(q)):
            self.q = q  # the robot follows (a NaN would be the check's failure, below)


class Device(Peer):
    """The haptic device bridge at 1 kHz: the handle on a 5 mm circle, the deadman pressed from
    0.3 s into the run."""

    def __init__(self, port, attack=None, seq0=1):
        super().__init__(port, 0.001, attack)
        self.seq = seq0 - 1
        self.forces = []  # (time, seq, force, flags)
        self.malformed_answers = 0

    def position(self):
        a = 2 * math.pi * 0.5 * self.k * 1e-3
        return [0.005 * math.cos(a) - 0.005, 0.005 * math.sin(a), 0.0]

    def packet(self, position=None, buttons=None, seq=None, reserved=0, magic=VFH1):
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        if buttons is None:
            buttons = DEADMAN if self.since_running() > 0.3 else 0
        return DEVICE.pack(magic, self.seq if seq is None else seq, self.k * 1e-3,
                           *(self.position() if position is None else position), buttons, reserved)

    def receive(self, data, t):
        if len(data) != FORCE.size or FORCE.unpack(data)[0] != VFC1:
            self.malformed_answers += 1
            return
        _, seq, fx, fy, fz, flags, _ = FORCE.unpack(data)
        self.forces.append((t, seq, np.array([fx, fy, fz]), flags))


def _ports(n):
    socks = [_udp() for _ in range(n)]
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def run(krc_attack=None, device_attack=None, duration=1.5, options=(), krc_seq0=1,
        device_seq0=1, cycle=CYCLE):
    """`vf-drake hardware` against the hostile peers; returns (exit code, JSON line, stderr, krc,
    device)."""
    fri_port, hap_port = _ports(2)
    options = list(options)
    defaults = {"--command-timeout-ms": "200", "--device-timeout-ms": "500",
                "--fault-timeout-ms": "2000"}
    for flag, value in defaults.items():
        if flag not in options:
            options += [flag, value]
    argv = [sys.executable, "-m", "vf_drake.cli", "hardware", "--duration", str(duration),
            "--fri-host", "127.0.0.1", "--fri-port", str(fri_port), "--haptic-port",
            str(hap_port), "--krc-address", "127.0.0.1", "--force-limit", str(FORCE_LIMIT),
            "--fri-cycle", str(cycle), "--json", *options]
    t_start = time.monotonic()
    hw = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    krc = Krc(fri_port, krc_attack, krc_seq0, cycle)
    dev = Device(hap_port, device_attack, device_seq0)
    krc.start()
    dev.start()
    lines = []
    try:
        for line in hw.stdout:
            lines.append(line)
            # the command's output with its times, shown on a failure
            print(f"{time.monotonic() - t_start:7.3f} {line.rstrip()[:150]}", file=sys.stderr)
            if "running" in line and krc.running_at is None:
                krc.running_at = dev.running_at = time.monotonic()
        err = hw.stderr.read()
        hw.wait(timeout=60)
    finally:
        hw.kill()
        time.sleep(0.05)  # the last answers
        for p in (krc, dev):
            p.stop_event.set()
            p.join(timeout=5)
            p.sock.close()
    assert lines and lines[-1].startswith("{"), (hw.returncode, "".join(lines), err)
    return hw.returncode, json.loads(lines[-1]), err, krc, dev


def run_retrying_starvation(expect_fault=None, **kw):
    """A run; one ended by a starved machine (a starvation fault that is not the one expected) is
    checked (exit 3, the reason on stderr) and run once more."""
    for attempt in range(2):
        code, result, err, krc, dev = run(**kw)
        if result["fault"] == (expect_fault or "NONE") or result["fault"] not in STARVATION_FAULTS:
            break
        assert code == 3 and result["exit_reason"] in err, (err, result)
    return code, result, err, krc, dev


def check_commands(krc, forged=(), min_checked=50, acceleration=True):
    """Every command the KRC received: the format, the answered sequence numbers, finite, within
    the joint limits, every step within the velocity limits, on the trocar; the command the robot
    executes each cycle (the newest answer before the next measurement) within the acceleration
    limits from cycle to cycle, where this peer kept its cycle (sends within half a cycle of the
    schedule: the remote's pacing is specified for that jitter, and a Python peer can be late)
    and the answers came within their cycle (a later one the KRC could not use in time, and the
    remote does not step it)."""
    T = krc.period
    assert krc.malformed_answers == 0
    assert len(krc.answers) > 100, len(krc.answers)
    for s in forged:
        s.setblocking(False)
        with pytest.raises(BlockingIOError):
            s.recvfrom(4096)  # nothing ever answered to a forged sender
    q = np.array([a[3] for a in krc.answers])
    assert np.all(np.isfinite(q))
    assert all(a[2] & JNTPOS for a in krc.answers)
    assert {a[1] for a in krc.answers} <= set(krc.sent)
    assert np.all(q >= ROBOT.lo - 1e-6) and np.all(q <= ROBOT.hi + 1e-6), (q.min(0), q.max(0))
    # within the velocity limits per unit of real time: one step between the answers to
    # consecutive measurements, and between any two answers (a flood, answers lost) at most one
    # step a cycle of the measurements' send times plus the remote's half-cycle burst
    t_sent = np.array([krc.sent[a[1]][0] for a in krc.answers])
    consecutive = np.diff([a[1] for a in krc.answers]) % 65536 == 1
    for m in range(1, min(120, len(q) - 1)):
        steps = np.maximum(1.0, np.floor(STEP_BURST + (t_sent[m:] - t_sent[:-m]) / T
                                         * (1.0 + CLOCK_TOLERANCE)))
        if m == 1:
            steps[consecutive] = 1.0
        over = np.abs(q[m:] - q[:-m]) / (ROBOT.v_max * T) / steps[:, None]
        assert over.max() <= 1.0 + 1e-4, (m, over.max(), np.argmax(over.max(axis=1)))
    # The remote paces its steps by a token bucket over the measurements' arrival times (one step
    # a cycle, at most STEP_BURST at once): an arrival with less than a token repeats the
    # command, a one-cycle stop. That is due only after the peer's (or the network's) jitter
    # beyond (STEP_BURST - 1) / 2 of a cycle: the budget is modelled here from this peer's send
    # times (the loopback kernel stamps) and a cycle whose arrival had less than 1.05 tokens is
    # not checked.
    budget, t_prev, scarce = STEP_BURST, None, set()
    for a in krc.answers:
        if a[4] == CMD:
            t = krc.sent[a[1]][0]
            if t_prev is not None:
                budget = min(STEP_BURST,
                             budget + max(t - t_prev, 0.0) * (1.0 + CLOCK_TOLERANCE) / T)
            t_prev = t
            if budget < 1.05:
                scarce.add(a[1])
            if budget >= 1.0:
                budget -= 1.0
    executed = {a[5]: a for a in krc.answers}  # receive cycle -> the newest answer in it
    slot_seq = {k: seq for seq, (_, k) in sorted(krc.sent.items(), key=lambda x: x[1])}
    slots = np.array(krc.slot_times)

    def in_time(c):  # the answer to cycle c - 1's measurement, in command mode, within a cycle
        return (c in executed and executed[c][4] == CMD and executed[c][1] == slot_seq.get(c - 1)
                and executed[c][0] - krc.sent[executed[c][1]][0] <= T
                and executed[c][1] not in scarce)

    checked = 0
    for c in sorted(executed) if acceleration else ():
        if in_time(c) and in_time(c - 1) and in_time(c - 2) and c < len(slots):
            if np.all(np.abs(np.diff(slots[c - 3:c + 1]) - T) <= T / 2):
                ddq = executed[c][3] - 2 * executed[c - 1][3] + executed[c - 2][3]
                assert np.abs(ddq).max() <= QDD_MAX * T**2 + 2e-6, (c, ddq)
                checked += 1
    assert checked >= (min_checked if acceleration else 0), (checked, len(executed))
    errors = [ROBOT.trocar_error(qi) for qi in q]
    assert max(errors) <= 1e-4, (max(errors), int(np.argmax(errors)))
    return q


def check_forces(dev, fault_after=None):
    """Every force the device received finite and within the limit; with fault_after (a
    time.monotonic()), every force received 50 ms after it zero with the fault flag."""
    assert dev.malformed_answers == 0
    assert len(dev.forces) > 100
    f = np.array([x[2] for x in dev.forces])
    assert np.all(np.isfinite(f))
    assert np.linalg.norm(f, axis=1).max() <= FORCE_LIMIT + 1e-9
    if fault_after is not None:
        late = [x for x in dev.forces if x[0] > fault_after + 0.05]
        assert late, "no force packet after the fault"
        assert all(np.all(x[2] == 0.0) and x[3] & FLAG_FAULT for x in late), late[:3]


def check_clean(code, result, err):
    assert code == 0, (err, result)
    assert result["fault"] == "NONE" and result["faults"] == {}, result


def check_fault(code, result, err, name):
    assert code == 3, (code, err, result)
    assert result["fault"] == name and result["faults"].get(name, 0) >= 1, (err, result)
    assert result["exit_reason"] in err, (err, result)


def check_holds(krc, t_attack):
    """After the fault the command stops (within the acceleration limit) and stays."""
    q = np.array([a[3] for a in krc.answers if a[0] > t_attack + 0.3])
    if len(q) > 2:
        assert np.abs(q - q[-1]).max() < 1e-6


def once(at, action):
    """An attack: `action(peer)` once, `at` s after the diagram started (it returns the
    datagrams to send instead of this cycle's, or None)."""
    state = {}

    def attack(peer, now):
        if "t" not in state and peer.since_running() >= at:
            state["t"] = now
            return action(peer)
        return None

    attack.state = state
    return attack


# --- the attacks, FRI ---------------------------------------------------------------------------

def test_forged_krc_sender_is_dropped():
    forged = _udp()

    def flood(krc):  # 100 forged measurements from another port, ahead in sequence, far off
        q_bad = krc.q + np.array([1.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0])
        packets = [measurement(krc.seq + 2 + i, q_bad, CMD) for i in range(100)]
        krc.send(krc.packet())  # this cycle's, then the forged ones (the peer keeps its cycle)
        for data in packets:
            krc.send(data, forged)
        return []

    code, result, err, krc, dev = run_retrying_starvation(krc_attack=once(0.5, flood))
    check_clean(code, result, err)
    # (the kernel may drop some of a burst of 100 when the socket's buffer is full)
    assert result["dropped"].get("fri.foreign_source", 0) >= 50, result["dropped"]
    check_commands(krc, [forged])
    check_forces(dev)


def test_duplicated_and_replayed_sequence_numbers_are_dropped():
    def replay(krc):
        kept = measurement(krc.seq + 1, krc.q, CMD)
        now = krc.packet()
        old = measurement(krc.seq - 50, Q0 + 0.05, CMD)  # a replay, 50 cycles old, elsewhere
        return [now, now, now, old, kept]

    code, result, err, krc, dev = run_retrying_starvation(krc_attack=once(0.5, replay))
    check_clean(code, result, err)
    assert result["dropped"].get("fri.stale_sequence", 0) >= 3, result["dropped"]
    check_commands(krc)


@pytest.mark.parametrize("joint, value", [(3, float("nan")), (1, 1e30), (1, 2.2),
                                          (4, "+0.1")])  # a jump of 0.1 rad in one cycle
def test_a_bad_measurement_is_a_fault_never_a_reference(joint, value):
    def bad(krc):
        q = krc.q.copy()
        q[joint] = q[joint] + float(value) if isinstance(value, str) else value
        return [krc.packet(q=q)]

    attack = once(0.5, bad)
    code, result, err, krc, dev = run_retrying_starvation("BAD_MEASUREMENT", krc_attack=attack)
    check_fault(code, result, err, "BAD_MEASUREMENT")
    check_commands(krc)
    check_forces(dev, attack.state["t"])
    check_holds(krc, attack.state["t"])


def test_a_nan_measurement_in_monitor_mode_is_never_mirrored():
    sent = []

    def nan(krc, now):
        if len(krc.answers) >= 30 and not sent:  # answered 30 cycles, in monitor mode
            sent.append(krc.state)
            q = krc.q.copy()
            q[0] = float("nan")
            return [krc.packet(q=q)]
        return None

    code, result, err, krc, dev = run(krc_attack=nan)
    assert sent == [MON]
    check_fault(code, result, err, "BAD_MEASUREMENT")
    check_commands(krc, min_checked=0)  # the run ends at once


@pytest.mark.parametrize("field, value", [("cycle", 1.0), ("state", 5)])  # 5: no such state
def test_a_wire_cycle_of_one_second_or_an_unknown_state_is_a_fault(field, value):
    attack = once(0.5, lambda krc: [krc.packet(**{field: value})])
    code, result, err, krc, dev = run_retrying_starvation("BAD_MEASUREMENT", krc_attack=attack)
    check_fault(code, result, err, "BAD_MEASUREMENT")
    check_commands(krc)
    check_forces(dev, attack.state["t"])


def test_a_flood_of_100_measurements_in_one_cycle_moves_no_faster():
    def flood(krc, now):
        if 0.5 <= krc.since_running() < 1.0:  # 100 valid measurements a cycle, for 0.5 s
            return [krc.packet() for _ in range(100)]
        return None

    code, result, err, krc, dev = run_retrying_starvation(krc_attack=flood)
    check_clean(code, result, err)
    check_commands(krc)


def test_malformed_packets_are_dropped():
    def malformed(krc):
        return [measurement(krc.seq + 1, krc.q, CMD, size=915),
                measurement(krc.seq + 1, krc.q, CMD, size=917),
                measurement(krc.seq + 1, krc.q, CMD, datagram_id=0x1005),
                measurement(krc.seq + 1, krc.q, CMD, size=CMD_SIZE),
                measurement(krc.seq + 1, krc.q, CMD, size_field=900),
                b"", krc.packet()]

    def dev_malformed(dev):
        p = dev.packet()
        return [p[:47], p + b"\0", dev.packet(magic=VFC1), dev.packet()]

    code, result, err, krc, dev = run_retrying_starvation(
        krc_attack=once(0.5, malformed), device_attack=once(0.5, dev_malformed))
    check_clean(code, result, err)
    assert result["dropped"].get("fri.malformed", 0) >= 5, result["dropped"]
    assert result["dropped"].get("haptic.malformed", 0) >= 3, result["dropped"]
    check_commands(krc)
    check_forces(dev)


def test_sequence_wrap_around_is_not_a_fault():
    # the KRC's uint16 counter and the device's uint32 one wrap 3.2 s after the start (the
    # command binds its sockets about 2 s after its start and runs the diagram from about 2.5 s)
    code, result, err, krc, dev = None, None, None, None, None
    for attempt in range(2):
        code, result, err, krc, dev = run(krc_seq0=65536 - 800, device_seq0=(1 << 32) - 3200,
                                          duration=2.0)
        if result["fault"] not in STARVATION_FAULTS:
            break
    check_clean(code, result, err)
    assert result["dropped"] == {}, result["dropped"]
    seqs = [a[1] for a in krc.answers]
    assert min(seqs) < 100 and max(seqs) > 65000  # wrapped
    assert min(f[1] for f in dev.forces) < 1000 and max(f[1] for f in dev.forces) > 1 << 31
    check_commands(krc)
    check_forces(dev)


def test_the_fastest_cycle_of_1_ms():
    """--fri-cycle 0.001 against a 1 kHz KRC. The acceleration is checked at 4 ms only: this
    Python peer's jitter at 1 kHz exceeds the remote's half-cycle (0.5 ms) tolerance now and then
    in ways the budget model above does not always see under load (a one-cycle stop)."""
    code, result, err, krc, dev = run_retrying_starvation(cycle=0.001)
    check_clean(code, result, err)
    assert result["dropped"] == {}, result["dropped"]
    check_commands(krc, acceleration=False)
    check_forces(dev)


def test_the_krc_leaving_command_mode_is_a_fault():
    def stop(krc):
        krc.state = MON
        return None

    attack = once(0.5, stop)
    code, result, err, krc, dev = run_retrying_starvation("FRI_NOT_COMMAND", krc_attack=attack)
    check_fault(code, result, err, "FRI_NOT_COMMAND")
    assert "left FRI command mode" in err
    check_commands(krc)
    check_forces(dev, attack.state["t"])


def test_a_robot_that_does_not_follow_is_a_fault():
    """The measured joints freeze while the commands go on: no command more than
    --max-deviation (0.2 rad) from them is sent, the fault is COMMAND_REJECTED (the last good
    command repeated: a stop, so the acceleration is not checked here)."""
    frozen = []

    def freeze(krc, now):
        if krc.since_running() >= 0.3 and not frozen:
            frozen.extend([krc.q.copy(), now])
        if frozen:
            krc.q = frozen[0]  # measured, whatever the answers say
        return None

    code, result, err, krc, dev = run_retrying_starvation("COMMAND_REJECTED", krc_attack=freeze,
                                                          duration=4.0)
    check_fault(code, result, err, "COMMAND_REJECTED")
    assert "max_deviation" in err
    check_commands(krc, acceleration=False)
    q = np.array([a[3] for a in krc.answers if a[0] > frozen[1]])
    assert len(q) > 10 and np.abs(q - frozen[0]).max() <= 0.2 + 1e-6


def test_the_krc_silent_for_200_ms_is_a_fault():
    def silence(krc):
        krc.silent_until = time.monotonic() + 0.2
        return []

    attack = once(0.5, silence)
    code, result, err, krc, dev = run_retrying_starvation(
        "FRI_NOT_COMMAND", krc_attack=attack, options=["--command-timeout-ms", "50"])
    check_fault(code, result, err, "FRI_NOT_COMMAND")
    check_commands(krc)
    check_forces(dev, attack.state["t"] + 0.05)


# --- the attacks, HAPTIC/1 ----------------------------------------------------------------------

def test_a_second_haptic_sender_is_dropped():
    forged = _udp()

    def second(dev, now):
        if dev.since_running() > 0.3:  # another sender, ahead in sequence, deadman pressed
            dev.send(DEVICE.pack(VFH1, (dev.seq + 1000) & 0xFFFFFFFF, 0.0, 0.05, 0.05, 0.05,
                                 DEADMAN, 0), forged)
        return None

    code, result, err, krc, dev = run_retrying_starvation(device_attack=second)
    check_clean(code, result, err)
    assert result["dropped"].get("haptic.foreign_source", 0) >= 500, result["dropped"]
    check_commands(krc, [forged])
    check_forces(dev)


@pytest.mark.parametrize("position, buttons", [
    ([float("nan"), 0.0, 0.0], DEADMAN), ([1e30, 0.0, 0.0], DEADMAN), ([0.0, 0.0, 5.0], DEADMAN),
    ([0.0, 0.0, 0.0], DEADMAN | 0x4), ([0.0, 0.0, 0.0], None)])
def test_a_bad_device_packet_is_a_fault(position, buttons):
    reserved = 7 if buttons is None else 0  # a non-zero reserved word
    attack = once(0.5, lambda dev: [dev.packet(position=position, buttons=buttons or DEADMAN,
                                               reserved=reserved)])
    code, result, err, krc, dev = run_retrying_starvation("BAD_DEVICE_PACKET",
                                                          device_attack=attack)
    check_fault(code, result, err, "BAD_DEVICE_PACKET")
    check_commands(krc)
    check_forces(dev, attack.state["t"])


def test_the_krc_rating_the_link_bad_is_a_fault():
    def bad(krc, now):
        return [krc.packet(quality=1)] if krc.since_running() >= 0.5 else None

    code, result, err, krc, dev = run_retrying_starvation("FRI_QUALITY", krc_attack=bad)
    check_fault(code, result, err, "FRI_QUALITY")
    check_commands(krc)


def test_duplicated_and_replayed_device_packets_are_dropped():
    def replay(dev):
        now = dev.packet()
        old = DEVICE.pack(VFH1, (dev.seq - 100) & 0xFFFFFFFF, 0.0, 0.05, 0.05, 0.05, DEADMAN, 0)
        return [now, now, old]

    code, result, err, krc, dev = run_retrying_starvation(device_attack=once(0.5, replay))
    check_clean(code, result, err)
    assert result["dropped"].get("haptic.stale_sequence", 0) >= 2, result["dropped"]
    check_commands(krc)
    check_forces(dev)
