"""The store: an SQLite index and the node maps in a folder, shared by the add-on and the farm.

Layout (DESIGN.md, "Store")::

    store.sqlite                              index: scene, tree, settings, light states, nodes
    maps/<light key>/<level>/<node key>.exr   one multi-part EXR per (node, light key)
    scene.glb                                 the scene for the viewer
    world.exr                                 the sky, for a world that emits
    view.png                                  the view transform, a table of display colours

A node's status for a light key is derived, never stored twice: ``skipped-invalid`` or
``skipped-not-needed`` when the node is skipped (a property of the geometry, whatever the light),
else the status of its map row (``queued``, ``baked``, ``failed``), else ``missing``.
A map row says ``baked`` only after its file has been renamed into place, so every ``baked`` row
has a complete file. Failed renders go to their own table (``failures``: attempts, the last
error, when): a failure never touches a map row, so a node's good maps stay served whatever
later renders of it do. :meth:`Store.apply_result` is the one writer of render results (the
CLI's bake and the farm's writer thread both call it).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import re
import shutil
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import octree as oct
from .atomic import atomic_path
from .exr import CubeMaps, Sanitised, read_cube_exr, write_cube_exr
from .lightkey import canonical_light_state, is_light_key, light_key
from . import render_task as rt
from .settings import BakeSettings

SCHEMA_VERSION = 1
INDEX_NAME = "store.sqlite"
GLTF_NAME = "scene.glb"
#: The world (sky) as seen from the scene, a cube in the maps' face order (GI channels hold its
#: radiance, depth +inf): the viewer's background. Only for scenes whose world emits.
WORLD_NAME = "world.exr"
#: The scene's view transform as a table of display colours (addon/core/view_lut.py).
VIEW_NAME = "view.png"
#: The farm's published encodings of the maps (farm/published.py writes them).
PUBLISHED_NAME = "published"

MISSING, QUEUED, BAKED, FAILED = "missing", "queued", "baked", "failed"
SKIPPED_INVALID, SKIPPED_NOT_NEEDED = "skipped-invalid", "skipped-not-needed"
SKIP_KINDS = {"invalid": SKIPPED_INVALID, "not-needed": SKIPPED_NOT_NEEDED}

#: (x, y, z)_three = (x, z, -y)_blender, as a row-major 4 x 4 matrix from Blender to three.js.
BLENDER_TO_THREE = ((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0),
                    (0.0, -1.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (name TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS settings (hash TEXT PRIMARY KEY, json TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS light_states (
    light_key TEXT PRIMARY KEY, state TEXT NOT NULL, created REAL NOT NULL);
CREATE TABLE IF NOT EXISTS nodes (
    key INTEGER PRIMARY KEY,
    level INTEGER NOT NULL,
    cx REAL NOT NULL, cy REAL NOT NULL, cz REAL NOT NULL,
    skip TEXT CHECK (skip IN ('invalid', 'not-needed')),
    skip_reason TEXT,
    heat INTEGER NOT NULL DEFAULT 0);
CREATE TABLE IF NOT EXISTS maps (
    key INTEGER NOT NULL REFERENCES nodes(key),
    light_key TEXT NOT NULL REFERENCES light_states(light_key),
    status TEXT NOT NULL CHECK (status IN ('queued', 'baked', 'failed')),
    settings_hash TEXT REFERENCES settings(hash),
    bake_seconds REAL,
    error_estimate REAL,
    error TEXT,
    updated REAL NOT NULL,
    content_hash TEXT,
    PRIMARY KEY (key, light_key));
CREATE INDEX IF NOT EXISTS maps_by_light ON maps (light_key, status);
CREATE TABLE IF NOT EXISTS failures (
    key INTEGER NOT NULL,
    light_key TEXT NOT NULL,
    attempts INTEGER NOT NULL,
    error TEXT NOT NULL,
    updated REAL NOT NULL,
    PRIMARY KEY (key, light_key));
"""


