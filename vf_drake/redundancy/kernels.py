"""Compiled (numba) kernels of the redundancy resolution; see ``vf_drake.redundancy`` for the method.

Every kernel has a plain-numpy reference version in ``vf_drake.redundancy.reference`` (tested equal
in tests/test_redundancy_kernels.py). They run inside the 250 Hz-1 kHz loop, where numpy's per-call
overhead on 3-vectors would cost about the whole budget.

They take named structures (numba compiles a NamedTuple of arrays and scalars to a struct):
``Branch`` (the closed-form joint functions of one branch: rows ``R13`` ... ``M32`` of its
coefficients, the elbow circle), ``Window`` (position limits and velocity window of one solve),
``Margins``, ``CostSpec``, ``Search`` (what classifying an arc needs) and ``Config`` (a resolver's
constants); masks are ``ArcFlag`` bits. Passing a large struct by value costs a call's worth of
copies, so the per-arc kernels ``_classify`` and ``_flags_at`` are inlined.
"""

from __future__ import annotations

import enum
import math
from typing import NamedTuple

import numpy as np
from numba import njit

from vf_drake.kinematics import (
    OK,
    REASONS,
    IkStatus,
    _arm_angle,
    _circle,
    _forward,
    _pose_error,
    _wrap,
)

REFERENCE_DT = 1.0 / 250.0  # the paper's reference period [s]
EPS_THETA = 0.1  # singular margin on |q2|, |q4|, |q6| [rad]
ANTICIPATE = 0.3  # eps_anticipate at the default margins [rad]: the default is ANTICIPATE_FACTOR eps_approach
ANTICIPATE_FACTOR = 1.5  # the default eps_anticipate / eps_approach (3 eps_theta)
_EDGE = 1e-10  # admissible intervals are shrunk by this at blocked ends [rad], so boundaries stay inside
_MIN_WIDTH = 1e-10  # admissible arcs narrower than this are dropped [rad]
# Critical arm angles closer than this are one [rad]: roots of different joints that meet at one
# arm angle (joints exactly on their limits at eta_prev) come out a few ulp apart, and the flags of
# the arc between them would be rounding noise.
ROOT_TOL = 1e-12
TWO_PI = 2.0 * math.pi
MAX_ROOTS = 96
# Tie-break of the side: a zone born under the elbow (cost 7 puts it exactly at eta_2) is left
# toward +eta unless the -eta edge is nearer by more than this [rad], so that successive births
# do not send the elbow to alternate sides.
_SIDE_BIAS = 0.02
LOAD_TARGET = 0.5  # share of the velocity window the tip's motion may take from joints 1/3, 5/7
MAX_ANTICIPATE = 0.6  # the widest anticipation margin a closing zone or the load may ask for [rad]
LOOKAHEAD_NEAR = 0.8  # a zone closes in when min |q2| or |q6| on the circle is below this [rad] and falls
ESCAPE_SHARE = 0.2  # share of the velocity limits at which an anticipation zone is left, when enough
# (and at which the cost alone may move the elbow toward its optimum, beyond what the tip's motion needs)
LIMIT_TOL = 1e-9  # q_previous may exceed a joint limit by this [rad] (rounding)

# Status codes beyond those of the kinematics (0-4): the kernels' integer copies of IkStatus.
LIMITS_EMPTY = int(IkStatus.LIMITS_EMPTY)
SINGULAR_ALL = int(IkStatus.SINGULAR_ALL)
VELOCITY = int(IkStatus.VELOCITY)
Q4_LIMIT = int(IkStatus.Q4_LIMIT)
Q4_VELOCITY = int(IkStatus.Q4_VELOCITY)
STRETCHED_MARGIN = int(IkStatus.STRETCHED_MARGIN)
Q_PREVIOUS_OUTSIDE_LIMITS = int(IkStatus.Q_PREVIOUS_OUTSIDE_LIMITS)
INVALID = 99  # a non-finite q_previous found by the kernel (the wrapper raises ValueError); codes >= INVALID:
INVALID_POSE_INPUT = INVALID + 1  # a tip pose that is not a finite rigid transform
STATUS_REASONS = REASONS  # the one table (vf_drake.kinematics), under the resolver's old name

class ArcFlag(enum.IntFlag):
    """Flags of an arm angle (or of an arc between critical arm angles)."""

    LIMITS = 1  # within the joint position limits
    SOFT = 2  # outside the soft singular zones |q2|, |q6| < eps_approach
    WINDOW = 4  # within the velocity window qd_max dt of q_previous
    HARD = 8  # outside the hard singular zones |q2|, |q6| < eps_theta
    CLEAR = 16  # outside the anticipation zones |q2|, |q6| < eps_anticipate


# The kernels' integer copies of the flags.
F_LIMITS = int(ArcFlag.LIMITS)
F_SOFT = int(ArcFlag.SOFT)
F_WINDOW = int(ArcFlag.WINDOW)
F_HARD = int(ArcFlag.HARD)
F_CLEAR = int(ArcFlag.CLEAR)
F_ZONES = F_SOFT | F_HARD | F_CLEAR
BLOCKED = F_LIMITS | F_HARD  # a search never lies across a joint limit or a hard zone
ADMISSIBLE = F_LIMITS | F_SOFT | F_WINDOW  # the search set of a continuous solve (modes 0 and 1)


class Margins(NamedTuple):
    """The singular margins of a resolver, as the kernels take them [rad, m]."""

    hard: float  # eps_theta: |q2|, |q6| below it are never entered
    soft: float  # eps_approach: avoided; left as fast as the velocity window allows
    anticipate: float  # eps_anticipate: left before the soft zone is born
    eps_l: float  # threshold of tests (13)-(14) [m] (exclusion="paper")
    paper: bool  # eqs (13)-(16) as written instead of the exact zones


# The singular zones of a solve, an array (3, 2, 2): zones[level, joint, CENTRE or HALF] is the
# centre and half-width [rad] of the zone of joint 2 (joint 0) or 6 (joint 1) at each level; the
# flag an arm angle gets when it lies outside the zones of a level is ZONE_FLAGS[level].
SOFT_ZONE, HARD_ZONE, CLEAR_ZONE = 0, 1, 2
ZONE_FLAGS = (F_SOFT, F_HARD, F_CLEAR)
CENTRE, HALF = 0, 1
ZONES_SHAPE = (3, 2, 2)

# Cost kinds of the compiled kernels.
K_QUADRATIC = 0  # sum w_i (q_i - t_i)^2                 (6)
K_QUADRATIC_WRAPPED = 1  # sum w_i wrap(q_i - t_i)^2     (5)
K_MIN_SPACE = 2  # |E - E_hat|^2                         (7)
K_OBSTACLES = 3  # sum 1 / |E - P_j|^2                    (8)

# Rows of Branch.coef: the entries of R_B3(eta) and M(eta) that the joints are functions of.
ENTRIES = ("R13", "R23", "R33", "R31", "R32", "M13", "M23", "M33", "M31", "M32")
R13, R23, R33, R31, R32, M13, M23, M33, M31, M32 = range(10)


