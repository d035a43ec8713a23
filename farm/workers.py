"""The supervisor: worker slots that take tasks from the queue and keep their workers going.

Each slot is a thread that owns one worker of the backend (farm/backends.py). Per task it builds
a RenderTask from the map tree and the store's map files (read only; the ancestor's maps for a
split test travel inside the task), lets the worker render it and hands every result to the
writer (farm/writer.py), the store's only writer. A worker that dies or hangs past the task
timeout is replaced and its task retried (tasks.MAX_RETRIES times, backing off), a failed
render likewise; each failure is recorded, and a node that failed BLOCK_AFTER_FAILURES times is
blocklisted. A worker that fails that many different tasks in a row is replaced and reported;
workers recycle after ``max_renders`` renders or past their memory limit.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from functools import lru_cache

from addon.core import octree as oct
from addon.core import render_task as rt
from addon.core.settings import BakeSettings
from addon.core.store import map_relpath
from addon.core.tolerances import LIGHT_CHANGE_TOLERANCE

from .backends import WorkerCannotStart, WorkerLost
from .writer import StorageError
from .maptree import BLOCK_AFTER_FAILURES
from .tasks import DONE, FAILED, QUEUED, Task

log = logging.getLogger("gimap.farm.workers")


@dataclass
class WorkerStats:
    renders: int = 0
    previews: int = 0
    #: GI bases kept from a node's previous maps, not rendered (a light change moved others)
    bases_carried: int = 0
    carried_over: int = 0
    not_needed: int = 0
    invalid: int = 0
    probes: int = 0
    failures: int = 0
    restarts: int = 0
    recycles: int = 0
    replaced_for_failures: int = 0
    #: Attempts lost to workers (died, hung, gone) and to the server (could not build the task
    #: or store the result): never a node's failure.
    worker_losses: int = 0
    server_errors: int = 0
    render_seconds: float = 0.0
    busy: int = 0
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    def add(self, **counts) -> None:
        """Add to counters: every slot thread counts, so ``+=`` alone could lose counts."""
        with self._lock:
            for name, n in counts.items():
                setattr(self, name, getattr(self, name) + n)


class Supervisor:
    """Runs ``n_workers`` slots of ``backend``'s workers.

    maptree : the farm's MapTree (queue, wanted(), refill(), what has maps)
    writer : the farm's Writer (results go there)
    settings_json : BakeSettings JSON the workers render with
    """

    def __init__(self, maptree, writer, backend, scene_hash: str, n_workers: int = 1,
                 settings_json: str = "{}", task_timeout: float = 300.0,
                 change_tolerance: float | None = LIGHT_CHANGE_TOLERANCE,
                 progressive: bool = True):
        self.maptree, self.writer, self.backend = maptree, writer, backend
        self.scene_hash = scene_hash
        self.n_workers = n_workers
        self.task_timeout = task_timeout
        self.change_tolerance = change_tolerance
        self.progressive = progressive
        self.stats = WorkerStats()
        #: Why no worker can start (the device asked for is missing), once a start said so.
        self.cannot_start: str | None = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._workers: dict[int, object] = {}
        self._lock = threading.Lock()
        self.settings = BakeSettings.from_json(settings_json)
        self.source = MapTreeSource(maptree, writer.root)

    # -- lifecycle -------------------------------------------------------------------------

    def start(self) -> None:
        for slot in range(self.n_workers):
            t = threading.Thread(target=self._run_slot, args=(slot,), name=f"gimap-slot-{slot}",
                                 daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self, timeout: float = 10.0) -> None:
        self._stop.set()
        with self._lock:
            workers = list(self._workers.values())
        for w in workers:  # a slot waiting on a render is freed by its worker going
            w.close()
        for t in self._threads:
            t.join(timeout)
        self.backend.close()

    def workers(self) -> list:
        with self._lock:
            return list(self._workers.values())

    def describe(self) -> list[dict]:
        """The live workers: slot, who (pid, Ray node), device, Cycles threads (0: all)."""
        with self._lock:
            items = sorted(self._workers.items())
        return [{"slot": slot, "backend": self.backend.name, "worker": w.ident,
                 "pid": getattr(w, "pid", None), "node": getattr(w, "node", None),
                 "device": getattr(w, "device", "CPU"), "threads": getattr(w, "threads", None)}
                for slot, w in items]

    def worker_pids(self) -> list[int]:
        return [w.pid for w in self.workers() if getattr(w, "pid", None)]

    # -- one slot --------------------------------------------------------------------------

    def _start_worker(self, slot: int):
        try:
            worker = self.backend.start_worker(slot)
        except WorkerCannotStart as err:
            self.stats.add(restarts=1)
            self.cannot_start = str(err)
            log.error("slot %d: NOT RENDERING: a %s worker cannot start: %s", slot,
                      self.backend.name, err)
            self._stop.wait(60.0)  # no use retrying at once; the operator must change something
            return None
        except WorkerLost as err:
            self.stats.add(restarts=1)
            log.error("slot %d: could not start a %s worker: %s (trying again in 2 s)", slot,
                      self.backend.name, err)
            self._stop.wait(2.0)
            return None
        with self._lock:
            self._workers[slot] = worker
        log.info("slot %d: %s worker ready, %s", slot, self.backend.name, worker.ident)
        return worker

    def _drop_worker(self, slot: int, worker) -> bool:
        """Close a worker and free its slot; True when it turned out to have been killed."""
        died = bool(worker.close())
        with self._lock:
            if self._workers.get(slot) is worker:
                del self._workers[slot]
        return died

    def _run_slot(self, slot: int) -> None:
        """One slot's loop; a bug in it is logged and the slot goes on (it never dies quietly)."""
        while not self._stop.is_set():
            try:
                self._slot_loop(slot)
            except Exception:
                log.exception("slot %d: unexpected error; the slot starts again", slot)
                self.stats.add(restarts=1)
                self._stop.wait(1.0)

    def _slot_loop(self, slot: int) -> None:
        worker = None
        failed_in_a_row = 0
        while not self._stop.is_set():
            if worker is None:
                worker = self._start_worker(slot)
                failed_in_a_row = 0
                if worker is None:
                    continue
            self.maptree.refill()
            task = self.maptree.queue.take(wanted=self.maptree.wanted, timeout=0.5)
            if task is None:
                continue
            try:
                payload = self.task_payload(task)
            except Exception as err:  # the server's (a map file it cannot read): keep the worker
                log.exception("slot %d: cannot build the task for node %d", slot, task.key)
                self.stats.add(server_errors=1)
                self._lost(task, f"the server could not build the task: {err}")
                continue
            self.stats.add(busy=1)
            try:
                outcome = self._render(worker, task, payload)
            except StorageError as err:  # the server's disk: the worker did its part
                log.error("slot %d: %s", slot, err)
                self.stats.add(server_errors=1)
                self._lost(task, str(err))
                continue
            except Exception as err:  # WorkerLost, or anything unforeseen: the same remedy
                if self._stop.is_set():
                    return
                if isinstance(err, WorkerLost):
                    log.warning("slot %d: %s lost on node %d: %s; replacing it", slot,
                                worker.ident, task.key, err)
                else:
                    log.exception("slot %d: error rendering node %d on %s; replacing it",
                                  slot, task.key, worker.ident)
                    err = f"{type(err).__name__}: {err}"
                self._drop_worker(slot, worker)
                worker = None
                self.stats.add(restarts=1, worker_losses=1)
                self._lost(task, str(err))
                continue
            finally:
                self.stats.add(busy=-1)
            if outcome.outcome == rt.FAILED:
                failed_in_a_row += 1
                self._failed(task, outcome.reason or "render failed", recorded=True)
                if failed_in_a_row >= BLOCK_AFTER_FAILURES:
                    log.error("slot %d: %s failed %d tasks in a row; replacing it", slot,
                              worker.ident, failed_in_a_row)
                    self.stats.add(replaced_for_failures=1)
                    self._drop_worker(slot, worker)
                    worker = None
                continue
            failed_in_a_row = 0
            task.move(DONE)
            self.maptree.queue.finish(task)
            if worker.recycle:
                if self._drop_worker(slot, worker):  # killed while it finished: not a recycle
                    log.warning("slot %d: %s died as it recycled; replacing it", slot,
                                worker.ident)
                    self.stats.add(restarts=1)
                else:
                    log.info("slot %d: recycled %s after %s", slot, worker.ident,
                             worker.recycle)
                    self.stats.add(recycles=1)
                worker = None

    def _render(self, worker, task: Task, payload: rt.RenderTask) -> rt.RenderResult:
        """Render ``task`` on ``worker``; every result goes to the writer; the last as stored.
        StorageError when the writer could not store one (the worker's further results are
        read all the same: it stays in step for its next task)."""
        started = time.perf_counter()
        stored, storage_error = None, None
        for result in worker.render(payload, self.task_timeout):
            if storage_error is not None:
                continue
            try:
                stored = self.writer.store_result(result).result()
            except StorageError as err:
                storage_error = err
                continue
            self._count(stored, worker)
        if storage_error is not None:
            raise storage_error
        if stored is None:
            raise WorkerLost("the worker returned no result")
        self.stats.add(render_seconds=time.perf_counter() - started)
        return stored

    def _count(self, result: rt.RenderResult, worker) -> None:
        baked = result.outcome == rt.BAKED
        self.stats.add(probes=result.probes,
                       previews=int(baked and result.quality == rt.PREVIEW),
                       renders=int(baked and result.quality != rt.PREVIEW),
                       bases_carried=result.bases_carried if baked else 0,
                       carried_over=int(result.outcome == rt.CARRIED_OVER),
                       not_needed=int(result.outcome == rt.NOT_NEEDED),
                       invalid=int(result.outcome == rt.SKIPPED_INVALID))
        level = logging.WARNING if result.outcome == rt.FAILED else logging.INFO
        log.log(level, "node %d (level %d, light %s): %s%s in %.2fs on %s%s", result.key,
                oct.key_level(result.key), result.light_key[:8], result.outcome,
                _quality_text(result) if result.outcome == rt.BAKED else "", result.seconds,
                worker.ident, f": {result.reason}" if result.reason else "")

    def _lost(self, task: Task, error: str) -> None:
        """An attempt lost to a worker or the server: not the node's failure (nothing is
        recorded against it, it is never blocklisted for it); retried elsewhere, backing off,
        and given up for now after MAX_LOSSES (a later visit asks for it again)."""
        if task.retry_after_loss() == QUEUED:
            self.maptree.queue.requeue(task)
            return
        log.error("node %d (light %s): given up for now after %d lost attempts: %s", task.key,
                  task.light_key[:8], task.losses, error.splitlines()[0] if error else "")
        self.maptree.queue.finish(task)

    def _failed(self, task: Task, error: str, recorded: bool = False) -> None:
        """A failed attempt: recorded (never over good maps; a FAILED result the writer has
        stored already is ``recorded``), then retried or given up."""
        if not recorded:
            self.writer.store_result(rt.RenderResult(task.key, task.light_key, rt.FAILED,
                                                     reason=error)).result()
        if self.maptree.blocked(task.key, task.light_key):  # earlier failures count too
            task.attempts += 1
            task.move(FAILED)
        elif task.retry_or_fail() == QUEUED:
            self.maptree.queue.requeue(task)
            return
        self.stats.add(failures=1)
        log.error("node %d (light %s) failed after %d attempts: %s", task.key,
                  task.light_key[:8], task.attempts, error.splitlines()[0] if error else "")
        self.maptree.queue.finish(task)

    # -- the task a worker gets ------------------------------------------------------------

    def task_payload(self, task: Task) -> rt.RenderTask:
        """Everything the render needs, from the map tree and the store's map files."""
        return rt.task_for(self.source, task.key, task.light_key, self.settings,
                           scene_hash=self.scene_hash, previous_light=task.previous_light,
                           change_tolerance=self.change_tolerance,
                           split_tolerance=task.split_tolerance,
                           preview=task.preview and self.progressive)


