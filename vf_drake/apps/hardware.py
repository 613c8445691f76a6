"""`vf-drake hardware`: the teleoperation diagram on a real LWR 4+ (FRI 1.0) and a haptic master
(HAPTIC/1), at realtime rate 1.0.

    vf-drake emulate-krc --duration 20 &       # or the real KRC running its FRI KRL program
    vf-drake emulate-haptic --duration 20 &    # or the bridge program beside the Falcon
    vf-drake hardware --duration 15 --fri-host 127.0.0.1

The FRI remote is bound first and waits for the KRC's first measurement (monitor mode, mirrored):
its joints become the scenario's `robot.initial_q`, the diagram's initial configuration (and its
roll the master's psi). Then the diagram is built, and run once the KRC is in command mode (the IK
integrates its own commands, so it must not run ahead of a robot in monitor mode). The diagram is
`build_teleop_diagram(scenario, master=HapticMaster(...), hardware=True)`: the same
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

import numpy as np

from vf_drake.diagram import build_teleop_diagram, make_simulator, read_log
from vf_drake.hardware import fri, haptic
from vf_drake.metrics import save_log
from vf_drake.scenario import Scenario, load_scenario
from vf_drake.station.hardware import FriConfig, HapticMaster
from vf_drake.task import make_kinematics, make_trocar


def measured_roll(scenario: Scenario, q) -> float:
    """The instrument roll psi [rad] (eq 1's convention, scenario's trocar) at joints q."""
    X_BT = make_kinematics(scenario).forward(np.asarray(q, dtype=float))
    return float(make_trocar(scenario).roll(X_BT[:3, :3]))


def run_hardware(*, scenario: str = "default", duration: float = 60.0, fri_host: str = "0.0.0.0",
                 fri_port: int = fri.DEFAULT_REMOTE_PORT, fri_sync: bool = False,
                 max_deviation: float = 0.2, connect_timeout: float = 10.0,
                 command_timeout: float = 30.0, haptic_host: str = "127.0.0.1",
                 haptic_port: int = haptic.DEFAULT_CONTROLLER_PORT, force_limit: float | None = None,
                 psi: float | None = None, vf: bool = True, log: str | None = None) -> dict:
    """Build and run the hardware teleoperation for `duration` seconds; returns the results.

    fri_host, fri_port: the FRI remote's socket (the PC on the KRC's network); fri_sync: answer the
    KRC in the diagram's update only (default: a background thread answers every packet at once);
    max_deviation [rad]: refuse commands further from the measured joints; connect_timeout,
    command_timeout [s]: the waits for the first packets and for command mode; haptic_host,
    haptic_port: HAPTIC/1; force_limit [N]: default safety.max_force; psi [rad]: the instrument
    roll (default the measured one); vf False: no force feedback; log: a .npz of the run."""
    if not duration > 0:
        raise ValueError("--duration must be > 0")
    if log is not None and not str(log).endswith(".npz"):
        raise ValueError(f"a log file must end in .npz, got {log}")
    scenario = load_scenario(scenario)
    force_limit = force_limit if force_limit is not None else scenario.safety.max_force
    fri_config = FriConfig(host=fri_host, port=fri_port,
                           answer_in_thread=not fri_sync, max_deviation=max_deviation)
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
        t_end = time.monotonic() + connect_timeout
        while remote.latest is None and time.monotonic() < t_end:
            time.sleep(0.01)
        if remote.latest is None:
            raise ValueError(f"no FRI measurement on {fri_config.host}:{fri_config.port} within "
                             f"{connect_timeout:g} s (is the KRC's FRI program running?)")
        q_start = [float(v) for v in remote.latest.measurement.data.msr_jnt_pos]
        scenario = dataclasses.replace(
            scenario, robot=dataclasses.replace(scenario.robot, initial_q=q_start))
        bridge = haptic.HapticBridge(haptic_host, haptic_port, force_limit=force_limit)
        # and the device's position now its initial position (the mapping registers on it)
        print(f"HAPTIC/1 at {haptic_host}:{haptic_port}: waiting for the device", flush=True)
        t_end = time.monotonic() + connect_timeout
        while bridge.stats.received == 0 and time.monotonic() < t_end:
            bridge.poll(0.01)
        if bridge.stats.received == 0:
            raise ValueError(f"no HAPTIC/1 packet on {haptic_host}:{haptic_port} within "
                             f"{connect_timeout:g} s (is the device bridge running?)")
        psi = psi if psi is not None else measured_roll(scenario, q_start)
        master = HapticMaster(bridge, period=1.0 / scenario.rates.haptic_hz, psi=psi)
        td = build_teleop_diagram(scenario, master=master, hardware=True,
                                  station_options=dict(fri_config=fri_config, remote=remote),
                                  vf_enabled=None if vf else False)
        station = td["station"]
        # Everything built so far lives for the run: a full garbage collection walks all of it
        # (some 60 ms with the GIL held, longer than an FRI cycle); frozen, it walks only what
        # the run allocates. Collected once here, before the KRC's command mode.
        gc.collect()
        gc.freeze()
        remote.clear_fault()  # a gap while the diagram was built is not a fault of the run
        # the diagram's IK integrates its own commands: start it once the KRC follows them
        print("waiting for the KRC's command mode (FRI_START)", flush=True)
        t_end = time.monotonic() + command_timeout
        while (remote.latest.measurement.intf.state != fri.InterfaceState.CMD
               and time.monotonic() < t_end):
            time.sleep(0.01)
        if remote.latest.measurement.intf.state != fri.InterfaceState.CMD:
            raise ValueError(f"the KRC did not enter command mode within {command_timeout:g} s "
                             f"(quality {fri.Quality(remote.latest.measurement.intf.quality).name})")
        remote.clear_fault()
        if not fri_config.answer_in_thread:
            remote.stop()  # from now on the diagram's updates answer
        print(f"KRC at q = {[round(v, 4) for v in q_start]} (psi {psi:.4f}), device at "
              f"{bridge.state().position.round(4).tolist()}; running {duration:g} s", flush=True)
        simulator = make_simulator(td, 1.0)
        wall0 = time.perf_counter()
        context = simulator.get_context()
        while context.get_time() < duration - 1e-9:
            simulator.AdvanceTo(min(context.get_time() + 0.1, duration))
        wall = time.perf_counter() - wall0
        client = station.GetSubsystemByName("fri")
        status = client.status(client.GetMyContextFromRoot(context))
        result = {
            "duration_s": float(duration),
            "realtime_factor": float(duration / wall) if wall > 0 else float("inf"),
            "fri": status,
            "fri_remote": vars(remote.stats).copy(),
            "haptic": master.status(master.GetMyContextFromRoot(context)),
            "haptic_bridge": vars(bridge.stats).copy(),
        }
        if log:
            save_log(log, read_log(td, context))
            print(f"log: {log}")
    finally:
        gc.unfreeze()
        remote.close()
        if bridge is not None:
            bridge.close()
        sys.setswitchinterval(previous_interval)
    for k, v in result.items():
        print(f"  {k}: {v}")
    return result
