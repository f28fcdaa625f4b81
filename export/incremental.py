"""Depsgraph -> vpl_engine.Scene, again and again: SceneExporter keeps what it exported.

One SceneExporter per engine instance / viewport / animation. Its first export reads
everything; later ones reuse what did not change:
- meshes are cached by their evaluated mesh (session_uid + pointer: Blender gives a
  re-evaluated mesh a new session_uid) and dropped when `depsgraph.updates` marks an
  object using them, or the mesh, as a geometry update;
- each mesh instance keeps its world-space arrays while its mesh and matrix are unchanged
  (instances are keyed by display name, which names the instancer, and persistent_id;
  matrices are compared); the triangles of each mesh's instances stay cleaned (validated
  as Scene does, vpl_engine.scene.clean_geometry) while those instances, their materials
  and object numbers are unchanged, and the Scene is built from the joined parts, so an
  update validates only the meshes it touched;
- converted materials are kept until the material, a shader node group or one of its
  images is updated; decoded images while their state is unchanged (textures.ImageCache);
- the instance walk, lights, camera and world are cheap and redone every time, and the
  results compared with the previous export's for the Changes flags.
`depsgraph.updates` holds what changed since the previous evaluation Blender handed to
an engine (view_update, render with Persistent Data, depsgraph / frame change handlers);
it is empty elsewhere, so material edits are seen only there. A different depsgraph, a
failure or a cancelled export start over with a full export.
"""
from dataclasses import dataclass, field, fields

import bpy
import numpy as np

from ..vpl_engine import scene as vscene
from ..vpl_engine.changes import Changes
from .camera import export_camera
from .light_groups import LightGroups
from .lights import LightList
from .material_bake import Surface
from .materials import MaterialTable
from .mesh import GeometryBuilder, read_mesh
from .omissions import LightsInGlass, Omissions
from .textures import ImageCache, TextureTable
from .world import export_world

# Object types whose geometry the core cannot render (curves, text, metaballs and surfaces
# reach the depsgraph as mesh instances and are exported through those).
_UNSUPPORTED_TYPES = {"CURVES": "hair curves", "POINTCLOUD": "point clouds", "VOLUME": "volumes"}
# Poll `cancel` every this many instances (each poll is cheap, not free).
_CANCEL_EVERY = 32


@dataclass
class _Mesh:
    local: object                                # LocalMesh, or None for an empty mesh
    owners: set = field(default_factory=set)     # original pointers of the objects it belongs to


