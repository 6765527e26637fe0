"""Recovery times after process faults: the scenarios of tests/test_service_faults.py and
tests/test_faults_processes.py (which assert what must hold on any host), timed here against
the bounds of docs/reliability.md."""

from test_faults_processes import kill_9_of_the_controller_mid_run as kill_controller_process
from test_faults_processes import sigkill_of_the_owning_process
from test_service_faults import kill_9_of_the_controller_mid_run as kill_controller_service
from test_service_faults import kill_9_of_the_web_process_mid_run_then_restart


def test_bench_kill_9_of_the_controller_under_ppam_serve(tmp_path, figure):
    f = kill_controller_service(tmp_path)
    figure("serve: kill -9 controller -> new controller in health", f["restart_s"], "s")
    figure("serve: kill -9 controller -> data lost (run time)", f["lost_s"] * 1e3, "ms", at_most=200)


def test_bench_kill_9_of_the_web_process(tmp_path, figure):
    f = kill_9_of_the_web_process_mid_run_then_restart(tmp_path)
    figure("serve: kill -9 web -> run stored aborted", f["aborted_s"], "s", at_most=1.0)
    figure("serve: kill -9 web -> controller exited", f["controller_exited_s"], "s", at_most=1.5)


def test_bench_kill_9_of_the_controller_process(tmp_path, figure):
    f = kill_controller_process(tmp_path)
    figure("RigClient: kill -9 controller -> data lost (run time)", f["loss_s"] * 1e3, "ms", at_most=100)


def test_bench_death_of_the_owning_process(tmp_path, figure):
    f = sigkill_of_the_owning_process(tmp_path)
    figure("RigClient: owner killed -> run ended (run time)", f["run_time_to_end_s"] * 1e3, "ms", at_most=1000)
    figure("RigClient: owner killed -> stored aborted (wall)", f["wall_to_aborted_s"], "s", at_most=1.0)
