"""What the runner skips, with real Cycles: invalid capture points, background faces, the glossy
pass, splits that do not pay, light changes that do not matter."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon.blender import lights, materials, render, runner, scene_query, scenes  # noqa: E402
from addon.core import octree as oct  # noqa: E402
from addon.core.octree import Octree  # noqa: E402
from addon.core.settings import BakeSettings  # noqa: E402
from addon.core.store import BAKED, SKIPPED_INVALID, SKIPPED_NOT_NEEDED, Store  # noqa: E402
from support.light_change import rebake_for_light  # noqa: E402

#: Tested on every Blender the extension claims (tests/blender/test_blender_versions.py).
pytestmark = pytest.mark.every_blender


TINY = BakeSettings(resolution=8, samples=4, denoise=True)


@pytest.fixture
def cornell(cornell_blend):
    bpy.ops.wm.open_mainfile(filepath=str(cornell_blend), use_scripts=False)
    return bpy.context.scene


def open_store(scene, tmp_path, depth, settings=TINY):
    lo, hi = scene_query.scene_bounds(scene)
    return Store.create(tmp_path / "store", "test", Octree(lo, hi, depth), settings.resolution)


def test_a_node_wholly_inside_a_block_is_skipped_invalid(cornell, tmp_path):
    with open_store(cornell, tmp_path, 3) as store:
        key = int(store.tree.locate_keys(np.array([[0.55, 0.55, 0.6]]), level=3)[0])
        lo, hi = store.tree.node_box(key)
        assert np.all(lo > (0.2, 0.2, 0.0)) and np.all(hi < (0.9, 0.9, 1.2))  # inside the block
        light = store.put_light_state(lights.dynamic_light_state(cornell))
        summary = runner.bake(cornell, store, [key], TINY, light)
        assert (summary.skipped_invalid, summary.baked, summary.moved) == (1, 0, 0)
        assert store.status(key, light) == SKIPPED_INVALID
        assert "inside geometry" in store.node(key).skip_reason


def plane_scene(glossy: bool):
    """A 20 m ground plane under open sky, one diffuse (or glossy) material, a sun."""
    scenes.reset()
    scene = bpy.context.scene
    scenes.cycles_defaults(scene)
    mat = bpy.data.materials.new("ground")
    if mat.node_tree is None:  # Blender < 5.0
        mat.use_nodes = True
    nodes = mat.node_tree.nodes
    nodes.remove(nodes["Principled BSDF"])
    shader = nodes.new("ShaderNodeBsdfGlossy" if glossy else "ShaderNodeBsdfDiffuse")
    mat.node_tree.links.new(shader.outputs[0], nodes["Material Output"].inputs["Surface"])
    scenes.box("ground", (-10, -10, -0.1), (10, 10, 0.0), mat)
    scenes.box("post", (-0.1, -0.1, 0.0), (0.1, 0.1, 4.0), mat)  # gives the bounds a height
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    scene.collection.objects.link(sun)
    return scene


def test_a_face_that_sees_only_sky_is_stored_without_path_tracing(tmp_path):
    scene = plane_scene(glossy=False)
    with open_store(scene, tmp_path, 1) as store:
        light = store.put_light_state({})
        key = int(store.tree.locate_keys(np.array([[5.0, 5.0, 3.0]]), level=1)[0])
        summary = runner.bake(scene, store, [key], TINY, light)
        assert summary.baked == 1 and summary.background_faces == 1
        maps = store.read_map(key, light)
        centre = store.node_centre(key)
        sky = 4  # +Z
        assert np.isinf(maps.depth[sky]).all() and not maps.gi[sky].any()
        assert np.isfinite(maps.depth[5]).all()  # the ground below
        # What Cycles gives for that face anyway (before denoising, which adds specks of 1e-4):
        # the GI pass is 0 where nothing is hit.
        raw = BakeSettings(resolution=8, samples=4, denoise=False)
        with render.render_setup(scene, raw) as (cam, outdir, layer):
            gi, depth, _ = render.render_face(scene, cam, outdir, layer, centre, sky, raw)
        assert np.isinf(depth).all() and not gi.any()


@pytest.mark.parametrize("glossy", [False, True])
def test_the_glossy_pass_is_left_out_when_no_material_is_glossy(tmp_path, glossy):
    scene = plane_scene(glossy=glossy)
    settings = BakeSettings(resolution=8, samples=4, glossy=True)
    with open_store(scene, tmp_path, 0, settings) as store:
        light = store.put_light_state({})
        summary = runner.bake(scene, store, [1], settings, light)
        maps = store.read_map(1, light)
    assert (summary.glossy_skipped is None) == glossy
    assert (maps.glossy is not None) == glossy


def test_the_cornell_box_materials_count_as_glossy(cornell):
    assert "white" in materials.glossy_materials(cornell)  # Principled with its specular layer on


@pytest.mark.parametrize("tolerance, expected, probes_each",
                         [(float("inf"), SKIPPED_NOT_NEEDED, 1), (0.0, BAKED, 2)])
def test_children_the_parent_predicts_are_not_needed(cornell, tmp_path, tolerance, expected,
                                                     probes_each):
    with open_store(cornell, tmp_path, 1) as store:
        light = store.put_light_state(lights.dynamic_light_state(cornell))
        runner.bake(cornell, store, [1], TINY, light)
        children = [k for k in oct.children_keys(1) if k != 11]  # 11: its centre is moved
        keep = children[0]
        skip = runner.Skipping(split_tolerance=tolerance, always_bake=frozenset({keep}))
        summary = runner.bake(cornell, store, children, TINY, light, skip=skip)
        # The kept node needs no probe; a miss is probed again with another seed (its noise).
        assert summary.probes == probes_each * (len(children) - 1)
        for k in children:
            assert store.status(k, light) == (BAKED if k == keep else expected)
        if expected == SKIPPED_NOT_NEEDED:
            assert summary.skipped_not_needed == len(children) - 1
            assert "node 1 predicts its GI within" in store.node(children[1]).skip_reason


def test_a_light_change_that_does_not_reach_a_node_carries_its_maps_over(cornell, tmp_path):
    # A second dynamic light outside the closed box: moving it changes nothing inside.
    outside = bpy.data.objects.new("outside", bpy.data.lights.new("outside", "POINT"))
    outside.location = (4.0, 0.0, 1.0)
    outside.data.energy = 500.0
    outside[lights.DYNAMIC_PROP] = True
    cornell.collection.objects.link(outside)
    with open_store(cornell, tmp_path, 0) as store:
        old_state = lights.dynamic_light_state(cornell)
        old = store.put_light_state(old_state)
        runner.bake(cornell, store, [1], TINY, old)

        def change(update):
            state = {k: dict(v) for k, v in old_state.items()}
            for name, params in update.items():
                state[name].update(params)
            lights.apply_light_state(cornell, state)
            new = store.put_light_state(lights.dynamic_light_state(cornell))
            summary = rebake_for_light(cornell, store, [1], TINY, new, old, tolerance=0.05)
            lights.apply_light_state(cornell, old_state)
            return new, summary

        new, summary = change({"outside": {"location": [5.0, 1.0, 1.5]}})
        assert (summary.carried_over, summary.baked, summary.probes) == (1, 0, 2)
        assert store.status(1, new) == BAKED
        assert store.map_info(1, new)["error_estimate"] <= 0.05
        np.testing.assert_array_equal(store.read_map(1, new).gi, store.read_map(1, old).gi)

        new, summary = change({"ceiling_light": {"energy": 20.0}})  # a third of the light
        assert (summary.carried_over, summary.baked) == (0, 1)
        assert store.read_map(1, new).gi.astype(float).mean() < \
            0.6 * store.read_map(1, old).gi.astype(float).mean()


def test_a_second_probe_has_its_own_noise_and_leaves_the_seed(cornell):
    from addon.core.settings import probe_settings
    summary = runner.BakeSummary()
    seed = cornell.cycles.seed
    with render.render_setup(cornell, TINY) as face_camera:
        probe = probe_settings(TINY)
        render.configure(cornell, probe)
        a, again, b = (runner._render_probe(cornell, face_camera, (0.0, 0.0, 1.0), probe, summary,
                                            lambda: False, s) for s in (0, 0, 1))
    assert cornell.cycles.seed == seed
    np.testing.assert_array_equal(a.gi, again.gi)  # a seed is a noise pattern...
    assert not np.array_equal(a.gi, b.gi)          # ... and another seed another one
    assert summary.probes == 3
