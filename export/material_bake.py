"""Material inputs the node evaluator does not know, baked by Cycles over the UVs.

When the node graph behind an input (Base Color, Roughness, a Bump's height ...) holds a
node that neither the evaluator nor a frozen program knows (Magic or Brick Texture, a
node group ...), Cycles computes it: the object the material is on is written to a
temporary .blend with what it uses, and a separate Blender process
(material_bake_job.py) routes the input's socket into an Emission shader of strength 1
and bakes Emit into a float image over the object's active render UV map, the UVs the
exporter reads. The bake evaluates the object's own mesh (modifiers applied), so the
Generated and Object coordinates an unlinked Vector reads are the object's: the value
Cycles shades at each texel's centre (its first bake sample is the texel centre, as the
evaluator's texels). A margin extends each UV island, so that bilinear lookups near
seams read the island's own values. A graph that reads nothing of the object but its
UVs (every texture's Vector linked, from the UV output; no Geometry, Attribute, Object
Info, AO, node group ...) is a function of UV space alone: it is baked once, over a
square whose UVs span [0, 1], like the evaluator's textures, and serves every object.
Bakes are cached on disk under the world bakes' cache directory, keyed by a digest of
the material's node tree, the object's mesh (unless the graph reads only UVs) and the
bake's settings, so an input is baked once per machine.
"""
import hashlib
import os
import tempfile
from dataclasses import dataclass

import numpy as np

from . import world_bake
from .materials import linked_source
from .world import node_tree_key
from .world_bake import BakeError

# Texels by which a bake extends every UV island (Cycles' bake margin, 'extend').
BAKE_MARGIN = 16
# Part of the cache key: a change in how inputs are baked makes earlier bakes stale.
_VERSION = 1
_JOB = os.path.join(os.path.dirname(os.path.abspath(__file__)), "material_bake_job.py")
# Bake processes started by this process (the tests count them).
runs = 0
# Nodes whose value depends on the object, its geometry or the view whatever their inputs
# (node groups and scripts: not looked into).
_OBJECT_NODES = {
    "ShaderNodeNewGeometry", "ShaderNodeAttribute", "ShaderNodeVertexColor", "ShaderNodeObjectInfo",
    "ShaderNodeTangent", "ShaderNodeAmbientOcclusion", "ShaderNodeBevel", "ShaderNodeWireframe",
    "ShaderNodeUVAlongStroke", "ShaderNodePointInfo", "ShaderNodeParticleInfo", "ShaderNodeHairInfo",
    "ShaderNodeVolumeInfo", "ShaderNodeTexPointDensity", "ShaderNodeScript", "ShaderNodeGroup",
    "ShaderNodeCameraData", "ShaderNodeLightPath", "ShaderNodeLightFalloff", "ShaderNodeFresnel",
    "ShaderNodeLayerWeight", "ShaderNodeNormalMap", "ShaderNodeVectorTransform", "ShaderNodeBump",
    "ShaderNodeDisplacement", "ShaderNodeVectorDisplacement", "ShaderNodeTexIES", "ShaderNodeTexSky",
}


def reads_only_uvs(out, seen=None):
    """Whether output socket `out` depends on the shading point through its active
    render UVs alone. An unlinked input whose value is hidden (a texture's Vector, a
    Normal) reads a coordinate of the object (Generated, the normal ...); an Image
    Texture's reads the UVs."""
    seen = set() if seen is None else seen
    node = out.node
    kind = node.bl_idname
    if kind == "ShaderNodeTexCoord":   # the instancer's UVs differ per instance
        return out.name == "UV" and not node.from_instancer
    if kind == "ShaderNodeUVMap":
        return not node.uv_map and not node.from_instancer
    if kind in _OBJECT_NODES or (kind == "ShaderNodeTexImage" and node.projection != "FLAT"):
        return False
    if node.name in seen:
        return True
    seen.add(node.name)
    for socket in node.inputs:
        if not socket.enabled:
            continue
        upstream = linked_source(socket)
        if upstream is None:
            if socket.hide_value and socket.type == "VECTOR" and kind != "ShaderNodeTexImage":
                return False
        elif not reads_only_uvs(upstream, seen):
            return False
    return True


