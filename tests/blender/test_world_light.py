"""Light the viewer cannot render goes into the GI maps (issue 13): the world's (a sky) and
emissive surfaces' direct light is added to Diffuse Indirect; lamp objects' is not (the viewer
renders it); a scene lit by lamps alone pays nothing."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon.blender import render, scenes  # noqa: E402
from addon.core.settings import BakeSettings  # noqa: E402
from support.bpy_scenes import direction_world, floor_under  # noqa: E402

TINY = BakeSettings(resolution=8, samples=64, denoise=False)
DOWN = 5  # the -Z face: it sees the floor


def floor_gi(scene):
    with render.render_setup(scene, TINY) as face_camera:
        maps = render.render_node(scene, *face_camera, (0.0, 0.0, 1.0), TINY)
    return maps.gi[DOWN].astype(np.float64)


def test_a_sky_lights_the_floor_through_the_gi_map():
    """Under a uniform sky of radiance 1 an open Lambertian floor receives direct light 1 (in
    Cycles' Diffuse Direct units): that is what the map holds there, not 0."""
    scene = floor_under(1.0)
    assert render.unrendered_sources(scene) == ["world"]
    gi = floor_gi(scene)
    assert gi.mean() == pytest.approx(1.0, rel=0.1)


def test_lamps_stay_out_and_lamp_lit_scenes_pay_nothing():
    dark = floor_under(0.0, lamp=True)
    assert render.unrendered_sources(dark) == []  # no second render
    gi_lamp = floor_gi(dark)
    assert gi_lamp.mean() < 0.02  # one plane: no indirect light, and no lamp direct light
    lit = floor_under(1.0, lamp=True)
    assert floor_gi(lit).mean() == pytest.approx(1.0, rel=0.1)  # the sky only, not the lamp


def test_an_emissive_surface_adds_its_direct_light():
    scene = floor_under(0.0, emissive=True)
    assert render.unrendered_sources(scene) == ["glow"]
    gi = floor_gi(scene)
    assert gi.max() > 0.05  # the floor in front of the glowing panel


def test_generated_scenes_have_a_black_world():
    for build in (scenes.build_cornell_box, scenes.build_demo_scene, scenes.build_courtyard):
        build()
        assert render.unrendered_sources(bpy.context.scene) == [], build.__name__


def test_the_world_cube_is_the_sky_in_the_maps_face_order(tmp_path):
    from addon.blender import export
    from addon.core.exr import read_cube_exr
    scene = floor_under(1.0)
    direction_world(scene)
    path = export.export_world(tmp_path, scene)
    sky = read_cube_exr(path)
    n = sky.gi.shape[1]
    assert np.isinf(sky.depth).all()  # the floor is hidden: only the world
    centre = sky.gi[:, n // 2 - 1:n // 2 + 1, n // 2 - 1:n // 2 + 1].mean(axis=(1, 2))
    for face, channel in ((0, 0), (2, 1), (4, 2)):  # +X red, +Y green, +Z blue
        assert centre[face, channel] > 0.8 and np.delete(centre[face], channel).max() < 0.2, \
            (face, centre[face])
    for face in (1, 3, 5):  # the negative axes: dark
        assert centre[face].max() < 0.2, (face, centre[face])
    dark = floor_under(0.0)
    assert export.export_world(tmp_path, dark) is None and not path.exists()


def test_texels_half_on_the_sky_carry_their_surface_light():
    """The -Z face over the floor's edge: texels that see the floor and the sky beyond it in
    part carry the floor's light (about 1 under this sky: Cycles' passes average the samples
    that hit), and texels whose depth is the sky carry none (Cycles gave them the edge's light,
    about 1, too)."""
    # The floor ends at x = 0.0625, inside a column of the 8 px face below (0, 0, 1).
    scene = floor_under(1.0, edge=0.0625)
    settings = BakeSettings(resolution=8, samples=128, denoise=False)
    with render.render_setup(scene, settings) as face_camera:
        maps = render.render_node(scene, *face_camera, (0.0, 0.0, 1.0), settings)
    gi, depth = maps.gi[DOWN].astype(np.float64), maps.depth[DOWN]
    seen = np.isfinite(depth)
    assert 0 < seen.mean() < 1
    assert (gi[~seen] == 0).all()  # the sky: no light
    assert np.allclose(gi[seen].mean(axis=-1), 1.0, rtol=0.1), gi[seen].mean(axis=-1)


def test_the_glossy_part_is_the_radiance_the_node_sees():
    """With --glossy the maps carry what a camera at the node's centre sees (Cycles' Combined),
    the viewer's reflection probe: a sideways face (+X) shows the sky's radiance (0.5) above the
    horizon and the lit floor (0.8 x 0.5 under a sky of 0.5) below it; the GI there is the
    floor's irradiance, 0 on the sky."""
    scene = floor_under(0.5)
    settings = BakeSettings(resolution=8, samples=64, denoise=False, glossy=True)
    with render.render_setup(scene, settings) as face_camera:
        maps = render.render_node(scene, *face_camera, (0.0, 0.0, 1.0), settings)
    side = 0  # +X: rows 0..3 above the horizon, 4..7 the floor out to 20 m
    sky = np.isinf(maps.depth[side])
    assert sky[:4].all() and not sky[6:].any()
    radiance = maps.glossy[side].astype(np.float64)
    np.testing.assert_allclose(radiance[sky].mean(axis=0), 0.5, rtol=0.02)
    floor = radiance[6:].mean(axis=(0, 1))
    np.testing.assert_allclose(floor, 0.8 * 0.5, rtol=0.1)
    assert not maps.gi[side][sky].any()
    assert maps.glossy[DOWN].mean() > 0.3  # the floor below
