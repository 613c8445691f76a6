"""Studies and sweeps at scale: the run function, the Dask engine (a LocalCluster of 2 workers and
a `dask scheduler` + `dask worker` started here on 127.0.0.1), the sweep's table, resume and
summary. Fast mode and short durations throughout."""

import json
import math
import os
import signal
import subprocess
import sys

import pytest
from conftest import wait_until

from vf_drake.experiments.engine import open_client, run_many
from vf_drake.experiments.runs import METRICS, RunSpec, execute, scenario_with

DURATION = 4.0  # [s] of simulated task per run: enough for the approach and some of the path


def _same(a: dict, b: dict) -> bool:
    """Rows equal apart from the wall-clock field (NaN equal to NaN)."""
    keys = set(a) | set(b)
    for k in keys - {"wall_s"}:
        x, y = a.get(k), b.get(k)
        if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
            continue
        if x != y:
            return False
    return True


def specs(n=4, **kw):
    return [RunSpec("default", seed=100 + i // 2, vf=bool(i % 2), mode="fast", duration=DURATION, subject=i // 2,
                    **kw) for i in range(n)]


def test_run_is_a_pure_function_of_its_inputs():
    spec = RunSpec("default", overrides={"virtual_fixture.f_max": 2.5, "ik.params.eps_theta": 0.15}, seed=3,
                   vf=True, mode="fast", duration=DURATION)
    a, b = execute(spec), execute(spec)
    assert _same(a, b) and a["error"] is None
    assert a["run_key"] == spec.key and a["virtual_fixture.f_max"] == 2.5 and a["ik.params.eps_theta"] == 0.15
    assert a["version"] and a["seed"] == 3 and a["vf"] is True and a["mode"] == "fast"
    assert all(math.isfinite(a[m]) for m in METRICS)
    assert 0 < a["max_force_N"] <= 2.5 + 1e-9  # the override reached the fixture
    # The key changes with every input that decides the result, not with the subject's label.
    assert RunSpec("default", seed=3, vf=False, mode="fast", duration=DURATION).key != \
        RunSpec("default", seed=3, vf=True, mode="fast", duration=DURATION).key
    assert RunSpec("default", seed=3, subject=1).key == RunSpec("default", seed=3, subject=2).key


def test_overrides_are_validated_naming_the_field():
    with pytest.raises(ValueError, match="virtual_fixture has no field 'fmax'"):
        scenario_with("default", {"virtual_fixture.fmax": 1.0})
    with pytest.raises(ValueError, match="virtual_fixture.d_f"):
        scenario_with("default", {"virtual_fixture.d_f": "far"})
    with pytest.raises(ValueError, match="mode"):
        RunSpec("default", mode="slow")
    assert scenario_with("default", {"rates.reference_hz": 500.0}).rates.reference_hz == 500.0
    # Drake's config types take overrides too; the older key of the plant step lands in its home
    assert scenario_with("default", {"plant_config.time_step": 5e-4}).plant_config.time_step == 5e-4
    old = scenario_with("default", {"rates.plant_time_step": 5e-4})
    assert old.plant_config.time_step == 5e-4 and old.rates.plant_time_step is None


def test_local_cluster_of_two_workers_matches_the_serial_run_and_records_a_failing_run():
    work = specs(4) + [RunSpec("no_such_scenario", seed=1, mode="fast", duration=DURATION)]
    serial = run_many(work, workers=1)
    with open_client(workers=2, modes=["fast"]) as client:
        assert len(client.scheduler_info()["workers"]) == 2
        parallel = run_many(work, client=client)
    assert [r["run_key"] for r in parallel] == [s.key for s in work]
    assert all(_same(a, b) for a, b in zip(serial, parallel))
    assert all(r["error"] is None for r in parallel[:4])
    assert parallel[4]["error"].startswith("ValueError: unknown scenario 'no_such_scenario'")
    assert math.isnan(parallel[4]["distance_to_path_mm"])


