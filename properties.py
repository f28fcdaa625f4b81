"""`scene.vpl`: the render settings as Blender properties, generated from vpl_engine FIELDS.

Defaults, limits and tooltips live in `vpl_engine.settings.FIELDS` only; this module
turns each entry into a property and `to_settings()` turns the group back into the
core's `Settings`.
"""
import math

import bpy

from .versioning import SETTINGS_VERSION, VERSION_PROPERTY
from .vpl_engine.settings import FIELDS, Settings

# Words that title case gets wrong in generated labels.
_WORDS = {"aa": "AA", "vpl": "VPL", "vpls": "VPLs", "vsl": "VSL", "mb": "(MB)"}
_LABELS = {"num_vpls": "VPLs", "use_vsl": "Virtual Spherical Lights", "use_local": "Local VPLs",
           "local_method": "Method", "local_per_pixel": "Per Pixel", "local_tile_size": "Tile Size",
           "local_visibility": "Exact Visibility", "local_clamp": "Connection Clamp", "glossy_route": "Route Glossy Above",
           "auto_samples": "Automatic Samples", "use_denoising": "Denoise"}
_CHOICES = {
    "AUTO": ("Automatic", "Chosen by a pilot: rejection sampling towards the camera where it predicts a far "
                          "lower variance than light tracing (a room lit through a door), light tracing otherwise"),
    "LIGHT_TRACING": ("Light Tracing", "VPLs where paths traced from the lights hit surfaces (Instant Radiosity)"),
    "REJECTION": ("Rejection", "Light tracing that keeps VPLs in proportion to their contribution to the "
                               "camera (Georgiev & Slusallek 2010)"),
    "METROPOLIS": ("Metropolis", "VPL paths sampled by Metropolis-Hastings towards the camera "
                                 "(Segovia et al. 2007)"),
    "TILES": ("Tiles", "Local VPLs traced from jittered pixels, shared over a tile (Davidovic et al. 2010)"),
    "KOLLIG_KELLER": ("Kollig & Keller", "A compensation path per pixel restores the clamped energy "
                                         "(Kollig & Keller 2004)"),
    "BLACKMAN_HARRIS": ("Blackman-Harris", "Cycles' default pixel filter: smooth, its samples reach Width pixels from the pixel centre"),
    "BOX": ("Box", "Samples spread uniformly over the pixel"),
    "ALL": ("All VPLs", "Every point gathers every VPL (exact)"),
    "TILED_STOCHASTIC_LIGHTCUTS": ("Tiled Stochastic Lightcuts", "Per tile of nearby points a cut of the VPL tree, "
                                                                 "one VPL drawn per node, gathered by the whole tile "
                                                                 "(unbiased)"),
    "STOCHASTIC_LIGHTCUTS": ("Stochastic Lightcuts", "Per point a cut of the VPL tree, one VPL drawn per node "
                                                     "(unbiased; Yuksel 2019)"),
    "LIGHTCUTS": ("Lightcuts", "Per point a cut of the VPL tree refined until its error bound is under the cut "
                               "error (Walter et al. 2005)"),
}


# Settings a preset leaves as they are: reproducibility and the machine, not quality.
NOT_PRESET = ("seed", "threads", "memory_budget_mb")
# What a preset (built-in or saved by the user) sets.
PRESET_SETTINGS = tuple(name for name in FIELDS if name not in NOT_PRESET)
# name -> (label, description, values differing from the defaults). A preset sets every
# other setting to its default, so the result does not depend on what was set before.
# Each is a starting point of the automatic plan: a noise threshold and a time limit (the
# counts are what a render with Automatic Samples off gets).
_PRESET_CHANGES = {
    "PREVIEW": ("Preview", "Fast look development: stops at 10% noise or after 10 seconds, two bounces",
                dict(noise_threshold=0.1, time_limit=10.0, aa_samples=1, num_vpls=256, vpl_passes=2, max_bounces=2,
                     max_specular_depth=4)),
    "FINAL": ("Final", "Clean frames: stops at 2% noise or after 10 minutes, 8 bounces, local VPLs restore "
                       "what clamping removes",
              dict(noise_threshold=0.02, time_limit=600.0, aa_samples=16, direct_samples=4, num_vpls=8192,
                   vpl_passes=16, interleave_passes=True, max_bounces=8, use_local=True, local_per_pixel=4,
                   local_clamp=0.02)),
    "GLOSSY_INTERIOR": ("Glossy Interior", "Rooms lit through openings, with glossy surfaces: stops at 3% noise "
                                           "or after 5 minutes; Metropolis places VPLs where the camera looks, "
                                           "local VPLs add the glossy detail",
                        dict(noise_threshold=0.03, time_limit=300.0, aa_samples=8, direct_samples=4,
                             distribution="METROPOLIS", num_vpls=8192, vpl_passes=8, interleave_passes=True,
                             camera_points=1024, max_bounces=8, max_specular_depth=12, use_local=True,
                             local_method="TILES", local_per_pixel=4, local_clamp=0.02)),
}
PRESETS = {key: (name, description, {field: changes.get(field, FIELDS[field].default) for field in PRESET_SETTINGS})
           for key, (name, description, changes) in _PRESET_CHANGES.items()}

