"""The viewer's warp shader in real headless Chromium against the numpy reference warps.

The shader chunk (viewer/src/shaders/gi_warp.glsl.js) runs as a full-screen pass over the same
world positions the numpy warps get (addon/core/blend.py, and warp.py for the fallback), into a
float render target that is read back. The cubes reach the page as the farm sends them (rgbe8
PNGs, +inf background), are decoded there by the viewer's own decoder and live in the resident
set's half-float texture array (viewer/src/gi/nodes.js); the numpy warps get the same maps
decoded in Python.
"""

import base64

import numpy as np
import pytest

from addon.core import blend, warp
from addon.core.tolerances import NEAREST_NODES
from addon.core import octree as oct
from addon.core.exr import CubeMaps
from farm import encoding as enc
from support import transport
from support.geometry import view_positions

from helpers import room_with_pillar, textured_cube


def wire(ref) -> warp.RefCube:
    """The cube as the farm sends it (rgbe8, +inf background) and as a decoder gets it back."""
    maps = transport.decode(enc.encode(CubeMaps(ref.gi, ref.depth), "rgbe8"), "rgbe8")
    return warp.RefCube(ref.centre, maps.gi.astype(np.float32), maps.depth)


def pack(ref):
    """The rgbe8 PNG of a cube, for the page to decode with the viewer's own decoder."""
    png = enc.encode(CubeMaps(ref.gi, ref.depth), "rgbe8")
    return {"centre": ref.centre.tolist(), "png": base64.b64encode(png).decode()}


def run_shader(page, positions, refs, fallback, fill, view=0, fades=None, near=None,
               normals=None, extra=()):
    """The shader's (gi, code) per pixel. refs and fallback: the paper's references (slots 0..,
    the fallback after them); extra: cubes in the next slots that are no reference; fades:
    {slot: (previous slot, fade)}; near: {node key: RefCube}, the blend's candidates, whose
    cubes take the slots after those (in key order, as blend.nearest_weights takes them)."""
    h, w = positions.shape[:2]
    valid = np.all(np.isfinite(positions), axis=-1)
    pos = np.concatenate([np.nan_to_num(positions), valid[..., None]], axis=-1).astype(np.float32)
    cubes = list(refs) + ([fallback] if fallback else []) + list(extra)
    spec = {"width": w, "height": h, "positions": pos.reshape(-1).tolist(), "fill": fill,
            "refs": list(range(len(refs))), "parent": len(refs) if fallback else -1,
            "view": view, "near": None, "normals": None}
    if normals is not None:
        nrm = np.concatenate([np.nan_to_num(normals), np.zeros((h, w, 1))], axis=-1)
        spec["normals"] = nrm.astype(np.float32).reshape(-1).tolist()
    if near is not None:
        keys = sorted(near)
        spec["near"] = list(range(len(cubes), len(cubes) + len(keys)))
        cubes += [near[k] for k in keys]
    nodes = [pack(c) for c in cubes]
    for slot, (previous, fade) in (fades or {}).items():
        nodes[slot].update(previous=previous, fade=fade)
    spec["nodes"] = nodes
    out = np.array(page.evaluate("spec => window.runWarp(spec)", spec), np.float32)
    return out.reshape(h, w, 4)


@pytest.fixture(scope="module")
def page(browser, viewer_farm):
    page = browser.new_page()
    page.goto(f"{viewer_farm.base}/warp_test.html")
    page.wait_for_function("window.warpReady === true", timeout=60000)
    yield page
    page.close()


