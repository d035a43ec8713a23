"""Publish a store for the web: a folder any static host serves.

``python -m farm publish`` (farm/publish.py) and the panel's Publish for Web (addon/blender) both
call :func:`publish`; it needs numpy, the standard library and OpenEXR (exr.py) only, so it runs
in Blender's Python as well as in the farm's.

DESIGN.md ("The viewer as a library, and static publishing"); docs/publish.md specifies the
folder for anyone who reads it without the viewer::

    OUT/gimap.json                               the manifest (the one file a publish rewrites)
    OUT/index.html, OUT/assets/...               the viewer app (viewer/dist)
    OUT/scene-<hash>.glb                         the scene (the store's scene.glb)
    OUT/world-<hash>.png, OUT/view-<hash>.png    the sky cube (rgbe8) and the view transform
    OUT/nodes/<light key>-<hash>.json            per light state: the nodes that have maps
    OUT/maps/<light key>/<level>/<key>-<hash>.png  the maps, rgbe8 (docs/transport.md)

Every file but ``gimap.json`` and the app's ``index.html`` is named by a hash of its content, so a
CDN may cache it forever and a name never means two contents. Publishing is incremental (a file
already there under its name is not written again) and atomic for visitors: the manifest is
written last, by rename, so a visitor never reads a manifest naming a file not yet there. An
earlier publish's files stay (a visitor holding the old manifest still finds its maps); ``--prune``
removes the content-named files the new manifest does not name.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

from . import bases, octree as oct
from . import rgbe8, view_lut
from .atomic import atomic_path
from .exr import read_cube_exr
from .lightkey import is_light_key
from .store import (BAKED, GLTF_NAME, PLACEMENT_KEYS, PUBLISHED_NAME, VIEW_NAME, WORLD_NAME,
                    Store, StoreError,
                    published_relpath)

#: The published folder's format (docs/publish.md); a viewer refuses a newer one.
FORMAT = 1
MANIFEST_NAME = "gimap.json"
ENCODING = "rgbe8"
#: The viewer app visitors get: ``npm run build`` in a checkout of the repository, or the copy
#: ``make extension`` puts into the extension (addon/web_viewer).
VIEWER_DIST = Path(__file__).resolve().parents[2] / "viewer" / "dist"
EXTENSION_VIEWER = Path(__file__).resolve().parents[1] / "web_viewer"


def bundled_viewer() -> Path | None:
    """The viewer build a publish copies in (the checkout's, else the extension's), or None."""
    return next((p for p in (VIEWER_DIST, EXTENSION_VIEWER) if (p / "index.html").is_file()),
                None)


class PublishError(Exception):
    """Why a store cannot be published as asked (one line for the user)."""


@dataclass
class Summary:
    out: Path
    light_keys: list[str]
    nodes: int = 0
    written: int = 0
    kept: int = 0
    removed: int = 0
    bytes_written: int = 0
    total_bytes: int = 0

    def line(self) -> str:
        return (f"published {self.nodes} node map(s) of {len(self.light_keys)} light state(s) to "
                f"{self.out}: {self.written} file(s) written ({self.bytes_written / 1e6:.2f} MB), "
                f"{self.kept} already there, {self.removed} removed; "
                f"{self.total_bytes / 1e6:.2f} MB in all")


def short_hash(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def manifest(meta: dict, tree: oct.Octree, resolution: int, light_key: str, lights: dict,
             gltf_url: str | None, world_url: str | None, view_url: str | None) -> dict:
    """The scene manifest a viewer starts from: the farm's ``/api/v1/scene`` and a published
    folder's ``gimap.json`` share these fields (each adds its own)."""
    return {"scene": meta.get("scene"),
            "bounds": {"min": list(tree.bounds_min), "max": list(tree.bounds_max)},
            "depth": tree.depth, "resolution": resolution,
            "three_matrix": meta.get("three_matrix"), "light_key": light_key,
            "lights": lights, "static_lights": meta.get("static_lights", {}),
            "pixel_filter": meta.get("pixel_filter"),
            "gltf_url": gltf_url, "world_url": world_url,
            # The GI bases the maps carry: the rest and these lights', in this order (maps of
            # stores without bases carry one GI, for the light key's whole state).
            "bases": (bases.order(meta.get("dynamic_lights") or ())
                      if meta.get("light_keys") == PLACEMENT_KEYS else None),
            "view": ({"url": view_url, "size": view_lut.SIZE, "stops": [view_lut.LO, view_lut.HI]}
                     if view_url else None)}


