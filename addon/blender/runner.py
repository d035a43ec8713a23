"""The bake runner: render tasks in, render results out; and the local bake over a store.

One runner serves every door: :func:`run_task` turns a RenderTask into RenderResults and never
touches a store (the farm's workers call it as it is); :func:`bake` and :func:`bake_adaptive` are
the local door (the CLI and the add-on's operator, through the CLI): they build each task from
the store (render_task.task_for), run it and hand the results to the store's one writer
(Store.apply_result), so both doors share every line that renders and decides.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, fields
from typing import Callable, Iterable, Iterator

import numpy as np

from ..core import bases, octree as oct, render_task as rt, skipping
from ..core.exr import CubeMaps
from ..core.settings import BakeSettings, preview_settings, probe_settings
from ..core.store import Store
from .lights import apply_light_state
from .materials import effective_settings
from .render import Cancelled, configure, render_basis, render_node, render_setup
from .scene_query import capture_point, excluded


@dataclass
class BakeSummary:
    planned: int = 0
    baked: int = 0
    already: int = 0
    skipped: int = 0
    failed: int = 0
    cancelled: bool = False
    seconds: float = 0.0
    node_seconds: list = field(default_factory=list)
    errors: dict = field(default_factory=dict)
    sanitised: int = 0
    #: skipped, by kind: inside geometry / predicted by an ancestor (splits that do not pay)
    skipped_invalid: int = 0
    skipped_not_needed: int = 0
    #: capture points moved off geometry; maps carried over to a new light key without a render
    moved: int = 0
    carried_over: int = 0
    #: faces stored as background without path tracing; probe cubes rendered and their time
    background_faces: int = 0
    probes: int = 0
    probe_seconds: float = 0.0
    #: why the glossy pass was left out although asked for (None: it was not)
    glossy_skipped: str | None = None

    @property
    def ok(self) -> bool:
        return not self.failed and not self.cancelled

    def add(self, other: "BakeSummary") -> None:
        """Fold the summary of a later pass (a deeper level) into this one."""
        for f in fields(self):
            if f.type in ("int", "float"):  # the counts and times (annotations are strings)
                setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))
        self.cancelled |= other.cancelled
        self.node_seconds += other.node_seconds
        self.errors.update(other.errors)
        self.glossy_skipped = self.glossy_skipped or other.glossy_skipped

    def as_dict(self) -> dict:
        mean = sum(self.node_seconds) / len(self.node_seconds) if self.node_seconds else 0.0
        return {"planned": self.planned, "baked": self.baked, "already_baked": self.already,
                "skipped": self.skipped, "skipped_invalid": self.skipped_invalid,
                "skipped_not_needed": self.skipped_not_needed, "moved": self.moved,
                "carried_over": self.carried_over, "background_faces": self.background_faces,
                "probes": self.probes, "probe_seconds": round(self.probe_seconds, 3),
                "glossy_skipped": self.glossy_skipped,
                "failed": self.failed, "cancelled": self.cancelled,
                "seconds": round(self.seconds, 3), "seconds_per_node": round(mean, 3),
                "sanitised_values": self.sanitised, "errors": self.errors}


def counts_text(result: dict) -> str:
    """One line of a summary's node counts (as_dict's), for the CLI and the add-on's report."""
    return (f"baked {result['baked']}, already baked {result['already_baked']}, skipped "
            f"{result['skipped']} ({result['skipped_invalid']} invalid, "
            f"{result['skipped_not_needed']} not needed), moved {result['moved']}, "
            f"failed {result['failed']}")



ProgressFn = Callable[[dict], None]


@dataclass(frozen=True)
class Skipping:
    """What the runner may skip beyond invalid capture points.

    split_tolerance : bake a node only when its nearest baked ancestor, warped, misses the
        node's probe cube by more than this (skipping.gi_difference); None bakes every node
    always_bake : keys never skipped as not needed (prebake levels, the scene camera's path)
    probes : probe cubes by (node key, light key), (capture point, CubeMaps), shared between
        the levels of an adaptive bake: the children probed to decide a node are probed once
    """

    split_tolerance: float | None = None
    always_bake: frozenset = frozenset()
    probes: dict = field(default_factory=dict)


