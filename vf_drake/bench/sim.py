"""Real-time factor of the full teleoperation diagram at the default rates (target >= 5x).

Simulates the default scenario (simulated surgeon, MultibodyPlant LWR 4+ station, every block, the
log at the haptic rate, no Meshcat) for `--duration` seconds after a short warm-up, in segments of
`--segment` seconds (the variants' segments in turn), and reports the real-time factor (simulated over wall time) of the whole run,
of the median segment and of the p99 segment (the slowest 1 %, the run's stalls), and the whole
run over this process's CPU time. This machine is shared and noisy: the median segment is the
figure the target is judged on, the others show the spread. Variants: without the log, with the
plain path-tracing master, the reference (IK) rate at 1 kHz, and the station alone (fixed command).
"""

from __future__ import annotations

import time

import numpy as np

from vf_drake.diagram import build_teleop_diagram, make_simulator
from vf_drake.scenario import load_scenario
from vf_drake.station import make_station

TARGET_RTF = 5.0


def time_segments(simulators: dict, duration: float, segment: float, warmup: float = 0.5) -> dict:
    """Advance each simulator by `warmup`, then all of them by `duration` in segments taken in
    turn (so a noisy spell of the machine falls on every variant alike); real-time factors."""
    for sim in simulators.values():
        sim.AdvanceTo(sim.get_context().get_time() + warmup)
    n = max(int(round(duration / segment)), 1)
    walls = {name: np.empty(n) for name in simulators}
    cpus = dict.fromkeys(simulators, 0.0)
    for i in range(n):
        for name, sim in simulators.items():
            t_end = sim.get_context().get_time() + segment
            w0, c0 = time.perf_counter(), time.process_time()
            sim.AdvanceTo(t_end)
            walls[name][i] = time.perf_counter() - w0
            cpus[name] += time.process_time() - c0
    return {
        name: {
            "realtime_factor": n * segment / w.sum(),
            "median_realtime_factor": segment / float(np.median(w)),
            "p99_realtime_factor": segment / float(np.percentile(w, 99)),
            "cpu_realtime_factor": n * segment / cpus[name],
            "segments": n,
        }
        for name, w in walls.items()
    }


def run(*, duration: float = 5.0, segment: float = 0.25, scenario: str = "default",
        quick: bool = False) -> dict:
    """Real-time factors of the diagram variants over `duration` simulated seconds each, timed in
    `segment` [s] pieces taken in turn; quick: only the full diagram."""
    from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

    if not duration > 0:
        raise ValueError("--duration must be > 0")
    if not 0 < segment <= duration:
        raise ValueError("--segment must be > 0 and at most --duration")
    s = load_scenario(scenario)
    full = "full diagram, logged (default rates)"
    variants = [(full, dict(), s)]
    if not quick:
        variants.append(("full diagram, no log", dict(log=False), s))
        variants.append(("full diagram, path master", dict(master_kind="path"), s))
        fast = load_scenario(scenario, data="rates: {reference_hz: 1000}")
        variants.append(("full diagram, IK at 1 kHz", dict(), fast))
    simulators = {}
    for name, kw, variant in variants:
        td = build_teleop_diagram(variant, **kw)
        simulators[name] = make_simulator(td)
        if name == full:
            q0 = td.q_initial
    if not quick:
        station = make_station(s, q0=q0)
        sim = Simulator(station)
        ApplySimulatorConfig(s.simulator_config, sim)
        station.GetInputPort("lwr.position").FixValue(sim.get_mutable_context(), q0)
        sim.Initialize()
        simulators["station alone (fixed command)"] = sim
    print(f"\nvf-drake bench sim: {duration:.1f} s simulated per variant in {segment} s "
          f"segments (the variants in turn), scenario {s.name}")
    print(f"  {'real-time factor':36s} {'run':>8s} {'median':>8s} {'p99':>8s} {'CPU':>8s}")
    out = time_segments(simulators, duration, segment)
    for name, r in out.items():
        print(f"  {name:36s} {r['realtime_factor']:7.2f}x {r['median_realtime_factor']:7.2f}x "
              f"{r['p99_realtime_factor']:7.2f}x {r['cpu_realtime_factor']:7.2f}x")
    r = out[full]
    met = r["median_realtime_factor"] >= TARGET_RTF
    print(f"\n  real-time factor of the full diagram: median segment {r['median_realtime_factor']:.2f}x "
          f"(whole run {r['realtime_factor']:.2f}x, p99 segment {r['p99_realtime_factor']:.2f}x), "
          f"target >= {TARGET_RTF:.0f}x: {'met' if met else 'NOT met'}")
    out.update({k: r[k] for k in ("realtime_factor", "median_realtime_factor", "p99_realtime_factor",
                                  "cpu_realtime_factor")})
    out["target"] = TARGET_RTF
    out["target_met"] = bool(met)
    return out
