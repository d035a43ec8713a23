"""Where the blended warp's GI term goes wrong on a real room, pixel by pixel.

bench_classroom measures the viewer's frame against Cycles at two suns, with the blended warp's
GI term and with Cycles' own in its place (a perfect GI term). This benchmark takes that GI term
apart, from bench_classroom's own files (its store, Cycles' GI term for the camera's
pixels at 1024 samples, the viewer's linear frames), with the numpy reference of the blended warp
(addon/core/blend.py) at the camera's pixels: their world positions and normals from one more
Cycles render of the scene camera (1 sample, a 0.01 px filter: the pixel centres). Run
bench_classroom first.

- The numpy blend against the viewer's own GI term (the shader): they agree, so what follows
  is the warp's maths and its maps, not the shader.
- Per kind of pixel, among those where the GI term shows (Cycles' Diffuse Color not black:
  metals and glass have none, so their GI term is 0 and any GI there is no error): blended
  from the nodes around P, or one of the fallbacks (a ranked
  reference, hole fill, the parent); per deepest level among the nodes blended at P (where the
  leaves around P are not baked, its nearest are level-2 or level-1 nodes). For each: its share of
  the pixels, the median |log2| of its GI over Cycles' (0.15: 11 % off), and the frame's SSIM
  when that kind alone is given Cycles' GI term (what fixing it would be worth).
- The blend's nodes: the K nearest capture points (blend.py, K = tolerances.NEAREST_NODES) at
  a few K, and the lattice's eight corners with the node serving each (DESIGN.md's wording, the
  blend before it: trilinear x wrap x acceptance, its fallback below 0.5), each scored as the
  viewer's frame with it as the GI term.
- The picture: Cycles' GI term, the blend's, their ratio (blue: too dark, red: too bright), and
  the deepest level blended at each pixel (white: the root, red 1, green 2, blue 3).
- More of the tree (the file's sun): the same bake settings with every node of levels 0..2
  baked, then every level-3 node that a seen pixel's lattice corners name (the frame complete
  at the lattice's level: what it would be with every node of the tree baked, since no other
  node serves it), each on a copy of the store (baked once, kept under the work folder): what
  the blend gives where the farm has rendered every cell around what the camera sees.

`run_all.py classroom_gi --sun 0` takes one sun alone (the other's rows and picture are kept
from the last results), as bench_classroom does.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np

import bench_classroom as room
from addon.core.tolerances import NEAREST_NODES
from common import RESULTS, WORK, table, write

#: Where Cycles' Diffuse Color is darker than this (luminance) the GI term does not show in the
#: frame (metals, glass, the sky): the error statistics leave those pixels out.
DIFFUSE_BLACK = 0.01

LEVEL_COLOURS = {0: (255, 255, 255), 1: (230, 40, 40), 2: (40, 190, 40), 3: (40, 80, 240)}
USED_NAMES = {5: "blended from the nodes around P", 0: "fallback: the camera's node",
              1: "fallback: its parent or the neighbour", 2: "fallback: a third reference",
              3: "fallback: hole fill", 4: "fallback: the parent, no depth test",
              -1: "a hole (no GI)"}


def camera_geometry(blend: Path, out: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World positions and normals (H, W, 3) of the scene camera's pixels at room.SIZE (NaN
    where a pixel sees nothing) and the camera's position (3,), kept in ``out`` (.npz)."""
    if out.is_file():
        saved = np.load(out)
        return saved["positions"], saved["normals"], saved["camera"]
    import bpy
    bpy.ops.wm.open_mainfile(filepath=str(blend), use_scripts=False)
    scene, layer = bpy.context.scene, bpy.context.view_layer
    cam = room.scene_view(scene.camera)
    layer.use_pass_z = layer.use_pass_normal = True
    r, c = scene.render, scene.cycles
    r.engine, c.device = "CYCLES", "CPU"
    r.resolution_x, r.resolution_y, r.resolution_percentage = cam.width, cam.height, 100
    c.samples, c.use_denoising, c.use_adaptive_sampling = 1, False, False
    c.filter_width, c.max_bounces = 0.01, 0
    ch = render_channels(scene, out.with_suffix(".exr"))
    depth = ch[f"{layer.name}.Depth.Z"].astype(np.float64)
    depth[depth >= 1e9] = np.inf
    normals = np.stack([ch[f"{layer.name}.Normal.{a}"] for a in "XYZ"], -1).astype(np.float64)
    positions = cam.positions_from_depth(depth)
    np.savez(out, positions=positions, normals=normals, camera=cam.position)
    return positions, normals, cam.position


