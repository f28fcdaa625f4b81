"""Scenes as users make them, rendered with our engine at a tiny size: each gives a finite
image without a traceback, renders what it should, and names what it does not render
(particle hair, volume shaders) in one warning.
"""
import math
import subprocess

import bpy
import numpy as np
import pytest

from blender_util import (add_camera, add_light, add_plane, configure_vpl, diffuse_material, export_scene,
                          render_to_exr, reset_blender, set_resolution, set_world_color)
from tools.devenv import REPO
from vpl_engine.passes import COMBINED, COMPONENTS

SIZE = 32
TINY = dict(auto_samples=False, distribution="LIGHT_TRACING", use_local=False, local_clamp=0.0, aa_samples=1,
            emission_samples=1, num_vpls=64, vpl_passes=1, max_bounces=2, seed=5, threads=1)


def room():
    """A grey floor under a point lamp, seen from the front and above; objects go near the origin."""
    scene = reset_blender()
    set_resolution(scene, SIZE, SIZE)
    add_plane(scene, size=30.0, material=diffuse_material((0.5, 0.5, 0.5), name="Floor"), name="Floor")
    add_light(scene, "POINT", (1.0, -3.0, 5.0), name="Lamp", energy=2000.0, shadow_soft_size=0.1)
    add_camera(scene, (0.0, -5.0, 3.0), (math.radians(66), 0.0, 0.0), lens=50.0)   # x -2..2 at the origin
    configure_vpl(scene, **TINY)
    return scene


def warnings_in(text):
    return [line for line in text.splitlines() if line.startswith("Warning:") or "WARNING" in line]


def render(scene, tmp_path, capfd, name="out"):
    """(RGB (H, W, 3), warning lines) of a render that must raise nothing and print no
    traceback, its image finite and non-negative."""
    capfd.readouterr()
    passes = render_to_exr(scene, tmp_path / f"{name}.exr")   # an ERROR report raises RuntimeError
    out = capfd.readouterr()
    assert "Traceback" not in out.err and "Traceback" not in out.out, out.err
    combined = passes[COMBINED]
    assert np.all(np.isfinite(combined)) and np.all(combined >= 0)
    np.testing.assert_allclose(combined[..., :3], sum(passes[n] for n in COMPONENTS), rtol=1e-4, atol=1e-6)
    return combined[..., :3], warnings_in(out.out)


def empty_room_image(tmp_path, capfd):
    rgb, _ = render(room(), tmp_path, capfd, "empty")
    return rgb


def changed_pixels(a, b, threshold=1e-3):
    """Share of pixels whose colour differs by more than `threshold` (relative to b's mean)."""
    return float(np.mean(np.abs(a - b).max(axis=2) > threshold * max(float(b.mean()), 1e-12)))


def link(scene, obj):
    scene.collection.objects.link(obj)
    return obj


def cube(name, location=(0, 0, 1), size=2.0, material=None, link_to=None):
    h = size / 2
    mesh = bpy.data.meshes.new(name)
    verts = [(x, y, z) for x in (-h, h) for y in (-h, h) for z in (-h, h)]
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    mesh.from_pydata(verts, [], faces)
    mesh.update()
    if material is not None:
        mesh.materials.append(material)
    obj = bpy.data.objects.new(name, mesh)
    obj.location = location
    if link_to is not None:
        link_to.objects.link(obj)
    return obj


def sphere(scene, name, location=(0, 0, 1), radius=1.0, material=None):
    mesh = bpy.data.meshes.new(name)
    import bmesh
    bm = bmesh.new()
    bmesh.ops.create_uvsphere(bm, u_segments=24, v_segments=12, radius=radius)
    bm.to_mesh(mesh)
    bm.free()
    for polygon in mesh.polygons:
        polygon.use_smooth = True
    if material is not None:
        mesh.materials.append(material)
    obj = link(scene, bpy.data.objects.new(name, mesh))
    obj.location = location
    return obj


def node_material(name, build):
    """A material whose tree is `build(nodes, links, output)`'s."""
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:   # before Blender 5
        mat.use_nodes = True
    nodes = mat.node_tree.nodes
    nodes.clear()
    output = nodes.new("ShaderNodeOutputMaterial")
    build(nodes, mat.node_tree.links, output)
    return mat


def emission_material(name, strength, color=(1.0, 1.0, 1.0)):
    def build(nodes, links, output):
        emission = nodes.new("ShaderNodeEmission")
        emission.inputs["Color"].default_value = (*color, 1.0)
        emission.inputs["Strength"].default_value = strength
        links.new(emission.outputs[0], output.inputs["Surface"])
    return node_material(name, build)


