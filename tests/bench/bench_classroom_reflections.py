"""What the viewer's reflections cost its frame on a real room, and how their lookup compares.

bench_classroom finds the viewer's frame with Cycles' own GI term in place of its own about 0.09
SSIM short of Cycles (the file's sun): that much of the frame's error a perfect GI term leaves.
This benchmark finds where that remainder is: in the reflections. From bench_classroom's files
(its store, Cycles' reference and GI term, the viewer's linear frames for the file's sun) and
one more Cycles render of the scene camera with its light passes (Diffuse, Glossy and
Transmission Direct/Indirect/Color, Environment; 512 samples, not denoised, so Cycles' own
reflections carry some noise and the ceilings below are low if anything), and the same with the
lamps hidden (the world's own Glossy Direct: the sky through the windows).

Cycles' reflections are its Glossy Color times (Glossy Indirect + the world's Glossy Direct):
all the glossy light the viewer takes from the maps (the lamps' own highlights are the viewer's
direct light). The viewer's are its frame less its frame without GI, less its GI term times
Cycles' Diffuse Color.

- The frame with Cycles' GI term, with the viewer's reflections, without them (the viewer with
  `gi.reflections = false`), and with Cycles' reflections in their place: what a perfect
  reflection would be worth; the same per kind of pixel (metals: no Diffuse Color; varnished
  and plastic surfaces: some Glossy Color; the rest). And the reflection as weight times light:
  the viewer's weight (its reflection over its lookup, per pixel: three.js's Fresnel and
  roughness terms) times Cycles' glossy light, and Cycles' Glossy Color times the viewer's
  lookup; each says what the other part costs.
- The reflection lookup, in numpy (the viewer's giReflect transcribed: the ray marched
  through a node's depth, bisected, the radiance cube read where it meets the surface), scored
  as Cycles' frame with its reflections replaced by Cycles' Glossy Color times the lookup (so
  only the lookup differs): which node's cube (the camera's node, as the viewer: at rest 64
  rays of GGX's lobe, each marched, as the mean of its samples at rest has them, and moving
  the mirror ray alone with a block of texels around where it ends; the node
  serving P's nearest lattice corner; the nodes of P's eight corners blended with the GI
  blend's weights; the camera's node's march to the point Q the ray meets, then Q's radiance
  blended from the nodes around Q as the GI is at P, with the wrap term facing back along the
  ray; the ray marched through each of those nodes' depth, the nearest hit that the node saw
  itself (its depth there within the GI's tolerance, not a pass behind an edge) giving the
  radiance), how wide a rough surface's average is, and the reflection scaled by the
  GI at P over the probe's own irradiance (the normalisation of local cube maps). This score
  weighs the lookup by Cycles' Glossy Color, not by three.js's Fresnel and roughness terms, so
  a gain here need not show in the viewer's frame: the shader's giRadianceAt says what a wider
  lobe did there.
- With the blend's GI term of bench_coarse_maps' variants (their stores, if present) and
  Cycles' reflections: what the frame would score with both.

Run bench_classroom (and for the last table bench_coarse_maps) first.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import bench_classroom as room
import bench_classroom_gi as gi_bench
from common import RESULTS, WORK, table, write

PASS_SAMPLES = 512
#: The roughness of the classroom's glossy materials (Principled: ChairFrame and WindowFrame
#: 0.32, metal; ChairWood and Whiteboard3 0.22), by kind of pixel: the lookup's lobe width.
ROUGHNESS = {"metal": 0.32, "dielectric": 0.22}
STEPS, DEPTH_TEXEL_TOL = 16, 1.5  # the shader's REFLECT_STEPS and GI_DEPTH_TEXEL_TOL


def light_passes(blend: Path, out: Path, lamps: bool = True) -> dict:
    """Cycles' light passes of the scene camera (room.SIZE), by pass name, kept in ``out``
    (.npz); ``lamps`` False: every lamp hidden (what the world alone lights)."""
    if out.is_file():
        return dict(np.load(out))
    import bpy
    bpy.ops.wm.open_mainfile(filepath=str(blend), use_scripts=False)
    scene, layer = bpy.context.scene, bpy.context.view_layer
    for kind in ("diffuse", "glossy", "transmission"):
        for part in ("direct", "indirect", "color"):
            setattr(layer, f"use_pass_{kind}_{part}", True)
    layer.use_pass_emit = layer.use_pass_environment = True
    if not lamps:
        for o in scene.objects:
            if o.type == "LIGHT":
                o.hide_render = True
    r, c = scene.render, scene.cycles
    r.engine, c.device = "CYCLES", "CPU"
    r.resolution_x, r.resolution_y, r.resolution_percentage = *room.SIZE, 100
    c.samples, c.use_denoising = PASS_SAMPLES, False
    channels = gi_bench.render_channels(scene, out.with_suffix(".exr"))
    prefix = f"{layer.name}."
    names = {k[len(prefix):].rsplit(".", 1)[0] for k in channels if k.startswith(prefix)}
    passes = {n: np.stack([channels[f"{prefix}{n}.{a}"] for a in "RGB"], -1).astype(np.float32)
              for n in sorted(names) if f"{prefix}{n}.R" in channels}
    np.savez_compressed(out, **passes)
    return passes


# -- The viewer's reflection lookup in numpy (viewer/src/shaders/gi_warp.glsl.js giReflect) --

def _texel(n, d):
    from addon.core import cube
    face, row, col = cube.direction_to_texel(d, n)
    return face, row, col, cube.planar_depth(d, face)


def radiance_at(radiance, d, roughness, width: float = 0.25, taps: int = 3):
    """The radiance cube (6, n, n, 3) in directions ``d``: the nearest texel, or for a rough
    lobe the mean of taps x taps texels over +-width x roughness^2 n texels (the shader's
    giRadianceAt: 3 taps over a quarter of the lobe)."""
    n = radiance.shape[1]
    face, row, col, _ = _texel(n, d)
    spread = np.maximum(0.0, roughness ** 2 * n * width)
    clip = lambda x: np.clip(x.astype(np.int64), 0, n - 1)  # noqa: E731 (the shader's int())
    out = radiance[face, clip(row), clip(col)].astype(np.float64)
    wide = spread >= 0.5
    m = (taps - 1) // 2
    total = np.zeros_like(out)
    for dr in range(-m, m + 1):
        for dc in range(-m, m + 1):
            total += radiance[face, clip(row + dr * spread / m), clip(col + dc * spread / m)]
    out[wide] = total[wide] / taps ** 2
    return out


def reflect(centre, depth, radiance, points, rays, reach, roughness, **lobe):
    """The shader's giReflect for one node (its centre, depth (6, n, n), radiance cube) at
    ``points`` along unit ``rays`` (m, 3). Rays that leave the scene read 0 here (the sky is
    not drawn in; on the classroom under 1% of them)."""
    at, hit, last = march(centre, depth, points, rays, reach)
    out = radiance_at(radiance, at - centre, roughness, **lobe)
    out[~hit & (last > 1e30)] = 0.0
    return out


def wall_at(centre, depth, q):
    """The shader's giWallAt: the depth a node (its centre, depth (6, n, n)) saw in the direction
    of points ``q`` (m, 3), nearest texel, and their own planar depth; ((m,), (m,))."""
    n = depth.shape[1]
    face, row, col, z = _texel(n, q - centre)
    clip = lambda x: np.clip(x.astype(np.int64), 0, n - 1)  # noqa: E731
    return depth[face, clip(row), clip(col)], z


def march(centre, depth, points, rays, reach):
    """giReflect's march through one node's depth: (where each ray meets the surface the node
    saw, or its reach (m, 3); whether it met one (m,); the last depth read (m,))."""
    n = depth.shape[1]
    r = np.arange(len(points))
    wall = lambda q: wall_at(centre, depth, q)  # noqa: E731

    dist = np.linalg.norm(points - centre, axis=1)
    sight = (points - centre) / np.maximum(dist, 1e-12)[:, None]
    across = np.linalg.norm(rays - np.sum(rays * sight, 1)[:, None] * sight, axis=1)
    start = np.clip(DEPTH_TEXEL_TOL * 2 * dist / n / np.maximum(across, 1e-3),
                    0.002 * reach, 0.5 * reach)
    hit = np.zeros(len(r), bool)
    before, t, last = start.copy(), start.copy(), np.zeros(len(r))
    for i in range(STEPS + 1):
        ti = start + (reach - start) * (i * i) / (STEPS * STEPS)
        w, z = wall(points + ti[:, None] * rays)
        now = ~hit & (z >= w)
        t, last = np.where(hit, t, ti), np.where(hit, last, w)
        before = np.where(hit | now, before, ti)
        hit |= now
    lo, hi = before, t
    for _ in range(5):
        mid = 0.5 * (lo + hi)
        w, z = wall(points + mid[:, None] * rays)
        lo, hi = np.where(w <= z, lo, mid), np.where(w <= z, mid, hi)
    return np.where(hit[:, None], points + hi[:, None] * rays, points + reach * rays), hit, last


def probe_irradiance(radiance, normals) -> np.ndarray:
    """The irradiance / pi at a node's centre of its radiance cube for ``normals`` (m, 3): in
    the GI maps' units."""
    from addon.core import cube
    n = radiance.shape[1]
    dirs, values, solid = [], [], []
    for face in range(6):
        v = cube.pixel_directions(face, n).reshape(-1, 3)
        length = np.linalg.norm(v, axis=1)
        dirs.append(v / length[:, None])
        solid.append((2.0 / n) ** 2 / length ** 3)
        values.append(radiance[face].reshape(-1, 3))
    dirs, values, solid = np.concatenate(dirs), np.concatenate(values), np.concatenate(solid)
    out = np.zeros((len(normals), 3))
    for i in range(0, len(normals), 4096):
        out[i:i + 4096] = (np.clip(normals[i:i + 4096] @ dirs.T, 0, None) * solid) @ values / np.pi
    return out


