"""Mesh instances -> world-space triangle arrays, kept between exports.

A mesh is read once per evaluated mesh datablock (`foreach_get` into NumPy: positions,
loop triangles, corner normals, active render UVs, material indices; the Generated
texture coordinates of the corners, their object-space positions in the mesh's texture
space; the Object coordinates, those positions themselves; the render colour attribute
per corner) and every instance
of it is transformed in NumPy, many instances per batch: positions by the instance matrix,
normals by its inverse transpose (the instance's linear part is kept for the core:
object-space normal maps); a mirroring matrix (negative determinant) also swaps
two corners so the winding-derived geometric normal stays on the outside, like the
shading normals. GeometryBuilder keeps each instance's world-space arrays, so a later
export transforms only the instances that are new or whose mesh or matrix changed, and
the instances cleaned (vpl_engine.scene.clean_geometry) in parts of _PART_TRIANGLES, so a
later export cleans only the parts whose instances or materials changed.
"""
from dataclasses import dataclass, replace

import numpy as np

from ..vpl_engine.scene import CleanGeometry, clean_geometry, normal_transform

# Vertices transformed per NumPy batch (bounds the temporary (instances, V, 3) arrays).
_BATCH_VERTICES = 1 << 21
# A mesh's instances are cleaned in parts of whole instances, about this many triangles
# each: moving one of many instances re-cleans its part only, and few parts keep the
# per-part overhead off a full export.
_PART_TRIANGLES = 1 << 16


@dataclass
class LocalMesh:
    positions: np.ndarray        # (V,3) float32, object space
    triangles: np.ndarray        # (T,3) int32
    corner_normals: np.ndarray   # (T,3,3) float32, object space
    corner_uvs: np.ndarray       # (T,3,2) float32, or None without a UV map
    material_index: np.ndarray   # (T,) int32, mesh-local slot
    corner_generated: np.ndarray = None   # (T,3,3) float32, Generated coordinates
    corner_object: np.ndarray = None      # (T,3,3) float32, Object coordinates (object-space positions)
    corner_colors: np.ndarray = None      # (T,3,3) float32 linear RGB of the render colour attribute, or None


def read_mesh(obj):
    """LocalMesh of evaluated object `obj` (modifiers / geometry nodes applied), None if empty."""
    mesh = obj.to_mesh()
    if mesh is None:
        return None
    try:
        mesh.calc_loop_triangles()
        tris = mesh.loop_triangles
        T, V, L = len(tris), len(mesh.vertices), len(mesh.loops)
        if T == 0:
            return None
        positions = np.empty(V * 3, np.float32)
        mesh.vertices.foreach_get("co", positions)
        tri_vertices = np.empty(T * 3, np.int32)
        tris.foreach_get("vertices", tri_vertices)
        tri_loops = np.empty(T * 3, np.int32)
        tris.foreach_get("loops", tri_loops)
        material_index = np.empty(T, np.int32)
        tris.foreach_get("material_index", material_index)
        # Corner normals already honour smooth / flat faces, sharp edges and custom normals.
        normals = np.empty(L * 3, np.float32)
        mesh.corner_normals.foreach_get("vector", normals)
        corner_normals = normals.reshape(L, 3)[tri_loops].reshape(T, 3, 3)
        corner_uvs = None
        uv_layer = next((layer for layer in mesh.uv_layers if layer.active_render), None)
        if uv_layer is not None:
            uvs = np.empty(L * 2, np.float32)
            uv_layer.uv.foreach_get("vector", uvs)
            corner_uvs = uvs.reshape(L, 2)[tri_loops].reshape(T, 3, 2)
        positions = positions.reshape(V, 3)
        tri_vertices = tri_vertices.reshape(T, 3)
        # Generated: [0, 1] over the mesh's texture space (its bounding box by default).
        low = np.array(mesh.texspace_location, np.float32) - np.array(mesh.texspace_size, np.float32)
        size = 2 * np.array(mesh.texspace_size, np.float32)
        generated = (positions[tri_vertices] - low) / np.where(size != 0, size, 1.0)
        return LocalMesh(positions, tri_vertices, corner_normals, corner_uvs, material_index,
                         generated.astype(np.float32), positions[tri_vertices],
                         _corner_colors(mesh, tri_vertices, tri_loops))
    finally:
        obj.to_mesh_clear()


