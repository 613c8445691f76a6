"""HAPTIC/1, the haptic-device bridge protocol (DESIGN.md), and its controller side.

UDP, little-endian:
  device -> controller, 48 bytes: uint32 magic 0x31484656 ("VFH1"), uint32 seq, float64 t_device [s],
      float64 position[3] [m, frame M], uint32 buttons (bit 0 deadman/engage, bit 1 clutch),
      uint32 reserved (0)
  controller -> device, 40 bytes: uint32 magic 0x31434656 ("VFC1"), uint32 seq (the last device seq
      received), float64 force[3] [N, frame M], uint32 flags (bit 0 force enabled, bit 1 fault),
      uint32 reserved (0)
Packets of another size or magic are counted and dropped, never fatal.

The codec and `safe_force` (bytes, numpy, no pydrake); the controller side, which validates every
device packet and answers it with the force, is the real-time I/O process
(vf_drake.hardware.io_process).
"""

from __future__ import annotations

import struct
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
