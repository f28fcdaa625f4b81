"""Incremental export (export/incremental.py): after an edit, a SceneExporter re-exports only
what changed, and its Scene equals a fresh full export of the edited scene, array by array."""
import math
import sys
from dataclasses import fields

import bpy
import numpy as np
import pytest

from blender_util import add_camera, add_light, diffuse_material, reset_blender, set_world_color
from test_export import cube


def exporter_class():
    return sys.modules["vpl_render"].export.SceneExporter


class HandlerExports:
    """Exports made in Blender's depsgraph_update_post / frame_change_post handlers, where
    `depsgraph.updates` lists what changed (as in view_update and Persistent Data renders;
    elsewhere this bpy build leaves it empty). `changes` merges the Changes of every
    export since the last `take()`, `stats` adds up their counters."""

    def __init__(self, exporter):
        self.exporter = exporter
        self.results = []

    def __enter__(self):
        bpy.app.handlers.depsgraph_update_post.append(self._export)
        bpy.app.handlers.frame_change_post.append(self._export)
        return self

    def __exit__(self, *exc):
        bpy.app.handlers.depsgraph_update_post.remove(self._export)
        bpy.app.handlers.frame_change_post.remove(self._export)

    def _export(self, scene, depsgraph):
        scene_out, changes = self.exporter.export(depsgraph)
        self.results.append((scene_out, changes, dict(self.exporter.stats)))

    def take(self):
        """(last Scene, merged Changes, summed stats) after evaluating the edits made."""
        bpy.context.view_layer.update()
        assert self.results, "no depsgraph update happened"
        results, self.results = self.results, []
        changes = results[0][1]
        for _, more, _ in results[1:]:
            changes = type(changes)(geometry=changes.geometry | more.geometry,
                                    **{f: getattr(changes, f) or getattr(more, f)
                                       for f in ("materials", "lights", "camera", "world", "everything")})
        stats = {k: sum(r[2][k] for r in results) for k in results[0][2]}
        return results[-1][0], changes, stats


def checker_material():
    """A Principled material whose base colour is a generated UV grid image."""
    material = bpy.data.materials.new("Checker")
    material.use_nodes = True
    nodes = material.node_tree.nodes
    image = bpy.data.images.new("CheckerImage", 16, 16)
    image.generated_type = "UV_GRID"
    texture = nodes.new("ShaderNodeTexImage")
    texture.image = image
    material.node_tree.links.new(texture.outputs["Color"], nodes["Principled BSDF"].inputs["Base Color"])
    return material


def build_scene():
    """Textured A, B1 and B2 sharing a mesh, C with a Subdivision modifier, a small D,
    a point and an area light, a camera and a world."""
    scene = reset_blender()
    add_camera(scene, (0, -12, 4), (math.radians(75), 0, 0))
    set_world_color(scene, (0.1, 0.2, 0.3))
    a = cube("A", location=(-4, 0, 0))
    a.data.materials.append(checker_material())
    b1 = cube("B1", location=(0, 3, 0))
    b1.data.materials.append(diffuse_material((0.2, 0.4, 0.8), name="Blue"))
    b2 = bpy.data.objects.new("B2", b1.data)
    b2.location = (3, 3, 0)
    b2.rotation_euler = (0, 0, 0.5)
    scene.collection.objects.link(b2)
    c = cube("C", location=(4, 0, 0), scale=(-1, 1, 1))   # mirrored, smooth by the modifier
    c.modifiers.new("Subdivision", "SUBSURF").levels = 2
    c.data.materials.append(diffuse_material((0.8, 0.2, 0.2), name="Red"))
    cube("D", location=(0, -2, 0), scale=(0.2, 0.2, 0.2))
    add_light(scene, "POINT", (0, 0, 5), energy=200.0)
    add_light(scene, "AREA", (0, 0, 6), rotation=(0.2, 0, 0), energy=100.0, size=2.0)
    return scene


