"""The store's one writer: a single thread that stores render results, light states and heat.

Render workers only return results (addon.core.render_task); everything that changes the store
goes through :class:`Writer`, one job at a time, in order, on its own thread (a one-thread
executor), with its own SQLite connection. A job that stores maps also publishes their
encodings (farm/published.py) and then tells the map tree and the viewers, so a ``node_ready``
event always names files that exist.
"""

from __future__ import annotations

import logging
import os
import shutil
import sqlite3
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

from addon.core import render_task as rt
from addon.core.atomic import atomic_path
from addon.core.exr import CubeMaps
from addon.core.store import Store

from . import encoding as enc
from . import published

log = logging.getLogger("gimap.farm.writer")


class StorageError(RuntimeError):
    """The store (its disk) could not record something: the server's fault, never a node's or a
    worker's."""


class Writer:
    """Owns the store for writing. Methods submit a job and return its Future.

    maptree : told what was stored (``record_result``)
    on_stored : called with (result, content hash) after maps are stored and published
    """

    def __init__(self, store_root, maptree, on_stored=None, max_light_states: int = 32):
        self.root = Path(store_root)
        self.maptree = maptree
        self.on_stored = on_stored or (lambda result, content_hash: None)
        self.max_light_states = max_light_states
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="gimap-writer")
        self.store: Store = self._pool.submit(Store, self.root).result()
        self.baked_light = self._pool.submit(self._baked_light).result()
        self.refused = 0
        self.light_states_deleted = 0

    def _baked_light(self) -> str:
        """The light key the store was baked for (kept whatever the cap): the CLI records it;
        for an older store, the light key with the most maps."""
        meta = self.store.meta
        if meta.get("baked_light_key"):
            return meta["baked_light_key"]
        row = self.store.db.execute("SELECT light_key FROM maps WHERE status = 'baked' GROUP BY "
                                    "light_key ORDER BY COUNT(*) DESC LIMIT 1").fetchone()
        key = row[0] if row else self.maptree.light_key
        self.store.set_meta("baked_light_key", key)
        return key

    def close(self) -> None:
        self._pool.submit(self.store.close).result()
        self._pool.shutdown(wait=True)

    # -- jobs ------------------------------------------------------------------------------

    def store_result(self, result: rt.RenderResult) -> Future:
        """Store a result; the Future gives the result as stored (a refused one as FAILED)."""
        return self._pool.submit(self._store_result, result)

    def persist_light(self, light: str, state: dict) -> Future:
        """Record a light state as the store's current one. Called before the map tree switches
        to it (Farm.change_light): a change the store cannot record is not made, and a restart
        comes back to the last change that was made."""
        def job():
            self.store.put_light_state(state)
            self.store.set_meta("light_key", light)
            self.store.touch_light_state(light)
        return self._pool.submit(job)

    def clear_failures(self, pairs) -> Future:
        """Delete the recorded failures of (key, light key) ``pairs``."""
        def job():
            for key, light in pairs:
                self.store.clear_failure(key, light)
        return self._pool.submit(job)

    def cap_light_states(self) -> Future:
        """Delete the light states past the cap (after a light change)."""
        return self._pool.submit(lambda: self._cap_light_states(self.maptree.light_key))

    def _cap_light_states(self, current: str) -> None:
        """Delete the least recently used light states (and their maps) past the cap, never
        the current one or the baked one."""
        keys = self.store.light_keys_by_use()
        excess = len(keys) - self.max_light_states
        for key in [k for k in keys if k not in (current, self.baked_light)][:max(0, excess)]:
            self.maptree.forget_light(key)  # first: nothing serves it any more
            self.store.delete_light_state(key)
            self.light_states_deleted += 1
            log.info("deleted light state %s and its maps (more than %d light states)", key,
                     self.max_light_states)

    def persist_heat(self, heat: dict[int, int]) -> Future:
        def job():
            self.store.set_heat(heat)
            return len(heat)
        return self._pool.submit(job)

    def mark_queued(self, marks: list[tuple[int, str]]) -> Future:
        """Mark nodes queued in the store (never over maps: a baked row stays baked)."""
        def job():
            self.store.mark_queued(marks)
            return len(marks)
        return self._pool.submit(job)

    def publish(self, key: int, light: str) -> Future:
        """Publish (key, light)'s stored maps if their files are missing (a store baked by the
        CLI); the Future gives their content hash, or None when the node has no maps."""
        def job():
            info = self.store.map_info(key, light)
            if info is None or info["status"] != "baked":
                return None
            content_hash = info["content_hash"]
            if not all((self._published_dir / published.relpath(light, key, content_hash, e))
                       .is_file() for e in published.EXTENSIONS):
                try:
                    maps = self.store.read_map(key, light)
                except ValueError as err:  # damaged or empty: the node's failure, not a 500
                    log.error("node %d (light %s): its map file is damaged, rendering it again: "
                              "%s", key, light, err)
                    self.store.discard_map(key, light, f"damaged map file: {err}")
                    self.maptree.discard_maps(key, light)
                    return None
                self._publish(key, light, content_hash, maps)
            return content_hash
        return self._pool.submit(job)

    def call(self, fn, *args) -> Future:
        """Run ``fn(store, *args)`` on the writer thread (for reads that must see its writes)."""
        return self._pool.submit(fn, self.store, *args)

    # -- on the writer thread --------------------------------------------------------------

    @property
    def _published_dir(self) -> Path:
        return self.root / published.FOLDER

    def _store_result(self, result: rt.RenderResult) -> rt.RenderResult:
        if result.light_key not in self.maptree.light_states:
            log.info("dropped a result for node %d: its light state %s was deleted meanwhile",
                     result.key, result.light_key)
            return rt.RenderResult(result.key, result.light_key, rt.FAILED,
                                   reason="its light state was deleted")
        try:
            self.store.put_light_state(self.maptree.light_state(result.light_key))
            maps = self.store.apply_result(result)
        except (OSError, sqlite3.Error) as err:  # the disk's, not the result's: nothing recorded
            raise StorageError(f"the store cannot record the result for node {result.key}: "
                               f"{err}") from None
        except (rt.InvalidResult, KeyError, ValueError) as err:
            self.refused += 1
            log.error("refused the result for node %d (light %s): %s", result.key,
                      result.light_key, err)
            result = rt.RenderResult(result.key, result.light_key, rt.FAILED,
                                     reason=f"result refused: {err}", seconds=result.seconds)
            self.store.apply_result(result)
            maps = None
        content_hash = None
        try:
            if result.outcome in (rt.BAKED, rt.CARRIED_OVER):
                content_hash = self.store.map_info(result.key, result.light_key)["content_hash"]
            if result.outcome == rt.BAKED:
                self._publish(result.key, result.light_key, content_hash, maps)
            elif result.outcome == rt.CARRIED_OVER:
                self._carry_published(result.key, result.previous_light, result.light_key,
                                      content_hash)
        except (OSError, sqlite3.Error) as err:  # the maps are stored; published on demand later
            raise StorageError(f"cannot publish the maps of node {result.key}: {err}") from None
        self.maptree.record_result(result, content_hash)
        self.on_stored(result, content_hash)
        return result

    def _publish(self, key: int, light: str, content_hash: str, maps: CubeMaps) -> None:
        for encoding in published.EXTENSIONS:
            path = self._published_dir / published.relpath(light, key, content_hash, encoding)
            with atomic_path(path) as tmp:
                tmp.write_bytes(enc.encode(maps, encoding))

    def _carry_published(self, key: int, old: str, new: str, content_hash: str) -> None:
        """The new light key's published files are the old one's (hard links, else copies)."""
        for encoding in published.EXTENSIONS:
            src = self._published_dir / published.relpath(old, key, content_hash, encoding)
            dst = self._published_dir / published.relpath(new, key, content_hash, encoding)
            if not src.is_file():
                self._publish(key, new, content_hash, self.store.read_map(key, new))
                return
            with atomic_path(dst) as tmp:
                try:
                    os.link(src, tmp)
                except OSError:
                    shutil.copyfile(src, tmp)
