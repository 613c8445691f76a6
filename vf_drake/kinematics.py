"""KUKA LWR 4+ kinematics: forward kinematics, Jacobian and the closed-form arm-angle IK (eqs 2-4).

Geometry (the model in ``models/``): seven revolute joints whose frames are all aligned with the
base frame B at q = 0, offset along z by 0.11, 0.2005, 0.20, 0.20, 0.20, 0.19 and 0.078 m, with axes
z, -y, z, y, z, -y, z, so that q = 0 is the arm stretched straight up. Hence the shoulder S (joint 2)
is at d1 = 0.3105 m above B, the upper arm S->E is d3 = 0.40 m, the forearm E->Wr is d5 = 0.39 m and
the flange F is d7 = 0.078 m beyond the wrist Wr along the flange z axis (the paper's z7). The
instrument tip T is the flange frame moved ``tool_length`` (0.6 m) along z7, with the same
orientation, so R_BT = R_BF.

The arm is an S-R-S chain: joints 1-3 and 5-7 are spherical wrists centred at S and Wr. For a tip
pose X_BT the wrist Wr = p_BT - (tool_length + d7) z7 is fixed, and the elbow E can only turn on the
circle of eqs (2)-(3) about the shoulder-wrist axis z_c. Its angle on that circle is the arm angle
eta (the paper's eta).

Reference vector of the arm angle. The paper takes x_c toward the previous elbow position, which
makes eta depend on history. Here x_c is the projection of a fixed reference vector r (default z0,
"up") on the circle's plane: eta = 0 is the highest elbow on the circle, and ``arm_angle(q)`` is a
function of q alone, so ``arm_angle(inverse(X, e).q) == e``. This choice is itself singular when the
shoulder-wrist axis is parallel to r (the wrist straight above or below the shoulder, far from the
surgical workspace, where the wrist is in front of the robot); there x_c falls back to the
projection of the second reference vector (default x0), which keeps every quantity finite but makes
eta jump by the angle between the two projections when z_c crosses that cone (|sin(z_c, r)| < 1e-6).

Joint 4 by the cosine theorem (eq 4): |Wr - S|^2 = d3^2 + d5^2 + 2 d3 d5 cos(q4) in this joint
convention (q4 = 0 stretched; the paper's theta4 = pi - |q4|). For one elbow position there are eight
equivalent joint vectors: shoulder (q1+pi, -q2, q3+pi), elbow (q3+pi, -q4, q5+pi) and wrist
(q5+pi, -q6, q7+pi) branches; ``inverse`` returns the one within the joint limits nearest ``q_near``.

The kernels are compiled with numba because ``inverse`` runs inside the 250 Hz-1 kHz control loop and
inside the redundancy search (hundreds of arm angles per tick); numpy's per-call overhead on 3x3
arrays would cost ten times more.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numba import njit

from vf_drake.validation import as_vector

# Link lengths of the LWR 4+ [m].
D_BS = 0.3105  # base to shoulder, d1 (0.11 + 0.2005)
D_SE = 0.40  # shoulder to elbow, d3
D_EW = 0.39  # elbow to wrist, d5
D_WF = 0.078  # wrist to flange, d7
TOOL_LENGTH = 0.6  # the paper's aluminium bar [m]

# Joint origins along the parent's z (base->j1, j1->j2, ..., j6->j7(flange)) [m] and joint axes.
JOINT_OFFSETS = (0.11, 0.2005, 0.20, 0.20, 0.20, 0.19, 0.078)
JOINT_AXES = ("z", "-y", "z", "y", "z", "-y", "z")

Q_MAX = np.radians([170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 170.0])  # position limits [rad]
QD_MAX = np.radians([110.0, 110.0, 128.0, 128.0, 204.0, 184.0, 184.0])  # velocity limits [rad/s]
QDD_MAX = np.full(7, 20.0)  # acceleration limits of the joint reference [rad/s^2]
TAU_MAX = np.array([176.0, 176.0, 100.0, 100.0, 100.0, 38.0, 38.0])  # torque limits [N m]

NUM_JOINTS = 7
# The tip 8 cm past the scene's trocar C = (0.50, 0, 0.40) (models.DEFAULT_TROCAR_P_BC) along the
# instrument pointing down and away from the robot, 30 deg from the vertical, elbow up (arm angle
# 0): tip at (0.540, 0, 0.331) in B, 5 cm above the tissue (z = 0.28). From LwrKinematics.inverse;
# tests/test_station.py checks that the axis passes through C.
Q0_DEFAULT = (0.0, 0.298212, 0.0, 1.253933, 0.0, -1.662273, 0.0)


class IkStatus(enum.IntEnum):
    """Why an inverse kinematics request failed (0 = OK): the one table of IK status codes, shared by
    the closed-form IK (1-4), the redundancy resolver and its baselines (10-18) and the IK block
    (20-22, 99). ``IkSolution.code`` holds one; ``REASONS`` gives its text."""

    OK = 0
    TOO_FAR = 1
    TOO_NEAR = 2
    STRETCHED = 3
    OUTSIDE_LIMITS = 4
    LIMITS_EMPTY = 10
    SINGULAR_ALL = 11
    VELOCITY = 12
    Q4_LIMIT = 13
    Q4_VELOCITY = 14
    STRETCHED_MARGIN = 15
    Q_PREVIOUS_OUTSIDE_LIMITS = 16
    NO_ADMISSIBLE = 17
    NOT_CONVERGED = 18
    INVALID_POSE = 20
    NOT_FINITE = 21
    MEASURED_HOLD = 22
    OTHER = 99


REASONS: dict[IkStatus, str] = {
    IkStatus.OK: "",
    IkStatus.TOO_FAR: "unreachable: the wrist is farther from the shoulder than d3 + d5",
    IkStatus.TOO_NEAR: "unreachable: the wrist is too near the shoulder (joint 4 would exceed its limit)",
    IkStatus.STRETCHED: "singular: the arm is stretched (joint 4 at 0), the elbow circle has zero radius",
    IkStatus.OUTSIDE_LIMITS: "unreachable within the joint limits at this arm angle (no branch fits)",
    IkStatus.LIMITS_EMPTY: "no arm angle keeps the joints within their limits in the branch of q_previous",
    IkStatus.SINGULAR_ALL: "every arm angle within the joint limits is near a singularity (|q2| or |q6| < eps_theta)",
    IkStatus.VELOCITY: "the tip's motion cannot be followed within the joint velocity limits in dt without a jump",
    IkStatus.Q4_LIMIT: "unreachable: joint 4 would exceed its limit",
    IkStatus.Q4_VELOCITY: "the tip's motion needs joint 4 to move faster than its velocity limit",
    IkStatus.STRETCHED_MARGIN: "singular: the elbow is (nearly) stretched, |q4| < eps_theta",
    IkStatus.Q_PREVIOUS_OUTSIDE_LIMITS: "q_previous is outside the joint limits",
    IkStatus.NO_ADMISSIBLE: "no admissible arm angle",
    IkStatus.NOT_CONVERGED: "the iterative solver did not reach an admissible solution",
    IkStatus.INVALID_POSE: "invalid desired pose (NaN, inf or not a rotation)",
    IkStatus.NOT_FINITE: "the solver returned a non-finite joint vector",
    IkStatus.MEASURED_HOLD: "disengaged: the command is latched at the measured joints until re-engaged",
    IkStatus.OTHER: "the solver failed for another reason",
}

# The kernels' integer copies of the codes they return.
OK = int(IkStatus.OK)
TOO_FAR = int(IkStatus.TOO_FAR)
TOO_NEAR = int(IkStatus.TOO_NEAR)
STRETCHED = int(IkStatus.STRETCHED)
OUTSIDE_LIMITS = int(IkStatus.OUTSIDE_LIMITS)

_ORTHO_TOL = 1e-6  # tolerance of |R^T R - I| for a valid rotation
_SING_EPS = 1e-12  # sin(q2), sin(q6) below this: the aligned (singular) case, q1 or q5 taken from q_near
_STRETCH_EPS = 1e-6  # elbow circle radius [m] below this: the arm is stretched, eta is undefined
_REF_EPS = 1e-6  # |sin(z_c, r)| below this: the arm-angle reference falls back to the second vector


class IkSolution(NamedTuple):
    """Result of the inverse kinematics: ``q`` (7,) [rad], ``ok``, ``reason`` ("" when ok), ``eta``,
    ``code`` (an ``IkStatus``; 0 when ok, ``REASONS[code] == reason``).

    When ``ok`` is False, ``q`` is never a solution: it is the caller's hold value, a copy of
    ``q_near`` (``inverse``) or of ``q_previous`` (``RedundancyResolver.solve``), or, for ``inverse``
    without ``q_near``, ``LwrKinematics.no_solution`` (finite, every joint beyond its upper limit,
    so that no limit check takes it for a configuration). Never NaN. (``RedundancyResolver.approach``
    alone returns, with ok False, the step toward a target more than one tick away.)
    """

    q: np.ndarray
    ok: bool
    reason: str
    eta: float
    code: int = IkStatus.OK


class ArmPoints(NamedTuple):
    """Shoulder S, elbow E, wrist Wr, flange F and tip T positions in B [m], each (3,)."""

    shoulder: np.ndarray
    elbow: np.ndarray
    wrist: np.ndarray
    flange: np.ndarray
    tip: np.ndarray


class ElbowCircle(NamedTuple):
    """The circle of elbow positions of eqs (2)-(3): E(eta) = center + radius (cos eta x_c + sin eta y_c)."""

    center: np.ndarray
    radius: float
    x_c: np.ndarray
    y_c: np.ndarray
    z_c: np.ndarray
    shoulder: np.ndarray
    wrist: np.ndarray

    def point(self, eta) -> np.ndarray:
        """E(eta), eq (2); eta scalar -> (3,), eta (n,) -> (n, 3)."""
        eta = np.asarray(eta, dtype=float)
        c, s = np.cos(eta)[..., None], np.sin(eta)[..., None]
        return self.center + self.radius * (c * self.x_c + s * self.y_c)


# ----------------------------------------------------------------------------------------------
# Compiled kernels. `geom` = (d_bs, d_se, d_ew, d_wf, tool_length), `ref` = (2, 3) reference vectors.


@njit(cache=True)
def _wrap(a):
    """Angle wrapped to (-pi, pi]."""
    while a > math.pi:
        a -= 2.0 * math.pi
    while a <= -math.pi:
        a += 2.0 * math.pi
    return a


@njit(cache=True)
def _rot_chain(q):
    """Rotations R_B1..R_B7 (7,3,3) of the joint frames, for axes z, -y, z, y, z, -y, z."""
    out = np.empty((7, 3, 3))
    R = np.eye(3)
    for i in range(7):
        c = math.cos(q[i])
        s = math.sin(q[i])
        Rn = np.empty((3, 3))
        if i % 2 == 0:  # about +z
            for r in range(3):
                Rn[r, 0] = R[r, 0] * c + R[r, 1] * s
                Rn[r, 1] = -R[r, 0] * s + R[r, 1] * c
                Rn[r, 2] = R[r, 2]
        else:  # about -y (joints 2, 6) or +y (joint 4)
            if i != 3:
                s = -s
            for r in range(3):
                Rn[r, 0] = R[r, 0] * c - R[r, 2] * s
                Rn[r, 1] = R[r, 1]
                Rn[r, 2] = R[r, 0] * s + R[r, 2] * c
        R = Rn
        out[i] = R
    return out


@njit(cache=True)
def _fk_points(q, offsets, tool_length):
    """Joint frame rotations (7,3,3) and origins (8,3): joints 1..7 then the tip."""
    Rs = _rot_chain(q)
    p = np.zeros((8, 3))
    p[0, 2] = offsets[0]
    for i in range(1, 7):
        for r in range(3):
            p[i, r] = p[i - 1, r] + Rs[i - 1, r, 2] * offsets[i]
    for r in range(3):
        p[7, r] = p[6, r] + Rs[6, r, 2] * tool_length
    return Rs, p


@njit(cache=True)
def _tip_frame(q, offsets, tool_length, out):
    """Into `out` (15,): the tip p_BT (0:3) and flange p_BF (3:6) positions [m, B] and R_BT
    (6:15, row-major) of q, as _fk_points's points 7, 6 and rotation 6; a non-finite q gives
    those of the zero configuration (the haptic-rate blocks: one call, nothing allocated on the
    Python side)."""
    s = 0.0
    for i in range(7):
        s += q[i] * q[i]
    Rs, p = _fk_points(q if math.isfinite(s) else np.zeros(7), offsets, tool_length)
    for r in range(3):
        out[r] = p[7, r]
        out[3 + r] = p[6, r]
        for c in range(3):
            out[6 + 3 * r + c] = Rs[6, r, c]


@njit(cache=True)
def _forward(q, offsets, tool_length):
    Rs, p = _fk_points(q, offsets, tool_length)
    X = np.eye(4)
    X[:3, :3] = Rs[6]
    X[:3, 3] = p[7]
    return X


@njit(cache=True)
def _pose_error(X):
    """0 if X is a finite homogeneous transform with an orthonormal right-handed rotation, else a code."""
    for i in range(4):
        for j in range(4):
            if not math.isfinite(X[i, j]):
                return 1
    if abs(X[3, 0]) > 1e-9 or abs(X[3, 1]) > 1e-9 or abs(X[3, 2]) > 1e-9 or abs(X[3, 3] - 1.0) > 1e-9:
        return 2
    for i in range(3):
        for j in range(3):
            d = X[0, i] * X[0, j] + X[1, i] * X[1, j] + X[2, i] * X[2, j]
            if abs(d - (1.0 if i == j else 0.0)) > _ORTHO_TOL:
                return 3
    det = (
        X[0, 0] * (X[1, 1] * X[2, 2] - X[1, 2] * X[2, 1])
        - X[0, 1] * (X[1, 0] * X[2, 2] - X[1, 2] * X[2, 0])
        + X[0, 2] * (X[1, 0] * X[2, 1] - X[1, 1] * X[2, 0])
    )
    if det < 0.0:
        return 4
    return 0


@njit(cache=True)
def _circle(X, geom, ref):
    """Elbow circle of eqs (2)-(3) for tip pose X: (status, S, W, C, rho, x_c, y_c, z_c, dsw)."""
    d_bs, d_se, d_ew, d_wf, tool = geom[0], geom[1], geom[2], geom[3], geom[4]
    S = np.array([0.0, 0.0, d_bs])
    W = np.empty(3)
    for r in range(3):
        W[r] = X[r, 3] - (tool + d_wf) * X[r, 2]
    v = W - S
    dsw = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    z_c = np.zeros(3)
    x_c = np.zeros(3)
    y_c = np.zeros(3)
    C = S.copy()
    if dsw > d_se + d_ew:
        return TOO_FAR, S, W, C, 0.0, x_c, y_c, z_c, dsw
    if dsw < abs(d_se - d_ew):
        return TOO_NEAR, S, W, C, 0.0, x_c, y_c, z_c, dsw
    z_c = v / dsw
    k = (dsw * dsw + d_se * d_se - d_ew * d_ew) / (2.0 * dsw)
    rho = math.sqrt(max((d_se - k) * (d_se + k), 0.0))
    C = S + k * z_c
    for j in range(2):
        rr = ref[j]
        dot = rr[0] * z_c[0] + rr[1] * z_c[1] + rr[2] * z_c[2]
        for r in range(3):
            x_c[r] = rr[r] - dot * z_c[r]
        n = math.sqrt(x_c[0] * x_c[0] + x_c[1] * x_c[1] + x_c[2] * x_c[2])
        if n > _REF_EPS:
            x_c /= n
            break
    y_c[0] = z_c[1] * x_c[2] - z_c[2] * x_c[1]
    y_c[1] = z_c[2] * x_c[0] - z_c[0] * x_c[2]
    y_c[2] = z_c[0] * x_c[1] - z_c[1] * x_c[0]
    if rho < _STRETCH_EPS:
        return STRETCHED, S, W, C, rho, x_c, y_c, z_c, dsw
    return OK, S, W, C, rho, x_c, y_c, z_c, dsw


@njit(cache=True)
def _ik(X, eta, q_near, q_min, q_max, geom, ref, out):
    """Closed-form IK at arm angle eta (eqs 2-4); writes the chosen branch in out, returns a status."""
    for i in range(7):
        out[i] = q_near[i]
    status, S, W, C, rho, x_c, y_c, z_c, dsw = _circle(X, geom, ref)
    if status != OK:
        return status
    d_se, d_ew = geom[1], geom[2]
    # Eq (4) by the cosine theorem, with sin(q4) from the triangle's altitude rho (twice its area
    # is dsw rho = d3 d5 sin q4) so that q4 stays exact near the stretched arm; branch q4 >= 0.
    q4 = math.atan2(dsw * rho / (d_se * d_ew), (dsw * dsw - d_se * d_se - d_ew * d_ew) / (2.0 * d_se * d_ew))
    c4 = math.cos(q4)
    if q4 > q_max[3] and q4 > -q_min[3]:
        return TOO_NEAR
    ce, se = math.cos(eta), math.sin(eta)
    E = C + rho * (ce * x_c + se * y_c)  # eq (2)
    # Shoulder: (E - S)/d3 = R_B2 e_z = (-s2 c1, -s2 s1, c2).
    u = (E - S) / d_se
    s2 = math.sqrt(u[0] * u[0] + u[1] * u[1])
    q2 = math.atan2(s2, u[2])  # shoulder branch q2 >= 0
    c2 = math.cos(q2)
    s2 = math.sin(q2)
    if s2 > _SING_EPS:
        q1 = math.atan2(-u[1], -u[0])
    else:
        q1 = q_near[0]  # joints 1 and 3 aligned: q1 is free, q3 absorbs it
    c1, s1 = math.cos(q1), math.sin(q1)
    # R_B2 = Rz(q1) Ry(-q2)
    R2 = np.array([[c1 * c2, -s1, -c1 * s2], [s1 * c2, c1, -s1 * s2], [s2, 0.0, c2]])
    # Elbow: R_B2^T (W - E)/d5 = (c3 s4, s3 s4, c4).
    w = (W - E) / d_ew
    vx = R2[0, 0] * w[0] + R2[1, 0] * w[1] + R2[2, 0] * w[2]
    vy = R2[0, 1] * w[0] + R2[1, 1] * w[1] + R2[2, 1] * w[2]
    q3 = math.atan2(vy, vx)
    c3, s3 = math.cos(q3), math.sin(q3)
    s4 = math.sin(q4)
    # R_B4 = R_B2 Rz(q3) Ry(q4)
    A = np.empty((3, 3))
    for r in range(3):
        a0 = R2[r, 0] * c3 + R2[r, 1] * s3
        a1 = -R2[r, 0] * s3 + R2[r, 1] * c3
        A[r, 0] = a0 * c4 - R2[r, 2] * s4
        A[r, 1] = a1
        A[r, 2] = a0 * s4 + R2[r, 2] * c4
    # Wrist: M = R_B4^T R_BT = Rz(q5) Ry(-q6) Rz(q7).
    M = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            M[i, j] = A[0, i] * X[0, j] + A[1, i] * X[1, j] + A[2, i] * X[2, j]
    q6 = math.atan2(math.sqrt(M[0, 2] * M[0, 2] + M[1, 2] * M[1, 2]), M[2, 2])  # wrist branch q6 >= 0
    if math.sin(q6) > _SING_EPS:
        q5 = math.atan2(-M[1, 2], -M[0, 2])
    else:
        q5 = q_near[4]  # joints 5 and 7 aligned: only q5 + q7 is defined
    # q7 from the whole of M given q5 and q6, so that the three stay consistent near q6 = 0:
    # Ry(-q6)^T Rz(q5)^T M = Rz(q7).
    c5, s5, c6, s6 = math.cos(q5), math.sin(q5), math.cos(q6), math.sin(q6)
    n00 = c5 * M[0, 0] + s5 * M[1, 0]
    n10 = -s5 * M[0, 0] + c5 * M[1, 0]
    q7 = math.atan2(n10, c6 * n00 + s6 * M[2, 0])
    base = np.array([q1, q2, q3, q4, q5, q6, q7])
    best = -1.0
    cand = np.empty(7)
    for b in range(8):
        for i in range(7):
            cand[i] = base[i]
        if b & 1:  # shoulder branch
            cand[0] += math.pi
            cand[1] = -cand[1]
            cand[2] += math.pi
        if b & 2:  # elbow branch
            cand[2] += math.pi
            cand[3] = -cand[3]
            cand[4] += math.pi
        if b & 4:  # wrist branch
            cand[4] += math.pi
            cand[5] = -cand[5]
            cand[6] += math.pi
        inside = True
        dist = 0.0
        for i in range(7):
            cand[i] = _wrap(cand[i])
            if cand[i] < q_min[i] or cand[i] > q_max[i]:
                inside = False
                break
            d = cand[i] - q_near[i]
            dist += d * d
        if inside and (best < 0.0 or dist < best):
            best = dist
            for i in range(7):
                out[i] = cand[i]
    if best < 0.0:
        for i in range(7):
            out[i] = q_near[i]
        return OUTSIDE_LIMITS
    return OK


@njit(cache=True)
def _ik_many(Xs, etas, q_nears, q_min, q_max, geom, ref, out, status):
    for n in range(etas.shape[0]):
        status[n] = _ik(Xs[n], etas[n], q_nears[n], q_min, q_max, geom, ref, out[n])


@njit(cache=True)
def _arm_angle(q, offsets, tool_length, geom, ref):
    """Arm angle of configuration q, and the status of its elbow circle."""
    Rs, p = _fk_points(q, offsets, tool_length)
    X = np.eye(4)
    X[:3, :3] = Rs[6]
    X[:3, 3] = p[7]
    status, S, W, C, rho, x_c, y_c, z_c, dsw = _circle(X, geom, ref)
    if status != OK:  # stretched arm: the elbow circle is a point and eta is undefined
        return 0.0, status
    e = p[3] - C
    return math.atan2(e[0] * y_c[0] + e[1] * y_c[1] + e[2] * y_c[2], e[0] * x_c[0] + e[1] * x_c[1] + e[2] * x_c[2]), status


# ----------------------------------------------------------------------------------------------


_POSE_ERRORS = {
    1: "contains NaN or inf",
    2: "last row must be [0, 0, 0, 1]",
    3: "rotation part is not orthonormal",
    4: "rotation part is a reflection (det < 0)",
}


def _as_pose(X, name: str = "X_BT") -> np.ndarray:
    a = np.ascontiguousarray(X, dtype=float)
    if a.shape != (4, 4):
        raise ValueError(f"{name} must be a (4, 4) homogeneous transform, got shape {a.shape}")
    code = _pose_error(a)
    if code:
        raise ValueError(f"{name} {_POSE_ERRORS[code]}")
    return a


@dataclass(frozen=True, eq=False)
class LwrKinematics:
    """Kinematics of the KUKA LWR 4+ holding the paper's instrument (see the module docstring).

    tool_length: instrument length from the flange to the tip T along z7 [m].
    q_min, q_max: joint position limits [rad] (default the LWR 4+'s +-170/120 deg).
    reference, reference_fallback: vectors in B defining eta = 0 on the elbow circle.
    """

    tool_length: float = TOOL_LENGTH
    q_min: np.ndarray = field(default_factory=lambda: -Q_MAX.copy())
    q_max: np.ndarray = field(default_factory=lambda: Q_MAX.copy())
    qd_max: np.ndarray = field(default_factory=lambda: QD_MAX.copy())
    reference: tuple = (0.0, 0.0, 1.0)
    reference_fallback: tuple = (1.0, 0.0, 0.0)

    def __post_init__(self):
        if not (math.isfinite(self.tool_length) and self.tool_length >= 0.0):
            raise ValueError(f"tool_length must be finite and >= 0, got {self.tool_length}")
        q_min = as_vector(self.q_min, 7, "q_min")
        q_max = as_vector(self.q_max, 7, "q_max")
        if np.any(q_min >= q_max):
            raise ValueError("q_min must be below q_max for every joint")
        ref = np.array([self.reference, self.reference_fallback], dtype=float)
        if ref.shape != (2, 3) or not np.all(np.isfinite(ref)):
            raise ValueError("reference vectors must be finite 3-vectors")
        norms = np.linalg.norm(ref, axis=1)
        if np.any(norms < 1e-9) or np.linalg.norm(np.cross(*ref)) < 1e-6 * norms.prod():
            raise ValueError("reference vectors must be non-zero and not parallel")
        object.__setattr__(self, "q_min", q_min)
        object.__setattr__(self, "q_max", q_max)
        object.__setattr__(self, "qd_max", as_vector(self.qd_max, 7, "qd_max"))
        object.__setattr__(self, "_ref", np.ascontiguousarray(ref / norms[:, None]))
        object.__setattr__(
            self, "_geom", np.array([D_BS, D_SE, D_EW, D_WF, float(self.tool_length)])
        )
        object.__setattr__(self, "_offsets", np.array(JOINT_OFFSETS))
        object.__setattr__(self, "_zeros", np.zeros(7))

    # Link lengths, under the paper's names.
    d1 = D_BS
    d3 = D_SE
    d5 = D_EW
    d7 = D_WF

    def forward(self, q) -> np.ndarray:
        """Pose X_BT (4, 4) of the instrument tip T in the base B for joint vector q [rad]."""
        return _forward(as_vector(q, 7, "q"), self._offsets, self.tool_length)

    def fk_points(self, q):
        """Rotations R_Bi (7, 3, 3) and points (8, 3) [m, B] (joint origins 1..7, then the tip) of q,
        without the input check: q must be a finite float (7,) array (the 1 kHz blocks' path)."""
        return _fk_points(q, self._offsets, self.tool_length)

    def tip_frame(self, q, out) -> np.ndarray:
        """Into out (15,): [p_BT (3), p_BF (3), R_BT row-major (9)] [m, B] of q, without the input
        check (q a float (7,) array; not finite: those of the zero configuration). Returns out."""
        _tip_frame(q, self._offsets, self.tool_length, out)
        return out

    def forward_flange(self, q) -> np.ndarray:
        """Pose X_BF (4, 4) of the flange F in B."""
        Rs, p = _fk_points(as_vector(q, 7, "q"), self._offsets, self.tool_length)
        X = np.eye(4)
        X[:3, :3] = Rs[6]
        X[:3, 3] = p[6]
        return X

    def forward_batch(self, Q) -> np.ndarray:
        """Tip poses (N, 4, 4) for joint vectors Q (N, 7)."""
        Q = np.asarray(Q, dtype=float)
        if Q.ndim != 2 or Q.shape[1] != 7 or not np.all(np.isfinite(Q)):
            raise ValueError(f"Q must be a finite (N, 7) array, got shape {Q.shape}")
        return np.array([_forward(q, self._offsets, self.tool_length) for q in Q]).reshape(-1, 4, 4)

    def points(self, q) -> ArmPoints:
        """Shoulder, elbow, wrist, flange and tip positions in B [m]."""
        _, p = _fk_points(as_vector(q, 7, "q"), self._offsets, self.tool_length)
        return ArmPoints(p[1].copy(), p[3].copy(), p[5].copy(), p[6].copy(), p[7].copy())

    def joint_frames(self, q):
        """Rotations R_Bi (7, 3, 3) and origins p_Bi (7, 3) of the joint frames i = 1..7."""
        Rs, p = _fk_points(as_vector(q, 7, "q"), self._offsets, self.tool_length)
        return Rs, p[:7].copy()

    def jacobian(self, q) -> np.ndarray:
        """Geometric Jacobian (6, 7) of the tip T in B: [omega; v] = J qdot (Drake's spatial order)."""
        Rs, p = _fk_points(as_vector(q, 7, "q"), self._offsets, self.tool_length)
        signs = np.array([1.0, -1.0, 1.0, 1.0, 1.0, -1.0, 1.0])
        axes = np.empty((7, 3))
        for i in range(7):
            axes[i] = Rs[i][:, 2] if i % 2 == 0 else signs[i] * Rs[i][:, 1]
        J = np.empty((6, 7))
        J[:3] = axes.T
        J[3:] = np.cross(axes, p[7] - p[:7]).T
        return J

    def elbow_circle(self, X_BT) -> ElbowCircle:
        """The elbow circle (eqs 2-3) of tip pose X_BT; raises ValueError if it does not exist."""
        status, S, W, C, rho, x_c, y_c, z_c, _ = _circle(_as_pose(X_BT), self._geom, self._ref)
        if status not in (OK, STRETCHED):
            raise ValueError(REASONS[status])
        return ElbowCircle(C, float(rho), x_c, y_c, z_c, S, W)

    def arm_angle(self, q) -> float:
        """Arm angle eta of configuration q [rad] (the angle of E on its circle, see module docs).

        For a stretched arm (elbow circle radius below 1 um) eta is undefined and 0.0 is returned.
        """
        eta, _ = _arm_angle(as_vector(q, 7, "q"), self._offsets, self.tool_length, self._geom, self._ref)
        return float(eta)

    def inverse(self, X_BT, eta: float, q_near=None) -> IkSolution:
        """Closed-form IK (eqs 2-4): the joint vector with tip pose X_BT and arm angle eta.

        Of the eight equivalent branches, returns the one within the joint limits nearest q_near
        (default the zero configuration). Unreachable requests return ok=False with a reason and a
        code; q is then a copy of q_near, or ``no_solution`` when q_near is None (never the zero
        configuration, which would look like a valid pose: the arm straight up).
        """
        X = _as_pose(X_BT)
        if not math.isfinite(eta):
            raise ValueError(f"eta must be finite, got {eta}")
        qn = self._zeros if q_near is None else as_vector(q_near, 7, "q_near")
        out = np.empty(7)
        status = _ik(X, float(eta), qn, self.q_min, self.q_max, self._geom, self._ref, out)
        if status != OK and q_near is None:
            out = self.no_solution
        return IkSolution(out, status == OK, REASONS[status], float(eta), IkStatus(status))

    @property
    def no_solution(self) -> np.ndarray:
        """The q of a failed ``inverse`` without q_near: q_max + 0.5 rad, finite but outside the
        limits of every joint (a copy)."""
        return self.q_max + 0.5

    def inverse_batch(self, X_BT, eta, q_near=None):
        """Vectorised IK over many arm angles and/or poses.

        X_BT (4, 4) or (N, 4, 4); eta scalar or (N,); q_near None, (7,) or (N, 7). Returns
        (q (N, 7), ok (N,) bool, status (N,) int) with reasons in ``REASONS[status]``; failed rows
        hold q_near (or ``no_solution`` without q_near), as in ``inverse``.
        """
        X = np.asarray(X_BT, dtype=float)
        eta = np.atleast_1d(np.asarray(eta, dtype=float))
        if X.shape == (4, 4):
            X = X[None]
        if X.ndim != 3 or X.shape[1:] != (4, 4):
            raise ValueError(f"X_BT must be (4, 4) or (N, 4, 4), got {X.shape}")
        if eta.ndim != 1 or not np.all(np.isfinite(eta)):
            raise ValueError("eta must be a finite scalar or (N,) array")
        n = max(X.shape[0], eta.shape[0])
        if X.shape[0] not in (1, n) or eta.shape[0] not in (1, n):
            raise ValueError(f"cannot broadcast {X.shape[0]} poses with {eta.shape[0]} arm angles")
        for i in range(X.shape[0]):
            _as_pose(X[i], f"X_BT[{i}]")
        qn = np.zeros((n, 7)) if q_near is None else np.asarray(q_near, dtype=float)
        if qn.shape == (7,):
            qn = np.broadcast_to(qn, (n, 7))
        if qn.shape != (n, 7) or not np.all(np.isfinite(qn)):
            raise ValueError(f"q_near must be finite (7,) or ({n}, 7), got {qn.shape}")
        Xs = np.ascontiguousarray(np.broadcast_to(X, (n, 4, 4)))
        etas = np.ascontiguousarray(np.broadcast_to(eta, (n,)))
        out = np.empty((n, 7))
        status = np.empty(n, dtype=np.int64)
        _ik_many(Xs, etas, np.ascontiguousarray(qn), self.q_min, self.q_max, self._geom, self._ref, out, status)
        if q_near is None:  # a failed row is no_solution, as in inverse
            out[status != OK] = self.no_solution
        return out, status == OK, status

    def within_limits(self, q, margin: float = 0.0) -> bool:
        """True if q is within the position limits shrunk by margin [rad]."""
        q = as_vector(q, 7, "q")
        return bool(np.all(q >= self.q_min + margin) and np.all(q <= self.q_max - margin))


class HoldArmAngle:
    """The simplest redundancy resolver: keep the arm angle of the previous configuration.

    `solve(X_BT, q_previous, continuous=True)` -> IkSolution: the closed-form IK (eqs 2-4) at
    eta = arm_angle(q_previous) (or the fixed `eta`), the branch nearest q_previous; a baseline with
    the `RedundancyResolver.solve` interface (`continuous` changes nothing: one arm angle, no search).
    """

    def __init__(self, kin: LwrKinematics, eta: float | None = None):
        self.kin = kin
        self.eta = eta

    def solve(self, X_BT, q_previous, continuous: bool = True) -> IkSolution:
        eta = self.kin.arm_angle(q_previous) if self.eta is None else self.eta
        return self.kin.inverse(X_BT, eta, q_near=q_previous)

@njit(cache=True)
def scaled_step(q_prev, dq_prev, q_target, lo, hi, step_max, accel_max, max_step, ramp):
    """One limited step of a joint command toward q_target, the limits applied to all joints
    together (per-joint clipping would bend the path off the trocar): returns (step, alpha) with
    the next command q_prev + step [rad] and alpha in [0, 1] the scale of d = q_target - q_prev.

    q_prev, dq_prev: the previous command and its step [rad]; lo, hi: the position limits [rad]
    (-inf, inf: none); step_max: the velocity limits per step, v_max T [rad]; accel_max: the
    largest change of the step from one step to the next, a_max T^2 [rad]; max_step: the largest
    |step_i| [rad] (inf: none). alpha is the largest scale with q_prev + alpha d within [lo, hi]
    (or moving toward it), |alpha d_i| <= step_max_i and <= max_step and, with ramp, within the
    braking step b_i = accel_max_i (sqrt(1 + 2 |d_i| / accel_max_i) - 1) (the fastest step that
    can still stop within |d_i|). Then the acceleration:
      ramp False  step = alpha d along the line, alpha also limited so that alpha d_i - dq_prev_i
                  <= accel_max_i along d (a step never grows faster; it may shrink faster, since
                  one direction cannot brake every joint exactly): the joint guard's step
                  (vf_drake.systems.guard), whose every command lies on the line to q_target;
      ramp True   step = dq_prev + r (alpha d - dq_prev), r in (0, 1] the largest with
                  |step_i - dq_prev_i| <= accel_max_i for every joint, then braked within the
                  position limits (`brake_within_limits`): the KRC-like interpolation
                  (vf_drake.systems.position_control) and the FRI I/O process's command
                  (vf_drake.hardware.io_process), continuous in velocity, acceleration limited
                  both ways, and never beyond [lo, hi] even when q_target stops at once next to a
                  limit (its momentum would carry the ramp past it).
    Non-finite input: a zero step (hold). numba: a handful of n-vector operations."""
    n = q_prev.size
    step = np.zeros(n)
    if not math.isfinite(np.sum(q_prev) + np.sum(dq_prev) + np.sum(q_target)):
        return step, 0.0
    alpha = 1.0
    dmax = 0.0
    for i in range(n):
        d = q_target[i] - q_prev[i]
        ad = abs(d)
        if ad > dmax:
            dmax = ad
        if ad < 1e-300:
            continue
        if d > 0.0 and q_prev[i] + d > hi[i]:
            alpha = min(alpha, max((hi[i] - q_prev[i]) / d, 0.0))
        elif d < 0.0 and q_prev[i] + d < lo[i]:
            alpha = min(alpha, max((lo[i] - q_prev[i]) / d, 0.0))
        limit = step_max[i]
        a = accel_max[i]
        if ramp and math.isfinite(a):
            limit = min(limit, a * (math.sqrt(1.0 + 2.0 * ad / a) - 1.0))
        alpha = min(alpha, limit / ad)
    if dmax > max_step:
        alpha = min(alpha, max_step / dmax)
    if not ramp:
        for i in range(n):  # |alpha d_i - dq_prev_i| <= accel_max_i, as far as one direction allows
            d = q_target[i] - q_prev[i]
            if abs(d) < 1e-300:
                continue
            upper = (dq_prev[i] + accel_max[i]) / d if d > 0.0 else (dq_prev[i] - accel_max[i]) / d
            alpha = min(alpha, max(upper, 0.0))
        for i in range(n):
            step[i] = alpha * (q_target[i] - q_prev[i])
        return step, alpha
    r = 1.0
    for i in range(n):
        dv = abs(alpha * (q_target[i] - q_prev[i]) - dq_prev[i])
        if dv > accel_max[i]:
            r = min(r, accel_max[i] / dv)
    for i in range(n):
        step[i] = dq_prev[i] + r * (alpha * (q_target[i] - q_prev[i]) - dq_prev[i])
    brake_within_limits(q_prev, step, lo, hi, accel_max)
    return step, alpha


BRAKE_TOL = 1e-9  # [rad] a step over its braking step by no more is capped alone (rounding)


@njit(cache=True)
def brake_within_limits(q_prev, step, lo, hi, accel_max) -> bool:
    """Brake, in place, the step [rad] from q_prev for the position limits [lo, hi]: a joint i
    moving toward a limit at distance d_i >= 0 may step at most b_i = max(accel_max_i (sqrt(1 +
    2 d_i / accel_max_i) - 1), min(d_i, accel_max_i)) (d_i for accel_max_i = inf): the fastest
    step after which it can still stop within the limit in steps shrinking by accel_max_i = a_max
    T^2 (b(d - b(d)) >= b(d) - accel_max: braking along b stays within the acceleration limit; a
    step of at most accel_max_i may stop at once), so a joint may also land on its limit.
    The whole step is scaled by the one factor that brings every such joint within its b_i, so
    the step keeps its direction (a joint braked alone would bend the instrument off the trocar,
    by 0.7 mm at an IK hold next to joint 4's limit on the default task). A joint already on its
    limit (d_i = 0), or over its b_i by rounding only (at most `BRAKE_TOL`), is capped alone, so
    that a joint parked on its limit cannot slow the others. Joints farther than their braking
    distance from the limits leave the step as it is. Returns whether the step was braked. Used by
    `scaled_step` (ramp mode) and the station's interpolation (vf_drake.systems.position_control)."""
    capped = False
    c = 1.0
    for i in range(q_prev.size):
        s = step[i]
        if s > 0.0:
            d = max(hi[i] - q_prev[i], 0.0)
        elif s < 0.0:
            d = max(q_prev[i] - lo[i], 0.0)
        else:
            continue
        a = accel_max[i]
        b = max(a * (math.sqrt(1.0 + 2.0 * d / a) - 1.0), min(d, a)) if math.isfinite(a) else d
        if abs(s) > b:
            capped = True
            if d <= 0.0 or abs(s) - b <= BRAKE_TOL:
                step[i] = b if s > 0.0 else -b
            else:
                c = min(c, b / abs(s))
    if c < 1.0:
        for i in range(q_prev.size):
            step[i] *= c
    return capped


@njit(cache=True)
def step_window(dq_prev, step_max, accel_max, stop, out):
    """The acceleration window of the next step: out (2, n) the lower and upper bound of step_i
    [rad] within the velocity limits +- step_max_i = v_max T, about the previous step dq_prev_i,
    accel_max_i = a_max T^2:

      stop True   step_i in [max(-step_max_i, min(0, dq_prev_i - accel_max_i)),
                             min(step_max_i, max(0, dq_prev_i + accel_max_i))]
                  the steps that ``scaled_step`` (ramp False, the joint guard's) passes whole: a
                  step never grows by more than accel_max_i, it may shrink or stop at once (the
                  window always holds 0);
      stop False  step_i in [max(-step_max_i, dq_prev_i - accel_max_i),
                             min(step_max_i, dq_prev_i + accel_max_i)]
                  acceleration limited both ways: the samples the station's interpolation
                  (vf_drake.systems.position_control) reaches exactly, without a braking lag.

    A planner whose steps lie in the window (the redundancy resolver's acceleration window) is
    followed exactly by the guard (alpha = 1, within the position limits), so no joint-space chord
    cuts across its trocar-consistent plan."""
    for i in range(dq_prev.size):
        d = dq_prev[i]
        a = accel_max[i]
        lo, hi = d - a, d + a
        if stop:
            lo, hi = min(0.0, lo), max(0.0, hi)
        out[0, i] = min(max(-step_max[i], lo), step_max[i])
        out[1, i] = max(min(step_max[i], hi), -step_max[i])
    return out