def full_export():
    return exporter_class()().export(bpy.context.evaluated_depsgraph_get())[0]


def assert_same_scene(ours, fresh):
    """Every array (values, dtype, order), name and warning of two exported Scenes equal."""
    def same(a, b, where):
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), where
        else:
            assert a == b, where

    scene_type = type(fresh)
    for f in fields(scene_type):
        a, b = getattr(ours, f.name), getattr(fresh, f.name)
        if f.name in ("materials", "lights", "camera"):
            for g in fields(type(b)):
                x, y = getattr(a, g.name), getattr(b, g.name)
                if g.name == "textures":
                    assert [t.name for t in x] == [t.name for t in y]
                    for s, t in zip(x, y):
                        same(s.pixels, t.pixels, f"texture {t.name}")
                else:
                    same(x, y, f"{f.name}.{g.name}")
        else:
            same(a, b, f.name)
    for derived in ("face_normals", "triangle_area", "emissive_triangles"):
        same(getattr(ours, derived), getattr(fresh, derived), derived)


@pytest.fixture
def exports():
    build_scene()
    exporter = exporter_class()()
    scene, changes = exporter.export(bpy.context.evaluated_depsgraph_get())
    assert changes.everything and len(scene.triangles) > 0
    assert exporter.stats["meshes_read"] == 4   # A, the shared B mesh, C, D
    with HandlerExports(exporter) as handler_exports:
        yield handler_exports


def test_moving_an_object_transforms_only_it(exports):
    bpy.data.objects["D"].location.x += 1.5
    scene, changes, stats = exports.take()
    assert_same_scene(scene, full_export())
    assert changes.geometry == {"D"}
    assert not (changes.materials or changes.lights or changes.camera or changes.world or changes.everything)
    assert stats == dict(meshes_read=0, materials_converted=0, instances_transformed=1, triangles_cleaned=12)


def test_moving_one_of_two_objects_sharing_a_mesh(exports):
    bpy.data.objects["B2"].rotation_euler.z += 0.3
    scene, changes, stats = exports.take()
    assert_same_scene(scene, full_export())
    assert changes.geometry == {"B2"} and stats["instances_transformed"] == 1 and stats["meshes_read"] == 0
    assert stats["triangles_cleaned"] == 24   # the instances of the mesh B1 and B2 share are one part


def test_editing_a_material_converts_only_it(exports):
    blue = bpy.data.materials["Blue"]
    blue.node_tree.nodes["Diffuse BSDF"].inputs["Color"].default_value = (0.9, 0.9, 0.1, 1)
    scene, changes, stats = exports.take()
    assert_same_scene(scene, full_export())
    assert changes.materials and not changes.geometry
    assert not (changes.lights or changes.camera or changes.world)
    assert stats == dict(meshes_read=0, materials_converted=1, instances_transformed=0, triangles_cleaned=0)


def test_an_edit_of_only_the_glossy_fresnel_is_a_material_change(exports):
    """A metal's Specular Tint changes nothing but its F82-tint term (specular_f82)."""
    blue = bpy.data.materials["Blue"]
    tree = blue.node_tree
    metal = tree.nodes.new("ShaderNodeBsdfPrincipled")
    metal.inputs["Metallic"].default_value = 1.0
    tree.links.new(metal.outputs[0], tree.nodes["Material Output"].inputs["Surface"])
    exports.take()
    metal.inputs["Specular Tint"].default_value = (0.5, 0.6, 0.9, 1)
    scene, changes, _ = exports.take()
    assert changes.materials
    assert_same_scene(scene, full_export())
    row = scene.materials.names.index("Blue")
    assert scene.materials.specular_f82[row].max() > 0


