"""Identification speed (issue 12): 5 parameters (m1, friction, n, dead volume, the weak valve's
C) from one 10 s record <= 60 s wall on 2 cores,
replays in parallel over the command's worker pool. Run with `make bench`; the figure goes to
docs/performance.md. Under `make test` it is skipped (a minute of CPU that checks nothing the
identification tests do not)."""

import json
import resource
import time

import pytest
from truth_records import TRUTH, as_record, measured_rows

from ppam_core.identification.fit import identify
from ppam_core.identification.menu import parse_keys
from server.cli.executors import WorkerPool

TARGET_S = 60.0
KEYS = ("model.pendulum.m1_kg,model.pendulum.friction_nms,model.pneumatics.polytropic_n,"
        "model.pneumatics.dead_volume_ml,model.pneumatics.valve_c_scale[2]")


def test_bench_identify_5_parameters_from_a_10_s_run(benchmark):
    if benchmark.disabled:
        pytest.skip("a timing figure: measured by `make bench` only")
    cfg, rows = measured_rows(["run.duration_s=10", "energy.start_s=2", "sensors.ideal=false"], TRUTH)
    rec = as_record("tracking 10 s", cfg, rows)
    walls = []

    cpu = []

    def cpu_s() -> float:  # this process and its (joined) workers: a figure a loaded machine does not inflate
        return sum(resource.getrusage(who).ru_utime for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))

    def once():
        t0, c0 = time.perf_counter(), cpu_s()
        with WorkerPool(2) as pool:
            result = identify([rec], parse_keys(KEYS), cfg, executor=pool)
        walls.append(time.perf_counter() - t0)
        cpu.append(cpu_s() - c0)
        return result

    result = benchmark.pedantic(once, rounds=1, iterations=1)
    figures = {"wall_s": walls[0], "cpu_s": cpu[0], "evaluations": result.evaluations,
               "values": {p.key: p.value for p in result.parameters}}
    print(json.dumps(figures))
    assert walls[0] <= TARGET_S, f"identification took {walls[0]:.1f} s wall"
