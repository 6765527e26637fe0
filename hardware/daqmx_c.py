"""The few NI-DAQmx C functions the card path needs that `nidaqmx` 1.x does not expose, called
through ctypes on the library `nidaqmx` has loaded (the same process-wide handle, so the task
handles of its Tasks are valid here).

Signatures from NIDAQmx.h (TaskHandle = void*, bool32 = uInt32, float64 = double, every
function returns an int32 status: 0 success, < 0 error, > 0 warning):

    int32 DAQmxWaitForNextSampleClock(TaskHandle taskHandle, float64 timeout, bool32 *isLate);
    int32 DAQmxSetRealTimeReportMissedSamp(TaskHandle taskHandle, bool32 data);
    int32 DAQmxSetRealTimeConvLateErrorsToWarnings(TaskHandle taskHandle, bool32 data);
    int32 DAQmxSetRealTimeNumOfWarmupIters(TaskHandle taskHandle, uInt32 data);
    int32 DAQmxGetExtendedErrorInfo(char errorString[], uInt32 bufferSize);

What the header says they do: Wait For Next Sample Clock blocks until the task's next sample
clock and sets isLate when one or more clocks were missed since the previous call. Report
Missed Samples makes a *read* report lateness (it does not affect the wait). Convert Late
Errors To Warnings turns the wait's and the reads' late errors into warnings. No late error or
warning at all is returned during the first Number Of Warmup Iterations (100 by default).
"""

from __future__ import annotations

import ctypes
from types import ModuleType
from typing import Any

TaskHandle = ctypes.c_void_p
bool32 = ctypes.c_uint32
int32 = ctypes.c_int32
uInt32 = ctypes.c_uint32
float64 = ctypes.c_double

# DAQmx status codes that say "this call came after the sample clock it was for" (NIDAQmx.h):
# a hardware-timed read (-209800) or write (-209801) that did not complete before the next
# clock, the wait that saw one (-209802) or three or more (-209803) missed clocks, a wait or
# read that saw three or more (-201027), a read not complete before three clock edges (-200843);
# and the first three as warnings (+) when Convert Late Errors To Warnings is on.
LATE_ERRORS = frozenset({-209800, -209801, -209802, -209803, -201027, -200843})
LATE_WARNINGS = frozenset({209800, 209801, 209802})
LATE_CODES = LATE_ERRORS | LATE_WARNINGS

SIGNATURES: dict[str, tuple[type, list[type]]] = {
    "DAQmxWaitForNextSampleClock": (int32, [TaskHandle, float64, ctypes.POINTER(bool32)]),
    "DAQmxSetRealTimeReportMissedSamp": (int32, [TaskHandle, bool32]),
    "DAQmxSetRealTimeConvLateErrorsToWarnings": (int32, [TaskHandle, bool32]),
    "DAQmxSetRealTimeNumOfWarmupIters": (int32, [TaskHandle, uInt32]),
    "DAQmxGetExtendedErrorInfo": (int32, [ctypes.c_char_p, uInt32]),
}
ERROR_INFO_BYTES = 2048


class DaqmxCError(RuntimeError):
    """A negative DAQmx status from one of these calls, with NI's extended error text."""

    def __init__(self, message: str, error_code: int):
        super().__init__(message)
        self.error_code = error_code


def loaded_library(nidaqmx_module: ModuleType | Any) -> Any:
    """The ctypes library object `nidaqmx` loaded (its lib_importer wraps it; the wrapper's
    attribute access hands out nidaqmx's own function objects, whose argtypes it sets, so we
    take fresh function pointers from the library itself). Raises nidaqmx's DaqNotFoundError
    without NI's driver."""
    return nidaqmx_module._lib.lib_importer.windll._library


def _bind(library: Any, name: str) -> Any:
    fn = library[name]  # a new function pointer: nidaqmx's objects keep their own argtypes
    fn.restype, fn.argtypes = SIGNATURES[name]
    return fn


class DaqmxC:
    """The real-time calls on one library. Not thread-safe per instance: the loop thread waits."""

    def __init__(self, library: Any):
        self._wait = _bind(library, "DAQmxWaitForNextSampleClock")
        self._report_missed = _bind(library, "DAQmxSetRealTimeReportMissedSamp")
        self._convert_late = _bind(library, "DAQmxSetRealTimeConvLateErrorsToWarnings")
        self._warmup = _bind(library, "DAQmxSetRealTimeNumOfWarmupIters")
        self._error_info = _bind(library, "DAQmxGetExtendedErrorInfo")
        self._is_late = bool32(0)
        self._is_late_ref = ctypes.byref(self._is_late)  # made once: the wait runs every tick

    def _raise_if_error(self, status: int) -> None:
        if status < 0:
            buf = ctypes.create_string_buffer(ERROR_INFO_BYTES)
            self._error_info(buf, ERROR_INFO_BYTES)
            text = buf.value.decode("utf-8", errors="replace").strip() or "NI-DAQmx error"
            raise DaqmxCError(text, status)

    def wait_for_next_sample_clock(self, task_handle: Any, timeout_s: float) -> bool:
        """Block until the task's next sample clock; True when one or more clocks were missed
        since the previous wait (isLate, or a late status: both count, whichever the driver
        gives with the task's Convert Late Errors To Warnings)."""
        self._is_late.value = 0
        status = self._wait(task_handle, timeout_s, self._is_late_ref)
        if status in LATE_CODES:
            return True
        self._raise_if_error(status)
        return bool(self._is_late.value)

    def report_missed_samples(self, task_handle: Any, on: bool) -> None:
        self._raise_if_error(self._report_missed(task_handle, int(on)))

    def convert_late_errors_to_warnings(self, task_handle: Any, on: bool) -> None:
        self._raise_if_error(self._convert_late(task_handle, int(on)))

    def set_warmup_iterations(self, task_handle: Any, n: int) -> None:
        self._raise_if_error(self._warmup(task_handle, n))