def test_textured_material_edit_keeps_its_decoded_image(exports):
    texture = exports.exporter._images
    checker = bpy.data.materials["Checker"]
    checker.node_tree.nodes["Principled BSDF"].inputs["Roughness"].default_value = 0.2
    before = texture.cached(bpy.data.images["CheckerImage"].as_pointer())
    scene, changes, stats = exports.take()
    assert texture.cached(bpy.data.images["CheckerImage"].as_pointer()) is before   # not decoded again
    assert_same_scene(scene, full_export())
    assert changes.materials and stats["materials_converted"] == 1 and stats["meshes_read"] == 0


def test_editing_an_image_reconverts_its_material(exports):
    bpy.data.images["CheckerImage"].generated_type = "COLOR_GRID"
    scene, changes, stats = exports.take()
    assert_same_scene(scene, full_export())
    assert changes.materials and not changes.geometry
    assert stats["materials_converted"] == 1 and stats["meshes_read"] == 0


def test_editing_a_light_changes_only_lights(exports):
    light = bpy.data.lights["Point"]
    light.energy = 350.0
    light.color = (1.0, 0.5, 0.2)
    scene, changes, stats = exports.take()
    assert_same_scene(scene, full_export())
    assert changes.lights and not changes.geometry
    assert not (changes.materials or changes.camera or changes.world)
    assert stats == dict(meshes_read=0, materials_converted=0, instances_transformed=0, triangles_cleaned=0)


def test_moving_the_camera_changes_only_the_camera(exports):
    bpy.context.scene.camera.location.x += 0.7
    scene, changes, stats = exports.take()
    assert_same_scene(scene, full_export())
    assert changes.camera and not (changes.geometry or changes.materials or changes.lights or changes.world)
    assert stats == dict(meshes_read=0, materials_converted=0, instances_transformed=0, triangles_cleaned=0)


def test_world_edit_changes_only_the_world(exports):
    set_world_color(bpy.context.scene, (0.5, 0.5, 0.5), strength=2.0)
    scene, changes, _ = exports.take()
    assert_same_scene(scene, full_export())
    assert changes.world and not (changes.geometry or changes.materials or changes.lights or changes.camera)


def test_adding_and_deleting_objects(exports):
    cube("E", location=(0, -5, 1))
    bpy.data.objects.remove(bpy.data.objects["D"])
    scene, changes, stats = exports.take()
    assert_same_scene(scene, full_export())
    assert changes.geometry == {"D", "E"}
    assert stats["meshes_read"] == 1 and stats["instances_transformed"] == 1 and stats["triangles_cleaned"] == 12


def test_deleting_renumbers_materials(exports):
    bpy.data.objects.remove(bpy.data.objects["A"])   # its Checker was material row 0
    scene, changes, stats = exports.take()
    assert_same_scene(scene, full_export())
    # The other objects' triangle_material rows shifted: their triangles changed too.
    assert changes.materials and changes.geometry == {"A", "B1", "B2", "C", "D"}
    assert stats["meshes_read"] == 0 and stats["instances_transformed"] == 0
    assert stats["triangles_cleaned"] == 228   # all but A's: their material rows shifted


def test_hiding_an_object(exports):
    bpy.data.objects["B1"].hide_render = True
    scene, changes, stats = exports.take()
    assert_same_scene(scene, full_export())
    assert changes.geometry == {"B1"} and stats["meshes_read"] == 0 and stats["instances_transformed"] == 0
    assert stats["triangles_cleaned"] == 12   # B2's (its row moved); C's and D's only renumbered


def test_editing_a_mesh_reads_only_it(exports):
    b1 = bpy.data.objects["B1"]
    b1.data.vertices[0].co.x -= 0.5
    b1.data.update()
    scene, changes, stats = exports.take()
    assert_same_scene(scene, full_export())
    assert changes.geometry == {"B1", "B2"}   # they share the mesh
    assert stats == dict(meshes_read=1, materials_converted=0, instances_transformed=2, triangles_cleaned=24)


def test_editing_a_modifier_reads_only_its_object(exports):
    bpy.data.objects["C"].modifiers["Subdivision"].levels = 1
    scene, changes, stats = exports.take()
    assert_same_scene(scene, full_export())
    assert changes.geometry == {"C"}
    assert stats == dict(meshes_read=1, materials_converted=0, instances_transformed=1, triangles_cleaned=48)