def node_maps(store: Path) -> tuple:
    """(tree, {key: (centre, depth, radiance)}) of a store's baked nodes with radiance."""
    from addon.core.store import Store
    with Store(store) as st:
        light, nodes = st.meta["light_key"], {}
        for node in st.nodes():
            if st.is_baked(node.key, light):
                maps = st.read_map(node.key, light)
                if maps.glossy is not None:
                    nodes[node.key] = (np.array(node.centre), maps.depth,
                                       maps.glossy.astype(np.float64))
        return st.tree, nodes


def halton(i: int, base: int) -> float:
    """The i-th point of the Halton sequence in ``base`` (viewer/src/core/halton.js)."""
    f, r = 1.0, 0.0
    while i > 0:
        f /= base
        r += f * (i % base)
        i //= base
    return r


def lobe_rays(normals, rays, roughness, count: int):
    """Each point's GGX lobe as the samples 1..``count`` at rest march it (material.js
    giReflectFrom: the half vector from GGX's distribution, alpha = roughness^2, by Halton
    points in bases 11 and 13; a ray below the surface is the mirror ray): one (m, 3) array of
    rays a sample, from the points' unit normals and mirror ``rays``."""
    view = 2 * np.sum(rays * normals, 1)[:, None] * normals - rays  # towards the camera
    up = np.where(np.abs(normals[:, 2:3]) < 0.999, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    t = np.cross(up, normals)
    t /= np.linalg.norm(t, axis=1)[:, None]
    b = np.cross(normals, t)
    a2 = roughness ** 4
    for k in range(1, count + 1):
        x1, phi = halton(k, 11), 2 * np.pi * halton(k, 13)
        cos_t = np.sqrt((1 - x1) / (1 + (a2 - 1) * x1))
        sin_t = np.sqrt(np.maximum(0.0, 1 - cos_t ** 2))
        h = (sin_t * np.cos(phi))[:, None] * t + (sin_t * np.sin(phi))[:, None] * b \
            + cos_t[:, None] * normals
        h /= np.linalg.norm(h, axis=1)[:, None]
        ray = 2 * np.sum(view * h, 1)[:, None] * h - view
        yield np.where((np.sum(ray * normals, 1) > 0)[:, None], ray, rays)


def lookups(tree, nodes, camera, points, normals, rays, roughness, gi_at_p) -> dict:
    """The variants of the lookup (module docstring): name -> radiance (m, 3)."""
    from addon.core import blend, octree as oct, warp
    reach = float(np.linalg.norm(tree.size))
    key = [k for k in tree.leaf_path(camera) if k in nodes][-1]
    level = oct.key_level(key)
    own = nodes[key]
    out = {f"the camera's node, {REST_LOBE}": sum(
        reflect(*own, points, ray, reach, roughness)
        for ray in lobe_rays(normals, rays, roughness, REST_SAMPLES)) / REST_SAMPLES}
    for label, lobe in ((VIEWER_LOBE, {}),
                        ("3 x 3 taps over the lobe", {"width": 1.0, "taps": 3}),
                        ("5 x 5 taps over the lobe", {"width": 1.0, "taps": 5}),
                        ("5 x 5 taps over 1.5 x the lobe", {"width": 1.5, "taps": 5})):
        out[f"the camera's node, {label}"] = reflect(*own, points, rays, reach, roughness, **lobe)
    now = out[f"the camera's node, {VIEWER_LOBE}"]
    scale = (gi_at_p @ LUMA) / np.maximum(probe_irradiance(own[2], normals) @ LUMA, 1e-4)
    out["the camera's node, times the GI at P over the probe's irradiance"] = \
        now * np.clip(scale, 0.0, 4.0)[:, None]
    cells, tri = blend.lattice_corners(tree, level, points)
    keys = blend.serving_keys(cells, nodes)
    nearest = keys[np.arange(len(points)), np.argmax(tri, axis=1)]
    one = np.zeros_like(points)
    for k in np.unique(nearest):
        m = nearest == k
        one[m] = reflect(*nodes[int(k)], points[m], rays[m], reach, roughness[m])
    out["the node of P's nearest lattice corner"] = one
    depth_only = {k: warp.RefCube(c, np.zeros(d.shape + (3,), np.float32), d)
                  for k, (c, d, _) in nodes.items()}
    corner_keys, weights, _ = blend.corner_weights(points, normals, tree, level, depth_only)
    total, mixed = np.zeros(len(points)), np.zeros_like(points)
    for k in np.unique(corner_keys[corner_keys != 0]):
        rows = np.flatnonzero(np.any(corner_keys == k, axis=1))
        w = np.where(corner_keys[rows] == k, weights[rows], 0.0).sum(axis=1)
        mixed[rows] += w[:, None] * reflect(*nodes[int(k)], points[rows], rays[rows], reach,
                                            roughness[rows])
        total[rows] += w
    ok = total > 0
    mixed[ok] /= total[ok, None]
    mixed[~ok] = one[~ok]
    out["the nodes of P's eight corners, blended as the GI"] = mixed
    at, hit, _ = march(*own[:2], points, rays, reach)
    radiance = {k: warp.RefCube(c, r.astype(np.float32), d) for k, (c, d, r) in nodes.items()}
    _, weights, values = blend.corner_weights(at[hit], -rays[hit], tree, level, radiance)
    total = weights.sum(axis=1)
    ok = np.flatnonzero(hit)[total > 0]
    at_q = now.copy()
    at_q[ok] = np.einsum("mc,mck->mk", weights, values)[total > 0] / total[total > 0, None]
    out["the camera's node's march, then the radiance where it meets the surface blended "
        "from the nodes around it"] = at_q
    nearest_t, seen_hit = np.full(len(points), np.inf), now.copy()
    for k in np.unique(np.concatenate([[key], keys[keys != 0]])):
        rows = np.flatnonzero(np.any(keys == k, axis=1) | (k == key))
        centre, depth, radiance_k = nodes[int(k)]
        at, hit, _ = march(centre, depth, points[rows], rays[rows], reach)
        stored, z = wall_at(centre, depth, at)
        saw = hit & (np.abs(stored - z) <= warp.depth_tolerance(z, depth.shape[1]))
        t = np.sum((at - points[rows]) * rays[rows], axis=1)
        better = saw & (t < nearest_t[rows])
        nearest_t[rows[better]] = t[better]
        seen_hit[rows[better]] = radiance_at(radiance_k, at[better] - centre,
                                             roughness[rows[better]])
    out["the camera's node and the nodes around P each marched, the nearest hit a node saw"] = \
        seen_hit
    return out


def picture(shown, cycles_refl, ours_refl, cycles, ours_frame) -> None:
    """results/classroom_reflections.png: Cycles' reflections | the viewer's (both 3x), over
    Cycles' frame | the viewer's with Cycles' GI term, through the view transform."""
    import cv2
    tile = lambda x: np.clip(shown(x), 0, 255).astype(np.uint8)[..., ::-1]  # noqa: E731
    img = np.concatenate([np.concatenate([tile(3 * cycles_refl), tile(3 * ours_refl)], 1),
                          np.concatenate([tile(cycles), tile(ours_frame)], 1)], 0)
    img = cv2.copyMakeBorder(img, 0, 22, 0, 0, cv2.BORDER_CONSTANT, value=(255, 255, 255))
    cv2.putText(img, "top: reflections x3, Cycles | viewer; bottom: Cycles | viewer with Cycles' "
                f"GI term | {room.CREDIT}", (6, img.shape[0] - 7), cv2.FONT_HERSHEY_SIMPLEX,
                0.33, (0, 0, 0), 1, cv2.LINE_AA)
    RESULTS.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(RESULTS / "classroom_reflections.png"), img)


