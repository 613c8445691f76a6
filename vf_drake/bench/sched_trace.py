"""Where a real-time process waited: the kernel scheduler's trace, read for chosen PIDs.

`bench hardware`'s CPU sampler says *whether* a missed cycle's CPU was stolen; this says, from the
kernel's own record of every context switch, *who ran* while the I/O process (or an emulator) was
runnable and not running. Standard library only, like cpu_sampler. Record with ftrace (root,
debugfs; the trace ring holds the last minutes):

    T=/sys/kernel/debug/tracing
    echo 65536 > $T/buffer_size_kb        # before the run: resizing stalls a running one
    echo 1 > $T/events/sched/sched_switch/enable; echo 1 > $T/events/sched/sched_wakeup/enable
    echo 1 > $T/tracing_on; ...the run...; echo 0 > $T/tracing_on; cp $T/trace run.trace

then `python -m vf_drake.bench.sched_trace run.trace PID[,PID...] [TOP]` prints, for each PID
(thread id: a process's main thread has its pid), the longest intervals from its wake-up (or its
preemption) to its next switch-in, with the tasks that ran on its CPU meanwhile. A task that
"ran" while its CPU was stolen by the host shows as running: set such a window beside the
sampler's steal.
"""

from __future__ import annotations

import collections
import re
import sys

_SWITCH = re.compile(
    r"\[(\d+)\].*?\s([\d.]+): sched_switch: prev_comm=(.*?) prev_pid=(\d+) prev_prio=\d+ "
    r"prev_state=(\S+) ==> next_comm=(.*?) next_pid=(\d+)")
_WAKEUP = re.compile(r"\s([\d.]+): sched_wakeup: comm=.*? pid=(\d+) prio=\d+ target_cpu=(\d+)")


def waits(lines, pids) -> dict[int, list[tuple[float, float, int, list]]]:
    """{pid: [(wait [s], runnable since [s, the trace clock], CPU, [(task 'comm:pid', time it ran
    meanwhile [s]), ...]), ...]} for every interval in which the pid was runnable (woken, or
    preempted while running) until it ran again, from ftrace's sched_switch / sched_wakeup lines."""
    pids = {int(p) for p in pids}
    waiting: dict[int, tuple[float, int]] = {}  # pid -> (runnable since, CPU)
    ran: dict[int, collections.Counter] = collections.defaultdict(collections.Counter)
    current: dict[int, tuple[float, str]] = {}  # CPU -> (switched in at, 'comm:pid')
    out: dict[int, list] = {p: [] for p in pids}
    for line in lines:
        m = _SWITCH.search(line)
        if m:
            cpu, t = int(m[1]), float(m[2])
            prev, nxt = int(m[4]), int(m[7])
            if cpu in current:  # what ran on this CPU until now, for each pid waiting on it
                t_in, who = current[cpu]
                for pid, (since, cpu_w) in waiting.items():
                    if cpu_w == cpu:
                        ran[pid][who] += t - max(t_in, since)
            current[cpu] = (t, f"{m[6]}:{nxt}")
            if prev in pids and m[5].startswith("R"):  # preempted: runnable from now
                waiting[prev] = (t, cpu)
            if nxt in waiting:
                since, _ = waiting.pop(nxt)
                out[nxt].append((t - since, since, cpu, ran.pop(nxt, collections.Counter())
                                 .most_common(3)))
            continue
        m = _WAKEUP.search(line)
        if m and int(m[2]) in pids:
            waiting[int(m[2])] = (float(m[1]), int(m[3]))
    return out


def _main(argv) -> int:
    if len(argv) < 2:
        print(__doc__)
        return 2
    path, pids = argv[0], [int(p) for p in argv[1].split(",")]
    top = int(argv[2]) if len(argv) > 2 else 10
    with open(path, errors="replace") as f:
        result = waits(f, pids)
    for pid in pids:
        intervals = sorted(result[pid], key=lambda w: -w[0])
        print(f"pid {pid}: {len(intervals)} wake-ups and preemptions; the longest waits to run:")
        for wait, since, cpu, who in intervals[:top]:
            meanwhile = ", ".join(f"{name} {1e3 * dt:.3f} ms" for name, dt in who) or "idle"
            print(f"  {1e3 * wait:9.3f} ms from {since:.6f} on CPU {cpu}; ran meanwhile: {meanwhile}")
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
