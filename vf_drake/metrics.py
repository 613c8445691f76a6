"""Metrics of a teleoperation run, from its log (the signals of DESIGN.md, sampled at the haptic rate).

    m = compute_metrics(log)        # a dict of floats and ints, see METRIC_KEYS
    log = load_log("run.npz")       # the arrays written by `save_log`

Definitions (the paper's Table I indicators, plus the RCM and IK checks):
  mean_distance_to_path_mm     mean over samples of the distance from the measured tip to the target
                               path polyline
  mean_distance_to_surface_mm  mean over samples of |distance_to_surface| (the surface generator's
                               signed distance of the measured tip to the reconstructed surface)
  max_force_N                  largest norm of the force sent to the master
  rcm_error_mean_mm, rcm_error_max_mm
                               distance from the trocar point to the instrument axis line (flange ->
                               tip) of the measured configuration
  ik_failures                  number of reference ticks at which the IK held its last solution
  joint_limit_excess_deg       largest excess of a measured joint beyond its position limit over the
                               run [deg] (the model's limits, kinematics.Q_MAX; negative: the
                               measured arm's closest approach to a limit, inside them)
  joint_limit_samples_beyond   samples with a measured joint beyond its limit
Samples before the log's constant `task_start` (the scripted approach to the path) are left out of
the two distances, so that they measure the task only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vf_drake.kinematics import Q_MAX, TOOL_LENGTH, LwrKinematics

METRIC_KEYS = (
    "mean_distance_to_path_mm",
    "mean_distance_to_surface_mm",
    "max_force_N",
    "rcm_error_mean_mm",
    "rcm_error_max_mm",
    "ik_failures",
    "joint_limit_excess_deg",
    "joint_limit_samples_beyond",
)


def distance_to_polyline(points, polyline) -> np.ndarray:
    """Distance (N,) [m] of each point (N, 3) to the polyline (M, 3) (its segments)."""
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    L = np.asarray(polyline, dtype=float).reshape(-1, 3)
    if L.shape[0] == 1:
        return np.linalg.norm(P - L[0], axis=1)
    A, B = L[:-1], L[1:]
    AB = B - A
    den = np.maximum((AB * AB).sum(axis=1), 1e-300)
    out = np.full(P.shape[0], np.inf)
    chunk = max(1, 2_000_000 // max(A.shape[0], 1))
    for i in range(0, P.shape[0], chunk):
        p = P[i : i + chunk, None, :]
        s = np.clip(((p - A) * AB).sum(axis=2) / den, 0.0, 1.0)
        d = np.linalg.norm(p - (A + s[..., None] * AB), axis=2)
        out[i : i + chunk] = d.min(axis=1)
    return out


def rcm_errors(q, p_BC, tool_length: float = TOOL_LENGTH) -> np.ndarray:
    """Distance (N,) [m] from the trocar p_BC to the instrument axis (flange -> tip) for joints q (N, 7)."""
    kin = LwrKinematics(tool_length=float(tool_length))
    Q = np.asarray(q, dtype=float).reshape(-1, 7)
    c = np.asarray(p_BC, dtype=float)
    out = np.empty(Q.shape[0])
    for i, qi in enumerate(Q):
        X = kin.forward(qi)
        axis = X[:3, 2]  # z7, from the flange toward the tip
        d = c - X[:3, 3]
        out[i] = np.linalg.norm(d - (d @ axis) * axis)
    return out


def joint_limit_excess(q, q_min=None, q_max=None) -> tuple[float, int]:
    """(largest excess [rad] of a joint of q (N, 7) beyond [q_min, q_max] (default the LWR 4+'s
    limits, -Q_MAX, Q_MAX), negative when every sample is within them: the closest approach;
    the number of samples with a joint beyond)."""
    Q = np.asarray(q, dtype=float).reshape(-1, 7)
    lo = -Q_MAX if q_min is None else np.asarray(q_min, dtype=float)
    hi = Q_MAX if q_max is None else np.asarray(q_max, dtype=float)
    beyond = np.maximum(Q - hi, lo - Q)
    return float(beyond.max()), int(np.count_nonzero((beyond > 0.0).any(axis=1)))


def compute_metrics(log: dict) -> dict:
    """The metrics of METRIC_KEYS from a log dict (see the module docstring)."""
    t = np.asarray(log["t"], dtype=float)
    if t.size == 0:
        raise ValueError("the log is empty")
    task = t >= float(np.asarray(log.get("task_start", 0.0)))
    if not task.any():
        task = np.ones_like(t, dtype=bool)
    tip = np.asarray(log["tip_measured"], dtype=float)
    d_path = distance_to_polyline(tip[task], log["path"])
    d_surf = np.abs(np.asarray(log["distance_to_surface"], dtype=float)[task])
    force = np.linalg.norm(np.asarray(log["force"], dtype=float).reshape(-1, 3), axis=1)
    rcm = rcm_errors(log["q_measured"], log["trocar"], float(np.asarray(log["tool_length"])))
    excess, beyond = joint_limit_excess(log["q_measured"])
    if "ik_failures" in log:
        failures = int(np.asarray(log["ik_failures"]).reshape(-1)[-1])
    else:
        ok = np.asarray(log["ik_ok"]).astype(bool)
        failures = int(np.count_nonzero(np.diff(ok.astype(int)) < 0) + (0 if ok[0] else 1))
    return {
        "mean_distance_to_path_mm": float(d_path.mean() * 1e3),
        "mean_distance_to_surface_mm": float(d_surf.mean() * 1e3),
        "max_force_N": float(force.max()),
        "rcm_error_mean_mm": float(rcm.mean() * 1e3),
        "rcm_error_max_mm": float(rcm.max() * 1e3),
        "ik_failures": failures,
        "joint_limit_excess_deg": float(np.degrees(excess)),
        "joint_limit_samples_beyond": beyond,
    }


def save_log(path, log: dict) -> Path:
    """Write a log dict to a compressed .npz file (all values as numpy arrays)."""
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"a log file must end in .npz, got {path}")
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **{k: np.asarray(v) for k, v in log.items()})
    return path


class StreamedLog:
    """A log .npz written while the run goes on, in bounded memory.

    `append(arrays)` adds one chunk of rows (a dict of arrays, the same keys and trailing shapes
    every time) to one temporary file per key beside `path` (in `path`.parts/); `close(constants)`
    writes the .npz (the same file `save_log` writes: one .npy per key, deflated), streaming each
    key's file into it, adds the constants, and removes the temporary files. `rows` is the number
    of rows appended so far.
    """

    def __init__(self, path):
        self.path = Path(path)
        if self.path.suffix != ".npz":
            raise ValueError(f"a log file must end in .npz, got {self.path}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._dir = self.path.with_name(self.path.name + ".parts")
        self._dir.mkdir(exist_ok=True)
        self._parts: dict = {}  # key -> [file, dtype, trailing shape]
        self.rows = 0

    def append(self, arrays: dict) -> None:
        n = None
        for key, value in arrays.items():
            a = np.ascontiguousarray(value)
            n = a.shape[0] if n is None else n
            if a.shape[0] != n:
                raise ValueError(f"log chunk: {key} has {a.shape[0]} rows, not {n}")
            part = self._parts.get(key)
            if part is None:
                part = self._parts[key] = [open(self._dir / f"{key}.bin", "wb"), a.dtype, a.shape[1:]]
            if a.dtype != part[1] or a.shape[1:] != part[2]:
                raise ValueError(f"log chunk: {key} changed its type or shape")
            part[0].write(a.tobytes())
        self.rows += 0 if n is None else n

    def close(self, constants: dict | None = None) -> Path:
        import shutil
        import zipfile

        fmt = np.lib.format
        with zipfile.ZipFile(self.path, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
            for key, (f, dtype, shape) in self._parts.items():
                f.close()
                header = {"descr": fmt.dtype_to_descr(dtype), "fortran_order": False,
                          "shape": (self.rows, *shape)}
                with zf.open(f"{key}.npy", "w", force_zip64=True) as out, \
                        open(self._dir / f"{key}.bin", "rb") as src:
                    fmt.write_array_header_2_0(out, header)
                    shutil.copyfileobj(src, out, 1 << 20)
            for key, value in (constants or {}).items():
                with zf.open(f"{key}.npy", "w", force_zip64=True) as out:
                    fmt.write_array(out, np.asarray(value), allow_pickle=False)
        shutil.rmtree(self._dir, ignore_errors=True)
        self._parts = {}
        return self.path


def load_log(path) -> dict:
    """Read a log written by `save_log` (or `vf-drake simulate --log`)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"log file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            log = {k: data[k] for k in data.files}
    except (OSError, ValueError) as e:
        raise ValueError(f"not a vf-drake log (.npz): {path}: {e}") from None
    missing = [k for k in ("t", "tip_measured", "q_measured", "path", "trocar") if k not in log]
    if missing:
        raise ValueError(f"{path} is not a vf-drake log: missing {', '.join(missing)}")
    return log


def format_metrics(metrics: dict) -> str:
    """A small human-readable table of the metrics."""
    rows = [
        ("distance to path", f"{metrics['mean_distance_to_path_mm']:.2f} mm"),
        ("distance to surface", f"{metrics['mean_distance_to_surface_mm']:.2f} mm"),
        ("max force", f"{metrics['max_force_N']:.2f} N"),
        ("RCM error mean / max", f"{metrics['rcm_error_mean_mm']:.3f} / {metrics['rcm_error_max_mm']:.3f} mm"),
        ("IK failures", f"{metrics['ik_failures']}"),
    ]
    if "joint_limit_excess_deg" in metrics:
        rows.append(("joint limits", f"measured arm {metrics['joint_limit_excess_deg']:+.3f} deg beyond "
                                     f"at most, {metrics['joint_limit_samples_beyond']} samples beyond"))
    if "realtime_factor" in metrics:
        rows.append(("real-time factor", f"{metrics['realtime_factor']:.2f}x"))
    if "duration_s" in metrics:
        rows.append(("simulated", f"{metrics['duration_s']:.2f} s"))
    return "\n".join(f"  {k:22s} {v}" for k, v in rows)