def render_channels(scene, exr: Path) -> dict:
    """Render ``scene`` as it is set to a multilayer EXR at ``exr`` (removed after): its
    channels, by full name ("ViewLayer.Depth.Z")."""
    import bpy
    import OpenEXR
    r = scene.render
    im = r.image_settings
    im.media_type, im.file_format, im.color_depth = "MULTI_LAYER_IMAGE", "OPEN_EXR_MULTILAYER", "32"
    r.filepath = str(exr)
    bpy.ops.render.render(write_still=True)
    channels = {}
    for part in OpenEXR.File(r.filepath, separate_channels=True).parts:
        channels.update({k: v.pixels for k, v in part.channels.items()})
    Path(r.filepath).unlink(missing_ok=True)
    return channels


def store_cubes(store: Path):
    """(tree, {key: RefCube} of every baked node, light key, view table) of a store."""
    from addon.core import warp
    from addon.core.store import VIEW_NAME, Store
    with Store(store) as st:
        light = st.meta["light_key"]
        cubes = {}
        for node in st.nodes():
            if st.is_baked(node.key, light):
                maps = st.read_map(node.key, light)
                cubes[node.key] = warp.RefCube(np.array(node.centre),
                                               maps.gi.astype(np.float32), maps.depth)
        return st.tree, cubes, cv2.imread(str(store / VIEW_NAME))[..., ::-1]


def one_sun(index: int) -> dict:
    from addon.core import view_lut
    blend_file = WORK / f"classroom_box_{index}.blend"
    needed = [blend_file, WORK / f"classroom_store_{index}",
              WORK / f"classroom_gt_{index}_1024.npz", WORK / f"classroom_linear_{index}.npz",
              WORK / f"classroom_cycles_{index}.exr"]
    if not all(p.exists() for p in needed):
        raise SystemExit("bench classroom_gi needs bench_classroom's files: run it first")
    positions, normals, camera = camera_geometry(blend_file,
                                                 WORK / f"classroom_geometry_{index}.npz")
    tree, cubes, view = store_cubes(needed[1])
    truth = np.load(needed[2])
    cycles_gi, colour = truth["gi"].astype(np.float64), truth["colour"].astype(np.float64)
    linear = np.load(needed[3])
    cycles = room.read_exr(needed[4])
    gi, used, level = blended_term(tree, cubes, positions, normals, camera)
    shown = lambda x: view_lut.apply(view, x)  # noqa: E731
    target = shown(cycles)

    def frame_ssim(term) -> float:  # the viewer's frame with ``term`` as its GI term
        return room.grey_ssim(shown(linear["warp"] + colour * (term - linear["gi"])), target)

    seen = np.all(np.isfinite(positions), axis=-1)
    lum = lambda x: x @ [0.2126, 0.7152, 0.0722]  # noqa: E731
    shows = seen & (lum(colour) > DIFFUSE_BLACK)
    log_ratio = np.log2((lum(gi) + 1e-4) / (lum(cycles_gi) + 1e-4))
    shader_vs_numpy = float(np.median(np.abs(lum(linear["gi"]) - lum(gi))[shows]
                                      / (lum(gi)[shows] + 1e-6)))
    deepest = deepest_levels(cubes, positions, normals)

    def kinds(labels, name_of, order) -> list[dict]:
        rows = []
        present = set(labels[shows].tolist())
        for label in [v for v in order if v in present]:
            mask = shows & (labels == label)
            fixed = np.where(mask[..., None], cycles_gi, gi)
            rows.append({"kind": name_of(label),
                         "share": float(mask.sum() / shows.sum()),
                         "median_abs_log2": float(np.median(np.abs(log_ratio[mask]))),
                         "mean_log2": float(np.mean(log_ratio[mask])),
                         "ssim_fixed": frame_ssim(fixed)})
        return rows

    result = {"level": level, "nodes": len(cubes), "shader_vs_numpy": shader_vs_numpy,
              "ssim_viewer": room.grey_ssim(shown(linear["warp"]), target),
              "ssim_numpy_blend": frame_ssim(gi), "ssim_perfect": frame_ssim(cycles_gi),
              "median_abs_log2": float(np.median(np.abs(log_ratio[shows]))),
              "by_kind": kinds(used, USED_NAMES.get, list(USED_NAMES)),
              "by_level": kinds(deepest, lambda v: f"deepest node blended: level {v}",
                                range(tree.depth + 1))}
    result["blend_nodes"] = blend_nodes(tree, cubes, positions, normals, camera, frame_ssim, gi)
    result["picture"] = picture(cycles_gi, gi, log_ratio, deepest, shows)
    if index == 0:
        result["more_of_the_tree"] = more_of_the_tree(index, positions, normals, camera,
                                                      frame_ssim, cycles_gi, seen, shows)
    return result


