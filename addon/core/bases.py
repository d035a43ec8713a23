"""GI bases: a node's GI split by emitter, so that a dynamic light's intensity scales maps.

Light transport is linear in what each light emits (DESIGN.md, Conventions: "Light state"). A
bake with bases (BakeSettings.bases) renders per face the GI of ``rest`` (every emitter but the
dynamic lights: static lamps, the world, emissive surfaces) and, for each dynamic light, the GI
of that light alone at unit energy and white (its *basis*). The GI of any intensity setting is
then

    GI = rest + sum over dynamic lights of energy x colour x on x basis,

with no render: :func:`compose`. A light's intensity is its ``energy``, ``color`` and ``on``
(what :data:`INTENSITY` names); the rest of its parameters (location, rotation, size, spot
shape) are its placement, which the bases depend on.

Cycles cannot give the bases in one render: its light groups split the Combined pass only
(measured with bpy 5.0.1: a view layer with two light groups writes ``Combined_<group>`` and
nothing else per group), and a GI map is Diffuse Indirect, not multiplied by the albedo, without
the lamps' direct light. So a bake with bases renders each face once per basis.
"""

from __future__ import annotations

import numpy as np

from .exr import CubeMaps
from .lightkey import canonical_light_state

#: The basis of every emitter that is not a dynamic light.
REST = "rest"
#: The parameters of a light that scale its basis; the others are its placement.
INTENSITY = ("energy", "color", "on")


def intensity_scale(params: dict) -> np.ndarray:
    """RGB factor of a light's basis for its parameters: energy x colour, 0 when off."""
    if not params.get("on", True):
        return np.zeros(3)
    color = np.asarray(params.get("color", (1.0, 1.0, 1.0)), dtype=np.float64)[:3]
    return float(params.get("energy", 1.0)) * color


def placement(state: dict) -> str:
    """Canonical JSON of a light state's placement: every parameter but the intensity."""
    return canonical_light_state({name: {k: v for k, v in params.items() if k not in INTENSITY}
                                  for name, params in state.items()})


def same_placement(a: dict, b: dict) -> bool:
    """Whether two light states differ in their lights' intensity at most: then the bases of
    one are the bases of the other."""
    return placement(a) == placement(b)


def recomposed(maps: CubeMaps, state: dict) -> CubeMaps | None:
    """``maps`` with their GI (and glossy part) composed for ``state`` from their bases; None
    when they have no bases for exactly the lights of ``state``."""
    if not maps.bases or set(maps.bases) - {REST} != set(state) or REST not in maps.bases:
        return None
    glossy = maps.glossy
    if maps.glossy_bases and set(maps.glossy_bases) == set(maps.bases):
        glossy = compose(maps.glossy_bases, state)
    return CubeMaps(compose(maps.bases, state), maps.depth, glossy, maps.bases, maps.glossy_bases)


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
