"""Render properties panels for the VPL engine, and the standard panels it opts into."""
import bpy

from ..engine import VPLRenderEngine, flag_owner
from ..operators import (PRESET_MENU, PRESET_SUBDIR, VPL_OT_add_denoise_nodes, VPL_OT_add_preset, VPL_OT_apply_preset,
                         VPL_OT_render_comparison, VPL_OT_reset_settings, VPL_OT_show_vpls)
from ..properties import PRESETS
from ..vpl_engine.passes import DENOISING_FLAG, LIGHT_CATEGORIES, MATERIAL_INDEX, OBJECT_INDEX, PASSES

ENGINE = VPLRenderEngine.bl_idname

# (label, property toggled in the header or None, properties drawn, closed by default)
LAYOUT = (
    ("Sampling", None, ("noise_threshold", "time_limit", "auto_samples", "aa_samples", "direct_samples",
                        "emission_samples", "global_samples", "pixel_filter", "filter_width", "seed"), False),
    ("Denoise", "use_denoising", (), True),
    ("Light Paths", None, ("max_bounces", "max_specular_depth"), False),
    ("VPLs", None, ("distribution", "num_vpls", "vpl_passes", "interleave_passes", "camera_points",
                    "relative_contributions", "contribution_floor", "metropolis_floor",
                    "metropolis_large_step", "metropolis_tries", "metropolis_step_size", "keep_vpls",
                    "global_method", "interleave_size", "tile_cut", "tile_points", "stochastic_cut", "max_cut",
                    "cut_error"), False),
    ("Clamping", None, ("clamp", "progressive_clamp", "use_vsl", "vsl_radius", "glossy_route"), False),
    ("Local VPLs", "use_local", ("local_method", "local_per_pixel", "local_tile_size", "local_visibility",
                                 "local_glass_samples", "local_near_samples", "local_clamp"), False),
    ("Performance", None, ("threads", "memory_budget_mb"), True),
)

# Sub-panels: label -> the label of the panel they sit in (Cycles' Sampling > Denoise).
PARENTS = {"Denoise": "Sampling"}

# A property greyed out unless another one has one of the given values.
ACTIVE_IF = {
    "noise_threshold": ("auto_samples", (True,)),
    **{name: ("auto_samples", (False,)) for name in ("aa_samples", "num_vpls", "vpl_passes", "interleave_passes",
                                                      "local_per_pixel")},
    "filter_width": ("pixel_filter", ("BLACKMAN_HARRIS",)),
    "interleave_size": ("global_method", ("ALL",)),
    "clamp": ("use_vsl", (False,)),
    "progressive_clamp": ("use_vsl", (False,)),
    "vsl_radius": ("use_vsl", (True,)),
    "glossy_route": ("use_vsl", (False,)),
    "local_tile_size": ("local_method", ("TILES",)),
    "local_visibility": ("local_method", ("TILES",)),
    "camera_points": ("distribution", ("REJECTION", "METROPOLIS")),
    "relative_contributions": ("distribution", ("REJECTION", "METROPOLIS")),
    "contribution_floor": ("distribution", ("REJECTION",)),
    "metropolis_floor": ("distribution", ("METROPOLIS",)),
    "metropolis_large_step": ("distribution", ("METROPOLIS",)),
    "metropolis_tries": ("distribution", ("METROPOLIS",)),
    "metropolis_step_size": ("distribution", ("METROPOLIS",)),
    "keep_vpls": ("distribution", ("REJECTION", "METROPOLIS")),
    "tile_cut": ("global_method", ("TILED_STOCHASTIC_LIGHTCUTS",)),
    "tile_points": ("global_method", ("TILED_STOCHASTIC_LIGHTCUTS",)),
    "stochastic_cut": ("global_method", ("STOCHASTIC_LIGHTCUTS",)),
    "max_cut": ("global_method", ("LIGHTCUTS",)),
    "cut_error": ("global_method", ("LIGHTCUTS",)),
}

# Standard Blender panels that work for any engine (output, colour management, the View
# Layer Passes parent and its Light Groups list, which Cycles draws too, lights, world and
# material node surfaces). Missing names (other Blender versions) are skipped.
STANDARD_PANELS = (
    "RENDER_PT_format", "RENDER_PT_frame_range", "RENDER_PT_time_stretching", "RENDER_PT_stereoscopy",
    "RENDER_PT_output", "RENDER_PT_output_views", "RENDER_PT_output_color_management",
    "RENDER_PT_output_pixel_density", "RENDER_PT_encoding", "RENDER_PT_encoding_video",
    "RENDER_PT_encoding_audio", "RENDER_PT_post_processing", "RENDER_PT_stamp", "RENDER_PT_stamp_note",
    "RENDER_PT_stamp_burn", "RENDER_PT_color_management", "RENDER_PT_color_management_curves",
    "RENDER_PT_color_management_white_balance", "RENDER_PT_color_management_advanced",
    "RENDER_PT_color_management_working_space",
    "VIEWLAYER_PT_context_layer", "VIEWLAYER_PT_layer", "VIEWLAYER_PT_layer_passes",
    "VIEWLAYER_PT_layer_passes_lightgroups",
    "DATA_PT_context_light", "DATA_PT_EEVEE_light", "DATA_PT_spot", "DATA_PT_custom_props_light",
    "WORLD_PT_context_world", "EEVEE_WORLD_PT_surface", "WORLD_PT_custom_props",
    "EEVEE_MATERIAL_PT_context_material", "EEVEE_MATERIAL_PT_surface", "MATERIAL_PT_custom_props",
)


