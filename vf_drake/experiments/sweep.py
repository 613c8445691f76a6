"""Parameter sweeps: a grid (or a list) of scenario overrides x simulated subjects x conditions.

    res = sweep("sweep.yaml", "runs.parquet", scheduler=None, workers=None)

The SPEC (YAML; every field but the overrides has a default):

    scenario: default              # the base scenario: a name or a YAML file
    mode: fast                     # fast (ideal slave) or diagram (the real teleoperation diagram)
    duration: null                 # simulated seconds per run (null: the whole task)
    subjects: 12                   # simulated subjects: surgeon seeds seed * 1000 + 0..subjects-1
    seed: 0
    conditions: [vf, no_vf]        # the virtual fixture on and/or off
    grid:                          # scenario fields by their YAML path: every combination
      virtual_fixture.f_max: [2.0, 3.0, 4.0, 5.0]
      virtual_fixture.d_f: [0.02, 0.04, 0.06, 0.08]
    # or, instead of grid, a list of override sets (one grid point each):
    # points: [{ik.cost: min_space}, {ik.cost: joint_velocity, ik.params.eps_theta: 0.1}]

Every subject runs in every condition at every point (a within-subjects design, as the study's
"within": the same seeds everywhere). Without the fixture, its own fields (virtual_fixture.*) do
not enter a run: points that differ only in them share their no-VF runs, which run once (their
row is repeated at each point). Errors name the field (`grid.virtual_fixture.fmax: ...`).

Outputs, beside each other:
  OUT (.parquet through pyarrow, or .csv)  the tidy table: one row per point x subject x
                                           condition (the run function's row,
                                           vf_drake.experiments.runs, with the point's overrides
                                           and `point`, the grid point's index)
  OUT.partial.jsonl                        the journal: one line per finished run, appended as the
                                           runs finish and removed once OUT is written. A sweep
                                           started again on the same OUT skips every run already
                                           in OUT or in the journal (the run key), except failed
                                           runs, which are run again.
  <OUT stem>.summary.csv                   per grid point and metric: the mean, standard error and
                                           count per condition, the two-sided t-test p-value
                                           between the conditions and the paired one
                                           (vf_drake.experiments.study.group_stats), the enhancement
  <OUT stem>.png                           each metric against each swept parameter, mean and 95 %
                                           confidence band (t distribution over the subjects) per
                                           condition; one line per value of the other swept
                                           parameters when there are few, else their average
"""

from __future__ import annotations

import itertools
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vf_drake.experiments.engine import run_many
from vf_drake.experiments.runs import METRICS, MODES, RunSpec, check_override_path, scenario_with
from vf_drake.experiments.study import group_stats


CONDITIONS = {"vf": True, "no_vf": False}
# The fields of eq (9) and its display (F_m, d_F, force_scale): with the fixture off they do not
# enter a run (no force reaches the master, in both modes).
FIXTURE_FIELDS = "virtual_fixture."
SPEC_FIELDS = ("scenario", "mode", "duration", "subjects", "seed", "conditions", "grid", "points")
TABLE_EXTENSIONS = (".parquet", ".csv")


@dataclass
class SweepSpec:
    """A validated SPEC (module docstring); `points` is the list of override sets, the grid expanded."""

    scenario: str = "default"
    mode: str = "fast"
    duration: float | None = None
    subjects: int = 12
    seed: int = 0
    conditions: list[str] = field(default_factory=lambda: ["vf", "no_vf"])
    points: list[dict] = field(default_factory=lambda: [{}])
    swept: list[str] = field(default_factory=list)  # the override paths, in the SPEC's order

    def specs(self) -> list[tuple[int, RunSpec]]:
        """(point index, RunSpec) of every row: points x subjects x conditions. Without the fixture
        its own fields (FIXTURE_FIELDS) do not enter the run, so they are left out of a no-VF run:
        points that differ only in them share their no-VF runs (same run key, run once)."""
        out = []
        for k, overrides in enumerate(self.points):
            for i in range(self.subjects):
                for c in self.conditions:
                    vf = CONDITIONS[c]
                    used = overrides if vf else {p: v for p, v in overrides.items() if not p.startswith(FIXTURE_FIELDS)}
                    out.append((k, RunSpec(self.scenario, used, seed=self.seed * 1000 + i, vf=vf,
                                           mode=self.mode, duration=self.duration, subject=i)))
        return out