#: What a store's light keys name (meta "light_keys"): a light state, or a placement (GI bases).
STATE_KEYS, PLACEMENT_KEYS = "state", "placement"


class StoreError(RuntimeError):
    """The store cannot be used as asked; the message says why and what to do."""


def published_relpath(light: str, key: int, content_hash: str, ext: str) -> str:
    """Path of a node's published encoding (``ext``: png, exr) inside ``published/``, and of a
    published folder's ``maps/`` (docs/publish.md): named by the content hash of its maps."""
    if not is_light_key(light):
        raise ValueError(f"malformed light key {light!r}")
    if not re.fullmatch(r"[0-9a-f]{1,32}", content_hash or ""):
        raise ValueError(f"malformed content hash {content_hash!r}")
    return f"{light}/{oct.key_level(key)}/{int(key)}-{content_hash}.{ext}"


def map_relpath(light: str, key: int) -> Path:
    """Path of a node's map inside the store. Only validated keys reach the file system."""
    if not is_light_key(light):
        raise ValueError(f"malformed light key {light!r}")
    level = oct.key_level(key)
    return Path("maps") / light / str(level) / f"{int(key)}.exr"


@dataclass(frozen=True)
class NodeRecord:
    key: int
    level: int
    centre: tuple[float, float, float]
    skip: str | None
    skip_reason: str | None
    heat: int


def clear_store(root) -> None:
    """Delete what a bake and a farm wrote into a store folder (the index, the maps, their
    published encodings, the scene and the world and view tables), nothing else in it.
    StoreError when the folder holds no store index (never delete a folder that is not a
    store)."""
    root = Path(root)
    if not (root / INDEX_NAME).is_file():
        raise StoreError(f"{root} is not a GI Tree store (no {INDEX_NAME})")
    for folder in ("maps", PUBLISHED_NAME):
        shutil.rmtree(root / folder, ignore_errors=True)
    for name in (INDEX_NAME, INDEX_NAME + "-wal", INDEX_NAME + "-shm", GLTF_NAME, WORLD_NAME,
                 VIEW_NAME):
        (root / name).unlink(missing_ok=True)


def content_hash(data: bytes) -> str:
    """A map's version: a hash of its EXR's bytes. Published files are named by it, so a name
    never stands for other bytes (a re-bake with equal settings, a preview and its final maps,
    a retried render: each new content is a new name a CDN may cache for ever)."""
    return hashlib.sha256(data).hexdigest()[:16]


