"""The one table of render passes, used by the engine, the CLI and the tests.

The core returns the light passes as float32 HxWx4 (RGBA, rows top-down, scene-linear)
and the data passes as float32 HxWxC with their own channel count; Blender receives
`channels` of them. The data passes are the Cycles passes this engine renders only when
their view layer flag is on (Plan.data_passes): Cycles' data passes, its Emission and
Environment light passes, its Diffuse / Glossy / Transmission Direct, Indirect and Color
light passes (light_passes.py) and its Denoising Data, with Cycles' names, channels and
flags, so a compositor tree made for Cycles works unchanged. Noisy Image comes with
Denoise (denoise.py), one Combined_<group> pass per light group (light_groups.py).
"""
from dataclasses import dataclass


@dataclass(frozen=True)
class PassSpec:
    name: str      # Blender pass name (Render Layers socket, EXR part)
    channels: int  # channels registered with Blender
    chanid: str    # Blender channel ids, at most 8 characters
    kind: str      # Blender pass type
    # The ViewLayer property enabling a data pass ("a.b": view_layer.a's b); None: always rendered.
    view_layer_flag: str = None
    panel: str = "Data"           # the View Layer > Passes panel drawing the flag, Cycles' one
    # Averaged over the AA samples of every automatic round (auto.py), else the first round's.
    all_rounds: bool = False
    # The setting (settings.FIELDS) whose render has this pass, made after the render (not a
    # data pass, not a component of Combined); None: not such a pass.
    setting: str = None

    @property
    def is_data(self):
        return self.view_layer_flag is not None

    @property
    def always(self):
        """Every render has it: Combined and its components."""
        return self.view_layer_flag is None and self.setting is None


COMBINED = "Combined"
DIRECT = "VPL Direct"
GLOBAL = "VPL Global"
LOCAL = "VPL Local"
# Not a pass: the share of VPL Direct that the emission stage's rays see, which the rounds
# of an automatic render (pipeline.Render with parts) return apart, to plan its rays.
DIRECT_EMISSION = "VPL Direct: emission"
DEPTH = "Depth"
MIST = "Mist"
POSITION = "Position"
NORMAL = "Normal"
OBJECT_INDEX = "Object Index"
MATERIAL_INDEX = "Material Index"
EMISSION = "Emission"
ENVIRONMENT = "Environment"
# Cycles' light passes by closure category (light_passes.py): Direct, Indirect, Color.
LIGHT_CATEGORIES = ("Diffuse", "Glossy", "Transmission")
LIGHT_KINDS = ("Direct", "Indirect", "Color")
DENOISING_NORMAL = "Denoising Normal"
DENOISING_ALBEDO = "Denoising Albedo"
DENOISING_DEPTH = "Denoising Depth"
NOISY_IMAGE = "Noisy Image"
# Cycles' Denoising Data: one flag (of the view layer's Cycles settings) for the three.
DENOISING_FLAG = "cycles.denoising_store_passes"

# Cycles' order (list_render_passes): Combined, the data passes, the light passes (this
# engine's own first), the denoising passes.
PASSES = (
    PassSpec(COMBINED, 4, "RGBA", "COLOR"),
    PassSpec(DEPTH, 1, "Z", "VALUE", "use_pass_z"),
    PassSpec(MIST, 1, "Z", "VALUE", "use_pass_mist"),
    PassSpec(POSITION, 3, "XYZ", "VECTOR", "use_pass_position"),
    PassSpec(NORMAL, 3, "XYZ", "VECTOR", "use_pass_normal"),
    PassSpec(OBJECT_INDEX, 1, "X", "VALUE", "use_pass_object_index"),
    PassSpec(MATERIAL_INDEX, 1, "X", "VALUE", "use_pass_material_index"),
    PassSpec(DIRECT, 3, "RGB", "COLOR"),
    PassSpec(GLOBAL, 3, "RGB", "COLOR"),
    PassSpec(LOCAL, 3, "RGB", "COLOR"),
    *(PassSpec(f"{category} {kind}", 3, "RGB", "COLOR", f"use_pass_{category.lower()}_{kind.lower()}", "Light", True)
      for category in LIGHT_CATEGORIES for kind in LIGHT_KINDS),
    PassSpec(EMISSION, 3, "RGB", "COLOR", "use_pass_emit", "Light", True),
    PassSpec(ENVIRONMENT, 3, "RGB", "COLOR", "use_pass_environment", "Light", True),
    PassSpec(DENOISING_NORMAL, 3, "XYZ", "VECTOR", DENOISING_FLAG, all_rounds=True),
    PassSpec(DENOISING_ALBEDO, 3, "RGB", "COLOR", DENOISING_FLAG, all_rounds=True),
    PassSpec(DENOISING_DEPTH, 1, "Z", "VALUE", DENOISING_FLAG, all_rounds=True),
    # Cycles' Combined before its denoiser (denoise.py).
    PassSpec(NOISY_IMAGE, 4, "RGBA", "COLOR", setting="use_denoising"),
)

DATA_PASSES = tuple(p.name for p in PASSES if p.is_data)
DENOISING_PASSES = (DENOISING_NORMAL, DENOISING_ALBEDO, DENOISING_DEPTH)
LIGHT_PASSES = tuple(f"{category} {kind}" for category in LIGHT_CATEGORIES for kind in LIGHT_KINDS)

# Passes whose RGB sum is Combined's RGB.
COMPONENTS = tuple(p.name for p in PASSES if p.name != COMBINED and p.always)

ALL_ROUNDS = tuple(p.name for p in PASSES if p.all_rounds)

BY_NAME = {p.name: p for p in PASSES}

# Cycles' light group passes: one per view layer light group, named after it.
LIGHT_GROUP_PREFIX = "Combined_"


def light_group_pass(group):
    """The PassSpec of light group `group` (its name): the part of Combined's RGB that
    left the group's emitters; the groups' passes and the light of emitters in no group
    sum to Combined."""
    return PassSpec(LIGHT_GROUP_PREFIX + group, 3, "RGB", "COLOR")


def light_group_passes(groups):
    """The PassSpecs of light groups `groups` (names), in order."""
    return tuple(light_group_pass(group) for group in groups)


def light_groups_among(names):
    """The light groups whose passes are among pass `names`, in their order."""
    return [name[len(LIGHT_GROUP_PREFIX):] for name in names
            if isinstance(name, str) and name.startswith(LIGHT_GROUP_PREFIX)]


# Blender's World > Mist Pass falloffs -> the exponent Cycles raises the mist to.
MIST_FALLOFFS = {"QUADRATIC": 2.0, "LINEAR": 1.0, "INVERSE_QUADRATIC": 0.5}


@dataclass(frozen=True)
class Mist:
    """World > Mist Pass: 0 at `start` from the camera to 1 at start + depth, shaped by
    the falloff (Blender's defaults)."""
    start: float = 5.0
    depth: float = 25.0
    falloff: str = "QUADRATIC"

    def __post_init__(self):
        if self.falloff not in MIST_FALLOFFS:
            raise ValueError(f"mist falloff must be one of {tuple(MIST_FALLOFFS)}, got {self.falloff!r}")
