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
with the reason; 4 if the I/O process died.
"""

from __future__ import annotations

import dataclasses
import gc
import resource
import time

import numpy as np

from vf_drake import faults
from vf_drake.hardware import fri
from vf_drake.hardware import io_process as iop

EXIT_FAULT = 3  # the run ended in a latched fault
EXIT_IO_PROCESS = 4  # the I/O process died
LOG_RING = 5000  # samples kept in memory (5 s at 1 kHz) without --log: the fault report's


def _positive(name):
    def parse(text):
        try:
            v = float(text)
        except ValueError:
            raise ValueError(f"{name} must be a number, got {text!r}") from None
        if not np.isfinite(v) or v <= 0:
            raise ValueError(f"{name} must be finite and > 0, got {text}")
        return v
    return parse


def add_hardware_arguments(p) -> None:
    d = iop.IoConfig()
    p.add_argument("--scenario", default="default", metavar="NAME|FILE",
                   help="scenario name (models/scenarios) or YAML file (default: default)")
    p.add_argument("--duration", type=float, default=60.0, metavar="S",
                   help="run time [s] (default 60)")
    p.add_argument("--fri-host", default=d.fri_host,
                   help="the PC's address on the KRC's network (default all interfaces)")
    p.add_argument("--fri-port", type=int, default=d.fri_port,
                   help=f"the FRI remote port (default {d.fri_port})")
    p.add_argument("--krc-address", default=None, metavar="HOST[:PORT]",
                   help="answer only this KRC (default: the first sender of a valid measurement)")
    p.add_argument("--fri-cycle", type=float, default=d.fri_cycle, metavar="S",
                   help="the KRC's FRI cycle [s] (default 0.004; 0.001 to 0.1); a measurement "
                        "claiming another is a fault")
    p.add_argument("--command-timeout-ms", type=float, default=1e3 * d.command_timeout,
                   metavar="MS", help="hold without a fresh command from the diagram for this "
                                      "long (default 20; a fault after 250 ms)")
    p.add_argument("--fault-timeout-ms", type=float, default=1e3 * d.fault_timeout, metavar="MS",
                   help="no fresh command or KRC measurement for this long is a fault "
                        "(default 250)")
    p.add_argument("--max-deviation", type=str, default=str(d.max_deviation), metavar="RAD",
                   help="no command further than this from the measured joints (default 0.2)")
    p.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                   help="wait this long for the KRC's and the device's first packets (default 10)")
    p.add_argument("--start-timeout", type=float, default=30.0, metavar="S",
                   help="wait this long for the KRC's command mode before starting (default 30)")
    p.add_argument("--haptic-host", default=d.haptic_host,
                   help="the HAPTIC/1 address (default loopback)")
    p.add_argument("--haptic-port", type=int, default=d.haptic_port,
                   help=f"the HAPTIC/1 port (default {d.haptic_port})")
    p.add_argument("--haptic-address", default=None, metavar="HOST[:PORT]",
                   help="accept only this device bridge (default: the first valid sender)")
    p.add_argument("--device-timeout-ms", type=float, default=1e3 * d.device_timeout, metavar="MS",
                   help="no valid device packet for this long is a fault (default 50)")
    p.add_argument("--device-workspace", type=float, default=d.device_workspace, metavar="M",
                   help="device positions beyond this on any axis of M are a fault (default 0.1)")
    p.add_argument("--force-limit", type=float, default=None, metavar="N",
                   help="norm limit of the force sent to the device (default: safety.max_force)")
    p.add_argument("--rt-priority", type=int, default=d.rt_priority,
                   help="SCHED_FIFO priority of the I/O process (default 80; 0: do not ask)")
    p.add_argument("--io-cpu", type=int, default=d.cpu,
                   help="CPU of the I/O process (default -1: the last one allowed)")
    p.add_argument("--psi", type=float, default=None, metavar="RAD",
                   help="instrument roll psi (the Falcon has none; default: the measured roll at "
                        "the start, so that the instrument does not turn)")
    p.add_argument("--no-vf", action="store_true", help="no force feedback (eq 9 still logged)")
    p.add_argument("--log", default=None, metavar="FILE.npz",
                   help="write the run's signals (streamed to disk in chunks during the run)")
    p.add_argument("--json", action="store_true", help="print the results as one JSON line (last)")


def io_config(args, force_limit: float) -> iop.IoConfig:
    """The I/O process's configuration from the options (ValueError naming a bad one)."""
    max_deviation = _positive("--max-deviation")(args.max_deviation)
    for name in ("fri_cycle", "command_timeout_ms", "device_timeout_ms", "fault_timeout_ms"):
        _positive("--" + name.replace("_", "-"))(getattr(args, name))
    return iop.IoConfig(
        fri_host=args.fri_host, fri_port=args.fri_port, krc_address=args.krc_address,
        haptic_host=args.haptic_host, haptic_port=args.haptic_port,
        haptic_address=args.haptic_address, fri_cycle=float(args.fri_cycle),
        command_timeout=float(args.command_timeout_ms) * 1e-3, max_deviation=max_deviation,
        device_timeout=float(args.device_timeout_ms) * 1e-3,
        fault_timeout=float(args.fault_timeout_ms) * 1e-3,
        force_limit=force_limit, device_workspace=float(args.device_workspace),
        rt_priority=int(args.rt_priority), cpu=None if args.io_cpu is None or args.io_cpu < -1
        else int(args.io_cpu),
    ).validate()


