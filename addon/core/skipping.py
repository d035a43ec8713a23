"""Skipping what a scene does not need: capture points, splits that pay, light changes that matter.

Three decisions, each from cheap evidence (a few ray casts or a low-resolution probe cube):

- **Capture point.** A node centre inside solid geometry (back-face ratio, as DDGI and Unity's
  adaptive probe volumes test) or too close to a surface is moved to the nearest valid point of
  a grid inside its node; a node with no valid point is skipped-invalid and its parent serves it.
- **Split.** A node is baked only when warping its nearest baked ancestor's cube onto the node's
  own probe cube, or onto one of its children's, misses the probe's GI by more than a tolerance
  (parallax, disocclusion or light the ancestor does not see); otherwise it is
  skipped-not-needed and so is its whole subtree. The children are looked at too because the
  ancestor serves their space once the node is skipped, and a node's centre can be well
  predicted while a corner of it looks through a doorway the ancestor cannot see through.
- **Light change.** A baked node is re-rendered after a light change only when its probe cubes
  under the old and the new light state differ by more than a tolerance; otherwise its maps carry
  over to the new light key without a render.

Both probe comparisons use :func:`gi_difference`: block averages (which cancel most of a probe's
sampling noise while keeping the layout of the light) compared as a relative RMS. A split test
that a probe fails may be failed by the probe's own noise (a 16-sample probe of a dim or
sky-lit corner): a second probe with another seed measures that noise and the test is taken
again on their mean, less the noise (:func:`noise_corrected_difference`).

:func:`decide` takes the split and light-change decisions of one render task; its probe cubes
come from a callback (the runner renders them with Cycles), so the logic runs and is tested
without Blender.
"""

from __future__ import annotations

import numpy as np

from . import bases, cube, octree as oct, render_task as rt, warp
from .settings import BakeSettings
from .tolerances import (INVALID_BACKFACE_RATIO, MIN_SURFACE_DISTANCE, PROBE_BLOCK,
                         RELATIVE_ERROR_FLOOR, SCENE_LEVEL_FLOOR)


# -- capture points --------------------------------------------------------------------------

def capture_candidates(box_min, box_max, steps: int = 4) -> np.ndarray:
    """Points of a ``steps``^3 grid inside a node box (cell centres, so none lies on the box's
    faces), nearest the box centre first. (steps^3, 3) float64."""
    lo, hi = np.asarray(box_min, np.float64), np.asarray(box_max, np.float64)
    t = (np.arange(steps) + 0.5) / steps
    grid = np.stack(np.meshgrid(t, t, t, indexing="ij"), axis=-1).reshape(-1, 3)
    points = lo + grid * (hi - lo)
    centre = 0.5 * (lo + hi)
    # A stable sort keeps the grid order among equidistant points: the choice is reproducible.
    order = np.argsort(np.linalg.norm(points - centre, axis=1), kind="stable")
    return points[order]


def ray_stats(hit, backface, distance) -> tuple[np.ndarray, np.ndarray]:
    """Back-face ratio and nearest front-face hit per point.

    hit, backface : (n_points, n_rays) bool
    distance : (n_points, n_rays) float64, hit distance (ignored where there is no hit)
    Returns (ratio (n,), nearest (n,)); nearest is +inf where no front face was hit.
    """
    hit, backface = np.asarray(hit, bool), np.asarray(backface, bool)
    ratio = np.mean(hit & backface, axis=-1)
    front = hit & ~backface
    nearest = np.where(front, np.asarray(distance, np.float64), np.inf).min(axis=-1)
    return ratio, nearest


def valid_capture(ratio, nearest, node_size) -> np.ndarray:
    """True where a capture point is usable: not inside geometry (back-face ratio at most
    INVALID_BACKFACE_RATIO) and no nearer to a surface than MIN_SURFACE_DISTANCE of the node's
    smallest edge (a cube next to a wall sees half its texels magnified onto the wall)."""
    limit = MIN_SURFACE_DISTANCE * float(np.min(node_size))
    return (np.asarray(ratio) <= INVALID_BACKFACE_RATIO) & (np.asarray(nearest) >= limit)


# -- probe comparisons -----------------------------------------------------------------------

def cube_positions(centre, depth) -> np.ndarray:
    """World position of what each texel of a cube sees, (6, N, N, 3); NaN for background.

    depth : (6, N, N) planar depth along each face's forward axis, +inf for background
    """
    depth = np.asarray(depth, np.float64)
    n = depth.shape[-1]
    dirs = np.stack([cube.pixel_directions(f, n) for f in range(6)])
    with np.errstate(invalid="ignore"):
        points = np.asarray(centre, np.float64) + dirs * depth[..., None]
    points[~np.isfinite(depth)] = np.nan
    return points


