"""Face renders with Cycles: the scene set up for cube faces, and put back as it was.

The runner changes the scene's render settings, camera and passes only inside
:func:`render_setup`, which restores every value it touched when rendering ends or fails.
Inside it, :func:`render_node` renders the six faces of one capture point, skipping faces that
see nothing (:func:`face_sees_nothing`).

What a GI map holds: the viewer renders the direct light of the lamp objects itself, so a face's
GI is Cycles' Diffuse Indirect plus, where the scene has them, the Diffuse Direct light of the
sources the viewer cannot render: the world (an HDRI or sky through the windows) and emissive
surfaces (:func:`unrendered_sources`). That direct part comes from a second render of the face
with the lamps hidden and no bounce (cheap); scenes lit by lamps alone never pay for it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import shutil
import time
from pathlib import Path
from typing import Callable, NamedTuple

import bpy
import numpy as np
import OpenEXR

from ..core import bases, cube
from ..core.exr import CubeMaps
from ..core.settings import BakeSettings
from ..core.tolerances import CYCLES_BACKGROUND_DEPTH
from ..core import tempdirs
from . import compat, device
from .lights import dynamic_light_state
from .scene_query import scene_diagonal, view_layer_of


class Cancelled(Exception):
    """Raised inside the runner when the caller asked to stop; finished nodes stay valid."""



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
             (view_layer, "use_pass_diffuse_indirect"), (view_layer, "use_pass_diffuse_direct"),
             (view_layer, "use_pass_z"), (view_layer.cycles, "denoising_store_passes")]
    return [(o, a) for o, a in pairs if hasattr(o, a)]


@contextlib.contextmanager
def restored(targets):
    """Restore the (owner, attribute) pairs ``targets`` on exit, whatever happened, in order."""
    saved = [(o, a, getattr(o, a)) for o, a in targets]
    try:
        yield
    finally:
        # media_type must come back before file_format (Blender 5.0 checks the pair).
        for owner, attr, value in saved:
            with contextlib.suppress(AttributeError, TypeError, ValueError, ReferenceError):
                if getattr(owner, attr) != value:
                    setattr(owner, attr, value)


def saved_state(scene, view_layer):
    """Restore every setting in _settings_targets on exit, whatever happened."""
    return restored(_settings_targets(scene, view_layer))


#: The denoise compositor (compat.DenoiseCompositor) of the render_setup in progress, per scene
#: name.
_DENOISERS: dict = {}
#: Per scene name, while render_setup runs: whether faces get the direct light of the world and
#: emissive surfaces added (unrendered_sources found some).
_ADD_DIRECT: dict = {}


def _lit(color, strength=1.0) -> bool:
    return strength > 0 and any(float(c) > 0 for c in tuple(color)[:3])


def _socket_lit(node, color: str, strength: str) -> bool:
    c, s = node.inputs.get(color), node.inputs.get(strength)
    if c is None or s is None:
        return True  # a node this does not know: assume it emits
    return (c.is_linked or s.is_linked) or _lit(c.default_value, float(s.default_value))


def _world_emits(scene) -> bool:
    world = scene.world
    if world is None:
        return False
    tree = world.node_tree
    if tree is None:
        return _lit(world.color)
    out = next((n for n in tree.nodes if n.type == "OUTPUT_WORLD" and n.is_active_output), None)
    if out is None or not out.inputs["Surface"].is_linked:
        return False
    shader = out.inputs["Surface"].links[0].from_node
    if shader.type == "BACKGROUND":
        return _socket_lit(shader, "Color", "Strength")
    return True  # a mix of shaders or a group: assume it emits


def _material_emits(mat) -> bool:
    if mat.node_tree is None:
        return False
    for node in mat.node_tree.nodes:
        if node.type == "EMISSION" and _socket_lit(node, "Color", "Strength"):
            return True
        if node.type == "BSDF_PRINCIPLED" and _socket_lit(node, "Emission Color",
                                                          "Emission Strength"):
            return True
    return False


def unrendered_sources(scene) -> list[str]:
    """Light sources of the scene the viewer does not render itself: "world", and the names
    of emissive materials on visible meshes (their direct light goes into the GI maps)."""
    found = ["world"] if _world_emits(scene) else []
    mats = {slot.material for o in scene.objects if o.type == "MESH" and o.visible_get()
            for slot in o.material_slots if slot.material is not None}
    return found + sorted(m.name for m in mats if _material_emits(m))


class FaceCamera(NamedTuple):
    """What render_setup made for face renders: the camera object, the folder its frames are
    written to, the view layer's name. ``render_node(scene, *face_camera, ...)``."""

    camera: object
    folder: Path
    layer: str