def measured_roll(scenario, q) -> float:
    """The instrument roll psi [rad] (eq 1's convention, scenario's trocar) at joints q."""
    from vf_drake.kinematics import LwrKinematics
    from vf_drake.trocar import TrocarConstraint

    kin = LwrKinematics(tool_length=scenario.robot.tool_length)
    trocar = TrocarConstraint(np.asarray(scenario.trocar.p_BC, dtype=float),
                              reference_axis=tuple(scenario.trocar.reference_axis),
                              min_depth=scenario.trocar.min_depth)
    return float(trocar.roll(kin.forward(np.asarray(q, dtype=float))[:3, :3]))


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


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_hardware(args) -> dict:
    """Build and run the hardware teleoperation for `args.duration` seconds; returns the results
    (with `exit_code` and `exit_reason` when the run ended in a fault)."""
    from pydrake.systems.analysis import Simulator

    from vf_drake.diagram import build_teleop_diagram, log_chunk_signals, make_simulator
    from vf_drake.hardware.station import HapticMaster
    from vf_drake.metrics import StreamedLog
    from vf_drake.scenario import load_scenario
    from vf_drake.systems.teleop_mapping import condition_master

    if not args.duration > 0:
        raise ValueError("--duration must be > 0")
    if args.log is not None and not str(args.log).endswith(".npz"):
        raise ValueError(f"a log file must end in .npz, got {args.log}")
    scenario = load_scenario(args.scenario)
    force_limit = args.force_limit if args.force_limit is not None else scenario.safety.max_force
    config = io_config(args, force_limit)
    st = scenario.station
    config = dataclasses.replace(
        config, v_max=(st.velocity_limit_scale * np.asarray(config.v_max)).tolist(),
        a_max=list(st.acceleration_limits))
    io = iop.IoProcess(config)
    writer = StreamedLog(args.log) if args.log else None
    result: dict = {}
    try:
        io.start()
        for note in io.notes:
            print(f"I/O process: {note}", flush=True)
        fri_addr, hap_addr = io.addresses["fri"], io.addresses["haptic"]
        print(f"FRI remote at {fri_addr[0]}:{fri_addr[1]} (cycle {config.fri_cycle * 1e3:g} ms): "
              "waiting for the KRC", flush=True)
        s = _wait(io, lambda s: s[iop.ST_N_MSR] > 0, args.connect_timeout)
        if s is None:
            raise ValueError(f"no valid FRI measurement on {fri_addr[0]}:{fri_addr[1]} within "
                             f"{args.connect_timeout:g} s (is the KRC's FRI program running with "
                             f"a {config.fri_cycle:g} s cycle?)")
        q_start = s[iop.ST_Q_MSR].copy()
        scenario = dataclasses.replace(
            scenario, robot=dataclasses.replace(scenario.robot, initial_q=q_start.tolist()))
        print(f"HAPTIC/1 at {hap_addr[0]}:{hap_addr[1]}: waiting for the device", flush=True)
        if _wait(io, lambda s: s[iop.ST_N_DEV] > 0, args.connect_timeout, q_start) is None:
            raise ValueError(f"no valid HAPTIC/1 packet on {hap_addr[0]}:{hap_addr[1]} within "
                             f"{args.connect_timeout:g} s (is the device bridge running?)")
        psi = args.psi if args.psi is not None else measured_roll(scenario, q_start)
        device = HapticMaster(io, period=1.0 / scenario.rates.haptic_hz, psi=psi)
        master = condition_master(scenario, device)
        td = None

        def on_chunk(t, data):
            writer.append(log_chunk_signals(td, t, data))

        td = build_teleop_diagram(scenario, master=master, hardware=True,
                                  station_options=dict(io=io),
                                  vf_enabled=False if args.no_vf else None,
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
                  args.start_timeout, q_start)
        if s is None:
            s = io.state()
            quality = fri.Quality(int(s[iop.ST_STATUS][faults.FRI_QUALITY])).name
            raise ValueError(f"the KRC did not enter command mode within "
                             f"{args.start_timeout:g} s (quality {quality})")
        print(f"KRC at q = {np.round(q_start, 4).tolist()} (psi {psi:.4f}), device at "
              f"{np.round(s[iop.ST_P_DEV], 4).tolist()}; running {args.duration:g} s", flush=True)
        # the diagram runs: from now on a stale command is a fault
        io.arm(s[iop.ST_Q_MSR])
        station = td["station"]
        client = station.GetSubsystemByName("fri")
        client_context = client.GetMyContextFromRoot(context)
        wall0 = time.perf_counter()
        memory = {}
        ended = None
        while context.get_time() < args.duration - 1e-9:
            simulator.AdvanceTo(min(context.get_time() + 0.1, args.duration))
            if not io.alive():
                ended = (EXIT_IO_PROCESS, "the I/O process died")
                break
            code = int(client.status(client_context)["fault_code"])
            if code != faults.FaultCode.NONE:
                ended = (EXIT_FAULT, faults.fault_reason(code))
                break
            minute = int(context.get_time() // 60)  # peak memory at each minute of the run
            if minute > 0 and minute not in memory:
                memory[minute] = _peak_rss_mb()
        wall = time.perf_counter() - wall0
        status = client.status(client_context)
        haptic_status = device.status(device.GetMyContextFromRoot(context))
        sink = td.diagram.GetSubsystemByName("log")
        if writer is not None:
            sink.flush()
    finally:
        gc.unfreeze()
        io_stats = io.stop()
        io.close()
    io_stats = io_stats or {}
    result = {
        "duration_s": float(context.get_time()),
        "realtime_factor": float(context.get_time() / wall) if wall > 0 else float("inf"),
        "fault": io_stats.get("fault", "IO_PROCESS"),
        "fault_reason": io_stats.get("fault_reason", "the I/O process did not report"),
        "fault_detail": io_stats.get("fault_detail", ""),
        "faults": io_stats.get("faults", {}),
        "fault_events": io_stats.get("fault_events", []),
        "dropped": io_stats.get("dropped", {}),
        "answer_rate": io_stats.get("answer_rate"),
        "answer_latency_ms": io_stats.get("latency_ms"),
        "command_mode_s": io_stats.get("command_mode_s"),
        "answered": io_stats.get("answered"),
        "measurements": io_stats.get("measurements"),
        "rejected_commands": io_stats.get("rejected_commands"),
        "status": status,
        "haptic": haptic_status,
        "io_notes": io_stats.get("notes", io.notes),
        "peak_rss_mb": {"at_minute": memory, "end": _peak_rss_mb()},
        "log_samples": int(sink.samples),
    }
    if ended is not None or result["fault"] != "NONE":
        code, reason = ended or (EXIT_FAULT, result["fault_reason"])
        result["exit_code"] = code
        result["exit_reason"] = (f"{reason} ({result['fault_detail']})" if result["fault_detail"]
                                 else reason)
    if writer is not None:
        writer.close({k: np.asarray(v) for k, v in td.constants.items()})
        print(f"log: {args.log} ({writer.rows} samples)")
    if not getattr(args, "json", False):
        for k, v in result.items():
            print(f"  {k}: {v}")
    return result
