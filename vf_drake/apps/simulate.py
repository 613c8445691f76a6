"""Run, record and log a simulated teleoperation: `vf-drake simulate` and `vf-drake replay`.

    result = simulate(load_scenario("default"), duration=5.0, meshcat=None)
    result.metrics        # mean_distance_to_path_mm, ..., realtime_factor, duration_s
    result.log            # the log dict (DESIGN.md), also written by `log_file=...`

With a Meshcat the browser follows the run live (robot, instrument, tip, closest point, force,
elbow circle) while it is recorded; the recording is published as an animation at the end (replayed
at real speed in the browser, or saved with `--html` as one self-contained file). It works with no
browser connected. After the run, from a terminal, the page keeps being served until Ctrl-C.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np
from pydrake.geometry import StartMeshcat
from pydrake.math import RigidTransform, RollPitchYaw
from tqdm import tqdm

from vf_drake import models
from vf_drake import visualization as viz
from vf_drake.diagram import build_teleop_diagram, make_simulator, read_log, warm_up
from vf_drake.kinematics import TOOL_LENGTH, LwrKinematics
from vf_drake.masters import build_master
from vf_drake.metrics import METRIC_KEYS, compute_metrics, format_metrics, load_log, save_log
from vf_drake.scenario import StationConfig, load_scenario
from vf_drake.station import make_station
from vf_drake.surface import reconstruct

RESULT_KEYS = METRIC_KEYS + ("realtime_factor", "duration_s")


@dataclass
class SimulationResult:
    metrics: dict
    log: dict
    teleop: object  # the TeleopDiagram
    wall_time: float
    view: object = None  # the visualization.LiveView, given a Meshcat


def start_meshcat():
    """Drake's Meshcat server (no browser needed)."""
    return StartMeshcat()