def block_means(gi, block: int = PROBE_BLOCK) -> np.ndarray:
    """Per-face averages over block x block texel squares: (6, N, N, C) -> (6, N/b, N/b, C).

    N must be a multiple of ``block`` (probe resolutions are chosen so)."""
    gi = np.asarray(gi, np.float64)
    f, n, _, c = gi.shape
    if n % block:
        raise ValueError(f"face resolution {n} is not a multiple of the block size {block}")
    m = n // block
    return gi.reshape(f, m, block, m, block, c).mean(axis=(2, 4))


def gi_difference(estimate, probe, block: int = PROBE_BLOCK, floor: float | None = None) -> float:
    """Relative RMS difference of two cubes' GI, (6, N, N, 3) each (or single faces), on block
    averages: RMS(estimate - probe) / (RMS(probe) + floor).

    ``floor`` (default RELATIVE_ERROR_FLOOR of the probe's mean) keeps a nearly black probe (a
    dark corner, where noise is all there is) from reading as a large change. The split test
    passes a floor from the scene's GI level instead (see split_error).
    """
    a, b = block_means(estimate, block), block_means(probe, block)
    if floor is None:
        floor = RELATIVE_ERROR_FLOOR * float(np.mean(np.abs(b)))
    scale = np.sqrt(np.mean(b ** 2)) + float(floor)
    if scale <= 0:
        return 0.0 if not np.any(a) else float("inf")
    return float(np.sqrt(np.mean((a - b) ** 2)) / scale)


def noise_corrected_difference(estimate, probe_a, probe_b, block: int = PROBE_BLOCK,
                               floor: float | None = None) -> float:
    """gi_difference of ``estimate`` against the mean of two probes rendered with different
    seeds, less what the probes' own noise contributes.

    With the block means a, b of the probes and e of the estimate: the mean m = (a + b) / 2
    carries noise of RMS |a - b| / 2 (independent seeds: a - b has twice one probe's variance,
    m half of it), which adds in quadrature to the estimate's true error; so the error is
    sqrt(max(RMS(e - m)^2 - RMS(a - b)^2 / 4, 0)) / (RMS(m) + floor).
    """
    e, a, b = block_means(estimate, block), block_means(probe_a, block), block_means(probe_b, block)
    m = 0.5 * (a + b)
    if floor is None:
        floor = RELATIVE_ERROR_FLOOR * float(np.mean(np.abs(m)))
    scale = np.sqrt(np.mean(m ** 2)) + float(floor)
    excess = max(float(np.mean((e - m) ** 2) - 0.25 * np.mean((a - b) ** 2)), 0.0)
    if scale <= 0:
        return 0.0 if excess == 0 else float("inf")
    return float(np.sqrt(excess) / scale)


def predict_from(reference: warp.RefCube, centre, probe_depth) -> tuple[np.ndarray, float]:
    """What ``reference`` predicts a cube at ``centre`` sees: the reference warped (depth test,
    hole fill) onto the probe's texels. Returns (gi (6, N, N, 3), hole share of seen texels).

    Texels the reference cannot see (disocclusions) stay 0, so they count fully as error."""
    positions = cube_positions(centre, probe_depth)
    gi, used = warp.warp(positions.reshape(-1, 1, 3), [reference], fill=True)
    seen = used != warp.BACKGROUND
    holes = float(np.mean(used[seen] == warp.HOLE)) if np.any(seen) else 0.0
    return gi.reshape(positions.shape), holes


def split_error(reference: warp.RefCube, centre, probe_gi, probe_depth,
                scene_level: float | None = None, probe_again=None) -> float:
    """How badly the reference's cube, warped, predicts a node's probe: the worst face's
    gi_difference (with ``probe_again``, the same probe with another seed: the worst face's
    noise_corrected_difference).

    Per face, because what the reference cannot see (a room behind a doorway) fills part of one
    face and is diluted to nothing in a whole-cube average. The floor is SCENE_LEVEL_FLOOR of
    ``scene_level`` (the root cube's mean GI; default the probe's own mean): a face that is
    dark next to the scene's light is judged against that light, not against its own noise.
    Both choices were measured on the demo's and the courtyard's walks
    (tests/bench/results/skipping.md).
    """
    predicted, _ = predict_from(reference, centre, probe_depth)
    probe_gi = np.asarray(probe_gi)
    level = float(np.mean(np.abs(probe_gi))) if scene_level is None else float(scene_level)
    floor = SCENE_LEVEL_FLOOR * level
    if probe_again is not None:
        again = np.asarray(probe_again)
        return max(noise_corrected_difference(predicted[f:f + 1], probe_gi[f:f + 1],
                                              again[f:f + 1], floor=floor) for f in range(6))
    return max(gi_difference(predicted[f:f + 1], probe_gi[f:f + 1], floor=floor)
               for f in range(6))


# -- the probe decisions of one task ---------------------------------------------------------