def encode_maps(maps) -> bytes:
    """A node's maps (exr.CubeMaps) in the published encoding (the rest's GI and each light's
    basis where the maps have bases)."""
    gi, lights = bases.transport(maps)
    return rgbe8.encode(gi, maps.depth, maps.glossy, lights)


def read_light_keys(path: Path, store: Store) -> list[str]:
    """The light keys a ``--lights FILE`` names: a JSON list of light keys."""
    try:
        keys = json.loads(Path(path).read_text())
    except OSError as err:
        raise PublishError(f"cannot read {path}: {err.strerror}") from None
    except ValueError as err:
        raise PublishError(f"{path} is not JSON: {err}") from None
    if not isinstance(keys, list) or not keys or not all(isinstance(k, str) for k in keys):
        raise PublishError(f"{path} must hold a JSON list of light keys, e.g. "
                           f'["{store.meta.get("light_key") or "0123456789abcdef"}"]')
    return keys


class _Writer:
    """Files into OUT, each written once (atomically) and counted."""

    def __init__(self, out: Path, summary: Summary):
        self.out, self.summary, self.named = out, summary, set()

    def put(self, relpath: str, data, content_named: bool = True) -> str:
        """Write ``data`` (bytes, or a function making them, called only when the file must be
        written) to ``relpath`` unless it is there: a content-named file by its name (atomic
        writes leave no partial file under it), any other by its bytes."""
        path = self.out / relpath
        self.named.add(relpath)
        if path.is_file() and (content_named or path.read_bytes() == data):
            self.summary.kept += 1
        else:
            with atomic_path(path) as tmp:
                tmp.write_bytes(data() if callable(data) else data)
            self.summary.written += 1
            self.summary.bytes_written += path.stat().st_size
        self.summary.total_bytes += path.stat().st_size
        return relpath

    def put_named(self, stem: str, suffix: str, data: bytes) -> str:
        return self.put(f"{stem}-{short_hash(data)}{suffix}", data)


