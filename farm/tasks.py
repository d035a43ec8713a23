"""Render tasks: the state machine of one (node, light key) render, and the priority queue.

States: queued -> running -> done, or running -> queued again (retried, each retry later than
the one before) -> failed. Two counts decide: ``attempts``, renders that failed (the node's
fault: at most MAX_RETRIES retries, then failed, and the map tree blocklists a node that failed
too often), and ``losses``, attempts lost to no fault of the node (its worker died, hung past the
timeout or its Ray node went; the server could not build the task or store the result): at most
MAX_LOSSES, then failed for now, never blocklisted (a later visit asks for it again). A task is
identified by (node key, light key): asking again for a queued task merges into it (its
priority can only rise). One client (address) may have at most ``max_per_client`` tasks queued
(MAX_QUEUED_PER_CLIENT): no visitor fills the queue for the others.

Two kinds of work share the queue: a visitor's (a node someone stands near needs) and a
refresh (a light change re-renders every node that had maps). A refresh of the whole tree after
every light change would starve the places visitors stand in (the root, hottest of all, first
each time): when both wait, a visitor's task is taken at least every REFRESH_RUN + 1 takes,
whatever the priorities (tests/farm/test_light_changes.py measures it under changing lights).

The queue owns its condition variable and never calls out while holding it: ``take`` pops the
best ready task under the lock and asks ``wanted`` (the map tree, which takes its own lock) after
releasing it. Every operation is O(log n) but ``drop_where`` (O(n), after a light change).
"""

from __future__ import annotations

import heapq
import itertools
import threading
import time
from dataclasses import dataclass

QUEUED, RUNNING, DONE, FAILED = "queued", "running", "done", "failed"
MAX_RETRIES = 2
#: Attempts a task may lose to workers or the server before it is given up for now.
MAX_LOSSES = 5
#: A lost attempt's backoff never grows past this.
MAX_BACKOFF_SECONDS = 30.0
#: A retried task waits this long, doubled at each further retry (a flaky node backs off).
RETRY_BACKOFF_SECONDS = 0.5
#: Refresh takes in a row at most while a visitor's task waits (1: the two kinds alternate).
REFRESH_RUN = 1
#: Queued tasks one client (address) may have asked for by default; past it its requests queue
#: nothing new (they are still answered), so no visitor fills the queue for the others.
MAX_QUEUED_PER_CLIENT = 256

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
    #: Attempts lost to a worker or to the server, not to the node (see the module docstring).
    losses: int = 0
    #: False for work asked for by a position (dropped when nobody is near any more); True for
    #: a refresh a light change queued (kept while its light key is current).
    refresh: bool = False
    #: Light key of the node's newest maps when it has some for another key: the worker first
    #: checks with probe cubes whether the light change matters to the node at all.
    previous_light: str | None = None
    #: Split tolerance for a node not baked yet (an adaptive store): probe first, skip the node
    #: when its ancestor predicts it. None: render it whatever (not adaptive, or a hot node).
    split_tolerance: float | None = None
    #: Progressive refinement: deliver a fast low-sample render first (a viewer is waiting and
    #: the node has no maps at all), then the full-quality one.
    preview: bool = False
    #: Not to be taken before this (time.monotonic): a retry's backoff.
    ready_at: float = 0.0
    #: The client (address) whose request queued it, None for the farm's own (refreshes).
    asked_by: str | None = None
    #: Taken, and being judged (TaskQueue.take asks ``wanted``): a request for it meanwhile
    #: queues a new task instead of merging into one that may be dropped.
    judged: bool = False

    @property
    def ident(self) -> tuple[int, str]:
        return (self.key, self.light_key)

    def move(self, state: str) -> None:
        if state not in _TRANSITIONS[self.state]:
            raise TransitionError(f"task {self.ident}: {self.state} -> {state} is not allowed")
        self.state = state

    def retry_or_fail(self, now: float | None = None) -> str:
        """After a failed attempt: back to queued (later, backing off) while retries remain,
        else failed."""
        self.attempts += 1
        return self._retry(self.attempts <= MAX_RETRIES, self.attempts, now)

    def retry_after_loss(self, now: float | None = None) -> str:
        """After an attempt lost to a worker or the server: back to queued (elsewhere, later)
        while MAX_LOSSES allows, else failed for now."""
        self.losses += 1
        return self._retry(self.losses <= MAX_LOSSES, self.losses, now)

    def _retry(self, again: bool, count: int, now: float | None) -> str:
        self.move(QUEUED if again else FAILED)
        if self.state == QUEUED:
            now = time.monotonic() if now is None else now
            self.ready_at = now + min(MAX_BACKOFF_SECONDS,
                                      RETRY_BACKOFF_SECONDS * 2 ** (count - 1))
        return self.state


