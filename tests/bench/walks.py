"""Camera paths for the accuracy benchmarks, for any scene: the scene camera's animation when it
has one, a walk given as waypoints, or a walk generated through the scene's free space.

A generated walk starts at the scene camera, at its height, and goes to the free point farthest
from it by walking distance among those with room around them, along the path that keeps to
the middle of the free space (least cost over a grid of free points, cost 1 / room, with
scikit-image's MCP), smoothed, at most ``max_length`` long; the camera looks along the way it
walks. A point is free when rays from it
(eight horizontal and one down) hit at most two back faces (it is not inside a mesh), none nearer than
CLEARANCE, and the one down hits something (there is a floor).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

SPEED = 1.2          # m/s, walking
CLEARANCE = 0.4      # m from any surface, for a generated walk
MAX_LENGTH = 8.0     # m
MAX_GRID_POINTS = 4000
MAX_BACK_FACES = 2  # of the nine rays


@dataclasses.dataclass
class Walk:
    """A camera path: ``at(t)`` -> (position, forward) for t in [0, duration]."""

    points: np.ndarray    # (n, 3) positions along the path
    forwards: np.ndarray  # (n, 3) view directions
    times: np.ndarray     # (n,) seconds
    source: str           # "camera animation", "waypoints" or "generated"
    #: Look along each segment (waypoints) rather than turn smoothly between points.
    hold_forward: bool = False

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    @property
    def length(self) -> float:
        return float(np.linalg.norm(np.diff(self.points, axis=0), axis=1).sum())

    def at(self, t):
        t = float(np.clip(t, 0.0, self.duration))
        i = int(np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 2))
        span = self.times[i + 1] - self.times[i]
        u = 0.0 if span <= 0 else (t - self.times[i]) / span
        p = self.points[i] + u * (self.points[i + 1] - self.points[i])
        f = self.forwards[i] if self.hold_forward else (
            self.forwards[i] + u * (self.forwards[i + 1] - self.forwards[i]))
        return p, f / max(np.linalg.norm(f), 1e-12)

    def frame_times(self, frames: int) -> np.ndarray:
        return np.linspace(0.0, self.duration, frames)


def from_waypoints(waypoints, speed: float = SPEED, source: str = "waypoints") -> Walk:
    """Straight segments between ``waypoints`` at ``speed``, looking along each segment."""
    pts = np.asarray(waypoints, np.float64)
    seg = np.diff(pts, axis=0)
    length = np.linalg.norm(seg, axis=1)
    keep = length > 1e-9
    pts = np.concatenate([pts[:1], pts[1:][keep]])
    seg, length = seg[keep], length[keep]
    if len(pts) < 2:
        raise ValueError("a walk needs two distinct waypoints")
    fwd = seg / length[:, None]
    forwards = np.concatenate([fwd, fwd[-1:]])
    return Walk(pts, forwards, np.concatenate([[0.0], np.cumsum(length)]) / speed, source,
                hold_forward=True)


def camera_animation(scene) -> Walk | None:
    """The scene camera's path over the frame range, when its camera moves (else None)."""
    cam = scene.camera
    if cam is None or cam.animation_data is None or cam.animation_data.action is None:
        return None
    fps = scene.render.fps / scene.render.fps_base
    frames = range(scene.frame_start, scene.frame_end + 1)
    points, forwards = [], []
    current = scene.frame_current
    try:
        for f in frames:
            scene.frame_set(f)
            m = np.array(cam.matrix_world)
            points.append(m[:3, 3].copy())
            forwards.append(-m[:3, 2] / np.linalg.norm(m[:3, 2]))
    finally:
        scene.frame_set(current)
    points = np.array(points)
    if np.ptp(points, axis=0).max() < 1e-6 and np.ptp(np.array(forwards), axis=0).max() < 1e-6:
        return None  # animated, but it does not move
    times = (np.arange(len(points)) / fps)
    return Walk(points, np.array(forwards), times, "camera animation")


