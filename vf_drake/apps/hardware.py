"""`vf-drake hardware`: the teleoperation diagram on a real LWR 4+ (FRI 1.0) and a haptic master
(HAPTIC/1), at realtime rate 1.0, with the FRI remote and the HAPTIC/1 endpoint in the real-time
I/O process (vf_drake.hardware.io_process).

    vf-drake emulate-krc --cycle 0.004 --duration 20 &   # or the KRC running its FRI KRL program
    vf-drake emulate-haptic --duration 20 &              # or the bridge program beside the Falcon
    vf-drake hardware --duration 15 --fri-host 127.0.0.1 --krc-address 127.0.0.1

The I/O process is started first and answers the KRC from then on (monitor mode: mirrored); the
first valid measurement's joints become the scenario's `robot.initial_q`, the diagram's initial
configuration (and its roll the master's psi), and the device's position the master's initial
position. The diagram is `build_teleop_diagram(scenario, master=condition_master(scenario,
HapticMaster(io)), hardware=True)`: the same blocks and the same master chain (teleop mapping:
scale, rate limit, tremor filter) as `vf-drake simulate`, the FRI station in place of the simulated
one. It runs once the KRC is in command mode. The run stops at the first latched fault (the I/O
process holds the robot until then and the teleoperation is disengaged) and the command exits 3
with the reason; 4 if the I/O process died. Ctrl-C (SIGINT) ends the run early, reported as at the
end of the duration (`interrupted` in the results).
"""

from __future__ import annotations

import dataclasses
import gc
import resource
import signal
import threading
import time

import numpy as np
from pydrake.systems.analysis import Simulator

from vf_drake import faults
from vf_drake.diagram import build_teleop_diagram, log_chunk_signals, make_simulator
from vf_drake.hardware import fri
from vf_drake.hardware import io_process as iop
from vf_drake.masters import condition_master
from vf_drake.metrics import StreamedLog
from vf_drake.scenario import Scenario, load_scenario
from vf_drake.station.hardware import HapticMaster
from vf_drake.systems.supervisor import FAULT, REASONS, state_name
from vf_drake.task import make_kinematics, make_trocar

EXIT_FAULT = 3  # the run ended in a latched fault
EXIT_IO_PROCESS = 4  # the I/O process died
LOG_RING = 5000  # samples kept in memory (5 s at 1 kHz) without a log file: the fault report's
_IO = iop.IoConfig()
PACING_CHUNK = 0.1  # [s] of diagram time per AdvanceTo; the real-time pacing is reset after each


def measured_roll(scenario: Scenario, q) -> float:
    """The instrument roll psi [rad] (eq 1's convention, scenario's trocar) at joints q."""
    X_BT = make_kinematics(scenario).forward(np.asarray(q, dtype=float))
    return float(make_trocar(scenario).roll(X_BT[:3, :3]))


