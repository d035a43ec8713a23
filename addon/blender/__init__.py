"""The Blender side of the add-on: properties, preferences, operators, panels, overlay, CLI."""

from . import cli, operators, overlay, panels, preferences, properties

_modules = (properties, preferences, operators, panels, overlay)
_cli_handle = None


def register():
    global _cli_handle
    import bpy
    for module in _modules:
        module.register()
    if hasattr(bpy.utils, "register_cli_command"):  # Blender 4.2+
        _cli_handle = cli.register_cli()


def unregister():
    global _cli_handle
    import bpy
    if _cli_handle is not None:
        bpy.utils.unregister_cli_command(_cli_handle)
        _cli_handle = None
    for module in reversed(_modules):
        module.unregister()
