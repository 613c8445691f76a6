"""Table I / Fig 5: the user study rerun with simulated surgeons (vf_drake.surgeon, seeds = subjects).

The paper (Sects. IV-V) enrolled 12 subjects, randomly split into 6 without force feedback and 6
with the virtual fixture (F_m = 4 N, d_F = 40 mm), who followed a path drawn on the tissue; it
reports per group the mean distance of the tip from the path and from the surface, their standard
error, the p-value and the enhancement, the task time and the maximum force.

    res = study(load_scenario("default"), subjects=12, seed=0, mode="fast")
    print(format_table(res))

Designs: "between" (the paper's: the subjects randomly split in two halves, numpy
default_rng(seed).permutation, Student's t, Welch's t and the exact Mann-Whitney U side by side, `two_sample_p`) and
"within" (every subject in both conditions; the same three tests on the two groups of runs, and
the paired t-test scipy.stats.ttest_rel beside them). "both" reports the two from the same runs (the between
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

Tests and power. The paper's p-values are not all one test's: put through `paper_p_values`, its
own means and standard errors give p = 0.26 with Student's or Welch's t for the path (the paper:
0.065, which is the exact Mann-Whitney p at U = 6, 0.0649) and 0.0185 with Welch's t for the surface
(the paper: 0.019; Student's t gives 0.0097). Every group statistic therefore carries the three
(`two_sample_p`). `power_analysis` estimates, from a pool of simulated subjects' runs, the
probability that a 6 + 6 study reaches p < 0.05 and the subjects per group needed for 80 % power.
The surgeon model's task time is given (the paper's 66 s) and its perception and yield parameters
are calibrated on Table I's means and standard errors (`model_inputs`, vf_drake.surgeon): those are
inputs, the distances and p-values results.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from vf_drake.experiments.engine import run_many
from vf_drake.experiments.runs import (  # noqa: F401 - the run's functions, re-exported for the study's users
    FAST_RATE_HZ,
    METRICS,
    MODES,
    RunSpec,
    run_diagram,
    run_fast,
    run_metrics,
    task_time,
)
from vf_drake.fixtures import force_magnitude
from vf_drake.scenario import load_scenario


# The fields of a study's per-run rows beside subject, seed and vf (wall_s: the run's wall time).
RUN_FIELDS = METRICS + ("subject_task_time_s", "ik_failures", "joint_limit_excess_deg",
                        "joint_limit_samples_beyond", "wall_s")

# Table I of the paper (mm), and Sect. V's task times and maximum force.
PAPER = {
    "path": {"with_mean": 13.0, "without_mean": 21.0, "with_sem": 5.5, "without_sem": 3.8, "p": 0.065,
             "enhancement_pct": 61.1},
    "surface": {"with_mean": 6.9, "without_mean": 19.0, "with_sem": 1.2, "without_sem": 3.6, "p": 0.019,
                "enhancement_pct": 175.7},
    "task_time_s": {"with": 65.5, "without": 66.0, "p": 0.95},
    "max_force_N": 3.15,
}
# The surgeon model's parameters calibrated on the paper's Table I (means and standard errors).
CALIBRATED = ("depth_bias", "depth_bias_spread", "depth_std", "depth_scale_spread", "lateral_std",
              "lateral_scale_spread", "yield_rate", "yield_tau")
DESIGNS = ("between", "within", "both")


# ------------------------------------------------------------------------------------------------
# Statistics


def enhancement(with_mean: float, without_mean: float) -> float:
    """The paper's enhancement [%]: (without - with) / with x 100 (nan when with is 0)."""
    if with_mean == 0:
        return float("nan")
    return 100.0 * (without_mean - with_mean) / with_mean


TESTS = ("student", "welch", "mannwhitney")
TEST_NAMES = {"student": "Student's t", "welch": "Welch's t", "mannwhitney": "Mann-Whitney U (exact)"}


