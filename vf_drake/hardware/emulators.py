"""Reference peers of the two hardware protocols: a KUKA KRC (FRI 1.0) and a haptic device (HAPTIC/1).

  KrcEmulator     sends a measurement packet every FRI cycle (2 ms by default) to the remote,
                  reads its command answers, rates the connection (answer rate, latency, jitter,
                  quality) and runs the interface state machine: monitor (MON) until the answers
                  have been PERFECT (`command_quality`) for `command_after` seconds, then command
                  (CMD), back to MON when the quality drops below OK (`fallback_quality`) or ten
                  answers in a row are missing (`fallback_misses`). The quality is rated over the
                  last `window` cycles, each answer's latency from the measurement leaving to the
                  answer arriving on the kernel's stamps (not this process's clock). The joints
                  follow the commanded position in CMD with a first-order lag (time constant
                  `tau`, joint velocity limits) and hold in MON. A non-finite command is never
                  applied: it is counted and the joints hold. It waits for its deadline in
                  select (never spinning), and its cycle is cheap (the measurement packed once
                  and its changing fields rewritten in place, the answers read field by field,
                  running sums for the rating): about 0.15 ms of CPU a cycle, from 0.34-0.58.
                  Its figures over the whole run are bounded in memory (KrcRunStatistics: the
                  latency percentiles at 10 us resolution), however long it runs.
  HapticEmulator  sends a device packet at 1 kHz (a scripted circle in M, or a master CSV
                  `t,x,y,z,psi,buttons` replayed) and reads the controller's force packets. A
                  late wake-up skips the lost samples (as the KRC's clock does), never a burst
                  of stale ones: a burst would hold the CPU the KRC emulator shares with it.

Both stop by themselves after `duration` seconds (or when their stop event is set), talk to
loopback by default, and return their statistics as a dict. The `vf-drake emulate-krc` and
`vf-drake emulate-haptic` commands run them (vf_drake.apps.emulators).
"""

from __future__ import annotations

import collections
import math
import os
import select
import socket
import struct
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from vf_drake.hardware import fri, haptic
from vf_drake.hardware.io_process import (LatencyHistogram, bind_udp, receive_all,
                                          request_realtime, sent_time)
from vf_drake.kinematics import Q0_DEFAULT, QD_MAX, LwrKinematics
from vf_drake.systems.master import read_master_csv
from vf_drake.trocar import BUTTON_DEADMAN


def _wait_until(t_target: float, sock: socket.socket | None = None, on_packet=None) -> None:
    """Until time.perf_counter() reaches t_target: wait on `sock` and hand each datagram that
    arrives to on_packet(data, t_arrival) (see `receive_all` for t_arrival), or sleep."""
    while True:
        dt = t_target - time.perf_counter()
        if dt <= 0:
            return
        if sock is None:
            time.sleep(dt)
            continue
        readable, _, _ = select.select([sock], [], [], dt)
        if readable:
            for data, _addr, t_arrival in receive_all(sock):
                on_packet(data, t_arrival)


def now() -> float:
    """The clock of packet timestamps (time.time(), the clock of the kernel's SO_TIMESTAMPNS) [s]."""
    return time.time()


MISSES_KEPT = 2000  # the first misses (and interface transitions) of a run kept by their times


class RunningMoments:
    """Count, mean, population standard deviation and maximum of a stream in O(1) memory
    (Welford's update)."""

    def __init__(self):
        self.n = 0
        self.mean = 0.0
        self._m2 = 0.0  # the sum of squared deviations from the mean
        self.max = -math.inf

    def add(self, x: float) -> None:
        self.n += 1
        d = x - self.mean
        self.mean += d / self.n
        self._m2 += d * (x - self.mean)
        if x > self.max:
            self.max = x

    def std(self) -> float:
        return math.sqrt(max(self._m2, 0.0) / self.n) if self.n else 0.0


