"""Which materials reflect glossily: the glossy pass is rendered only when one does."""

from __future__ import annotations

import json

from ..core.settings import BakeSettings

_GLOSSY_NODES = {"BSDF_GLOSSY", "BSDF_ANISOTROPIC", "BSDF_GLASS", "BSDF_REFRACTION",
                 "BSDF_METALLIC", "BSDF_TOON", "BSDF_HAIR", "BSDF_HAIR_PRINCIPLED",
                 "BSDF_RAY_PORTAL", "EEVEE_SPECULAR"}
_NOT_GLOSSY_NODES = {"BSDF_DIFFUSE", "EMISSION", "BSDF_TRANSLUCENT", "BSDF_TRANSPARENT",
                     "HOLDOUT", "SUBSURFACE_SCATTERING", "BSDF_SHEEN", "BACKGROUND"}


def _principled_glossy(node) -> bool:
    def nonzero(name):
        socket = node.inputs.get(name)
        return socket is not None and (socket.is_linked or float(socket.default_value) > 0)
    return any(nonzero(n) for n in ("Specular IOR Level", "Metallic", "Coat Weight",
                                    "Transmission Weight"))


def _node_glossy(node) -> bool:
    kind = node.type
    if kind == "BSDF_PRINCIPLED":
        return _principled_glossy(node)
    if kind in _GLOSSY_NODES or kind == "GROUP":  # a group may hold anything
        return True
    return kind.startswith("BSDF") and kind not in _NOT_GLOSSY_NODES  # a BSDF we do not know


def glossy_materials(scene) -> list[str]:
    """Names of the materials on visible meshes that reflect glossily (or may: a node group or
    shader this does not know counts as glossy)."""
    found = []
    mats = {slot.material for o in scene.objects if o.type == "MESH" and o.visible_get()
            for slot in o.material_slots if slot.material is not None}
    for mat in sorted(mats, key=lambda m: m.name):
        if mat.node_tree is None:  # (use_nodes is deprecated in 5.0: a tree means nodes)
            glossy = mat.metallic > 0 or mat.specular_intensity > 0
        else:
            glossy = any(_node_glossy(node) for node in mat.node_tree.nodes)
        if glossy:
            found.append(mat.name)
    return found



def effective_settings(scene, settings: BakeSettings) -> tuple[BakeSettings, str | None]:
    """``settings`` without the glossy pass when no visible material is glossy (and why)."""
    if settings.glossy and not glossy_materials(scene):
        return (BakeSettings(**{**json.loads(settings.to_json()), "glossy": False}),
                "no material on a visible mesh is glossy")
    return settings, None
