"""Where the offline phase's tasks run: in this process, on a local Dask cluster, or on a running scheduler.

An adapter (the core knows nothing of Dask). :func:`executor` picks the place from the CLI's flags and yields an
:class:`Executor`: its ``map`` is a :data:`proprioterrain.model.Mapper` and its ``map_reduce`` a
:data:`proprioterrain.model.Reducer` (for ``train_partitioned``: the merges run on the workers, in the fixed tree
of :func:`proprioterrain.stats.tree_reduce`, so only the root comes back and the bits do not depend on the
workers), its ``run`` runs one task per bag or recording with a progress bar fed by the cluster, reports each
failure in one line and goes on with the others. ``Executor(record=True)`` keeps each task's thread CPU and wall
seconds (:meth:`Executor.records`), which is how ``benchmarks/bench_fleet.py`` finds the critical path. The grid
search's fork pool (:func:`proprioterrain._parallel.run_processes`) stays what ``tune --workers`` runs the search
on: its workers inherit the windows, which a cluster would have to ship.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Generic, TypeVar

from proprioterrain.errors import InputError, ProprioterrainError, first_line
from proprioterrain.progress import progress_bar
from proprioterrain.stats import tree_reduce, tree_split

__all__ = ["Executor", "Failure", "Outcome", "TaskRecord", "executor", "task_error"]

T = TypeVar("T")
R = TypeVar("R")

#: seconds to wait for a scheduler given by address
CONNECT_TIMEOUT = 20.0

#: a local cluster's own periodic work, made rarer: the statistical profiler (every 10 ms), the event loops' tick
#: (20 ms), the system and memory monitors cost its processes ~0.1 CPU s per wall second on two workers, taken
#: from the tasks when the workers fill the cores (``benchmarks/bench_fleet.py`` measured ~0.04 with these)
LOCAL_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "200ms",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.worker.memory.monitor-interval": "1s",
}


@dataclass(frozen=True)
class Failure:
    """One task that did not finish: what it was given and why, in one line."""

    item: str
    message: str

    def __str__(self) -> str:
        return self.message if self.message.startswith(self.item) else f"{self.item}: {self.message}"


@dataclass
class Outcome(Generic[R]):
    """The results of :meth:`Executor.run` in input order (None where the task failed) and the failures."""

    results: list[R | None]
    failures: list[Failure] = field(default_factory=list)

    def done(self) -> list[R]:
        return [r for r in self.results if r is not None]

    def raise_failures(self, what: str) -> None:
        """One :class:`InputError` naming every failed task, if any failed."""
        if self.failures:
            listed = "; ".join(str(f) for f in self.failures)
            raise InputError(f"{len(self.failures)} of {len(self.results)} {what} failed: {listed}")


@dataclass(frozen=True)
class TaskRecord:
    """One task that ran: what (``kind`` ``"map"``, ``"leaf"`` or ``"merge"``, over items ``[lo, hi)`` of call
    ``call``), where (process id) and its cost: thread CPU seconds and wall start/stop (``time.time()``)."""

    call: int
    kind: str
    lo: int
    hi: int
    pid: int
    cpu_s: float
    start: float
    stop: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


_RECORDS: list[TaskRecord] = []  # of the tasks run in this process (a worker's, or the client's in process)


@dataclass(frozen=True)
class _Recorded:
    """``fn`` that appends a :class:`TaskRecord` of each call to this process's records."""

    fn: Callable[..., Any]
    call: int
    kind: str
    lo: int
    hi: int

    def __call__(self, *args: Any) -> Any:
        cpu0, wall0 = time.thread_time(), time.time()
        try:
            return self.fn(*args)
        finally:
            _RECORDS.append(TaskRecord(self.call, self.kind, self.lo, self.hi, os.getpid(),
                                       time.thread_time() - cpu0, wall0, time.time()))  # fmt: skip


def _take_records() -> list[dict[str, Any]]:
    out = [r.as_dict() for r in _RECORDS]
    _RECORDS.clear()
    return out


def task_error(err: BaseException) -> str:
    """One line for a task's exception: our messages as they are, others with their type (a dead worker too)."""
    if isinstance(err, ProprioterrainError):
        return first_line(err)
    return f"{type(err).__name__}: {first_line(err)}"


