"""Plain-numpy reference versions of the compiled kernels of ``vf_drake.redundancy.kernels``.

Written for reading, vectorised over arm angles where that helps, on the kernels' own named
structures (``Branch``, ``Margins``, ``Window``; the zones array of shape ``ZONES_SHAPE``).
tests/test_redundancy_kernels.py checks each against its kernel (``KERNEL_REFERENCES``).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.spatial.transform import Rotation

from vf_drake.kinematics import OK, IkStatus, LwrKinematics, _circle, _pose_error
from vf_drake.redundancy.kernels import (
    _SIDE_BIAS,
    ADMISSIBLE,
    BLOCKED,
    CENTRE,
    CLEAR_ZONE,
    ENTRIES,
    ESCAPE_SHARE,
    F_CLEAR,
    F_HARD,
    F_LIMITS,
    F_SOFT,
    F_WINDOW,
    F_ZONES,
    HALF,
    HARD_ZONE,
    INVALID,
    INVALID_POSE_INPUT,
    K_MIN_SPACE,
    K_OBSTACLES,
    K_QUADRATIC_WRAPPED,
    LIMIT_TOL,
    LOAD_TARGET,
    LOOKAHEAD_NEAR,
    M33,
    MAX_ANTICIPATE,
    R33,
    ROOT_TOL,
    SOFT_ZONE,
    TWO_PI,
    ZONE_FLAGS,
    ZONES_SHAPE,
    Arm,
    Branch,
    Config,
    CostSpec,
    Limits,
    Margins,
    Search,
    Window,
)

# Tangent-type joints j: q_j = atan2(n, d) with n = sign_n * entry_n and d = sign_d * entry_d, both
# times the branch sign s2 (joints 1, 3) or s6 (joints 5, 7): (entry of n, sign_n, entry of d, sign_d).
TANGENT = {0: ("R23", -1.0, "R13", -1.0), 2: ("R32", -1.0, "R31", 1.0),
           4: ("M23", -1.0, "M13", -1.0), 6: ("M32", -1.0, "M31", 1.0)}
# Cosine-type joints: q_j = s acos(entry).
COSINE = {1: "R33", 5: "M33"}


def entry(b: Branch, name: str, etas) -> np.ndarray:
    """Entry ``name`` of R_B3(eta) or M(eta) at the arm angles etas: coef . (1, cos eta, sin eta)."""
    etas = np.asarray(etas, dtype=float)
    a, bb, c = b.coef[ENTRIES.index(name)]
    return a + bb * np.cos(etas) + c * np.sin(etas)


def geometry(kin: LwrKinematics, X, q_prev) -> tuple[int, Branch]:
    """Reference of ``_geometry``: (status, Branch) of the branch (signs of q2, q4, q6) of q_prev.

    The elbow circle of eqs (2)-(3) and q4 of eq (4); R_B3(eta) = C_s + cos(eta) B_s + sin(eta) A_s
    is R_B3(0) turned about z_c (Rodrigues), and M(eta) = Ry(q4)^T R_B3(eta)^T R_BT. The coefficients
    are zero unless the status is OK."""
    status, S, W, C, rho, x_c, y_c, z_c, dsw = _circle(np.ascontiguousarray(X, dtype=float), kin._geom, kin._ref)
    s2, s4, s6 = (1.0 if q_prev[i] >= 0.0 else -1.0 for i in (1, 3, 5))
    d3, d5 = kin.d3, kin.d5
    q4 = s4 * math.atan2(dsw * rho / (d3 * d5), (dsw**2 - d3**2 - d5**2) / (2.0 * d3 * d5))
    coef = np.zeros((10, 3))
    if status != OK:
        return status, Branch(coef, C, x_c, y_c, z_c, S, W, rho, q4, s2, s6)
    # R_B3 at eta = 0: z3 along the upper arm, y3 the joint-4 axis, then turned about z_c (Rodrigues).
    E0 = C + rho * x_c
    u = (E0 - S) / d3
    f = (W - E0) / d5
    y3 = s4 * np.cross(u, f) / np.linalg.norm(np.cross(u, f))
    R0 = np.column_stack([np.cross(y3, u), y3, u])
    K = np.array([[0.0, -z_c[2], z_c[1]], [z_c[2], 0.0, -z_c[0]], [-z_c[1], z_c[0], 0.0]])
    Cs, Bs, As = np.outer(z_c, z_c) @ R0, -K @ K @ R0, K @ R0  # R_B3(eta) = Cs + cos Bs + sin As
    R = np.asarray(X, dtype=float)[:3, :3]
    Ry4T = Rotation.from_rotvec([0.0, -q4, 0.0]).as_matrix()  # Ry(q4)^T
    parts = [(Cs, Ry4T @ Cs.T @ R), (Bs, Ry4T @ Bs.T @ R), (As, Ry4T @ As.T @ R)]
    for k, name in enumerate(ENTRIES):
        i, j = int(name[1]) - 1, int(name[2]) - 1
        coef[k] = [(Rp if name[0] == "R" else Mp)[i, j] for Rp, Mp in parts]
    return OK, Branch(coef, C, x_c, y_c, z_c, S, W, rho, q4, s2, s6)


def lin(b: Branch, k: int, c, s):
    """Reference of ``_lin``: entry k at (cos eta, sin eta) = (c, s)."""
    return b.coef[k] @ np.array([1.0, c, s])


def joints(b: Branch, etas) -> np.ndarray:
    """Reference of ``_joints`` / ``_joints_many``: joint vectors (n, 7) at arm angles etas (the
    closed forms of the package docstring; q4 of eq (4) does not depend on eta)."""
    etas = np.atleast_1d(np.asarray(etas, dtype=float))
    Q = np.empty((etas.size, 7))
    for j, (num, sn, den, sd) in TANGENT.items():
        s = b.s2 if j < 3 else b.s6
        Q[:, j] = np.arctan2(s * sn * entry(b, num, etas), s * sd * entry(b, den, etas))
    for j, name in COSINE.items():
        s = b.s2 if j < 3 else b.s6
        first, second = ("R13", "R23") if j == 1 else ("M13", "M23")
        Q[:, j] = s * np.arctan2(np.hypot(entry(b, first, etas), entry(b, second, etas)), entry(b, name, etas))
    Q[:, 3] = b.q4
    return Q


def elbow(b: Branch, etas) -> np.ndarray:
    """Reference of ``_elbow``: elbow points (n, 3) of eq (2)."""
    etas = np.atleast_1d(np.asarray(etas, dtype=float))[:, None]
    return b.center + b.rho * (np.cos(etas) * b.x_c + np.sin(etas) * b.y_c)


def wrap(a):
    """Reference of ``_wrap``: angles wrapped to (-pi, pi]."""
    return -((-np.asarray(a, dtype=float) + math.pi) % TWO_PI - math.pi)


def add_roots(A, B, C) -> np.ndarray:
    """Reference of ``_add_roots``: the roots in (-pi, pi] of A + B cos eta + C sin eta = 0."""
    R = math.hypot(B, C)
    if R < 1e-14 or abs(A) > R:
        return np.empty(0)
    phi, d = math.atan2(C, B), math.acos(-A / R)
    return np.unique(wrap([phi + d, phi - d]))


def tangent_rows(j: int):
    """Reference of ``_tangent_rows``: (coef row of n, sign of n, coef row of d, sign of d)."""
    num, sn, den, sd = TANGENT[j]
    return ENTRIES.index(num), sn, ENTRIES.index(den), sd


def joint_roots(b: Branch, j: int, L: float) -> np.ndarray:
    """Reference of ``_joint_roots``: arm angles where joint j (not 3) may equal L."""
    if j in COSINE:
        a, bb, c = b.coef[ENTRIES.index(COSINE[j])]
        return add_roots(a - math.cos(min(abs(L), math.pi)), bb, c)
    num, sn, den, sd = TANGENT[j]
    s = b.s2 if j < 3 else b.s6
    # atan2(n, d) = L  =>  n cos L - d sin L = 0
    v = s * (sn * b.coef[ENTRIES.index(num)] * math.cos(L) - sd * b.coef[ENTRIES.index(den)] * math.sin(L))
    return add_roots(*v)


def exact_half_width(a, R, eps) -> float:
    """Reference of ``_exact_half_width``: half-width of {eta : a + R cos(eta - phi) > cos eps}."""
    ce = math.cos(eps)
    if a + R <= ce:
        return 0.0
    if R < 1e-14 or (ce - a) / R <= -1.0:
        return math.pi
    return math.acos((ce - a) / R)


def keepout(b: Branch, row: int, m: Margins):
    """Reference of ``_keepout``: (centre, soft, hard, anticipation half-widths, min |q|)."""
    a, bb, c = b.coef[row]
    R = math.hypot(bb, c)
    hard = exact_half_width(a, R, m.hard)
    soft = max(hard, exact_half_width(a, R, m.soft))
    return math.atan2(c, bb), soft, hard, max(soft, exact_half_width(a, R, m.anticipate)), math.acos(min(1.0, a + R))


def zones(b: Branch, m: Margins) -> np.ndarray:
    """The zones array (ZONES_SHAPE) of ``_critical`` (exact zones): zones[level, joint, CENTRE or
    HALF], the centre and half-width of the soft, hard and anticipation zones of joints 2 and 6."""
    z = np.zeros(ZONES_SHAPE)
    for k, row in enumerate((R33, M33)):
        phi, soft, hard, clear, _ = keepout(b, row, m)
        z[:, k, CENTRE] = phi
        z[[SOFT_ZONE, HARD_ZONE, CLEAR_ZONE], k, HALF] = soft, hard, clear
    return z


def flags_at(b: Branch, etas, w, z) -> np.ndarray:
    """Reference of ``_flags_at``, vectorised: ArcFlag bits (n,) of the arm angles etas for the
    bounds w (a Window) and zones z (ZONES_SHAPE)."""
    etas = np.atleast_1d(np.asarray(etas, dtype=float))
    Q = np.delete(joints(b, etas), 3, axis=1)
    lo, hi, q_prev, dq = (np.delete(np.asarray(v, dtype=float), 3) for v in w)
    f = np.where(np.all((Q >= lo) & (Q <= hi), axis=1), F_LIMITS, 0)
    for level, bit in enumerate(ZONE_FLAGS):
        half = z[level, :, HALF]  # a zone of half-width pi is the whole circle, its antipode included
        outside = np.all((np.abs(wrap(etas[:, None] - z[level, :, CENTRE])) >= half) & (half < math.pi), axis=1)
        f |= np.where(outside, bit, 0)
    return f | np.where(np.all(np.abs(wrap(Q - q_prev)) <= dq, axis=1), F_WINDOW, 0)


def singular_elbow(which: int, X, geom) -> np.ndarray:
    """Reference of ``_singular_elbow``: the elbow of eq (10) (which 0, q2 = 0) or of eq (11) at the
    tip (which 1, q6 = 0: the flange point P_E is the tip moved back by the tool length)."""
    d1, d3, d5, d7, tool = geom
    X = np.asarray(X, dtype=float)
    return np.array([0.0, 0.0, d1 + d3]) if which == 0 else X[:3, 3] - (d5 + d7 + tool) * X[:3, 2]


def circle_angle(b: Branch, P) -> float:
    """Reference of ``_circle_angle``: the arm angle of the circle point nearest P (eq 2)."""
    return math.atan2((P - b.center) @ b.y_c, (P - b.center) @ b.x_c)


def critical(b: Branch, X, w, m: Margins, geom) -> np.ndarray:
    """Reference of ``_critical``: the sorted critical arm angles, where a joint reaches a position
    limit or an end of the velocity window (when it is narrower than pi), and the ends of the
    singular zones: the exact zones of ``keepout``, or with m.paper the intervals (15)-(16) around
    the projections eta_2, eta_6 of the singular elbows (10)-(11); an angle within ROOT_TOL of the
    previous one kept (around the circle) is the same one."""
    lo, hi, q_prev, dq = w
    out = []
    for j in (0, 1, 2, 4, 5, 6):
        values = [lo[j], hi[j]] + ([q_prev[j] - dq[j], q_prev[j] + dq[j]] if dq[j] < math.pi else [])
        out += [joint_roots(b, j, v) for v in values]
    if m.paper:
        for which, d in ((0, geom[1]), (1, geom[2])):
            half = d / b.rho * m.hard  # (15): d3 / rho eps_theta, (16): d5 / rho eps_theta
            if half < math.pi:
                e_s = circle_angle(b, singular_elbow(which, X, geom))
                out.append(wrap([e_s - half, e_s + half]))
    else:
        for row in (R33, M33):
            phi, soft, hard, clear, _ = keepout(b, row, m)
            for half, present in ((clear, soft < clear < math.pi), (soft, 0.0 < soft < math.pi),
                                  (hard, 0.0 < hard < soft)):
                if present:
                    out.append(wrap([phi - half, phi + half]))
    kept = []
    for r in np.sort(np.concatenate(out)) if out else []:
        if not kept or r - kept[-1] > ROOT_TOL:
            kept.append(float(r))
    if len(kept) > 1 and kept[0] + TWO_PI - kept[-1] <= ROOT_TOL:
        kept.pop()
    return np.array(kept)


def arcs(roots) -> tuple[np.ndarray, np.ndarray]:
    """The arcs [a, b] between consecutive critical arm angles (the last one wraps)."""
    roots = np.asarray(roots, dtype=float)
    if roots.size == 0:
        return np.array([-math.pi]), np.array([math.pi])
    return roots, np.append(roots[1:], roots[0] + TWO_PI)


def classify(sr, roots) -> np.ndarray:
    """Reference of ``_classify`` over every arc (``_segments``'s flags): the flags at the arcs'
    midpoints for the Search sr; with sr.m.paper the zone bits come from eqs (13)-(16) instead."""
    a, e = arcs(roots)
    mid = 0.5 * (a + e) if len(roots) else np.zeros(1)
    f = flags_at(sr.b, mid, sr.w, sr.zones)
    if sr.m.paper:
        excluded = np.array([paper_excluded(sr.b, sr.X, x, sr.m.hard, sr.m.eps_l, sr.geom) for x in mid])
        f = np.where(excluded, f & ~F_ZONES, f | F_ZONES)
    return f


def merge(roots, flags, mask: int, edge: float = 1e-10, min_width: float = 1e-10) -> list[tuple[float, float]]:
    """Reference of ``_merge``: maximal runs of arcs whose flags contain mask, as (lo, hi) with lo in
    (-pi, pi] and hi - lo their length, shrunk by edge at both ends (the full circle unshrunk)."""
    a, e = arcs(roots)
    good = (np.asarray(flags)[: a.size] & mask) == mask
    if good.all():
        return [(-math.pi, math.pi)]
    start = int(np.argmin(good))  # begin the walk at a bad arc, so no run wraps over the start
    runs, lo, length = [], None, 0.0
    for k in list(range(start, a.size)) + list(range(start)):
        if good[k]:
            if lo is None:
                lo, length = a[k], 0.0
            length += e[k] - a[k]
        elif lo is not None:
            runs.append((lo, length))
            lo = None
    if lo is not None:
        runs.append((lo, length))
    out = [(float(wrap(lo) + edge), float(wrap(lo) + w - edge)) for lo, w in runs if w - 2 * edge > min_width]
    return sorted(out)


def cost(kind: int, b: Branch, cp, etas) -> np.ndarray:
    """Reference of ``_cost`` / ``_costs_many``: the kernels' cost of kind at arm angles etas."""
    cp = np.asarray(cp, dtype=float)
    if kind == K_MIN_SPACE:
        return ((elbow(b, etas) - cp[:3]) ** 2).sum(axis=1)
    if kind == K_OBSTACLES:
        d2 = ((elbow(b, etas)[:, None, :] - cp.reshape(-1, 3)) ** 2).sum(axis=2)
        return (1.0 / np.maximum(d2, 1e-300)).sum(axis=1)
    d = joints(b, etas) - cp[7:14]
    if kind == K_QUADRATIC_WRAPPED:
        d = wrap(d)
    return (cp[:7] * d * d).sum(axis=1)


def brent(kind: int, a: float, b_: float, b: Branch, cp, tol: float) -> tuple[float, float]:
    """Reference of ``_brent``: scipy's bounded Brent search of the cost on [a, b]."""
    r = minimize_scalar(lambda e: float(cost(kind, b, cp, [e])[0]), bounds=(a, b_), method="bounded",
                        options={"xatol": tol})
    return float(r.x), float(r.fun)


def angular_distance_to(eta, lo, hi):
    """Reference of ``_angular_distance_to``: 0 inside [lo, hi] (mod 2 pi), else the distance to it."""
    t = (np.asarray(eta, dtype=float) - lo) % TWO_PI
    return np.where(t <= hi - lo, 0.0, np.minimum(t - (hi - lo), TWO_PI - t))


def rotation_error(R_des, R) -> np.ndarray:
    """Reference of ``_rotation_error``: the axis-angle vector of R_des R^T (scipy)."""
    return Rotation.from_matrix(np.asarray(R_des) @ np.asarray(R).T).as_rotvec()


def sort(a, n: int) -> np.ndarray:
    """Reference of ``_sort``: the first n entries sorted."""
    return np.sort(np.asarray(a)[:n])


def mm3(A, B) -> np.ndarray:
    """Reference of ``_mm3``."""
    return np.asarray(A) @ np.asarray(B)


def mtm3(A, B) -> np.ndarray:
    """Reference of ``_mtm3``."""
    return np.asarray(A).T @ np.asarray(B)


def optimise(kind: int, a: float, b_: float, b: Branch, cp, n_scan: int = 48) -> tuple[float, float]:
    """Reference of ``_optimise`` (the global minimiser of the cost on [a, b]): cost (7) in closed
    form (the circle point nearest E-hat, projected onto [a, b]); the others by a dense scan refined
    by scipy's bounded search around every local minimum of the scan."""
    if kind == K_MIN_SPACE:
        star = math.atan2((cp[:3] - b.center) @ b.y_c, (cp[:3] - b.center) @ b.x_c)
        t = (star - a) % TWO_PI + a
        x = t if t <= b_ else min((a, b_), key=lambda e: float(cost(kind, b, cp, [e])[0]))
        return float(x), float(cost(kind, b, cp, [x])[0])
    grid = np.linspace(a, b_, max(8 * n_scan, 64))
    f = cost(kind, b, cp, grid)
    best = (float(grid[np.argmin(f)]), float(f.min()))
    for i in np.nonzero((f <= np.roll(f, 1)) & (f <= np.roll(f, -1)))[0]:
        x, fx = brent(kind, grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)], b, cp, 1e-12)
        best = min(best, (x, fx), key=lambda xf: xf[1])
    return best