def _number(name, v, integer=False, low=None):
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    if ok and integer:
        ok = float(v).is_integer()
    if ok and low is not None:
        ok = v >= low
    if not ok:
        kind = "an integer" if integer else "a finite number"
        raise ValueError(f"sweep spec: {name} must be {kind}" + (f" >= {low}" if low is not None else "")
                         + f", got {v!r}")
    return int(v) if integer else float(v)


def load_spec(source=None, *, data: str | None = None, fast: bool = False) -> SweepSpec:
    """Read and validate a SPEC from a YAML file (or the YAML string `data`); fast: mode "fast".
    Raises ValueError naming the field."""
    import yaml

    try:
        if data is None:
            with open(source) as f:
                raw = yaml.safe_load(f)
        else:
            raw = yaml.safe_load(data)
    except OSError as e:
        raise ValueError(f"sweep spec {source}: {e.strerror}") from e
    except yaml.YAMLError as e:
        raise ValueError(f"sweep spec: not YAML: {e}") from e
    raw = {} if raw is None else raw
    if not isinstance(raw, dict):
        raise ValueError("sweep spec: a mapping of fields expected")
    unknown = [k for k in raw if k not in SPEC_FIELDS]
    if unknown:
        raise ValueError(f"sweep spec: unknown field {unknown[0]!r} (fields: {', '.join(SPEC_FIELDS)})")
    spec = SweepSpec()
    if "scenario" in raw:
        if not isinstance(raw["scenario"], str):
            raise ValueError(f"sweep spec: scenario must be a name or a YAML file, got {raw['scenario']!r}")
        spec.scenario = raw["scenario"]
        if source is not None and not os.path.isabs(spec.scenario) and spec.scenario.endswith((".yaml", ".yml")):
            beside = Path(source).parent / spec.scenario  # a scenario file relative to the SPEC
            spec.scenario = str(beside) if beside.is_file() else spec.scenario
    spec.mode = "fast" if fast else raw.get("mode", spec.mode)
    if spec.mode not in MODES:
        raise ValueError(f"sweep spec: mode must be one of {MODES}, got {spec.mode!r}")
    if raw.get("duration") is not None:
        spec.duration = _number("duration", raw["duration"])
        if spec.duration <= 0:
            raise ValueError(f"sweep spec: duration must be > 0, got {raw['duration']!r}")
    spec.subjects = _number("subjects", raw.get("subjects", spec.subjects), integer=True, low=1)
    spec.seed = _number("seed", raw.get("seed", spec.seed), integer=True, low=0)
    conditions = raw.get("conditions", spec.conditions)
    if not isinstance(conditions, list) or not conditions or any(c not in CONDITIONS for c in conditions) \
            or len(set(conditions)) != len(conditions):
        raise ValueError(f"sweep spec: conditions must be a list of distinct {list(CONDITIONS)}, got {conditions!r}")
    spec.conditions = list(conditions)
    try:
        scenario_with(spec.scenario)
    except ValueError as e:
        raise ValueError(f"sweep spec: scenario: {e}") from e
    if "grid" in raw and "points" in raw:
        raise ValueError("sweep spec: grid and points: give one of them")
    if "grid" in raw:
        grid = raw["grid"]
        if not isinstance(grid, dict) or not grid:
            raise ValueError("sweep spec: grid must map scenario fields (YAML paths) to lists of values")
        for path, values in grid.items():
            if not isinstance(values, list) or not values:
                raise ValueError(f"sweep spec: grid.{path} must be a non-empty list of values, got {values!r}")
        spec.swept = list(grid)
        spec.points = [dict(zip(grid, combo)) for combo in itertools.product(*grid.values())]
    elif "points" in raw:
        points = raw["points"]
        if not isinstance(points, list) or not points or not all(isinstance(p, dict) for p in points):
            raise ValueError("sweep spec: points must be a non-empty list of mappings {YAML path: value}")
        spec.points = [dict(p) for p in points]
        spec.swept = list(dict.fromkeys(k for p in points for k in p))
    for k, overrides in enumerate(spec.points):  # every point is a valid scenario
        try:
            scenario_with(spec.scenario, overrides)
        except ValueError as e:
            bad = next((p for p in overrides if _bad_path(p)), None)
            grid = "grid" in raw
            name = (f"grid.{bad}" if grid else f"points[{k}].{bad}") if bad else \
                (f"grid point {overrides}" if grid else f"points[{k}]")
            raise ValueError(f"sweep spec: {name}: {e}") from e
    return spec


