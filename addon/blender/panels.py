"""The "GI Tree" sidebar panel (3D Viewport > Sidebar) and its sub-panels."""

import bpy

from . import operators, overlay, preferences
from .lights import DYNAMIC_PROP


class GIMAP_PanelMixin:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "GI Tree"

    @classmethod
    def poll(cls, context):
        return context.scene is not None and hasattr(context.scene, "gimap")


class GIMAP_PT_main(GIMAP_PanelMixin, bpy.types.Panel):
    bl_label = "GI Map Tree"

    def draw(self, context):
        progress = context.window_manager.gimap_progress
        if progress.running or progress.text:
            col = self.layout.column(align=True)
            if progress.running:
                col.progress(factor=progress.fraction, text=progress.text)
            else:
                col.label(text=progress.text)


class GIMAP_PT_tree(GIMAP_PanelMixin, bpy.types.Panel):
    bl_label = "Tree"
    bl_parent_id = "GIMAP_PT_main"

    def draw(self, context):
        g, layout = context.scene.gimap, self.layout
        layout.prop(g, "bounds_source")
        if g.bounds_source == "OBJECT":
            layout.prop(g, "bounds_object")
        try:
            tree = operators.scene_tree(context)
            planned = operators.planned_nodes(context)
            nodes = len(planned)
        except (ValueError, KeyError) as err:
            layout.label(text=str(err), icon="ERROR")
            return
        box = layout.box().column(align=True)
        box.label(text="Min  " + "  ".join(f"{v:.2f}" for v in tree.bounds_min))
        box.label(text="Max  " + "  ".join(f"{v:.2f}" for v in tree.bounds_max))
        layout.prop(g, "max_depth")
        layout.prop(g, "prebake_levels")
        layout.label(text=f"{nodes} nodes to prebake, {8 ** g.max_depth} leaves")
        row = layout.row(align=True)
        if g.seconds_per_face > 0:
            est = operators.bake_estimate(context, g.seconds_per_face, planned)
            row.label(text=f"≈ {est['seconds']:.0f} s, {est['bytes'] / 2 ** 20:.1f} MiB")
        row.operator("gimap.calibrate", text="Estimate", icon="TIME")
        row = layout.row(align=True)
        row.prop(g, "show_overlay", toggle=True, icon="MESH_CUBE")
        row.prop(g, "overlay_level", text="Level")
        draw_store_report(layout, overlay.store_report(context))


def draw_store_report(layout, report) -> None:
    """Counts by status (skipped ones by reason) and the node at the 3D cursor."""
    if report is None:
        layout.label(text="Not baked yet", icon="INFO")
        return
    col = layout.box().column(align=True)
    counts = report["counts"]
    for status in ("baked", "queued", "failed", "skipped-invalid", "skipped-not-needed",
                   "missing"):
        if counts.get(status):
            col.label(text=f"{status}: {counts[status]}",
                      icon="ERROR" if status in ("failed", "skipped-invalid") else "DOT")
    if report["moved"]:
        col.label(text=f"capture points moved off geometry: {report['moved']}")
    cursor = report["cursor"]
    if cursor:
        col = layout.box().column(align=True)
        col.label(text=f"At the cursor: node {cursor['key']} (level {cursor['level']})",
                  icon="PIVOT_CURSOR")
        col.label(text=cursor["status"] + (", capture point moved" if cursor["moved"] else ""))
        if cursor["reason"]:
            col.label(text=cursor["reason"])


class GIMAP_PT_bake(GIMAP_PanelMixin, bpy.types.Panel):
    bl_label = "Bake"
    bl_parent_id = "GIMAP_PT_main"

    def draw(self, context):
        g, layout = context.scene.gimap, self.layout
        col = layout.column(align=True)
        for name in ("resolution", "samples", "coarse_sample_factor", "noise_threshold",
                     "bounces"):
            col.prop(g, name)
        row = layout.row(align=True)
        row.prop(g, "denoise")
        row.prop(g, "glossy")
        row = layout.row(align=True)
        row.prop(g, "adaptive")
        sub = row.row()
        sub.active = g.adaptive
        sub.prop(g, "split_tolerance", text="Tolerance")
        row = layout.row(align=True)
        row.scale_y = 1.4
        row.operator("gimap.bake", text="Bake", icon="RENDER_STILL")
        op = row.operator("gimap.bake", text="Selected Node", icon="PIVOT_CURSOR")
        op.selected_only = True
        row = layout.row(align=True)
        row.operator("gimap.cancel", icon="CANCEL")
        row.operator("gimap.clear", icon="TRASH")


class GIMAP_PT_lights(GIMAP_PanelMixin, bpy.types.Panel):
    bl_label = "Lights"
    bl_parent_id = "GIMAP_PT_main"

    def draw(self, context):
        lights = [o for o in context.scene.objects if o.type == "LIGHT"]
        if not lights:
            self.layout.label(text="No lights in the scene")
        for obj in lights:
            dynamic = bool(obj.get(DYNAMIC_PROP, False))
            row = self.layout.row()
            row.label(text=obj.name, icon="LIGHT")
            op = row.operator("gimap.toggle_dynamic", text="Dynamic" if dynamic else "Static",
                              icon="CHECKBOX_HLT" if dynamic else "CHECKBOX_DEHLT",
                              depress=dynamic)
            op.light = obj.name
        g = context.scene.gimap
        dynamic = operators.dynamic_count(context.scene)
        if dynamic:
            self.layout.prop(g, "bases")
            if g.bases:
                self.layout.label(text=f"{dynamic + 1} GI bases a node: {dynamic + 1} renders "
                                       f"a face, not 1", icon="INFO")


class GIMAP_PT_output(GIMAP_PanelMixin, bpy.types.Panel):
    bl_label = "Output"
    bl_parent_id = "GIMAP_PT_main"

    def draw(self, context):
        self.layout.prop(context.scene.gimap, "output_dir", text="")
        self.layout.operator("gimap.export_bundle", icon="EXPORT")
        self.layout.prop(context.scene.gimap, "publish_dir", text="")
        self.layout.operator("gimap.publish", icon="WORLD")


class GIMAP_PT_farm(GIMAP_PanelMixin, bpy.types.Panel):
    bl_label = "Farm"
    bl_parent_id = "GIMAP_PT_main"

    def draw(self, context):
        prefs = preferences.get(context)
        self.layout.label(text=prefs.farm_url if prefs else "http://127.0.0.1:8000")
        self.layout.operator("gimap.open_viewer", icon="URL")


classes = (GIMAP_PT_main, GIMAP_PT_tree, GIMAP_PT_bake, GIMAP_PT_lights, GIMAP_PT_output,
           GIMAP_PT_farm)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
