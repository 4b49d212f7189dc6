"""One executor for every batch (replay, sweep, the simulator and its calibration): a
function over tasks in processes, or on Dask distributed, results in task order, with a
progress callback after each finished task."""

from __future__ import annotations

import os
import signal
from collections.abc import Callable, Iterator
from typing import Any, NoReturn

from mts_eval.errors import MtsError

Progress = Callable[[int, int], None]  # (tasks done, tasks in all)
Said = Callable[[str], None]  # told a line for the user (tasks run again)


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity): the commands' default number
    of worker processes."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def worker_threads(jobs: int, tasks: int, dask: str | None) -> int:
    """The commands' default threads per worker process: the usable cores shared among
    the processes a run of ``tasks`` tasks on ``jobs`` processes keeps busy (a one-trial
    replay segments on every core; ``--jobs`` equal to the cores, on one thread each);
    one on Dask, whose workers may share a machine."""
    return 1 if dask else max(1, usable_cores() // max(1, min(jobs, tasks)))


Died = Callable[[Any, str], Any]  # (task, why its process died) -> the task's result


def parallel_map(
    fn: Callable[[Any], Any],
    tasks: list[Any],
    jobs: int = 1,
    dask: str | None = None,
    progress: Progress | None = None,
    died: Died | None = None,
    said: Said | None = None,
) -> list[Any]:
    """``fn`` over ``tasks``: in this process (``jobs`` 1), in ``jobs`` processes, or with
    ``dask`` (a scheduler address, or "local" for a local cluster of ``jobs`` worker
    processes) on Dask distributed.

    A worker process that dies (killed for want of memory, a crash in a native library)
    takes no other task with it: the task it ran gives ``died(task, why)`` as its result
    and the others go on; without ``died`` it is an MtsError naming why. ``said`` is told
    each time tasks were run again so (their results are the same; the machine may be
    short of memory)."""
    if dask:
        results: Iterator[Any] = _dask_map(fn, tasks, jobs, dask, died)
        return _collect(results, len(tasks), progress)
    if jobs <= 1 or len(tasks) <= 1:
        return _collect(map(fn, tasks), len(tasks), progress)
    return _pool_map(fn, tasks, jobs, progress, died, said)


def _collect(results: Iterator[Any], total: int, progress: Progress | None) -> list[Any]:
    out = []
    for r in results:
        out.append(r)
        if progress is not None:
            progress(len(out), total)
    return out


def _pool_map(
    fn: Callable[[Any], Any],
    tasks: list[Any],
    jobs: int,
    progress: Progress | None,
    died: Died | None,
    said: Said | None,
) -> list[Any]:
    """``parallel_map`` on a process pool. When a worker dies the pool breaks and every
    unfinished task with it; the pool hands tasks out in order, so the one that died is
    among the first 2 jobs + 1 unfinished (those running or queued for a worker): each of
    these runs alone in a process of its own (``_alone``), the rest on a new pool."""
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    results: list[Any] = [None] * len(tasks)
    todo, done = list(range(len(tasks))), 0

    def finished(i: int, result: Any) -> None:
        nonlocal done
        results[i], done = result, done + 1
        if progress is not None:
            progress(done, len(tasks))

    while todo:
        with ProcessPoolExecutor(min(jobs, len(todo)), initializer=_worker_start) as pool:
            futures = [(i, pool.submit(_run_task, fn, tasks[i])) for i in todo]
            broken = []
            try:
                for i, fut in futures:
                    try:
                        finished(i, _result(fut, pool))
                    except BrokenProcessPool:
                        broken.append(i)
            except BaseException:  # Ctrl-C, SIGTERM, a task's error: run nothing more
                pool.shutdown(cancel_futures=True)
                raise
        suspects, todo = broken[: 2 * jobs + 1], broken[2 * jobs + 1 :]
        if broken and said is not None:
            said(
                f"a worker process died with {len(broken)} task(s) unfinished: they were "
                f"run again, {len(suspects)} of them each in a process of its own"
            )
        for i in suspects:
            finished(i, _alone(fn, tasks[i], died))
    return results


def _result(fut: Any, pool: Any, poll_s: float = 1.0) -> Any:
    """``fut.result()``, or BrokenProcessPool where the pool's manager thread has ended
    and left the future unsettled: on CPython 3.11 a pool that lost a worker once did so,
    and the suite waited 25 minutes on a result that could not come."""
    from concurrent.futures.process import BrokenProcessPool

    while True:
        try:
            return fut.result(timeout=poll_s)
        except TimeoutError:
            manager = getattr(pool, "_executor_manager_thread", None)
            if manager is not None and not manager.is_alive() and not fut.done():
                raise BrokenProcessPool("the pool ended without this task's result") from None


def _alone(fn: Callable[[Any], Any], task: Any, died: Died | None) -> Any:
    """``fn(task)`` in a process of its own; ``died(task, why)`` if that process dies."""
    try:
        return in_own_process(fn, task)
    except ProcessDiedError as err:
        why = _death(err.exitcode)
        if died is None:
            raise MtsError(f"a worker process died ({why})") from None
        return died(task, why)


class ProcessDiedError(Exception):
    """``in_own_process``'s child ended without a result (``exitcode``: its exit status,
    or minus the signal that killed it)."""

    def __init__(self, exitcode: int | None) -> None:
        super().__init__(f"process ended with exit code {exitcode}")
        self.exitcode = exitcode


def in_own_process(fn: Callable[[Any], Any], arg: Any) -> Any:
    """``fn(arg)`` in a child process, so that a crash in native code (a segfault, the
    out-of-memory killer) ends only the child: ProcessDiedError. An exception ``fn`` raises is
    raised here; an interrupt here ends the child. Inside a daemonic process, which may
    not start children, ``fn`` runs in place."""
    import multiprocessing

    if multiprocessing.current_process().daemon:
        return fn(arg)
    ctx = multiprocessing.get_context()
    receive, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_send, args=(fn, arg, send))
    proc.start()
    send.close()
    try:
        ok, value = receive.recv()
    except EOFError:  # it died before it could answer
        proc.join()
        raise ProcessDiedError(proc.exitcode) from None
    except BaseException:  # interrupted: the child is not waited for
        proc.terminate()
        proc.join()
        raise
    finally:
        receive.close()
    proc.join()
    if not ok:
        raise value
    return value