def _bad_path(path) -> bool:

    try:
        check_override_path(path)
    except ValueError:
        return True
    return False


# ------------------------------------------------------------------------------------------------
# The table, its journal, the summary and the plot


def _table_format(out) -> str:
    ext = Path(out).suffix.lower()
    if ext not in TABLE_EXTENSIONS:
        raise ValueError(f"--out {out}: the table is Parquet (.parquet) or CSV (.csv), by its extension")
    return ext[1:]


def journal_path(out) -> Path:
    return Path(str(out) + ".partial.jsonl")


def read_rows(out) -> list[dict]:
    """The rows of a table OUT (if it exists) and of its journal (lines cut by a kill are skipped)."""
    import pandas as pd

    rows = []
    out = Path(out)
    if out.exists():
        df = pd.read_parquet(out) if _table_format(out) == "parquet" else pd.read_csv(out)
        rows = [{k: _plain(v) for k, v in r.items()} for r in df.to_dict("records")]
        for r in rows:  # a CSV reads an empty error back as NaN
            r["error"] = r["error"] if isinstance(r.get("error"), str) else None
    j = journal_path(out)
    if j.exists():
        for line in j.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                pass  # the last line of a journal cut mid-write
    return rows


def _plain(v):
    """A table cell as the run function wrote it: None for missing, Python scalars."""
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, float) and math.isnan(v):
        return float("nan")
    return None if v is None or (not isinstance(v, (list, str)) and _isna(v)) else v


def _isna(v) -> bool:
    import pandas as pd

    try:
        return bool(pd.isna(v))
    except (TypeError, ValueError):
        return False


def write_table(rows, out) -> None:
    """The tidy table of `rows` to OUT (Parquet or CSV by extension), written atomically."""
    import pandas as pd

    out = Path(out)
    df = pd.DataFrame(rows)
    for c in df.columns:  # an error column of all None, an ik_failures of fast mode: nullable types
        if df[c].map(lambda v: isinstance(v, (list, tuple))).any():
            df[c] = df[c].map(json.dumps) if _table_format(out) == "csv" else df[c]
    tmp = out.with_name(out.name + ".tmp")
    if _table_format(out) == "parquet":
        df.to_parquet(tmp, index=False)
    else:
        df.to_csv(tmp, index=False)
    os.replace(tmp, out)


