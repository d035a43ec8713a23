"""What differs between the Blenders the extension supports (4.2 LTS, 4.5 LTS and 5.0).

Every difference is found by a feature check (does this property, socket or channel exist?),
never by a version number, so the rest of the code calls these functions and a later Blender
that keeps either form takes the right path by itself:

- **Image formats.** 5.0 added ``ImageFormatSettings.media_type`` and checks ``file_format``
  against it (multilayer EXR is a ``MULTI_LAYER_IMAGE``); 4.x has no such property.
- **Pass names.** 5.0 names a render pass in full on the Render Layers node and in a multilayer
  EXR ("Diffuse Indirect"); 4.x uses short names ("DiffInd").
- **The compositor.** 5.0 composites through a node group set as
  ``Scene.compositing_node_group``, which ends in a Group Output; 4.x through the scene's own
  tree (``Scene.use_nodes``, ``Scene.node_tree``), which ends in its active Composite node.
  :func:`denoise_compositor` gives the bake one compositor of either kind and leaves the
  artist's own as it was.
"""

from __future__ import annotations

import contextlib

import bpy

#: The short names Blender 4.x gives the passes this add-on reads (5.0 spells them out).
_SHORT_PASS_NAMES = {"Diffuse Indirect": "DiffInd", "Diffuse Direct": "DiffDir"}


def has_property(owner, name: str) -> bool:
    """Whether the RNA struct ``owner`` has the property ``name`` (no attribute access: a
    deprecated property would warn)."""
    return name in owner.bl_rna.properties


def set_file_format(image_settings, file_format: str) -> None:
    """Set an image format, with the media type Blender 5.0 checks it against first."""
    if has_property(image_settings, "media_type"):
        image_settings.media_type = ("MULTI_LAYER_IMAGE" if file_format == "OPEN_EXR_MULTILAYER"
                                     else "IMAGE")
    image_settings.file_format = file_format


def pass_socket(render_layers_node, pass_name: str):
    """The output socket of a Render Layers node for ``pass_name`` (its full, 5.0 name)."""
    outputs = render_layers_node.outputs
    socket = outputs.get(pass_name) or outputs.get(_SHORT_PASS_NAMES.get(pass_name, pass_name))
    if socket is None:
        raise KeyError(f"the render layer has no {pass_name!r} output (is the pass on?)")
    return socket


def pass_channels(channels: dict, layer: str, pass_name: str, suffixes: str) -> list:
    """The channels ``layer.pass.X`` (X in ``suffixes``) of a multilayer EXR read into
    ``channels`` (name -> pixels), under the pass's full or short name."""
    for name in (pass_name, _SHORT_PASS_NAMES.get(pass_name, pass_name)):
        if f"{layer}.{name}.{suffixes[0]}" in channels:
            return [channels[f"{layer}.{name}.{s}"] for s in suffixes]
    raise KeyError(f"the render has no {layer}.{pass_name} pass")


class _GroupCompositor:
    """Blender 5.0: a compositor node group of our own, swapped in as the scene's."""

    def __init__(self, scene):
        self.scene = scene
        self.tree = bpy.data.node_groups.new("gimap_denoise", "CompositorNodeTree")
        self.tree.interface.new_socket("Image", in_out="OUTPUT", socket_type="NodeSocketColor")
        self.output = self.tree.nodes.new("NodeGroupOutput").inputs[0]

    def new(self, kind: str):
        return self.tree.nodes.new(kind)  # removed with the group

    def use(self, on: bool) -> None:
        self.scene.compositing_node_group = self.tree if on else None
        if on:
            self.scene.render.use_compositing = True

    def remove(self) -> None:
        # The scene's own group comes back with the render settings (render.saved_state).
        if self.scene.compositing_node_group == self.tree:
            self.scene.compositing_node_group = None
        bpy.data.node_groups.remove(self.tree)


