"""The real-time I/O process: the FRI 1.0 remote and the HAPTIC/1 endpoint, in an OS process of
their own, exchanging the newest command and measurements with the diagram through shared memory.

Layer 2, sockets and bytes only (numpy, the protocol codecs, the joint limits of
vf_drake.kinematics and the fault codes of vf_drake.faults): no diagram, no scenario.

    diagram process                       shared memory (seqlocked slots)          I/O process
    station  ──q command, clear──▶   COMMAND [t, q (7), clear count, armed] ──▶ FRI remote ◀──▶ KRC
    master   ──force, flags──▶       FORCE   [t, f (3), enabled, fault] ──▶  HAPTIC/1   ◀──▶ device
    station, master ◀──              STATE   [heartbeat, measured joints, sent joints,
                                              status (faults.STATUS_FIELDS), device state]

`IoProcess(config).start()` starts the process (`python -m vf_drake.hardware.io_process`: a fresh
interpreter, nothing of the diagram's inherited; the slots in a memory-mapped file in /dev/shm)
and waits until both sockets are bound; `command(q)`, `force(f)`, `state()`, `arm(q)` and
`clear_fault()` are the diagram's side; `stop()` returns the run's statistics (the process stops
by itself if its parent dies). `IoProcess(config, in_thread=True)` runs the same loop in a thread of the calling
process (the arrangement before this module: the benchmark's baseline, never the default).

Every cycle (one measurement from the KRC):
  1. The source must be the locked KRC (`krc_address`, or the first sender of a valid
     measurement); others are counted and dropped. The sequence number must advance (uint16,
     modular): duplicates and replays are counted and dropped.
  2. The measurement is validated: finite, within the joint limits plus `measurement_margin`, a
     step from the previous valid one within the velocity limits for the interval measured by the
     kernel's arrival times (plus one cycle of jitter), the wire's desiredMsrSampleTime equal to
     the configured `fri_cycle`, a known interface state and quality. A bad one is a fault
     (BAD_MEASUREMENT), never a reference: the answer holds.
  3. The answer: in monitor mode the measured joints (FRI's mirror); in command mode one step of
     the command toward the target, q_k = q_(k-1) + dq_k, dq_k = kinematics.scaled_step(q_(k-1),
     dq_(k-1), target, ..., v_max T, a_max T^2, ramp=True) with T the configured cycle (never the
     wire's): the joints move together toward the target, within the joint limits (less
     `limit_margin`) and the velocity and acceleration limits. The steps are paced by the
     kernel's arrival stamps (`IoLoop._step_due`: a budget of one step a configured cycle, at
     most STEP_BURST at once, and only an answer sent within its measurement's cycle steps), so
     neither this process's own wake-up jitter nor the KRC's turns a step into a repeat (an
     acceleration spike on the wire), answers sent together after a stall make one step, and a
     flood of packets or a KRC sending faster than the cycle is answered without moving the
     command faster than one step a cycle of real time. The target
     is the diagram's newest command if it is fresh (younger than `command_timeout`), else the
     position where the command went stale (hold); in a fault, the position at the fault (hold).
     With a `trocar` configured, a target farther than `catch_up_step` beyond the ramp's
     stopping distance (the diagram's command after a hold or a stall) is approached through trocar-consistent configurations (IoLoop.
     _on_trocar): the straight joint-space step between two configurations on the trocar leaves
     it to second order in the step's length (0.27 mm for a 2 mm sideways tip move at the
     default task's pose), so each step stays short and on the path. And whatever the target
     (the diagram's command may itself be off the trocar: the joint guard passes steps up to
     safety.max_rcm_error, 1 mm, off it) and whatever the step (the acceleration-limited ramp
     blends the previous step with the new one; a fallback chord), a target or a step farther
     than `trocar_tolerance` off the trocar is projected onto it (IoLoop._onto_trocar: the same
     tip position, roll and arm angle, the axis through the trocar; the step's projection
     within the velocity and acceleration window of kinematics.step_window), so every command on
     the wire is on the trocar within the tolerance, not only the diagram's. The trocar error
     of each command is computed once, of the float32 joints that go on the wire (a compiled
     kernel; again only after a projection), and an unchanged target is not projected again.
  4. The command on the wire is checked last: finite, within the joint limits (in command mode
     `limit_margin` inside them; both rounded inward to float32, the wire's numbers), within the velocity
     and acceleration limits from the previous command sent (command mode), within
     `max_deviation` of the measured joints. A failing command is never sent: the last good one is
     repeated and the fault COMMAND_REJECTED raised.
Timers: no fresh diagram command for `fault_timeout` (250 ms) once the diagram runs (`arm`) is
COMMAND_STALE; no valid KRC
measurement for `command_timeout` reports the FRI state OFF (the teleoperation disengages), for
`fault_timeout` KRC_TIMEOUT; leaving command mode is FRI_NOT_COMMAND, quality below OK in command
mode FRI_QUALITY. HAPTIC/1: the same source lock and sequence check; a device packet must have a
finite position within `device_workspace` [m] of the origin of M on every axis, only the
defined button bits and a zero reserved word (else BAD_DEVICE_PACKET); each valid one is
answered with the diagram's force (fresh, finite, clipped to `force_limit`), zero with the fault
flag in a fault; no valid device
packet for `device_timeout` is DEVICE_TIMEOUT. Faults latch (the first code is reported) until
`clear_fault()`.
"""

from __future__ import annotations

import ctypes
import dataclasses
import enum
import gc
import json
import math
import mmap
import os
import queue
import resource
import select
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from vf_drake import faults
from vf_drake.faults import FaultCode
from vf_drake.hardware import fri, haptic
from vf_drake.kinematics import (Q0_DEFAULT, Q_MAX, QD_MAX, QDD_MAX, TOOL_LENGTH, LwrKinematics,
                                  scaled_step, step_window)
from vf_drake.trocar import (BUTTON_CLUTCH, BUTTON_DEADMAN, TrocarConstraint, frame_rcm_error,
                             nearest_axis_point)

NUM_JOINTS = fri.NUM_JOINTS

# --- sockets with the kernel's receive timestamps --------------------------------------------------

# Linux's SO_TIMESTAMPNS: the arrival time of a datagram on the time.time() clock, so that latencies
# are measured from the arrival, not from when a process got round to reading. (Python's socket
# module does not export it: 35 on Linux, SCM_TIMESTAMPNS the same.) For loopback and software
# stamps the kernel takes it when the sender's packet enters the stack, in the sender's sendto.
_LINUX = sys.platform.startswith("linux")
_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if _LINUX else None)
# SO_TIMESTAMPING with software transmit stamps (SOF_TIMESTAMPING_TX_SOFTWARE | _SOFTWARE |
# _OPT_TSONLY): the time a datagram left, read back from the socket's error queue (the emulators'
# send times, so that their own scheduling does not enter the latency they measure).
_TIMESTAMPING = getattr(socket, "SO_TIMESTAMPING", 37 if _LINUX else None)
_TX_FLAGS = (1 << 1) | (1 << 4) | (1 << 11)
_TS = struct.Struct("@qq")


