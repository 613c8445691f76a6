"""Plain-numpy reference versions of the compiled kernels of ``vf_drake.redundancy.kernels``.

Written for reading, vectorised over arm angles where that helps, with named structures instead of
the kernels' flat geometry vector: ``Branch`` holds the closed-form joint functions of one branch
(the slots G_* of the kernels' vector), so ``branch_vector(geometry(...))`` is what ``_geometry``
writes. tests/test_redundancy_kernels.py checks each against its kernel (``KERNEL_REFERENCES``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.spatial.transform import Rotation

from vf_drake.kinematics import STRETCHED, LwrKinematics, _circle
from vf_drake.redundancy.kernels import (
    F_CLEAR,
    F_HARD,
    F_LIMITS,
    F_SOFT,
    F_WINDOW,
    G_C,
    G_Q4,
    G_RHO,
    G_S,
    G_S2,
    G_S6,
    G_SIZE,
    G_W,
    G_XC,
    G_YC,
    G_ZC,
    K_MIN_SPACE,
    K_OBSTACLES,
    K_QUADRATIC_WRAPPED,
    TWO_PI,
    Margins,
)

# The ten entries of R_B3(eta) and M(eta) whose (const, cos, sin) coefficients a branch holds.
ENTRIES = ("R13", "R23", "R33", "R31", "R32", "M13", "M23", "M33", "M31", "M32")
# Tangent-type joints j: q_j = atan2(n, d) with n = sign_n * entry_n and d = sign_d * entry_d, both
# times the branch sign s2 (joints 1, 3) or s6 (joints 5, 7): (entry of n, sign_n, entry of d, sign_d).
TANGENT = {0: ("R23", -1.0, "R13", -1.0), 2: ("R32", -1.0, "R31", 1.0),
           4: ("M23", -1.0, "M13", -1.0), 6: ("M32", -1.0, "M31", 1.0)}
# Cosine-type joints: q_j = s acos(entry).
COSINE = {1: "R33", 5: "M33"}


class Branch(NamedTuple):
    """The closed-form joint functions of one branch (Shimizu et al. 2008) for one tip pose: every
    entry e of ``ENTRIES`` is e(eta) = coef[k] . (1, cos eta, sin eta); the elbow circle (eqs 2-3)."""

    coef: np.ndarray  # (10, 3)
    center: np.ndarray  # C (3,)
    x_c: np.ndarray
    y_c: np.ndarray
    z_c: np.ndarray
    shoulder: np.ndarray
    wrist: np.ndarray
    rho: float
    q4: float
    s2: float
    s6: float

    def entry(self, name: str, etas) -> np.ndarray:
        etas = np.asarray(etas, dtype=float)
        a, b, c = self.coef[ENTRIES.index(name)]
        return a + b * np.cos(etas) + c * np.sin(etas)


def geometry(kin: LwrKinematics, X, q_prev) -> tuple[int, Branch | None]:
    """Reference of ``_geometry``: (status, Branch) of the branch (signs of q2, q4, q6) of q_prev."""
    status, S, W, C, rho, x_c, y_c, z_c, dsw = _circle(np.ascontiguousarray(X, dtype=float), kin._geom, kin._ref)
    s2, s4, s6 = (1.0 if q_prev[i] >= 0.0 else -1.0 for i in (1, 3, 5))
    d3, d5 = kin.d3, kin.d5
    q4 = s4 * math.atan2(dsw * rho / (d3 * d5), (dsw**2 - d3**2 - d5**2) / (2.0 * d3 * d5))
    coef = np.zeros((10, 3))
    if status == STRETCHED:
        return status, Branch(coef, C, x_c, y_c, z_c, S, W, rho, q4, s2, s6)
    if status != 0:
        return status, None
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
    return 0, Branch(coef, C, x_c, y_c, z_c, S, W, rho, q4, s2, s6)


def branch_vector(b: Branch) -> np.ndarray:
    """The kernels' flat geometry vector (G_SIZE,) of a Branch."""
    g = np.zeros(G_SIZE)
    g[:30] = b.coef.ravel()
    for slot, v in ((G_C, b.center), (G_XC, b.x_c), (G_YC, b.y_c), (G_ZC, b.z_c), (G_S, b.shoulder), (G_W, b.wrist)):
        g[slot:slot + 3] = v
    g[G_RHO], g[G_Q4], g[G_S2], g[G_S6] = b.rho, b.q4, b.s2, b.s6
    return g


def branch_from_vector(g) -> Branch:
    """The Branch of a kernels' geometry vector."""
    g = np.asarray(g, dtype=float)
    return Branch(g[:30].reshape(10, 3), *(g[s:s + 3] for s in (G_C, G_XC, G_YC, G_ZC, G_S, G_W)),
                  float(g[G_RHO]), float(g[G_Q4]), float(g[G_S2]), float(g[G_S6]))


