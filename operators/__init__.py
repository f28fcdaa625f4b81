"""Operators of the extension: settings (reset, presets) and the inspection tools."""
import bpy

from ..properties import PRESETS, apply_settings
from ..vpl_engine.settings import FIELDS
from .comparison import VPL_OT_render_comparison
from .vpls import VPL_OT_show_vpls


class VPL_OT_reset_settings(bpy.types.Operator):
    """Reset every VPL Render setting of the scene to its default"""
    bl_idname = "render.vpl_reset_settings"
    bl_label = "Reset VPL Settings"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return context.scene is not None

    def execute(self, context):
        for name in FIELDS:
            context.scene.vpl.property_unset(name)
        return {'FINISHED'}


class VPL_OT_apply_preset(bpy.types.Operator):
    """Set the VPL Render settings to a preset (seed, threads and memory budget stay)"""
    bl_idname = "render.vpl_apply_preset"
    bl_label = "Apply VPL Preset"
    bl_options = {'REGISTER', 'UNDO'}

    preset: bpy.props.EnumProperty(name="Preset", description="The preset to apply",
                                   items=[(key, name, description) for key, (name, description, _) in PRESETS.items()])

    @classmethod
    def poll(cls, context):
        return context.scene is not None

    @classmethod
    def description(cls, context, properties):
        return PRESETS[properties.preset][1]

    def execute(self, context):
        apply_settings(context.scene.vpl, PRESETS[self.preset][2])
        return {'FINISHED'}


CLASSES = (VPL_OT_reset_settings, VPL_OT_apply_preset, VPL_OT_show_vpls, VPL_OT_render_comparison)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