class TaskQueue:
    """Thread-safe priority queue of tasks, highest priority first, merging duplicates.

    ``wanted`` decides, when a task is taken, whether it is still wanted (its light key current,
    someone still near it); unwanted tasks are dropped, not rendered.
    """

    def __init__(self, clock=time.monotonic, max_per_client: int = MAX_QUEUED_PER_CLIENT):
        self.max_per_client = max_per_client
        #: (-priority, n, ident) per kind of work: [visitors', refreshes']
        self._heaps: tuple[list, list] = ([], [])
        self._refresh_run = 0  # refresh takes since the last visitor's
        self._delayed: list = []  # (ready_at, n, ident): retries backing off
        self._tasks: dict[tuple[int, str], Task] = {}
        self._counter = itertools.count()
        self._cond = threading.Condition()
        self._queued = 0
        self._queued_refreshes = 0
        self._queued_by: dict[str, int] = {}  # client -> queued tasks it asked for
        self.clock = clock
        self.dropped = 0

    def __len__(self) -> int:
        """Tasks waiting (queued, not running)."""
        return self._queued

    @property
    def refreshes(self) -> int:
        """Queued tasks that a light change asked for (the refill keeps this topped up)."""
        return self._queued_refreshes

    def __contains__(self, ident) -> bool:
        return ident in self._tasks  # a dict read: no lock needed

    def _count(self, task: Task, sign: int) -> None:
        self._queued += sign
        if task.refresh:
            self._queued_refreshes += sign
        if task.asked_by is not None:
            n = self._queued_by.get(task.asked_by, 0) + sign
            if n > 0:
                self._queued_by[task.asked_by] = n
            else:
                self._queued_by.pop(task.asked_by, None)

    def queued_by(self, client: str) -> int:
        """Queued tasks that ``client`` asked for."""
        return self._queued_by.get(client, 0)

    def put(self, task: Task) -> Task | None:
        """Queue a task, or merge it into the queued/running task with the same identity (the
        known task is returned); None when it is new and its client has ``max_per_client``
        tasks queued already."""
        with self._cond:
            known = self._tasks.get(task.ident)
            if known is not None and known.state in (QUEUED, RUNNING) and not known.judged:
                if known.state == QUEUED:
                    moved = known.refresh and not task.refresh  # a visitor needs it now
                    if moved:
                        self._count(known, -1)
                        known.refresh = False
                        self._count(known, +1)
                    if moved or task.priority > known.priority:
                        known.priority = max(known.priority, task.priority)
                        if known.ready_at <= self.clock():
                            heapq.heappush(self._heaps[known.refresh],
                                           (-known.priority, next(self._counter), known.ident))
                return known
            if task.asked_by is not None \
                    and self._queued_by.get(task.asked_by, 0) >= self.max_per_client:
                return None
            self._tasks[task.ident] = task
            self._count(task, +1)
            self._push(task)
            self._cond.notify()
            return task

    def _push(self, task: Task) -> None:
        if task.ready_at > self.clock():
            heapq.heappush(self._delayed, (task.ready_at, next(self._counter), task.ident))
        else:
            heapq.heappush(self._heaps[task.refresh],
                           (-task.priority, next(self._counter), task.ident))

    def requeue(self, task: Task) -> None:
        """A task moved back to queued (a retry) waits for its turn again."""
        with self._cond:
            if self._tasks.get(task.ident) is not task:
                self._tasks[task.ident] = task
            self._count(task, +1)
            self._push(task)
            self._cond.notify()

    def _pop_ready(self) -> Task | None:
        """The best queued task that is ready, moved to running (under the lock): a visitor's
        after REFRESH_RUN refreshes in a row when both kinds wait (module docstring)."""
        now = self.clock()
        while self._delayed and self._delayed[0][0] <= now:
            _, _, ident = heapq.heappop(self._delayed)
            task = self._tasks.get(ident)
            if task is not None and task.state == QUEUED:
                heapq.heappush(self._heaps[task.refresh],
                               (-task.priority, next(self._counter), ident))
        visit, refresh = (self._head(heap, kind, now) for kind, heap in enumerate(self._heaps))
        if visit is None and refresh is None:
            return None
        if visit is None or (refresh is not None and self._refresh_run < REFRESH_RUN
                             and refresh.priority > visit.priority):
            task = refresh
        else:
            task = visit
        heapq.heappop(self._heaps[task.refresh])
        self._refresh_run = self._refresh_run + 1 if task.refresh else 0
        task.move(RUNNING)
        task.judged = True
        self._count(task, -1)
        return task

    def _head(self, heap: list, refresh: int, now: float) -> Task | None:
        """The task at the top of ``heap`` (not popped), stale entries popped on the way: a
        task merged (another entry has its priority), taken, dropped, delayed or moved to
        the other kind."""
        while heap:
            neg, _, ident = heap[0]
            task = self._tasks.get(ident)
            if task is not None and task.state == QUEUED and -neg == task.priority \
                    and task.ready_at <= now and task.refresh == bool(refresh):
                return task
            heapq.heappop(heap)
        return None

    def take(self, wanted=lambda task: True, timeout: float | None = None) -> Task | None:
        """The best wanted queued task, moved to running; None after ``timeout`` seconds."""
        deadline = None if timeout is None else self.clock() + timeout
        while True:
            with self._cond:
                task = self._pop_ready()
                while task is None:
                    remaining = None if deadline is None else deadline - self.clock()
                    if remaining is not None and remaining <= 0:
                        return None
                    if self._delayed:
                        wait = max(0.0, self._delayed[0][0] - self.clock())
                        remaining = wait if remaining is None else min(remaining, wait)
                    self._cond.wait(remaining)
                    task = self._pop_ready()
            keep = wanted(task)  # outside the queue's lock: it may take the map tree's
            with self._cond:
                task.judged = False
                again = self._tasks.get(task.ident)
                if keep:
                    if again is not task and again is not None and again.state == QUEUED:
                        # Asked for again while judged: that request is this task, taken now.
                        self._count(again, -1)
                        self._tasks[task.ident] = task
                    return task
                if again is task:  # (else a request meanwhile queued it anew: that one stays)
                    del self._tasks[task.ident]
                self.dropped += 1

    def finish(self, task: Task) -> None:
        """Forget a done or failed task (a later request may queue it anew)."""
        with self._cond:
            if self._tasks.get(task.ident) is task and task.state in (DONE, FAILED):
                del self._tasks[task.ident]

    def drop_where(self, predicate) -> int:
        """Drop queued tasks for which ``predicate(task)`` holds; returns how many.

        ``predicate`` must not take other locks (it runs under the queue's)."""
        with self._cond:
            gone = [t for t in self._tasks.values() if t.state == QUEUED and predicate(t)]
            for task in gone:
                del self._tasks[task.ident]
                self._count(task, -1)
            self.dropped += len(gone)
            return len(gone)
