"""Table I / Fig 5: the user study rerun with simulated surgeons (vf_drake.surgeon, seeds = subjects).

The paper (Sects. IV-V) enrolled 12 subjects, randomly split into 6 without force feedback and 6
with the virtual fixture (F_m = 4 N, d_F = 40 mm), who followed a path drawn on the tissue; it
reports per group the mean distance of the tip from the path and from the surface, their standard
error, the p-value and the enhancement, the task time and the maximum force.

    res = study(load_scenario("default"), subjects=12, seed=0, mode="fast")
    print(format_table(res))

Designs: "between" (the paper's: the subjects randomly split in two halves, numpy
default_rng(seed).permutation, two-sided Welch-free Student t-test scipy.stats.ttest_ind) and
"within" (every subject in both conditions; ttest_ind on the two groups of runs, and the paired
test scipy.stats.ttest_rel beside it). "both" reports the two from the same runs (the between
groups are a subset of the within runs: subject i's run in the condition of its group).

Modes:
  diagram  the real teleoperation diagram (vf_drake.diagram) with the SimulatedSurgeon as the
           master: the simulated LWR 4+, the IK, the 1 kHz force path. About 5x real time on this
           machine (~14 s per ~66 s run with two runs in parallel; 24 runs ~3 min on 2 cores).
  fast     the same surgeon model and the same virtual fixture in a numpy loop (250 Hz by default),
           with an *ideal slave*: the tip is exactly at the master's reference (no robot dynamics,
           no IK, no trocar limits). ~2-4 s per run. It measures the surgeon + fixture loop, not the
           robot's tracking (which adds the station's lag and the IK's hold on failures). On the
           default scenario (12 subjects, seed 0) the two modes agree within ~0.1 mm per run
           whenever the IK never holds; they differ for subjects whose excursions the IK cannot
           follow (`ik_failures` > 0, without VF).
`duration` shortens every run (the metrics then cover the part of the path done so far).

Indicators (per run, the paper's definitions; samples after the surgeon's approach to the path
start, `approach_time`, only, as vf_drake.metrics does for the distances):
  distance from path     mean over samples of the tip's distance to the target path polyline
  distance from surface  mean of |distance| from the tip to the reconstructed surface
  task time              time from the end of the approach until the tip's closest path point
                         first reaches 99 % of the path length (the run's duration if never)
  max force              largest norm of the force displayed by the master during the task (0
                         without VF)
Enhancement, as the paper computes it: (mean without - mean with) / mean with x 100 %
(21.0 vs 13.0 mm -> 61.5 %, 19.0 vs 6.9 mm -> 175.4 %: the paper's 61.1 % and 175.7 % come from
the unrounded means).
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

# Table I of the paper (mm), and Sect. V's task times and maximum force.
PAPER = {
    "path": {"with_mean": 13.0, "without_mean": 21.0, "with_sem": 5.5, "without_sem": 3.8, "p": 0.065,
             "enhancement_pct": 61.1},
    "surface": {"with_mean": 6.9, "without_mean": 19.0, "with_sem": 1.2, "without_sem": 3.6, "p": 0.019,
                "enhancement_pct": 175.7},
    "task_time_s": {"with": 65.5, "without": 66.0, "p": 0.95},
    "max_force_N": 3.15,
}
MODES = ("fast", "diagram")
FAST_RATE_HZ = 250.0
DESIGNS = ("between", "within", "both")


# ------------------------------------------------------------------------------------------------
# Statistics


def enhancement(with_mean: float, without_mean: float) -> float:
    """The paper's enhancement [%]: (without - with) / with x 100 (nan when with is 0)."""
    if with_mean == 0:
        return float("nan")
    return 100.0 * (without_mean - with_mean) / with_mean


def group_stats(with_values, without_values, paired: bool = False) -> dict:
    """Mean, standard error (std ddof=1 / sqrt(n)), two-sided t-test p-value and enhancement.

    paired: also the paired t-test (scipy.stats.ttest_rel), the two arrays in subject order.
    """
    from scipy import stats

    a = np.asarray(with_values, dtype=float)
    b = np.asarray(without_values, dtype=float)
    if a.size < 2 or b.size < 2:
        raise ValueError("each group needs at least 2 values")
    out = {
        "with_mean": float(a.mean()), "without_mean": float(b.mean()),
        "with_sem": float(a.std(ddof=1) / math.sqrt(a.size)),
        "without_sem": float(b.std(ddof=1) / math.sqrt(b.size)),
        "p": float(stats.ttest_ind(a, b).pvalue),
        "enhancement_pct": enhancement(float(a.mean()), float(b.mean())),
        "n_with": int(a.size), "n_without": int(b.size),
    }
    if paired:
        out["p_paired"] = float(stats.ttest_rel(a, b).pvalue)
    return out


