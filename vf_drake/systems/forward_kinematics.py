"""Slave forward kinematics block (Sect. II, Fig. 1): measured joints -> measured tip pose.

    ForwardKinematicsSystem
    input    q_measured (7) [rad]
    outputs  tip_pose_measured (RigidTransform, X_BT) [m, B], p_BT_measured (3) [m, B],
             p_BF_measured (3) [m, B] (the flange: with the tip it gives the instrument axis)

    TipPosition
    input    tip_pose (RigidTransform, X_BT) [m, B]
    output   p_BT (3) [m, B], its translation

Direct feedthrough, no state. The one computation of the tip pose in the project: each output
is one numba call of `LwrKinematics.tip_frame` (tip, flange and tip rotation, what
`LwrKinematics.forward` returns as X_BT) on its input, into a scratch buffer (overwritten before
it is read, never state): cheaper than a cache entry that the outputs read, a Python call more per
input, since a diagram reads one of the outputs (the stations lwr.tip_pose_measured, the held
kinematics p_BT_measured). The stations export it as `lwr.tip_pose_measured`; the teleoperation
diagram reads that port through a TipPosition.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import BasicVector, LeafSystem


class ForwardKinematicsSystem(LeafSystem):
    """X_BT = forward(q) of `kin` (an LwrKinematics)."""

    def __init__(self, kin):
        super().__init__()
        self._kin = kin
        self._frame = np.empty(15)  # [p_BT (3), p_BF (3), R_BT row-major (9)]: scratch
        self.q_measured_input = self.DeclareVectorInputPort("q_measured", 7)
        ticket = {self.q_measured_input.ticket()}
        self.tip_pose_measured_output = self.DeclareAbstractOutputPort(
            "tip_pose_measured", lambda: AbstractValue.Make(RigidTransform()), self._calc_pose,
            prerequisites_of_calc=ticket,
        )
        self.p_BT_measured_output = self.DeclareVectorOutputPort(
            "p_BT_measured", 3, self._calc_tip, prerequisites_of_calc=ticket
        )
        self.p_BF_measured_output = self.DeclareVectorOutputPort(
            "p_BF_measured", 3, self._calc_flange, prerequisites_of_calc=ticket
        )

    def _frames(self, context) -> np.ndarray:
        return self._kin.tip_frame(self.q_measured_input.Eval(context), self._frame)

    def _calc_pose(self, context, output) -> None:
        f = self._frames(context)
        # the rotation of tip_frame is orthonormal by construction: no check
        output.get_mutable_value().set(RotationMatrix.MakeUnchecked(f[6:].reshape(3, 3)), f[:3])

    def _calc_tip(self, context, output: BasicVector) -> None:
        output.SetFromVector(self._frames(context)[:3])

    def _calc_flange(self, context, output: BasicVector) -> None:
        output.SetFromVector(self._frames(context)[3:6])


class TipPosition(LeafSystem):
    """p_BT, the translation of a tip pose X_BT (the station's lwr.tip_pose_measured)."""

    def __init__(self):
        super().__init__()
        self.tip_pose_input = self.DeclareAbstractInputPort(
            "tip_pose", AbstractValue.Make(RigidTransform()))
        self.p_BT_output = self.DeclareVectorOutputPort(
            "p_BT", 3, self._calc, prerequisites_of_calc={self.tip_pose_input.ticket()})

    def _calc(self, context, output: BasicVector) -> None:
        output.SetFromVector(self.tip_pose_input.Eval(context).translation())
