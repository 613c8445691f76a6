"""Throughput of studies and sweeps on the Dask engine: runs per minute with 1 and 2 workers, fast and diagram mode.

For each mode, the same batch of runs (distinct surgeon seeds, VF on and off) goes three ways:
serially in this process (no Dask: the baseline of the engine's overhead), on an embedded
LocalCluster of 1 worker and of 2 workers (vf_drake.experiments.engine; the cluster is started
and its workers warmed up before the clock starts). Reported: runs per minute, the per-run wall
time on the workers (median and p99), and the scaling efficiency
    efficiency = throughput(2 workers) / (2 x throughput(1 worker))    (target >= 80 % here)
and the projection to W workers of a cluster, each with a core of its own:
W x 60 / (CPU seconds per run with 1 worker) x min(1, cpu_efficiency), from the per-run cost
measured here (runs are independent: the scheduler's cost per task is about a millisecond, so a
cluster's throughput grows with its workers until that matters, at thousands of runs per second).
This machine is shared and noisy: the figures are medians of one run of each configuration.
"""

from __future__ import annotations

import os
import time

import numpy as np

from vf_drake.experiments.engine import open_client, run_many
from vf_drake.experiments.runs import MODES, RunSpec

TARGET_EFFICIENCY = 0.8


def run(*, runs: int = 16, fast_duration: float | None = None, diagram_duration: float | None = 8.0,
        modes: str = "fast,diagram") -> dict:
    """`vf-drake bench sweep`: runs per configuration, simulated seconds per fast run (None: the
    whole task) and per diagram run, comma-separated modes."""
    return bench_sweep(runs=runs, fast_duration=fast_duration, diagram_duration=diagram_duration,
                       modes=tuple(m for m in modes.split(",") if m))


def _batch(mode, runs, duration, offset):
    return [RunSpec("default", seed=offset + i // 2, vf=bool(i % 2), mode=mode, duration=duration, subject=i // 2)
            for i in range(runs)]


def _cpu(client) -> float:
    """CPU seconds used so far by the client's workers (or this process without a client)."""
    return time.process_time() if client is None else sum(client.run(time.process_time).values())


def _timed(specs, client=None, **engine) -> dict:
    load0 = os.getloadavg()[0]
    c0, w0 = _cpu(client), time.perf_counter()
    rows = run_many(specs, client=client, **engine)
    wall = time.perf_counter() - w0
    cpu = _cpu(client) - c0
    workers = 1 if client is None else len(client.scheduler_info()["workers"])
    failed = [r["error"] for r in rows if r["error"] is not None]  # recorded, counted, never fatal
    per_run = np.asarray([r["wall_s"] for r in rows])
    return {"runs": len(rows), "wall_s": wall, "runs_per_min": 60.0 * len(rows) / wall,
            "per_run_median_s": float(np.median(per_run)), "per_run_p99_s": float(np.percentile(per_run, 99)),
            "cpu_per_run_s": cpu / len(rows), "core_share": cpu / (wall * workers),
            "load_average": (load0 + os.getloadavg()[0]) / 2.0, "failed": len(failed),
            "first_error": failed[0] if failed else None}


def bench_sweep(runs: int = 16, fast_duration: float | None = None, diagram_duration: float | None = 8.0,
                modes=("fast", "diagram")) -> dict:
    """The figures of the module docstring, printed and returned per mode."""
    if runs < 2:
        raise ValueError(f"--runs must be >= 2, got {runs}")
    bad = [m for m in modes if m not in MODES]
    if bad or not modes:
        raise ValueError(f"--modes must be among {MODES}, got {','.join(modes)!r}")
    out = {"runs": runs, "target_efficiency": TARGET_EFFICIENCY}
    print("Sweep throughput (vf_drake.experiments.engine): runs per minute")
    print(f"  {'mode':8s} {'configuration':22s} {'runs/min':>9s} {'wall':>8s} {'per run median':>15s} {'p99':>8s}"
          f" {'CPU/run':>8s} {'core share':>11s} {'load':>6s}")
    for k, mode in enumerate(modes):
        duration = fast_duration if mode == "fast" else diagram_duration
        res = {"duration_s": duration}
        # Each configuration gets seeds of its own (same cost distribution, no cached result).
        res["serial"] = _timed(_batch(mode, runs, duration, 10_000 * (k + 1)), workers=1)
        for w in (1, 2):
            with open_client(workers=w, modes=[mode]) as client:
                res[f"workers_{w}"] = _timed(_batch(mode, runs, duration, 10_000 * (k + 1) + 1000 * w), client=client)
        eff = res["workers_2"]["runs_per_min"] / (2.0 * res["workers_1"]["runs_per_min"])
        res["efficiency"] = eff
        # The same from the CPU the workers used: below 1 only if a run costs more CPU with 2 workers.
        res["cpu_efficiency"] = res["workers_1"]["cpu_per_run_s"] / res["workers_2"]["cpu_per_run_s"]
        # A cluster's worker has a core of its own: a run then takes its CPU time.
        res["projected_runs_per_min"] = {str(n): n * 60.0 / res["workers_1"]["cpu_per_run_s"]
                                         * min(1.0, res["cpu_efficiency"]) for n in (8, 32, 128)}
        for name in ("serial", "workers_1", "workers_2"):
            r = res[name]
            label = {"serial": "serial (no Dask)", "workers_1": "LocalCluster 1 worker",
                     "workers_2": "LocalCluster 2 workers"}[name]
            print(f"  {mode:8s} {label:22s} {r['runs_per_min']:9.1f} {r['wall_s']:7.1f}s "
                  f"{r['per_run_median_s']:14.2f}s {r['per_run_p99_s']:7.2f}s {r['cpu_per_run_s']:7.2f}s "
                  f"{100 * r['core_share']:10.0f}% {r['load_average']:6.1f}"
                  + (f"  ({r['failed']} failed: {r['first_error']})" if r["failed"] else ""))
        print(f"  {mode:8s} scaling efficiency 2 workers: {100 * eff:.0f} % (target >= {100 * TARGET_EFFICIENCY:.0f} %), "
              f"in CPU per run {100 * res['cpu_efficiency']:.0f} %; "
              f"duration {'whole task' if duration is None else f'{duration:g} s'} per run; projected: "
              + ", ".join(f"{n} workers {v:.0f}/min" for n, v in res["projected_runs_per_min"].items()))
        out[mode] = res
    return out