@contextlib.contextmanager
def render_setup(scene, settings: BakeSettings):
    """Configure Cycles for face renders; yield the FaceCamera that renders them.

    :func:`configure` switches between settings inside it (full renders and probe cubes).
    """
    view_layer = view_layer_of(scene)
    tmpdir = tempdirs.new("faces")
    cam_data = bpy.data.cameras.new("gimap_face_camera")
    cam = bpy.data.objects.new("gimap_face_camera", cam_data)
    denoiser = None
    with saved_state(scene, view_layer):
        try:
            scene.collection.objects.link(cam)
            cam_data.type = "PERSP"
            cam_data.sensor_fit = "HORIZONTAL"
            cam_data.angle = math.pi / 2
            diag = scene_diagonal(scene)
            cam_data.clip_start = max(1e-6, 1e-6 * diag)
            cam_data.clip_end = max(1e3, 1e3 * diag)
            r, c = scene.render, scene.cycles
            r.engine = "CYCLES"
            c.device = device.RENDER_DEVICE
            r.resolution_percentage = 100
            r.pixel_aspect_x = r.pixel_aspect_y = 1.0
            r.use_border = False
            r.use_persistent_data = True
            r.use_single_layer = True
            r.use_motion_blur = False
            r.use_multiview = False
            im = r.image_settings
            compat.set_file_format(im, "OPEN_EXR_MULTILAYER")
            im.color_depth = "32"
            im.exr_codec = "NONE"
            c.use_denoising = False
            c.filter_width = 1.0
            view_layer.use_pass_diffuse_indirect = True
            view_layer.use_pass_z = True
            # The denoiser's guides (compat.DenoiseCompositor): Cycles' denoising albedo and
            # normal passes.
            view_layer.cycles.denoising_store_passes = True
            # Before the compositor: its render layer node has a socket per pass that is on.
            _ADD_DIRECT[scene.name] = bool(unrendered_sources(scene))
            view_layer.use_pass_diffuse_direct = _ADD_DIRECT[scene.name]
            denoiser = compat.DenoiseCompositor(scene, view_layer, "Diffuse Indirect")
            _DENOISERS[scene.name] = denoiser
            configure(scene, settings)
            scene.camera = cam
            r.filepath = str(tmpdir / "face.exr")
            yield FaceCamera(cam, tmpdir, view_layer.name)
        finally:
            _DENOISERS.pop(scene.name, None)
            _ADD_DIRECT.pop(scene.name, None)
            scene.camera = None
            bpy.data.objects.remove(cam)
            bpy.data.cameras.remove(cam_data)
            if denoiser is not None:
                denoiser.remove()
            shutil.rmtree(tmpdir, ignore_errors=True)


def configure(scene, settings: BakeSettings) -> None:
    """Set what differs between renders (resolution, sampling, passes, denoising); only inside
    render_setup, which restores all of it."""
    r, c = scene.render, scene.cycles
    r.resolution_x = r.resolution_y = settings.resolution
    c.samples = settings.samples
    c.use_adaptive_sampling = settings.noise_threshold > 0
    if settings.noise_threshold > 0:
        c.adaptive_threshold = settings.noise_threshold
    c.max_bounces = settings.max_bounces
    # The glossy part is the radiance the node sees (the Combined pass), the reflection probe of
    # glossy surfaces in the viewer; Cycles' own denoiser cleans the Combined pass.
    c.use_denoising = settings.glossy and settings.denoise
    _DENOISERS[scene.name].use(settings.denoise)


# -- one node --------------------------------------------------------------------------------

def _read_face(path: Path, layer: str, settings: BakeSettings, light_pass="Diffuse Indirect"):
    exr = OpenEXR.File(str(path), separate_channels=True)
    channels = {}
    for part in exr.parts:
        channels.update({name: ch.pixels for name, ch in part.channels.items()})
    gi = np.stack(compat.pass_channels(channels, layer, light_pass, "RGB"), axis=-1)
    if settings.denoise and gi.any():
        # (A face with no light at all stays black: with its guides, the denoiser makes up a
        # little light from the albedo and normals alone, 0.013 in a Cornell box lit by nothing.)
        gi = np.stack([channels[f"Composite.Combined.{c}"] for c in "RGB"], axis=-1)
    depth = channels[f"{layer}.Depth.Z"].astype(np.float32)
    depth[depth >= CYCLES_BACKGROUND_DEPTH] = np.inf
    glossy = None
    if settings.glossy:
        glossy = np.stack([channels[f"{layer}.Combined.{c}"] for c in "RGB"], axis=-1)
        glossy = np.maximum(np.nan_to_num(glossy, nan=0.0, posinf=0.0), 0.0).astype(np.float32)
    if light_pass != "Combined":
        gi = _no_light_on_the_sky(depth, gi)
    return gi, depth, glossy