def paper_excluded(b: Branch, X, eta: float, eps: float, eps_l: float, geom) -> bool:
    """Reference of ``_paper_excluded``: eqs (13)-(16) as written (linearised around eta_2, eta_6):
    eta is excluded if test (13) | |E_2 - W| - d5 | <= eps_l holds and |eta - eta_2| < (d3 / rho) eps
    (15), or test (14) | |E_6 - S| - d3 | <= eps_l holds and |eta - eta_6| < (d5 / rho) eps (16)."""
    d3, d5 = geom[1], geom[2]
    E2, E6 = singular_elbow(0, X, geom), singular_elbow(1, X, geom)  # eqs (10), (11)
    for P, test, half in ((E2, abs(np.linalg.norm(E2 - b.wrist) - d5), d3 / b.rho * eps),  # (13), (15)
                          (E6, abs(np.linalg.norm(E6 - b.shoulder) - d3), d5 / b.rho * eps)):  # (14), (16)
        if test <= eps_l and abs(float(wrap(eta - circle_angle(b, P)))) < half:
            return True
    return False


def search(b: Branch, X, w, m: Margins, geom) -> Search:
    """The Search of one solve with the zones of ``_critical`` (none with m.paper: eqs (13)-(16)
    decide them in ``classify``)."""
    return Search(b, np.asarray(X, dtype=float), w, m, geom, np.zeros(ZONES_SHAPE) if m.paper else zones(b, m),
                  np.empty(7))