def _wait(io: iop.IoProcess, ready, timeout: float, q_hold=None) -> np.ndarray | None:
    """Wait until ready(state) (polling the I/O process; writing q_hold as the command meanwhile)."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        s = io.state()
        if q_hold is not None:
            io.command(q_hold)
        if s is not None and ready(s):
            return s
        if not io.alive():
            raise ValueError("the I/O process stopped while waiting for its peers")
        time.sleep(0.002)
    return None


class _Interrupt:
    """While it lives (until restore()), SIGINT sets `requested` instead of raising
    KeyboardInterrupt in the middle of a diagram step (only in the main thread)."""

    def __init__(self):
        self.requested = False
        self._previous = None
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._on_signal)

    def _on_signal(self, *_):
        self.requested = True

    def restore(self) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _io_memory(pid: int | None) -> list[float] | None:
    """[resident, peak resident] [MB] of the I/O process (None: unknown)."""
    m = iop.memory_mb(pid) if pid is not None else {}
    return [round(m["rss_mb"], 1), round(m["peak_rss_mb"], 1)] if "rss_mb" in m else None


LATE_ANSWERS_REPORTED = 100  # of the I/O process's first late answers, in the --json line

# the IoConfig fields set by vf-drake hardware's options: (flag, the flag's unit per the field's)
_FLAGS = {"fri_cycle": ("--fri-cycle", 1.0), "command_timeout": ("--command-timeout-ms", 1e3),
          "fault_timeout": ("--fault-timeout-ms", 1e3),
          "device_timeout": ("--device-timeout-ms", 1e3),
          "max_deviation": ("--max-deviation", 1.0), "force_limit": ("--force-limit", 1.0),
          "device_workspace": ("--device-workspace", 1.0),
          "cpu_wakeup_latency_us": ("--cpu-wakeup-latency-us", 1.0)}


def run_hardware(*, scenario: str = "default", duration: float = 60.0,
                 fri_host: str = _IO.fri_host, fri_port: int = _IO.fri_port,
                 krc_address: str | None = None, fri_cycle: float = _IO.fri_cycle,
                 command_timeout_ms: float = 1e3 * _IO.command_timeout,
                 fault_timeout_ms: float = 1e3 * _IO.fault_timeout,
                 max_deviation: float = _IO.max_deviation, connect_timeout: float = 10.0,
                 start_timeout: float = 30.0, haptic_host: str = _IO.haptic_host,
                 haptic_port: int = _IO.haptic_port, haptic_address: str | None = None,
                 device_workspace: float = _IO.device_workspace,
                 device_timeout_ms: float = 1e3 * _IO.device_timeout,
                 force_limit: float | None = None, rt_priority: int = _IO.rt_priority,
                 io_cpu: int | None = _IO.cpu,
                 cpu_wakeup_latency_us: float | None = _IO.cpu_wakeup_latency_us,
                 psi: float | None = None, vf: bool = True,
                 log: str | None = None, json: bool = False) -> dict:
    """Build and run the hardware teleoperation for `duration` seconds; returns the results
    (with `exit_code` and `exit_reason` when the run ended in a fault).

    fri_host, fri_port: the FRI remote's socket; krc_address: 'HOST[:PORT]' of the only KRC
    answered (default the first valid sender); fri_cycle [s]: the KRC's cycle; command_timeout_ms:
    hold without a fresh command; fault_timeout_ms: a fault without a fresh command or KRC
    measurement; max_deviation [rad]: the largest |command - measured| on the wire;
    connect_timeout, start_timeout [s]: the waits for the first packets and for command mode;
    haptic_host, haptic_port, haptic_address: HAPTIC/1; device_workspace [m], device_timeout_ms:
    the device checks; force_limit [N]: default safety.max_force; rt_priority, io_cpu: the I/O
    process's SCHED_FIFO priority and CPU; cpu_wakeup_latency_us: the CPUs' wake-up latency the
    I/O process holds through PM QoS while it runs (None or negative: do not ask); psi [rad]: the instrument roll (default the measured
    one); vf False: no force feedback; log: a .npz of the run, streamed to disk."""
    if not duration > 0:
        raise ValueError("--duration must be > 0")
    if log is not None and not str(log).endswith(".npz"):
        raise ValueError(f"a log file must end in .npz, got {log}")
    for name, value in (("--connect-timeout", connect_timeout),
                        ("--start-timeout", start_timeout)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be finite and > 0, got {value}")
    scenario = load_scenario(scenario)
    st = scenario.station
    config = iop.IoConfig(
        fri_host=fri_host, fri_port=fri_port, krc_address=krc_address, haptic_host=haptic_host,
        haptic_port=haptic_port, haptic_address=haptic_address, fri_cycle=float(fri_cycle),
        command_timeout=1e-3 * command_timeout_ms, fault_timeout=1e-3 * fault_timeout_ms,
        device_timeout=1e-3 * device_timeout_ms, max_deviation=float(max_deviation),
        force_limit=force_limit if force_limit is not None else scenario.safety.max_force,
        device_workspace=float(device_workspace), rt_priority=int(rt_priority),
        cpu=None if io_cpu is None or io_cpu < -1 else int(io_cpu),
        cpu_wakeup_latency_us=(None if cpu_wakeup_latency_us is None or cpu_wakeup_latency_us < 0
                               else float(cpu_wakeup_latency_us)),
        v_max=(st.velocity_limit_scale * np.asarray(_IO.v_max)).tolist(),
        a_max=list(st.acceleration_limits),
        # the commands stay safety.joint_margin inside the joint limits, as the simulated chain's
        # (the guard's and the station's): room for the arm's tracking overshoot
        limit_margin=float(scenario.safety.joint_margin),
        # a catch-up after a hold or a stall moves through configurations on the trocar
        trocar=[float(x) for x in scenario.trocar.p_BC],
        trocar_axis=[float(x) for x in scenario.trocar.reference_axis],
        tool_length=float(scenario.robot.tool_length)).validate(_FLAGS)
    io = iop.IoProcess(config)
    io_pid = None
    writer = StreamedLog(log) if log else None
    vf_enabled = None if vf else False
    interrupt = None
    try:
        io.start()
        io_pid = io.pid
        for note in io.notes:
            print(f"I/O process: {note}", flush=True)
        fri_addr, hap_addr = io.addresses["fri"], io.addresses["haptic"]
        print(f"FRI remote at {fri_addr[0]}:{fri_addr[1]} (cycle {config.fri_cycle * 1e3:g} ms): "
              "waiting for the KRC", flush=True)
        s = _wait(io, lambda s: s[iop.ST_N_MSR] > 0, connect_timeout)
        if s is None:
            raise ValueError(f"no valid FRI measurement on {fri_addr[0]}:{fri_addr[1]} within "
                             f"{connect_timeout:g} s (is the KRC's FRI program running with "
                             f"a {config.fri_cycle:g} s cycle?)")
        q_start = s[iop.ST_Q_MSR].copy()
        _check_start_joints(config, q_start)
        scenario = dataclasses.replace(
            scenario, robot=dataclasses.replace(scenario.robot, initial_q=q_start.tolist()))
        print(f"HAPTIC/1 at {hap_addr[0]}:{hap_addr[1]}: waiting for the device", flush=True)
        if _wait(io, lambda s: s[iop.ST_N_DEV] > 0, connect_timeout, q_start) is None:
            raise ValueError(f"no valid HAPTIC/1 packet on {hap_addr[0]}:{hap_addr[1]} within "
                             f"{connect_timeout:g} s (is the device bridge running?)")
        psi = psi if psi is not None else measured_roll(scenario, q_start)
        device = HapticMaster(io, period=1.0 / scenario.rates.haptic_hz, psi=psi)
        master = condition_master(scenario, device)
        td = None

        def on_chunk(t, data):
            writer.append(log_chunk_signals(td, t, data))

        td = build_teleop_diagram(scenario, master=master, hardware=True,
                                  station_options=dict(io=io),
                                  vf_enabled=vf_enabled,
                                  log_ring=LOG_RING, log_chunk=on_chunk if writer else None)
        # Every block once on a throwaway context, muted (nothing reaches the robot or the
        # device): the numba kernels are loaded and the first evaluations done before the run,
        # whose first steps would otherwise stall the commands past the fault timeout.
        io.muted = True
        try:
            Simulator(td.diagram).AdvanceTo(0.02)
        finally:
            io.muted = False
        td.diagram.GetSubsystemByName("log").reset()
        simulator = make_simulator(td, 1.0)
        context = simulator.get_context()
        # Everything built so far lives for the run: frozen, a garbage collection walks only
        # what the run allocates (the I/O process answers the KRC whatever this one does).
        gc.collect()
        gc.freeze()
        print("waiting for the KRC's command mode (FRI_START)", flush=True)
        s = _wait(io, lambda s: s[iop.ST_STATUS][faults.FRI_STATE] == faults.FRI_STATE_COMMAND,
                  start_timeout, q_start)
        if s is None:
            s = io.state()
            quality = fri.Quality(int(s[iop.ST_STATUS][faults.FRI_QUALITY])).name
            raise ValueError(f"the KRC did not enter command mode within "
                             f"{start_timeout:g} s (quality {quality})")
        print(f"KRC at q = {np.round(q_start, 4).tolist()} (psi {psi:.4f}), device at "
              f"{np.round(s[iop.ST_P_DEV], 4).tolist()}; running {duration:g} s", flush=True)
        # the diagram runs: from now on a stale command is a fault
        io.arm(s[iop.ST_Q_MSR])
        station = td["station"]
        client = station.GetSubsystemByName("fri")
        client_context = client.GetMyContextFromRoot(context)
        client.refresh(client_context)  # the first tick sees command mode, not the initial OFF
        supervisor = td["supervisor"]
        supervisor_context = supervisor.GetMyContextFromRoot(context)
        # The simulator paces to real time from its reference (sim time, wall time), which a
        # behind-schedule diagram would catch up by running faster than real time: its commands,
        # limited per simulated second, would then outrun the robot's limits per real second (the
        # I/O process lagging, catching up on chords). The reference is reset now (not at
        # Initialize: the waits above are no slack) and after every chunk, so the diagram never
        # runs ahead of real time to make up for a lag (at most within one PACING_CHUNK).
        simulator.ResetStatistics()
        wall0 = time.perf_counter()
        memory, memory_wall = {}, {}  # this process's peak RSS [MB]
        io_memory, io_memory_wall = {}, {}  # the I/O process's (resident, peak) [MB]
        ended = None
        interrupt = _Interrupt()  # Ctrl-C (SIGINT): the run ends after this step, reported
        while context.get_time() < duration - 1e-9 and not interrupt.requested:
            simulator.AdvanceTo(min(context.get_time() + PACING_CHUNK, duration))
            simulator.ResetStatistics()
            if not io.alive():
                ended = (EXIT_IO_PROCESS, "the I/O process died")
                break
            code = int(client.status(client_context)["fault_code"])
            if code != faults.FaultCode.NONE:
                ended = (EXIT_FAULT, faults.fault_reason(code))
                break
            # the supervisor latched a fault the I/O process did not (the KRC silent for longer
            # than --command-timeout-ms, a device timeout, the guard, ...): nobody clears it here,
            # so the teleoperation is over
            sup = supervisor.status_output.Eval(supervisor_context)  # [state, reason, fault, n]
            if int(sup[0]) == FAULT:
                ended = (EXIT_FAULT, f"teleoperation fault: {faults.fault_reason(int(sup[2]))}")
                break
            minute = int(context.get_time() // 60)  # peak memory at each minute of the run
            if minute > 0 and minute not in memory:
                memory[minute] = _peak_rss_mb()
                io_memory[minute] = _io_memory(io_pid)
            wall_minute = int((time.perf_counter() - wall0) // 60)  # and of the wall clock
            if wall_minute > 0 and wall_minute not in memory_wall:
                memory_wall[wall_minute] = _peak_rss_mb()
                io_memory_wall[wall_minute] = _io_memory(io_pid)
        wall = time.perf_counter() - wall0
        interrupt.restore()
        if interrupt.requested:
            print(f"interrupted at {context.get_time():.3f} s", flush=True)
        status = client.status(client_context)
        haptic_status = device.status(device.GetMyContextFromRoot(context))
        sup = supervisor.status_output.Eval(supervisor_context)
        supervisor_status = {"state": state_name(sup[0]), "fault": faults.fault_name(sup[2]),
                             "reason": REASONS.get(int(sup[1]), str(int(sup[1]))),
                             "transitions": int(sup[3])}
        if ended is not None:  # the operator's device gets the fault flag until the I/O stops
            for _ in range(10):
                io.force(np.zeros(3), enabled=False, fault=True)
                time.sleep(0.005)
        sink = td.diagram.GetSubsystemByName("log")
        if writer is not None:
            sink.flush()
    finally:
        if interrupt is not None:
            interrupt.restore()
        gc.unfreeze()
        io_stats = io.stop()
        io.close()
    io_stats = io_stats or {}
    result = {
        "duration_s": float(context.get_time()),
        "interrupted": interrupt.requested,  # ended early by Ctrl-C (SIGINT)
        "realtime_factor": float(context.get_time() / wall) if wall > 0 else float("inf"),
        "fault": io_stats.get("fault", "IO_PROCESS"),
        "fault_reason": io_stats.get("fault_reason", "the I/O process did not report"),
        "fault_detail": io_stats.get("fault_detail", ""),
        "faults": io_stats.get("faults", {}),
        "fault_events": io_stats.get("fault_events", []),
        "dropped": io_stats.get("dropped", {}),
        "answer_rate": io_stats.get("answer_rate"),
        # the intervals between valid KRC measurements and between valid device packets by the
        # kernel's arrival stamps: the longest, those longer than --command-timeout-ms (the FRI
        # state OFF: the teleoperation disengages) and --device-timeout-ms (iop.ArrivalGaps)
        "measurement_gaps": io_stats.get("measurement_gaps"),
        "device_gaps": io_stats.get("device_gaps"),
        "answer_latency_ms": io_stats.get("latency_ms"),
        "answer_latency_histogram": io_stats.get("latency_histogram"),
        # the first answers later than the cycle: (the measurement's arrival, kernel stamp,
        # time.time() clock [s], [ms] from it to the I/O process's read, from the read to the send)
        "late_answers": (io_stats.get("late_answers") or [])[:LATE_ANSWERS_REPORTED],
        "command_mode_s": io_stats.get("command_mode_s"),
        "answered": io_stats.get("answered"),
        "measurements": io_stats.get("measurements"),
        "rejected_commands": io_stats.get("rejected_commands"),
        # the trocar error of the command-mode commands on the wire (float32 joints, the
        # scenario's trocar) and of the diagram's commands (the I/O process projects those
        # farther than its trocar_tolerance onto the trocar)
        "trocar_error_max_mm": io_stats.get("trocar_error_max_mm"),
        "target_trocar_error_max_mm": io_stats.get("target_trocar_error_max_mm"),
        "trocar_projections": io_stats.get("trocar_projections"),
        "trocar_projection_failures": io_stats.get("trocar_projection_failures"),
        "catch_up_cycles": io_stats.get("catch_up_cycles"),
        "catch_up_fallbacks": io_stats.get("catch_up_fallbacks"),
        "status": status,
        "haptic": haptic_status,
        "io_notes": io_stats.get("notes", io.notes),
        # the I/O process and its shared memory (both gone when this returns)
        "io_process": {"pid": io_pid, "shared_memory": io.shared_memory},
        # peak RSS of this process at each minute of diagram time and of wall-clock time (they
        # differ when the diagram runs slower than real time on a loaded machine)
        "peak_rss_mb": {"at_minute": memory, "at_wall_minute": memory_wall, "end": _peak_rss_mb()},
        # the I/O process's [resident, peak resident] [MB] at the same minutes (/proc/PID/status),
        # and at its end its memory, page faults and context switches during its loop
        "io_rss_mb": {"at_minute": io_memory, "at_wall_minute": io_memory_wall,
                      "end": io_stats.get("resources")},
        "log_samples": int(sink.samples),
    }
    result["supervisor"] = supervisor_status  # the teleoperation state at the end
    if result["fault"] == "NONE" and supervisor_status["state"] == "FAULT":
        # a fault of the teleoperation alone (the I/O process held no fault): it ended the run
        name = supervisor_status["fault"]
        result["fault"] = name
        result["fault_reason"] = faults.fault_reason(int(sup[2]))
        result["fault_detail"] = _supervisor_detail(name, io_stats)
        result["faults"] = {**result["faults"], name: result["faults"].get(name, 0) + 1}
    if ended is not None or result["fault"] != "NONE":
        code, reason = ended or (EXIT_FAULT, result["fault_reason"])
        result["exit_code"] = code
        result["exit_reason"] = (f"{reason} ({result['fault_detail']})" if result["fault_detail"]
                                 else reason)
    if writer is not None:
        writer.close({k: np.asarray(v) for k, v in td.constants.items()})
        print(f"log: {log} ({writer.rows} samples)")
    if not json:
        for k, v in result.items():
            print(f"  {k}: {v}")
    return result


def _check_start_joints(config: iop.IoConfig, q) -> None:
    """ValueError if a measured joint is outside the command limits (`limit_margin`,
    safety.joint_margin, inside its limits): the hold at the measured joints in command mode would
    fail the final check (COMMAND_REJECTED at once); the joint is to be moved inward first."""
    lo, hi = config.command_limits()
    for j in np.flatnonzero((q < lo) | (q > hi)):
        limit = config.q_min[j] if q[j] < lo[j] else config.q_max[j]
        raise ValueError(
            f"the KRC's joint {j + 1} is at {np.degrees(q[j]):.3f} deg, within "
            f"{np.degrees(config.limit_margin):g} deg (safety.joint_margin) of its limit "
            f"{np.degrees(limit):g} deg: the commands stay that far inside the limits; move the "
            "joint inward (in monitor mode, from the KRC) and start again")


def _supervisor_detail(name: str, io_stats: dict) -> str:
    """The detail of a fault latched by the teleoperation supervisor alone: for FRI_NOT_COMMAND
    (without the I/O process seeing the KRC leave command mode) and DEVICE_TIMEOUT, the peer's
    silence behind it by the kernel's arrival stamps (the first interval longer than the timeout,
    or the one the run stopped in), or that there was none (the packets arrived, this PC did not
    take them in time)."""
    detail = "latched by the teleoperation supervisor"
    peer, key, flag = {"FRI_NOT_COMMAND": ("KRC measurement", "measurement_gaps",
                                           "--command-timeout-ms"),
                       "DEVICE_TIMEOUT": ("device packet", "device_gaps",
                                          "--device-timeout-ms")}.get(name, (None, None, None))
    gaps = io_stats.get(key) if peer else None
    if not gaps:
        return detail
    if gaps["first"]:
        t, gap_ms = gaps["first"][0]  # the first: the run ends at the latch
        stamp = time.strftime("%H:%M:%S", time.localtime(t)) + f"{t % 1:.3f}"[1:]
        silence = f"for {gap_ms:.1f} ms (the next arrived at {stamp})"
    elif gaps["open_ms"] is not None:
        silence = f"for {gaps['open_ms']:.1f} ms (none since, until the run stopped)"
    else:
        return (f"{detail}: the {peer}s arrived (the longest interval {gaps['max_ms']:.1f} ms, "
                f"within {flag} {gaps['timeout_ms']:g}): this PC took them in late")
    return (f"{detail}: no valid {peer} {silence}, longer than {flag} {gaps['timeout_ms']:g}"
            + (": the station's FRI state OFF" if name == "FRI_NOT_COMMAND" else ""))
