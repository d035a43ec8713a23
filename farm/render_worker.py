"""The render side of a worker, in a process that imports bpy: the local backend's spawned
processes and the Ray backend's actors both run a :class:`WorkerCore`.

A worker is a stateless renderer: it holds a scene loaded from bytes (by content hash, into a
private temporary folder), turns RenderTasks into RenderResults with the bake runner, and knows
when it should be recycled (renders done, resident memory). It is never given a path on the
server's disk and never opens the store. Imported only in worker processes: the server process
never imports bpy.
"""

from __future__ import annotations

import atexit
import os
import re
import shutil
import sys
import tempfile

import psutil

from addon.core import blendfile, render_task as rt, tempdirs


class SceneMismatch(RuntimeError):
    pass


class SceneTooNew(RuntimeError):
    """The scene was saved by a newer Blender than this worker's (a retry cannot cure it)."""


class WorkerCore:
    """A loaded scene and the runner. ``device``: addon.blender.device's choices (auto: the
    best GPU this process may see, as Ray's CUDA_VISIBLE_DEVICES allows, else the CPU);
    DeviceError when the one asked for is not there."""

    def __init__(self, max_renders: int = 50, memory_limit_mb: float = 4096.0,
                 device: str = "auto", threads: int | None = None):
        import bpy
        from addon.blender import device as devices, runner
        self.bpy, self.runner = bpy, runner
        self.max_renders, self.memory_limit_mb = max_renders, memory_limit_mb
        self.threads = threads
        self.renders = 0
        self.scene_hash: str | None = None
        self.probes: dict = {}
        self.device = devices.select(device)
        self._dir = tempdirs.new("scene")
        atexit.register(shutil.rmtree, self._dir, ignore_errors=True)
        bpy.context.preferences.filepaths.use_scripts_auto_execute = False

    def load(self, scene_hash: str, blend: bytes) -> int:
        """Open the scene from its bytes (scripts never run); the Cycles threads it renders
        with (0: as many as the machine has)."""
        path = self._dir / f"{scene_hash[:16]}.blend"
        path.write_bytes(blend)
        why = blendfile.refusal(blendfile.saved_version(path), self.bpy.app.version)
        if why:  # a Ray node with an older bpy than the farm's: say so, never render it wrong
            raise SceneTooNew(f"this worker cannot render the scene: {why}")
        self.bpy.ops.wm.open_mainfile(filepath=str(path), use_scripts=False)
        scene = self.bpy.context.scene
        scene.render.use_persistent_data = True
        if self.threads:
            scene.render.threads_mode = "FIXED"
            scene.render.threads = self.threads
        self.scene_hash = scene_hash
        self.probes.clear()
        return scene.render.threads if scene.render.threads_mode == "FIXED" else 0

    def run(self, task: rt.RenderTask):
        """Results of ``task`` (a preview first where asked); counts one render."""
        try:
            if task.scene_hash != self.scene_hash:
                raise SceneMismatch(f"task for scene {task.scene_hash[:12]}, this worker holds "
                                    f"{(self.scene_hash or 'none')[:12]}")
            yield from self.runner.run_task(self.bpy.context.scene, task, self.probes)
        except SceneMismatch as err:
            yield rt.RenderResult(task.key, task.light_key, rt.FAILED, reason=str(err))
        finally:
            self.renders += 1

    def recycle_reason(self) -> str | None:
        if self.renders >= self.max_renders:
            return f"{self.renders} renders"
        rss = psutil.Process().memory_info().rss / 2 ** 20
        if rss > self.memory_limit_mb:
            return f"resident memory {rss:.0f} MB"
        return None


def local_worker_main(conn, max_renders: int, memory_limit_mb: float,
                      device: str = "auto", threads: int | None = None) -> None:
    """Entry point of a local backend's worker process (spawned: no bpy state of the parent).

    Protocol over the pipe: it says ``("ready", pid, device)``; then ``("scene", hash, bytes)`` ->
    ``("loaded", hash, Cycles threads)``; ``("render", RenderTask)`` -> ``("result", RenderResult)`` per result
    and ``("done", recycle reason or None)``; ``("stop",)`` ends it. After a recycle reason it
    exits. ``("error", message)`` instead of ready: it cannot start (the device asked for is
    not there). Its TMPDIR is a private folder (Blender's own temporary folder inside), removed
    when it ends; one left by a killed worker goes when the farm replaces it or starts again.
    """
    with tempdirs.private_tmpdir("worker"):
        _local_worker(conn, max_renders, memory_limit_mb, device, threads)


def _local_worker(conn, max_renders: int, memory_limit_mb: float, device: str,
                  threads: int | None) -> None:
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)  # Blender prints a line per saved render to stdout (C level)
    os.close(devnull)
    # Nothing of the server's folders, not even the cwd (the folder above the private one:
    # Windows cannot remove a process's cwd).
    os.chdir(os.environ.get("GIMAP_SYSTEM_TMPDIR") or tempfile.gettempdir())
    # Spawned from a process that had imported bpy (a test, a notebook), sys.path holds
    # Blender's scripts/modules, whose bpy package shadows the bpy module: leave it out.
    sys.path[:] = [p for p in sys.path if not re.search(r"[/\\]bpy[/\\][\d.]+[/\\]scripts", p)]
    try:
        core = WorkerCore(max_renders, memory_limit_mb, device, threads)
    except Exception as err:  # DeviceError; or bpy that does not import
        conn.send(("error", f"{type(err).__name__}: {err}"))
        return
    conn.send(("ready", os.getpid(), core.device))
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg[0] == "stop":
            return
        if msg[0] == "scene":
            try:
                threads = core.load(msg[1], msg[2])
            except SceneTooNew as err:
                conn.send(("error", f"{type(err).__name__}: {err}"))
                return
            conn.send(("loaded", msg[1], threads))
            continue
        for result in core.run(msg[1]):
            conn.send(("result", result))
        reason = core.recycle_reason()
        conn.send(("done", reason))
        if reason:
            return


class RenderActor:
    """The Ray backend's worker: an actor holding a loaded scene (see farm/backends.py).

    ``start(task)`` returns the task's first message and ``next()`` each further one, as the
    pipe protocol above: ("result", RenderResult) ... then ("done", recycle reason). Two calls
    rather than one, so a preview reaches the farm while the final render runs.
    """

    def __init__(self, scene_hash: str, blend: bytes, max_renders: int, memory_limit_mb: float,
                 device: str = "auto", threads: int | None = None):
        # Before bpy is imported: Blender's temporary folder goes into this private one.
        self._tmp = tempdirs.private_tmpdir("actor")
        self._tmp.__enter__()
        atexit.register(self._tmp.__exit__, None, None, None)
        self.core = WorkerCore(max_renders, memory_limit_mb, device=device, threads=threads)
        self.threads = self.core.load(scene_hash, blend)
        self._results = None

    def ready(self) -> dict:
        import ray
        ctx = ray.get_runtime_context()
        return {"pid": os.getpid(), "node": ctx.get_node_id(), "device": self.core.device,
                "threads": self.threads}

    def start(self, task: rt.RenderTask):
        self._results = self.core.run(task)
        return self.next()

    def next(self):
        try:
            return ("result", next(self._results))
        except StopIteration:
            self._results = None
            return ("done", self.core.recycle_reason())