def intervals(X, q_prev, config: Config, mask: int, complement: bool = False, kin: LwrKinematics | None = None):
    """Reference of ``_intervals`` (no velocity window): the runs of arcs of the branch of q_prev
    whose flags contain mask, or with complement=True those that lack it (mask SOFT or HARD: the
    singular zones); -status for a pose without a branch."""
    limits, arm, m, _ = config
    kin = kin or LwrKinematics()
    status, b = geometry(kin, X, q_prev)
    if status != OK:
        return -status
    sr = search(b, X, Window(limits.lo, limits.hi, np.asarray(q_prev, dtype=float), np.full(7, 4.0 * math.pi)),
                m, arm.geom)
    roots = critical(b, X, sr.w, m, arm.geom)
    flags = classify(sr, roots)
    if complement:
        flags = flags ^ mask
    return merge(roots, flags, mask)


def max_cos(b: Branch, row: int) -> float:
    """Reference of ``_max_cos``: max over eta of the cosine-type entry row (R33 or M33), the cosine
    of the least |q2| or |q6| on the elbow circle: a + b cos eta + c sin eta = a + R cos(eta - phi)
    peaks at a + R, R = hypot(b, c)."""
    a, bb, c = b.coef[row]
    return float(a + math.hypot(bb, c))


def anticipation(kin: LwrKinematics, b: Branch, eta_prev: float, w, m: Margins) -> Margins:
    """Reference of ``_anticipation``: the anticipation margin of a continuous solve (window w),
    eps_approach unless

    - a zone closes in: min |q| on the circle (arccos of the maximum of the entry R33 or M33) is below
      LOOKAHEAD_NEAR and smaller than at the previous tip pose forward(q_prev): then eps_anticipate
      or the elbow's own |q2| (|q6|), at most MAX_ANTICIPATE; while it recedes (|q| below
      MAX_ANTICIPATE), the elbow's |q| less ESCAPE_SHARE of its velocity window;
    - joints 1, 3 (5, 7) use more than LOAD_TARGET of their velocity window at eta_prev: then the
      |q| at which they would use LOAD_TARGET (|qdot_1| ~ 1 / sin |q2|), at most MAX_ANTICIPATE;

    unchanged when eps_anticipate <= eps_approach."""
    if m.anticipate <= m.soft:
        return m
    q = joints(b, eta_prev)[0]
    q_prev, dq = np.asarray(w.q_prev, dtype=float), np.asarray(w.dq, dtype=float)
    a = m.soft
    for j2, pair in ((1, [0, 2]), (5, [4, 6])):
        load = np.max(np.abs(wrap(q[pair] - q_prev[pair])) / dq[pair])
        a = max(a, math.asin(min(math.sin(MAX_ANTICIPATE), math.sin(abs(q_prev[j2])) * load / LOAD_TARGET)))
    before = None
    for j2, row in ((1, R33), (5, M33)):
        cos_now = max_cos(b, row)  # cos of min |q| on the circle
        if cos_now <= math.cos(LOOKAHEAD_NEAR):
            continue
        if before is None:
            status, before = geometry(kin, kin.forward(q_prev), q_prev)
            if status != OK:
                break
        if cos_now > max_cos(before, row):  # closing in
            a = max(a, m.anticipate, min(abs(q_prev[j2]), MAX_ANTICIPATE))
        elif abs(q_prev[j2]) < MAX_ANTICIPATE:  # receding
            a = max(a, abs(q_prev[j2]) - ESCAPE_SHARE * dq[j2])
    return m._replace(anticipate=float(a))