def split_layout(layout):
    """`layout` with labels left of the values, as Cycles' panels draw."""
    layout.use_property_split = True
    layout.use_property_decorate = False
    return layout


class VPLPanel:
    bl_space_type = 'PROPERTIES'
    bl_region_type = 'WINDOW'
    bl_context = "render"
    COMPAT_ENGINES = {ENGINE}
    header_property = None
    properties = ()

    @classmethod
    def poll(cls, context):
        return context.engine in cls.COMPAT_ENGINES

    def draw_header(self, context):
        if self.header_property:
            self.layout.prop(context.scene.vpl, self.header_property, text="")

    def draw(self, context):
        settings = context.scene.vpl
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = True
        col = layout.column()
        col.active = not self.header_property or getattr(settings, self.header_property)
        for name in self.properties:
            row = col.row()
            if name in ACTIVE_IF:
                other, values = ACTIVE_IF[name]
                row.active = getattr(settings, other) in values
            row.prop(settings, name)


class VPL_MT_presets(bpy.types.Menu):
    """Settings presets: every quality setting at once. The built-in ones, then your own
    (Python files in the presets folder, as Blender's presets)"""
    bl_idname = PRESET_MENU
    bl_label = "VPL Presets"
    preset_subdir = PRESET_SUBDIR
    preset_operator = "script.execute_preset"

    def draw(self, context):
        for key, (name, _, _) in PRESETS.items():
            self.layout.operator(VPL_OT_apply_preset.bl_idname, text=name).preset = key
        if bpy.utils.preset_paths(PRESET_SUBDIR):   # once a preset of the user's is saved
            self.layout.separator()
            self.draw_preset(context)


def _draw_presets_and_reset(self, context):
    row = self.layout.row(align=True)
    row.menu(VPL_MT_presets.bl_idname, text="", icon='PRESET')
    row.operator(VPL_OT_add_preset.bl_idname, text="", icon='ADD')
    row.operator(VPL_OT_add_preset.bl_idname, text="", icon='REMOVE').remove_active = True
    self.layout.operator(VPL_OT_reset_settings.bl_idname, text="", icon='LOOP_BACK', emboss=False)


def _idname(label):
    return "VPL_PT_" + label.lower().replace(" ", "_")


def _panel(index, label, header_property, properties, closed):
    attrs = dict(bl_label=label, header_property=header_property, properties=properties)
    if closed:
        attrs["bl_options"] = {'DEFAULT_CLOSED'}
    if index == 0:
        attrs["draw_header_preset"] = _draw_presets_and_reset
    if label in PARENTS:
        attrs["bl_parent_id"] = _idname(PARENTS[label])
    return type(_idname(label), (VPLPanel, bpy.types.Panel), attrs)


CLASSES = tuple(_panel(index, *entry) for index, entry in enumerate(LAYOUT))


class VPL_PT_inspect(VPLPanel, bpy.types.Panel):
    """Tools that show how the render came about"""
    bl_label = "Inspect"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        col = self.layout.column(align=True)
        col.operator(VPL_OT_show_vpls.bl_idname, icon='LIGHT_POINT')
        col.operator(VPL_OT_render_comparison.bl_idname, icon='IMAGE_REFERENCE')


class VPL_PT_performance_final_render(VPLPanel, bpy.types.Panel):
    """Blender's own render option that this engine honours, where Cycles draws it"""
    bl_label = "Final Render"
    bl_parent_id = "VPL_PT_performance"

    def draw(self, context):
        layout = split_layout(self.layout)
        # Keeps the exported scene, Embree scene and light-tracing VPLs between frames.
        layout.column().prop(context.scene.render, "use_persistent_data", text="Persistent Data")


