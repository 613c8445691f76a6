"""The arm-angle redundancy resolver (Sections II-C and III); see ``vf_drake.redundancy``."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation

from vf_drake.kinematics import OK, STRETCHED, IkSolution, IkStatus, LwrKinematics, _as_pose, step_window
from vf_drake.redundancy.costs import _branch_geometry, _Cost, cost_function
from vf_drake.redundancy.kernels import (
    ANTICIPATE_FACTOR,
    M33,
    R33,
    Arm,
    ArcFlag,
    Config,
    CostSpec,
    Limits,
    Margins,
    EPS_THETA,
    INVALID,
    MAX_ROOTS,
    REFERENCE_DT,
    STATUS_REASONS,
    TWO_PI,
    _geometry,
    _intervals,
    _joints_many,
    _resolve,
    plain,
)
from vf_drake.validation import as_vector

class Singularities(NamedTuple):
    """Section III for one tip pose: eta_2, eta_6 (arm angles of the circle points nearest the
    singular elbows of eqs 10-11), the left-hand sides of tests (13)-(14) [m], whether they hold
    (near2, near6), the half-widths of (15)-(16) [rad], the radius rho [m] and the minimal |q2|,
    |q6| on the circle [rad]."""

    eta_2: float
    eta_6: float
    test_13: float
    test_14: float
    near_2: bool
    near_6: bool
    half_width_15: float
    half_width_16: float
    rho: float
    min_abs_q2: float
    min_abs_q6: float


class RedundancyResolver:
    """Arm-angle redundancy resolution (Sections II-C and III) for the LWR 4+.

    cost: "min_space" (7, default), "joint_velocity" (5), "joint_limits" (6), "obstacles" (8), or a cost
        object; cost parameters are passed as keywords (dt, qd_max, q_center, elbow_target, obstacles).
    eps_theta: singular margin on |q2|, |q6| (and |q4|, stretched elbow) [rad], default 0.1.
    eps_l: threshold of tests (13)-(14) [m], default d3 eps_theta (used by exclusion="paper" and
        reported by ``singularities``).
    eps_approach: soft singular margin [rad], default 2 eps_theta: the search avoids |q2|, |q6| <
        eps_approach and leaves that zone as fast as the velocity window allows when the tip's motion
        carries the elbow into it; eps_approach = eps_theta disables it (then an elbow at the
        singular zone's birth point, where cost 7 puts it, is trapped: ok=False).
    eps_anticipate: anticipation margin [rad], default ANTICIPATE_FACTOR eps_approach (0.3 at the
        default margins, ANTICIPATE); eps_anticipate = eps_approach disables it: in a continuous solve,
        an elbow in |q2| or |q6| < eps_anticipate (outside the soft zone) leaves that zone at
        ESCAPE_SHARE of the velocity window (the full window if that is not enough), ignoring the
        cost, so that it is away from the birth point of the soft zone before that zone is born (the
        point cost 7 prefers); the optimum of the cost is sought outside it. In a continuous solve the
        margin widens (up to 0.6 rad) to the elbow's own |q2| (|q6|) while the zone closes in (min |q2|
        on the circle smaller than at forward(q_previous)), and when joints 1/3 or 5/7 need more than
        half their velocity window at the same arm angle. Outside the zones the cost moves the elbow
        toward its optimum at most at ESCAPE_SHARE of the window beyond what the tip's motion needs
        (a return after an escape is as slow as the escape; ``_rate_cap``).
    exclusion: "exact" (|q2|, |q6| >= eps_theta exactly, default) or "paper" (eqs 13-16 as written).
    dt: control period [s] of the velocity window (and of cost 5), default 1/250 s.
    velocity_limits: keep every joint within qd_max dt of q_previous in continuous solves (default True).
    acceleration_limits: (7,) a_max [rad/s^2] of the acceleration window (None, the default: none).
        With them and velocity_limits, a continuous solve given ``dq_previous`` (the previous step
        q_previous - q before it [rad]) keeps every joint's step in ``kinematics.step_window``
        within +- qd_max dt: with stop=True (the default) it grows by at most a_max dt^2 from
        dq_previous and may shrink or stop at once, the steps the joint guard
        (vf_drake.systems.guard) passes whole, so the guard never cuts a joint-space chord across
        the trocar-consistent plan toward a target that ran ahead of it (the window always holds
        a stop, so ``approach`` always finds a step); stop=False: acceleration limited both ways,
        the steps the station's interpolation reaches exactly.
    scan_points: points of the scan before the bounded refinement (costs 5, 6, 8), default 48.
    """

    def __init__(
        self,
        kin: LwrKinematics,
        cost="min_space",
        *,
        eps_theta: float = EPS_THETA,
        eps_l: float | None = None,
        eps_approach: float | None = None,
        eps_anticipate: float | None = None,
        exclusion: str = "exact",
        dt: float = REFERENCE_DT,
        velocity_limits: bool = True,
        acceleration_limits=None,
        scan_points: int = 48,
        tol: float = 1e-10,
        **cost_params,
    ):
        if not isinstance(kin, LwrKinematics):
            raise ValueError("kin must be an LwrKinematics")
        if not (math.isfinite(eps_theta) and 0.0 < eps_theta < 0.5 * math.pi):
            raise ValueError(f"eps_theta must be in (0, pi/2), got {eps_theta}")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be finite and > 0, got {dt}")
        if exclusion not in ("exact", "paper"):
            raise ValueError(f"exclusion must be 'exact' or 'paper', got {exclusion!r}")
        if int(scan_points) < 3:
            raise ValueError("scan_points must be >= 3")
        self.kin = kin
        self.eps_theta = float(eps_theta)
        self.eps_l = float(kin.d3 * eps_theta if eps_l is None else eps_l)
        self.eps_approach = float(2.0 * eps_theta if eps_approach is None else eps_approach)
        if not (math.isfinite(self.eps_approach) and self.eps_approach >= self.eps_theta):
            raise ValueError(f"eps_approach must be >= eps_theta, got {eps_approach}")
        if eps_anticipate is None:
            eps_anticipate = ANTICIPATE_FACTOR * self.eps_approach
            if eps_anticipate >= math.pi:
                eps_anticipate = self.eps_approach
        self.eps_anticipate = float(eps_anticipate)
        if not (math.isfinite(self.eps_anticipate) and self.eps_approach <= self.eps_anticipate < math.pi):
            raise ValueError(f"eps_anticipate must be in [eps_approach, pi), got {eps_anticipate}")
        self.exclusion = exclusion
        self.dt = float(dt)
        self.velocity_limits = bool(velocity_limits)
        self.scan_points = int(scan_points)
        self.tol = float(tol)
        if isinstance(cost, _Cost):
            if cost_params:
                raise ValueError("cost parameters go to the cost object, not the resolver")
            self.cost = cost
        else:
            if cost == "joint_velocity":
                cost_params.setdefault("dt", self.dt)
            self.cost = cost_function(cost, kin, **cost_params)
        self._lo = np.ascontiguousarray(kin.q_min, dtype=float)
        self._hi = np.ascontiguousarray(kin.q_max, dtype=float)
        step = kin.qd_max * self.dt if self.velocity_limits else np.full(7, 4.0 * math.pi)
        self._dq = np.ascontiguousarray(step, dtype=float)
        self.acceleration_limits = None
        self._accel = None  # a_max dt^2 [rad], the acceleration window's growth per step
        if acceleration_limits is not None:
            acc = as_vector(acceleration_limits, 7, "acceleration_limits")
            if np.any(acc <= 0):
                raise ValueError(f"acceleration_limits must be > 0, got {acc}")
            self.acceleration_limits = acc
            if self.velocity_limits:
                self._accel = np.ascontiguousarray(acc * self.dt * self.dt)
        self._paper = exclusion == "paper"
        self._margins = Margins(self.eps_theta, self.eps_approach, self.eps_anticipate, self.eps_l, self._paper)
        # kernel parameters; for cost (5) the kernel writes q_previous as the target itself
        self._cp = np.ascontiguousarray(self.cost.params(np.zeros(7)), dtype=float)
        self._arm = Arm(kin._geom, kin._ref, kin._offsets)
        self._config = Config(Limits(self._lo, self._hi, self._dq), self._arm, self._margins,
                              CostSpec(int(self.cost.kind), self._cp, self.scan_points, self.tol))
        self._plain = plain(self._config)  # what the entry kernels take (fast dispatch)

    @property
    def cost_name(self) -> str:
        return self.cost.name

    def solve(self, X_BT, q_previous, continuous: bool = True, dq_previous=None, stop: bool = True) -> IkSolution:
        """The optimal configuration for tip pose X_BT next to q_previous (see the module docstring).

        dq_previous (7,) [rad]: the previous step, for the acceleration window of a continuous solve
        (see ``acceleration_limits``; ignored without them), stop: its kind (``step_window``). Returns IkSolution(q, ok, reason, eta,
        code); when not ok, q is a copy of q_previous (the hold value, never a new pose) and eta its
        arm angle; ``code`` is an ``IkStatus``.
        """
        X = np.ascontiguousarray(X_BT, dtype=float)
        qp = np.ascontiguousarray(q_previous, dtype=float)
        if X.shape != (4, 4):
            _as_pose(X)
        if qp.shape != (7,):
            as_vector(qp, 7, "q_previous")
        q = np.empty(7)
        if dq_previous is not None and self._accel is not None and continuous:
            dqp = np.ascontiguousarray(dq_previous, dtype=float)
            if dqp.shape != (7,) or not math.isfinite(float(dqp @ dqp)):
                as_vector(dqp, 7, "dq_previous")
            bounds = step_window(dqp, self._dq, self._accel, bool(stop), np.empty((2, 7)))
            status, eta, _, _ = _resolve(X, qp, self._plain, True, q, bounds)
        else:
            status, eta, _, _ = _resolve(X, qp, self._plain, bool(continuous), q)
        if status >= INVALID:  # the kernel found NaN/inf or a non-rotation: raise the full message
            _as_pose(X)
            as_vector(qp, 7, "q_previous")
        if status != OK:
            return IkSolution(qp.copy(), False, STATUS_REASONS[status], float(eta), IkStatus(status))
        return IkSolution(q, True, "", float(eta), IkStatus.OK)

    def approach(self, X_BT, q_previous, bisections: int = 12, dq_previous=None) -> IkSolution:
        """``solve`` that recovers after a hold: when the target is farther than one tick
        (``VELOCITY`` or ``Q4_VELOCITY``, e.g. after a failure held q_previous while the tip moved on),
        q is the step toward it, the solution at the tip pose the fraction s of the way from
        forward(q_previous) to X_BT, with the largest s (by bisection) that the velocity window
        allows; ok stays False (with that reason and code) until the target itself is reached.
        Between two poses of one trocar the intermediate pose keeps that trocar (its instrument
        axis turns about the point where the two axes meet). Any other failure holds q_previous.
        dq_previous: the previous step, for the acceleration window of every solve (``solve``)."""
        sol = self.solve(X_BT, q_previous, dq_previous=dq_previous)
        if sol.ok or sol.code not in (IkStatus.VELOCITY, IkStatus.Q4_VELOCITY):
            return sol
        qp = sol.q
        X0 = self.kin.forward(qp)
        X1 = _as_pose(X_BT)
        best = None
        lo, hi = 0.0, 1.0
        for _ in range(int(bisections)):
            f = 0.5 * (lo + hi)
            step = self.solve(_intermediate_pose(X0, X1, f), qp, dq_previous=dq_previous)
            if step.ok:
                lo, best = f, step
            else:
                hi = f
        if best is None:
            return sol
        return IkSolution(best.q, False, sol.reason, best.eta, sol.code)

    def solve_path(self, poses, q0, continuous: bool = True, start_global: bool = False, recover: bool = True):
        """Solve a sequence of tip poses (N, 4, 4) from q0 (7,): (Q (N, 7), etas (N,), ok (N,)).

        Each solve starts from the previous solution; when a step fails, Q holds the step toward
        the target of ``approach`` (recover=True, the default: the path is caught up within the
        limits) or q_previous (recover=False). q0 should be a configuration at (or one tick from)
        poses[0]; with start_global=True the first pose is solved with continuous=False in the
        branch of q0 instead (a jump from q0 is then allowed)."""
        poses = np.asarray(poses, dtype=float)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise ValueError(f"poses must be (N, 4, 4), got {poses.shape}")
        q = as_vector(q0, 7, "q0").copy()
        n = poses.shape[0]
        Q = np.empty((n, 7))
        etas = np.empty(n)
        ok = np.empty(n, dtype=bool)
        for i in range(n):
            first = start_global and i == 0
            if continuous and recover and not first:
                sol = self.approach(poses[i], q)
            else:
                sol = self.solve(poses[i], q, continuous=continuous and not first)
            q = sol.q
            Q[i], etas[i], ok[i] = q, sol.eta, sol.ok
        return Q, etas, ok

    # -- intervals ---------------------------------------------------------------------------

    def _interval_list(self, X_BT, q_previous, mask: ArcFlag, complement: bool = False) -> list[tuple[float, float]]:
        X = _as_pose(X_BT)
        qp = np.zeros(7) if q_previous is None else as_vector(q_previous, 7, "q_previous")
        out_lo = np.empty(MAX_ROOTS)
        out_hi = np.empty(MAX_ROOTS)
        m = _intervals(X, qp, self._plain, int(mask), complement, out_lo, out_hi)
        if m < 0:  # unreachable or stretched pose: no arm angle at all
            return []
        return _split_at_pi(out_lo[:m], out_hi[:m])

    def feasible_intervals(self, X_BT, q_previous) -> list[tuple[float, float]]:
        """Arm-angle intervals (lo, hi) within [-pi, pi] where all seven joints of the branch of
        q_previous are within their position limits (exact, closed form; an interval through +-pi
        is returned as two pieces). Joint 4 does not depend on eta: if it is outside, the list is
        empty; so it is for an unreachable or stretched pose."""
        q4 = self._q4(X_BT, q_previous)
        if q4 is not None and not (self._lo[3] <= q4 <= self._hi[3]):
            return []
        return self._interval_list(X_BT, q_previous, ArcFlag.LIMITS)

    def excluded_intervals(self, X_BT, q_previous=None, exact: bool = False) -> list[tuple[float, float]]:
        """Singular arm-angle intervals (lo, hi) within [-pi, pi] that the search avoids: the soft
        zones around eta_2 and eta_6, |q2| or |q6| < eps_approach (see ``_keepout``), or eqs
        (15)-(16) with exclusion="paper". exact=True: the hard zones, |q2| or |q6| < eps_theta,
        exactly. They do not depend on the branch."""
        return self._interval_list(X_BT, q_previous, ArcFlag.HARD if exact else ArcFlag.SOFT, complement=True)

    def admissible_intervals(self, X_BT, q_previous) -> list[tuple[float, float]]:
        """The search set of ``solve(..., continuous=False)``: feasible minus excluded intervals."""
        q4 = self._q4(X_BT, q_previous)
        if q4 is not None and (not (self._lo[3] <= q4 <= self._hi[3]) or abs(q4) < self.eps_theta):
            return []
        return self._interval_list(X_BT, q_previous, ArcFlag.LIMITS | ArcFlag.SOFT)

    def _q4(self, X_BT, q_previous):
        qp = np.zeros(7) if q_previous is None else as_vector(q_previous, 7, "q_previous")
        status, b = _geometry(_as_pose(X_BT), qp, self.kin._geom, self.kin._ref)
        return None if status not in (OK, STRETCHED) else float(b.q4)

    def joints(self, X_BT, etas, q_previous) -> np.ndarray:
        """Joint vectors (n, 7) of the branch of q_previous at arm angles etas (closed form, no limits)."""
        etas = np.ascontiguousarray(np.atleast_1d(np.asarray(etas, dtype=float)))
        b = _branch_geometry(self.kin, X_BT, as_vector(q_previous, 7, "q_previous"))
        Q = np.empty((etas.shape[0], 7))
        _joints_many(b, etas, Q)
        return Q

    def singularities(self, X_BT) -> Singularities:
        """Section III quantities (eqs 10-16) for tip pose X_BT; see ``Singularities``."""
        kin = self.kin
        X = _as_pose(X_BT)
        circle = kin.elbow_circle(X)
        C, rho, x_c, y_c = circle.center, circle.radius, circle.x_c, circle.y_c
        S, W = circle.shoulder, circle.wrist
        E2 = np.array([0.0, 0.0, kin.d1 + kin.d3])  # eq (10)
        E6 = X[:3, 3] - (kin.d5 + kin.d7 + kin.tool_length) * X[:3, 2]  # eq (11) at the tip
        t13 = abs(np.linalg.norm(E2 - W) - kin.d5)
        t14 = abs(np.linalg.norm(E6 - S) - kin.d3)
        e2 = math.atan2(np.dot(E2 - C, y_c), np.dot(E2 - C, x_c))
        e6 = math.atan2(np.dot(E6 - C, y_c), np.dot(E6 - C, x_c))
        # exact minima by the cosine-type form: max of cos q = a + hypot(b, c)
        coef = _branch_geometry(kin, X, np.ones(7)).coef
        cmax2 = min(1.0, coef[R33, 0] + math.hypot(coef[R33, 1], coef[R33, 2]))
        cmax6 = min(1.0, coef[M33, 0] + math.hypot(coef[M33, 1], coef[M33, 2]))
        inf = float("inf")
        return Singularities(
            e2, e6, float(t13), float(t14), bool(t13 <= self.eps_l), bool(t14 <= self.eps_l),
            kin.d3 / rho * self.eps_theta if rho > 0 else inf, kin.d5 / rho * self.eps_theta if rho > 0 else inf,
            float(rho), math.acos(cmax2), math.acos(cmax6),
        )

    def cost_at(self, X_BT, etas, q_previous) -> np.ndarray:
        """The resolver's cost at arm angles etas (branch of q_previous)."""
        return self.cost.evaluate(etas, X_BT, q_previous)