class KrcRunStatistics:
    """The KRC emulator's figures over a whole run in memory that does not grow with its length
    (an hour at 1 kHz holds what a second does): the answer latencies in a LatencyHistogram
    (percentiles at its bin resolution, LatencyHistogram.BIN, 10 us; beyond 100 ms in its last
    bin; the maximum exact) with their running mean, the answers within the cycle counted, the
    send periods' running moments, and the first `kept` misses and interface transitions (all
    of them counted)."""

    def __init__(self, kept: int = MISSES_KEPT):
        self.kept = int(kept)
        self.latency = LatencyHistogram()
        self.latency_moments = RunningMoments()  # (mean and max exact)
        self.in_cycle = 0  # answers within the cycle with a finite command
        self.periods = RunningMoments()
        self.misses: list[float] = []  # send times (time.time() clock) of the first misses
        self.transitions: list[tuple[float, str]] = []  # (time [s], "CMD" | "MON"), the first
        self.n_transitions = 0
        # the cycles this process woke up later than a cycle (its slots skipped, nothing sent):
        # (time.time() of the wake-up [s], lateness [s]), the first ones
        self.overruns: list[tuple[float, float]] = []

    def overrun(self, t: float, late: float) -> None:
        if len(self.overruns) < self.kept:
            self.overruns.append((round(t, 6), round(late, 6)))

    def answer(self, latency: float, in_cycle: bool) -> None:
        self.latency.add(latency)
        self.latency_moments.add(latency)
        self.in_cycle += bool(in_cycle)

    def miss(self, t_send: float) -> None:
        if len(self.misses) < self.kept:
            self.misses.append(t_send)

    def transition(self, t: float, state: str) -> None:
        self.n_transitions += 1
        if len(self.transitions) < self.kept:
            self.transitions.append((round(t, 6), state))

    def figures(self, sent: int) -> dict:
        """The latency, answer-rate and period figures of the run (`KrcEmulator.run`'s keys)."""
        h, p = self.latency, self.periods

        def ms(x):
            return None if x is None else float(x * 1e3)

        return {
            "answer_rate": (h.n / sent) if sent else 0.0,
            # answered within the cycle, on the kernel's arrival time, with a finite command
            "answer_rate_in_cycle": (self.in_cycle / sent) if sent else 0.0,
            "latency_p50_ms": ms(h.percentile(50)),  # the bin's centre (latency_bin_ms wide)
            "latency_p99_ms": ms(h.percentile(99)),
            "latency_bin_ms": h.BIN * 1e3,
            "latency_mean_ms": ms(self.latency_moments.mean) if h.n else None,
            "latency_max_ms": ms(self.latency_moments.max) if h.n else None,
            "period_mean_ms": p.mean * 1e3,
            "period_jitter_ms": p.std() * 1e3,
            "period_max_ms": max(p.max, 0.0) * 1e3,
        }


class _MeasurementBuffer:
    """A measurement packet packed once (`MeasurementPacket.pack`), whose fields that change
    every cycle are then written in place: the header's sequence numbers, the interface state
    block, the measured and commanded joints, the torques and the Cartesian frame (float32
    views). The same bytes as packing the packet again, without building it."""

    _HEADER, _INTF = fri.HEADER, fri.INTERFACE_STATE

    def __init__(self, packet: fri.MeasurementPacket):
        self.buffer = bytearray(packet.pack())

        def view(name, n):
            return np.frombuffer(self.buffer, "<f4", n, fri._robot_data_offset(name))

        self.msr_jnt_pos = view("msr_jnt_pos", fri.NUM_JOINTS)
        self.cmd_jnt_pos = view("cmd_jnt_pos", fri.NUM_JOINTS)
        self.msr_jnt_trq = view("msr_jnt_trq", fri.NUM_JOINTS)
        self.msr_cart_pos = view("msr_cart_pos", fri.CART_FRAME_DIM)

    def write(self, seq: int, refl: int, intf_values) -> bytearray:
        self._HEADER.pack_into(self.buffer, 0, seq % fri.SEQ_MODULO, refl % fri.SEQ_MODULO,
                               fri.MEASUREMENT_SIZE, fri.MEASUREMENT_ID)
        self._INTF.pack_into(self.buffer, fri.INTERFACE_STATE_OFFSET, *intf_values)
        return self.buffer


_ANSWER_HEAD = struct.Struct(f"<I{fri.NUM_JOINTS}f")  # cmdFlags, jntPos