def publish(store_root, out, light_keys: list[str] | None = None, max_level: int | None = None,
            viewer: Path | None = VIEWER_DIST, farm_url: str | None = None,
            prune: bool = False, clock=time.time) -> Summary:
    """Publish the store at ``store_root`` into the folder ``out`` (module docstring).

    light_keys : the light states to publish (default: the store's current one)
    max_level : the deepest level published (default: every level)
    viewer : the viewer build to copy in (None: maps and manifest only)
    farm_url : a farm a viewer of this folder may ask for renders and light changes
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise PublishError(f"{out} is a file, not a folder")
    try:
        store = Store(store_root)
    except StoreError as err:
        raise PublishError(str(err)) from None
    with store:
        tree, meta = store.tree, store.meta
        if max_level is not None and not 0 <= max_level <= tree.depth:
            raise PublishError(f"--levels {max_level}: the store's tree has levels 0 .. "
                               f"{tree.depth}")
        known = store.light_keys_by_use()
        current = meta.get("light_key") or (known[-1] if known else None)
        light_keys = list(dict.fromkeys(light_keys or [current]))
        for key in light_keys:
            if not is_light_key(key) or key not in known:
                raise PublishError(f"no light state {key!r} in this store; it has: "
                                   f"{', '.join(known) or 'none'}")
        if viewer is not None and not (Path(viewer) / "index.html").is_file():
            raise PublishError(f"the viewer is not built ({viewer}): cd viewer && npm run build")
        summary = Summary(out.resolve(), light_keys)
        files = _Writer(out, summary)
        indexes, states = {}, {}
        for light in light_keys:
            indexes[light], count = _publish_light(store, files, tree, light, max_level)
            states[light] = store.light_state(light)
            summary.nodes += count
        if summary.nodes == 0:
            raise PublishError("nothing to publish: no node has maps for "
                               f"{'these light states' if len(light_keys) > 1 else 'this light state'}"
                               " (bake the store first)")
        root = Path(store_root)
        gltf = files.put_named("scene", ".glb", (root / GLTF_NAME).read_bytes()) \
            if (root / GLTF_NAME).is_file() else None
        world = files.put_named("world", ".png", encode_maps(read_cube_exr(root / WORLD_NAME))) \
            if (root / WORLD_NAME).is_file() else None
        view = files.put_named("view", ".png", (root / VIEW_NAME).read_bytes()) \
            if (root / VIEW_NAME).is_file() else None
        body = manifest(meta, tree, store.resolution, light_keys[0], states[light_keys[0]],
                        gltf, world, view)
    if viewer is not None:
        _copy_viewer(Path(viewer), out, files)
    body.update({"format": FORMAT, "published": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                                time.gmtime(clock())),
                 "levels": tree.depth if max_level is None else max_level,
                 "nodes": indexes, "light_states": states, "farm": farm_url,
                 "encodings": [ENCODING], "default_encoding": ENCODING,
                 "rendering": False, "not_rendering": None if farm_url else "a published folder"})
    data = json.dumps(body, indent=1).encode()
    with atomic_path(out / MANIFEST_NAME) as tmp:  # last: it names only files already there
        tmp.write_bytes(data)
    summary.total_bytes += len(data)
    if prune:
        summary.removed = _prune(out, files.named)
    return summary


def _publish_light(store: Store, files: _Writer, tree: oct.Octree, light: str,
                   max_level: int | None) -> tuple[str, int]:
    """One light state's maps and its node index; (the index's path, nodes)."""
    below = None if max_level is None else 1 << 3 * max_level + 3  # keys of levels <= max_level
    rows = store.db.execute("SELECT key, content_hash FROM maps WHERE light_key = ? AND "
                            "status = ? ORDER BY key", (light, BAKED)).fetchall()
    source = Path(store.root) / PUBLISHED_NAME
    centres = {node.key: node.centre for node in store.nodes()}  # one query, not one a node

    def encoded(key: int, rel: str) -> bytes:
        """The farm's published file when it is there and whole, else the maps encoded (a
        store baked by the CLI, or a damaged file)."""
        data = (source / rel).read_bytes() if (source / rel).is_file() else None
        return data if data is not None and rgbe8.png_intact(data) else \
            encode_maps(store.read_map(key, light))

    nodes = []
    for key, content_hash in rows:
        if (below is not None and key >= below) or not content_hash:
            continue
        rel = published_relpath(light, key, content_hash, "png")
        files.put(f"maps/{rel}", lambda key=key, rel=rel: encoded(key, rel))
        centre = centres.get(key)
        centre = tree.node_centre(key) if centre is None else centre
        nodes.append([int(key), content_hash, *(float(f"{c:.9g}") for c in centre)])
    index = {"format": FORMAT, "light_key": light, "depth": tree.depth,
             "encoding": ENCODING, "nodes": nodes}
    return files.put_named(f"nodes/{light}", ".json",
                           json.dumps(index, separators=(",", ":")).encode()), len(nodes)


def _copy_viewer(viewer: Path, out: Path, files: _Writer) -> None:
    for path in sorted(viewer.rglob("*")):
        rel = path.relative_to(viewer).as_posix()
        if path.is_file() and rel != MANIFEST_NAME:  # vite names the assets by content
            files.put(rel, path.read_bytes(), content_named=rel.startswith("assets/"))


def _prune(out: Path, named: set[str]) -> int:
    """Remove the content-named files of earlier publishes that the manifest does not name."""
    removed = 0
    for folder in ("maps", "nodes", "assets"):
        for path in sorted((out / folder).rglob("*")) if (out / folder).is_dir() else []:
            if path.is_file() and path.relative_to(out).as_posix() not in named:
                path.unlink()
                removed += 1
    for path in out.glob("*-*.*"):
        if path.is_file() and path.name not in named and path.suffix in (".glb", ".png"):
            path.unlink()
            removed += 1
    for folder in sorted((p for p in out.rglob("*") if p.is_dir()), reverse=True):
        if not any(folder.iterdir()):
            folder.rmdir()
    return removed