def _no_light_on_the_sky(depth, light):
    """Texels whose depth is background (+inf) carry no light.

    Cycles' light passes are means over the samples that hit a surface (measured: a floor's
    edge texel at 85% coverage has the full floor's light, not 85% of it), so a texel that is
    mostly sky beside a thin bar carries the bar's light while its depth says "nothing here";
    zeroed, it can never be taken for a surface's light. Partly covered texels with a finite
    depth keep their (already per-surface) light."""
    return np.where(np.isinf(depth)[..., None], 0.0, light).astype(np.float32)


def render_face(scene, cam, outdir: Path, layer: str, centre, face: int,
                settings: BakeSettings, light_pass: str = "Diffuse Indirect"):
    """Render one face at ``centre``; returns (gi (N, N, 3), depth (N, N), glossy or None)."""
    from mathutils import Matrix
    m = np.eye(4)
    m[:3, :3] = cube.camera_rotation(face)
    m[:3, 3] = centre
    cam.matrix_world = Matrix(m.tolist())
    bpy.ops.render.render(write_still=True, scene=scene.name)
    return _read_face(outdir / "face.exr", layer, settings, light_pass)


def render_unrendered_direct(scene, cam, outdir: Path, layer: str, centre, face: int,
                             settings: BakeSettings) -> np.ndarray:
    """The Diffuse Direct light of the world and emissive surfaces on one face (N, N, 3): the
    face rendered again with every lamp hidden and no bounce (denoised like the GI). The glossy
    part is the first render's: this one neither reads nor denoises its Combined pass."""
    lamps = [o for o in scene.objects if o.type == "LIGHT" and not o.hide_render]
    c = scene.cycles
    bounces, denoise_combined = c.max_bounces, c.use_denoising
    denoiser = _DENOISERS[scene.name]
    try:
        for o in lamps:
            o.hide_render = True
        c.max_bounces = 0
        c.use_denoising = False
        denoiser.feed("Diffuse Direct")
        direct, _, _ = render_face(scene, cam, outdir, layer, centre, face,
                                   dataclasses.replace(settings, glossy=False),
                                   light_pass="Diffuse Direct")
    finally:
        for o in lamps:
            o.hide_render = False
        c.max_bounces, c.use_denoising = bounces, denoise_combined
        denoiser.feed("Diffuse Indirect")
    return direct


def render_node(scene, cam, outdir: Path, layer: str, centre, settings: BakeSettings,
                should_cancel: Callable[[], bool] = lambda: False,
                skip_background: bool = True, carry=None) -> CubeMaps:
    """Render the six faces at ``centre`` with the camera that render_setup made.

    A face that sees nothing (:func:`face_sees_nothing`) is stored as background (GI 0, depth
    +inf) without path tracing: the Diffuse Indirect pass is 0 wherever a camera ray hits
    nothing. With ``settings.bases`` and dynamic lights in the scene, the faces are rendered
    once for ``rest`` (the dynamic lights hidden) and once per dynamic light alone
    (:func:`alone`); the maps' GI is then the bases composed for the scene's light state.
    ``carry``: (earlier maps of this capture point, names of their bases that still hold),
    taken as they are instead of rendered (a light change that moved other lights).
    """
    configure(scene, settings)
    dynamic = dynamic_light_state(scene) if settings.bases else {}
    kept, keep = carry if carry is not None and dynamic else (None, ())
    if kept is not None:  # what the earlier maps saw nothing on is background still
        empty = [bool(np.all(np.isinf(kept.depth[f]))) for f in range(6)]
    else:
        empty = [skip_background and face_sees_nothing(scene, cam, outdir, layer, centre, face,
                                                       settings) for face in range(6)]
    faces = lambda: _render_faces(scene, cam, outdir, layer, centre, settings, empty,
                                  should_cancel)
    if not dynamic:
        return faces()
    gi = {name: kept.bases[name].astype(np.float32) for name in keep}
    glossy = {name: (kept.glossy_bases or {}).get(name) for name in keep}
    depth = kept.depth if kept is not None else None
    if bases.REST not in gi:
        with hidden([scene.objects[name] for name in dynamic]):
            rest = faces()
        gi[bases.REST], glossy[bases.REST], depth = rest.gi, rest.glossy, rest.depth
    for name in sorted(set(dynamic) - set(gi)):
        maps = render_basis(scene, scene.objects[name], faces)
        gi[name], glossy[name] = maps.gi, maps.glossy
    with_glossy = settings.glossy and all(g is not None for g in glossy.values())
    return CubeMaps(bases.compose(gi, dynamic), depth,
                    bases.compose(glossy, dynamic) if with_glossy else None,
                    gi, glossy if with_glossy else None)


