"""Add-on preferences: farm URL, default output folder, workers, Blender binary."""

import bpy
from bpy.props import IntProperty, StringProperty


def package_name() -> str:
    """The add-on's package name (bl_ext.<repo>.gimap_tree in an extension install)."""
    return __package__.rsplit(".addon", 1)[0]


class GIMAP_AP_preferences(bpy.types.AddonPreferences):
    bl_idname = package_name()

    farm_url: StringProperty(name="Farm URL", default="http://127.0.0.1:8000",
                             description="Where `python -m farm serve` answers")
    default_output: StringProperty(name="Default Output", default="//gimap_store",
                                   subtype="DIR_PATH")
    workers: IntProperty(name="Farm Workers", default=1, min=0, max=64,
                         description="Render workers the farm starts")
    blender_binary: StringProperty(name="Blender Binary", default="", subtype="FILE_PATH",
                                   description="Blender used for background bakes "
                                               "(empty: this Blender)")

    def draw(self, context):
        col = self.layout.column()
        for name in ("farm_url", "default_output", "workers", "blender_binary"):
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
