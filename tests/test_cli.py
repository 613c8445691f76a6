"""`vf-drake simulate` and `vf-drake replay`, in-process and as an installed package."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vf_drake import cli
from vf_drake.kinematics import LwrKinematics
from vf_drake.metrics import load_log
from vf_drake.scenario import load_scenario
from vf_drake.systems.master import to_master_frame, write_master_csv
from vf_drake.task import make_mapping, scripted_path_motion

REPO = Path(__file__).resolve().parent.parent


def _last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


def _segment_distances(points, polyline):
    """Distance of each point to a polyline, by brute force over its segments (plain numpy)."""
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    t = np.clip(np.einsum("nkj,kj->nk", points[:, None] - a, ab) / np.einsum("kj,kj->k", ab, ab), 0, 1)
    return np.linalg.norm(points[:, None] - (a + t[..., None] * ab), axis=2).min(axis=1)


def test_simulate_json_and_log(tmp_path, capsys):
    """The JSON figures are those of the log file's arrays, recomputed here with plain numpy and
    the kinematics; the log holds DESIGN.md's signals at 1 kHz, each consistent with the others."""
    log_file = tmp_path / "run.npz"
    code = cli.main(["simulate", "--no-meshcat", "--duration", "0.4", "--json", "--log", str(log_file)])
    assert code == 0
    result = _last_json(capsys.readouterr().out)
    log = load_log(log_file)
    s = load_scenario("default")
    np.testing.assert_allclose(log["t"], np.arange(401) * 1e-3, atol=1e-12)  # [0, 0.4] at 1 kHz
    assert result["duration_s"] == 0.4 and result["ik_failures"] == 0 and log["ik_ok"].all()
    kin = LwrKinematics(tool_length=s.robot.tool_length)
    X = np.array([kin.forward(q) for q in log["q_measured"]])
    np.testing.assert_allclose(log["tip_measured"], X[:, :3, 3], atol=1e-12)
    d = np.asarray(s.trocar.p_BC) - X[:, :3, 3]
    rcm = np.linalg.norm(d - np.einsum("ni,ni->n", d, X[:, :3, 2])[:, None] * X[:, :3, 2], axis=1)
    assert result["rcm_error_max_mm"] == pytest.approx(rcm.max() * 1e3, rel=1e-9)
    assert result["max_force_N"] == pytest.approx(np.linalg.norm(log["force"], axis=1).max(), rel=1e-12)
    assert log["task_start"] > 0.4  # still in the scripted approach: the means are over the whole run
    task = np.ones(401, dtype=bool)
    assert result["mean_distance_to_surface_mm"] == pytest.approx(
        np.abs(log["distance_to_surface"][task]).mean() * 1e3, rel=1e-9)
    assert result["mean_distance_to_path_mm"] == pytest.approx(
        _segment_distances(log["tip_measured"][task], log["path"]).mean() * 1e3, rel=1e-9)
    # the closest point is |distance| from the measured tip; the constants are the scenario's
    np.testing.assert_allclose(np.linalg.norm(log["tip_measured"] - log["closest_point"], axis=1),
                               np.abs(log["distance_to_surface"]), atol=1e-9)
    np.testing.assert_array_equal(log["trocar"], s.trocar.p_BC)
    assert log["q_command"].shape == (401, 7) and log["eta"].shape == (401,)


def test_simulate_with_a_replay_master(tmp_path, capsys):
    s = load_scenario("default")
    t, p_B = scripted_path_motion(s)
    p_M = to_master_frame(make_mapping(s), p_B)
    csv = tmp_path / "master.csv"
    write_master_csv(csv, t[:3], p_M[:3], np.zeros(3), [1, 1, 1])
    code = cli.main(["simulate", "--no-meshcat", "--master", "replay", "--master-file", str(csv),
                     "--duration", "0.3", "--cost", "joint_velocity", "--no-vf", "--json"])
    assert code == 0
    result = _last_json(capsys.readouterr().out)
    assert result["max_force_N"] == 0.0 and result["ik_failures"] == 0