class Executor:
    """Runs functions over items in process (``client`` None) or as Dask tasks, one per item."""

    def __init__(
        self, client: Any = None, *, where: str = "in process", progress: bool = True, record: bool = False
    ) -> None:
        self.client = client
        self.where = where
        self.progress = progress
        self.record = record
        self._calls = 0

    def _task(self, fn: Callable[..., Any], kind: str, lo: int, hi: int) -> Callable[..., Any]:
        return _Recorded(fn, self._calls, kind, lo, hi) if self.record else fn

    def records(self) -> list[dict[str, Any]]:
        """The :class:`TaskRecord` of every task run since the last call (``record=True``), as dicts; cleared."""
        out = _take_records()
        if self.client is not None:
            for worker in self.client.run(_take_records).values():
                out.extend(worker)
        return sorted(out, key=lambda r: r["start"])

    @property
    def distributed(self) -> bool:
        return self.client is not None

    @property
    def n_workers(self) -> int:
        """Workers the tasks can run on now (1 in process)."""
        if self.client is None:
            return 1
        return max(1, len(self.client.scheduler_info(n_workers=-1)["workers"]))

    def map(self, fn: Callable[[T], R], items: Sequence[T]) -> list[R]:
        """``[fn(x) for x in items]``, each a task on the cluster, with a progress bar (a Mapper); the first
        failure is raised, as an :class:`InputError` naming the task when it is not already one of ours."""
        self._calls += 1
        if self.client is None:
            task = self._task(fn, "map", 0, len(items))
            return [task(x) for x in items]
        futures = self.client.map(self._task(fn, "map", 0, len(items)), list(items), pure=False)
        results: list[Any] = [None] * len(futures)

        def done(i: int, fut: Any) -> None:
            results[i] = fut.result()

        self._gather(futures, {f.key: i for i, f in enumerate(futures)}, done)
        return results

    def map_reduce(self, fn: Callable[[T], R], merge: Callable[[R, R], R], items: Sequence[T]) -> R:
        """:func:`~proprioterrain.stats.tree_reduce` ``(fn, merge, items)`` with every ``fn`` and ``merge`` a task
        (a Reducer): a merge runs where its inputs are, as soon as both are; only the root comes back. Tasks are
        prioritised in the tree's depth-first order, so merges go before later leaves and few partial results
        wait in the workers' memory. The first failure is raised as in :meth:`map`."""
        self._calls += 1
        if self.client is None:
            if not self.record:
                return tree_reduce(fn, merge, items)

            def leaf(pair: tuple[int, T]) -> tuple[int, int, R]:
                i, x = pair
                return i, i + 1, self._task(fn, "leaf", i, i + 1)(x)

            def join(a: tuple[int, int, R], b: tuple[int, int, R]) -> tuple[int, int, R]:
                return a[0], b[1], self._task(merge, "merge", a[0], b[1])(a[2], b[2])

            return tree_reduce(leaf, join, list(enumerate(items)))[2]
        if not items:
            raise InputError("nothing to reduce")
        futures: list[Any] = []
        leaf_of: dict[str, int] = {}

        def submit(lo: int, hi: int) -> Any:
            if hi - lo == 1:  # priority: higher runs first; minus the depth-first (post-order) position
                fut = self.client.submit(self._task(fn, "leaf", lo, hi), items[lo], pure=False, priority=-len(futures))
                leaf_of[fut.key] = lo
            else:
                mid = tree_split(lo, hi)
                left, right = submit(lo, mid), submit(mid, hi)
                fut = self.client.submit(self._task(merge, "merge", lo, hi), left, right, pure=False,
                                         priority=-len(futures))  # fmt: skip
            futures.append(fut)
            return fut

        root = submit(0, len(items))
        result: list[Any] = []

        def done(i: int, fut: Any) -> None:
            if fut.key == root.key:
                result.append(fut.result())

        index = {f.key: leaf_of.get(f.key, -1) for f in futures}
        self._gather(futures, index, done, total=len(items))
        return result[0]

    def _gather(
        self, futures: list[Any], index: dict[str, int], done: Callable[[int, Any], None], total: int | None = None
    ) -> None:
        """Wait for ``futures`` with a progress bar, calling ``done(index[key], future)`` as each finishes and
        releasing it then (the worker may drop its copy once no task needs it, not when the last is done)."""
        from distributed import as_completed

        n = len(futures) if total is None else total
        live = {f.key: f for f in futures}  # those not yet finished, to cancel on a failure
        pending = as_completed(futures)
        futures.clear()
        try:
            with progress_bar(enabled=self.progress, transient=True) as bar:
                task = bar.add_task(f"tasks ({self.where})", total=len(live))
                for fut in pending:
                    live.pop(fut.key, None)
                    i = index[fut.key]
                    if fut.status != "finished":
                        err = fut.exception()
                        if isinstance(err, ProprioterrainError):
                            raise err
                        what = f"task {i} of {n}" if i >= 0 else "a merge"
                        raise InputError(f"{what} failed: {task_error(err)}")
                    done(i, fut)
                    fut.release()
                    bar.advance(task)
        finally:
            self.client.cancel(list(live.values()))

    def run(
        self,
        fn: Callable[[T], R],
        items: Sequence[T],
        *,
        names: Sequence[str] | None = None,
        description: str = "tasks",
        on_result: Callable[[int, R], None] | None = None,
        on_failure: Callable[[Failure], None] | None = None,
        progress: bool = True,
    ) -> Outcome[R]:
        """``fn(item)`` for every item with a progress bar; a failure is reported (``on_failure``) and the others
        go on. ``on_result(i, result)`` is called in this process as each task finishes."""
        labels = [str(x) for x in items] if names is None else list(names)
        outcome: Outcome[R] = Outcome([None] * len(items))

        def failed(i: int, err: BaseException) -> None:
            fail = Failure(labels[i], task_error(err))
            outcome.failures.append(fail)
            if on_failure is not None:
                on_failure(fail)

        def finished(i: int, result: R) -> None:
            outcome.results[i] = result
            if on_result is not None:
                on_result(i, result)

        with progress_bar(enabled=progress) as bar:
            task = bar.add_task(f"{description} ({self.where})", total=len(items))
            if self.client is None:
                for i, item in enumerate(items):
                    try:
                        result = fn(item)
                    except Exception as err:  # as on the cluster: every task failure is reported, not raised
                        failed(i, err)
                    else:
                        finished(i, result)
                    bar.advance(task)
            else:
                from distributed import as_completed

                futures = self.client.map(fn, list(items), pure=False)
                index = {f.key: i for i, f in enumerate(futures)}
                try:
                    for fut in as_completed(futures):
                        i = index[fut.key]
                        if fut.status == "finished":
                            finished(i, fut.result())
                        else:
                            failed(i, fut.exception())
                        fut.release()
                        bar.advance(task)
                finally:
                    self.client.cancel(futures)
        outcome.failures.sort(key=lambda f: labels.index(f.item))
        return outcome


