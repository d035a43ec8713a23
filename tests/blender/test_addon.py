"""The add-on in-process (bpy module): properties, polls, the bake operator against the CLI,
cancel, calibration, and the panels drawn into a recording layout."""

import json
import shutil
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import addon  # noqa: E402
from addon.blender import operators  # noqa: E402
from addon.core.store import BAKED, Store  # noqa: E402

from helpers import TINY_BAKE, run_farm  # noqa: E402


#: Tested on every Blender the extension claims (tests/blender/test_blender_versions.py).
pytestmark = pytest.mark.every_blender


@pytest.fixture
def scene(cornell_blend, tmp_path):
    # The artist's own file, in this test's folder: the bake saves it when it has changes.
    artist = tmp_path / "artist" / "cornell.blend"
    artist.parent.mkdir()
    shutil.copy(cornell_blend, artist)
    bpy.ops.wm.open_mainfile(filepath=str(artist), use_scripts=False)
    addon.register()
    sc = bpy.context.scene
    g = sc.gimap
    g.max_depth, g.prebake_levels, g.resolution, g.samples, g.denoise = 1, 1, 16, 16, False
    g.output_dir = str(tmp_path / "store")
    yield sc
    addon.unregister()


def test_property_defaults_and_limits(scene):
    g = scene.gimap
    fresh = type(g).bl_rna.properties
    assert fresh["max_depth"].default == 3 and fresh["resolution"].default == 64
    assert fresh["denoise"].default is True and fresh["bounds_source"].default == "SCENE"
    assert fresh["glossy"].default is True  # reflections, as the command line bakes them
    g.max_depth = 99
    assert g.max_depth == 16  # limits are in the definitions: bad values cannot be typed in
    g.resolution = 0
    assert g.resolution == 4
    g.noise_threshold = -1
    assert g.noise_threshold == 0.0
    g.samples = 0
    assert g.samples == 1


def test_bake_poll(scene):
    assert operators.GIMAP_OT_bake.poll(bpy.context)
    saved = bpy.data.filepath
    bpy.ops.wm.read_homefile(use_empty=True)  # an unsaved file: nothing for the farm to read
    assert not operators.GIMAP_OT_bake.poll(bpy.context)
    bpy.ops.wm.open_mainfile(filepath=saved, use_scripts=False)
    scene = bpy.context.scene
    assert operators.GIMAP_OT_bake.poll(bpy.context)
    scene.gimap.bounds_source = "OBJECT"
    assert not operators.GIMAP_OT_bake.poll(bpy.context)
    scene.gimap.bounds_object = scene.objects["tall_block"]
    assert operators.GIMAP_OT_bake.poll(bpy.context)


def snapshot(sc):
    r = sc.render
    return (sc.camera.name, r.engine, r.resolution_x, r.resolution_y, r.filepath,
            sc.cycles.samples, bpy.context.view_layer.use_pass_z, sc.frame_current,
            bpy.data.filepath)


def test_operator_writes_the_same_store_as_the_cli(scene, cornell_blend, tmp_path):
    before = snapshot(scene)
    assert bpy.ops.gimap.bake() == {"FINISHED"}
    assert snapshot(scene) == before  # the artist's scene is untouched
    assert bpy.context.window_manager.gimap_progress.fraction == 1.0
    cli_out = tmp_path / "cli_store"
    run_farm("bake", cornell_blend, "--out", cli_out, *TINY_BAKE, check=True)
    with Store(tmp_path / "store") as a, Store(cli_out) as b:
        la, lb = a.meta["light_key"], b.meta["light_key"]
        assert la == lb and a.tree == b.tree
        sa = {n.key: a.status(n.key, la) for n in a.nodes()}
        assert sa == {n.key: b.status(n.key, lb) for n in b.nodes()}
        for key, status in sa.items():
            if status == BAKED:
                ma, mb = a.read_map(key, la), b.read_map(key, lb)
                np.testing.assert_array_equal(ma.depth, mb.depth)
                np.testing.assert_allclose(ma.gi.astype(float), mb.gi.astype(float), atol=1e-2)


