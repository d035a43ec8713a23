"""The render contract: a task carries everything a render needs, a result everything the store needs.

A render worker is a stateless renderer (DESIGN.md, "Farm request flow"): it never opens the
store, never writes under ``maps/`` and never reads a path on the server's disk. The server (or
the CLI, for a local bake) builds a :class:`RenderTask` with :func:`task_for`,
a runner turns it into :class:`RenderResult` objects (a preview first where asked, then the
final one), and one writer, :meth:`addon.core.store.Store.apply_result`, checks each result and
stores it. Both are plain data (ints, floats, strings, bytes, tuples), so they travel through a
pipe to a spawned process or through Ray's object store unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import bases, octree as oct
from .exr import CubeMaps, Sanitised, cube_exr_bytes, read_cube_exr_bytes

#: Outcomes of a result.
BAKED = "baked"
SKIPPED_INVALID = "skipped-invalid"
NOT_NEEDED = "skipped-not-needed"
CARRIED_OVER = "carried-over"
FAILED = "failed"
OUTCOMES = (BAKED, SKIPPED_INVALID, NOT_NEEDED, CARRIED_OVER, FAILED)
#: Qualities of a baked result: a fast low-sample pass (progressive refinement) or the final one.
PREVIEW, FINAL = "preview", "final"


class InvalidResult(ValueError):
    """A result the writer refuses (bad maps, wrong size, a missing part); nothing is stored."""


@dataclass(frozen=True)
class Reference:
    """A baked node's maps, as a probe decision warps them: its capture point and EXR bytes."""

    key: int
    centre: tuple
    exr: bytes


@dataclass(frozen=True)
class RenderTask:
    """One node to render for one light state.

    tree : (bounds min, bounds max, depth) of the octree (:meth:`octree_of`), Blender world
        space; ``centre`` the capture point recorded for the node, or None: the worker chooses
        one (the box centre when valid, else a grid point inside the node's box)
    lights : the dynamic light state to render under (light_key's canonical parameters)
    previous_light, previous_lights : the light key and the light state of the node's newest
        maps for another light state, with ``change_tolerance``: carry those maps over when
        probes under both states agree
    ancestor, gi_level : for a split decision (``split_tolerance`` not None) the nearest baked
        ancestor's maps and the scene's GI level (the root cube's mean |GI|), the error floor
    preview : deliver a fast low-sample result first, then the final one
    previous_maps : the EXR bytes of ``previous_light``'s maps when they may hold GI bases
        (baked with bases, the same dynamic lights): the worker renders only the bases of the
        lights whose placement changed and carries the rest over (addon.core.bases)
    scene_hash : the content hash of the .blend to render: workers load the scene by hash
    excluded : objects that are not part of the scene (the bounds box): hidden from renders and
        ray casts while the task runs
    """

    key: int
    light_key: str
    lights: dict
    settings_json: str
    tree: tuple
    centre: tuple | None = None
    scene_hash: str = ""
    previous_light: str | None = None
    previous_lights: dict | None = None
    change_tolerance: float | None = None
    split_tolerance: float | None = None
    ancestor: Reference | None = None
    gi_level: float | None = None
    preview: bool = False
    excluded: tuple = ()
    previous_maps: bytes | None = None

    @property
    def level(self) -> int:
        return oct.key_level(self.key)

    def octree(self) -> oct.Octree:
        lo, hi, depth = self.tree
        return oct.Octree(tuple(lo), tuple(hi), int(depth))


@dataclass
class RenderResult:
    """What a render produced for (key, light key).

    outcome : one of OUTCOMES; ``reason`` says why for a skip or a failure
    maps : the store's EXR format as bytes (BAKED only); ``settings_json`` the settings they were
        rendered with, ``quality`` PREVIEW or FINAL
    centre : the capture point used; ``moved`` when it is not the box centre
    measured : the split error (NOT_NEEDED) or the light-change difference (CARRIED_OVER), from
        ``previous_light`` (CARRIED_OVER: the light key whose maps were carried over)
    bases_carried : GI bases of BAKED maps taken from ``previous_light``'s maps, not rendered
    """

    key: int
    light_key: str
    outcome: str
    quality: str = FINAL
    centre: tuple | None = None
    moved: bool = False
    reason: str | None = None
    measured: float | None = None
    previous_light: str | None = None
    settings_json: str | None = None
    maps: bytes | None = None
    seconds: float = 0.0
    samples: int = 0
    probes: int = 0
    probe_seconds: float = 0.0
    background_faces: int = 0
    sanitised: int = 0
    glossy_skipped: str | None = None
    bases_carried: int = 0

    def __post_init__(self):
        if self.outcome not in OUTCOMES:
            raise ValueError(f"unknown outcome {self.outcome!r}")