def test_warnings_of_bad_triangles_in_a_part_kept_across_updates():
    """A mesh with a zero-area and a far-away triangle keeps its cleaned part (and the
    warnings naming it) while another object moves, and while one before it is hidden
    (which renumbers its object)."""
    build_scene()
    mesh = bpy.data.meshes.new("Bad")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (2, 0, 0), (0, 1, 0), (1e13, 0, 0), (0, 0, 1)],
                     [], [(0, 1, 2), (0, 3, 5), (4, 3, 5)])
    bpy.context.scene.collection.objects.link(bpy.data.objects.new("Bad", mesh))
    exporter = exporter_class()()
    first, _ = exporter.export(bpy.context.evaluated_depsgraph_get())
    removals = [w for w in first.warnings if w.startswith("removed")]
    assert removals == ["removed 1 non-finite or too distant (beyond 1e12) triangles (in Bad)",
                        "removed 1 zero-area triangles (in Bad)"]
    with HandlerExports(exporter) as exports:
        bpy.data.objects["D"].location.x += 1.5
        scene, changes, stats = exports.take()
        assert_same_scene(scene, full_export())   # warnings included
        assert changes.geometry == {"D"} and stats["triangles_cleaned"] == 12
        bpy.data.objects["D"].hide_render = True
        scene, changes, stats = exports.take()
        assert_same_scene(scene, full_export())
        assert changes.geometry == {"D"} and stats["triangles_cleaned"] == 0
        assert scene.object_names.index("Bad") < first.object_names.index("Bad")
    assert [w for w in scene.warnings if w.startswith("removed")] == removals


def test_instances_of_a_mesh_are_cleaned_in_parts(monkeypatch):
    """Parts of two instances here (of ~65k triangles in use): moving one of the instances
    sharing a mesh re-cleans only its part; after a deletion shifts the rows the Scene
    still equals a fresh export."""
    monkeypatch.setattr(sys.modules["vpl_render"].export.mesh, "_PART_TRIANGLES", 24)
    scene = build_scene()
    for i in range(6):
        copy = bpy.data.objects.new(f"Copy{i}", bpy.data.objects["B1"].data)
        copy.location = (i, 6, 0)
        scene.collection.objects.link(copy)
    exporter = exporter_class()()
    exporter.export(bpy.context.evaluated_depsgraph_get())
    with HandlerExports(exporter) as exports:
        bpy.data.objects["Copy2"].location.z += 1
        exported, changes, stats = exports.take()
        assert_same_scene(exported, full_export())
        assert changes.geometry == {"Copy2"} and stats["triangles_cleaned"] == 24
        bpy.data.objects.remove(bpy.data.objects["Copy0"])
        exported, changes, _ = exports.take()
        assert_same_scene(exported, full_export())
        assert "Copy0" in changes.geometry


def test_nothing_changed(exports):
    exporter = exports.exporter
    bpy.data.objects["D"].location.z += 0.1
    exports.take()
    scene, changes = exporter.export(bpy.context.evaluated_depsgraph_get())   # no updates since
    assert changes.none
    assert exporter.stats == dict(meshes_read=0, materials_converted=0, instances_transformed=0, triangles_cleaned=0)
    assert_same_scene(scene, full_export())


def test_frame_change_with_animated_object_and_camera():
    scene = build_scene()
    d, camera = bpy.data.objects["D"], scene.camera
    for frame, x in ((1, 0.0), (10, 3.0)):
        d.location.x = x
        d.keyframe_insert("location", frame=frame)
        camera.location.x = -x
        camera.keyframe_insert("location", frame=frame)
    scene.frame_set(1)
    exporter = exporter_class()()
    exporter.export(bpy.context.evaluated_depsgraph_get())
    with HandlerExports(exporter) as exports:
        scene.frame_set(5)
        exported, changes, stats = exports.take()
    assert_same_scene(exported, full_export())
    assert changes.geometry == {"D"} and changes.camera
    assert not (changes.materials or changes.lights or changes.world)
    assert stats == dict(meshes_read=0, materials_converted=0, instances_transformed=1, triangles_cleaned=12)