def test_the_store_records_the_artists_own_file_saved_first(scene, tmp_path):
    """A store baked from the add-on renders on demand: it names the artist's saved file (with
    the changes made before baking saved into it), never a temporary copy (issue 16)."""
    artist = Path(bpy.data.filepath)
    scene.objects["tall_block"].location.x += 0.01  # an unsaved change
    moved_x = scene.objects["tall_block"].location.x
    assert bpy.data.is_dirty
    assert bpy.ops.gimap.bake() == {"FINISHED"}
    assert Path(bpy.data.filepath) == artist  # saved in place, not as a copy
    with Store(tmp_path / "store") as store:
        assert Path(store.meta["blend_path"]) == artist.resolve()
    pytest.importorskip("fastapi", reason="the farm runs on its own Python, not in every Blender")
    from farm.service import Farm
    farm = Farm(tmp_path / "store", workers=1)
    assert farm.rendering and farm.blend == artist.resolve() and farm.not_rendering is None
    # The file the farm will render from holds the change the artist made before baking.
    bpy.ops.wm.open_mainfile(filepath=str(artist), use_scripts=False)
    assert bpy.context.scene.objects["tall_block"].location.x == pytest.approx(moved_x)


def test_selected_node_bakes_only_the_node_at_the_cursor(scene, tmp_path):
    scene.cursor.location = (-0.5, -0.5, 0.5)
    scene.gimap.overlay_level = 1
    assert bpy.ops.gimap.bake(selected_only=True) == {"FINISHED"}
    with Store(tmp_path / "store") as store:
        light = store.meta["light_key"]
        baked = [n.key for n in store.nodes() if store.status(n.key, light) == BAKED]
    assert baked == [8]


def test_cancel_half_way_keeps_finished_nodes_and_no_partial_files(scene, tmp_path):
    scene.gimap.resolution, scene.gimap.samples = 48, 128
    out = tmp_path / "store"

    def cancel_after_first_map():
        deadline = time.time() + 120
        while time.time() < deadline and not list(out.glob("maps/*/*/*.exr")):
            time.sleep(0.05)
        operators._cancel_requested = True

    threading.Thread(target=cancel_after_first_map, daemon=True).start()
    assert bpy.ops.gimap.bake() == {"CANCELLED"}
    finals = list(out.glob("maps/*/*/*.exr"))
    assert finals and not list(out.rglob("*.tmp"))
    with Store(out) as store:
        light = store.meta["light_key"]
        baked = [n.key for n in store.nodes() if store.status(n.key, light) == BAKED]
        assert sorted(int(p.stem) for p in finals) == sorted(baked) and len(baked) < 8
        for key in baked:
            assert store.read_map(key, light).gi.shape[0] == 6
    assert operators._job is None


def test_failed_background_bake_reports_and_leaves_the_scene(scene, tmp_path):
    before = snapshot(scene)
    blocked = tmp_path / "file"
    blocked.write_text("x")
    scene.gimap.output_dir = str(blocked / "store")
    with pytest.raises(RuntimeError, match="cannot be written"):  # the report, as an error
        bpy.ops.gimap.bake()
    assert bpy.context.window_manager.gimap_progress.text == "Failed"
    assert operators._job is None
    assert snapshot(scene) == before


def test_calibration_estimate_is_within_a_factor_of_two(scene, cornell_blend, tmp_path):
    assert bpy.ops.gimap.calibrate() == {"FINISHED"}
    g = scene.gimap
    nodes = len(operators.planned_nodes(bpy.context))
    estimate = operators.bake_estimate(bpy.context, g.seconds_per_face)["seconds"]
    proc = run_farm("bake", cornell_blend, "--out", tmp_path / "measured", *TINY_BAKE, "--json",
                    check=True)
    summary = json.loads(proc.stdout)
    measured = summary["seconds_per_node"] * nodes  # the skipped node would cost a render too
    assert measured / 2 <= estimate <= measured * 2, (estimate, measured)


def test_clear_deletes_only_a_store(scene, tmp_path):
    bpy.ops.gimap.bake()
    out = tmp_path / "store"
    assert (out / "store.sqlite").is_file()
    (out / "published").mkdir(exist_ok=True)  # what a farm on the store published
    (out / "published" / "a.png").write_bytes(b"x")
    (out / "notes.txt").write_text("the artist's")
    assert bpy.ops.gimap.clear() == {"FINISHED"}
    assert not (out / "store.sqlite").exists() and not (out / "maps").exists()
    assert not (out / "published").exists()  # no stale published file outlives its maps
    assert (out / "notes.txt").read_text() == "the artist's"  # nothing else in the folder
    assert not operators.GIMAP_OT_clear.poll(bpy.context)


def test_toggle_dynamic_and_export_bundle(scene, tmp_path):
    light = scene.objects["ceiling_light"]
    assert bpy.ops.gimap.toggle_dynamic(light="ceiling_light") == {"FINISHED"}
    assert not light.get("gimap_dynamic")
    bpy.ops.gimap.toggle_dynamic(light="ceiling_light")
    assert light.get("gimap_dynamic")
    assert bpy.ops.gimap.export_bundle() == {"FINISHED"}
    assert (tmp_path / "store" / "scene.glb").read_bytes()[:4] == b"glTF"


