"""Progress bars for long-running work (rich, on stderr, silent when not a terminal)."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import TypeVar

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

__all__ = ["progress_bar", "track"]

T = TypeVar("T")
_console = Console(stderr=True)


def progress_bar(*, transient: bool = False, enabled: bool = True) -> Progress:
    """A ``Progress`` with description, bar, count, elapsed and remaining time."""
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=_console,
        transient=transient,
        disable=not enabled,
    )


def track(items: Iterable[T], description: str, *, total: int | None = None, enabled: bool = True) -> Iterator[T]:
    """Iterate over ``items`` with a progress bar."""
    seq = list(items) if total is None else items
    with progress_bar(enabled=enabled) as bar:
        task = bar.add_task(description, total=len(seq) if total is None else total)  # type: ignore[arg-type]
        for item in seq:
            yield item
            bar.advance(task)
