"""Render Comparison: the scene rendered by VPL and by Cycles, side by side in one image.

Both renders go through Blender's own render pipeline (same camera, resolution, border
and colour management); each Render Result is read back through a temporary float EXR,
since a Render Result's pixels are not readable from Python. The image holds VPL on the
left and Cycles on the right, scene-linear, as the image IMAGE_NAME.
"""
import os
import tempfile

import bpy
import numpy as np

IMAGE_NAME = "VPL | Cycles"
ENGINES = ("VPL_RENDER", "CYCLES")


class _Restore:
    """Sets attributes for the duration of a with-block, then puts the old values back in
    the same order (Blender 5's media_type resets file_format, file_format color_depth)."""

    def __init__(self, *changes):
        self.changes = changes   # (owner, attribute, value)
        self.saved = []

    def __enter__(self):
        # Read everything before writing anything: one setting may change another.
        self.saved = [(owner, name, getattr(owner, name)) for owner, name, _ in self.changes if hasattr(owner, name)]
        for owner, name, value in self.changes:
            if hasattr(owner, name):
                setattr(owner, name, value)
        return self

    def __exit__(self, *exc):
        for owner, name, value in self.saved:
            setattr(owner, name, value)


def render_pixels(scene, engine):
    """The Combined pass of `scene` rendered by `engine`: (H, W, 4) float32, rows bottom-up."""
    image_settings = scene.render.image_settings
    with tempfile.TemporaryDirectory(prefix="vpl_compare_") as folder:
        path = os.path.join(folder, f"{engine.lower()}.exr")
        with _Restore((scene.render, "engine", engine), (image_settings, "media_type", "IMAGE"),
                      (image_settings, "file_format", "OPEN_EXR"), (image_settings, "color_depth", "32")):
            bpy.ops.render.render(scene=scene.name)
            bpy.data.images["Render Result"].save_render(path, scene=scene)
        image = bpy.data.images.load(path, check_existing=False)
        try:
            width, height = image.size
            pixels = np.empty(width * height * 4, np.float32)
            image.pixels.foreach_get(pixels)
        finally:
            bpy.data.images.remove(image)
    return pixels.reshape(height, width, 4)


def render_comparison(scene, cycles_samples=0):
    """Render `scene` with VPL and Cycles -> the Image IMAGE_NAME, VPL left, Cycles right.

    `cycles_samples` > 0 overrides Cycles' sample count for this render only."""
    vpl = render_pixels(scene, ENGINES[0])
    with _Restore(*([(scene.cycles, "samples", cycles_samples)] if cycles_samples > 0 else [])):
        cycles = render_pixels(scene, ENGINES[1])
    side_by_side = np.concatenate([vpl, cycles], axis=1)
    height, width = side_by_side.shape[:2]
    image = bpy.data.images.get(IMAGE_NAME)
    if image is not None and (tuple(image.size) != (width, height) or not image.is_float):
        bpy.data.images.remove(image)
        image = None
    if image is None:
        image = bpy.data.images.new(IMAGE_NAME, width, height, alpha=True, float_buffer=True)
    image.pixels.foreach_set(side_by_side.reshape(-1))
    image.update()
    return image


class VPL_OT_render_comparison(bpy.types.Operator):
    """Render the scene with VPL and with Cycles and show both side by side in one image (VPL left)"""
    bl_idname = "render.vpl_comparison"
    bl_label = "Render Comparison"
    bl_options = {'REGISTER'}

    cycles_samples: bpy.props.IntProperty(
        name="Cycles Samples", description="Cycles samples for the comparison; 0 keeps the scene's Cycles settings",
        default=128, min=0, soft_max=4096)

    @classmethod
    def poll(cls, context):
        return context.scene is not None and context.scene.camera is not None

    def execute(self, context):
        try:
            image = render_comparison(context.scene, self.cycles_samples)
        except RuntimeError as exc:
            self.report({'ERROR'}, str(exc).strip().splitlines()[0] if str(exc).strip() else "render failed")
            return {'CANCELLED'}
        for area in context.screen.areas if context.screen else ():
            if area.type == 'IMAGE_EDITOR':
                area.spaces.active.image = image
                break
        self.report({'INFO'}, f"'{image.name}': VPL left, Cycles right")
        return {'FINISHED'}