def _free(scene, depsgraph, point, diagonal) -> bool:
    from mathutils import Vector
    origin = Vector(tuple(float(v) for v in point))
    dirs = [(math.cos(a), math.sin(a), 0.0) for a in np.arange(8) * math.pi / 4] + [(0, 0, -1)]
    back = 0
    for i, d in enumerate(dirs):
        ok, loc, normal, *_ = scene.ray_cast(depsgraph, origin, Vector(d), distance=diagonal)
        if ok and (loc - origin).length < CLEARANCE:
            return False
        back += bool(ok and normal.dot(Vector(d)) > 0)
        if i == len(dirs) - 1 and not ok:
            return False  # nothing below: outside the scene
    # Real files have single-sided and flipped faces (the classroom's back wall): inside a mesh
    # is where most rays hit back faces, as for capture points.
    return back <= MAX_BACK_FACES


def generated(scene, bounds, speed: float = SPEED, max_length: float = MAX_LENGTH) -> Walk:
    """A walk through free space from the scene camera (see the module's docstring)."""
    lo, hi = (np.asarray(b, np.float64) for b in bounds)
    cam = scene.camera
    start = np.array(cam.matrix_world.translation) if cam is not None else (lo + hi) / 2
    z = float(np.clip(start[2], lo[2], hi[2]))
    area = (hi[0] - lo[0]) * (hi[1] - lo[1])
    step = max(0.1, math.sqrt(area / MAX_GRID_POINTS))
    xs = np.arange(lo[0] + step / 2, hi[0], step)
    ys = np.arange(lo[1] + step / 2, hi[1], step)
    import bpy
    depsgraph = bpy.context.evaluated_depsgraph_get()
    diagonal = float(np.linalg.norm(hi - lo))
    free = np.array([[_free(scene, depsgraph, (x, y, z), diagonal) for x in xs] for y in ys])
    if not free.any():
        raise ValueError(f"no free space at the camera's height {z:.2f} inside the bounds")
    import cv2
    from skimage.graph import MCP_Geometric
    cells = np.argwhere(free)
    here = np.array([np.searchsorted(ys, start[1]), np.searchsorted(xs, start[0])])
    first = tuple(int(v) for v in cells[np.argmin(np.linalg.norm(cells - here, axis=1))])
    # Room around each free point (metres to the nearest point that is not free): the walk
    # keeps to the middle of the free space, as a visitor does, rather than along its walls.
    room = cv2.distanceTransform(np.pad(free, 1).astype(np.uint8), cv2.DIST_L2, 5)[1:-1, 1:-1]
    room = room * step
    lengths, _ = MCP_Geometric(np.where(free, 1.0, np.inf)).find_costs([first])
    reach = free & np.isfinite(lengths)
    # The end: the farthest point by walking distance among those with room to walk.
    roomy = reach & (room >= min(1.0, 0.5 * float(room[reach].max())))
    end = tuple(int(v) for v in np.unravel_index(np.argmax(np.where(roomy, lengths, -1)),
                                                 free.shape))
    mcp = MCP_Geometric(np.where(free, 1.0 / (room + step), np.inf))
    mcp.find_costs([first], [end])
    chain = mcp.traceback(end)
    pts = np.array([(xs[c[1]], ys[c[0]], z) for c in chain])
    if len(pts) < 3:
        raise ValueError("the free space around the camera is too small for a walk")
    # Smooth the grid's staircase (a moving average, ends kept), then cut at max_length.
    k = min(9, len(pts) // 2 * 2 - 1)
    pad = np.concatenate([np.repeat(pts[:1], k // 2, 0), pts, np.repeat(pts[-1:], k // 2, 0)])
    pts = np.stack([np.convolve(pad[:, i], np.ones(k) / k, mode="valid") for i in range(3)], -1)
    length = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    pts = pts[length <= max_length]
    walk = from_waypoints(pts, speed, "generated")
    # Look ahead along the path (half a metre) rather than along each short grid segment.
    ahead = [walk.at(t + 0.5 / speed)[0] - walk.at(t)[0] for t in walk.times[:-1]]
    fwd = np.array([a / max(np.linalg.norm(a), 1e-9) for a in ahead])
    walk.forwards, walk.hold_forward = np.concatenate([fwd, fwd[-1:]]), False
    return walk


def scene_walk(scene, bounds, waypoints=None) -> Walk:
    """The walk a benchmark takes through ``scene``: the camera's animation if it has one, else
    ``waypoints`` if given, else a generated walk through free space."""
    return (camera_animation(scene)
            or (from_waypoints(waypoints) if waypoints is not None else None)
            or generated(scene, bounds))
