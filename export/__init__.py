"""Depsgraph -> vpl_engine.Scene: the only reader of Blender scene data.

The export walks `depsgraph.object_instances` once (real objects, modifiers,
geometry-nodes and particle instances, collection instances), exports every mesh
instance with its world matrix, every light, the scene camera and the world colour.
Problems the user can fix raise vpl_engine.SceneError with a one-line message;
everything rendered approximately is listed once in scene.warnings.

`build_scene` exports once; a SceneExporter (incremental.py) kept between renders
re-exports only what changed and says what did (vpl_engine.Changes).
"""
from .incremental import SceneExporter


def build_scene(depsgraph, cancel=None, camera=None):
    """The core's Scene of an evaluated depsgraph (SceneExporter.export without a past)."""
    return SceneExporter().export(depsgraph, camera=camera, cancel=cancel)[0]
