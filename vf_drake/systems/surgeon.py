"""The simulated surgeon as a master (`--master scripted`): vf_drake.surgeon in a LeafSystem.

Implements the master interface of vf_drake.systems.master:

  outputs  position (3)  the device handle held by the simulated hand [m, M]
           psi      (1)  the configured roll [rad] (the Falcon has 3 DoF)
           buttons  (1)  BUTTON_DEADMAN for the whole run (engaged, no clutch)
           intent   (3)  where the hand aims (path + perception errors + tremor + yield) [m, M]
  input    force    (3)  the force the device displays [N, M]; clipped to the device limit; an
                         unconnected input is zero force

Discrete state (one vector, `SurgeonModel.STATE_SIZE`, and a copy of its first three numbers that
the position output port reads): handle position, velocity, guidance-yield offset, updated every
`period` [s] by `SurgeonModel.step` (the hand's mass-spring-damper under the device force). All randomness was drawn at construction from the seed, so a Simulator run depends
only on the seed and the inputs, and contexts can be cloned and replayed.

    surgeon = SimulatedSurgeon(SurgeonModel(config, path, mapping, seed=3))
    # or from a scenario: vf_drake.masters.simulated_surgeon_for_path(scenario, mapping, seed=3)
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from vf_drake.surgeon import SurgeonModel
from vf_drake.trocar import BUTTON_DEADMAN


class SimulatedSurgeon(LeafSystem):
    """A SurgeonModel (one subject) holding the master, stepped every `period` [s]."""

    def __init__(self, model: SurgeonModel, period: float = 1e-3):
        super().__init__()
        if not (np.isfinite(period) and period > 0):
            raise ValueError(f"period must be > 0, got {period}")
        self._model = model
        self._period = float(period)
        self.force_input = self.DeclareVectorInputPort("force", 3)
        x0 = model.initial_state()
        self._state = self.DeclareDiscreteState(x0)
        # a copy of the handle position: the position output is that group (no Python call)
        self._position = self.DeclareDiscreteState(x0[0:3])
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._update)
        self.position_output = self.DeclareStateOutputPort("position", self._position)
        self.psi_output = self.DeclareVectorOutputPort(
            "psi", 1, self._calc_psi, prerequisites_of_calc={self.nothing_ticket()}
        )
        self.buttons_output = self.DeclareVectorOutputPort(
            "buttons", 1, self._calc_buttons, prerequisites_of_calc={self.nothing_ticket()}
        )
        self.intent_output = self.DeclareVectorOutputPort(
            "intent", 3, self._calc_intent,
            prerequisites_of_calc={self.time_ticket(), self.discrete_state_ticket(self._state)},
        )
        self._zero = np.zeros(3)
        self._new = np.empty(model.STATE_SIZE)

    @property
    def model(self) -> SurgeonModel:
        return self._model

    @property
    def subject(self):
        """The subject's drawn parameters (vf_drake.surgeon.SubjectParameters)."""
        return self._model.subject

    @property
    def task_start(self) -> float:
        """Start of the task proper [s]: the end of the approach from above the path start."""
        return float(self._model.config.approach_time)

    @property
    def duration(self) -> float:
        """End of the task [s]: approach plus the subject's time along the path."""
        return self._model.task_end

    def _update(self, context, discrete_state) -> None:
        x = context.get_discrete_state(self._state).get_value()
        f = self.force_input.Eval(context) if self.force_input.HasValue(context) else self._zero
        new = self._model.step_into(x, context.get_time(), f, self._period, self._new)  # scratch
        discrete_state.set_value(self._state, new)
        discrete_state.set_value(self._position, new[0:3])

    def _calc_psi(self, context, output: BasicVector) -> None:
        output.SetAtIndex(0, float(self._model.config.psi))

    def _calc_buttons(self, context, output: BasicVector) -> None:
        output.SetAtIndex(0, float(BUTTON_DEADMAN))

    def _calc_intent(self, context, output: BasicVector) -> None:
        y = context.get_discrete_state(self._state).get_value()[6:9]
        output.SetFromVector(self._model.intent_M(context.get_time(), y))