def summarize(rows, swept) -> list[dict]:
    """Per grid point and metric: per condition the mean, standard error and count, and between the
    conditions (subjects in both) study.group_stats' p-values and enhancement."""

    by_point: dict[int, list[dict]] = {}
    for r in rows:
        if r.get("error") is None:
            by_point.setdefault(int(r["point"]), []).append(r)
    out = []
    for k in sorted(by_point):
        runs = by_point[k]
        head = {"point": k} | {p: runs[0].get(p) for p in swept}
        for m in METRICS:
            vals = {c: {r["subject"]: r[m] for r in runs if bool(r["vf"]) == v} for c, v in CONDITIONS.items()}
            row = dict(head, metric=m)
            for c, d in vals.items():
                a = np.asarray(list(d.values()), float)
                row[f"{c}_n"] = int(a.size)
                row[f"{c}_mean"] = float(a.mean()) if a.size else float("nan")
                row[f"{c}_sem"] = float(a.std(ddof=1) / math.sqrt(a.size)) if a.size > 1 else float("nan")
            both = sorted(set(vals["vf"]) & set(vals["no_vf"]))
            if len(both) >= 2:
                g = group_stats([vals["vf"][i] for i in both], [vals["no_vf"][i] for i in both], paired=True)
                row |= {key: v for key, v in g.items()
                        if not key.startswith(("with_", "without_", "n_with", "n_without"))}
            out.append(row)
    return out