@pytest.mark.parametrize("fill", [False, True])
def test_shader_matches_the_numpy_reference_warp(page, fill, artifacts):
    mesh = room_with_pillar()
    refs = [textured_cube(mesh, (0.0, 0.0, 0.0), 32, seed=1),
            textured_cube(mesh, (0.0, -1.5, 0.3), 32, seed=2)]
    fallback = textured_cube(mesh, (-1.0, 1.0, 0.5), 16, seed=3) if fill else None
    assert np.isinf(refs[0].depth).sum() == 0  # a closed room; the background case is below
    refs = [wire(r) for r in refs]  # the numpy reference warps what the viewer decodes
    fallback = wire(fallback) if fallback else None
    cam = warp.Camera(np.array([0.0, -1.2, 0.0]), warp.look_at_rotation((1, 0.35, 0.1)),
                      np.radians(75), 96, 64)
    positions = view_positions(mesh, cam)
    expected_gi, expected_used = warp.warp(positions, refs, fill=fill, fallback=fallback)
    # The case has points both references see where the second is nearer (and gives the GI).
    _, first_only = warp.warp(positions, refs[:1], fill=False)
    assert np.mean((expected_used == 1) & (first_only == 0)) > 0.05
    out = run_shader(page, positions, refs, fallback, fill)
    used = np.rint(out[..., 3]).astype(int)
    agree = used == expected_used
    assert agree.mean() >= 0.99, f"codes agree on {agree.mean():.4f} of pixels"
    both = agree & (expected_used >= 0)
    assert both.sum() > 0.5 * used.size
    rel = np.abs(out[..., :3] - expected_gi) / np.maximum(np.abs(expected_gi), 1e-6)
    # The resident set holds depth in half floats (2^-11 relative): a tap whose depth lies
    # within that of the tolerance may pass on one side and not the other, a few pixels.
    within = np.all(rel <= 0.01, axis=-1)[both]
    assert within.mean() >= 0.995, f"{1 - within.mean():.4f} of pixels beyond 1%"
    if not fill:
        holes = (used == warp.HOLE) == (expected_used == warp.HOLE)
        assert holes.mean() >= 0.99
    import cv2
    from support.preview import tonemap
    row = np.concatenate([tonemap(expected_gi), tonemap(out[..., :3])], axis=1)
    cv2.imwrite(str(artifacts / f"warp_shader_vs_numpy_fill{int(fill)}.png"),
                cv2.resize(row[..., ::-1], None, fx=4, fy=4, interpolation=cv2.INTER_NEAREST))


def open_room():
    """A floor and two walls, open above and on two sides: cube texels that see the sky."""
    import trimesh
    floor = trimesh.creation.box(extents=(8, 8, 0.1))
    floor.apply_translation((0, 0, -1.05))
    wall = trimesh.creation.box(extents=(0.1, 8, 3))
    wall.apply_translation((2.0, 0, 0.4))
    back = trimesh.creation.box(extents=(8, 0.1, 3))
    back.apply_translation((0, 3.0, 0.4))
    return trimesh.util.concatenate([floor, wall, back])


def test_background_texels_arrive_as_inf_and_are_never_accepted(page):
    """+inf depth as the farm sends it: sky texels reject every surface point (holes without
    fill), and the shader agrees with numpy on the decoded maps."""
    mesh = open_room()
    ref = wire(textured_cube(mesh, (0.0, 0.0, 0.0), 16, seed=4))
    assert np.isinf(ref.depth).mean() > 0.2  # much of the cube sees the sky
    cam = warp.Camera(np.array([0.0, -1.0, 0.2]), warp.look_at_rotation((0.6, 1.0, -0.3)),
                      np.radians(80), 64, 48)
    positions = view_positions(mesh, cam)
    expected_gi, expected_used = warp.warp(positions, [ref], fill=False)
    out = run_shader(page, positions, [ref], None, False)
    used = np.rint(out[..., 3]).astype(int)
    assert (used == expected_used).mean() >= 0.99
    seen = np.all(np.isfinite(positions), axis=-1)
    assert (used[~seen] == warp.BACKGROUND).all() and (used[seen] >= -1).all()
    assert np.isfinite(out[..., :3]).all()