def lin(b: Branch, k: int, c, s):
    """Reference of ``_lin``: entry k at (cos eta, sin eta) = (c, s)."""
    return b.coef[k] @ np.array([1.0, c, s])


def joints(b: Branch, etas) -> np.ndarray:
    """Reference of ``_joints`` / ``_joints_many``: joint vectors (n, 7) at arm angles etas."""
    etas = np.atleast_1d(np.asarray(etas, dtype=float))
    Q = np.empty((etas.size, 7))
    for j, (num, sn, den, sd) in TANGENT.items():
        s = b.s2 if j < 3 else b.s6
        Q[:, j] = np.arctan2(s * sn * b.entry(num, etas), s * sd * b.entry(den, etas))
    for j, name in COSINE.items():
        s = b.s2 if j < 3 else b.s6
        first, second = ("R13", "R23") if j == 1 else ("M13", "M23")
        Q[:, j] = s * np.arctan2(np.hypot(b.entry(first, etas), b.entry(second, etas)), b.entry(name, etas))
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
    """Reference of ``_tangent_rows``: (coef row of n, sign of n, coef row of d, sign of d, sign slot)."""
    num, sn, den, sd = TANGENT[j]
    return ENTRIES.index(num), sn, ENTRIES.index(den), sd, (G_S2 if j < 3 else G_S6)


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
    """The zones vector of ``_critical`` (exact zones): (centre, half-width) of joints 2 and 6 for the
    soft, hard and anticipation zones."""
    z = np.zeros(12)
    for k, row in enumerate((2, 7)):
        phi, soft, hard, clear, _ = keepout(b, row, m)
        z[[2 * k, 4 + 2 * k, 8 + 2 * k]] = phi
        z[[2 * k + 1, 5 + 2 * k, 9 + 2 * k]] = soft, hard, clear
    return z


def flags_at(b: Branch, etas, lo, hi, q_prev, dq, z) -> np.ndarray:
    """Reference of ``_flags_at``, vectorised: ArcFlag bits (n,) of the arm angles etas."""
    etas = np.atleast_1d(np.asarray(etas, dtype=float))
    Q = np.delete(joints(b, etas), 3, axis=1)
    lo, hi, q_prev, dq = (np.delete(np.asarray(v, dtype=float), 3) for v in (lo, hi, q_prev, dq))
    f = np.where(np.all((Q >= lo) & (Q <= hi), axis=1), F_LIMITS, 0)
    for level, bit in ((0, F_SOFT), (4, F_HARD), (8, F_CLEAR)):
        out = (np.abs(wrap(etas - z[level])) >= z[level + 1]) & (np.abs(wrap(etas - z[level + 2])) >= z[level + 3])
        f |= np.where(out, bit, 0)
    return f | np.where(np.all(np.abs(wrap(Q - q_prev)) <= dq, axis=1), F_WINDOW, 0)


def critical(b: Branch, lo, hi, q_prev, dq, m: Margins) -> np.ndarray:
    """Reference of ``_critical`` (exact zones): the sorted critical arm angles."""
    out = []
    for j in (0, 1, 2, 4, 5, 6):
        values = [lo[j], hi[j]] + ([q_prev[j] - dq[j], q_prev[j] + dq[j]] if dq[j] < math.pi else [])
        out += [joint_roots(b, j, v) for v in values]
    for row in (2, 7):
        phi, soft, hard, clear, _ = keepout(b, row, m)
        for half, present in ((clear, soft < clear < math.pi), (soft, 0.0 < soft < math.pi), (hard, 0.0 < hard < soft)):
            if present:
                out.append(wrap([phi - half, phi + half]))
    return np.sort(np.concatenate(out)) if out else np.empty(0)


def arcs(roots) -> tuple[np.ndarray, np.ndarray]:
    """The arcs [a, b] between consecutive critical arm angles (the last one wraps)."""
    roots = np.asarray(roots, dtype=float)
    if roots.size == 0:
        return np.array([-math.pi]), np.array([math.pi])
    return roots, np.append(roots[1:], roots[0] + TWO_PI)


def classify(b: Branch, roots, lo, hi, q_prev, dq, z) -> np.ndarray:
    """Reference of ``_classify`` over every arc (``_segments``'s flags), exact zones."""
    a, e = arcs(roots)
    mid = 0.5 * (a + e) if len(roots) else np.zeros(1)
    return flags_at(b, mid, lo, hi, q_prev, dq, z)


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


