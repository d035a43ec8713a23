"""GI Map Tree add-on. ``addon.core`` is pure (numpy, stdlib); ``addon.blender`` needs bpy.

register() and unregister() import the Blender side only when called, so the farm and the tests
import ``addon.core`` without Blender.
"""


def register():
    from . import blender
    blender.register()


def unregister():
    from . import blender
    blender.unregister()
