"""The one process pool of the package: jobs in worker processes, results and progress messages back as they come.

Used by the tuning search (fork: the workers inherit the windows) and by the simulator's batch runs (spawn: MuJoCo
is not fork-safe). Workers send progress with :func:`report`; the parent hears them through ``on_message``.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue as queue_mod
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, TypeVar

__all__ = ["available_cpus", "report", "run_processes"]

R = TypeVar("R")

_QUEUE: Any = None


def available_cpus() -> int:
    """The cores this process may run on (its affinity mask where the platform has one)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return os.cpu_count() or 1


def report(message: Any) -> None:
    """Send ``message`` to the parent's ``on_message`` (worker side; does nothing outside a pool)."""
    if _QUEUE is not None:
        _QUEUE.put(message)


def _init_worker(progress_queue: Any, blas_threads: int | None) -> None:
    global _QUEUE
    _QUEUE = progress_queue
    if blas_threads is not None:
        from threadpoolctl import threadpool_limits

        threadpool_limits(blas_threads)


def _drain(progress_queue: Any, on_message: Callable[[list[Any]], None] | None) -> None:
    messages = []
    while True:
        try:
            messages.append(progress_queue.get_nowait())
        except queue_mod.Empty:
            break
    if messages and on_message is not None:
        on_message(messages)


def run_processes(
    fn: Callable[..., R],
    calls: Sequence[tuple[Any, ...]],
    *,
    workers: int,
    on_result: Callable[[int, R], None],
    on_message: Callable[[list[Any]], None] | None = None,
    start_method: str | None = None,
    blas_threads: int | None = None,
) -> None:
    """Run ``fn(*calls[i])`` for every i in ``workers`` processes; ``on_result(i, result)`` as each finishes.

    ``on_message`` receives the :func:`report` messages sent since its last call (several times a second).
    ``start_method`` is multiprocessing's (None: the platform default); ``blas_threads`` caps each worker's BLAS
    threads when the processes alone fill the cores. A failing job cancels the rest and re-raises.
    """
    ctx = mp.get_context(start_method)
    progress_queue = ctx.Queue()
    with ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=_init_worker, initargs=(progress_queue, blas_threads)
    ) as pool:
        futures: dict[Future[R], int] = {pool.submit(fn, *args): i for i, args in enumerate(calls)}
        pending = set(futures)
        try:
            while pending:
                done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                _drain(progress_queue, on_message)
                for fut in done:
                    on_result(futures[fut], fut.result())
            _drain(progress_queue, on_message)
        except BaseException:
            for fut in pending:
                fut.cancel()
            raise