def test_a_node_fading_in_never_darkens_where_its_predecessor_or_it_has_a_hole(page, artifacts):
    """A node replacing another fades in per node (the slot table's fade and previous slot):
    where both accept P, their GI is mixed; where one has a hole, the other's GI is used whole
    (never mixed with the hole's 0)."""
    mesh = room_with_pillar()
    a = wire(textured_cube(mesh, (0.0, 0.0, 0.0), 32, seed=1))
    b = wire(textured_cube(mesh, (0.0, -1.5, 0.3), 32, seed=2))
    cam = warp.Camera(np.array([0.0, -1.2, 0.0]), warp.look_at_rotation((1, 0.35, 0.1)),
                      np.radians(75), 96, 64)
    positions = view_positions(mesh, cam)
    gi_a, used_a = warp.warp(positions, [a], fill=False)
    gi_b, used_b = warp.warp(positions, [b], fill=False)
    fade = 0.3
    out = run_shader(page, positions, [a], None, False, fades={0: (1, fade)}, extra=[b])
    ok_a, ok_b = used_a >= 0, used_b >= 0
    only_b, only_a, both = ok_b & ~ok_a, ok_a & ~ok_b, ok_a & ok_b
    assert only_b.sum() > 20 and both.sum() > 0.3 * both.size  # the case has both kinds
    rel = lambda x, y: np.abs(x - y) / np.maximum(np.abs(y), 1e-6)  # noqa: E731
    mixed = (1 - fade) * gi_b + fade * gi_a
    close = lambda m, exp: np.mean(rel(out[..., :3], exp)[m] <= 0.01)  # noqa: E731
    assert close(both, mixed) >= 0.98
    assert close(only_b, gi_b) >= 0.98 and close(only_a, gi_a) >= 0.98
    assert (out[..., :3][only_b] > 0.05).all()  # never the hole's black
    import cv2
    from support.preview import tonemap
    row = np.concatenate([tonemap(gi_b), tonemap(out[..., :3]), tonemap(gi_a)], axis=1)
    cv2.imwrite(str(artifacts / "cross_fade_B_blend_A.png"),
                cv2.resize(row[..., ::-1], None, fx=4, fy=4, interpolation=cv2.INTER_NEAREST))


USED_COLOURS = {0: (1, 0, 0), 1: (0, 1, 0), 2: (0, 0, 1), 3: (1, 1, 0), 4: (0.2, 0.2, 1),
                -1: (1, 0, 1)}


@pytest.mark.parametrize("view,n_refs,fill", [("holes", 1, False), ("reference used", 2, False),
                                               ("reference used", 1, True)])
def test_debug_views_show_exactly_what_the_warp_did(page, view, n_refs, fill):
    """On a constructed case whose codes numpy knows: "reference used" paints each pixel the
    colour of the reference (or fill, fallback, hole) it used; "holes" paints red exactly the
    hole pixels and leaves the rest as the final colour (grey here)."""
    mesh = room_with_pillar()
    refs = [wire(textured_cube(mesh, (0.0, 0.0, 0.0), 16, seed=1)),
            wire(textured_cube(mesh, (0.0, -1.5, 0.3), 16, seed=2))][:n_refs]
    fallback = wire(textured_cube(mesh, (-1.0, 1.0, 0.5), 8, seed=3)) if fill else None
    cam = warp.Camera(np.array([0.0, -1.2, 0.0]), warp.look_at_rotation((1, 0.35, 0.1)),
                      np.radians(75), 96, 64)
    positions = view_positions(mesh, cam)
    _, used = warp.warp(positions, refs, fill=fill, fallback=fallback)
    out = run_shader(page, positions, refs, fallback, fill, view={"reference used": 2, "holes": 3}[view])
    seen = used != warp.BACKGROUND
    if view == "holes":
        expected = np.where((used == warp.HOLE)[..., None], (1.0, 0.0, 0.0), (0.5, 0.5, 0.5))
        assert (used == warp.HOLE).sum() > 50
    else:
        expected = np.zeros(used.shape + (3,))
        for code, colour in USED_COLOURS.items():
            expected[used == code] = colour
        assert len(np.unique(used[seen])) >= 2  # more than one kind on screen
    match = np.all(np.abs(out[..., :3] - expected) < 1e-3, axis=-1)
    assert match[seen].mean() >= 0.99, f"{view}: {match[seen].mean():.4f} of pixels right"


