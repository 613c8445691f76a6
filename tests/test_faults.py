"""The fault codes and the station status vector (vf_drake/faults.py)."""

import numpy as np

from vf_drake.faults import (
    DEVICE_AGE,
    FAULT_CODE,
    FRI_QUALITY,
    FRI_STATE,
    SIMULATED_STATUS,
    FaultCode,
    fault_reason,
    status_fault,
)


def test_simulated_status_is_good():
    assert status_fault(SIMULATED_STATUS) == FaultCode.NONE


def test_each_bad_field_is_its_fault():
    for index, value, code in (
        (FRI_STATE, 1, FaultCode.FRI_NOT_COMMAND),
        (FRI_QUALITY, 1, FaultCode.FRI_QUALITY),
        (FAULT_CODE, FaultCode.KRC_TIMEOUT, FaultCode.KRC_TIMEOUT),
        (DEVICE_AGE, 0.2, FaultCode.DEVICE_TIMEOUT),
    ):
        s = SIMULATED_STATUS.copy()
        s[index] = value
        assert status_fault(s) == code


def test_malformed_status_is_a_fault_not_an_exception():
    assert status_fault([np.nan] * 5) == FaultCode.IO_PROCESS
    assert status_fault([2, 3]) == FaultCode.IO_PROCESS
    s = SIMULATED_STATUS.copy()
    s[FAULT_CODE] = 999
    assert status_fault(s) == FaultCode.IO_PROCESS
    assert "unknown" in fault_reason(999)
    assert all(fault_reason(c) for c in FaultCode)
