"""Render workers: spawned processes that import bpy, and the supervisor that keeps them going.

Each worker loads the .blend once (auto-execution off, persistent data on) and renders tasks
through the foundation's bake runner, writing maps straight into the store (atomically). The
task protocol over a pipe is small: the supervisor sends ``("render", task dict)`` or
``("stop",)``; the worker answers ``("ready", pid)`` once, then ``("done", result dict)`` per task;
a result with a ``recycle`` reason is its last: the worker exits after ``max_renders`` tasks or
past its memory limit (one process rendering many times grows). A worker that dies or hangs past the task
timeout is killed and replaced, and its task retried (tasks.MAX_RETRIES times, then failed with
the error kept). Workers are started with the spawn method: bpy breaks after a fork.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from addon.core.tolerances import LIGHT_CHANGE_TOLERANCE

from .tasks import DONE, FAILED, QUEUED, Task

SPAWN = mp.get_context("spawn")


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20


def worker_main(blend: str, store_root: str, conn, max_renders: int, memory_limit_mb: float):
    """Entry point of a worker process (spawned: nothing of the parent's bpy state exists)."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)  # Blender prints a line per saved render to stdout (C level)
    os.close(devnull)
    import bpy
    from addon.blender import bake
    from addon.core.settings import BakeSettings, preview_settings
    from addon.core.store import Store

    bpy.context.preferences.filepaths.use_scripts_auto_execute = False
    bpy.ops.wm.open_mainfile(filepath=blend, use_scripts=False)
    scene = bpy.context.scene
    scene.render.use_persistent_data = True
    renders = 0
    with Store(store_root) as store:
        conn.send(("ready", os.getpid()))
        while True:
            try:
                msg = conn.recv()
            except EOFError:
                return
            if msg[0] == "stop":
                return
            task = msg[1]
            try:
                bake.apply_light_state(scene, task["lights"])
                settings = BakeSettings.from_json(task["settings"])
                previous = task.get("previous")
                skip = bake.Skipping(
                    split_tolerance=task.get("split_tolerance"),
                    change_tolerance=task.get("change_tolerance"),
                    previous_light=(previous["light_key"], previous["lights"]) if previous
                    else None)
                result = None
                if task.get("preview"):
                    # Progressive refinement: a fast pass the viewer can use at once ...
                    first = bake.bake(scene, store, [task["key"]], preview_settings(settings),
                                      task["light_key"], skip=skip)
                    if first.baked:
                        conn.send(("partial", first.as_dict()))
                    elif not first.ok or first.skipped or first.carried_over:
                        result = first.as_dict()  # nothing more to render
                    skip = bake.Skipping()  # ... then the full one; the probes have spoken
                if result is None:
                    result = bake.bake(scene, store, [task["key"]], settings, task["light_key"],
                                       skip=skip).as_dict()
            except Exception as err:  # reported to the supervisor, which retries or fails it
                result = {"failed": 1, "errors": {str(task["key"]): f"{err}\n"
                                                  f"{traceback.format_exc(limit=3)}"}}
            renders += 1
            if renders >= max_renders:
                result["recycle"] = f"{renders} renders"
            elif _rss_mb() > memory_limit_mb:
                result["recycle"] = f"resident memory {_rss_mb():.0f} MB"
            conn.send(("done", result))
            if "recycle" in result:
                return


@dataclass
class WorkerStats:
    renders: int = 0
    previews: int = 0
    carried_over: int = 0
    not_needed: int = 0
    probes: int = 0
    failures: int = 0
    restarts: int = 0
    recycles: int = 0
    render_seconds: float = 0.0


class Supervisor:
    """Runs ``n_workers`` worker slots, each a thread that owns one worker process.

    maptree : the farm's MapTree (queue, wanted(), mark_ready(), store)
    settings_json : BakeSettings JSON the workers render with
    on_ready : called with (key, light_key) when fresh maps are in the store
    """

    def __init__(self, maptree, blend: Path, n_workers: int = 1, settings_json: str = "{}",
                 task_timeout: float = 300.0, startup_timeout: float = 120.0,
                 max_renders: int = 50, memory_limit_mb: float = 4096.0, on_ready=None,
                 change_tolerance: float | None = LIGHT_CHANGE_TOLERANCE,
                 progressive: bool = True):
        self.maptree = maptree
        self.blend = str(Path(blend).resolve())
        self.store_root = str(maptree.store.root.resolve())
        self.n_workers = n_workers
        self.settings_json = settings_json
        self.task_timeout = task_timeout
        self.startup_timeout = startup_timeout
        self.max_renders = max_renders
        self.memory_limit_mb = memory_limit_mb
        self.on_ready = on_ready or (lambda key, light: None)
        self.change_tolerance = change_tolerance
        self.progressive = progressive
        self.stats = WorkerStats()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._procs: dict[int, mp.Process] = {}
        self._lock = threading.Lock()

    # -- lifecycle -------------------------------------------------------------------------

    def start(self) -> None:
        for slot in range(self.n_workers):
            t = threading.Thread(target=self._run_slot, args=(slot,), name=f"gimap-worker-{slot}",
                                 daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self, timeout: float = 10.0) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout)
        with self._lock:
            for proc in self._procs.values():
                if proc.is_alive():
                    proc.kill()
                    proc.join(5)

    def worker_pids(self) -> list[int]:
        with self._lock:
            return [p.pid for p in self._procs.values() if p.is_alive()]

    def _spawn(self, slot: int):
        parent, child = SPAWN.Pipe()
        proc = SPAWN.Process(target=worker_main, name=f"gimap-render-{slot}", daemon=True,
                             args=(self.blend, self.store_root, child, self.max_renders,
                                   self.memory_limit_mb))
        proc.start()
        child.close()
        if not parent.poll(self.startup_timeout):
            proc.kill()
            raise RuntimeError(f"worker did not start within {self.startup_timeout:.0f}s")
        try:
            msg = parent.recv()
        except EOFError:
            raise RuntimeError(f"worker exited while starting (code {proc.exitcode})") from None
        if msg[0] != "ready":
            raise RuntimeError(f"worker said {msg!r} instead of ready")
        with self._lock:
            self._procs[slot] = proc
        return proc, parent

    def _kill(self, slot: int, proc, conn) -> None:
        if proc is not None and proc.is_alive():
            proc.kill()
        if proc is not None:
            proc.join(5)
        if conn is not None:
            conn.close()
        with self._lock:
            self._procs.pop(slot, None)

    # -- one slot --------------------------------------------------------------------------

    def _run_slot(self, slot: int) -> None:
        proc = conn = None
        while not self._stop.is_set():
            if proc is None or not proc.is_alive():
                if proc is not None:  # it died between tasks
                    self._kill(slot, proc, conn)
                    self.stats.restarts += 1
                try:
                    proc, conn = self._spawn(slot)
                except RuntimeError:
                    proc = conn = None
                    self.stats.restarts += 1
                    self._stop.wait(2.0)
                    continue
            task = self.maptree.queue.take(keep=self.maptree.wanted, timeout=0.5)
            if task is None:
                continue
            outcome, detail = self._render(proc, conn, task)
            if outcome == "done":
                self._finish(task, detail)
                if detail.get("recycle"):
                    self.stats.recycles += 1
                    self._kill(slot, proc, conn)
                    proc = conn = None
            else:  # the worker died or hung: replace it, retry the task elsewhere
                self._kill(slot, proc, conn)
                proc = conn = None
                self.stats.restarts += 1
                self._retry(task, detail)

    def _render(self, proc, conn, task: Task):
        payload = {"key": task.key, "light_key": task.light_key, "settings": self.settings_json,
                   "preview": task.preview and self.progressive,
                   "lights": self.maptree.store_light_state(task.light_key),
                   "split_tolerance": task.split_tolerance,
                   "change_tolerance": self.change_tolerance}
        if task.previous_light and task.previous_light != task.light_key:
            payload["previous"] = {"light_key": task.previous_light,
                                   "lights": self.maptree.store_light_state(task.previous_light)}
        started = time.perf_counter()
        try:
            conn.send(("render", payload))
            while True:
                if not conn.poll(self.task_timeout):
                    return "lost", f"task timed out after {self.task_timeout:.0f}s"
                kind, result = conn.recv()
                if kind != "partial":
                    break
                # The preview is in the store: the viewer may use it while the full one renders.
                self.stats.previews += 1
                self.maptree.mark_ready(task.key, task.light_key)
                self.on_ready(task.key, task.light_key)
        except (EOFError, OSError, BrokenPipeError):
            return "lost", f"worker died (exit code {proc.exitcode})"
        self.stats.render_seconds += time.perf_counter() - started
        return "done", result

    def _finish(self, task: Task, result: dict) -> None:
        queue, maptree = self.maptree.queue, self.maptree
        if result.get("failed"):
            error = next(iter(result.get("errors", {}).values()), "render failed")
            self._retry(task, error)
            return
        task.move(DONE)
        queue.finish(task)
        self.stats.renders += result.get("baked", 0)
        self.stats.carried_over += result.get("carried_over", 0)
        self.stats.not_needed += result.get("skipped_not_needed", 0)
        self.stats.probes += result.get("probes", 0)
        if result.get("skipped"):
            maptree.mark_skipped_from_store(task.key)
            return
        maptree.mark_ready(task.key, task.light_key)
        self.on_ready(task.key, task.light_key)

    def _retry(self, task: Task, error: str) -> None:
        state = task.retry_or_fail(error)
        if state == QUEUED:
            self.maptree.queue.requeue(task)
        elif state == FAILED:
            self.stats.failures += 1
            self.maptree.mark_failed(task.key, task.light_key, error)
            self.maptree.queue.finish(task)
