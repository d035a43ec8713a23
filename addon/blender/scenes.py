"""Scene generators: the demo apartment and a Cornell box for tests, built with bmesh and saved.

Walls are solid boxes (outward normals), so capture points inside a wall see back faces and are
rightly skipped. The dynamic light carries the custom property lights.DYNAMIC_PROP.
"""

from __future__ import annotations

import math
from pathlib import Path

import bpy  # first: bmesh and mathutils exist only once bpy is imported
import bmesh

from .lights import DYNAMIC_PROP


def reset() -> None:
    """Empty the current file (factory settings, no default objects)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)


def material(name: str, color, roughness: float = 0.8, metallic: float = 0.0):
    """A Principled BSDF material (reused by name)."""
    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    mat.diffuse_color = (*color, 1.0)
    if mat.node_tree is None:
        mat.use_nodes = True
    bsdf = mat.node_tree.nodes.get("Principled BSDF")
    bsdf.inputs["Base Color"].default_value = (*color, 1.0)
    bsdf.inputs["Roughness"].default_value = roughness
    bsdf.inputs["Metallic"].default_value = metallic
    return mat


def box(name: str, lo, hi, mat, collection=None):
    """An axis-aligned solid box from corner ``lo`` to corner ``hi`` (world space, outward normals)."""
    mesh = bpy.data.meshes.new(name)
    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=1.0)
    for v in bm.verts:
        v.co = [l + (c + 0.5) * (h - l) for c, l, h in zip(v.co, lo, hi)]
    bm.to_mesh(mesh)
    bm.free()
    mesh.materials.append(mat)
    obj = bpy.data.objects.new(name, mesh)
    (collection or bpy.context.scene.collection).objects.link(obj)
    return obj


def wall_x(name, x0, x1, y, thickness, height, mat, openings=()):
    """A wall along x from x0 to x1 centred on y, with openings (start, end, bottom, top)."""
    _wall(name, 0, x0, x1, y, thickness, height, mat, openings)


def wall_y(name, y0, y1, x, thickness, height, mat, openings=()):
    """A wall along y from y0 to y1 centred on x, with openings (start, end, bottom, top)."""
    _wall(name, 1, y0, y1, x, thickness, height, mat, openings)


def _wall(name, axis, a0, a1, c, t, height, mat, openings):
    def piece(i, s0, s1, z0, z1):
        if s1 - s0 <= 1e-6 or z1 - z0 <= 1e-6:
            return
        lo = [0.0, 0.0, z0]
        hi = [0.0, 0.0, z1]
        lo[axis], hi[axis] = s0, s1
        lo[1 - axis], hi[1 - axis] = c - t / 2, c + t / 2
        box(f"{name}.{i}", lo, hi, mat)

    cursor, i = a0, 0
    for s0, s1, z0, z1 in sorted(openings):
        piece(i, cursor, s0, 0.0, height)
        piece(i + 1, s0, s1, 0.0, z0)
        piece(i + 2, s0, s1, z1, height)
        cursor, i = s1, i + 3
    piece(i, cursor, a1, 0.0, height)


def cycles_defaults(scene) -> None:
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 64
    scene.render.resolution_x, scene.render.resolution_y = 960, 540
    if scene.world is None:
        scene.world = bpy.data.worlds.new("World")
    scene.world.color = (0.0, 0.0, 0.0)
    # Cycles renders the world's node tree (a new world's Background is a 0.05 grey): black.
    if scene.world.node_tree is not None:
        for node in scene.world.node_tree.nodes:
            if node.type == "BACKGROUND":
                node.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)


def area_light(name, location, size, energy, color=(1.0, 1.0, 1.0), dynamic=True,
               rotation=(0.0, 0.0, 0.0)):
    data = bpy.data.lights.new(name, "AREA")
    data.size = size
    data.energy = energy
    data.color = color
    obj = bpy.data.objects.new(name, data)
    obj.location = location
    obj.rotation_euler = rotation
    bpy.context.scene.collection.objects.link(obj)
    if dynamic:
        obj[DYNAMIC_PROP] = True
    return obj


def sun(name, rotation_deg, energy, angle_deg=None):
    """A sun light (``energy`` W/m^2) turned by ``rotation_deg`` (XYZ Euler; 0: shining straight
    down); ``angle_deg``: the disc's angular diameter, else Blender's default."""
    data = bpy.data.lights.new(name, "SUN")
    data.energy = energy
    if angle_deg is not None:
        data.angle = math.radians(angle_deg)
    obj = bpy.data.objects.new(name, data)
    obj.rotation_euler = [math.radians(a) for a in rotation_deg]
    bpy.context.scene.collection.objects.link(obj)
    return obj


def camera(name, location, rotation_deg, lens=24.0):
    data = bpy.data.cameras.new(name)
    data.lens = lens
    obj = bpy.data.objects.new(name, data)
    obj.location = location
    obj.rotation_euler = [math.radians(a) for a in rotation_deg]
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.scene.camera = obj
    return obj


def build_cornell_box() -> None:
    """A closed Cornell box: interior [-1, 1] x [-1, 1] x [0, 2] m, red wall at x = -1, green at
    x = +1, white elsewhere, a tall solid block and a short one, an area light under the ceiling.
    """
    reset()
    scene = bpy.context.scene
    cycles_defaults(scene)
    white, red, green = (material("white", (0.73, 0.73, 0.73)), material("red", (0.65, 0.05, 0.05)),
                         material("green", (0.12, 0.45, 0.15)))
    t = 0.1
    box("floor", (-1 - t, -1 - t, -t), (1 + t, 1 + t, 0), white)
    box("ceiling", (-1 - t, -1 - t, 2), (1 + t, 1 + t, 2 + t), white)
    box("back", (-1, 1, 0), (1, 1 + t, 2), white)
    box("front", (-1, -1 - t, 0), (1, -1, 2), white)
    box("red_wall", (-1 - t, -1, 0), (-1, 1, 2), red)
    box("green_wall", (1, -1, 0), (1 + t, 1, 2), green)
    box("tall_block", (0.2, 0.2, 0.0), (0.9, 0.9, 1.2), white)
    box("short_block", (-0.8, -0.3, 0.0), (-0.2, 0.3, 0.6), white)
    area_light("ceiling_light", (0.0, 0.0, 1.98), 0.5, 60.0)
    camera("Camera", (0.0, -0.9, 1.0), (90.0, 0.0, 0.0), lens=14.0)


def build_demo_scene() -> None:
    """A small apartment: living room, bedroom and kitchen joined by doorways, coloured walls,
    furniture made of boxes, a glossy floor, a window with sun and two dynamic lights: an area
    light under the living-room ceiling and a lamp by the bed."""
    reset()
    scene = bpy.context.scene
    cycles_defaults(scene)
    t, h = 0.15, 2.7
    plaster = material("plaster", (0.8, 0.78, 0.74))
    terracotta = material("terracotta", (0.7, 0.32, 0.2))
    sage = material("sage", (0.45, 0.6, 0.45))
    blue = material("blue", (0.25, 0.35, 0.65))
    wood = material("wood", (0.45, 0.3, 0.18), roughness=0.5)
    floor = material("floor_glossy", (0.55, 0.5, 0.45), roughness=0.15)
    fabric = material("fabric", (0.2, 0.25, 0.5))
    # Footprint 0..8 x 0..5: living room x 0..5, bedroom x 5..8 y 0..2.5, kitchen x 5..8 y 2.5..5.
    box("floor", (-t, -t, -t), (8 + t, 5 + t, 0), floor)
    box("ceiling", (-t, -t, h), (8 + t, 5 + t, h + t), plaster)
    wall_x("wall_south", -t, 8 + t, 0, t, h, plaster, openings=[(1.5, 3.5, 0.8, 2.2)])  # window
    wall_x("wall_north", -t, 8 + t, 5, t, h, sage)
    wall_y("wall_west", 0, 5, 0, t, h, terracotta)
    wall_y("wall_east", 0, 5, 8, t, h, blue)
    wall_y("wall_living", 0, 5, 5, t, h, plaster, openings=[(0.8, 1.7, 0.0, 2.1),
                                                             (3.3, 4.2, 0.0, 2.1)])
    wall_x("wall_bedroom", 5, 8, 2.5, t, h, plaster, openings=[(6.0, 6.9, 0.0, 2.1)])
    # Furniture.
    box("sofa_seat", (0.6, 3.6, 0.0), (3.0, 4.5, 0.45), fabric)
    box("sofa_back", (0.6, 4.3, 0.45), (3.0, 4.6, 0.9), fabric)
    box("table", (1.3, 1.8, 0.7), (2.7, 2.8, 0.76), wood)
    for i, (x, y) in enumerate([(1.35, 1.85), (2.6, 1.85), (1.35, 2.7), (2.6, 2.7)]):
        box(f"table_leg.{i}", (x, y, 0.0), (x + 0.05, y + 0.05, 0.7), wood)
    box("bookshelf", (4.4, 1.9, 0.0), (4.85, 3.1, 2.0), wood)  # between the two doorways
    box("bed", (5.6, 0.3, 0.0), (7.7, 1.9, 0.5), fabric)
    box("counter", (5.3, 4.3, 0.0), (7.8, 4.85, 0.9), wood)
    box("fridge", (7.1, 3.0, 0.0), (7.8, 3.7, 1.9), plaster)
    area_light("room_light", (2.5, 2.5, h - 0.05), 1.0, 150.0, color=(1.0, 0.9, 0.8))
    lamp = bpy.data.objects.new("bedside_lamp", bpy.data.lights.new("bedside_lamp", "POINT"))
    lamp.data.energy, lamp.data.color = 40.0, (1.0, 0.8, 0.6)
    lamp.data.shadow_soft_size = 0.1
    lamp.location = (7.4, 1.0, 0.9)  # by the bed, in the bedroom
    lamp[DYNAMIC_PROP] = True
    scene.collection.objects.link(lamp)
    sun("sun", (55.0, 0.0, 20.0), 3.0)  # shines in through the window
    camera("Camera", (1.0, 0.8, 1.6), (88.0, 0.0, -40.0))


def build_courtyard() -> None:
    """Large empty regions: a 24 x 24 m courtyard under open sky with a pavilion in one corner,
    two free-standing walls and an 8 m tower in the opposite corner (it gives the tree its
    height), a low sun and a dynamic lamp in the pavilion. All materials are matte."""
    reset()
    scene = bpy.context.scene
    cycles_defaults(scene)
    stone = material("stone", (0.6, 0.58, 0.52), roughness=1.0)
    brick = material("brick", (0.62, 0.3, 0.22), roughness=1.0)
    moss = material("moss", (0.3, 0.5, 0.28), roughness=1.0)
    for mat in (stone, brick, moss):  # matte: no specular layer
        mat.node_tree.nodes["Principled BSDF"].inputs["Specular IOR Level"].default_value = 0.0
    box("ground", (-12, -12, -0.1), (12, 12, 0.0), stone)
    # The pavilion: three walls and a roof, open to the east.
    box("pavilion_roof", (-10.5, -10.5, 3.0), (-5.5, -5.5, 3.25), brick)
    box("pavilion_west", (-10.5, -10.5, 0.0), (-10.2, -5.5, 3.0), brick)
    box("pavilion_south", (-10.5, -10.5, 0.0), (-5.5, -10.2, 3.0), brick)
    box("pavilion_north", (-10.5, -5.8, 0.0), (-5.5, -5.5, 3.0), brick)
    box("wall_a", (-2.0, 2.0, 0.0), (3.0, 2.3, 2.2), moss)
    box("wall_b", (4.0, -5.0, 0.0), (4.3, 0.0, 2.2), moss)
    box("tower", (8.0, 8.0, 0.0), (10.0, 10.0, 8.0), stone)
    area_light("pavilion_lamp", (-8.0, -8.0, 2.9), 0.8, 400.0, color=(1.0, 0.85, 0.7))
    sun("sun", (60.0, 0.0, 35.0), 3.0)
    camera("Camera", (0.0, -8.0, 1.7), (88.0, 0.0, 0.0))


#: The two rooms of build_two_rooms: (x0, x1) each, the shared wall between them.
#: The wall is off the octree's cell boundaries (x = 0 is one): at depth 3 the cell from x = 0
#: to 1.06 has its centre (the capture point) in the lit room, 2 cm from the wall, and most of
#: its box in the dark room: a visitor there is served a probe on the other side of the wall.
TWO_ROOMS = {"lit": (-4.05, 0.55), "dark": (0.65, 4.05), "wall": (0.55, 0.65)}


def build_two_rooms() -> None:
    """A light-leak test: two closed rooms (4.6 and 3.4 m by 4 x 3 m) side by side along x sharing a 10 cm wall,
    one lit by an area lamp under its ceiling, the other with no light at all (so Cycles' GI is 0
    there: whatever a method shows in it leaked through the wall). White matte materials;
    the camera in the dark room, looking at the shared wall."""
    reset()
    scene = bpy.context.scene
    cycles_defaults(scene)
    white = material("white", (0.8, 0.8, 0.8), roughness=1.0)
    white.node_tree.nodes["Principled BSDF"].inputs["Specular IOR Level"].default_value = 0.0
    (lx0, _), (_, dx1) = TWO_ROOMS["lit"], TWO_ROOMS["dark"]
    t = 0.2  # outer walls, floor and roof
    box("floor", (lx0 - t, -t, -t), (dx1 + t, 4.0 + t, 0.0), white)
    box("roof", (lx0 - t, -t, 3.0), (dx1 + t, 4.0 + t, 3.0 + t), white)
    box("west", (lx0 - t, -t, 0.0), (lx0, 4.0 + t, 3.0), white)
    box("east", (dx1, -t, 0.0), (dx1 + t, 4.0 + t, 3.0), white)
    box("south", (lx0, -t, 0.0), (dx1, 0.0, 3.0), white)
    box("north", (lx0, 4.0, 0.0), (dx1, 4.0 + t, 3.0), white)
    box("shared_wall", (TWO_ROOMS["wall"][0], 0.0, 0.0), (TWO_ROOMS["wall"][1], 4.0, 3.0), white)
    area_light("lamp", (-1.75, 2.0, 2.9), 1.0, 800.0, dynamic=False)
    camera("Camera", (3.0, 2.0, 1.5), (90.0, 0.0, 90.0), lens=18.0)


SCENES = {"demo": build_demo_scene, "cornell": build_cornell_box, "courtyard": build_courtyard,
          "two_rooms": build_two_rooms}


def build_and_save(name: str, path) -> Path:
    """Build scene ``name`` (a key of SCENES) and save it to ``path``."""
    if name not in SCENES:
        raise KeyError(f"unknown scene {name!r}; choose from {sorted(SCENES)}")
    SCENES[name]()
    path = Path(path).resolve()
    path.parent.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path
