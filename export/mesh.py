"""Mesh instances -> world-space triangle arrays.

A mesh is read once per evaluated mesh datablock (`foreach_get` into NumPy: positions,
loop triangles, corner normals, active render UVs, material indices) and every instance
of it is transformed in NumPy, many instances per batch: positions by the instance matrix,
normals by its inverse transpose; a mirroring matrix (negative determinant) also swaps
two corners so the winding-derived geometric normal stays on the outside, like the
shading normals.
"""
from dataclasses import dataclass

import numpy as np

# Vertices transformed per NumPy batch (bounds the temporary (instances, V, 3) arrays).
_BATCH_VERTICES = 1 << 21


@dataclass
class LocalMesh:
    positions: np.ndarray        # (V,3) float32, object space
    triangles: np.ndarray        # (T,3) int32
    corner_normals: np.ndarray   # (T,3,3) float32, object space
    corner_uvs: np.ndarray       # (T,3,2) float32, or None without a UV map
    material_index: np.ndarray   # (T,) int32, mesh-local slot
    materials: list              # the mesh's own materials (for objects without slots)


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
        return LocalMesh(positions.reshape(V, 3), tri_vertices.reshape(T, 3), corner_normals, corner_uvs,
                         material_index, list(mesh.materials))
    finally:
        obj.to_mesh_clear()


class GeometryBuilder:
    """Collects (mesh, matrix, material map, object) instances; `finish()` -> world arrays."""

    def __init__(self):
        self._groups = {}   # mesh key -> [LocalMesh, matrices, material maps, object indices]

    def add(self, key, local, matrix, material_map, object_index):
        """`material_map` (S,) int32: mesh-local slot -> global material (reuse one array
        object for instances that share it: instances are grouped by it)."""
        group = self._groups.setdefault(key, [local, [], [], []])
        group[1].append(matrix)
        group[2].append(material_map)
        group[3].append(object_index)

    @property
    def num_instances(self):
        return sum(len(g[1]) for g in self._groups.values())

    def finish(self):
        parts = []
        base = 0
        for local, matrices, maps, objects in self._groups.values():
            for chunk in _transform_instances(local, np.asarray(matrices, np.float64), maps,
                                              np.asarray(objects, np.int32), base):
                base += len(chunk["vertices"])
                parts.append(chunk)
        if not parts:
            return dict(vertices=np.zeros((0, 3), np.float32), triangles=np.zeros((0, 3), np.int32),
                        corner_normals=np.zeros((0, 3, 3), np.float32), corner_uvs=np.zeros((0, 3, 2), np.float32),
                        triangle_material=np.zeros(0, np.int32), triangle_object=np.zeros(0, np.int32))
        return {name: np.concatenate([p[name] for p in parts]) for name in parts[0]}


def _transform_instances(local, matrices, maps, objects, base):
    """World-space arrays of every instance of `local`, in batches; yields dicts."""
    linear = matrices[:, :3, :3]
    det = np.linalg.det(linear)
    usable = np.isfinite(det) & (np.abs(det) > 1e-30) & np.all(np.isfinite(matrices), axis=(1, 2))
    if not np.all(usable):   # zero scale: nothing to render
        matrices, linear, det, objects = matrices[usable], linear[usable], det[usable], objects[usable]
        maps = [m for m, ok in zip(maps, usable) if ok]
    if len(matrices) == 0:
        return
    # Instances sharing a material map share a row of `map_table`.
    unique, rows = {}, np.empty(len(maps), np.int64)
    for i, m in enumerate(maps):
        rows[i] = unique.setdefault(id(m), (len(unique), m))[0]
    width = max(len(m) for _, m in unique.values())
    map_table = np.zeros((len(unique), width), np.int32)
    for row, m in unique.values():
        map_table[row, :len(m)] = m
        map_table[row, len(m):] = m[-1]   # Blender clamps indices past the last slot
    local_slot = np.clip(local.material_index, 0, width - 1)

    V, T = len(local.positions), len(local.triangles)
    per_batch = max(1, _BATCH_VERTICES // max(V, 3 * T, 1))
    positions = local.positions.astype(np.float64)
    normals = local.corner_normals.reshape(-1, 3)
    # Normals transform by inv(L)^T = [c1 x c2, c2 x c0, c0 x c1] / det(L) (columns c_i of L);
    # the positive factor 1/|det| is dropped (normals are renormalised), its sign kept.
    c0, c1, c2 = linear[:, :, 0], linear[:, :, 1], linear[:, :, 2]
    normal_matrix = np.stack([np.cross(c1, c2), np.cross(c2, c0), np.cross(c0, c1)], axis=2) * np.sign(det)[:, None, None]
    normal_matrix_t = np.ascontiguousarray(normal_matrix.transpose(0, 2, 1)).astype(np.float32)
    linear_t = np.ascontiguousarray(linear.transpose(0, 2, 1))
    for start in range(0, len(matrices), per_batch):
        sl = slice(start, start + per_batch)
        n = len(matrices[sl])
        vertices = positions @ linear_t[sl] + matrices[sl, None, :3, 3]
        corner_normals = (normals @ normal_matrix_t[sl]).reshape(n, T, 3, 3)
        triangles = local.triangles[None] + (base + V * np.arange(n, dtype=np.int64))[:, None, None]
        uvs = np.broadcast_to(local.corner_uvs if local.corner_uvs is not None else
                              np.zeros((T, 3, 2), np.float32), (n, T, 3, 2)).copy()
        mirrored = det[sl] < 0
        if np.any(mirrored):
            for a in (triangles, corner_normals, uvs):
                a[mirrored] = a[mirrored][:, :, [0, 2, 1]]
        yield dict(vertices=vertices.reshape(-1, 3).astype(np.float32),
                   triangles=triangles.reshape(-1, 3).astype(np.int32),
                   corner_normals=corner_normals.reshape(-1, 3, 3),
                   corner_uvs=uvs.reshape(-1, 3, 2),
                   triangle_material=map_table[rows[sl]][:, local_slot].reshape(-1),
                   triangle_object=np.repeat(objects[sl], T))
        base += n * V
