"""The Cycles bake runner: six faces per node rendered at the node's capture point, into the store.

One function, :func:`bake`, serves the CLI (both doors), the add-on's operator and the farm's
render workers. It changes the scene's render settings, camera and passes only inside
:func:`render_setup`, which restores every value it touched when baking ends or fails.
"""

from __future__ import annotations

import contextlib
import json
import math
import shutil
import tempfile
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Callable, Iterable, Iterator

import bpy
import numpy as np
import OpenEXR

from ..core import cube, octree as oct, planning, render_task as rt, skipping, warp
from ..core.exr import CubeMaps
from ..core.settings import BakeSettings, preview_settings, probe_settings
from ..core.store import GLTF_NAME, Store
from ..core.atomic import atomic_path
from ..core.tolerances import (CAPTURE_GRID_STEPS, CYCLES_BACKGROUND_DEPTH, INVALID_BACKFACE_RATIO,
                               VALIDITY_RAYS)

#: Custom property on a light object that marks it dynamic (its parameters form the light key).
DYNAMIC_PROP = "gimap_dynamic"


class Cancelled(Exception):
    """Raised inside the runner when the caller asked to stop; finished nodes stay valid."""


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


# -- scene state ---------------------------------------------------------------------------

def _settings_targets(scene, view_layer):
    """(owner, attribute) pairs the runner may change, in the order they are restored."""
    r, c, im = scene.render, scene.cycles, scene.render.image_settings
    pairs = [(scene, "camera"), (r, "engine"), (r, "resolution_x"), (r, "resolution_y"),
             (r, "resolution_percentage"), (r, "pixel_aspect_x"), (r, "pixel_aspect_y"),
             (r, "use_border"), (r, "use_persistent_data"), (r, "filepath"),
             (r, "use_single_layer"), (r, "use_motion_blur"), (r, "use_multiview"),
             (r, "use_compositing"), (im, "media_type"), (im, "file_format"), (im, "color_depth"),
             (im, "exr_codec"), (c, "device"), (c, "samples"), (c, "use_adaptive_sampling"),
             (c, "adaptive_threshold"), (c, "max_bounces"), (c, "use_denoising"),
             (c, "filter_width"), (scene, "compositing_node_group"),
             (view_layer, "use_pass_diffuse_indirect"), (view_layer, "use_pass_glossy_indirect"),
             (view_layer, "use_pass_z"), (view_layer, "use_pass_normal")]
    return [(o, a) for o, a in pairs if hasattr(o, a)]


@contextlib.contextmanager
def saved_state(scene, view_layer):
    """Restore every setting in _settings_targets on exit, whatever happened."""
    saved = [(o, a, getattr(o, a)) for o, a in _settings_targets(scene, view_layer)]
    try:
        yield
    finally:
        # media_type must come back before file_format (Blender 5.0 checks the pair).
        for owner, attr, value in saved:
            with contextlib.suppress(AttributeError, TypeError, ValueError, ReferenceError):
                if getattr(owner, attr) != value:
                    setattr(owner, attr, value)


def _denoise_tree(scene, view_layer):
    """Compositor tree: OpenImageDenoise on the Diffuse Indirect pass (with normals) to the output.

    Cycles' own denoiser only touches the Combined pass; the GI pass needs its own Denoise node.
    """
    tree = bpy.data.node_groups.new("gimap_denoise", "CompositorNodeTree")
    layers = tree.nodes.new("CompositorNodeRLayers")
    layers.scene = scene
    layers.layer = view_layer.name
    denoise = tree.nodes.new("CompositorNodeDenoise")
    out = tree.nodes.new("NodeGroupOutput")
    tree.interface.new_socket("Image", in_out="OUTPUT", socket_type="NodeSocketColor")
    tree.links.new(layers.outputs["Diffuse Indirect"], denoise.inputs["Image"])
    tree.links.new(layers.outputs["Normal"], denoise.inputs["Normal"])
    tree.links.new(denoise.outputs[0], out.inputs[0])
    return tree


def _view_layer(scene):
    return bpy.context.view_layer if bpy.context.scene == scene else scene.view_layers[0]


