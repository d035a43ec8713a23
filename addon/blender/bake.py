"""The Cycles bake runner: six faces per node rendered at the node's capture point, into the store.

One function, :func:`bake`, serves the CLI (both doors), the add-on's operator and the farm's
render workers. It changes the scene's render settings, camera and passes only inside
:func:`render_setup`, which restores every value it touched when baking ends or fails.
"""

from __future__ import annotations

import contextlib
import math
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import bpy
import numpy as np
import OpenEXR

from ..core import cube, octree as oct, planning
from ..core.exr import CubeMaps
from ..core.settings import BakeSettings
from ..core.store import GLTF_NAME, Store
from ..core.atomic import atomic_path
from ..core.tolerances import CYCLES_BACKGROUND_DEPTH, VALIDITY_RAYS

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

    @property
    def ok(self) -> bool:
        return not self.failed and not self.cancelled

    def as_dict(self) -> dict:
        mean = sum(self.node_seconds) / len(self.node_seconds) if self.node_seconds else 0.0
        return {"planned": self.planned, "baked": self.baked, "already_baked": self.already,
                "skipped": self.skipped, "failed": self.failed, "cancelled": self.cancelled,
                "seconds": round(self.seconds, 3), "seconds_per_node": round(mean, 3),
                "sanitised_values": self.sanitised, "errors": self.errors}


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


@contextlib.contextmanager
def render_setup(scene, settings: BakeSettings):
    """Configure Cycles for face renders; yield (camera object, output folder, view layer name)."""
    view_layer = bpy.context.view_layer if bpy.context.scene == scene else scene.view_layers[0]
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
            c.device = "CPU"
            r.resolution_x = r.resolution_y = settings.resolution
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
            c.samples = settings.samples
            c.use_adaptive_sampling = settings.noise_threshold > 0
            if settings.noise_threshold > 0:
                c.adaptive_threshold = settings.noise_threshold
            c.max_bounces = settings.max_bounces
            c.use_denoising = False
            c.filter_width = 1.0
            view_layer.use_pass_diffuse_indirect = True
            view_layer.use_pass_glossy_indirect = settings.glossy
            view_layer.use_pass_z = True
            view_layer.use_pass_normal = settings.denoise
            if settings.denoise:
                tree = _denoise_tree(scene, view_layer)
                scene.compositing_node_group = tree
                r.use_compositing = True
            else:
                scene.compositing_node_group = None
            scene.camera = cam
            r.filepath = str(tmpdir / "face.exr")
            yield cam, tmpdir, view_layer.name
        finally:
            scene.camera = None
            bpy.data.objects.remove(cam)
            bpy.data.cameras.remove(cam_data)
            if tree is not None:
                bpy.data.node_groups.remove(tree)
            shutil.rmtree(tmpdir, ignore_errors=True)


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
                should_cancel: Callable[[], bool] = lambda: False) -> CubeMaps:
    """Render the six faces at ``centre`` with the camera that render_setup made."""
    gi, depth, glossy = [], [], []
    for face in range(6):
        if should_cancel():
            raise Cancelled()
        g, d, gl = render_face(scene, cam, outdir, layer, centre, face, settings)
        gi.append(g)
        depth.append(d)
        glossy.append(gl)
    return CubeMaps(np.stack(gi), np.stack(depth), np.stack(glossy) if settings.glossy else None)


def calibrate(scene, settings: BakeSettings, centre) -> float:
    """Seconds one face takes at these settings (the second of two renders: the first also
    builds the scene's BVH, which persistent data keeps for the rest of a bake)."""
    with render_setup(scene, settings) as (cam, outdir, layer):
        render_face(scene, cam, outdir, layer, centre, 0, settings)
        t0 = time.perf_counter()
        render_face(scene, cam, outdir, layer, centre, 1, settings)
        return time.perf_counter() - t0


# -- validity --------------------------------------------------------------------------------