def _send(fn: Callable[[Any], Any], arg: Any, conn: Any) -> None:
    """``in_own_process``'s child: fn's result, or the exception it raised, through
    ``conn`` (its crash is reported by the parent, in one line: no fault handler dump)."""
    import faulthandler

    faulthandler.disable()
    _worker_start()
    try:
        out = (True, _run_task(fn, arg))
    except Exception as err:  # noqa: BLE001 - re-raised in the parent
        out = (False, err)
    conn.send(out)
    conn.close()


class _Ended(BaseException):
    """SIGTERM or SIGINT in a worker process, raised in its task so that the task
    unwinds."""


_task_running = False  # a worker process's state (``_run_task``)
_ending = 0  # the signal a worker process is unwinding for (``_on_signal``)


def _worker_start() -> None:
    """A worker process ends on SIGTERM or SIGINT: sent by its pool (which ends the other
    workers of a pool one of them broke), or to the whole process group (Ctrl-C,
    ``timeout``, a batch system). Its running task unwinds first, so that its temporary
    files are removed; an idle worker ends at once. The CLI's SIGTERM handler, inherited
    by the fork, made SIGTERM a KeyboardInterrupt that the task gave back as its result
    (the batch stopped as on Ctrl-C) and after which the worker lived on (on Python 3.12 a
    broken pool then waited for it forever); an idle worker printed a traceback."""
    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)


def _on_signal(signum: int, frame: Any) -> None:
    global _ending
    if _ending:  # already unwinding
        return
    if _task_running:
        _ending = signum
        raise _Ended
    _end_by(signum)


def _run_task(fn: Callable[[Any], Any], task: Any) -> Any:
    """``fn(task)`` in a worker process, which ends once it has unwound on a signal."""
    global _task_running
    try:
        _task_running = True
        return fn(task)
    except _Ended:
        _end_by(_ending)
    finally:
        _task_running = False


def _end_by(signum: int) -> NoReturn:
    """End this process as ``signum`` does by default: its parent sees it killed by it.
    (Raised in this thread, the signal ends the process before ``raise_signal`` returns;
    sent to the process, another thread could take it a moment later.)"""
    signal.signal(signum, signal.SIG_DFL)
    signal.raise_signal(signum)
    os._exit(128 + signum)  # not reached: the signal has ended the process


def _death(exitcode: int | None) -> str:
    """Why a process ended without its result: its signal or exit status."""
    if exitcode is not None and exitcode < 0:
        name = signal.Signals(-exitcode).name
        memory = " (the kernel's out-of-memory killer sends it)" if name == "SIGKILL" else ""
        return f"its process was killed by {name}{memory}"
    return f"its process exited with status {exitcode} before it gave a result"


def _dask_map(
    fn: Callable[[Any], Any], tasks: list[Any], jobs: int, address: str, died: Died | None
) -> Iterator[Any]:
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
            yield from _dask_results(client, fn, tasks, died)
        return
    try:
        client = Client(address, timeout=10)
    except OSError as err:
        raise MtsError(f"Dask scheduler {address}: {err}") from None
    with client:
        yield from _dask_results(client, fn, tasks, died)


def _dask_results(
    client: Any, fn: Callable[[Any], Any], tasks: list[Any], died: Died | None
) -> Iterator[Any]:
    """The tasks' results in order; a task whose workers died (Dask gives it to another
    worker until ``distributed.scheduler.allowed-failures`` have) is ``died``'s."""
    from distributed import KilledWorker

    for task, future in zip(tasks, client.map(fn, tasks, pure=False), strict=True):
        try:
            yield future.result()
        except KilledWorker:
            why = "the Dask workers running it died (allowed-failures reached)"
            if died is None:
                raise MtsError(f"a task's {why}") from None
            yield died(task, why)