#: Cycles device for face renders: "CPU", or "GPU" once select_device found one.
RENDER_DEVICE = "CPU"
#: Cycles' GPU backends, best first.
_GPU_BACKENDS = ("OPTIX", "CUDA", "HIP", "ONEAPI", "METAL")


def select_device(wanted: str = "CPU") -> str:
    """Render on the GPU when ``wanted`` is "GPU" and Cycles finds one (the devices this process
    may see, e.g. Ray's CUDA_VISIBLE_DEVICES), else on the CPU; returns what was chosen."""
    global RENDER_DEVICE
    RENDER_DEVICE = "CPU"
    if wanted != "GPU":
        return RENDER_DEVICE
    prefs = bpy.context.preferences.addons["cycles"].preferences
    for backend in _GPU_BACKENDS:
        try:
            prefs.compute_device_type = backend
        except TypeError:  # not built into this Cycles
            continue
        prefs.get_devices()
        found = [d for d in prefs.devices if d.type == backend]
        if found:
            for d in prefs.devices:
                d.use = d.type == backend
            RENDER_DEVICE = "GPU"
            return f"GPU ({backend}: {', '.join(d.name for d in found)})"
    return RENDER_DEVICE


#: The denoise compositor tree of the render_setup in progress, per scene name.
_DENOISE_TREES: dict = {}


@contextlib.contextmanager
def render_setup(scene, settings: BakeSettings):
    """Configure Cycles for face renders; yield (camera object, output folder, view layer name).

    :func:`configure` switches between settings inside it (full renders and probe cubes).
    """
    view_layer = _view_layer(scene)
    tmpdir = Path(tempfile.mkdtemp(prefix="gimap_faces_"))
    cam_data = bpy.data.cameras.new("gimap_face_camera")
    cam = bpy.data.objects.new("gimap_face_camera", cam_data)
    tree = None
    with saved_state(scene, view_layer):
        try:
            scene.collection.objects.link(cam)
            cam_data.type = "PERSP"
            cam_data.sensor_fit = "HORIZONTAL"
            cam_data.angle = math.pi / 2
            diag = _scene_diagonal(scene)
            cam_data.clip_start = max(1e-6, 1e-6 * diag)
            cam_data.clip_end = max(1e3, 1e3 * diag)
            r, c = scene.render, scene.cycles
            r.engine = "CYCLES"
            c.device = RENDER_DEVICE
            r.resolution_percentage = 100
            r.pixel_aspect_x = r.pixel_aspect_y = 1.0
            r.use_border = False
            r.use_persistent_data = True
            r.use_single_layer = True
            r.use_motion_blur = False
            r.use_multiview = False
            im = r.image_settings
            im.media_type = "MULTI_LAYER_IMAGE"
            im.file_format = "OPEN_EXR_MULTILAYER"
            im.color_depth = "32"
            im.exr_codec = "NONE"
            c.use_denoising = False
            c.filter_width = 1.0
            view_layer.use_pass_diffuse_indirect = True
            view_layer.use_pass_z = True
            # Made whatever the settings: probe cubes are always denoised. The render layer node
            # has a Normal socket only while the pass is on.
            view_layer.use_pass_normal = True
            tree = _denoise_tree(scene, view_layer)
            _DENOISE_TREES[scene.name] = tree
            configure(scene, settings)
            scene.camera = cam
            r.filepath = str(tmpdir / "face.exr")
            yield cam, tmpdir, view_layer.name
        finally:
            _DENOISE_TREES.pop(scene.name, None)
            scene.camera = None
            bpy.data.objects.remove(cam)
            bpy.data.cameras.remove(cam_data)
            if tree is not None:
                bpy.data.node_groups.remove(tree)
            shutil.rmtree(tmpdir, ignore_errors=True)


