"""Shading normals against Cycles: a plane with a tangent-space normal map and one with a
Bump node on a height image, both of the same field of bumps, one bumped by a Noise
Texture over its Generated coordinates, one normal-mapped by Wave bands over them, and
one with the bumps' object-space normal map
(Object and Blender Object) or a Displacement node's height (Bump Only displacement,
Object and World space) on the plane turned and scaled non-uniformly, under a grazing sun; a
bumped rough glass plate (Glass BSDF, Principled transmission) lit through from below
or from above: the image mean within 3% and every 8x8 block within 5%; with Cycles' Bump
Map Correction off and on (its default: a microfacet shadowing term that dims diffuse
light at grazing angles on mapped normals, closure/bsdf.h bump_shadowing_term)."""
import math

import bpy
import numpy as np
import OpenImageIO as oiio
import pytest

from blender_util import (add_camera, add_light, add_plane, configure_cycles, configure_vpl, export_scene,
                          render_to_exr, reset_blender, set_resolution)

SIZE = 48
TEXELS = 128
BUMPS = 4            # bumps across the plane in u and in v
AMPLITUDE = 0.05     # of the height field in UV units (the plane is one UV unit)


def height_field():
    """h(u, v) = AMPLITUDE sin(2 pi BUMPS u) sin(2 pi BUMPS v) at the texel centres (rows top-down)."""
    c = (np.arange(TEXELS) + 0.5) / TEXELS
    u, v = np.meshgrid(c, c[::-1])
    return u, v, AMPLITUDE * np.sin(2 * np.pi * BUMPS * u) * np.sin(2 * np.pi * BUMPS * v)


def write_png(path, rgb, bits="uint16"):
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(TEXELS, TEXELS, rgb.shape[2], bits))
    out.write_image(np.ascontiguousarray(rgb, np.float32))
    out.close()


