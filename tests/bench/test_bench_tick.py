"""The compiled tick's allocation figure: memory blocks a tick leaves allocated, over 1000 ticks
of a run and of a valve test on the simulated rig (tracemalloc, as tests/test_tick.py counts
them; target 0 per tick). Its compute and calls per tick: test_bench_rig.py.
docs/performance.md ("Real-time loop")."""

import pytest
from test_tick import FIRST, LAST, a_run, a_valve_test, blocks_allocated_between_the_marks


@pytest.mark.parametrize(("procedure", "what"), [(a_run, "run"), (a_valve_test, "valve test")],
                         ids=["run", "valve test"])
def test_bench_allocations_per_tick(figure, procedure, what):
    per_tick = blocks_allocated_between_the_marks(procedure) / (LAST - FIRST)
    # a few scalars alive at one mark and not the other round to 0 per tick
    figure(f"{what} on the simulated rig, 1000 ticks: blocks allocated per tick", round(per_tick, 2), "", at_most=0)