def _render_faces(scene, cam, outdir, layer, centre, settings, empty, should_cancel) -> CubeMaps:
    """The six faces with the emitters as the scene has them now; ``empty[face]``: that face
    sees nothing (stored as background, not rendered)."""
    n = settings.resolution
    gi, depth, glossy = [], [], []
    for face in range(6):
        if should_cancel():
            raise Cancelled()
        if empty[face]:
            g, d = np.zeros((n, n, 3), np.float32), np.full((n, n), np.inf, np.float32)
            gl = np.zeros((n, n, 3), np.float32) if settings.glossy else None
        else:
            g, d, gl = render_face(scene, cam, outdir, layer, centre, face, settings)
            if _ADD_DIRECT.get(scene.name):
                g = g + render_unrendered_direct(scene, cam, outdir, layer, centre, face,
                                                 settings)
        gi.append(g)
        depth.append(d)
        glossy.append(gl)
    return CubeMaps(np.stack(gi), np.stack(depth), np.stack(glossy) if settings.glossy else None)


@contextlib.contextmanager
def hidden(objects):
    """Hide ``objects`` from the render inside; each gets its own visibility back."""
    with restored([(o, "hide_render") for o in objects]):
        for o in objects:
            o.hide_render = True
        yield


@contextlib.contextmanager
def alone(scene, light_obj):
    """Inside, ``light_obj`` is the scene's only emitter, white: its basis. Yields the energy
    it renders at: what a render inside is divided by for the basis (unit energy).

    Every other lamp is hidden, the world is invisible to every ray (its light on surfaces
    included) and emissive materials emit nothing; all of it comes back on exit. (Alone: not
    with the rest's emitters turned down and subtracted, which would add two renders' noise.)
    The light keeps its own energy (1 where it has none): Cycles' light threshold and
    indirect clamp are absolute, so at unit energy a 300 W lamp's basis would lose its light
    samples to the threshold's roulette and escape the clamp its full render meets (measured
    on the classroom: 29 dB from the direct render, against 44 dB between two seeds)."""
    lamps = [o for o in scene.objects if o.type == "LIGHT" and o is not light_obj]
    data = light_obj.data
    color = tuple(data.color)  # a live array: restored() would save the new value
    energy = float(data.energy) if data.energy > 0 else 1.0
    # Nothing but the light emits: no world or emissive direct light to add to a face.
    add_direct = _ADD_DIRECT.get(scene.name)
    with hidden(lamps), restored([(light_obj, "hide_render"), (data, "energy")]), \
            _dark_world(scene), _no_emission(scene):
        light_obj.hide_render = False
        data.energy, data.color = energy, (1.0, 1.0, 1.0)
        if add_direct is not None:
            _ADD_DIRECT[scene.name] = False
        try:
            yield energy
        finally:
            if add_direct is not None:
                _ADD_DIRECT[scene.name] = add_direct
            data.color = color


def render_basis(scene, light_obj, render_fn) -> CubeMaps:
    """``render_fn()`` (CubeMaps) with ``light_obj`` alone, divided by the energy it rendered
    at: that light's basis (unit energy, white)."""
    with alone(scene, light_obj) as energy:
        maps = render_fn()
    return dataclasses.replace(maps, gi=maps.gi / energy,
                               glossy=maps.glossy / energy if maps.glossy is not None else None)


@contextlib.contextmanager
def _dark_world(scene):
    """Inside, the world is invisible to every ray: it lights nothing. Blender 4.2 renders a
    change of these flags only once the world is tagged for an update (measured), so it is
    tagged after setting them and after putting them back."""
    world = scene.world
    if world is None:
        yield
        return
    flags = world.cycles_visibility
    saved = {a: getattr(flags, a) for a in _WORLD_RAYS}
    try:
        for a in _WORLD_RAYS:
            setattr(flags, a, False)
        world.update_tag()
        yield
    finally:
        for a, value in saved.items():
            setattr(flags, a, value)
        world.update_tag()


