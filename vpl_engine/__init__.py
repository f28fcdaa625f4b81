"""VPL Render core: many-light global illumination with NumPy + Embree. Never imports bpy."""
from .settings import Settings, SettingsError, FIELDS
from .scene import Scene, SceneError, Materials, Lights, Camera, Texture
from .changes import Changes
from .passes import PASSES
from .plan import Plan, make_plan
from .report import RenderReport, RenderResult
from .session import Session, render
from .resources import ResourceError

__all__ = ["render", "Session", "Changes", "Plan", "make_plan", "RenderReport", "RenderResult", "Settings",
           "SettingsError", "FIELDS", "Scene", "SceneError", "Materials", "Lights", "Camera", "Texture", "PASSES",
           "ResourceError"]
