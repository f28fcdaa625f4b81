"""The one table of render passes, used by the engine, the CLI and the tests.

The core returns every pass as float32 HxWx4 (RGBA, rows top-down, scene-linear);
Blender receives `channels` of them.
"""
from dataclasses import dataclass


@dataclass(frozen=True)
class PassSpec:
    name: str      # Blender pass name (Render Layers socket, EXR part)
    channels: int  # channels registered with Blender
    chanid: str    # Blender channel ids, at most 8 characters
    kind: str      # Blender pass type


COMBINED = "Combined"
DIRECT = "VPL Direct"
GLOBAL = "VPL Global"
LOCAL = "VPL Local"

PASSES = (
    PassSpec(COMBINED, 4, "RGBA", "COLOR"),
    PassSpec(DIRECT, 3, "RGB", "COLOR"),
    PassSpec(GLOBAL, 3, "RGB", "COLOR"),
    PassSpec(LOCAL, 3, "RGB", "COLOR"),
)

# Passes whose RGB sum is Combined's RGB.
COMPONENTS = tuple(p.name for p in PASSES if p.name != COMBINED)

BY_NAME = {p.name: p for p in PASSES}
