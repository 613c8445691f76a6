"""KUKA Fast Research Interface 1.0 (LWR 4+, KRC 2): the UDP packets and the remote (PC) side.

Written from the wire facts in the shared reference (fri-1.0.md), not from KUKA's header. UDP,
little-endian, float32 / uint16 / int32 / uint32, 4-byte aligned, no other padding. Every cycle
the robot controller (KRC) sends one measurement packet; the remote answers with one command
packet to the sender's address.

  measurement, KRC -> remote, 916 bytes, datagramId 0x2006:
      header@0 (8), krl@8 (132), interface state@140 (40), robot state@180 (36), robot data@216 (700)
  command, remote -> KRC, 376 bytes, datagramId 0x1005:
      header@0 (8), krl@8 (132), robot command@140 (236)

The codec (the dataclasses, `pack()` / `unpack(bytes)`, `pack_joint_command`) imports numpy only:
bytes, no sockets. The PC side, which answers every measurement, is the real-time I/O process
(vf_drake.hardware.io_process).

The interface `state` and `quality` are uint16 on the wire; their INVALID value -1 is 0xFFFF. They
are read and written here as int16 (the same bits), so that the enumerations below compare directly.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass, field

import numpy as np

NUM_JOINTS = 7  # LBR_MNJ
USER_SIZE = 16  # FRI_USER_SIZE
CART_FRAME_DIM = 12  # FRI_CART_FRM_DIM: a 3x4 frame, row-major
CART_VEC = 6  # FRI_CART_VEC
VERSION_MAJOR, VERSION_MINOR = 1, 0

DEFAULT_REMOTE_PORT = 49938  # the PC's port

MEASUREMENT_ID = 0x2006
COMMAND_ID = 0x1005
CYCLE_MIN, CYCLE_MAX = 0.001, 0.1  # [s] the FRI cycles a KRC can run (1 to 100 ms)
SEQ_MODULO = 1 << 16  # uint16 sequence counters wrap after 65535


def next_seq(seq: int) -> int:
    """The uint16 sequence counter after `seq` (65535 -> 0)."""
    return (int(seq) + 1) % SEQ_MODULO


class CmdFlag(enum.IntFlag):
    """Robot command cmdFlags: which command fields the KRC uses (velocities are not supported)."""

    NONE = 0
    JNTPOS = 0x0001
    JNTTRQ = 0x0004
    JNTSTIFF = 0x0010
    JNTDAMP = 0x0020
    CARTPOS = 0x0100
    TCPFT = 0x0400
    CARTSTIFF = 0x1000
    CARTDAMP = 0x2000


class InterfaceState(enum.IntEnum):
    INVALID = -1
    OFF = 0
    MON = 1  # monitor: the robot sends data and ignores commands
    CMD = 2  # command: the robot follows the commands


class Quality(enum.IntEnum):
    INVALID = -1
    UNACCEPTABLE = 0  # no commanding
    BAD = 1
    OK = 2
    PERFECT = 3


class ControlStrategy(enum.IntEnum):
    OTHER = 0
    POSITION = 1
    CART_IMP = 2
    JNT_IMP = 3


# --- struct layouts ------------------------------------------------------------------------------

HEADER = struct.Struct("<4H")  # sendSeqCount, reflSeqCount, packetSize, datagramId
KRL = struct.Struct(f"<{USER_SIZE}f{USER_SIZE}iHH")  # realData, intData, boolData, fill
STATISTICS = struct.Struct("<4fI")  # answerRate, latency, jitter, missRate, missCounter
# timestamp, state, quality, desiredMsrSampleTime, desiredCmdSampleTime, safetyLimits, statistics
INTERFACE_STATE = struct.Struct("<f2h3f" + STATISTICS.format[1:])
ROBOT_STATE = struct.Struct(f"<4H{NUM_JOINTS}f")  # power, control, error, warning, temperature
# msrJntPos, msrCartPos, cmdJntPos, cmdJntPosFriOffset, cmdCartPos, cmdCartPosFriOffset,
# msrJntTrq, estExtJntTrq, estExtTcpFT, jacobian (6x7), massMatrix (7x7), gravity
ROBOT_DATA_SIZES = (
    ("msr_jnt_pos", NUM_JOINTS),
    ("msr_cart_pos", CART_FRAME_DIM),
    ("cmd_jnt_pos", NUM_JOINTS),
    ("cmd_jnt_pos_fri_offset", NUM_JOINTS),
    ("cmd_cart_pos", CART_FRAME_DIM),
    ("cmd_cart_pos_fri_offset", CART_FRAME_DIM),
    ("msr_jnt_trq", NUM_JOINTS),
    ("est_ext_jnt_trq", NUM_JOINTS),
    ("est_ext_tcp_ft", CART_VEC),
    ("jacobian", CART_VEC * NUM_JOINTS),
    ("mass_matrix", NUM_JOINTS * NUM_JOINTS),
    ("gravity", NUM_JOINTS),
)
ROBOT_DATA = struct.Struct(f"<{sum(n for _, n in ROBOT_DATA_SIZES)}f")
# cmdFlags; jntPos, cartPos, addJntTrq, addTcpFT, jntStiffness, jntDamping, cartStiffness,
# cartDamping
ROBOT_COMMAND_SIZES = (
    ("jnt_pos", NUM_JOINTS),
    ("cart_pos", CART_FRAME_DIM),
    ("add_jnt_trq", NUM_JOINTS),
    ("add_tcp_ft", CART_VEC),
    ("jnt_stiffness", NUM_JOINTS),
    ("jnt_damping", NUM_JOINTS),
    ("cart_stiffness", CART_VEC),
    ("cart_damping", CART_VEC),
)
ROBOT_COMMAND = struct.Struct(f"<I{sum(n for _, n in ROBOT_COMMAND_SIZES)}f")

# Offsets of the blocks in the packets [bytes].
KRL_OFFSET = HEADER.size  # 8
INTERFACE_STATE_OFFSET = KRL_OFFSET + KRL.size  # 140
ROBOT_STATE_OFFSET = INTERFACE_STATE_OFFSET + INTERFACE_STATE.size  # 180
ROBOT_DATA_OFFSET = ROBOT_STATE_OFFSET + ROBOT_STATE.size  # 216
ROBOT_COMMAND_OFFSET = KRL_OFFSET + KRL.size  # 140

MEASUREMENT = struct.Struct(
    "<" + "".join(s.format[1:] for s in (HEADER, KRL, INTERFACE_STATE, ROBOT_STATE, ROBOT_DATA))
)
COMMAND = struct.Struct("<" + "".join(s.format[1:] for s in (HEADER, KRL, ROBOT_COMMAND)))
MEASUREMENT_SIZE = MEASUREMENT.size
COMMAND_SIZE = COMMAND.size

assert (HEADER.size, KRL.size, STATISTICS.size, INTERFACE_STATE.size) == (8, 132, 20, 40)
assert (ROBOT_STATE.size, ROBOT_DATA.size, ROBOT_COMMAND.size) == (36, 700, 236)
assert (MEASUREMENT_SIZE, COMMAND_SIZE, ROBOT_DATA_OFFSET) == (916, 376, 216)


def _f32(v, n: int, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.size != n:
        raise ValueError(f"FRI field {name} needs {n} values, got {a.size}")
    return a


# --- blocks --------------------------------------------------------------------------------------


@dataclass
class Header:
    send_seq: int = 0
    refl_seq: int = 0
    packet_size: int = 0
    datagram_id: int = 0

    def values(self) -> tuple:
        return (self.send_seq % SEQ_MODULO, self.refl_seq % SEQ_MODULO, self.packet_size,
                self.datagram_id)


@dataclass
class KrlData:
    """Data exchanged with the KRL program ($FRI_FRM_REA, $FRI_FRM_INT, $FRI_FRM_BOOL)."""

    real_data: np.ndarray = field(default_factory=lambda: np.zeros(USER_SIZE))
    int_data: np.ndarray = field(default_factory=lambda: np.zeros(USER_SIZE, dtype=np.int64))
    bool_data: int = 0
    fill: int = 0

    def values(self) -> list:
        return [*_f32(self.real_data, USER_SIZE, "krl.real_data"),
                *(int(v) for v in np.asarray(self.int_data).reshape(USER_SIZE)),
                int(self.bool_data) & 0xFFFF, int(self.fill) & 0xFFFF]

    @classmethod
    def from_values(cls, v) -> "KrlData":
        return cls(np.array(v[:USER_SIZE], dtype=np.float64),
                   np.array(v[USER_SIZE : 2 * USER_SIZE], dtype=np.int64), int(v[32]), int(v[33]))


@dataclass
class InterfaceStatistics:
    answer_rate: float = 0.0  # fraction of the cycles answered in time
    latency: float = 0.0  # [s]
    jitter: float = 0.0  # [s]
    miss_rate: float = 0.0
    miss_counter: int = 0


@dataclass
class InterfaceStatus:
    """The interface state block (the robot's view of the connection)."""

    timestamp: float = 0.0  # [s]
    state: int = InterfaceState.OFF
    quality: int = Quality.INVALID
    desired_msr_sample_time: float = 0.002  # [s]
    desired_cmd_sample_time: float = 0.002  # [s]
    safety_limits: float = 0.0
    stats: InterfaceStatistics = field(default_factory=InterfaceStatistics)

    def values(self) -> list:
        s = self.stats
        return [self.timestamp, int(self.state), int(self.quality), self.desired_msr_sample_time,
                self.desired_cmd_sample_time, self.safety_limits, s.answer_rate, s.latency,
                s.jitter, s.miss_rate, int(s.miss_counter) & 0xFFFFFFFF]

    @classmethod
    def from_values(cls, v) -> "InterfaceStatus":
        return cls(v[0], int(v[1]), int(v[2]), v[3], v[4], v[5],
                   InterfaceStatistics(v[6], v[7], v[8], v[9], int(v[10])))


@dataclass
class RobotState:
    power: int = 0  # bit field, one bit a joint (bit i: joint i+1 powered)
    control: int = ControlStrategy.POSITION
    error: int = 0
    warning: int = 0
    temperature: np.ndarray = field(default_factory=lambda: np.zeros(NUM_JOINTS))  # [deg C]

    def values(self) -> list:
        return [int(self.power), int(self.control), int(self.error), int(self.warning),
                *_f32(self.temperature, NUM_JOINTS, "temperature")]

    @classmethod
    def from_values(cls, v) -> "RobotState":
        return cls(int(v[0]), int(v[1]), int(v[2]), int(v[3]), np.array(v[4:], dtype=np.float64))


def _zeros_field(n: int, shape=None):
    return field(default_factory=lambda: np.zeros(n if shape is None else shape))


@dataclass
class RobotData:
    """Measured and commanded robot data [rad, m, N m, N]; msr_cart_pos etc. are 3x4 frames
    flattened row-major; jacobian (6, 7) rows X,Y,Z,RZ,RY,RX; mass_matrix (7, 7)."""

    msr_jnt_pos: np.ndarray = _zeros_field(NUM_JOINTS)
    msr_cart_pos: np.ndarray = _zeros_field(CART_FRAME_DIM)
    cmd_jnt_pos: np.ndarray = _zeros_field(NUM_JOINTS)
    cmd_jnt_pos_fri_offset: np.ndarray = _zeros_field(NUM_JOINTS)
    cmd_cart_pos: np.ndarray = _zeros_field(CART_FRAME_DIM)
    cmd_cart_pos_fri_offset: np.ndarray = _zeros_field(CART_FRAME_DIM)
    msr_jnt_trq: np.ndarray = _zeros_field(NUM_JOINTS)
    est_ext_jnt_trq: np.ndarray = _zeros_field(NUM_JOINTS)
    est_ext_tcp_ft: np.ndarray = _zeros_field(CART_VEC)  # Fx, Fy, Fz, Tz, Ty, Tx
    jacobian: np.ndarray = _zeros_field(0, (CART_VEC, NUM_JOINTS))
    mass_matrix: np.ndarray = _zeros_field(0, (NUM_JOINTS, NUM_JOINTS))
    gravity: np.ndarray = _zeros_field(NUM_JOINTS)

    def values(self) -> list:
        out = []
        for name, n in ROBOT_DATA_SIZES:
            out.extend(_f32(getattr(self, name), n, name))
        return out

    @classmethod
    def from_values(cls, v) -> "RobotData":
        a = np.array(v, dtype=np.float64)
        kw, i = {}, 0
        for name, n in ROBOT_DATA_SIZES:
            kw[name] = a[i : i + n]
            i += n
        kw["jacobian"] = kw["jacobian"].reshape(CART_VEC, NUM_JOINTS)
        kw["mass_matrix"] = kw["mass_matrix"].reshape(NUM_JOINTS, NUM_JOINTS)
        return cls(**kw)


@dataclass
class RobotCommand:
    cmd_flags: int = CmdFlag.JNTPOS
    jnt_pos: np.ndarray = _zeros_field(NUM_JOINTS)  # [rad]
    cart_pos: np.ndarray = _zeros_field(CART_FRAME_DIM)
    add_jnt_trq: np.ndarray = _zeros_field(NUM_JOINTS)  # [N m]
    add_tcp_ft: np.ndarray = _zeros_field(CART_VEC)
    jnt_stiffness: np.ndarray = _zeros_field(NUM_JOINTS)
    jnt_damping: np.ndarray = _zeros_field(NUM_JOINTS)
    cart_stiffness: np.ndarray = _zeros_field(CART_VEC)
    cart_damping: np.ndarray = _zeros_field(CART_VEC)

    def values(self) -> list:
        out = [int(self.cmd_flags) & 0xFFFFFFFF]
        for name, n in ROBOT_COMMAND_SIZES:
            out.extend(_f32(getattr(self, name), n, name))
        return out

    @classmethod
    def from_values(cls, v) -> "RobotCommand":
        a = np.array(v[1:], dtype=np.float64)
        kw, i = {}, 0
        for name, n in ROBOT_COMMAND_SIZES:
            kw[name] = a[i : i + n]
            i += n
        return cls(cmd_flags=int(v[0]), **kw)


# --- packets -------------------------------------------------------------------------------------

_N_HEADER = 4
_N_KRL = 2 * USER_SIZE + 2
_N_IFS = 11
_N_RS = 4 + NUM_JOINTS


def _check(data, size: int, datagram_id: int, what: str) -> bytes:
    data = bytes(data)
    if len(data) != size:
        raise ValueError(f"FRI {what} packet must be {size} bytes, got {len(data)}")
    _, _, packet_size, did = HEADER.unpack_from(data, 0)
    if did != datagram_id:
        raise ValueError(f"FRI {what} packet datagramId must be 0x{datagram_id:04x}, got 0x{did:04x}")
    if packet_size != size:
        raise ValueError(f"FRI {what} packet header packetSize must be {size}, got {packet_size}")
    return data


@dataclass
class MeasurementPacket:
    """KRC -> remote, 916 bytes, datagramId 0x2006."""

    header: Header = field(default_factory=lambda: Header(0, 0, MEASUREMENT_SIZE, MEASUREMENT_ID))
    krl: KrlData = field(default_factory=KrlData)
    intf: InterfaceStatus = field(default_factory=InterfaceStatus)
    robot: RobotState = field(default_factory=RobotState)
    data: RobotData = field(default_factory=RobotData)

    def pack(self) -> bytes:
        h = Header(self.header.send_seq, self.header.refl_seq, MEASUREMENT_SIZE, MEASUREMENT_ID)
        return MEASUREMENT.pack(*h.values(), *self.krl.values(), *self.intf.values(),
                                *self.robot.values(), *self.data.values())

    @classmethod
    def unpack(cls, data) -> "MeasurementPacket":
        v = MEASUREMENT.unpack(_check(data, MEASUREMENT_SIZE, MEASUREMENT_ID, "measurement"))
        i = _N_HEADER
        krl = KrlData.from_values(v[i : i + _N_KRL]); i += _N_KRL
        intf = InterfaceStatus.from_values(v[i : i + _N_IFS]); i += _N_IFS
        robot = RobotState.from_values(v[i : i + _N_RS]); i += _N_RS
        return cls(Header(*v[:_N_HEADER]), krl, intf, robot, RobotData.from_values(v[i:]))


@dataclass
class CommandPacket:
    """Remote -> KRC, 376 bytes, datagramId 0x1005."""

    header: Header = field(default_factory=lambda: Header(0, 0, COMMAND_SIZE, COMMAND_ID))
    krl: KrlData = field(default_factory=KrlData)
    cmd: RobotCommand = field(default_factory=RobotCommand)

    def pack(self) -> bytes:
        h = Header(self.header.send_seq, self.header.refl_seq, COMMAND_SIZE, COMMAND_ID)
        return COMMAND.pack(*h.values(), *self.krl.values(), *self.cmd.values())

    @classmethod
    def unpack(cls, data) -> "CommandPacket":
        v = COMMAND.unpack(_check(data, COMMAND_SIZE, COMMAND_ID, "command"))
        i = _N_HEADER
        krl = KrlData.from_values(v[i : i + _N_KRL]); i += _N_KRL
        return cls(Header(*v[:_N_HEADER]), krl, RobotCommand.from_values(v[i:]))


_JOINT_COMMAND = struct.Struct(f"<I{NUM_JOINTS}f")  # cmdFlags and jntPos at ROBOT_COMMAND_OFFSET
_COMMAND_TEMPLATE = CommandPacket().pack()


def command_buffer() -> bytearray:
    """A command packet to fill with `pack_joint_command(..., out=buffer)` (everything but the
    header and jntPos already in place: JNTPOS, the rest zero)."""
    return bytearray(_COMMAND_TEMPLATE)


def pack_joint_command(send_seq: int, refl_seq: int, q, out: bytearray | None = None):
    """The command packet of a joint position command (JNTPOS, everything else zero), packed
    straight into a template: the same bytes as CommandPacket(...).pack(), in a few microseconds.
    With `out` (a `command_buffer()`), packed into it in place and returned (no allocation)."""
    buf = bytearray(_COMMAND_TEMPLATE) if out is None else out
    HEADER.pack_into(buf, 0, send_seq % SEQ_MODULO, refl_seq % SEQ_MODULO, COMMAND_SIZE, COMMAND_ID)
    _JOINT_COMMAND.pack_into(buf, ROBOT_COMMAND_OFFSET, CmdFlag.JNTPOS, *q)
    return bytes(buf) if out is None else buf


def _robot_data_offset(name: str) -> int:
    i = ROBOT_DATA_OFFSET
    for n, size in ROBOT_DATA_SIZES:
        if n == name:
            return i
        i += 4 * size
    raise KeyError(name)


_INTERFACE_HEAD = struct.Struct("<f2h2f")  # timestamp, state, quality, desiredMsr/CmdSampleTime


class MeasurementView:
    """The fields of a measurement packet that the remote uses every cycle, read in place from a
    receive buffer (for `socket.recvmsg_into`): no packet object, no per-field arrays. After
    `parse(nbytes)`: send_seq, timestamp [s], state, quality, desired_msr_sample_time,
    desired_cmd_sample_time [s]; msr_jnt_pos and msr_jnt_trq are float32 views into the buffer
    (valid until the next receive). The same bytes as MeasurementPacket.unpack."""

    def __init__(self, buffer: bytearray | None = None):
        self.buffer = bytearray(2048) if buffer is None else buffer
        self.msr_jnt_pos = np.frombuffer(self.buffer, "<f4", NUM_JOINTS, _robot_data_offset("msr_jnt_pos"))
        self.msr_jnt_trq = np.frombuffer(self.buffer, "<f4", NUM_JOINTS, _robot_data_offset("msr_jnt_trq"))
        self.send_seq = 0
        self.timestamp = 0.0
        self.state = int(InterfaceState.OFF)
        self.quality = int(Quality.INVALID)
        self.desired_msr_sample_time = self.desired_cmd_sample_time = 0.0

    def parse(self, nbytes: int) -> None:
        """Read the header and the interface state of the `nbytes` received; ValueError (as
        MeasurementPacket.unpack) if it is no measurement packet."""
        if nbytes != MEASUREMENT_SIZE:
            raise ValueError(f"FRI measurement packet must be {MEASUREMENT_SIZE} bytes, got {nbytes}")
        seq, _, packet_size, did = HEADER.unpack_from(self.buffer, 0)
        if did != MEASUREMENT_ID or packet_size != MEASUREMENT_SIZE:
            raise ValueError(f"FRI measurement packet with datagramId 0x{did:04x}, packetSize {packet_size}")
        self.send_seq = seq
        (self.timestamp, self.state, self.quality, self.desired_msr_sample_time,
         self.desired_cmd_sample_time) = _INTERFACE_HEAD.unpack_from(self.buffer, INTERFACE_STATE_OFFSET)


def quality_from(answer_rate: float, latency: float, cycle: float) -> Quality:
    """A quality of the connection from its answer rate and mean latency [s] (the emulator's rule:
    PERFECT >= 99 % answered within a cycle, OK >= 95 %, BAD >= 80 %, else UNACCEPTABLE)."""
    if not math.isfinite(latency) or latency > cycle:
        return Quality.BAD if answer_rate >= 0.8 else Quality.UNACCEPTABLE
    if answer_rate >= 0.99:
        return Quality.PERFECT
    if answer_rate >= 0.95:
        return Quality.OK
    if answer_rate >= 0.8:
        return Quality.BAD
    return Quality.UNACCEPTABLE