def normal_map_image(folder, stored=(1.0, 1.0, 1.0)):
    """The height field's tangent-space normals, 0.5 n + 0.5 (16-bit PNG, Non-Color), each
    component times `stored` (Blender's spaces store y and z negated). They are the
    object-space normals too of a plane of Blender's (UV u along x, v along y)."""
    u, v, _ = height_field()
    k = 2 * np.pi * BUMPS * AMPLITUDE
    dh_du = k * np.cos(2 * np.pi * BUMPS * u) * np.sin(2 * np.pi * BUMPS * v)
    dh_dv = k * np.sin(2 * np.pi * BUMPS * u) * np.cos(2 * np.pi * BUMPS * v)
    n = np.stack([-dh_du, -dh_dv, np.ones_like(u)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    path = folder / f"normals{''.join('n' if c < 0 else 'p' for c in stored)}.png"
    write_png(path, 0.5 * n * np.array(stored) + 0.5)
    image = bpy.data.images.load(str(path))
    image.colorspace_settings.name = "Non-Color"
    return image


def height_image(folder):
    """The height field shifted into [0, 1] (16-bit PNG, Non-Color)."""
    _, _, h = height_field()
    write_png(folder / "height.png", (0.5 + h / (2 * AMPLITUDE))[..., None])
    image = bpy.data.images.load(str(folder / "height.png"))
    image.colorspace_settings.name = "Non-Color"
    return image


# The Normal Map node's space of each normal-map kind.
MAP_SPACES = {"normal_map": "TANGENT", "object_normal_map": "OBJECT", "blender_object_normal_map": "BLENDER_OBJECT"}
# The Displacement node's space of each displacement kind.
DISPLACEMENT_SPACES = {"displacement_object": "OBJECT", "displacement_world": "WORLD"}
# The kinds rendered on the turned, unevenly scaled plane.
TRANSFORMED = {"object_normal_map", "blender_object_normal_map", *DISPLACEMENT_SPACES}
# Of that plane: the object-to-world scale, and the world-space distance of its bumps
# (the plain plane's 2 AMPLITUDE 3 over its 3 units, for a plane ~1.7 times larger).
STRETCH = (1.8, 1.6, 0.6)
STRETCHED_DISTANCE = 0.5


def mapped_material(kind, folder, shader="ShaderNodeBsdfDiffuse", correction=False, transmission=1.0):
    mat = bpy.data.materials.new(f"Bumpy {kind}")
    mat.cycles.use_bump_map_correction = correction
    tree = mat.node_tree
    tree.nodes.clear()
    out = tree.nodes.new("ShaderNodeOutputMaterial")
    bsdf = tree.nodes.new(shader)
    if shader == "ShaderNodeBsdfDiffuse":
        bsdf.inputs["Color"].default_value = (0.8, 0.8, 0.8, 1)
    else:   # rough glass, glossy, or a Principled plastic without transmission
        bsdf.inputs["Roughness"].default_value = 0.4
        if shader == "ShaderNodeBsdfPrincipled":
            bsdf.inputs["Transmission Weight"].default_value = transmission
    coords = tree.nodes.new("ShaderNodeTexCoord")
    tex = tree.nodes.new("ShaderNodeTexImage")
    tree.links.new(coords.outputs["UV"], tex.inputs["Vector"])
    if kind == "noise_bump":
        noise = tree.nodes.new("ShaderNodeTexNoise")   # over Generated coordinates
        noise.inputs["Scale"].default_value = 4.0
        noise.inputs["Detail"].default_value = 2.0
        node = tree.nodes.new("ShaderNodeBump")
        node.inputs["Distance"].default_value = 0.3
        tree.links.new(noise.outputs["Fac"], node.inputs["Height"])
    elif kind == "wave_normal_map":
        # Tangent-space normals tilting back and forth along x: (0.6 w - 0.3, 0, 1) of the
        # Wave's bands w over Generated coordinates, a node program.
        wave, tilt = tree.nodes.new("ShaderNodeTexWave"), tree.nodes.new("ShaderNodeMath")
        combine, node = tree.nodes.new("ShaderNodeCombineColor"), tree.nodes.new("ShaderNodeNormalMap")
        tilt.operation = "MULTIPLY_ADD"
        tilt.inputs[1].default_value, tilt.inputs[2].default_value = 0.6, 0.2
        combine.inputs["Green"].default_value, combine.inputs["Blue"].default_value = 0.5, 1.0
        tree.links.new(wave.outputs["Fac"], tilt.inputs[0])
        tree.links.new(tilt.outputs["Value"], combine.inputs["Red"])
        tree.links.new(combine.outputs["Color"], node.inputs["Color"])
    elif kind in MAP_SPACES:
        tex.image = normal_map_image(folder, (1.0, -1.0, -1.0) if kind.startswith("blender") else (1.0, 1.0, 1.0))
        node = tree.nodes.new("ShaderNodeNormalMap")
        node.space = MAP_SPACES[kind]
        tree.links.new(tex.outputs["Color"], node.inputs["Color"])
    elif kind in DISPLACEMENT_SPACES:
        # Bump Only (the default method): the height moves the shading normal only. In
        # Object space the scale is along the object's normal, which STRETCH shortens.
        tex.image = height_image(folder)
        node = tree.nodes.new("ShaderNodeDisplacement")
        node.space = DISPLACEMENT_SPACES[kind]
        node.inputs["Scale"].default_value = STRETCHED_DISTANCE / (STRETCH[2] if node.space == "OBJECT" else 1.0)
        tree.links.new(tex.outputs["Color"], node.inputs["Height"])
        tree.links.new(node.outputs["Displacement"], out.inputs["Displacement"])
    else:
        tex.image = height_image(folder)
        node = tree.nodes.new("ShaderNodeBump")
        # Height in [0, 1] stands for h / (2 AMPLITUDE) + 1/2: the distance rescales it.
        node.inputs["Distance"].default_value = 2 * AMPLITUDE * 3.0   # the plane is 3 units wide
        tree.links.new(tex.outputs["Color"], node.inputs["Height"])
    if kind not in DISPLACEMENT_SPACES:
        tree.links.new(node.outputs["Normal"], bsdf.inputs["Normal"])
    tree.links.new(bsdf.outputs[0], out.inputs["Surface"])
    return mat


def bumpy_scene(kind, folder, correction=False, shader="ShaderNodeBsdfDiffuse"):
    scene = reset_blender()
    plane = add_plane(scene, size=3.0, material=mapped_material(kind, folder, shader, correction, transmission=0.0),
                      name="Bumpy")
    plane.data.uv_layers.new(name="UVMap")
    if kind in TRANSFORMED:
        # Tilted and turned, and scaled unevenly (its normal's direction too: flatter
        # mapped normals), still filling the view.
        plane.rotation_euler = (math.radians(20), 0.0, math.radians(35))
        plane.scale = STRETCH
    # A sun 70 degrees from the zenith: the bumps' slopes towards it light, away from it darken.
    add_light(scene, "SUN", (0, 0, 5), (math.radians(70), 0, math.radians(30)), energy=3.0, angle=0.0)
    add_camera(scene, (0, 0, 5), (0, 0, 0), ortho_scale=3.0)
    set_resolution(scene, SIZE, SIZE)
    return scene


def glass_scene(shader, folder, below, correction=False):
    """The bumped plane of rough glass, over nothing, lit by a sun shining up through it
    from `below` or grazing it from above: the camera sees it refracted or reflected by
    the bumped normals."""
    scene = reset_blender()
    plane = add_plane(scene, size=3.0, material=mapped_material("bump", folder, shader, correction), name="Bumpy")
    plane.data.uv_layers.new(name="UVMap")
    if below:
        add_light(scene, "SUN", (0, 0, -5), (math.radians(155), 0, math.radians(30)), energy=3.0, angle=0.0)
    else:
        add_light(scene, "SUN", (0, 0, 5), (math.radians(-60), 0, math.radians(10)), energy=3.0, angle=0.0)
    add_camera(scene, (0, 0, 5), (0, 0, 0), ortho_scale=3.0)
    set_resolution(scene, SIZE, SIZE)
    return scene


def glossy_scene(folder):
    """The normal-mapped plane of a Glossy BSDF (roughness 0.4) seen obliquely, 53 degrees
    from the zenith, with a sun behind the camera: many mapped normals reflect the view
    below the plane, where Cycles' Bump Map Correction lifts them (bsdf_util.h
    ensure_valid_specular_reflection)."""
    scene = reset_blender()
    plane = add_plane(scene, size=3.0, material=mapped_material("normal_map", folder, "ShaderNodeBsdfGlossy", True),
                      name="Bumpy")
    plane.data.uv_layers.new(name="UVMap")
    add_light(scene, "SUN", (0, 0, 5), (math.radians(-40), 0, math.radians(30)), energy=3.0, angle=0.0)
    add_camera(scene, (0, -4, 3), (math.radians(53), 0, 0), ortho_scale=1.5)
    set_resolution(scene, SIZE, SIZE)
    return scene


def oblique_diffuse_scene(folder, grazing, correction):
    """The normal-mapped Diffuse plane seen 53 degrees from the zenith, under a sun
    grazing it from the side or facing the camera: many mapped normals face away from
    the camera, which Cycles' diffuse keeps (it reads N only against the light)."""
    scene = reset_blender()
    plane = add_plane(scene, size=3.0, material=mapped_material("normal_map", folder, correction=correction),
                      name="Bumpy")
    plane.data.uv_layers.new(name="UVMap")
    sun = (math.radians(70), 0, math.radians(30)) if grazing else (math.radians(-40), 0, math.radians(30))
    add_light(scene, "SUN", (0, 0, 5), sun, energy=3.0, angle=0.0)
    add_camera(scene, (0, -4, 3), (math.radians(53), 0, 0), ortho_scale=1.5)
    set_resolution(scene, SIZE, SIZE)
    return scene


def assert_matches_cycles(make_scene, tmp_path, cycles_samples=64, aa_samples=16):
    """make_scene() rendered by the engine against Cycles, the engine naming nothing about
    normals: the mean within 3%, 8x8 blocks within 5%."""
    scene = make_scene()
    configure_cycles(scene, cycles_samples, 0)
    reference = render_to_exr(scene, tmp_path / "cycles.exr")["Combined"][..., :3]
    scene = make_scene()
    configure_vpl(scene, auto_samples=False, distribution="LIGHT_TRACING", max_bounces=0, aa_samples=aa_samples)
    assert not [w for w in export_scene().warnings if "normal" in w.lower() or "bump" in w.lower()]
    ours = render_to_exr(scene, tmp_path / "ours.exr")["Combined"][..., :3]
    # The map matters: the flat plane would be one value, the bumps spread it widely.
    assert reference[..., 1].std() > 0.2 * reference[..., 1].mean()
    assert ours.mean() == pytest.approx(reference.mean(), rel=0.03)
    blocks = lambda image: image.reshape(SIZE // 8, 8, SIZE // 8, 8, 3).mean(axis=(1, 3))   # noqa: E731
    np.testing.assert_allclose(blocks(ours), blocks(reference), rtol=0.05)


@pytest.mark.parametrize("kind", ["normal_map", "bump", "noise_bump", "wave_normal_map", "object_normal_map",
                                  "blender_object_normal_map", "displacement_object", "displacement_world"])
def test_mapped_plane_matches_cycles_under_a_grazing_sun(tmp_path, kind):
    assert_matches_cycles(lambda: bumpy_scene(kind, tmp_path), tmp_path)


@pytest.mark.parametrize("below", [True, False], ids=["refracted", "reflected"])
@pytest.mark.parametrize("shader", ["ShaderNodeBsdfGlass", "ShaderNodeBsdfPrincipled"])
def test_bumped_rough_glass_matches_cycles(tmp_path, shader, below):
    # Glints off the bumps are sharp: more samples than a diffuse plane needs.
    assert_matches_cycles(lambda: glass_scene(shader, tmp_path, below), tmp_path, cycles_samples=256, aa_samples=64)


@pytest.mark.parametrize("kind", ["normal_map", "bump", "noise_bump", "wave_normal_map", "object_normal_map",
                                  "displacement_object", "displacement_world"])
def test_bump_map_correction_matches_cycles(tmp_path, kind):
    assert_matches_cycles(lambda: bumpy_scene(kind, tmp_path, correction=True), tmp_path)


def test_principled_plastic_with_bump_map_correction_matches_cycles(tmp_path):
    # Its diffuse takes the shadowing. Cycles also lifts its specular layer's normal where
    # the reflection of the view would fall below the plane, which the engine does not
    # (one normal per point, the diffuse's): seen from above, only the steepest slopes.
    assert_matches_cycles(lambda: bumpy_scene("normal_map", tmp_path, True, "ShaderNodeBsdfPrincipled"), tmp_path,
                          cycles_samples=256, aa_samples=64)


@pytest.mark.parametrize("below", [True, False], ids=["refracted", "reflected"])
@pytest.mark.parametrize("shader", ["ShaderNodeBsdfGlass", "ShaderNodeBsdfPrincipled"])
def test_bumped_rough_glass_with_bump_map_correction_matches_cycles(tmp_path, shader, below):
    # The glass lobe's normal is lifted where its reflection would fall below the plane
    # (surface.valid_specular_normal): without that the refracted sun was 6% bright.
    assert_matches_cycles(lambda: glass_scene(shader, tmp_path, below, correction=True), tmp_path,
                          cycles_samples=256, aa_samples=64)


def test_glossy_plane_seen_obliquely_with_bump_map_correction_matches_cycles(tmp_path):
    # Without the lifted normals (surface.valid_specular_normal) 28% bright.
    assert_matches_cycles(lambda: glossy_scene(tmp_path), tmp_path, cycles_samples=256, aa_samples=64)


@pytest.mark.parametrize("grazing", [True, False])
@pytest.mark.parametrize("correction", [False, True])
def test_diffuse_plane_seen_obliquely_matches_cycles(tmp_path, grazing, correction):
    # With the normals that face away from the camera replaced by the geometric one:
    # 15-17% bright under the grazing sun, 4% dark under the other.
    assert_matches_cycles(lambda: oblique_diffuse_scene(tmp_path, grazing, correction), tmp_path)


@pytest.mark.parametrize("kind, correction, exported", [("bump", False, 0), ("bump", True, 1),
                                                         ("displacement_world", True, 0)])
def test_bump_map_correction_is_exported(tmp_path, kind, correction, exported):
    """A Displacement's bump replaces Cycles' smooth normal: nothing is left to correct."""
    bumpy_scene(kind, tmp_path, correction)
    scene = export_scene()
    assert scene.materials.bump_correction[0] == exported
    assert not [w for w in scene.warnings if "Bump Map Correction" in w]


def test_true_displacement_is_named(tmp_path):
    scene = bumpy_scene("displacement_world", tmp_path)
    bpy.data.materials["Bumpy displacement_world"].displacement_method = "BOTH"
    configure_vpl(scene)
    assert any("true displacement" in w for w in export_scene().warnings)


def relink(tree, link):
    """Changes the "bump" kind's graph: the height from the image's Alpha, a Normal Map
    of the image through a Gamma instead, or the Geometry node's Normal under the Bump."""
    nodes = {node.bl_idname: node for node in tree.nodes}
    image, bump, bsdf = nodes["ShaderNodeTexImage"], nodes["ShaderNodeBump"], nodes["ShaderNodeBsdfDiffuse"]
    if link == "alpha_height":
        tree.links.new(image.outputs["Alpha"], bump.inputs["Height"])
    elif link == "gamma_color":
        gamma, normal_map = tree.nodes.new("ShaderNodeGamma"), tree.nodes.new("ShaderNodeNormalMap")
        tree.links.new(image.outputs["Color"], gamma.inputs["Color"])
        tree.links.new(gamma.outputs["Color"], normal_map.inputs["Color"])
        tree.links.new(normal_map.outputs["Normal"], bsdf.inputs["Normal"])
    else:
        tree.links.new(tree.nodes.new("ShaderNodeNewGeometry").outputs["Normal"], bump.inputs["Normal"])


@pytest.mark.parametrize("link", ["alpha_height", "gamma_color", "geometry_normal"])
def test_normal_inputs_export_without_warnings(tmp_path, link):
    """An image's Alpha as the height, a colour graph baked over the UVs as the map, and
    the Geometry node's Normal (the shading normal itself) render without a warning."""
    bumpy_scene("bump", tmp_path)
    relink(bpy.data.materials["Bumpy bump"].node_tree, link)
    scene = export_scene()
    assert not [w for w in scene.warnings if "normal" in w.lower() or "bump" in w.lower()]
    mapped = scene.materials.normal_texture[0] if link == "gamma_color" else scene.materials.bump_texture[0]
    assert mapped >= 0
