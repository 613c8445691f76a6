"""Forbidden-region block (DESIGN.md, "The safety chain"): the tip reference kept out of the tissue.

    input    X_BT_desired (RigidTransform) [m, B], the pose of eq (1) from the trocar block
    outputs  X_BT_desired (RigidTransform) [m, B], the same pose with its tip retracted along the
             instrument axis where it breaks the region; p_BT_desired (3) [m, B] its tip;
             limited (1) 1 when the tip was moved

`vf_drake.fixtures.ForbiddenRegion.limit`: the tip never more than `safety.max_penetration` below
the reconstructed surface, nor farther than `safety.workspace_radius` from the trocar. The tip is
moved along its own axis toward the trocar, so the orientation of eq (1) holds unchanged and the
instrument still passes through the trocar. The hand's guidance stays eq (9) (virtual_fixture).

Direct feedthrough, no state (it runs when the IK reads it, at the reference rate).
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer


class ForbiddenRegionSystem(LeafSystem):
    """region: a vf_drake.fixtures.ForbiddenRegion."""

    def __init__(self, region):
        super().__init__()
        self._region = region
        self.X_BT_desired_input = self.DeclareAbstractInputPort(
            "X_BT_desired", AbstractValue.Make(RigidTransform()))
        ticket = {self.X_BT_desired_input.ticket()}
        # the limited tip and its flag, computed once per input (cached)
        self._limited = self.DeclareCacheEntry(
            description="limited", value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(np.zeros(4)), calc=self._calc_limited),
            prerequisites_of_calc=ticket)
        deps = {self._limited.ticket()}
        self.X_BT_desired_output = self.DeclareAbstractOutputPort(
            "X_BT_desired", lambda: AbstractValue.Make(RigidTransform()), self._calc_X,
            prerequisites_of_calc=deps)
        self.p_BT_desired_output = self.DeclareVectorOutputPort(
            "p_BT_desired", 3, self._calc_p, prerequisites_of_calc=deps)
        self.limited_output = self.DeclareVectorOutputPort(
            "limited", 1, self._calc_flag, prerequisites_of_calc=deps)

    @property
    def region(self):
        return self._region

    def _calc_limited(self, context, value) -> None:
        p = self.X_BT_desired_input.Eval(context).translation()
        out = np.empty(4)
        if math.isfinite(p[0]) and math.isfinite(p[1]) and math.isfinite(p[2]):
            q, moved = self._region.limit_unchecked(p)
            out[:3] = q
            out[3] = 1.0 if moved else 0.0
        else:  # the trocar block never passes a non-finite pose; keep it as it is
            out[:3] = p
            out[3] = 0.0
        value.set_value(out)

    def _calc_X(self, context, output) -> None:
        X = self.X_BT_desired_input.Eval(context)
        v = self._limited.Eval(context)
        output.set_value(RigidTransform(X.rotation(), v[:3]))

    def _calc_p(self, context, output: BasicVector) -> None:
        output.SetFromVector(self._limited.Eval(context)[:3])

    def _calc_flag(self, context, output: BasicVector) -> None:
        output.SetAtIndex(0, self._limited.Eval(context)[3])