def local_component(sr: Search, roots, eta_prev: float, mask: int, block: int):
    """Reference of ``_local_component``: the admissible interval (a run of arcs whose flags contain
    mask, as ``merge`` gives it) nearest eta_prev on its side, or None.

    The arcs are visited in order of angular distance from eta_prev (the right one first on a tie
    within _SIDE_BIAS); a direction ends at the first arc whose flags lack a bit of block, unless
    that arc belongs to the blocked run around eta_prev itself, which is walked out of first; but if
    eta_prev is on an end of the blocked arc (within ROOT_TOL of a critical angle) and the arc on
    the other side of that end is open, eta_prev is on the run's boundary, not in it: only the way
    into it ends. The first admissible arc visited whose run is wider than the shrunk minimum gives
    the answer."""
    roots = np.asarray(roots, dtype=float)
    n = roots.size
    flags = classify(sr, roots)
    if n == 0:
        return (-math.pi, math.pi) if (flags[0] & mask) == mask else None
    a, e = arcs(roots)
    runs = merge(roots, flags, mask)
    s0 = (int(np.searchsorted(roots, eta_prev, side="right")) - 1) % n  # the arc containing eta_prev
    blocked = (flags & block) != block
    nxt = {True: s0, False: (s0 - 1) % n}  # the next arc to visit on each side (True: right)
    dist = {True: 0.0, False: (eta_prev - roots[s0]) % TWO_PI}
    stopped = {True: False, False: False}
    exempt = {True: False, False: False}
    for _ in range(n):
        if stopped[True] and stopped[False]:
            break
        right = not stopped[True] and (stopped[False] or dist[True] <= dist[False] + _SIDE_BIAS)
        k = nxt[right]
        if right:
            nxt[True] = (k + 1) % n
            dist[True] = (roots[nxt[True]] - eta_prev) % TWO_PI
        else:
            dist[False] = (eta_prev - roots[k]) % TWO_PI
            nxt[False] = (k - 1) % n
        if k == s0:
            exempt[True] = exempt[False] = bool(blocked[k])
            if blocked[k] and n > 1:
                at_left_end = (eta_prev - roots[s0]) % TWO_PI <= ROOT_TOL
                at_right_end = (roots[(s0 + 1) % n] - eta_prev) % TWO_PI <= ROOT_TOL
                other = (s0 - 1) % n if at_left_end else (s0 + 1) % n if at_right_end else None
                if other is not None and not blocked[other]:
                    exempt[True] = exempt[False] = False
                    stopped[at_left_end] = True  # at its left end the blocked arc lies to the right
        elif exempt[right] and not blocked[k]:
            exempt[right] = False
        elif blocked[k] and not exempt[right]:
            stopped[right] = True
        if (flags[k] & mask) != mask:
            continue
        mid = 0.5 * (a[k] + e[k])
        for lo, hi in runs:
            if lo == -math.pi and hi == math.pi or (mid - lo) % TWO_PI <= hi - lo:
                return lo, hi
    return None