class Branch(NamedTuple):
    """The closed-form joint functions of one branch (signs of q2, q4, q6; Shimizu et al. 2008) for
    one tip pose: every entry e of ``ENTRIES`` (row k of coef) is e(eta) = coef[k] . (1, cos eta,
    sin eta); the elbow circle of eqs (2)-(3): E(eta) = center + rho (cos eta x_c + sin eta y_c)."""

    coef: np.ndarray  # (10, 3)
    center: np.ndarray  # C (3,) [m]
    x_c: np.ndarray  # (3,) unit
    y_c: np.ndarray
    z_c: np.ndarray  # the shoulder-wrist axis
    shoulder: np.ndarray  # S (3,) [m]
    wrist: np.ndarray  # W (3,) [m]
    rho: float  # circle radius [m]
    q4: float  # eq (4), the elbow joint [rad]
    s2: float  # branch sign of q2 (+-1)
    s6: float  # branch sign of q6 (+-1)


class Arm(NamedTuple):
    """The kinematics' constant arrays the kernels take (``LwrKinematics._geom``, ``._ref``,
    ``._offsets``): geom = (d1, d3, d5, d7, tool_length) [m]."""

    geom: np.ndarray
    ref: np.ndarray
    offsets: np.ndarray


class Limits(NamedTuple):
    """A resolver's joint limits: position limits lo, hi and the velocity window dq = qd_max dt [rad]."""

    lo: np.ndarray
    hi: np.ndarray
    dq: np.ndarray


class Window(NamedTuple):
    """The bounds of one solve: position limits lo, hi and the velocity window q_prev +- dq [rad]."""

    lo: np.ndarray
    hi: np.ndarray
    q_prev: np.ndarray
    dq: np.ndarray


class CostSpec(NamedTuple):
    """A cost as the kernels take it: its kind (K_*), flat parameters, and the optimiser's scan
    density (points per turn) and tolerance [rad]."""

    kind: int
    params: np.ndarray
    n_scan: int
    tol: float


class Config(NamedTuple):
    """A resolver's constant inputs of the entry kernels ``_resolve`` and ``_intervals``."""

    limits: Limits
    arm: Arm
    margins: Margins
    cost: CostSpec


def plain(config: Config) -> tuple:
    """The Config as nested plain tuples, the form the entry kernels take: numba's dispatcher
    fingerprints a plain tuple in C but a namedtuple in Python (about 1 us each per call, which on
    a 15 us solve is not free); ``_named`` rebuilds the named structure inside the kernel."""
    return tuple(tuple(part) for part in config)


class Search(NamedTuple):
    """What classifying an arc of one solve needs: the branch, the tip pose, the bounds, the margins,
    the kinematics' geom, the zones (ZONES_SHAPE) and a joint-vector scratch buffer (7,)."""

    b: Branch
    X: np.ndarray
    w: Window
    m: Margins
    geom: np.ndarray
    zones: np.ndarray
    q: np.ndarray


# ----------------------------------------------------------------------------------------------
# Compiled kernels.


