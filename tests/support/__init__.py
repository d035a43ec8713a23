"""Test- and benchmark-only helpers (geometry outside Blender, previews): not part of the farm."""