def task_for(source, key: int, light: str, settings, *, lights: dict | None = None,
             scene_hash: str = "", validate: bool = True, previous_light: str | None = None,
             change_tolerance: float | None = None, split_tolerance: float | None = None,
             always_bake=frozenset(), preview: bool = False) -> RenderTask:
    """The task for ``key`` under light key ``light``, from what ``source`` knows (read only):
    a :class:`StoreSource` for a local bake, the farm's map tree for its workers.

    The capture point is the recorded one when the node was moved or has maps, else chosen by
    the worker (``validate``; else the box centre). ``previous_light`` names the light key of maps
    to test for carrying over (and, baked with bases, whose unchanged bases to keep); ``split_tolerance`` (unless the key is in ``always_bake``) attaches the
    nearest baked ancestor and the root's GI level for the split test.
    """
    tree = source.tree
    centre = source.recorded_centre(key)
    if centre is None and not validate:
        centre = tuple(float(v) for v in tree.node_centre(key))
    if previous_light == light or (previous_light is not None
                                   and not source.has_maps(key, previous_light)):
        previous_light = None
    ancestor = level = None
    if split_tolerance is not None and key not in always_bake:
        a = next((a for a in reversed(oct.path_keys(key)[:-1]) if source.has_maps(a, light)),
                 None)
        if a is not None:
            ancestor = Reference(a, tuple(source.centre(a)), source.map_bytes(a, light))
            level = source.gi_level(1 if source.has_maps(1, light) else a, light)
    lights = lights if lights is not None else source.light_state(light)
    previous_lights = source.light_state(previous_light) if previous_light else None
    previous_maps = None
    if previous_light and settings.bases and set(previous_lights) == set(lights):
        previous_maps = source.map_bytes(key, previous_light)
    return RenderTask(int(key), light, lights, settings.to_json(), tree_params(tree), centre,
                      scene_hash, previous_light, previous_lights,
                      change_tolerance if previous_light else None,
                      split_tolerance if ancestor is not None else None, ancestor, level, preview,
                      tuple(getattr(source, "excluded", ())), previous_maps)


def previous_bases(task: RenderTask) -> CubeMaps | None:
    """The previous maps ``task`` carries (``previous_maps``) when they hold GI bases for the
    rest and exactly the task's lights; None otherwise (none, unreadable, other lights)."""
    if task.previous_maps is None:
        return None
    try:
        maps = decode_maps(task.previous_maps)
    except InvalidResult:
        return None
    return maps if bases.usable(maps, task.lights) else None


def gi_level(data: bytes) -> float:
    """The mean |GI| of a node's maps (EXR bytes): the scene's GI level for the root's."""
    return float(np.mean(np.abs(decode_maps(data).gi.astype(np.float32))))


class StoreSource:
    """What :func:`task_for` reads, from an open store (the CLI's and the add-on's bakes)."""

    def __init__(self, store):
        self.store, self.tree = store, store.tree
        #: objects that are not scene (the bounds box), as the bake recorded them
        self.excluded = tuple(store.meta.get("excluded_objects") or ())

    def recorded_centre(self, key: int) -> tuple | None:
        node = self.store.node(key)
        if node is not None and (self.store.is_moved(node) or self.store.has_any_map(key)):
            return tuple(float(v) for v in node.centre)
        return None

    def has_maps(self, key: int, light: str) -> bool:
        return self.store.is_baked(key, light)

    def light_state(self, light: str) -> dict:
        return self.store.light_state(light)

    def centre(self, key: int) -> tuple:
        return tuple(self.store.node_centre(key))

    def map_bytes(self, key: int, light: str) -> bytes:
        return self.store.map_bytes(key, light)

    def gi_level(self, key: int, light: str) -> float:
        return gi_level(self.map_bytes(key, light))


def tree_params(tree: oct.Octree) -> tuple:
    """The octree as a task carries it: (bounds min, bounds max, depth)."""
    return (tuple(map(float, tree.bounds_min)), tuple(map(float, tree.bounds_max)), tree.depth)


# -- maps as bytes -----------------------------------------------------------------------------

def encode_maps(maps: CubeMaps) -> tuple[bytes, Sanitised]:
    """The store's multi-part EXR of ``maps`` as bytes (sanitised as the store writes them)."""
    return cube_exr_bytes(maps)


def decode_maps(data: bytes, resolution: int | None = None) -> CubeMaps:
    """Read and check EXR bytes of a node's maps; InvalidResult naming what is wrong.

    Checks: a readable EXR with the six face parts, channels R, G, B, Z in each, N x N faces
    (``resolution`` when given), GI finite and non-negative, depth positive (or +inf).
    """
    try:
        maps = read_cube_exr_bytes(data)
    except ValueError as err:
        raise InvalidResult(str(err)) from None
    shapes = {maps.gi.shape[1:3], maps.depth.shape[1:]}
    n = maps.depth.shape[-1]
    if len(shapes) != 1 or maps.depth.shape[1] != n:
        raise InvalidResult(f"the faces are not all N x N squares: {sorted(shapes)}")
    if resolution is not None and n != resolution:
        raise InvalidResult(f"the faces are {n} px, the store's are {resolution} px")
    for name, values in (("GI", maps.gi), ("glossy GI", maps.glossy)):
        if values is not None and not (np.all(np.isfinite(values)) and np.all(values >= 0)):
            raise InvalidResult(f"the {name} holds non-finite or negative values")
    if np.any(np.isnan(maps.depth)) or np.any(maps.depth <= 0):
        raise InvalidResult("the depth holds NaN or non-positive values")
    return maps
