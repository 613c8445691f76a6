"""Surface generator block (Sect. II-D): measured tip -> closest point of the target surface.

    input    p_BT (3) measured tip position [m, B]
    outputs  closest_point (3) [m, B], distance (1) signed distance of the tip [m] (> 0 above the
             surface, on its normal's side), normal (3) unit surface normal at the closest point,
             inside (1) 1 if the closest point is the foot of the perpendicular inside the hull,
             tip_position (3) the tip position this closest point belongs to [m, B], ok (1)

The outputs are those of the tip as it is now: `Surface.closest_point(p, hint)` of the input,
warm-started from the hint of the previous haptic tick (eABOS: grid neighbours are surface
neighbours), computed once per input (a cache entry) and read by every output, so a log row's
closest point, distance and force belong to the same instant as its measured joints. At the
haptic rate (and at initialisation) the hint and the answer are stored in the discrete state. An
invalid input (NaN) gives the last stored answer with ok = 0, and the next search is global.

Discrete state: the last valid answer (the tip (3), then the surface's raw closest-point buffer,
whose hint part [i, j, a, b] is the warm-start hint; NO_HINT after an invalid input).
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from vf_drake.surface import NO_HINT

_TIP = slice(0, 3)
_RAW = 3  # the raw buffer starts here; the ok flag is the last entry of the cached answer


class SurfaceGeneratorSystem(LeafSystem):
    """Closest point of `surface` (a vf_drake.surface.Surface) to the tip; the warm-start hint
    stored every `period` [s]."""

    def __init__(self, surface, period: float = 1e-3, p_BT_initial=None):
        super().__init__()
        if not period > 0:
            raise ValueError(f"period must be > 0, got {period}")
        self._surface = surface
        S = surface
        p0 = surface.control_points.mean(axis=0) if p_BT_initial is None else np.asarray(p_BT_initial, float)
        raw, _ = S.closest_point_raw(np.asarray(p0, dtype=float), None)
        self._n_raw = raw.size
        answer0 = np.concatenate([p0, raw])
        self._point = slice(_RAW + S.RAW_POINT.start, _RAW + S.RAW_POINT.stop)
        self._normal = slice(_RAW + S.RAW_NORMAL.start, _RAW + S.RAW_NORMAL.stop)
        self._sd = _RAW + S.RAW_SIGNED_DISTANCE
        self._inside = _RAW + S.RAW_INSIDE
        self._hint_part = slice(_RAW + S.RAW_HINT.start, _RAW + S.RAW_HINT.stop)
        self.p_BT_input = self.DeclareVectorInputPort("p_BT", 3)
        # one group: the last valid answer, its raw hint part the warm-start hint (NO_HINT after
        # an invalid input)
        self._last = self.DeclareDiscreteState(answer0)
        self._answer = self.DeclareCacheEntry(
            description="closest point of the tip",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(np.append(answer0, 1.0)), calc=self._calc_answer),
            prerequisites_of_calc={self.p_BT_input.ticket(), self.discrete_state_ticket(self._last)},
        )
        self._scratch = np.empty(answer0.size)  # overwritten before it is read, never state
        self.DeclareInitializationDiscreteUpdateEvent(self._update)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        deps = {self._answer.ticket()}

        def out(name, size, calc):
            return self.DeclareVectorOutputPort(name, size, calc, prerequisites_of_calc=deps)

        self.closest_point_output = out("closest_point", 3, lambda c, o: self._set(c, o, self._point))
        self.distance_output = out("distance", 1, lambda c, o: self._set(c, o, slice(self._sd, self._sd + 1)))
        self.normal_output = out("normal", 3, lambda c, o: self._set(c, o, self._normal))
        self.inside_output = out("inside", 1, self._calc_inside)
        self.tip_position_output = out("tip_position", 3, lambda c, o: self._set(c, o, _TIP))
        self.ok_output = out("ok", 1, lambda c, o: self._set(c, o, slice(-1, None)))

    @property
    def surface(self):
        return self._surface

    def _calc_answer(self, context, value) -> None:
        p = self.p_BT_input.Eval(context)
        last = context.get_discrete_state(self._last).get_value()
        a = value.get_mutable_value()
        try:
            raw, _ = self._surface.closest_point_raw(p, last[self._hint_part])
        except ValueError:  # not finite: the last answer, not ok
            a[:-1] = last
            a[-1] = 0.0
            return
        a[_TIP] = p
        a[_RAW:-1] = raw
        a[-1] = 1.0

    def _set(self, context, output: BasicVector, part: slice) -> None:
        output.SetFromVector(self._answer.Eval(context)[part])

    def _calc_inside(self, context, output: BasicVector) -> None:
        output.SetAtIndex(0, 1.0 if self._answer.Eval(context)[self._inside] != 0.0 else 0.0)

    def _update(self, context, discrete_state) -> None:
        a = self._answer.Eval(context)
        if a[-1] > 0.5:
            discrete_state.set_value(self._last, a[:-1])
        else:  # search globally next time
            last = self._scratch
            last[:] = a[:-1]
            last[self._hint_part] = NO_HINT
            discrete_state.set_value(self._last, last)
