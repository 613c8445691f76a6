"""The costs w(eta) of Section II-C: eqs (5) joint velocity, (6) joint limits, (7) minimal space,
(8) obstacles, evaluated by the compiled kernels (``cost.evaluate``) or on given arrays
(``cost.from_arrays``, plain numpy)."""

from __future__ import annotations

import math

import numpy as np

from vf_drake.kinematics import OK, REASONS, LwrKinematics, _as_pose
from vf_drake.redundancy.kernels import (
    K_MIN_SPACE,
    K_OBSTACLES,
    K_QUADRATIC,
    K_QUADRATIC_WRAPPED,
    REFERENCE_DT,
    Branch,
    _costs_many,
    _geometry,
)
from vf_drake.validation import as_vector

class _Cost:
    """A cost w(eta) of Section II-C. ``evaluate(etas, X_BT, q_previous)`` evaluates it on many arm
    angles at once (in the branch of q_previous); ``from_arrays(Q, E, q_previous)`` on given joint
    vectors Q (n, 7) and elbow positions E (n, 3)."""

    name = ""
    kind = -1

    def __init__(self, kin: LwrKinematics):
        self.kin = kin

    def params(self, q_previous) -> np.ndarray:  # the flat parameter vector of the kernels
        raise NotImplementedError

    def from_arrays(self, Q, E, q_previous) -> np.ndarray:
        raise NotImplementedError

    def evaluate(self, etas, X_BT, q_previous) -> np.ndarray:
        """Cost (n,) at the arm angles etas (n,) for tip pose X_BT, in the branch of q_previous."""
        etas = np.ascontiguousarray(np.atleast_1d(np.asarray(etas, dtype=float)))
        q_previous = as_vector(q_previous, 7, "q_previous")
        b = _branch_geometry(self.kin, X_BT, q_previous)
        out = np.empty(etas.shape[0])
        _costs_many(self.kind, b, self.params(q_previous), etas, out)
        return out

    def __repr__(self):
        return f"{type(self).__name__}()"


class JointVelocityCost(_Cost):
    """Eq (5): sum_i (qdot_i / qd_max_i)^2 with qdot = (q(eta) - q_previous) / dt [dimensionless]."""

    name = "joint_velocity"
    kind = K_QUADRATIC_WRAPPED

    def __init__(self, kin, dt: float = REFERENCE_DT, qd_max=None):
        super().__init__(kin)
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be finite and > 0, got {dt}")
        self.dt = float(dt)
        self.qd_max = kin.qd_max.copy() if qd_max is None else as_vector(qd_max, 7, "qd_max")
        if np.any(self.qd_max <= 0):
            raise ValueError("qd_max must be > 0")
        self._w = 1.0 / (self.dt * self.qd_max) ** 2

    def params(self, q_previous):
        return np.concatenate([self._w, q_previous])

    def from_arrays(self, Q, E, q_previous):
        d = (np.asarray(Q) - q_previous + np.pi) % (2 * np.pi) - np.pi
        return (d**2 * self._w).sum(axis=-1)


class JointLimitsCost(_Cost):
    """Eq (6): sum_i ((q_i - q_hat_i) / (q_max_i - q_min_i))^2, q_hat the centres of the ranges."""

    name = "joint_limits"
    kind = K_QUADRATIC

    def __init__(self, kin, q_center=None):
        super().__init__(kin)
        self.q_center = 0.5 * (kin.q_min + kin.q_max) if q_center is None else as_vector(q_center, 7, "q_center")
        self._w = 1.0 / (kin.q_max - kin.q_min) ** 2
        self._p = np.concatenate([self._w, self.q_center])

    def params(self, q_previous):
        return self._p

    def from_arrays(self, Q, E, q_previous):
        return (((np.asarray(Q) - self.q_center) ** 2) * self._w).sum(axis=-1)


class MinSpaceCost(_Cost):
    """Eq (7): |E(eta) - E_hat|^2 [m^2]; default E_hat = (0, 0, d1 + d3), the shoulder-singular elbow
    of eq (10) on the z0 axis (minimal floor footprint; the optimum is then on the boundary of the
    excluded interval, see the module docstring)."""

    name = "min_space"
    kind = K_MIN_SPACE

    def __init__(self, kin, elbow_target=None):
        super().__init__(kin)
        default = (0.0, 0.0, kin.d1 + kin.d3)
        self.elbow_target = as_vector(default if elbow_target is None else elbow_target, 3, "elbow_target")

    def params(self, q_previous):
        return self.elbow_target

    def from_arrays(self, Q, E, q_previous):
        return ((np.asarray(E) - self.elbow_target) ** 2).sum(axis=-1)


class ObstaclesCost(_Cost):
    """Eq (8): sum_j 1 / |E(eta) - P_j|^2 [1/m^2] over the obstacle points ``obstacles`` (m, 3) in B."""

    name = "obstacles"
    kind = K_OBSTACLES

    def __init__(self, kin, obstacles=None):
        super().__init__(kin)
        if obstacles is None:
            raise ValueError("the obstacles cost needs obstacles=(m, 3) points in B")
        P = np.asarray(obstacles, dtype=float)
        if P.ndim == 1 and P.shape == (3,):
            P = P[None]
        if P.ndim != 2 or P.shape[1] != 3 or P.shape[0] < 1 or not np.all(np.isfinite(P)):
            raise ValueError(f"obstacles must be a finite (m, 3) array with m >= 1, got shape {P.shape}")
        self.obstacles = P
        self._p = np.ascontiguousarray(P.ravel())

    def params(self, q_previous):
        return self._p

    def from_arrays(self, Q, E, q_previous):
        E = np.asarray(E)
        d2 = ((E[..., None, :] - self.obstacles) ** 2).sum(axis=-1)
        return (1.0 / d2).sum(axis=-1)


COSTS = {
    "joint_velocity": JointVelocityCost,
    "joint_limits": JointLimitsCost,
    "min_space": MinSpaceCost,
    "obstacles": ObstaclesCost,
}


def cost_function(name: str, kin: LwrKinematics, **params) -> _Cost:
    """The cost object of eq (5) "joint_velocity", (6) "joint_limits", (7) "min_space", (8) "obstacles"."""
    if name not in COSTS:
        raise ValueError(f"unknown cost {name!r}; choose one of {', '.join(COSTS)}")
    return COSTS[name](kin, **params)


def _branch_geometry(kin, X_BT, q_previous) -> Branch:
    """The Branch of q_previous for tip pose X_BT; ValueError (the reason) if the pose has none."""
    status, b = _geometry(_as_pose(X_BT), np.ascontiguousarray(q_previous, dtype=float), kin._geom, kin._ref)
    if status != OK:
        raise ValueError(REASONS[status])
    return b
