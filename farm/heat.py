"""The heat table: a bounded map of the hottest leaves to their ready payloads (paper, 2.3).

Heat is a leaf's visit count. A hit (peek, then bump) raises the leaf's heat and answers at once; a leaf
with a ready payload enters only when the table has room or it is hotter than the coldest entry,
which it then replaces (Algorithm 1, lines 15-17). Keys are node keys (locational codes), which
are collision-free, unlike the paper's equation 1.

Cost: :meth:`HeatTable.peek` is one dict read and takes no lock (the request path's common case);
the writing operations take the table's own lock and are O(log n): the coldest entry is the top
of a min-heap of (heat, key) whose stale entries (a key's older heat, a removed key) are skipped
when they surface and swept out when they outnumber the live ones.
"""

from __future__ import annotations

import heapq
import threading
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Entry:
    heat: int
    light_key: str
    payload: Any


class HeatTable:
    """Thread-safe bounded table ``leaf key -> Entry`` keeping the hottest leaves.

    capacity : maximum number of leaves (the paper uses 1/5 of the leaf count)
    """

    def __init__(self, capacity: int):
        if capacity < 0:
            raise ValueError("capacity must be >= 0")
        self.capacity = int(capacity)
        # Entries are immutable and replaced whole, so a lock-free reader sees an old or a new
        # entry, never half of one (a dict read is atomic under the GIL).
        self._entries: dict[int, Entry] = {}
        self._heap: list[tuple[int, int]] = []
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, key: int) -> bool:
        return key in self._entries

    def peek(self, key: int, light_key: str):
        """The payload of ``key`` for ``light_key`` without counting a visit, or None. No lock."""
        entry = self._entries.get(key)
        return entry.payload if entry is not None and entry.light_key == light_key else None

    def miss(self) -> None:
        """Count a lookup that found nothing (the farm peeks, then counts)."""
        with self._lock:
            self.misses += 1

    def bump(self, key: int, visits: int = 1) -> None:
        """Count ``visits`` more hits of ``key`` (batched visits fold in here)."""
        with self._lock:
            entry = self._entries.get(key)
            if entry is None:
                return
            self.hits += visits
            self._set(key, Entry(entry.heat + visits, entry.light_key, entry.payload))

    def offer(self, key: int, heat: int, light_key: str, payload) -> bool:
        """Put a ready leaf in if there is room or it is hotter than the coldest; True if in."""
        with self._lock:
            known = self._entries.get(key)
            if known is not None:
                self._set(key, Entry(max(heat, known.heat), light_key, payload))
                return True
            if self.capacity == 0:
                return False
            if len(self._entries) >= self.capacity:
                coldest = self._coldest()
                if self._entries[coldest].heat >= heat:
                    return False
                del self._entries[coldest]
            self._set(key, Entry(heat, light_key, payload))
            return True

    def drop(self, key: int) -> None:
        with self._lock:
            self._entries.pop(key, None)

    def invalidate(self, light_key: str) -> None:
        """Drop payloads that belong to another light key (after a light change); O(n), once
        per light change, never on the request path."""
        with self._lock:
            self._entries = {k: e for k, e in self._entries.items() if e.light_key == light_key}
            self._sweep()

    @property
    def hit_rate(self) -> float:
        total = self.hits + self.misses
        return self.hits / total if total else 0.0

    # -- the heap (under the lock) -------------------------------------------------------------

    def _set(self, key: int, entry: Entry) -> None:
        self._entries[key] = entry
        heapq.heappush(self._heap, (entry.heat, key))
        if len(self._heap) > 2 * len(self._entries) + 64:
            self._sweep()

    def _coldest(self) -> int:
        """The coldest live key (ties: the smallest key); pops stale heap entries on the way."""
        while True:
            heat, key = self._heap[0]
            entry = self._entries.get(key)
            if entry is not None and entry.heat == heat:
                return key
            heapq.heappop(self._heap)

    def _sweep(self) -> None:
        self._heap = [(e.heat, k) for k, e in self._entries.items()]
        heapq.heapify(self._heap)
