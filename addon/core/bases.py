"""GI bases: a node's GI split by emitter, so that a dynamic light's intensity scales maps.

Light transport is linear in what each light emits (DESIGN.md, Conventions: "Light state"). A
bake with bases (BakeSettings.bases) renders per face the GI of ``rest`` (every emitter but the
dynamic lights: static lamps, the world, emissive surfaces) and, for each dynamic light, the GI
of that light alone at unit energy and white (its *basis*). The GI of any intensity setting is
then

    GI = rest + sum over dynamic lights of energy x colour x on x basis,

with no render: :func:`compose`. A light's intensity is its ``energy``, ``color`` and ``on``
(what lightkey.INTENSITY names); the rest of its parameters (location, rotation, size, spot
shape) are its placement, which the bases depend on.

Cycles cannot give the bases in one render: its light groups split the Combined pass only
(measured with bpy 5.0.1: a view layer with two light groups writes ``Combined_<group>`` and
nothing else per group), and a GI map is Diffuse Indirect, not multiplied by the albedo, without
the lamps' direct light. So a bake with bases renders each face once per basis.
"""

from __future__ import annotations

import numpy as np

from .exr import CubeMaps
from .lightkey import canonical_light_state, placement as placement_of

#: The basis of every emitter that is not a dynamic light.
REST = "rest"
#: Dynamic lights a bake with bases takes (the viewer's shader has a uniform for each:
#: viewer/src/shaders/gi_warp.glsl.js, MAX_BASES).
MAX_LIGHTS = 8


def intensity_scale(params: dict) -> np.ndarray:
    """RGB factor of a light's basis for its parameters: energy x colour, 0 when off."""
    if not params.get("on", True):
        return np.zeros(3)
    color = np.asarray(params.get("color", (1.0, 1.0, 1.0)), dtype=np.float64)[:3]
    return float(params.get("energy", 1.0)) * color


def moved(previous: dict, state: dict) -> list[str]:
    """The lights of ``state`` whose placement differs from ``previous``'s (or that it lacks):
    the bases a new light state must render; the others' bases stay valid."""
    return sorted(name for name in state if name not in previous or
                  canonical_light_state(placement_of({name: previous[name]}))
                  != canonical_light_state(placement_of({name: state[name]})))


def usable(maps: CubeMaps | None, state: dict) -> bool:
    """Whether ``maps`` hold a basis for the rest and for exactly the lights of ``state``."""
    return bool(maps is not None and maps.bases and REST in maps.bases
                and set(maps.bases) - {REST} == set(state))


def transport(maps: CubeMaps) -> tuple[np.ndarray, list[np.ndarray]]:
    """What a map's transport encoding carries as GI: (the rest's GI, each light's basis in
    the order of :func:`order`) for maps with bases, else (the GI, [])."""
    if not maps.bases:
        return maps.gi, []
    return maps.bases[REST], [maps.bases[name] for name in order(maps.bases)]


def order(names) -> list[str]:
    """The dynamic lights of a set of basis names, in the order transports and manifests list
    their bases: sorted by name, the rest left out (it comes first, as the plain GI)."""
    return sorted(set(names) - {REST})


def compose(bases: dict[str, np.ndarray], state: dict) -> np.ndarray:
    """GI (float32) of the light state ``state`` (light name -> parameters, as a light state
    holds them) from ``bases`` (basis name -> GI of shape (..., 3), :data:`REST` among them).

    ValueError when the bases and the state do not name the same dynamic lights: a light added
    or renamed since the bake has no basis, and a basis without a light has no intensity.
    """
    if REST not in bases:
        raise ValueError("the bases lack the rest basis")
    lights = set(bases) - {REST}
    if lights != set(state):
        missing, extra = sorted(set(state) - lights), sorted(lights - set(state))
        raise ValueError(f"the bases do not match the dynamic lights: no basis for {missing}, "
                         f"no light for {extra}")
    total = np.asarray(bases[REST], dtype=np.float32).copy()
    for name in sorted(lights):
        scale = intensity_scale(state[name]).astype(np.float32)
        if np.any(scale):
            total += np.asarray(bases[name], dtype=np.float32) * scale
    return total
