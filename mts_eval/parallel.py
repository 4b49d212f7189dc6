"""One executor for every batch (replay, sweep, the simulator and its calibration): a
function over tasks in processes, or on Dask distributed, results in task order, with a
progress callback after each finished task."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from typing import Any

from mts_eval.errors import MtsError

Progress = Callable[[int, int], None]  # (tasks done, tasks in all)


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity): the commands' default number
    of worker processes."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def parallel_map(
    fn: Callable[[Any], Any],
    tasks: list[Any],
    jobs: int = 1,
    dask: str | None = None,
    progress: Progress | None = None,
) -> list[Any]:
    """``fn`` over ``tasks``: in this process (``jobs`` 1), in ``jobs`` processes, or with
    ``dask`` (a scheduler address, or "local" for a local cluster of ``jobs`` worker
    processes) on Dask distributed."""
    if dask:
        results: Iterator[Any] = _dask_map(fn, tasks, jobs, dask)
        return _collect(results, len(tasks), progress)
    if jobs <= 1 or len(tasks) <= 1:
        return _collect(map(fn, tasks), len(tasks), progress)
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=min(jobs, len(tasks))) as pool:
        return _collect(pool.map(fn, tasks, chunksize=1), len(tasks), progress)


def _collect(results: Iterator[Any], total: int, progress: Progress | None) -> list[Any]:
    out = []
    for r in results:
        out.append(r)
        if progress is not None:
            progress(len(out), total)
    return out


def _dask_map(fn: Callable[[Any], Any], tasks: list[Any], jobs: int, address: str) -> Iterator[Any]:
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise MtsError("Dask distributed is not installed: pip install 'mts-eval[dask]'") from None
    if address == "local":
        with (
            LocalCluster(
                n_workers=max(jobs, 1), threads_per_worker=1, processes=True, dashboard_address=None
            ) as cluster,
            Client(cluster) as client,
        ):
            yield from client.gather(client.map(fn, tasks, pure=False))
        return
    try:
        client = Client(address, timeout=10)
    except OSError as err:
        raise MtsError(f"Dask scheduler {address}: {err}") from None
    with client:
        yield from client.gather(client.map(fn, tasks, pure=False))
