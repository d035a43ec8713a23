"""Operators of the GI Tree panel.

Baking runs in a background process of the same Blender (``blender -b FILE.blend -c gimap bake
...``, the CLI), watched by a timer-driven modal operator. We chose a process over rendering one
face per modal step because Blender stays fully responsive (a face can take seconds), the
artist's scene is never touched (the process reads the saved file), a crash in Cycles cannot
take the artist's session down, and the bake is exactly what the CLI would do.

The process bakes the artist's own saved file (the operator offers to save unsaved changes
first), and the store records that file: the farm renders missing nodes from it later. Progress
comes back as JSON lines on the process's stderr; Esc or Cancel writes ``stop`` to its stdin
(``--stop-on-stdin``, the same on every platform; Windows has no SIGTERM to catch), and the CLI
stops between faces (temporary files removed, finished nodes valid). Only a process that does
not stop within 30 s is killed.
"""

from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import threading
import time
import webbrowser
from pathlib import Path

import bpy
from bpy.props import BoolProperty, StringProperty

from ..core import overlay as core_overlay, planning, publish
from ..core.octree import Octree, key_level
from ..core.store import INDEX_NAME, StoreError, clear_store
from . import export, lights, preferences, render, runner, scene_query

PROGRESS_PREFIX = "GIMAP_PROGRESS "


def output_dir(context) -> Path:
    return Path(bpy.path.abspath(context.scene.gimap.output_dir)).resolve()


def scene_tree(context) -> Octree:
    """The octree the panel's settings describe (ValueError/KeyError for bad bounds)."""
    g = context.scene.gimap
    name = g.bounds_object.name if g.bounds_source == "OBJECT" and g.bounds_object else None
    lo, hi = scene_query.scene_bounds(context.scene, name)
    return Octree(lo, hi, g.max_depth)


def planned_nodes(context) -> list[int]:
    g, scene = context.scene.gimap, context.scene
    starts = [tuple(scene.camera.matrix_world.translation)] if scene.camera else []
    return planning.plan_prebake(scene_tree(context), min(g.prebake_levels, g.max_depth), starts,
                                 rings=not g.adaptive)


def bake_estimate(context, seconds_per_face: float, nodes: list[int] | None = None) -> dict:
    """overlay.estimate_bake for the planned nodes (``nodes`` if the caller has them) at the
    panel's settings."""
    g = context.scene.gimap
    nodes = planned_nodes(context) if nodes is None else nodes
    settings = g.bake_settings()
    coarse = sum(1 for k in nodes if key_level(k) < g.max_depth)
    factor = settings.for_level(0, 1).samples // settings.samples
    return core_overlay.estimate_bake(len(nodes), seconds_per_face, g.resolution,
                                      basis_count(context), g.glossy, coarse, factor)


def dynamic_count(scene) -> int:
    """How many lights of ``scene`` are marked dynamic."""
    return sum(1 for o in scene.objects if o.type == "LIGHT" and o.get(lights.DYNAMIC_PROP))


def basis_count(context) -> int:
    """The dynamic lights a bake gives a GI basis (0 when the panel's Light Bases is off):
    what estimate_bake needs."""
    return dynamic_count(context.scene) if context.scene.gimap.bases else 0


def bake_command(blend: Path, out: Path, args: list[str], context=None) -> tuple[list, dict]:
    """Command line and environment of a background bake of ``blend`` into ``out``.

    In Blender: the Blender binary (the preferences' one, or this one) with ``-c gimap``. With the
    bpy module (no Blender binary, e.g. the tests): this Python running the same CLI function.
    """
    prefs = preferences.get(context)
    binary = (prefs.blender_binary if prefs and prefs.blender_binary else bpy.app.binary_path)
    device = prefs.device if prefs else "auto"
    common = ["--out", str(out), *args, "--device", device, "--progress", "json", "--json",
              "--stop-on-stdin"]
    env = dict(os.environ)
    if binary and "python" not in Path(binary).name.lower():
        return [binary, "-b", str(blend), "--python-exit-code", "1", "-c", "gimap", "bake",
                *common], env
    package = __package__.rsplit(".", 1)[0]  # ...addon
    root = Path(sys.modules[package].__file__).resolve().parents[len(package.split("."))]
    env["PYTHONPATH"] = os.pathsep.join([str(root), env.get("PYTHONPATH", "")])
    code = (f"import sys; from {package}.blender import cli; "
            "sys.exit(cli.run(sys.argv[1:]))")
    return [sys.executable, "-c", code, str(blend), *common], env


