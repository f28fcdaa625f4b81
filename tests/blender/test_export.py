"""Geometry export: instances with their world matrices, normals, material slots, speed."""
import math
import sys
import time

import bpy
import numpy as np
import pytest

from blender_util import add_camera, diffuse_material, export_scene, reset_blender, set_world_color


def new_scene():
    scene = reset_blender()
    add_camera(scene, (0, 0, 10), (0, 0, 0))
    return scene


def cube(name, location=(0, 0, 0), scale=(1, 1, 1), link=True):
    """A unit cube (side 2) as a new object with its own mesh."""
    mesh = bpy.data.meshes.new(name)
    verts = [(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    mesh.from_pydata(verts, [], faces)
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    obj.location = location
    obj.scale = scale
    if link:
        bpy.context.scene.collection.objects.link(obj)
    return obj


def triangles_of(s, name):
    index = s.object_names.index(name)
    return np.flatnonzero(s.triangle_object == index)


def bbox(s, tris):
    corners = s.vertices[s.triangles[tris]].reshape(-1, 3)
    return corners.min(axis=0), corners.max(axis=0)


def centroids(s, tris):
    return s.vertices[s.triangles[tris]].mean(axis=1)


def assert_outward(s, tris, center):
    """Winding-derived face normals and corner normals point away from `center`."""
    outward = centroids(s, tris) - center
    assert np.all(np.sum(s.face_normals[tris] * outward, axis=1) > 0)
    assert np.all(np.einsum("tcj,tj->tc", s.corner_normals[tris], outward) > 0)


def test_collection_instances_use_their_world_matrices():
    scene = new_scene()
    collection = bpy.data.collections.new("Source")   # not linked to the scene: only instances render
    source = cube("Box", location=(1, 0, 0), link=False)
    collection.objects.link(source)
    matrices = {}
    for i, (location, angle, scale) in enumerate([((5, 0, 0), 0.0, 1.0), ((0, 5, 0), math.pi / 2, 2.0)]):
        empty = bpy.data.objects.new(f"Empty{i}", None)
        empty.instance_type = "COLLECTION"
        empty.instance_collection = collection
        empty.location, empty.rotation_euler, empty.scale = location, (0, 0, angle), (scale,) * 3
        scene.collection.objects.link(empty)
        bpy.context.view_layer.update()
        matrices[f"Empty{i}/Box"] = np.array(empty.matrix_world) @ np.array(source.matrix_world)
    s = export_scene()
    assert len(s.triangles) == 24
    for name, matrix in matrices.items():
        tris = triangles_of(s, name)
        assert len(tris) == 12
        corners = np.array([[x, y, z, 1] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) @ matrix.T
        lo, hi = bbox(s, tris)
        np.testing.assert_allclose(lo, corners[:, :3].min(axis=0), atol=1e-5)
        np.testing.assert_allclose(hi, corners[:, :3].max(axis=0), atol=1e-5)
        assert_outward(s, tris, matrix[:3, 3])


def test_array_modifier_is_evaluated():
    new_scene()
    obj = cube("Arrayed", location=(0, 0, 1))
    array = obj.modifiers.new("Array", "ARRAY")
    array.count = 3
    array.relative_offset_displace = (1.5, 0, 0)   # cubes at x = 0, 3, 6 (object space)
    s = export_scene()
    assert len(s.triangles) == 36
    lo, hi = bbox(s, np.arange(36))
    np.testing.assert_allclose(lo, (-1, -1, 0), atol=1e-5)
    np.testing.assert_allclose(hi, (7, 1, 2), atol=1e-5)


def instance_on_points(target, instance_obj):
    """Geometry nodes on `target`: an instance of `instance_obj` on each of its points."""
    group = bpy.data.node_groups.new("Scatter", "GeometryNodeTree")
    group.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    group.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    nodes, links = group.nodes, group.links
    group_in, group_out = nodes.new("NodeGroupInput"), nodes.new("NodeGroupOutput")
    on_points, info = nodes.new("GeometryNodeInstanceOnPoints"), nodes.new("GeometryNodeObjectInfo")
    info.inputs["Object"].default_value = instance_obj
    links.new(group_in.outputs[0], on_points.inputs["Points"])
    links.new(info.outputs["Geometry"], on_points.inputs["Instance"])
    links.new(on_points.outputs[0], group_out.inputs[0])
    target.modifiers.new("Scatter", "NODES").node_group = group


def test_geometry_nodes_instances_are_transformed_and_read_once():
    scene = new_scene()
    prototype = cube("Prototype", location=(0, 0, -50), scale=(0.1, 0.1, 0.1))
    prototype.hide_render = True
    grid_mesh = bpy.data.meshes.new("Points")
    points = np.array([(x, y, 0) for x in range(25) for y in range(40)], float)   # 1000 points
    grid_mesh.from_pydata(points.tolist(), [], [])
    grid = bpy.data.objects.new("Scatter", grid_mesh)
    grid.location = (0, 0, 3)
    grid.scale = (2, 2, 2)
    scene.collection.objects.link(grid)
    instance_on_points(grid, prototype)

    exporter = sys.modules["vpl_render"].export.SceneExporter()
    s, _ = exporter.export(bpy.context.evaluated_depsgraph_get())
    assert len(s.triangles) == 1000 * 12
    # Object Info (original space) keeps no transform of the prototype: 0.2-wide cubes
    # scaled by the grid's matrix, centred on the grid's world-space points.
    centers = s.vertices[s.triangles].reshape(1000, 12 * 3, 3).mean(axis=1)
    expected = points * 2 + (0, 0, 3)
    order = np.lexsort(centers.T[::-1])
    np.testing.assert_allclose(centers[order], expected[np.lexsort(expected.T[::-1])], atol=1e-4)
    sizes = np.ptp(s.vertices[s.triangles].reshape(1000, 36, 3), axis=1)
    np.testing.assert_allclose(sizes, 4.0, atol=1e-5)   # side 2 * object scale 2 (Object Info: original)
    assert exporter.stats["meshes_read"] == 2   # the instancer itself (no faces left) and the one shared instance mesh


def test_negative_scale_keeps_normals_outward():
    new_scene()
    for i, scale in enumerate([(-1, 1, 1), (1, -2, 1), (-1, -1, -1), (1, 1, 1)]):
        cube(f"Mirrored{i}", location=(4 * i, 0, 0), scale=scale)
    s = export_scene()
    assert len(s.triangles) == 48
    for i in range(4):
        tris = triangles_of(s, f"Mirrored{i}")
        assert_outward(s, tris, np.array([4 * i, 0, 0]))
        # A flat cube: every corner normal is the face normal.
        np.testing.assert_allclose(s.corner_normals[tris], np.repeat(s.face_normals[tris][:, None], 3, 1), atol=1e-5)


def uv_sphere(name, smooth, location=(0, 0, 0), scale=(1, 1, 1)):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=24, ring_count=12, radius=1, location=location, scale=scale)
    obj = bpy.context.object
    obj.name = name
    for polygon in obj.data.polygons:
        polygon.use_smooth = smooth
    return obj


def test_smooth_and_flat_normals():
    new_scene()
    uv_sphere("Smooth", True, location=(-3, 0, 0))
    uv_sphere("Flat", False, location=(3, 0, 0))
    uv_sphere("Stretched", True, location=(0, 4, 0), scale=(1, 1, 3))
    s = export_scene()
    smooth, flat, stretched = (triangles_of(s, n) for n in ("Smooth", "Flat", "Stretched"))
    corners = s.vertices[s.triangles]
    radial = corners[smooth] - (-3, 0, 0)
    radial /= np.linalg.norm(radial, axis=2, keepdims=True)
    # Smooth: averaged face normals, close to radial and varying over each triangle.
    np.testing.assert_allclose(s.corner_normals[smooth], radial, atol=0.02)
    assert np.all(np.ptp(s.corner_normals[smooth], axis=1).max(axis=1) > 0.05)
    np.testing.assert_allclose(s.corner_normals[flat], np.repeat(s.face_normals[flat][:, None], 3, 1), atol=1e-5)
    # Inverse transpose: the ellipsoid x^2 + y^2 + z^2/9 = 1 has normals along (x, y, z/9).
    p = corners[stretched] - (0, 4, 0)
    gradient = p * (1, 1, 1 / 9)
    gradient /= np.linalg.norm(gradient, axis=2, keepdims=True)
    assert np.mean(np.sum(s.corner_normals[stretched] * gradient, axis=2)) > 0.995


def test_custom_normals_are_honoured():
    new_scene()
    obj = uv_sphere("Custom", True)
    obj.data.normals_split_custom_set_from_vertices([(0, 0, 1)] * len(obj.data.vertices))
    obj.rotation_euler = (math.pi / 2, 0, 0)   # custom +Z becomes world -Y
    s = export_scene()
    np.testing.assert_allclose(s.corner_normals.reshape(-1, 3), np.tile((0, -1, 0), (s.corner_normals.size // 3, 1)),
                               atol=1e-3)   # Blender stores custom normals compressed


def test_material_slots_map_to_global_materials():
    new_scene()
    red, green, blue = (diffuse_material(c, name=n) for c, n in
                        [((1, 0, 0), "Red"), ((0, 1, 0), "Green"), ((0, 0, 1), "Blue")])
    a = cube("A")
    a.data.materials.append(red)
    a.data.materials.append(green)
    for polygon in a.data.polygons:
        polygon.material_index = polygon.index % 2
    b = bpy.data.objects.new("B", a.data)   # same mesh, slot 0 linked to the object
    b.location = (5, 0, 0)
    bpy.context.scene.collection.objects.link(b)
    b.material_slots[0].link = "OBJECT"
    b.material_slots[0].material = blue
    c = cube("NoMaterial", location=(-5, 0, 0))
    s = export_scene()
    names = np.array(s.materials.names)
    assert sorted(set(names[s.triangle_material[triangles_of(s, "A")]])) == ["Green", "Red"]
    assert sorted(set(names[s.triangle_material[triangles_of(s, "B")]])) == ["Blue", "Green"]
    assert set(names[s.triangle_material[triangles_of(s, "NoMaterial")]]) == {"(no material)"}
    np.testing.assert_allclose(s.materials.diffuse[list(names).index("(no material)")], 0.8)
    # Triangles of one polygon share its material; the two objects agree where slot 1 is used.
    tri_a, tri_b = s.triangle_material[triangles_of(s, "A")], s.triangle_material[triangles_of(s, "B")]
    assert np.array_equal(tri_a == list(names).index("Green"), tri_b == list(names).index("Green"))
    assert c.name in s.object_names


def test_hidden_objects_skipped_and_text_exported():
    scene = new_scene()
    cube("Hidden").hide_render = True
    bpy.ops.object.text_add(location=(0, 0, 0))
    s = export_scene()
    assert "Hidden" not in s.object_names
    assert len(s.triangles) > 20 and all(name.startswith("Text") for name in s.object_names)
    assert scene.camera is not None


def test_uvs_follow_the_active_render_map():
    new_scene()
    obj = cube("UV")
    mesh = obj.data
    for name, offset in (("first", 0.0), ("second", 10.0)):
        layer = mesh.uv_layers.new(name=name)
        layer.uv.foreach_set("vector", (np.arange(len(mesh.loops) * 2, dtype=np.float32) + offset).tolist())
    mesh.uv_layers["second"].active_render = True
    s = export_scene()
    assert s.corner_uvs.min() >= 10.0


def test_no_camera_and_cancel():
    scene = reset_blender()
    SceneError = sys.modules["vpl_render"].vpl_engine.SceneError   # the add-on's own class
    cube("Lonely")
    with pytest.raises(SceneError, match="no camera"):
        export_scene()
    add_camera(scene, (0, 0, 10), (0, 0, 0))
    cancelled = export_scene(cancel=lambda: True)
    assert len(cancelled.triangles) == 0 and any("cancelled" in w for w in cancelled.warnings)


def test_million_triangles_export_in_seconds():
    new_scene()
    n = 708
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=n, y_subdivisions=n, size=4, location=(1, 2, 3))
    obj = bpy.context.object
    obj.rotation_euler = (0, 0, math.pi / 2)
    start = time.perf_counter()
    s = export_scene()
    elapsed = time.perf_counter() - start
    print(f"\nexported {len(s.triangles)} triangles in {elapsed:.2f} s")
    assert len(s.triangles) == 2 * n * n
    lo, hi = s.bounds
    np.testing.assert_allclose(lo, (-1, 0, 3), atol=1e-4)
    np.testing.assert_allclose(hi, (3, 4, 3), atol=1e-4)
    np.testing.assert_allclose(s.corner_normals[:, :, 2], 1.0, atol=1e-5)


def test_world_color():
    scene = new_scene()
    cube("Anything")
    scene.world = None
    np.testing.assert_allclose(export_scene().world_color, 0.0)   # no world: black, as Cycles
    set_world_color(scene, (0.2, 0.4, 0.6), strength=2.5)
    s = export_scene()
    np.testing.assert_allclose(s.world_color, (0.5, 1.0, 1.5), rtol=1e-6)
    assert s.warnings == []


def test_world_environment_texture_becomes_a_map(tmp_path):
    scene = new_scene()
    world = set_world_color(scene, (0, 0, 0), strength=2.0)
    # Equirectangular map: bright upper half, dark lower half -> solid-angle mean 0.5 * (3 + 1).
    image = bpy.data.images.new("Sky", 8, 4, float_buffer=True)
    pixels = np.ones((4, 8, 4), np.float32)
    pixels[2:, :, :3] = 3.0   # Blender's rows are bottom-up: rows 2-3 are the upper half
    image.pixels.foreach_set(pixels.ravel())
    env = world.node_tree.nodes.new("ShaderNodeTexEnvironment")
    env.image = image
    world.node_tree.links.new(env.outputs["Color"], world.node_tree.nodes["Background"].inputs["Color"])
    s = export_scene()
    # At least 64 rows, bilinear between the texels: symmetric about the horizon, so the
    # solid-angle mean stays that of the texels.
    assert s.world.radiance.shape == (64, 128, 3)
    np.testing.assert_allclose(s.world_color, 2.0 * 2.0, rtol=1e-3)
    np.testing.assert_allclose(s.world.radiance[0], 2.0 * 3.0, rtol=1e-5)
    np.testing.assert_allclose(s.world.radiance[-1], 2.0 * 1.0, rtol=1e-5)
    assert not any("Sky" in w for w in s.warnings)
