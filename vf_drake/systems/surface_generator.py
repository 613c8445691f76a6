"""Surface generator block (Sect. II-D): measured tip -> closest point of the target surface.

    input    p_BT (3) measured tip position [m, B]
    outputs  closest_point (3) [m, B], distance (1) signed distance of the tip [m] (> 0 above the
             surface, on its normal's side), normal (3) unit surface normal at the closest point,
             inside (1) 1 if the closest point is the foot of the perpendicular inside the hull,
             tip_position (3) the tip position this closest point belongs to [m, B], ok (1)

At the haptic rate (and at initialisation) it runs `Surface.closest_point(p, hint)` warm-started
from the previous answer's hint (eABOS: grid neighbours are surface neighbours). The hint lives in
the discrete state. An invalid input (NaN) keeps the previous answer and sets ok = 0.

Discrete state, one group per output (each output port is the state group itself, so reading it
costs no Python call) plus the hint (4) [i, j, a, b].
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

from vf_drake.surface import NO_HINT

_ONE, _ZERO = np.ones(1), np.zeros(1)


class SurfaceGeneratorSystem(LeafSystem):
    """Closest point of `surface` (a vf_drake.surface.Surface) to the tip, every `period` [s]."""

    def __init__(self, surface, period: float = 1e-3, p_BT_initial=None):
        super().__init__()
        if not period > 0:
            raise ValueError(f"period must be > 0, got {period}")
        self._surface = surface
        p0 = surface.control_points.mean(axis=0) if p_BT_initial is None else np.asarray(p_BT_initial, float)
        cp = surface.closest_point(p0)
        self.p_BT_input = self.DeclareVectorInputPort("p_BT", 3)
        g = self.DeclareDiscreteState
        self._tip = g(p0)
        self._point = g(cp.point)
        self._distance = g([cp.signed_distance])
        self._normal = g(cp.normal)
        self._inside = g([1.0 if cp.inside else 0.0])
        self._ok = g([1.0])
        self._hint = g(cp.hint)
        self.DeclareInitializationDiscreteUpdateEvent(self._update)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        out = self.DeclareStateOutputPort
        self.closest_point_output = out("closest_point", self._point)
        self.distance_output = out("distance", self._distance)
        self.normal_output = out("normal", self._normal)
        self.inside_output = out("inside", self._inside)
        self.tip_position_output = out("tip_position", self._tip)
        self.ok_output = out("ok", self._ok)

    @property
    def surface(self):
        return self._surface

    def _update(self, context, discrete_state) -> None:
        p = self.p_BT_input.Eval(context)
        hint = context.get_discrete_state(self._hint).get_value()
        S = self._surface
        try:
            out, _ = S.closest_point_raw(p, hint)
        except ValueError:  # not finite: keep the last answer, search globally next time
            discrete_state.set_value(self._ok, _ZERO)
            discrete_state.set_value(self._hint, NO_HINT)
            return
        v = discrete_state.set_value  # one call per group (the cheapest way from Python)
        v(self._tip, p)
        v(self._point, out[S.RAW_POINT])
        v(self._distance, out[S.RAW_SIGNED_DISTANCE : S.RAW_SIGNED_DISTANCE + 1])
        v(self._normal, out[S.RAW_NORMAL])
        v(self._inside, _ONE if out[S.RAW_INSIDE] != 0.0 else _ZERO)
        v(self._ok, _ONE)
        v(self._hint, out[S.RAW_HINT])
