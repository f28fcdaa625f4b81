"""Operators of the extension: settings (reset, presets) and the inspection tools."""
import bpy
from bl_operators.presets import AddPresetBase

from ..properties import PRESET_SETTINGS, PRESETS, apply_settings
from ..vpl_engine.settings import FIELDS
from .comparison import VPL_OT_render_comparison
from .denoise_nodes import VPL_OT_add_denoise_nodes
from .vpls import VPL_OT_show_vpls

# The preset menu (ui.panels) and the folder of the user's presets under scripts/presets.
PRESET_MENU = "VPL_MT_presets"
PRESET_SUBDIR = "vpl_render/sampling"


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
        name, _, values = PRESETS[self.preset]
        apply_settings(context.scene.vpl, values)
        # - removes the preset last chosen in the menu (its label): this one, which it leaves.
        getattr(bpy.types, PRESET_MENU).bl_label = name
        return {'FINISHED'}


def active_user_preset():
    """The file of the user preset last chosen or saved in the preset menu, or None."""
    label = getattr(bpy.types, PRESET_MENU).bl_label
    return (bpy.utils.preset_find(label, PRESET_SUBDIR)
            or bpy.utils.preset_find(label, PRESET_SUBDIR, display_name=True))


class VPL_OT_add_preset(AddPresetBase, bpy.types.Operator):
    """Save the quality settings (those the built-in presets set) as a preset of your own"""
    bl_idname = "render.vpl_preset_add"
    bl_label = "Add VPL Preset"
    preset_menu = PRESET_MENU
    preset_subdir = PRESET_SUBDIR
    preset_defines = ["vpl = bpy.context.scene.vpl"]
    preset_values = [f"vpl.{name}" for name in PRESET_SETTINGS]

    @classmethod
    def description(cls, context, properties):
        if properties.remove_active:
            return "Remove the preset of your own last chosen in the preset menu"
        return cls.__doc__

    def execute(self, context):
        if self.remove_active and active_user_preset() is None:
            self.report({'WARNING'}, "Choose one of your own presets in the menu first: the built-in ones stay")
            return {'CANCELLED'}
        if not (self.remove_active or self.remove_name):
            name = bpy.path.display_name(self.as_filename(self.name))
            if not name:
                self.report({'WARNING'}, "Give the preset a name")
                return {'CANCELLED'}
            if name.lower() in {builtin.lower() for builtin, _, _ in PRESETS.values()}:
                self.report({'WARNING'}, f"'{name}' is a built-in preset: choose another name")
                return {'CANCELLED'}
        return super().execute(context)


CLASSES = (VPL_OT_reset_settings, VPL_OT_apply_preset, VPL_OT_add_preset, VPL_OT_show_vpls, VPL_OT_render_comparison,
           VPL_OT_add_denoise_nodes)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