@pytest.mark.parametrize("held", ["every node", "the north wall's"])
def test_the_blended_warp_matches_the_numpy_reference(page, artifacts, held):
    """The blend (blend.blended_warp) over a depth-2 tree in the room with the pillar, one leaf
    missing (its parent held instead), the capture points moved off the lattice and one node
    fading in: the shader's nearest nodes, kernel, soft depth test, wrap term and fallback
    (filling in where the nodes weigh little) give numpy's GI within 1% where both find GI, and
    the same codes. Held: every node (more than K + 1: the kernel's radius is the (K + 1)-th
    distance), or the west half's along the north wall (y > 1.5), eight (fewer: the
    small set's radius), from which the pillar hides a band of the east wall that the camera's
    node sees (the fallback)."""
    mesh = room_with_pillar()
    tree = oct.Octree((-4.0, -3.0, -2.0), (4.0, 3.0, 2.0), 2)
    rng = np.random.default_rng(11)
    skipped = int(tree.locate_keys(np.array([[0.5, -1.0, -1.5]]), 2)[0])
    cubes = {int(k): wire(textured_cube(mesh, tree.node_centre(int(k)) + rng.uniform(-0.2, 0.2, 3),
                                        16, seed=int(k)))
             for k in tree.level_keys(2) if int(k) != skipped}
    parent = oct.parent_key(skipped)
    cubes[parent] = wire(textured_cube(mesh, tree.node_centre(parent), 16, seed=5))
    # The camera's node and its parent as the fallback's references.
    ref = cubes[int(tree.locate_keys(np.array([[0.0, -1.2, 0.0]]), 2)[0])]
    cam = warp.Camera(np.array([0.0, -1.2, 0.0]), warp.look_at_rotation((1, 0.35, -0.2)),
                      np.radians(75), 96, 64)
    positions = view_positions(mesh, cam)
    # Face normals of what each pixel sees, facing the camera.
    rays = cam.rays().reshape(-1, 3)
    tri, ray = mesh.ray.intersects_id(np.broadcast_to(cam.position, rays.shape), rays,
                                      multiple_hits=False)[:2]
    normals = np.zeros_like(rays)
    normals[ray] = mesh.face_normals[tri]
    flip = np.sum(normals * rays, axis=1) > 0
    normals[flip] *= -1
    normals = normals.reshape(positions.shape)
    if held == "every node":
        held = cubes
    else:
        held = {k: c for k, c in cubes.items() if c.centre[0] < 0 and c.centre[1] > 1.5}
    assert (len(held) > NEAREST_NODES + 1) == (held is cubes)
    entering = sorted(held)[5]  # fading in (the viewer's fade): its distance over 0.4
    expected, used = blend.blended_warp(positions, normals, held, refs=[ref],
                                        fades={entering: 0.4})
    assert (used == blend.BLENDED).mean() > 0.6  # most blended; the rest is the fallback's
    out = run_shader(page, positions, [ref], None, True, near=held, normals=normals,
                     fades={1 + 5: (-1, 0.4)})
    codes = np.rint(out[..., 3]).astype(int)
    agree = codes == used
    assert agree.mean() >= 0.99, f"codes agree on {agree.mean():.4f} of pixels"
    rel = np.abs(out[..., :3] - expected) / np.maximum(np.abs(expected), 1e-6)
    fallback = agree & (used >= 0) & (used != blend.BLENDED)
    for both in (agree & (used == blend.BLENDED), fallback):
        if both is fallback and held is cubes:
            continue  # every node: some node sees every point
        assert both.sum() > 20  # the fallback, mixed in or alone, is compared too
        assert np.mean(rel[both] <= 0.01) >= 0.995, f"largest relative error {rel[both].max():.4f}"
    import cv2
    from support.preview import tonemap
    row = np.concatenate([tonemap(expected), tonemap(out[..., :3])], axis=1)
    cv2.imwrite(str(artifacts / f"blend_shader_vs_numpy_{len(held)}_nodes.png"),
                cv2.resize(row[..., ::-1], None, fx=4, fy=4, interpolation=cv2.INTER_NEAREST))
