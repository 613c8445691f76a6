"""Safety blocks: nothing unsafe reaches the robot or the master.

ForceGuard      inputs force (3) [N, M], state (1) (teleop state of the trocar block);
                output force (3) [N, M]: zero unless the surgeon holds the engaged device (ENGAGED,
                REJECTED, IK_HOLD; zero when disengaged or clutched), zero if not finite, its norm
                clamped to max_force.
JointCommandGuard  input q_desired (7) [rad]; output q_command (7) [rad]: clamped into the joint
                limits (less a margin); a non-finite input gives the fallback configuration.
Both are stateless (direct feedthrough).
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from vf_drake.systems.trocar import OPERATING

_OPERATING = frozenset(float(s) for s in OPERATING)
_ZERO3 = np.zeros(3)


class ForceGuard(LeafSystem):
    """Force to the master: only while operating (engaged), finite and at most `max_force` [N]."""

    def __init__(self, max_force: float):
        super().__init__()
        if not (np.isfinite(max_force) and max_force > 0):
            raise ValueError(f"max_force must be finite and > 0, got {max_force}")
        self._max = float(max_force)
        self.force_input = self.DeclareVectorInputPort("force", 3)
        self.state_input = self.DeclareVectorInputPort("state", 1)
        inputs = {self.input_port_ticket(p.get_index()) for p in (self.force_input, self.state_input)}
        self.force_output = self.DeclareVectorOutputPort("force", 3, self._calc, prerequisites_of_calc=inputs)

    def _calc(self, context, output: BasicVector) -> None:
        f = self.force_input.Eval(context)
        state = self.state_input.Eval(context)[0]
        n2 = float(f @ f)
        if not (state in _OPERATING and math.isfinite(n2)):  # states are whole numbers
            output.SetFromVector(_ZERO3)
        elif n2 > self._max * self._max:
            output.SetFromVector(f * (self._max / math.sqrt(n2)))
        else:
            output.SetFromVector(f)


class JointCommandGuard(LeafSystem):
    """Joint command within [q_min + margin, q_max - margin]; `fallback` if not finite."""

    def __init__(self, q_min, q_max, fallback, margin: float = 0.0):
        super().__init__()
        self._lo = np.asarray(q_min, dtype=float) + margin
        self._hi = np.asarray(q_max, dtype=float) - margin
        self._fallback = np.clip(np.asarray(fallback, dtype=float), self._lo, self._hi)
        if self._lo.shape != (7,) or np.any(self._lo >= self._hi):
            raise ValueError("joint limits must be 7 values with q_min + margin < q_max - margin")
        self.q_desired_input = self.DeclareVectorInputPort("q_desired", 7)
        self.q_command_output = self.DeclareVectorOutputPort(
            "q_command", 7, self._calc,
            prerequisites_of_calc={self.input_port_ticket(self.q_desired_input.get_index())},
        )

    def _calc(self, context, output: BasicVector) -> None:
        q = self.q_desired_input.Eval(context)
        if not math.isfinite(float(q @ q)):
            output.SetFromVector(self._fallback)
            return
        output.SetFromVector(np.minimum(np.maximum(q, self._lo), self._hi))  # np.clip is slower
