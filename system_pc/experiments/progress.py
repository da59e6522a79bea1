"""The progress bar of the long learning runs: rich, on stderr, off when stderr is no terminal."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

#: Called with the number of actions done so far.
ProgressFn = Callable[[int], None]


@contextmanager
def progress_bar(enabled: bool, total: int, description: str) -> Iterator[ProgressFn]:
    """A rich progress bar on stderr (off when stderr is not a terminal); yields an update fn."""
    if not enabled:
        yield lambda _done: None
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    with Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        transient=True,
    ) as prog:
        task = prog.add_task(description, total=total)

        def update(done: int) -> None:
            if done % 50 == 0 or done == total:
                prog.update(task, completed=done)

        yield update
