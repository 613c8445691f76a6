"""Virtual fixture block (Sect. II-D, eq 9): tip and closest point -> force for the master.

    inputs   p_BT (3) tip position [m, B], closest_point (3) [m, B]
    outputs  force_B (3) eq (9) force on the tip toward the closest point [N, B],
             force (3) the force sent to the master, R_BM^T force_B * force_scale [N, M]
             (zero when the fixture is disabled: the "without feedback" condition of Table I)

Direct feedthrough, no state: `vf_drake.fixtures.GuidanceFixture.force_or_zero` (eq 9) and
the rotation of `vf_drake.trocar.MasterMapping.force_to_master`. A non-finite input gives zero
force.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem


class VirtualFixtureSystem(LeafSystem):
    """fixture: GuidanceFixture (f_max, d_f); mapping: MasterMapping (its R_BM); force_scale [-]."""

    def __init__(self, fixture, mapping, force_scale: float = 1.0, enabled: bool = True):
        super().__init__()
        if not (np.isfinite(force_scale) and force_scale >= 0):
            raise ValueError(f"force_scale must be finite and >= 0, got {force_scale}")
        self._fixture = fixture
        self._mapping = mapping
        self._force_scale = float(force_scale)
        self._enabled = bool(enabled)
        # f_M = force_scale R_BM^T f_B (MasterMapping.force_to_master), zero when disabled
        self._to_master = np.ascontiguousarray(mapping.force_to_master_matrix(self._force_scale)
                                               if self._enabled else np.zeros((3, 3)))
        self.p_BT_input = self.DeclareVectorInputPort("p_BT", 3)
        self.closest_point_input = self.DeclareVectorInputPort("closest_point", 3)
        inputs = {self.input_port_ticket(p.get_index()) for p in (self.p_BT_input, self.closest_point_input)}
        self.force_B_output = self.DeclareVectorOutputPort(
            "force_B", 3, self._calc_force_B, prerequisites_of_calc=inputs
        )
        self.force_output = self.DeclareVectorOutputPort(
            "force", 3, self._calc_force, prerequisites_of_calc=inputs
        )

    @property
    def enabled(self) -> bool:
        return self._enabled

    def _calc_force_B(self, context, output: BasicVector) -> None:
        # zero force for a non-finite input (GuidanceFixture.force_or_zero)
        output.SetFromVector(self._fixture.force_or_zero(
            self.p_BT_input.Eval(context), self.closest_point_input.Eval(context)
        ))

    def _calc_force(self, context, output: BasicVector) -> None:
        # MasterMapping.force_to_master without its input check (f_B is this block's own output)
        output.SetFromVector(self._to_master @ self.force_B_output.Eval(context))
