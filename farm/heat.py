"""The heat table: a bounded map of the hottest leaves to their ready payloads (paper, 2.3).

Heat is a leaf's visit count. A lookup that hits bumps the leaf's heat and answers at once; a leaf
with a ready payload enters only when the table has room or it is hotter than the coldest entry,
which it then replaces (Algorithm 1, lines 15-17). Keys are node keys (locational codes), which
are collision-free, unlike the paper's equation 1.
"""

from __future__ import annotations

import heapq
import threading
from dataclasses import dataclass
from typing import Any


@dataclass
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
        self._entries: dict[int, Entry] = {}
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, key: int) -> bool:
        return key in self._entries

    def lookup(self, key: int, light_key: str):
        """The payload of ``key`` for ``light_key`` (bumping its heat), or None (a miss)."""
        with self._lock:
            entry = self._entries.get(key)
            if entry is None or entry.light_key != light_key:
                self.misses += 1
                return None
            entry.heat += 1
            self.hits += 1
            return entry.payload

    def offer(self, key: int, heat: int, light_key: str, payload) -> bool:
        """Put a ready leaf in if there is room or it is hotter than the coldest; True if in."""
        with self._lock:
            if key in self._entries:
                self._entries[key] = Entry(max(heat, self._entries[key].heat), light_key, payload)
                return True
            if self.capacity == 0:
                return False
            if len(self._entries) >= self.capacity:
                coldest = min(self._entries, key=lambda k: (self._entries[k].heat, k))
                if self._entries[coldest].heat >= heat:
                    return False
                del self._entries[coldest]
            self._entries[key] = Entry(heat, light_key, payload)
            return True

    def peek(self, key: int, light_key: str):
        """The payload of ``key`` for ``light_key`` without counting a visit, or None."""
        with self._lock:
            entry = self._entries.get(key)
            return entry.payload if entry is not None and entry.light_key == light_key else None

    def drop(self, key: int) -> None:
        with self._lock:
            self._entries.pop(key, None)

    def invalidate(self, light_key: str) -> None:
        """Drop payloads that belong to another light key (after a light change)."""
        with self._lock:
            for k in [k for k, e in self._entries.items() if e.light_key != light_key]:
                del self._entries[k]

    def heats(self) -> dict[int, int]:
        with self._lock:
            return {k: e.heat for k, e in self._entries.items()}

    def hottest(self, n: int) -> list[int]:
        with self._lock:
            return [k for k, _ in heapq.nlargest(n, self._entries.items(),
                                                 key=lambda kv: kv[1].heat)]

    @property
    def hit_rate(self) -> float:
        total = self.hits + self.misses
        return self.hits / total if total else 0.0