def paper_excluded(kin: LwrKinematics, b: Branch, X, eta: float, eps: float, eps_l: float) -> bool:
    """Reference of ``_paper_excluded``: eqs (13)-(16) as written (linearised around eta_2, eta_6)."""
    X = np.asarray(X, dtype=float)
    E2 = np.array([0.0, 0.0, kin.d1 + kin.d3])  # eq (10)
    E6 = X[:3, 3] - (kin.d5 + kin.d7 + kin.tool_length) * X[:3, 2]  # eq (11) at the tip
    for P, test, half in ((E2, abs(np.linalg.norm(E2 - b.wrist) - kin.d5), kin.d3 / b.rho * eps),  # (13), (15)
                          (E6, abs(np.linalg.norm(E6 - b.shoulder) - kin.d3), kin.d5 / b.rho * eps)):  # (14), (16)
        e_s = math.atan2((P - b.center) @ b.y_c, (P - b.center) @ b.x_c)
        if test <= eps_l and abs(float(wrap(eta - e_s))) < half:
            return True
    return False


def intervals(b: Branch, lo, hi, q_prev, m: Margins, mask: int) -> list[tuple[float, float]]:
    """Reference of ``_intervals`` (exact zones, no velocity window): the runs of arcs whose flags
    contain mask, or for mask -SOFT / -HARD the singular zones."""
    dq = np.full(7, 4.0 * math.pi)
    roots = critical(b, lo, hi, q_prev, dq, m)
    flags = classify(b, roots, lo, hi, q_prev, dq, zones(b, m))
    if mask < 0:
        flags, mask = flags ^ -mask, -mask
    return merge(roots, flags, mask)


def anticipation(kin: LwrKinematics, b: Branch, X_prev, eta_prev: float, q_prev, dq, m: Margins,
                 target: float = 0.5, widest: float = 0.6, near: float = 0.8) -> Margins:
    """Reference of ``_anticipation``: the anticipation margin of a continuous solve, eps_approach
    unless a zone closes in (min |q| on the circle below ``near`` and smaller than at X_prev =
    forward(q_prev): then eps_anticipate or the elbow's own |q2| (|q6|), at most ``widest``) or
    joints 1, 3 (5, 7) use more than ``target`` of their velocity window at eta_prev (then the |q| at
    which they would use ``target``); unchanged when eps_anticipate = eps_approach."""
    if m.anticipate <= m.soft:
        return m
    q = joints(b, eta_prev)[0]
    q_prev = np.asarray(q_prev, dtype=float)
    a = m.soft
    for j2, pair in ((1, [0, 2]), (5, [4, 6])):
        load = np.max(np.abs(wrap(q[pair] - q_prev[pair])) / np.asarray(dq)[pair])
        a = max(a, math.asin(min(math.sin(widest), math.sin(abs(q_prev[j2])) * load / target)))
    _, before = geometry(kin, X_prev, q_prev)
    for j2, entry in ((1, "R33"), (5, "M33")):
        k = ENTRIES.index(entry)
        min_now = math.acos(min(1.0, b.coef[k, 0] + math.hypot(*b.coef[k, 1:])))
        min_before = math.acos(min(1.0, before.coef[k, 0] + math.hypot(*before.coef[k, 1:])))
        if min_now < near and min_now < min_before:
            a = max(a, m.anticipate, min(abs(q_prev[j2]), widest))
    return m._replace(anticipate=a)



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
    way from x0 to x where the share reaches limit (a dense walk, then scipy's brentq)."""
    from scipy.optimize import brentq

    if share(b, [x], q_prev, dq)[0] <= limit:
        return float(x)
    way = x0 + np.linspace(0.0, 1.0, 1001) * (x - x0)
    k = int(np.argmax(share(b, way, q_prev, dq) > limit))
    if k == 0:
        return float(x0)
    return float(brentq(lambda e: share(b, [e], q_prev, dq)[0] - limit, way[k - 1], way[k], xtol=1e-14))

# kernel name -> its reference (tested equal in tests/test_redundancy_kernels.py)
KERNEL_REFERENCES = {
    "_geometry": geometry, "_lin": lin, "_joints": joints, "_joints_many": joints, "_elbow": elbow,
    "_add_roots": add_roots, "_tangent_rows": tangent_rows, "_joint_roots": joint_roots,
    "_exact_half_width": exact_half_width, "_keepout": keepout, "_flags_at": flags_at, "_critical": critical,
    "_classify": classify, "_segments": classify, "_merge": merge, "_cost": cost, "_costs_many": cost,
    "_brent": brent, "_angular_distance_to": angular_distance_to, "_rotation_error": rotation_error,
    "_sort": sort, "_mm3": mm3, "_mtm3": mtm3, "_optimise": optimise, "_paper_excluded": paper_excluded,
    "_intervals": intervals, "_anticipation": anticipation, "_share": share, "_rate_cap": rate_cap,
    "_nearest_in": nearest_in,
}