def backface_ratios(scene, points, n_rays: int = VALIDITY_RAYS) -> np.ndarray:
    """Share of rays from each point that hit a back face (scene.ray_cast), (n,) float64."""
    from mathutils import Vector
    depsgraph = bpy.context.evaluated_depsgraph_get()
    dirs = planning.sphere_directions(n_rays)
    hit = np.zeros((len(points), n_rays), dtype=bool)
    back = np.zeros_like(hit)
    # scene.ray_cast takes one ray per call; there is no batched form in the Python API.
    for i, p in enumerate(points):
        origin = Vector(tuple(p))
        for j, d in enumerate(dirs):
            ok, _, normal, *_ = scene.ray_cast(depsgraph, origin, Vector(tuple(d)))
            hit[i, j] = ok
            back[i, j] = ok and normal.dot(Vector(tuple(d))) > 0
    return planning.backface_ratio(hit, back)


# -- the runner ------------------------------------------------------------------------------

ProgressFn = Callable[[dict], None]


def bake(scene, store: Store, keys: Iterable[int], settings: BakeSettings, light: str,
         progress: ProgressFn | None = None, should_cancel: Callable[[], bool] = lambda: False,
         check_validity: bool = True) -> BakeSummary:
    """Bake ``keys`` (coarse to fine) for light key ``light`` into ``store``.

    Nodes already baked with the same settings and light key are not rendered again; nodes
    whose centre is inside solid geometry are marked skipped-invalid. ``progress`` gets a dict
    per node (i, n, key, level, status, seconds, eta); ``should_cancel`` is polled between faces.
    """
    keys = [int(k) for k in keys]
    summary = BakeSummary(planned=len(keys))
    started = time.perf_counter()
    tree = store.tree
    store.add_nodes(keys)
    store.put_settings(settings)
    if check_validity:
        fresh = [k for k in keys if store.node(k).skip is None and not store.is_baked(k, light)]
        if fresh:
            ratios = backface_ratios(scene, np.array([tree.node_centre(k) for k in fresh]))
            for k, ratio in zip(fresh, ratios):
                if planning.is_invalid(ratio):
                    store.mark_skipped(k, "invalid", f"{ratio:.0%} of rays hit back faces")
    todo = []
    for k in keys:
        node = store.node(k)
        if node.skip:
            summary.skipped += 1
            _report(progress, summary, keys, k, "skipped", 0.0, started)
        elif store.is_baked(k, light, settings.hash):
            summary.already += 1
            _report(progress, summary, keys, k, "already baked", 0.0, started)
        else:
            todo.append(k)
    if todo:
        with render_setup(scene, settings) as (cam, outdir, layer):
            for k in todo:
                t0 = time.perf_counter()
                try:
                    maps = render_node(scene, cam, outdir, layer, store.node_centre(k), settings,
                                       should_cancel)
                    seconds = time.perf_counter() - t0
                    report = store.write_map(k, light, maps, settings, seconds)
                except Cancelled:
                    summary.cancelled = True
                    break
                except (RuntimeError, OSError, ValueError, KeyError) as err:
                    summary.failed += 1
                    summary.errors[str(k)] = str(err)
                    store.set_status(k, light, "failed", error=str(err))
                    _report(progress, summary, keys, k, "failed", time.perf_counter() - t0, started)
                    continue
                summary.baked += 1
                summary.node_seconds.append(seconds)
                summary.sanitised += report.total
                _report(progress, summary, keys, k, "baked", seconds, started)
    summary.seconds = time.perf_counter() - started
    return summary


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


def dynamic_light_state(scene) -> dict:
    """Parameters of the lights marked dynamic: the input of the light key."""
    return {obj.name: light_params(obj) for obj in scene.objects
            if obj.type == "LIGHT" and obj.get(DYNAMIC_PROP)}


def static_lights(scene) -> dict:
    """Parameters of the other lights (fixed for the store's life), for the viewer."""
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


def export_gltf(store_root, scene=None) -> Path:
    """Export the scene with Blender's bundled glTF exporter (lights included) to scene.glb."""
    path = Path(store_root) / GLTF_NAME
    with atomic_path(path) as tmp:
        glb = tmp.with_suffix(".glb")  # the exporter insists on the extension
        bpy.ops.export_scene.gltf(filepath=str(glb), export_format="GLB", export_lights=True,
                                  export_cameras=True, export_apply=True, use_selection=False)
        glb.replace(tmp)
    return path