@njit(cache=True)
def _mm3(A, B, out):
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit(cache=True)
def _mtm3(A, B, out):
    """A^T B."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[0, i] * B[0, j] + A[1, i] * B[1, j] + A[2, i] * B[2, j]


@njit(cache=True)
def _geometry(X, q_prev, geom, ref):
    """(status, Branch) of the branch of q_prev for tip pose X; the coefficients are zero unless the
    status is OK (an unreachable or stretched pose)."""
    status, S, W, C, rho, x_c, y_c, z_c, dsw = _circle(X, geom, ref)
    coef = np.empty((10, 3))
    d_se, d_ew = geom[1], geom[2]
    s2 = 1.0 if q_prev[1] >= 0.0 else -1.0
    s4 = 1.0 if q_prev[3] >= 0.0 else -1.0
    s6 = 1.0 if q_prev[5] >= 0.0 else -1.0
    q4 = s4 * math.atan2(dsw * rho / (d_se * d_ew), (dsw * dsw - d_se * d_se - d_ew * d_ew) / (2.0 * d_se * d_ew))
    if status != OK:
        coef[:] = 0.0
        return status, Branch(coef, C, x_c, y_c, z_c, S, W, rho, q4, s2, s6)
    # R_B3 at eta = 0: z3 = upper arm u, y3 = s4 (u x f)/|u x f| (joint 4 axis), x3 = y3 x z3.
    u = np.empty(3)
    f = np.empty(3)
    for r in range(3):
        e0 = C[r] + rho * x_c[r]
        u[r] = (e0 - S[r]) / d_se
        f[r] = (W[r] - e0) / d_ew
    y3 = np.array([u[1] * f[2] - u[2] * f[1], u[2] * f[0] - u[0] * f[2], u[0] * f[1] - u[1] * f[0]])
    n = math.sqrt(y3[0] * y3[0] + y3[1] * y3[1] + y3[2] * y3[2])
    for r in range(3):
        y3[r] *= s4 / n
    x3 = np.array([y3[1] * u[2] - y3[2] * u[1], y3[2] * u[0] - y3[0] * u[2], y3[0] * u[1] - y3[1] * u[0]])
    R0 = np.empty((3, 3))
    for r in range(3):
        R0[r, 0] = x3[r]
        R0[r, 1] = y3[r]
        R0[r, 2] = u[r]
    # Rodrigues about z_c: R(eta) R0 = zz^T R0 + sin [z]x R0 - cos [z]x^2 R0.
    K = np.array([[0.0, -z_c[2], z_c[1]], [z_c[2], 0.0, -z_c[0]], [-z_c[1], z_c[0], 0.0]])
    Cs = np.empty((3, 3))
    As = np.empty((3, 3))
    Bs = np.empty((3, 3))
    KR = np.empty((3, 3))
    KKR = np.empty((3, 3))
    _mm3(K, R0, KR)
    _mm3(K, KR, KKR)
    for i in range(3):
        for j in range(3):
            Cs[i, j] = z_c[i] * (z_c[0] * R0[0, j] + z_c[1] * R0[1, j] + z_c[2] * R0[2, j])
            As[i, j] = KR[i, j]
            Bs[i, j] = -KKR[i, j]
    # M(eta) = Ry(q4)^T R_B3(eta)^T R_BT; Ry(q4)^T = [[c, 0, -s], [0, 1, 0], [s, 0, c]].
    c4, sn4 = math.cos(q4), math.sin(q4)
    Ry = np.array([[c4, 0.0, -sn4], [0.0, 1.0, 0.0], [sn4, 0.0, c4]])
    R = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            R[i, j] = X[i, j]
    T = np.empty((3, 3))
    Mc = np.empty((3, 3))
    Mb = np.empty((3, 3))
    Ma = np.empty((3, 3))
    _mtm3(Cs, R, T)
    _mm3(Ry, T, Mc)
    _mtm3(Bs, R, T)
    _mm3(Ry, T, Mb)
    _mtm3(As, R, T)
    _mm3(Ry, T, Ma)
    idx_r = ((0, 2), (1, 2), (2, 2), (2, 0), (2, 1))  # (i, j) of the entries 13, 23, 33, 31, 32
    for k in range(5):
        i, j = idx_r[k]
        coef[R13 + k, 0] = Cs[i, j]
        coef[R13 + k, 1] = Bs[i, j]
        coef[R13 + k, 2] = As[i, j]
        coef[M13 + k, 0] = Mc[i, j]
        coef[M13 + k, 1] = Mb[i, j]
        coef[M13 + k, 2] = Ma[i, j]
    return OK, Branch(coef, C, x_c, y_c, z_c, S, W, rho, q4, s2, s6)


@njit(cache=True)
def _lin(b, k, c, s):
    """Entry k of the branch at (cos eta, sin eta) = (c, s)."""
    return b.coef[k, 0] + b.coef[k, 1] * c + b.coef[k, 2] * s


@njit(cache=True)
def _joints(b, eta, q):
    """Joint vector of the branch at arm angle eta, from its closed-form functions."""
    c, s = math.cos(eta), math.sin(eta)
    s2, s6 = b.s2, b.s6
    r13, r23, r33, r31, r32 = _lin(b, R13, c, s), _lin(b, R23, c, s), _lin(b, R33, c, s), _lin(b, R31, c, s), \
        _lin(b, R32, c, s)
    m13, m23, m33, m31, m32 = _lin(b, M13, c, s), _lin(b, M23, c, s), _lin(b, M33, c, s), _lin(b, M31, c, s), \
        _lin(b, M32, c, s)
    q[0] = math.atan2(-s2 * r23, -s2 * r13)
    q[1] = s2 * math.atan2(math.sqrt(r13 * r13 + r23 * r23), r33)
    q[2] = math.atan2(-s2 * r32, s2 * r31)
    q[3] = b.q4
    q[4] = math.atan2(-s6 * m23, -s6 * m13)
    q[5] = s6 * math.atan2(math.sqrt(m13 * m13 + m23 * m23), m33)
    q[6] = math.atan2(-s6 * m32, s6 * m31)


@njit(cache=True)
def _elbow(b, eta, E):
    """Eq (2): the elbow at arm angle eta."""
    c, s = math.cos(eta), math.sin(eta)
    rho = b.rho
    for r in range(3):
        E[r] = b.center[r] + rho * (c * b.x_c[r] + s * b.y_c[r])


@njit(cache=True)
def _add_roots(A, B, Cc, roots, n):
    """Append the roots of A + B cos(eta) + C sin(eta) = 0 to roots[n:]; returns the new count."""
    R = math.hypot(B, Cc)
    if R < 1e-14 or n + 2 > roots.shape[0]:
        return n
    r = -A / R
    if r > 1.0 or r < -1.0:
        return n
    phi = math.atan2(Cc, B)
    d = math.acos(r)
    roots[n] = _wrap(phi + d)
    n += 1
    if d > 0.0 and d < math.pi:
        roots[n] = _wrap(phi - d)
        n += 1
    return n


@njit(cache=True)
def _tangent_rows(j):
    """Tangent-type joint j (0, 2, 4, 6): q_j = atan2(s sn entry_n, s sd entry_d) with s the branch
    sign s2 (joints 1, 3) or s6 (joints 5, 7): (row of entry_n, sn, row of entry_d, sd)."""
    if j == 0:
        return R23, -1.0, R13, -1.0
    if j == 2:
        return R32, -1.0, R31, 1.0
    if j == 4:
        return M23, -1.0, M13, -1.0
    return M32, -1.0, M31, 1.0


@njit(cache=True)
def _joint_roots(b, j, L, roots, n):
    """Arm angles where joint j (0-based, not 3) may equal L (superset: extra roots are harmless)."""
    if j == 1 or j == 5:  # cosine type: cos q = entry 33
        row = R33 if j == 1 else M33
        cl = math.cos(min(abs(L), math.pi))
        return _add_roots(b.coef[row, 0] - cl, b.coef[row, 1], b.coef[row, 2], roots, n)
    rn, sn, rd, sd = _tangent_rows(j)
    sg = b.s2 if j < 3 else b.s6
    cL, sL = math.cos(L), math.sin(L)
    A = sg * (sn * b.coef[rn, 0] * cL - sd * b.coef[rd, 0] * sL)
    B = sg * (sn * b.coef[rn, 1] * cL - sd * b.coef[rd, 1] * sL)
    Cc = sg * (sn * b.coef[rn, 2] * cL - sd * b.coef[rd, 2] * sL)
    return _add_roots(A, B, Cc, roots, n)


@njit(cache=True)
def _sort(a, n):
    for i in range(1, n):
        x = a[i]
        j = i - 1
        while j >= 0 and a[j] > x:
            a[j + 1] = a[j]
            j -= 1
        a[j + 1] = x


@njit(cache=True, inline='always')
def _flags_at(b, eta, w, zones, q):
    """ArcFlag bits of arm angle eta: LIMITS within the position limits, SOFT outside the soft
    singular zones |q2|, |q6| < eps_approach, WINDOW within the velocity window, HARD outside the
    hard zones |q2|, |q6| < eps_theta, CLEAR outside the anticipation zones |q2|, |q6| <
    eps_anticipate (zones: see ZONES_SHAPE)."""
    _joints(b, eta, q)
    f = 0
    inside = True
    for i in range(7):
        if i != 3 and (q[i] < w.lo[i] or q[i] > w.hi[i]):
            inside = False
            break
    if inside:
        f |= F_LIMITS
    for level in range(3):  # a zone of half-width pi is the whole circle, its antipode included
        h0 = zones[level, 0, HALF]
        h1 = zones[level, 1, HALF]
        if (h0 < math.pi and abs(_wrap(eta - zones[level, 0, CENTRE])) >= h0
                and h1 < math.pi and abs(_wrap(eta - zones[level, 1, CENTRE])) >= h1):
            f |= ZONE_FLAGS[level]
    vel = True
    for i in range(7):
        if i != 3 and abs(_wrap(q[i] - w.q_prev[i])) > w.dq[i]:
            vel = False
            break
    if vel:
        f |= F_WINDOW
    return f


@njit(cache=True)
def _keepout(b, row, m):
    """Singular zones of joint 2 (row R33) or 6 (row M33): (centre, soft, hard and anticipation
    half-widths, min |q|).

    cos q = a + R cos(eta - phi), so {|q| < e} is an interval centred on phi (eta_2 or eta_6, the
    circle point nearest the singular elbow) of half-width acos((cos e - a) / R): the hard zone for
    e = eps_theta (never entered), the soft one for e = eps_approach (left as fast as the velocity
    window allows), the anticipation zone for e = eps_anticipate (left before the soft one is born).
    """
    a, bb, c = b.coef[row, 0], b.coef[row, 1], b.coef[row, 2]
    R = math.hypot(bb, c)
    phi = math.atan2(c, bb)
    delta = math.acos(min(1.0, max(-1.0, a + R)))
    hard = _exact_half_width(a, R, m.hard)
    soft = max(hard, _exact_half_width(a, R, m.soft))
    clear = max(soft, _exact_half_width(a, R, m.anticipate))
    return phi, soft, hard, clear, delta


@njit(cache=True)
def _exact_half_width(a, R, eps):
    """Half-width of {eta : a + R cos(eta - phi) > cos(eps)} around phi."""
    ce = math.cos(eps)
    if a + R <= ce:
        exact = 0.0
    elif R < 1e-14 or (ce - a) / R <= -1.0:
        exact = math.pi
    else:
        exact = math.acos((ce - a) / R)
    return exact


@njit(cache=True)
def _singular_elbow(which, X, geom):
    """The singular elbow of eq (10) (which 0: q2 = 0, E = B + (d1 + d3) z0) or of eq (11) at the
    tip (which 1: q6 = 0, E = p_BT - (d5 + d7 + tool) z7)."""
    P = np.empty(3)
    if which == 0:
        P[0], P[1], P[2] = 0.0, 0.0, geom[0] + geom[1]
    else:
        for r in range(3):
            P[r] = X[r, 3] - (geom[2] + geom[3] + geom[4]) * X[r, 2]
    return P


@njit(cache=True)
def _circle_angle(b, P):
    """The arm angle of the circle point nearest P: atan2(y_c . (P - C), x_c . (P - C))."""
    px, py = 0.0, 0.0
    for r in range(3):
        px += (P[r] - b.center[r]) * b.x_c[r]
        py += (P[r] - b.center[r]) * b.y_c[r]
    return math.atan2(py, px)


@njit(cache=True)
def _paper_excluded(b, eta, eps, eps_l, geom, X):
    """Exclusion of eqs (13)-(16) (linearised around eta_2, eta_6), True if eta is excluded."""
    rho = b.rho
    d3, d5 = geom[1], geom[2]
    for which in range(2):
        P = _singular_elbow(which, X, geom)
        dist = 0.0
        if which == 0:  # test (13): | |E - W| - d5 | <= eps_l
            for r in range(3):
                dist += (P[r] - b.wrist[r]) ** 2
            test = abs(math.sqrt(dist) - d5)
            half = d3 / rho * eps
        else:  # test (14): | |E - S| - d3 | <= eps_l
            for r in range(3):
                dist += (P[r] - b.shoulder[r]) ** 2
            test = abs(math.sqrt(dist) - d3)
            half = d5 / rho * eps
        if test <= eps_l:
            if abs(_wrap(eta - _circle_angle(b, P))) < half:
                return True
    return False


@njit(cache=True)
def _critical(b, X, w, m, geom, roots, zones):
    """Sorted critical arm angles: where a joint reaches a position limit or the velocity window,
    and the ends of the singular zones (centres and half-widths written in zones); angles within
    ROOT_TOL of the previous one kept (cyclically) are dropped. Returns the count."""
    n = 0
    lo, hi, q_prev, dq = w.lo, w.hi, w.q_prev, w.dq
    for j in range(7):
        if j == 3:
            continue
        n = _joint_roots(b, j, lo[j], roots, n)
        n = _joint_roots(b, j, hi[j], roots, n)
        if dq[j] < math.pi:
            n = _joint_roots(b, j, q_prev[j] - dq[j], roots, n)
            n = _joint_roots(b, j, q_prev[j] + dq[j], roots, n)
    zones[:] = 0.0
    if m.paper:
        rho = b.rho
        for which in range(2):
            half = (geom[1] if which == 0 else geom[2]) / rho * m.hard
            if half < math.pi:
                # boundaries of (15)-(16) around the projection of the singular elbow
                e_s = _circle_angle(b, _singular_elbow(which, X, geom))
                if n + 2 <= roots.shape[0]:
                    roots[n] = _wrap(e_s - half)
                    roots[n + 1] = _wrap(e_s + half)
                    n += 2
    else:
        for k in range(2):
            phi, K, Ke, Ka, _ = _keepout(b, R33 if k == 0 else M33, m)
            for level, half in ((SOFT_ZONE, K), (HARD_ZONE, Ke), (CLEAR_ZONE, Ka)):
                zones[level, k, CENTRE] = phi
                zones[level, k, HALF] = half
            if 0.0 < Ka < math.pi and Ka > K and n + 2 <= roots.shape[0]:
                roots[n] = _wrap(phi - Ka)
                roots[n + 1] = _wrap(phi + Ka)
                n += 2
            if 0.0 < K < math.pi and n + 2 <= roots.shape[0]:
                roots[n] = _wrap(phi - K)
                roots[n + 1] = _wrap(phi + K)
                n += 2
            if 0.0 < Ke < K and n + 2 <= roots.shape[0]:
                roots[n] = _wrap(phi - Ke)
                roots[n + 1] = _wrap(phi + Ke)
                n += 2
    _sort(roots, n)
    k = min(n, 1)
    for i in range(1, n):
        if roots[i] - roots[k - 1] > ROOT_TOL:
            roots[k] = roots[i]
            k += 1
    if k > 1 and roots[0] + TWO_PI - roots[k - 1] <= ROOT_TOL:
        k -= 1
    return k


@njit(cache=True, inline='always')
def _classify(sr, i, roots, n):
    """Flags (see _flags_at) of arc i, [roots[i], roots[i+1]] (the last one wraps), at its midpoint."""
    if n == 0:
        mid = 0.0
    else:
        a = roots[i]
        b = roots[i + 1] if i + 1 < n else roots[0] + TWO_PI
        mid = 0.5 * (a + b)
    f = _flags_at(sr.b, mid, sr.w, sr.zones, sr.q)
    if sr.m.paper:  # eqs (13)-(16) decide all three zones at once
        f |= F_ZONES
        if _paper_excluded(sr.b, mid, sr.m.hard, sr.m.eps_l, sr.geom, sr.X):
            f &= ~F_ZONES
    return f


@njit(cache=True)
def _segments(b, X, w, m, geom, roots, flags):
    """Sorted critical arm angles (roots) and the flags of the arcs [roots[i], roots[i+1]] (cyclic)."""
    zones = np.zeros(ZONES_SHAPE)
    n = _critical(b, X, w, m, geom, roots, zones)
    sr = Search(b, X, w, m, geom, zones, np.empty(7))
    for i in range(max(n, 1)):
        flags[i] = _classify(sr, i, roots, n)
    return n


@njit(cache=True)
def _local_component(sr, roots, n, eta_prev, mask, block, out):
    """The admissible interval (flags containing mask) nearest eta_prev on its side: arcs are
    visited in order of angular distance from eta_prev, and the walk stops in a direction at the
    first arc whose flags lack a bit of block (a joint limit or the hard singular zone), so that the
    result never lies across one; if eta_prev itself is in such a run (the pose moved it over
    eta_prev), the walk first leaves that run in both directions; on an end of it (within ROOT_TOL
    of a critical angle) whose other side is open, only the way into the run is blocked. Only the
    arcs visited are classified. Writes (lo, hi) unwrapped in out and returns 1, or 0 if there is
    none."""
    if n == 0:
        f = _classify(sr, 0, roots, n)
        if (f & mask) == mask:
            out[0], out[1] = -math.pi, math.pi
            return 1
        return 0
    flags = np.full(n, -1, dtype=np.int64)
    # arc containing eta_prev
    s0 = n - 1
    for i in range(n):
        if roots[i] > eta_prev:
            s0 = i - 1 if i > 0 else n - 1
            break
    right = s0  # next arc to the right (its left end is at distance d_right)
    left = s0 - 1 if s0 > 0 else n - 1  # next arc to the left
    d_right = 0.0
    d_left = (eta_prev - roots[s0]) % TWO_PI
    visited = 0
    right_blocked = False
    left_blocked = False
    right_exempt = False
    left_exempt = False
    while visited < n and not (right_blocked and left_blocked):
        if not right_blocked and (left_blocked or d_right <= d_left + _SIDE_BIAS):
            k = right
            going_right = True
            right = right + 1 if right + 1 < n else 0
            d_right = (roots[right] - eta_prev) % TWO_PI
        else:
            k = left
            going_right = False
            d_left = (eta_prev - roots[left]) % TWO_PI
            left = left - 1 if left > 0 else n - 1
        visited += 1
        if flags[k] < 0:
            flags[k] = _classify(sr, k, roots, n)
        blocked = (flags[k] & block) != block
        if k == s0:  # eta_prev inside a blocked run (it moved over eta_prev): walk out of it first
            right_exempt = blocked
            left_exempt = blocked
            # ... unless eta_prev is on an end of that arc (a critical angle: joints exactly on their
            # limits) whose other side is open: then only the way into the arc is blocked
            j = -1
            if blocked and (eta_prev - roots[s0]) % TWO_PI <= ROOT_TOL:
                j = left
            elif blocked and (roots[s0 + 1 if s0 + 1 < n else 0] - eta_prev) % TWO_PI <= ROOT_TOL:
                j = s0 + 1 if s0 + 1 < n else 0
            if j >= 0 and j != s0:
                if flags[j] < 0:
                    flags[j] = _classify(sr, j, roots, n)
                if (flags[j] & block) == block:
                    right_exempt = False
                    left_exempt = False
                    if j == left:
                        right_blocked = True
                    else:
                        left_blocked = True
        elif going_right:
            if right_exempt and not blocked:
                right_exempt = False
            elif blocked and not right_exempt:
                right_blocked = True
        else:
            if left_exempt and not blocked:
                left_exempt = False
            elif blocked and not left_exempt:
                left_blocked = True
        if (flags[k] & mask) != mask:
            continue
        # extend arc k both ways while admissible
        a = roots[k]
        b = roots[k + 1] if k + 1 < n else roots[0] + TWO_PI
        j = k
        full = False
        for _ in range(n - 1):
            j = j + 1 if j + 1 < n else 0
            if flags[j] < 0:
                flags[j] = _classify(sr, j, roots, n)
            if (flags[j] & mask) != mask:
                break
            b += (roots[j + 1] if j + 1 < n else roots[0] + TWO_PI) - roots[j]
        if b - a >= TWO_PI - 1e-15:
            full = True
        else:
            j = k
            for _ in range(n - 1):
                j = j - 1 if j > 0 else n - 1
                if flags[j] < 0:
                    flags[j] = _classify(sr, j, roots, n)
                if (flags[j] & mask) != mask:
                    break
                a -= (roots[j + 1] if j + 1 < n else roots[0] + TWO_PI) - roots[j]
        if full or b - a >= TWO_PI - 1e-15:
            out[0], out[1] = -math.pi, math.pi
            return 1
        if b - a - 2.0 * _EDGE > _MIN_WIDTH:
            lo_i = _wrap(a)
            out[0] = lo_i + _EDGE
            out[1] = lo_i + (b - a) - _EDGE
            return 1
    return 0


@njit(cache=True)
def _merge(roots, flags, n, mask, out_lo, out_hi):
    """Merge the arcs whose flags contain mask into intervals (unwrapped, hi may exceed pi).

    Returns the count; an interval of length 2 pi is the full circle; the ends of the others are
    shrunk by _EDGE so that the boundary values stay inside.
    """
    if n == 0:
        if (flags[0] & mask) == mask:
            out_lo[0] = -math.pi
            out_hi[0] = math.pi
            return 1
        return 0
    m = 0
    prev_good = False
    for i in range(n):
        a = roots[i]
        b = roots[i + 1] if i + 1 < n else roots[0] + TWO_PI
        good = (flags[i] & mask) == mask
        if good:
            if prev_good:
                out_hi[m - 1] = b
            else:
                out_lo[m] = a
                out_hi[m] = b
                m += 1
        prev_good = good
    if m >= 2 and (flags[0] & mask) == mask and (flags[n - 1] & mask) == mask:
        out_hi[m - 1] = out_hi[0] + TWO_PI
        for i in range(m - 1):
            out_lo[i] = out_lo[i + 1]
            out_hi[i] = out_hi[i + 1]
        m -= 1
    if m == 1 and out_hi[0] - out_lo[0] >= TWO_PI - 1e-15:
        out_lo[0] = -math.pi
        out_hi[0] = math.pi
        return 1
    k = 0
    for i in range(m):
        lo_i = _wrap(out_lo[i])
        w = out_hi[i] - out_lo[i]
        if w - 2.0 * _EDGE > _MIN_WIDTH:
            out_lo[k] = lo_i + _EDGE
            out_hi[k] = lo_i + w - _EDGE
            k += 1
    return k


@njit(cache=True)
def _cost(kind, eta, b, cp, q, E):
    """The cost of kind at arm angle eta: (5)-(6) from the joints, (7)-(8) from the elbow (eq 2)."""
    if kind == K_MIN_SPACE or kind == K_OBSTACLES:
        _elbow(b, eta, E)
        if kind == K_MIN_SPACE:
            return (E[0] - cp[0]) ** 2 + (E[1] - cp[1]) ** 2 + (E[2] - cp[2]) ** 2
        w = 0.0
        m = cp.shape[0] // 3
        for j in range(m):
            d2 = (E[0] - cp[3 * j]) ** 2 + (E[1] - cp[3 * j + 1]) ** 2 + (E[2] - cp[3 * j + 2]) ** 2
            w += 1.0 / max(d2, 1e-300)
        return w
    _joints(b, eta, q)
    w = 0.0
    for i in range(7):
        d = q[i] - cp[7 + i]
        if kind == K_QUADRATIC_WRAPPED:
            d = _wrap(d)
        w += cp[i] * d * d
    return w


@njit(cache=True)
def _brent(kind, a, b, br, cp, q, E, tol):
    """Brent's bounded scalar minimisation (golden section + parabolic steps) of the cost of the
    branch br on [a, b]."""
    gold = 0.3819660112501051
    x = w = v = a + gold * (b - a)
    fx = fw = fv = _cost(kind, x, br, cp, q, E)
    d = 0.0
    e = 0.0
    for _ in range(200):
        m = 0.5 * (a + b)
        tol1 = tol
        tol2 = 2.0 * tol1
        if abs(x - m) <= tol2 - 0.5 * (b - a):
            break
        para = False
        if abs(e) > tol1:
            r = (x - w) * (fx - fv)
            qq = (x - v) * (fx - fw)
            p = (x - v) * qq - (x - w) * r
            qq = 2.0 * (qq - r)
            if qq > 0.0:
                p = -p
            else:
                qq = -qq
            etemp = e
            e = d
            if abs(p) < abs(0.5 * qq * etemp) and p > qq * (a - x) and p < qq * (b - x):
                d = p / qq
                u = x + d
                if (u - a) < tol2 or (b - u) < tol2:
                    d = tol1 if x < m else -tol1
                para = True
        if not para:
            e = (b - x) if x < m else (a - x)
            d = gold * e
        if abs(d) >= tol1:
            u = x + d
        else:
            u = x + (tol1 if d > 0.0 else -tol1)
        fu = _cost(kind, u, br, cp, q, E)
        if fu <= fx:
            if u < x:
                b = x
            else:
                a = x
            v, fv = w, fw
            w, fw = x, fx
            x, fx = u, fu
        else:
            if u < x:
                a = u
            else:
                b = u
            if fu <= fw or w == x:
                v, fv = w, fw
                w, fw = u, fu
            elif fu <= fv or v == x or v == w:
                v, fv = u, fu
    return x, fx


@njit(cache=True)
def _optimise(c, a, b, br, eta_prev, q, E):
    """Minimiser of the cost c (a CostSpec) of the branch br on [a, b] (unwrapped): closed form for
    (7), scan + Brent otherwise."""
    kind, cp, n_scan, tol = c.kind, c.params, c.n_scan, c.tol
    if kind == K_MIN_SPACE:
        px, py = 0.0, 0.0
        for r in range(3):
            px += (cp[r] - br.center[r]) * br.x_c[r]
            py += (cp[r] - br.center[r]) * br.y_c[r]
        if math.hypot(px, py) < 1e-15:  # E-hat on the circle's axis: every arm angle costs the same
            t = (eta_prev - a) % TWO_PI + a
            x = t if t <= b else a
            return x, _cost(kind, x, br, cp, q, E)
        star = math.atan2(py, px)
        t = (star - a) % TWO_PI + a
        if t <= b:
            return t, _cost(kind, t, br, cp, q, E)
        fa = _cost(kind, a, br, cp, q, E)
        fb = _cost(kind, b, br, cp, q, E)
        return (a, fa) if fa <= fb else (b, fb)
    # scan density of n_scan points per turn, at least 8 points on any interval
    n = max(8, min(n_scan, int(math.ceil(n_scan * (b - a) / TWO_PI)) + 1))
    h = (b - a) / (n - 1)
    fs = np.empty(n)
    for i in range(n):
        fs[i] = _cost(kind, a + i * h, br, cp, q, E)
    best_x = a
    best_f = fs[0]
    if fs[n - 1] < best_f:
        best_x, best_f = b, fs[n - 1]
    # refine the three lowest discrete local minima
    cand = np.full(3, -1)
    for i in range(n):
        left = fs[i - 1] if i > 0 else np.inf
        right = fs[i + 1] if i < n - 1 else np.inf
        if fs[i] <= left and fs[i] <= right:
            for k in range(3):
                if cand[k] < 0 or fs[i] < fs[cand[k]]:
                    for kk in range(2, k, -1):
                        cand[kk] = cand[kk - 1]
                    cand[k] = i
                    break
    for k in range(3):
        i = cand[k]
        if i < 0:
            continue
        lo = a + max(i - 1, 0) * h
        hi = a + min(i + 1, n - 1) * h
        x, fx = _brent(kind, lo, hi, br, cp, q, E, tol)
        if fx < best_f:
            best_x, best_f = x, fx
    return best_x, best_f


@njit(cache=True)
def _angular_distance_to(eta, lo, hi):
    """0 if eta (mod 2 pi) lies in [lo, hi], else the angular distance to the nearer end."""
    t = (eta - lo) % TWO_PI
    if t <= hi - lo:
        return 0.0
    return min(t - (hi - lo), TWO_PI - t)


@njit(cache=True)
def _toward(sr, roots, n, eta_prev, a, b, target_mask):
    """The arm angle of [a, b] (the velocity-window arc around eta_prev) nearest the nearest arm
    angle on eta_prev's side whose flags contain target_mask (eta_prev itself if there is none)."""
    tv = np.empty(2)
    target = eta_prev
    if _local_component(sr, roots, n, eta_prev, target_mask, BLOCKED, tv):
        if abs(_wrap(tv[0] - eta_prev)) <= abs(_wrap(tv[1] - eta_prev)):
            target = tv[0]
        else:
            target = tv[1]
    return _nearest_in(target, a, b)


