"""The GIL and the kernels: a kernel that runs a whole simulation or replay lets the other threads
of its process run (in the web process: the event loop, whose beats the rig's deadman watches, so
a comparison with the simulation of a long run must not stop them for seconds), and the rig's
per-tick kernels keep it (a tick must not hand the GIL to another thread halfway)."""

from __future__ import annotations

import ast
import inspect
import sys
import textwrap
import threading
import time

from ppam_core import simulate as sim
from ppam_core.config import load_config
from ppam_core.gating import gate_signals
from ppam_core.identification.replay import replay_kernel
from ppam_core.lockstep import simulate_lanes_kernel
from ppam_core.sim_plant import sim_write_kernel
from ppam_core.tick import experiment_record, experiment_tick
from ppam_core.valve_model import accumulate_estimated_flows

WHOLE_RUN = (sim.simulate_kernel, simulate_lanes_kernel, replay_kernel)
PER_TICK = (experiment_tick, experiment_record, sim_write_kernel, gate_signals, accumulate_estimated_flows)


def test_whole_run_kernels_let_go_of_the_gil_and_the_ticks_kernels_keep_it() -> None:
    assert [k.__name__ for k in WHOLE_RUN if not k.targetoptions.get("nogil")] == []
    assert [k.__name__ for k in PER_TICK if k.targetoptions.get("nogil")] == []


def _lines_of_the_call(function, callee: str) -> range:
    """The source lines of `function`'s call of `callee` (a frame inside the call sits on one)."""
    source = textwrap.dedent(inspect.getsource(function))
    first = function.__code__.co_firstlineno
    call = next(n for n in ast.walk(ast.parse(source))
                if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id == callee)
    return range(first + call.lineno - 1, first + call.end_lineno)


def test_a_long_simulation_lets_the_other_threads_of_its_process_run_meanwhile() -> None:
    cfg = load_config(sets=["run.duration_s=60"])
    sim.simulate(load_config(sets=["run.duration_s=3"]))  # loaded before, not compiled during
    inside = _lines_of_the_call(sim.simulate_prepared, "simulate_kernel")
    worker = threading.Thread(target=sim.simulate, args=(cfg,))
    seen_inside = 0
    worker.start()
    # This thread looks at the worker's frame whenever it gets the GIL: a kernel that held it would
    # let it look only before the call and after it returned.
    while worker.is_alive():
        frame = sys._current_frames().get(worker.ident)
        if frame is not None and frame.f_code is sim.simulate_prepared.__code__ and frame.f_lineno in inside:
            seen_inside += 1
        time.sleep(0.002)
    worker.join()
    assert seen_inside >= 3