#: The blend's nodes compared (the K of blend.nearest_weights), and the lattice blend's threshold.
NEAREST_SWEEP = (8, 12, 16)
LATTICE_FALLBACK_WEIGHT = 0.5


def lattice_term(tree, level, cubes, positions, normals, refs, parent) -> np.ndarray:
    """The blend of the lattice's eight corners (blend.corner_weights), as the viewer made it
    before the nearest nodes: its fallback filling in below LATTICE_FALLBACK_WEIGHT."""
    from addon.core import blend
    corners = lambda p, n: blend.corner_weights(p, n, tree, level, cubes)[1:]  # noqa: E731
    return blend.blend_with_fallback(positions, corners, normals, refs, parent,
                                     threshold=LATTICE_FALLBACK_WEIGHT)[0].astype(np.float64)


def blend_nodes(tree, cubes, positions, normals, camera, frame_ssim, gi) -> list[dict]:
    """Rows of the blend's nodes compared: label, frame SSIM with that GI term (``gi``: the
    viewer's own, NEAREST_NODES)."""
    from addon.core import blend, octree as oct
    path = [k for k in tree.leaf_path(camera) if k in cubes]
    refs = [cubes[k] for k in path[::-1][:2]]
    parent = refs[1] if len(refs) > 1 else None
    rows = [{"nodes": "the lattice's eight corners, each cell's serving node",
             "ssim": frame_ssim(lattice_term(tree, oct.key_level(path[-1]), cubes, positions,
                                             normals, refs, parent))}]
    for k in NEAREST_SWEEP:
        term = gi if k == NEAREST_NODES else blend.blended_warp(
            positions, normals, cubes, refs=refs, fallback=parent, k=k)[0]
        rows.append({"nodes": f"the {k} nearest capture points", "ssim": frame_ssim(term)})
    return rows


def deepest_levels(cubes, positions, normals) -> np.ndarray:
    """Per pixel, the deepest level among the blend's nodes (the K nearest) that carry weight
    (-1 where none does): which part of the tree its GI comes from."""
    from addon.core import blend, octree as oct
    p = positions.reshape(-1, 3)
    rows = np.flatnonzero(np.all(np.isfinite(p), axis=1))
    keys, weights, _ = blend.nearest_weights(p[rows], normals.reshape(-1, 3)[rows], cubes)
    levels = np.vectorize(lambda k: oct.key_level(int(k)) if k else -1)(keys)
    deepest = np.full(len(p), -1)
    deepest[rows] = np.where(weights > 0, levels, -1).max(axis=1)
    return deepest.reshape(positions.shape[:-1])


def blended_term(tree, cubes, positions, normals, camera):
    """The blend's GI term at the camera's pixels as the viewer makes it: every node of
    ``cubes`` held, the camera's node and its parent as the fallback's references.
    Returns (gi (H, W, 3) float64, used (H, W) int8, the camera's node's level: the lattice's)."""
    from addon.core import blend, octree as oct
    path = [k for k in tree.leaf_path(camera) if k in cubes]
    served, parent = cubes[path[-1]], (cubes[path[-2]] if len(path) > 1 else None)
    level = oct.key_level(path[-1])
    gi, used = blend.blended_warp(positions, normals, cubes,
                                  refs=[served] + ([parent] if parent else []),
                                  fallback=parent)
    return gi.astype(np.float64), used, level


