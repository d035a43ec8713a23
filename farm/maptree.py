"""The GI map tree in memory: which nodes have maps for which light key, and the request flow.

:meth:`MapTree.locate` is the paper's Algorithm 1, generalised (DESIGN.md, "Farm request flow"):
heat table first; else the deepest node on the root-to-leaf path that has maps for the light key
is served and the next missing node below it is queued; nothing on the path: the root is queued.
After a light change, a node without fresh maps is served stale (its last maps, flagged) when
that is deeper than the deepest fresh node, and is queued for a fresh render.

Concurrency (the farm's whole model, held by tests/farm/test_concurrency.py):

- Each module owns one lock and never calls another module while holding it: MapTree's
  ``_lock``, the TaskQueue's condition, the HeatTable's lock. MapTree builds tasks under its
  lock and puts them in the queue after releasing it; the queue asks :meth:`wanted` after
  releasing its own. No lock is ever held across I/O.
- The MapTree never touches the store after loading it: the writer thread (farm/writer.py) is
  the store's only user, and tells the MapTree what it stored (:meth:`record_result`).
- The common request, a hot leaf, takes no lock at all: the heat table's dict read, then an
  append to a deque of visits (both atomic under the GIL), which :meth:`fold_visits` folds into
  the heat counts in batches. Every other operation on the request path is O(depth) or
  O(log n); light changes never walk the whole tree under the lock.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from addon.core import neighbourhood
from addon.core import octree as oct
from addon.core import render_task as rt
from addon.core.lightkey import light_key
from addon.core.store import BAKED, Store

from .heat import HeatTable
from .tasks import MAX_QUEUED_PER_CLIENT, Task, TaskQueue

#: Queued work for a node is kept while a request came from within this many seconds ...
NEAR_SECONDS = 60.0
#: ... and from within this many node sizes of the node's centre.
NEAR_NODE_SIZES = 1.5
#: Recent request positions remembered for nearness (a ring buffer).
RECENT_POSITIONS = 256
#: Cap on queued render tasks: past it, requests are still answered but queue nothing new.
MAX_QUEUED = 10000
#: Re-renders after a light change are queued in batches as the queue drains: it holds at most
#: REFILL_HIGH of them, topped up when fewer than REFILL_LOW are left.
REFILL_LOW, REFILL_HIGH = 16, 64
#: In an adaptive store, a node whose subtree visitors entered this often is rendered on demand
#: without the probe test: visitor heat calls for the split.
HOT_SPLIT_HEAT = 200
#: A (node, light key) whose renders failed this often is blocklisted: never queued again for
#: that light state (a later light state, or a successful bake, clears it).
BLOCK_AFTER_FAILURES = 3
#: A node asked for as a neighbour (the cells around a camera) weighs this much of the camera's
#: own at equal heat and distance: what the camera stands in comes first.
NEIGHBOUR_PRIORITY = 0.5
#: A node with maps for an older light state is re-rendered at this much of the priority of
#: a new place (no maps at all) of the same heat and distance: a visitor there sees GI already
#: (the old light's), one at a new place only a coarse node's.
STALE_PRIORITY = 0.5
#: A pending leaf's answer is given again for this long (its visits still count), then the
#: path is served again; at most MAX_PENDING_ANSWERS leaves' answers are kept.
PENDING_ANSWER_SECONDS = 1.0
MAX_PENDING_ANSWERS = 65536


class UnknownLight(LookupError):
    """A light key that names no light state of the farm: nothing may be queued for it (a
    visitor with random keys would fill the queue with tasks nobody renders)."""


@dataclass(frozen=True)
class Served:
    key: int
    level: int
    centre: tuple
    light_key: str
    fresh: bool
    #: Content hash of the maps (Store.content_hash): what their published names are made of;
    #: a preview and its full-quality replacement, or a re-bake, differ in it.
    content_hash: str | None = None


@dataclass
class Answer:
    """What a viewer at a position is told: its leaf, the node serving it, what is queued."""

    leaf: int
    light_key: str
    served: Served | None
    pending: list[int] = field(default_factory=list)
    #: Its JSON once encoded (farm/answers.py): a hot leaf's and a pending leaf's answers are
    #: given again and again, encoded once.
    body: bytes | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class StoredMap:
    """A node's maps for one light key, as the map tree knows them."""

    content_hash: str | None
    updated: float


