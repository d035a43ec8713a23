"""Scene pieces the tests and benchmarks add with bpy: a box object, a sky coloured by direction."""

from __future__ import annotations


def box_object(name: str, lo, hi, hide_viewport=False, hide_render=False):
    """A mesh box from ``lo`` to ``hi`` (world space, axis-aligned) linked to the scene."""
    import bpy
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], [],
                     [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4),
                      (1, 5, 7, 3)])
    box = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(box)
    box.location = tuple((a + b) / 2 for a, b in zip(lo, hi))
    box.scale = tuple((b - a) / 2 for a, b in zip(lo, hi))
    box.hide_viewport, box.hide_render = hide_viewport, hide_render
    return box


def direction_world(scene, strength: float = 1.0) -> None:
    """A world whose colour is the positive part of the view direction, times ``strength``:
    +X red, +Y green, +Z blue (Blender world axes)."""
    tree = scene.world.node_tree
    bg = next(n for n in tree.nodes if n.type == "BACKGROUND")
    coords = tree.nodes.new("ShaderNodeTexCoord")
    split = tree.nodes.new("ShaderNodeSeparateXYZ")
    rgb = tree.nodes.new("ShaderNodeCombineColor")
    tree.links.new(coords.outputs["Generated"], split.inputs[0])
    for axis, channel in zip("XYZ", ("Red", "Green", "Blue")):
        clamp = tree.nodes.new("ShaderNodeMath")
        clamp.operation = "MAXIMUM"
        clamp.inputs[1].default_value = 0.0
        tree.links.new(split.outputs[axis], clamp.inputs[0])
        tree.links.new(clamp.outputs[0], rgb.inputs[channel])
    tree.links.new(rgb.outputs[0], bg.inputs["Color"])
    bg.inputs["Strength"].default_value = strength
