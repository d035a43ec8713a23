"""Light states: the dynamic lights' parameters read from the scene and written back to it.

A light state is what the light key hashes (see addon.core.lightkey). Positions and rotations
are world-space (``matrix_world``), read and written the same way, so parented lights and any
rotation mode come back exactly where the state says.
"""

from __future__ import annotations

from .scene_query import view_layer_of

#: Custom property on a light object that marks it dynamic (its parameters form the light key).
DYNAMIC_PROP = "gimap_dynamic"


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
    layer = view_layer_of(scene)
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

    Unknown light names are a KeyError; parameters not given keep their values. Location and
    rotation are world-space, as light_params reads them: a parented light keeps its parent,
    and its own rotation mode (Euler of any order, quaternion, axis-angle) is kept.
    """
    _update(scene)  # the parents' matrix_world, which setting a child's world pose reads
    for name, params in state.items():
        obj = scene.objects.get(name)
        if obj is None or obj.type != "LIGHT":
            raise KeyError(f"no light named {name!r} in the scene")
        light = obj.data
        if "location" in params or "rotation" in params:
            _set_world_pose(obj, params.get("location"), params.get("rotation"))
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


def _set_world_pose(obj, location, rotation) -> None:
    """Set a world-space location and/or XYZ Euler rotation (radians), keeping the world scale.

    Blender turns ``matrix_world`` into the object's own channels through its parent (and the
    parent inverse) in the object's rotation mode.
    """
    from mathutils import Euler, Matrix, Vector
    loc, rot, scale = obj.matrix_world.decompose()
    if location is not None:
        loc = Vector(location)
    if rotation is not None:
        rot = Euler(rotation, "XYZ").to_quaternion()
    obj.matrix_world = Matrix.LocRotScale(loc, rot, scale)
