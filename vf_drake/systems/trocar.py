"""Trocar block (Sect. II-B): master position -> desired instrument pose X_BT (eq 1).

    inputs   position (3) [m, M], psi (1) [rad], state (1) the supervisor's state
             (vf_drake.systems.supervisor), p_BT_held (3) [m, B] the tip of the held command
    outputs  X_BT_desired (RigidTransform, eq 1), p_BT_desired (3) [m, B], status (1) the number of
             references eq (1) refused so far, p_BT_master (3) [m, B] the master mapped into B,
             p_offset + lambda_p R_BM p_M (where the master points the tip before the step limit
             and the checks of eq 1)

At the reference rate it maps the master into the slave frame, p_BT = p_offset + lambda_p R_BM p_M
(`vf_drake.trocar.MasterMapping`), and builds the pose of eq (1) through the trocar
(`TrocarConstraint.tip_pose`). Whether it follows is the supervisor's decision:
  ENABLED   follow; at the first ENABLED tick re-register p_offset onto the held reference, so
            the slave never jumps. A reference that eq (1) refuses (tip outside the patient, too
            shallow, outside the cone of motion) is not passed on: the last valid pose is held and
            the refusal counted (the supervisor goes to HOLD). The reference moves at most
            `max_step` per period toward the mapped master (`vf_drake.trocar.limit_step`), so a
            jump of the master (a replayed file, a glitch) never becomes a jump of the slave.
  HOLD      the reference goes to the tip of the held command (`p_BT_held`), and the next ENABLED
            tick re-registers the master there, like a clutch: pushing the master beyond the
            arm's reach leaves the slave at the boundary, and the slave follows again, relative to
            there, as soon as the master moves back.
  any other hold the reference (re-registered at the next ENABLED tick).

Discrete state (one vector): p_offset (3), p_BT reference (3), psi (1), refusals (1),
following-at-last-tick flag (1), R_BT of the reference row-major (9); and the groups the output
ports read: the reference, the refusals, the mapped master.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem

from vf_drake.systems.supervisor import ENABLED, HOLD
from vf_drake.trocar import _limit_step

_OFF, _REF, _PSI, _REFUSED, _ACTIVE, _R = slice(0, 3), slice(3, 6), 6, 7, 8, slice(9, 18)
_ENABLED, _HOLD = float(ENABLED), float(HOLD)
_SIZE = 18


class TrocarSystem(LeafSystem):
    """Eq (1) with the master mapping, sampled every `period` [s].

    trocar: vf_drake.trocar.TrocarConstraint; mapping: vf_drake.trocar.MasterMapping (its p_offset
    is the registration at start); p_BT_initial: the reference held until the first engage [m, B];
    psi_initial [rad]; max_step: largest motion of the reference per period [m] (None: no limit).
    """

    def __init__(self, trocar, mapping, p_BT_initial, psi_initial: float = 0.0, period: float = 1e-3,
                 max_step: float | None = None):
        super().__init__()
        if not period > 0:
            raise ValueError(f"period must be > 0, got {period}")
        if max_step is not None and not (np.isfinite(max_step) and max_step > 0):
            raise ValueError(f"max_step must be finite and > 0, got {max_step}")
        self._max_step = None if max_step is None else float(max_step)
        p0 = np.asarray(p_BT_initial, dtype=float)
        if p0.shape != (3,) or not np.isfinite(p0).all():
            raise ValueError(f"p_BT_initial must be 3 finite numbers, got {p_BT_initial!r}")
        tp = trocar.tip_pose(p0, float(psi_initial))
        if not tp.ok:
            raise ValueError(f"initial tip reference {p0} is not valid under eq (1): {tp.reason}")
        self._trocar = trocar
        self._mapping = mapping
        self._R_BM = np.asarray(mapping.R_BM, dtype=float)
        self._scale = float(mapping.scale)
        x0 = np.zeros(_SIZE)
        x0[_OFF] = mapping.p_offset
        x0[_REF] = p0
        x0[_PSI] = psi_initial
        x0[_R] = tp.X_BT[:3, :3].ravel()
        self._x0 = x0
        self.position_input = self.DeclareVectorInputPort("position", 3)
        self.psi_input = self.DeclareVectorInputPort("psi", 1)
        self.state_input = self.DeclareVectorInputPort("state", 1)
        self.p_BT_held_input = self.DeclareVectorInputPort("p_BT_held", 3)
        self._state = self.DeclareDiscreteState(x0)
        # Copies of the reference and the refusals, so that those two outputs are state
        # output ports (read without a Python call at the haptic rate).
        self._p_out = self.DeclareDiscreteState(x0[_REF])
        self._status_out = self.DeclareDiscreteState(x0[_REFUSED : _REFUSED + 1])
        self._master_out = self.DeclareDiscreteState(x0[_REF])
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.X_BT_desired_output = self.DeclareAbstractOutputPort(
            "X_BT_desired",
            lambda: AbstractValue.Make(RigidTransform()),
            self._calc_X,
            prerequisites_of_calc={self.discrete_state_ticket(self._state)},
        )
        self.p_BT_desired_output = self.DeclareStateOutputPort("p_BT_desired", self._p_out)
        self.status_output = self.DeclareStateOutputPort("status", self._status_out)
        self.p_BT_master_output = self.DeclareStateOutputPort("p_BT_master", self._master_out)

    @property
    def mapping(self):
        return self._mapping

    def _update(self, context, discrete_state) -> None:
        x = context.get_discrete_state(self._state).get_value()
        new = x.copy()
        p_M = self.position_input.Eval(context)
        psi = float(self.psi_input.Eval(context)[0])
        state = self.state_input.Eval(context)[0]
        finite = math.isfinite(float(p_M @ p_M) + psi)
        if state == _ENABLED and finite:
            if x[_ACTIVE] < 0.5:  # (re-)enabled: re-register onto the held reference, no jump
                new[_OFF] = self._mapping.reregister(x[_REF], p_M)
            p_BT = new[_OFF] + self._scale * (self._R_BM @ p_M)
            if self._max_step is not None:
                p_BT = _limit_step(x[_REF], p_BT, self._max_step)
            tp = self._trocar.tip_pose(p_BT, psi)
            if tp.ok:
                new[_REF] = p_BT
                new[_PSI] = psi
                new[_R] = tp.X_BT[:3, :3].ravel()
            else:
                new[_REFUSED] = x[_REFUSED] + 1.0
            new[_ACTIVE] = 1.0
        else:
            if state == _HOLD and self.p_BT_held_input.HasValue(context):
                held = self.p_BT_held_input.Eval(context)
                tp = self._trocar.tip_pose(held, x[_PSI]) if np.isfinite(held).all() else None
                if tp is not None and tp.ok:
                    new[_REF] = held
                    new[_R] = tp.X_BT[:3, :3].ravel()
            new[_ACTIVE] = 0.0
        discrete_state.set_value(self._state, new)
        discrete_state.set_value(self._p_out, new[_REF])
        discrete_state.set_value(self._status_out, new[_REFUSED : _REFUSED + 1])
        if finite:
            discrete_state.set_value(self._master_out, new[_OFF] + self._scale * (self._R_BM @ p_M))

    def _calc_X(self, context, output) -> None:
        x = context.get_discrete_state(self._state).get_value()
        output.set_value(
            RigidTransform(RotationMatrix(x[_R].reshape(3, 3)), x[_REF])
        )
