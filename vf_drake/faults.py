"""Fault codes of the teleoperation chain and the layout of the station's status vector.

Layer 0 (no pydrake): the one home of the codes that the hardware I/O (FRI remote, HAPTIC/1
endpoint), the stations and the teleoperation supervisor exchange. A fault code is a small
integer so that it travels through a Drake vector port and a shared-memory slot unchanged.

The station (simulated and hardware alike) exports `lwr.status`, a vector laid out as
`STATUS_FIELDS`; the simulated station reports command mode, perfect quality, no fault, every
cycle answered and a fresh device. The supervisor disengages on any status that is not good
(`status_fault`).
"""

from __future__ import annotations

import enum

import numpy as np


class FaultCode(enum.IntEnum):
    """Why the chain left ENABLED. 0 is no fault; every other code latches FAULT until cleared."""

    NONE = 0
    KRC_TIMEOUT = 1  # no valid KRC measurement for longer than the fault timeout (250 ms)
    FRI_NOT_COMMAND = 2  # the KRC left command mode while engaged
    FRI_QUALITY = 3  # FRI communication quality below GOOD
    BAD_MEASUREMENT = 4  # a measurement failed validation (non-finite, limits, step, cycle)
    COMMAND_REJECTED = 5  # the final check of the command on the wire failed; last good repeated
    COMMAND_STALE = 6  # no fresh command from the diagram for longer than the fault timeout
    DEVICE_TIMEOUT = 7  # no valid haptic-device packet within its timeout
    BAD_DEVICE_PACKET = 8  # a device packet failed validation (non-finite, workspace, buttons)
    IO_PROCESS = 9  # the real-time I/O process died or stopped answering
    GUARD = 10  # the guard on the final joint command refused it (non-finite input, limits)
    IK = 11  # the inverse kinematics could not follow the reference
    OPERATOR = 12  # raised by the operator or a user call


FAULT_REASONS: dict[FaultCode, str] = {
    FaultCode.NONE: "no fault",
    FaultCode.KRC_TIMEOUT: "no valid KRC measurement within the fault timeout",
    FaultCode.FRI_NOT_COMMAND: "the KRC left FRI command mode",
    FaultCode.FRI_QUALITY: "FRI communication quality below GOOD",
    FaultCode.BAD_MEASUREMENT: "a KRC measurement failed validation",
    FaultCode.COMMAND_REJECTED: "the command on the wire failed its final check",
    FaultCode.COMMAND_STALE: "no fresh command from the diagram within the fault timeout",
    FaultCode.DEVICE_TIMEOUT: "no valid haptic-device packet within its timeout",
    FaultCode.BAD_DEVICE_PACKET: "a haptic-device packet failed validation",
    FaultCode.IO_PROCESS: "the real-time I/O process stopped",
    FaultCode.GUARD: "the joint command guard refused the command",
    FaultCode.IK: "the inverse kinematics could not follow the reference",
    FaultCode.OPERATOR: "fault raised by the operator",
}


def fault_name(code: int) -> str:
    """The name of a fault code (an unknown code as its number, never an exception)."""
    code = int(code)
    return FaultCode(code).name if code in FaultCode._value2member_map_ else str(code)


def fault_reason(code: int) -> str:
    """The text of a fault code (an unknown code is named as such, never an exception)."""
    try:
        return FAULT_REASONS[FaultCode(int(code))]
    except ValueError:
        return f"unknown fault code {int(code)}"


# lwr.status: one vector, these fields in this order.
STATUS_FIELDS = ("fri_state", "fri_quality", "fault_code", "answer_rate", "device_age")
STATUS_SIZE = len(STATUS_FIELDS)
FRI_STATE, FRI_QUALITY, FAULT_CODE, ANSWER_RATE, DEVICE_AGE = range(STATUS_SIZE)

# Values of fri_state and fri_quality (FRI 1.0's interface state and quality; see hardware/fri.py:
# OK is called GOOD here). The hardware station reports OFF while no valid KRC measurement is
# fresh, and INVALID quality as UNACCEPTABLE.
FRI_STATE_OFF, FRI_STATE_MONITOR, FRI_STATE_COMMAND = 0, 1, 2
FRI_QUALITY_UNACCEPTABLE, FRI_QUALITY_BAD, FRI_QUALITY_GOOD, FRI_QUALITY_PERFECT = 0, 1, 2, 3

DEVICE_TIMEOUT_S = 0.05  # a device packet older than this is a device timeout (the default)

SIMULATED_STATUS = np.array(
    [FRI_STATE_COMMAND, FRI_QUALITY_PERFECT, FaultCode.NONE, 1.0, 0.0], dtype=float
)


def status_fault(status, device_timeout: float = DEVICE_TIMEOUT_S) -> FaultCode:
    """The fault a station status vector implies (FaultCode.NONE when it is good to engage); a
    device packet older than `device_timeout` [s] is a device timeout (the hardware's configured
    one, `vf-drake hardware --device-timeout-ms`)."""
    s = np.asarray(status, dtype=float)
    if s.shape != (STATUS_SIZE,) or not np.all(np.isfinite(s)):
        return FaultCode.IO_PROCESS
    if int(s[FAULT_CODE]) != FaultCode.NONE:
        code = int(s[FAULT_CODE])
        return FaultCode(code) if code in FaultCode._value2member_map_ else FaultCode.IO_PROCESS
    if int(s[FRI_STATE]) != FRI_STATE_COMMAND:
        return FaultCode.FRI_NOT_COMMAND
    if int(s[FRI_QUALITY]) < FRI_QUALITY_GOOD:
        return FaultCode.FRI_QUALITY
    if s[DEVICE_AGE] > device_timeout:
        return FaultCode.DEVICE_TIMEOUT
    return FaultCode.NONE
