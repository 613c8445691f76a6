"""The teleoperation supervisor: the one state machine of the safety chain (DESIGN.md).

In the manner of dVRK's teleoperation component (mtsTeleOperationPSM), every decision whether the
slave may follow the master is taken here, at the haptic rate, so a deadman released for one
haptic period is never missed:

    state      entry action                                   in the state
    DISABLED   disarm until the deadman is seen released      command frozen, force 0
    ALIGNING   start the alignment timer                      command frozen, force 0; the trocar
                                                              re-registers the master (no jump)
    ENABLED    (the trocar re-registers at its first tick)    the slave follows; IK runs; guidance
    CLUTCHED   -                                              command frozen, force 0, master free
    HOLD       start the hold timer; the trocar re-registers  command frozen, force 0
               the master onto the held command
    FAULT      latch the fault code                           command frozen, force 0, until
                                                              cleared

    exit actions: FAULT -> DISABLED (cleared) disarms, so re-engaging needs the deadman released
    and pressed again; leaving an engaged state for DISABLED arms the next press only once the
    deadman is seen released.

Transitions, tested in this order at every haptic tick (the reason code in brackets, REASONS):
  any but FAULT -> FAULT     the station's lwr.status is not good (`faults.status_fault`), the
                             guard refused a command, or the master sent buttons or a position
                             that are not valid (non-finite, not a small whole number) [FAULT]
  FAULT -> DISABLED          `Supervisor.clear_fault` (an explicit call), with a good status
                             [CLEARED]
  engaged -> DISABLED        deadman released (ALIGNING, ENABLED, CLUTCHED, HOLD) [DEADMAN_RELEASED]
  DISABLED -> ALIGNING       deadman pressed after it was seen released, clutch not pressed
                             (the first press of a run counts: the machine starts with the
                             deadman seen released) [DEADMAN_PRESSED]
  ALIGNING, ENABLED, HOLD -> CLUTCHED  clutch pressed [CLUTCH_PRESSED]
  CLUTCHED -> ALIGNING       clutch released [CLUTCH_RELEASED]
  ALIGNING -> ENABLED        `align_time` in ALIGNING [ALIGNED]
  ENABLED -> HOLD            a new IK failure (its failure count went up) [IK_FAILED] or a new
                             rejection of the reference by the trocar (eq 1) [REFERENCE_REJECTED]
  HOLD -> ENABLED            `hold_time` in HOLD [RESUMED]

    inputs   buttons (1) bit 0 deadman, bit 1 clutch; position (3) [m, M] the master (finite);
             station_status (STATUS_SIZE) lwr.status (vf_drake.faults); ik_status (3) [ok, code,
             failures]; trocar_status (1) rejections so far; guard_status (2) [refusals so far,
             last step scale] (station_status optional: unconnected = good)
    outputs  state (1) the state code; status (4) [state, reason of the last transition, fault
             code (faults.FaultCode), transitions so far]

Every transition is in the log (`state`, `supervisor_reason`, `fault_code` at the haptic rate);
`transitions(log)` lists them with their reasons, and `Supervisor.clear_fault` clears a latched
fault from an application.

Discrete state: one vector (STATE_FIELDS) and the two output groups, updated at the haptic rate by
a numba kernel (`_step`): the supervisor is on the hot path.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from pydrake.systems.framework import LeafSystem

from vf_drake import faults
from vf_drake.trocar import BUTTON_CLUTCH, BUTTON_DEADMAN, MAX_BUTTONS

# The states (the log's `state` codes). 0-2 keep the codes of the former trocar states
# (disengaged, engaged, clutch).
DISABLED, ENABLED, CLUTCHED, HOLD, ALIGNING, FAULT = 0, 1, 2, 3, 4, 5
STATES = {
    DISABLED: "DISABLED",
    ENABLED: "ENABLED",
    CLUTCHED: "CLUTCHED",
    HOLD: "HOLD",
    ALIGNING: "ALIGNING",
    FAULT: "FAULT",
}

# Reasons of the transitions (the log's `supervisor_reason`).
START, DEADMAN_RELEASED, DEADMAN_PRESSED, CLUTCH_PRESSED, CLUTCH_RELEASED = 0, 1, 2, 3, 4
ALIGNED, IK_FAILED, REFERENCE_REJECTED, RESUMED, FAULTED, CLEARED = 5, 6, 7, 8, 9, 10
REASONS = {
    START: "start",
    DEADMAN_RELEASED: "deadman released",
    DEADMAN_PRESSED: "deadman pressed (after a release)",
    CLUTCH_PRESSED: "clutch pressed",
    CLUTCH_RELEASED: "clutch released",
    ALIGNED: "aligned: the master is registered onto the slave",
    IK_FAILED: "the IK could not follow the reference",
    REFERENCE_REJECTED: "the trocar (eq 1) refused the reference",
    RESUMED: "hold time over: following again from the held command",
    FAULTED: "fault",
    CLEARED: "fault cleared",
}

# State vector layout.
STATE_FIELDS = ("state", "reason", "fault", "deadman_released_seen", "ticks", "ik_failures",
                "rejections", "guard_refusals", "clear_requested", "transitions")
_S, _R, _F, _ARMED, _TICKS, _IKF, _REJ, _GREF, _CLR, _N = range(len(STATE_FIELDS))
_SIZE = len(STATE_FIELDS)


@njit(cache=True)
def _status_fault(s, device_timeout):
    """faults.status_fault for the numba kernel (the same rules, checked equal in the tests)."""
    for i in range(s.size):
        if not math.isfinite(s[i]):
            return 9  # IO_PROCESS
    code = int(s[2])
    if code != 0:
        return code if 0 < code <= 12 else 9
    if int(s[0]) != 2:
        return 2  # FRI_NOT_COMMAND
    if int(s[1]) < 2:
        return 3  # FRI_QUALITY
    if s[4] > device_timeout:
        return 7  # DEVICE_TIMEOUT
    return 0


@njit(cache=True)
def _enter(x, state, reason):
    """The transition into `state`: exit action of the old state, entry action of the new."""
    old = int(x[_S])
    if old == FAULT:  # exit FAULT: re-engaging needs a fresh deadman press
        x[_F] = 0.0
        x[_ARMED] = 0.0
    if state == DISABLED and old != FAULT:
        x[_ARMED] = 0.0  # armed once the deadman is seen released (next tick)
    x[_S] = state
    x[_R] = reason
    x[_TICKS] = 0.0
    x[_N] += 1.0


@njit(cache=True)
def _tick(x, buttons, p_M, status, ik_status, trocar_status, guard_status, params, out, state_out,
          status_out):
    """`_step` from the input ports' vectors (buttons (1), ik_status (3), trocar_status (1),
    guard_status (2)), the output groups too: state_out (1) and status_out (4) [state, reason,
    fault, transitions] (the haptic-rate update: one call)."""
    _step(x, buttons[0], p_M, status, ik_status[2], trocar_status[0], guard_status[0], params, out)
    state_out[0] = out[_S]
    status_out[0] = out[_S]
    status_out[1] = out[_R]
    status_out[2] = out[_F]
    status_out[3] = out[_N]


@njit(cache=True)
def _step(x, buttons, p_M, status, ik_failures, rejections, guard_refusals, params, out):
    """The state after one haptic tick into `out`. params: [align ticks, hold ticks, device
    timeout [s]]."""
    out[:] = x
    out[_TICKS] = x[_TICKS] + 1.0
    state = int(x[_S])
    # faults first: they latch from any state
    fault = 0
    if state != FAULT:
        fault = _status_fault(status, params[2])
        if fault == 0 and guard_refusals > x[_GREF]:
            fault = 10  # GUARD
        if fault == 0 and not (math.isfinite(buttons) and 0.0 <= buttons <= MAX_BUTTONS
                               and buttons == math.floor(buttons)
                               and math.isfinite(p_M[0] + p_M[1] + p_M[2])):
            fault = 8  # BAD_DEVICE_PACKET
    out[_IKF] = ik_failures
    out[_REJ] = rejections
    out[_GREF] = guard_refusals
    clear = x[_CLR] > 0.5
    out[_CLR] = 0.0  # a clear request is used (or dropped) at the next tick
    if fault != 0:
        _enter(out, FAULT, FAULTED)
        out[_F] = fault
        return
    if state == FAULT:
        if clear and _status_fault(status, params[2]) == 0:
            _enter(out, DISABLED, CLEARED)
        return
    b = int(buttons)
    deadman = (b & BUTTON_DEADMAN) != 0
    clutch = (b & BUTTON_CLUTCH) != 0
    if state == DISABLED:
        if not deadman:
            out[_ARMED] = 1.0
        elif x[_ARMED] > 0.5 and not clutch:
            _enter(out, ALIGNING, DEADMAN_PRESSED)
        return
    if not deadman:  # every engaged state
        _enter(out, DISABLED, DEADMAN_RELEASED)
        out[_ARMED] = 1.0
        return
    if state == CLUTCHED:
        if not clutch:
            _enter(out, ALIGNING, CLUTCH_RELEASED)
        return
    if clutch:
        _enter(out, CLUTCHED, CLUTCH_PRESSED)
        return
    if state == ALIGNING:
        if out[_TICKS] >= params[0]:
            _enter(out, ENABLED, ALIGNED)
    elif state == ENABLED:
        if ik_failures > x[_IKF]:
            _enter(out, HOLD, IK_FAILED)
        elif rejections > x[_REJ]:
            _enter(out, HOLD, REFERENCE_REJECTED)
    elif state == HOLD:
        if out[_TICKS] >= params[1]:
            _enter(out, ENABLED, RESUMED)


class Supervisor(LeafSystem):
    """The teleoperation state machine (see the module docstring), every `period` [s] (the
    haptic period). align_time, hold_time [s]: time in ALIGNING before ENABLED, in HOLD before
    following again (at least one tick each); device_timeout [s]: a station status whose device
    age is above it is a device timeout (faults.status_fault; the hardware's configured one)."""

    def __init__(self, period: float, align_time: float = 0.02, hold_time: float = 0.02,
                 device_timeout: float = faults.DEVICE_TIMEOUT_S):
        super().__init__()
        for name, v in (("period", period), ("align_time", align_time), ("hold_time", hold_time),
                        ("device_timeout", device_timeout)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        if not period > 0:
            raise ValueError(f"period must be > 0, got {period}")
        self._params = np.array([max(round(align_time / period), 1), max(round(hold_time / period), 1),
                                 device_timeout], dtype=float)
        x0 = np.zeros(_SIZE)
        x0[_S] = DISABLED
        x0[_ARMED] = 1.0  # the first press of a run engages
        self.buttons_input = self.DeclareVectorInputPort("buttons", 1)
        self.position_input = self.DeclareVectorInputPort("position", 3)
        self.station_status_input = self.DeclareVectorInputPort("station_status", faults.STATUS_SIZE)
        self.ik_status_input = self.DeclareVectorInputPort("ik_status", 3)
        self.trocar_status_input = self.DeclareVectorInputPort("trocar_status", 1)
        self.guard_status_input = self.DeclareVectorInputPort("guard_status", 2)
        self._x = self.DeclareDiscreteState(x0)
        self._state_out = self.DeclareDiscreteState([float(DISABLED)])
        self._status_out = self.DeclareDiscreteState([float(DISABLED), float(START), 0.0, 0.0])
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self._new, self._state_buf, self._status_buf = np.empty(_SIZE), np.empty(1), np.empty(4)
        self.state_output = self.DeclareStateOutputPort("state", self._state_out)
        self.status_output = self.DeclareStateOutputPort("status", self._status_out)

    def _update(self, context, discrete_state) -> None:
        status = (self.station_status_input.Eval(context) if self.station_status_input.HasValue(context)
                  else faults.SIMULATED_STATUS)
        # scratch buffers, overwritten by the kernel and copied into the state below
        new, state_out, status_out = self._new, self._state_buf, self._status_buf
        _tick(context.get_discrete_state(self._x).get_value(), self.buttons_input.Eval(context),
              self.position_input.Eval(context), status, self.ik_status_input.Eval(context),
              self.trocar_status_input.Eval(context), self.guard_status_input.Eval(context),
              self._params, new, state_out, status_out)
        discrete_state.set_value(self._x, new)
        discrete_state.set_value(self._state_out, state_out)
        discrete_state.set_value(self._status_out, status_out)

    def clear_fault(self, context) -> None:
        """Clear a latched FAULT from an application (the context of this system): the next tick
        goes to DISABLED if the station's status is good; re-engaging needs a fresh deadman press.
        Outside FAULT it does nothing."""
        x = context.get_mutable_discrete_state(self._x).get_mutable_value()
        if int(x[_S]) == FAULT:
            x[_CLR] = 1.0

    def state(self, context) -> int:
        """The current state code of this system's context."""
        return int(context.get_discrete_state(self._x).get_value()[_S])


def state_name(code) -> str:
    """The name of a state code (STATES), or 'unknown N'."""
    return STATES.get(int(code), f"unknown {int(code)}")


def transitions(log: dict) -> list[dict]:
    """The transitions of a run from its log: [{t, from, to, reason, fault}] (names and texts)."""
    state = np.asarray(log["state"]).astype(int)
    reason = np.asarray(log.get("supervisor_reason", np.zeros_like(state))).astype(int)
    fault = np.asarray(log.get("fault_code", np.zeros_like(state))).astype(int)
    t = np.asarray(log["t"], dtype=float)
    out = []
    for i in np.flatnonzero(np.diff(state) != 0) + 1:
        out.append({
            "t": float(t[i]), "from": state_name(state[i - 1]), "to": state_name(state[i]),
            "reason": REASONS.get(int(reason[i]), f"unknown {int(reason[i])}"),
            "fault": faults.fault_reason(fault[i]) if fault[i] else "",
        })
    return out