class SceneExporter:
    """`export(depsgraph, camera=None, cancel=None)` -> (vpl_engine.Scene, Changes).

    The Scene equals a fresh export's array for array. `stats` counts the work of the
    last export: meshes_read, materials_converted, instances_transformed,
    triangles_cleaned (by vpl_engine.scene.clean_geometry)."""

    def __init__(self):
        self.stats = {}
        self._forget()

    def export(self, depsgraph, camera=None, cancel=None):
        """`cancel()` is polled between objects; once it returns True the export stops and
        the scene exported so far is returned with a warning saying so (callers poll
        cancel themselves before rendering it). `camera` (a vpl_engine Camera, e.g. the
        viewport's) replaces the scene camera."""
        try:
            return self._export(depsgraph, camera, cancel)
        except BaseException:
            self._forget()   # never build on a half-updated state
            raise

    def _forget(self):
        self._depsgraph = None       # as_pointer() of the depsgraph exported last
        self._scene = None
        self._meshes = {}            # (session_uid, pointer) of an evaluated mesh -> _Mesh
        self._geometry = GeometryBuilder()
        self._converted = {}         # material key -> materials.ConvertedMaterial
        self._images = ImageCache()
        self._instances = {}         # instance key -> (display name, material map bytes)
        self._lights_in_glass = LightsInGlass()

    def _export(self, depsgraph, camera, cancel):
        fresh = self._scene is None or depsgraph.as_pointer() != self._depsgraph
        if fresh:
            self._forget()
            self._depsgraph = depsgraph.as_pointer()
        else:
            self._apply_updates(depsgraph.updates)
        warnings = []
        if camera is None:
            camera = export_camera(depsgraph, warnings)
        materials = MaterialTable(warnings, TextureTable(warnings, self._images), self._converted)
        lights = LightList(warnings)
        light_groups = LightGroups(depsgraph.view_layer, warnings)
        omissions = Omissions()
        render_mode = depsgraph.mode == "RENDER"
        meshes_read = 0
        meshes = {}          # this export's part of self._meshes
        material_maps = {}   # (mesh key, object pointer) -> (LocalMesh, (S,) material rows, their bytes) or None
        instances = {}       # instance key -> (display name, material map bytes)
        repeats = {}         # instance key -> how many more instances had it
        object_index = {}    # display name -> index into object_names
        object_pass_index = {}   # display name -> its object's pass index (the Object Index pass)
        object_light_group = {}  # display name -> its object's light group index
        skipped = {}
        cancelled = False
        for count, instance in enumerate(depsgraph.object_instances):
            if cancel is not None and count % _CANCEL_EVERY == 0 and cancel():
                warnings.append("export cancelled: the scene is incomplete")
                cancelled = True
                break
            obj = instance.object
            original = obj.original
            if original.hide_render:
                continue
            if obj.type in {"MESH", "LIGHT"}:   # hair shows with the emitter hidden: before show_self
                omissions.add_object(obj, original, instance.show_particles, render_mode)
            if not instance.show_self:
                continue
            if obj.type == "MESH":
                data = obj.data
                mesh_key = (data.session_uid, data.as_pointer())
                owner = original.as_pointer()
                map_key = (mesh_key, owner)
                if map_key not in material_maps and _volume_only(obj, omissions):
                    material_maps[map_key] = None   # Cycles' surface of a volume-only material is transparent
                if map_key not in material_maps:   # first use of this mesh by this object
                    mesh = meshes.get(mesh_key) or self._meshes.get(mesh_key)
                    if mesh is None:
                        mesh = _Mesh(read_mesh(obj))
                        meshes_read += 1
                    meshes[mesh_key] = mesh
                    mesh.owners.add(owner)
                    surface = Surface(obj, mesh.local, depsgraph.scene_eval.frame_current)
                    rows = None if mesh.local is None else _material_map(obj, materials, omissions, surface)
                    material_maps[map_key] = None if rows is None else (mesh.local, rows, rows.tobytes())
                if material_maps[map_key] is None:   # an empty mesh
                    continue
                local, rows, rows_bytes = material_maps[map_key]
                name = _display_name(instance, obj)
                index = object_index.setdefault(name, len(object_index))
                object_pass_index.setdefault(name, obj.pass_index)
                object_light_group.setdefault(name, light_groups.index(obj.lightgroup, obj.name))
                key = (name, tuple(instance.persistent_id)) if instance.is_instance else name
                if key in instances:   # names are not unique across libraries: number the repeats
                    repeats[key] = repeats.get(key, 0) + 1
                    key = (key, repeats[key])
                instances[key] = (name, rows_bytes)
                self._geometry.add(key, mesh_key, local, np.array(instance.matrix_world, np.float64), rows, index)
            elif obj.type == "LIGHT":
                lights.add(obj.data, np.array(instance.matrix_world, np.float64), _display_name(instance, obj),
                           visible_camera=getattr(obj, "visible_camera", True),
                           group=light_groups.index(obj.lightgroup, obj.name))
            elif obj.type in _UNSUPPORTED_TYPES:
                skipped.setdefault(_UNSUPPORTED_TYPES[obj.type], set()).add(obj.name)
        for what, names in sorted(skipped.items()):
            warnings.append(f"{what} are not rendered: {', '.join(sorted(names))}")
        geometry = self._geometry.finish()
        material_table = materials.build()
        background = export_world(depsgraph.scene_eval, materials.textures, warnings)
        world = depsgraph.scene_eval.world
        world_group = -1 if world is None else light_groups.index(world.lightgroup, f"world {world.name}")
        light_groups.report()
        omissions.world(depsgraph.scene_eval.world)
        warnings.extend(omissions.warnings())
        pass_index = np.array([object_pass_index[name] for name in object_index], np.int32)
        group_index = np.array([object_light_group[name] for name in object_index], np.int32)
        scene = vscene.Scene.from_clean(geometry, materials=material_table, lights=lights.build(), camera=camera,
                                        object_names=list(object_index), object_pass_index=pass_index,
                                        world=background, light_groups=light_groups.names,
                                        object_light_group=group_index, world_light_group=world_group,
                                        warnings=warnings)
        scene.warnings.extend(self._lights_in_glass.warnings(scene))
        self.stats = dict(meshes_read=meshes_read, materials_converted=materials.conversions,
                          instances_transformed=len(self._geometry.transformed),
                          triangles_cleaned=self._geometry.triangles_cleaned)
        changes = Changes.all() if fresh else self._changes(scene, instances)
        self._scene, self._meshes, self._instances = scene, meshes, instances
        # Keep what this export used: deleted or hidden datablocks do not pile up.
        self._converted = {key: self._converted[key] for key in materials.keys() if key in self._converted}
        self._images.keep_only(materials.textures.used_images)
        if cancelled:
            self._forget()
        return scene, changes

    def _apply_updates(self, updates):
        """Drop the cached meshes, materials and images the depsgraph says changed."""
        geometry, materials, images = set(), set(), set()
        node_group = False
        for update in updates:
            datablock = update.id
            pointer = datablock.original.as_pointer()
            if update.is_updated_geometry:
                geometry.add(pointer)
            if isinstance(datablock, bpy.types.Material):
                materials.add(pointer)
            elif isinstance(datablock, bpy.types.Image):
                images.add(pointer)
            elif isinstance(datablock, bpy.types.ShaderNodeTree) and not datablock.is_embedded_data:
                node_group = True   # may be used by any material
        self._meshes = {key: mesh for key, mesh in self._meshes.items() if not mesh.owners & geometry}
        for image in images:
            self._images.forget(image)
        # A material converted per object (materials.MaterialTable) is keyed (material, object).
        self._converted = {key: converted for key, converted in self._converted.items()
                           if not (node_group or (key[0] if isinstance(key, tuple) else key) in materials
                                   or (isinstance(key, tuple) and key[1] in geometry)
                                   or any(image in images for image, _ in converted.textures))}

    def _changes(self, scene, instances):
        previous = self._scene
        geometry = set()
        for key in self._geometry.transformed:
            geometry.update(entry[0] for entry in (instances[key], self._instances.get(key)) if entry)
        if instances != self._instances:
            for key in instances.keys() | self._instances.keys():   # added, removed, other materials
                if instances.get(key) != self._instances.get(key):
                    geometry.update(entry[0] for entry in (instances.get(key), self._instances.get(key)) if entry)
        return Changes(geometry=frozenset(geometry),
                       materials=not _equal(previous.materials, scene.materials),
                       lights=not _equal(previous.lights, scene.lights) or not _same_light_groups(previous, scene),
                       camera=not _equal(previous.camera, scene.camera),
                       world=not previous.world.same_as(scene.world))


