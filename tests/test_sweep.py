"""Studies and sweeps at scale: the run function, the Dask engine (a LocalCluster of 2 workers and
a `dask scheduler` + `dask worker` started here on 127.0.0.1), the sweep's table, resume and
summary. Fast mode and short durations throughout."""

import math

import pytest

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
