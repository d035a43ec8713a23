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
from pathlib import Path

import psutil

from addon.core import render_task as rt


class SceneMismatch(RuntimeError):
    pass


class WorkerCore:
    """A loaded scene and the runner. ``gpu``: render with Cycles on the GPU this process was
    given (CUDA_VISIBLE_DEVICES, as Ray sets it), when Cycles finds one; else the CPU."""

    def __init__(self, max_renders: int = 50, memory_limit_mb: float = 4096.0,
                 gpu: bool = False, threads: int | None = None):
        import bpy
        from addon.blender import bake
        self.bpy, self.bake = bpy, bake
        self.max_renders, self.memory_limit_mb = max_renders, memory_limit_mb
        self.threads = threads
        self.renders = 0
        self.scene_hash: str | None = None
        self.probes: dict = {}
        self.device = bake.select_device("GPU" if gpu else "CPU")
        self._dir = Path(tempfile.mkdtemp(prefix="gimap_worker_"))
        atexit.register(shutil.rmtree, self._dir, ignore_errors=True)
        bpy.context.preferences.filepaths.use_scripts_auto_execute = False

    def load(self, scene_hash: str, blend: bytes) -> None:
        """Open the scene from its bytes (scripts never run)."""
        path = self._dir / f"{scene_hash[:16]}.blend"
        path.write_bytes(blend)
        self.bpy.ops.wm.open_mainfile(filepath=str(path), use_scripts=False)
        scene = self.bpy.context.scene
        scene.render.use_persistent_data = True
        if self.threads:
            scene.render.threads_mode = "FIXED"
            scene.render.threads = self.threads
        self.scene_hash = scene_hash
        self.probes.clear()

    def run(self, task: rt.RenderTask):
        """Results of ``task`` (a preview first where asked); counts one render."""
        try:
            if task.scene_hash != self.scene_hash:
                raise SceneMismatch(f"task for scene {task.scene_hash[:12]}, this worker holds "
                                    f"{(self.scene_hash or 'none')[:12]}")
            yield from self.bake.run_task(self.bpy.context.scene, task, self.probes)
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


def local_worker_main(conn, max_renders: int, memory_limit_mb: float) -> None:
    """Entry point of a local backend's worker process (spawned: no bpy state of the parent).

    Protocol over the pipe: it says ``("ready", pid)``; then ``("scene", hash, bytes)`` ->
    ``("loaded", hash)``; ``("render", RenderTask)`` -> ``("result", RenderResult)`` per result
    and ``("done", recycle reason or None)``; ``("stop",)`` ends it. After a recycle reason it
    exits.
    """
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)  # Blender prints a line per saved render to stdout (C level)
    os.close(devnull)
    os.chdir(tempfile.gettempdir())  # nothing of the server's folders, not even the cwd
    # Spawned from a process that had imported bpy (a test, a notebook), sys.path holds
    # Blender's scripts/modules, whose bpy package shadows the bpy module: leave it out.
    sys.path[:] = [p for p in sys.path if not re.search(r"[/\\]bpy[/\\][\d.]+[/\\]scripts", p)]
    core = WorkerCore(max_renders, memory_limit_mb)
    conn.send(("ready", os.getpid()))
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg[0] == "stop":
            return
        if msg[0] == "scene":
            core.load(msg[1], msg[2])
            conn.send(("loaded", msg[1]))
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
                 gpu: bool = False, threads: int | None = None):
        self.core = WorkerCore(max_renders, memory_limit_mb, gpu=gpu, threads=threads)
        self.core.load(scene_hash, blend)
        self._results = None

    def ready(self) -> dict:
        import ray
        ctx = ray.get_runtime_context()
        return {"pid": os.getpid(), "node": ctx.get_node_id(), "device": self.core.device}

    def start(self, task: rt.RenderTask):
        self._results = self.core.run(task)
        return self.next()

    def next(self):
        try:
            return ("result", next(self._results))
        except StopIteration:
            self._results = None
            return ("done", self.core.recycle_reason())
