"""Shading normals against Cycles: a plane with a tangent-space normal map and one with a
Bump node on a height image, both of the same field of bumps, and one bumped by a Noise
Texture over its Generated coordinates, under a grazing sun: the image mean within 3%
and every 8x8 block within 5%.

Cycles' Bump Map Correction (on by default) also dims diffuse light at grazing angles on
mapped normals (a microfacet shadowing term, closure/bsdf.h bump_shadowing_term), which
the engine does not have: the reference has it off, and the engine names it."""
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


def normal_map_image(folder):
    """The height field's tangent-space normals, 0.5 n + 0.5 (16-bit PNG, Non-Color)."""
    u, v, _ = height_field()
    k = 2 * np.pi * BUMPS * AMPLITUDE
    dh_du = k * np.cos(2 * np.pi * BUMPS * u) * np.sin(2 * np.pi * BUMPS * v)
    dh_dv = k * np.sin(2 * np.pi * BUMPS * u) * np.cos(2 * np.pi * BUMPS * v)
    n = np.stack([-dh_du, -dh_dv, np.ones_like(u)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    write_png(folder / "normals.png", 0.5 * n + 0.5)
    image = bpy.data.images.load(str(folder / "normals.png"))
    image.colorspace_settings.name = "Non-Color"
    return image


def height_image(folder):
    """The height field shifted into [0, 1] (16-bit PNG, Non-Color)."""
    _, _, h = height_field()
    write_png(folder / "height.png", (0.5 + h / (2 * AMPLITUDE))[..., None])
    image = bpy.data.images.load(str(folder / "height.png"))
    image.colorspace_settings.name = "Non-Color"
    return image


def mapped_material(kind, folder):
    mat = bpy.data.materials.new(f"Bumpy {kind}")
    mat.cycles.use_bump_map_correction = False
    tree = mat.node_tree
    tree.nodes.clear()
    out = tree.nodes.new("ShaderNodeOutputMaterial")
    bsdf = tree.nodes.new("ShaderNodeBsdfDiffuse")
    bsdf.inputs["Color"].default_value = (0.8, 0.8, 0.8, 1)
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
    elif kind == "normal_map":
        tex.image = normal_map_image(folder)
        node = tree.nodes.new("ShaderNodeNormalMap")
        tree.links.new(tex.outputs["Color"], node.inputs["Color"])
    else:
        tex.image = height_image(folder)
        node = tree.nodes.new("ShaderNodeBump")
        # Height in [0, 1] stands for h / (2 AMPLITUDE) + 1/2: the distance rescales it.
        node.inputs["Distance"].default_value = 2 * AMPLITUDE * 3.0   # the plane is 3 units wide
        tree.links.new(tex.outputs["Color"], node.inputs["Height"])
    tree.links.new(node.outputs["Normal"], bsdf.inputs["Normal"])
    tree.links.new(bsdf.outputs[0], out.inputs["Surface"])
    return mat


def bumpy_scene(kind, folder):
    scene = reset_blender()
    plane = add_plane(scene, size=3.0, material=mapped_material(kind, folder), name="Bumpy")
    plane.data.uv_layers.new(name="UVMap")
    # A sun 70 degrees from the zenith: the bumps' slopes towards it light, away from it darken.
    add_light(scene, "SUN", (0, 0, 5), (math.radians(70), 0, math.radians(30)), energy=3.0, angle=0.0)
    add_camera(scene, (0, 0, 5), (0, 0, 0), ortho_scale=3.0)
    set_resolution(scene, SIZE, SIZE)
    return scene


@pytest.mark.parametrize("kind", ["normal_map", "bump", "noise_bump"])
def test_mapped_plane_matches_cycles_under_a_grazing_sun(tmp_path, kind):
    scene = bumpy_scene(kind, tmp_path)
    configure_cycles(scene, 64, 0)
    reference = render_to_exr(scene, tmp_path / "cycles.exr")["Combined"][..., :3]
    scene = bumpy_scene(kind, tmp_path)
    configure_vpl(scene, auto_samples=False, distribution="LIGHT_TRACING", max_bounces=0, aa_samples=16)
    assert not [w for w in export_scene().warnings if "normal" in w.lower() or "bump" in w.lower()]
    ours = render_to_exr(scene, tmp_path / "ours.exr")["Combined"][..., :3]
    # The map matters: the flat plane would be one value, the bumps spread it widely.
    assert reference[..., 1].std() > 0.2 * reference[..., 1].mean()
    assert ours.mean() == pytest.approx(reference.mean(), rel=0.03)
    blocks = lambda image: image.reshape(SIZE // 8, 8, SIZE // 8, 8, 3).mean(axis=(1, 3))   # noqa: E731
    np.testing.assert_allclose(blocks(ours), blocks(reference), rtol=0.05)


def test_bump_map_correction_is_named(tmp_path):
    scene = bumpy_scene("bump", tmp_path)
    bpy.data.materials["Bumpy bump"].cycles.use_bump_map_correction = True
    configure_vpl(scene)
    assert any("Bump Map Correction" in w for w in export_scene().warnings)
