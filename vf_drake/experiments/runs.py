"""One run of a study or a sweep: a pure function of its inputs to one metrics row.

A run is a pure function of (scenario, overrides, seed, condition, mode): `execute(RunSpec(...))`
returns one metrics row (a flat dict), the same on any machine for the same inputs, apart from
the wall-clock field `wall_s`.

    spec = RunSpec("default", overrides={"virtual_fixture.f_max": 3.0}, seed=7, vf=True, mode="fast")
    row = execute(spec)          # {'run_key': ..., 'distance_to_path_mm': ..., 'error': None, ...}

Row fields: `run_key` (a hash of the inputs, the identity used to resume a sweep), `scenario`,
`mode`, `seed`, `subject`, `vf` (the condition: virtual fixture on or off), `duration_s` (None:
the whole task), one column per override named by its YAML path (`virtual_fixture.f_max`), the
indicators of `vf_drake.experiments.study` (`distance_to_path_mm`, `distance_to_surface_mm`,
`task_time_s`, `max_force_N`, `subject_task_time_s`; diagram mode only, else None: `ik_failures`,
`joint_limit_excess_deg` and `joint_limit_samples_beyond`, the measured arm's largest excess beyond
its joint limits (negative: its closest approach) and the samples beyond, `metrics.joint_limit_excess`),
`wall_s`, `version` (the package's) and `error` (None, or "ExceptionType: message" of a run that
raised; its indicators are then NaN). A run that raises never aborts the others.

The engine that runs many of them (an embedded LocalCluster or an existing Dask cluster) is
`vf_drake.experiments.engine`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
from dataclasses import dataclass, field

import numpy as np

from vf_drake import __version__
from vf_drake.diagram import build_teleop_diagram, make_simulator, read_log
from vf_drake.fixtures import GuidanceFixture
from vf_drake.masters import build_master
from vf_drake.metrics import distance_to_polyline, joint_limit_excess
from vf_drake.scenario import Scenario, apply_yaml, load_scenario, validate
from vf_drake.surface import reconstruct
from vf_drake.surgeon import SurgeonModel
from vf_drake.task import control_points, make_mapping, target_path


MODES = ("fast", "diagram")
METRICS = ("distance_to_path_mm", "distance_to_surface_mm", "task_time_s", "max_force_N")
# Per-run fields beside METRICS, and the wall-clock field (the only one that differs between two
# executions of the same run).
EXTRA_FIELDS = ("subject_task_time_s", "ik_failures", "joint_limit_excess_deg", "joint_limit_samples_beyond")
WALL_FIELDS = ("wall_s",)


# ------------------------------------------------------------------------------------------------
# Overrides: scenario fields by their YAML path


def _field_names(obj) -> list[str]:
    return [f.name for f in dataclasses.fields(obj)]


def check_override_path(path: str) -> None:
    """Raise ValueError unless `path` ("virtual_fixture.f_max", "ik.params.eps_theta") names a
    field of the Scenario schema (a key below a mapping field such as ik.params is free)."""
    if not isinstance(path, str) or not path:
        raise ValueError(f"override {path!r}: a scenario field's YAML path is a non-empty string")
    node = Scenario()
    done = []
    for part in path.split("."):
        if isinstance(node, dict):
            return  # a mapping field (ik.params): any key
        if not dataclasses.is_dataclass(node) and not hasattr(node, "__fields__"):
            raise ValueError(f"override {path}: {'.'.join(done)} is a value, it has no field {part!r}")
        # a Drake config type (MultibodyPlantConfig, SimulatorConfig) lists its fields in
        # __fields__ (name and type each)
        names = _field_names(node) if dataclasses.is_dataclass(node) else [f.name for f in node.__fields__]
        if part not in names:
            where = ".".join(done) or "the scenario"
            raise ValueError(f"override {path}: {where} has no field {part!r} (fields: {', '.join(names)})")
        node = getattr(node, part)
        done.append(part)


def overrides_yaml(overrides: dict) -> str:
    """The overrides {YAML path: value} as one YAML document (nested mappings) over a scenario."""
    import yaml

    tree: dict = {}
    for path, value in overrides.items():
        check_override_path(path)
        parts = path.split(".")
        node = tree
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ValueError(f"override {path}: {part} is also overridden as a value")
        node[parts[-1]] = value
    return yaml.safe_dump(tree, default_flow_style=None, sort_keys=True)


def scenario_with(scenario: str | None = "default", overrides: dict | None = None, data: str | None = None):
    """The Scenario named (or the file) `scenario`, then the YAML document `data` over it, then the
    overrides {YAML path: value}; validated like any scenario (ValueError naming the override)."""
    s = load_scenario(scenario, data=data)
    if not overrides:
        return s
    text = overrides_yaml(overrides)
    try:
        s = apply_yaml(s, text)
        validate(s)
    except (RuntimeError, ValueError) as e:  # pydrake reports schema mismatches as RuntimeError
        raise ValueError(f"overrides {', '.join(overrides)}: {e}") from e
    return s


# ------------------------------------------------------------------------------------------------
# The run's arrays and indicators (the definitions: vf_drake.experiments.study's docstring)

FAST_RATE_HZ = 250.0


def task_time(t, tip, path, task_start: float, fraction: float = 0.99) -> float:
    """Time [s] from task_start until the path point closest to the tip first reaches `fraction` of
    the path length (t[-1] - task_start if never)."""
    t = np.asarray(t, dtype=float)
    P = np.asarray(path, dtype=float)
    seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
    s_nodes = np.concatenate([[0.0], np.cumsum(seg)])
    L = s_nodes[-1]
    mask = t >= task_start
    idx = np.nonzero(mask)[0][:: 10]  # every 10th sample is plenty for a progress curve
    if idx.size == 0:
        return 0.0
    X = np.asarray(tip, dtype=float)[idx]
    A, AB = P[:-1], np.diff(P, axis=0)
    den = np.maximum((AB * AB).sum(axis=1), 1e-300)
    u = np.clip(((X[:, None, :] - A) * AB).sum(axis=2) / den, 0.0, 1.0)
    d = np.linalg.norm(X[:, None, :] - (A + u[..., None] * AB), axis=2)
    k = d.argmin(axis=1)
    s = s_nodes[k] + u[np.arange(k.size), k] * seg[k]
    done = np.nonzero(s >= fraction * L)[0]
    end = t[idx[done[0]]] if done.size else t[-1]
    return float(end - task_start)


def run_metrics(run: dict) -> dict:
    """The indicators of one run (module docstring) from its arrays."""
    t = run["t"]
    task = t >= run["task_start"]
    if not task.any():
        task = np.ones_like(t, dtype=bool)
    d_path = distance_to_polyline(run["tip"][task], run["path"])
    d_surf = np.abs(run["distance_to_surface"][task])
    f = np.linalg.norm(run["force"][task], axis=1)
    return {
        "distance_to_path_mm": float(d_path.mean() * 1e3),
        "distance_to_surface_mm": float(d_surf.mean() * 1e3),
        "task_time_s": task_time(t, run["tip"], run["path"], run["task_start"]),
        "max_force_N": float(f.max()),
    }


def _surgeon(scenario, mapping, seed, step_rate: float = 1000.0):
    return SurgeonModel(scenario.master.surgeon, target_path(scenario), mapping, seed=int(seed),
                        step_rate=step_rate)


def run_fast(scenario, seed: int = 0, vf: bool = True, duration: float | None = None,
             rate_hz: float = FAST_RATE_HZ) -> dict:
    """One subject in the fast mode (ideal slave, module docstring): the arrays of the run, the
    surgeon and the fixture stepped at rate_hz (default 250 Hz, the reference rate; the haptic
    rate, 1 kHz, gives the same indicators within ~0.1 mm and takes 4x longer).

    Returns t (N,), tip (N, 3) [m, B] (= the reference), force (N, 3) [N, M] displayed by the
    master, vf_force (N, 3) [N, B] (eq 9, computed also without VF), distance_to_surface (N,),
    path, task_start [s], duration_s, subject (the drawn parameters).
    """

    s = scenario
    mapping = make_mapping(s)
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
    model = _surgeon(s, mapping, seed, step_rate=rate_hz)
    T = model.task_end + 1.0 if duration is None else float(duration)
    dt = 1.0 / float(rate_hz)
    n = int(round(T / dt)) + 1
    surface = reconstruct(control_points(s))
    vfc = s.virtual_fixture
    fixture = GuidanceFixture(vfc.f_max, vfc.d_f)
    R, off, scale = mapping.R_BM, mapping.p_offset, mapping.scale
    t = np.arange(n) * dt
    tip = np.empty((n, 3))
    force = np.zeros((n, 3))
    vf_force = np.empty((n, 3))
    dist = np.empty(n)
    x = model.initial_state()
    hint = None
    for k in range(n):
        p = off + scale * (R @ x[0:3])
        cp = surface.closest_point(p, hint)
        hint = cp.hint
        fB = fixture.force(p, cp.point)
        tip[k], vf_force[k], dist[k] = p, fB, cp.distance
        fM = model.device_force(vfc.force_scale * (R.T @ fB)) if vf else np.zeros(3)
        force[k] = fM  # what the device displays (step clips it the same way)
        x = model.step(x, t[k], fM, dt)
    return {"t": t, "tip": tip, "force": force, "vf_force": vf_force, "distance_to_surface": dist,
            "path": target_path(s), "task_start": float(model.config.approach_time), "duration_s": T,
            "subject": model.subject}


def run_diagram(scenario, seed: int = 0, vf: bool = True, duration: float | None = None) -> dict:
    """One subject on the real teleoperation diagram (SimulatedSurgeon master): the same arrays as
    run_fast, from the diagram's log (tip = tip_measured), plus ik_failures, the measured arm's
    joint_limit_excess_deg and joint_limit_samples_beyond (metrics.joint_limit_excess), wall_s."""
    s = scenario
    # the simulated surgeon behind the teleop mapping (rate limit), as `vf-drake simulate` runs it
    surgeon = build_master(s, "scripted", seed=int(seed))
    td = build_teleop_diagram(s, master=surgeon, vf_enabled=bool(vf), log=True)
    T = surgeon.duration + 1.0 if duration is None else float(duration)
    sim = make_simulator(td, 0.0)
    w0 = time.perf_counter()
    sim.AdvanceTo(T)
    wall = time.perf_counter() - w0
    log = read_log(td, sim.get_context())
    excess, beyond = joint_limit_excess(log["q_measured"])
    return {"t": np.asarray(log["t"], float), "tip": np.asarray(log["tip_measured"], float),
            "force": np.asarray(log["force"], float), "vf_force": np.asarray(log["vf_force"], float),
            "distance_to_surface": np.asarray(log["distance_to_surface"], float),
            "path": np.asarray(log["path"], float), "task_start": float(surgeon.model.config.approach_time),
            "duration_s": T, "subject": surgeon.subject,
            "ik_failures": int(np.asarray(log["ik_failures"]).reshape(-1)[-1]),
            "joint_limit_excess_deg": math.degrees(excess), "joint_limit_samples_beyond": beyond, "wall_s": wall}


# ------------------------------------------------------------------------------------------------
# The run function


@dataclass
class RunSpec:
    """The inputs of one run: the scenario (a name or YAML file, and optionally a YAML document
    `scenario_data` over it), the overrides {YAML path: value}, the surgeon's seed, the condition
    `vf` (virtual fixture on/off), the mode ("fast" or "diagram"), the simulated duration [s]
    (None: the whole task) and the subject's index (a label of the row; the seed draws the subject)."""

    scenario: str | None = "default"
    overrides: dict = field(default_factory=dict)
    seed: int = 0
    vf: bool = True
    mode: str = "fast"
    duration: float | None = None
    subject: int = 0
    scenario_data: str | None = None

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.duration is not None and not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"duration must be > 0, got {self.duration}")
        self.overrides = dict(sorted(dict(self.overrides).items()))

    @property
    def key(self) -> str:
        """The run key: a hash of the inputs that decide the result (not the subject label)."""
        ident = {"scenario": self.scenario, "scenario_data": self.scenario_data, "overrides": self.overrides,
                 "seed": int(self.seed), "vf": bool(self.vf), "mode": self.mode,
                 "duration": None if self.duration is None else float(self.duration)}
        text = json.dumps(ident, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:20]

    def label(self) -> str:
        return (f"{self.scenario or 'scenario'} seed {self.seed} {'VF' if self.vf else 'no VF'} {self.mode}"
                + "".join(f" {k}={v}" for k, v in self.overrides.items()))