@njit(cache=True)
def _nearest_in(eta, a, b):
    """The point of [a, b] (unwrapped) nearest the angle eta: eta itself (shifted by 2 pi k) when
    it lies in it, else the end nearer eta."""
    t = (eta - a) % TWO_PI + a
    if t <= b:
        return t
    return a if abs(_wrap(eta - a)) <= abs(_wrap(eta - b)) else b


@njit(cache=True)
def _rate_cap(br, x0, x, q_prev, dq, limit, q):
    """The arm angle nearest x on the way from x0 to x (both unwrapped, of one admissible arc) at
    which no joint uses more than ``limit`` of its window dq (see ``_share``); x itself when it is
    within it: the first crossing on the way (a walk, then bisection to 1e-13 rad). With x0 the elbow carried by the tip's motion alone and
    limit = max(ESCAPE_SHARE, _share(x0)), the cost moves the elbow toward its optimum at most at
    that share of the velocity limits (a return after an escape is as slow as the escape), while the
    tip's own motion is never held back."""
    if _share(br, x, q_prev, dq, q) <= limit:
        return x
    lo, hi = x0, x  # the first crossing: a walk of 32 steps, then bisection in its bracket
    for k in range(1, 33):
        e = x0 + (x - x0) * (k / 32.0)
        if _share(br, e, q_prev, dq, q) > limit:
            hi = e
            break
        lo = e
    for _ in range(64):
        if abs(hi - lo) <= 1e-13:
            break
        mid = 0.5 * (lo + hi)
        if _share(br, mid, q_prev, dq, q) <= limit:
            lo = mid
        else:
            hi = mid
    return lo


