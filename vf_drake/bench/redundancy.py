"""Redundancy resolution: solve() per cost against Nelder-Mead, the pseudo-inverse step and Drake's IK.

All timings are on the same trocar-constrained tip paths, one call per control tick with q_previous
the previous solution (the way the 250 Hz loop calls it), in one run. Rates are printed as the paper
reports them (Hz): 2.94 kHz for its closed-form search in C++, 750 Hz for iterative IK and 111 Hz
for Kapoor's method.
"""

from __future__ import annotations

import math
import time

import numpy as np

from vf_drake import models
from vf_drake.bench import Timing, print_table, time_calls
from vf_drake.kinematics import LwrKinematics
from vf_drake.redundancy import COSTS, PseudoInverseIK, RedundancyResolver, solve_nelder_mead
from vf_drake.trocar import TrocarConstraint


PAPER_HZ = {"closed form + 1-D search (C++)": 2940.0, "iterative IK": 750.0, "Kapoor et al.": 111.0}
TROCAR = (0.50, 0.0, 0.40)  # the default layout's trocar C in B [m] (vf_drake.models)
PATH_CENTER = (0.575, 0.0, 0.30)  # tip circle centre, 10 cm below and 7.5 cm in front of C [m]
# A path whose elbow circle closes in on the shoulder-singular elbow (eq 10) where cost (7) puts the
# elbow: the soft singular zone is born under it (the resolver's continuity test case).
SINGULAR_PATH = dict(center=(0.5782, -0.1152, 0.3435), radius=0.0411, phase=3.85, psi_amplitude=0.459)


def _tip_pose(p_BC, p_BT, psi):
    """Eq (1): the tip pose through the trocar p_BC (reference axis straight down, no insertion
    minimum)."""
    tp = TrocarConstraint(np.asarray(p_BC, float), min_depth=0.0).tip_pose(p_BT, psi)
    if not tp.ok:
        raise ValueError(tp.reason)
    return tp.X_BT


class DrakeIk:
    """Drake's InverseKinematics on the model file: tip position and orientation equality constraints."""

    def __init__(self):
        from pydrake.multibody.inverse_kinematics import InverseKinematics
        from pydrake.multibody.plant import MultibodyPlant
        from pydrake.solvers import SnoptSolver

        self._IK = InverseKinematics
        plant = MultibodyPlant(0.0)
        models.add_lwr(plant)
        plant.Finalize()
        self.plant = plant
        self.context = plant.CreateDefaultContext()
        self.base = models.base_frame(plant)
        self.tip = models.tip_frame(plant)
        self.solver = SnoptSolver()
        if not self.solver.available():
            from pydrake.solvers import IpoptSolver

            self.solver = IpoptSolver()

    def solve(self, X_BT, q_guess):
        from pydrake.math import RotationMatrix

        ik = self._IK(self.plant, self.context)
        p = X_BT[:3, 3]
        ik.AddPositionConstraint(self.tip, [0, 0, 0], self.base, p, p)
        ik.AddOrientationConstraint(self.base, RotationMatrix(X_BT[:3, :3]), self.tip, RotationMatrix(), 0.0)
        prog = ik.get_mutable_prog()
        prog.SetInitialGuess(ik.q(), q_guess)
        result = self.solver.Solve(prog, q_guess)
        return result.is_success(), result.GetSolution(ik.q())


def trocar_path(n: int = 1000, center=PATH_CENTER, radius: float = 0.03, speed: float = 0.05,
                dt: float = 1.0 / 250.0, psi_amplitude: float = 0.3, psi_frequency: float = 0.25,
                p_BC=TROCAR, phase: float = 0.0,
                tilt=(0.0, 0.0)) -> np.ndarray:
    """Tip poses (n, 4, 4) of a smooth trocar-constrained path sampled every dt [s]: the tip on a
    circle of ``radius`` [m] around ``center`` (in a plane tilted by ``tilt`` = (about x, about y)
    [rad]) at ``speed`` [m/s], the roll psi oscillating by psi_amplitude [rad] once per path, the
    instrument axis through the trocar p_BC (eq 1)."""
    t = np.linspace(0.0, 1.0, n)
    a = phase + speed * dt * np.arange(n) / radius
    cx, sx, cy, sy = math.cos(tilt[0]), math.sin(tilt[0]), math.cos(tilt[1]), math.sin(tilt[1])
    Rt = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]]) @ np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    pts = np.asarray(center, float) + (radius * np.stack([np.cos(a), np.sin(a), np.zeros(n)], axis=1)) @ Rt.T
    psi = psi_amplitude * np.sin(2 * math.pi * psi_frequency * t)
    return np.array([_tip_pose(p_BC, p, s) for p, s in zip(pts, psi)])


