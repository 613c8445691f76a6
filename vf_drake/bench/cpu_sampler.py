"""The CPU sampler of `vf-drake bench hardware`: where the time of a missed FRI cycle went.

Run as its own process (standard library only, so that a stall of the benchmark's process does not
stop it), `python -m vf_drake.bench.cpu_sampler PERIOD PID...` (a PID, or PID/task/TID for a
thread), it samples every PERIOD seconds,
until its standard input is closed, then prints one JSON object:

  t        time.time() of each sample [s]
  steal    per CPU, the time the virtual machine's CPU did not run (its host ran something else)
           so far [s]: on the scheduler's clock (/sys/kernel/debug/sched/debug: a CPU's `clock`
           less its `clock_task`, nanoseconds, steal and interrupt time) where it is readable
           (root, debugfs), else /proc/stat's steal column (10 ms ticks); `steal_source` says which
  rt_throttled  per CPU, 1 while the real-time class is throttled (sched_rt_runtime_us spent;
           only with the scheduler's debug file)
  procs    per PID: [run time, run delay (runnable, not running), voluntary and involuntary context
           switches] so far (/proc/PID/schedstat, /proc/PID/status) [s, s, count, count]
  other_rt every second: the other user processes at a real-time policy ([time, [[pid, name, CPU,
           priority], ...]]): another session's I/O process on the same CPU at the same priority
           delays this one's answers (a first-in first-out class does not preempt its equal)
"""

from __future__ import annotations

import json
import os
import re
import select
import sys
import time

SCHED_DEBUG = "/sys/kernel/debug/sched/debug"
_CLOCKS = re.compile(r"\.clock\s+:\s+([\d.]+)\n\s+\.clock_task\s+:\s+([\d.]+)")
_THROTTLED = re.compile(r"rt_rq\[\d+\]:/\n\s+\.rt_nr_running\s+:\s+\d+\n\s+\.rt_throttled\s+:\s+(\d+)")


def _sched_debug():
    """(steal per CPU [s], rt_throttled per CPU) from the scheduler's debug file, or None."""
    try:
        with open(SCHED_DEBUG) as f:
            text = f.read()
    except OSError:
        return None
    clocks = _CLOCKS.findall(text)
    if not clocks:
        return None
    return ([1e-3 * (float(a) - float(b)) for a, b in clocks],
            [int(x) for x in _THROTTLED.findall(text)])


def _proc_stat_steal() -> list[float]:
    out = []
    with open("/proc/stat") as f:
        for line in f:
            if line.startswith("cpu") and line[3] != " ":
                out.append(int(line.split()[8]) / os.sysconf("SC_CLK_TCK"))
    return out


def _proc(pid: str):
    try:
        with open(f"/proc/{pid}/schedstat") as f:
            run, delay, _ = f.read().split()
        switches = {}
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key in ("voluntary_ctxt_switches", "nonvoluntary_ctxt_switches"):
                    switches[key] = int(value)
        return [1e-9 * int(run), 1e-9 * int(delay), switches.get("voluntary_ctxt_switches", 0),
                switches.get("nonvoluntary_ctxt_switches", 0)]
    except (OSError, ValueError):
        return None


def rt_processes(exclude=()) -> list[list]:
    """The user processes at a real-time policy now: [pid, name, CPU, priority] each (their main
    threads; /proc/PID/stat), but those in `exclude`."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or entry in exclude:
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                text = f.read()
        except OSError:
            continue
        name, rest = text[text.index("(") + 1 : text.rindex(")")], text[text.rindex(")") + 2 :]
        fields = rest.split()
        flags, cpu, rt_priority, policy = (int(fields[6]), int(fields[36]), int(fields[37]),
                                           int(fields[38]))
        if policy in (1, 2) and not flags & 0x00200000:  # SCHED_FIFO, SCHED_RR; no kernel thread
            out.append([int(entry), name, cpu, rt_priority])
    return out


def sample(period: float, pids: list[str], stop, rt_every: float = 1.0) -> dict:
    """Sample until stop(timeout) returns True (it waits up to `timeout` seconds); every
    `rt_every` seconds the other real-time processes too (`rt_processes`)."""
    source = "sched_debug" if _sched_debug() is not None else "proc_stat"
    out = {"steal_source": source, "period_s": period, "pids": pids, "t": [], "steal": [],
           "rt_throttled": [], "procs": [], "other_rt": []}
    mine = {str(p).split("/")[0] for p in pids}
    t_rt = 0.0
    while True:
        t = time.time()
        if t >= t_rt:  # [time, [pid, name, CPU, priority] each]
            out["other_rt"].append([t, rt_processes(mine | {str(os.getpid())})])
            t_rt = t + rt_every
        debug = _sched_debug() if source == "sched_debug" else None
        out["t"].append(t)
        out["steal"].append(debug[0] if debug else _proc_stat_steal())
        out["rt_throttled"].append(debug[1] if debug else [])
        out["procs"].append([_proc(p) for p in pids])
        if stop(max(period - (time.time() - t), 0.0)):
            return out


def _main(argv) -> int:
    period, pids = float(argv[0]), list(argv[1:])

    def stdin_closed(timeout: float) -> bool:
        readable, _, _ = select.select([sys.stdin], [], [], timeout)
        return bool(readable) and sys.stdin.read(1) == ""

    print(json.dumps(sample(period, pids, stdin_closed)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
