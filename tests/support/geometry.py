"""Scene geometry outside Blender (trimesh): scene.glb in Blender space, ray-cast views and cubes.

Used by the tests and benchmarks for the target views of the reference warp and for depth cubes
of analytic scenes; the farm itself never needs geometry (its workers ask Blender).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from addon.core import cube
from addon.core.store import BLENDER_TO_THREE
from addon.core.warp import Camera


def load_scene(path) -> trimesh.Trimesh:
    """All meshes of a .glb as one Trimesh in Blender world space (Z up)."""
    loaded = trimesh.load(str(Path(path)), force="scene")
    mesh = loaded.to_geometry() if hasattr(loaded, "to_geometry") else loaded.dump(concatenate=True)
    three_from_blender = np.array(BLENDER_TO_THREE)
    mesh.apply_transform(np.linalg.inv(three_from_blender))
    return mesh


def first_hits(mesh: trimesh.Trimesh, origins, directions) -> np.ndarray:
    """World position of the first hit of each ray, (n, 3); NaN where the ray escapes."""
    origins = np.broadcast_to(np.asarray(origins, dtype=np.float64), np.shape(directions))
    directions = np.asarray(directions, dtype=np.float64)
    out = np.full(directions.shape, np.nan)
    if len(directions):
        loc, ray, _ = mesh.ray.intersects_location(origins, directions, multiple_hits=False)
        if len(ray):
            out[ray] = loc
    return out


def cube_depth(mesh: trimesh.Trimesh, centre, n: int) -> np.ndarray:
    """Planar depth cube (6, n, n) float32 seen from ``centre``, +inf where nothing is hit."""
    centre = np.asarray(centre, dtype=np.float64)
    depth = np.empty((6, n, n), dtype=np.float32)
    for f in range(6):
        d = cube.pixel_directions(f, n).reshape(-1, 3)
        hits = first_hits(mesh, centre, d)
        z = (hits - centre) @ cube.FORWARD[f]
        depth[f] = np.where(np.isnan(z), np.inf, z).reshape(n, n)
    return depth


def view_positions(mesh: trimesh.Trimesh, camera: Camera) -> np.ndarray:
    """World position seen by each pixel of ``camera``, (H, W, 3); NaN for background."""
    rays = camera.rays()
    hits = first_hits(mesh, camera.position, rays.reshape(-1, 3))
    return hits.reshape(rays.shape)