def toward(sr: Search, roots, eta_prev: float, a: float, e: float, target_mask: int) -> float:
    """Reference of ``_toward``: the arm angle of [a, e] nearest the nearer end of the interval
    whose flags contain target_mask that ``local_component`` finds (eta_prev if there is none)."""
    found = local_component(sr, roots, eta_prev, target_mask, BLOCKED)
    target = eta_prev
    if found is not None:
        target = min(found, key=lambda end: abs(float(wrap(end - eta_prev))))
    return nearest_in(target, a, e)


def named(config) -> Config:
    """Reference of ``_named``: the Config of its plain form."""
    limits, arm, m, c = config
    return Config(Limits(*limits), Arm(*arm), Margins(*m), CostSpec(*c))


def resolve(X, q_prev, config: Config, continuous: bool = True, kin: LwrKinematics | None = None, bounds=None):
    """Reference of ``_resolve``: the whole solve (Sections II-C and III), as (status, eta, cost, mode,
    q). The branch of q_prev; |q4| >= eps_theta and within its limits (eq 4); in a continuous solve
    the velocity window and the anticipation margin.

    The velocity window (continuous solves only): the steps q - q_prev in [bounds[0], bounds[1]]
    (bounds (2, 7) [rad], e.g. ``kinematics.step_window``, the acceleration window), by default
    [-dq, dq]; as a Window, the interval of centre q_prev + (bounds[0] + bounds[1]) / 2 and
    half-width (bounds[1] - bounds[0]) / 2, which q4's check, the search, the escape and the rate
    cap measure from; the anticipation margin keeps q_prev +- dq.

    Continuous: the cost's optimum on the interval of ADMISSIBLE | CLEAR arcs around eta_prev,
    reached at most at ESCAPE_SHARE of the window (or the share the tip's motion needs) beyond the
    point x0 of the interval nearest eta_prev (``rate_cap``; not for cost 5), if x0 itself is within
    that share (mode 0); else, in an anticipation zone, the arm angle of the ADMISSIBLE interval
    nearest the way out at ESCAPE_SHARE of the velocity window (or the full one), the optimum if
    there is no way out (mode 1); else, in a soft zone, the way out of it (mode 2). Global: the
    optimum over the runs outside the soft zones, else outside the hard ones (mode 2). q is q_prev
    when the status is not OK."""
    limits, arm, m, c = named(config) if not isinstance(config, Config) else config
    kin = kin or LwrKinematics()
    q_prev = np.asarray(q_prev, dtype=float)
    X = np.asarray(X, dtype=float)

    def fail(status, eta=0.0):
        return int(status), float(eta), math.inf, -1, q_prev.copy()

    if not np.all(np.isfinite(q_prev)):
        return fail(INVALID)
    if _pose_error(np.ascontiguousarray(X)) != 0:
        return fail(INVALID_POSE_INPUT)
    cp = np.array(c.params, dtype=float)
    if c.kind == K_QUADRATIC_WRAPPED:  # cost (5): the target is q_previous
        cp[7:14] = q_prev
    eta_prev = kin.arm_angle(q_prev)
    if np.any(q_prev < limits.lo - LIMIT_TOL) or np.any(q_prev > limits.hi + LIMIT_TOL):
        return fail(IkStatus.Q_PREVIOUS_OUTSIDE_LIMITS, eta_prev)
    status, b = geometry(kin, X, q_prev)
    if status != OK:
        return fail(status, eta_prev)
    if abs(b.q4) < m.hard:
        return fail(IkStatus.STRETCHED_MARGIN, eta_prev)
    if not limits.lo[3] <= b.q4 <= limits.hi[3]:
        return fail(IkStatus.Q4_LIMIT, eta_prev)
    dq = np.asarray(limits.dq, dtype=float)
    if continuous:
        step_lo, step_hi = (-dq, dq) if bounds is None else np.asarray(bounds, dtype=float)
        w = Window(limits.lo, limits.hi, q_prev + 0.5 * (step_lo + step_hi), 0.5 * (step_hi - step_lo))
        if abs(b.q4 - w.q_prev[3]) > w.dq[3]:
            return fail(IkStatus.Q4_VELOCITY, eta_prev)
        m = anticipation(kin, b, eta_prev, Window(limits.lo, limits.hi, q_prev, dq), m)
    else:
        w = Window(limits.lo, limits.hi, q_prev, np.full(7, 4.0 * math.pi))
    sr = search(b, X, w, m, arm.geom)
    roots = critical(b, X, w, m, arm.geom)

    def best_on(lo, hi):
        if hi - lo >= TWO_PI:
            lo, hi = eta_prev - math.pi, eta_prev + math.pi
        return optimise(c.kind, lo, hi, b, cp, c.n_scan)

    x, fx, mode = 0.0, math.inf, -1
    if continuous:
        inside = local_component(sr, roots, eta_prev, ADMISSIBLE | F_CLEAR, BLOCKED)
        if inside is not None:  # the clear arc counts if the rate cap can reach it
            a, e = inside if inside[1] - inside[0] < TWO_PI else (eta_prev - math.pi, eta_prev + math.pi)
            x0 = nearest_in(eta_prev, a, e)
            limit = max(ESCAPE_SHARE, float(share(b, [eta_prev], w.q_prev, w.dq)[0]))
            if share(b, [x0], w.q_prev, w.dq)[0] > limit:
                inside = None
        near = local_component(sr, roots, eta_prev, ADMISSIBLE, BLOCKED) if inside is None else None
        soft = (local_component(sr, roots, eta_prev, F_LIMITS | F_WINDOW | F_HARD, BLOCKED)
                if inside is None and near is None else None)
        if inside is not None:
            x, fx = best_on(a, e)
            if c.kind != K_QUADRATIC_WRAPPED:  # the cost's pull beyond the tip's motion, rate-capped
                x = rate_cap(b, x0, x, w.q_prev, w.dq, limit)
                fx = float(cost(c.kind, b, cp, [x])[0])
            mode = 0
        elif near is not None:
            w_s = w._replace(dq=w.dq * ESCAPE_SHARE)
            sr_s = search(b, X, w_s, m, arm.geom)
            roots_s = critical(b, X, w_s, m, arm.geom)
            slow = local_component(sr_s, roots_s, eta_prev, ADMISSIBLE, BLOCKED)
            if slow is not None:
                x = toward(sr_s, roots_s, eta_prev, *slow, F_LIMITS | F_CLEAR)
            else:
                x = toward(sr, roots, eta_prev, *near, F_LIMITS | F_CLEAR)
            if abs(float(wrap(x - eta_prev))) < 1e-15:  # no way out: the cost decides
                x, fx = best_on(*near)
            else:
                fx = float(cost(c.kind, b, cp, [x])[0])
            mode = 1
        elif soft is not None:
            x = toward(sr, roots, eta_prev, *soft, F_LIMITS | F_SOFT)
            fx, mode = float(cost(c.kind, b, cp, [x])[0]), 2
    else:
        flags = classify(sr, roots)
        for mask, level_mode in ((F_LIMITS | F_SOFT, 0), (F_LIMITS | F_HARD, 2)):
            runs = merge(roots, flags, mask)
            for lo, hi in runs:
                xi, fi = best_on(lo, hi)
                if fi < fx:
                    x, fx = xi, fi
            if runs:
                mode = level_mode
                break
    if mode < 0:  # nothing admissible: say why, by the intervals a search would take
        flags = classify(sr, roots)
        if not merge(roots, flags, F_LIMITS):  # no arm angle within the position limits
            return fail(IkStatus.LIMITS_EMPTY, eta_prev)
        if not merge(roots, flags, F_LIMITS | F_HARD):  # ... outside the hard singular zones
            return fail(IkStatus.SINGULAR_ALL, eta_prev)
        return fail(IkStatus.VELOCITY, eta_prev)  # ... and the velocity window: none
    eta = float(wrap(x))
    return OK, eta, float(fx), mode, joints(b, eta)[0]