def simulate(
    scenario,
    *,
    duration: float | None = None,
    master_kind: str | None = None,
    master_file: str | None = None,
    cost: str | None = None,
    vf_enabled: bool | None = None,
    meshcat=None,
    realtime_rate: float = 0.0,
    seed: int | None = None,
    log_file=None,
    progress: bool = False,
    camera: str = "work",
    on_segment=None,
) -> SimulationResult:
    """Build the teleoperation diagram for `scenario`, simulate it and compute the metrics.

    duration: simulated time [s] (default: the master's, i.e. the whole path for the scripted
    master, the last CSV sample for a replay, 1 h for the interactive one); realtime_rate: 0 as
    fast as possible (the interactive master runs at 1); seed: the simulated surgeon's subject
    (default 0) and numpy's global random seed; log_file: a .npz to write the log to; progress: a
    tqdm bar (stderr). master_kind: scripted (the simulated surgeon), path, meshcat or replay.
    camera: Meshcat's first view, "work" (instrument, trocar, tissue and the arm) or "scene";
    on_segment: called as on_segment(teleop, root_context) after every segment of the run (the
    progress bar's steps), with the browser showing that instant.
    """
    if seed is not None:
        np.random.seed(int(seed))
    if realtime_rate is None or realtime_rate < 0 or not np.isfinite(realtime_rate):
        raise ValueError(f"--realtime-rate must be >= 0 (0: as fast as possible), got {realtime_rate}")
    if log_file is not None and not str(log_file).endswith(".npz"):
        raise ValueError(f"a log file must end in .npz, got {log_file}")
    # Every master behind the teleop mapping (run-time scale, rate limit; vf_drake.masters): scripted = the simulated surgeon (subject `seed`), path = the plain
    # path-tracing master, meshcat = the interactive master (live, real time, not recorded).
    kind = scenario.master.kind if master_kind is None else master_kind
    interactive = kind == "meshcat"
    master = build_master(scenario, kind, seed=seed, meshcat=meshcat, file=master_file)
    td = build_teleop_diagram(
        scenario,
        master=master,
        cost=cost,
        vf_enabled=vf_enabled,
        meshcat=meshcat,
    )
    if duration is None and interactive:
        duration = 3600.0  # until Ctrl-C
    if duration is None:
        duration = float(getattr(td["master"], "duration", scenario.master.duration))
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"--duration must be > 0, got {duration}")

    # compile (or load) the kernels outside the timed run; the interactive master's browser is
    # not driven by a throwaway run: the same blocks behind the plain path master warm them up
    warm_up(build_teleop_diagram(scenario, master_kind="path", cost=cost, vf_enabled=vf_enabled,
                                 log=False) if interactive else td)
    view = None
    if meshcat is not None:
        c = td.constants
        view = viz.LiveView(meshcat, RigidTransform(c["X_WB"]), c["trocar"],
                        np.mean(c["control_points"], axis=0), camera=camera)
        if not interactive:
            view.start_recording()
    simulator = make_simulator(td, (realtime_rate or 1.0) if interactive else realtime_rate)
    bar = None
    if progress:
        bar = tqdm(total=round(duration, 3), unit="s", desc="simulate", file=sys.stderr,
                   bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s [{elapsed}<{remaining}]")
    wall0 = time.perf_counter()
    step = 0.1 if interactive else max(duration / 200.0, 0.05)
    # segments end at t0 + k * step exactly (no summed rounding) and the run at `duration`
    # exactly, so the log's last sample is at t = duration
    t0 = t = simulator.get_context().get_time()
    k = 0
    try:
        while t < duration - 1e-12:
            k += 1
            t_next = min(t0 + k * step, duration)
            simulator.AdvanceTo(t_next)
            if bar is not None:
                bar.update(t_next - t)
            t = t_next
            if view is not None:
                view.poll()
            if on_segment is not None:
                on_segment(td, simulator.get_context())
    except KeyboardInterrupt:  # the interactive master runs until Ctrl-C
        if not interactive:
            raise
        duration = t
    wall = time.perf_counter() - wall0
    if bar is not None:
        bar.close()
    if view is not None and not interactive:
        view.publish()

    log = read_log(td, simulator.get_context())
    metrics = compute_metrics(log)
    metrics["realtime_factor"] = float(duration / wall) if wall > 0 else float("inf")
    metrics["duration_s"] = float(duration)
    if log_file is not None:
        save_log(log_file, log)
    return SimulationResult({k: metrics[k] for k in RESULT_KEYS}, log, td, wall, view)


def replay(log_file, meshcat, fps: float = 30.0, camera: str = "work"):
    """Show a log in Meshcat: the robot at the logged joints, the scene, tip, closest point, force
    and elbow circle, as a recording published at real speed. Returns (the log's metrics, the
    LiveView: `.serve()`, `.write_html(file)`)."""
    log = load_log(log_file)
    t = np.asarray(log["t"], dtype=float)
    q = np.asarray(log["q_measured"], dtype=float)
    X_WB = RigidTransform(np.asarray(log["X_WB"])) if "X_WB" in log else RigidTransform()
    config = StationConfig(q0=[float(v) for v in q[0]])
    p = X_WB.translation()
    config.base_xyz = [float(v) for v in p]
    config.base_rpy_deg = [float(v) for v in np.degrees(RollPitchYaw(X_WB.rotation()).vector())]
    station = make_station(config, meshcat=meshcat)
    context = station.CreateDefaultContext()
    plant = station.GetSubsystemByName("plant")
    plant_context = plant.GetMyMutableContextFromRoot(context)
    arm = plant.GetModelInstanceByName(models.LWR_MODEL)
    points = np.asarray(log["control_points"], dtype=float)
    viz.draw_scene(meshcat, X_WB=X_WB, surface=reconstruct(points), control_points=points,
                   path=np.asarray(log["path"]), trocar=np.asarray(log["trocar"]))
    kin = LwrKinematics(tool_length=float(np.asarray(log.get("tool_length", TOOL_LENGTH))))
    viz.create_marker(meshcat, "tip", 0.005)
    viz.create_marker(meshcat, "closest_point", 0.004)
    viz.create_force_arrow(meshcat)
    viz.create_elbow_circle(meshcat)
    view = viz.LiveView(meshcat, X_WB, log["trocar"], points.mean(axis=0), camera=camera)
    view.start_recording(fps)
    times = np.arange(t[0], t[-1] + 1e-9, 1.0 / fps)
    idx = np.clip(np.searchsorted(t, times), 0, t.size - 1)
    for ti, i in zip(times, idx):
        context.SetTime(float(ti))
        plant.SetPositions(plant_context, arm, q[i])
        station.ForcedPublish(context)
        viz.set_marker(meshcat, "tip", log["tip_measured"][i], float(ti))
        viz.set_marker(meshcat, "closest_point", log["closest_point"][i], float(ti))
        viz.set_force_arrow(meshcat, log["tip_measured"][i], log["vf_force"][i], time=float(ti))
        c = kin.elbow_circle(kin.forward(q[i]))
        viz.set_elbow_circle(meshcat, c.center, c.x_c, c.y_c, c.z_c, c.radius,
                             kin.points(q[i]).elbow, time=float(ti))
    view.publish()
    return compute_metrics(log), view


# ------------------------------------------------------------------------------------------------
# `vf-drake simulate` and `vf-drake replay` (their options are declared in vf_drake/cli.py)


def _check_html(file) -> None:
    if file is not None and not str(file).endswith((".html", ".htm")):
        raise ValueError(f"--html FILE must end in .html, got {file}")


def run_simulate(*, scenario: str = "default", duration: float | None = None,
                 master: str | None = None, master_file: str | None = None, cost: str | None = None,
                 vf: bool = True, meshcat: bool = True, realtime_rate: float = 0.0,
                 seed: int | None = None, log: str | None = None, camera: str = "work",
                 html: str | None = None, wait: bool = True, json: bool = False) -> dict:
    """`vf-drake simulate`: the scenario (name or file) simulated with its metrics printed (see
    `simulate`); meshcat: show and record it in Meshcat (html: also as one HTML file; wait: from a
    terminal and without json, keep serving it until Ctrl-C); vf False: no force feedback."""
    scenario = load_scenario(scenario)
    if master_file and master is None:
        master = "replay"
    if master == "replay" and not master_file:
        raise ValueError("--master replay needs --master-file CSV")
    if master == "meshcat" and not meshcat:
        raise ValueError("--master meshcat needs Meshcat (drop --no-meshcat)")
    if html and not meshcat:
        raise ValueError("--html needs Meshcat (drop --no-meshcat)")
    if html and master == "meshcat":
        raise ValueError("--html needs a recorded run (the interactive --master meshcat is not recorded)")
    _check_html(html)
    use_meshcat, meshcat = meshcat, None
    if use_meshcat:
        meshcat = start_meshcat()
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
    if master == "meshcat":
        print("Interactive master: open the Meshcat URL, then Open Controls. Space toggles the "
              "deadman (engage), C the clutch; keys A/D, F/R, W/S move x, y, z; Q/E roll; -/= "
              "scale; or a gamepad (RB deadman, LB clutch). Runs in real time until Ctrl-C or "
              "--duration.", flush=True)
    result = simulate(
        scenario,
        duration=duration,
        master_kind=master,
        master_file=master_file,
        cost=cost,
        vf_enabled=None if vf else False,
        meshcat=meshcat,
        realtime_rate=realtime_rate,
        seed=seed,
        log_file=log,
        progress=sys.stdout.isatty(),
        camera=camera,
    )
    vf_on = result.teleop.vf_enabled
    print(f"scenario {scenario.name}, master {master or scenario.master.kind}, "
          f"cost {cost or scenario.ik.cost}, VF {'on' if vf_on else 'off'}")
    print(format_metrics(result.metrics))
    if log:
        print(f"log: {log}")
    if html:
        result.view.write_html(html)
        print(f"replay file: {html}")
    if meshcat is not None and master != "meshcat":
        _serve_or_exit(result.view, wait and not json)
    return result.metrics


def run_replay(*, file: str, fps: float = 30.0, camera: str = "work", html: str | None = None,
               wait: bool = True, json: bool = False) -> dict:
    """`vf-drake replay`: the log `file` (.npz) shown in Meshcat at `fps` (html, wait: as
    run_simulate); prints its metrics."""
    if not fps > 0:
        raise ValueError("--fps must be > 0")
    _check_html(html)
    load_log(file)  # a clear error before starting Meshcat
    meshcat = start_meshcat()
    print(f"Meshcat: {meshcat.web_url()}", flush=True)
    metrics, view = replay(file, meshcat, fps=fps, camera=camera)
    print(format_metrics(metrics))
    if html:
        view.write_html(html)
        print(f"replay file: {html}")
    _serve_or_exit(view, wait and not json)
    return metrics


def _serve_or_exit(view, wait: bool) -> None:
    """With wait and from a terminal, keep Meshcat serving the recording until Ctrl-C; otherwise
    (--no-wait, --json, a pipe, CI) return at once."""
    if wait and sys.stdin.isatty() and sys.stdout.isatty():
        view.serve()  # "recording ready at URL; press Ctrl-C to exit"
    else:
        print("Meshcat recording published; not waiting (the page stops with this process; "
              "--html FILE keeps a replay)", flush=True)