def test_viewport_camera_and_a_new_depsgraph():
    build_scene()
    Camera = sys.modules["vpl_render"].vpl_engine.scene.Camera
    exporter = exporter_class()()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    view = Camera(world_from_camera=np.eye(4), projection=np.diag([1.0, 1.0, -1.0, 1.0]),
                  width=64, height=48)
    exporter.export(depsgraph, camera=view)
    moved = Camera(world_from_camera=np.eye(4) + np.eye(4, k=3) * 0.5, projection=view.projection, width=64, height=48)
    scene, changes = exporter.export(depsgraph, camera=moved)
    assert changes.camera and not changes.geometry and scene.camera is moved
    # A depsgraph the exporter has not seen (another view layer or render) starts over.
    with bpy.context.temp_override(view_layer=bpy.context.scene.view_layers.new("Other")):
        scene, changes = exporter.export(bpy.context.evaluated_depsgraph_get())
    assert changes.everything and exporter.stats["meshes_read"] == 4


def test_reassigning_a_material_slot(exports):
    b2 = bpy.data.objects["B2"]
    b2.material_slots[0].link = "OBJECT"
    b2.material_slots[0].material = bpy.data.materials["Red"]
    scene, changes, stats = exports.take()
    assert_same_scene(scene, full_export())
    # Blender re-evaluates the mesh B1 and B2 share (read once); the material table is the same.
    assert changes.geometry == {"B1", "B2"} and not changes.materials
    assert stats == dict(meshes_read=1, materials_converted=0, instances_transformed=2, triangles_cleaned=24)


def test_geometry_nodes_instances():
    from test_export import instance_on_points
    scene = build_scene()
    prototype = cube("Prototype", location=(0, 0, -50), scale=(0.1, 0.1, 0.1))
    prototype.hide_render = True
    points = bpy.data.meshes.new("Points")
    points.from_pydata([(x, y, 2) for x in range(5) for y in range(4)], [], [])
    scatter = bpy.data.objects.new("Scatter", points)
    scene.collection.objects.link(scatter)
    instance_on_points(scatter, prototype)
    exporter = exporter_class()()
    exporter.export(bpy.context.evaluated_depsgraph_get())
    with HandlerExports(exporter) as exports:
        scatter.location.y += 1
        scene_out, changes, stats = exports.take()
        assert_same_scene(scene_out, full_export())
        assert changes.geometry == {"Scatter"} and stats["meshes_read"] == 0
        assert stats["instances_transformed"] == 20
        prototype.data.vertices[0].co.z += 0.5
        prototype.data.update()
        scene_out, changes, stats = exports.take()
        assert_same_scene(scene_out, full_export())
        assert changes.geometry == {"Scatter"} and stats["meshes_read"] == 2   # the points and the instance mesh


def test_a_cancelled_or_failed_export_is_followed_by_a_full_one():
    scene = build_scene()
    SceneError = sys.modules["vpl_render"].vpl_engine.SceneError
    exporter = exporter_class()()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    cancelled, _ = exporter.export(depsgraph, cancel=lambda: True)
    assert any("cancelled" in w for w in cancelled.warnings)
    _, changes = exporter.export(depsgraph)
    assert changes.everything
    camera = scene.camera
    scene.camera = None
    with pytest.raises(SceneError, match="no camera"):
        exporter.export(bpy.context.evaluated_depsgraph_get())
    scene.camera = camera
    exported, changes = exporter.export(bpy.context.evaluated_depsgraph_get())
    assert changes.everything and exporter.stats["meshes_read"] == 4
    assert_same_scene(exported, full_export())