# ------------------------------------------------------------------------------------------------
# An existing cluster: `dask scheduler` and `dask worker` processes on 127.0.0.1, ephemeral ports


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """The address of a scheduler and 2 single-threaded workers (each under its nanny) started
    here as separate processes, stopped after the module's tests."""
    d = tmp_path_factory.mktemp("dask")
    scheduler_file = d / "scheduler.json"
    common = ["--no-dashboard", "--host", "127.0.0.1"]
    procs = [subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--port", "0",
                               "--scheduler-file", str(scheduler_file), *common],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        assert wait_until(scheduler_file.exists, 60.0, poll=0.1), "the scheduler did not start"
        procs.append(subprocess.Popen([sys.executable, "-m", "dask", "worker", "--scheduler-file", str(scheduler_file),
                                       "--nworkers", "2", "--nthreads", "1", *common],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        address = json.loads(scheduler_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()


def test_existing_cluster_matches_the_serial_run_when_a_worker_is_killed_mid_run(dask_cluster):
    work = [RunSpec("default", seed=200 + i, vf=bool(i % 2), mode="fast", duration=25.0, subject=i) for i in range(6)]
    work.append(RunSpec("default", overrides={"virtual_fixture.f_max": 3.0}, seed=1, mode="fast", duration=DURATION,
                        scenario_data="rates: {haptic_hz: -5.0}"))  # a run that raises (invalid scenario)
    serial = run_many(work, workers=1)
    killed = []
    with open_client(scheduler=dask_cluster, modes=["fast"]) as client:
        assert wait_until(lambda: len(client.scheduler_info()["workers"]) == 2, 60.0, poll=0.1)

        def kill_a_busy_worker(row):
            if killed:
                return
            busy = [w for w, keys in client.processing().items() if keys]
            if busy:
                pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)

        rows = run_many(work, client=client, on_row=kill_a_busy_worker)
    assert killed, "no worker was busy to kill"
    assert [r["run_key"] for r in rows] == [s.key for s in work]  # no run missing
    assert all(r["error"] is None for r in rows[:6])
    assert rows[6]["error"].startswith("ValueError") and serial[6]["error"] == rows[6]["error"]
    assert all(_same(a, b) for a, b in zip(serial, rows))


def test_study_on_the_existing_cluster_gives_the_figures_of_the_local_run(dask_cluster):
    from vf_drake.experiments import study as st

    local = st.study("default", subjects=4, seed=5, duration=DURATION, mode="fast", workers=1)
    remote = st.study("default", subjects=4, seed=5, duration=DURATION, mode="fast", scheduler=dask_cluster)
    strip = lambda res: [{k: v for k, v in r.items() if k != "wall_s"} for r in res["runs"]]  # noqa: E731
    assert strip(local) == strip(remote) and not remote["failed"]
    for d in ("between", "within"):
        assert json.dumps(local[d], sort_keys=True) == json.dumps(remote[d], sort_keys=True)


# ------------------------------------------------------------------------------------------------
# The sweep


SPEC = """
scenario: default
mode: fast
duration: 6.0
subjects: 2
seed: 3
conditions: [vf, no_vf]
grid:
  virtual_fixture.f_max: [2.0, 4.0]
  virtual_fixture.d_f: [0.02, 0.04]
"""


def test_sweep_spec_errors_name_the_field(tmp_path):
    from vf_drake.experiments.sweep import load_spec

    bad = {
        "grid: {virtual_fixture.fmax: [1.0]}": "grid.virtual_fixture.fmax",
        "grid: {virtual_fixture.f_max: 2.0}": "grid.virtual_fixture.f_max must be a non-empty list",
        "points: [{rates.haptic_hz: -5.0}]": "points\\[0\\]: .*haptic_hz",
        "subjects: 0": "subjects must be an integer >= 1",
        "conditions: [vf, maybe]": "conditions",
        "mode: slow": "mode",
        "repeat: 3": "unknown field 'repeat'",
        "scenario: nowhere": "unknown scenario",
    }
    for text, message in bad.items():
        with pytest.raises(ValueError, match=message):
            load_spec(data=text)
    spec = load_spec(data=SPEC)
    assert len(spec.points) == 4 and spec.swept == ["virtual_fixture.f_max", "virtual_fixture.d_f"]
    rows = spec.specs()
    assert len(rows) == 16  # 4 points x 2 subjects x 2 conditions
    # Without the fixture F_m and d_F do not enter a run: the 4 points share their no-VF runs.
    assert len({s.key for _, s in rows}) == 4 * 2 + 2
    assert all(s.overrides == {} for _, s in rows if not s.vf)
    with pytest.raises(ValueError, match="Parquet"):
        from vf_drake.experiments.sweep import sweep

        sweep(spec, tmp_path / "out.txt", workers=1)


def test_sweep_killed_midway_resumes_without_redoing_finished_runs(tmp_path):
    import pandas as pd

    from vf_drake.experiments.sweep import journal_path, load_spec, sweep

    spec_file = tmp_path / "sweep.yaml"
    spec_file.write_text(SPEC)
    out = tmp_path / "runs.csv"
    journal = journal_path(out)
    proc = subprocess.Popen([sys.executable, "-m", "vf_drake.cli", "sweep", str(spec_file), "--out", str(out),
                             "--workers", "1"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert wait_until(lambda: journal.exists() and journal.read_text().count("\n") >= 3, 120.0, poll=0.02)
    finally:
        proc.kill()
        proc.wait()
    assert not out.exists()
    before = {r["run_key"]: r for r in map(json.loads, journal.read_text().splitlines())}
    assert 3 <= len(before) < 10
    res = sweep(spec_file, out, workers=2)
    assert res["runs"] == 10 and res["rows"] == 16
    assert res["skipped"] == len(before) and res["ran"] == 10 - len(before) and res["failed"] == 0
    assert not journal.exists()
    table = pd.read_csv(out)
    assert len(table) == 16 and table["run_key"].nunique() == 10 and table["error"].isna().all()
    assert len(table.drop_duplicates(["point", "subject", "vf"])) == 16
    for key, r in before.items():  # the finished runs were kept, not run again (same wall time)
        assert set(table.loc[table["run_key"] == key, "wall_s"]) == {r["wall_s"]}
    # The rows are the run function's, whichever process ran them.
    for _, spec in load_spec(spec_file).specs()[::5]:
        row = table.loc[table["run_key"] == spec.key].iloc[0]
        assert all(row[m] == pytest.approx(v, rel=1e-12) for m, v in execute(spec).items() if m in METRICS)
    # A run of the finished sweep does nothing; the summary and the figure are there.
    assert sweep(spec_file, out, workers=1)["ran"] == 0
    summary = pd.read_csv(res["summary_file"])
    assert len(summary) == 4 * 4  # 4 points x 4 metrics
    s = summary[(summary["metric"] == "max_force_N")]
    assert (s["no_vf_mean"] == 0).all() and (s["vf_mean"] > 0).all() and s["p"].notna().all()
    assert os.path.getsize(res["figure"]) > 10_000


def test_bench_sweep_prints_its_figures(capsys):
    """`vf-drake bench sweep` runs its configurations and prints one JSON line of figures (the
    throughput and the efficiency are not asserted: this machine is shared)."""
    from vf_drake import cli

    assert cli.main(["bench", "sweep", "--runs", "2", "--modes", "fast", "--fast-duration", "2", "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    fast = res["fast"]
    for name in ("serial", "workers_1", "workers_2"):
        assert fast[name]["runs"] == 2 and fast[name]["runs_per_min"] > 0
    assert fast["efficiency"] > 0 and set(fast["projected_runs_per_min"]) == {"8", "32", "128"}
    assert cli.main(["bench", "sweep", "--runs", "2", "--modes", "slow"]) == 2