@njit(cache=True)
def _share(br, eta, q_prev, dq, q):
    """max_j |q_j(eta) - q_prev_j| / dq_j: the largest share of its window a joint uses at eta."""
    _joints(br, eta, q)
    s = 0.0
    for j in range(7):
        s = max(s, abs(_wrap(q[j] - q_prev[j])) / dq[j])
    return s


@njit(cache=True)
def _max_cos(b, row):
    """The largest value on the circle of the cosine-type entry row (R33 or M33): cos of the least
    |q2| or |q6| on the circle, a + hypot(b, c) of its coefficients."""
    return b.coef[row, 0] + math.hypot(b.coef[row, 1], b.coef[row, 2])


@njit(cache=True)
def _anticipation(b, eta_prev, w, m, arm, q):
    """The margins of a continuous solve: the anticipation zone exists only while a singular zone
    closes in or the velocity window is loaded (else it is the soft zone: a still tip never moves
    the elbow), at most MAX_ANTICIPATE.

    Closing in: when min |q2| (|q6|) on the elbow circle is below LOOKAHEAD_NEAR and smaller than
    at the previous tip pose forward(q_prev) (a one-tick lookahead of the zone's motion), the margin
    is eps_anticipate, or the elbow's own |q2| (|q6|) if larger: the elbow keeps its distance from
    the singularity while the zone comes, moving away along the circle while it still can, instead
    of riding the cost's optimum into the zone's path until the soft zone is born under it; while
    the zone recedes (and |q| < MAX_ANTICIPATE), the margin is the elbow's |q| less ESCAPE_SHARE of
    its velocity window, so the elbow returns toward the cost's optimum slowly.
    Load: near q2 = 0 (q6 = 0) the tip's motion turns joints 1 and 3 (5 and 7) at a rate ~ 1/sin|q|
    even at a fixed arm angle; the margin is widened to the |q| at which their largest share of the
    window at eta_prev would be LOAD_TARGET. With eps_anticipate = eps_approach there is no
    anticipation zone at all."""
    if m.anticipate <= m.soft:
        return m
    q_prev, dq = w.q_prev, w.dq
    _joints(b, eta_prev, q)
    a = m.soft
    for j2, ja, jb in ((1, 0, 2), (5, 4, 6)):
        load = max(abs(_wrap(q[ja] - q_prev[ja])) / dq[ja], abs(_wrap(q[jb] - q_prev[jb])) / dq[jb])
        a = max(a, math.asin(min(math.sin(MAX_ANTICIPATE), math.sin(abs(q_prev[j2])) * load / LOAD_TARGET)))
    looked_back = False
    c_before = (0.0, 0.0)
    for j2, row in ((1, R33), (5, M33)):
        c_now = _max_cos(b, row)
        if c_now <= math.cos(LOOKAHEAD_NEAR):
            continue
        if not looked_back:  # the same at the previous tip pose, computed once
            looked_back = True
            status, before = _geometry(_forward(q_prev, arm.offsets, arm.geom[4]), q_prev, arm.geom, arm.ref)
            if status != OK:
                break
            c_before = (_max_cos(before, R33), _max_cos(before, M33))
        if c_now > c_before[0 if row == R33 else 1]:  # closer than a tick ago
            a = max(a, m.anticipate, min(abs(q_prev[j2]), MAX_ANTICIPATE))
        elif abs(q_prev[j2]) < MAX_ANTICIPATE:  # receding: the elbow returns toward it slowly
            a = max(a, abs(q_prev[j2]) - ESCAPE_SHARE * dq[j2])
    return Margins(m.hard, m.soft, a, m.eps_l, m.paper)


