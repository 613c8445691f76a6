"""Baselines and references of the resolver: the paper's Nelder-Mead search, the same scan refined
by scipy, and the damped pseudo-inverse differential IK of Table II. Each has the resolver's
interface, ``solve(X_BT, q_previous, continuous=True) -> IkSolution``."""

from __future__ import annotations

import math

import numpy as np

from vf_drake.kinematics import OK, REASONS, IkSolution, IkStatus, LwrKinematics, _as_pose, _forward, _wrap
from vf_drake.redundancy.kernels import (
    ADMISSIBLE,
    BLOCKED,
    ESCAPE_SHARE,
    F_CLEAR,
    F_LIMITS,
    F_SOFT,
    K_QUADRATIC_WRAPPED,
    MAX_ROOTS,
    REFERENCE_DT,
    TWO_PI,
    ZONES_SHAPE,
    Search,
    Window,
    _angular_distance_to,
    _anticipation,
    _classify,
    _critical,
    _geometry,
    _local_component,
    _merge,
    _nearest_in,
    _rate_cap,
    _rotation_error,
    _share,
)
from vf_drake.redundancy.resolver import RedundancyResolver
from vf_drake.validation import as_vector

def solve_nelder_mead(resolver: RedundancyResolver, X_BT, q_previous, continuous: bool = True,
                      x0=None, xatol: float = 1e-9, fatol: float = 1e-14) -> IkSolution:
    """The paper's approach (reference): Nelder-Mead (scipy) on w(eta), one closed-form IK per
    evaluation (``kin.inverse`` in the branch nearest q_previous), the constraints as a penalty
    (outside the interval the resolver searches, w = 1e6 + distance). Starts at the arm angle of
    q_previous (or x0); returns the same kind of result as ``resolver.solve``."""
    from scipy.optimize import minimize

    kin = resolver.kin
    X, qp, intervals = _checked_search(resolver, X_BT, q_previous, continuous)
    if not intervals:
        return _failure(qp, IkStatus.NO_ADMISSIBLE, kin.arm_angle(qp))
    cost = resolver.cost

    def w(x):
        eta = float(x[0])
        d = min(_angular_distance_to(eta, a, b) for a, b in intervals)
        if d > 0.0:
            return 1e6 + d
        sol = kin.inverse(X, eta, qp)
        if not sol.ok:
            return 1e6
        E = kin.points(sol.q).elbow
        return float(cost.from_arrays(sol.q[None], E[None], qp)[0])

    eta0 = kin.arm_angle(qp) if x0 is None else float(x0)
    if min(_angular_distance_to(eta0, a, b) for a, b in intervals) > 0.0:
        a, b = min(intervals, key=lambda ab: _angular_distance_to(eta0, *ab))
        eta0 = 0.5 * (a + b)
    r = minimize(w, [eta0], method="Nelder-Mead",
                 options={"xatol": xatol, "fatol": fatol, "initial_simplex": [[eta0], [eta0 + 0.05]]})
    eta = _wrap(float(r.x[0]))
    sol = kin.inverse(X, eta, qp)
    if not sol.ok or r.fun >= 1e6:
        return _failure(qp, IkStatus.NOT_CONVERGED, eta)
    return _capped(resolver, X, qp, eta, intervals, continuous)


def solve_scipy(resolver: RedundancyResolver, X_BT, q_previous, continuous: bool = True,
                scan_points: int | None = None, xatol: float = 1e-10) -> IkSolution:
    """Reference of the resolver's optimiser: the same search interval(s), scanned with
    ``cost.evaluate`` and refined by scipy's bounded scalar search (``minimize_scalar``, method
    "bounded") around the best scan point. Cost (7) is scanned and refined like the others."""
    from scipy.optimize import minimize_scalar

    kin = resolver.kin
    X, qp, intervals = _checked_search(resolver, X_BT, q_previous, continuous)
    if not intervals:
        return _failure(qp, IkStatus.NO_ADMISSIBLE, kin.arm_angle(qp))
    n_turn = resolver.scan_points if scan_points is None else int(scan_points)
    best_eta, best_cost = None, np.inf
    for a, b in intervals:
        if b - a >= TWO_PI:
            e0 = kin.arm_angle(qp)
            a, b = e0 - math.pi, e0 + math.pi
        n = max(8, min(n_turn, int(math.ceil(n_turn * (b - a) / TWO_PI)) + 1))
        grid = np.linspace(a, b, n)
        c = resolver.cost.evaluate(grid, X, qp)
        k = int(np.argmin(c))
        lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, n - 1)]
        r = minimize_scalar(lambda e: float(resolver.cost.evaluate([e], X, qp)[0]), bounds=(lo, hi),
                            method="bounded", options={"xatol": xatol})
        for e, f in ((float(r.x), float(r.fun)), (grid[k], float(c[k]))):
            if f < best_cost:
                best_eta, best_cost = e, f
    return _capped(resolver, X, qp, _wrap(best_eta), intervals, continuous)


