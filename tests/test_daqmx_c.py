"""hardware/daqmx_c.py, the ctypes calls beside nidaqmx, against stand-ins of the NI-DAQmx C
library with NI's signatures (NIDAQmx.h): a library compiled here with cc when there is one,
and ctypes callbacks (tests/doubles/fake_nidaqmx.FakeCLibrary) always."""

import ctypes
import shutil
import subprocess

import nidaqmx
import nidaqmx._lib
import nidaqmx.errors
import pytest
from doubles.fake_nidaqmx import C_SIGNATURES, FakeNidaqmx

from hardware.daqmx_c import LATE_ERRORS, SIGNATURES, DaqmxC, DaqmxCError, loaded_library

# the prototypes as NIDAQmx.h writes them, with its typedefs (Linux: __CFUNC is empty)
STUB_C = r"""
typedef signed int int32; typedef unsigned int uInt32; typedef uInt32 bool32; typedef double float64;
typedef void *TaskHandle;
static int32 next_status; static bool32 next_late; static float64 last_timeout; static TaskHandle last_task;
static bool32 report_missed, late_to_warnings; static uInt32 warmup = 100;
void stub_next(int32 status, bool32 late) { next_status = status; next_late = late; }
float64 stub_last_timeout(void) { return last_timeout; }
TaskHandle stub_last_task(void) { return last_task; }
uInt32 stub_settings(void) { return report_missed | late_to_warnings << 1 | warmup << 2; }
int32 DAQmxWaitForNextSampleClock(TaskHandle taskHandle, float64 timeout, bool32 *isLate) {
    last_task = taskHandle; last_timeout = timeout; *isLate = next_late; return next_status; }
int32 DAQmxSetRealTimeReportMissedSamp(TaskHandle taskHandle, bool32 data) { report_missed = data; return 0; }
int32 DAQmxSetRealTimeConvLateErrorsToWarnings(TaskHandle taskHandle, bool32 data) { late_to_warnings = data; return 0; }
int32 DAQmxSetRealTimeNumOfWarmupIters(TaskHandle taskHandle, uInt32 data) { warmup = data; return 0; }
int32 DAQmxGetExtendedErrorInfo(char errorString[], uInt32 bufferSize) {
    const char *m = "Some driver error.\n\nTask Name: ppam_pressure"; uInt32 i = 0;
    for (; m[i] && i + 1 < bufferSize; i++) errorString[i] = m[i];
    errorString[i] = 0; return 0; }
"""


@pytest.fixture(scope="module")
def compiled(tmp_path_factory):
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler: the ctypes-callback stand-in covers the signatures")
    d = tmp_path_factory.mktemp("daqmx_stub")
    (d / "stub.c").write_text(STUB_C)
    subprocess.run([cc, "-shared", "-fPIC", "-O0", "-o", str(d / "libstub.so"), str(d / "stub.c")], check=True)
    lib = ctypes.CDLL(str(d / "libstub.so"))
    lib.stub_next.argtypes = [ctypes.c_int32, ctypes.c_uint32]
    lib.stub_last_timeout.restype = ctypes.c_double
    lib.stub_last_task.restype = ctypes.c_void_p
    return lib


def test_against_a_compiled_library_the_wait_passes_handle_and_timeout_and_returns_is_late(compiled):
    c = DaqmxC(compiled)
    compiled.stub_next(0, 0)
    assert c.wait_for_next_sample_clock(ctypes.c_void_p(0x1234), 0.02) is False
    assert compiled.stub_last_timeout() == 0.02 and compiled.stub_last_task() == 0x1234
    compiled.stub_next(209802, 1)  # a late clock as a warning (Convert Late Errors To Warnings on)
    assert c.wait_for_next_sample_clock(7, 0.02) is True
    compiled.stub_next(0, 1)
    assert c.wait_for_next_sample_clock(7, 0.02) is True


@pytest.mark.parametrize("status", sorted(LATE_ERRORS))
def test_against_a_compiled_library_every_late_error_is_late_not_a_failure(compiled, status):
    compiled.stub_next(status, 0)
    assert DaqmxC(compiled).wait_for_next_sample_clock(7, 0.02) is True


def test_against_a_compiled_library_another_error_raises_with_nis_extended_message(compiled):
    compiled.stub_next(-200279, 0)
    with pytest.raises(DaqmxCError, match="Some driver error") as info:
        DaqmxC(compiled).wait_for_next_sample_clock(7, 0.02)
    assert info.value.error_code == -200279


def test_against_a_compiled_library_the_real_time_setters_pass_their_values(compiled):
    c = DaqmxC(compiled)
    c.report_missed_samples(7, True)
    c.convert_late_errors_to_warnings(7, True)
    c.set_warmup_iterations(7, 0)
    assert compiled.stub_settings() == 0b11


def test_the_wrapper_and_the_double_declare_the_same_c_signatures_as_the_header():
    """Both are written from NIDAQmx.h by hand; a difference is a mistake in one of them."""
    assert SIGNATURES.keys() == C_SIGNATURES.keys()
    for name, (restype, argtypes) in SIGNATURES.items():
        want_res, *want_args = C_SIGNATURES[name]
        assert restype is want_res, name
        sizes = [ctypes.sizeof(t) for t in argtypes]
        assert sizes == [ctypes.sizeof(t) for t in want_args], name  # char* and char[] alike: pointers
        assert [t for t in argtypes if t is ctypes.c_double] == [t for t in want_args if t is ctypes.c_double], name


def test_through_c_callbacks_with_nis_signatures_a_late_clock_sets_is_late():
    fake = FakeNidaqmx()
    task = fake.Task("ppam_clocked")
    task.ai_channels.add_ai_voltage_chan("Dev1/ai0")
    task.timing.cfg_samp_clk_timing(500.0, sample_mode=nidaqmx.constants.AcquisitionType.HW_TIMED_SINGLE_POINT)
    c = DaqmxC(fake.c_library)
    c.convert_late_errors_to_warnings(task._handle, True)
    c.set_warmup_iterations(task._handle, 0)
    task.start()
    fake.late["ppam_clocked"] = 1
    assert c.wait_for_next_sample_clock(task._handle, 0.02) is True
    assert c.wait_for_next_sample_clock(task._handle, 0.02) is False
    assert not fake.c_errors
    with pytest.raises(DaqmxCError, match="HWTSP task runs") as info:  # set while running: NI refuses
        c.set_warmup_iterations(task._handle, 0)
    assert info.value.error_code == -200994


def test_the_library_is_the_one_nidaqmx_loaded():
    """Where nidaqmx 1.x keeps it: lib_importer.windll wraps the ctypes library as _library."""
    lib = ctypes.CDLL(None)
    assert nidaqmx._lib.DaqFunctionImporter(lib)._library is lib
    assert isinstance(nidaqmx._lib.lib_importer, nidaqmx._lib.DaqLibImporter)
    with pytest.raises(nidaqmx.errors.DaqNotFoundError):  # no driver on this machine
        loaded_library(nidaqmx)