@njit(cache=True)
def _named(config):
    """The Config of its plain form (see ``plain``)."""
    lim, arm, m, c = config
    return Config(Limits(lim[0], lim[1], lim[2]), Arm(arm[0], arm[1], arm[2]), Margins(m[0], m[1], m[2], m[3], m[4]),
                  CostSpec(c[0], c[1], c[2], c[3]))


@njit(cache=True)
def _resolve(X, q_prev, config, continuous, q_out, bounds=None):
    """The whole solve for the resolver of ``config`` (a Config in its plain form): returns
    (status, eta, cost, mode); q_out is the solution (q_prev when not ok).

    bounds (2, 7) [rad], continuous solves only: the velocity window as the step bounds
    q - q_prev in [bounds[0], bounds[1]] (e.g. ``kinematics.step_window``, the acceleration window)
    instead of +- the configuration's dq; None: q_prev +- dq. The window is then the interval of
    centre q_prev + (bounds[0] + bounds[1]) / 2 and half-width (bounds[1] - bounds[0]) / 2, which
    the search, the escape and the rate cap measure from; the anticipation margin keeps q_prev +- dq.

    mode 0: the optimum outside the anticipation zones (continuous) or outside the soft zones
    (global); 1: leaving an anticipation zone; 2: leaving a soft zone; -1: no solution."""
    limits, arm, m, c = _named(config)
    for i in range(7):
        q_out[i] = q_prev[i]
        if not math.isfinite(q_prev[i]):
            return INVALID, 0.0, np.inf, -1
    if _pose_error(X) != 0:
        return INVALID_POSE_INPUT, 0.0, np.inf, -1
    if c.kind == K_QUADRATIC_WRAPPED:  # cost (5): the target is q_previous itself
        cp = c.params.copy()
        for i in range(7):
            cp[7 + i] = q_prev[i]
        c = CostSpec(c.kind, cp, c.n_scan, c.tol)
    geom = arm.geom
    lo, hi = limits.lo, limits.hi
    eta_prev, st_prev = _arm_angle(q_prev, arm.offsets, geom[4], geom, arm.ref)
    for i in range(7):
        if q_prev[i] < lo[i] - LIMIT_TOL or q_prev[i] > hi[i] + LIMIT_TOL:
            return Q_PREVIOUS_OUTSIDE_LIMITS, eta_prev, np.inf, -1
    status, b = _geometry(X, q_prev, geom, arm.ref)
    if status != OK:
        return status, eta_prev, np.inf, -1
    q4 = b.q4
    if abs(q4) < m.hard:
        return STRETCHED_MARGIN, eta_prev, np.inf, -1
    if q4 < lo[3] or q4 > hi[3]:
        return Q4_LIMIT, eta_prev, np.inf, -1
    dq = limits.dq.copy()
    centre = q_prev
    if continuous:
        if bounds is not None:
            centre = q_prev.copy()
            for i in range(7):
                centre[i] = q_prev[i] + 0.5 * (bounds[0, i] + bounds[1, i])
                dq[i] = 0.5 * (bounds[1, i] - bounds[0, i])
        if abs(q4 - centre[3]) > dq[3]:
            return Q4_VELOCITY, eta_prev, np.inf, -1
    else:
        for i in range(7):
            dq[i] = 4.0 * math.pi
    w = Window(lo, hi, centre, dq)
    roots = np.empty(MAX_ROOTS)
    q = np.empty(7)
    E = np.empty(3)
    zones = np.zeros(ZONES_SHAPE)
    if continuous:
        m = _anticipation(b, eta_prev, w if bounds is None else Window(lo, hi, q_prev, limits.dq), m, arm, q)
    n = _critical(b, X, w, m, geom, roots, zones)
    sr = Search(b, X, w, m, geom, zones, q)
    x, fx, mode = 0.0, np.inf, -1
    if continuous:
        # The arc of the velocity window nearest eta_prev on its side, classifying only what it
        # needs: outside the anticipation zones, the cost's optimum there (mode 0). In an
        # anticipation zone (outside the soft one) or in a soft zone (outside the hard one), as
        # far as the window allows toward the nearest arm angle outside it (modes 1 and 2; the
        # cost is ignored until it is left): the elbow leaves a zone while |q2|, |q6| are still
        # large enough for joints 1/3, 5/7 to follow, instead of riding its edge until the soft
        # zone is born under it (with an edge speed that no velocity window can follow).
        # The cost moves the elbow at most at ESCAPE_SHARE of the window beyond the tip's own motion
        # (``_rate_cap``; not cost 5, the least motion itself); a clear arc that only a faster jump
        # reaches is approached as in mode 1.
        iv = np.empty(2)
        clear = _local_component(sr, roots, n, eta_prev, ADMISSIBLE | F_CLEAR, BLOCKED, iv)
        a, e, x0, limit = iv[0], iv[1], eta_prev, ESCAPE_SHARE
        if clear:
            if e - a >= TWO_PI:
                a, e = eta_prev - math.pi, eta_prev + math.pi
            x0 = _nearest_in(eta_prev, a, e)
            s0 = _share(b, x0, centre, dq, q)
            limit = max(ESCAPE_SHARE, _share(b, eta_prev, centre, dq, q))
            clear = s0 <= limit
        if clear:
            x, fx = _optimise(c, a, e, b, eta_prev, q, E)
            if c.kind != K_QUADRATIC_WRAPPED:  # cost (5) is itself the least motion: never capped
                x = _rate_cap(b, x0, x, centre, dq, limit, q)
                fx = _cost(c.kind, x, b, c.params, q, E)
            mode = 0
        elif _local_component(sr, roots, n, eta_prev, ADMISSIBLE, BLOCKED, iv):
            # leave at ESCAPE_SHARE of the velocity limits if that window allows it, else at the full one
            w_s = Window(lo, hi, centre, dq * ESCAPE_SHARE)
            roots_s = np.empty(MAX_ROOTS)
            zones_s = np.zeros(ZONES_SHAPE)
            n_s = _critical(b, X, w_s, m, geom, roots_s, zones_s)
            sr_s = Search(b, X, w_s, m, geom, zones_s, q)
            iv_s = np.empty(2)
            if _local_component(sr_s, roots_s, n_s, eta_prev, ADMISSIBLE, BLOCKED, iv_s):
                x = _toward(sr_s, roots_s, n_s, eta_prev, iv_s[0], iv_s[1], F_LIMITS | F_CLEAR)
            else:
                x = _toward(sr, roots, n, eta_prev, iv[0], iv[1], F_LIMITS | F_CLEAR)
            if x == eta_prev or abs(_wrap(x - eta_prev)) < 1e-15:  # no way out: the cost decides
                a, e = iv[0], iv[1]
                if e - a >= TWO_PI:
                    a, e = eta_prev - math.pi, eta_prev + math.pi
                x, fx = _optimise(c, a, e, b, eta_prev, q, E)
            else:
                fx = _cost(c.kind, x, b, c.params, q, E)
            mode = 1
        elif _local_component(sr, roots, n, eta_prev, F_LIMITS | F_WINDOW | F_HARD, BLOCKED, iv):
            x = _toward(sr, roots, n, eta_prev, iv[0], iv[1], F_LIMITS | F_SOFT)
            fx = _cost(c.kind, x, b, c.params, q, E)
            mode = 2
    else:
        flags = np.empty(MAX_ROOTS, dtype=np.int64)
        for i in range(max(n, 1)):
            flags[i] = _classify(sr, i, roots, n)
        ilo = np.empty(MAX_ROOTS)
        ihi = np.empty(MAX_ROOTS)
        for mask in (F_LIMITS | F_SOFT, F_LIMITS | F_HARD):  # outside the soft zone if possible, else the hard one
            k = _merge(roots, flags, n, mask, ilo, ihi)
            for i in range(k):
                a, e = ilo[i], ihi[i]
                if e - a >= TWO_PI:
                    a, e = eta_prev - math.pi, eta_prev + math.pi
                xi, fi = _optimise(c, a, e, b, eta_prev, q, E)
                if fi < fx:
                    x, fx = xi, fi
            if k > 0:
                mode = 0 if mask & F_SOFT else 2
                break
    if mode < 0:  # nothing admissible: say why (by the intervals a search would take)
        flags = np.empty(MAX_ROOTS, dtype=np.int64)
        for i in range(max(n, 1)):
            flags[i] = _classify(sr, i, roots, n)
        ilo = np.empty(MAX_ROOTS)
        ihi = np.empty(MAX_ROOTS)
        if _merge(roots, flags, n, F_LIMITS, ilo, ihi) == 0:
            return LIMITS_EMPTY, eta_prev, np.inf, -1
        if _merge(roots, flags, n, F_LIMITS | F_HARD, ilo, ihi) == 0:
            return SINGULAR_ALL, eta_prev, np.inf, -1
        return VELOCITY, eta_prev, np.inf, -1
    eta = _wrap(x)
    _joints(b, eta, q_out)
    return OK, eta, fx, mode