def two_sample_p(a, b, axis: int = -1) -> dict:
    """Two-sided p-values of the three tests of Table I on samples a, b (along `axis`, so a batch of
    replicates (R, n) is tested at once): Student's t (scipy.stats.ttest_ind), Welch's t
    (equal_var=False) and the exact Mann-Whitney U (mannwhitneyu, method="exact").

    Two constant samples of the same value have no test (every p nan, scipy not called: its moment
    calculation would lose all precision); e.g. the task times of runs cut by `duration`."""
    from scipy import stats

    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.ndim == b.ndim == 1 and np.ptp(a) == 0 and np.ptp(b) == 0 and a[0] == b[0]:
        return {t: float("nan") for t in TESTS}
    return {"student": stats.ttest_ind(a, b, axis=axis).pvalue,
            "welch": stats.ttest_ind(a, b, axis=axis, equal_var=False).pvalue,
            "mannwhitney": stats.mannwhitneyu(a, b, axis=axis, method="exact").pvalue}


def group_stats(with_values, without_values, paired: bool = False) -> dict:
    """Mean, standard error (std ddof=1 / sqrt(n)), the three two-sided p-values (`two_sample_p`:
    p_student, p_welch, p_mannwhitney, with U the Mann-Whitney statistic of the with-VF group;
    `p` is Student's, as before) and the enhancement.

    paired: also the paired t-test (scipy.stats.ttest_rel), the two arrays in subject order.
    """
    from scipy import stats

    a = np.asarray(with_values, dtype=float)
    b = np.asarray(without_values, dtype=float)
    if a.size < 2 or b.size < 2:
        raise ValueError("each group needs at least 2 values")
    p = two_sample_p(a, b)
    out = {
        "with_mean": float(a.mean()), "without_mean": float(b.mean()),
        "with_sem": float(a.std(ddof=1) / math.sqrt(a.size)),
        "without_sem": float(b.std(ddof=1) / math.sqrt(b.size)),
        "p": float(p["student"]), "p_student": float(p["student"]), "p_welch": float(p["welch"]),
        "p_mannwhitney": float(p["mannwhitney"]),
        "U": float(stats.mannwhitneyu(a, b, method="exact").statistic),
        "enhancement_pct": enhancement(float(a.mean()), float(b.mean())),
        "n_with": int(a.size), "n_without": int(b.size),
    }
    if paired:
        out["p_paired"] = float(stats.ttest_rel(a, b).pvalue)
    return out


def mannwhitney_exact_p(U: int, n1: int, n2: int) -> float:
    """The exact two-sided Mann-Whitney p-value of statistic U for groups of n1 and n2 without ties
    (scipy's exact distribution, on two samples arranged to have that U)."""
    from scipy import stats

    if not (0 <= U <= n1 * n2) or int(U) != U:
        raise ValueError(f"U must be an integer in [0, {n1 * n2}], got {U}")
    # x_i just above k_i of the y's 0 .. n2-1, with sum k_i = U (the largest x's first)
    k, left = np.zeros(n1), int(U)
    for i in range(n1 - 1, -1, -1):
        k[i] = min(left, n2)
        left -= k[i]
    x = k - 0.5 + 1e-3 * np.arange(n1)
    y = np.arange(n2, dtype=float)
    return float(stats.mannwhitneyu(x, y, method="exact").pvalue)


