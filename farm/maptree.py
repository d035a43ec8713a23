"""The GI map tree in memory: which nodes have maps for which light key, and the request flow.

:meth:`MapTree.locate` is the paper's Algorithm 1, generalised (DESIGN.md, "Farm request flow"):
heat table first; else the deepest node on the root-to-leaf path that has maps for the light key
is served and the next missing node below it is queued; nothing on the path: the root is queued.
After a light change, a node without fresh maps is served stale (its last maps, flagged) when
that is deeper than the deepest fresh node, and is queued for a fresh render.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from addon.core import octree as oct
from addon.core.store import BAKED, Store

from .heat import HeatTable
from .tasks import Task, TaskQueue

#: Queued work for a node is kept while a request came from within this many seconds ...
NEAR_SECONDS = 60.0
#: ... and from within this many node sizes of the node's centre.
NEAR_NODE_SIZES = 1.5
#: Recent request positions remembered for nearness (a ring buffer).
RECENT_POSITIONS = 256
#: Cap on queued render tasks: past it, requests are still answered but queue nothing new.
MAX_QUEUED = 10000
#: In an adaptive store, a node whose subtree visitors entered this often is rendered on demand
#: without the probe test: visitor heat calls for the split.
HOT_SPLIT_HEAT = 200


@dataclass
class Served:
    key: int
    level: int
    centre: tuple
    light_key: str
    fresh: bool
    #: Settings hash of the maps: a preview and its full-quality replacement differ in it.
    version: str | None = None


@dataclass
class HotLeaf:
    """A heat-table payload: the served record and the leaf's encoded maps by encoding."""

    served: Served
    encoded: dict = field(default_factory=dict)


@dataclass
class Answer:
    leaf: int
    light_key: str
    served: Served | None
    is_leaf: bool
    pending: list[int] = field(default_factory=list)
    from_heat_table: bool = False


