"""Operators of the extension."""
import bpy

from ..vpl_engine.settings import FIELDS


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


CLASSES = (VPL_OT_reset_settings,)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
