"""GI bases (issue 29): composing a light state's GI from the rest and one basis per dynamic
light; the bases as named layers of the node's EXR; bake settings with bases."""

import numpy as np
import pytest

from addon.core import bases, overlay
from addon.core.exr import CubeMaps, read_cube_exr, read_cube_exr_bytes, write_cube_exr
from addon.core.settings import BakeSettings

from helpers import load_vectors

N = 4


def maps_with_bases(names, glossy=False, seed=0):
    rng = np.random.default_rng(seed)
    layer = lambda: rng.uniform(0, 2, (6, N, N, 3)).astype(np.float16)
    depth = rng.uniform(0.5, 3, (6, N, N)).astype(np.float32)
    depth[0, 0, 0] = np.inf
    b = {name: layer() for name in names}
    g = {name: layer() for name in names} if glossy else None
    return CubeMaps(layer(), depth, layer() if glossy else None, b, g)


@pytest.mark.parametrize("case", load_vectors("basis_scale")["cases"])
def test_a_basis_scales_by_the_vectors(case):
    """The same hand-worked cases the viewer's basisScale is held to (viewer/test/bases.test.js)."""
    np.testing.assert_allclose(bases.intensity_scale(case["light"]), case["scale"], atol=1e-12)


def test_compose_is_rest_plus_each_light_scaled_by_energy_and_colour():
    rest, lamp, sun = (np.full((2, 3), v, np.float32) for v in (0.5, 1.0, 2.0))
    state = {"lamp": {"energy": 10.0, "color": [1.0, 0.5, 0.0], "on": True},
             "sun": {"energy": 3.0, "color": [1.0, 1.0, 1.0], "on": False}}
    gi = bases.compose({"rest": rest, "lamp": lamp, "sun": sun}, state)
    assert gi.dtype == np.float32
    np.testing.assert_allclose(gi[0], [10.5, 5.5, 0.5])  # the sun is off: nothing of it
    state["sun"]["on"] = True
    np.testing.assert_allclose(bases.compose({"rest": rest, "lamp": lamp, "sun": sun}, state)[1],
                               [16.5, 11.5, 6.5])


def test_compose_refuses_bases_that_do_not_match_the_lights():
    b = {"rest": np.zeros(3), "lamp": np.ones(3)}
    with pytest.raises(ValueError, match=r"no basis for \['new_lamp'\]"):
        bases.compose(b, {"lamp": {"energy": 1.0}, "new_lamp": {"energy": 1.0}})
    with pytest.raises(ValueError, match=r"no light for \['lamp'\]"):
        bases.compose(b, {})
    with pytest.raises(ValueError, match="rest"):
        bases.compose({"lamp": np.ones(3)}, {"lamp": {"energy": 1.0}})


def test_an_exr_with_bases_round_trips_every_layer(tmp_path):
    names = ["rest", "Lamp.001", "sun light"]  # a dotted name, a space
    maps = maps_with_bases(names, glossy=True)
    write_cube_exr(tmp_path / "m.exr", maps)
    back = read_cube_exr(tmp_path / "m.exr")
    assert sorted(back.bases) == sorted(names) and sorted(back.glossy_bases) == sorted(names)
    for name in names:
        np.testing.assert_array_equal(back.bases[name], maps.bases[name])
        np.testing.assert_array_equal(back.glossy_bases[name], maps.glossy_bases[name])
    np.testing.assert_array_equal(back.gi, maps.gi)
    np.testing.assert_array_equal(back.glossy, maps.glossy)
    np.testing.assert_array_equal(back.depth, maps.depth)


def test_a_map_without_bases_reads_as_before(tmp_path):
    maps = maps_with_bases([])
    write_cube_exr(tmp_path / "m.exr", CubeMaps(maps.gi, maps.depth))
    back = read_cube_exr(tmp_path / "m.exr")
    assert back.bases is None and back.glossy_bases is None and back.glossy is None


def test_bases_are_sanitised_like_the_gi(tmp_path):
    maps = maps_with_bases(["rest", "lamp"])
    bad = maps.bases["lamp"].astype(np.float32)
    bad[0, 0, 0] = [np.nan, -1.0, np.inf]
    maps.bases["lamp"] = bad
    report = write_cube_exr(tmp_path / "m.exr", maps)
    assert (report.nan, report.negative, report.infinite) == (1, 1, 1)
    back = read_cube_exr(tmp_path / "m.exr").bases["lamp"][0, 0, 0].astype(np.float32)
    assert back[0] == 0 and back[1] == 0 and np.isfinite(back[2])


def test_a_basis_shaped_unlike_the_gi_is_refused_and_nothing_written(tmp_path):
    maps = maps_with_bases(["rest"])
    maps.bases["rest"] = maps.bases["rest"][:, :2]
    with pytest.raises(ValueError, match="basis.rest"):
        write_cube_exr(tmp_path / "m.exr", maps)
    assert not (tmp_path / "m.exr").exists()


