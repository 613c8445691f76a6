"""Hardware I/O: FRI answers within the cycle, the I/O process against the in-process thread.

Against the KRC emulator (`vf-drake emulate-krc`, its own process at SCHED_FIFO priority 70 on the
first CPU where the system allows it, as a KRC is a hard real-time controller; the I/O process
takes priority 80 on the last CPU), at each FRI cycle (4 ms and 1 ms by default), with and without
stalls of the diagram's process (a call that holds the interpreter lock for 50 ms up to `--stall`
ms, about once a second, as a garbage collection, a compilation or a Meshcat burst would), the FRI
remote runs
  process  in the real-time I/O process (vf_drake.hardware.io_process, what `vf-drake hardware`
           runs), and
  thread   the same loop in a thread of the diagram's process (the arrangement before it: the
           baseline, measured in the same run).
Meanwhile this process plays the diagram: every 4 ms it reads the measurements and writes a joint
command, as `vf-drake hardware`'s diagram does: an instrument through the default scenario's trocar
(configured in the I/O process, as `vf-drake hardware` configures it: the commands on the wire are
kept on it), its tip on a slow circle around the start (`trocar_commands`).

What is measured: the remote's answer latency, from the moment the KRC's measurement packet leaves
the emulator to the moment the answer enters the network stack, both on the kernel's clock (the
emulator's transmit stamp, SO_TIMESTAMPING, and the receive stamp of the answer, SO_TIMESTAMPNS,
which on loopback the kernel takes in the remote's send). So the emulator's own scheduling (when it
gets round to sending or reading) is not in the figure: it measures the remote, not the emulator.
'in cycle' is the fraction of the emulator's cycles answered within the cycle on those stamps;
'io p99' is the I/O loop's own figure (kernel arrival stamp to its return from sendto), which
agrees. 'steal' is the time the virtual machine's CPUs were not running at all during the case
(/proc/stat), which no priority can win back. Target: >= 99.9 % answered within the cycle in every
case with the process, latency p99 < 1 ms at 4 ms.

Where the misses went (the second table): a sampler process (`cpu_sampler`, every 5 ms) records
each CPU's steal on the scheduler's clock (nanoseconds; /proc/stat's 10 ms ticks where the
scheduler's debug file is not readable), the RT throttling flag, and the remote's and the
emulator's run delay (runnable but not running) and context switches. Each missed cycle (the
emulator's send time) is checked for steal of the I/O process's CPU and of the emulator's in its
window, against how often any cycle's window is stolen; 'clear' is the answer rate over the cycles
whose windows saw no steal on either CPU (what the remote does while the machine runs). The I/O
loop splits its own late answers into the time before it read the measurement (the delivery and
its wake-up) and the answer.
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import time

import numpy as np

from vf_drake import models
from vf_drake.hardware import io_process as iop
from vf_drake.kinematics import Q0_DEFAULT, LwrKinematics
from vf_drake.trocar import TrocarConstraint

# The diagram's commands: the tip on a circle of this radius [m] and period [s] around the
# emulator's start (Q0_DEFAULT, the instrument through the default trocar), 250 per second.
PATH_RADIUS, PATH_PERIOD, PATH_RATE = 0.005, 4.0, 250.0


def trocar_commands(duration: float, q0=Q0_DEFAULT, radius: float = PATH_RADIUS,
                    period: float = PATH_PERIOD, rate: float = PATH_RATE) -> np.ndarray:
    """Joint commands (n, 7) at `rate` [1/s] for `duration` [s] whose instrument passes through
    the default trocar (eq 1, the closed-form IK at q0's arm angle nearest the previous one): the
    tip on a circle of `radius` [m] through q0's tip, starting from rest (a smooth phase)."""
    kin = LwrKinematics()
    trocar = TrocarConstraint(models.default_trocar())
    q = np.asarray(q0, dtype=float)
    X0 = kin.forward(q)
    p0, psi, eta = X0[:3, 3], trocar.roll(X0[:3, :3]), kin.arm_angle(q)
    out = np.empty((max(int(duration * rate), 1), q.size))
    for k in range(out.shape[0]):
        t = k / rate
        a = 2.0 * np.pi / period * (t - 0.5 * (1.0 - np.exp(-t / 0.5)))
        sol = kin.inverse(trocar.tip_pose(p0 + radius * np.array([np.cos(a) - 1.0, np.sin(a), 0.0]),
                                          psi).X_BT, eta, q_near=q)
        if not sol.ok:
            raise ValueError(f"no configuration on the trocar for the bench's path at {t:.3f} s")
        q = out[k] = sol.q
    return out


def _stall_maker():
    """stall(ms): hold the interpreter lock for about ms milliseconds (sorting a list of floats
    is one C call that never releases it), calibrated here."""
    data = [random.random() for _ in range(200_000)]
    t0 = time.perf_counter()
    sorted(data)
    per_item = (time.perf_counter() - t0) / len(data)
    cache = {}

    def stall(ms: float) -> float:
        n = max(int(ms * 1e-3 / per_item), 1)
        if n not in cache:
            cache.clear()
            cache[n] = [random.random() for _ in range(n)]
        t = time.perf_counter()
        sorted(cache[n])
        return time.perf_counter() - t

    return stall


def _steal_ms() -> float | None:
    """The CPU time stolen from this virtual machine so far (all CPUs) [ms], None if unknown."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return 1e3 * int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


STOLEN_S = 0.5e-3  # [s] of steal (scheduler clock) in a cycle's window that counts as stolen


def where_misses_went(samples: dict, misses, cycle: float, io_cpu: int | None,
                      krc_cpu: int | None) -> dict:
    """The evidence for the cycles missed: for each (the emulator's send time t), the steal of the
    I/O process's CPU and of the emulator's CPU between the samples around [t - 1 ms, t + cycle]
    (`cpu_sampler`: the virtual machine's CPU not running, which no priority wins back), against
    the same figure for every cycle of the case (how often a window is stolen at all); and the
    answer rate over the cycles whose windows saw no steal on either CPU."""
    t = np.asarray(samples["t"])
    steal = np.asarray(samples["steal"], dtype=float)
    if t.size < 3 or steal.ndim != 2:
        return {}
    fine = samples["steal_source"] == "sched_debug"
    threshold = STOLEN_S if fine else 0.0  # /proc/stat: 10 ms ticks, any tick counts

    def window(times):
        i = np.clip(np.searchsorted(t, times - 1e-3, side="right") - 1, 0, t.size - 1)
        return i, np.clip(np.searchsorted(t, times + cycle, side="left"), 0, t.size - 1)

    def stolen(times, cpu):
        if cpu is None or cpu >= steal.shape[1]:  # the remote unpinned: any CPU
            return np.any([stolen(times, c) for c in range(steal.shape[1])], axis=0)
        i, j = window(times)
        return steal[j, cpu] - steal[i, cpu] > threshold

    # the remote's run delay (runnable, not running: a task or the kernel ahead of it on its CPU)
    delay = np.asarray([r[0][1] if r and r[0] else np.nan for r in samples.get("procs", [])])

    grid = np.arange(t[0] + 0.5, t[-1] - 0.1, cycle)  # every cycle of the sampled span
    m = np.asarray([x for x in misses if grid.size and grid[0] <= x <= grid[-1]])
    if grid.size == 0:
        return {}
    io_all, krc_all = stolen(grid, io_cpu), stolen(grid, krc_cpu)
    io_m = stolen(m, io_cpu) if m.size else np.zeros(0, bool)
    krc_m = stolen(m, krc_cpu) if m.size else np.zeros(0, bool)
    clear = ~(io_all | krc_all)
    clear_misses = int(np.sum(~(io_m | krc_m)))
    waiting = 0
    if m.size and delay.size == t.size:
        i, j = window(m)
        waiting = int(np.sum(~(io_m | krc_m) & (delay[j] - delay[i] > STOLEN_S)))
    throttled = [any(x) for x in samples.get("rt_throttled", []) if x]
    # other real-time processes on the remote's CPU at or above its priority (another session's
    # I/O process): the seconds in which there were any, and their names
    prio = iop.IoConfig().rt_priority
    rivals = [(tt, [r for r in rt if (io_cpu is None or r[2] == io_cpu) and r[3] >= prio])
              for tt, rt in samples.get("other_rt", [])]
    return {
        "steal_source": samples["steal_source"],
        "misses": int(m.size),
        "misses_io_cpu_stolen": int(np.sum(io_m)),
        "misses_emulator_cpu_stolen_only": int(np.sum(krc_m & ~io_m)),
        "misses_without_steal": clear_misses,
        # of those, the ones during which the remote waited to run >= 0.5 ms (runnable)
        "misses_without_steal_remote_waiting": waiting,
        "cycles_io_cpu_stolen": float(np.mean(io_all)),  # the fraction of all cycles' windows
        "cycles_emulator_cpu_stolen": float(np.mean(krc_all)),
        "answered_in_cycle_without_steal": (
            1.0 - clear_misses / int(np.sum(clear)) if np.any(clear) else None),
        "steal_ms_per_cpu": [1e3 * float(x) for x in steal[-1] - steal[0]],
        "rt_throttled_samples": int(sum(throttled)),
        "other_rt_on_io_cpu_s": sum(1 for _, r in rivals if r),  # seconds sampled with one
        "other_rt_on_io_cpu": sorted({f"{r[1]}[{r[0]}] FIFO {r[3]}" for _, rs in rivals for r in rs}),
    }


def _process_figures(samples: dict, k: int, n_measurements: int | None) -> dict:
    """The k-th sampled process's run delay [ms] (runnable, not running), context switches and CPU
    time per measurement [us] over the sampled span."""
    rows = [r[k] for r in samples.get("procs", []) if r[k] is not None]
    if len(rows) < 2:
        return {}
    (run0, delay0, vol0, inv0), (run1, delay1, vol1, inv1) = rows[0], rows[-1]
    return {"run_delay_ms": 1e3 * (delay1 - delay0), "voluntary_switches": vol1 - vol0,
            "involuntary_switches": inv1 - inv0, "cpu_s": run1 - run0,
            "cpu_us_per_measurement": (1e6 * (run1 - run0) / n_measurements
                                       if n_measurements else None)}


def _start_sampler(pids) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "vf_drake.bench.cpu_sampler", "0.005",
                             *[str(p) for p in pids]],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)


def _stop_sampler(sampler: subprocess.Popen) -> dict:
    try:
        out, _ = sampler.communicate("", timeout=30)  # closing its input stops it
        return json.loads(out)
    except (subprocess.TimeoutExpired, json.JSONDecodeError, ValueError):
        sampler.kill()
        return {}


def run_case(cycle: float, stall_ms: float, duration: float, mode: str, stall=None) -> dict:
    """One case: the KRC emulator for `duration` against the remote in `mode`."""
    steal0 = _steal_ms()
    path = trocar_commands(duration + 5.0)
    io = iop.IoProcess(iop.IoConfig(fri_host="127.0.0.1", fri_port=0, haptic_port=0,
                                    fri_cycle=cycle, trocar=list(models.default_trocar())),
                       in_thread=(mode == "thread")).start()
    stalls = []
    try:
        krc = subprocess.Popen(
            [sys.executable, "-m", "vf_drake.cli", "emulate-krc", "--cycle", str(cycle),
             "--duration", str(duration), "--remote-port", str(io.addresses["fri"][1]),
             "--rt-priority", "70", "--json"],
            stdout=subprocess.PIPE, text=True)
        sampler = _start_sampler([io.proc_entry, krc.pid])
        rng = random.Random(0)
        t0 = None
        t_next_stall = time.monotonic() + 1.0
        while krc.poll() is None:
            s = io.state()
            if s is not None and s[iop.ST_N_MSR] > 0:
                if t0 is None:
                    t0 = time.monotonic()
                k = int((time.monotonic() - t0) * PATH_RATE)
                io.command(path[min(k, len(path) - 1)])
                if stall_ms > 0 and time.monotonic() >= t_next_stall:
                    stalls.append(stall(rng.uniform(50.0, max(stall_ms, 50.0))))
                    t_next_stall = time.monotonic() + rng.uniform(0.5, 1.5)
            time.sleep(0.004)
        out = krc.stdout.read().strip().splitlines()
        krc_stats = json.loads(out[-1]) if out else {}
        samples = _stop_sampler(sampler)
    finally:
        io_stats = io.stop() or {}
        io.close()
    steal1 = _steal_ms()
    cpus = sorted(os.sched_getaffinity(0))
    io_cpu = None if mode == "thread" or iop.IoConfig().cpu is None else cpus[-1]
    evidence = where_misses_went(samples, krc_stats.get("misses", []), cycle, io_cpu, cpus[0]) \
        if samples else {}
    late = io_stats.get("late_answers", [])
    return {
        "cycle_ms": cycle * 1e3,
        "stall_max_ms": stall_ms,
        "mode": mode,
        "stalls": len(stalls),
        "stall_ms_max_measured": 1e3 * max(stalls) if stalls else 0.0,
        "sent": krc_stats.get("sent"),
        "answered_in_cycle": krc_stats.get("answer_rate_in_cycle"),
        "latency_p50_ms": krc_stats.get("latency_p50_ms"),
        "latency_p99_ms": krc_stats.get("latency_p99_ms"),
        "latency_max_ms": krc_stats.get("latency_max_ms"),
        "krc_transitions": krc_stats.get("transitions"),
        "krc_kernel_send_stamps": krc_stats.get("kernel_send_stamps"),
        "steal_ms": None if steal0 is None or steal1 is None else steal1 - steal0,
        "io_latency_ms": io_stats.get("latency_ms"),
        "io_faults": io_stats.get("faults"),
        "io_notes": io_stats.get("notes"),
        "krc_notes": krc_stats.get("notes"),
        # where the misses went (the CPUs' steal around each, against all cycles), the remote's
        # late answers split into the measurement's delivery and wake-up (arrival to read) and
        # the answer (read to send), the remote's and the emulator's scheduling over the case
        "evidence": evidence,
        "io_late_answers": len(late),
        "io_late_in_delivery_and_wakeup": sum(1 for _, a, b in late if a >= b),
        "io_process": _process_figures(samples, 0, io_stats.get("measurements")),
        "krc_process": _process_figures(samples, 1, krc_stats.get("sent")),
        "io_resources": io_stats.get("resources"),
        # the commands on the wire against the trocar (command mode, float32 joints) and the
        # catch-ups after the stalls (through trocar-consistent configurations)
        "io_trocar_error_max_mm": io_stats.get("trocar_error_max_mm"),
        "io_trocar_projections": io_stats.get("trocar_projections"),
        "io_catch_up_cycles": io_stats.get("catch_up_cycles"),
        "io_command_mode_s": io_stats.get("command_mode_s"),
    }


def run(*, fri_cycle: float | None = None, stall: float | None = None, duration: float = 60.0,
        modes: str = "process,thread") -> dict:
    """The cases (fri_cycle [s]: one cycle, default 0.004 and 0.001; stall [ms]: the longest stall,
    default 0 and 200; duration [s] per case; modes: process and/or thread); prints the table."""
    if not duration > 0:
        raise ValueError("--duration must be > 0")
    cycles = [0.004, 0.001] if fri_cycle is None else [float(fri_cycle)]
    stalls = [0.0, 200.0] if stall is None else [float(stall)]
    mode_list = [m.strip() for m in modes.split(",") if m.strip()]
    if any(m not in ("process", "thread") for m in mode_list):
        raise ValueError(f"--modes must be process and/or thread, got {modes!r}")
    if any(s < 0 for s in stalls) or any(not 0.001 <= c <= 0.1 for c in cycles):
        raise ValueError("--stall must be >= 0 and --fri-cycle within 0.001..0.1 s")
    stall_fn = _stall_maker()
    cases = []
    for cycle in cycles:
        for stall_ms in stalls:
            for mode in mode_list:
                cases.append(run_case(cycle, stall_ms, duration, mode, stall_fn))
    print(f"\nFRI answers vs the KRC emulator, {duration:g} s per case (kernel stamps: the"
          " measurement's send to the answer's send; 'io' the loop's own arrival-to-send latency;"
          " 'steal' the time this machine's CPUs were not running)")
    print(f"  {'cycle':>6s} {'stalls':>10s} {'remote':>8s} {'in cycle':>9s} {'p50':>8s} {'p99':>8s} "
          f"{'max':>8s} {'io p99':>8s} {'steal':>8s} {'KRC mode changes':s}")
    for c in cases:
        io_p99 = (c["io_latency_ms"] or {}).get("p99")
        print(f"  {c['cycle_ms']:4.0f}ms {('%d x <=%gms' % (c['stalls'], c['stall_max_ms'])):>10s} "
              f"{c['mode']:>8s} {100 * (c['answered_in_cycle'] or 0):8.2f}% "
              f"{_f(c['latency_p50_ms'])} {_f(c['latency_p99_ms'])} {_f(c['latency_max_ms'])} "
              f"{_f(io_p99)} {_f(c['steal_ms'])} {len(c['krc_transitions'] or [])}")
    print("\nWhere the misses went: each missed cycle against the steal of the I/O process's CPU"
          " and of the emulator's (>= 0.5 ms on the scheduler's clock in the cycle's window, or a"
          " /proc/stat tick), and how often any cycle's window is stolen; 'clear' the rate over the"
          " cycles with no steal on either CPU ('waiting': of the misses with neither, those in which"
          " the remote was runnable but did not run, >= 0.5 ms); the remote's late answers late before it read"
          " the measurement (delivery, wake-up) / in its answer; its run delay (runnable, not"
          " running), involuntary switches and CPU per measurement; 'rival' the seconds in which another"
          " process at its real-time priority or above ran on its CPU (another session's I/O"
          " process: an equal first-in first-out task is not preempted)")
    print(f"  {'cycle':>6s} {'stalls':>6s} {'remote':>8s} {'misses':>6s} {'I/O CPU':>8s} "
          f"{'emu CPU':>8s} {'neither (waiting)':>7s} {'stolen':>14s} {'clear':>8s} {'late r/a':>9s} "
          f"{'run delay':>9s} {'invol':>5s} {'CPU/msr':>8s} {'steal/CPU':>16s} {'rival':>6s}")
    for c in cases:
        e, p = c["evidence"] or {}, c["io_process"] or {}
        clear = e.get("answered_in_cycle_without_steal")
        cpu = p.get("cpu_us_per_measurement")
        print(f"  {c['cycle_ms']:4.0f}ms {c['stalls']:6d} {c['mode']:>8s} {e.get('misses', 0):6d} "
              f"{e.get('misses_io_cpu_stolen', 0):8d} {e.get('misses_emulator_cpu_stolen_only', 0):8d} "
              f"{e.get('misses_without_steal', 0):3d} ({e.get('misses_without_steal_remote_waiting', 0):d}) "
              f"{100 * e.get('cycles_io_cpu_stolen', 0):5.1f}%/{100 * e.get('cycles_emulator_cpu_stolen', 0):5.1f}% "
              f"{'-' if clear is None else '%7.3f%%' % (100 * clear):>8s} "
              f"{c['io_late_in_delivery_and_wakeup']:4d}/{c['io_late_answers'] - c['io_late_in_delivery_and_wakeup']:<4d} "
              f"{p.get('run_delay_ms', 0):7.1f}ms {p.get('involuntary_switches', 0):5d} "
              f"{'-' if cpu is None else '%6.0fus' % cpu:>8s} "
              f"{'/'.join('%.0f' % x for x in e.get('steal_ms_per_cpu', [])) + 'ms':>16s}"
              f" {e.get('other_rt_on_io_cpu_s', 0):5d}s")
    print("\nThe commands on the wire (command mode): the largest distance of the instrument axis"
          " from the trocar (float32 joints), the steps projected onto it, the catch-up cycles"
          " (after a stall), the time in command mode")
    print(f"  {'cycle':>6s} {'stalls':>6s} {'remote':>8s} {'trocar max':>10s} {'projected':>9s} "
          f"{'catch-up':>8s} {'command mode':>12s}")
    for c in cases:
        e_max = c.get("io_trocar_error_max_mm")
        print(f"  {c['cycle_ms']:4.0f}ms {c['stalls']:6d} {c['mode']:>8s} "
              f"{'-' if e_max is None else '%8.4fmm' % e_max:>10s} "
              f"{c.get('io_trocar_projections') or 0:9d} {c.get('io_catch_up_cycles') or 0:8d} "
              f"{c.get('io_command_mode_s') or 0:11.1f}s")
    return {"duration_s": duration, "cases": cases}


def _f(x) -> str:
    return f"{x:6.2f}ms" if x is not None else f"{'-':>8s}"