def plot(rows, swept, path, conditions=tuple(CONDITIONS)) -> str:
    """Each metric (rows of panels) against each swept parameter (columns): per condition the mean
    over the subjects and its 95 % confidence band (t distribution), one line per value of the
    other swept parameters when there are at most 5 combinations, else over all of them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy import stats

    ok = [r for r in rows if r.get("error") is None]
    params = [p for p in swept if len({json.dumps(r.get(p)) for r in ok}) > 1] or list(swept)
    if not params:
        raise ValueError("no swept parameter to plot")
    fig, axes = plt.subplots(len(METRICS), len(params), figsize=(4.2 * len(params), 2.6 * len(METRICS)),
                             squeeze=False, sharex="col")
    styles = {"vf": "-", "no_vf": "--"}
    for j, p in enumerate(params):
        others = [q for q in params if q != p]
        combos = sorted({tuple(json.dumps(r.get(q)) for q in others) for r in ok})
        if len(combos) > 5:
            others, combos = [], [()]
        xs = sorted({json.dumps(r.get(p)) for r in ok}, key=lambda s: (_sort_key(json.loads(s))))
        numeric = all(isinstance(json.loads(x), (int, float)) for x in xs)
        for i, m in enumerate(METRICS):
            ax = axes[i][j]
            for ci, combo in enumerate(combos):
                color = f"C{ci}"
                for c in conditions:
                    mean, lo, hi, xv = [], [], [], []
                    for x in xs:
                        a = np.asarray([r[m] for r in ok if json.dumps(r.get(p)) == x and bool(r["vf"]) == CONDITIONS[c]
                                        and tuple(json.dumps(r.get(q)) for q in others) == combo], float)
                        if not a.size:
                            continue
                        h = (stats.t.ppf(0.975, a.size - 1) * a.std(ddof=1) / math.sqrt(a.size)) if a.size > 1 else 0.0
                        xv.append(json.loads(x) if numeric else xs.index(x))
                        mean.append(a.mean())
                        lo.append(a.mean() - h)
                        hi.append(a.mean() + h)
                    label = c.replace("_", " ") + "".join(f", {q}={json.loads(v)}" for q, v in zip(others, combo))
                    ax.plot(xv, mean, styles[c], color=color, marker=".", lw=1.2, label=label)
                    ax.fill_between(xv, lo, hi, color=color, alpha=0.12 if c == "vf" else 0.06)
            ax.set_ylabel(m, fontsize=8)
            ax.grid(True, alpha=0.3)
            if not numeric:
                ax.set_xticks(range(len(xs)), [str(json.loads(x)) for x in xs])
            if i == len(METRICS) - 1:
                ax.set_xlabel(p)
            if i == 0:
                ax.legend(fontsize=6)
    fig.suptitle("sweep: mean and 95 % confidence band over the subjects (solid VF, dashed no VF)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return str(path)


def _sort_key(v):
    return (0, v, "") if isinstance(v, (int, float)) else (1, 0, json.dumps(v))


# ------------------------------------------------------------------------------------------------
# The sweep


def sweep(spec, out, *, scheduler: str | None = None, workers: int | None = None, fast: bool = False,
          client=None, progress: bool = False, figure: bool = True) -> dict:
    """Run the SPEC (a file, or a SweepSpec) into the table OUT, resuming from OUT and its journal;
    then the summary and the plot beside OUT (module docstring). Engine options as
    vf_drake.experiments.engine.run_many. Returns the counts (runs, skipped, ran, failed), the
    files written and the summary rows."""
    if not isinstance(spec, SweepSpec):
        spec = load_spec(spec, fast=fast)
    _table_format(out)
    out = Path(out)
    planned = spec.specs()
    keys = {s.key for _, s in planned}
    done = {}
    for r in read_rows(out):
        if r.get("run_key") in keys and r.get("error") is None:
            done[r["run_key"]] = r
    todo = [s for _, s in planned if s.key not in done]
    journal = journal_path(out)
    journal.parent.mkdir(parents=True, exist_ok=True)
    with open(journal, "a") as j:  # OUT itself is only rewritten once every run is done

        def record(row):
            j.write(json.dumps(row) + "\n")
            j.flush()
            os.fsync(j.fileno())

        new = run_many(todo, scheduler=scheduler, workers=workers, client=client, progress=progress, on_row=record)
    rows = {**done, **{r["run_key"]: r for r in new}}
    # One row per point x subject x condition: the run's row with the point's overrides.
    table = [rows[s.key] | spec.points[k] | {"point": k} for k, s in planned]
    write_table(table, out)
    journal.unlink()
    summary = summarize(table, spec.swept)
    stem = out.with_suffix("")
    summary_file = Path(f"{stem}.summary.csv")
    import pandas as pd

    pd.DataFrame(summary).to_csv(summary_file, index=False)
    figure_file = plot(table, spec.swept, f"{stem}.png", spec.conditions) if figure and spec.swept else None
    return {"out": str(out), "summary_file": str(summary_file), "figure": figure_file, "rows": len(table),
            "runs": len(keys), "skipped": len(done), "ran": len(new), "failed": sum(r["error"] is not None for r in new),
            "errors": [{"run_key": r["run_key"], "seed": r["seed"], "vf": r["vf"], "error": r["error"]}
                       for r in new if r["error"] is not None],
            "swept": spec.swept, "summary": summary}


def format_summary(res: dict) -> str:
    """The summary per grid point: the means with and without VF and the p-values, per metric."""
    lines = [f"sweep: {res['runs']} runs ({res['skipped']} already done, {res['ran']} run now, "
             f"{res['failed']} failed), {res['rows']} rows -> {res['out']}"]
    for e in res["errors"]:
        lines.append(f"  failed: seed {e['seed']} {'VF' if e['vf'] else 'no VF'}: {e['error']}")
    cols = res["swept"]
    lines.append("  " + "".join(f"{c:>24s}" for c in cols) + f"{'metric':>24s}{'VF mean':>10s}{'sem':>8s}"
                 f"{'no-VF mean':>12s}{'sem':>8s}{'p':>10s}{'p paired':>10s}")
    for r in res["summary"]:
        lines.append("  " + "".join(f"{str(r[c]):>24s}" for c in cols) + f"{r['metric']:>24s}"
                     f"{r['vf_mean']:10.3g}{r['vf_sem']:8.2g}{r['no_vf_mean']:12.3g}{r['no_vf_sem']:8.2g}"
                     f"{r.get('p', float('nan')):10.3g}{r.get('p_paired', float('nan')):10.3g}")
    lines.append(f"  summary: {res['summary_file']}" + (f"; figure: {res['figure']}" if res["figure"] else ""))
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------
# `vf-drake sweep` (its options are declared in vf_drake/cli.py)


def run(*, spec: str, out: str, fast: bool = False, workers: int | None = None,
        scheduler: str | None = None) -> dict:
    """`vf-drake sweep`: the sweep of SPEC.yaml into the table `out` (see `sweep`), its summary
    printed."""
    res = sweep(spec, out, scheduler=scheduler, workers=workers, fast=fast, progress=True)
    print(format_summary(res))
    return res
