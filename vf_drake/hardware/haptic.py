"""HAPTIC/1, the haptic-device bridge protocol (DESIGN.md), and its controller side.

UDP, little-endian:
  device -> controller, 48 bytes: uint32 magic 0x31484656 ("VFH1"), uint32 seq, float64 t_device [s],
      float64 position[3] [m, frame M], uint32 buttons (bit 0 deadman/engage, bit 1 clutch),
      uint32 reserved (0)
  controller -> device, 40 bytes: uint32 magic 0x31434656 ("VFC1"), uint32 seq (the last device seq
      received), float64 force[3] [N, frame M], uint32 flags (bit 0 force enabled, bit 1 fault),
      uint32 reserved (0)
Packets of another size or magic are counted and dropped, never fatal.

`HapticBridge` is the controller side: it keeps the newest device state and sends forces, clipped
to a limit, with NaN/inf replaced by zero and the fault flag; when no device packet came for
`timeout` seconds it reports a fault, sends zero force, and its state has the deadman released
(buttons 0), so that the slave holds. No pydrake here.
"""

from __future__ import annotations

import select
import socket
import struct
import threading
import time
from dataclasses import dataclass, field

import numpy as np

DEVICE_MAGIC = 0x31484656  # "VFH1" little-endian
CONTROLLER_MAGIC = 0x31434656  # "VFC1"
DEVICE_PACKET = struct.Struct("<IId3dII")
CONTROLLER_PACKET = struct.Struct("<II3dII")
DEVICE_SIZE = DEVICE_PACKET.size
CONTROLLER_SIZE = CONTROLLER_PACKET.size
assert (DEVICE_SIZE, CONTROLLER_SIZE) == (48, 40)

FLAG_FORCE_ENABLED = 1
FLAG_FAULT = 2

DEFAULT_CONTROLLER_PORT = 49940  # the controller's (this PC's) HAPTIC/1 port
SEQ_MODULO = 1 << 32


@dataclass
class DevicePacket:
    """device -> controller: the handle position in M [m] and the buttons."""

    seq: int = 0
    t_device: float = 0.0
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    buttons: int = 0
    reserved: int = 0

    def pack(self) -> bytes:
        p = np.asarray(self.position, dtype=float).reshape(3)
        return DEVICE_PACKET.pack(DEVICE_MAGIC, int(self.seq) % SEQ_MODULO, float(self.t_device),
                                  *p, int(self.buttons), int(self.reserved))

    @classmethod
    def unpack(cls, data) -> "DevicePacket":
        if len(data) != DEVICE_SIZE:
            raise ValueError(f"HAPTIC/1 device packet must be {DEVICE_SIZE} bytes, got {len(data)}")
        magic, seq, t, x, y, z, buttons, reserved = DEVICE_PACKET.unpack(data)
        if magic != DEVICE_MAGIC:
            raise ValueError(f"HAPTIC/1 device packet magic must be 0x{DEVICE_MAGIC:08x}, got 0x{magic:08x}")
        return cls(seq, t, np.array([x, y, z]), buttons, reserved)


@dataclass
class ControllerPacket:
    """controller -> device: the force to display in M [N] and the flags."""

    seq: int = 0
    force: np.ndarray = field(default_factory=lambda: np.zeros(3))
    flags: int = 0
    reserved: int = 0

    def pack(self) -> bytes:
        f = np.asarray(self.force, dtype=float).reshape(3)
        return CONTROLLER_PACKET.pack(CONTROLLER_MAGIC, int(self.seq) % SEQ_MODULO, *f,
                                      int(self.flags), int(self.reserved))

    @classmethod
    def unpack(cls, data) -> "ControllerPacket":
        if len(data) != CONTROLLER_SIZE:
            raise ValueError(
                f"HAPTIC/1 controller packet must be {CONTROLLER_SIZE} bytes, got {len(data)}")
        magic, seq, fx, fy, fz, flags, reserved = CONTROLLER_PACKET.unpack(data)
        if magic != CONTROLLER_MAGIC:
            raise ValueError(
                f"HAPTIC/1 controller packet magic must be 0x{CONTROLLER_MAGIC:08x}, got 0x{magic:08x}")
        return cls(seq, np.array([fx, fy, fz]), flags, reserved)


