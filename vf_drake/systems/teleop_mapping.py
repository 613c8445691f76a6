"""Teleoperation conditioning between any master and the trocar block: run-time scale, rate
limit, tremor filter.

The trocar block (vf_drake.systems.trocar.TrocarSystem) holds the slave reference unless the
supervisor (vf_drake.systems.supervisor) is ENABLED, re-registers its offset when teleoperation
resumes (no jump), and the force guard (vf_drake.systems.guard.ForceGuard) sends zero force
outside ENABLED. What it does not do is change the motion scale at run time or filter tremor. This
block sits between the master and the trocar and adds both, plus a rate limit of its own, without
touching either:

    master ─position,psi,buttons─▶ teleop_mapping ─position,psi,buttons─▶ trocar
    (optional) scale source ─scale─▶ teleop_mapping

  inputs   position (3) [m, M], psi (1) [rad], buttons (1) (bit 0 deadman, bit 1 clutch),
           scale (1) the motion scale lambda_p wanted now [-] (optional: unconnected = nominal)
  outputs  position (3) a conditioned master position [m, M], psi (1) [rad], buttons (1) (passed
           through), scale (1) the scale in use [-]

The trocar maps p_BT = p_offset + s0 R_BM p with its fixed nominal scale s0. While engaged, this
block outputs

    p_out = limit_step(p_out_previous, a_out + (s / s0) (p_M - a_in), v_max dt / s0)

so the slave moves by s R_BM dp_M for a master motion dp_M (scale s), and never faster than v_max
[m/s, in B]: a jump of the master (a slider dragged, a dropped packet) becomes a ramp of the slave.
Then a tremor filter (as in clinical systems): two first-order lags with corner `filter_hz`
(default 4 Hz; a critically damped low-pass, -3 dB at 0.64 filter_hz, ~80 ms of lag) attenuate
8-12 Hz physiological tremor 5-10 times; each lag is a convex average, so the filtered command
never moves faster than the rate limit. filter_hz = 0 disables it.
The anchors (a_in, a_out) are re-set when the scale changes (so changing the scale never moves the
slave) and at every engage. While not engaged it passes the master through (the trocar ignores it
then, and re-registers on its own at engage). psi is rate-limited to `max_psi_rate` [rad/s].

Rate: the block runs at the trocar block's rate (the reference rate in the teleoperation diagram,
vf_drake.masters.build_master), so the trocar reads the command of the previous tick. The position, psi and scale
outputs are state output ports; buttons pass through.

Discrete state: one vector, a_in (3), a_out (3), p_out (3, rate-limited), psi_out (1), scale (1),
engaged (1), the two filter lags (3 + 3; the second is the position output), and copies of the
output parts (position, psi, scale), one group each.

    master = build_master(scenario, "scripted", seed=3)    # vf_drake.masters: a ConditionedMaster
    td = build_teleop_diagram(scenario, master=master)
    master = with_teleop_mapping(any_master, mapping.scale)  # the same around any master system
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, LeafSystem

from vf_drake.trocar import BUTTON_CLUTCH, BUTTON_DEADMAN, MAX_BUTTONS, _limit_step

# State layout (start index of each part): a_in (3), a_out (3), p_out (3), psi_out, scale,
# engaged, the two filter lags (3 + 3).
_AIN, _AOUT, _OUT, _PSI, _SCALE, _ON, _Y1, _Y2 = 0, 3, 6, 9, 10, 11, 12, 15
_SIZE = 18


@njit(cache=True)
def _next_state(x, p_M, psi, buttons, want_scale, params, out):
    """The state after one tick into `out` (a pure function of the state and the inputs; numba:
    it runs every tick). params: [s0, scale min, scale max, max output step [m, M] per
    tick, tremor filter alpha, max psi step [rad] per tick]; want_scale NaN: keep the scale."""
    s0, lo, hi, step, alpha, psi_step = params[0], params[1], params[2], params[3], params[4], params[5]
    out[:] = x
    s = x[_SCALE]
    if math.isfinite(want_scale):
        s = min(max(want_scale, lo), hi)
    out[_SCALE] = s
    finite = math.isfinite(p_M[0] + p_M[1] + p_M[2] + psi)
    if not finite:  # hold everything; the trocar disengages on a non-finite command too
        out[_ON] = 0.0
        return
    engaged = (buttons & BUTTON_DEADMAN) != 0 and (buttons & BUTTON_CLUTCH) == 0
    if not engaged or x[_ON] < 0.5:
        # not engaged: pass the master through; engage: start from the master as it is now (the
        # trocar re-registers)
        for i in (_AIN, _AOUT, _OUT, _Y1, _Y2):
            out[i : i + 3] = p_M
        out[_PSI] = psi
        out[_ON] = 1.0 if engaged else 0.0
        return
    if s != x[_SCALE]:  # a new scale: re-anchor at the last output, so the slave stays put
        out[_AIN : _AIN + 3] = p_M
        out[_AOUT : _AOUT + 3] = x[_OUT : _OUT + 3]
    target = out[_AOUT : _AOUT + 3] + (s / s0) * (p_M - out[_AIN : _AIN + 3])
    p_out = _limit_step(x[_OUT : _OUT + 3], target, step)
    out[_OUT : _OUT + 3] = p_out
    # tremor filter: two first-order lags (monotone: keeps the rate limit)
    y1 = x[_Y1 : _Y1 + 3] + alpha * (p_out - x[_Y1 : _Y1 + 3])
    out[_Y1 : _Y1 + 3] = y1
    out[_Y2 : _Y2 + 3] = x[_Y2 : _Y2 + 3] + alpha * (y1 - x[_Y2 : _Y2 + 3])
    out[_PSI] = x[_PSI] + min(max(psi - x[_PSI], -psi_step), psi_step)


class TeleopMapping(LeafSystem):
    """Run-time motion scale and rate limiting of the master command (see the module docstring).

    nominal_scale: s0, the trocar's mapping scale (MasterMapping.scale); max_speed: v_max, the
    fastest slave reference motion [m/s in B] (inf: no limit); max_psi_rate [rad/s]; filter_hz:
    corner of the tremor filter [Hz] (0: none);
    scale_range: (min, max) of the run-time scale; p_M_initial, psi_initial: the master's initial
    command (the state starts there); period [s]: the trocar block's, the reference period, in the
    teleoperation diagram (vf_drake.masters.build_master).
    """

    def __init__(self, nominal_scale: float, *, max_speed: float = 0.05, max_psi_rate: float = 3.0,
                 filter_hz: float = 4.0, scale_range=(0.25, 8.0), p_M_initial=(0.0, 0.0, 0.0),
                 psi_initial: float = 0.0, period: float = 1e-3):
        super().__init__()
        s0 = float(nominal_scale)
        if not (math.isfinite(s0) and s0 > 0):
            raise ValueError(f"nominal_scale must be finite and > 0, got {nominal_scale}")
        if not max_speed > 0:
            raise ValueError(f"max_speed must be > 0, got {max_speed}")
        if not max_psi_rate > 0:
            raise ValueError(f"max_psi_rate must be > 0, got {max_psi_rate}")
        lo, hi = (float(v) for v in scale_range)
        if not (0 < lo <= s0 <= hi and math.isfinite(hi)):
            raise ValueError(f"scale_range must contain the nominal scale: {scale_range} vs {s0}")
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"period must be > 0, got {period}")
        p0 = np.asarray(p_M_initial, dtype=float)
        if p0.shape != (3,) or not np.all(np.isfinite(p0)):
            raise ValueError(f"p_M_initial must be 3 finite numbers, got {p_M_initial!r}")
        self._s0, self._lo, self._hi = s0, lo, hi
        self._step = float(max_speed) * period / s0  # largest output step per tick [m, M]
        if not (filter_hz >= 0 and math.isfinite(filter_hz)):
            raise ValueError(f"filter_hz must be >= 0 (0: no filter), got {filter_hz}")
        # each of the two lags: y += alpha (u - y), alpha = 1 - exp(-2 pi f dt); 1: no filter
        self._alpha = 1.0 - math.exp(-2.0 * math.pi * filter_hz * period) if filter_hz > 0 else 1.0
        self._psi_step = float(max_psi_rate) * period
        self._period = float(period)
        x0 = np.zeros(_SIZE)
        for i in (_AIN, _AOUT, _OUT, _Y1, _Y2):
            x0[i : i + 3] = p0
        x0[_PSI] = psi_initial
        x0[_SCALE] = s0
        self.position_input = self.DeclareVectorInputPort("position", 3)
        self.psi_input = self.DeclareVectorInputPort("psi", 1)
        self.buttons_input = self.DeclareVectorInputPort("buttons", 1)
        self.scale_input = self.DeclareVectorInputPort("scale", 1)
        self._params = np.array([s0, lo, hi, self._step, self._alpha, self._psi_step])
        self._state = self.DeclareDiscreteState(x0)
        # copies of the outputs' parts, so each output is a state output port (no Python call)
        self._position_out = self.DeclareDiscreteState(x0[_Y2 : _Y2 + 3])
        self._psi_out = self.DeclareDiscreteState(x0[_PSI : _PSI + 1])
        self._scale_out = self.DeclareDiscreteState(x0[_SCALE : _SCALE + 1])
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._update)
        self.position_output = self.DeclareStateOutputPort("position", self._position_out)
        self.psi_output = self.DeclareStateOutputPort("psi", self._psi_out)
        self.buttons_output = self.DeclareVectorOutputPort(
            "buttons", 1, self._calc_buttons, prerequisites_of_calc={self.buttons_input.ticket()}
        )
        self.scale_output = self.DeclareStateOutputPort("scale", self._scale_out)

    @property
    def nominal_scale(self) -> float:
        return self._s0

    def _next(self, context) -> np.ndarray:
        """The state after this tick (a pure function of the state and the inputs)."""
        x = context.get_discrete_state(self._state).get_value()
        p_M = self.position_input.Eval(context)
        psi = float(self.psi_input.Eval(context)[0])
        b = float(self.buttons_input.Eval(context)[0])
        # a bad value is no engage (the supervisor faults on it); never an overflow
        buttons = int(b) if (math.isfinite(b) and 0 <= b <= MAX_BUTTONS) else 0
        want = float(self.scale_input.Eval(context)[0]) if self.scale_input.HasValue(context) else math.nan
        new = np.empty(_SIZE)
        _next_state(x, p_M, psi, buttons, want, self._params, new)
        return new

    def _update(self, context, discrete_state) -> None:
        new = self._next(context)
        discrete_state.set_value(self._state, new)
        discrete_state.set_value(self._position_out, new[_Y2 : _Y2 + 3])
        discrete_state.set_value(self._psi_out, new[_PSI : _PSI + 1])
        discrete_state.set_value(self._scale_out, new[_SCALE : _SCALE + 1])

    # The outputs are the state (one tick behind the master): recomputing the tick in every
    # output evaluation cost more than the rest of the haptic path.
    def _calc_buttons(self, context, output: BasicVector) -> None:
        output.SetAtIndex(0, float(self.buttons_input.Eval(context)[0]))


class ConditionedMaster(Diagram):
    """A master followed by a TeleopMapping, as one Diagram with the master interface.

    Exports position, psi, buttons (conditioned: run-time scale, rate limit), the force input of
    the device (and its state input, the supervisor's state, if it has one), and `scale` (the
    scale in use). If the device has a `scale` output (the
    MeshcatMaster's slider) it drives the run-time scale. Attributes it does not have itself
    (duration, task_start, subject, model, ...) are those of the device, so code that asks a master
    for its `duration` keeps working.
    """

    def __init__(self, device, nominal_scale: float, *, period: float = 1e-3, **kwargs):
        super().__init__()
        builder = DiagramBuilder()
        device_name = device.get_name() or type(device).__name__
        builder.AddNamedSystem("device", device)
        ctx = device.CreateDefaultContext()
        p0 = np.asarray(device.GetOutputPort("position").Eval(ctx), dtype=float)
        psi0 = float(device.GetOutputPort("psi").Eval(ctx)[0])
        tm = builder.AddNamedSystem(
            "teleop_mapping",
            TeleopMapping(nominal_scale, p_M_initial=p0, psi_initial=psi0, period=period, **kwargs),
        )
        for name in ("position", "psi", "buttons"):
            builder.Connect(device.GetOutputPort(name), tm.GetInputPort(name))
            builder.ExportOutput(tm.GetOutputPort(name), name)
        if device.HasOutputPort("scale"):
            builder.Connect(device.GetOutputPort("scale"), tm.scale_input)
        builder.ExportOutput(tm.scale_output, "scale")
        builder.ExportInput(device.GetInputPort("force"), "force")
        if device.HasInputPort("state"):  # the supervisor's state (HapticMaster's fault flag)
            builder.ExportInput(device.GetInputPort("state"), "state")
        builder.BuildInto(self)
        self.set_name(f"{device_name}+teleop_mapping")
        self._device = device
        self._teleop_mapping = tm

    @property
    def device(self):
        return self._device

    @property
    def teleop_mapping(self) -> TeleopMapping:
        return self._teleop_mapping

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._device, name)


def with_teleop_mapping(master, nominal_scale: float, *, period: float = 1e-3, **kwargs):
    """`master` followed by a TeleopMapping (a ConditionedMaster): drops into
    `build_teleop_diagram(scenario, master=...)` unchanged. kwargs go to TeleopMapping (max_speed,
    max_psi_rate, scale_range); the mapping starts at the master's initial command."""
    return ConditionedMaster(master, nominal_scale, period=period, **kwargs)