def _equal(a, b):
    """Field by field equality of two vpl_engine.scene dataclasses (textures by identity:
    the ImageCache hands out the same Texture while the image is unchanged)."""
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "textures":
            if len(x) != len(y) or any(s is not t for s, t in zip(x, y)):
                return False
        elif isinstance(x, np.ndarray):
            if not np.array_equal(x, y):
                return False
        elif x != y:
            return False
    return True


def _same_light_groups(a, b):
    """Whether two scenes put their emitters in the same light groups (the light sampler's
    and the VPLs' tags; the lights' own groups are in Lights)."""
    return (a.light_groups == b.light_groups and a.world_light_group == b.world_light_group
            and np.array_equal(a.object_light_group, b.object_light_group))


def _slot_materials(obj):
    return [slot.material for slot in obj.material_slots] or list(obj.data.materials) or [None]


def _material_map(obj, materials, omissions, surface):
    """Mesh-local material slot -> global material row, for this object's slots (`surface`
    is it, for the inputs Cycles bakes on it); -1 for a material with a volume and no
    surface (its faces are left out: transparent in Cycles)."""
    return np.array([-1 if omissions.material(m) == "volume only" else materials.index(m, surface)
                     for m in _slot_materials(obj)], np.int32)


def _volume_only(obj, omissions):
    """Whether every material of `obj` has a volume shader and no surface (Cycles renders
    only the volume: the object is left out); `omissions` learns of the volumes."""
    return all([omissions.material(m) == "volume only" for m in _slot_materials(obj)])


def _display_name(instance, obj):
    if instance.is_instance and instance.parent is not None and instance.parent.name != obj.name:
        return f"{instance.parent.name}/{obj.name}"
    return obj.name