def test_publish_for_web_writes_a_folder_a_static_host_serves(scene, tmp_path):
    from addon.core import publish
    out = tmp_path / "web"
    scene.gimap.publish_dir = str(out)
    assert not operators.GIMAP_OT_publish.poll(bpy.context)  # nothing baked yet
    assert bpy.ops.gimap.bake() == {"FINISHED"}
    assert bpy.ops.gimap.publish() == {"FINISHED"}
    manifest = json.loads((out / "gimap.json").read_text())
    index = json.loads((out / manifest["nodes"][manifest["light_key"]]).read_text())
    with Store(tmp_path / "store") as store:
        baked = {n.key for n in store.nodes() if store.status(n.key, manifest["light_key"]) == BAKED}
    assert {row[0] for row in index["nodes"]} == baked
    assert (out / manifest["gltf_url"]).read_bytes()[:4] == b"glTF"
    assert (out / "index.html").is_file() == (publish.bundled_viewer() is not None)
    # Again: nothing is written twice; a folder that is a file is refused, nothing lost.
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    assert bpy.ops.gimap.publish() == {"FINISHED"}
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file() and p.name != "gimap.json"} \
        == {p: t for p, t in before.items() if p.name != "gimap.json"}
    (tmp_path / "a_file").write_text("mine")
    scene.gimap.publish_dir = str(tmp_path / "a_file")
    with pytest.raises(RuntimeError, match="is a file"):
        bpy.ops.gimap.publish()
    assert (tmp_path / "a_file").read_text() == "mine"


class RecordingLayout:
    """Stands in for bpy's UILayout in background mode, recording what a panel draws."""

    def __init__(self, rows, depth=0):
        self.rows, self.depth = rows, depth
        self.scale_y = 1.0
        self.enabled = True

    def _child(self, kind):
        self.rows.append(("  " * self.depth) + f"[{kind}]")
        return RecordingLayout(self.rows, self.depth + 1)

    def row(self, **kw):
        return self._child("row")

    def column(self, **kw):
        return self._child("column")

    def box(self):
        return self._child("box")

    def label(self, text="", icon=None):
        self.rows.append(("  " * self.depth) + text)

    def prop(self, data, name, text=None, **kw):
        value = getattr(data, name)
        label = text if text is not None else data.bl_rna.properties[name].name
        self.rows.append(("  " * self.depth) + f"{label}: {value}")

    def operator(self, idname, text=None, **kw):
        if text is None:  # Blender shows the operator's label
            category, name = idname.split(".")
            text = getattr(getattr(bpy.ops, category), name).get_rna_type().name
        self.rows.append(("  " * self.depth) + f"<{text}>")
        return type("Props", (), {})()

    def progress(self, factor=0.0, text=""):
        self.rows.append(("  " * self.depth) + f"[{factor:.0%}] {text}")


def test_panels_draw_what_the_artist_needs(scene):
    from addon.blender import panels
    rows = []
    for cls in panels.classes:
        rows.append(f"== {cls.bl_label}")
        cls.draw(SimpleNamespace(layout=RecordingLayout(rows)), bpy.context)
    text = "\n".join(rows)
    for expected in ("Depth: 1", "<Bake>", "<Selected Node>", "ceiling_light", "<Open Viewer>",
                     "<Export Viewer Bundle>", "<Publish for Web>", "nodes to prebake"):
        assert expected in text, text


def test_the_tree_panel_reports_skipped_and_moved_nodes_with_their_reasons(scene, tmp_path):
    from addon.blender import panels
    from addon.core.store import Store
    assert bpy.ops.gimap.bake() == {"FINISHED"}
    with Store(tmp_path / "store") as store:  # a node the parent predicts, as an adaptive bake
        store.mark_skipped(12, "not-needed", "node 1 predicts its GI within 4.2% (tolerance 15%)")
    scene.gimap.overlay_level = 1
    rows = []
    scene.cursor.location = (0.55, 0.55, 0.5)  # in node 11, whose centre is in the tall block
    panels.GIMAP_PT_tree.draw(SimpleNamespace(layout=RecordingLayout(rows)), bpy.context)
    text = "\n".join(rows)
    for expected in ("baked: 8", "skipped-not-needed: 1", "capture points moved off geometry: 1",
                     "At the cursor: node 11", "baked, capture point moved"):
        assert expected in text, text
    rows.clear()
    scene.cursor.location = (-0.5, -0.5, 1.5)  # node 12: the upper half, x and y low
    panels.GIMAP_PT_tree.draw(SimpleNamespace(layout=RecordingLayout(rows)), bpy.context)
    assert "node 1 predicts its GI within 4.2%" in "\n".join(rows)
