"""The teleoperation supervisor (vf_drake.systems.supervisor): the state machine on its own."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from vf_drake import faults
from vf_drake.trocar import BUTTON_CLUTCH, BUTTON_DEADMAN
from vf_drake.systems.supervisor import (
    ALIGNING,
    CLUTCHED,
    DEADMAN_RELEASED,
    DISABLED,
    ENABLED,
    FAULT,
    HOLD,
    IK_FAILED,
    Supervisor,
    _status_fault,
    transitions,
)

DT = 1e-3
ON, CL, OFF = BUTTON_DEADMAN, BUTTON_DEADMAN | BUTTON_CLUTCH, 0


class Bench:
    """A Supervisor with fixed inputs, stepped one haptic tick at a time."""

    def __init__(self, **kwargs):
        self.sup = Supervisor(DT, **kwargs)
        self.sim = Simulator(self.sup)
        self.c = self.sim.get_mutable_context()
        self.ik = np.array([1.0, 0.0, 0.0])
        self.status = faults.SIMULATED_STATUS.copy()
        self.sup.trocar_status_input.FixValue(self.c, [0.0])
        self.sup.guard_status_input.FixValue(self.c, [0.0, 1.0])
        self.set(OFF)
        self.sim.Initialize()
        self.t = 0.0

    def set(self, buttons, position=(0.0, 0.0, 0.0)):
        s = self.sup
        s.buttons_input.FixValue(self.c, [float(buttons)])
        s.position_input.FixValue(self.c, np.asarray(position, dtype=float))
        s.station_status_input.FixValue(self.c, self.status)
        s.ik_status_input.FixValue(self.c, self.ik)

    def step(self, buttons, n=1, **kw):
        """n ticks with these buttons; the states after each."""
        self.set(buttons, **kw)
        out = []
        for _ in range(n):
            self.t += DT
            self.sim.AdvanceTo(self.t + 1e-9)
            out.append(int(self.sup.state_output.Eval(self.sim.get_context())[0]))
        return out

    @property
    def status_out(self):
        return self.sup.status_output.Eval(self.sim.get_context())


def test_status_fault_kernel_matches_faults_status_fault():
    rng = np.random.default_rng(0)
    cases = [faults.SIMULATED_STATUS, [1, 3, 0, 1, 0], [2, 1, 0, 1, 0], [2, 3, 0, 1, 0.2],
             [2, 3, 4, 1, 0], [2, 3, 99, 1, 0], [np.nan, 3, 0, 1, 0]]
    cases += [rng.integers(0, 4, 5).astype(float) for _ in range(50)]
    for s in cases:
        s = np.asarray(s, dtype=float)
        for timeout in (faults.DEVICE_TIMEOUT_S, 0.5, 3.0):  # the hardware's configured one
            assert _status_fault(s, timeout) == int(faults.status_fault(s, timeout)), (s, timeout)
    s = np.array([2, 3, 0, 1, 0.2])  # a device packet 0.2 s old
    assert faults.status_fault(s) == faults.FaultCode.DEVICE_TIMEOUT
    assert faults.status_fault(s, device_timeout=0.5) == faults.FaultCode.NONE


@pytest.mark.parametrize("device_timeout", [faults.DEVICE_TIMEOUT_S, 0.5])
def test_the_configured_device_timeout_is_the_supervisors(device_timeout):
    """A device packet 0.2 s old: a fault with the default 50 ms, engaged with a configured
    0.5 s (`vf-drake hardware --device-timeout-ms 500`), a fault again beyond it."""
    b = Bench(device_timeout=device_timeout)
    b.status[faults.DEVICE_AGE] = 0.2
    states = b.step(ON, 30)
    if device_timeout < 0.2:
        assert states[-1] == FAULT and b.status_out[2] == faults.FaultCode.DEVICE_TIMEOUT
    else:
        assert states[-1] == ENABLED
        b.status[faults.DEVICE_AGE] = 0.6
        assert b.step(ON)[-1] == FAULT and b.status_out[2] == faults.FaultCode.DEVICE_TIMEOUT


def test_engage_align_enable_and_a_3ms_release_is_seen():
    b = Bench(align_time=0.005)
    assert b.step(OFF, 2) == [DISABLED] * 2
    assert b.step(ON, 6) == [ALIGNING] * 5 + [ENABLED]  # align_time: 5 ticks
    # released for three haptic ticks (3 ms): seen at once, and the next press aligns again
    assert b.step(OFF, 3) == [DISABLED] * 3
    assert b.status_out[1] == DEADMAN_RELEASED
    assert b.step(ON, 6)[:4] == [ALIGNING] * 4
    assert b.step(ON, 1) == [ENABLED]


def test_clutch_hold_and_ik_failures():
    b = Bench(align_time=0.002, hold_time=0.003)
    b.step(ON, 3)
    assert b.step(CL, 2) == [CLUTCHED] * 2
    assert b.step(ON, 3) == [ALIGNING, ALIGNING, ENABLED]
    b.ik = np.array([0.0, 12.0, 1.0])  # a new IK failure
    states = b.step(ON, 4)
    assert states == [HOLD, HOLD, HOLD, ENABLED]  # the failure count did not rise again
    assert b.status_out[1] != IK_FAILED
    b.ik = np.array([0.0, 12.0, 2.0])
    assert b.step(ON, 1) == [HOLD]
    assert b.step(CL, 1) == [CLUTCHED]


@pytest.mark.parametrize("field, value, code", [
    (faults.FRI_STATE, faults.FRI_STATE_MONITOR, faults.FaultCode.FRI_NOT_COMMAND),
    (faults.FRI_QUALITY, faults.FRI_QUALITY_BAD, faults.FaultCode.FRI_QUALITY),
    (faults.FAULT_CODE, faults.FaultCode.KRC_TIMEOUT, faults.FaultCode.KRC_TIMEOUT),
    (faults.DEVICE_AGE, 1.0, faults.FaultCode.DEVICE_TIMEOUT),
])
def test_a_station_fault_latches_until_cleared_and_a_fresh_press(field, value, code):
    b = Bench(align_time=0.001)
    b.step(ON, 3)
    b.status[field] = value
    assert b.step(ON, 1) == [FAULT]
    assert b.status_out[2] == code
    b.status = faults.SIMULATED_STATUS.copy()  # the status is good again: still latched
    assert b.step(ON, 5) == [FAULT] * 5
    b.sup.clear_fault(b.c)
    assert b.step(ON, 3) == [DISABLED] * 3  # cleared; the deadman is still held: no re-engage
    assert b.status_out[2] == faults.FaultCode.NONE
    b.step(OFF, 1)
    assert b.step(ON, 2) == [ALIGNING, ENABLED]


@pytest.mark.parametrize("buttons, position", [
    (1e20, (0, 0, 0)), (np.nan, (0, 0, 0)), (1.5, (0, 0, 0)), (-1, (0, 0, 0)),
    (ON, (np.nan, 0, 0)), (ON, (np.inf, 0, 0)),
])
def test_bad_master_input_faults(buttons, position):
    b = Bench()
    b.step(ON, 30)
    assert b.step(buttons, 1, position=position) == [FAULT]
    assert b.status_out[2] == faults.FaultCode.BAD_DEVICE_PACKET


def test_guard_refusals_fault_and_transitions_are_listed():
    b = Bench(align_time=0.001)
    log = {"t": [], "state": [], "supervisor_reason": [], "fault_code": []}

    def record(states):
        for s in states:
            log["t"].append(b.t)
            log["state"].append(s)
            log["supervisor_reason"].append(b.status_out[1])
            log["fault_code"].append(b.status_out[2])

    record(b.step(OFF, 1))
    for _ in range(3):
        record(b.step(ON, 1))
    b.sup.guard_status_input.FixValue(b.c, [1.0, 0.0])
    record(b.step(ON, 1))
    assert log["state"][-1] == FAULT and b.status_out[2] == faults.FaultCode.GUARD
    rows = transitions(log)
    assert [(r["from"], r["to"]) for r in rows] == [
        ("DISABLED", "ALIGNING"), ("ALIGNING", "ENABLED"), ("ENABLED", "FAULT")]
    assert rows[-1]["fault"] == faults.fault_reason(faults.FaultCode.GUARD)
    assert b.status_out[3] == 3  # transitions so far: DISABLED->ALIGNING->ENABLED->FAULT


def test_deadman_storm_never_enables_without_alignment():
    b = Bench(align_time=0.005)
    rng = np.random.default_rng(1)
    states = []
    for buttons in rng.choice([OFF, ON, CL], size=400, p=[0.3, 0.5, 0.2]):
        states += b.step(buttons, 1)
    # ENABLED only after 5 ticks of ALIGNING with the deadman held
    s = np.array(states)
    for i in np.flatnonzero((s[1:] == ENABLED) & (s[:-1] != ENABLED)) + 1:
        assert np.all(s[i - 4 : i] == ALIGNING)
