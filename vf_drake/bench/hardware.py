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
command (a slow sinusoid around the start).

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
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import time

import numpy as np

from vf_drake.hardware import io_process as iop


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


def run_case(cycle: float, stall_ms: float, duration: float, mode: str, stall=None) -> dict:
    """One case: the KRC emulator for `duration` against the remote in `mode`."""
    steal0 = _steal_ms()
    io = iop.IoProcess(iop.IoConfig(fri_host="127.0.0.1", fri_port=0, haptic_port=0,
                                    fri_cycle=cycle), in_thread=(mode == "thread")).start()
    stalls = []
    try:
        krc = subprocess.Popen(
            [sys.executable, "-m", "vf_drake.cli", "emulate-krc", "--cycle", str(cycle),
             "--duration", str(duration), "--remote-port", str(io.addresses["fri"][1]),
             "--rt-priority", "70", "--json"],
            stdout=subprocess.PIPE, text=True)
        rng = random.Random(0)
        q0 = None
        t_next_stall = time.monotonic() + 1.0
        t0 = time.monotonic()
        while krc.poll() is None:
            s = io.state()
            if s is not None and s[iop.ST_N_MSR] > 0:
                if q0 is None:
                    q0, t0 = s[iop.ST_Q_MSR].copy(), time.monotonic()
                q = q0.copy()
                q[0] += 0.05 * np.sin(2 * np.pi * 0.25 * (time.monotonic() - t0))
                io.command(q)
                if stall_ms > 0 and time.monotonic() >= t_next_stall:
                    stalls.append(stall(rng.uniform(50.0, max(stall_ms, 50.0))))
                    t_next_stall = time.monotonic() + rng.uniform(0.5, 1.5)
            time.sleep(0.004)
        out = krc.stdout.read().strip().splitlines()
        krc_stats = json.loads(out[-1]) if out else {}
    finally:
        io_stats = io.stop() or {}
        io.close()
    steal1 = _steal_ms()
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
    return {"duration_s": duration, "cases": cases}


def _f(x) -> str:
    return f"{x:6.2f}ms" if x is not None else f"{'-':>8s}"
