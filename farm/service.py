"""The farm as one object: the map tree, the writer, the render workers and the events.

:class:`Farm` composes the parts (farm/maptree.py, farm/writer.py, farm/workers.py with a
backend of farm/backends.py, farm/events.py) and makes the changes that span them: a light
change (recorded, made current, announced: in that order, one at a time) and clearing the
blocklist. The HTTP side (farm/app.py) only calls it.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from pathlib import Path

from addon.core import octree as oct
from addon.core import render_task as rt, tempdirs
from addon.core.exr import read_cube_exr
from addon.core.settings import BakeSettings
from addon.core.store import WORLD_NAME, Store, StoreError
from addon.core.tolerances import LIGHT_CHANGE_TOLERANCE

from . import encoding as enc
from .answers import map_url
from .backends import LocalBackend, RayBackend, SceneFile
from .events import EventHub
from .maptree import MapTree
from .tasks import MAX_QUEUED_PER_CLIENT
from .workers import Supervisor
from .writer import Writer

log = logging.getLogger("gimap.farm")

#: How long an operator's change (a light, the blocklist) waits for the store to record it,
#: behind the writer's queue.
STORE_WAIT_SECONDS = 30.0


class Farm:
    """Everything the API serves from: the map tree, the writer, the workers and the events.

    backend : "local" (spawned processes) or "ray" (actors; ``ray_address`` None starts Ray on
        this machine, "auto" or "HOST:PORT" joins a cluster; ``gpus_per_worker`` is each
        actor's num_gpus)
    """

    def __init__(self, store_root, blend=None, workers: int = 1, heat_capacity=None,
                 task_timeout: float = 300.0, max_renders: int = 50,
                 memory_limit_mb: float = 4096.0, heat_flush_seconds: float = 10.0,
                 split_tolerance: float | None = None,
                 light_change_tolerance: float | None = LIGHT_CHANGE_TOLERANCE,
                 progressive: bool = True, backend: str = "local",
                 ray_address: str | None = None, gpus_per_worker: float = 0,
                 max_light_states: int = 32, device: str = "auto",
                 threads_per_worker: int | None = None,
                 max_queued_per_client: int = MAX_QUEUED_PER_CLIENT):
        self.root = Path(store_root)
        with Store(self.root) as store:
            try:
                self.meta = store.meta
                self.resolution = store.resolution
                self.maptree = MapTree(store, heat_capacity=heat_capacity,
                                       max_queued_per_client=max_queued_per_client)
                settings = self.meta.get("bake_settings") or {"resolution": self.resolution}
                self.settings = BakeSettings(**settings)
            except (KeyError, TypeError, ValueError) as err:  # SettingsError is a ValueError
                raise StoreError(f"the store at {self.root} has damaged metadata "
                                 f"({type(err).__name__}: {err})") from None
        if split_tolerance is not None:  # else the store's (an adaptive bake sets it)
            self.maptree.split_tolerance = split_tolerance or None
        self.events = EventHub()
        #: One light change at a time, from the answer's state to its event (change_light).
        self._light_lock = threading.Lock()
        #: The last light change made: what a viewer that (re)connects is told first.
        self.light_announced = {"seq": 0, "light_key": self.maptree.light_key,
                                "lights": self.maptree.lights}
        recorded = self.meta.get("blend_path")
        blend = blend or recorded
        self.blend = Path(blend) if blend and Path(blend).is_file() else None
        #: Why this farm renders nothing (None when it renders): said loudly at start and by
        #: /api/v1/workers.
        self.not_rendering = (
            "--workers 0" if workers <= 0 else None if self.blend is not None else
            "the store records no scene file (give --blend)" if not recorded else
            f"the scene file the store was baked from, {recorded}, is gone (give --blend)")
        self.writer = Writer(self.root, self.maptree, on_stored=self._on_stored,
                             max_light_states=max_light_states)
        self.backend_name = backend
        self._backend_args = dict(max_renders=max_renders, memory_limit_mb=memory_limit_mb,
                                  ray_address=ray_address, gpus_per_worker=gpus_per_worker,
                                  device=device, threads=threads_per_worker)
        self.supervisor = None
        self.scene = None
        self._backend = None
        self._supervisor_args = dict(n_workers=workers, settings_json=self.settings.to_json(),
                                     task_timeout=task_timeout,
                                     change_tolerance=light_change_tolerance or None,
                                     progressive=progressive)
        self.rendering = self.blend is not None and workers > 0
        self.heat_flush_seconds = heat_flush_seconds
        self._flusher = None
        self._stop = threading.Event()
        self.bytes_served = 0
        self._world_png: bytes | None = None  # world_png's encoding, made on first request
        self.started = time.time()

    def _make_backend(self):
        self.scene = SceneFile.of(self.blend)
        a = self._backend_args
        if self.backend_name == "ray":
            return RayBackend(self.scene, address=a["ray_address"],
                              gpus_per_worker=a["gpus_per_worker"], max_renders=a["max_renders"],
                              memory_limit_mb=a["memory_limit_mb"], device=a["device"],
                              threads=a["threads"])
        return LocalBackend(self.scene, max_renders=a["max_renders"],
                            memory_limit_mb=a["memory_limit_mb"], device=a["device"],
                            threads=a["threads"])

    def connect(self) -> None:
        """Prepare the render backend (start or join Ray): before serving, so that a cluster
        that cannot be reached is one clear error, not a failed startup."""
        if self.rendering and self._backend is None:
            self._backend = self._make_backend()

    def start(self) -> None:
        tempdirs.clean_stale()  # what killed workers and bakes of earlier runs left behind
        if self.rendering:
            self.connect()
            self.supervisor = Supervisor(self.maptree, self.writer, self._backend,
                                         self.scene.hash, **self._supervisor_args)
            self.supervisor.start()
        self._flusher = threading.Thread(target=self._flush_loop, daemon=True, name="gimap-heat")
        self._flusher.start()

    def stop(self) -> None:
        self._stop.set()
        if self.supervisor:
            self.supervisor.stop()
        if self._flusher:
            self._flusher.join(5)
        self.flush_heat()
        self.writer.close()

    def world_png(self) -> bytes | None:
        """The world cube (WORLD_NAME, written by the bake) in rgbe8, encoded once."""
        if self._world_png is None:
            path = self.root / WORLD_NAME
            if not path.is_file():
                return None
            self._world_png = enc.encode(read_cube_exr(path), "rgbe8")
        return self._world_png

    def flush_heat(self) -> int:
        """Write the heat of visited leaves and the queued marks of new tasks to the store."""
        self.writer.mark_queued(self.maptree.take_queued_marks())
        return self.writer.persist_heat(self.maptree.take_heat_updates()).result()

    def _flush_loop(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(0.05):  # batched visits fold in 20 times a second
            self.maptree.fold_visits()
            if time.monotonic() - last >= self.heat_flush_seconds:
                last = time.monotonic()
                try:
                    self.flush_heat()
                except Exception:
                    log.exception("could not write heat to the store")

    def change_light(self, name: str, changes: dict) -> dict:
        """Change one dynamic light for every visitor; returns the light_changed event.

        One change at a time: the new state is recorded in the store first (when that fails,
        nothing changed: memory, events and renders keep the old state), then made current,
        then announced with a sequence number, so viewers get changes in the order they were
        made and each answer's key and lights are one state. KeyError for no such light;
        OSError, sqlite3.Error or TimeoutError when the store cannot record it.
        """
        with self._light_lock:
            key, lights = self.maptree.changed_lights(name, changes)
            self.writer.persist_light(key, lights).result(STORE_WAIT_SECONDS)
            self.maptree.set_lights(lights)
            event = {"type": "light_changed", "seq": self.light_announced["seq"] + 1,
                     "light_key": key, "lights": lights}
            self.light_announced = {k: event[k] for k in ("seq", "light_key", "lights")}
            self.events.publish(event)
        try:  # made and announced; the cap's deletions are the store's housekeeping
            self.writer.cap_light_states().result(STORE_WAIT_SECONDS)
        except Exception:
            log.exception("could not delete the light states past the cap")
        return event

    def clear_failures(self, key: int | None = None) -> list[tuple[int, str]]:
        """Clear the blocklist (of node ``key``, or all of it), in memory and in the store;
        the pairs cleared."""
        pairs = self.maptree.clear_failures(key)
        self.writer.clear_failures(pairs).result(STORE_WAIT_SECONDS)
        return pairs

    def _on_stored(self, result: rt.RenderResult, content_hash: str | None) -> None:
        if result.outcome not in (rt.BAKED, rt.CARRIED_OVER):
            return
        key, light = result.key, result.light_key
        self.events.publish({"type": "node_ready", "key": key, "level": oct.key_level(key),
                             "light_key": light, "url": map_url(key, light, content_hash),
                             "quality": result.quality})

    async def publish(self, key: int, light: str,
                      content_hash: str | None = None) -> str | None:
        """Publish (key, light)'s maps if they are not yet (a store baked by the CLI); their
        content hash, or None when the node has no maps for the light key (or not those of
        ``content_hash``)."""
        if not self.maptree.has_maps(key, light) or (
                content_hash is not None and self.maptree.content_hash(key, light) != content_hash):
            return None  # nothing to publish: never a writer job for a stranger's URL
        return await asyncio.wrap_future(self.writer.publish(key, light))