def parse_answer(data) -> tuple[int, int, int, np.ndarray]:
    """(send_seq, refl_seq, cmd_flags, jnt_pos (7,) [rad]) of a command packet, the fields the
    KRC uses (as `fri.CommandPacket.unpack` reads them, without the packet object); ValueError if
    it is none."""
    if len(data) != fri.COMMAND_SIZE:
        raise ValueError(f"FRI command packet must be {fri.COMMAND_SIZE} bytes, got {len(data)}")
    send_seq, refl_seq, packet_size, did = fri.HEADER.unpack_from(data, 0)
    if did != fri.COMMAND_ID or packet_size != fri.COMMAND_SIZE:
        raise ValueError(f"FRI command packet with datagramId 0x{did:04x}, packetSize {packet_size}")
    v = _ANSWER_HEAD.unpack_from(data, fri.ROBOT_COMMAND_OFFSET)
    return send_seq, refl_seq, v[0], np.array(v[1:], dtype=np.float64)

# --- KRC ------------------------------------------------------------------------------------------


class _ThreadedPeer:
    """start() runs the emulator's run() in a daemon thread; join() returns its statistics."""

    thread_name = "emulator"

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run_and_keep, name=self.thread_name, daemon=True)
        self._thread.start()

    def join(self, timeout: float | None = None) -> dict | None:
        if self._thread is not None:
            self._thread.join(timeout)
        return self._result

    def stop(self) -> None:
        self.stop_event.set()

    def _run_and_keep(self):
        self._result = self.run()


@dataclass
class KrcEmulatorConfig:
    cycle: float = 0.002  # FRI cycle [s]
    host: str = "127.0.0.1"  # the emulator's own address (0: an ephemeral port)
    port: int = 0
    remote_host: str = "127.0.0.1"  # the FRI remote (the PC)
    remote_port: int = fri.DEFAULT_REMOTE_PORT
    duration: float = 5.0  # [s]
    q0: list[float] = field(default_factory=lambda: list(Q0_DEFAULT))  # [rad]
    tau: float = 0.01  # first-order response of the joints to the command [s]
    command_after: float = 0.2  # PERFECT answers this long before MON -> CMD [s]
    window: int = 100  # cycles over which the answer rate is measured
    auto_command: bool = True  # FRI_START by itself once the quality allows it
    command_quality: int = fri.Quality.PERFECT  # the quality FRI_START waits for
    fallback_quality: int = fri.Quality.OK  # CMD falls back to MON below this quality
    fallback_misses: int = 10  # ... or after this many unanswered cycles in a row
    cartesian: bool = True  # fill msrCartPos (flange... here the tip) with LwrKinematics
    # a real KRC is a hard real-time controller: SCHED_FIFO priority (0: do not ask) and a CPU
    # (the first allowed one; the I/O process takes the last), where the system allows. It does
    # not hold the CPUs' wake-up latency (PM QoS, io_process.hold_wakeup_latency): the bound is
    # machine-wide while any process holds it, so the I/O process's request covers this CPU
    # too, and the benchmark measures the remote with its own setting only
    rt_priority: int = 0
    silence_at: float | None = None  # send nothing from this time [s] ...
    silence: float = 0.2  # ... for this long [s]


