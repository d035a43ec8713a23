"""Render tasks: the state machine of one (node, light key) render, and the priority queue.

States: queued -> running -> done, or running -> queued again (retried after a worker died or
hung, at most MAX_RETRIES times) -> failed. A task is identified by (node key, light key):
asking again for a queued task merges into it (its priority can only rise).
"""

from __future__ import annotations

import heapq
import itertools
import threading
import time
from dataclasses import dataclass, field

QUEUED, RUNNING, DONE, FAILED = "queued", "running", "done", "failed"
MAX_RETRIES = 2

_TRANSITIONS = {QUEUED: {RUNNING}, RUNNING: {DONE, QUEUED, FAILED}, DONE: set(), FAILED: set()}


class TransitionError(RuntimeError):
    pass


@dataclass
class Task:
    key: int
    light_key: str
    priority: float
    centre: tuple
    state: str = QUEUED
    attempts: int = 0
    error: str | None = None
    #: True for work asked for by a position (dropped when nobody is near any more); False for
    #: work that a light change queued (kept while its light key is current).
    anchored: bool = True
    #: Light key of the node's newest maps when it has some for another key: the worker first
    #: checks with probe cubes whether the light change matters to the node at all.
    previous_light: str | None = None
    #: Split tolerance for a node not baked yet (an adaptive store): probe first, skip the node
    #: when its ancestor predicts it. None: render it whatever (not adaptive, or a hot node).
    split_tolerance: float | None = None
    #: Progressive refinement: deliver a fast low-sample render first (a viewer is waiting and
    #: the node has no maps at all), then the full-quality one.
    preview: bool = False
    created: float = field(default_factory=time.monotonic)

    @property
    def ident(self) -> tuple[int, str]:
        return (self.key, self.light_key)

    def move(self, state: str, error: str | None = None) -> None:
        if state not in _TRANSITIONS[self.state]:
            raise TransitionError(f"task {self.ident}: {self.state} -> {state} is not allowed")
        self.state = state
        if error is not None:
            self.error = error

    def retry_or_fail(self, error: str) -> str:
        """After a failed attempt: back to queued while retries remain, else failed."""
        self.attempts += 1
        self.move(QUEUED if self.attempts <= MAX_RETRIES else FAILED, error)
        return self.state


class TaskQueue:
    """Thread-safe priority queue of tasks, highest priority first, merging duplicates.

    ``keep`` decides, when a task is taken, whether it is still wanted (its light key current,
    someone still near it); unwanted tasks are dropped, not rendered.
    """

    def __init__(self):
        self._heap: list = []
        self._tasks: dict[tuple[int, str], Task] = {}
        self._counter = itertools.count()
        self._cond = threading.Condition()
        self.dropped = 0

    def __len__(self) -> int:
        with self._cond:
            return sum(1 for t in self._tasks.values() if t.state == QUEUED)

    def get_task(self, ident) -> Task | None:
        with self._cond:
            return self._tasks.get(ident)

    def pending(self) -> list[Task]:
        with self._cond:
            return [t for t in self._tasks.values() if t.state in (QUEUED, RUNNING)]

    def put(self, task: Task) -> Task:
        """Queue a task, or merge it into the queued/running task with the same identity."""
        with self._cond:
            known = self._tasks.get(task.ident)
            if known is not None and known.state in (QUEUED, RUNNING):
                if known.state == QUEUED and task.priority > known.priority:
                    known.priority = task.priority
                    heapq.heappush(self._heap, (-known.priority, next(self._counter), known.ident))
                return known
            self._tasks[task.ident] = task
            heapq.heappush(self._heap, (-task.priority, next(self._counter), task.ident))
            self._cond.notify()
            return task

    def requeue(self, task: Task) -> None:
        with self._cond:
            heapq.heappush(self._heap, (-task.priority, next(self._counter), task.ident))
            self._cond.notify()

    def take(self, keep=lambda task: True, timeout: float | None = None) -> Task | None:
        """The best wanted queued task, moved to running; None after ``timeout`` seconds."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while True:
                while self._heap:
                    neg, _, ident = heapq.heappop(self._heap)
                    task = self._tasks.get(ident)
                    if task is None or task.state != QUEUED or -neg != task.priority:
                        continue  # a stale heap entry: merged, taken or dropped already
                    if not keep(task):
                        del self._tasks[ident]
                        self.dropped += 1
                        continue
                    task.move(RUNNING)
                    return task
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return None
                self._cond.wait(remaining)

    def finish(self, task: Task) -> None:
        """Forget a done or failed task (a later request may queue it anew)."""
        with self._cond:
            if self._tasks.get(task.ident) is task and task.state in (DONE, FAILED):
                del self._tasks[task.ident]

    def drop_where(self, predicate) -> int:
        """Drop queued tasks for which ``predicate(task)`` holds; returns how many."""
        with self._cond:
            gone = [i for i, t in self._tasks.items() if t.state == QUEUED and predicate(t)]
            for ident in gone:
                del self._tasks[ident]
            self.dropped += len(gone)
            return len(gone)