def paper_p_values(paper: dict = PAPER, n: int = 6) -> dict:
    """Which test gives the paper's Table I p-values from its own numbers (n subjects a group).

    For each indicator: Student's and Welch's t from the means and standard errors
    (scipy.stats.ttest_ind_from_stats, sd = sem sqrt(n)), with the range of p over the rounding of
    the paper's one-decimal means and standard errors (+-0.05, the 16 corners); and the exact
    Mann-Whitney p-values the design allows (U = 0 .. n^2/2): the U whose p is nearest the paper's.
    `fits` lists the tests that give the paper's p: a t-test when the paper's p (+-0.0005, its own
    rounding) meets its range, the Mann-Whitney test when its p at that U rounds to the paper's."""
    import itertools

    from scipy import stats

    out = {}
    for k in ("path", "surface"):
        P = paper[k]
        r = {"paper_p": P["p"]}
        fits = []
        for name, eq in (("student", True), ("welch", False)):
            def p_of(ma, sa, mb, sb):
                return float(stats.ttest_ind_from_stats(ma, sa * math.sqrt(n), n, mb, sb * math.sqrt(n), n,
                                                        equal_var=eq).pvalue)

            r[name] = p_of(P["with_mean"], P["with_sem"], P["without_mean"], P["without_sem"])
            corners = [p_of(P["with_mean"] + d[0], P["with_sem"] + d[1], P["without_mean"] + d[2],
                            P["without_sem"] + d[3]) for d in itertools.product((-0.05, 0.05), repeat=4)]
            r[name + "_range"] = [min(corners), max(corners)]
            if min(corners) <= P["p"] + 0.0005 and P["p"] - 0.0005 <= max(corners):
                fits.append(name)
        exact = {U: mannwhitney_exact_p(U, n, n) for U in range(n * n // 2 + 1)}
        U = min(exact, key=lambda u: abs(exact[u] - P["p"]))
        r["mannwhitney_U"] = U
        r["mannwhitney"] = exact[U]
        if round(exact[U], 3) == round(P["p"], 3):
            fits.append("mannwhitney")
        r["fits"] = fits
        out[k] = r
    return out


def smoothed_bootstrap(x, shape, rng) -> np.ndarray:
    """Draws of `shape` from the pool x by the shrunk smoothed bootstrap (Silverman 1986, 6.4.1):
    a pool value drawn with replacement plus Gaussian kernel noise of Silverman's bandwidth
    h = 0.9 min(sd, IQR / 1.34) n^-1/5, shrunk towards the pool mean by 1 / sqrt(1 + h^2 / s0^2)
    (s0 the pool's standard deviation, ddof 0) so that the draws keep the pool's mean and variance,
    as the plain bootstrap does.

    A plain bootstrap repeats a subject's exact value: with a pool of 12 subjects, a replicate of 3
    often holds one value three times (a group of zero variance: no t statistic) and ties (the
    Mann-Whitney U is then not exact). Two simulated subjects never give the same distance."""
    x = np.asarray(x, dtype=float)
    mean, sd = x.mean(), x.std(ddof=1)
    iqr = np.subtract(*np.percentile(x, [75, 25]))
    spread = min(sd, iqr / 1.34) if iqr > 0 else sd
    h = 0.9 * spread * x.size ** -0.2
    draw = rng.choice(x, shape) + h * rng.standard_normal(shape)
    s0 = x.std()
    if s0 == 0:
        return draw
    return mean + (draw - mean) / math.sqrt(1.0 + (h / s0) ** 2)


def power_analysis(with_values, without_values, n_per_group: int = 6, replicates: int = 2000,
                   alpha: float = 0.05, target: float = 0.8, n_max: int = 40, seed: int = 0) -> dict:
    """Power of the between-subjects design from a pool of simulated subjects' runs.

    Each replicate of the study draws n new subjects' values with VF and n without from the pool
    (with_values, without_values: one value per simulated subject and condition) by the shrunk
    smoothed bootstrap (`smoothed_bootstrap`) and applies the three tests (`two_sample_p`). Power:
    the fraction of replicates with p < alpha.
    Returns the power at n_per_group (the paper's 6 + 6), the power curve for n = 3 .. n_max and the
    smallest n per group reaching `target` (None when not within n_max), for each test."""
    a = np.asarray(with_values, dtype=float)
    b = np.asarray(without_values, dtype=float)
    if a.size < 2 or b.size < 2:
        raise ValueError("the pool needs at least 2 subjects in each condition")
    if int(replicates) != replicates or replicates < 10:
        raise ValueError(f"replicates must be an integer >= 10, got {replicates}")
    rng = np.random.default_rng(seed)
    ns = sorted(set(range(3, int(n_max) + 1)) | {int(n_per_group)})
    curve = {}
    for n in ns:
        shape = (int(replicates), n)
        p = two_sample_p(smoothed_bootstrap(a, shape, rng), smoothed_bootstrap(b, shape, rng), axis=1)
        curve[n] = {t: float(np.mean(p[t] < alpha)) for t in TESTS}
    needed = {t: next((n for n in ns if curve[n][t] >= target), None) for t in TESTS}
    return {"pool_with": int(a.size), "pool_without": int(b.size), "replicates": int(replicates),
            "alpha": alpha, "target": target, "n_per_group": int(n_per_group),
            "power": curve[int(n_per_group)], "n_for_target": needed,
            "curve": [{"n": n} | curve[n] for n in ns]}


# ------------------------------------------------------------------------------------------------
# The study


def study(scenario="default", subjects: int = 12, seed: int = 0, duration: float | None = None,
          mode: str = "fast", design: str = "both", workers: int | None = None, scheduler: str | None = None,
          progress: bool = False, power_replicates: int = 2000) -> dict:
    """Table I with `subjects` simulated surgeons (surgeon seeds seed*1000 + 0..subjects-1).

    scenario: a name, a YAML file or a Scenario. The runs go to the engine
    (vf_drake.experiments.engine.run_many): the Dask cluster at `scheduler`, else an embedded
    LocalCluster of `workers` processes (default one per core), or this process with workers=1;
    the figures are the same for the same seeds. Returns the per-run rows (`runs`; a run that
    failed is listed in `failed` with its error and left out of the statistics), the groups'
    statistics for each design (the three p-values), the power analysis (`power_analysis` on the
    pool of runs: every subject in each condition with the within design, the two groups otherwise;
    power_replicates = 0 skips it), the paper's own numbers through the three tests
    (`paper_p_values`), the model's calibrated and given inputs, and an example VF run (the arrays
    of the first VF subject at ~100 Hz) for Fig 5.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if design not in DESIGNS:
        raise ValueError(f"design must be one of {DESIGNS}, got {design!r}")
    if int(subjects) != subjects or subjects < 4:
        raise ValueError(f"--subjects must be an integer >= 4, got {subjects}")
    if duration is not None and not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"--duration must be > 0, got {duration}")
    if workers is not None and workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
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
    jobs = sorted(need)
    if isinstance(scenario, str):
        where = {"scenario": scenario}
    else:  # a Scenario object travels to the workers as its YAML document
        from pydrake.common.yaml import yaml_dump_typed

        where = {"scenario": None, "scenario_data": yaml_dump_typed(scenario)}
    specs = [RunSpec(**where, seed=seeds[i], vf=vf, mode=mode, duration=duration, subject=i) for i, vf in jobs]
    example = specs[jobs.index((vf_group[0], True))]
    w0 = time.perf_counter()
    rows = run_many(specs, scheduler=scheduler, workers=workers, progress=progress, keep={example.key})
    wall = time.perf_counter() - w0
    out = {"mode": mode, "design": design, "subjects": n, "seed": int(seed), "seeds": seeds,
           "duration_s": duration, "vf_group": vf_group, "wall_s": wall, "runs": [], "failed": [], "paper": PAPER,
           "example": rows[specs.index(example)].pop("arrays", None)}
    runs = {}
    for (i, vf), row in zip(jobs, rows):
        r = {"subject": i, "seed": seeds[i], "vf": vf} | {k: row[k] for k in RUN_FIELDS}
        out["runs"].append(r)
        if row["error"] is None:
            runs[(i, vf)] = r
        else:
            out["failed"].append(r | {"error": row["error"]})
    designs = ("between", "within") if design == "both" else (design,)
    for d in designs:
        if d == "between":
            pairs = [(i, True) for i in vf_group], [(i, False) for i in range(n) if i not in vf_group]
        else:
            pairs = [(i, True) for i in range(n)], [(i, False) for i in range(n)]
        paired = d == "within"
        if paired:  # subjects with both runs
            ok = [i for i in range(n) if (i, True) in runs and (i, False) in runs]
            pairs = [(i, True) for i in ok], [(i, False) for i in ok]
        w = [runs[k] for k in pairs[0] if k in runs]
        wo = [runs[k] for k in pairs[1] if k in runs]
        if len(w) < 2 or len(wo) < 2:
            first = out["failed"][0] if out["failed"] else None
            raise ValueError(f"{d} design: {len(w)} runs with VF and {len(wo)} without succeeded (each group needs "
                             f"at least 2); {len(out['failed'])} of {len(out['runs'])} runs failed"
                             + (f", the first (subject {first['subject']}, {'VF' if first['vf'] else 'no VF'}): "
                                f"{first['error']}" if first else ""))
        out[d] = {
            "path": group_stats([r["distance_to_path_mm"] for r in w], [r["distance_to_path_mm"] for r in wo], paired),
            "surface": group_stats([r["distance_to_surface_mm"] for r in w],
                                   [r["distance_to_surface_mm"] for r in wo], paired),
            "task_time_s": group_stats([r["task_time_s"] for r in w], [r["task_time_s"] for r in wo], paired),
            "max_force_N": float(max(r["max_force_N"] for r in w)),
        }
    out["paper_tests"] = paper_p_values()
    out["inputs"] = model_inputs(scenario)
    if power_replicates:
        pool = "within" if "within" in out else "between"
        if pool == "within":
            keys = [(i, True) for i in range(n)], [(i, False) for i in range(n)]
        else:
            keys = [(i, True) for i in vf_group], [(i, False) for i in range(n) if i not in vf_group]
        w = [runs[k] for k in keys[0] if k in runs]
        wo = [runs[k] for k in keys[1] if k in runs]
        out["power"] = {"pool": pool} | {
            k: power_analysis([r[key] for r in w], [r[key] for r in wo], replicates=power_replicates, seed=seed)
            for k, key in (("path", "distance_to_path_mm"), ("surface", "distance_to_surface_mm"))}
    return out


def model_inputs(scenario) -> dict:
    """The surgeon model's inputs that Table I must not show as results: given by the paper or
    calibrated on its Table I (vf_drake.surgeon's table), with their values."""
    c = (load_scenario(scenario) if isinstance(scenario, str) else scenario).master.surgeon
    return {
        "given": {"task_time_s": c.task_time, "f_max_N": 4.0, "d_f_m": 0.04, "subjects": 12},
        "calibrated": {k: getattr(c, k) for k in CALIBRATED},
    }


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
        tests = ", ".join(TEST_NAMES[t] for t in TESTS)
        title = ("between subjects (random split %d with VF / %d without; %s)"
                 % (r["path"]["n_with"], r["path"]["n_without"], tests) if d == "between"
                 else f"within subjects (each subject in both conditions; {tests}, and the paired t-test)")
        lines.append(f"\n  {title}")
        lines.append(f"  {'':16s}{'Distance from path [mm]':>36s}{'Distance from surface [mm]':>36s}")
        lines.append(f"  {'':16s}{'w/ feedb.':>12s}{'w/o':>10s}{'paper':>14s}{'w/ feedb.':>12s}{'w/o':>10s}{'paper':>14s}")
        a, b = r["path"], r["surface"]
        pa, pb = P["path"], P["surface"]
        lines.append(f"  {'Mean':16s}{a['with_mean']:12.1f}{a['without_mean']:10.1f}{pa['with_mean']:8.1f}/{pa['without_mean']:<5.1f}"
                     f"{b['with_mean']:12.1f}{b['without_mean']:10.1f}{pb['with_mean']:8.1f}/{pb['without_mean']:<5.1f}")
        lines.append(f"  {'St.err.':16s}{a['with_sem']:12.1f}{a['without_sem']:10.1f}{pa['with_sem']:8.1f}/{pa['without_sem']:<5.1f}"
                     f"{b['with_sem']:12.1f}{b['without_sem']:10.1f}{pb['with_sem']:8.1f}/{pb['without_sem']:<5.1f}")
        for t in TESTS:
            lines.append(f"  {'p ' + TEST_NAMES[t]:28s}{a['p_' + t]:10.3g}{pa['p'] if t == 'mannwhitney' else '':>14}"
                         f"{b['p_' + t]:22.3g}{pb['p'] if t == 'welch' else '':>14}")
        if "p_paired" in a:
            lines.append(f"  {'p-value paired':16s}{a['p_paired']:22.3g}{'':14s}{b['p_paired']:22.3g}")
        lines.append(f"  {'Enhancement':16s}{a['enhancement_pct']:21.1f}%{pa['enhancement_pct']:13.1f}%"
                     f"{b['enhancement_pct']:21.1f}%{pb['enhancement_pct']:13.1f}%")
        tt = r["task_time_s"]
        lines.append(f"  task time (the surgeon model's task time is an input, {res['inputs']['given']['task_time_s']:g} s): "
                     f"{tt['with_mean']:.1f} s with VF, {tt['without_mean']:.1f} s without "
                     f"(p Student {tt['p']:.2f}); paper 65.5 s / 66.0 s (p > 0.95)")
        lines.append(f"  max force with VF: {r['max_force_N']:.2f} N (paper 3.15 N)")
    ex = [r for r in res["runs"] if r.get("joint_limit_excess_deg") is not None]
    if ex:
        worst = max(ex, key=lambda r: r["joint_limit_excess_deg"])
        lines.append(f"\n  measured arm within its joint limits in {sum(r['joint_limit_samples_beyond'] == 0 for r in ex)} "
                     f"of {len(ex)} runs; largest excess {worst['joint_limit_excess_deg']:+.3f} deg (subject "
                     f"{worst['subject']}, {'VF' if worst['vf'] else 'no VF'}; negative: the closest approach)")
    pt = res.get("paper_tests")
    if pt:
        lines.append("\n  the paper's own numbers (6 + 6): " + "; ".join(
            f"{k} p {v['paper_p']}: Student {v['student']:.3f}, Welch {v['welch']:.4f}, exact Mann-Whitney "
            f"{v['mannwhitney']:.4f} at U = {v['mannwhitney_U']} (fits: {', '.join(v['fits']) or 'none'})"
            for k, v in pt.items()))
    pw = res.get("power")
    if pw:
        lines.append(f"  power (p < 0.05), {res['power']['path']['replicates']} replicates of 6 + 6 subjects drawn "
                     f"from the {pw['pool']} pool ({pw['path']['pool_with']} + {pw['path']['pool_without']} runs):")
        for k in ("path", "surface"):
            p = pw[k]
            lines.append(f"    {k:8s} " + ", ".join(
                f"{TEST_NAMES[t]} {p['power'][t]:.0%} (80 % at n = {p['n_for_target'][t] or '>' + str(p['curve'][-1]['n'])})"
                for t in TESTS))
    inp = res.get("inputs")
    if inp:
        lines.append("  inputs, not results: given " + ", ".join(f"{k} {v:g}" for k, v in inp["given"].items())
                     + "; calibrated on Table I " + ", ".join(f"{k} {v:g}" for k, v in inp["calibrated"].items()))
    return "\n".join(lines)


def plot(res: dict, out_dir: str, name: str = "fig5.png", scenario="default") -> str:
    """Fig 5: the example VF run (task samples): the trajectory seen from above (blue: tip, red:
    reference path), the distance from the surface over time, and the displayed force against the
    distance from the surface with the eq (9) curve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
# `vf-drake study` (its options are declared in vf_drake/cli.py)


def run(*, scenario: str = "default", subjects: int = 12, seed: int = 0, duration: float | None = None,
        fast: bool = False, design: str = "both", workers: int | None = None,
        scheduler: str | None = None, power_replicates: int = 2000, plot_dir: str | None = None) -> dict:
    """Table I for the scenario (name or file), printed beside the paper's (see `study`; fast: the
    ideal-slave loop; power_replicates: of the 6 + 6 study for the power analysis, 0: none);
    plot_dir: write fig5.png there."""
    res = study(scenario, subjects, seed, duration, "fast" if fast else "diagram", design,
                workers=workers, scheduler=scheduler, progress=True, power_replicates=power_replicates)
    if res["failed"]:
        print(f"{len(res['failed'])} of {len(res['runs'])} runs failed (left out of the statistics):")
        for r in res["failed"]:
            print(f"  subject {r['subject']} seed {r['seed']} {'VF' if r['vf'] else 'no VF'}: {r['error']}")
    print(format_table(res))
    if plot_dir:
        print(f"figure: {plot(res, plot_dir, scenario=scenario)}")
    res.pop("example", None)
    return res