# Material and light preview spheres (Blender's preview scene, 128 px and smaller): a
# fraction of a second each.
MATERIAL_PREVIEW = dict(auto_samples=False, time_limit=0.0, distribution="LIGHT_TRACING", aa_samples=4,
                        direct_samples=1, global_samples=1, num_vpls=64, vpl_passes=1, max_bounces=2,
                        max_specular_depth=4, camera_points=64, use_local=False, use_denoising=False)


def label(name):
    if name in _LABELS:
        return _LABELS[name]
    return " ".join(_WORDS.get(w, w.capitalize()) for w in name.split("_"))


def _float_precision(field):
    """Enough digits to show the default and the smallest step the limits allow."""
    smallest = min((abs(v) for v in (field.default, field.minimum) if v), default=1.0)
    return min(6, max(3, -math.floor(math.log10(smallest))))


def _property(name, field):
    common = dict(name=label(name), description=field.description, default=field.default)
    if field.choices:
        items = [(c, *_CHOICES.get(c, (c.replace("_", " ").title(), field.description))) for c in field.choices]
        return bpy.props.EnumProperty(items=items, **common)
    if isinstance(field.default, bool):
        return bpy.props.BoolProperty(**common)
    limits = {}
    if field.minimum is not None:
        limits.update(min=field.minimum, soft_min=field.minimum)
    if field.maximum is not None:
        limits.update(max=field.maximum, soft_max=field.maximum)
    if isinstance(field.default, int):
        return bpy.props.IntProperty(**common, **limits)
    return bpy.props.FloatProperty(precision=_float_precision(field), **common, **limits)


VPLSettings = type("VPLSettings", (bpy.types.PropertyGroup,), {
    "__doc__": "VPL Render settings of a scene (scene.vpl)",
    "__annotations__": {
        **{name: _property(name, field) for name, field in FIELDS.items()},
        # Not a render setting: what versioning.py migrates old files by; not drawn or animated.
        VERSION_PROPERTY: bpy.props.IntProperty(
            name="Settings Version", description="Version of VPL Render's settings this scene was saved with",
            default=SETTINGS_VERSION, min=0, options={'HIDDEN'}),
    },
})


def _value(props, name):
    value = getattr(props, name)
    # Blender stores floats in single precision: give the core the decimal the user typed.
    return float(f"{value:.7g}") if isinstance(value, float) else value


def to_settings(vpl_props) -> Settings:
    """The core's Settings from a scene's `scene.vpl` group (raises SettingsError)."""
    return Settings(**{name: _value(vpl_props, name) for name in FIELDS})


def apply_settings(vpl_props, values):
    """Write {name: value} (e.g. from Settings) into `scene.vpl`."""
    for name, value in values.items():
        setattr(vpl_props, name, value)


def register():
    bpy.utils.register_class(VPLSettings)
    bpy.types.Scene.vpl = bpy.props.PointerProperty(type=VPLSettings, name="VPL Render",
                                                    description="VPL Render settings")


def unregister():
    del bpy.types.Scene.vpl
    bpy.utils.unregister_class(VPLSettings)