LUMA = np.array([0.2126, 0.7152, 0.0722])
VIEWER_LOBE = "3 x 3 taps over a quarter of the lobe (the viewer's moving frame)"
REST_LOBE = ("64 rays of GGX's lobe marched, each with 3 x 3 taps over a quarter of the lobe "
             "(the viewer at rest)")
REST_SAMPLES = 64  # viewer/src/accumulate.js SAMPLES


def main() -> dict:
    from addon.core import view_lut
    index = 0
    blend_file, store = WORK / f"classroom_box_{index}.blend", WORK / f"classroom_store_{index}"
    needed = [blend_file, store, WORK / f"classroom_gt_{index}_1024.npz",
              WORK / f"classroom_linear_{index}.npz", WORK / f"classroom_cycles_{index}.exr"]
    if not all(p.exists() for p in needed) or "no reflections" not in np.load(needed[3]):
        raise SystemExit("bench classroom_reflections needs bench_classroom's files (its "
                         "viewer frames with and without reflections): run it first")
    passes = light_passes(blend_file, WORK / f"classroom_passes_{index}.npz")
    world = light_passes(blend_file, WORK / f"classroom_passes_nolamps_{index}.npz", lamps=False)
    truth = np.load(needed[2])
    cycles_gi, colour = truth["gi"].astype(np.float64), truth["colour"].astype(np.float64)
    linear = {k: v.astype(np.float64) for k, v in np.load(needed[3]).items() if v.ndim == 3}
    cycles = room.read_exr(needed[4])
    tree, cubes, view = gi_bench.store_cubes(store)
    shown = lambda x: view_lut.apply(view, x)  # noqa: E731
    target = shown(cycles)
    ssim = lambda x: room.grey_ssim(shown(x), target)  # noqa: E731
    lum = lambda x: x @ LUMA  # noqa: E731
    glossy_colour = passes["Glossy Color"].astype(np.float64)
    glossy_light = (passes["Glossy Indirect"] + world["Glossy Direct"]).astype(np.float64)
    cycles_refl = glossy_colour * glossy_light
    ours_refl = linear["warp"] - linear["off"] - colour * linear["gi"]
    with_gi = linear["off"] + colour * cycles_gi  # the viewer's direct light, Cycles' GI term
    kinds = {"metal": (lum(passes["Diffuse Color"]) < 0.03) & (lum(glossy_colour) > 0.2)}
    kinds["dielectric"] = ~kinds["metal"] & (lum(glossy_colour) > 0.005)
    kinds["the rest"] = ~(kinds["metal"] | kinds["dielectric"])
    frames = {
        "the viewer's frame": ssim(linear["warp"]),
        "the viewer's frame, reflections off": ssim(linear["no reflections"]),
        "with Cycles' GI term: the viewer's reflections": ssim(with_gi + ours_refl),
        "with Cycles' GI term: reflections off": ssim(
            linear["no reflections"] + colour * (cycles_gi - linear["gi"])),
        "with Cycles' GI term: Cycles' reflections": ssim(with_gi + cycles_refl)}
    # Cycles' reflections without the passes' noise: its denoised frame less its denoised lamps'
    # render (direct light alone) less its GI term (both of bench_classroom).
    lamps = room.read_exr(WORK / f"classroom_cycles_lamps_{index}.exr")
    frames["the viewer's GI term with Cycles' reflections (its frame less its lamps' render "
           "less its GI term: denoised)"] = ssim(linear["warp"] - ours_refl
                                                 + (cycles - lamps - colour * cycles_gi))
    per_kind = [{"kind": name, "share": float(m.mean()),
                 "ours": float(lum(ours_refl)[m].mean()), "cycles": float(lum(cycles_refl)[m].mean()),
                 "ssim": ssim(with_gi + np.where(m[..., None], cycles_refl, ours_refl))}
                for name, m in kinds.items()]
    # The lookup in numpy at the glossy pixels, scored in Cycles' frame.
    positions, normals, camera = gi_bench.camera_geometry(
        blend_file, WORK / f"classroom_geometry_{index}.npz")
    sel = ~kinds["the rest"] & np.all(np.isfinite(positions), axis=-1)
    p, nrm = positions[sel], normals[sel]
    v = (p - camera) / np.linalg.norm(p - camera, axis=1)[:, None]
    rays = v - 2 * np.sum(v * nrm, axis=1)[:, None] * nrm
    rough = np.where(kinds["metal"][sel], ROUGHNESS["metal"], ROUGHNESS["dielectric"])
    _, nodes = node_maps(store)
    variants = lookups(tree, nodes, camera, p, nrm, rays, rough, linear["gi"][sel])

    def scored(values):
        light = glossy_light.copy()
        light[sel] = values
        err = np.abs(np.log2((lum(values) + 1e-3) / (lum(glossy_light[sel]) + 1e-3)))
        return {"ssim": ssim(cycles - cycles_refl + glossy_colour * light),
                "median_abs_log2": float(np.median(err))}
    lookup_rows = [{"variant": k, **scored(val)} for k, val in variants.items()]
    # The reflection as weight x light: the viewer's weight (three.js's Fresnel and roughness
    # terms: its reflection over its lookup, per pixel) with Cycles' glossy light, and Cycles'
    # Glossy Color with the viewer's lookup; each says what the other part costs.
    lookup = variants[f"the camera's node, {REST_LOBE}"]
    weight = np.clip(lum(ours_refl[sel]) / np.maximum(lum(lookup), 1e-4), 0.0, 2.0)
    for label, values in (("the viewer's weights times Cycles' glossy light",
                           weight[:, None] * glossy_light[sel]),
                          ("Cycles' Glossy Color times the viewer's lookup (numpy)",
                           glossy_colour[sel] * lookup)):
        mixed = np.zeros_like(cycles_refl)
        mixed[sel] = values
        frames[f"with Cycles' GI term: {label}"] = ssim(with_gi + mixed)
    for row in lookup_rows:
        print(row, flush=True)
    # With the coarse maps' variants and perfect reflections.
    combined = []
    try:
        import bench_coarse_maps as coarse
        keys = [int(k) for level in range(coarse.COARSE_LEVELS + 1)
                for k in tree.level_keys(level) if int(k) in cubes]
        for label, changes in coarse.VARIANTS.items():
            variant_store = coarse.variant_store(index, changes)
            if not (variant_store / "bench_bake.json").is_file():
                continue
            _, more, _ = gi_bench.store_cubes(variant_store)
            gi, _, _ = gi_bench.blended_term(tree, {**cubes, **more}, positions, normals, camera)
            combined.append({"variant": label,
                             "ours": ssim(linear["warp"] + colour * (gi - linear["gi"])),
                             "perfect_reflections": ssim(linear["off"] + colour * gi + cycles_refl)})
    except (FileNotFoundError, KeyError):
        combined = []
    result = {"frames": frames, "per_kind": per_kind, "lookups": lookup_rows,
              "coarse_with_perfect_reflections": combined, "size": room.SIZE,
              "pass_samples": PASS_SAMPLES,
              "luminance": {"cycles": float(lum(cycles).mean()),
                            "cycles_reflections": float(lum(cycles_refl).mean()),
                            "ours_reflections": float(lum(ours_refl).mean())}}
    picture(shown, cycles_refl, ours_refl, cycles, with_gi + ours_refl)
    share = result["luminance"]["cycles_reflections"] / result["luminance"]["cycles"]
    lines = ["# The viewer's reflections on a real room (the classroom, the file's sun)", "",
             __doc__.split("\n\n", 1)[1].strip(), "",
             f"Cycles' reflections are {share:.0%} of its frame's mean luminance; the "
             f"viewer's {result['luminance']['ours_reflections'] / result['luminance']['cycles']:.0%}.",
             "", *table(["frame", "SSIM against Cycles"],
                        [[k, f"**{v:.3f}**" if "Cycles' reflections" in k else f"{v:.3f}"]
                         for k, v in frames.items()]), "",
             "Per kind of pixel: the frame with Cycles' GI term and the viewer's reflections, "
             "Cycles' reflections given to that kind alone:", "",
             *table(["kind", "share of the pixels", "mean reflection, ours", "Cycles'",
                     "SSIM with Cycles' reflections there"],
                    [[r["kind"], f"{r['share']:.1%}", f"{r['ours']:.4f}", f"{r['cycles']:.4f}",
                      f"{r['ssim']:.3f}"] for r in per_kind]), "",
             "The lookup (numpy, the shader's maths), scored in Cycles' frame: Cycles' "
             "reflections replaced by its Glossy Color times the lookup; 1 would be perfect. "
             "The median |log2| against Cycles' glossy light includes Cycles' own noise at "
             f"{PASS_SAMPLES} samples.", "",
             *table(["lookup", "SSIM", "median abs log2"],
                    [[r["variant"], f"{r['ssim']:.3f}", f"{r['median_abs_log2']:.3f}"]
                     for r in lookup_rows])]
    if combined:
        lines += ["", "The viewer's frame with the blend's GI term of bench_coarse_maps' "
                  "variants (the level-0..1 nodes baked again; the numpy blend swapped in for "
                  "the viewer's GI term), with the viewer's reflections and with Cycles':", "",
                  *table(["levels 0..1 baked with", "the viewer's reflections",
                          "Cycles' reflections"],
                         [[r["variant"], f"{r['ours']:.3f}", f"{r['perfect_reflections']:.3f}"]
                          for r in combined])]
    lines += ["", "Top: the reflections (3x), Cycles' and the viewer's; bottom: Cycles' frame "
              "and the viewer's with Cycles' GI term.", "",
              "![Reflections, Cycles and the viewer](classroom_reflections.png)", "",
              f"Scene: {room.CREDIT}."]
    write("classroom_reflections", result, lines, RESULTS)
    return result


if __name__ == "__main__":
    main()
