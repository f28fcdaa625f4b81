"""Material inputs outside the node evaluator, baked by Cycles (export/material_bake.py):
the bakes in the evaluator's texture layout, a Magic Texture over the UVs (one bake over
UV space for two objects) and a Brick Texture over the Generated coordinates (unlinked
Vector, one bake per object) against Cycles, later exports from the caches, a mesh edit,
a failed bake and a mesh without UVs named."""
import math
import sys

import bpy
import numpy as np
import pytest

from blender_util import (add_camera, add_light, add_plane, configure_cycles, configure_vpl, diffuse_material,
                          export_scene, render_to_exr, reset_blender, set_resolution, set_world_color)

BLOCK = 8   # pixels per side of the compared block means


@pytest.fixture(autouse=True)
def bake_cache(tmp_path, monkeypatch):
    """Every test bakes into a cache of its own (never the user's)."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))


def _bake_module():
    return sys.modules["vpl_render.export.material_bake"]


def _magic_over_uv(nodes, links):
    magic = nodes.new("ShaderNodeTexMagic")
    magic.turbulence_depth = 3
    magic.inputs["Scale"].default_value = 3.0
    links.new(nodes.new("ShaderNodeTexCoord").outputs["UV"], magic.inputs["Vector"])
    return magic.outputs["Color"]


def _bricks_over_generated(nodes, links):
    bricks = nodes.new("ShaderNodeTexBrick")   # its Vector unlinked: the Generated coordinates
    bricks.inputs["Scale"].default_value = 3.0
    bricks.inputs["Color1"].default_value = (0.8, 0.3, 0.1, 1.0)
    bricks.inputs["Color2"].default_value = (0.3, 0.6, 0.2, 1.0)
    bricks.inputs["Mortar"].default_value = (0.9, 0.9, 0.9, 1.0)
    return bricks.outputs["Color"]


def _uv_plane(scene, location, material, name):
    bpy.ops.mesh.primitive_plane_add(size=2.0, location=location)
    obj = bpy.context.object
    obj.name = name
    obj.data.materials.append(material)
    return obj


def _uv_sphere(location, material, name):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=32, ring_count=16, radius=1.0, location=location)
    obj = bpy.context.object
    obj.name = name
    obj.data.materials.append(material)
    return obj


def _scene():
    """Four objects seen from above under a sun: a plane and a sphere sharing a Magic
    Texture over their UVs, a sphere and a plane sharing a Brick Texture over their
    Generated coordinates."""
    scene = reset_blender()
    set_resolution(scene, 128, 32)
    set_world_color(scene, (0.0, 0.0, 0.0))
    add_camera(scene, (0, 0, 5), (0, 0, 0), ortho_scale=8.8)
    add_light(scene, "SUN", (0, 0, 5), (math.radians(20), 0, 0), energy=3.0, angle=0.0)
    magic, bricks = diffuse_material(_magic_over_uv, "Magic"), diffuse_material(_bricks_over_generated, "Bricks")
    _uv_plane(scene, (-3.3, 0, 0), magic, "MagicPlane")
    _uv_sphere((-1.1, 0, 0), magic, "MagicBall")
    _uv_sphere((1.1, 0, 0), bricks, "BrickBall")
    _uv_plane(scene, (3.3, 0, 0), bricks, "BrickPlane")
    return scene


def _blocks(image):
    h, w = image.shape[0] // BLOCK, image.shape[1] // BLOCK
    return image[:h * BLOCK, :w * BLOCK, :3].reshape(h, BLOCK, w, BLOCK, 3).mean(axis=(1, 3))


def test_cycles_bakes_are_in_the_evaluators_layout(monkeypatch):
    """An input the evaluator knows (a colour of u and v) baked by Cycles, over UV space
    and on the object, gives the evaluator's own texture, texel for texel: rows top-down,
    v = 1 at the top."""
    scene = reset_blender()
    add_camera(scene, (0, 0, 5), (0, 0, 0))

    def uv_colour(nodes, links):
        split = nodes.new("ShaderNodeSeparateXYZ")
        links.new(nodes.new("ShaderNodeTexCoord").outputs["UV"], split.inputs[0])
        combine = nodes.new("ShaderNodeCombineColor")
        links.new(split.outputs["X"], combine.inputs[0])
        links.new(split.outputs["Y"], combine.inputs[1])
        combine.inputs[2].default_value = 0.25
        return combine.outputs[0]

    material = diffuse_material(uv_colour, "UV colour")
    obj = _uv_plane(scene, (0, 0, 0), material, "Plane")
    evaluated = export_scene().materials.textures[0].pixels
    bake, mesh = _bake_module(), sys.modules["vpl_render.export.mesh"]
    depsgraph = bpy.context.evaluated_depsgraph_get()
    obj_eval = obj.evaluated_get(depsgraph)
    source = material.node_tree.nodes["Diffuse BSDF"].inputs["Color"].links[0].from_socket
    surface = bake.Surface(obj_eval, mesh.read_mesh(obj_eval), scene.frame_current)
    over_uv_space = bake.Bake(source, material, surface, evaluated.shape[0])
    assert over_uv_space.over_uv_space
    monkeypatch.setattr(bake, "reads_only_uvs", lambda out: False)
    on_the_plane = bake.Bake(source, material, surface, evaluated.shape[0])
    for baking in (over_uv_space, on_the_plane):
        baked, ran = baking.run()
        assert ran and baked.shape == evaluated.shape
        np.testing.assert_allclose(baked, evaluated, atol=1e-4)


def test_baked_inputs_match_cycles_and_come_from_the_cache(tmp_path):
    """Direct light only: every 8x8 block mean within 3% of Cycles'. The shared Brick
    material has a row and a texture per object; later exports bake nothing."""
    scene = _scene()
    configure_cycles(scene, 64, 0)
    reference = _blocks(render_to_exr(scene, tmp_path / "cycles.exr")["Combined"])
    bake = _bake_module()
    runs = bake.runs
    configure_vpl(scene, auto_samples=False, distribution="LIGHT_TRACING", max_bounces=0, aa_samples=64)
    ours = _blocks(render_to_exr(scene, tmp_path / "ours.exr")["Combined"])
    assert bake.runs - runs == 3   # the Magic Texture over UV space, the Brick Texture on each of its objects
    lit = reference.mean(axis=2) > 0.02
    assert lit.sum() > 0.6 * lit.size
    np.testing.assert_allclose(ours[lit], reference[lit], rtol=0.03, atol=0.005)
    np.testing.assert_allclose(ours[~lit], reference[~lit], atol=0.01)

    again = export_scene()
    assert bake.runs - runs == 3
    assert "Cycles bakes of material inputs: 0 run now, 3 from the bake cache" in again.warnings, again.warnings
    baked = [w for w in again.warnings if w.startswith("material inputs baked by Cycles")]
    assert len(baked) == 1 and all(name in baked[0] for name in (
        "Magic Texture over UV space", "Brick Texture on 'BrickBall'", "Brick Texture on 'BrickPlane'")), baked
    m = again.materials
    assert m.names.count("Magic") == 1   # one row for both objects
    bricks = [i for i, name in enumerate(m.names) if name == "Bricks"]
    assert len(bricks) == 2
    ball, plane = (m.textures[m.base_texture[i]].pixels for i in bricks)
    assert not np.allclose(ball, plane)
    # An exporter kept between renders converts nothing again, per-object rows included.
    exporter = sys.modules["vpl_render.export.incremental"].SceneExporter()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    first = exporter.export(depsgraph)[0]
    second = exporter.export(depsgraph)[0]
    assert exporter.stats["materials_converted"] == 0 and second.materials.names == first.materials.names
    assert bake.runs - runs == 3


def test_mesh_without_uvs_names_the_node_and_renders(tmp_path):
    scene = reset_blender()
    set_resolution(scene, 16, 16)
    add_camera(scene, (0, 0, 5), (0, 0, 0), ortho_scale=2.5)
    add_light(scene, "SUN", (0, 0, 5), energy=3.0, angle=0.0)
    # add_plane makes its mesh from_pydata: no UV map.
    add_plane(scene, material=diffuse_material(_bricks_over_generated, "Bricks"), name="Bare")
    runs = _bake_module().runs
    warnings = export_scene().warnings
    assert _bake_module().runs == runs
    unsupported = [w for w in warnings if w.startswith("unsupported")]
    assert len(unsupported) == 1 and "Brick Texture (not baked by Cycles: 'Bare' has no UV map)" in unsupported[0]
    configure_vpl(scene, auto_samples=False, distribution="LIGHT_TRACING", max_bounces=0, aa_samples=1)
    image = render_to_exr(scene, tmp_path / "bare.exr")["Combined"]
    assert np.all(np.isfinite(image)) and image[..., :3].mean() > 0


def test_a_failed_bake_names_the_node(monkeypatch):
    scene = reset_blender()
    add_camera(scene, (0, 0, 5), (0, 0, 0))
    _uv_plane(scene, (0, 0, 0), diffuse_material(_magic_over_uv, "Magic"), "Plane")
    world_bake = sys.modules["vpl_render.export.world_bake"]
    monkeypatch.setattr(world_bake.subprocess, "run",
                        lambda command, **k: world_bake.subprocess.CompletedProcess(command, 1, "", "no Cycles here"))
    s = export_scene()
    unsupported = [w for w in s.warnings if w.startswith("unsupported")]
    assert len(unsupported) == 1 and "Magic Texture (not baked by Cycles: Cycles exited with 1: no Cycles here)" \
        in unsupported[0], s.warnings
    np.testing.assert_allclose(s.materials.diffuse[0], 0.8)


def test_editing_an_object_rebakes_only_its_row():
    """Two alike planes sharing the Brick material (one bake, one texture), kept by an
    exporter across depsgraph updates: a mesh edit of one converts and bakes its row
    again, the other's stays."""
    scene = reset_blender()
    add_camera(scene, (0, 0, 5), (0, 0, 0))
    bricks = diffuse_material(_bricks_over_generated, "Bricks")
    left = _uv_plane(scene, (-1.1, 0, 0), bricks, "Left")
    _uv_plane(scene, (1.1, 0, 0), bricks, "Right")
    exporter = sys.modules["vpl_render.export.incremental"].SceneExporter()
    bake = _bake_module()
    runs = bake.runs
    before = exporter.export(bpy.context.evaluated_depsgraph_get())[0]
    exported = []

    def on_update(scene, depsgraph):   # where depsgraph.updates lists the edit
        exported.append((exporter.export(depsgraph)[0], dict(exporter.stats)))

    bpy.app.handlers.depsgraph_update_post.append(on_update)
    try:
        left.data.vertices[0].co.x -= 0.5
        left.data.update()
        bpy.context.view_layer.update()
    finally:
        bpy.app.handlers.depsgraph_update_post.remove(on_update)
    after, stats = exported[-1]
    # Two bakes: the planes' meshes were alike (one bake, one from the cache), then the edit's.
    assert bake.runs - runs == 2 and sum(s["materials_converted"] for _, s in exported) == 1
    (left_before, right_before), (left_after, right_after) = (
        [s.materials.textures[s.materials.base_texture[row]].pixels for row in range(2)] for s in (before, after))
    assert left_before is right_before   # alike objects share one texture
    assert right_after is right_before and not np.array_equal(left_after, left_before)


