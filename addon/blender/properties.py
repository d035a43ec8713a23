"""Scene properties of the GI Tree panel: bounds, depth, bake settings, output, overlay."""

import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty,
                       StringProperty)

from ..core.settings import MAX_BOUNCES, MAX_RESOLUTION, MAX_SAMPLES, BakeSettings
from ..core.tolerances import MAX_LEVEL, SPLIT_TOLERANCE

_DEFAULTS = BakeSettings()


class GIMAP_PG_settings(bpy.types.PropertyGroup):
    """GI Map Tree settings of a scene"""

    bounds_source: EnumProperty(
        name="Bounds", default="SCENE",
        items=[("SCENE", "Whole Scene", "The box of all visible meshes"),
               ("OBJECT", "Box Object", "The box of a chosen object")])
    bounds_object: PointerProperty(name="Box", type=bpy.types.Object,
                                   description="Object whose bounding box is the octree's root")
    max_depth: IntProperty(name="Depth", default=3, min=0, max=MAX_LEVEL, soft_max=6,
                           description="Level of the leaves")
    prebake_levels: IntProperty(name="Prebake Levels", default=1, min=0, max=MAX_LEVEL,
                                soft_max=4, description="Bake every node of levels 0..K")
    resolution: IntProperty(name="Face Resolution", default=_DEFAULTS.resolution, min=4,
                            max=MAX_RESOLUTION, soft_max=512, subtype="PIXEL")
    samples: IntProperty(name="Samples", default=_DEFAULTS.samples, min=1, max=MAX_SAMPLES,
                         soft_max=4096)
    noise_threshold: FloatProperty(name="Noise Threshold", default=_DEFAULTS.noise_threshold,
                                   min=0.0, max=0.5, precision=3,
                                   description="Adaptive sampling threshold; 0 turns it off")
    coarse_sample_factor: IntProperty(
        name="Coarse Samples", default=_DEFAULTS.coarse_sample_factor, min=1, max=MAX_SAMPLES,
        soft_max=16,
        description="The nodes above the leaf level take this many times the samples: their "
                    "maps serve every cell below them that is not baked")
    bounces: IntProperty(name="Bounces", default=_DEFAULTS.max_bounces, min=0, max=MAX_BOUNCES,
                         soft_max=32)
    denoise: BoolProperty(name="Denoise", default=_DEFAULTS.denoise,
                          description="OpenImageDenoise on the GI pass")
    glossy: BoolProperty(name="Reflections", default=_DEFAULTS.glossy,
                         description="Also store the radiance each node sees: reflections on mirrors and metals")
    bases: BoolProperty(name="Light Bases", default=_DEFAULTS.bases,
                        description="Also store a GI basis per dynamic light, so that its "
                                    "energy, colour and on/off need no render (one more "
                                    "render per dynamic light)")
    adaptive: BoolProperty(name="Adaptive", default=False,
                           description="Bake the whole tree to its depth, splitting a node only "
                                       "where its children's GI differs from what warping its "
                                       "own cube predicts (cheap probe renders decide)")
    split_tolerance: FloatProperty(name="Split Tolerance", default=SPLIT_TOLERANCE, min=0.0,
                                   max=2.0, precision=3, subtype="FACTOR",
                                   description="Relative GI error above which a node is split")
    output_dir: StringProperty(name="Output", default="//gimap_store", subtype="DIR_PATH",
                               description="Store folder (maps, index, scene.glb)")
    publish_dir: StringProperty(name="Web Folder", default="//gimap_web", subtype="DIR_PATH",
                                description="Where Publish for Web writes a folder any static "
                                            "host serves (the viewer, the scene, the maps)")
    show_overlay: BoolProperty(name="Show Octree", default=False,
                               description="Draw the node boxes in the viewport")
    overlay_level: IntProperty(name="Overlay Level", default=1, min=0, max=MAX_LEVEL,
                               soft_max=5)
    seconds_per_face: FloatProperty(name="Calibrated Seconds per Face", default=0.0, min=0.0,
                                    options={"SKIP_SAVE"})

    def bake_settings(self) -> BakeSettings:
        return BakeSettings(resolution=self.resolution, samples=self.samples,
                            noise_threshold=self.noise_threshold, max_bounces=self.bounces,
                            denoise=self.denoise, glossy=self.glossy, bases=self.bases,
                            coarse_sample_factor=self.coarse_sample_factor)

    def cli_arguments(self, adaptive: bool | None = None) -> list[str]:
        """The bake CLI's arguments for these settings (the operator and CLI share one path).

        ``adaptive`` overrides the property (a single-node bake is never adaptive)."""
        args = ["--depth", str(self.max_depth), "--levels", str(min(self.prebake_levels,
                                                                    self.max_depth)),
                "--res", str(self.resolution), "--samples", str(self.samples),
                "--noise-threshold", f"{self.noise_threshold:.6g}",
                "--coarse-sample-factor", str(self.coarse_sample_factor),
                "--bounces", str(self.bounces),
                "--denoise" if self.denoise else "--no-denoise",
                "--glossy" if self.glossy else "--no-glossy",
                "--bases" if self.bases else "--no-bases"]
        if self.bounds_source == "OBJECT" and self.bounds_object is not None:
            args += ["--bounds", self.bounds_object.name]
        if self.adaptive if adaptive is None else adaptive:
            args += ["--adaptive", "--split-tolerance", f"{self.split_tolerance:.6g}"]
        return args

    @classmethod
    def register(cls):
        bpy.types.Scene.gimap = PointerProperty(type=cls)

    @classmethod
    def unregister(cls):
        del bpy.types.Scene.gimap


class GIMAP_PG_progress(bpy.types.PropertyGroup):
    """Progress of the running background bake (window manager, not saved)"""

    running: BoolProperty(default=False)
    fraction: FloatProperty(default=0.0, min=0.0, max=1.0, subtype="FACTOR")
    text: StringProperty(default="")

    @classmethod
    def register(cls):
        bpy.types.WindowManager.gimap_progress = PointerProperty(type=cls)

    @classmethod
    def unregister(cls):
        del bpy.types.WindowManager.gimap_progress


classes = (GIMAP_PG_settings, GIMAP_PG_progress)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
