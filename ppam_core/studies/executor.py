"""Fan a study's simulations out over whatever executor the caller hands in.

A study never creates processes itself (ppam_core owns no global state); it receives one of
- `None`: run in this process, in order (tests, tiny studies);
- a `concurrent.futures.Executor` (e.g. `ProcessPoolExecutor`);
- a Dask `distributed.Client` (recognised by its `gather` method);
- any `map`-like callable `mapper(fn, iterable) -> iterable` (e.g. builtin `map`).

An executor may also say that a batch is too small to be worth shipping (`runs_inline(n_chunks)`
true): then it runs here, in order. The CLI's pool does that until its workers exist, so a
one-simulation study costs what `ppam simulate` costs instead of a pool start-up.

Tasks are grouped into chunks so that one pickled round trip carries many ~25 ms simulations;
results come back in task order whatever the executor, so a study's output does not depend on
scheduling.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, as_completed
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

T = TypeVar("T")
R = TypeVar("R")

ProgressFn = Callable[[int, int], None]  # (tasks just finished, tasks in this batch)

# Guided chunking: each chunk takes this share of the tasks still unassigned per worker, so the
# first chunks are large (pickling and scheduling, a few ms per chunk, stay negligible) and the
# last ones small (no core waits long for another's last chunk: 235 sweep simulations on 2
# workers are 17 chunks, from 59 down to single ~25 ms simulations).
GUIDED_SHARE = 0.5


@dataclass(frozen=True)
class Batched(Generic[T, R]):
    """A task function that also runs a whole chunk at once, cheaper when the chunk holds a
    multiple of `quantum` tasks: `many(chunk)` equals `[one(item) for item in chunk]` (to rounding).
    map_tasks then cuts its chunks in multiples of `quantum` (e.g. the simulator's lockstep lanes)."""

    one: Callable[[T], R]
    many: Callable[[Sequence[T]], list[R]]
    quantum: int

    def __call__(self, item: T) -> R:
        return self.one(item)


def _run_chunk(fn: Callable[[T], R], chunk: Sequence[T]) -> list[R]:
    if isinstance(fn, Batched) and len(chunk) > 1:
        return fn.many(chunk)
    return [fn(item) for item in chunk]


def worker_count(executor: Any) -> int:
    """How many tasks the executor can run at once (1 when it cannot tell)."""
    if executor is None:
        return 1
    workers = getattr(executor, "_max_workers", None)  # concurrent.futures pools
    if isinstance(workers, int) and workers > 0:
        return workers
    ncores = getattr(executor, "nthreads", None)  # distributed.Client: {worker: threads}
    if callable(ncores):
        try:
            return max(1, sum(ncores().values()))
        except Exception:  # a client that cannot reach its scheduler fails later, with its own error
            return 1
    return 1


def chunked(items: Sequence[T], sizes: Sequence[int]) -> list[list[T]]:
    """`items` cut into consecutive pieces of the given sizes (which add up to len(items))."""
    out, start = [], 0
    for size in sizes:
        out.append(list(items[start:start + size]))
        start += size
    return out


def guided_chunk_sizes(n_tasks: int, workers: int, quantum: int = 1) -> list[int]:
    """Each chunk GUIDED_SHARE of what is left per worker, rounded up to a multiple of `quantum`."""
    sizes, left = [], n_tasks
    while left > 0:
        size = min(left, quantum * max(1, math.ceil(GUIDED_SHARE * left / workers / quantum)))
        sizes.append(size)
        left -= size
    return sizes


def map_tasks(
    executor: Any,
    fn: Callable[[T], R],
    items: Sequence[T],
    progress: ProgressFn | None = None,
    chunk_size: int | None = None,
) -> list[R]:
    """[fn(item) for item in items], computed on `executor`, in the order of `items`.

    `fn` must be a module-level function (picklable by reference) so that worker processes and
    Dask workers import it; numba kernels then load from the on-disk cache instead of compiling.
    """
    items = list(items)
    if not items:
        return []
    if chunk_size:
        sizes = [min(chunk_size, len(items) - i) for i in range(0, len(items), chunk_size)]
    else:
        sizes = guided_chunk_sizes(len(items), worker_count(executor), fn.quantum if isinstance(fn, Batched) else 1)
    chunks = chunked(items, sizes)
    total = len(items)

    def report(n_done: int) -> None:
        if progress is not None:
            progress(n_done, total)

    results: list[list[R] | None] = [None] * len(chunks)
    report(0)  # announce the batch size before the first (possibly slow) chunk returns

    runs_inline = getattr(executor, "runs_inline", None)
    if executor is None or (callable(runs_inline) and runs_inline(len(chunks))):
        for i, chunk in enumerate(chunks):
            results[i] = _run_chunk(fn, chunk)
            report(len(chunk))
    elif hasattr(executor, "gather") and hasattr(executor, "submit"):
        from distributed import as_completed as dask_as_completed

        # pure=False: identical chunks (e.g. repeated configs) must still each run and return.
        futures = [executor.submit(_run_chunk, fn, chunk, pure=False) for chunk in chunks]
        index = {f.key: i for i, f in enumerate(futures)}
        for future in dask_as_completed(futures):
            i = index[future.key]
            results[i] = future.result()
            report(len(chunks[i]))
    elif isinstance(executor, Executor):
        futures = {executor.submit(_run_chunk, fn, chunk): i for i, chunk in enumerate(chunks)}
        try:
            for future in as_completed(futures):
                i = futures[future]
                results[i] = future.result()
                report(len(chunks[i]))
        except BaseException:
            for future in futures:  # a failed or cancelled batch leaves no work queued on a pool that lives on
                future.cancel()
            raise
    elif callable(executor):
        for i, out in enumerate(executor(_ChunkRunner(fn), chunks)):
            results[i] = list(out)
            report(len(chunks[i]))
    else:
        raise TypeError(f"executor must be None, a concurrent.futures Executor, a dask Client or a map function, "
                        f"got {type(executor).__name__}")
    return [r for chunk_results in results for r in (chunk_results or [])]


class _ChunkRunner:
    """`_run_chunk` with `fn` bound, picklable for map functions that ship work to processes."""

    def __init__(self, fn: Callable[[Any], Any]):
        self.fn = fn

    def __call__(self, chunk: Sequence[Any]) -> list[Any]:
        return _run_chunk(self.fn, chunk)