def basis_change(after, before, scale, total) -> float:
    """A light's GI change as its basis shows it, (6, N, N, 3) each, ``scale`` its RGB
    intensity, against the whole GI ``total`` (any resolution): RMS of the block means'
    difference over (RMS(total) + RELATIVE_ERROR_FLOOR x mean(total))."""
    s = np.asarray(scale, np.float64)
    a, b = block_means(after * s), block_means(before * s)
    t = np.asarray(total, np.float64)
    scale_of_total = np.sqrt(np.mean(t ** 2)) + RELATIVE_ERROR_FLOOR * float(np.mean(np.abs(t)))
    diff = float(np.sqrt(np.mean((a - b) ** 2)))
    if scale_of_total <= 0:
        return 0.0 if diff == 0 else float("inf")
    return diff / scale_of_total


def _total_gi(task):
    """The node's whole GI under the task's intensities, from the bases of its previous maps
    (None where the task carries none that fit)."""
    maps = rt.previous_bases(task)
    return None if maps is None else bases.compose(maps.bases, task.lights)


def _moved_bases(task) -> list[str]:
    """The lights whose basis a light change of a store baked with bases changes (none for
    other stores: their probes compare the whole GI)."""
    if not BakeSettings.from_json(task.settings_json).bases or task.previous_lights is None:
        return []
    return bases.moved(task.previous_lights, task.lights)


def decide(task, centre, render_probe, capture_point, probes: dict):
    """Settle a node with probe cubes where ``task`` (render_task.RenderTask) allows, or say it
    must be rendered.

    render_probe(point, seed=0, lights=None, alone=None) -> CubeMaps : a probe cube at ``point``,
        under the light state ``lights`` (None: the task's), ``seed`` offsetting Cycles' seed (a
        second probe of the same point with independent noise); ``alone``: a dynamic light's
        name, the probe of its basis (that light alone at unit energy and white)
    capture_point(key) -> point or None : a child's capture point (None: it has no valid one)
    probes : probe cubes by (node key, light key, seed): (capture point, CubeMaps), shared with
        the decisions of other tasks (an adaptive bake probes a node's children once)

    Returns (CARRIED_OVER, difference, None) when the node's maps for the previous light state
    still hold, (NOT_NEEDED, error, reason) when its nearest baked ancestor predicts it and its
    children, or None: render it.
    """
    if task.previous_light is not None and task.change_tolerance is not None:
        moved = _moved_bases(task)
        total = _total_gi(task) if moved else None
        if total is not None:
            # Maps with bases: each moved light's basis alone, before and after (the rest's
            # noise stays out of the difference), its change at the light's intensity
            # against the node's whole GI: what a visitor of this state would see change.
            change = max(basis_change(
                render_probe(centre, alone=name).gi,
                render_probe(centre, lights=task.previous_lights, alone=name).gi,
                bases.intensity_scale(task.lights[name]), total) for name in moved)
        else:
            before = render_probe(centre, lights=task.previous_lights)
            after = render_probe(centre)
            change = gi_difference(after.gi, before.gi)
        if change <= task.change_tolerance:
            return rt.CARRIED_OVER, float(change), None
        return None
    if task.split_tolerance is None or task.ancestor is None:
        return None
    tree = task.octree()

    def probe_at(key, point, seed=0):
        cached = probes.get((key, task.light_key, seed))
        if cached is not None and np.array_equal(cached[0], point):
            return cached[1]
        maps = render_probe(point, seed=seed)
        probes[(key, task.light_key, seed)] = (np.array(point), maps)
        return maps

    anc = rt.decode_maps(task.ancestor.exr)
    ref = warp.RefCube(np.asarray(task.ancestor.centre), anc.gi.astype(np.float32), anc.depth)
    level = task.gi_level if task.gi_level is not None else float(np.mean(np.abs(ref.gi)))

    def error_at(key, point):
        seen = probe_at(key, point)
        error = split_error(ref, point, seen.gi, seen.depth, level)
        if error > task.split_tolerance:  # the probe's own noise, or the ancestor's miss?
            again = probe_at(key, point, seed=1)
            error = split_error(ref, point, seen.gi, seen.depth, level, again.gi)
        return error

    error = error_at(task.key, centre)
    # Once this node is skipped the ancestor serves its children's space too: look at them.
    children = oct.children_keys(task.key) if task.level < tree.depth else []
    for child in children:
        if error > task.split_tolerance:
            break
        point = capture_point(child)
        if point is not None:
            error = max(error, error_at(child, point))
    if error > task.split_tolerance:
        return None
    why = (f"node {task.ancestor.key} predicts its GI{' and its children' if children else ''}"
           f" within {error:.1%} (tolerance {task.split_tolerance:.0%})")
    return rt.NOT_NEEDED, float(error), why
