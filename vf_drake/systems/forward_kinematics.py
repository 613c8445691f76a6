"""Slave forward kinematics block (Sect. II, Fig. 1): measured joints -> measured tip pose.

    input    q_measured (7) [rad]
    outputs  tip_pose_measured (RigidTransform, X_BT) [m, B], p_BT_measured (3) [m, B],
             p_BF_measured (3) [m, B] (the flange: with the tip it gives the instrument axis)

Direct feedthrough, no state: `vf_drake.kinematics.LwrKinematics.forward`.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem


_ZERO7 = np.zeros(7)  # the configuration used for a non-finite input


class ForwardKinematicsSystem(LeafSystem):
    """X_BT = forward(q) of `kin` (an LwrKinematics)."""

    def __init__(self, kin):
        super().__init__()
        self._kin = kin
        self.q_measured_input = self.DeclareVectorInputPort("q_measured", 7)
        ticket = {self.input_port_ticket(self.q_measured_input.get_index())}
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

    def _q(self, context) -> np.ndarray:
        q = self.q_measured_input.Eval(context)
        return q if math.isfinite(float(q @ q)) else _ZERO7

    def _calc_pose(self, context, output) -> None:
        output.set_value(RigidTransform(self._kin.forward(self._q(context))))

    def _calc_tip(self, context, output: BasicVector) -> None:
        output.SetFromVector(self._kin.fk_points(self._q(context))[1][7])

    def _calc_flange(self, context, output: BasicVector) -> None:
        output.SetFromVector(self._kin.fk_points(self._q(context))[1][6])