def configure(scene, settings: BakeSettings) -> None:
    """Set what differs between renders (resolution, sampling, passes, denoising); only inside
    render_setup, which restores all of it."""
    view_layer = _view_layer(scene)
    r, c = scene.render, scene.cycles
    r.resolution_x = r.resolution_y = settings.resolution
    c.samples = settings.samples
    c.use_adaptive_sampling = settings.noise_threshold > 0
    if settings.noise_threshold > 0:
        c.adaptive_threshold = settings.noise_threshold
    c.max_bounces = settings.max_bounces
    view_layer.use_pass_glossy_indirect = settings.glossy
    view_layer.use_pass_normal = settings.denoise
    if settings.denoise:
        scene.compositing_node_group = _DENOISE_TREES[scene.name]
        r.use_compositing = True
    else:
        scene.compositing_node_group = None


def _scene_diagonal(scene) -> float:
    lo, hi = scene_bounds(scene)
    return float(np.linalg.norm(np.subtract(hi, lo))) or 1.0


def scene_bounds(scene, obj_name: str | None = None) -> tuple[tuple, tuple]:
    """World-space bounds of the scene's visible meshes, or of one (box) object."""
    if obj_name:
        obj = scene.objects.get(obj_name)
        if obj is None:
            raise KeyError(obj_name)
        objects = [obj]
    else:
        objects = [o for o in scene.objects if o.type == "MESH" and o.visible_get()]
    corners = [tuple(o.matrix_world @ _vec(c)) for o in objects for c in o.bound_box]
    if not corners:
        raise ValueError("the scene has no mesh to take bounds from")
    pts = np.array(corners)
    return tuple(pts.min(axis=0)), tuple(pts.max(axis=0))


def _vec(c):
    from mathutils import Vector
    return Vector(c)


# -- one node --------------------------------------------------------------------------------

def _read_face(path: Path, layer: str, settings: BakeSettings):
    exr = OpenEXR.File(str(path), separate_channels=True)
    channels = {}
    for part in exr.parts:
        channels.update({name: ch.pixels for name, ch in part.channels.items()})
    prefix = "Composite.Combined." if settings.denoise else f"{layer}.Diffuse Indirect."
    gi = np.stack([channels[prefix + c] for c in "RGB"], axis=-1)
    depth = channels[f"{layer}.Depth.Z"].astype(np.float32)
    depth[depth >= CYCLES_BACKGROUND_DEPTH] = np.inf
    glossy = None
    if settings.glossy:
        glossy = np.stack([channels[f"{layer}.Glossy Indirect.{c}"] for c in "RGB"], axis=-1)
    return gi, depth, glossy


def render_face(scene, cam, outdir: Path, layer: str, centre, face: int,
                settings: BakeSettings):
    """Render one face at ``centre``; returns (gi (N, N, 3), depth (N, N), glossy or None)."""
    from mathutils import Matrix
    m = np.eye(4)
    m[:3, :3] = cube.camera_rotation(face)
    m[:3, 3] = centre
    cam.matrix_world = Matrix(m.tolist())
    bpy.ops.render.render(write_still=True, scene=scene.name)
    return _read_face(outdir / "face.exr", layer, settings)


def render_node(scene, cam, outdir: Path, layer: str, centre, settings: BakeSettings,
                should_cancel: Callable[[], bool] = lambda: False,
                skip_background: bool = True) -> CubeMaps:
    """Render the six faces at ``centre`` with the camera that render_setup made.

    A face whose pixel rays all miss the scene is stored as background (GI 0, depth +inf)
    without path tracing: the Diffuse Indirect pass is 0 wherever a camera ray hits nothing.
    """
    configure(scene, settings)
    n = settings.resolution
    gi, depth, glossy = [], [], []
    for face in range(6):
        if should_cancel():
            raise Cancelled()
        if skip_background and face_sees_nothing(scene, centre, face, n):
            g, d = np.zeros((n, n, 3), np.float32), np.full((n, n), np.inf, np.float32)
            gl = np.zeros((n, n, 3), np.float32) if settings.glossy else None
        else:
            g, d, gl = render_face(scene, cam, outdir, layer, centre, face, settings)
        gi.append(g)
        depth.append(d)
        glossy.append(gl)
    return CubeMaps(np.stack(gi), np.stack(depth), np.stack(glossy) if settings.glossy else None)


