"""What differs between Blenders, on the Blender this runs: the denoise compositor leaves the
artist's own alone, the store says which Blender saved and baked the scene, and a file saved by
a newer Blender is refused with one line."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon.blender import compat, lights, runner, scene_query  # noqa: E402
from addon.core import blendfile  # noqa: E402
from addon.core.octree import Octree  # noqa: E402
from addon.core.settings import BakeSettings  # noqa: E402
from addon.core.store import Store  # noqa: E402

from helpers import TINY_BAKE, run_farm  # noqa: E402

#: Tested on every Blender the extension claims (tests/blender/test_blender_versions.py).
pytestmark = pytest.mark.every_blender

DENOISED = BakeSettings(resolution=8, samples=8, denoise=True)


def artists_compositor(scene):
    """An artist's compositor that would write red over every render; returns a function that
    describes it (what must be the same after a bake)."""
    if compat.has_property(scene, "compositing_node_group"):  # 5.0: a node group of its own
        tree = bpy.data.node_groups.new("artist", "CompositorNodeTree")
        tree.interface.new_socket("Image", in_out="OUTPUT", socket_type="NodeSocketColor")
        output = tree.nodes.new("NodeGroupOutput").inputs[0]
        scene.compositing_node_group = tree
    else:  # 4.x: the scene's own tree
        scene.use_nodes = True
        tree = scene.node_tree
        for node in list(tree.nodes):
            tree.nodes.remove(node)
        output = tree.nodes.new("CompositorNodeComposite").inputs["Image"]
    rgb = tree.nodes.new("CompositorNodeRGB")
    rgb.outputs[0].default_value = (1.0, 0.0, 0.0, 1.0)
    blur = tree.nodes.new("CompositorNodeBlur")
    blur.mute = True  # a flag the bake's own muting must give back as it found it
    tree.links.new(rgb.outputs[0], output)

    def describe():
        now = scene.compositing_node_group if compat.has_property(
            scene, "compositing_node_group") else scene.node_tree
        used = None if compat.has_property(scene, "compositing_node_group") else scene.use_nodes
        return (now.name, used, sorted((n.name, n.bl_idname, n.mute) for n in now.nodes),
                len(now.links), len(bpy.data.node_groups))
    return describe


def bake_one(scene, tmp_path, name, settings):
    lo, hi = scene_query.scene_bounds(scene)
    with Store.create(tmp_path / name, "test", Octree(lo, hi, 1), settings.resolution) as store:
        light = store.put_light_state(lights.dynamic_light_state(scene))
        summary = runner.bake(scene, store, [1], settings, light)
        assert summary.baked == 1, summary
        return store.read_map(1, light)


def test_a_denoised_bake_leaves_the_artists_compositor_as_it_was(cornell_blend, tmp_path):
    bpy.ops.wm.open_mainfile(filepath=str(cornell_blend), use_scripts=False)
    scene = bpy.context.scene
    noisy = bake_one(scene, tmp_path, "noisy", BakeSettings(resolution=8, samples=8,
                                                             denoise=False))
    describe = artists_compositor(scene)
    before = describe()
    denoised = bake_one(scene, tmp_path, "denoised", DENOISED)
    assert describe() == before
    # The denoised GI is the Diffuse Indirect pass smoothed, never the artist's red.
    assert np.all(np.isfinite(denoised.gi))
    np.testing.assert_allclose(denoised.gi.mean(axis=(0, 1, 2)), noisy.gi.mean(axis=(0, 1, 2)),
                               rtol=0.1)


def test_the_denoiser_is_guided_by_cycles_albedo_and_normal(cornell_blend):
    """The Denoise node takes the denoising albedo and normal passes of the same render; without
    them (the passes off) it refuses with the pass it lacks and leaves the compositor alone."""
    bpy.ops.wm.open_mainfile(filepath=str(cornell_blend), use_scripts=False)
    scene, layer = bpy.context.scene, bpy.context.view_layer
    layer.use_pass_diffuse_indirect = True
    groups = len(bpy.data.node_groups)
    layer.cycles.denoising_store_passes = False
    with pytest.raises(KeyError, match="Denoising Albedo"):
        compat.DenoiseCompositor(scene, layer, "Diffuse Indirect")
    assert len(bpy.data.node_groups) == groups
    layer.cycles.denoising_store_passes = True
    with compat.denoise_compositor(scene, layer) as denoiser:
        linked = {s.name: (l.from_node, l.from_socket.name) for s in denoiser.denoise.inputs
                  for l in s.links}
        assert linked["Image"][1] in ("Diffuse Indirect", "DiffInd"), linked
        for guide in ("Albedo", "Normal"):
            assert linked[guide] == (denoiser.layers, f"Denoising {guide}"), linked


def test_the_store_records_which_blender_saved_and_baked_the_scene(cornell_store,
                                                                    cornell_blend):
    this = bpy.app.version
    assert blendfile.saved_version(cornell_blend) == this[:2]  # saved by this very Blender
    with Store(cornell_store[0]) as store:
        assert store.meta["blender"] == {"file_saved_by": f"{this[0]}.{this[1]}",
                                         "baked_with": bpy.app.version_string}


def test_a_file_saved_by_a_newer_blender_is_refused_with_one_line(tmp_path):
    future = tmp_path / "future.blend"
    future.write_bytes(b"BLENDER17-01v0900" + bytes(64))  # the 5.0 header, Blender 9.0
    proc = run_farm("bake", future, "--out", tmp_path / "store", *TINY_BAKE)
    assert proc.returncode == 2, proc.stderr
    errors = [l for l in proc.stderr.splitlines() if l.startswith("gimap bake: error:")]
    assert len(errors) == 1 and "saved by Blender 9.0" in errors[0], proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "store").exists()