#: The world's ray visibility flags alone() turns off (Cycles: the world lights nothing then).
_WORLD_RAYS = ("camera", "diffuse", "glossy", "transmission", "scatter")
#: Emission inputs by node type: the sockets alone() sets to 0 (their links taken off inside).
_EMISSION_INPUTS = {"EMISSION": ("Strength",), "BSDF_PRINCIPLED": ("Emission Strength",),
                    "PRINCIPLED_VOLUME": ("Emission Strength", "Blackbody Intensity")}


@contextlib.contextmanager
def _no_emission(scene):
    """Inside, the materials of visible meshes (and the node groups they use) emit nothing:
    each emission strength of :data:`_EMISSION_INPUTS` that is linked or not 0 is made 0 and
    unlinked (only those: a change recompiles the material's shaders). Defaults and links come
    back on exit."""
    trees = [slot.material.node_tree for o in scene.objects if o.type == "MESH"
             and o.visible_get() for slot in o.material_slots if slot.material is not None]
    seen, saved = set(), []  # saved: (tree, socket, default, [from sockets])
    try:
        while trees:
            tree = trees.pop()
            if tree is None or tree.name_full in seen:
                continue
            seen.add(tree.name_full)
            for node in tree.nodes:
                if node.type == "GROUP":
                    trees.append(node.node_tree)
                for name in _EMISSION_INPUTS.get(node.type, ()):
                    socket = node.inputs.get(name)
                    if socket is None or not (socket.is_linked or socket.default_value):
                        continue
                    saved.append((tree, socket, socket.default_value,
                                  [link.from_socket for link in socket.links]))
                    for link in list(socket.links):
                        tree.links.remove(link)
                    socket.default_value = 0.0
        yield
    finally:
        for tree, socket, default, froms in reversed(saved):
            socket.default_value = default
            for from_socket in froms:
                tree.links.new(from_socket, socket)


#: The grid of rays tried before a depth render: this many per side, at most.
COARSE_RAYS_PER_SIDE = 4


def depth_check_settings(settings: BakeSettings) -> BakeSettings:
    """One sample per pixel, no bounce, no denoising: a render that costs a camera ray per pixel."""
    return BakeSettings(resolution=settings.resolution, samples=1, noise_threshold=0.0,
                        max_bounces=0, denoise=False, glossy=False)


def face_sees_nothing(scene, cam, outdir: Path, layer: str, centre, face: int,
                      settings: BakeSettings) -> bool:
    """True when no camera ray of the face at ``centre`` hits the scene.

    A coarse grid of ray casts first, so that a face that sees anything (nearly every face
    indoors) costs a ray or two; when none of them hits, a depth render at the face's resolution
    with one sample and no bounce decides (Cycles traces the N x N camera rays in its own
    threads: as fast as the N^2 Python ray casts it replaced at 32 px, 2 times faster at 64 px,
    4.7 times at 128 px; tests/bench/results/sky_faces.md). Geometry
    thinner than a pixel can fall between samples; a full render would cover it with a fraction
    of a pixel's samples at most. Leaves Cycles configured for ``settings``.
    """
    from mathutils import Vector
    depsgraph = bpy.context.evaluated_depsgraph_get()
    origin = Vector(tuple(float(v) for v in centre))
    n = settings.resolution
    step = max(1, n // COARSE_RAYS_PER_SIDE)
    coarse = cube.pixel_directions(face, n)[step // 2::step, step // 2::step].reshape(-1, 3)
    for v in coarse:
        if scene.ray_cast(depsgraph, origin, Vector(tuple(v)))[0]:
            return False
    check = depth_check_settings(settings)
    configure(scene, check)
    try:
        _, depth, _ = render_face(scene, cam, outdir, layer, centre, face, check)
    finally:
        configure(scene, settings)
    return bool(np.all(np.isinf(depth)))


def calibrate(scene, settings: BakeSettings, centre, repeats: int = 3) -> float:
    """Seconds one face takes at these settings: the median of ``repeats`` face renders after
    a first one (which also builds the scene's BVH, which persistent data keeps for the rest of
    a bake). One timed render alone is at the mercy of whatever else the machine does."""
    with render_setup(scene, settings) as (cam, outdir, layer):
        render_face(scene, cam, outdir, layer, centre, 0, settings)
        times = []
        for face in range(1, 1 + repeats):
            t0 = time.perf_counter()
            render_face(scene, cam, outdir, layer, centre, face % 6, settings)
            times.append(time.perf_counter() - t0)
        return float(np.median(times))