def _capped(resolver, X, qp, eta: float, intervals, continuous: bool) -> IkSolution:
    """The solution at the optimum eta of the search interval, or in a continuous solve (costs but
    5) the resolver's rate cap of the step toward it (``_rate_cap``, the same rule as ``solve``)."""
    kin = resolver.kin
    if continuous and resolver.cost.kind != K_QUADRATIC_WRAPPED:
        _, br = _geometry(X, qp, kin._geom, kin._ref)
        a, b = intervals[0]
        eta_prev = kin.arm_angle(qp)
        x0 = _nearest_in(eta_prev, a, b)
        x = (eta - a) % TWO_PI + a
        q = np.empty(7)
        limit = max(ESCAPE_SHARE, _share(br, eta_prev, qp, resolver._dq, q))
        eta = _wrap(_rate_cap(br, x0, x if x <= b else eta, qp, resolver._dq, limit, q))
    return IkSolution(resolver.joints(X, [eta], qp)[0], True, "", eta, IkStatus.OK)


def _failure(q_previous, code: IkStatus, eta: float) -> IkSolution:
    """ok=False holding q_previous (a copy), with the reason of ``code``."""
    return IkSolution(q_previous.copy(), False, REASONS[code], float(eta), code)


class _ReferenceResolver:
    """A reference search function with the resolver interface; ``options`` go to the function."""

    def __init__(self, resolver: RedundancyResolver, **options):
        self.resolver = resolver
        self.kin = resolver.kin
        self.options = options

    def solve(self, X_BT, q_previous, continuous: bool = True) -> IkSolution:
        return self.search(self.resolver, X_BT, q_previous, continuous, **self.options)


class NelderMeadResolver(_ReferenceResolver):
    """``solve_nelder_mead`` (the paper's search) with the resolver interface."""

    search = staticmethod(solve_nelder_mead)


class ScipyResolver(_ReferenceResolver):
    """``solve_scipy`` (the resolver's scan refined by scipy) with the resolver interface."""

    search = staticmethod(solve_scipy)


def _checked_search(resolver, X_BT, q_previous, continuous):
    """(X, q_previous, intervals): the validated pose and q_previous (ValueError naming the field)
    and the interval(s) that ``solve`` searches (see ``_search_interval``)."""
    X = _as_pose(X_BT)
    qp = as_vector(q_previous, 7, "q_previous")
    return X, qp, _search_interval(resolver, X, qp, continuous)


def _search_interval(resolver, X, qp, continuous):
    """The interval(s) (unwrapped) that ``solve`` searches for this pose and q_previous (its
    primary search; empty when solve would fail or fall back inside the soft zone)."""
    kin = resolver.kin
    status, b = _geometry(X, qp, kin._geom, kin._ref)
    if status != OK:
        return []
    w = Window(resolver._lo, resolver._hi, qp, resolver._dq if continuous else np.full(7, 4.0 * math.pi))
    roots = np.empty(MAX_ROOTS)
    zones = np.zeros(ZONES_SHAPE)
    m = resolver._margins
    q = np.empty(7)
    eta_prev = kin.arm_angle(qp)
    if continuous:
        m = _anticipation(b, eta_prev, w, m, resolver._arm, q)
    n = _critical(b, X, w, m, kin._geom, roots, zones)
    search = Search(b, X, w, m, kin._geom, zones, q)
    if continuous:
        iv = np.empty(2)
        if not _local_component(search, roots, n, eta_prev, ADMISSIBLE | F_CLEAR, BLOCKED, iv):
            return []
        a, e = float(iv[0]), float(iv[1])
        if e - a >= TWO_PI:
            a, e = eta_prev - math.pi, eta_prev + math.pi
        # solve leaves for its escape (mode 1) a clear arc that only a faster jump than the rate cap reaches
        limit = max(ESCAPE_SHARE, _share(b, eta_prev, qp, w.dq, q))
        return [(a, e)] if _share(b, _nearest_in(eta_prev, a, e), qp, w.dq, q) <= limit else []
    flags = np.empty(MAX_ROOTS, dtype=np.int64)
    for i in range(max(n, 1)):
        flags[i] = _classify(search, i, roots, n)
    lo = np.empty(MAX_ROOTS)
    hi = np.empty(MAX_ROOTS)
    k = _merge(roots, flags, n, F_LIMITS | F_SOFT, lo, hi)
    return [(float(lo[i]), float(hi[i])) for i in range(k)]