def nearest_in(eta: float, a: float, b: float) -> float:
    """Reference of ``_nearest_in``: the point of [a, b] nearest the angle eta (by the wrapped
    distances to eta of the clipped candidates)."""
    k = math.floor((a - eta) / TWO_PI)
    for c in (eta + k * TWO_PI, eta + (k + 1) * TWO_PI):
        if a <= c <= b:
            return float(c)
    return a if abs(float(wrap(eta - a))) <= abs(float(wrap(eta - b))) else b


def share(b: Branch, etas, q_prev, dq) -> np.ndarray:
    """Reference of ``_share``: max_j |q_j(eta) - q_prev_j| / dq_j at arm angles etas (n,)."""
    Q = joints(b, etas)
    return np.max(np.abs(wrap(Q - np.asarray(q_prev, dtype=float))) / np.asarray(dq, dtype=float), axis=1)


def rate_cap(b: Branch, x0: float, x: float, q_prev, dq, limit: float) -> float:
    """Reference of ``_rate_cap``: x if its share is within limit, else the first arm angle on the
    way from x0 to x where the share exceeds limit: a dense walk (1000 steps), then bisection of
    its bracket to 1e-13 rad on the test share <= limit itself, not on share - limit: where joint 4
    (which does not depend on the arm angle) sets the limit, the share equals it on a whole
    plateau, so share - limit has no sign change there and a root finder stops anywhere on it."""
    if share(b, [x], q_prev, dq)[0] <= limit:
        return float(x)
    way = x0 + np.linspace(0.0, 1.0, 1001) * (x - x0)
    k = int(np.argmax(share(b, way, q_prev, dq) > limit))
    if k == 0:
        return float(x0)
    lo, hi = float(way[k - 1]), float(way[k])  # share <= limit at lo, > limit at hi
    while abs(hi - lo) > 1e-13:
        mid = 0.5 * (lo + hi)
        if share(b, [mid], q_prev, dq)[0] <= limit:
            lo = mid
        else:
            hi = mid
    return lo


