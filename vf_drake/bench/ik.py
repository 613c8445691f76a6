"""Closed-form arm-angle IK (eqs 2-4) against Drake's InverseKinematics (SNOPT) on the same poses."""

from __future__ import annotations

import math

import numpy as np

from vf_drake import models
from vf_drake.bench import Timing, print_table, time_calls
from vf_drake.kinematics import LwrKinematics


def random_reachable_poses(kin: LwrKinematics, n: int, seed: int):
    """n random configurations within 90% of the limits, with their tip poses and arm angles."""
    rng = np.random.default_rng(seed)
    Q = rng.uniform(0.9 * kin.q_min, 0.9 * kin.q_max, size=(n, 7))
    X = kin.forward_batch(Q)
    etas = np.array([kin.arm_angle(q) for q in Q])
    return Q, X, etas


def pose_error(X_a, X_b) -> tuple[float, float]:
    """Position [m] and rotation angle [rad] between two poses."""
    dp = float(np.linalg.norm(X_a[:3, 3] - X_b[:3, 3]))
    chord = float(np.linalg.norm(X_a[:3, :3] - X_b[:3, :3])) / (2.0 * math.sqrt(2.0))
    return dp, 2.0 * math.asin(min(1.0, chord))  # exact for small angles, unlike acos of the trace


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


def run(*, poses: int = 200, seed: int = 0, batch_etas: int = 64) -> dict:
    """Time the closed-form IK on `poses` random reachable poses (seed `seed`) against Drake's
    InverseKinematics, and the batch at `batch_etas` arm angles per pose."""
    kin = LwrKinematics()
    Q, X, etas = random_reachable_poses(kin, poses, seed)
    rng = np.random.default_rng(seed + 1)
    guesses = Q + rng.normal(0.0, 0.2, Q.shape)  # a control loop's warm start: near, not at, the answer

    ours = time_calls("closed form inverse()", kin.inverse, [(X[i], etas[i], Q[i]) for i in range(len(Q))], repeat=5)
    ours_err = [pose_error(kin.forward(kin.inverse(X[i], etas[i], Q[i]).q), X[i]) for i in range(len(Q))]

    drake = DrakeIk()
    solved = []
    drake_samples = []
    import time

    for i in range(len(Q)):
        t0 = time.perf_counter()
        ok, q = drake.solve(X[i], guesses[i])
        drake_samples.append(time.perf_counter() - t0)
        solved.append((ok, q))
    drake_t = Timing("Drake InverseKinematics (" + drake.solver.solver_id().name() + ")", np.array(drake_samples))
    drake_err = [pose_error(kin.forward(q), X[i]) for i, (ok, q) in enumerate(solved)]
    drake_success = float(np.mean([ok for ok, _ in solved]))

    # Batch throughput: every pose at batch_etas arm angles.
    etas_grid = np.linspace(-math.pi, math.pi, batch_etas, endpoint=False)
    Xb = np.repeat(X, batch_etas, axis=0)
    Eb = np.tile(etas_grid, len(Q))
    kin.inverse_batch(Xb[:10], Eb[:10])
    batch = time_calls("inverse_batch (all poses x etas)", kin.inverse_batch, [(Xb, Eb)], repeat=5, warmup=1)
    batch_rate = Xb.shape[0] / batch.median

    print_table(f"IK on {len(Q)} random reachable poses (same poses, same run)", [ours, drake_t], reference=ours)
    e_ours = np.array(ours_err)
    e_drake = np.array(drake_err)
    print(f"  closed form: max position error {e_ours[:, 0].max():.2e} m, max rotation error {e_ours[:, 1].max():.2e} rad")
    print(
        f"  Drake IK:    success {drake_success:.0%}, median position error {np.median(e_drake[:, 0]):.2e} m, "
        f"median rotation error {np.median(e_drake[:, 1]):.2e} rad"
    )
    print(f"  batch: {batch_rate:,.0f} poses/s ({batch_etas} arm angles x {len(Q)} poses per call)")
    ratio = drake_t.median / ours.median
    print(f"  closed form is {ratio:.0f}x faster than Drake's solver (target >= 50x, median <= 20 us)")
    return {
        "poses": len(Q),
        "inverse": ours.as_dict(),
        "drake_ik": drake_t.as_dict() | {"solver": drake.solver.solver_id().name(), "success_rate": drake_success},
        "speedup_vs_drake": ratio,
        "inverse_max_position_error_m": float(e_ours[:, 0].max()),
        "inverse_max_rotation_error_rad": float(e_ours[:, 1].max()),
        "drake_median_position_error_m": float(np.median(e_drake[:, 0])),
        "drake_median_rotation_error_rad": float(np.median(e_drake[:, 1])),
        "batch_poses_per_s": batch_rate,
    }
