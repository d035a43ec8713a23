"""Light states are world-space both ways: parented lights and any rotation mode (issue 16)."""

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mathutils import Euler, Matrix, Vector  # noqa: E402

from addon.blender import lights, render  # noqa: E402
from addon.core.settings import BakeSettings  # noqa: E402

#: Tested on every Blender the extension claims (tests/blender/test_blender_versions.py).
pytestmark = pytest.mark.every_blender


TINY = BakeSettings(resolution=8, samples=32, denoise=False)
#: Where the light goes: off-centre and tilted towards the red wall, in world space.
TARGET_LOCATION = (-0.45, 0.3, 1.7)
TARGET_ROTATION = (math.radians(25), math.radians(-35), 0.4)
CENTRE = (0.0, -0.4, 1.0)


def open_cornell(path):
    bpy.ops.wm.open_mainfile(filepath=str(path), use_scripts=False)
    return bpy.context.scene


def gi_at_centre(scene) -> np.ndarray:
    with render.render_setup(scene, TINY) as (cam, outdir, layer):
        return render.render_node(scene, cam, outdir, layer, CENTRE, TINY).gi


def parent_the_light(scene):
    """The ceiling light under a rotated, moved empty, in quaternion mode."""
    rig = bpy.data.objects.new("light_rig", None)
    scene.collection.objects.link(rig)
    rig.location = (0.3, -0.2, 0.1)
    rig.rotation_euler = (0.0, 0.0, math.radians(30))
    obj = scene.objects["ceiling_light"]
    obj.parent = rig
    obj.matrix_parent_inverse = Matrix.Identity(4)
    obj.rotation_mode = "QUATERNION"
    obj.rotation_quaternion = Euler((0.1, 0.0, 0.2)).to_quaternion()
    bpy.context.view_layer.update()
    return obj


def test_a_parented_quaternion_light_goes_where_the_state_says(cornell_blend):
    scene = open_cornell(cornell_blend)
    obj = parent_the_light(scene)
    state = lights.dynamic_light_state(scene)
    state["ceiling_light"].update(location=list(TARGET_LOCATION), rotation=list(TARGET_ROTATION))
    lights.apply_light_state(scene, state)
    expected = Matrix.LocRotScale(Vector(TARGET_LOCATION), Euler(TARGET_ROTATION), None)
    assert np.allclose(np.array(obj.matrix_world), np.array(expected), atol=1e-5)
    assert obj.parent.name == "light_rig" and obj.rotation_mode == "QUATERNION"
    back = lights.dynamic_light_state(scene)["ceiling_light"]
    assert np.allclose(back["location"], TARGET_LOCATION, atol=1e-5)
    # The same rotation read back (Euler angles of a matrix are not unique: compare matrices).
    assert np.allclose(np.array(Euler(back["rotation"]).to_matrix()),
                       np.array(Euler(TARGET_ROTATION).to_matrix()), atol=1e-5)


def test_its_gi_matches_a_light_posed_directly(cornell_blend):
    scene = open_cornell(cornell_blend)
    obj = scene.objects["ceiling_light"]
    obj.location, obj.rotation_euler = TARGET_LOCATION, TARGET_ROTATION
    direct = gi_at_centre(scene)

    scene = open_cornell(cornell_blend)
    parent_the_light(scene)
    state = lights.dynamic_light_state(scene)
    state["ceiling_light"].update(location=list(TARGET_LOCATION), rotation=list(TARGET_ROTATION))
    lights.apply_light_state(scene, state)
    through_state = gi_at_centre(scene)

    scene = open_cornell(cornell_blend)  # what writing local channels did: the light elsewhere
    obj = parent_the_light(scene)
    obj.location = TARGET_LOCATION
    obj.rotation_quaternion = Euler(TARGET_ROTATION).to_quaternion()
    local = gi_at_centre(scene)

    level = float(np.mean(direct))
    assert level > 0
    assert np.mean(np.abs(through_state - direct)) < 0.02 * level
    assert np.mean(np.abs(local - direct)) > 0.1 * level  # the test can tell them apart


def test_the_light_direction_vectors_are_where_blender_shines(cornell_blend):
    """tests/vectors/light_directions.json (what the viewer's lights.js is tested against) is
    where a light posed by apply_light_state shines: its world -Z. A viewer that read the
    manifest's XYZ Euler in three.js's own XYZ order (Rx Ry Rz) lost the sun's turn about Z, and
    the classroom's sun lit a wall with no windows."""
    from helpers import load_vectors
    scene = open_cornell(cornell_blend)
    obj = scene.objects["ceiling_light"]
    for v in load_vectors("light_directions")["lights"]:
        state = lights.dynamic_light_state(scene)
        state["ceiling_light"]["rotation"] = v["rotation"]
        lights.apply_light_state(scene, state)
        shine = obj.matrix_world.to_3x3() @ Vector((0.0, 0.0, -1.0))
        assert np.allclose(shine.normalized(), v["shine"], atol=1e-6), v
