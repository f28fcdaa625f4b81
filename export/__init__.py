"""Depsgraph -> vpl_engine.Scene: the only reader of Blender scene data.

`build_scene(depsgraph, cancel=None)` walks `depsgraph.object_instances` once (real
objects, modifiers, geometry-nodes and particle instances, collection instances),
exports every mesh instance with its world matrix, every light, the scene camera and
the world colour. Problems the user can fix raise vpl_engine.SceneError with a
one-line message; everything rendered approximately is listed once in scene.warnings.
"""
import numpy as np

from ..vpl_engine import scene as vscene
from .camera import export_camera
from .lights import LightList
from .materials import MaterialTable
from .mesh import GeometryBuilder, read_mesh
from .world import world_color

# Object types whose geometry the core cannot render (curves, text, metaballs and surfaces
# reach the depsgraph as mesh instances and are exported through those).
_UNSUPPORTED_TYPES = {"CURVES": "hair curves", "POINTCLOUD": "point clouds", "VOLUME": "volumes"}
# Poll `cancel` every this many instances (each poll is cheap, not free).
_CANCEL_EVERY = 32


def build_scene(depsgraph, cancel=None, camera=None):
    """The core's Scene of an evaluated depsgraph.

    `cancel()` is polled between objects; once it returns True the export stops and the
    scene exported so far is returned with a warning saying so (callers poll cancel
    themselves before rendering it). `camera` (a vpl_engine Camera, e.g. the viewport's)
    replaces the scene camera."""
    scene = depsgraph.scene_eval
    warnings = []
    if camera is None:
        camera = export_camera(depsgraph, warnings)
    materials = MaterialTable(warnings)
    lights = LightList(warnings)
    geometry = GeometryBuilder()
    meshes = {}          # evaluated mesh pointer -> LocalMesh or None (empty)
    material_maps = {}   # (mesh pointer, object pointer) -> (S,) global material indices
    object_index = {}    # display name -> index into object_names
    skipped = {}
    for count, instance in enumerate(depsgraph.object_instances):
        if cancel is not None and count % _CANCEL_EVERY == 0 and cancel():
            warnings.append("export cancelled: the scene is incomplete")
            break
        obj = instance.object
        if not instance.show_self or obj.original.hide_render:
            continue
        if obj.type == "MESH":
            key = obj.data.as_pointer()
            if key not in meshes:
                meshes[key] = read_mesh(obj)
            local = meshes[key]
            if local is None:
                continue
            map_key = (key, obj.original.as_pointer())
            if map_key not in material_maps:
                material_maps[map_key] = _material_map(obj, local, materials)
            name = _display_name(instance, obj)
            index = object_index.setdefault(name, len(object_index))
            geometry.add(key, local, np.array(instance.matrix_world, np.float64), material_maps[map_key], index)
        elif obj.type == "LIGHT":
            lights.add(obj.data, np.array(instance.matrix_world, np.float64), _display_name(instance, obj),
                       visible_camera=getattr(obj, "visible_camera", True))
        elif obj.type in _UNSUPPORTED_TYPES:
            skipped.setdefault(_UNSUPPORTED_TYPES[obj.type], set()).add(obj.name)
    for what, names in sorted(skipped.items()):
        warnings.append(f"{what} are not rendered: {', '.join(sorted(names))}")
    arrays = geometry.finish()
    material_table = materials.build()
    background = world_color(scene, materials.textures, warnings)
    return vscene.Scene(materials=material_table, lights=lights.build(), camera=camera,
                        object_names=list(object_index), world_color=background, warnings=warnings, **arrays)


def _material_map(obj, local, materials):
    """Mesh-local material slot -> global material row, for this object's slots."""
    slots = [slot.material for slot in obj.material_slots] or local.materials or [None]
    return np.array([materials.index(m) for m in slots], np.int32)


def _display_name(instance, obj):
    if instance.is_instance and instance.parent is not None and instance.parent.name != obj.name:
        return f"{instance.parent.name}/{obj.name}"
    return obj.name