#: Probe cubes a worker keeps between tasks (its adaptive decisions share children's probes).
PROBE_CACHE_SIZE = 64


def run_task(scene, task: rt.RenderTask, probes: dict | None = None,
             should_cancel: Callable[[], bool] = lambda: False) -> Iterator[rt.RenderResult]:
    """Render ``task`` on the loaded ``scene``; yields its results, the last one final.

    The capture point is the task's, or chosen here (SKIPPED_INVALID when the box has no valid
    point); probe decisions come next (CARRIED_OVER, NOT_NEEDED); else the node is rendered, a
    PREVIEW result first when the task asks for one. A render error is a FAILED result;
    Cancelled propagates. ``probes`` caches probe cubes between calls.
    """
    probes = {} if probes is None else probes
    if len(probes) > PROBE_CACHE_SIZE:
        probes.clear()
    # The bounds box is not scene: no ray, no render, no glossy test sees it.
    with excluded(scene, task.excluded):
        yield from _run(scene, task, probes, should_cancel)


def _run(scene, task, probes, should_cancel):
    t0 = time.perf_counter()
    settings, glossy_skipped = effective_settings(scene, BakeSettings.from_json(task.settings_json))
    tree = task.octree()
    box_centre = tree.node_centre(task.key)

    def result(outcome, **kw):
        return rt.RenderResult(task.key, task.light_key, outcome, glossy_skipped=glossy_skipped,
                               seconds=time.perf_counter() - t0, **kw)

    try:
        apply_light_state(scene, task.lights)
        if task.centre is None:
            point, why = capture_point(scene, tree, task.key)
            if point is None:
                yield result(rt.SKIPPED_INVALID, reason=why)
                return
        else:
            point = np.array(task.centre, dtype=np.float64)
        centre = tuple(float(v) for v in point)
        moved = bool(np.any(point != box_centre))
        stats = BakeSummary()
        with render_setup(scene, settings) as face_camera:
            decision = _probe_decision(scene, task, point, face_camera, stats, should_cancel,
                                       probes)
            if decision is not None:
                outcome, measured, why = decision
                yield result(outcome, centre=centre, moved=moved, measured=measured, reason=why,
                             previous_light=task.previous_light
                             if outcome == rt.CARRIED_OVER else None,
                             probes=stats.probes, probe_seconds=stats.probe_seconds)
                return
            carry = _carried_bases(task) if settings.bases else None
            passes = ([(preview_settings(settings), rt.PREVIEW)] if task.preview else []) + \
                [(settings, rt.FINAL)]
            for pass_settings, quality in passes:
                # The final pass of a node above the leaves takes more samples (for_level); the
                # map records the bake's settings all the same.
                rendered = pass_settings.for_level(oct.key_level(task.key), tree.depth) \
                    if quality == rt.FINAL else pass_settings
                maps = render_node(scene, *face_camera, point, rendered, should_cancel,
                                   carry=carry)
                data, report = rt.encode_maps(maps)
                background = int(np.all(np.isinf(maps.depth), axis=(1, 2)).sum())
                yield result(rt.BAKED, quality=quality, centre=centre, moved=moved,
                             settings_json=pass_settings.to_json(), maps=data,
                             samples=rendered.samples, probes=stats.probes,
                             probe_seconds=stats.probe_seconds, background_faces=background,
                             sanitised=report.total,
                             bases_carried=len(carry[1]) if carry else 0)
                stats = BakeSummary()  # the probes count once, with the first result
    except Cancelled:
        raise
    except (RuntimeError, OSError, ValueError, KeyError) as err:
        yield result(rt.FAILED, reason=f"{type(err).__name__}: {err}")


