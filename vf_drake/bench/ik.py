"""The IK rates like with like (`vf-drake bench ik`): every method on the same poses, in one run.

The poses are the ticks of smooth trocar-constrained tip paths (vf_drake.bench.redundancy's
`trocar_path`, eq (1) with a varying roll) at the reference period, each with the previous tick's
joint vector q_previous (the min_space resolver's own path), the way the 250 Hz loop calls an IK.
Timed on every tick (each method a subsample of the same ticks when it is slow):

  paper's method     closed form (eqs 2-4) + Nelder-Mead on the arm angle (scipy), cost (7)
                     (`solve_nelder_mead`): the paper's 2.94 kHz (C++, 1.6 GHz PC)
  solve()            closed form + the compiled arm-angle search, cost (7) (`RedundancyResolver.solve`)
  iterated pinv      damped pseudo-inverse steps iterated to convergence (pose error <= 1e-9 rad
                     and m) from q_previous (`PseudoInverseIK.solve(..., continuous=False)`): the
                     paper's "iterative approaches", 750 Hz
  Drake IK           Drake's InverseKinematics (SNOPT, else IPOPT), position and orientation
                     equality constraints, warm-started at q_previous
  inverse()          the closed form alone at the arm angle of q_previous (a building block, not an IK
                     of the redundant arm: it needs the arm angle)

Ratios are medians of the same run (this machine is shared: never asserted in tests). The paper's
own ratio of its method to the iterative approaches is 2940 / 750 = 3.9.
"""

from __future__ import annotations

import math
import time

import numpy as np

from vf_drake.bench import Timing, print_table, time_calls
from vf_drake.bench.redundancy import PATH_CENTER, DrakeIk, start_configuration, trocar_path
from vf_drake.kinematics import LwrKinematics
from vf_drake.redundancy import PseudoInverseIK, RedundancyResolver, solve_nelder_mead


PAPER_HZ = {"paper's method (closed form + Nelder-Mead, C++)": 2940.0, "iterative approaches": 750.0,
            "Kapoor et al. [7]": 111.0}


def pose_error(X_a, X_b) -> tuple[float, float]:
    """Position [m] and rotation angle [rad] between two poses."""
    dp = float(np.linalg.norm(X_a[:3, 3] - X_b[:3, 3]))
    chord = float(np.linalg.norm(X_a[:3, :3] - X_b[:3, :3])) / (2.0 * math.sqrt(2.0))
    return dp, 2.0 * math.asin(min(1.0, chord))  # exact for small angles, unlike acos of the trace


# The paths are drawn at this many ticks at least (their roll is one profile over the whole path:
# a shorter path would roll faster than the joint velocity limits allow); a shorter run times the
# first `ticks` of them.
PATH_TICKS = 250


def path_ticks(kin, resolver, paths: int, ticks: int, seed: int):
    """(X_i, q_{i-1}) of `paths` random trocar paths, the first `ticks` ticks of each (drawn at
    max(ticks, PATH_TICKS) ticks), q from the resolver's own path; the ticks it solved only.
    Returns (ticks, the reason of each path's first unsolved tick)."""

    rng = np.random.default_rng(seed)
    out, reasons = [], []
    for _ in range(paths):
        center = np.array(PATH_CENTER) + [rng.uniform(-0.02, 0.03), rng.uniform(-0.08, 0.08), rng.uniform(-0.02, 0.03)]
        poses = trocar_path(max(ticks, PATH_TICKS), center=center, radius=rng.uniform(0.01, 0.04),
                            phase=rng.uniform(0, 6.28), psi_amplitude=rng.uniform(0.0, 0.5))[:ticks]
        q0 = start_configuration(resolver, poses[0])
        Q, _, ok = resolver.solve_path(poses[1:], q0)
        prev = np.vstack([q0, Q[:-1]])
        out += [(poses[1 + i], prev[i]) for i in range(len(Q)) if ok[i]]
        reasons += [resolver.solve(poses[1 + i], prev[i]).reason for i in np.flatnonzero(~ok)[:1]]
    return out, reasons


def _timed(name, fn, ticks):
    """Timing of fn(X, q) on each tick, with the results (one call each)."""
    samples, results = [], []
    clock = time.perf_counter
    for X, q in ticks[:2]:
        fn(X, q)
    for X, q in ticks:
        t0 = clock()
        r = fn(X, q)
        samples.append(clock() - t0)
        results.append(r)
    return Timing(name, np.asarray(samples)), results