@dataclass
class Surface:
    """An object a material is on, as this export reads it: what a bake of its inputs needs."""
    obj: object     # the evaluated bpy Object
    local: object   # its mesh.LocalMesh
    frame: int

    @property
    def key(self):
        return self.obj.original.as_pointer()

    @property
    def name(self):
        return self.obj.name


class Bake:
    """A bake of output socket `source` of `material`'s node tree on `surface` at
    `size` x `size` texels; BakeError when it cannot be (no object, not a mesh, no UV
    map). `digest` names its result: objects with the same mesh and material slots
    (copies, linked duplicates) share it, so one texture serves them. `over_uv_space`:
    the graph reads only the UVs and is baked over UV space for every object at once."""

    def __init__(self, source, material, surface, size):
        self.source, self.material, self.surface, self.size = source, material, surface, size
        self.over_uv_space = reads_only_uvs(source)
        if self.over_uv_space:
            self.uv_map = ""
            self.digest = _digest(material, None, "", source.node.name, source.identifier, size)
            return
        if surface is None:
            raise BakeError("no object to bake it on")
        obj = surface.obj
        if obj.type != "MESH":
            raise BakeError(f"'{obj.name}' is not a mesh")
        self.uv_map = next((layer.name for layer in obj.data.uv_layers if layer.active_render), None)
        if self.uv_map is None or surface.local.corner_uvs is None:
            raise BakeError(f"'{obj.name}' has no UV map")
        self.digest = _digest(material, surface, self.uv_map, source.node.name, source.identifier, size)

    def run(self):
        """(RGB (size, size, 3) float32, rows top-down with v = 1 at the top; whether
        Cycles ran now, or it came from the disk cache); BakeError if Cycles failed."""
        global runs
        size = self.size
        path = os.path.join(world_bake.cache_directory("materials"), f"{self.digest}.npy")
        rgb = world_bake.cached(path, (size, size, 3))
        if rgb is not None:
            return rgb, False
        material = self.material.original or self.material
        # Over UV space the job bakes on a square of its own: the material is all it needs.
        written = material if self.over_uv_space else self.surface.obj.original
        with tempfile.TemporaryDirectory(prefix="vpl_material_") as tmp:
            blend = os.path.join(tmp, "object.blend")
            out = os.path.join(tmp, "input.npy")
            world_bake.write_blend(blend, {written}, f"'{written.name}'")
            runs += 1
            frame = self.surface.frame if self.surface is not None else 1
            rgb = world_bake.run_job(_JOB, [blend, "" if self.over_uv_space else written.name, material.name,
                                            self.source.node.name, self.source.identifier, self.uv_map,
                                            str(frame), str(size), str(BAKE_MARGIN), out], out)
        if rgb.shape != (size, size, 3) or not np.all(np.isfinite(rgb)):
            raise BakeError("the bake gave no usable image")
        world_bake.store(path, rgb)
        return rgb, True


def _digest(material, surface, uv_map, node, output, size):
    """What the bake depends on: the node tree, the bake's settings and, on a `surface`,
    which of the object's slots hold the material, its mesh as the exporter read it
    (corner UVs, Generated and Object coordinates, normals, colours) and the UV map's name."""
    h = hashlib.sha1()
    h.update(repr((_VERSION, node_tree_key(material.node_tree), node, output, size, BAKE_MARGIN)).encode())
    if surface is None:
        return h.hexdigest()
    h.update(repr((uv_map, [slot.material.name if slot.material else None
                            for slot in surface.obj.material_slots])).encode())
    local = surface.local
    for array in (local.triangles, local.material_index, local.corner_uvs, local.corner_generated,
                  local.corner_object, local.corner_normals, local.corner_colors):
        h.update(b"-" if array is None else np.ascontiguousarray(array).tobytes())
    return h.hexdigest()
