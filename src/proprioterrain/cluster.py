"""Where the offline phase's tasks run: in this process, on a local Dask cluster, or on a running scheduler.

An adapter (the core knows nothing of Dask). :func:`executor` picks the place from the CLI's flags and yields an
:class:`Executor`: its ``map`` is a :data:`proprioterrain.model.Mapper` (for ``train_partitioned``), its ``run``
runs one task per bag or recording with a progress bar fed by the cluster, reports each failure in one line and
goes on with the others. The grid search's fork pool (:func:`proprioterrain._parallel.run_processes`) stays what
``tune --workers`` runs the search on: its workers inherit the windows, which a cluster would have to ship.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

from proprioterrain.errors import InputError, ProprioterrainError, first_line
from proprioterrain.progress import progress_bar

__all__ = ["Executor", "Failure", "Outcome", "executor", "task_error"]

T = TypeVar("T")
R = TypeVar("R")

#: seconds to wait for a scheduler given by address
CONNECT_TIMEOUT = 20.0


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


def task_error(err: BaseException) -> str:
    """One line for a task's exception: our messages as they are, others with their type (a dead worker too)."""
    if isinstance(err, ProprioterrainError):
        return first_line(err)
    return f"{type(err).__name__}: {first_line(err)}"


class Executor:
    """Runs functions over items in process (``client`` None) or as Dask tasks, one per item."""

    def __init__(self, client: Any = None, *, where: str = "in process", progress: bool = True) -> None:
        self.client = client
        self.where = where
        self.progress = progress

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
        if self.client is None:
            return [fn(x) for x in items]
        from distributed import as_completed

        futures = self.client.map(fn, list(items), pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        results: list[Any] = [None] * len(futures)
        try:
            with progress_bar(enabled=self.progress, transient=True) as bar:
                task = bar.add_task(f"tasks ({self.where})", total=len(futures))
                for fut in as_completed(futures):
                    if fut.status != "finished":
                        err = fut.exception()
                        if isinstance(err, ProprioterrainError):
                            raise err
                        raise InputError(f"task {index[fut.key]} of {len(futures)} failed: {task_error(err)}")
                    results[index[fut.key]] = fut.result()
                    fut.release()  # the worker may drop its copy now, not when the last task is done
                    bar.advance(task)
        finally:
            self.client.cancel(futures)
        return results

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
def executor(scheduler: str | None = None, workers: int | None = None) -> Iterator[Executor]:
    """In process when neither is given; ``workers`` N: a local cluster of N single-threaded worker processes on
    127.0.0.1; ``scheduler``: the running ``dask scheduler`` at that address (e.g. ``tcp://host:8786``)."""
    if scheduler is None and workers is None:
        yield Executor()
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
            yield Executor(client, where=f"scheduler {scheduler}")
        return
    assert workers is not None
    with (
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
        yield Executor(client, where=f"{workers} local worker{'s' if workers > 1 else ''}")
