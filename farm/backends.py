"""Where renders run: one interface, two backends (DESIGN.md, "Farm request flow").

A backend starts workers for the supervisor's slots (farm/workers.py); a worker renders one
RenderTask at a time and yields its RenderResults (a preview first where asked), or raises
:class:`WorkerLost` when it died, hung past the timeout or could not start. Both backends give
a worker the scene as bytes, by content hash, never as a path on the server's disk:

- ``local`` (the embedded default): spawned processes (bpy breaks after a fork) and a pipe.
- ``ray``: one Ray actor per slot, on any machine that joined the Ray cluster; the .blend goes
  into Ray's object store once per hash (``ray.put``) and each actor fetches it from there.
  ``gpus_per_worker`` is the actor's ``num_gpus``: Ray assigns the GPU (CUDA_VISIBLE_DEVICES)
  and Cycles renders on it when it finds one.
"""

from __future__ import annotations

import hashlib
import logging
import multiprocessing as mp
import os
import re
import socket
import time
from dataclasses import dataclass
from pathlib import Path

from addon.core import blendfile, render_task as rt, tempdirs

log = logging.getLogger("gimap.farm.backends")
SPAWN = mp.get_context("spawn")
BACKENDS = ("local", "ray")


class WorkerLost(RuntimeError):
    """The worker died, hung past its timeout or could not start; its task was not done."""


class WorkerCannotStart(WorkerLost):
    """The worker refused to start for a reason a retry cannot cure (no such render device)."""


@dataclass(frozen=True)
class SceneFile:
    """The scene workers render, by content: its hash names it in every task."""

    path: Path
    hash: str

    @classmethod
    def of(cls, path) -> "SceneFile":
        path = Path(path).resolve()
        digest = hashlib.sha256()
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                digest.update(block)
        return cls(path, digest.hexdigest())

    def read(self) -> bytes:
        data = self.path.read_bytes()
        if hashlib.sha256(data).hexdigest() != self.hash:
            raise WorkerLost(f"{self.path} changed since the farm started; restart the farm")
        return data


def blender_refusal(blend) -> str | None:
    """Why this machine's workers must not render the scene file ``blend`` (saved by a newer
    Blender than the bpy module they import), or None. Read from the file's header and the
    installed module's version: the server process never imports bpy."""
    from importlib import metadata
    try:
        installed = metadata.version("bpy")
    except metadata.PackageNotFoundError:
        return "the bpy module is not installed here (pip install -e . installs it)"
    this = tuple(int(part) for part in re.findall(r"\d+", installed)[:3])
    try:
        why = blendfile.refusal(blendfile.saved_version(blend), this)
    except (OSError, blendfile.BlendFileError) as err:
        return str(err)
    return f"{blend}: {why}" if why else None


# -- local --------------------------------------------------------------------------------------