def face_sees_nothing(scene, centre, face: int, n: int) -> bool:
    """True when no ray through a face's pixel centres hits the scene.

    A coarse grid first, so that a face that sees anything (nearly every face indoors) costs a
    ray or two; then every pixel centre. Geometry thinner than a pixel that falls between pixel
    centres can be missed; Cycles would cover it with a fraction of a pixel's samples at most.
    """
    from mathutils import Vector
    depsgraph = bpy.context.evaluated_depsgraph_get()
    origin = Vector(tuple(float(v) for v in centre))
    dirs = cube.pixel_directions(face, n)
    step = max(1, n // 4)
    coarse = dirs[step // 2::step, step // 2::step].reshape(-1, 3)
    # scene.ray_cast takes one ray per call; there is no batched form in the Python API.
    for d in (coarse, dirs.reshape(-1, 3)):
        for v in d:
            if scene.ray_cast(depsgraph, origin, Vector(tuple(v)))[0]:
                return False
    return True


def calibrate(scene, settings: BakeSettings, centre) -> float:
    """Seconds one face takes at these settings (the second of two renders: the first also
    builds the scene's BVH, which persistent data keeps for the rest of a bake)."""
    with render_setup(scene, settings) as (cam, outdir, layer):
        render_face(scene, cam, outdir, layer, centre, 0, settings)
        t0 = time.perf_counter()
        render_face(scene, cam, outdir, layer, centre, 1, settings)
        return time.perf_counter() - t0


# -- validity --------------------------------------------------------------------------------

def ray_stats(scene, points, n_rays: int = VALIDITY_RAYS) -> tuple[np.ndarray, np.ndarray]:
    """Back-face ratio and nearest front-face distance of rays from each point (scene.ray_cast),
    two (n,) float64 arrays (see skipping.ray_stats)."""
    from mathutils import Vector
    depsgraph = bpy.context.evaluated_depsgraph_get()
    dirs = planning.sphere_directions(n_rays)
    hit = np.zeros((len(points), n_rays), dtype=bool)
    back = np.zeros_like(hit)
    dist = np.full(hit.shape, np.inf)
    # scene.ray_cast takes one ray per call; there is no batched form in the Python API.
    for i, p in enumerate(points):
        origin = Vector(tuple(float(v) for v in p))
        for j, d in enumerate(dirs):
            direction = Vector(tuple(d))
            ok, location, normal, *_ = scene.ray_cast(depsgraph, origin, direction)
            if ok:
                hit[i, j] = True
                back[i, j] = normal.dot(direction) > 0
                dist[i, j] = (location - origin).length
    return skipping.ray_stats(hit, back, dist)


def capture_point(scene, tree: oct.Octree, key: int):
    """Where to capture a node: (point, None) with the box centre when it is valid, else the
    nearest valid point of a grid inside the box; (None, reason) when no point is valid."""
    lo, hi = tree.node_box(key)
    size = hi - lo
    centre = tree.node_centre(key)
    ratio, nearest = ray_stats(scene, [centre])
    if skipping.valid_capture(ratio, nearest, size)[0]:
        return centre, None
    # One candidate at a time, nearest first: most moved points are found in a few tries.
    for point in skipping.capture_candidates(lo, hi, CAPTURE_GRID_STEPS):
        r, d = ray_stats(scene, [point])
        if skipping.valid_capture(r, d, size)[0]:
            return point, None
    if ratio[0] > INVALID_BACKFACE_RATIO:
        why = f"inside geometry ({ratio[0]:.0%} of rays from its centre hit back faces)"
    else:
        why = f"too close to a surface ({nearest[0]:.3g} m from its centre)"
    return None, f"{why}, and so is every other point tried inside it"


# -- materials -------------------------------------------------------------------------------

_GLOSSY_NODES = {"BSDF_GLOSSY", "BSDF_ANISOTROPIC", "BSDF_GLASS", "BSDF_REFRACTION",
                 "BSDF_METALLIC", "BSDF_TOON", "BSDF_HAIR", "BSDF_HAIR_PRINCIPLED",
                 "BSDF_RAY_PORTAL", "EEVEE_SPECULAR"}
_NOT_GLOSSY_NODES = {"BSDF_DIFFUSE", "EMISSION", "BSDF_TRANSLUCENT", "BSDF_TRANSPARENT",
                     "HOLDOUT", "SUBSURFACE_SCATTERING", "BSDF_SHEEN", "BACKGROUND"}


def _principled_glossy(node) -> bool:
    def nonzero(name):
        socket = node.inputs.get(name)
        return socket is not None and (socket.is_linked or float(socket.default_value) > 0)
    return any(nonzero(n) for n in ("Specular IOR Level", "Metallic", "Coat Weight",
                                    "Transmission Weight"))


def _node_glossy(node) -> bool:
    kind = node.type
    if kind == "BSDF_PRINCIPLED":
        return _principled_glossy(node)
    if kind in _GLOSSY_NODES or kind == "GROUP":  # a group may hold anything
        return True
    return kind.startswith("BSDF") and kind not in _NOT_GLOSSY_NODES  # a BSDF we do not know


def glossy_materials(scene) -> list[str]:
    """Names of the materials on visible meshes that reflect glossily (or may: a node group or
    shader this does not know counts as glossy)."""
    found = []
    mats = {slot.material for o in scene.objects if o.type == "MESH" and o.visible_get()
            for slot in o.material_slots if slot.material is not None}
    for mat in sorted(mats, key=lambda m: m.name):
        if mat.node_tree is None:  # (use_nodes is deprecated in 5.0: a tree means nodes)
            glossy = mat.metallic > 0 or mat.specular_intensity > 0
        else:
            glossy = any(_node_glossy(node) for node in mat.node_tree.nodes)
        if glossy:
            found.append(mat.name)
    return found


# -- the runner ------------------------------------------------------------------------------
#
# run_task turns a RenderTask into RenderResults and never touches a store: it serves the
# farm's workers as it is. bake() is the local door (CLI, add-on): it builds each task from the
# store (render_task.task_for), runs it and hands the results to the store's one writer
# (Store.apply_result), so both doors share every line that renders and decides.

ProgressFn = Callable[[dict], None]


@dataclass(frozen=True)
class Skipping:
    """What the runner may skip beyond invalid capture points.

    split_tolerance : bake a node only when its nearest baked ancestor, warped, misses the
        node's probe cube by more than this (skipping.gi_difference); None bakes every node
    change_tolerance : with ``previous_light``, carry a node's maps over from that light key
        when its probes under both light states differ by at most this; None re-renders
    previous_light : (light key, light state) the node's current maps were baked for
    keep : keys never skipped as not needed (a visitor's hot leaves, the scene camera's path)
    probes : probe cubes by (node key, light key), (capture point, CubeMaps), shared between
        the levels of an adaptive bake: the children probed to decide a node are probed once
    """

    split_tolerance: float | None = None
    change_tolerance: float | None = None
    previous_light: tuple[str, dict] | None = None
    keep: frozenset = frozenset()
    probes: dict = field(default_factory=dict)


def effective_settings(scene, settings: BakeSettings) -> tuple[BakeSettings, str | None]:
    """``settings`` without the glossy pass when no visible material is glossy (and why)."""
    if settings.glossy and not glossy_materials(scene):
        return (BakeSettings(**{**json.loads(settings.to_json()), "glossy": False}),
                "no material on a visible mesh is glossy")
    return settings, None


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
        with render_setup(scene, settings) as rig:
            decision = _probe_decision(scene, task, point, rig, stats, should_cancel, probes)
            if decision is not None:
                outcome, measured, why = decision
                yield result(outcome, centre=centre, moved=moved, measured=measured, reason=why,
                             from_light=task.previous[0] if outcome == rt.CARRIED_OVER else None,
                             probes=stats.probes, probe_seconds=stats.probe_seconds)
                return
            passes = ([(preview_settings(settings), rt.PREVIEW)] if task.preview else []) + \
                [(settings, rt.FINAL)]
            for pass_settings, quality in passes:
                maps = render_node(scene, *rig, point, pass_settings, should_cancel)
                data, report = rt.encode_maps(maps)
                background = int(np.all(np.isinf(maps.depth), axis=(1, 2)).sum())
                yield result(rt.BAKED, quality=quality, centre=centre, moved=moved,
                             settings_json=pass_settings.to_json(), maps=data,
                             samples=pass_settings.samples, probes=stats.probes,
                             probe_seconds=stats.probe_seconds, background_faces=background,
                             sanitised=report.total)
                stats = BakeSummary()  # the probes count once, with the first result
    except Cancelled:
        raise
    except (RuntimeError, OSError, ValueError, KeyError) as err:
        yield result(rt.FAILED, reason=f"{type(err).__name__}: {err}")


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
        previous = skip.previous_light[0] if skip.previous_light else None
        task = rt.task_for(source, k, light, settings, lights=lights, validate=check_validity,
                           previous=previous, change_tolerance=skip.change_tolerance,
                           split_tolerance=skip.split_tolerance, keep=skip.keep)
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
                  keep=(), progress: ProgressFn | None = None,
                  should_cancel: Callable[[], bool] = lambda: False) -> BakeSummary:
    """Bake the tree top-down, splitting a node only where it pays.

    Level by level, the children of every node that was baked (or skipped-invalid: its space
    is its parent's, but its children may stand in open air) are probed; a child whose nearest
    baked ancestor predicts its probe within ``tolerance`` is skipped-not-needed, and its
    subtree is never visited. Nodes in ``keep`` (prebake levels, the scene camera's path) are
    baked whatever their probe says.
    """
    tree = store.tree
    skip = Skipping(split_tolerance=tolerance, keep=frozenset(int(k) for k in keep))
    summary = BakeSummary()
    level_keys = [1]
    for level in range(tree.depth + 1):
        part = bake(scene, store, level_keys, settings, light, progress, should_cancel, skip=skip)
        summary.add(part)
        if part.cancelled:
            break
        open_nodes = [k for k in level_keys
                      if store.node(k).skip == "invalid" or store.is_baked(k, light)]
        level_keys = [c for k in open_nodes for c in oct.children_keys(k)]
        if not level_keys or level == tree.depth:
            break
    return summary


def _render_probe(scene, rig, centre, probe, summary, should_cancel) -> CubeMaps:
    t0 = time.perf_counter()
    try:
        maps = render_node(scene, *rig, centre, probe, should_cancel)
    finally:
        summary.probes += 1
        summary.probe_seconds += time.perf_counter() - t0
    return maps


def _probe_decision(scene, task: rt.RenderTask, centre, rig, summary: BakeSummary,
                    should_cancel, probes: dict):
    """Settle a node with probe cubes where the task allows: (CARRIED_OVER, difference, None)
    when its maps for the previous light state still hold, (NOT_NEEDED, error, reason) when
    its ancestor predicts it, or None: render it. Leaves Cycles configured for the task."""
    settings, _ = effective_settings(scene, BakeSettings.from_json(task.settings_json))
    probe = probe_settings(settings)
    try:
        return _decide(scene, task, centre, rig, summary, should_cancel, probes, probe)
    finally:
        configure(scene, settings)


def _decide(scene, task, centre, rig, summary, should_cancel, probes, probe):
    if task.previous is not None and task.change_tolerance is not None:
        old_key, old_state = task.previous
        apply_light_state(scene, old_state)
        try:
            before = _render_probe(scene, rig, centre, probe, summary, should_cancel)
        finally:
            apply_light_state(scene, task.lights)
        after = _render_probe(scene, rig, centre, probe, summary, should_cancel)
        change = skipping.gi_difference(after.gi, before.gi)
        if change <= task.change_tolerance:
            return rt.CARRIED_OVER, float(change), None
        return None
    if task.split_tolerance is None or task.ancestor is None:
        return None
    tree = task.octree()

    def probe_at(k, point):
        cached = probes.get((k, task.light_key))
        if cached is not None and np.array_equal(cached[0], point):
            return cached[1]
        maps = _render_probe(scene, rig, point, probe, summary, should_cancel)
        probes[(k, task.light_key)] = (np.array(point), maps)
        return maps

    anc = rt.decode_maps(task.ancestor.exr)
    ref = warp.RefCube(np.asarray(task.ancestor.centre), anc.gi.astype(np.float32), anc.depth)
    level = task.gi_level if task.gi_level is not None else float(np.mean(np.abs(ref.gi)))
    own = probe_at(task.key, centre)
    error = skipping.split_error(ref, centre, own.gi, own.depth, level)
    # Once this node is skipped the ancestor serves its children's space too: look at them.
    children = oct.children_keys(task.key) if task.level < tree.depth else []
    for child in children:
        if error > task.split_tolerance:
            break
        point, _ = capture_point(scene, tree, child)
        if point is not None:
            seen = probe_at(child, point)
            error = max(error, skipping.split_error(ref, point, seen.gi, seen.depth, level))
    if error > task.split_tolerance:
        return None
    why = (f"node {task.ancestor.key} predicts its GI{' and its children' if children else ''}"
           f" within {error:.1%} (tolerance {task.split_tolerance:.0%})")
    return rt.NOT_NEEDED, float(error), why


def _report(progress, summary: BakeSummary, keys, key, status, seconds, started):
    if progress is None:
        return
    done = summary.baked + summary.already + summary.skipped + summary.failed
    mean = (sum(summary.node_seconds) / len(summary.node_seconds)) if summary.node_seconds else 0.0
    progress({"i": done, "n": len(keys), "key": key, "level": oct.key_level(key),
              "status": status, "seconds": seconds, "eta": mean * (len(keys) - done),
              "elapsed": time.perf_counter() - started})


# -- lights and export -----------------------------------------------------------------------

def light_params(obj) -> dict:
    """A light object's parameters in Blender units (W, W/m^2 for suns, metres, radians)."""
    light = obj.data
    params = {
        "type": light.type,
        "location": list(obj.matrix_world.translation),
        "rotation": list(obj.matrix_world.to_euler()),
        "color": list(light.color),
        "energy": float(light.energy),
        "on": not obj.hide_render,
    }
    # glTF's punctual lights have no area light: the viewer needs the shape from here.
    for attr in ("shape", "size", "size_y", "spot_size", "spot_blend", "angle"):
        if hasattr(light, attr):
            value = getattr(light, attr)
            params[attr] = value if isinstance(value, str) else float(value)
    return params


def _update(scene) -> None:
    """Bring matrix_world up to date after location/rotation changes (it lags until then)."""
    layer = _view_layer(scene)
    layer.update()


def dynamic_light_state(scene) -> dict:
    """Parameters of the lights marked dynamic: the input of the light key."""
    _update(scene)
    return {obj.name: light_params(obj) for obj in scene.objects
            if obj.type == "LIGHT" and obj.get(DYNAMIC_PROP)}


def static_lights(scene) -> dict:
    """Parameters of the other lights (fixed for the store's life), for the viewer."""
    _update(scene)
    return {obj.name: light_params(obj) for obj in scene.objects
            if obj.type == "LIGHT" and not obj.get(DYNAMIC_PROP)}


def apply_light_state(scene, state: dict) -> None:
    """Set the dynamic lights' parameters (as dynamic_light_state gives them) on the scene.

    Unknown light names are a KeyError; parameters not given keep their values.
    """
    for name, params in state.items():
        obj = scene.objects.get(name)
        if obj is None or obj.type != "LIGHT":
            raise KeyError(f"no light named {name!r} in the scene")
        light = obj.data
        if "location" in params:
            obj.location = params["location"]
        if "rotation" in params:
            obj.rotation_euler = params["rotation"]
        if "color" in params:
            light.color = params["color"]
        if "energy" in params:
            light.energy = params["energy"]
        if "on" in params:
            obj.hide_render = not params["on"]
        for attr in ("size", "size_y", "spot_size", "spot_blend", "angle"):
            if attr in params and hasattr(light, attr):
                setattr(light, attr, params[attr])
    _update(scene)


def export_gltf(store_root, scene=None) -> Path:
    """Export the scene with Blender's bundled glTF exporter (lights included) to scene.glb."""
    path = Path(store_root) / GLTF_NAME
    with atomic_path(path) as tmp:
        glb = tmp.with_suffix(".glb")  # the exporter insists on the extension
        bpy.ops.export_scene.gltf(filepath=str(glb), export_format="GLB", export_lights=True,
                                  export_cameras=True, export_apply=True, use_selection=False)
        glb.replace(tmp)
    return path
