"""VPL Render core: many-light global illumination with NumPy + Embree. Never imports bpy."""
from .settings import Settings, SettingsError, FIELDS
from .scene import Scene, SceneError, Materials, Lights, Camera, Texture
from .passes import PASSES
from .pipeline import render
from .resources import ResourceError

__all__ = ["render", "Settings", "SettingsError", "FIELDS", "Scene", "SceneError", "Materials", "Lights",
           "Camera", "Texture", "PASSES", "ResourceError"]
