"""Scene pieces the tests and benchmarks add with bpy: a box object, a sky coloured by direction,
a black sky with a bright band, a floor under a sky."""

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


def band_sky(scene, low: float, high: float, strength: float) -> None:
    """A black world with a bright band all round: the directions whose z (Blender's up) is
    between ``low`` and ``high``."""
    tree = scene.world.node_tree
    bg = next(n for n in tree.nodes if n.type == "BACKGROUND")
    split = tree.nodes.new("ShaderNodeSeparateXYZ")
    tree.links.new(tree.nodes.new("ShaderNodeTexCoord").outputs["Generated"], split.inputs[0])
    above, below = tree.nodes.new("ShaderNodeMath"), tree.nodes.new("ShaderNodeMath")
    above.operation, below.operation = "GREATER_THAN", "LESS_THAN"
    above.inputs[1].default_value, below.inputs[1].default_value = low, high
    both = tree.nodes.new("ShaderNodeMath")
    both.operation = "MULTIPLY"
    for node in (above, below):
        tree.links.new(split.outputs["Z"], node.inputs[0])
    tree.links.new(above.outputs[0], both.inputs[0])
    tree.links.new(below.outputs[0], both.inputs[1])
    tree.links.new(both.outputs[0], bg.inputs["Strength"])
    bg.inputs["Color"].default_value = (strength, strength, strength, 1.0)


def floor_under(world_strength, lamp=False, emissive=False, edge=20.0):
    """A white floor from -20 m to ``edge`` in x (20 m in y) under a uniform world of the given
    radiance."""
    import bpy
    from addon.blender import scenes
    scenes.reset()
    scene = bpy.context.scene
    scenes.cycles_defaults(scene)
    white = scenes.material("white", (0.8, 0.8, 0.8))
    scenes.box("floor", (-20, -20, -0.1), (edge, 20, 0.0), white)
    if scene.world.node_tree is None:  # Blender before 5.0 makes the node tree on request
        scene.world.use_nodes = True
    bg = next(n for n in scene.world.node_tree.nodes if n.type == "BACKGROUND")
    bg.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    bg.inputs["Strength"].default_value = world_strength
    if lamp:
        scenes.area_light("lamp", (0.0, 0.0, 3.0), 1.0, 500.0, dynamic=False)
    if emissive:
        glow = bpy.data.materials.new("glow")
        if glow.node_tree is None:  # Blender before 5.0 makes the node tree on request
            glow.use_nodes = True
        tree = glow.node_tree
        bsdf = next(n for n in tree.nodes if n.type == "BSDF_PRINCIPLED")
        bsdf.inputs["Emission Color"].default_value = (1.0, 1.0, 1.0, 1.0)
        bsdf.inputs["Emission Strength"].default_value = 5.0
        scenes.box("glow", (-0.5, 3.0, 0.0), (0.5, 3.2, 1.0), glow)
    return scene