class _SceneTreeCompositor:
    """Blender 4.x: our nodes added to the scene's own tree, the artist's muted meanwhile (a
    muted output node writes nothing) and our Composite node the active output; on removal our
    nodes go and every mute flag, the active node and ``use_nodes`` come back."""

    def __init__(self, scene):
        self.scene = scene
        self.used_nodes = scene.use_nodes
        scene.use_nodes = True  # makes the scene's tree where it had none
        self.tree = scene.node_tree
        self.active = self.tree.nodes.active
        self.muted = {node.name: node.mute for node in self.tree.nodes}
        for node in self.tree.nodes:
            node.mute = True
        self.ours = []
        composite = self.new("CompositorNodeComposite")
        self.tree.nodes.active = composite
        self.output = composite.inputs["Image"]

    def new(self, kind: str):
        node = self.tree.nodes.new(kind)
        self.ours.append(node)
        return node

    def use(self, on: bool) -> None:
        self.scene.use_nodes = on
        if on:
            self.scene.render.use_compositing = True

    def remove(self) -> None:
        for node in self.ours:
            self.tree.nodes.remove(node)
        for node in self.tree.nodes:
            if node.name in self.muted:
                node.mute = self.muted[node.name]
        self.tree.nodes.active = self.active
        self.scene.use_nodes = self.used_nodes


class DenoiseCompositor:
    """OpenImageDenoise on one pass of a view layer to the composite output: Cycles' own
    denoiser only touches the Combined pass, so a light pass needs its own Denoise node.
    :meth:`feed` picks the pass, :meth:`use` turns compositing on or off between renders.

    Its guides are Cycles' denoising albedo and normal of what each pixel sees
    (``view_layer.cycles.denoising_store_passes``, which render.render_setup turns on), as
    Cycles' own denoiser has them for the Combined pass: the denoiser then keeps the edges of
    surfaces. With the colour alone it smoothed a 64-sample face flat: the classroom's chairs,
    beams and ceiling fixtures were gone from its GI maps, and the viewer's frame scored SSIM
    0.832 against Cycles where the guided maps give 0.841 (tests/bench/results/classroom.md).
    Against 1024 samples, a classroom face's mean error went from 8.5% to 7.9%. Blender drops a
    Normal input that comes without an Albedo, and takes a constant white albedo (an RGB node)
    for none.
    """

    def __init__(self, scene, view_layer, pass_name: str):
        if has_property(scene, "compositing_node_group"):
            self._impl = _GroupCompositor(scene)
        else:
            self._impl = _SceneTreeCompositor(scene)
        try:
            self._build(scene, view_layer, pass_name)
        except Exception:
            self._impl.remove()  # the artist's compositor as it was, even when this fails
            raise

    def _build(self, scene, view_layer, pass_name: str) -> None:
        tree, new = self._impl.tree, self._impl.new
        self.layers = new("CompositorNodeRLayers")
        self.layers.scene = scene
        self.layers.layer = view_layer.name
        self.denoise = new("CompositorNodeDenoise")
        tree.links.new(self.denoise.outputs[0], self._impl.output)
        for guide in ("Albedo", "Normal"):
            tree.links.new(pass_socket(self.layers, f"Denoising {guide}"),
                           self.denoise.inputs[guide])
        self.feed(pass_name)

    def feed(self, pass_name: str) -> None:
        """Denoise ``pass_name`` of the view layer (it must be on)."""
        self._impl.tree.links.new(pass_socket(self.layers, pass_name),
                                  self.denoise.inputs["Image"])

    def use(self, on: bool) -> None:
        self._impl.use(on)

    def remove(self) -> None:
        self._impl.remove()


@contextlib.contextmanager
def denoise_compositor(scene, view_layer, pass_name: str = "Diffuse Indirect"):
    """A :class:`DenoiseCompositor` for the renders inside; the scene's compositor as it was on
    exit, whatever happened."""
    compositor = DenoiseCompositor(scene, view_layer, pass_name)
    try:
        yield compositor
    finally:
        compositor.remove()


def exit_process(code: int) -> None:
    """End a process that imported the bpy module, without the module's C++ exit handlers.

    The bpy 4.2 module frees its space types in a C++ exit handler that runs after Python has
    finalised; a Python class still registered on one (the glTF exporter leaves one after an
    export) is then freed through the Python C API with no interpreter: SIGSEGV, exit status
    139, after a bake that completed. No feature check sees it coming, and leaving through
    ``os._exit`` once stdout and stderr are flushed is right in every version: the caller has
    closed its files and temporary folders by then, and Blender's own temporary folder is a
    private one that the caller removes (addon/core/tempdirs.py).
    """
    import os
    import sys
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