class VPL_PT_passes_data(VPLPanel, bpy.types.Panel):
    """View Layer > Passes > Data: the data passes' flags, as Cycles draws them (Blender's
    own Data panels are EEVEE's and Workbench's, with passes this engine has not)"""
    bl_label = "Data"
    bl_context = "view_layer"
    bl_parent_id = "VIEWLAYER_PT_layer_passes"

    def draw(self, context):
        layout = split_layout(self.layout)
        data = [spec for spec in PASSES if spec.is_data and spec.panel == "Data"]
        indexes = (OBJECT_INDEX, MATERIAL_INDEX)
        for heading, specs in (("Include", [s for s in data if s.name not in indexes]),
                               ("Indexes", [s for s in data if s.name in indexes])):
            col = layout.column(heading=heading, align=True)
            for flag in dict.fromkeys(spec.view_layer_flag for spec in specs):   # one for the Denoising passes
                owner, name = flag_owner(context.view_layer, flag)
                if owner is not None:
                    col.prop(owner, name, **({"text": "Denoising Data"} if flag == DENOISING_FLAG else {}))


class VPL_PT_passes_denoise(VPLPanel, bpy.types.Panel):
    """View Layer > Passes > Denoise: a compositor Denoise node tree fed by the Denoising
    Data passes, the alternative to Render > Sampling > Denoise"""
    bl_label = "Denoise"
    bl_context = "view_layer"
    bl_parent_id = "VIEWLAYER_PT_layer_passes"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        self.layout.operator(VPL_OT_add_denoise_nodes.bl_idname, icon='NODE_COMPOSITING')


class VPL_PT_passes_light(VPLPanel, bpy.types.Panel):
    """View Layer > Passes > Light: Cycles' Diffuse, Glossy and Transmission Direct /
    Indirect / Color flags and its Emission and Environment ones, under Cycles' headings
    (this engine has no Volume, Ambient Occlusion or Shadow Catcher passes)"""
    bl_label = "Light"
    bl_context = "view_layer"
    bl_parent_id = "VIEWLAYER_PT_layer_passes"

    def draw(self, context):
        layout = split_layout(self.layout)
        light = [spec for spec in PASSES if spec.is_data and spec.panel == "Light"]
        for heading in (*LIGHT_CATEGORIES, "Other"):
            col = layout.column(heading=heading, align=True)
            for spec in light:
                category, _, kind = spec.name.partition(" ")
                if category == heading:
                    col.prop(context.view_layer, spec.view_layer_flag, text=kind)
                elif heading == "Other" and category not in LIGHT_CATEGORIES:
                    col.prop(context.view_layer, spec.view_layer_flag)


def draw_light_group(layout, owner, view_layer):
    """`owner`'s (an Object's or the World's) light group, as Cycles draws it: a search
    among the view layer's light groups that takes any name, and a button adding the
    name typed to the view layer's list when it is not in it."""
    row = split_layout(layout).row(align=True)
    sub = row.column(align=True)
    sub.prop_search(owner, "lightgroup", view_layer, "lightgroups", text="Light Group", results_are_suggestions=True)
    sub = row.column(align=True)
    sub.enabled = bool(owner.lightgroup) and not any(group.name == owner.lightgroup for group in view_layer.lightgroups)
    sub.operator("scene.view_layer_add_lightgroup", icon='ADD', text="").name = owner.lightgroup


class VPL_PT_object_light_group(VPLPanel, bpy.types.Panel):
    """Object > Light Group: the light group of the object's light or emission"""
    bl_label = "Light Group"
    bl_context = "object"
    bl_options = {'DEFAULT_CLOSED'}

    @classmethod
    def poll(cls, context):
        return context.object is not None and super().poll(context)

    def draw(self, context):
        draw_light_group(self.layout, context.object, context.view_layer)


class VPL_PT_world_light_group(VPLPanel, bpy.types.Panel):
    """World > Light Group: the light group of the world's light"""
    bl_label = "Light Group"
    bl_context = "world"

    @classmethod
    def poll(cls, context):
        return context.world is not None and super().poll(context)

    def draw(self, context):
        draw_light_group(self.layout, context.world, context.view_layer)


# Registered besides the settings panels (which draw FIELDS only).
EXTRA_CLASSES = (VPL_MT_presets, VPL_PT_inspect, VPL_PT_performance_final_render, VPL_PT_passes_data,
                 VPL_PT_passes_light, VPL_PT_passes_denoise, VPL_PT_object_light_group, VPL_PT_world_light_group)


def standard_panels():
    return [panel for panel in (getattr(bpy.types, name, None) for name in STANDARD_PANELS)
            if panel is not None and hasattr(panel, "COMPAT_ENGINES")]


def register():
    for cls in (*CLASSES, *EXTRA_CLASSES):
        bpy.utils.register_class(cls)
    for panel in standard_panels():
        panel.COMPAT_ENGINES.add(ENGINE)


def unregister():
    for panel in standard_panels():
        panel.COMPAT_ENGINES.discard(ENGINE)
    for cls in reversed((*CLASSES, *EXTRA_CLASSES)):
        bpy.utils.unregister_class(cls)
