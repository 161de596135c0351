"""What an executor runs: a point's task, and the queue it takes them from.

A ``TaskQueue`` holds the tasks ready to go, in order, and, for a sweep whose points are
made as they are needed (hydrocli.sweep.making), the source that makes the next ones: an
iterator of tasks with ``left``, the most it can still give.  An executor takes tasks from
the front (``take``, after ``make`` has made enough of them outside its critical sections),
gives back those a worker did not run (``extendleft``: they come first again), and asks
whether any are left (``bool``: exact, it makes the next one if it must) or how many at
most (``len``: bundle sizes, progress totals).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Iterable, Iterator


@dataclass
class Task:
    key: str
    cfg: object          # ExperimentConfig
    attrs: dict          # sweep, sweep_point, overrides
    config_text: str = ""  # cfg.resolved_yaml() if the parent made it ('': made if the run is stored)
    keep: str = "none"     # the keep policy (hydrocli.sweep.policy)


class TaskQueue:
    """Tasks in order: ``ready`` ones, then what ``more`` (an iterator of tasks with a ``left``
    attribute: at most that many more) makes when they are taken."""

    def __init__(self, ready: Iterable[Task] = (), more: Iterator[Task] | None = None):
        self._ready: deque[Task] = deque(ready)
        self._more = more

    def make(self, n: int) -> None:
        """Make tasks until ``n`` are ready (or the source has no more)."""
        while len(self._ready) < n and self._more is not None:
            try:
                self._ready.append(next(self._more))
            except StopIteration:
                self._more = None

    @property
    def ready(self) -> int:
        """How many are made and waiting."""
        return len(self._ready)

    @property
    def exhausted(self) -> bool:
        """The source has made all its tasks (those ready are all that is left)."""
        return self._more is None

    def take(self, n: int) -> list[Task]:
        """Up to ``n`` of the ready tasks, from the front (none is made here)."""
        return [self._ready.popleft() for _ in range(min(n, len(self._ready)))]

    def popleft(self) -> Task:
        self.make(1)
        return self._ready.popleft()

    def peek(self) -> Task | None:
        """The next task (made if it must be), left in the queue."""
        self.make(1)
        return self._ready[0] if self._ready else None

    def extendleft(self, tasks: Iterable[Task]) -> None:
        """Put tasks back at the front (``reversed`` order, as ``deque.extendleft``)."""
        self._ready.extendleft(tasks)

    def __len__(self) -> int:
        return len(self._ready) + (int(getattr(self._more, "left", 0)) if self._more is not None else 0)

    def __bool__(self) -> bool:
        self.make(1)
        return bool(self._ready)

    def __iter__(self) -> Iterator[Task]:
        while self:
            yield self._ready.popleft()


def queue_of(tasks) -> TaskQueue:
    """``tasks`` as a queue (a TaskQueue as it is, a list or other iterable of tasks ready)."""
    return tasks if isinstance(tasks, TaskQueue) else TaskQueue(tasks)