def more_of_the_tree(index, positions, normals, camera, frame_ssim, cycles_gi, seen,
                     shows) -> list:
    """The same term with more of the tree baked (same settings, each step on a copy of the
    one before): every node of levels 0..2, then every level-3 node the seen pixels' lattice
    corners name (what a farm that rendered every cell the camera sees would serve; the frame
    is then as with every node baked). Rows: nodes, bake seconds of the step, frame SSIM."""
    import time
    from helpers import run_farm
    from addon.core import blend, octree as oct
    from addon.core.store import Store
    rows, source = [], WORK / f"classroom_store_{index}"
    for level in (2, 3):
        store = WORK / f"classroom_store_{index}_to_level_{level}"
        marker = store / "bench_more.json"
        if not marker.is_file() or json.loads(marker.read_text()).get("bake") != list(room.BAKE):
            shutil.rmtree(store, ignore_errors=True)
            shutil.copytree(source, store)
            with Store(store) as st:
                light = st.meta["light_key"]
                wanted = [int(k) for lv in range(level + 1) for k in st.tree.level_keys(lv)]
                if level == st.tree.depth:  # the leaves: those the frame's corners name
                    cells, tri = blend.lattice_corners(st.tree, level, positions[seen])
                    named = set(np.unique(cells[tri > 0]).tolist())
                    wanted = [k for k in wanted if k in named or oct.key_level(k) < level]
                keys = [k for k in wanted if not st.is_baked(k, light)
                        and not getattr(st.node(k), "skip", None)]
            t0 = time.perf_counter()
            run_farm("bake", WORK / f"classroom_box_{index}.blend", "--out", store,
                     *room.BAKE, "--nodes", ",".join(map(str, keys)), check=True,
                     timeout=7200)
            marker.write_text(json.dumps({"bake": list(room.BAKE), "nodes": len(keys),
                                          "seconds": time.perf_counter() - t0}))
        tree, cubes, _ = store_cubes(store)
        gi, _, _ = blended_term(tree, cubes, positions, normals, camera)
        lum = lambda x: x @ [0.2126, 0.7152, 0.0722]  # noqa: E731
        error = np.abs(np.log2((lum(gi) + 1e-4) / (lum(cycles_gi) + 1e-4)))[shows]
        done = json.loads(marker.read_text())
        baked = (f"every node of levels 0..{level}" if level < tree.depth else
                 f"every node of levels 0..{level - 1}, and of level {level} those the "
                 "seen pixels' corners name")
        rows.append({"baked": baked, "nodes": len(cubes),
                     "added": done["nodes"], "bake_seconds": done["seconds"],
                     "ssim": frame_ssim(gi), "median_abs_log2": float(np.median(error))})
        source = store
    return rows


def picture(cycles_gi, gi, log_ratio, deepest, shows) -> np.ndarray:
    """Cycles' GI term | the blend's (Reinhard, gamma 2.2) over the ratio | the serving level."""
    tone = lambda x: np.clip((x / (1 + x)) ** (1 / 2.2) * 255, 0, 255).astype(np.uint8)  # noqa: E731
    ratio = np.clip(128 + 64 * np.nan_to_num(log_ratio), 0, 255).astype(np.uint8)
    ratio = cv2.applyColorMap(ratio, cv2.COLORMAP_JET)[..., ::-1].copy()
    ratio[~shows] = 0
    levels = np.zeros(gi.shape, np.uint8)
    for level, rgb in LEVEL_COLOURS.items():
        levels[deepest == level] = rgb
    return np.concatenate([np.concatenate([tone(cycles_gi), tone(gi)], axis=1),
                           np.concatenate([ratio, levels], axis=1)], axis=0)


