"""Trocar constraint (eq 1) and the master-to-slave mapping (scale, registration, clutch).

The instrument must pass through the incision point C (the trocar, a remote centre of motion), so
the surgeon sets only the tip position p_BT and the roll psi about the instrument axis; the axis
z7 = (p_BT - p_BC) / |p_BT - p_BC| follows. Eq (1) writes the orientation as

    R_BT = R_a(alpha) R_z(psi),  alpha = atan2(|z0 x z7|, z0 . z7),  a = (z0 x z7) / |z0 x z7|,

the minimal rotation taking z0 to z7, then the roll. That rotation is undefined when z7 = -z0: a
laparoscopic instrument pointing straight down into the patient, the most common pose. Here the
reference axis n is a parameter (default the trocar's nominal insertion direction, straight down):

    R_BT = R_a(alpha) R_0 R_z(psi),  alpha = angle(n, z7),  a = (n x z7) / |n x z7|,

where R_0 is a fixed frame whose z axis is n (R_0 = I and n = z0 is exactly the paper's eq 1).
The orientation is then smooth over the whole cone of motion around n, and only degenerates for
z7 = -n, an instrument pointing out of the patient, which the insertion checks refuse.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numba import njit

from vf_drake.validation import as_rotation, as_vector

# The master's buttons (a bit mask; the master interface, master CSVs and HAPTIC/1 carry it).
BUTTON_DEADMAN = 1  # bit 0: deadman pressed, teleoperation engaged
BUTTON_CLUTCH = 2  # bit 1: clutch pressed, the master moves without moving the slave
MAX_BUTTONS = 255  # buttons are a small bit mask: a larger value is a bad device packet


def rotation_between(u, v) -> np.ndarray:
    """Minimal rotation R_a(alpha) taking unit vector u to unit vector v (Rodrigues), as in eq (1).

    Raises ValueError when v = -u, where the axis a is undefined.
    """
    u, v = np.asarray(u, dtype=float), np.asarray(v, dtype=float)
    if float(u @ v) <= -1.0 + 1e-12:
        raise ValueError("rotation between opposite vectors is undefined (eq 1 degenerates)")
    R = np.empty((3, 3))
    _rotation_between(u, v, R)
    return R


@njit(cache=True)
def _rotation_between(u, v, R):
    """rotation_between into R, for u . v > -1 (numba: eq 1 at the reference rate)."""
    ux, uy, uz = u[0], u[1], u[2]
    vx, vy, vz = v[0], v[1], v[2]
    kx, ky, kz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx  # u x v
    h = 1.0 / (1.0 + ux * vx + uy * vy + uz * vz)  # I + [k]x + [k]x^2 / (1 + c)
    R[0, 0], R[0, 1], R[0, 2] = 1.0 - h * (ky * ky + kz * kz), -kz + h * kx * ky, ky + h * kx * kz
    R[1, 0], R[1, 1], R[1, 2] = kz + h * kx * ky, 1.0 - h * (kx * kx + kz * kz), -kx + h * ky * kz
    R[2, 0], R[2, 1], R[2, 2] = -ky + h * kx * kz, kx + h * ky * kz, 1.0 - h * (kx * kx + ky * ky)


# Outcomes of _eq1 (the insertion checks of TrocarConstraint.tip_pose).
_EQ1_OK, _EQ1_OUTSIDE, _EQ1_SHALLOW, _EQ1_CONE = 0, 1, 2, 3


@njit(cache=True)
def _eq1(p_BT, psi, p_BC, n, R0, min_depth, cos_max, X):
    """Eq (1) with the insertion checks: (outcome, depth); X (4, 4) is written when outcome 0."""
    d = p_BT - p_BC
    dist = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    depth = d[0] * n[0] + d[1] * n[1] + d[2] * n[2]
    if depth <= 0.0:
        return _EQ1_OUTSIDE, depth
    if depth < min_depth:
        return _EQ1_SHALLOW, depth
    if depth / dist < cos_max:  # z7 . n
        return _EQ1_CONE, depth
    Ra = np.empty((3, 3))
    _rotation_between(n, d / dist, Ra)
    c, s = math.cos(psi), math.sin(psi)
    M = Ra @ R0
    X[:, :] = 0.0
    for r in range(3):
        X[r, 0] = c * M[r, 0] + s * M[r, 1]
        X[r, 1] = -s * M[r, 0] + c * M[r, 1]
        X[r, 2] = M[r, 2]
        X[r, 3] = p_BT[r]
    X[3, 3] = 1.0
    return _EQ1_OK, depth


def rot_z(psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _frame_with_z(n: np.ndarray) -> np.ndarray:
    """A fixed frame R_0 whose z axis is n: I for n = z0, a half turn about x0 for n = -z0."""
    z0 = np.array([0.0, 0.0, 1.0])
    if np.dot(z0, n) < -1.0 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])
    return rotation_between(z0, n)


class TrocarPose(NamedTuple):
    """Desired instrument pose: ``X_BT`` (4, 4) (None when not ok), ``ok``, ``reason``, ``depth`` [m]."""

    X_BT: np.ndarray | None
    ok: bool
    reason: str
    depth: float


def rcm_error(p_BF, p_BT, p_BC) -> float:
    """Distance [m] from the trocar point C to the instrument axis line through flange F and tip T."""
    p_BF, p_BT, p_BC = (np.asarray(x, dtype=float) for x in (p_BF, p_BT, p_BC))
    axis = p_BT - p_BF
    n = np.linalg.norm(axis)
    if n < 1e-12:
        raise ValueError("flange and tip coincide: the instrument axis is undefined")
    return float(np.linalg.norm(np.cross(p_BC - p_BF, axis / n)))


@njit(cache=True)
def frame_rcm_error(tf, p_BC) -> float:
    """`rcm_error` of the tip and flange in `tf` (LwrKinematics.tip_frame's output: p_BT at 0:3,
    p_BF at 3:6) [m], compiled: |(p_BC - p_BF) x u|, u the unit axis; inf where the axis is
    undefined (flange and tip coincide, non-finite)."""
    ax, ay, az = tf[0] - tf[3], tf[1] - tf[4], tf[2] - tf[5]
    n = math.sqrt(ax * ax + ay * ay + az * az)
    if not n >= 1e-12:
        return math.inf
    ax, ay, az = ax / n, ay / n, az / n
    cx, cy, cz = p_BC[0] - tf[3], p_BC[1] - tf[4], p_BC[2] - tf[5]
    x, y, z = cy * az - cz * ay, cz * ax - cx * az, cx * ay - cy * ax
    e = math.sqrt(x * x + y * y + z * z)
    return e if math.isfinite(e) else math.inf


def nearest_axis_point(p_BF, z_B, p_BC) -> np.ndarray:
    """The point N [m] of the instrument axis (through flange F along the unit z_B) nearest the
    trocar point C: N = F + ((C - F) . z) z; |C - N| is the RCM error (`rcm_error`)."""
    p_BF = np.asarray(p_BF, dtype=float)
    z = np.asarray(z_B, dtype=float)
    return p_BF + float((np.asarray(p_BC, dtype=float) - p_BF) @ z) * z


def cannula_force(p_WF, z_W, v_WF, w_W, p_WC, stiffness: float, damping: float):
    """The compliant cannula's spring-damper on the instrument: (p_FP (3,) [m] the point P of the
    instrument axis nearest the cannula point C, from the flange F along the axis, in W; f_W (3,)
    [N] the force on the instrument at P, in W).

    The axis passes through F along the unit z_W; P = F + ((p_WC - p_WF) . z) z, the lateral
    offset e = p_WP - p_WC (perpendicular to the axis, |e| the RCM error) and its rate, the
    velocity of P (v_WF + w_W x (p_WP - p_WF), F's translational and the body's angular velocity)
    less its part along the axis: f = -stiffness e - damping e' (the cannula pushes the instrument
    back onto its axis through C; sliding along the axis and turning about it are free)."""
    z = np.asarray(z_W, dtype=float)
    p_FP = nearest_axis_point(p_WF, z, p_WC) - p_WF
    e = p_FP - (np.asarray(p_WC, dtype=float) - p_WF)
    v = np.asarray(v_WF, dtype=float) + np.cross(w_W, p_FP)
    v_lat = v - float(v @ z) * z
    return p_FP, -float(stiffness) * e - float(damping) * v_lat


@dataclass(frozen=True, eq=False)
class TrocarConstraint:
    """The trocar constraint of eq (1) with reference axis ``reference_axis`` (default down, -z0).

    p_BC: trocar (incision) point in B [m].
    reference_axis: nominal insertion direction n; at psi = 0 the tip x axis is R_0 x0 carried along.
    min_depth: minimum insertion depth of the tip beyond the trocar along n [m].
    max_angle: maximum angle between the instrument axis and n [rad].
    """

    p_BC: np.ndarray
    reference_axis: tuple = (0.0, 0.0, -1.0)
    min_depth: float = 0.02
    max_angle: float = math.radians(75.0)

    def __post_init__(self):
        p = as_vector(self.p_BC, 3, "p_BC")
        n = as_vector(self.reference_axis, 3, "reference_axis")
        norm = np.linalg.norm(n)
        if norm < 1e-9:
            raise ValueError("reference_axis must be non-zero")
        if not (math.isfinite(self.min_depth) and self.min_depth >= 0.0):
            raise ValueError(f"min_depth must be finite and >= 0, got {self.min_depth}")
        if not (0.0 < self.max_angle < math.pi):
            raise ValueError(f"max_angle must be in (0, pi), got {self.max_angle}")
        object.__setattr__(self, "p_BC", p)
        object.__setattr__(self, "_n", n / norm)
        object.__setattr__(self, "_R0", _frame_with_z(n / norm))
        object.__setattr__(self, "_cos_max", math.cos(self.max_angle))

    @property
    def axis(self) -> np.ndarray:
        """Unit insertion direction n in B."""
        return self._n

    def tip_pose(self, p_BT, psi: float = 0.0) -> TrocarPose:
        """Eq (1): the instrument pose with its tip at p_BT [m], its axis through the trocar, roll psi [rad]."""
        p_BT = as_vector(p_BT, 3, "p_BT")
        if not math.isfinite(psi):
            raise ValueError(f"psi must be finite, got {psi}")
        X = np.empty((4, 4))
        outcome, depth = _eq1(p_BT, float(psi), self.p_BC, self._n, self._R0, self.min_depth,
                              self._cos_max, X)
        if outcome == _EQ1_OK:
            return TrocarPose(X, True, "", depth)
        if outcome == _EQ1_OUTSIDE:
            reason = "tip on the wrong side of the trocar (outside the patient)"
        elif outcome == _EQ1_SHALLOW:
            reason = f"tip too close to the trocar: depth {depth * 1e3:.1f} mm < {self.min_depth * 1e3:.1f} mm"
        else:
            reason = "instrument axis outside the trocar's cone of motion"
        return TrocarPose(None, False, reason, depth)

    def roll(self, R_BT) -> float:
        """The roll psi [rad] of an instrument orientation R_BT under this constraint (inverse of eq 1)."""
        R_BT = as_rotation(R_BT, "R_BT")
        z7 = R_BT[:, 2]
        R_a = rotation_between(self._n, z7) @ self._R0
        Rz = R_a.T @ R_BT
        return math.atan2(Rz[1, 0], Rz[0, 0])


@dataclass(frozen=True, eq=False)
class MasterMapping:
    """Master-to-slave position mapping: p_BT = p_offset + scale R_BM p_M (eq 1's lambda_p P_E).

    scale: motion scale lambda_p (slave metres per master metre).
    R_BM: orientation of the master frame M in B.
    p_offset: registration offset [m in B]; re-registered at engage and at clutch release.
    """

    scale: float = 1.0
    R_BM: np.ndarray = field(default_factory=lambda: np.eye(3))
    p_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        if not (math.isfinite(self.scale) and self.scale > 0.0):
            raise ValueError(f"scale must be finite and > 0, got {self.scale}")
        object.__setattr__(self, "R_BM", as_rotation(self.R_BM, "R_BM"))
        object.__setattr__(self, "p_offset", as_vector(self.p_offset, 3, "p_offset"))

    def to_slave(self, p_M) -> np.ndarray:
        """Tip position reference p_BT [m] of master position p_M [m, frame M]."""
        return self.p_offset + self.scale * (self.R_BM @ as_vector(p_M, 3, "p_M"))

    def force_to_master(self, f_B, force_scale: float = 1.0) -> np.ndarray:
        """Force [N] expressed in M of a force f_B in B, times force_scale."""
        return self.force_to_master_matrix(force_scale) @ as_vector(f_B, 3, "f_B")

    def force_to_master_matrix(self, force_scale: float = 1.0) -> np.ndarray:
        """The (3, 3) matrix of `force_to_master`: force_scale R_BM^T."""
        return force_scale * self.R_BM.T

    def reregister(self, p_BT_hold, p_M_now) -> np.ndarray:
        """Offset that maps the master's current position to the held slave reference (no jump)."""
        return as_vector(p_BT_hold, 3, "p_BT_hold") - self.scale * (self.R_BM @ as_vector(p_M_now, 3, "p_M_now"))

    def with_offset(self, p_offset) -> "MasterMapping":
        return MasterMapping(self.scale, self.R_BM, p_offset)


def limit_step(p_previous, p_target, max_step: float) -> np.ndarray:
    """p_target moved toward from p_previous by at most max_step [m]: a jump of the master never
    becomes a jump of the slave."""
    return _limit_step(as_vector(p_previous, 3, "p_previous"), as_vector(p_target, 3, "p_target"),
                       float(max_step))


@njit(cache=True)
def _limit_step(p_previous, p_target, max_step):
    """limit_step without the input checks (numba: the haptic-rate blocks call it every tick)."""
    d = p_target - p_previous
    n = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    if n <= max_step:
        return p_previous + d
    return p_previous + d * (max_step / n)
