"""`vf-drake hardware`: the teleoperation diagram on a real LWR 4+ (FRI 1.0) and a haptic master
(HAPTIC/1), at realtime rate 1.0.

    vf-drake emulate-krc --duration 20 &       # or the real KRC running its FRI KRL program
    vf-drake emulate-haptic --duration 20 &    # or the bridge program beside the Falcon
    vf-drake hardware --duration 15 --fri-host 127.0.0.1

The FRI remote is bound first and waits for the KRC's first measurement (monitor mode, mirrored):
its joints become the scenario's `robot.initial_q`, the diagram's initial configuration (and its
roll the master's psi). Then the diagram is built, and run once the KRC is in command mode (the IK
integrates its own commands, so it must not run ahead of a robot in monitor mode). The diagram is `build_teleop_diagram(scenario, master=HapticMaster(...), hardware=True)`: the same
blocks as the simulation, the FRI station in place of the simulated one. The FRI remote refuses
commands further than `--max-deviation` from the measured joints (hold); the slave moves only
while the master's deadman (buttons bit 0) is pressed. The measured start must be a configuration
whose instrument passes through the scenario's trocar.
"""

from __future__ import annotations

import dataclasses
import gc
import sys
import time

from vf_drake.hardware import fri, haptic


def add_hardware_arguments(p) -> None:
    p.add_argument("--scenario", default="default", metavar="NAME|FILE",
                   help="scenario name (models/scenarios) or YAML file (default: default)")
    p.add_argument("--duration", type=float, default=60.0, metavar="S",
                   help="run time [s] (default 60)")
    p.add_argument("--fri-host", default="0.0.0.0",
                   help="the PC's address on the KRC's network (default all interfaces)")
    p.add_argument("--fri-port", type=int, default=fri.DEFAULT_REMOTE_PORT,
                   help=f"the FRI remote port (default {fri.DEFAULT_REMOTE_PORT})")
    p.add_argument("--fri-sync", action="store_true",
                   help="answer the KRC in the diagram's update only (default: a background "
                        "thread answers every packet at once with the latest command)")
    p.add_argument("--max-deviation", type=float, default=0.2, metavar="RAD",
                   help="refuse commands further than this from the measured joints (default 0.2)")
    p.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                   help="wait this long for the KRC's and the device's first packets (default 10)")
    p.add_argument("--command-timeout", type=float, default=30.0, metavar="S",
                   help="wait this long for the KRC's command mode before starting (default 30)")
    p.add_argument("--haptic-host", default="127.0.0.1",
                   help="the HAPTIC/1 address (default loopback)")
    p.add_argument("--haptic-port", type=int, default=haptic.DEFAULT_CONTROLLER_PORT,
                   help=f"the HAPTIC/1 port (default {haptic.DEFAULT_CONTROLLER_PORT})")
    p.add_argument("--force-limit", type=float, default=None, metavar="N",
                   help="norm limit of the force sent to the device (default: safety.max_force)")
    p.add_argument("--psi", type=float, default=None, metavar="RAD",
                   help="instrument roll psi (the Falcon has none; default: the measured roll at "
                        "the start, so that the instrument does not turn)")
    p.add_argument("--no-vf", action="store_true", help="no force feedback (eq 9 still logged)")
    p.add_argument("--log", default=None, metavar="FILE.npz", help="write the run's signals")
    p.add_argument("--json", action="store_true", help="print the results as one JSON line (last)")


def measured_roll(scenario, q) -> float:
    """The instrument roll psi [rad] (eq 1's convention, scenario's trocar) at joints q."""
    import numpy as np

    from vf_drake.kinematics import LwrKinematics
    from vf_drake.trocar import TrocarConstraint

    kin = LwrKinematics(tool_length=scenario.robot.tool_length)
    trocar = TrocarConstraint(np.asarray(scenario.trocar.p_BC, dtype=float),
                              reference_axis=tuple(scenario.trocar.reference_axis),
                              min_depth=scenario.trocar.min_depth)
    return float(trocar.roll(kin.forward(np.asarray(q, dtype=float))[:3, :3]))


