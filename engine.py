"""The Blender render engine: export the depsgraph, run the core, hand the passes back.

Blender calls update_render_passes() then render() once per frame and view layer on a
fresh instance. Everything that can go wrong inside render() ends as one ERROR report
(which makes `bpy.ops.render.render` and `blender -b` fail), never as a traceback.
"""
import traceback

import numpy as np
import bpy

from .export import build_scene
from .properties import to_settings
from .vpl_engine import SceneError, SettingsError, render as render_passes
from .vpl_engine.passes import PASSES


def one_line(exc):
    """The message a user sees for an exception: our own errors as they are, others typed."""
    text = str(exc).strip().splitlines()
    text = text[0] if text else ""
    if isinstance(exc, (SceneError, SettingsError)):
        return text
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def write_passes(layer, images):
    """Copy the core's top-down RGBA arrays into a render layer (rows bottom-up)."""
    for spec in PASSES:
        image = images.get(spec.name)
        target = layer.passes.find_by_name(spec.name, "")
        if image is None or target is None:
            continue
        pixels = np.ascontiguousarray(image[::-1, :, :spec.channels], dtype=np.float32)
        target.rect.foreach_set(pixels.reshape(-1))


class VPLRenderEngine(bpy.types.RenderEngine):
    bl_idname = "VPL_RENDER"
    bl_label = "VPL"
    bl_use_shading_nodes_custom = False
    bl_use_postprocess = True
    bl_use_preview = False

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)

    def update_render_passes(self, scene=None, renderlayer=None):
        for spec in PASSES:
            self.register_pass(scene, renderlayer, spec.name, spec.channels, spec.chanid, spec.kind)

    def render(self, depsgraph):
        result = None
        try:
            settings = to_settings(depsgraph.scene.vpl)
            self.update_stats("", "Exporting scene")
            scene = build_scene(depsgraph, cancel=self.test_break)
            if scene is None:   # cancelled during export
                return
            reported = set()
            self.report_warnings(scene.warnings, reported)
            # Blender's render result covers the border region only: the whole window at (0, 0).
            width, height = scene.camera.window_size
            result = self.begin_result(0, 0, width, height, layer=depsgraph.view_layer.name)
            layer = result.layers[0]
            info = {}

            def progress(fraction, stats, partial):
                self.update_progress(fraction)
                if info.get("vpls_total"):
                    stats = f"{stats} | VPLs {info['vpls_done']:,}/{info['vpls_total']:,}"
                self.update_stats("", stats)
                if partial is not None:
                    write_passes(layer, partial)
                    self.update_result(result)

            images = render_passes(scene, settings, progress, self.test_break, info)
            write_passes(layer, images)
            self.report_warnings(info.get("warnings", ()), reported)
        except Exception as exc:  # noqa: BLE001 - every failure becomes a report, Blender keeps running
            if bpy.app.debug:
                traceback.print_exc()
            message = one_line(exc)
            self.report({'ERROR'}, message)
            self.error_set(message)
        finally:
            if result is not None:
                self.end_result(result)

    def report_warnings(self, warnings, reported):
        """One WARNING report per distinct message (the core repeats the scene's)."""
        for warning in warnings:
            if warning not in reported:
                reported.add(warning)
                self.report({'WARNING'}, warning)


def register():
    bpy.utils.register_class(VPLRenderEngine)


def unregister():
    bpy.utils.unregister_class(VPLRenderEngine)