@njit(cache=True)
def _joints_many(b, etas, Q):
    for k in range(etas.shape[0]):
        _joints(b, etas[k], Q[k])


@njit(cache=True)
def _costs_many(kind, b, cp, etas, out):
    q = np.empty(7)
    E = np.empty(3)
    for k in range(etas.shape[0]):
        out[k] = _cost(kind, etas[k], b, cp, q, E)


@njit(cache=True)
def _intervals(X, q_prev, config, mask, complement, out_lo, out_hi):
    """Intervals of the branch of q_prev (no velocity window) whose flags contain mask (see
    _flags_at), or with complement=True those whose flags lack it (mask SOFT or HARD: the singular
    zones); config: the resolver's Config in its plain form. Returns the count, or -status for an
    unreachable or stretched pose."""
    limits, arm, m, _ = _named(config)
    status, b = _geometry(X, q_prev, arm.geom, arm.ref)
    if status != OK:
        return -status
    w = Window(limits.lo, limits.hi, q_prev, np.full(7, 4.0 * math.pi))
    roots = np.empty(MAX_ROOTS)
    flags = np.empty(MAX_ROOTS, dtype=np.int64)
    n = _segments(b, X, w, m, arm.geom, roots, flags)
    if complement:
        for i in range(max(n, 1)):
            flags[i] = flags[i] ^ mask
    return _merge(roots, flags, n, mask, out_lo, out_hi)


@njit(cache=True)
def _rotation_error(R_des, R):
    """Axis-angle vector (3,) of R_des R^T (in B)."""
    E = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            E[i, j] = R_des[i, 0] * R[j, 0] + R_des[i, 1] * R[j, 1] + R_des[i, 2] * R[j, 2]
    c = min(1.0, max(-1.0, 0.5 * (E[0, 0] + E[1, 1] + E[2, 2] - 1.0)))
    v = np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
    s = 0.5 * math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    ang = math.atan2(s, c)
    if s < 1e-12:
        if c > 0:
            return 0.5 * v
        # 180 deg: axis from the diagonal
        k = 0
        for i in range(3):
            if E[i, i] > E[k, k]:
                k = i
        a = np.empty(3)
        for i in range(3):
            a[i] = (E[i, k] + (1.0 if i == k else 0.0)) * 0.5
        a /= math.sqrt(a[0] ** 2 + a[1] ** 2 + a[2] ** 2)
        return math.pi * a
    return (ang / (2.0 * s)) * v