def _quality_text(result: rt.RenderResult) -> str:
    carried = f", {result.bases_carried} bases carried" if result.bases_carried else ""
    return f" ({result.quality}{carried})"


class MapTreeSource:
    """What render_task.task_for reads, from the farm's map tree and the store's map files
    (read only, no SQLite: the writer thread owns the store)."""

    def __init__(self, maptree, root):
        self.maptree, self.tree, self.root = maptree, maptree.tree, root
        self.excluded = maptree.excluded

    def recorded_centre(self, key: int) -> tuple | None:
        centre = tuple(self.maptree.centre(key))
        moved = centre != tuple(self.tree.node_centre(key))
        return centre if moved or self.maptree.latest_light(key) is not None else None

    def has_maps(self, key: int, light: str) -> bool:
        return self.maptree.has_maps(key, light)

    def light_state(self, light: str) -> dict:
        return self.maptree.light_state(light)

    def centre(self, key: int) -> tuple:
        return tuple(self.maptree.centre(key))

    def map_bytes(self, key: int, light: str) -> bytes:
        return (self.root / map_relpath(light, key)).read_bytes()

    def gi_level(self, key: int, light: str) -> float:
        return self._gi_level(key, light, self.maptree.content_hash(key, light))

    @lru_cache(maxsize=64)
    def _gi_level(self, key: int, light: str, content_hash) -> float:
        """Read once per content of the maps (the root's serves every split test)."""
        return rt.gi_level(self.map_bytes(key, light))