@pytest.mark.parametrize(
    "argv, words",
    [
        (["simulate", "--no-meshcat", "--master", "replay"], "--master-file"),
        (["simulate", "--no-meshcat", "--scenario", "nope"], "unknown scenario"),
        (["simulate", "--no-meshcat", "--duration", "-1"], "--duration"),
        (["simulate", "--no-meshcat", "--duration", "0.1", "--log", "x.csv"], ".npz"),
        (["simulate", "--no-meshcat", "--master-file", "/no/such.csv"], "not found"),
        (["replay", "/no/such.npz"], "not found"),
        # a file that is not YAML, a value of the wrong type, an unknown integrator: one line each
        (["simulate", "--no-meshcat", "--scenario", "{bad_yaml}"], "invalid scenario in"),
        (["simulate", "--no-meshcat", "--scenario", "{binary_yaml}"], "invalid scenario in"),
        (["simulate", "--no-meshcat", "--scenario", "{bogus_scheme}"],
         "simulator_config.integration_scheme must be one of"),
    ],
)
def test_bad_options_exit_with_a_message(argv, words, capsys, tmp_path):
    files = {"bad_yaml": b"this: is: not: yaml: [\n", "binary_yaml": bytes(range(128, 256)),
             "bogus_scheme": b"simulator_config: {integration_scheme: bogus}\n"}
    for name, data in files.items():
        (tmp_path / f"{name}.yaml").write_bytes(data)
    argv = [a.format(**{k: str(tmp_path / f"{k}.yaml") for k in files}) for a in argv]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert words in err
    assert err.count("\n") == 1 and "Traceback" not in err  # one line


def test_simulate_and_replay_with_meshcat_and_no_browser(tmp_path, capsys):
    log_file = tmp_path / "run.npz"
    assert cli.main(["simulate", "--duration", "0.2", "--log", str(log_file), "--json"]) == 0
    out = capsys.readouterr().out
    assert "Meshcat: http" in out
    assert cli.main(["replay", str(log_file), "--json"]) == 0
    result = _last_json(capsys.readouterr().out)
    assert result["ik_failures"] == 0


def test_installed_package_runs_from_another_folder(tmp_path):
    """`pip install .` (not editable) and `vf-drake simulate` from another folder: the models and
    scenarios ship inside the package. The install goes to a target folder without dependencies
    (drake and the rest come from this venv), and that copy is first on the path."""
    import shutil

    source = tmp_path / "source"  # a copy, so that the build leaves nothing in the checkout
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, source / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for name in ("vf_drake", "models"):
        shutil.copytree(REPO / name, source / name, ignore=ignore)
    target = tmp_path / "site"
    build = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--quiet",
         "--target", str(target), str(source)],
        capture_output=True, text=True, timeout=600,
    )
    assert build.returncode == 0, build.stderr
    assert (target / "vf_drake" / "_models" / "scenarios" / "default.yaml").is_file()
    assert (target / "vf_drake" / "_models" / "lwr4plus.urdf").is_file()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    # A fresh copy has no numba cache: compiling every kernel would take a minute, and this test
    # is about packaging (the models and scenarios found from the installed copy), so run the
    # kernels as plain Python.
    env = dict(os.environ, PYTHONPATH=str(target), NUMBA_DISABLE_JIT="1")
    code = (
        "import sys, vf_drake; assert vf_drake.__file__.startswith(sys.argv[1]), vf_drake.__file__; "
        "from vf_drake.cli import main; sys.exit(main(sys.argv[2:]))"
    )
    run = subprocess.run(
        [sys.executable, "-c", code, str(target), "simulate", "--no-meshcat", "--duration", "0.2",
         "--json"],
        cwd=elsewhere, env=env, capture_output=True, text=True, timeout=600,
    )
    assert run.returncode == 0, run.stderr
    result = _last_json(run.stdout)
    assert result["duration_s"] == 0.2 and result["ik_failures"] == 0


def test_bench_sim_prints_its_figures(capsys):
    """The benchmark's JSON figures are what their definitions make of the timed segments (the
    speeds themselves are not asserted: this machine is shared; `vf-drake bench sim` compares
    them with the target): two segments, so the median segment is their mean and the whole run's
    factor equals it, the p99 segment is the slower one, and the target is judged on the median."""
    assert cli.main(["bench", "sim", "--quick", "--duration", "0.5", "--segment", "0.25", "--json"]) == 0
    sim = _last_json(capsys.readouterr().out)
    full = sim["full diagram, logged (default rates)"]
    assert full["segments"] == 2
    assert sim["realtime_factor"] == pytest.approx(sim["median_realtime_factor"], rel=1e-9)
    assert sim["p99_realtime_factor"] <= sim["median_realtime_factor"]
    assert sim["target_met"] == (sim["median_realtime_factor"] >= sim["target"])
    assert cli.main(["bench", "sim", "--quick", "--duration", "0.5", "--segment", "1.0"]) == 2
    assert "--segment must be > 0 and at most --duration" in capsys.readouterr().err