def _carried_bases(task: rt.RenderTask):
    """(previous maps, names of the bases they give the new state) for a light change of a
    store baked with bases: the rest and every light whose placement did not change; None
    when the previous maps cannot give any (none, unreadable, other lights)."""
    previous = rt.previous_bases(task)
    if previous is None:
        return None  # rendered whole, as if there were no previous maps
    moved = bases.moved(task.previous_lights or {}, task.lights)
    return previous, [bases.REST] + [n for n in sorted(task.lights) if n not in moved]


def bake(scene, store: Store, keys: Iterable[int], settings: BakeSettings, light: str,
         progress: ProgressFn | None = None, should_cancel: Callable[[], bool] = lambda: False,
         check_validity: bool = True, skip: Skipping | None = None) -> BakeSummary:
    """Bake ``keys`` (coarse to fine) for light key ``light`` into ``store``.

    Nodes already baked with the same settings and light key are not rendered again. A node
    whose centre is inside or too close to geometry is captured at the nearest valid point of
    its box (recorded in the store), or marked skipped-invalid when it has none. ``skip`` adds
    the probe decisions (splits that do not pay, light changes that do not matter).
    ``progress`` gets a dict per node (i, n, key, level, status, seconds, eta); ``should_cancel``
    is polled between faces.
    """
    skip = skip or Skipping()  # a fresh one: its probe cache must not outlive the call
    keys = [int(k) for k in keys]
    summary = BakeSummary(planned=len(keys))
    started = time.perf_counter()
    with excluded(scene, rt.StoreSource(store).excluded):  # the bounds box is not scene
        settings, summary.glossy_skipped = effective_settings(scene, settings)
    store.add_nodes(keys)
    store.put_settings(settings)
    lights = store.light_state(light)
    source = rt.StoreSource(store)
    for k in keys:
        node = store.node(k)
        if node.skip:
            summary.skipped += 1
            if node.skip == "invalid":
                summary.skipped_invalid += 1
            else:
                summary.skipped_not_needed += 1
            _report(progress, summary, keys, k, "skipped", 0.0, started)
            continue
        if store.is_baked(k, light, settings.hash):
            summary.already += 1
            _report(progress, summary, keys, k, "already baked", 0.0, started)
            continue
        task = rt.task_for(source, k, light, settings, lights=lights, validate=check_validity,
                           split_tolerance=skip.split_tolerance, always_bake=skip.always_bake)
        try:
            for res in run_task(scene, task, skip.probes, should_cancel):
                status = _apply(store, res, summary)
                # A capture point chosen (not given) and not the box centre: it moved.
                summary.moved += int(task.centre is None and res.moved)
                _report(progress, summary, keys, k, status, res.seconds, started)
        except Cancelled:
            summary.cancelled = True
            break
    summary.seconds = time.perf_counter() - started
    return summary


def _apply(store: Store, res: rt.RenderResult, summary: BakeSummary) -> str:
    """Store one result (the store's writer checks it) and count it; the progress status."""
    try:
        store.apply_result(res)
    except (rt.InvalidResult, OSError, KeyError) as err:
        res = rt.RenderResult(res.key, res.light_key, rt.FAILED, reason=str(err))
        store.apply_result(res)
    summary.probes += res.probes
    summary.probe_seconds += res.probe_seconds
    if res.outcome == rt.FAILED:
        summary.failed += 1
        summary.errors[str(res.key)] = res.reason
        return "failed"
    if res.outcome in (rt.SKIPPED_INVALID, rt.NOT_NEEDED):
        summary.skipped += 1
        if res.outcome == rt.SKIPPED_INVALID:
            summary.skipped_invalid += 1
        else:
            summary.skipped_not_needed += 1
        return "skipped" if res.outcome == rt.SKIPPED_INVALID else "not needed"
    if res.outcome == rt.CARRIED_OVER:
        summary.carried_over += 1
        return "carried over"
    summary.baked += 1
    summary.node_seconds.append(res.seconds)
    summary.sanitised += res.sanitised
    summary.background_faces += res.background_faces
    return "baked"