def start_configuration(res, X_BT, seed_eta: float = 0.0) -> np.ndarray:
    """A configuration for the first pose, away from the joint limits: the optimum of cost (6)
    (joint_limits, continuous=False) in the branch of the kinematics' solution at seed_eta, with
    the singular margins of ``res``. The resolver's own cost then takes over continuously."""
    kin = res.kin
    seed = None
    for eta in (seed_eta, *np.linspace(-math.pi, math.pi, 24, endpoint=False)):
        s = kin.inverse(X_BT, float(eta))
        if s.ok:
            seed = s.q
            break
    if seed is None:
        raise ValueError("no start configuration for the first pose")
    central = RedundancyResolver(kin, "joint_limits", eps_theta=res.eps_theta, eps_approach=res.eps_approach)
    sol = central.solve(X_BT, seed, continuous=False)
    if not sol.ok:
        raise ValueError(sol.reason)
    return sol.q


def _paths(ticks: int, count: int, seed: int):
    """count random trocar paths, then SINGULAR_PATH."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        center = np.array(PATH_CENTER) + np.array([rng.uniform(-0.02, 0.03), rng.uniform(-0.08, 0.08), rng.uniform(-0.02, 0.03)])
        out.append(trocar_path(ticks, center=center, radius=rng.uniform(0.01, 0.04), phase=rng.uniform(0, 6.28),
                               psi_amplitude=rng.uniform(0.0, 0.5)))
    out.append(trocar_path(ticks, **SINGULAR_PATH))
    return out


def path_failures(res, paths) -> int:
    """Ticks where ``res.solve`` fails along the paths at its period, each path followed from its
    start configuration by the resolver alone (no recovery: a failure holds q_previous)."""
    n = 0
    for poses in paths:
        _, _, ok = res.solve_path(poses, start_configuration(res, poses[0]), recover=False)
        n += int((~ok).sum())
    return n


def _path_ticks(res, paths):
    """(X_i, q_{i-1}) pairs of each path, q from the resolver itself (the closed loop's inputs)."""
    ticks = []
    for poses in paths:
        q = start_configuration(res, poses[0])
        for X in poses[1:]:
            sol = res.solve(X, q)
            if sol.ok:
                ticks.append((X, q))
                q = sol.q
    return ticks


def run(*, poses: int = 500, paths: int = 4, seed: int = 0, drake_poses: int = 100,
        nm_poses: int = 200) -> dict:
    """Time the resolver's costs along `paths` tip paths of `poses` control ticks each against
    Nelder-Mead (`nm_poses` ticks), the pseudo-inverse and Drake's IK (`drake_poses` ticks)."""
    kin = LwrKinematics()
    tip_paths = _paths(poses, paths, seed)
    obstacles = np.array([[0.25, 0.35, 0.70], [0.25, -0.35, 0.70], [-0.1, 0.0, 1.0]])
    params = {"obstacles": {"obstacles": obstacles}}
    figures: dict = {"ticks_per_path": poses, "paths": len(tip_paths)}
    timings = []
    nm_timings = []
    nm_agree = {}
    ok_rates = {}
    failures = {}
    failures_off = {}
    for name in COSTS:
        res = RedundancyResolver(kin, name, **params.get(name, {}))
        failures[name] = [path_failures(res, [poses]) for poses in tip_paths]  # per path
        failures_off[name] = path_failures(  # the anticipation zone off, for comparison
            RedundancyResolver(kin, name, eps_anticipate=res.eps_approach, **params.get(name, {})), tip_paths)
        ticks = _path_ticks(res, tip_paths)
        ok_rates[name] = len(ticks) / (len(tip_paths) * (poses - 1))
        t = time_calls(f"solve() {name}", res.solve, ticks, repeat=3)
        timings.append(t)
        sub = ticks[:: max(1, len(ticks) // nm_poses)][: nm_poses]
        nm = time_calls(f"Nelder-Mead {name}", lambda X, q: solve_nelder_mead(res, X, q), sub, repeat=1, warmup=1)
        nm_timings.append(nm)
        d_eta, d_cost = [], []
        for X, q in sub:
            a, b = res.solve(X, q), solve_nelder_mead(res, X, q)
            if a.ok and b.ok:
                d_eta.append(abs(math.remainder(a.eta - b.eta, 2 * math.pi)))
                ca, cb = res.cost.evaluate([a.eta, b.eta], X, q)
                d_cost.append(cb - ca)
        nm_agree[name] = {
            "max_abs_eta_difference_rad": float(np.max(d_eta)) if d_eta else None,
            "max_cost_excess_of_nm": float(np.max(d_cost)) if d_cost else None,
        }

    # Baselines on the min_space ticks.
    res = RedundancyResolver(kin, "min_space")
    ticks = _path_ticks(res, tip_paths)
    pinv = PseudoInverseIK(kin, dt=res.dt)
    pinv_t = time_calls("pseudo-inverse (DLS) step", pinv.step, [(q, X) for X, q in ticks], repeat=3)
    drake_t = None
    drake_info = {}
    try:
        drake = DrakeIk()
        sub = ticks[:: max(1, len(ticks) // drake_poses)][: drake_poses]
        samples, success = [], []
        for X, q in sub:
            t0 = time.perf_counter()
            ok, _ = drake.solve(X, q)
            samples.append(time.perf_counter() - t0)
            success.append(ok)
        drake_t = Timing(f"Drake InverseKinematics ({drake.solver.solver_id().name()})", np.array(samples))
        drake_info = {"solver": drake.solver.solver_id().name(), "success_rate": float(np.mean(success))}
    except Exception as e:  # pydrake or the model files missing: report, do not fail the benchmark
        print(f"  Drake IK skipped: {e}")

    ref = next(t for t in timings if t.name.endswith("min_space"))
    rows = timings + nm_timings + [pinv_t] + ([drake_t] if drake_t else [])
    print_table(f"Redundancy resolution on {len(tip_paths)} trocar paths x {poses} ticks (ratio to solve() min_space)",
                rows, reference=ref)
    print("\n  speed-ups of solve() (same poses, same run)")
    for t, nm in zip(timings, nm_timings):
        line = f"    {t.name:28s} {nm.median / t.median:7.1f}x vs Nelder-Mead"
        if drake_t:
            line += f"  {drake_t.median / t.median:7.1f}x vs Drake IK"
        print(line + f"   ok {ok_rates[t.name.split()[-1]]:.1%}")
    print(f"\n  failures per cost at {1 / res.dt:.0f} Hz on the {len(tip_paths)} paths "
          f"({len(tip_paths) * poses} ticks, no recovery): " + ", ".join(f"{k} {sum(v)}" for k, v in failures.items())
          + f" (eps_anticipate {res.eps_anticipate:g} rad); without the anticipation zone: "
          + ", ".join(f"{k} {v}" for k, v in failures_off.items()))
    print("\n  rates beside the paper (Hz)")
    for k, v in PAPER_HZ.items():
        print(f"    paper: {k:34s} {v:10.0f} Hz")
    for t in rows:
        print(f"    here:  {t.name:34s} {t.rate_hz:10.0f} Hz")
    targets = {
        "min_space_median_le_30us": next(t for t in timings if t.name.endswith("min_space")).median <= 30e-6,
        "all_median_le_100us": all(t.median <= 100e-6 for t in timings),
        "all_p99_le_250us": all(t.p99 <= 250e-6 for t in timings),
        "ge_10x_vs_nelder_mead": all(nm.median / t.median >= 10 for t, nm in zip(timings, nm_timings)),
        "ge_10x_vs_drake": bool(drake_t) and all(drake_t.median / t.median >= 10 for t in timings),
    }
    followed = [i for i, n in enumerate(failures["joint_velocity"]) if n == 0]
    targets["zero_failures_where_joint_velocity_follows"] = all(failures[k][i] == 0 for k in failures for i in followed)
    print("\n  targets: " + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in targets.items()))
    for t in timings:
        name = t.name.split()[-1]
        figures[name] = t.as_dict() | {"ok_rate": ok_rates[name]}
    for nm in nm_timings:
        name = nm.name.split()[-1]
        figures[f"nelder_mead_{name}"] = nm.as_dict() | nm_agree[name]
    figures["pseudo_inverse_step"] = pinv_t.as_dict()
    if drake_t:
        figures["drake_ik"] = drake_t.as_dict() | drake_info
    figures["speedup_vs_nelder_mead"] = {t.name.split()[-1]: nm.median / t.median for t, nm in zip(timings, nm_timings)}
    if drake_t:
        figures["speedup_vs_drake"] = {t.name.split()[-1]: drake_t.median / t.median for t in timings}
    figures["failures"] = {k: sum(v) for k, v in failures.items()}
    figures["failures_per_path"] = failures
    figures["failures_without_anticipation"] = failures_off
    figures["paper_hz"] = PAPER_HZ
    figures["targets"] = targets
    return figures