def kept_run(index: int, name: str) -> dict:
    """Sun ``index``'s results (and its part of the picture) from the last run."""
    run, _, rows = room.kept_sun("classroom_gi", index, name, 2 * room.SIZE[1])
    run["picture"] = np.ascontiguousarray(rows[..., ::-1])
    return run


def main(argv: list[str] | None = None) -> dict:
    chosen = room.chosen_suns(argv, "bench_classroom_gi")
    runs = {name: one_sun(i) if i in chosen else kept_run(i, name)
            for i, name in enumerate(room.SUNS)}
    pictures = [r.pop("picture") for r in runs.values()]
    both = np.concatenate(pictures, axis=0)
    both = cv2.copyMakeBorder(both, 0, 22, 0, 0, cv2.BORDER_CONSTANT, value=(255, 255, 255))
    cv2.putText(both, f"Cycles GI | blended warp GI; their ratio | deepest level blended | "
                      f"{room.CREDIT}", (6, both.shape[0] - 7), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                (0, 0, 0), 1, cv2.LINE_AA)
    RESULTS.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(RESULTS / "classroom_gi.png"), both[..., ::-1])
    lines = ["# Where the blended warp's GI goes wrong on the classroom", "",
             __doc__.strip(), ""]
    for name, r in runs.items():
        lines += [f"## {name}", "",
                  f"Lattice level {r['level']}, {r['nodes']} baked nodes. Frame SSIM against "
                  f"Cycles: the viewer's {r['ssim_viewer']:.3f}, with the numpy blend as its GI "
                  f"term {r['ssim_numpy_blend']:.3f}, with Cycles' {r['ssim_perfect']:.3f}. "
                  f"The shader's GI term against the numpy blend: median relative difference "
                  f"{r['shader_vs_numpy']:.2%}. Median |log2| of the GI over Cycles' "
                  f"{r['median_abs_log2']:.3f} ({2 ** r['median_abs_log2'] - 1:.0%} off).", ""]
        if r.get("blend_nodes"):
            lines += ["The blend's nodes (numpy, the viewer's frame with each as its GI term; "
                      f"the viewer takes the {NEAREST_NODES} nearest):", "",
                      *table(["nodes blended", "frame SSIM against Cycles"],
                             [[b["nodes"], f"{b['ssim']:.3f}"] for b in r["blend_nodes"]]), ""]
        for key, title in (("by_kind", "pixels by how their GI was found"),
                           ("by_level", "pixels by the deepest node blended at P")):
            lines += [f"{title[0].upper()}{title[1:]}:", "",
                      *table(["pixels", "share", "median abs log2", "mean log2",
                              "frame SSIM with these given Cycles' GI"],
                             [[k["kind"], f"{k['share']:.1%}", f"{k['median_abs_log2']:.3f}",
                               f"{k['mean_log2']:+.3f}", f"{k['ssim_fixed']:.3f}"]
                              for k in r[key]]), ""]
    more = runs[next(iter(runs))].get("more_of_the_tree") or []
    if more:
        base = runs[next(iter(runs))]
        lines += ["## More of the tree baked (the file's sun)", "",
                  "The same bake settings, more nodes: what the blend gives when the farm has "
                  "rendered every cell around what the camera sees, not only the camera's rings.",
                  "", *table(["baked", "nodes", "bake of the added nodes",
                              "frame SSIM (numpy blend as the GI term)", "median abs log2"],
                             [["as bench_classroom bakes (levels 0..1 and the camera's rings)",
                               base["nodes"], "", f"{base['ssim_numpy_blend']:.3f}",
                               f"{base['median_abs_log2']:.3f}"]] +
                             [[m["baked"], m["nodes"], f"{m['added']} nodes, "
                               f"{m['bake_seconds']:.0f} s", f"{m['ssim']:.3f}",
                               f"{m['median_abs_log2']:.3f}"] for m in more]), ""]
    lines += ["![Cycles' GI term and the blend's, their ratio, the deepest level blended]"
              "(classroom_gi.png)", "", f"Scene: {room.CREDIT}."]
    write("classroom_gi", {"suns": runs, "size": room.SIZE}, lines)
    return runs


if __name__ == "__main__":
    main()