class PseudoInverseIK:
    """The pseudo-inverse baseline of Table II: differential IK on the 6-D trocar-constrained tip pose
    with the damped least-squares pseudo-inverse J^T (J J^T + damping^2 I)^-1, no null-space term,
    integrated at the reference rate: q_next = q + J^# [gain e_rot; gain e_pos], e the pose error
    (axis-angle, position) to the desired pose, i.e. qdot = J^# (gain e / dt) held for dt.

    dt [s], damping [-, mixing rad and m], gain in (0, 1] (fraction of the error removed per step),
    clip_velocity: scale the step to qd_max dt (off by default, as the paper's baseline).
    """

    def __init__(self, kin: LwrKinematics, dt: float = REFERENCE_DT, damping: float = 1e-3, gain: float = 1.0,
                 clip_velocity: bool = False):
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be finite and > 0, got {dt}")
        if not (math.isfinite(damping) and damping >= 0):
            raise ValueError(f"damping must be finite and >= 0, got {damping}")
        if not (0.0 < gain <= 1.0):
            raise ValueError(f"gain must be in (0, 1], got {gain}")
        self.kin = kin
        self.dt = float(dt)
        self.damping = float(damping)
        self.gain = float(gain)
        self.clip_velocity = bool(clip_velocity)

    def step(self, q, X_BT_desired) -> np.ndarray:
        """One integration step from q toward X_BT_desired: q_next (7,)."""
        q = as_vector(q, 7, "q")
        Xd = _as_pose(X_BT_desired, "X_BT_desired")
        kin = self.kin
        X = _forward(q, kin._offsets, kin.tool_length)
        e = np.empty(6)
        e[:3] = _rotation_error(Xd[:3, :3], X[:3, :3])
        e[3:] = Xd[:3, 3] - X[:3, 3]
        J = kin.jacobian(q)
        A = J @ J.T
        A[np.diag_indices(6)] += self.damping**2
        dq = J.T @ np.linalg.solve(A, self.gain * e)
        if self.clip_velocity:
            lim = kin.qd_max * self.dt
            s = np.max(np.abs(dq) / lim)
            if s > 1.0:
                dq /= s
        return q + dq

    def solve(self, X_BT, q_previous, continuous: bool = True, max_steps: int = 200,
              tolerance: float = 1e-9) -> IkSolution:
        """The resolver interface: continuous=True is one ``step`` from q_previous (what the loop
        commands next tick); continuous=False iterates steps until the pose error is below
        ``tolerance`` (rad and m) or ``max_steps``. ok=False (q a copy of q_previous) when the
        result leaves the joint limits, is not finite, or (continuous=False) does not converge.
        eta is the arm angle of the result."""
        qp = as_vector(q_previous, 7, "q_previous")
        Xd = _as_pose(X_BT)
        q = self.step(qp, Xd)
        if not continuous:
            for _ in range(int(max_steps)):
                if self.pose_error(q, Xd) <= tolerance:
                    break
                q = self.step(q, Xd)
            else:
                return _failure(qp, IkStatus.NOT_CONVERGED, self.kin.arm_angle(qp))
        if not np.all(np.isfinite(q)):
            return _failure(qp, IkStatus.NOT_FINITE, self.kin.arm_angle(qp))
        if not self.kin.within_limits(q):
            return _failure(qp, IkStatus.OUTSIDE_LIMITS, self.kin.arm_angle(qp))
        return IkSolution(q, True, "", self.kin.arm_angle(q), IkStatus.OK)

    def pose_error(self, q, X_BT_desired) -> float:
        """max(|axis-angle error| [rad], |position error| [m]) of q's tip pose to X_BT_desired."""
        kin = self.kin
        X = _forward(np.ascontiguousarray(q, dtype=float), kin._offsets, kin.tool_length)
        e_rot = _rotation_error(X_BT_desired[:3, :3], X[:3, :3])
        return max(float(np.linalg.norm(e_rot)), float(np.linalg.norm(X_BT_desired[:3, 3] - X[:3, 3])))

    def run(self, q0, poses) -> np.ndarray:
        """Integrate along the poses (N, 4, 4) from q0: the joint vectors (N, 7) after each step."""
        poses = np.asarray(poses, dtype=float)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise ValueError(f"poses must be (N, 4, 4), got {poses.shape}")
        q = as_vector(q0, 7, "q0")
        out = np.empty((poses.shape[0], 7))
        for i in range(poses.shape[0]):
            q = self.step(q, poses[i])
            out[i] = q
        return out