def measure(paths: int = 4, ticks: int = 250, slow_poses: int = 200, seed: int = 0, quiet: bool = False) -> dict:
    """Time the five methods of the module docstring on the same ticks; returns the figures."""

    for name, v, low in (("paths", paths, 1), ("ticks", ticks, 3), ("slow_poses", slow_poses, 1)):
        if int(v) != v or v < low:
            raise ValueError(f"--{name.replace('_', '-')} must be an integer >= {low}, got {v}")
    kin = LwrKinematics()
    res = RedundancyResolver(kin, "min_space")
    all_ticks, unsolved = path_ticks(kin, res, int(paths), int(ticks), seed)
    if not all_ticks:
        raise ValueError(f"no solvable tick on the {paths} benchmark path(s) of {ticks} ticks "
                         f"(first reason: {unsolved[0] if unsolved else 'none'})")
    sub = all_ticks[:: max(1, len(all_ticks) // slow_poses)][:slow_poses]

    solve_t = time_calls("solve() min_space", res.solve, all_ticks, repeat=3)
    inv_args = [(X, kin.arm_angle(q), q) for X, q in all_ticks]
    inv_t = time_calls("closed form inverse() at one eta", kin.inverse, inv_args, repeat=3)
    nm_t, nm = _timed("paper's method: closed form + Nelder-Mead", lambda X, q: solve_nelder_mead(res, X, q), sub)
    pinv = PseudoInverseIK(kin, dt=res.dt)
    pi_t, pi = _timed("pseudo-inverse iterated to convergence", lambda X, q: pinv.solve(X, q, continuous=False), sub)
    drake = DrakeIk()
    solver = drake.solver.solver_id().name()
    dk_t, dk = _timed(f"Drake InverseKinematics ({solver})", drake.solve, sub)

    # agreement on the subsample: pose errors, and Nelder-Mead against solve() on the arm angle
    ref = [res.solve(X, q) for X, q in sub]
    d_eta = [abs(math.remainder(a.eta - b.eta, 2 * math.pi)) for a, b in zip(ref, nm) if a.ok and b.ok]
    pi_err = [pose_error(kin.forward(s.q), X) for s, (X, _) in zip(pi, sub) if s.ok]
    dk_err = [pose_error(kin.forward(q), X) for (ok, q), (X, _) in zip(dk, sub) if ok]
    inv_err = np.array([pose_error(kin.forward(kin.inverse(X, e, q).q), X) for X, e, q in inv_args[::10]])
    rows = [nm_t, solve_t, pi_t, dk_t, inv_t]
    if not quiet:
        print_table(f"IK on the same {len(all_ticks)} trocar-path ticks ({len(sub)} for the slow methods), "
                    "ratio to solve()", rows, reference=solve_t)
        print("\n  rates beside the paper (Hz)")
        for k, v in PAPER_HZ.items():
            print(f"    paper: {k:48s} {v:9.0f} Hz")
        for t in rows:
            print(f"    here:  {t.name:48s} {t.rate_hz:9.0f} Hz")
        print(f"\n  rate of the paper's method / rate of the iterated pseudo-inverse: {pi_t.median / nm_t.median:.2g} "
              f"(paper: 2940 / 750 = 3.9); solve() / the paper's method: {nm_t.median / solve_t.median:.0f}x; "
              f"solve() / iterated pseudo-inverse: {pi_t.median / solve_t.median:.0f}x; solve() / Drake: "
              f"{dk_t.median / solve_t.median:.0f}x")
        print(f"  success: Nelder-Mead {np.mean([s.ok for s in nm]):.0%} (max |d eta| vs solve() "
              f"{max(d_eta) if d_eta else float('nan'):.1e} rad), iterated pseudo-inverse {np.mean([s.ok for s in pi]):.0%}, "
              f"Drake {np.mean([ok for ok, _ in dk]):.0%}")
    ratio = lambda a, b: a.median / b.median  # noqa: E731
    return {
        "ticks": len(all_ticks), "slow_ticks": len(sub),
        "solve_min_space": solve_t.as_dict(),
        "paper_method_nelder_mead": nm_t.as_dict() | {
            "success_rate": float(np.mean([s.ok for s in nm])),
            "max_abs_eta_difference_vs_solve_rad": float(max(d_eta)) if d_eta else None},
        "pinv_iterated": pi_t.as_dict() | {
            "success_rate": float(np.mean([s.ok for s in pi])),
            "max_position_error_m": float(max(e[0] for e in pi_err)) if pi_err else None},
        "drake_ik": dk_t.as_dict() | {
            "solver": solver, "success_rate": float(np.mean([ok for ok, _ in dk])),
            "median_position_error_m": float(np.median([e[0] for e in dk_err])) if dk_err else None,
            "median_rotation_error_rad": float(np.median([e[1] for e in dk_err])) if dk_err else None},
        "inverse": inv_t.as_dict() | {"max_position_error_m": float(inv_err[:, 0].max()),
                                      "max_rotation_error_rad": float(inv_err[:, 1].max())},
        "ratios": {
            "paper_method_vs_pinv_iterated": ratio(pi_t, nm_t),
            "solve_vs_paper_method": ratio(nm_t, solve_t),
            "solve_vs_pinv_iterated": ratio(pi_t, solve_t),
            "solve_vs_drake": ratio(dk_t, solve_t),
            "paper_method_vs_drake": ratio(dk_t, nm_t),
        },
        "speedup_vs_drake": ratio(dk_t, solve_t),
        "paper_hz": PAPER_HZ, "paper_ratio_method_vs_iterative": PAPER_HZ["paper's method (closed form + Nelder-Mead, C++)"]
        / PAPER_HZ["iterative approaches"],
    }


def run(*, paths: int = 4, ticks: int = 250, slow_poses: int = 200, seed: int = 0) -> dict:
    """`vf-drake bench ik`: `measure` with its table printed."""
    return measure(paths=paths, ticks=ticks, slow_poses=slow_poses, seed=seed)
