"""The Blender side of the add-on: bake runner, CLI command, scene generators."""

from . import cli

_cli_handle = None


def register():
    global _cli_handle
    import bpy
    if hasattr(bpy.utils, "register_cli_command"):  # Blender 4.2+
        _cli_handle = cli.register_cli()


def unregister():
    global _cli_handle
    import bpy
    if _cli_handle is not None:
        bpy.utils.unregister_cli_command(_cli_handle)
        _cli_handle = None