class MapTree:
    """Index of a store's maps plus the heat table and the render queue of the farm.

    store : an open Store, read once here; afterwards the farm's writer owns it
    heat_capacity : heat table size; default 1/5 of the leaf count (the paper's choice), at most
        ``max_heat_capacity``
    """

    def __init__(self, store: Store, heat_capacity: int | None = None,
                 max_heat_capacity: int = 65536, clock=time.monotonic,
                 max_queued_per_client: int = MAX_QUEUED_PER_CLIENT):
        self.tree = store.tree
        self.clock = clock
        self._lock = threading.Lock()
        meta = store.meta
        #: light keys name placements (maps with GI bases): an intensity change keeps the key
        self.keys_by_placement: bool = store.keys_by_placement
        self.light_key: str = meta.get("light_key") or store.put_light_state({})
        self.split_tolerance: float | None = meta.get("split_tolerance")
        #: objects that are not scene (the bounds box): workers hide them (RenderTask.excluded)
        self.excluded: tuple = tuple(meta.get("excluded_objects") or ())
        leaves = 8 ** self.tree.depth
        cap = leaves // 5 if heat_capacity is None else heat_capacity
        self.heat_table = HeatTable(min(cap, max_heat_capacity))
        self.queue = TaskQueue(clock=clock, max_per_client=max_queued_per_client)
        self._maps: dict[int, dict[str, StoredMap]] = {}
        self._centres: dict[int, tuple] = {}
        self._skipped: dict[int, str] = {}
        self._failures: collections.Counter = collections.Counter()  # (key, light) -> attempts
        self.heat: collections.Counter = collections.Counter()  # leaf -> visits
        self._subtree_heat: collections.Counter = collections.Counter()  # node -> leaf visits
        self._recent_at = np.full(RECENT_POSITIONS, -np.inf)
        self._recent_pos = np.zeros((RECENT_POSITIONS, 3))
        self._recent_next = 0
        self._visits: collections.deque = collections.deque()  # hot-leaf hits, folded later
        #: (key, light) of queued nodes, for the store (take_queued_marks); appends are atomic
        self._queued_marks: collections.deque = collections.deque(maxlen=100000)
        self._heat_dirty: set[int] = set()
        self._refresh: list[int] = []  # nodes to re-render for the current light key, best first
        self._refresh_for: str | None = None
        self.counters = collections.Counter()
        #: Bumped (under the lock) by every change of what a root path serves or queues: maps,
        #: skips, failures, light states. A pending leaf's answer is kept while it stands.
        self._served_changes = 0
        self._pending_answers: dict[tuple[int, str], tuple[int, float, Answer]] = {}
        self._load(store)

    # -- loading ---------------------------------------------------------------------------

    def _load(self, store: Store) -> None:
        """Read nodes, baked maps, failures and light states from the store (at start)."""
        self.light_states = {k: store.light_state(k) for (k,) in
                             store.db.execute("SELECT light_key FROM light_states")}
        self.lights: dict = self.light_states[self.light_key]
        for node in store.nodes():
            self._centres[node.key] = node.centre
            if node.skip:
                self._skipped[node.key] = node.skip
            if node.heat:
                self._add_heat(node.key, node.heat)
        rows = store.db.execute(
            "SELECT key, light_key, updated, content_hash FROM maps WHERE status = ?", (BAKED,))
        for key, light, updated, content_hash in rows:
            self._maps.setdefault(key, {})[light] = StoredMap(content_hash, updated)
        for key, light, attempts, _ in store.failures():
            self._failures[(key, light)] = attempts

    def _add_heat(self, leaf: int, visits: int) -> None:
        self.heat[leaf] += visits
        for k in oct.path_keys(leaf):
            self._subtree_heat[k] += visits

    # -- reading (callers need no lock: single dict reads) ----------------------------------

    def centre(self, key: int) -> tuple:
        c = self._centres.get(key)
        return c if c is not None else tuple(self.tree.node_centre(key))

    def has_maps(self, key: int, light: str) -> bool:
        return light in self._maps.get(key, ())

    def latest_light(self, key: int) -> str | None:
        """Light key of the newest maps of a node, whatever the light key (for stale serving)."""
        maps = self._maps.get(key)  # replaced whole on change: safe to iterate
        return max(maps, key=lambda k: maps[k].updated) if maps else None

    def content_hash(self, key: int, light: str) -> str | None:
        mv = self._maps.get(key, {}).get(light)
        return mv.content_hash if mv is not None else None

    def blocked(self, key: int, light: str) -> bool:
        return self._failures.get((key, light), 0) >= BLOCK_AFTER_FAILURES

    def blocklist(self) -> list[tuple[int, str, int]]:
        """Blocklisted (key, light key, failed attempts)."""
        with self._lock:
            return sorted((k, lk, n) for (k, lk), n in self._failures.items()
                          if n >= BLOCK_AFTER_FAILURES)

    def discard_maps(self, key: int, light: str) -> None:
        """(key, light)'s maps turned out damaged (the writer discarded them): nothing serves
        them any more, the failure counts, and the next visit queues a render."""
        with self._lock:
            self._drop_map(key, light)
            self._failures[(key, light)] += 1
        self.heat_table.drop(key)

    def _drop_map(self, key: int, light: str) -> None:
        """Forget that (key, light) has maps (under the lock; the dict is replaced, never
        changed in place: lock-free readers may hold it)."""
        self._served_changes += 1
        rest = {lk: v for lk, v in self._maps.get(key, {}).items() if lk != light}
        if rest:
            self._maps[key] = rest
        else:
            self._maps.pop(key, None)

    def clear_failures(self, key: int | None = None) -> list[tuple[int, str]]:
        """Forget the failures counted for every node (or for node ``key``, every light key):
        a blocklisted node is rendered again when asked for. Returns the (key, light key)
        pairs cleared (the writer clears them in the store: Farm.clear_failures)."""
        with self._lock:
            pairs = sorted(i for i in self._failures if key is None or i[0] == key)
            for ident in pairs:
                del self._failures[ident]
            self._served_changes += 1
        return pairs

    def subtree_heat(self, key: int) -> int:
        """Visits of the leaves below (or at) a node: O(1), kept up to date per visit."""
        return self._subtree_heat.get(key, 0)

    def light_state(self, light: str) -> dict:
        return self.light_states[light]

    # -- what the writer stored ------------------------------------------------------------

    def record_result(self, result: rt.RenderResult, content_hash: str | None = None) -> None:
        """The writer stored ``result`` (BAKED and CARRIED_OVER with the maps' ``content_hash``)."""
        key, light = result.key, result.light_key
        with self._lock:
            self._served_changes += 1
            if result.centre is not None and result.outcome != rt.FAILED:
                self._centres[key] = tuple(result.centre)
            if result.outcome in (rt.BAKED, rt.CARRIED_OVER):
                self._maps[key] = {**self._maps.get(key, {}),
                                   light: StoredMap(content_hash, time.time())}
                self._failures.pop((key, light), None)
            elif result.outcome == rt.SKIPPED_INVALID:
                self._skipped[key] = "invalid"
            elif result.outcome == rt.NOT_NEEDED:
                self._skipped[key] = "not-needed"
            elif result.outcome == rt.FAILED:
                self._failures[(key, light)] += 1
        if result.outcome == rt.FAILED:
            return
        if self.heat_table.peek(key, light) is not None and self.has_maps(key, light):
            # A hot leaf's newer maps (a preview's final ones): it stays hot, with the new URL.
            answer = Answer(key, light, self._served(key, light, True))
            self.heat_table.offer(key, self.heat[key], light, answer)
        else:
            self.heat_table.drop(key)

    # -- the request flow ------------------------------------------------------------------

    def locate(self, position, light: str | None = None, client: str | None = None) -> Answer:
        """Answer a viewer at ``position`` (Blender world space, (3,) finite) for ``light``;
        ``client`` (its address) is who the tasks it queues count against (TaskQueue)."""
        light = light or self.light_key
        if light not in self.light_states:
            raise UnknownLight(f"no light state with key {light}")
        p = np.asarray(position, dtype=np.float64).reshape(3)
        leaf = self.tree.locate_point_key(p)
        if leaf == 0:
            raise ValueError("position is outside the scene bounds")
        hot = self.heat_table.peek(leaf, light)
        now = self.clock()
        if hot is not None:  # the common case: no lock, the visit is folded in later
            self._visits.append((now, p, leaf))
            return hot
        # A leaf whose render is pending: the same answer while nothing it depends on changed,
        # its tasks are still queued or running, and for PENDING_ANSWER_SECONDS (then the path
        # is served again, and the tasks' priorities follow the heat its visits added).
        known = self._pending_answers.get((leaf, light))
        if known is not None and known[0] == self._served_changes and now < known[1] \
                and all((k, light) in self.queue for k in known[2].pending):
            self._visits.append((now, p, leaf))
            self.heat_table.miss()
            return known[2]
        with self._lock:
            self._visit(now, p, leaf, 1)
            self.counters["locates"] += 1
            served, wanted = self._serve_path(oct.path_keys(leaf), light)
            tasks = [self._task(k, light, p, leaf, previous=prev, client=client)
                     for k, prev in wanted]
            heat = self.heat[leaf]
            changes = self._served_changes
        self.heat_table.miss()  # outside the map tree's lock: the heat table has its own
        tasks = self._queue([t for t in tasks if t is not None])  # the queue has its own too
        answer = Answer(leaf, light, served, [t.key for t in tasks])
        if served is not None and served.key == leaf and served.fresh:
            self.heat_table.offer(leaf, heat, light, Answer(leaf, light, served))
        elif tasks:
            if len(self._pending_answers) >= MAX_PENDING_ANSWERS:
                self._pending_answers.clear()  # the lot: they are remade on the next visits
            self._pending_answers[(leaf, light)] = (changes, now + PENDING_ANSWER_SECONDS,
                                                    answer)
        return answer

    def _queue(self, tasks) -> list[Task]:
        """Queue ``tasks`` (outside the map tree's lock) and note the ones the queue did not
        hold yet for the store (take_queued_marks): a merge into a known task marks nothing.
        Returns the tasks in the queue now, less those refused (their client asked for its
        share of the queue already)."""
        queued = []
        for task in tasks:
            known = self.queue.put(task)
            if known is task:
                self._queued_marks.append((task.key, task.light_key))
            if known is not None:
                queued.append(task)
        return queued

    def _serve_path(self, path: list[int], light: str):
        """What serves the cell at the end of a root path, and what to render for it (under
        the lock): (Served or None, [(key, previous light key or None)]).

        The deepest node with maps for ``light``; a deeper one with older maps is served stale
        and re-rendered; the next node below what is served is rendered (even while a stale one
        is: a light change never holds back a new place). A skipped-not-needed
        node's parent serves its whole subtree: the path ends there."""
        cut = next((i for i, k in enumerate(path) if self._skipped.get(k) == "not-needed"), None)
        path = path[:cut]
        fresh = next((k for k in reversed(path) if self.has_maps(k, light)), None)
        stale = next((k for k in reversed(path) if self._maps.get(k)), None)
        wanted = []
        if stale is not None and (fresh is None or oct.key_level(stale) > oct.key_level(fresh)):
            served = self._served(stale, self.latest_light(stale), False)
            wanted.append((stale, self.latest_light(stale)))
        elif fresh is not None:
            served = self._served(fresh, light, True)
        else:
            served = None
        start = oct.key_level(served.key) + 1 if served else 0
        below = next((k for k in path[start:] if k not in self._skipped), None)
        if below is not None:  # a new place: asked for even while a stale one re-renders
            wanted.append((below, None))
        return served, wanted

    def around(self, position, light: str | None = None, level: int | None = None,
               client: str | None = None):
        """The camera's answer (:meth:`locate`, one visit) and the nodes serving the cells
        around it (addon/core/neighbourhood.py: level ``level``, by default the level of the
        node serving the camera, and its coarser rings): (Answer, level, {cell key: Served or
        None}). Missing nodes below the cells are queued by their subtree's heat, then by
        nearness to the camera; a neighbour is never counted as a visit."""
        answer = self.locate(position, light, client)
        light = answer.light_key
        if level is None:
            level = answer.served.level if answer.served else 0
        level = max(0, min(int(level), self.tree.depth))
        p = np.asarray(position, dtype=np.float64).reshape(3)
        rings = neighbourhood.around(self.tree, p, level)
        cells, wanted = {}, {}
        with self._lock:
            for keys in rings:
                for cell in keys.tolist():
                    cells[cell], more = self._serve_path(oct.path_keys(cell), light)
                    wanted.update(more)  # cells share ancestors: each node once
            tasks = [self._task(k, light, p, None, previous=prev, client=client)
                     for k, prev in wanted.items()]
            self.counters["around"] += 1
        self._queue([t for t in tasks if t is not None])
        return answer, level, cells

    def _visit(self, now: float, p, leaf: int, visits: int) -> None:
        """Count visits of a leaf from position ``p`` (under the lock)."""
        i = self._recent_next
        self._recent_at[i], self._recent_pos[i] = now, p
        self._recent_next = (i + 1) % RECENT_POSITIONS
        self._add_heat(leaf, visits)
        self._heat_dirty.add(leaf)

    def fold_visits(self) -> int:
        """Fold the hot-leaf hits seen since the last call into heat counts and the heat
        table; returns how many (the farm calls it a few times a second)."""
        batch = []
        while self._visits:
            batch.append(self._visits.popleft())
        if not batch:
            return 0
        per_leaf = collections.Counter(leaf for _, _, leaf in batch)
        with self._lock:
            for now, p, leaf in batch[-RECENT_POSITIONS:]:
                self._visit(now, p, leaf, 0)
            for leaf, n in per_leaf.items():
                self._add_heat(leaf, n)
            self.counters["locates"] += len(batch)
        for leaf, n in per_leaf.items():  # outside the lock: the heat table has its own
            self.heat_table.bump(leaf, n)
        return len(batch)

    def _served(self, key: int, light: str, fresh: bool) -> Served:
        return Served(key, oct.key_level(key), self.centre(key), light, fresh,
                      self.content_hash(key, light))

    def priority(self, key: int, position, leaf: int | None, stale: bool = False) -> float:
        """Hotter leaves and nodes nearer the requesting camera first; coarse levels first.
        A neighbour (``leaf`` None: a node around the camera, not its own) weighs the visits
        below it, and comes after the camera's own nodes of the same heat and distance; a
        re-render of older maps (``stale``) comes after a new place (STALE_PRIORITY)."""
        diag = self.tree.node_diagonal(key) or 1.0
        dist = float(np.linalg.norm(np.asarray(self.centre(key)) - position)) / diag
        heat = self.heat[leaf] if leaf is not None else self.subtree_heat(key)
        own = (1.0 if leaf is not None else NEIGHBOUR_PRIORITY) * \
            (STALE_PRIORITY if stale else 1.0)
        return own * (1.0 + math.log1p(heat)) / (1.0 + dist) + (oct.MAX_LEVEL
                                                               - oct.key_level(key)) * 1e-3

    def _task(self, key: int, light: str, position, leaf: int | None,
              previous: str | None = None, client: str | None = None) -> Task | None:
        """The task for a node a visitor needs, or None when it must not be queued."""
        if key in self._skipped or self.blocked(key, light) or len(self.queue) >= MAX_QUEUED:
            return None
        split = self.split_tolerance
        if split is not None and (previous is not None or self.subtree_heat(key) >= HOT_SPLIT_HEAT):
            split = None  # it had maps (it was needed), or visitors call for it
        return Task(key, light, self.priority(key, position, leaf, previous is not None),
                    self.centre(key),
                    previous_light=previous, split_tolerance=split, asked_by=client,
                    preview=previous is None and not self._maps.get(key))

    def wanted(self, task: Task) -> bool:
        """Whether a queued task is still worth rendering: its light key is current, it is not
        blocklisted and, for work asked for by a position, someone stood near it recently."""
        if task.light_key != self.light_key or self.blocked(task.key, task.light_key):
            return False
        if task.refresh:
            return True
        diag = self.tree.node_diagonal(task.key) or 1.0
        with self._lock:
            recent = self.clock() - self._recent_at <= NEAR_SECONDS
            near = np.linalg.norm(self._recent_pos - np.asarray(task.centre), axis=1) \
                <= NEAR_NODE_SIZES * diag
            return bool(np.any(recent & near))

    # -- lights ----------------------------------------------------------------------------

    def changed_lights(self, name: str, changes: dict) -> tuple[str, dict]:
        """The light state (its key, its lights) that changing the dynamic light ``name`` by
        ``changes`` would make; nothing switches (Farm.change_light records it first).
        KeyError when there is no such light."""
        with self._lock:
            if name not in self.lights:
                raise KeyError(name)
            lights = {k: dict(v) for k, v in self.lights.items()}
        lights[name].update(changes)
        return self.key_of(lights), lights

    def key_of(self, lights: dict) -> str:
        """The light key of a light state here (of its placement where maps have bases)."""
        return light_key(lights, intensity=not self.keys_by_placement)

    def set_lights(self, lights: dict) -> str:
        """Switch to a new dynamic light state; returns its light key."""
        with self._lock:
            changed = self._switch(lights)
        if changed:
            self._after_switch()
        return self.key_of(lights)

    def forget_light(self, light: str) -> None:
        """Drop a light state and everything known of its maps (the writer deletes them)."""
        with self._lock:
            if light == self.light_key:
                raise ValueError("the current light state cannot be forgotten")
            self.light_states.pop(light, None)
            for key in [k for k, m in self._maps.items() if light in m]:
                self._drop_map(key, light)
            for ident in [i for i in self._failures if i[1] == light]:
                del self._failures[ident]
            self._served_changes += 1

    def _switch(self, lights: dict) -> bool:
        """Make ``lights`` current; whether its key (its maps) changed. With GI bases a change
        of intensities alone keeps the key: the viewers scale the same maps."""
        key = self.key_of(lights)
        if self.keys_by_placement:
            self.light_states[key] = lights  # a key's state: its latest intensities
        if key == self.light_key:
            self.lights = lights
            return False
        self.light_states.setdefault(key, lights)
        self.light_key, self.lights = key, lights
        self._served_changes += 1
        self.counters["light_changes"] += 1
        return True

    def _after_switch(self) -> None:
        """Drop what belongs to older light keys and start re-rendering (outside the lock)."""
        light = self.light_key
        self.heat_table.invalidate(light)
        self.queue.drop_where(lambda t: t.light_key != light)
        self.refill()

    def refill(self) -> int:
        """Top up the re-renders a light change calls for; returns how many were queued.

        Every node that has maps for some earlier light key and none for the current one is
        re-rendered, hottest and nearest the latest camera first, whatever sequence of light
        changes led here. The ranking is computed once per light key, outside the lock; the
        queue gets REFILL_HIGH of them at a time.
        """
        if self.queue.refreshes >= REFILL_LOW:
            return 0
        light = self.light_key
        if self._refresh_for != light:
            with self._lock:
                maps = list(self._maps.items())
                last = self._recent_pos[self._recent_next - 1].copy() \
                    if np.isfinite(self._recent_at[self._recent_next - 1]) else None
            order = self._rank_refresh(maps, light, last)
            with self._lock:
                if self.light_key != light:
                    return 0  # changed again meanwhile: the next refill ranks for that one
                self._refresh, self._refresh_for = order, light
        tasks = []
        with self._lock:
            while self._refresh and len(tasks) < REFILL_HIGH - self.queue.refreshes:
                key = self._refresh.pop()
                if self.has_maps(key, light) or self.blocked(key, light) \
                        or (key, light) in self.queue:
                    continue
                tasks.append(Task(key, light, self._refresh_priority(key), self.centre(key),
                                  refresh=True, previous_light=self.latest_light(key)))
        self._queue(tasks)
        return len(tasks)

    def _rank_refresh(self, maps, light: str, last_seen) -> list[int]:
        """Keys with maps but none for ``light``, worst first (refill pops from the end).

        Vectorised: a light change over a fully baked depth-6 tree (300k nodes) ranks in a
        fraction of a second (tests/bench/bench_lookup.py measures it)."""
        keys = [k for k, m in maps if light not in m and k not in self._skipped]
        if not keys:
            return []
        heat = np.fromiter((self._subtree_heat.get(k, 0) for k in keys), np.float64, len(keys))
        levels = (np.fromiter((k.bit_length() for k in keys), np.int64, len(keys)) - 1) // 3
        score = 1.0 + np.log1p(heat) + (oct.MAX_LEVEL - levels) * 1e-3
        if last_seen is not None:
            centres = np.array([self.centre(k) for k in keys], dtype=np.float64)
            # Cells of one level are the root box halved per level: one diagonal per level.
            diag = (float(np.linalg.norm(self.tree.size)) or 1.0) / np.exp2(levels)
            score += 0.5 / (1.0 + np.linalg.norm(centres - last_seen, axis=1) / diag)
        return [keys[i] for i in np.argsort(score, kind="stable")]

    def _refresh_priority(self, key: int) -> float:
        return (1.0 + math.log1p(self.subtree_heat(key))
                + (oct.MAX_LEVEL - oct.key_level(key)) * 1e-3)

    # -- heat persistence ------------------------------------------------------------------

    def take_queued_marks(self) -> list[tuple[int, str]]:
        """(key, light) of the nodes queued since the last call, for the writer to mark queued
        in the store (the add-on's overlay shows them yellow)."""
        marks = []
        while self._queued_marks:
            marks.append(self._queued_marks.popleft())
        return marks

    def take_heat_updates(self) -> dict[int, int]:
        """Heat of the leaves visited since the last call, for the writer to persist."""
        self.fold_visits()
        with self._lock:
            dirty, self._heat_dirty = self._heat_dirty, set()
            return {k: self.heat[k] for k in dirty}