def _intermediate_pose(X0, X1, f: float) -> np.ndarray:
    """The tip pose the fraction f of the way from X0 to X1 (4, 4): the tip on the segment, the
    rotation by the fraction f of the relative rotation (slerp), then turned so that the instrument
    axis z passes through the point where the axes of X0 and X1 meet (the trocar, for two poses of
    one trocar); parallel or skew axes keep the slerp."""
    p0, p1 = X0[:3, 3], X1[:3, 3]
    z0, z1 = X0[:3, 2], X1[:3, 2]
    R0 = Rotation.from_matrix(X0[:3, :3])
    R = (R0 * Rotation.from_rotvec(f * (R0.inv() * Rotation.from_matrix(X1[:3, :3])).as_rotvec())).as_matrix()
    p = p0 + f * (p1 - p0)
    n = np.cross(z0, z1)
    nn = float(n @ n)
    if nn > 1e-12:  # closest points of the two axes p0 + a z0 and p1 + b z1
        d = p1 - p0
        a = float(np.cross(d, z1) @ n) / nn
        b = float(np.cross(d, z0) @ n) / nn
        c0, c1 = p0 + a * z0, p1 + b * z1
        if np.linalg.norm(c0 - c1) < 1e-6 and a < 0.0 and b < 0.0:  # they meet, behind both tips
            z = p - 0.5 * (c0 + c1)
            z /= np.linalg.norm(z)
            axis = np.cross(R[:, 2], z)
            s, c = np.linalg.norm(axis), float(R[:, 2] @ z)
            if s > 1e-15:
                R = Rotation.from_rotvec(axis / s * math.atan2(s, c)).as_matrix() @ R
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = p
    return X


def _split_at_pi(lo, hi):
    out = []
    for a, b in zip(lo, hi):
        a, b = float(a), float(b)
        if b - a >= TWO_PI - 1e-15:
            out.append((-math.pi, math.pi))
        elif b > math.pi:
            out.append((a, math.pi))
            out.append((-math.pi, b - TWO_PI))
        else:
            out.append((a, b))
    out.sort()
    return out