def run_hardware(args) -> dict:
    """Build and run the hardware teleoperation for `args.duration` seconds; returns the results."""
    from vf_drake.diagram import build_teleop_diagram, make_simulator, read_log
    from vf_drake.hardware.station import FriConfig, HapticMaster
    from vf_drake.scenario import load_scenario

    if not args.duration > 0:
        raise ValueError("--duration must be > 0")
    if args.log is not None and not str(args.log).endswith(".npz"):
        raise ValueError(f"a log file must end in .npz, got {args.log}")
    scenario = load_scenario(args.scenario)
    force_limit = args.force_limit if args.force_limit is not None else scenario.safety.max_force
    fri_config = FriConfig(host=args.fri_host, port=args.fri_port,
                           answer_in_thread=not args.fri_sync, max_deviation=args.max_deviation)
    # the I/O threads must get the GIL within a fraction of the FRI cycle
    previous_interval = sys.getswitchinterval()
    sys.setswitchinterval(2e-4)
    remote = fri.FriRemote(fri_config.host, fri_config.port, max_deviation=fri_config.max_deviation,
                           timeout_cycles=fri_config.timeout_cycles)
    bridge = None
    try:
        # the robot's configuration now is the diagram's initial configuration
        remote.start()
        print(f"FRI remote at {fri_config.host}:{fri_config.port}: waiting for the KRC", flush=True)
        t_end = time.monotonic() + args.connect_timeout
        while remote.latest is None and time.monotonic() < t_end:
            time.sleep(0.01)
        if remote.latest is None:
            raise ValueError(f"no FRI measurement on {fri_config.host}:{fri_config.port} within "
                             f"{args.connect_timeout:g} s (is the KRC's FRI program running?)")
        q_start = [float(v) for v in remote.latest.measurement.data.msr_jnt_pos]
        scenario = dataclasses.replace(
            scenario, robot=dataclasses.replace(scenario.robot, initial_q=q_start))
        bridge = haptic.HapticBridge(args.haptic_host, args.haptic_port, force_limit=force_limit)
        # and the device's position now its initial position (the mapping registers on it)
        print(f"HAPTIC/1 at {args.haptic_host}:{args.haptic_port}: waiting for the device", flush=True)
        t_end = time.monotonic() + args.connect_timeout
        while bridge.stats.received == 0 and time.monotonic() < t_end:
            bridge.poll(0.01)
        if bridge.stats.received == 0:
            raise ValueError(f"no HAPTIC/1 packet on {args.haptic_host}:{args.haptic_port} within "
                             f"{args.connect_timeout:g} s (is the device bridge running?)")
        psi = args.psi if args.psi is not None else measured_roll(scenario, q_start)
        master = HapticMaster(bridge, period=1.0 / scenario.rates.haptic_hz, psi=psi)
        td = build_teleop_diagram(scenario, master=master, hardware=True,
                                  station_options=dict(fri_config=fri_config, remote=remote),
                                  vf_enabled=False if args.no_vf else None)
        station = td["station"]
        # Everything built so far lives for the run: a full garbage collection walks all of it
        # (some 60 ms with the GIL held, longer than an FRI cycle); frozen, it walks only what
        # the run allocates. Collected once here, before the KRC's command mode.
        gc.collect()
        gc.freeze()
        remote.clear_fault()  # a gap while the diagram was built is not a fault of the run
        # the diagram's IK integrates its own commands: start it once the KRC follows them
        print("waiting for the KRC's command mode (FRI_START)", flush=True)
        t_end = time.monotonic() + args.command_timeout
        while (remote.latest.measurement.intf.state != fri.InterfaceState.CMD
               and time.monotonic() < t_end):
            time.sleep(0.01)
        if remote.latest.measurement.intf.state != fri.InterfaceState.CMD:
            raise ValueError(f"the KRC did not enter command mode within {args.command_timeout:g} s "
                             f"(quality {fri.Quality(remote.latest.measurement.intf.quality).name})")
        remote.clear_fault()
        if not fri_config.answer_in_thread:
            remote.stop()  # from now on the diagram's updates answer
        print(f"KRC at q = {[round(v, 4) for v in q_start]} (psi {psi:.4f}), device at "
              f"{bridge.state().position.round(4).tolist()}; running {args.duration:g} s", flush=True)
        simulator = make_simulator(td, 1.0)
        wall0 = time.perf_counter()
        context = simulator.get_context()
        while context.get_time() < args.duration - 1e-9:
            simulator.AdvanceTo(min(context.get_time() + 0.1, args.duration))
        wall = time.perf_counter() - wall0
        client = station.GetSubsystemByName("fri")
        status = client.status(client.GetMyContextFromRoot(context))
        result = {
            "duration_s": float(args.duration),
            "realtime_factor": float(args.duration / wall) if wall > 0 else float("inf"),
            "fri": status,
            "fri_remote": vars(remote.stats).copy(),
            "haptic": master.status(master.GetMyContextFromRoot(context)),
            "haptic_bridge": vars(bridge.stats).copy(),
        }
        if args.log:
            from vf_drake.metrics import save_log

            save_log(args.log, read_log(td, context))
            print(f"log: {args.log}")
    finally:
        gc.unfreeze()
        remote.close()
        if bridge is not None:
            bridge.close()
        sys.setswitchinterval(previous_interval)
    if not getattr(args, "json", False):
        for k, v in result.items():
            print(f"  {k}: {v}")
    return result
