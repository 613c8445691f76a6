"""Robustness: the adversarial master streams through the whole diagram (RCM error, penetration).

Each stream is a master CSV (t,x,y,z,psi,buttons in M, 1 kHz) that `vf-drake simulate --master
replay --master-file FILE` runs as it is; this benchmark writes them (`--write DIR` keeps them),
runs each through `simulate` (the same function), and prints per stream the largest RCM error
(the instrument axis from the trocar, measured joints), the largest penetration of the measured
tip below the reconstructed surface (`fixtures.ForbiddenRegion.depth_below`, along the surface's
plane normal, continued flat beyond its hull), of the tip reference, the force at most, the
supervisor's transitions and faults, and how far the measured arm came beyond its joint limits
(`metrics.joint_limit_excess`; negative: its closest approach inside them). Targets (issue 12):
RCM error <= 1 mm, penetration <= safety.max_penetration + 1 mm; and the measured arm within its
joint limits.

Streams (positions in B, mapped into M by the scenario's master mapping):
  jumps          1 m jumps of the master in random directions every 0.25 s
  dive           down to z = -2 m in 0.5 s, held, and back
  shake          40 Hz shaking of 1 cm on every axis, on the tissue
  deadman_storm  buttons toggled at random every 1-5 ms (deadman, clutch) while circling
  noise          5 mm Gaussian noise on every sample, on the tissue
  all            the five one after the other
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from vf_drake.apps.simulate import simulate
from vf_drake.fixtures import ForbiddenRegion
from vf_drake.metrics import joint_limit_excess, rcm_errors
from vf_drake.scenario import load_scenario
from vf_drake.surface import reconstruct
from vf_drake.systems.master import to_master_frame, write_master_csv
from vf_drake.systems.supervisor import ENABLED, FAULT
from vf_drake.task import make_mapping, target_path
from vf_drake.trocar import TrocarConstraint

STREAMS = ("jumps", "dive", "shake", "deadman_storm", "noise", "all")
RATE_HZ = 1000.0


def _start(scenario) -> np.ndarray:
    """Where the streams start: 2 cm above the middle of the target path [m, B]."""

    path = target_path(scenario)
    return path[len(path) // 2] + np.array([0.0, 0.0, 0.02])


def stream_B(scenario, kind: str, duration: float = 3.0, seed: int = 0):
    """(t (N,), p_BT (N, 3) the master mapped into B [m], buttons (N,)) of one stream."""
    if kind not in STREAMS:
        raise ValueError(f"unknown stream {kind!r}; choose one of {', '.join(STREAMS)}")
    rng = np.random.default_rng(seed)
    if kind == "all":
        parts = [stream_B(scenario, k, duration, seed + i) for i, k in enumerate(STREAMS[:-1])]
        t = np.concatenate([p[0] + i * (duration + 1.0 / RATE_HZ) for i, p in enumerate(parts)])
        return t, np.vstack([p[1] for p in parts]), np.concatenate([p[2] for p in parts])
    n = int(round(duration * RATE_HZ)) + 1
    t = np.arange(n) / RATE_HZ
    p0 = _start(scenario)
    on_tissue = p0 - np.array([0.0, 0.0, 0.02])
    p = np.tile(p0, (n, 1))
    buttons = np.ones(n)
    if kind == "jumps":
        for k, i in enumerate(range(int(0.25 * RATE_HZ), n, int(0.25 * RATE_HZ))):
            d = rng.normal(size=3)
            p[i:] = p0 + (d / np.linalg.norm(d) if k % 2 == 0 else 0.0)
    elif kind == "dive":
        z = np.interp(t, [0.0, 0.5, 0.5 + 0.6 * duration, duration],
                      [p0[2], -2.0, -2.0, p0[2]])
        p[:, 2] = z
    elif kind == "shake":
        p = on_tissue + 0.01 * np.sin(2 * np.pi * 40.0 * t)[:, None] * np.array([1.0, 1.0, 1.0])
    elif kind == "deadman_storm":
        a = 2 * np.pi * t / duration
        p = p0 + 0.02 * np.column_stack([np.cos(a) - 1.0, np.sin(a), -0.5 * np.sin(a)])
        i = 0
        while i < n:
            k = int(rng.integers(1, 6))
            buttons[i : i + k] = rng.choice([0, 1, 3, 1])
            i += k
    elif kind == "noise":
        p = on_tissue + rng.normal(scale=0.005, size=(n, 3))
    return t, p, buttons


def write_stream(scenario, kind: str, path, duration: float = 3.0, seed: int = 0) -> Path:
    """The stream as a master CSV in M (`vf-drake simulate --master replay --master-file`)."""

    t, p_B, buttons = stream_B(scenario, kind, duration, seed)
    write_master_csv(path, t, to_master_frame(make_mapping(scenario), p_B), np.zeros(t.size), buttons)
    return Path(path)


def measure(scenario, log: dict) -> dict:
    """The robustness figures of a run's log."""

    trocar = TrocarConstraint(np.asarray(log["trocar"], dtype=float),
                              reference_axis=tuple(scenario.trocar.reference_axis),
                              min_depth=scenario.trocar.min_depth)
    region = ForbiddenRegion(reconstruct(np.asarray(log["control_points"])), trocar,
                             scenario.safety.max_penetration, scenario.safety.workspace_radius)
    state = np.asarray(log["state"])
    force = np.linalg.norm(log["force"], axis=1)
    excess, beyond = joint_limit_excess(log["q_measured"])
    return {
        "rcm_error_max_mm": float(rcm_errors(log["q_measured"], log["trocar"],
                                             float(log["tool_length"])).max() * 1e3),
        "penetration_max_mm": float(max(region.depth_below(log["tip_measured"]).max(), 0.0) * 1e3),
        "reference_penetration_max_mm": float(max(region.depth_below(log["tip_reference"]).max(), 0.0) * 1e3),
        "force_max_N": float(force.max()),
        "force_outside_enabled_max_N": float(force[state != ENABLED].max(initial=0.0)),
        "transitions": int(np.count_nonzero(np.diff(state))),
        "faults": int(np.count_nonzero((state[1:] == FAULT) & (state[:-1] != FAULT))),
        "q_command_finite": bool(np.isfinite(log["q_command"]).all()),
        "joint_limit_excess_deg": float(np.degrees(excess)),
        "joint_limit_samples_beyond": beyond,
    }