def _corner_colors(mesh, tri_vertices, tri_loops):
    """(T,3,3) scene-linear RGB of the mesh's render colour attribute at each triangle
    corner (point or corner domain), or None without one."""
    attributes = mesh.color_attributes
    if not len(attributes) or not 0 <= attributes.render_color_index < len(attributes):
        return None
    attribute = attributes[attributes.render_color_index]
    if attribute.domain not in ("POINT", "CORNER"):
        return None
    rgba = np.empty(len(attribute.data) * 4, np.float32)
    attribute.data.foreach_get("color", rgba)
    rows = tri_vertices if attribute.domain == "POINT" else tri_loops.reshape(-1, 3)
    return rgba.reshape(-1, 4)[rows][..., :3].astype(np.float32)


@dataclass
class _Group:
    """The instances of one mesh in one export, row i = instance i, world space."""
    local: LocalMesh
    keys: list                 # instance keys
    matrices: np.ndarray       # (n,4,4) float64
    usable: np.ndarray         # (n,) bool: invertible, finite matrix (zero scale renders nothing)
    mirrored: np.ndarray       # (n,) bool: negative determinant
    vertices: np.ndarray       # (n,V,3) float32
    corner_normals: np.ndarray  # (n,T,3,3) float32
    corner_uvs: np.ndarray     # (n,T,3,2) float32
    corner_generated: np.ndarray   # (n,T,3,3) float32
    corner_object: np.ndarray      # (n,T,3,3) float32
    corner_colors: np.ndarray      # (n,T,3,3) float32
    linear: np.ndarray             # (n,3,3) float32: the matrices' linear parts (Scene.instance_transform)


