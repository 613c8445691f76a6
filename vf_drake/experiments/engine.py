"""The engine of studies and sweeps: many runs (`vf_drake.experiments.runs.execute`) on Dask distributed.

    rows = run_many(specs, scheduler=None, workers=None, progress=True)

  - `scheduler=None`: an embedded `LocalCluster` of `workers` single-threaded worker processes
    (default: one per core of this machine);
  - `scheduler="tcp://HOST:PORT"`: an existing cluster (`dask scheduler` and `dask worker`
    started by hand, dask-jobqueue on SLURM, dask-kubernetes, ...); its workers need this package
    installed (the same version: `version` is in every row);
  - `workers=1` without a scheduler: in this process, one run after the other (the serial run).
Every worker warms the numba kernels and Drake's imports once when it starts (`WarmUp`, a Dask
worker plugin), not once per run. A run that raises is a row with its error (`execute` never
raises), and never aborts the others. A worker lost in the middle of a run (killed, out of memory,
its machine gone) has its runs rescheduled by Dask on the others, up to
`distributed.scheduler.allowed-failures` times (default 3) per run; beyond that the run is a row
with the error `KilledWorker`. No scheduler of our own: Dask's does the placing, the retries and
the bookkeeping.
"""

from __future__ import annotations

import asyncio
import logging
import os
from contextlib import contextmanager

from distributed import Client, LocalCluster, WorkerPlugin, as_completed
from tqdm import tqdm

from vf_drake.experiments.runs import MODES, execute, failed_row, warm_up

# ------------------------------------------------------------------------------------------------
# The engine (Dask distributed)


class WarmUp(WorkerPlugin):
    """Run `warm_up` once on every worker when it starts (new and restarted workers too)."""

    name = "vf-drake-warm-up"

    def __init__(self, modes=MODES):
        self.modes = tuple(modes)

    async def setup(self, worker):
        # In a thread: the worker's event loop goes on answering the scheduler (heartbeats) while
        # Drake imports and numba compiles, which takes minutes on a loaded machine (a blocked
        # loop gets the worker dropped and the plugin's registration fails with CommClosedError).
        await asyncio.to_thread(warm_up, self.modes)


def default_workers() -> int:
    """One worker process per core of this machine."""
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


@contextmanager
def open_client(scheduler: str | None = None, workers: int | None = None, modes=MODES):
    """A Dask client (a context manager): on the cluster at `scheduler` ("tcp://HOST:PORT"), or on
    an embedded LocalCluster of `workers` single-threaded processes (default: one per core), closed
    on exit. Every worker warms up the given modes once (`warm_up`)."""
    if scheduler:
        with Client(scheduler, timeout="30s") as client:
            client.register_plugin(WarmUp(modes))
            yield client
        return
    n = default_workers() if workers is None else int(workers)
    if n < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    # The scheduler's HTTP server (its dashboard without bokeh) on an ephemeral loopback port.
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0", scheduler_kwargs={"dashboard": False},
                      silence_logs=logging.CRITICAL) as cluster, Client(cluster) as client:
        client.register_plugin(WarmUp(modes))
        yield client


def run_many(specs, *, scheduler: str | None = None, workers: int | None = None, client=None,
             progress: bool = False, on_row=None, keep=()) -> list[dict]:
    """Execute every spec; the rows in the order of `specs` (one per distinct run key).

    client: an open Dask client (else one is opened from scheduler/workers and closed after;
    `workers=1` without a scheduler runs serially in this process). on_row(row) is called in this
    process as each run finishes (the sweep's journal). keep: run keys whose arrays to keep
    (`execute(keep=True)`). A progress bar shows done, failed and remaining on a terminal.
    """
    unique = {}
    for spec in specs:
        unique.setdefault(spec.key, spec)
    keep = set(keep)
    rows: dict[str, dict] = {}
    bar = tqdm(total=len(unique), unit="run", disable=None if progress else True, dynamic_ncols=True)
    failed = 0

    def done(key, row):
        nonlocal failed
        rows[key] = row
        failed += row["error"] is not None
        if on_row is not None:
            on_row(row)
        bar.update(1)
        bar.set_postfix(done=len(rows) - failed, failed=failed, remaining=len(unique) - len(rows), refresh=False)

    try:
        if client is None and not scheduler and workers == 1:
            for key, spec in unique.items():
                done(key, execute(spec, key in keep))
        elif unique:
            if client is not None:
                _run_on(client, unique, keep, done)
            else:
                with open_client(scheduler, workers, sorted({s.mode for s in unique.values()})) as c:
                    _run_on(c, unique, keep, done)
    finally:
        bar.close()
    return [rows[spec.key] for spec in unique.values()]


def _run_on(client, unique, keep, done) -> None:
    futures = {}
    for key, spec in unique.items():
        f = client.submit(execute, spec, key in keep, key=f"vf-drake-run-{key}", pure=False)
        futures[f] = key
    for f in as_completed(list(futures)):
        key = futures.pop(f)
        if f.status == "finished":
            row = f.result()
        else:  # the worker was lost too often (KilledWorker) or the task could not run
            try:
                exc = f.exception()
                error = f"{type(exc).__name__}: {exc}"
            except Exception as e:  # noqa: BLE001 - the future itself failed (cancelled)
                error = f"{type(e).__name__}: {e}"
            row = failed_row(unique[key], error)
        f.release()
        done(key, row)
