"""Identification speed: 5 parameters (m1, friction, n, dead volume, the weak valve's
C) from one 10 s record <= 60 s wall on 2 cores, the replays on the command's persistent worker
pool (forked once, kept for every solver iteration). Run with `make bench`; the figures go to
docs/performance.md. Under `make test` it is skipped (CPU that checks nothing the
identification tests do not)."""

import os
import resource
import time

import pytest
from truth_records import TRUTH, as_record, measured_rows

from ppam_core.identification.fit import identify
from ppam_core.identification.menu import parse_keys
from server.cli.executors import worker_pool

KEYS = ("model.pendulum.m1_kg,model.pendulum.friction_nms,model.pneumatics.polytropic_n,"
        "model.pneumatics.dead_volume_ml,model.pneumatics.valve_c_scale[2]")


def _cpu_s() -> float:  # this process and its (joined) workers: a figure a loaded machine does not inflate
    return sum(resource.getrusage(who).ru_utime for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))


def test_bench_identify_5_parameters_from_a_10_s_run(benchmark, figure):
    if benchmark.disabled:
        pytest.skip("a timing figure: measured by `make bench` only")
    cfg, rows = measured_rows(["run.duration_s=10", "energy.start_s=2", "sensors.ideal=false"], TRUTH)
    rec = as_record("tracking 10 s", cfg, rows)
    load = os.getloadavg()[0]

    def once():
        with worker_pool(2) as pool:
            return identify([rec], parse_keys(KEYS), cfg, executor=pool)

    t0, c0 = time.perf_counter(), _cpu_s()
    result = benchmark.pedantic(once, rounds=1, iterations=1)  # once: a minute of CPU on a shared host
    wall_s, cpu_s = time.perf_counter() - t0, _cpu_s() - c0
    values = {p.key: p.value for p in result.parameters}
    assert abs(values["model.pneumatics.polytropic_n"] - 1.25) < 0.05  # it did identify
    figure("identify 5 parameters from one 10 s run, 2 workers (wall)", wall_s, "s", at_most=60)
    figure("same: CPU of this process and its workers", cpu_s, "s")
    figure("same: replays of the 10 s record", result.evaluations, "")
    figure("same: host load average (1 min) before", load, "")