class GeometryBuilder:
    """World-space triangles of the mesh instances of successive exports.

    Per export: `add()` every instance, then `finish()` -> the Scene's CleanGeometry.
    An instance (a stable key) whose mesh (the same LocalMesh) and matrix are those of the
    previous export keeps its world arrays; the others are transformed (`transformed`). Rows
    are grouped by mesh in order of first appearance, as a fresh builder orders them, and
    a row's values do not depend on which other rows were transformed with it, so the
    result equals a fresh export's exactly. A mesh's rows are cleaned in parts of whole
    rows, a part kept while its rows and material maps are those of the previous export
    (renumbered when objects before it were added or removed). Cleaning is per triangle:
    the joined parts equal the whole cleaned at once; when every part is kept as it was,
    in the same order, so is the joined geometry.
    """

    def __init__(self):
        self._previous = {}   # mesh key -> _Group of the previous export
        self._cleaned = {}    # (mesh key, first row) -> (material maps as bytes, object indices, CleanGeometry)
        self._joined = None   # the CleanGeometry the last finish() returned
        self._adding = {}     # mesh key -> [LocalMesh, keys, matrices, material maps, object indices]
        self.transformed = []   # keys of the instances the last finish() transformed
        self.triangles_cleaned = 0   # by the last finish()

    def add(self, instance_key, mesh_key, local, matrix, material_map, object_index):
        """`material_map` (S,) int32: mesh-local slot -> global material row, or -1 to
        leave the slot's triangles out."""
        group = self._adding.get(mesh_key)
        if group is None:
            group = self._adding[mesh_key] = (local, [], [], [], [])
        group[1].append(instance_key)
        group[2].append(matrix)
        group[3].append(material_map)
        group[4].append(object_index)

    def finish(self):
        """The CleanGeometry of the instances added since the last finish()."""
        groups, cleaned, parts, reused = {}, {}, [], 0
        self.transformed, self.triangles_cleaned = [], 0
        for mesh_key, (local, keys, matrices, maps, objects) in self._adding.items():
            previous = self._previous.get(mesh_key)
            if previous is not None and previous.local is not local:   # the mesh was read again
                previous = None
            group, as_before = self._placed(local, keys, np.asarray(matrices, np.float64), previous)
            groups[mesh_key] = group
            objects = np.asarray(objects, np.int32)
            rows_per_part = max(1, _PART_TRIANGLES // max(len(local.triangles), 1))
            for first in range(0, len(keys), rows_per_part):
                rows = slice(first, first + rows_per_part)
                if not np.any(group.usable[rows]):
                    continue
                materials = tuple(m.tobytes() for m in maps[rows])
                kept = self._cleaned.get((mesh_key, first))
                if kept is None or kept[0] != materials or not np.all(as_before[rows]):
                    part = clean_geometry(**_world_arrays(group, maps[rows], objects[rows], rows))
                    self.triangles_cleaned += len(part.triangles)
                elif np.array_equal(kept[1], objects[rows]):
                    part = kept[2]
                    reused += 1
                else:   # objects before these were added or removed
                    part = _renumbered(kept[2], kept[1], objects[rows])
                cleaned[mesh_key, first] = (materials, objects[rows])
                parts.append(part)
        self._previous, self._adding = groups, {}
        if self._joined is None or reused < len(parts) or list(self._cleaned) != list(cleaned):
            self._joined = CleanGeometry.concatenate(parts)
            parts = self._joined.views(parts)   # kept as views of the whole: no second copy
        self._cleaned = {key: entry + (part,) for (key, entry), part in zip(cleaned.items(), parts)}
        return self._joined

    def _placed(self, local, keys, matrices, previous):
        """(The _Group of these instances, reusing the rows of `previous` whose matrix is
        unchanged; (n,) bool: row i holds what row i of `previous` held)."""
        n, V, T = len(keys), len(local.positions), len(local.triangles)
        source = np.full(n, -1, np.int64)
        if previous is not None:
            rows = {key: row for row, key in enumerate(previous.keys)}
            source = np.array([rows.get(key, -1) for key in keys], np.int64)
            known = source >= 0
            same = np.zeros(n, bool)
            same[known] = np.all(matrices[known] == previous.matrices[source[known]], axis=(1, 2))
            source[~same] = -1
            if n == len(previous.keys) and np.array_equal(source, np.arange(n)):
                return previous, np.ones(n, bool)   # every row as it was: nothing to copy
        group = _Group(local, list(keys), matrices, np.zeros(n, bool), np.zeros(n, bool),
                       np.zeros((n, V, 3), np.float32), np.zeros((n, T, 3, 3), np.float32),
                       np.zeros((n, T, 3, 2), np.float32), np.zeros((n, T, 3, 3), np.float32),
                       np.zeros((n, T, 3, 3), np.float32), np.zeros((n, T, 3, 3), np.float32),
                       np.zeros((n, 3, 3), np.float32))
        kept = np.flatnonzero(source >= 0)
        if len(kept):
            for name in ("usable", "mirrored", "vertices", "corner_normals", "corner_uvs", "corner_generated",
                         "corner_object", "corner_colors", "linear"):
                getattr(group, name)[kept] = getattr(previous, name)[source[kept]]
        changed = np.flatnonzero(source < 0)
        self.transformed.extend(keys[i] for i in changed)
        _transform(group, changed)
        return group, source == np.arange(n)


def _renumbered(part, old, new):
    """`part` (a CleanGeometry) with the object indices `old` of its instances now `new`."""
    number = np.zeros(int(old.max()) + 1, np.int32)
    number[old] = new
    return replace(part, triangle_object=number[part.triangle_object],
                   removed_unplaced=number[part.removed_unplaced], removed_zero_area=number[part.removed_zero_area])


def _transform(group, rows):
    """Fill `rows` of `group` from its LocalMesh and matrices, in batches."""
    matrices = group.matrices[rows]
    linear = matrices[:, :3, :3]
    det = np.linalg.det(linear) if len(rows) else np.zeros(0)
    usable = np.isfinite(det) & (np.abs(det) > 1e-30) & np.all(np.isfinite(matrices), axis=(1, 2))
    group.usable[rows] = usable
    group.mirrored[rows] = usable & (det < 0)
    rows, matrices, linear, det = rows[usable], matrices[usable], linear[usable], det[usable]
    local = group.local
    V, T = len(local.positions), len(local.triangles)
    per_batch = max(1, _BATCH_VERTICES // max(V, 3 * T, 1))
    positions = local.positions.astype(np.float64)
    normals = local.corner_normals.reshape(-1, 3)
    group.linear[rows] = linear
    normal_matrix_t = np.ascontiguousarray(normal_transform(linear).transpose(0, 2, 1)).astype(np.float32)
    linear_t = np.ascontiguousarray(linear.transpose(0, 2, 1))
    uvs = local.corner_uvs if local.corner_uvs is not None else np.zeros((T, 3, 2), np.float32)
    generated = local.corner_generated if local.corner_generated is not None else np.zeros((T, 3, 3), np.float32)
    colors = local.corner_colors if local.corner_colors is not None else np.zeros((T, 3, 3), np.float32)
    object_space = local.corner_object if local.corner_object is not None else np.zeros((T, 3, 3), np.float32)
    for start in range(0, len(rows), per_batch):
        sl = slice(start, start + per_batch)
        batch = rows[sl]
        group.vertices[batch] = positions @ linear_t[sl] + matrices[sl, None, :3, 3]
        group.corner_normals[batch] = (normals @ normal_matrix_t[sl]).reshape(len(batch), T, 3, 3)
        group.corner_uvs[batch] = uvs
        group.corner_generated[batch] = generated
        group.corner_colors[batch] = colors
        group.corner_object[batch] = object_space
        mirrored = batch[det[sl] < 0]
        for a in (group.corner_normals, group.corner_uvs, group.corner_generated, group.corner_object,
                  group.corner_colors):
            a[mirrored] = a[mirrored][:, :, [0, 2, 1]]


def _world_arrays(group, maps, objects, rows):
    """The Scene arrays of the usable rows among `rows` (a slice) of `group`; `maps` and
    `objects` are those rows'."""
    local, usable = group.local, group.usable[rows]
    V, T = len(local.positions), len(local.triangles)
    n = int(usable.sum())
    # Instances sharing a material map share a row of `map_table`.
    unique, map_rows = {}, np.empty(len(maps), np.int64)
    for i, m in enumerate(maps):
        map_rows[i] = unique.setdefault(m.tobytes(), (len(unique), m))[0]
    width = max(len(m) for _, m in unique.values())
    map_table = np.zeros((len(unique), width), np.int32)
    for row, m in unique.values():
        map_table[row, :len(m)] = m
        map_table[row, len(m):] = m[-1]   # Blender clamps indices past the last slot
    local_slot = np.clip(local.material_index, 0, width - 1)
    triangles = np.where(group.mirrored[rows][usable, None, None], local.triangles[:, [0, 2, 1]][None],
                         local.triangles[None])
    triangles = triangles + (V * np.arange(n, dtype=np.int64))[:, None, None]
    kept = slice(None) if n == len(usable) else usable   # a view, not a copy, when all are usable
    arrays = dict(vertices=group.vertices[rows][kept].reshape(-1, 3),
                  triangles=triangles.reshape(-1, 3).astype(np.int32),
                  corner_normals=group.corner_normals[rows][kept].reshape(-1, 3, 3),
                  corner_uvs=group.corner_uvs[rows][kept].reshape(-1, 3, 2),
                  corner_generated=group.corner_generated[rows][kept].reshape(-1, 3, 3),
                  corner_colors=group.corner_colors[rows][kept].reshape(-1, 3, 3),
                  corner_object=group.corner_object[rows][kept].reshape(-1, 3, 3),
                  triangle_material=map_table[map_rows[usable]][:, local_slot].reshape(-1),
                  triangle_object=np.repeat(objects[usable], T),
                  triangle_instance=np.repeat(np.arange(n, dtype=np.int32), T),
                  instance_transform=group.linear[rows][kept])
    left_out = arrays["triangle_material"] < 0   # slots mapped to -1
    if np.any(left_out):
        for name in ("triangles", "corner_normals", "corner_uvs", "corner_generated", "corner_object",
                     "corner_colors", "triangle_material", "triangle_object", "triangle_instance"):
            arrays[name] = arrays[name][~left_out]
    return arrays
