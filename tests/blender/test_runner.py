"""The bake runner in-process (real bpy): scene settings restored, cancel, failures kept apart."""

from dataclasses import replace

import pytest

bpy = pytest.importorskip("bpy")

from addon.blender import lights, render, runner, scene_query  # noqa: E402
from addon.core.octree import Octree  # noqa: E402
from addon.core.settings import BakeSettings  # noqa: E402
from addon.core.store import BAKED, FAILED, MISSING, Store, map_relpath  # noqa: E402

TINY = BakeSettings(resolution=8, samples=4, denoise=True)


@pytest.fixture
def scene(cornell_blend):
    bpy.ops.wm.open_mainfile(filepath=str(cornell_blend), use_scripts=False)
    sc = bpy.context.scene
    # An artist's own settings, all different from what the runner sets.
    sc.render.engine = "BLENDER_WORKBENCH"
    sc.render.resolution_x, sc.render.resolution_y = 123, 77
    sc.render.resolution_percentage = 50
    sc.render.filepath = "/tmp/artist_output_"
    sc.render.image_settings.file_format = "PNG"
    sc.cycles.samples = 7
    sc.cycles.use_denoising = True
    bpy.context.view_layer.use_pass_z = False
    return sc


def snapshot(scene):
    vl = bpy.context.view_layer
    return {f"{type(o).__name__}.{a}": getattr(o, a) for o, a in render._settings_targets(scene, vl)}


@pytest.fixture
def store(scene, tmp_path):
    lo, hi = scene_query.scene_bounds(scene)
    with Store.create(tmp_path / "store", "cornell", Octree(lo, hi, 1), TINY.resolution) as s:
        yield s


def test_settings_are_restored_and_nothing_is_left_behind(scene, store):
    before = snapshot(scene)
    objects, cameras, groups = len(bpy.data.objects), len(bpy.data.cameras), len(bpy.data.node_groups)
    light = store.put_light_state(lights.dynamic_light_state(scene))
    summary = runner.bake(scene, store, [1], TINY, light)
    assert summary.baked == 1 and summary.ok
    assert snapshot(scene) == before
    assert scene.camera.name == "Camera"
    assert (len(bpy.data.objects), len(bpy.data.cameras), len(bpy.data.node_groups)) == \
        (objects, cameras, groups)


def test_cancel_between_faces_keeps_finished_nodes(scene, store):
    before = snapshot(scene)
    light = store.put_light_state({})
    polls = {"n": 0}

    def cancel_in_the_second_node():
        polls["n"] += 1
        return polls["n"] > 8  # node 1 has 6 faces; stop after two faces of the next

    summary = runner.bake(scene, store, [1, 8, 9], TINY, light, should_cancel=cancel_in_the_second_node,
                        check_validity=False)
    assert summary.cancelled and not summary.ok and summary.baked == 1
    assert store.status(1, light) == BAKED and store.status(8, light) == MISSING
    assert not (store.root / map_relpath(light, 8)).exists()
    assert snapshot(scene) == before


def test_a_failing_node_is_recorded_and_the_rest_bake(scene, store, monkeypatch):
    light = store.put_light_state({})
    real = render.render_node

    def flaky(scene_, cam, outdir, layer, centre, settings, should_cancel, **kwargs):
        if tuple(centre) == tuple(store.tree.node_centre(8)):
            raise RuntimeError("render crashed")
        return real(scene_, cam, outdir, layer, centre, settings, should_cancel, **kwargs)

    monkeypatch.setattr(runner, "render_node", flaky)
    summary = runner.bake(scene, store, [1, 8, 9], TINY, light, check_validity=False)
    assert (summary.baked, summary.failed) == (2, 1) and not summary.ok
    assert store.status(8, light) == FAILED
    assert "render crashed" in store.failure(8, light)["error"]


def test_an_exception_escaping_the_runner_still_restores(scene, store, monkeypatch):
    before = snapshot(scene)

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "render_node", interrupted)
    with pytest.raises(KeyboardInterrupt):
        runner.bake(scene, store, [1], TINY, store.put_light_state({}), check_validity=False)
    assert snapshot(scene) == before


def test_denoising_reduces_noise_of_the_gi_pass(scene, store):
    noisy = BakeSettings(resolution=16, samples=4, denoise=False, noise_threshold=0)
    clean = BakeSettings(resolution=16, samples=4, denoise=True, noise_threshold=0)
    results = {}
    for name, settings in (("noisy", noisy), ("clean", clean)):
        with render.render_setup(scene, settings) as (cam, outdir, layer):
            results[name] = render.render_node(scene, cam, outdir, layer, (0.0, 0.0, 1.0), settings)
    import numpy as np
    # The -Y face sees the flat, evenly lit front wall: its pixel-to-pixel variation is noise.
    def roughness(maps):
        g = maps.gi[3].astype(np.float64).mean(axis=-1)
        return np.abs(np.diff(g, axis=1)).mean() / g.mean()
    assert roughness(results["clean"]) < 0.5 * roughness(results["noisy"])


def test_nodes_above_the_leaves_bake_with_more_samples(scene, store, tmp_path, monkeypatch):
    """The root of a depth-1 tree renders with coarse_sample_factor times the samples (less
    noise, measured on its maps), a leaf with the samples set; both record the bake's hash."""
    import numpy as np
    plain = BakeSettings(resolution=TINY.resolution, samples=4, denoise=False,
                         noise_threshold=0, coarse_sample_factor=1)
    coarse = replace(plain, coarse_sample_factor=16)
    rendered, original = {}, runner.render_node

    def render_node(scene, cam, outdir, layer, centre, settings, *args, **kw):
        rendered.setdefault(tuple(round(c, 6) for c in centre), settings.samples)
        return original(scene, cam, outdir, layer, centre, settings, *args, **kw)

    monkeypatch.setattr(runner, "render_node", render_node)
    light = store.put_light_state({})
    assert runner.bake(scene, store, [1, 8], coarse, light).ok
    centre = lambda key: tuple(round(float(c), 6) for c in store.node(key).centre)  # noqa: E731
    assert rendered == {centre(1): 64, centre(8): 4}
    assert store.is_baked(1, light, coarse.hash) and store.is_baked(8, light, coarse.hash)
    lo, hi = scene_query.scene_bounds(scene)
    with Store.create(tmp_path / "plain", "cornell", Octree(lo, hi, 1), TINY.resolution) as other:
        other_light = other.put_light_state({})
        assert runner.bake(scene, other, [1], plain, other_light).ok
        root_plain = other.read_map(1, other_light)

    def roughness(maps):  # the -Y face sees the flat, evenly lit front wall: its variation is noise
        g = maps.gi[3].astype(np.float64).mean(axis=-1)
        return np.abs(np.diff(g, axis=1)).mean() / g.mean()
    assert roughness(store.read_map(1, light)) < 0.5 * roughness(root_plain)


def test_dynamic_light_state_reads_marked_lights(scene):
    state = lights.dynamic_light_state(scene)
    assert list(state) == ["ceiling_light"]
    light = state["ceiling_light"]
    assert light["type"] == "AREA" and light["energy"] == 60.0 and light["on"] is True
    assert light["location"] == pytest.approx([0.0, 0.0, 1.98])
    assert light["size"] == pytest.approx(0.5)