# ------------------------------------------------------------------------------------------------
# One run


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
    from vf_drake.metrics import distance_to_polyline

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
    from vf_drake.scenario import target_path
    from vf_drake.surgeon import SurgeonModel
    from vf_drake.systems.surgeon import surgeon_config

    return SurgeonModel(surgeon_config(scenario), target_path(scenario), mapping, seed=int(seed),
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
    from vf_drake.diagram import make_mapping
    from vf_drake.fixtures import GuidanceFixture
    from vf_drake.scenario import control_points, target_path
    from vf_drake.surface import reconstruct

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
    run_fast, from the diagram's log (tip = tip_measured), plus ik_failures and wall_s."""
    from vf_drake.diagram import build_teleop_diagram, make_mapping, make_simulator, read_log

    s = scenario
    try:  # the simulated surgeon behind the teleop mapping (rate limit), as `vf-drake simulate` runs it
        from vf_drake.systems.teleop_mapping import build_master

        surgeon = build_master(s, "scripted", seed=int(seed))
    except ImportError:
        from vf_drake.systems.surgeon import simulated_surgeon_for_path

        surgeon = simulated_surgeon_for_path(s, make_mapping(s), seed=int(seed))
    td = build_teleop_diagram(s, master=surgeon, vf_enabled=bool(vf), log=True)
    T = surgeon.duration + 1.0 if duration is None else float(duration)
    sim = make_simulator(td, 0.0)
    w0 = time.perf_counter()
    sim.AdvanceTo(T)
    wall = time.perf_counter() - w0
    log = read_log(td, sim.get_context())
    return {"t": np.asarray(log["t"], float), "tip": np.asarray(log["tip_measured"], float),
            "force": np.asarray(log["force"], float), "vf_force": np.asarray(log["vf_force"], float),
            "distance_to_surface": np.asarray(log["distance_to_surface"], float),
            "path": np.asarray(log["path"], float), "task_start": float(surgeon.model.config.approach_time),
            "duration_s": T, "subject": surgeon.subject,
            "ik_failures": int(np.asarray(log["ik_failures"]).reshape(-1)[-1]), "wall_s": wall}


def _one(job):
    """Worker: (scenario name or file, seed, vf, duration, mode, keep) -> (metrics, arrays or None)."""
    from vf_drake.scenario import load_scenario

    scenario, seed, vf, duration, mode, keep = job
    s = load_scenario(scenario) if isinstance(scenario, str) else scenario
    w0 = time.perf_counter()
    run = (run_fast if mode == "fast" else run_diagram)(s, seed, vf, duration)
    m = run_metrics(run)
    m["wall_s"] = time.perf_counter() - w0
    if "ik_failures" in run:
        m["ik_failures"] = run["ik_failures"]
    m["subject_task_time_s"] = float(run["subject"].task_time)
    arrays = None
    if keep:
        step = max(1, int(round(run["t"].size / (run["duration_s"] * 100.0))))  # ~100 Hz
        arrays = {k: run[k][::step] for k in ("t", "tip", "force", "vf_force", "distance_to_surface")}
        arrays["path"] = run["path"]
        arrays["task_start"] = run["task_start"]
    return m, arrays


# ------------------------------------------------------------------------------------------------
# The study


def study(scenario="default", subjects: int = 12, seed: int = 0, duration: float | None = None,
          mode: str = "fast", design: str = "both", workers: int = 2, progress: bool = False) -> dict:
    """Table I with `subjects` simulated surgeons (surgeon seeds seed*1000 + 0..subjects-1).

    scenario: a name/file (passed to the workers) or a Scenario (then run in this process).
    Returns per-run metrics, the groups' statistics for each design, and an example VF run (the
    arrays of the first VF subject at ~100 Hz) for Fig 5.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if design not in DESIGNS:
        raise ValueError(f"design must be one of {DESIGNS}, got {design!r}")
    if int(subjects) != subjects or subjects < 4:
        raise ValueError(f"--subjects must be an integer >= 4, got {subjects}")
    if duration is not None and not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"--duration must be > 0, got {duration}")
    n = int(subjects)
    seeds = [int(seed) * 1000 + i for i in range(n)]
    perm = np.random.default_rng(seed).permutation(n)
    vf_group = sorted(int(i) for i in perm[: n // 2])  # subject indices with feedback (between design)
    need = set()
    for i in range(n):
        if design in ("within", "both"):
            need |= {(i, True), (i, False)}
        else:
            need.add((i, i in vf_group))
    example = (vf_group[0], True)
    jobs = sorted(need)
    args = [(scenario, seeds[i], vf, duration, mode, (i, vf) == example) for i, vf in jobs]
    w0 = time.perf_counter()
    results = _map(args, workers if isinstance(scenario, str) else 1, progress)
    wall = time.perf_counter() - w0
    runs = {}
    ex = None
    for (i, vf), (m, arrays) in zip(jobs, results):
        runs[(i, vf)] = m
        if arrays is not None:
            ex = arrays
    out = {"mode": mode, "design": design, "subjects": n, "seed": int(seed), "seeds": seeds,
           "duration_s": duration, "vf_group": vf_group, "wall_s": wall, "runs": [], "paper": PAPER}
    for (i, vf), m in sorted(runs.items()):
        out["runs"].append({"subject": i, "seed": seeds[i], "vf": vf} | m)
    designs = ("between", "within") if design == "both" else (design,)
    for d in designs:
        if d == "between":
            w = [runs[(i, True)] for i in vf_group]
            wo = [runs[(i, False)] for i in range(n) if i not in vf_group]
        else:
            w = [runs[(i, True)] for i in range(n)]
            wo = [runs[(i, False)] for i in range(n)]
        paired = d == "within"
        out[d] = {
            "path": group_stats([r["distance_to_path_mm"] for r in w], [r["distance_to_path_mm"] for r in wo], paired),
            "surface": group_stats([r["distance_to_surface_mm"] for r in w],
                                   [r["distance_to_surface_mm"] for r in wo], paired),
            "task_time_s": group_stats([r["task_time_s"] for r in w], [r["task_time_s"] for r in wo], paired),
            "max_force_N": float(max(r["max_force_N"] for r in w)),
        }
    out["example"] = ex
    return out


def _map(args, workers, progress):
    if workers <= 1 or len(args) == 1:
        res = []
        for k, a in enumerate(args):
            res.append(_one(a))
            if progress:
                print(f"  run {k + 1}/{len(args)}: {res[-1][0]['wall_s']:.1f} s", flush=True)
        return res
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as ex:
        futures = [ex.submit(_one, a) for a in args]
        res = []
        for k, f in enumerate(futures):
            res.append(f.result())
            if progress:
                print(f"  run {k + 1}/{len(args)}: {res[-1][0]['wall_s']:.1f} s", flush=True)
        return res


def format_table(res: dict) -> str:
    """Table I (each design) beside the paper's."""
    lines = [f"Table I: {res['subjects']} simulated subjects (seed {res['seed']}), mode {res['mode']}"
             + (f", duration {res['duration_s']:.0f} s" if res["duration_s"] else ", whole task")
             + f"; {len(res['runs'])} runs in {res['wall_s']:.0f} s"]
    P = PAPER
    for d in ("between", "within"):
        if d not in res:
            continue
        r = res[d]
        title = ("between subjects (random split %d with VF / %d without; ttest_ind)"
                 % (r["path"]["n_with"], r["path"]["n_without"]) if d == "between"
                 else "within subjects (each subject in both conditions; ttest_ind, paired ttest_rel)")
        lines.append(f"\n  {title}")
        lines.append(f"  {'':16s}{'Distance from path [mm]':>36s}{'Distance from surface [mm]':>36s}")
        lines.append(f"  {'':16s}{'w/ feedb.':>12s}{'w/o':>10s}{'paper':>14s}{'w/ feedb.':>12s}{'w/o':>10s}{'paper':>14s}")
        a, b = r["path"], r["surface"]
        pa, pb = P["path"], P["surface"]
        lines.append(f"  {'Mean':16s}{a['with_mean']:12.1f}{a['without_mean']:10.1f}{pa['with_mean']:8.1f}/{pa['without_mean']:<5.1f}"
                     f"{b['with_mean']:12.1f}{b['without_mean']:10.1f}{pb['with_mean']:8.1f}/{pb['without_mean']:<5.1f}")
        lines.append(f"  {'St.err.':16s}{a['with_sem']:12.1f}{a['without_sem']:10.1f}{pa['with_sem']:8.1f}/{pa['without_sem']:<5.1f}"
                     f"{b['with_sem']:12.1f}{b['without_sem']:10.1f}{pb['with_sem']:8.1f}/{pb['without_sem']:<5.1f}")
        lines.append(f"  {'p-value':16s}{a['p']:22.3g}{pa['p']:14.3f}{b['p']:22.3g}{pb['p']:14.3f}")
        if "p_paired" in a:
            lines.append(f"  {'p-value paired':16s}{a['p_paired']:22.3g}{'':14s}{b['p_paired']:22.3g}")
        lines.append(f"  {'Enhancement':16s}{a['enhancement_pct']:21.1f}%{pa['enhancement_pct']:13.1f}%"
                     f"{b['enhancement_pct']:21.1f}%{pb['enhancement_pct']:13.1f}%")
        tt = r["task_time_s"]
        lines.append(f"  task time: {tt['with_mean']:.1f} s with VF, {tt['without_mean']:.1f} s without "
                     f"(p {tt['p']:.2f}); paper 65.5 s / 66.0 s (p > 0.95)")
        lines.append(f"  max force with VF: {r['max_force_N']:.2f} N (paper 3.15 N)")
    return "\n".join(lines)


def plot(res: dict, out_dir: str, name: str = "fig5.png", scenario="default") -> str:
    """Fig 5: the example VF run (task samples): the trajectory seen from above (blue: tip, red:
    reference path), the distance from the surface over time, and the displayed force against the
    distance from the surface with the eq (9) curve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vf_drake.fixtures import force_magnitude
    from vf_drake.scenario import load_scenario

    ex = res.get("example")
    if ex is None:
        raise ValueError("no example run in the result")
    s = load_scenario(scenario) if isinstance(scenario, str) else scenario
    os.makedirs(out_dir, exist_ok=True)
    mm = 1e3
    task = ex["t"] >= ex.get("task_start", 0.0)
    t, tip, path = ex["t"][task], ex["tip"][task], ex["path"]
    d = np.abs(ex["distance_to_surface"][task]) * mm
    f = np.linalg.norm(ex["force"][task], axis=1)
    fig, (ax, ax1, ax2) = plt.subplots(1, 3, figsize=(15, 4.6), gridspec_kw={"width_ratios": [1.0, 1.2, 1.0]})
    ax.plot(path[:, 0] * mm, path[:, 1] * mm, "r-", lw=2, label="reference path")
    ax.plot(tip[:, 0] * mm, tip[:, 1] * mm, "b-", lw=0.7, label="user (tip)")
    ax.set_aspect("equal")
    ax.set_xlabel("x_B [mm]")
    ax.set_ylabel("y_B [mm]")
    ax.set_title("trajectory with VF, top view")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    ax1.plot(t, d, "b-", lw=0.8)
    ax1.axhline(s.virtual_fixture.d_f * mm, color="k", ls=":", lw=1, label="d_F")
    ax1.set_xlabel("t [s]")
    ax1.set_ylabel("distance from the surface [mm]")
    ax1.set_title(f"distance from the surface (mean {d.mean():.1f} mm)")
    ax1.legend(fontsize=8)
    ax1.grid(True, alpha=0.3)
    ax2.plot(d, f, ".", ms=2, color="tab:blue", alpha=0.5, label="displayed force (run)")
    dd = np.linspace(0, max(d.max(), 1.0) * 1.05, 400)
    vf = s.virtual_fixture
    ax2.plot(dd, force_magnitude(dd / mm, vf.f_max, vf.d_f), "k-", lw=1.5,
             label=f"eq (9), F_m {vf.f_max:g} N, d_F {vf.d_f * mm:g} mm")
    ax2.set_xlabel("distance from the surface [mm]")
    ax2.set_ylabel("force [N]")
    ax2.set_title(f"force vs distance (max {f.max():.2f} N; paper 3.15 N)")
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=8)
    fig.suptitle(f"Fig 5: mode {res['mode']}, subject seed {res['seeds'][res['vf_group'][0]]}", fontsize=10)
    fig.tight_layout()
    out = os.path.join(out_dir, name)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


# ------------------------------------------------------------------------------------------------
# Command line (`vf-drake study`)


def add_arguments(p) -> None:
    p.add_argument("--scenario", default="default", metavar="NAME|FILE")
    p.add_argument("--subjects", type=int, default=12, help="simulated subjects (default 12, as the paper)")
    p.add_argument("--seed", type=int, default=0, help="study seed: subjects' seeds and the random split")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="simulated time per run [s] (default: the whole task, ~70 s)")
    p.add_argument("--fast", action="store_true",
                   help="ideal-slave numpy loop (surgeon + fixture, no robot): seconds per run instead of "
                   "~70 s on the real diagram")
    p.add_argument("--design", choices=DESIGNS, default="both",
                   help="between (the paper's random split), within (each subject both), both (default)")
    p.add_argument("--workers", type=int, default=2, help="parallel processes (default 2)")
    p.add_argument("--plot", default=None, metavar="DIR", help="write fig5.png to DIR")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON line (last)")


def run(args) -> dict:
    if args.workers < 1:
        raise ValueError("--workers must be >= 1")
    res = study(args.scenario, args.subjects, args.seed, args.duration, "fast" if args.fast else "diagram",
                args.design, args.workers, progress=True)
    print(format_table(res))
    if args.plot:
        print(f"figure: {plot(res, args.plot, scenario=args.scenario)}")
    res.pop("example", None)
    return res