def safe_force(force, limit: float) -> tuple[np.ndarray, bool]:
    """The force to send [N]: zero if it has a NaN or inf (returns fault True), else clipped to the
    norm `limit` (direction kept)."""
    f = np.asarray(force, dtype=float).reshape(3)
    if not np.all(np.isfinite(f)):
        return np.zeros(3), True
    n = float(np.linalg.norm(f))
    if n > limit:
        f = f * (limit / n)
    return f, False


@dataclass
class DeviceState:
    """The controller's view of the device."""

    position: np.ndarray  # [m, M]; held at the last value on a timeout
    buttons: int  # 0 (deadman released) on a timeout
    t_device: float
    seq: int
    t_received: float  # time.monotonic() [s]; nan before the first packet
    connected: bool  # a packet came and the last one is younger than the timeout
    fault: bool  # timed out (after having been connected)


@dataclass
class BridgeStatistics:
    received: int = 0
    sent: int = 0
    dropped: int = 0  # packets of another size or magic
    timeouts: int = 0
    force_faults: int = 0  # forces with a NaN or inf replaced by zero
    clipped: int = 0


class HapticBridge:
    """Controller side of HAPTIC/1.

    host/port: where to bind (loopback, port 49940 by default: the bridge program runs beside the
    device on this PC); forces go to the address of the newest device packet. force_limit [N]:
    norm limit of the force sent; timeout [s]: no device packet for this long is a fault.
    `poll(timeout)` reads the pending packets; `state()` the newest DeviceState; `send_force(f)`.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_CONTROLLER_PORT, *,
                 force_limit: float = 8.0, timeout: float = 0.05):
        if not force_limit > 0 or not timeout > 0:
            raise ValueError("force_limit and timeout must be > 0")
        self.force_limit = float(force_limit)
        self.timeout = float(timeout)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, int(port)))
        self._sock.setblocking(False)
        self._lock = threading.Lock()
        self._peer = None
        self._last: DevicePacket | None = None
        self._t_last = float("nan")
        self._fault = False
        self.stats = BridgeStatistics()

    @property
    def address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    def close(self) -> None:
        self._sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def poll(self, timeout: float = 0.0) -> int:
        """Read the pending device packets (waiting up to `timeout` [s] for one); the newest is
        kept. Returns the number of valid packets read."""
        n = 0
        deadline = time.monotonic() + max(timeout, 0.0)
        while True:
            try:
                data, addr = self._sock.recvfrom(256)
            except BlockingIOError:
                remaining = deadline - time.monotonic()
                if n or remaining <= 0:
                    break
                select.select([self._sock], [], [], remaining)
                continue
            except OSError:
                break
            try:
                p = DevicePacket.unpack(data)
            except ValueError:
                with self._lock:
                    self.stats.dropped += 1
                continue
            with self._lock:
                self._last, self._peer, self._t_last = p, addr, time.monotonic()
                self._fault = False
                self.stats.received += 1
            n += 1
        self._check_timeout()
        return n

    def _check_timeout(self) -> bool:
        with self._lock:
            if (self._last is not None and not self._fault
                    and time.monotonic() - self._t_last > self.timeout):
                self._fault = True
                self.stats.timeouts += 1
            return self._fault

    def state(self) -> DeviceState:
        fault = self._check_timeout()
        with self._lock:
            p = self._last
            if p is None:
                return DeviceState(np.zeros(3), 0, 0.0, 0, float("nan"), False, False)
            return DeviceState(p.position.copy(), 0 if fault else int(p.buttons), p.t_device,
                               p.seq, self._t_last, not fault, fault)

    def send_force(self, force, enabled: bool = True) -> ControllerPacket | None:
        """Send a force [N, M] to the device (zero with the fault flag on a timeout or a NaN).
        Returns the packet sent, or None before the first device packet (no peer yet)."""
        fault = self._check_timeout()
        f, bad = safe_force(force, self.force_limit)
        with self._lock:
            if self._peer is None:
                return None
            if bad:
                self.stats.force_faults += 1
            elif float(np.linalg.norm(np.asarray(force, dtype=float))) > self.force_limit:
                self.stats.clipped += 1
            if fault or not enabled:
                f = np.zeros(3)
            flags = (FLAG_FORCE_ENABLED if enabled and not fault else 0)
            flags |= FLAG_FAULT if (fault or bad) else 0
            packet = ControllerPacket(self._last.seq, f, flags)
            peer = self._peer
        try:
            self._sock.sendto(packet.pack(), peer)
            with self._lock:
                self.stats.sent += 1
        except OSError:
            return None
        return packet