def bake_adaptive(scene, store: Store, settings: BakeSettings, light: str, tolerance: float,
                  always_bake=(), progress: ProgressFn | None = None,
                  should_cancel: Callable[[], bool] = lambda: False) -> BakeSummary:
    """Bake the tree top-down, splitting a node only where it pays.

    Level by level, the children of every node that was baked (or skipped-invalid: its space
    is its parent's, but its children may stand in open air) are probed; a child whose nearest
    baked ancestor predicts its probe within ``tolerance`` is skipped-not-needed, and its
    subtree is never visited. Nodes in ``always_bake`` (prebake levels, the scene camera's path) are
    baked whatever their probe says.
    """
    tree = store.tree
    skip = Skipping(split_tolerance=tolerance, always_bake=frozenset(int(k) for k in always_bake))
    summary = BakeSummary()
    level_keys = [1]
    for level in range(tree.depth + 1):
        # One count over the levels: what earlier levels settled, plus this level's nodes (the
        # next levels are not known before this one is probed).
        before = _settled(summary)
        level_progress = None if progress is None else (
            lambda p, before=before: progress({**p, "i": before + p["i"], "n": before + p["n"]}))
        part = bake(scene, store, level_keys, settings, light, level_progress, should_cancel,
                    skip=skip)
        summary.add(part)
        if part.cancelled:
            break
        open_nodes = [k for k in level_keys
                      if store.node(k).skip == "invalid" or store.is_baked(k, light)]
        level_keys = [c for k in open_nodes for c in oct.children_keys(k)]
        if not level_keys or level == tree.depth:
            break
    return summary


def _render_probe(scene, face_camera, centre, probe, summary, should_cancel,
                  seed: int = 0) -> CubeMaps:
    """A probe cube at ``centre``; ``seed`` offsets Cycles' seed (a second probe of the same
    point with independent noise)."""
    t0 = time.perf_counter()
    base = scene.cycles.seed
    scene.cycles.seed = base + seed
    try:
        maps = render_node(scene, *face_camera, centre, probe, should_cancel)
    finally:
        scene.cycles.seed = base
        summary.probes += 1
        summary.probe_seconds += time.perf_counter() - t0
    return maps


def _probe_decision(scene, task: rt.RenderTask, centre, face_camera, summary: BakeSummary,
                    should_cancel, probes: dict):
    """skipping.decide for ``task``, its probes rendered here; leaves Cycles configured for
    the task."""
    settings, _ = effective_settings(scene, BakeSettings.from_json(task.settings_json))
    probe = probe_settings(settings)
    tree = task.octree()

    def render_probe(point, seed=0, lights=None, alone=None):  # skipping.decide's signature
        plain = lambda: _render_probe(scene, face_camera, point, probe, summary,
                                      should_cancel, seed)
        # A basis: the light ``alone`` by itself (render.alone).
        probe_of = plain if alone is None else \
            lambda: render_basis(scene, scene.objects[alone], plain)
        if lights is None:
            return probe_of()
        apply_light_state(scene, lights)
        try:
            return probe_of()
        finally:
            apply_light_state(scene, task.lights)

    try:
        return skipping.decide(task, centre, render_probe,
                               lambda key: capture_point(scene, tree, key)[0], probes)
    finally:
        configure(scene, settings)


def _settled(summary: BakeSummary) -> int:
    """Nodes a bake has settled so far, whatever the outcome."""
    return (summary.baked + summary.already + summary.skipped + summary.failed
            + summary.carried_over)


def _report(progress, summary: BakeSummary, keys, key, status, seconds, started):
    if progress is None:
        return
    done = _settled(summary)
    mean = (sum(summary.node_seconds) / len(summary.node_seconds)) if summary.node_seconds else 0.0
    progress({"i": done, "n": len(keys), "key": key, "level": oct.key_level(key),
              "status": status, "seconds": seconds, "eta": mean * (len(keys) - done),
              "elapsed": time.perf_counter() - started})