def _check_index(index: Path) -> None:
    """Refuse, without writing to it, an index that is not a store's: an empty file, another
    kind of file, a SQLite database without the store's tables."""
    if index.stat().st_size == 0:
        raise StoreError(f"{index} is empty: not a store index (restore it or bake again)")
    try:
        with contextlib.closing(sqlite3.connect(f"{index.resolve().as_uri()}?mode=ro",
                                                uri=True)) as db:
            tables = {row[0] for row in db.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table'")}
    except sqlite3.Error as err:
        raise StoreError(f"{index} is not a store index: {err}") from None
    if not {"meta", "nodes", "maps"} <= tables:
        raise StoreError(f"{index} is not a store index (it has no store tables)")


class Store:
    """An open store folder. Cheap to open; one SQLite connection per Store, which may move
    between threads but must be used by one thread at a time (the farm holds a lock)."""

    def __init__(self, root, _create: bool = False):
        self.root = Path(root)
        index = self.root / INDEX_NAME
        if not _create and not index.is_file():
            raise StoreError(f"no store at {self.root} (missing {INDEX_NAME}); bake one first")
        if not _create:
            _check_index(index)  # before anything is written into it
        try:
            self.db = sqlite3.connect(index, timeout=30.0, isolation_level=None,
                                      check_same_thread=False)
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA foreign_keys=ON")
            self.db.executescript(_SCHEMA)
        except sqlite3.Error as err:
            raise StoreError(f"cannot open the store index {index}: {err}") from None
        if not _create:
            self._check_version()
        self._migrate()

    def _migrate(self) -> None:
        """Additive changes within schema version 1 (older stores gain them on open)."""
        columns = {row[1] for row in self.db.execute("PRAGMA table_info(light_states)")}
        if "used" not in columns:  # when a light state was last made current
            self.db.execute("ALTER TABLE light_states ADD COLUMN used REAL")
        columns = {row[1] for row in self.db.execute("PRAGMA table_info(maps)")}
        if "content_hash" not in columns:  # what a map's published names are made from
            # Once, for a store made before it, from its map files: with the column, in one
            # transaction (every map written since records its own hash).
            with self.transaction():
                self.db.execute("ALTER TABLE maps ADD COLUMN content_hash TEXT")
                rows = self.db.execute("SELECT key, light_key FROM maps WHERE status = "
                                       "'baked'").fetchall()
                for key, light in rows:
                    path = self.root / map_relpath(light, key)
                    if path.is_file():
                        self.db.execute("UPDATE maps SET content_hash = ? WHERE key = ? AND "
                                        "light_key = ?",
                                        (content_hash(path.read_bytes()), key, light))

    # -- creation and metadata -------------------------------------------------------------

    @classmethod
    def create(cls, root, scene: str, tree: oct.Octree, resolution: int,
               light_keys: str = STATE_KEYS) -> "Store":
        """Open ``root`` as the store of this tree, creating it if needed.

        An existing store made for other bounds, depth, face resolution or light keys is
        refused: its maps would not fit the new tree. ``light_keys``: STATE_KEYS (a key per
        light state) or PLACEMENT_KEYS (a key per placement: maps baked with GI bases).
        """
        root = Path(root)
        try:
            root.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise StoreError(f"cannot create the output folder {root}: {err.strerror}") from None
        store = cls(root, _create=True)
        wanted = {"schema_version": SCHEMA_VERSION, "bounds_min": list(tree.bounds_min),
                  "bounds_max": list(tree.bounds_max), "depth": tree.depth,
                  "resolution": int(resolution), "light_keys": light_keys}
        have = store._meta()
        if store.db.execute("SELECT 1 FROM maps LIMIT 1").fetchone():
            have.setdefault("light_keys", STATE_KEYS)  # maps from before light keys were named
        clash = [k for k, v in wanted.items() if k in have and have[k] != v]
        if clash:
            store.close()
            raise StoreError(
                f"the store at {root} was made for another tree or other light keys "
                f"({', '.join(clash)} differ): bake into a new --out folder or delete this one")
        with store.transaction():
            for k, v in {**wanted, "scene": scene, "three_matrix": BLENDER_TO_THREE}.items():
                store.db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (k, json.dumps(v)))
        return store

    def _meta(self) -> dict:
        meta = {}
        for name, value in self.db.execute("SELECT name, value FROM meta"):
            try:
                meta[name] = json.loads(value)
            except json.JSONDecodeError:
                raise StoreError(f"the store at {self.root} has damaged metadata: {name!r} "
                                 "is not JSON") from None
        return meta

    def _check_version(self) -> None:
        version = self._meta().get("schema_version")
        if version != SCHEMA_VERSION:
            raise StoreError(f"the store at {self.root} has schema version {version}; "
                             f"this version reads {SCHEMA_VERSION}")

    @property
    def meta(self) -> dict:
        return self._meta()

    @functools.cached_property
    def tree(self) -> oct.Octree:
        """The store's octree; fixed for the store's life (create refuses another), so read once."""
        m = self._meta()
        return oct.Octree(tuple(m["bounds_min"]), tuple(m["bounds_max"]), int(m["depth"]))

    @property
    def resolution(self) -> int:
        return int(self._meta()["resolution"])

    def set_meta(self, name: str, value) -> None:
        self.db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (name, json.dumps(value)))

    @contextlib.contextmanager
    def transaction(self):
        self.db.execute("BEGIN IMMEDIATE")
        try:
            yield self.db
        except BaseException:
            self.db.execute("ROLLBACK")
            raise
        self.db.execute("COMMIT")

    def close(self) -> None:
        self.db.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- light states and settings ---------------------------------------------------------

    @functools.cached_property
    def keys_by_placement(self) -> bool:
        """Whether a light key names a placement (maps with GI bases), not a light state; fixed
        for the store's life (create refuses another)."""
        return self.meta.get("light_keys", STATE_KEYS) == PLACEMENT_KEYS

    def light_key_of(self, state: dict) -> str:
        """The key of a light state in this store (lightkey.light_key)."""
        return light_key(state, intensity=not self.keys_by_placement)

    def put_light_state(self, state: dict) -> str:
        """Record a light state; returns its key (the same for equal states). Where keys name
        placements, the state recorded for a key is the latest put (its intensities)."""
        key = self.light_key_of(state)
        update = "UPDATE SET state = excluded.state" if self.keys_by_placement else "NOTHING"
        self.db.execute("INSERT INTO light_states (light_key, state, created) VALUES (?, ?, ?) "
                        f"ON CONFLICT (light_key) DO {update}",
                        (key, canonical_light_state(state), time.time()))
        return key

    def touch_light_state(self, key: str) -> None:
        """Note that a light state was made current (the light-state cap keeps recent ones)."""
        self.db.execute("UPDATE light_states SET used = ? WHERE light_key = ?",
                        (time.time(), key))

    def light_keys_by_use(self) -> list[str]:
        """Every light key, least recently made current first."""
        return [k for (k,) in self.db.execute(
            "SELECT light_key FROM light_states ORDER BY COALESCE(used, created), created")]

    def delete_light_state(self, key: str) -> None:
        """Delete a light state with its maps (rows and files) and failure records."""
        if not is_light_key(key):
            raise ValueError(f"malformed light key {key!r}")
        with self.transaction():
            self.db.execute("DELETE FROM maps WHERE light_key = ?", (key,))
            self.db.execute("DELETE FROM failures WHERE light_key = ?", (key,))
            self.db.execute("DELETE FROM light_states WHERE light_key = ?", (key,))
        for folder in ("maps", "published"):  # rows first: no row ever names a deleted file
            shutil.rmtree(self.root / folder / key, ignore_errors=True)

    def light_state(self, key: str) -> dict:
        row = self.db.execute("SELECT state FROM light_states WHERE light_key = ?", (key,)).fetchone()
        if row is None:
            raise KeyError(f"unknown light key {key!r}")
        return json.loads(row[0])

    def put_settings(self, settings: BakeSettings) -> str:
        self.db.execute("INSERT OR IGNORE INTO settings VALUES (?, ?)",
                        (settings.hash, settings.to_json()))
        return settings.hash

    # -- nodes -----------------------------------------------------------------------------

    def add_nodes(self, keys, centres=None) -> None:
        """Register nodes (idempotent). ``centres`` (n, 3) defaults to the box centres."""
        tree = self.tree
        keys = [int(k) for k in keys]
        if centres is None:
            centres = [tree.node_centre(k) for k in keys]
        rows = [(k, oct.key_level(k), *map(float, c)) for k, c in zip(keys, centres)]
        with self.transaction():
            self.db.executemany(
                "INSERT OR IGNORE INTO nodes (key, level, cx, cy, cz) VALUES (?, ?, ?, ?, ?)", rows)

    def mark_skipped(self, key: int, kind: str, reason: str) -> None:
        if kind not in SKIP_KINDS:
            raise ValueError(f"skip kind must be one of {sorted(SKIP_KINDS)}")
        self.db.execute("UPDATE nodes SET skip = ?, skip_reason = ? WHERE key = ?",
                        (kind, reason, int(key)))

    def set_centre(self, key: int, centre) -> None:
        """Record a moved capture point (the warp and the farm use the recorded centre)."""
        c = [float(v) for v in centre]
        if not all(np.isfinite(c)):
            raise ValueError(f"capture point {c} is not finite")
        self.db.execute("UPDATE nodes SET cx = ?, cy = ?, cz = ? WHERE key = ?", (*c, int(key)))

    def is_moved(self, node: NodeRecord) -> bool:
        """True when the node's capture point is not its box centre."""
        return bool(np.any(np.array(node.centre) != self.tree.node_centre(node.key)))

    def node(self, key: int) -> NodeRecord | None:
        row = self.db.execute("SELECT key, level, cx, cy, cz, skip, skip_reason, heat FROM nodes "
                              "WHERE key = ?", (int(key),)).fetchone()
        if row is None:
            return None
        return NodeRecord(row[0], row[1], (row[2], row[3], row[4]), row[5], row[6], row[7])

    def nodes(self) -> list[NodeRecord]:
        rows = self.db.execute("SELECT key, level, cx, cy, cz, skip, skip_reason, heat FROM nodes "
                               "ORDER BY level, key")
        return [NodeRecord(r[0], r[1], (r[2], r[3], r[4]), r[5], r[6], r[7]) for r in rows]

    def visited(self) -> dict[int, int]:
        """The heat (visit count) of every visited node."""
        return dict(self.db.execute("SELECT key, heat FROM nodes WHERE heat > 0").fetchall())

    def set_heat(self, heat: dict[int, int]) -> None:
        """Set the heat (visit counts) of nodes, adding the nodes not yet in the index."""
        if not heat:
            return
        self.add_nodes(sorted(heat))
        with self.transaction():
            self.db.executemany("UPDATE nodes SET heat = ? WHERE key = ?",
                                [(int(h), int(k)) for k, h in heat.items()])

    # -- maps ------------------------------------------------------------------------------

    def status(self, key: int, light: str) -> str:
        """Status of a node for a light key (see the module docstring)."""
        node = self.node(key)
        if node is None:
            return MISSING
        if node.skip:
            return SKIP_KINDS[node.skip]
        row = self.db.execute("SELECT status FROM maps WHERE key = ? AND light_key = ?",
                              (int(key), light)).fetchone()
        if row and not (row[0] == QUEUED and self.failure(key, light)):
            return row[0]
        return FAILED if self.failure(key, light) else MISSING

    def map_info(self, key: int, light: str) -> dict | None:
        cur = self.db.execute("SELECT status, settings_hash, bake_seconds, error_estimate, error, "
                              "updated, content_hash FROM maps WHERE key = ? AND light_key = ?",
                              (int(key), light))
        row = cur.fetchone()
        if row is None:
            return None
        return dict(zip(("status", "settings_hash", "bake_seconds", "error_estimate", "error",
                         "updated", "content_hash"), row))

    def is_baked(self, key: int, light: str, settings_hash: str | None = None) -> bool:
        """True when the node has a complete map for the light key (with these settings)."""
        info = self.map_info(key, light)
        if info is None or info["status"] != BAKED:
            return False
        if settings_hash is not None and info["settings_hash"] != settings_hash:
            return False
        return (self.root / map_relpath(light, key)).is_file()

    def mark_queued(self, marks) -> None:
        """Mark (key, light) pairs queued for rendering; nodes with maps keep their status."""
        known = set(self.light_keys_by_use())  # a light state deleted meanwhile: no mark
        marks = [(int(k), light) for k, light in marks if light in known]
        if not marks:
            return
        self.add_nodes(sorted({k for k, _ in marks}))
        now = time.time()
        with self.transaction():
            self.db.executemany(
                "INSERT INTO maps (key, light_key, status, updated) VALUES (?, ?, ?, ?) "
                "ON CONFLICT (key, light_key) DO NOTHING", [(k, lk, QUEUED, now) for k, lk in marks])

    def record_failure(self, key: int, light: str, error: str) -> int:
        """Count a failed render of (key, light); returns the attempts so far. Maps stay."""
        self.db.execute(
            "INSERT INTO failures VALUES (?, ?, 1, ?, ?) ON CONFLICT (key, light_key) DO UPDATE "
            "SET attempts = attempts + 1, error = excluded.error, updated = excluded.updated",
            (int(key), light, str(error)[-2000:], time.time()))
        return self.failure(key, light)["attempts"]

    def failure(self, key: int, light: str) -> dict | None:
        row = self.db.execute("SELECT attempts, error, updated FROM failures WHERE key = ? AND "
                              "light_key = ?", (int(key), light)).fetchone()
        return dict(zip(("attempts", "error", "updated"), row)) if row else None

    def failures(self) -> list[tuple[int, str, int, str]]:
        """Every recorded failure: (key, light key, attempts, last error)."""
        return [tuple(r) for r in self.db.execute(
            "SELECT key, light_key, attempts, error FROM failures ORDER BY key, light_key")]

    def clear_failure(self, key: int, light: str) -> None:
        self.db.execute("DELETE FROM failures WHERE key = ? AND light_key = ?", (int(key), light))

    def has_any_map(self, key: int) -> bool:
        """True when the node has baked maps for some light key."""
        return self.db.execute("SELECT 1 FROM maps WHERE key = ? AND status = 'baked' LIMIT 1",
                               (int(key),)).fetchone() is not None

    def map_bytes(self, key: int, light: str) -> bytes:
        """The stored EXR of (key, light) as bytes (a task's reference cube)."""
        if not self.is_baked(key, light):
            raise KeyError(f"node {key} has no baked map for light key {light}")
        return (self.root / map_relpath(light, key)).read_bytes()

    def apply_result(self, result: "rt.RenderResult", settings: BakeSettings | None = None):
        """Store one render result: the one writer of what renders produce.

        BAKED maps are checked (:func:`render_task.decode_maps`: six parts, the store's face
        size, finite values) before anything changes, then written atomically and recorded;
        a moved capture point is recorded; skips mark the node; CARRIED_OVER links the maps of
        ``previous_light``; FAILED counts a failure and leaves every map as it is.
        Returns the decoded CubeMaps for BAKED, else None; InvalidResult for bad maps.
        """
        key, light = int(result.key), result.light_key
        if not is_light_key(light):
            raise rt.InvalidResult(f"malformed light key {light!r}")
        if result.outcome == rt.FAILED:
            if self.node(key) is None:
                self.add_nodes([key])
            self.record_failure(key, light, result.reason or "render failed")
            return None
        maps = None
        if result.outcome == rt.BAKED:
            if result.maps is None or result.settings_json is None:
                raise rt.InvalidResult("a baked result carries no maps or no settings")
            maps = rt.decode_maps(result.maps, self.resolution)
            settings = BakeSettings.from_json(result.settings_json)
        if self.node(key) is None:
            self.add_nodes([key])
        if result.centre is not None and result.moved:
            self.set_centre(key, result.centre)
        if result.outcome == rt.SKIPPED_INVALID:
            self.mark_skipped(key, "invalid", result.reason or "no valid capture point")
        elif result.outcome == rt.NOT_NEEDED:
            self.mark_skipped(key, "not-needed", result.reason or "an ancestor predicts it")
        elif result.outcome == rt.CARRIED_OVER:
            self.adopt_map(key, result.previous_light, light, result.measured or 0.0)
            self.clear_failure(key, light)
        elif result.outcome == rt.BAKED:
            with atomic_path(self.root / map_relpath(light, key)) as tmp:
                tmp.write_bytes(result.maps)
            self._record_baked(key, light, settings, result.seconds, result.measured,
                               content_hash(result.maps))
            self.clear_failure(key, light)
        return maps

    def _record_baked(self, key: int, light: str, settings: BakeSettings, seconds: float,
                      error_estimate: float | None, content: str) -> None:
        """The map row of maps now under their final name (after the rename, never before);
        ``content``: their content_hash."""
        self.db.execute(
            "INSERT OR REPLACE INTO maps (key, light_key, status, settings_hash, bake_seconds, "
            "error_estimate, error, updated, content_hash) "
            "VALUES (?, ?, 'baked', ?, ?, ?, NULL, ?, ?)",
            (int(key), light, self.put_settings(settings), float(seconds), error_estimate,
             time.time(), content))

    def adopt_map(self, key: int, old_light: str, new_light: str, difference: float) -> None:
        """Carry a node's maps over to a new light key without a render (its GI did not change
        beyond the tolerance): the same file under the new key's name (a hard link where the
        file system has them, else a copy), recorded as baked with the measured difference as
        its error estimate."""
        info = self.map_info(key, old_light)
        if not self.is_baked(key, old_light):
            raise KeyError(f"node {key} has no baked map for light key {old_light}")
        src, dst = self.root / map_relpath(old_light, key), self.root / map_relpath(new_light, key)
        with atomic_path(dst) as tmp:
            try:
                os.link(src, tmp)
            except OSError:
                shutil.copyfile(src, tmp)
        self.db.execute(
            "INSERT OR REPLACE INTO maps (key, light_key, status, settings_hash, bake_seconds, "
            "error_estimate, error, updated, content_hash) "
            "VALUES (?, ?, 'baked', ?, 0.0, ?, NULL, ?, ?)",
            (int(key), new_light, info["settings_hash"], float(difference), time.time(),
             info["content_hash"] or content_hash(dst.read_bytes())))

    def discard_map(self, key: int, light: str, reason: str) -> None:
        """A map file that cannot be read (damaged, empty): its row and file go and the failure
        is recorded, so the node is rendered again (and blocklisted if it keeps failing)."""
        self.db.execute("DELETE FROM maps WHERE key = ? AND light_key = ?", (int(key), light))
        (self.root / map_relpath(light, key)).unlink(missing_ok=True)
        self.record_failure(key, light, reason)

    def read_map(self, key: int, light: str) -> CubeMaps:
        if not self.is_baked(key, light):
            raise KeyError(f"node {key} has no baked map for light key {light}")
        return read_cube_exr(self.root / map_relpath(light, key))

    #: A registered node's status for a light key in SQL, as status() gives it: skips first; a
    #: queued node with a recorded failure is failed.
    _STATUS_SQL = (
        "CASE WHEN n.skip = 'invalid' THEN ? WHEN n.skip = 'not-needed' THEN ? "
        "WHEN m.status IS NOT NULL AND NOT (m.status = ? AND f.key IS NOT NULL) "
        "THEN m.status WHEN f.key IS NOT NULL THEN ? ELSE ? END")
    _STATUS_FROM = ("FROM nodes n LEFT JOIN maps m ON m.key = n.key AND m.light_key = ? "
                    "LEFT JOIN failures f ON f.key = n.key AND f.light_key = ?")

    def counts(self, light: str) -> dict[str, int]:
        """Number of registered nodes per status for a light key."""
        rows = self.db.execute(
            f"SELECT {self._STATUS_SQL} AS s, COUNT(*) {self._STATUS_FROM} GROUP BY s",
            (SKIPPED_INVALID, SKIPPED_NOT_NEEDED, QUEUED, FAILED, MISSING, light, light))
        return dict(rows.fetchall())

    def statuses(self, light: str, max_level: int | None = None) -> dict[int, str]:
        """status() of every registered node of levels 0 .. ``max_level`` (all: None), in one
        query (the overlay draws them every few seconds)."""
        # Locational codes: the nodes of levels 0 .. L are the keys below 8^(L + 1).
        below = 1 << 3 * (self.tree.depth if max_level is None else int(max_level)) + 3
        rows = self.db.execute(
            f"SELECT n.key, {self._STATUS_SQL} {self._STATUS_FROM} WHERE n.key < ?",
            (SKIPPED_INVALID, SKIPPED_NOT_NEEDED, QUEUED, FAILED, MISSING, light, light, below))
        return dict(rows.fetchall())

    def node_centre(self, key: int) -> np.ndarray:
        """The recorded capture point of a node (its box centre unless it was moved)."""
        node = self.node(key)
        return np.array(node.centre) if node else self.tree.node_centre(key)