def test_value_inputs_and_bump_heights_are_baked():
    """Roughness from a Brick Texture's colour (read as its luminance) and a Bump's height
    from a Magic Texture's factor, both over the UVs: value textures, per texel."""
    scene = reset_blender()
    add_camera(scene, (0, 0, 5), (0, 0, 0))
    material = bpy.data.materials.new("Bumpy")
    tree = material.node_tree
    principled = tree.nodes["Principled BSDF"]
    uv = tree.nodes.new("ShaderNodeTexCoord").outputs["UV"]
    bricks = tree.nodes.new("ShaderNodeTexBrick")
    bricks.inputs["Color1"].default_value = (0.2, 0.2, 0.2, 1.0)
    bricks.inputs["Color2"].default_value = (0.4, 0.4, 0.4, 1.0)
    bricks.inputs["Mortar"].default_value = (0.9, 0.9, 0.9, 1.0)
    magic, bump = tree.nodes.new("ShaderNodeTexMagic"), tree.nodes.new("ShaderNodeBump")
    tree.links.new(uv, bricks.inputs["Vector"])
    tree.links.new(uv, magic.inputs["Vector"])
    tree.links.new(bricks.outputs["Color"], principled.inputs["Roughness"])
    tree.links.new(magic.outputs["Fac"], bump.inputs["Height"])
    tree.links.new(bump.outputs["Normal"], principled.inputs["Normal"])
    _uv_plane(scene, (0, 0, 0), material, "Plane")
    s = export_scene()
    m = s.materials
    roughness = m.textures[m.roughness_texture[0]].pixels
    height = m.textures[m.bump_texture[0]].pixels
    assert roughness.shape[2] == 1 and height.shape[2] == 1
    # The three colours of the bricks and the mortar (grey: their luminance is their value).
    np.testing.assert_allclose(np.percentile(roughness, [1, 99]), [0.2, 0.9], atol=0.02)
    assert height.std() > 0.05
    assert not [w for w in s.warnings if w.startswith("unsupported")], s.warnings
