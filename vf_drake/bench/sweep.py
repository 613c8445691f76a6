"""Throughput of studies and sweeps on the Dask engine: runs per minute with 1 and 2 workers, fast and diagram mode.

For each mode, the same batch of runs (distinct surgeon seeds, VF on and off) goes three ways:
serially in this process (no Dask: the baseline of the engine's overhead), on an embedded
LocalCluster of 1 worker and of 2 workers (vf_drake.experiments.engine; the cluster is started
and its workers warmed up before the clock starts). Reported: runs per minute, the per-run wall
time on the workers (median and p99), and the scaling efficiency
    efficiency = throughput(2 workers) / (2 x throughput(1 worker))    (target >= 80 % here)
and the projection to W workers of a cluster: W x 60 / (median per-run time) x efficiency, the
per-run cost measured here (runs are independent: the scheduler's cost per task is milliseconds,
so a cluster's throughput grows with its workers until the scheduler's ~1 ms per task matters).
This machine is shared and noisy: the figures are medians of one run of each configuration.
"""

from __future__ import annotations

import time

import numpy as np

from vf_drake.experiments.engine import open_client, run_many
from vf_drake.experiments.runs import MODES, RunSpec

TARGET_EFFICIENCY = 0.8


def add_arguments(p) -> None:
    p.add_argument("--runs", type=int, default=16, help="runs per configuration (default 16)")
    p.add_argument("--fast-duration", type=float, default=None, metavar="S",
                   help="simulated seconds per fast run (default: the whole task, ~70 s)")
    p.add_argument("--diagram-duration", type=float, default=8.0, metavar="S",
                   help="simulated seconds per diagram run (default 8)")
    p.add_argument("--modes", default="fast,diagram", help="comma-separated modes (default fast,diagram)")


def run(args) -> dict:
    return bench_sweep(runs=args.runs, fast_duration=args.fast_duration, diagram_duration=args.diagram_duration,
                       modes=tuple(m for m in args.modes.split(",") if m))


def _batch(mode, runs, duration, offset):
    return [RunSpec("default", seed=offset + i // 2, vf=bool(i % 2), mode=mode, duration=duration, subject=i // 2)
            for i in range(runs)]


def _timed(specs, **engine) -> dict:
    w0 = time.perf_counter()
    rows = run_many(specs, **engine)
    wall = time.perf_counter() - w0
    failed = [r["error"] for r in rows if r["error"] is not None]
    if failed:
        raise RuntimeError(f"{len(failed)} runs failed, the first: {failed[0]}")
    per_run = np.asarray([r["wall_s"] for r in rows])
    return {"runs": len(rows), "wall_s": wall, "runs_per_min": 60.0 * len(rows) / wall,
            "per_run_median_s": float(np.median(per_run)), "per_run_p99_s": float(np.percentile(per_run, 99))}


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
    print(f"  {'mode':8s} {'configuration':22s} {'runs/min':>9s} {'wall':>8s} {'per run median':>15s} {'p99':>8s}")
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
        res["projected_runs_per_min"] = {str(n): n * 60.0 / res["workers_1"]["per_run_median_s"] * eff
                                         for n in (8, 32, 128)}
        for name in ("serial", "workers_1", "workers_2"):
            r = res[name]
            label = {"serial": "serial (no Dask)", "workers_1": "LocalCluster 1 worker",
                     "workers_2": "LocalCluster 2 workers"}[name]
            print(f"  {mode:8s} {label:22s} {r['runs_per_min']:9.1f} {r['wall_s']:7.1f}s "
                  f"{r['per_run_median_s']:14.2f}s {r['per_run_p99_s']:7.2f}s")
        print(f"  {mode:8s} scaling efficiency 2 workers: {100 * eff:.0f} % (target >= {100 * TARGET_EFFICIENCY:.0f} %); "
              f"duration {'whole task' if duration is None else f'{duration:g} s'} per run; projected: "
              + ", ".join(f"{n} workers {v:.0f}/min" for n, v in res["projected_runs_per_min"].items()))
        out[mode] = res
    return out