class KrcEmulator(_ThreadedPeer):
    """A KRC speaking FRI 1.0 to a remote (see the module docstring). `run()` blocks for the
    duration; `start()` runs it in a thread (`join()` returns the statistics)."""

    thread_name = "krc-emulator"

    def __init__(self, config: KrcEmulatorConfig | None = None):
        self.config = c = config or KrcEmulatorConfig()
        if not c.cycle > 0 or not c.tau > 0 or c.window < 1:
            raise ValueError("cycle, tau must be > 0 and window >= 1")
        self._sock = bind_udp(c.host, c.port, tx_timestamps=True)
        self._remote = (c.remote_host, int(c.remote_port))
        self.q = np.array(c.q0, dtype=float).reshape(fri.NUM_JOINTS)
        self.q_cmd = self.q.copy()  # the command followed (the last valid one in CMD)
        self.last_applied = None  # the last command packet's joints applied in CMD
        self.state = fri.InterfaceState.MON
        self.quality = fri.Quality.UNACCEPTABLE
        self.stop_event = threading.Event()
        self.fall_back_event = threading.Event()  # set: FRI_STOP, from command to monitor mode
        self._thread = None
        self._result = None
        self._fk = None
        self.statistics = None  # the last run's KrcRunStatistics
        if c.cartesian:
            self._fk = LwrKinematics()
            self._fk.forward(self.q)  # compile / load the kernels before the first cycle

    @property
    def address(self):
        return self._sock.getsockname()

    def _measurement(self, seq: int, t: float, stats) -> fri.MeasurementPacket:
        m = fri.MeasurementPacket()
        m.header.send_seq = seq
        m.header.refl_seq = stats["last_refl"]
        m.intf = fri.InterfaceStatus(
            timestamp=t, state=int(self.state), quality=int(self.quality),
            desired_msr_sample_time=self.config.cycle, desired_cmd_sample_time=self.config.cycle,
            safety_limits=0.0,
            stats=fri.InterfaceStatistics(stats["answer_rate"], stats["latency"], stats["jitter"],
                                          1.0 - stats["answer_rate"], stats["missed"]),
        )
        m.robot = fri.RobotState(power=0x7F, control=fri.ControlStrategy.POSITION,
                                 temperature=np.full(fri.NUM_JOINTS, 30.0))
        d = m.data
        d.msr_jnt_pos = self.q.copy()
        d.cmd_jnt_pos = self.q_cmd.copy()
        d.msr_jnt_trq = 100.0 * (self.q_cmd - self.q)  # a stiffness's torque, for a signal
        if self._fk is not None:
            d.msr_cart_pos = self._fk.forward(self.q)[:3, :].reshape(-1)
        d.mass_matrix = np.eye(fri.NUM_JOINTS)
        return m

    def _pack_measurement(self, buf: _MeasurementBuffer, seq: int, t: float, stats,
                          q_cart) -> bytearray:
        """This cycle's measurement (`_measurement`'s bytes) written into buf: the Cartesian
        frame only when the joints moved since q_cart (the joints of the frame in buf)."""
        buf.msr_jnt_pos[:] = self.q
        buf.cmd_jnt_pos[:] = self.q_cmd
        buf.msr_jnt_trq[:] = 100.0 * (self.q_cmd - self.q)
        if self._fk is not None and (q_cart is None or not np.array_equal(q_cart, self.q)):
            buf.msr_cart_pos[:] = self._fk.forward(self.q)[:3, :].reshape(-1)
        c = self.config
        return buf.write(seq, stats["last_refl"], (
            t, int(self.state), int(self.quality), c.cycle, c.cycle, 0.0, stats["answer_rate"],
            stats["latency"], stats["jitter"], 1.0 - stats["answer_rate"],
            int(stats["missed"]) & 0xFFFFFFFF))

    def run(self) -> dict:
        """Run for the configured duration. Returns the statistics."""
        c = self.config
        notes = (request_realtime(c.rt_priority, min(os.sched_getaffinity(0)))
                 if c.rt_priority > 0 else [])
        cycle = c.cycle
        v_max = QD_MAX
        alpha = 1.0 - np.exp(-cycle / c.tau)
        sent_at: dict[int, float] = {}  # send time of the recent sequence numbers
        sent_order = collections.deque()  # those sequence numbers, oldest first
        answered_in_time: dict[int, bool] = {}
        window = collections.deque(maxlen=c.window)
        window_ok = 0  # the answers in time in `window`
        unrated = collections.deque()  # (seq, send time) of the packets not rated yet
        latencies = collections.deque(maxlen=c.window)
        lat_sum = lat_sq = 0.0  # running sums of `latencies` and of their squares
        buf = _MeasurementBuffer(self._measurement(0, 0.0, {"last_refl": 0, "answer_rate": 0.0,
                                                            "latency": 0.0, "jitter": 0.0,
                                                            "missed": 0}))
        q_cart = None  # the joints of the Cartesian frame in buf
        # the whole run's figures, bounded; its misses: the send times of the cycles not
        # answered within the cycle (the first ones)
        self.statistics = rs = KrcRunStatistics()
        st = {"last_refl": 0, "answer_rate": 0.0, "latency": 0.0, "jitter": 0.0, "missed": 0}
        counts = collections.Counter()
        perfect_cycles = 0
        consecutive_misses = 0
        seq = 0
        t0 = time.perf_counter()
        t_prev_send = None
        k = 0
        while not self.stop_event.is_set():
            t_target = t0 + k * cycle
            if k * cycle >= c.duration:
                break
            late = time.perf_counter() - t_target
            if late > cycle:  # a hard real-time clock does not burst: skip the lost slots
                skip = int(late // cycle)
                t0 += skip * cycle
                t_target += skip * cycle
                counts["overruns"] += 1
                rs.overrun(now(), late)
            pending: list = []

            def on_answer(data, t_arrival):
                nonlocal lat_sum, lat_sq
                try:
                    p = parse_answer(data)  # (send_seq, refl_seq, cmd_flags, jnt_pos)
                except ValueError:
                    counts["dropped"] += 1
                    return
                counts["answers"] += 1
                refl = p[1]
                if refl not in sent_at:
                    counts["refl_mismatch"] += 1
                    return
                if refl not in answered_in_time:
                    lat = t_arrival - sent_at[refl]
                    # a non-finite command is a bad answer (and never applied)
                    answered_in_time[refl] = lat <= cycle and bool(np.all(np.isfinite(p[3])))
                    rs.answer(lat, answered_in_time[refl])
                    if not answered_in_time[refl]:
                        rs.miss(sent_at[refl])
                    if len(latencies) == latencies.maxlen:
                        lat_sum -= latencies[0]
                        lat_sq -= latencies[0] * latencies[0]
                    latencies.append(lat)
                    lat_sum += lat
                    lat_sq += lat * lat
                st["last_refl"] = p[0]
                pending.append(p)

            _wait_until(t_target, self._sock, on_answer)
            for data, _addr, t_arrival in receive_all(self._sock):
                on_answer(data, t_arrival)
            newest = pending[-1] if pending else None
            if newest is not None:
                q = newest[3]
                if not np.all(np.isfinite(q)):
                    counts["nonfinite_commands"] += 1
                elif self.state == fri.InterfaceState.CMD:
                    if not newest[2] & fri.CmdFlag.JNTPOS:
                        counts["no_jntpos_flag"] += 1
                    else:
                        self.q_cmd = q.copy()
                        self.last_applied = q.copy()
                        counts["commands_applied"] += 1
            # rate the previous packet (answered before this cycle?)
            # rate the packets sent: answered within one cycle of their sending (on the kernel's
            # arrival time), or not answered a cycle after it
            t_check = now()
            while unrated and (unrated[0][0] in answered_in_time
                               or unrated[0][1] + cycle <= t_check):
                s_j, _ = unrated.popleft()
                ok = answered_in_time.get(s_j, False)
                if len(window) == window.maxlen:
                    window_ok -= window[0]
                window.append(ok)
                window_ok += ok
                if not ok:
                    st["missed"] += 1
                    consecutive_misses += 1
                else:
                    consecutive_misses = 0
            while sent_order and (seq - sent_order[0]) % fri.SEQ_MODULO > 4 * c.window:
                old = sent_order.popleft()
                if old not in answered_in_time:
                    rs.miss(sent_at[old])  # never answered
                sent_at.pop(old, None)
                answered_in_time.pop(old, None)
            n = len(window)
            st["answer_rate"] = (window_ok / n) if n else 0.0
            n_lat = len(latencies)
            st["latency"] = lat_sum / n_lat if n_lat else 0.0
            st["jitter"] = (math.sqrt(max(lat_sq / n_lat - st["latency"] ** 2, 0.0))
                            if n_lat > 1 else 0.0)
            if n < min(c.window, 10):
                self.quality = fri.Quality.UNACCEPTABLE
            else:
                self.quality = fri.quality_from(st["answer_rate"], st["latency"], cycle)
            # the interface state machine
            perfect_cycles = perfect_cycles + 1 if self.quality >= c.command_quality else 0
            t_now = k * cycle
            if self.state == fri.InterfaceState.MON:
                if c.auto_command and perfect_cycles * cycle >= c.command_after:
                    self.state = fri.InterfaceState.CMD
                    self.q_cmd = self.q.copy()
                    rs.transition(t_now, "CMD")
            elif self.state == fri.InterfaceState.CMD:
                if self.quality < c.fallback_quality or consecutive_misses >= c.fallback_misses:
                    self.state = fri.InterfaceState.MON
                    self.q_cmd = self.q.copy()
                    rs.transition(t_now, "MON")
            if self.fall_back_event.is_set() and self.state == fri.InterfaceState.CMD:
                self.state = fri.InterfaceState.MON
                c.auto_command = False  # and stays there (FRI_STOP)
                self.q_cmd = self.q.copy()
                rs.transition(t_now, "MON")
            # the joints: first order toward the command, velocity limited; hold in MON
            if self.state == fri.InterfaceState.CMD:
                step = np.clip(alpha * (self.q_cmd - self.q), -v_max * cycle, v_max * cycle)
                self.q = self.q + step
            counts[f"cycles_{self.state.name}"] += 1
            # send this cycle's measurement
            if c.silence_at is not None and c.silence_at <= t_now < c.silence_at + c.silence:
                counts["silent_cycles"] += 1
                k += 1
                continue
            m = self._pack_measurement(buf, seq, t_now, st, q_cart)
            q_cart = self.q
            t_send = now()
            try:
                self._sock.sendto(m, self._remote)
                counts["sent"] += 1
            except OSError:
                counts["send_errors"] += 1
            # the kernel's time of the send: the latencies are from the packet leaving to the
            # answer arriving, both kernel stamps, whatever this process's own scheduling
            t_kernel = sent_time(self._sock)
            if t_kernel is not None and t_kernel >= t_send:
                t_send = t_kernel
                counts["kernel_send_stamps"] += 1
            if seq in sent_at:  # the counter wrapped onto a number still kept
                sent_order.remove(seq)
            sent_at[seq] = t_send
            sent_order.append(seq)
            unrated.append((seq, t_send))
            if t_prev_send is not None:
                rs.periods.add(t_send - t_prev_send)
            t_prev_send = t_send
            seq = fri.next_seq(seq)
            k += 1
        self._sock.close()
        for s_j, t_j in sent_at.items():  # the last ones: never answered (as the rate counts them)
            if s_j not in answered_in_time:
                rs.miss(t_j)
        sent = counts["sent"]
        return {
            "cycle_ms": cycle * 1e3,
            "duration_s": k * cycle,
            "sent": sent,
            "answers": counts["answers"],
            "missed": st["missed"],
            **rs.figures(sent),
            "overruns": counts["overruns"],
            # the first MISSES_KEPT of them: (time.time() of the late wake-up [s], lateness [ms])
            "overrun_events": [(t, round(1e3 * late, 3)) for t, late in rs.overruns],
            "cycles_mon": counts["cycles_MON"],
            "cycles_cmd": counts["cycles_CMD"],
            "transitions": rs.transitions,  # the first MISSES_KEPT ones
            "transitions_total": rs.n_transitions,
            "commands_applied": counts["commands_applied"],
            "nonfinite_commands": counts["nonfinite_commands"],
            "refl_mismatch": counts["refl_mismatch"],
            "dropped": counts["dropped"],
            "final_state": self.state.name,
            "final_quality": self.quality.name,
            "q_final": self.q.tolist(),
            "q_command_final": self.q_cmd.tolist(),
            "last_applied": None if self.last_applied is None else self.last_applied.tolist(),
            "silent_cycles": counts["silent_cycles"],
            "kernel_send_stamps": counts["kernel_send_stamps"],  # sends timed by the kernel
            # the send times (time.time() clock) of the first MISSES_KEPT cycles not answered
            # within the cycle (late, unanswered or non-finite)
            "misses": sorted(round(t, 6) for t in rs.misses),
            "notes": notes,
        }


# --- haptic device ---------------------------------------------------------------------------------


@dataclass
class HapticEmulatorConfig:
    rate: float = 1000.0  # device packets per second [Hz]
    host: str = "127.0.0.1"
    port: int = 0
    remote_host: str = "127.0.0.1"  # the controller (the I/O process's HAPTIC/1 endpoint)
    remote_port: int = haptic.DEFAULT_CONTROLLER_PORT
    duration: float = 5.0  # [s]
    radius: float = 0.02  # scripted circle in the x-y plane of M [m]
    period: float = 4.0  # [s]
    center: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    buttons: int = BUTTON_DEADMAN
    master_file: str | None = None  # a master CSV t,x,y,z,psi,buttons replaces the circle
    rt_priority: int = 0  # SCHED_FIFO priority (0: do not ask), as a device bridge's 1 kHz loop


class HapticEmulator(_ThreadedPeer):
    """A haptic device speaking HAPTIC/1 (see the module docstring)."""

    thread_name = "haptic-emulator"

    def __init__(self, config: HapticEmulatorConfig | None = None, samples=None):
        """samples: (t (N,), position (N, 3) in M, buttons (N,)) to play instead of the circle or
        the CSV (e.g. `path_samples(scenario)`)."""
        self.config = c = config or HapticEmulatorConfig()
        if not c.rate > 0 or not c.period > 0:
            raise ValueError("rate and period must be > 0")
        self._sock = bind_udp(c.host, c.port)
        self._remote = (c.remote_host, int(c.remote_port))
        self._csv = None
        if samples is not None:
            t, p, b = samples
            self._csv = (np.asarray(t, float).reshape(-1), np.asarray(p, float).reshape(-1, 3),
                         np.asarray(b, float).reshape(-1))
        elif c.master_file:
            t, p, _psi, b = read_master_csv(c.master_file)
            self._csv = (np.asarray(t, float), np.asarray(p, float), np.asarray(b, float))
        self.last_force = np.zeros(3)
        self.latency = None  # the last run's RunningMoments of the force answers' latencies
        self.stop_event = threading.Event()
        self._thread = None
        self._result = None

    @property
    def address(self):
        return self._sock.getsockname()

    def sample(self, t: float) -> tuple[np.ndarray, int]:
        """The handle position in M [m] and the buttons at time t [s]."""
        c = self.config
        if self._csv is not None:
            ts, ps, bs = self._csv
            p = np.array([np.interp(t, ts, ps[:, i]) for i in range(3)])
            i = int(np.clip(np.searchsorted(ts, t, side="right") - 1, 0, ts.size - 1))
            return p, int(round(bs[i]))
        a = 2.0 * np.pi * t / c.period
        return np.asarray(c.center, float) + c.radius * np.array([np.cos(a), np.sin(a), 0.0]), c.buttons

    def run(self) -> dict:
        c = self.config
        notes = (request_realtime(c.rt_priority, min(os.sched_getaffinity(0)))
                 if c.rt_priority > 0 else [])
        period = 1.0 / c.rate
        sent_at: dict[int, float] = {}
        self.latency = lat = RunningMoments()  # the force answers' latencies, bounded
        counts = collections.Counter()
        f_max = 0.0
        t0 = time.perf_counter()
        k = 0
        while not self.stop_event.is_set() and k * period < c.duration:
            def on_force(data, t_arrival):
                nonlocal f_max
                try:
                    p = haptic.ControllerPacket.unpack(data)
                except ValueError:
                    counts["dropped"] += 1
                    return
                counts["received"] += 1
                if not np.all(np.isfinite(p.force)):
                    counts["nonfinite_forces"] += 1
                    return
                if p.flags & haptic.FLAG_FAULT:
                    counts["fault_flags"] += 1
                if p.seq in sent_at:
                    lat.add(t_arrival - sent_at.pop(p.seq))
                self.last_force = p.force
                f_max = max(f_max, float(np.linalg.norm(p.force)))

            late = time.perf_counter() - (t0 + k * period)
            if late > period:  # a device's clock does not burst either: skip the lost samples
                k += int(late // period)
                counts["overruns"] += 1
                if k * period >= c.duration:
                    break
            _wait_until(t0 + k * period, self._sock, on_force)
            t = k * period
            pos, buttons = self.sample(t)
            packet = haptic.DevicePacket(k, t, pos, buttons).pack()
            t_send = now()
            try:
                self._sock.sendto(packet, self._remote)
                counts["sent"] += 1
            except OSError:
                counts["send_errors"] += 1
            sent_at[k] = t_send
            if len(sent_at) > 2000:
                for s in sorted(sent_at)[:1000]:
                    del sent_at[s]
            k += 1
        self._sock.close()
        return {
            "rate_hz": c.rate,
            "duration_s": k * period,
            "sent": counts["sent"],
            "received": counts["received"],
            "answer_rate": counts["received"] / counts["sent"] if counts["sent"] else 0.0,
            "latency_mean_ms": lat.mean * 1e3 if lat.n else None,
            "latency_max_ms": lat.max * 1e3 if lat.n else None,
            "dropped": counts["dropped"],
            "overruns": counts["overruns"],  # late wake-ups: the lost samples skipped, not sent
            "nonfinite_forces": counts["nonfinite_forces"],
            "fault_flags": counts["fault_flags"],
            "force_max_n": f_max,
            "force_last": self.last_force.tolist(),
            "notes": notes,
        }