def test_a_file_whose_faces_disagree_on_their_layers_is_refused(tmp_path):
    import OpenEXR
    from addon.core.cube import FACE_NAMES
    write_cube_exr(tmp_path / "m.exr", maps_with_bases(["rest", "lamp"]))
    exr = OpenEXR.File(str(tmp_path / "m.exr"), separate_channels=True)
    parts = []
    for p in exr.parts:
        channels = dict(p.channels)
        if p.name() == FACE_NAMES[3]:
            for c in "RGB":
                del channels[f"basis.lamp.{c}"]
        parts.append(OpenEXR.Part(p.header, channels, p.name()))
    OpenEXR.File(parts).write(str(tmp_path / "bad.exr"))
    with pytest.raises(ValueError, match="other basis layers"):
        read_cube_exr_bytes((tmp_path / "bad.exr").read_bytes(), "bad.exr")


def test_settings_without_bases_keep_the_hash_stores_recorded():
    """Stores baked before bases existed recorded their settings' hash: it must not change."""
    plain = BakeSettings(glossy=False)  # the defaults then (reflections came on later)
    assert "bases" not in plain.to_json()
    assert plain.hash == "9f9aeb376314"  # the default settings' hash before bases existed
    with_bases = BakeSettings(glossy=False, bases=True)
    assert with_bases.hash != plain.hash
    assert BakeSettings.from_json(with_bases.to_json()) == with_bases
    assert BakeSettings.from_json(plain.to_json()) == plain


def test_the_estimate_counts_a_render_and_a_layer_per_basis():
    plain = overlay.estimate_bake(10, 0.5, 32)
    two_lights = overlay.estimate_bake(10, 0.5, 32, bases=2)
    assert two_lights["seconds"] == pytest.approx(3 * plain["seconds"])
    # RGB half + Z float = 10 bytes a pixel, plus 3 layers (rest and two lights) of 6 bytes.
    assert two_lights["bytes"] == pytest.approx(plain["bytes"] * 28 / 10, rel=1e-6)
    # The radiance (reflections) is one more RGB half layer, and one per basis with bases.
    assert overlay.estimate_bake(10, 0.5, 32, glossy=True)["bytes"] == pytest.approx(
        plain["bytes"] * 16 / 10, rel=1e-6)
    assert overlay.estimate_bake(10, 0.5, 32, bases=2, glossy=True)["bytes"] == pytest.approx(
        plain["bytes"] * 52 / 10, rel=1e-6)


LAMP = {"type": "POINT", "location": [1.0, 2.0, 3.0], "rotation": [0.0, 0.0, 0.0],
        "energy": 40.0, "color": [1.0, 0.8, 0.6], "on": True}


def test_a_placement_key_ignores_intensity_and_a_state_key_does_not():
    from addon.core.lightkey import light_key
    dimmed = {"lamp": {**LAMP, "energy": 5.0, "color": [0.2, 0.2, 1.0], "on": False}}
    moved = {"lamp": {**LAMP, "location": [1.0, 2.0, 3.5]}}
    assert light_key({"lamp": LAMP}, intensity=False) == light_key(dimmed, intensity=False)
    assert light_key({"lamp": LAMP}) != light_key(dimmed)
    assert light_key({"lamp": LAMP}, intensity=False) != light_key(moved, intensity=False)
    assert bases.moved({"lamp": LAMP}, dimmed) == []
    assert bases.moved({"lamp": LAMP}, moved) == ["lamp"]
    assert bases.moved({}, moved) == ["lamp"]


def test_maps_give_bases_only_for_exactly_their_lights():
    maps = maps_with_bases(["rest", "lamp"])
    assert bases.usable(maps, {"lamp": LAMP})
    assert not bases.usable(maps, {"lamp": LAMP, "other": LAMP})
    assert not bases.usable(maps_with_bases(["lamp"]), {"lamp": LAMP})
    assert not bases.usable(CubeMaps(maps.gi, maps.depth), {"lamp": LAMP})


def test_a_store_keyed_by_placement_keeps_a_key_and_its_latest_intensities(tmp_path):
    from addon.core.octree import Octree
    from addon.core.store import PLACEMENT_KEYS, Store, StoreError
    tree = Octree((0, 0, 0), (1, 1, 1), 1)
    with Store.create(tmp_path / "s", "t", tree, 4, PLACEMENT_KEYS) as store:
        assert store.keys_by_placement
        key = store.put_light_state({"lamp": LAMP})
        dimmed = {"lamp": {**LAMP, "energy": 5.0}}
        assert store.put_light_state(dimmed) == key
        assert store.light_state(key)["lamp"]["energy"] == 5.0
        assert len(store.light_keys_by_use()) == 1
    with pytest.raises(StoreError, match="light_keys"):  # a bake without bases into it
        Store.create(tmp_path / "s", "t", tree, 4)
    with Store.create(tmp_path / "plain", "t", tree, 4) as store:
        assert not store.keys_by_placement
        key = store.put_light_state({"lamp": LAMP})
        assert store.put_light_state({"lamp": {**LAMP, "energy": 5.0}}) != key
        assert store.light_state(key)["lamp"]["energy"] == 40.0


def test_the_shader_holds_as_many_bases_as_a_bake_may_make():
    import re
    from helpers import ROOT
    shader = (ROOT / "viewer/src/shaders/gi_warp.glsl.js").read_text()
    assert int(re.search(r"export const MAX_BASES = (\d+);", shader).group(1)) == bases.MAX_LIGHTS