def step_window(dq_prev, step_max, accel_max, stop: bool) -> np.ndarray:
    """Reference of ``kinematics.step_window``, the acceleration window the resolver hands to
    ``_resolve`` as bounds: (2, n) the lower and upper bound of each joint's step [rad], the previous
    step dq_prev +- accel_max (a_max T^2; with stop also the zero step) clipped to +- step_max
    (v_max T)."""
    lo, hi = np.asarray(dq_prev, dtype=float) - accel_max, np.asarray(dq_prev, dtype=float) + accel_max
    if stop:
        lo, hi = np.minimum(lo, 0.0), np.maximum(hi, 0.0)
    return np.array([np.clip(lo, -step_max, step_max), np.clip(hi, -step_max, step_max)])


# kernel name -> its reference (tested equal in tests/test_redundancy_kernels.py)
KERNEL_REFERENCES = {
    "_geometry": geometry, "_lin": lin, "_joints": joints, "_joints_many": joints, "_elbow": elbow,
    "_add_roots": add_roots, "_tangent_rows": tangent_rows, "_joint_roots": joint_roots,
    "_exact_half_width": exact_half_width, "_keepout": keepout, "_flags_at": flags_at, "_critical": critical,
    "_classify": classify, "_segments": classify, "_merge": merge, "_cost": cost, "_costs_many": cost,
    "_brent": brent, "_angular_distance_to": angular_distance_to, "_rotation_error": rotation_error,
    "_sort": sort, "_mm3": mm3, "_mtm3": mtm3, "_optimise": optimise, "_paper_excluded": paper_excluded,
    "_intervals": intervals, "_anticipation": anticipation, "_singular_elbow": singular_elbow,
    "_circle_angle": circle_angle, "_local_component": local_component, "_toward": toward, "_named": named,
    "_resolve": resolve, "_max_cos": max_cos, "_share": share, "_rate_cap": rate_cap, "_nearest_in": nearest_in,
    "step_window": step_window,  # kinematics.step_window, on the resolver's path to _resolve
}