class MapTree:
    """Index of a store's maps plus the heat table and the render queue of the farm.

    store : an open Store (used under this object's lock only)
    heat_capacity : heat table size; default 1/5 of the leaf count (the paper's choice), at most
        ``max_heat_capacity``
    """

    def __init__(self, store: Store, heat_capacity: int | None = None,
                 max_heat_capacity: int = 65536, clock=time.monotonic):
        self.store = store
        self.tree = store.tree
        self.clock = clock
        self._lock = threading.RLock()
        meta = store.meta
        self.light_key: str = meta.get("light_key") or store.put_light_state({})
        self.split_tolerance: float | None = meta.get("split_tolerance")
        self.lights: dict = store.light_state(self.light_key)
        leaves = 8 ** self.tree.depth
        cap = leaves // 5 if heat_capacity is None else heat_capacity
        self.heat_table = HeatTable(min(cap, max_heat_capacity))
        self.queue = TaskQueue()
        self._maps: dict[int, dict[str, float]] = collections.defaultdict(dict)  # key -> lk -> t
        self._versions: dict[tuple[int, str], str] = {}  # (key, lk) -> settings hash
        self._skipped: dict[int, str] = {}
        self._centres: dict[int, tuple] = {}
        self.heat: collections.Counter = collections.Counter()
        self._recent: collections.deque = collections.deque(maxlen=RECENT_POSITIONS)
        self._heat_dirty: set[int] = set()
        self.counters = collections.Counter()
        self.reload()

    # -- loading ---------------------------------------------------------------------------

    def reload(self) -> None:
        """Read nodes and baked maps from the store (at start, after a restart)."""
        with self._lock:
            self._maps.clear()
            for node in self.store.nodes():
                self._centres[node.key] = node.centre
                if node.skip:
                    self._skipped[node.key] = node.skip
                if node.heat:
                    self.heat[node.key] = node.heat
            rows = self.store.db.execute(
                "SELECT key, light_key, updated, settings_hash FROM maps WHERE status = ?",
                (BAKED,))
            for key, light, updated, version in rows:
                self._maps[key][light] = updated
                self._versions[(key, light)] = version

    def centre(self, key: int) -> tuple:
        c = self._centres.get(key)
        return c if c is not None else tuple(self.tree.node_centre(key))

    def has_maps(self, key: int, light: str) -> bool:
        return light in self._maps.get(key, ())

    def latest_light(self, key: int) -> str | None:
        """Light key of the newest maps of a node, whatever the light key (for stale serving)."""
        maps = self._maps.get(key)
        return max(maps, key=maps.get) if maps else None

    def mark_ready(self, key: int, light: str) -> None:
        """A worker finished maps for (key, light)."""
        with self._lock:
            self._maps[key][light] = time.time()
            self._centres[key] = tuple(self.store.node_centre(key))  # it may have moved
            info = self.store.map_info(key, light)
            self._versions[(key, light)] = info["settings_hash"] if info else None
            if self.heat_table.peek(key, light) is not None:
                self.heat_table.drop(key)  # it held a preview's record and encoded maps

    def version(self, key: int, light: str) -> str | None:
        return self._versions.get((key, light))

    def mark_skipped_from_store(self, key: int) -> None:
        """A worker found the node's capture point invalid and recorded it in the store."""
        with self._lock:
            node = self.store.node(key)
            if node is not None and node.skip:
                self._skipped[key] = node.skip

    def mark_failed(self, key: int, light: str, error: str) -> None:
        with self._lock:
            self.store.add_nodes([key])
            self.store.set_status(key, light, "failed", error=error[-2000:])

    def read_map(self, key: int, light: str):
        with self._lock:
            return self.store.read_map(key, light)

    def store_light_state(self, light: str) -> dict:
        with self._lock:
            return self.store.light_state(light)

    # -- the request flow ------------------------------------------------------------------

    def locate(self, position, light: str | None = None) -> Answer:
        """Answer a viewer at ``position`` (Blender world space, (3,) finite) for ``light``."""
        light = light or self.light_key
        p = np.asarray(position, dtype=np.float64).reshape(1, 3)
        leaf = self.tree.locate_point_key(p[0])
        if leaf == 0:
            raise ValueError("position is outside the scene bounds")
        with self._lock:
            self._recent.append((self.clock(), p[0].copy()))
            self.heat[leaf] += 1
            self._heat_dirty.add(leaf)
            self.counters["locates"] += 1
            if self.heat_table.lookup(leaf, light) is not None:  # it counts hits and misses
                return Answer(leaf, light, self._served(leaf, light, True), True,
                              from_heat_table=True)
            path = oct.path_keys(leaf)
            # A skipped-not-needed node's parent serves its whole subtree: the path ends there.
            cut = next((i for i, k in enumerate(path) if self._skipped.get(k) == "not-needed"),
                       None)
            path = path[:cut]
            fresh = next((k for k in reversed(path) if self.has_maps(k, light)), None)
            stale = next((k for k in reversed(path) if self._maps.get(k)), None)
            pending = []
            if stale is not None and (fresh is None or oct.key_level(stale) > oct.key_level(fresh)):
                served = self._served(stale, self.latest_light(stale), False)
                pending.append(self._queue(stale, light, p[0], leaf,
                                           previous=self.latest_light(stale)))
            elif fresh is not None:
                served = self._served(fresh, light, True)
            else:
                served = None
            start = oct.key_level(served.key) + 1 if served else 0
            below = next((k for k in path[start:] if k not in self._skipped), None)
            if below is not None and not (served and not served.fresh):
                pending.append(self._queue(below, light, p[0], leaf))
            is_leaf = served is not None and served.key == leaf
            if is_leaf and served.fresh:
                # The entry holds the leaf's encoded maps once a viewer has fetched them.
                self.heat_table.offer(leaf, self.heat[leaf], light, HotLeaf(served))
            return Answer(leaf, light, served, is_leaf, [k for k in pending if k is not None])

    def _served(self, key: int, light: str, fresh: bool) -> Served:
        return Served(key, oct.key_level(key), self.centre(key), light, fresh,
                      self._versions.get((key, light)))

    def priority(self, key: int, position, leaf: int) -> float:
        """Hotter leaves and nodes nearer the requesting camera first; coarse levels first."""
        diag = self.tree.node_diagonal(key) or 1.0
        dist = float(np.linalg.norm(np.asarray(self.centre(key)) - position)) / diag
        return (1.0 + math.log1p(self.heat[leaf])) / (1.0 + dist) + (oct.MAX_LEVEL
                                                                   - oct.key_level(key)) * 1e-3

    def _queue(self, key: int, light: str, position, leaf: int,
               previous: str | None = None) -> int | None:
        if key in self._skipped or len(self.queue) >= MAX_QUEUED:
            return None
        split = self.split_tolerance
        if split is not None and (previous is not None or self.subtree_heat(key) >= HOT_SPLIT_HEAT):
            split = None  # it had maps (it was needed), or visitors call for it
        task = Task(key, light, self.priority(key, position, leaf), self.centre(key),
                    previous_light=previous, split_tolerance=split,
                    preview=previous is None and not self._maps.get(key))
        self.queue.put(task)
        return key

    def subtree_heat(self, key: int) -> int:
        """Visits of the leaves below (or at) a node."""
        level = oct.key_level(key)
        shift = 3 * (self.tree.depth - level)
        return sum(h for leaf, h in self.heat.items() if leaf >> shift == key)

    def wanted(self, task: Task) -> bool:
        """Whether a queued task is still worth rendering: its light key is current and, for
        work asked for by a position, someone stood near its node recently."""
        if task.light_key != self.light_key:
            return False
        if not task.anchored:
            return True
        now = self.clock()
        diag = self.tree.node_diagonal(task.key) or 1.0
        centre = np.asarray(task.centre)
        with self._lock:
            return any(now - t <= NEAR_SECONDS
                       and np.linalg.norm(p - centre) <= NEAR_NODE_SIZES * diag
                       for t, p in self._recent)

    # -- lights ----------------------------------------------------------------------------

    def set_lights(self, lights: dict) -> str:
        """Switch to a new dynamic light state; returns its light key.

        Queued work for the old key is dropped; every node that had maps for the old key is
        queued for the new one, hottest first, so stale maps are replaced where they matter.
        Each task carries the old key: the worker re-renders the node only when its probe
        cubes under the two light states differ, and otherwise carries its maps over.
        """
        with self._lock:
            old = self.light_key
            light = self.store.put_light_state(lights)
            if light == old:
                return light
            self.light_key, self.lights = light, lights
            self.store.set_meta("light_key", light)
            self.heat_table.invalidate(light)
            self.queue.drop_where(lambda t: t.light_key != light)
            subtree_heat = collections.Counter()
            for leaf, h in self.heat.items():
                for k in oct.path_keys(leaf):
                    subtree_heat[k] += h
            last_seen = self._recent[-1][1] if self._recent else None
            for key in [k for k, m in self._maps.items() if old in m and light not in m]:
                # Hottest first; among equally hot nodes, nearest the latest camera first.
                near = 0.0
                if last_seen is not None:
                    diag = self.tree.node_diagonal(key) or 1.0
                    near = 1.0 / (1.0 + np.linalg.norm(np.asarray(self.centre(key)) - last_seen)
                                  / diag)
                priority = (1.0 + math.log1p(subtree_heat[key]) + 0.5 * near
                            + (oct.MAX_LEVEL - oct.key_level(key)) * 1e-3)
                self.queue.put(Task(key, light, priority, self.centre(key), anchored=False,
                                    previous_light=old))
            self.counters["light_changes"] += 1
            return light

    # -- heat persistence ------------------------------------------------------------------

    def flush_heat(self) -> int:
        """Write heat counts of leaves visited since the last flush to the store."""
        with self._lock:
            dirty, self._heat_dirty = self._heat_dirty, set()
            if not dirty:
                return 0
            self.store.add_nodes(sorted(k for k in dirty if k not in self._centres))
            for k in dirty:
                self._centres.setdefault(k, tuple(self.tree.node_centre(k)))
            with self.store.transaction():
                self.store.db.executemany("UPDATE nodes SET heat = ? WHERE key = ?",
                                          [(self.heat[k], k) for k in dirty])
            return len(dirty)