class BakeJob:
    """A running background bake: the process, and its progress lines read by a thread."""

    def __init__(self, command, env):
        self.proc = subprocess.Popen(command, env=env, stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: queue.Queue = queue.Queue()
        self.stderr_tail: list[str] = []
        self.started = time.perf_counter()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stderr:
            if line.startswith(PROGRESS_PREFIX):
                self.lines.put(json.loads(line[len(PROGRESS_PREFIX):]))
            else:
                self.stderr_tail = (self.stderr_tail + [line.rstrip()])[-20:]

    def progress(self) -> list[dict]:
        out = []
        while True:
            try:
                out.append(self.lines.get_nowait())
            except queue.Empty:
                return out

    def summary(self) -> dict | None:
        text = self.proc.stdout.read() if self.proc.stdout else ""
        try:
            return json.loads(text.strip().splitlines()[-1])
        except (ValueError, IndexError):
            return None

    def stop(self, timeout=30.0):
        """Ask the bake to stop between faces (a line on its stdin); kill it only if it does
        not within ``timeout`` seconds."""
        if self.proc.poll() is None:
            try:
                self.proc.stdin.write("stop\n")
                self.proc.stdin.close()
            except OSError:  # it is exiting already
                pass
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


_job: BakeJob | None = None
_cancel_requested = False


class GIMAP_OT_bake(bpy.types.Operator):
    """Bake the GI map tree in a background Blender; Esc cancels (finished nodes are kept)"""

    bl_idname = "gimap.bake"
    bl_label = "Bake GI Tree"
    bl_options = {"REGISTER"}

    selected_only: BoolProperty(name="Selected Node Only", default=False,
                                description="Bake only the node at the 3D cursor")

    @classmethod
    def poll(cls, context):
        if _job is not None:
            cls.poll_message_set("A bake is already running")
            return False
        if context.scene is None:
            return False
        if not bpy.data.filepath:
            cls.poll_message_set("Save the file first: the bake and the farm read the saved file")
            return False
        g = context.scene.gimap
        if g.bounds_source == "OBJECT" and g.bounds_object is None:
            cls.poll_message_set("Choose the box object for the bounds")
            return False
        return True

    def args(self, context) -> list[str]:
        g = context.scene.gimap
        args = g.cli_arguments(adaptive=False if self.selected_only else None)
        if self.selected_only:
            tree = scene_tree(context)
            key = tree.locate_point_key(tuple(context.scene.cursor.location))
            if not key:
                raise ValueError("the 3D cursor is outside the octree bounds")
            level = min(g.overlay_level, g.max_depth)
            args += ["--nodes", str(key >> 3 * (g.max_depth - level))]
        return args

    def invoke(self, context, event):
        if bpy.data.is_dirty and event is not None and not bpy.app.background:
            return context.window_manager.invoke_confirm(
                self, event, title="Save and Bake", confirm_text="Save and Bake",
                message="The bake and the farm read the saved file: save the changes first?")
        return self.execute(context)

    def execute(self, context):
        global _job, _cancel_requested
        try:
            args = self.args(context)
            scene_tree(context)
        except (ValueError, KeyError) as err:
            self.report({"ERROR"}, f"Cannot bake: {err}")
            return {"CANCELLED"}
        if bpy.data.is_dirty:  # confirmed in invoke (a script calling the operator: its call)
            bpy.ops.wm.save_mainfile()
        # The artist's own file, never a temporary copy: the store records it and the farm
        # renders missing nodes from it.
        blend = Path(bpy.data.filepath).resolve()
        command, env = bake_command(blend, output_dir(context), args, context)
        _job, _cancel_requested = BakeJob(command, env), False
        wm = context.window_manager
        wm.gimap_progress.running, wm.gimap_progress.fraction = True, 0.0
        wm.gimap_progress.text = "Starting…"
        if context.window is not None and not bpy.app.background:
            self._timer = wm.event_timer_add(0.25, window=context.window)
            wm.progress_begin(0, 1)
            wm.modal_handler_add(self)
            return {"RUNNING_MODAL"}
        return self.wait(context)  # no window (background, tests): block, same reporting

    def wait(self, context):
        while _job.proc.poll() is None:
            if _cancel_requested:
                return self.finish(context, cancelled=True)
            self.update(context, _job)
            time.sleep(0.1)
        return self.finish(context)

    def update(self, context, job: BakeJob):
        wm = context.window_manager
        for info in job.progress():
            wm.gimap_progress.fraction = info["i"] / max(info["n"], 1)
            wm.gimap_progress.text = (f"node {info['i']}/{info['n']} (level {info['level']}) "
                                      f"{info['status']}, ETA {info['eta']:.0f}s")
            if not bpy.app.background:
                wm.progress_update(wm.gimap_progress.fraction)
                if context.workspace:
                    context.workspace.status_text_set(f"GI Tree: {wm.gimap_progress.text}")
        for area in (context.screen.areas if context.screen else []):
            if area.type == "VIEW_3D":
                area.tag_redraw()

    def modal(self, context, event):
        if event.type == "ESC" or _cancel_requested:
            return self.finish(context, cancelled=True)
        if event.type == "TIMER":
            self.update(context, _job)
            if _job.proc.poll() is not None:
                return self.finish(context)
        return {"PASS_THROUGH"}

    def finish(self, context, cancelled=False):
        global _job
        job, _job = _job, None
        if cancelled:
            job.stop()
        else:
            job.proc.wait()
        self.update(context, job)
        summary = job.summary()
        wm = context.window_manager
        if getattr(self, "_timer", None) is not None:
            wm.event_timer_remove(self._timer)
            wm.progress_end()
            if context.workspace:
                context.workspace.status_text_set(None)
        wm.gimap_progress.running = False
        seconds = time.perf_counter() - job.started
        if cancelled:
            wm.gimap_progress.text = "Cancelled; finished nodes are kept"
            self.report({"WARNING"}, f"GI Tree bake cancelled after {seconds:.1f}s; finished "
                                     "nodes are kept, bake again to resume")
            return {"CANCELLED"}
        if summary is None:
            tail = "; ".join(job.stderr_tail[-3:])
            wm.gimap_progress.text = "Failed"
            self.report({"ERROR"}, f"GI Tree bake failed (exit {job.proc.returncode}): {tail}")
            return {"CANCELLED"}
        text = f"GI Tree: {runner.counts_text(summary)} in {seconds:.1f}s"
        wm.gimap_progress.text, wm.gimap_progress.fraction = text, 1.0
        self.report({"INFO"} if summary["failed"] == 0 else {"WARNING"}, text)
        return {"FINISHED"}


class GIMAP_OT_cancel(bpy.types.Operator):
    """Stop the running bake; finished nodes stay valid"""

    bl_idname = "gimap.cancel"
    bl_label = "Cancel Bake"

    @classmethod
    def poll(cls, context):
        return _job is not None

    def execute(self, context):
        global _cancel_requested
        _cancel_requested = True
        return {"FINISHED"}


class GIMAP_OT_calibrate(bpy.types.Operator):
    """Render one face at the current settings to estimate bake time"""

    bl_idname = "gimap.calibrate"
    bl_label = "Estimate Bake Time"

    def execute(self, context):
        try:
            tree = scene_tree(context)
        except (ValueError, KeyError) as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        g = context.scene.gimap
        g.seconds_per_face = render.calibrate(context.scene, g.bake_settings(),
                                            tree.node_centre(1))
        est = bake_estimate(context, g.seconds_per_face)
        self.report({"INFO"}, f"About {est['seconds']:.0f}s and {est['bytes'] / 2**20:.1f} MiB")
        return {"FINISHED"}


class GIMAP_OT_clear(bpy.types.Operator):
    """Delete the baked maps and index in the output folder"""

    bl_idname = "gimap.clear"
    bl_label = "Clear Bake"

    @classmethod
    def poll(cls, context):
        return _job is None and (output_dir(context) / INDEX_NAME).is_file()

    def invoke(self, context, event):
        return context.window_manager.invoke_confirm(self, event)

    def execute(self, context):
        out = output_dir(context)
        try:
            clear_store(out)  # the maps and their published files go together
        except StoreError as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Cleared the store at {out}")
        return {"FINISHED"}


class GIMAP_OT_export_bundle(bpy.types.Operator):
    """Export scene.glb, the sky and the view transform beside the maps: the folder is what the
    farm serves to the viewer"""

    bl_idname = "gimap.export_bundle"
    bl_label = "Export Viewer Bundle"

    def execute(self, context):
        out = output_dir(context)
        try:
            out.mkdir(parents=True, exist_ok=True)
            path = export.export_gltf(out)
            export.export_world(out)
            export.export_view(out)
        except OSError as err:
            self.report({"ERROR"}, f"Cannot write {out}: {err.strerror}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"Exported {path}")
        return {"FINISHED"}


class GIMAP_OT_publish(bpy.types.Operator):
    """Write a folder any static web host serves (a CDN, GitHub Pages): the viewer, the scene
    and the baked GI maps, named by their content; publishing again writes only what changed"""

    bl_idname = "gimap.publish"
    bl_label = "Publish for Web"

    @classmethod
    def poll(cls, context):
        return _job is None and (output_dir(context) / INDEX_NAME).is_file()

    def execute(self, context):
        store, out = output_dir(context), Path(bpy.path.abspath(context.scene.gimap.publish_dir))
        try:
            if not (store / "scene.glb").is_file():  # a store baked before the export existed
                export.export_gltf(store)
            viewer = publish.bundled_viewer()
            summary = publish.publish(store, out.resolve(), viewer=viewer)
        except (publish.PublishError, StoreError) as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        except OSError as err:
            self.report({"ERROR"}, f"Cannot write {err.filename or out}: {err.strerror or err}")
            return {"CANCELLED"}
        self.report({"INFO"}, summary.line())
        if viewer is None:
            self.report({"WARNING"}, "The viewer app is not in this build: the folder holds the "
                                     "scene and the maps for a three.js app (gimap-three)")
        return {"FINISHED"}


class GIMAP_OT_toggle_dynamic(bpy.types.Operator):
    """Mark a light dynamic (its changes re-render GI) or static"""

    bl_idname = "gimap.toggle_dynamic"
    bl_label = "Toggle Dynamic Light"
    bl_options = {"REGISTER", "UNDO"}

    light: StringProperty(name="Light")

    def execute(self, context):
        obj = context.scene.objects.get(self.light)
        if obj is None or obj.type != "LIGHT":
            self.report({"ERROR"}, f"No light named {self.light!r}")
            return {"CANCELLED"}
        obj[lights.DYNAMIC_PROP] = not obj.get(lights.DYNAMIC_PROP, False)
        return {"FINISHED"}


class GIMAP_OT_open_viewer(bpy.types.Operator):
    """Open the farm's viewer in the web browser"""

    bl_idname = "gimap.open_viewer"
    bl_label = "Open Viewer"

    def execute(self, context):
        prefs = preferences.get(context)
        url = prefs.farm_url if prefs else "http://127.0.0.1:8000"
        webbrowser.open(url)
        return {"FINISHED"}


classes = (GIMAP_OT_bake, GIMAP_OT_cancel, GIMAP_OT_calibrate, GIMAP_OT_clear,
           GIMAP_OT_export_bundle, GIMAP_OT_publish, GIMAP_OT_toggle_dynamic,
           GIMAP_OT_open_viewer)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister():
    if _job is not None:
        _job.stop()
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