def run(*, scenario: str = "default", streams: tuple = STREAMS, duration: float = 3.0, seed: int = 0,
        write: str | None = None) -> dict:
    """`vf-drake bench robustness`: each adversarial stream of `streams` for `duration` [s]
    (seed `seed`) through the simulated chain, against the targets; write: keep the CSVs there."""

    s = load_scenario(scenario)
    out_dir = Path(write) if write else Path(tempfile.mkdtemp(prefix="vf_robustness_"))
    out_dir.mkdir(parents=True, exist_ok=True)
    limit_rcm, limit_pen = 1.0, s.safety.max_penetration * 1e3 + 1.0
    print(f"vf-drake bench robustness: scenario {s.name}, {duration:g} s per stream; targets "
          f"RCM error <= {limit_rcm:g} mm, penetration <= {limit_pen:g} mm")
    print(f"  {'stream':15s} {'RCM max':>9s} {'penetr.':>9s} {'ref pen.':>9s} {'force':>7s} "
          f"{'transit.':>8s} {'faults':>6s} {'limits':>10s}  ok")
    results = {}
    for kind in streams:
        f = write_stream(s, kind, out_dir / f"{kind}.csv", duration, seed)
        r = simulate(s, master_kind="replay", master_file=str(f))
        m = measure(s, r.log)
        m["ok"] = bool(m["rcm_error_max_mm"] <= limit_rcm and m["penetration_max_mm"] <= limit_pen
                       and m["force_outside_enabled_max_N"] == 0.0 and m["q_command_finite"]
                       and m["joint_limit_samples_beyond"] == 0)
        results[kind] = m
        print(f"  {kind:15s} {m['rcm_error_max_mm']:7.3f}mm {m['penetration_max_mm']:7.3f}mm "
              f"{m['reference_penetration_max_mm']:7.3f}mm {m['force_max_N']:5.2f}N "
              f"{m['transitions']:8d} {m['faults']:6d} {m['joint_limit_excess_deg']:+7.3f}deg  "
              f"{'yes' if m['ok'] else 'NO'}")
    if write:
        print(f"  streams written to {out_dir} (vf-drake simulate --master replay --master-file ...)")
    return {"streams": results, "all_ok": all(m["ok"] for m in results.values())}