def bind_udp(host: str, port: int, tx_timestamps: bool = False) -> socket.socket:
    """A non-blocking UDP socket bound to (host, port) with kernel receive timestamps (and with
    tx_timestamps, transmit timestamps: `sent_time`)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((host, int(port)))
    s.setblocking(False)
    options = [(_TIMESTAMPNS, 1)] + ([(_TIMESTAMPING, _TX_FLAGS)] if tx_timestamps else [])
    for option, value in options:
        if option is not None:
            try:
                s.setsockopt(socket.SOL_SOCKET, option, value)
            except OSError:  # pragma: no cover - another kernel
                pass
    return s


def sent_time(sock: socket.socket) -> float | None:
    """The kernel's transmit time (time.time() clock) of the datagram just sent on a socket bound
    with tx_timestamps, from its error queue; None if there is none (then take the time before the
    send)."""
    t = None
    while True:  # drain the queue: the newest stamp is the last one
        try:
            _, anc, _flags, _addr = sock.recvmsg(1, 512, socket.MSG_ERRQUEUE)
        except (BlockingIOError, InterruptedError, OSError):
            return t
        for level, kind, cdata in anc:
            if level == socket.SOL_SOCKET and kind == _TIMESTAMPING and len(cdata) >= _TS.size:
                sec, nsec = _TS.unpack_from(cdata)
                if sec or nsec:
                    t = sec + 1e-9 * nsec


ANCILLARY_SIZE = socket.CMSG_SPACE(_TS.size)


def arrival_time(ancdata) -> float:
    """The kernel's arrival time of a datagram (time.time() clock) from recvmsg's ancillary data
    (now if the kernel gave none)."""
    for level, kind, cdata in ancdata:
        if level == socket.SOL_SOCKET and kind == _TIMESTAMPNS and len(cdata) >= _TS.size:
            sec, nsec = _TS.unpack_from(cdata)
            return sec + 1e-9 * nsec
    return time.time()


def receive_all(sock: socket.socket):
    """The pending datagrams as (data, address, arrival time on the time.time() clock)."""
    while True:
        try:
            data, anc, _flags, addr = sock.recvmsg(2048, ANCILLARY_SIZE)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:  # e.g. ICMP port unreachable of an earlier send: no peer yet
            continue
        yield data, addr, arrival_time(anc)


def parse_address(text: str | None, what: str) -> tuple[str, int | None] | None:
    """'HOST' or 'HOST:PORT' -> (host, port or None); None stays None."""
    if text is None or text == "":
        return None
    host, _, port = str(text).partition(":")
    try:
        socket.inet_aton(host)
    except OSError:
        raise ValueError(f"{what} must be an IPv4 address (HOST or HOST:PORT), got {text!r}") from None
    if port == "":
        return host, None
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{what} port must be 1..65535, got {text!r}")
    return host, int(port)


# --- the shared-memory channel -----------------------------------------------------------------------


class Slot:
    """A seqlocked float64 vector in a shared buffer, one writer: a counter, odd while the writer
    is writing, then the values. A reader copies the values and retries while the counter was odd
    or changed; it never blocks the writer (after `tries` it returns None: keep the last copy)."""

    def __init__(self, buffer: np.ndarray, offset: int, n: int):
        self._seq = buffer[offset : offset + 1]
        self._data = buffer[offset + 1 : offset + 1 + n]
        self.n = n

    def write(self, values) -> None:
        s = self._seq[0]
        self._seq[0] = s + 1.0
        self._data[:] = values
        self._seq[0] = s + 2.0

    def read_into(self, out: np.ndarray, tries: int = 200) -> bool:
        """Copy the values into `out` (no allocation); False before the first write or when the
        writer kept writing for `tries` attempts (out then holds no consistent copy)."""
        for _ in range(tries):
            s = self._seq[0]
            if s % 2.0:
                continue
            out[:] = self._data
            if self._seq[0] == s:
                return s > 0
        return False

    def read(self, tries: int = 200) -> np.ndarray | None:
        for _ in range(tries):
            s = self._seq[0]
            if s % 2.0:
                continue
            v = self._data.copy()
            if self._seq[0] == s:
                return v if s > 0 else None  # None before the first write
        return None


# Slot layouts (offsets inside each slot's vector).
CMD_T, CMD_Q, CMD_CLEAR, CMD_ARMED = 0, slice(1, 1 + NUM_JOINTS), 1 + NUM_JOINTS, 2 + NUM_JOINTS
CMD_SIZE = 3 + NUM_JOINTS
FORCE_T, FORCE_F, FORCE_ENABLED, FORCE_FAULT = 0, slice(1, 4), 4, 5
FORCE_SIZE = 6
_n = NUM_JOINTS
(ST_HEARTBEAT, ST_T_KRC, ST_N_MSR) = 0, 1, 2
ST_Q_MSR = slice(3, 3 + _n)
ST_TAU_MSR = slice(3 + _n, 3 + 2 * _n)
ST_Q_SENT = slice(3 + 2 * _n, 3 + 3 * _n)
ST_STATUS = slice(3 + 3 * _n, 3 + 3 * _n + faults.STATUS_SIZE)
_o = 3 + 3 * _n + faults.STATUS_SIZE
ST_P_DEV = slice(_o, _o + 3)
ST_BUTTONS, ST_DEV_SEQ, ST_T_DEV, ST_N_DEV, ST_T_DEV_RX = _o + 3, _o + 4, _o + 5, _o + 6, _o + 7
ST_SIZE = _o + 8
_SLOTS = (("command", CMD_SIZE), ("force", FORCE_SIZE), ("state", ST_SIZE))


def make_buffer(raw, offset: int = 1) -> dict[str, Slot]:
    """The slots laid out in `raw` (a float64 buffer: the stop flag, then `buffer_size()` values)."""
    a = np.frombuffer(raw, dtype=np.float64)
    slots, i = {}, offset
    for name, n in _SLOTS:
        slots[name] = Slot(a, i, n)
        i += n + 1
    return slots


def buffer_size() -> int:
    return sum(n + 1 for _, n in _SLOTS)


# --- configuration -----------------------------------------------------------------------------------


@dataclass
class IoConfig:
    """Sockets, peers, timing and limits of the I/O process (SI units)."""

    fri_host: str = "0.0.0.0"  # the PC's address on the KRC's network
    fri_port: int = fri.DEFAULT_REMOTE_PORT
    krc_address: str | None = None  # 'HOST' or 'HOST:PORT'; None: the first valid sender
    haptic_host: str = "127.0.0.1"
    haptic_port: int = haptic.DEFAULT_CONTROLLER_PORT
    haptic_address: str | None = None  # the device bridge; None: the first valid sender
    fri_cycle: float = 0.004  # the KRC's cycle [s] (its FRI configuration; checked on the wire)
    command_timeout: float = 0.020  # no fresh command this long: hold [s]
    fault_timeout: float = 0.250  # no fresh command / KRC measurement this long: fault [s]
    device_timeout: float = faults.DEVICE_TIMEOUT_S  # no valid device packet this long: fault [s]
    max_deviation: float = 0.2  # largest |command - measured| on the wire [rad]
    q_min: list[float] = field(default_factory=lambda: (-Q_MAX).tolist())  # [rad]
    q_max: list[float] = field(default_factory=lambda: Q_MAX.tolist())  # [rad]
    limit_margin: float = 0.0  # commands stay this far inside the joint limits [rad]
    measurement_margin: float = 0.02  # measurements may exceed the joint limits by this [rad]
    v_max: list[float] = field(default_factory=lambda: QD_MAX.tolist())  # [rad/s]
    a_max: list[float] = field(default_factory=lambda: QDD_MAX.tolist())  # [rad/s^2]
    force_limit: float = 8.0  # norm limit of the force to the device [N]
    device_workspace: float = 0.1  # |p_M| on every axis at most this [m]
    rt_priority: int = 80  # SCHED_FIFO priority asked for (0: do not ask)
    # the CPUs' wake-up latency held at this bound through PM QoS (/dev/cpu_dma_latency) while
    # the process runs [us]: an idle CPU polls or stays in a shallow C-state instead of halting
    # (None: do not ask; see request_realtime)
    cpu_wakeup_latency_us: float | None = 0.0
    cpu: int | None = -1  # CPU to pin the process to (-1: the last allowed one; None: no pinning)
    # the trocar: with it, a target farther than catch_up_step is approached along a path of
    # trocar-consistent configurations (after a hold or a stall; see the module docstring)
    trocar: list[float] | None = None  # the trocar point p_BC [m, B]
    trocar_axis: list[float] = field(default_factory=lambda: [0.0, 0.0, -1.0])  # its reference axis
    tool_length: float = TOOL_LENGTH  # the instrument, flange to tip [m]
    catch_up_step: float = 0.01  # the look-ahead on that path beyond the ramp's stopping
    # distance [rad] (IoLoop._on_trocar; the chord error of a step about 50 mm/rad^2 times its
    # length times the look-ahead, sideways, projected onto the trocar)
    trocar_tolerance: float = 1e-5  # a target or a step farther than this off the trocar [m] is
    # projected onto it (IoLoop._onto_trocar)

    def command_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """The command-mode commands' position limits (q_min, q_max) [rad]: `limit_margin` inside
        the joint limits, float32 numbers rounded inward (the wire's numbers): a command within
        them is within them on the wire."""
        return (_float32_inward(np.asarray(self.q_min, float) + self.limit_margin, +1),
                _float32_inward(np.asarray(self.q_max, float) - self.limit_margin, -1))

    def validate(self, labels: dict | None = None) -> "IoConfig":
        """Check every field; ValueError naming the first bad one. labels: {field: (name, scale)}
        words the message with another name and unit (a command line's flag: `vf-drake
        hardware`'s `--command-timeout-ms` is command_timeout [s] times 1e3)."""
        labels = labels or {}

        def label(name):
            return labels.get(name, (name, 1.0))[0]

        def shown(name):
            v = getattr(self, name)
            if name in labels and isinstance(v, (int, float)):
                return f"{v * labels[name][1]:g}"
            return v

        for name in ("fri_cycle", "command_timeout", "fault_timeout", "device_timeout",
                     "max_deviation", "force_limit", "device_workspace", "tool_length",
                     "catch_up_step", "trocar_tolerance"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"{label(name)} must be finite and > 0, got {shown(name)}")
        for name in ("limit_margin", "measurement_margin"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"{label(name)} must be finite and >= 0, got {shown(name)}")
        w = self.cpu_wakeup_latency_us
        if w is not None and not (np.isfinite(float(w)) and 0 <= float(w) <= 2e9):  # int32 [us]
            raise ValueError(f"{label('cpu_wakeup_latency_us')} must be finite, >= 0 and at most "
                             f"2e9 (or None: do not ask), got {w}")
        if not fri.CYCLE_MIN <= self.fri_cycle <= fri.CYCLE_MAX:
            raise ValueError(f"{label('fri_cycle')} must be {fri.CYCLE_MIN:g} to "
                             f"{fri.CYCLE_MAX:g} s (FRI 1.0: 1 to 100 ms), got {self.fri_cycle}")
        if self.command_timeout >= self.fault_timeout:
            raise ValueError(f"{label('command_timeout')} ({shown('command_timeout')}) must be "
                             f"below {label('fault_timeout')} ({shown('fault_timeout')})")
        for name in ("q_min", "q_max", "v_max", "a_max"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != (NUM_JOINTS,) or not np.all(np.isfinite(a)):
                raise ValueError(f"{name} must be {NUM_JOINTS} finite numbers")
            if name in ("v_max", "a_max") and np.any(a <= 0):
                raise ValueError(f"{name} must be > 0")
        if np.any(np.asarray(self.q_min) >= np.asarray(self.q_max)):
            raise ValueError("q_min must be below q_max for every joint")
        for name in ("trocar", "trocar_axis"):
            v = getattr(self, name)
            if (v is not None or name == "trocar_axis") and (
                    np.shape(v) != (3,) or not np.all(np.isfinite(np.asarray(v, dtype=float)))):
                raise ValueError(f"{name} must be 3 finite numbers, got {v!r}")
        parse_address(self.krc_address, "krc_address")
        parse_address(self.haptic_address, "haptic_address")
        return self


class Drop(enum.Enum):
    """Why a packet was dropped (counted, never fatal)."""

    MALFORMED = "malformed"  # another size, datagramId or magic
    FOREIGN_SOURCE = "foreign_source"  # not the locked peer
    STALE_SEQUENCE = "stale_sequence"  # the sequence number did not advance (duplicate, replay)
    INVALID_BEFORE_LOCK = "invalid_before_lock"  # failed validation before a peer was locked


def seq_advances(seq: int, last: int | None, modulo: int) -> bool:
    """True if `seq` comes after `last` on a wrapping counter (within half the range)."""
    if last is None:
        return True
    d = (int(seq) - int(last)) % modulo
    return 0 < d < modulo // 2


class PeerLink:
    """The admission of one peer's packets (the KRC's measurements, the device's packets): the
    source lock and the advancing sequence number, each refusal counted in `drops` under
    (protocol, Drop). A peer is locked at `lock` ('HOST[:PORT]' parsed, or None: the first sender
    of a valid packet); once locked only its (host, port) is admitted, with a sequence number
    that advances (`seq_advances` modulo `modulo`)."""

    def __init__(self, protocol: str, name: str, modulo: int, lock, drops: Counter,
                 notes: list):
        self.protocol, self.name, self.modulo, self.lock = protocol, name, int(modulo), lock
        self.drops, self.notes = drops, notes
        self.peer = None  # (host, port) once locked
        self.seq = None  # the sequence number of the last admitted packet

    def drop(self, why: Drop) -> None:
        self.drops[(self.protocol, why.value)] += 1

    def admit(self, addr, seq: int) -> bool:
        """Before validation: the packet comes from the peer (or, before the lock, from the
        configured address) and its sequence number advances; else it is counted and dropped."""
        peer = self.peer
        if peer is not None:
            ok = addr[0] == peer[0] and addr[1] == peer[1]
        else:
            lock = self.lock
            ok = lock is None or (addr[0] == lock[0] and (lock[1] is None or addr[1] == lock[1]))
        if not ok:
            self.drop(Drop.FOREIGN_SOURCE)
            return False
        if peer is not None and not seq_advances(seq, self.seq, self.modulo):
            self.drop(Drop.STALE_SEQUENCE)
            return False
        return True

    def accept(self, addr, seq: int, invalid: str) -> bool:
        """After validation (`invalid`: '' or why the packet is bad): before the lock a bad packet
        is counted and dropped (False), a valid one locks its sender; the sequence number is taken
        (True: the caller uses the packet, or raises the fault of a bad one from the peer)."""
        if self.peer is None:
            if invalid:
                self.drop(Drop.INVALID_BEFORE_LOCK)
                return False
            self.peer = tuple(addr)
            self.notes.append(f"{self.name} locked at {addr[0]}:{addr[1]}")
        self.seq = seq
        return True


class LatencyHistogram:
    """Bounded-memory latency statistics: 10 us bins up to 100 ms, and the maximum [s]."""

    BIN = 1e-5

    def __init__(self, bins: int = 10000):
        self.counts = np.zeros(bins + 1, dtype=np.int64)
        self.max = 0.0
        self.n = 0

    def add(self, x: float) -> None:
        i = int(x / self.BIN) if x > 0 else 0
        self.counts[min(i, self.counts.size - 1)] += 1
        self.max = max(self.max, x)
        self.n += 1

    def histogram(self) -> dict:
        """{"bin_ms": width, "counts": {bin start [ms]: count}} of the non-empty bins (the last
        bin holds everything beyond 100 ms)."""
        nz = np.flatnonzero(self.counts)
        return {"bin_ms": 1e3 * self.BIN,
                "counts": {round(1e3 * self.BIN * int(i), 3): int(self.counts[i]) for i in nz}}

    def percentile(self, p: float) -> float | None:
        if self.n == 0:
            return None
        i = int(np.searchsorted(np.cumsum(self.counts), p / 100.0 * self.n))
        return (i + 0.5) * self.BIN


GAPS_KEPT = 100  # the first intervals longer than the timeout kept by their times (ArrivalGaps)


class ArrivalGaps:
    """The intervals between a peer's valid packets by their kernel arrival stamps (time.time()
    clock): the longest, and those longer than `timeout` [s] (its silences, whatever this
    process's own scheduling), the first GAPS_KEPT of them kept with the arrival that ended each."""

    def __init__(self, timeout: float):
        self.timeout = float(timeout)
        self.last = None  # the newest valid packet's arrival
        self.max = 0.0
        self.over = 0
        self.kept: list = []  # (arrival that ended it, interval) [s]

    def add(self, t_arrival: float) -> float | None:
        """Count the packet that arrived at t_arrival; its interval from the previous [s] (None
        for the first)."""
        gap = None
        if self.last is not None:
            gap = t_arrival - self.last
            if gap > self.max:
                self.max = gap
            if gap > self.timeout:
                self.over += 1
                if len(self.kept) < GAPS_KEPT:
                    self.kept.append((t_arrival, gap))
        self.last = t_arrival
        return gap

    def figures(self) -> dict:
        """{"max_ms", "timeout_ms", "over_timeout", "first": [(arrival [s], interval [ms])],
        "open_ms": the newest packet's age now if longer than the timeout (a silence not
        ended), else None}."""
        age = None if self.last is None else time.time() - self.last
        return {"max_ms": round(1e3 * self.max, 3), "timeout_ms": round(1e3 * self.timeout, 3),
                "over_timeout": self.over,
                "first": [(round(t, 6), round(1e3 * g, 3)) for t, g in self.kept],
                "open_ms": round(1e3 * age, 3) if age is not None and age > self.timeout
                else None}


def request_realtime(priority: int, cpu: int | None, lock_memory: bool = False,
                     wakeup_latency_us: float | None = None) -> list[str]:
    """Ask for SCHED_FIFO `priority`, pin to `cpu` (-1: the last allowed CPU), set the timer slack
    to 1 ns, with lock_memory keep the pages the process uses in RAM (`lock_memory_in_use`) and
    with wakeup_latency_us hold the CPUs' wake-up latency at that bound (`hold_wakeup_latency`).
    Returns what happened, one line each (a refusal is reported, never fatal)."""
    notes = []
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        allowed = sorted(os.sched_getaffinity(0))
        c = allowed[-1] if cpu == -1 else int(cpu)
        try:
            os.sched_setaffinity(0, {c})
            isolated = ""
            try:
                with open("/sys/devices/system/cpu/isolated") as f:
                    isolated = f.read().strip()
            except OSError:
                pass
            notes.append(f"pinned to CPU {c} of {allowed}" + (
                f" (isolated CPUs: {isolated})" if isolated else
                " (no isolated CPUs: other processes share it; see README, CPU isolation)"))
        except (OSError, ValueError) as e:
            notes.append(f"cannot pin to CPU {c}: {e}")
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
            notes.append(f"SCHED_FIFO priority {priority}")
        except (OSError, AttributeError) as e:
            notes.append(f"cannot get SCHED_FIFO priority {priority} ({e}): running at normal "
                         "priority (see README: an RT kernel and CAP_SYS_NICE or rtprio limits)")
    try:  # timer slack 1 ns: at normal priority a timeout may come 50 us late (never at RT)
        ctypes.CDLL(None).prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(1), 0, 0, 0)
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass
    if wakeup_latency_us is not None:
        notes.append(hold_wakeup_latency(wakeup_latency_us))
    if lock_memory:
        notes.append(lock_memory_in_use())
    return notes


PM_QOS_DEVICE = "/dev/cpu_dma_latency"
_pm_qos_fds: list[int] = []  # the PM QoS requests held, open for the process's life


def hold_wakeup_latency(bound_us: float, device: str = PM_QOS_DEVICE) -> str:
    """Hold every CPU's wake-up latency at most `bound_us` [us] for the rest of this process's
    life: a PM QoS request (the int32 bound written to /dev/cpu_dma_latency, the request held
    while the file stays open; what cyclictest does). The cpuidle governor then picks no idle
    state whose exit latency exceeds the bound: at 0 an idle CPU polls instead of halting (on a
    virtual machine a halted vCPU's wake-up is a VM exit and re-entry, 100-400 us here; on bare
    metal the deep C-states' exit). The bound is machine-wide while any holder keeps it open; it
    is released when the process exits. Returns a note (a refusal is reported, never fatal)."""
    us = int(round(float(bound_us)))
    try:
        fd = os.open(device, os.O_WRONLY)
    except OSError as e:
        return (f"cannot hold the CPU wake-up latency at {us} us (PM QoS {device}: "
                f"{e.strerror or e}): idle CPUs may sleep deeply and wake late (see README, "
                "CPU wake-up latency)")
    try:
        os.write(fd, struct.pack("=i", us))
    except OSError as e:
        os.close(fd)
        return f"cannot hold the CPU wake-up latency at {us} us (PM QoS {device}: {e.strerror or e})"
    _pm_qos_fds.append(fd)
    return (f"CPU wake-up latency held at <= {us} us (PM QoS {device}, for the process's life: "
            "idle CPUs do not enter deeper idle states)")


_PR_SET_TIMERSLACK = 29  # prctl(2): the timer slack [ns] of this thread
_MCL_CURRENT, _MCL_FUTURE, _MCL_ONFAULT = 1, 2, 4  # mlockall(2) flags (ONFAULT: Linux >= 4.4)
_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4  # mallopt(3) parameters
HEAP_RESERVE = 16 << 20  # [bytes] of malloc heap touched and kept for the loop


def lock_memory_in_use(heap_reserve: int = HEAP_RESERVE) -> str:
    """No page fault in the cycle, without keeping every mapped page resident: glibc's malloc is
    told never to give memory back (no trimming, no mmap'd blocks: a freed block is reused as it
    is, resident), `heap_reserve` bytes of heap are allocated, touched and freed (the cycle's
    allocations come from resident pages), then mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)
    locks every page in use now and every page once it is first used, never evicted, while the
    pages the process maps but never uses (most of numba's and LLVM's libraries, reserved arenas)
    stay out of RAM. (Plain MCL_CURRENT | MCL_FUTURE, the fallback on a kernel without
    MCL_ONFAULT, makes all of them resident: about 490 MB against about 100 MB.) Returns a note."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
    except OSError as e:  # pragma: no cover - no libc
        return f"cannot lock memory ({e})"
    try:
        libc.mallopt(_M_TRIM_THRESHOLD, -1)
        libc.mallopt(_M_MMAP_MAX, 0)
    except AttributeError:  # pragma: no cover - not glibc
        pass
    if heap_reserve > 0:
        reserve = bytearray(heap_reserve)  # calloc'd: written page by page below
        reserve[::4096] = b"\x01" * len(range(0, heap_reserve, 4096))
        del reserve
    how = "locked on first use (mlockall MCL_ONFAULT)"
    ok = libc.mlockall(_MCL_CURRENT | _MCL_FUTURE | _MCL_ONFAULT) == 0
    if not ok and ctypes.get_errno() == 22:  # EINVAL: a kernel before 4.4
        how = "locked (mlockall)"
        ok = libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0
    if ok:
        return f"memory {how}, {heap_reserve >> 20} MB of heap reserved"
    return (f"cannot lock memory (mlockall: {os.strerror(ctypes.get_errno())}; see README: "
            "memlock limits)")


_STATUS_MB = {"VmRSS": "rss_mb", "VmHWM": "peak_rss_mb", "VmLck": "locked_mb"}


def memory_mb(pid: int | str = "self") -> dict:
    """A process's resident memory now and at its peak and its locked mappings [MB]
    (/proc/PID/status: rss_mb, peak_rss_mb, locked_mb; {} where there is none)."""
    out = {}
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key in _STATUS_MB:
                    out[_STATUS_MB[key]] = int(value.split()[0]) / 1024.0
    except (OSError, ValueError, IndexError):  # gone, or not Linux
        pass
    return out


def resources() -> dict:
    """This process's memory (`memory_mb`) and its page faults and context switches so far
    (getrusage)."""
    out = memory_mb()
    r = resource.getrusage(resource.RUSAGE_SELF)
    out.update(minor_faults=r.ru_minflt, major_faults=r.ru_majflt,
               voluntary_switches=r.ru_nvcsw, involuntary_switches=r.ru_nivcsw)
    return out


LATE_ANSWERS_KEPT = 1000
# the step budget's capacity [steps] (IoLoop._step_due): arrivals early or late by up to
# (STEP_BURST - 1) / 2 = 0.25 of a cycle, however often, never leave it short; a larger one would
# let a flood put two steps into one cycle of the robot (1.9 did: a red-team flood's KRC moved
# 2.6 steps in a cycle)
STEP_BURST = 1.5
CLOCK_TOLERANCE = 1e-3  # the KRC's clock may run this much faster than ours (the budget's rate)


@njit(cache=True)
def _check_measurement(q, tau, q_prev, have_prev, dt, T, lo, hi, v_max):
    """(code, joint) of a measurement's joints: 0 valid, 1 non-finite (q or tau), 2 joint outside
    [lo, hi], 3 a step from q_prev (if have_prev) above v_max (dt + T) 1.2 + 1e-4 (the interval
    dt since the previous valid one plus one cycle of jitter) [rad, s]."""
    for i in range(q.size):
        if not (math.isfinite(q[i]) and math.isfinite(tau[i])):
            return 1, i
    for i in range(q.size):
        if q[i] < lo[i] or q[i] > hi[i]:
            return 2, i
    if have_prev:
        for i in range(q.size):
            if abs(q[i] - q_prev[i]) > v_max[i] * (dt + T) * 1.2 + 1e-4:
                return 3, i
    return 0, 0


@njit(cache=True)
def _check_command(q, q_sent, q_sent_prev, stepping, accel, lo, hi, step_max, accel_max, q_msr,
                   max_deviation):
    """The final check of the command q on the wire: 0 good, 1 non-finite, 2 outside [lo, hi],
    3 (stepping) a step from q_sent above step_max, 4 (accel) the step's change from the previous
    step (q_sent - q_sent_prev) above accel_max, 5 more than max_deviation from q_msr [rad]."""
    n = q.size
    for i in range(n):
        if not math.isfinite(q[i]):
            return 1
    for i in range(n):
        if q[i] < lo[i] or q[i] > hi[i]:
            return 2
    if stepping:
        for i in range(n):
            if abs(q[i] - q_sent[i]) > step_max[i]:
                return 3
        if accel:
            for i in range(n):
                if abs((q[i] - q_sent[i]) - (q_sent[i] - q_sent_prev[i])) > accel_max[i]:
                    return 4
    for i in range(n):
        if abs(q[i] - q_msr[i]) > max_deviation:
            return 5
    return 0


_COMMAND_CHECKS = ("", "non-finite command", "command outside the joint limits",
                   "command step above the velocity limits",
                   "command step change above the acceleration limits",
                   "command more than max_deviation {:g} rad from the measured joints")


@njit(cache=True)
def _equal(a, b):
    """a == b elementwise for every element (two float vectors of one size)."""
    for i in range(a.size):
        if a[i] != b[i]:
            return False
    return True


@njit(cache=True)
def _max_abs_diff(a, b):
    """max |a - b| over the elements (two float vectors of one size)."""
    d = 0.0
    for i in range(a.size):
        d = max(d, abs(a[i] - b[i]))
    return d


@njit(cache=True)
def _stopping_distance(dq, accel_max):
    """The largest distance [rad] over the joints that the acceleration-limited ramp needs to stop
    from its step dq (per cycle): the inverse of scaled_step's braking step, dq^2 / (2 a) + |dq|
    with a = accel_max (a_max T^2) [rad]."""
    s = 0.0
    for i in range(dq.size):
        s = max(s, dq[i] * dq[i] / (2.0 * accel_max[i]) + abs(dq[i]))
    return s


@njit(cache=True)
def _finite_within(q, lo, hi):
    """True if every element of q is finite and within [lo, hi]."""
    for i in range(q.size):
        if not (math.isfinite(q[i]) and lo[i] <= q[i] <= hi[i]):
            return False
    return True


def _float32_inward(x: np.ndarray, direction: int) -> np.ndarray:
    """x rounded to float32 numbers toward `direction` (+1 up, -1 down) where float32 rounding
    would move it the other way (float64 of the result)."""
    y = x.astype(np.float32)
    out = (y < x) if direction > 0 else (y > x)
    y[out] = np.nextafter(y[out], np.float32(direction * np.inf))
    return y.astype(float)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# --- the loop ----------------------------------------------------------------------------------------


class IoLoop:
    """The I/O loop's state and its cycle (see the module docstring). `run(stop)` until stop is set;
    the tests drive it through IoProcess. The cycle allocates little (a few small temporaries:
    the step kernel's result, views): the measurement is read in place from a preallocated
    receive buffer (`fri.MeasurementView`, `recvmsg_into`), no packet object; the command is
    packed into a preallocated packet; the checks are compiled kernels; the state is written
    from preallocated vectors; nothing is logged. In the real-time process the garbage collector
    is off and a young-generation collection runs only right after an answer, when the next
    measurement is a cycle away (`gc_after_answer`)."""

    def __init__(self, config: IoConfig, slots: dict[str, Slot], gc_after_answer: bool = False):
        c = self.config = config.validate()
        n = NUM_JOINTS
        self.slots = slots
        self.T = float(c.fri_cycle)
        self.q_min = np.asarray(c.q_min, float)
        self.q_max = np.asarray(c.q_max, float)
        self.v_max = np.asarray(c.v_max, float)
        self.a_max = np.asarray(c.a_max, float)
        # the commands' position limits (command mode: limit_margin inside the joints'; a mirror
        # of the measured joints in monitor mode: the joints'), float32 numbers rounded inward, so
        # that a command within them is within them on the wire (a float32 of the ramp's landing on
        # q_max - limit_margin may round past it: a COMMAND_REJECTED fault at a limit)
        self._lo, self._hi = c.command_limits()
        self._mirror_lo = _float32_inward(self.q_min, +1)
        self._mirror_hi = _float32_inward(self.q_max, -1)
        self._msr_lo = self.q_min - c.measurement_margin  # the measurements'
        self._msr_hi = self.q_max + c.measurement_margin
        self._step_lim = self.v_max * self.T  # the ramp's limits per cycle
        self._accel_lim = self.a_max * self.T ** 2
        tol = 1e-6  # float32 rounding of the command on the wire [rad]
        self._step_max = self._step_lim + tol  # the final check's
        self._accel_step_max = self._accel_lim + 2 * tol
        self._gc = bool(gc_after_answer)
        # the trocar-consistent catch-up (IoConfig.trocar)
        self.kin = self.trocar = None
        if c.trocar is not None:
            self.kin = LwrKinematics(tool_length=float(c.tool_length))
            self.trocar = TrocarConstraint(np.asarray(c.trocar, float), tuple(c.trocar_axis), 0.0)
        self._path_end = np.full(n, np.nan)  # the far target of the path being followed
        self._path_b = None  # its tip position, roll and arm angle
        self.catch_up_cycles = 0
        self.catch_up_fallbacks = 0  # no trocar-consistent configuration found: the straight line
        self.rcm_max = 0.0  # the largest distance of a command-mode command from the trocar [m]
        self.target_rcm_max = 0.0  # of the diagram's commands (the targets, before projection) [m]
        self.projections = 0  # targets and steps projected onto the trocar
        self.projection_failures = 0  # no trocar-consistent configuration found: kept as it was
        self._window = np.zeros((2, n))  # the step's velocity and acceleration window
        self._frame = np.zeros(15)  # LwrKinematics.tip_frame's output (the trocar error)
        self._minus_inf, self._plus_inf = np.full(n, -np.inf), np.full(n, np.inf)
        # the last target projected (_project_target) and its projection: an unchanged target
        # (the diagram's command between its updates, a hold) is not projected again
        self._target_in = np.full(n, np.nan)
        self._target_out = np.zeros(n)
        self._e_sent = math.nan  # the trocar error of q_sent [m] (nan: not computed)
        # preallocated: the receive buffer and its view, the packet, the vectors of the cycle
        self.view = fri.MeasurementView()
        self._rx = [memoryview(self.view.buffer)]
        self._tx = fri.command_buffer()
        self._cmd = np.zeros(CMD_SIZE)
        self._q = np.zeros(n)
        self._q32 = np.zeros(n, dtype=np.float32)
        self._pub = np.zeros(ST_SIZE)
        self._zeros = np.zeros(n)
        # compile (or load) the kernels now, not at the first command-mode cycle
        z = np.zeros(n)
        scaled_step(z, z, z, self._lo, self._hi, self._step_lim, self._accel_lim, np.inf, True)
        step_window(z, self._step_lim, self._accel_lim, False, np.zeros((2, n)))
        _check_measurement(z.astype(np.float32), z.astype(np.float32), z, False, 0.0, self.T,
                           self._msr_lo, self._msr_hi, self.v_max)
        _check_command(z, z, z, True, True, self._lo, self._hi, self._step_max,
                       self._accel_step_max, z, 1.0)
        if self.kin is not None:  # every kernel of the catch-up and of the trocar statistic
            q = np.asarray(Q0_DEFAULT, dtype=float)  # the instrument pointing down
            p, psi, eta = self._tip(q)
            self.trocar.tip_pose(self.trocar.p_BC + 0.1 * self.trocar.axis, psi)
            self.kin.inverse(self.kin.forward(q), eta, q_near=q)
            self._trocar_error(q)
            _equal(q, q), _max_abs_diff(q, q), _stopping_distance(q, self._accel_lim)
        _finite_within(z, self._lo, self._hi)
        self.fri_sock = bind_udp(c.fri_host, c.fri_port)
        self.hap_sock = bind_udp(c.haptic_host, c.haptic_port)
        self.send_seq = 0
        # measurements
        self.have_msr = False  # a valid measurement arrived
        self.q_msr = np.zeros(n)
        self.tau_msr = np.zeros(n)
        self.t_msr_local = None  # time.monotonic() of the last valid one (its arrival stamp:
        # msr_gaps.last)
        self.t_krc = 0.0
        self.n_msr = 0
        self.fri_state = int(fri.InterfaceState.OFF)
        self.fri_quality = int(fri.Quality.INVALID)
        # command
        self.have_sent = False  # a command was sent
        self.q_sent = np.zeros(n)  # the last command sent (float32 on the wire, kept as sent)
        self.dq_sent = np.zeros(n)  # its step from the one before [rad per cycle]
        self.prev_cmd_mode = False  # the previous answer was a command-mode step
        self.have_sent_prev = False
        self.q_sent_prev = np.zeros(n)  # the command before q_sent (for the acceleration check)
        self._step_budget = STEP_BURST  # steps due now (IoLoop._step_due)
        self._t_budget = None  # the arrival stamp it was counted to
        self.hold_target = None  # the stale or fault hold position
        self.t_cmd_fresh = None  # monotonic time of the newest fresh command seen
        self._t_cmd_read = -math.inf  # monotonic time of the answer's read of the command slot
        self.clear_count = 0.0
        self.armed = False  # the diagram runs: a stale command is a fault (before: a hold)
        # device
        self.p_dev = np.zeros(3)
        self.buttons = 0
        self.t_dev = 0.0
        self.t_dev_rx = None  # monotonic time of the last valid device packet
        self.n_dev = 0
        # faults and statistics
        self.fault = FaultCode.NONE
        self.fault_detail = ""
        self.fault_counts: Counter = Counter()
        self._active: set = set()  # the timer conditions that are true now
        self.fault_events: list = []  # (t since start [s], code name, detail), the first 100
        self.drops: Counter = Counter()  # (protocol, reason) -> count
        self.notes: list[str] = []
        # the peers' admission (source lock, sequence numbers)
        self.krc = PeerLink("fri", "KRC", fri.SEQ_MODULO,
                            parse_address(c.krc_address, "krc_address"), self.drops, self.notes)
        self.dev = PeerLink("haptic", "device", haptic.SEQ_MODULO,
                            parse_address(c.haptic_address, "haptic_address"), self.drops,
                            self.notes)
        self.latency = LatencyHistogram()
        self.answered = 0
        self.answered_in_time = 0
        self._t_read = math.nan  # time.time() when the measurement being answered was read
        self.late_answers: list = []  # (arrival, read - arrival, send - read) [s], the first ones
        self.resources_at_start = None  # resources() when run() began
        self.window = np.ones(250, dtype=bool)  # answered within the cycle, the last 250 cycles
        self.window_i = 0
        self.window_n = 0
        self.window_ok = 0  # how many of those were
        self.cmd_cycles = 0  # valid measurements in command mode
        # the intervals between valid measurements (longer than command_timeout: the station's
        # FRI state goes OFF, the teleoperation disengages) and between valid device packets
        self.msr_gaps = ArrivalGaps(c.command_timeout)
        self.dev_gaps = ArrivalGaps(c.device_timeout)
        self.cmd_time = 0.0  # [s] in command mode (arrival stamps)
        self.rejected = 0
        self.flood_answers = 0
        self.forces_sent = 0
        self.gc_collections = 0
        self.t0 = time.monotonic()

    @property
    def addresses(self) -> dict:
        return {"fri": self.fri_sock.getsockname(), "haptic": self.hap_sock.getsockname()}

    def close(self) -> None:
        self.fri_sock.close()
        self.hap_sock.close()

    # -- faults
    def raise_fault(self, code: FaultCode, detail: str) -> None:
        self.fault_counts[code.name] += 1
        if len(self.fault_events) < 100:
            self.fault_events.append((round(time.monotonic() - self.t0, 4), code.name, detail))
        if self.fault == FaultCode.NONE:
            self.fault, self.fault_detail = code, detail
            if self.have_sent:
                self.hold_target = self.q_sent.copy()

    def _clear(self) -> None:
        self.fault, self.fault_detail = FaultCode.NONE, ""
        self.hold_target = None

    # -- the loop
    def run(self, stop) -> None:
        poller = select.poll()
        fri_fd, hap_fd = self.fri_sock.fileno(), self.hap_sock.fileno()
        poller.register(fri_fd, select.POLLIN)
        poller.register(hap_fd, select.POLLIN)
        # [ms]: the timers' resolution, a cycle (at most 5 ms) and 1 ms (the measurements and the
        # device's packets wake the loop far more often; the shortest timer is command_timeout)
        timeout = 1e3 * min(self.T, 0.005) + 1.0
        while not stop.is_set():
            try:
                events = poller.poll(timeout)
            except (OSError, ValueError):
                break
            for fd, _ in events:
                if fd == fri_fd:
                    self._receive_fri()
                else:
                    for data, addr, t in receive_all(self.hap_sock):
                        self.on_device(data, addr, t)
            now = time.monotonic()
            self.check_timers(now)
            self.publish(now)

    def _receive_fri(self) -> None:
        sock, rx = self.fri_sock, self._rx
        while True:
            try:
                nbytes, anc, _flags, addr = sock.recvmsg_into(rx, ANCILLARY_SIZE)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable of an earlier send
                continue
            self._t_read = time.time()
            self.on_measurement(nbytes, addr, arrival_time(anc))

    def _read_command(self) -> np.ndarray | None:
        """The diagram's newest command slot (layout CMD_*, a preallocated vector) or None; the
        clear requests and the armed flag taken from it."""
        v = self._cmd
        if not self.slots["command"].read_into(v):
            return None
        self.armed = bool(v[CMD_ARMED])
        if v[CMD_CLEAR] > self.clear_count:
            self.clear_count = v[CMD_CLEAR]
            self._clear()
        return v

    def _condition(self, code: FaultCode, active: bool, detail) -> None:
        """Raise `code` when its condition becomes true (once, re-armed when it is false again)."""
        if active and code not in self._active:
            self._active.add(code)
            self.raise_fault(code, detail())
        elif not active:
            self._active.discard(code)

    def check_timers(self, now: float) -> None:
        c = self.config
        # the command slot, unless the answer just read it (_target: the same slot, its
        # freshness taken then)
        v = self._read_command() if now - self._t_cmd_read > 5e-4 else None
        if v is not None and now - v[CMD_T] <= c.command_timeout:
            self.t_cmd_fresh = now
        if self.fri_state == fri.InterfaceState.CMD and self.t_cmd_fresh is None:
            self.t_cmd_fresh = now  # commands are expected from the KRC's command mode on
        age = math.inf if self.t_msr_local is None else now - self.t_msr_local
        self._condition(FaultCode.KRC_TIMEOUT, self.krc.peer is not None and age > c.fault_timeout,
                        lambda: f"no valid KRC measurement for {age:.3f} s")
        stale = (math.inf if self.t_cmd_fresh is None else now - self.t_cmd_fresh)
        self._condition(FaultCode.COMMAND_STALE,
                        self.armed and self.fri_state == fri.InterfaceState.CMD
                        and stale > c.fault_timeout and math.isfinite(stale),
                        lambda: f"no fresh command for {stale:.3f} s")
        dev_age = math.inf if self.t_dev_rx is None else now - self.t_dev_rx
        self._condition(FaultCode.DEVICE_TIMEOUT,
                        self.t_dev_rx is not None and dev_age > c.device_timeout,
                        lambda: f"no valid device packet for {dev_age:.3f} s")

    def publish(self, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        x = self._pub
        x[ST_HEARTBEAT] = now
        x[ST_T_KRC] = self.t_krc
        x[ST_N_MSR] = self.n_msr
        if self.have_msr:
            x[ST_Q_MSR] = self.q_msr
            x[ST_TAU_MSR] = self.tau_msr
            x[ST_Q_SENT] = self.q_sent if self.have_sent else self.q_msr
        stale = self.t_msr_local is None or now - self.t_msr_local > self.config.command_timeout
        o = ST_STATUS.start
        x[o + faults.FRI_STATE] = faults.FRI_STATE_OFF if stale else self.fri_state
        x[o + faults.FRI_QUALITY] = max(self.fri_quality, 0)
        x[o + faults.FAULT_CODE] = int(self.fault)
        x[o + faults.ANSWER_RATE] = self.window_ok / self.window_n if self.window_n else 0.0
        x[o + faults.DEVICE_AGE] = 1e9 if self.t_dev_rx is None else now - self.t_dev_rx
        x[ST_P_DEV] = self.p_dev
        x[ST_BUTTONS] = self.buttons
        x[ST_DEV_SEQ] = -1 if self.dev.seq is None else self.dev.seq
        x[ST_T_DEV] = self.t_dev
        x[ST_N_DEV] = self.n_dev
        x[ST_T_DEV_RX] = -1.0 if self.t_dev_rx is None else self.t_dev_rx
        self.slots["state"].write(x)

    # -- FRI
    def validate_measurement(self, t_arrival: float) -> str:
        """'' if the measurement in `self.view` is valid, else why not."""
        m = self.view
        if not (math.isfinite(m.timestamp) and math.isfinite(m.desired_msr_sample_time)
                and math.isfinite(m.desired_cmd_sample_time)):
            return "non-finite value"
        if m.state not in fri.InterfaceState._value2member_map_:
            return f"unknown interface state {m.state}"
        if m.quality not in fri.Quality._value2member_map_:
            return f"unknown quality {m.quality}"
        if abs(m.desired_msr_sample_time - self.T) > 1e-6 + 1e-4 * self.T:
            return (f"wire cycle desiredMsrSampleTime {m.desired_msr_sample_time:.6g} s is not the "
                    f"configured {self.T:g} s")
        t_prev = self.msr_gaps.last  # the previous valid measurement's arrival
        have_prev = self.have_msr and t_prev is not None
        dt = max(t_arrival - t_prev, 0.0) if have_prev else 0.0
        code, j = _check_measurement(m.msr_jnt_pos, m.msr_jnt_trq, self.q_msr, have_prev, dt,
                                     self.T, self._msr_lo, self._msr_hi, self.v_max)
        if code == 0:
            return ""
        q = m.msr_jnt_pos
        if code == 1:
            return "non-finite value"
        if code == 2:
            return f"joint {j + 1} at {q[j]:.4g} rad outside its limits"
        return (f"joint {j + 1} stepped {q[j] - self.q_msr[j]:.4g} rad in {dt:.4f} s "
                f"(velocity limit {self.v_max[j]:.3g} rad/s)")

    def on_measurement(self, nbytes: int, addr, t_arrival: float) -> None:
        """One datagram of `nbytes` in the receive buffer (`self.view.buffer`) from addr."""
        m, link = self.view, self.krc
        try:
            m.parse(nbytes)
        except (ValueError, struct.error):
            link.drop(Drop.MALFORMED)
            return
        seq = m.send_seq
        if not link.admit(addr, seq):
            return
        reason = self.validate_measurement(t_arrival)
        if not link.accept(addr, seq, reason):
            return
        if reason:
            self.raise_fault(FaultCode.BAD_MEASUREMENT, reason)
            self._answer(seq, addr, t_arrival, valid=False)
            return
        state, quality = m.state, m.quality
        if self.fri_state == fri.InterfaceState.CMD and state != fri.InterfaceState.CMD:
            self.raise_fault(FaultCode.FRI_NOT_COMMAND,
                             f"the KRC went from command to {fri.InterfaceState(state).name}")
        if state == fri.InterfaceState.CMD and quality < fri.Quality.OK:
            self._condition(FaultCode.FRI_QUALITY, True,
                            lambda: f"quality {fri.Quality(quality).name} in command mode")
        elif FaultCode.FRI_QUALITY in self._active:
            self._active.discard(FaultCode.FRI_QUALITY)
        self.q_msr[:] = m.msr_jnt_pos
        self.tau_msr[:] = m.msr_jnt_trq
        gap = self.msr_gaps.add(t_arrival)
        if state == fri.InterfaceState.CMD:
            self.cmd_cycles += 1
            # the time in command mode by the arrival stamps (each interval up to two cycles: a
            # flood adds nothing, a silence no more than two cycles)
            self.cmd_time += min(max(self.T if gap is None else gap, 0.0), 2.0 * self.T)
        self.have_msr = True
        self.t_msr_local = time.monotonic()
        self.t_krc = m.timestamp
        self.fri_state, self.fri_quality = state, quality
        self.n_msr += 1
        self._answer(seq, addr, t_arrival, valid=True)

    def _target(self, now: float) -> np.ndarray:
        """The position the command moves toward (see the module docstring)."""
        if self.fault != FaultCode.NONE:
            if self.hold_target is None:
                self.hold_target = self.q_sent.copy()
            return self.hold_target
        v = self._read_command()
        self._t_cmd_read = now
        fresh = v is not None and now - v[CMD_T] <= self.config.command_timeout
        if fresh:
            q = v[CMD_Q]
            if not _finite_within(q, self.q_min, self.q_max):
                self.raise_fault(FaultCode.COMMAND_REJECTED,
                                 "the diagram's command is non-finite or outside the joint limits")
                return self.hold_target
            self.t_cmd_fresh = now
            self.hold_target = None
            return q
        if self.hold_target is None:
            self.hold_target = self.q_sent.copy()
        return self.hold_target

    def _tip(self, q) -> tuple[np.ndarray, float, float]:
        """The tip position [m], the instrument roll psi and the arm angle eta [rad] at q."""
        X = self.kin.forward(q)
        return X[:3, 3], self.trocar.roll(X[:3, :3]), self.kin.arm_angle(q)

    def _trocar_error(self, q) -> float:
        """The distance [m] of the trocar point from the instrument axis at q (flange to tip;
        trocar.frame_rcm_error: two compiled calls); inf for a non-finite q."""
        if not _finite_within(q, self._minus_inf, self._plus_inf):
            return math.inf
        return frame_rcm_error(self.kin.tip_frame(q, self._frame), self.trocar.p_BC)

    def _onto_trocar(self, q: np.ndarray) -> np.ndarray | None:
        """q projected onto the trocar: the instrument moved parallel to itself by the trocar's
        offset from its axis (the tip p_BT + (p_BC - p_BN), N the axis point nearest the trocar:
        the same orientation, the axis through the trocar), the same roll and arm angle, the
        closed-form IK nearest q (eq 1, eqs 2-4); None if there is none near q (within
        catch_up_step). The joints move by about the offset over the arm's lever (2 mrad per mm),
        far less than turning the axis about the tip would."""
        X = self.kin.forward(q)
        pts = self.kin.fk_points(q)[1]
        u = pts[7] - pts[6]
        p_BN = nearest_axis_point(pts[6], u / np.linalg.norm(u), self.trocar.p_BC)
        pose = self.trocar.tip_pose(X[:3, 3] + (self.trocar.p_BC - p_BN), self.trocar.roll(X[:3, :3]))
        if not pose.ok:
            return None
        sol = self.kin.inverse(pose.X_BT, self.kin.arm_angle(q), q_near=q)
        if not sol.ok or np.max(np.abs(sol.q - q)) > self.config.catch_up_step:
            return None
        return sol.q

    def _project_target(self, target: np.ndarray) -> np.ndarray:
        """The target, projected onto the trocar if it is farther than trocar_tolerance off it.
        The same target as the last one (the diagram's command between its updates, a hold)
        gives the same projection, kept from then (a copy)."""
        if _equal(target, self._target_in):
            return self._target_out
        e = self._trocar_error(target)
        if e > self.target_rcm_max:
            self.target_rcm_max = e
        q = target
        if e > self.config.trocar_tolerance:
            q = self._onto_trocar(target)
            if q is None:
                self.projection_failures += 1
                q = target
            else:
                self.projections += 1
        self._target_in[:] = target
        self._target_out[:] = q
        return self._target_out

    def _project_step(self, q: np.ndarray) -> bool:
        """The stepped command q (in place; farther than trocar_tolerance off the trocar),
        projected onto the trocar: q moved toward its projection as far as the step window allows
        (velocity and acceleration limited both ways, kinematics.step_window, about the previous
        step; the position limits), along the line between the two (all joints together). False
        if there is no projection near q (q unchanged)."""
        qp = self._onto_trocar(q)
        if qp is None:
            self.projection_failures += 1
            return False
        w = step_window(self.dq_sent, self._step_lim, self._accel_lim, False, self._window)
        lo = np.maximum(self.q_sent + w[0], self._lo)
        hi = np.minimum(self.q_sent + w[1], self._hi)
        d = qp - q
        s = 1.0
        for i in range(q.size):  # q is within [lo, hi] (the ramp's step): the largest scale of d
            if q[i] + d[i] > hi[i] and d[i] > 0.0:
                s = min(s, max((hi[i] - q[i]) / d[i], 0.0))
            elif q[i] + d[i] < lo[i] and d[i] < 0.0:
                s = min(s, max((lo[i] - q[i]) / d[i], 0.0))
        q += s * d
        self.projections += 1
        return True

    def _on_trocar(self, target: np.ndarray) -> np.ndarray:
        """A target farther than the reach, catch_up_step beyond the ramp's stopping distance
        from its present step (`_stopping_distance`), from the command (after a hold or a stall
        of the diagram) is approached through trocar-consistent configurations: the one at
        about catch_up_step along the path from the command's tip pose to the target's (tip
        position, roll and arm angle interpolated, eq 1 and the closed-form IK nearest the
        command), so that the straight joint-space line of each step, which leaves the trocar to
        second order in its length, stays short. Near targets (the diagram's stream) are returned
        as they are. The reach grows with the speed: a stream moving at speed v lags the ramp by
        its stopping distance, v^2 / (2 a_max) + v T (0.03 rad at 1 rad/s), which a fixed
        look-ahead of catch_up_step would take for a catch-up and, the ramp then braking toward
        a point catch_up_step ahead, cap the speed at about sqrt(2 a_max catch_up_step)
        (0.6 rad/s), the lag growing while the stream is faster. The catch-up itself looks
        catch_up_step ahead on that path (its chords stay short: on the trocar)."""
        q_a = self.q_sent
        d = _max_abs_diff(target, q_a)
        reach = self.config.catch_up_step + _stopping_distance(self.dq_sent, self._accel_lim)
        if d <= reach:
            return target
        self.catch_up_cycles += 1
        if not np.array_equal(self._path_end, target):
            self._path_end[:] = target
            self._path_b = self._tip(target)
        p_b, psi_b, eta_b = self._path_b
        p_a, psi_a, eta_a = self._tip(q_a)
        # the look-ahead on the path: catch_up_step, not the reach (a look-ahead of the reach at
        # speed, about 0.1 rad at the velocity limit, made the chords of the catch-up leave the
        # trocar by up to 1.2 mm after a 200 ms KRC silence, the catch-up speeding up as its
        # reach grew); the ramp toward it catches up at about sqrt(2 a_max catch_up_step)
        step = self.config.catch_up_step
        lam = step / d
        for _ in range(6):
            p = p_a + lam * (p_b - p_a)
            pose = self.trocar.tip_pose(p, psi_a + lam * _wrap(psi_b - psi_a))
            if not pose.ok:
                break
            sol = self.kin.inverse(pose.X_BT, eta_a + lam * _wrap(eta_b - eta_a), q_near=q_a)
            if not sol.ok:
                break
            if _max_abs_diff(sol.q, q_a) <= 1.5 * step:
                return sol.q
            lam *= 0.5
        self.catch_up_fallbacks += 1
        return target

    def _step_due(self, t_arrival: float) -> bool:
        """True if the answer to the measurement that arrived at t_arrival (kernel stamp,
        time.time() clock [s]) is to step. The robot executes one command a cycle, the newest it
        got in time, so a step needs both: the answer is in time (sent within the cycle of its
        measurement's arrival: of answers sent together after a stall of this process only the
        one in time steps, never several steps at once), and a step is due in the budget, a
        token bucket filled at one step per configured cycle (times 1 + CLOCK_TOLERANCE) of
        arrival time, capped at STEP_BURST, one token spent per step sent. Measurements at
        t_k = k T + j_k with |j_k| <= J: since the budget was last at its cap (at arrival m) it
        holds STEP_BURST + (t_k - t_m) / T - (k - m) >= STEP_BURST - 2 J / T, so every one steps
        (no repeat, no acceleration spike on the wire) for J up to (STEP_BURST - 1) T / 2, 0.25
        of a cycle, however often (a larger jitter, as a loaded Python peer's, can repeat one);
        a flood or a KRC faster than its cycle gets at most one step a cycle of real time after
        a head start of STEP_BURST - 1."""
        if self._t_budget is not None:
            self._step_budget = min(STEP_BURST, self._step_budget + max(
                t_arrival - self._t_budget, 0.0) * (1.0 + CLOCK_TOLERANCE) / self.T)
        self._t_budget = t_arrival
        return self._step_budget >= 1.0 and time.time() - t_arrival <= self.T

    def _answer(self, refl_seq: int, addr, t_arrival: float, valid: bool) -> None:
        """Answer the measurement `refl_seq` (valid=False: a bad one, answered from the last
        valid state)."""
        now = time.monotonic()
        if not self.have_msr:
            return  # nothing valid measured yet: nothing safe to send
        if valid:
            cmd_mode = self.view.state == fri.InterfaceState.CMD and self.have_sent
        else:  # the state of the last valid measurement; the fault makes the target a hold
            cmd_mode = self.prev_cmd_mode
        stepped = cmd_mode and self._step_due(t_arrival)
        q = self._q
        if stepped:
            target = self._target(now)
            if self.trocar is not None:
                target = self._on_trocar(self._project_target(target))
            step, _ = scaled_step(self.q_sent, self.dq_sent, target, self._lo, self._hi,
                                  self._step_lim, self._accel_lim, np.inf, True)
            np.add(self.q_sent, step, out=q)
        elif cmd_mode:  # a second packet within half a cycle: the same command again
            self.flood_answers += 1
            q[:] = self.q_sent
        else:  # monitor mode: mirror the measured joints
            q[:] = self.q_msr
        self._q32[:] = q  # exactly what goes on the wire
        q[:] = self._q32
        e_wire = math.nan  # the trocar error of q, as it goes on the wire [m]
        if stepped and self.trocar is not None:
            e_wire = self._trocar_error(q)
            if e_wire > self.config.trocar_tolerance and self._project_step(q):
                self._q32[:] = q
                q[:] = self._q32
                e_wire = self._trocar_error(q)
        lo, hi = (self._lo, self._hi) if cmd_mode else (self._mirror_lo, self._mirror_hi)
        code = _check_command(q, self.q_sent, self.q_sent_prev, stepped and self.have_sent,
                              self.prev_cmd_mode and self.have_sent_prev, lo, hi,
                              self._step_max, self._accel_step_max, self.q_msr,
                              self.config.max_deviation)
        if code:
            self.rejected += 1
            self.raise_fault(FaultCode.COMMAND_REJECTED,
                             _COMMAND_CHECKS[code].format(self.config.max_deviation))
            if not self.have_sent:
                return  # nothing good to repeat: no answer
            q[:] = self.q_sent
        try:
            self.fri_sock.sendto(fri.pack_joint_command(self.send_seq, refl_seq, q, out=self._tx),
                                 addr)
        except OSError:
            return
        t_sent = time.time()
        latency = t_sent - t_arrival
        # the answer is out: the bookkeeping
        self.send_seq = fri.next_seq(self.send_seq)
        if code or not cmd_mode:  # repeated or mirrored: at rest
            self.dq_sent[:] = 0.0
            self.have_sent_prev = cmd_mode
            self.q_sent_prev[:] = q
            self.prev_cmd_mode = cmd_mode
        elif stepped:
            np.subtract(q, self.q_sent, out=self.dq_sent)
            self.q_sent_prev[:] = self.q_sent
            self.have_sent_prev = True
            self._step_budget -= 1.0
            self.prev_cmd_mode = True
        if not (stepped and not code):  # repeated, mirrored, a flood's answer: q_sent's own
            e_wire = self._e_sent if _equal(q, self.q_sent) else math.nan
        self.q_sent[:] = q
        self.have_sent = True
        self._e_sent = e_wire
        if cmd_mode and self.trocar is not None:
            if math.isnan(e_wire):  # not known (the mirror before command mode)
                e_wire = self._e_sent = self._trocar_error(q)
            if e_wire > self.rcm_max:
                self.rcm_max = e_wire
        self.answered += 1
        ok = latency <= self.T
        self.answered_in_time += ok
        if not ok and len(self.late_answers) < LATE_ANSWERS_KEPT:
            # where a late answer's time went: before this process read the measurement (its
            # delivery and wake-up) or in the answer (the read to the send's return)
            t_read = self._t_read if t_arrival <= self._t_read <= t_sent else t_arrival
            self.late_answers.append((t_arrival, t_read - t_arrival, t_sent - t_read))
        self.latency.add(latency)
        i = self.window_i
        self.window_ok += int(ok) - int(self.window[i]) if self.window_n == self.window.size else int(ok)
        self.window[i] = ok
        self.window_i = (i + 1) % self.window.size
        self.window_n = min(self.window_n + 1, self.window.size)
        if self._gc and gc.get_count()[0] > 2000:  # the next measurement is a cycle away
            gc.collect(0)
            self.gc_collections += 1

    # -- HAPTIC/1
    def on_device(self, data: bytes, addr, t_arrival: float) -> None:
        c, link = self.config, self.dev
        try:
            p = haptic.DevicePacket.unpack(data)
        except (ValueError, struct.error):
            link.drop(Drop.MALFORMED)
            return
        if not link.admit(addr, p.seq):
            return
        reason = ""
        if not (np.all(np.isfinite(p.position)) and np.isfinite(p.t_device)):
            reason = "non-finite device position or time"
        elif np.any(np.abs(p.position) > c.device_workspace):
            reason = f"device position {np.round(p.position, 4).tolist()} outside the workspace"
        elif p.buttons & ~(BUTTON_DEADMAN | BUTTON_CLUTCH):
            reason = f"undefined button bits 0x{p.buttons:x}"
        elif p.reserved:
            reason = f"reserved word 0x{p.reserved:x} (HAPTIC/1: 0)"
        if not link.accept(addr, p.seq, reason):
            return
        if reason:
            self.raise_fault(FaultCode.BAD_DEVICE_PACKET, reason)
            self.buttons = 0
        else:
            self.p_dev = np.array(p.position, dtype=float)
            self.buttons = int(p.buttons)
            self.t_dev = float(p.t_device)
            self.t_dev_rx = time.monotonic()
            self.n_dev += 1
            self.dev_gaps.add(t_arrival)
        self.publish()  # the device state and any fault before the reply (a reader of the state
        # after the reply sees them)
        self._send_force(p.seq, addr)

    def _send_force(self, seq: int, addr) -> None:
        now = time.monotonic()
        v = self.slots["force"].read()
        f, flags = np.zeros(3), 0
        diagram_fault = False
        if v is not None and now - v[FORCE_T] <= self.config.command_timeout:
            diagram_fault = bool(v[FORCE_FAULT])
            if v[FORCE_ENABLED] and not diagram_fault and self.fault == FaultCode.NONE:
                f, bad = haptic.safe_force(v[FORCE_F], self.config.force_limit)
                flags = haptic.FLAG_FORCE_ENABLED if not bad else haptic.FLAG_FAULT
        if self.fault != FaultCode.NONE or diagram_fault:
            f, flags = np.zeros(3), haptic.FLAG_FAULT
        try:
            self.hap_sock.sendto(haptic.ControllerPacket(seq, f, flags).pack(), addr)
            self.forces_sent += 1
        except OSError:
            pass

    def _resources(self) -> dict:
        now = resources()
        start = self.resources_at_start
        if start is not None:
            for key in ("minor_faults", "major_faults", "voluntary_switches",
                        "involuntary_switches"):
                now[key] -= start.get(key, 0)
        return now

    def statistics(self) -> dict:
        n = self.answered
        return {
            "fault": self.fault.name,
            "fault_reason": faults.fault_reason(self.fault),
            "fault_detail": self.fault_detail,
            "faults": dict(self.fault_counts),
            "fault_events": self.fault_events,
            "dropped": {f"{proto}.{why}": k for (proto, why), k in sorted(self.drops.items())},
            "measurements": self.n_msr,
            "answered": n,
            "answer_rate": (self.answered_in_time / n) if n else 0.0,
            "latency_ms": {
                "p50": _ms(self.latency.percentile(50)),
                "p99": _ms(self.latency.percentile(99)),
                "max": _ms(self.latency.max if n else None),
            },
            "latency_histogram": self.latency.histogram(),  # arrival to answer sent
            "command_mode_s": self.cmd_time,
            "command_mode_measurements": self.cmd_cycles,
            # the intervals between valid measurements and between valid device packets by the
            # kernel's arrival stamps (ArrivalGaps.figures): the longest, those longer than
            # command_timeout (the station's FRI state went OFF: the supervisor disengages,
            # FRI_NOT_COMMAND) and device_timeout (DEVICE_TIMEOUT), the one open at the stop
            "measurement_gaps": self.msr_gaps.figures(),
            "device_gaps": self.dev_gaps.figures(),
            "rejected_commands": self.rejected,
            "flood_answers": self.flood_answers,
            "device_packets": self.n_dev,
            "forces_sent": self.forces_sent,
            # the catch-up through trocar-consistent configurations (IoConfig.trocar)
            "catch_up_cycles": self.catch_up_cycles,
            "catch_up_fallbacks": self.catch_up_fallbacks,
            # the largest trocar error of a command-mode command on the wire (float32, from the
            # commanded joints, the configured trocar) and of the diagram's commands it got
            "trocar_error_max_mm": 1e3 * self.rcm_max if self.trocar is not None else None,
            "target_trocar_error_max_mm": (1e3 * self.target_rcm_max if self.trocar is not None
                                           else None),
            "trocar_projections": self.projections,
            "trocar_projection_failures": self.projection_failures,
            "gc_collections": self.gc_collections,
            # the process's memory and, since the loop started, its page faults and context
            # switches (in_thread: those of the whole diagram's process)
            "resources": self._resources(),
            # the answers later than the cycle (the first LATE_ANSWERS_KEPT): the arrival's kernel
            # stamp (time.time() clock) [s], then [ms] from it to the read (the measurement's
            # delivery to this process and its wake-up) and from the read to the send's return
            "late_answers": [(round(t, 6), round(1e3 * a, 3), round(1e3 * b, 3))
                             for t, a, b in self.late_answers],
            "notes": self.notes,
        }


def _ms(x):
    return None if x is None else 1e3 * float(x)


class _Flag:
    """The stop flag in the shared buffer (set by the diagram's side, read by the loop)."""

    def __init__(self, buffer: np.ndarray, parent_pid: int | None = None):
        self._b = buffer
        self._ppid = parent_pid

    def set(self) -> None:
        self._b[0] = 1.0

    def is_set(self) -> bool:
        # a process whose parent died (its parent pid changed) stops too
        return bool(self._b[0]) or (self._ppid is not None and os.getppid() != self._ppid)


def _serve(config: IoConfig, raw, stop, report, realtime: bool) -> None:
    """The I/O loop's main (process or thread): bind, report the addresses, loop, report the
    statistics. report(dict) hands a message to the diagram's side."""
    try:
        loop = IoLoop(config, make_buffer(raw))
    except Exception as e:  # noqa: BLE001 - reported to the parent as the reason
        report({"error": f"{type(e).__name__}: {e}"})
        return
    if realtime:
        loop.notes.extend(request_realtime(config.rt_priority, config.cpu, lock_memory=True,
                                           wakeup_latency_us=config.cpu_wakeup_latency_us))
        # Everything built so far lives for the run: frozen (never walked again). The loop creates
        # no reference cycles; the collector is off, and a young collection runs only right after
        # an answer (IoLoop gc_after_answer), never between a measurement and its answer.
        gc.collect()
        gc.freeze()
        gc.disable()
        loop._gc = True
    loop.publish()  # a state before start() returns
    report({"ready": loop.addresses, "notes": list(loop.notes)})
    loop.resources_at_start = resources()
    try:
        loop.run(stop)
    except Exception:  # noqa: BLE001
        loop.raise_fault(FaultCode.IO_PROCESS, traceback.format_exc(limit=3))
    finally:
        loop.close()
        report({"statistics": loop.statistics()})


class IoProcess:
    """Start, supervise and stop the I/O loop: its own OS process (`python -m
    vf_drake.hardware.io_process`, sharing a memory-mapped file in /dev/shm), or with
    `in_thread=True` a thread of this process (the benchmark's baseline)."""

    def __init__(self, config: IoConfig | None = None, in_thread: bool = False):
        self.config = (config or IoConfig()).validate()
        self.in_thread = bool(in_thread)
        shm_dir = "/dev/shm" if os.path.isdir("/dev/shm") else None
        self._file = tempfile.NamedTemporaryFile(prefix="vf-drake-io-", dir=shm_dir)
        nbytes = 8 * (1 + buffer_size())
        self._file.truncate(nbytes)
        self._mm = mmap.mmap(self._file.fileno(), nbytes)
        whole = np.frombuffer(self._mm, dtype=np.float64)
        self._flag = _Flag(whole[:1])
        self.slots = make_buffer(self._mm, offset=1)
        self._clear = 0.0
        self.armed = False  # set by arm(): the diagram runs (see IoLoop.armed)
        self.muted = False  # True: the diagram's systems write nothing (a warm-up of the diagram)
        self._worker = None
        self._messages: queue.Queue = queue.Queue()
        self.addresses: dict = {}
        self.notes: list[str] = []
        self.result: dict | None = None
        self._state: np.ndarray | None = None  # the newest consistent copy of the STATE slot

    def start(self, timeout: float = 120.0) -> "IoProcess":
        """Start the loop and wait until its sockets are bound (a first start compiles its
        numba kernels: up to a minute on a loaded machine; later starts load them)."""
        if self.in_thread:
            self._worker = threading.Thread(
                target=_serve, args=(self.config, self._mm, _Flag(self._flag._b),
                                     self._messages.put, False), name="io-loop", daemon=True)
            self._worker.start()
        else:
            cmd = [sys.executable, "-m", "vf_drake.hardware.io_process", self._file.name,
                   json.dumps(dataclasses.asdict(self.config)), str(os.getpid())]
            self._worker = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
            threading.Thread(target=self._read_stdout, name="io-messages", daemon=True).start()
        try:
            msg = self._messages.get(timeout=timeout)
        except queue.Empty:
            self.stop()
            raise ValueError(f"the I/O process did not start within {timeout:g} s") from None
        if "error" in msg or "ready" not in msg:
            self.stop()
            raise ValueError(f"the I/O process could not start: {msg.get('error', 'it exited')}")
        self.addresses = {k: tuple(v) for k, v in msg["ready"].items()}
        self.notes = msg["notes"]
        return self

    def _read_stdout(self) -> None:
        for line in self._worker.stdout:
            try:
                self._messages.put(json.loads(line))
            except json.JSONDecodeError:
                continue
        self._messages.put({"exited": True})

    def alive(self) -> bool:
        if self._worker is None:
            return False
        if self.in_thread:
            return self._worker.is_alive()
        return self._worker.poll() is None

    @property
    def shared_memory(self) -> str:
        """The path of the shared-memory file (in /dev/shm; removed by close())."""
        return self._file.name

    @property
    def pid(self) -> int | None:
        return None if self.in_thread or self._worker is None else self._worker.pid

    @property
    def proc_entry(self) -> str | None:
        """The loop's entry under /proc: its process's PID, or PID/task/TID of its thread."""
        if self._worker is None:
            return None
        return f"{os.getpid()}/task/{self._worker.native_id}" if self.in_thread else str(self.pid)

    def command(self, q, t: float | None = None) -> None:
        """The newest joint command [rad] (fresh for command_timeout from t, default now)."""
        x = np.empty(CMD_SIZE)
        x[CMD_T] = time.monotonic() if t is None else t
        x[CMD_Q] = np.asarray(q, dtype=float).reshape(NUM_JOINTS)
        x[CMD_CLEAR] = self._clear
        x[CMD_ARMED] = float(self.armed)
        self.slots["command"].write(x)

    def force(self, f, enabled: bool = True, fault: bool = False) -> None:
        """The force for the device [N, M] and the flags (fault: zero force and the fault flag)."""
        x = np.empty(FORCE_SIZE)
        x[FORCE_T] = time.monotonic()
        x[FORCE_F] = np.asarray(f, dtype=float).reshape(3)
        x[FORCE_ENABLED] = float(bool(enabled))
        x[FORCE_FAULT] = float(bool(fault))
        self.slots["force"].write(x)

    def arm(self, q) -> None:
        """The diagram runs from now on: without a fresh command for fault_timeout the loop faults
        (COMMAND_STALE; before, while the diagram is built, it only holds). Writes q."""
        self.armed = True
        self.command(q)

    def clear_fault(self, q=None) -> None:
        """Ask the loop to clear its latched fault (with the next command: q, or the one sent)."""
        self._clear += 1.0
        if q is None:
            s = self.state()
            q = s[ST_Q_SENT] if s is not None else np.zeros(NUM_JOINTS)
        self.command(q)

    def state(self) -> np.ndarray | None:
        """The newest STATE slot (layout ST_*), or None before the loop wrote it. A read that
        finds the writer mid-write for all its tries (the I/O process's CPU stolen or preempted
        inside its write) returns the last consistent copy: its heartbeat then ages, and only a
        heartbeat older than the fault timeout is the I/O process's fault (station read_status),
        never one torn read (it ended a 600-s run at 1.5 s as 'the I/O process stopped')."""
        x = self.slots["state"].read()
        if x is not None:
            self._state = x
        return self._state

    def stop(self, timeout: float = 5.0) -> dict | None:
        """Stop the loop; returns its statistics (None if it did not report them)."""
        if self._worker is None:
            return self.result
        self._flag.set()
        deadline = time.monotonic() + timeout
        while self.result is None and time.monotonic() < deadline:
            try:
                msg = self._messages.get(timeout=0.05)
            except queue.Empty:
                # a thread reports before it ends; a process's last line may still be on its way
                # through the pipe (the reader thread puts "exited" after it)
                if self.in_thread and not self.alive() and self._messages.empty():
                    break
                continue
            if "statistics" in msg:
                self.result = msg["statistics"]
            elif "exited" in msg:
                break
        if self.in_thread:
            self._worker.join(timeout)
        else:
            try:
                self._worker.wait(timeout)
            except subprocess.TimeoutExpired:  # pragma: no cover
                self._worker.kill()
                self._worker.wait(1.0)
        self._worker = None
        return self.result

    def close(self) -> None:
        self.stop()
        self.slots = {}
        try:
            self._mm.close()
        except BufferError:  # numpy views still alive: the mapping goes with them
            pass
        self._file.close()

    def __enter__(self):
        return self.start() if self._worker is None else self

    def __exit__(self, *exc):
        self.close()


def _main(argv) -> int:
    """`python -m vf_drake.hardware.io_process SHM_FILE CONFIG_JSON PARENT_PID`: the process."""
    path, config_json, parent = argv
    config = IoConfig(**json.loads(config_json))
    with open(path, "r+b") as f:
        mm = mmap.mmap(f.fileno(), 0)
    whole = np.frombuffer(mm, dtype=np.float64)

    def report(msg: dict) -> None:
        print(json.dumps(msg), flush=True)

    _serve(config, mm, _Flag(whole[:1], int(parent)), report, realtime=True)
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