class LocalWorker:
    def __init__(self, slot: int, scene: SceneFile, max_renders: int, memory_limit_mb: float,
                 startup_timeout: float, device: str = "auto", threads: int | None = None):
        from .render_worker import local_worker_main
        self.recycle: str | None = None
        self.conn, child = SPAWN.Pipe()
        self.proc = SPAWN.Process(target=local_worker_main, name=f"gimap-render-{slot}",
                                  daemon=True,
                                  args=(child, max_renders, memory_limit_mb, device, threads))
        self.proc.start()
        child.close()
        try:
            self._ready = self._expect("ready", startup_timeout)
            self.conn.send(("scene", scene.hash, scene.read()))
            #: Cycles threads it renders with (0: every core the machine has)
            self.threads = self._expect("loaded", startup_timeout)[2]
        except WorkerLost:
            self.close()
            raise
        self.device = self._ready[2]
        self.ident = f"pid {self.proc.pid} ({self.device})"
        self.node = socket.gethostname()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _expect(self, kind: str, timeout: float):
        try:
            if not self.conn.poll(timeout):
                raise WorkerLost(f"worker did not say {kind} within {timeout:.0f}s")
            msg = self.conn.recv()
        except (EOFError, OSError):
            raise WorkerLost(f"worker exited while starting (code {self.proc.exitcode})") from None
        if msg[0] == "error":
            raise WorkerCannotStart(msg[1])
        if msg[0] != kind:
            raise WorkerLost(f"worker said {msg[0]!r} instead of {kind}")
        return msg

    def render(self, task: rt.RenderTask, timeout: float):
        try:
            self.conn.send(("render", task))
            while True:
                if not self.conn.poll(timeout):
                    raise WorkerLost(f"task timed out after {timeout:.0f}s")
                kind, value = self.conn.recv()
                if kind == "done":
                    self.recycle = value
                    return
                yield value
        except (EOFError, OSError):
            self.proc.join(1)
            raise WorkerLost(f"worker died (exit code {self.proc.exitcode})") from None

    def close(self, grace: float = 5.0) -> bool:
        """Ask the worker to stop (it removes its private folder), kill it when it does not
        within ``grace`` seconds (its folder then goes through tempdirs.clean_stale). True when
        it had died of a signal before (someone killed it: a restart, not a recycle)."""
        self.proc.join(0)
        died = self.proc.exitcode is not None and self.proc.exitcode < 0
        if self.proc.is_alive():
            try:
                self.conn.send(("stop",))
            except OSError:  # its end is closed: it is dying already
                pass
            self.proc.join(grace)
        kill = self.proc.is_alive()
        if kill:
            self.proc.kill()
            self.proc.join(5)
        # Killed by someone else while it was asked to stop counts too.
        died = died or (not kill and self.proc.exitcode is not None and self.proc.exitcode < 0)
        if self.proc.exitcode != 0:  # killed (here or by anyone): its folder is still there
            tempdirs.clean_stale()
        self.conn.close()
        return died


class LocalBackend:
    name = "local"

    def __init__(self, scene: SceneFile, max_renders: int = 50, memory_limit_mb: float = 4096.0,
                 startup_timeout: float = 120.0, device: str = "auto",
                 threads: int | None = None):
        self.scene, self.max_renders, self.device = scene, max_renders, device
        self.memory_limit_mb, self.startup_timeout = memory_limit_mb, startup_timeout
        self.threads = threads  # Cycles threads per worker (None: Cycles' own, every core)

    def start_worker(self, slot: int) -> LocalWorker:
        return LocalWorker(slot, self.scene, self.max_renders, self.memory_limit_mb,
                           self.startup_timeout, self.device, self.threads)

    def close(self) -> None:
        pass


# -- ray ----------------------------------------------------------------------------------------

def _auth_mode() -> str:
    """Ray's authentication mode in this process ("token", "disabled")."""
    from ray._raylet import get_authentication_mode
    from ray._private.authentication.authentication_utils import get_authentication_mode_name
    return get_authentication_mode_name(get_authentication_mode())


class RayWorker:
    def __init__(self, backend: "RayBackend", slot: int):
        import ray
        self._ray = ray
        self.recycle: str | None = None
        self._died = False
        self.actor = backend.actor_class.remote(
            backend.scene.hash, backend.scene_ref, backend.max_renders, backend.memory_limit_mb,
            backend.device, backend.threads)
        try:
            info = ray.get(self.actor.ready.remote(), timeout=backend.startup_timeout)
        except ray.exceptions.GetTimeoutError:
            self.close()
            raise WorkerLost(f"actor did not start within {backend.startup_timeout:.0f}s "
                             "(is a node with the resources it asks for in the cluster?)") from None
        except ray.exceptions.RayError as err:
            self.close()
            reason = _first_line(err)
            cannot = any(name in str(err) for name in ("DeviceError", "SceneTooNew"))
            kind = WorkerCannotStart if cannot else WorkerLost
            raise kind(f"actor failed to start: {reason}") from None
        self.node, self.pid, self.device = info["node"], info["pid"], info["device"]
        self.threads = info["threads"]
        self.ident = f"actor pid {self.pid} on node {self.node[:8]} ({self.device})"

    def render(self, task: rt.RenderTask, timeout: float):
        ray = self._ray
        ref = self.actor.start.remote(task)
        while True:
            try:
                kind, value = ray.get(ref, timeout=timeout)
            except ray.exceptions.GetTimeoutError:
                self.close()
                raise WorkerLost(f"task timed out after {timeout:.0f}s") from None
            except ray.exceptions.RayError as err:
                self._died = True
                raise WorkerLost(f"actor died: {_first_line(err)}") from None
            if kind == "done":
                self.recycle = value
                return
            yield value
            ref = self.actor.next.remote()

    def close(self) -> bool:
        """Kill the actor; True when it had died before (its node went, someone killed it),
        as LocalWorker.close says."""
        try:
            self._ray.kill(self.actor, no_restart=True)
        except Exception:  # already gone with its node
            pass
        return self._died


