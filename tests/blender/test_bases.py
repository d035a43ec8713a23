"""A bake with GI bases (issue 29), real Cycles at tiny sizes: the rest and one basis per dynamic
light, composed for another intensity setting, give the GI Cycles renders for that setting; a
basis holds its light alone (no sky, no emissive surface, no other lamp); the scene comes back
as it was; the CLI's --bases stores the layers."""

import json

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon.blender import lights, render, scenes  # noqa: E402
from addon.core import bases  # noqa: E402
from addon.core.settings import BakeSettings  # noqa: E402
from helpers import TINY_BAKE, run_farm  # noqa: E402
from support.bpy_scenes import floor_under  # noqa: E402

pytestmark = pytest.mark.every_blender

BASES = BakeSettings(resolution=12, samples=64, denoise=True, bases=True)
PLAIN = BakeSettings(resolution=12, samples=64, denoise=True)
CENTRE = (0.0, -0.3, 0.8)


def relative_error(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.abs(a - b).mean() / np.abs(b).mean())


def test_bases_composed_for_another_intensity_match_a_render_of_it():
    """The Cornell box's ceiling light dimmed to a third and coloured: the GI composed from the
    bases baked at 60 W white matches the GI rendered at that setting (the difference is two
    renders' noise; the GI changes by 80% between the two settings)."""
    scenes.build_cornell_box()
    scene = bpy.context.scene
    with render.render_setup(scene, BASES) as face_camera:
        baked = render.render_node(scene, *face_camera, CENTRE, BASES)
        at_baked_state = render.render_node(scene, *face_camera, CENTRE, PLAIN)
        light = scene.objects["ceiling_light"]
        light.data.energy, light.data.color = 20.0, (1.0, 0.5, 0.2)
        direct = render.render_node(scene, *face_camera, CENTRE, PLAIN)
    assert sorted(baked.bases) == ["ceiling_light", "rest"]
    assert float(np.abs(baked.bases["rest"]).max()) < 1e-3  # a black world, no other emitter
    assert relative_error(baked.gi, at_baked_state.gi) < 0.05
    composed = bases.compose(baked.bases, lights.dynamic_light_state(scene))
    assert relative_error(at_baked_state.gi, direct.gi) > 0.5
    assert relative_error(composed, direct.gi) < 0.05
    np.testing.assert_allclose(composed.reshape(-1, 3).mean(0),
                               direct.gi.astype(np.float64).reshape(-1, 3).mean(0), rtol=0.03)
    np.testing.assert_array_equal(baked.depth, direct.depth)


def floor_with_every_emitter():
    """An open floor under a uniform sky, an emissive panel (its Emission Strength driven by a
    Value node, a link alone() must take off and put back), a static lamp and a dynamic one."""
    scene = floor_under(1.0, lamp=True, emissive=True)
    tree = bpy.data.materials["glow"].node_tree
    value = tree.nodes.new("ShaderNodeValue")
    value.outputs[0].default_value = 5.0
    bsdf = next(n for n in tree.nodes if n.type == "BSDF_PRINCIPLED")
    tree.links.new(value.outputs[0], bsdf.inputs["Emission Strength"])
    scenes.area_light("dynamic_lamp", (0.0, 0.0, 2.0), 0.5, 300.0)
    return scene, tree, bsdf


def test_a_basis_is_its_light_alone_and_the_scene_comes_back():
    scene, tree, bsdf = floor_with_every_emitter()
    settings = BakeSettings(resolution=8, samples=32, denoise=False, bases=True)
    with render.render_setup(scene, settings) as face_camera:
        maps = render.render_node(scene, *face_camera, (0.0, 0.0, 1.0), settings)
    down = 5  # the -Z face sees the floor
    lamp_basis = maps.bases["dynamic_lamp"][down].astype(np.float64)
    rest = maps.bases["rest"][down].astype(np.float64)
    # One plane: a lamp alone gives it no indirect light; the sky's and the panel's direct
    # light are the rest's (about 1 under a sky of radiance 1).
    assert lamp_basis.max() < 1e-3
    assert rest.mean() == pytest.approx(1.0, rel=0.15)
    np.testing.assert_allclose(maps.gi, bases.compose(maps.bases,
                                                      lights.dynamic_light_state(scene)))
    # Everything alone() changed is back.
    assert scene.world.cycles_visibility.diffuse and scene.world.cycles_visibility.camera
    assert bsdf.inputs["Emission Strength"].is_linked
    assert tree.nodes["Value"].outputs[0].links[0].to_socket == bsdf.inputs["Emission Strength"]
    assert not scene.objects["lamp"].hide_render and not scene.objects["dynamic_lamp"].hide_render
    assert scene.objects["dynamic_lamp"].data.energy == 300.0
    assert tuple(scene.objects["dynamic_lamp"].data.color) == (1.0, 1.0, 1.0)


def test_the_cli_stores_the_bases_as_layers(cornell_blend, tmp_path):
    from addon.core.store import Store
    out = tmp_path / "store"
    proc = run_farm("bake", cornell_blend, "--out", out, *TINY_BAKE, "--levels", "0",
                    "--bases", "--json", check=True)
    assert json.loads(proc.stdout)["baked"] >= 1
    with Store(out) as store:
        light = store.light_keys_by_use()[0]
        maps = store.read_map(1, light)
        state = store.light_state(light)
    assert sorted(maps.bases) == ["ceiling_light", "rest"]
    np.testing.assert_allclose(bases.compose(maps.bases, state), maps.gi.astype(np.float32),
                               rtol=2e-3, atol=1e-3)


def test_too_many_dynamic_lights_for_bases_is_one_line_and_nothing_written(tmp_path):
    scenes.build_cornell_box()
    for i in range(8):  # with the ceiling light: nine
        scenes.area_light(f"extra_{i}", (0.1 * i - 0.4, 0.0, 1.9), 0.1, 5.0)
    blend = tmp_path / "nine.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    out = tmp_path / "store"
    proc = run_farm("bake", blend, "--out", out, *TINY_BAKE, "--bases")
    assert proc.returncode == 2
    errors = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(errors) == 1 and "at most 8 dynamic lights" in errors[0], proc.stderr
    assert not out.exists()
