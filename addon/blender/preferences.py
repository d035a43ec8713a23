"""Add-on preferences: farm URL, the render device of bakes, the Blender binary for bakes."""

import bpy
from bpy.props import EnumProperty, StringProperty

from ..core.settings import DEVICE_CHOICES

_DEVICE_ITEMS = [("auto", "Auto", "The best GPU Cycles finds, else the CPU"),
                 ("cpu", "CPU", "Always the CPU")] + \
    [(d, d.upper() if d != "oneapi" else "oneAPI", f"Cycles' {d} backend (an error if missing)")
     for d in DEVICE_CHOICES if d not in ("auto", "cpu")]


def package_name() -> str:
    """The add-on's package name (bl_ext.<repo>.gimap_tree in an extension install)."""
    return __package__.rsplit(".addon", 1)[0]


class GIMAP_AP_preferences(bpy.types.AddonPreferences):
    bl_idname = package_name()

    farm_url: StringProperty(name="Farm URL", default="http://127.0.0.1:8000",
                             description="Where `python -m farm serve` answers")
    device: EnumProperty(name="Render Device", items=_DEVICE_ITEMS, default="auto",
                         description="Cycles device of background bakes (--device)")
    blender_binary: StringProperty(name="Blender Binary", default="", subtype="FILE_PATH",
                                   description="Blender used for background bakes "
                                               "(empty: this Blender)")

    def draw(self, context):
        col = self.layout.column()
        for name in ("farm_url", "device", "blender_binary"):
            col.prop(self, name)


def get(context=None):
    """The preferences, or None when the add-on is used without being installed (tests)."""
    context = context or bpy.context
    addon = context.preferences.addons.get(package_name())
    return addon.preferences if addon else None


classes = (GIMAP_AP_preferences,)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
