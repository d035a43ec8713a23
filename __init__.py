"""Blender extension entry point: the repository root is the extension; it only re-exports addon."""

from .addon import register, unregister  # noqa: F401