@contextlib.contextmanager
def executor(scheduler: str | None = None, workers: int | None = None, *, record: bool = False) -> Iterator[Executor]:
    """In process when neither is given; ``workers`` N: a local cluster of N single-threaded worker processes on
    127.0.0.1; ``scheduler``: the running ``dask scheduler`` at that address (e.g. ``tcp://host:8786``)."""
    if scheduler is None and workers is None:
        yield Executor(record=record)
        return
    if scheduler is not None and workers is not None:
        raise InputError("give --scheduler (a running cluster) or --workers (a local one), not both")
    from distributed import Client, LocalCluster

    # the cluster's own chatter (worker start/stop, "restarting worker") would break the one-line reports
    for name in ("distributed", "distributed.nanny", "distributed.scheduler", "distributed.worker"):
        logging.getLogger(name).setLevel(logging.ERROR)
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as err:
            raise InputError(f"--scheduler {scheduler}: cannot connect ({first_line(err)})") from None
        with client:
            yield Executor(client, where=f"scheduler {scheduler}", record=record)
        return
    assert workers is not None
    import dask

    with (
        dask.config.set(LOCAL_CLUSTER_CONFIG),
        LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address="127.0.0.1:0",  # its HTTP server, on a free local port
            silence_logs=logging.ERROR,
        ) as cluster,
        Client(cluster) as client,
    ):
        yield Executor(client, where=f"{workers} local worker{'s' if workers > 1 else ''}", record=record)