def _reachable(address: str | None, timeout: float = 5.0) -> None:
    """Refuse an address where no Ray cluster listens, at once: ray.init retries for ever."""
    if address in (None, "auto") or address.startswith("ray://"):
        return
    host, _, port = address.rpartition(":")
    try:
        socket.create_connection((host.strip("[]") or "127.0.0.1", int(port)), timeout).close()
    except (OSError, ValueError) as err:
        raise ConnectionError(f"no Ray cluster answers at {address} ({err})") from None


def _first_line(err) -> str:
    return str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__


class RayBackend:
    """Actors on a Ray cluster. ``address``: None starts Ray on this machine; "auto" or
    "HOST:PORT" joins a running cluster (``ray start --head`` on the farm machine)."""

    name = "ray"

    def __init__(self, scene: SceneFile, address: str | None = None, gpus_per_worker: float = 0,
                 max_renders: int = 50, memory_limit_mb: float = 4096.0,
                 startup_timeout: float = 300.0, threads: int | None = None,
                 device: str = "auto"):
        import ray
        from .render_worker import RenderActor
        self.scene, self.max_renders, self.memory_limit_mb = scene, max_renders, memory_limit_mb
        self.gpus_per_worker, self.startup_timeout, self.threads = gpus_per_worker, \
            startup_timeout, threads
        # An actor without a GPU of its own (num_gpus 0) must not take one that Ray gave to
        # another: auto means the CPU there.
        self.device = "cpu" if device == "auto" and not gpus_per_worker else device
        self._started_ray = not ray.is_initialized()
        if self._started_ray:
            _reachable(address)
            t0 = time.perf_counter()
            # No address: a Ray of our own, "local", never one nobody named (RAY_ADDRESS, or a
            # cluster someone started on this machine, which ray.init would join by itself).
            # Ours listens on every interface (Ray 2.61 binds no loopback only), so it runs
            # with Ray's token authentication whatever Ray's default: only a client holding
            # the token it generates (~/.ray/auth_token) gets in.
            if not address:
                os.environ.setdefault("RAY_AUTH_MODE", "token")
            ray.init(address=address or "local", include_dashboard=False, log_to_driver=False,
                     configure_logging=False)
            log.info("Ray %s in %.1fs (authentication: %s): %s",
                     "joined" if address else "started", time.perf_counter() - t0,
                     _auth_mode(), ray.cluster_resources())
        self.scene_ref = ray.put(scene.read())  # once per hash; actors fetch it from the store
        # Each actor reserves the cores its Cycles uses (``threads``; one when Cycles takes
        # what it finds), so Ray places no more actors on a node than its cores serve.
        self.actor_class = ray.remote(num_cpus=threads or 1, num_gpus=gpus_per_worker,
                                      max_restarts=0)(RenderActor)

    def start_worker(self, slot: int) -> RayWorker:
        return RayWorker(self, slot)

    def close(self) -> None:
        import ray
        if self._started_ray and ray.is_initialized():
            ray.shutdown()