def _head(spec: RunSpec) -> dict:
    return {"run_key": spec.key, "scenario": spec.scenario, "mode": spec.mode, "seed": int(spec.seed),
            "subject": int(spec.subject), "vf": bool(spec.vf), "duration_s": spec.duration} | dict(spec.overrides)


def failed_row(spec: RunSpec, error: str, wall_s: float = float("nan")) -> dict:
    """The row of a run that did not finish: NaN indicators and its error."""
    return (_head(spec) | dict.fromkeys(METRICS, float("nan"))
            | {"subject_task_time_s": float("nan"), "ik_failures": None, "joint_limit_excess_deg": None,
               "joint_limit_samples_beyond": None, "wall_s": wall_s,
               "version": __version__, "error": error})


def execute(spec: RunSpec, keep: bool = False) -> dict:
    """Run one spec: its metrics row (module docstring). keep: also the run's arrays at ~100 Hz
    under "arrays" (t, tip, force, vf_force, distance_to_surface, path, task_start; not a table
    column). Never raises for a failing run: the row carries the error."""
    w0 = time.perf_counter()
    try:
        s = scenario_with(spec.scenario, spec.overrides, spec.scenario_data)
        run = (run_fast if spec.mode == "fast" else run_diagram)(s, spec.seed, spec.vf, spec.duration)
        m = run_metrics(run)
    except Exception as e:  # noqa: BLE001 - a failing run is recorded, never fatal to the others
        return failed_row(spec, f"{type(e).__name__}: {e}", time.perf_counter() - w0)
    row = _head(spec) | m | {
        "subject_task_time_s": float(run["subject"].task_time),
        "ik_failures": run.get("ik_failures"),
        "joint_limit_excess_deg": run.get("joint_limit_excess_deg"),
        "joint_limit_samples_beyond": run.get("joint_limit_samples_beyond"),
        "wall_s": time.perf_counter() - w0, "version": __version__, "error": None}
    if keep:
        step = max(1, int(round(run["t"].size / (run["duration_s"] * 100.0))))  # ~100 Hz
        arrays = {k: run[k][::step] for k in ("t", "tip", "force", "vf_force", "distance_to_surface")}
        row["arrays"] = arrays | {"path": run["path"], "task_start": run["task_start"]}
    return row


def warm_up(modes=MODES) -> None:
    """Import Drake and compile (or load from numba's cache) the kernels of the given modes, on a
    short run of the default scenario: what a worker does once before its first run."""
    for mode in modes:
        execute(RunSpec("default", seed=0, vf=True, mode=mode, duration=0.05))