# ---------------------------------------------------------------------------- curves and text
def test_text_and_curve_objects_render_as_meshes(tmp_path, capfd):
    empty = empty_room_image(tmp_path, capfd)
    scene = room()
    white = diffuse_material((0.9, 0.9, 0.9), name="White")
    text_data = bpy.data.curves.new("Sign", "FONT")
    text_data.body = "VPL"
    text_data.size = 1.0
    text_data.extrude = 0.1
    text_data.align_x = "CENTER"
    text_data.materials.append(white)
    text = link(scene, bpy.data.objects.new("Sign", text_data))
    text.location, text.rotation_euler = (-0.9, 0.0, 0.6), (math.pi / 2, 0.0, 0.0)
    curve_data = bpy.data.curves.new("Pipe", "CURVE")
    curve_data.dimensions = "3D"
    curve_data.bevel_depth = 0.15
    spline = curve_data.splines.new("BEZIER")
    spline.bezier_points.add(2)
    for point, co in zip(spline.bezier_points, [(-0.6, 0, 0), (0, 0, 1.0), (0.6, 0, 0)]):
        point.co = co
        point.handle_left_type = point.handle_right_type = "AUTO"
    curve_data.materials.append(white)
    pipe = link(scene, bpy.data.objects.new("Pipe", curve_data))
    pipe.location = (1.0, 0.0, 0.2)
    names = export_scene().object_names
    assert "Sign" in names and "Pipe" in names, names
    rgb, _ = render(scene, tmp_path, capfd)
    left, right = rgb[:, : SIZE // 2], rgb[:, SIZE // 2:]
    assert changed_pixels(left, empty[:, : SIZE // 2]) > 0.05    # the text
    assert changed_pixels(right, empty[:, SIZE // 2:]) > 0.03    # the pipe


def test_curves_and_text_without_faces_render_nothing_and_no_error(tmp_path, capfd):
    empty = empty_room_image(tmp_path, capfd)
    scene = room()
    text_data = bpy.data.curves.new("Blank", "FONT")
    text_data.body = ""
    link(scene, bpy.data.objects.new("Blank", text_data))
    curve_data = bpy.data.curves.new("Wire", "CURVE")   # no bevel: no faces
    curve_data.splines.new("POLY").points.add(3)
    link(scene, bpy.data.objects.new("Wire", curve_data))
    points = bpy.data.meshes.new("Points")
    points.from_pydata([(0, 0, 1), (1, 0, 1)], [(0, 1)], [])
    link(scene, bpy.data.objects.new("Points", points))
    rgb, _ = render(scene, tmp_path, capfd)
    np.testing.assert_allclose(rgb, empty, rtol=1e-4, atol=1e-6)


# ---------------------------------------------------------------------------- modifiers, instances
def test_subdivision_and_array_modifiers(tmp_path, capfd):
    scene = room()
    obj = link(scene, cube("Stack", location=(-1.2, 0.0, 0.3), size=0.6,
                           material=diffuse_material((0.8, 0.2, 0.2), name="Red")))
    obj.modifiers.new("Subdivision", "SUBSURF").render_levels = 2
    array = obj.modifiers.new("Array", "ARRAY")
    array.count = 3
    array.relative_offset_displace = (1.5, 0.0, 0.0)
    s = export_scene()
    stack = np.flatnonzero(s.triangle_object == s.object_names.index("Stack"))
    # Levels 2 in the render depsgraph (the viewport level, 1, here): 6 faces x 4^k quads x 2 triangles x 3 copies.
    assert len(stack) in (6 * 4 * 2 * 3, 6 * 16 * 2 * 3), len(stack)
    span = np.ptp(s.vertices[s.triangles[stack]].reshape(-1, 3)[:, 0])
    assert span > 1.8   # three copies side by side (each smoothed to ~0.5)
    rgb, _ = render(scene, tmp_path, capfd)
    red = rgb[..., 0] > 1.5 * rgb[..., 1] + 1e-6
    assert red.mean() > 0.03 and np.any(red[:, : SIZE // 3]) and np.any(red[:, SIZE // 2:])


def test_collection_instances_render_like_the_objects(tmp_path, capfd):
    scene = room()
    chairs = bpy.data.collections.new("Chairs")   # not in the scene: only its instances render
    cube("Chair", location=(0, 0, 0.4), size=0.8, material=diffuse_material((0.2, 0.7, 0.2), name="Green"),
         link_to=chairs)
    row = bpy.data.collections.new("Row")         # an instance of an instance
    inner = bpy.data.objects.new("Inner", None)
    inner.instance_type, inner.instance_collection = "COLLECTION", chairs
    inner.location = (1.0, 0.0, 0.0)
    row.objects.link(inner)
    for name, collection, location in (("One", chairs, (-1.0, 0.0, 0.0)), ("Two", row, (0.0, 1.0, 0.0))):
        empty = link(scene, bpy.data.objects.new(name, None))
        empty.instance_type, empty.instance_collection = "COLLECTION", collection
        empty.location = location
    names = export_scene().object_names
    assert len(names) == 3 and "One/Chair" in names, names
    instanced, _ = render(scene, tmp_path, capfd, "instanced")
    scene = room()
    green = diffuse_material((0.2, 0.7, 0.2), name="Green")
    for name, location in (("A", (-1.0, 0.0, 0.4)), ("B", (1.0, 1.0, 0.4))):
        link(scene, cube(name, location=location, size=0.8, material=green))
    real, _ = render(scene, tmp_path, capfd, "real")
    assert changed_pixels(real, empty_room_image(tmp_path, capfd)) > 0.03
    np.testing.assert_allclose(instanced, real, rtol=1e-3, atol=1e-5)


@pytest.mark.parametrize("scale", [(-1.0, 1.0, 1.0), (-1.0, -1.0, -1.0), (1.0, 1.0, -1.0)])
def test_negative_scale_renders_lit_like_its_positive_twin(tmp_path, capfd, scale):
    means = {}
    for label, factor in (("positive", (1.0, 1.0, 1.0)), ("mirrored", scale)):
        scene = room()
        ball = sphere(scene, "Ball", location=(0.0, 0.0, 1.0),
                      material=diffuse_material((0.8, 0.8, 0.8), name="White"))
        ball.scale = factor
        rgb, _ = render(scene, tmp_path, capfd, label)
        centre = rgb[SIZE // 2 - 4: SIZE // 2 + 4, SIZE // 2 - 4: SIZE // 2 + 4]   # the ball
        means[label] = float(centre.mean())
    assert means["positive"] > 0
    assert means["mirrored"] == pytest.approx(means["positive"], rel=0.1), means


def test_object_linked_material_slots(tmp_path, capfd):
    scene = room()
    shared = cube("Shared", size=1.0, material=diffuse_material((0.1, 0.8, 0.1), name="Green"))
    left = link(scene, bpy.data.objects.new("Left", shared.data))
    left.location = (-0.9, 0.0, 0.5)
    right = link(scene, bpy.data.objects.new("Right", shared.data))
    right.location = (0.9, 0.0, 0.5)
    right.material_slots[0].link = "OBJECT"
    right.material_slots[0].material = diffuse_material((0.8, 0.1, 0.1), name="Red")
    rgb, _ = render(scene, tmp_path, capfd)
    redness = rgb[..., 0] - rgb[..., 1]
    assert redness[:, : SIZE // 2].min() < -1e-3 and redness[:, : SIZE // 2].max() < 1e-3   # green on the left
    assert redness[:, SIZE // 2:].max() > 1e-3 and redness[:, SIZE // 2:].min() > -1e-3     # red on the right


# ---------------------------------------------------------------------------- names, textures, emission, glass
def test_non_ascii_names(tmp_path, capfd):
    scene = room()
    image = bpy.data.images.new("Holz 木材 ü", 8, 8)
    image.generated_color = (0.9, 0.5, 0.1, 1.0)
    path = tmp_path / "Textür 画像.png"
    image.filepath_raw = str(path)
    image.file_format = "PNG"
    image.save()
    loaded = bpy.data.images.load(str(path))
    loaded.name = "Bild 画像 é"

    def build(nodes, links, output):
        tex, toon, bsdf = nodes.new("ShaderNodeTexImage"), nodes.new("ShaderNodeBsdfToon"), nodes.new("ShaderNodeBsdfDiffuse")
        tex.image = loaded
        mix = nodes.new("ShaderNodeMixShader")
        mix.inputs[0].default_value = 0.1
        links.new(tex.outputs["Color"], bsdf.inputs["Color"])
        links.new(bsdf.outputs[0], mix.inputs[1])
        links.new(toon.outputs[0], mix.inputs[2])
        links.new(mix.outputs[0], output.inputs["Surface"])
    chair = link(scene, cube("Stühl 椅子", size=1.5, material=node_material("Matériau 材料", build)))
    chair.location = (0.0, 0.0, 0.75)
    bpy.data.objects["Lamp"].name = "Lämpchen ランプ"
    sign = bpy.data.curves.new("Schild 看板", "FONT")
    sign.body = "Grüße 椅子"   # glyphs the built-in font lacks render as nothing
    link(scene, bpy.data.objects.new("Schild 看板", sign)).location = (-1.5, 0.5, 0.0)
    scene.camera.name = "Kämera カメラ"
    scene.camera.data.dof.use_dof = True   # a warning naming the camera
    names = export_scene().object_names
    assert "Stühl 椅子" in names and "Schild 看板" in names, names
    rgb, warnings = render(scene, tmp_path, capfd)
    assert any("'Matériau 材料'" in w and "Toon BSDF" in w for w in warnings), warnings
    assert any("'Kämera カメラ'" in w for w in warnings), warnings
    centre = rgb[SIZE // 2 - 3: SIZE // 2 + 3, SIZE // 2 - 3: SIZE // 2 + 3].reshape(-1, 3).mean(axis=0)
    assert centre[0] > 1.3 * centre[2] > 0   # the orange texture, read from its non-ASCII path


def test_a_4096_pixel_generated_texture(tmp_path, capfd):
    scene = room()
    image = bpy.data.images.new("Huge", 4096, 4096)   # generated, only in memory
    image.generated_color = (0.1, 0.3, 0.9, 1.0)
    floor = bpy.data.materials["Floor"]
    nodes, links = floor.node_tree.nodes, floor.node_tree.links
    tex = nodes.new("ShaderNodeTexImage")
    tex.image = image
    links.new(tex.outputs["Color"], next(n for n in nodes if n.bl_idname == "ShaderNodeBsdfDiffuse").inputs["Color"])
    floor_obj = bpy.data.objects["Floor"]
    floor_obj.data.uv_layers.new(name="UVMap")
    rgb, _ = render(scene, tmp_path, capfd)
    r, g, b = rgb.reshape(-1, 3).mean(axis=0)
    assert b > 3 * r > 0   # lit in the texture's colour


def test_emission_strength_of_a_million(tmp_path, capfd):
    scene = room()
    panel = add_plane(scene, size=0.5, location=(0.0, 0.0, 1.0), material=emission_material("Sun Spot", 1e6),
                      name="Panel")
    panel.rotation_euler = (math.radians(80), 0.0, 0.0)   # facing the camera
    rgb, _ = render(scene, tmp_path, capfd)
    assert rgb.max() > 1e4                            # the panel, seen directly
    floor = rgb[-4:].reshape(-1, 3).mean(axis=0)      # the floor in front, lit by it
    empty = empty_room_image(tmp_path, capfd)[-4:].reshape(-1, 3).mean(axis=0)
    assert np.all(floor > empty)


def glass_material(name="Bulb Glass", roughness=0.0):
    def build(nodes, links, output):
        glass = nodes.new("ShaderNodeBsdfGlass")
        glass.inputs["Roughness"].default_value = roughness
        glass.inputs["IOR"].default_value = 1.5
        links.new(glass.outputs[0], output.inputs["Surface"])
    return node_material(name, build)


def bulb_scene(roughness=None, filament_mesh=False):
    """A point lamp (or a small emissive mesh) at the centre of a glass sphere 2 m over the floor."""
    scene = room()
    bpy.data.objects.remove(bpy.data.objects["Lamp"])
    if filament_mesh:
        sphere(scene, "Glowing Wire", location=(0.0, 0.0, 2.0), radius=0.05,
               material=emission_material("Glow", 200.0))
    else:
        add_light(scene, "POINT", (0.0, 0.0, 2.0), name="Filament", energy=500.0, shadow_soft_size=0.02)
    if roughness is not None:
        sphere(scene, "Bulb", location=(0.0, 0.0, 2.0), radius=0.3, material=glass_material(roughness=roughness))
    return scene


def test_point_lamp_inside_a_glass_bulb_is_named_and_rough_glass_lets_it_through(tmp_path, capfd):
    floor = slice(SIZE // 2 + 4, None)   # the floor below and in front of the bulb
    bare, warnings = render(bulb_scene(), tmp_path, capfd, "bare")
    assert bare[floor].mean() > 0 and not any("glass" in w for w in warnings)
    # Shadow rays stop at smooth glass: the floor has no direct light (Cycles' caustics
    # light it), which the warning says.
    _, warnings = render(bulb_scene(roughness=0.0), tmp_path, capfd, "smooth")
    glass = [w for w in warnings if "smooth glass" in w]
    assert len(glass) == 1 and "'Filament' in 'Bulb'" in glass[0], warnings
    # Rough glass holds VPLs: the floor is lit through it (Cycles: about 2.2 times the bare
    # lamp, the light being inside a glass ball of IOR 1.5).
    scene = bulb_scene(roughness=0.5)
    configure_vpl(scene, num_vpls=512)
    rough, warnings = render(scene, tmp_path, capfd, "rough")
    assert not any("smooth glass" in w for w in warnings)
    assert rough[floor].mean() > 0.5 * bare[floor].mean(), (rough[floor].mean(), bare[floor].mean())


def test_a_lamp_beside_glass_or_under_a_glass_pane_is_not_named():
    scene = bulb_scene()
    sphere(scene, "Marble", location=(1.0, 0.0, 2.0), radius=0.3, material=glass_material("Marble Glass"))
    add_plane(scene, size=2.0, location=(0.0, 0.0, 2.5), material=glass_material("Pane Glass"), name="Pane")
    assert not any("smooth glass" in w for w in export_scene().warnings)


def test_emissive_mesh_inside_a_glass_bulb_is_named(tmp_path, capfd):
    _, warnings = render(bulb_scene(roughness=0.0, filament_mesh=True), tmp_path, capfd)
    assert any("smooth glass" in w and "'Glowing Wire' in 'Bulb'" in w for w in warnings), warnings


# ---------------------------------------------------------------------------- named omissions
def hair_on(obj, render_type="PATH"):
    modifier = obj.modifiers.new("Fur", "PARTICLE_SYSTEM")
    settings = modifier.particle_system.settings
    settings.type = "HAIR"
    settings.count = 50
    settings.hair_length = 0.3
    settings.render_type = render_type
    return settings


def test_particle_hair_is_named(tmp_path, capfd):
    scene = room()
    rug = add_plane(scene, size=2.0, location=(0.0, 0.0, 0.05),
                    material=diffuse_material((0.7, 0.3, 0.1), name="Rug Colour"), name="Fur Rug")
    hair_on(rug)
    bald = add_plane(scene, size=1.0, location=(2.0, 0.0, 0.05), name="Bald")
    hair_on(bald).render_type = "NONE"   # hair not rendered as strands: nothing to say
    rgb, warnings = render(scene, tmp_path, capfd)
    hair = [w for w in warnings if "hair" in w]
    assert len(hair) == 1 and "particle hair is not rendered" in hair[0] and "'Fur Rug'" in hair[0], warnings
    assert "Bald" not in hair[0]
    assert np.mean(rgb[..., 0] > 1.5 * rgb[..., 2] + 1e-6) > 0.05   # the (orange) rug itself renders


def test_hair_of_an_emitter_not_rendered_is_still_named(tmp_path, capfd):
    scene = room()
    scalp = add_plane(scene, size=2.0, location=(0.0, 0.0, 0.05), name="Scalp")
    hair_on(scalp)
    scalp.show_instancer_for_render = False   # only the hair would render
    _, warnings = render(scene, tmp_path, capfd)
    assert any("particle hair is not rendered" in w and "'Scalp'" in w for w in warnings), warnings


def volume_material(name, surface):
    def build(nodes, links, output):
        volume = nodes.new("ShaderNodeVolumePrincipled")
        volume.inputs["Density"].default_value = 0.5
        links.new(volume.outputs[0], output.inputs["Volume"])
        if surface:
            bsdf = nodes.new("ShaderNodeBsdfDiffuse")
            links.new(bsdf.outputs[0], output.inputs["Surface"])
    return node_material(name, build)


def test_volume_materials_are_named_and_volume_only_objects_left_out(tmp_path, capfd):
    empty = empty_room_image(tmp_path, capfd)
    scene = room()
    link(scene, cube("Fog Box", location=(0.0, 0.0, 1.0), size=3.0, material=volume_material("Fog", surface=False)))
    rgb, warnings = render(scene, tmp_path, capfd, "fog")
    volume = [w for w in warnings if "volume" in w]
    assert len(volume) == 1 and "volume shaders are not rendered" in volume[0] and "'Fog'" in volume[0], warnings
    # A volume-only material has a transparent surface: without volumes, the room as it is.
    np.testing.assert_allclose(rgb, empty, rtol=1e-4, atol=1e-6)
    link(scene, cube("Smoky Box", location=(0.0, 0.0, 0.5), size=1.0,
                     material=volume_material("Smoke 煙", surface=True)))
    rgb, warnings = render(scene, tmp_path, capfd, "smoke")
    volume = [w for w in warnings if "volume" in w]
    assert len(volume) == 1 and "'Fog'" in volume[0] and "'Smoke 煙'" in volume[0], warnings
    assert changed_pixels(rgb, empty) > 0.02   # its surface renders


def test_faces_with_a_volume_only_material_are_left_out():
    scene = room()
    box = link(scene, cube("Half Fog", size=1.0, material=diffuse_material((0.5, 0.5, 0.5), name="Grey")))
    box.data.materials.append(volume_material("Fog", surface=False))
    for polygon in box.data.polygons:
        polygon.material_index = polygon.index % 2   # three faces grey, three fog
    s = export_scene()
    tris = np.flatnonzero(s.triangle_object == s.object_names.index("Half Fog"))
    assert len(tris) == 6 and set(np.array(s.materials.names)[s.triangle_material[tris]]) == {"Grey"}
    assert "Fog" not in s.materials.names
    assert any("volume shaders are not rendered" in w and "'Fog'" in w for w in s.warnings), s.warnings


def test_world_volume_is_named(tmp_path, capfd):
    scene = room()
    world = set_world_color(scene, (0.05, 0.05, 0.05))
    world.name = "Misty World"
    volume = world.node_tree.nodes.new("ShaderNodeVolumeScatter")
    world.node_tree.links.new(volume.outputs[0], world.node_tree.nodes["World Output"].inputs["Volume"])
    rgb, warnings = render(scene, tmp_path, capfd)
    assert any("world volume shaders are not rendered" in w and "'Misty World'" in w for w in warnings), warnings
    assert rgb.mean() > 0


def test_object_settings_the_engine_ignores_are_named(tmp_path, capfd):
    scene = room()
    panel = add_plane(scene, size=0.5, location=(0.0, 0.0, 1.0), material=emission_material("Glow", 5.0),
                      name="Hidden Panel")
    panel.visible_camera = False               # lights the room, unseen: here seen
    link(scene, cube("Matte", location=(-1.0, 0.0, 0.3), size=0.6)).is_holdout = True
    link(scene, cube("Catcher", location=(1.0, 0.0, 0.3), size=0.6)).is_shadow_catcher = True
    receivers = bpy.data.collections.new("Lit by the lamp")
    bpy.data.objects["Lamp"].light_linking.receiver_collection = receivers
    bpy.data.objects["Lamp"].visible_shadow = False
    _, warnings = render(scene, tmp_path, capfd)
    expected = {"ray visibility is ignored": ["'Hidden Panel'", "'Lamp'"], "holdout is ignored": ["'Matte'"],
                "shadow catcher is ignored": ["'Catcher'"], "light and shadow linking are ignored": ["'Lamp'"]}
    for what, names in expected.items():
        lines = [w for w in warnings if what in w]
        assert len(lines) == 1 and all(name in lines[0] for name in names), warnings
    assert not any("'Floor'" in w for w in warnings)   # a plain object is not named


def test_the_command_line_prints_the_omissions(tmp_path):
    """A saved .blend with hair and a volume, rendered by ./vpl-render: the warnings are
    on its output, nothing on stderr."""
    scene = room()
    hair_on(add_plane(scene, size=2.0, location=(0.0, 0.0, 0.05), name="Fur Rug"))
    link(scene, cube("Fog Box", size=3.0, material=volume_material("Fog", surface=False)))
    blend = tmp_path / "scène ü.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
    settings = [f"{name}={int(value) if isinstance(value, bool) else value}" for name, value in TINY.items()]
    result = subprocess.run([str(REPO / "vpl-render"), str(blend), "-o", str(tmp_path / "frame_#"),
                             "--resolution", "8x8", "--", *settings],
                            cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0 and result.stderr == "", result.stderr
    assert "particle hair is not rendered" in result.stdout and "'Fur Rug'" in result.stdout, result.stdout
    assert "volume shaders are not rendered" in result.stdout and "'Fog'" in result.stdout, result.stdout
    assert [p.name for p in tmp_path.glob("frame_*")] == ["frame_1.png"], result.stdout
