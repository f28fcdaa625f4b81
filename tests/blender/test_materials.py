"""Shader trees map to the expected Materials numbers; image textures read through the
UVs in the right colour space; problems become warnings; a GGX metal agrees with Cycles."""
import math
import sys

import bpy
import numpy as np
import OpenImageIO as oiio
import pytest

from blender_util import (add_camera, add_plane, configure_cycles, configure_vpl, export_scene, render_to_exr,
                          reset_blender, set_resolution, set_world_color)


def node_material(name, build):
    """A material whose surface is `build(nodes, links)` -> output socket."""
    mat = bpy.data.materials.new(name)
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    nodes.clear()
    output = nodes.new("ShaderNodeOutputMaterial")
    links.new(build(nodes, links), output.inputs["Surface"])
    return mat


def shader(nodes, kind, **inputs):
    node = nodes.new(kind)
    for name, value in inputs.items():
        node.inputs[name.replace("_", " ")].default_value = (*value, 1.0) if isinstance(value, tuple) else value
    return node


@pytest.fixture(autouse=True)
def fresh_blender():
    reset_blender()


def uv_plane(scene, **kwargs):
    """blender_util.add_plane with a UV map covering [0, 1]^2 (v up, as Blender's plane)."""
    obj = add_plane(scene, **kwargs)
    obj.data.uv_layers.new(name="UVMap").uv.foreach_set("vector", [0, 0, 1, 0, 1, 1, 0, 1])
    return obj


def exported(*materials):
    """Export one plane per material; -> (scene, {material name: row})."""
    scene = bpy.context.scene
    add_camera(scene, (0, 0, 10), (0, 0, 0))
    for i, mat in enumerate(materials):
        uv_plane(scene, location=(3 * i, 0, 0), material=mat, name=f"Plane{i}")
    s = export_scene()
    return s, {name: i for i, name in enumerate(s.materials.names)}


def row(s, index):
    m = s.materials
    return {k: getattr(m, k)[index] for k in ("diffuse", "specular_tint", "specular_f0", "roughness",
                                             "transmission", "transmission_tint", "multiscatter", "ior", "emission",
                                             "metallic", "dielectric_f0",
                                             "diffuse_scale", "base_texture", "roughness_texture",
                                             "metallic_texture", "specular_dielectric", "specular_ior",
                                             "specular_f82", "specular_multiscatter")}


def assert_row(actual, **expected):
    for key, value in expected.items():
        np.testing.assert_allclose(actual[key], value, atol=1e-5, err_msg=key)


def test_principled_mapping():
    base, metallic, ior, level, transmission = np.array([0.6, 0.4, 0.2]), 0.3, 1.45, 0.7, 0.2
    mat = node_material("Principled", lambda n, l: shader(
        n, "ShaderNodeBsdfPrincipled", Base_Color=tuple(base), Metallic=metallic, Roughness=0.35, IOR=ior,
        Specular_IOR_Level=level, Transmission_Weight=transmission, Emission_Color=(1.0, 0.5, 0.0),
        Emission_Strength=2.0).outputs[0])
    s, rows = exported(mat)
    # The GGX lobe: metal (weight m, Schlick / F82-tint of F0 = base; white Specular Tint:
    # b = 0) + dielectric specular (weight (1-m)(1-t), F0 ~0.047 of the level, whose edge
    # is the exact Fresnel of that F0's IOR); the glass part (weight (1-m)t) is the
    # dielectric lobe, refracting sqrt(base) as Cycles. Multiscatter GGX: the lobes' Fss
    # (Cycles' fresnel_f82_Fss and generalised Schlick's) averaged by their albedo.
    f0 = ((ior - 1) / (ior + 1)) ** 2 * 2 * level
    eta = (1 + np.sqrt(f0)) / (1 - np.sqrt(f0))
    w_dielectric = (1 - metallic) * (1 - transmission)
    spec_f0 = (metallic * base + w_dielectric * f0) / (metallic + w_dielectric)
    fss_metal = base + (1 - base) / 21
    fss_dielectric = f0 + (1 - f0) * ((eta - 1) / (4.08567 + 1.00071 * eta) - f0) / (1 - f0)
    fss = (metallic * fss_metal ** 2 + w_dielectric * fss_dielectric ** 2) / (metallic * fss_metal
                                                                              + w_dielectric * fss_dielectric)
    assert_row(row(s, rows["Principled"]),
               diffuse=base * (1 - metallic) * (1 - transmission), specular_tint=metallic + w_dielectric,
               specular_f0=spec_f0, roughness=0.35, transmission=(1 - metallic) * transmission,
               transmission_tint=np.sqrt(base), ior=ior, emission=(2.0, 1.0, 0.0), metallic=metallic,
               dielectric_f0=(spec_f0 - metallic * base) / (1 - metallic), diffuse_scale=1 - transmission,
               base_texture=-1, multiscatter=1.0, specular_dielectric=w_dielectric * (1 - f0), specular_ior=eta,
               specular_f82=0.0, specular_multiscatter=fss)
    assert s.warnings == []


def test_principled_metal_f82_tint_and_distribution():
    # A Specular Tint makes the metal's Fresnel F82-tint (b of Cycles' fresnel_f82tint_B);
    # GGX has no multiscattering (Fss 0), nor does a GGX Glossy; a Multiscatter GGX
    # Glossy takes its colour as Fss.
    def metal(distribution):
        def build(n, l):
            node = shader(n, "ShaderNodeBsdfPrincipled", Base_Color=(0.9, 0.6, 0.3), Metallic=1.0,
                          Specular_Tint=(1.0, 0.5, 0.0))
            node.distribution = distribution
            return node.outputs[0]
        return build

    def glossy(distribution):
        def build(n, l):
            node = shader(n, "ShaderNodeBsdfGlossy", Color=(0.8, 0.5, 0.2))
            node.distribution = distribution
            return node.outputs[0]
        return build

    s, rows = exported(node_material("MetalMS", metal("MULTI_GGX")), node_material("MetalGGX", metal("GGX")),
                       node_material("GlossyMS", glossy("MULTI_GGX")), node_material("GlossyGGX", glossy("GGX")))
    f0, tint = np.array([0.9, 0.6, 0.3]), np.array([1.0, 0.5, 0.0])
    f, f5 = 6 / 7, (6 / 7) ** 5
    b = (f0 + (1 - f0) * f5) * (7 / (f5 * f)) * (1 - tint)
    for name, fss in (("MetalMS", f0 + (1 - f0) / 21 - b / 126), ("MetalGGX", 0.0)):
        assert_row(row(s, rows[name]), specular_tint=1.0, specular_f0=f0, specular_f82=b, specular_dielectric=0.0,
                   specular_multiscatter=fss, diffuse=0.0)
    assert_row(row(s, rows["GlossyMS"]), specular_tint=(0.8, 0.5, 0.2), specular_f0=1.0,
               specular_multiscatter=(0.8, 0.5, 0.2), specular_dielectric=0.0)
    assert_row(row(s, rows["GlossyGGX"]), specular_multiscatter=0.0)


def test_principled_defaults():
    # Specular IOR Level 0.5 leaves the IOR's own F0: 0.04 for IOR 1.5, the whole edge on
    # the exact Fresnel of IOR 1.5 (Cycles' generalised Schlick with exponent -ior).
    plain = node_material("Plain", lambda n, l: shader(n, "ShaderNodeBsdfPrincipled").outputs[0])
    s, rows = exported(plain)
    assert_row(row(s, rows["Plain"]), specular_f0=0.04, specular_tint=1.0, specular_dielectric=0.96,
               specular_ior=1.5, diffuse=0.8, roughness=0.5, emission=0.0, transmission=0.0, metallic=0.0,
               diffuse_scale=1.0)
    assert s.warnings == []


def test_principled_without_specular_has_no_glossy_lobe():
    """IOR 1 or Specular IOR Level 0 reflect nothing in Cycles (exact Fresnel, and no
    specular closure at all): no GGX lobe."""
    mats = [node_material("NoLevel", lambda n, l: shader(n, "ShaderNodeBsdfPrincipled",
                                                         Specular_IOR_Level=0.0).outputs[0]),
            node_material("IOR1", lambda n, l: shader(n, "ShaderNodeBsdfPrincipled", IOR=1.0).outputs[0]),
            node_material("Weak", lambda n, l: shader(n, "ShaderNodeBsdfPrincipled", IOR=1.2).outputs[0])]
    s, rows = exported(*mats)
    for name in ("NoLevel", "IOR1"):
        assert_row(row(s, rows[name]), specular_tint=0.0, diffuse=0.8)
    weak = row(s, rows["Weak"])   # F0 = 0.0083, the exact Fresnel of IOR 1.2 at its edge
    assert_row(weak, specular_tint=1.0, specular_ior=1.2, specular_dielectric=1 - (0.2 / 2.2) ** 2)
    np.testing.assert_allclose(weak["specular_f0"], (0.2 / 2.2) ** 2, rtol=1e-4)


def test_diffuse_glossy_glass_emission():
    mats = [
        node_material("Diffuse", lambda n, l: shader(n, "ShaderNodeBsdfDiffuse", Color=(0.2, 0.5, 0.7)).outputs[0]),
        node_material("Glossy", lambda n, l: shader(n, "ShaderNodeBsdfGlossy", Color=(0.9, 0.8, 0.1),
                                                    Roughness=0.3).outputs[0]),
        node_material("Glass", lambda n, l: shader(n, "ShaderNodeBsdfGlass", Color=(1.0, 1.0, 1.0), Roughness=0.0,
                                                   IOR=1.33).outputs[0]),
        node_material("Emission", lambda n, l: shader(n, "ShaderNodeEmission", Color=(1.0, 0.5, 0.25),
                                                      Strength=4.0).outputs[0]),
    ]
    s, rows = exported(*mats)
    assert_row(row(s, rows["Diffuse"]), diffuse=(0.2, 0.5, 0.7), specular_tint=0.0, transmission=0.0, emission=0.0,
               diffuse_scale=1.0, metallic=0.0)
    # Cycles' Glossy: GGX tinted by its colour, no Fresnel.
    assert_row(row(s, rows["Glossy"]), diffuse=0.0, specular_tint=(0.9, 0.8, 0.1), specular_f0=1.0, roughness=0.3)
    # Glass: the dielectric lobe alone (its own Fresnel), no GGX lobe.
    assert_row(row(s, rows["Glass"]), diffuse=0.0, specular_tint=0.0, transmission=1.0, transmission_tint=1.0,
               ior=1.33)
    assert_row(row(s, rows["Emission"]), diffuse=0.0, specular_tint=0.0, emission=(4.0, 2.0, 1.0))
    assert len(s.emissive_triangles) == 2


def test_mix_and_add_combine_lobes_linearly():
    def mix(n, l):
        node = n.new("ShaderNodeMixShader")
        node.inputs[0].default_value = 0.25
        reroute = n.new("NodeReroute")
        l.new(shader(n, "ShaderNodeBsdfDiffuse", Color=(0.8, 0.4, 0.2)).outputs[0], reroute.inputs[0])
        l.new(reroute.outputs[0], node.inputs[1])
        l.new(shader(n, "ShaderNodeBsdfGlossy", Color=(1.0, 1.0, 0.5), Roughness=0.2).outputs[0], node.inputs[2])
        return node.outputs[0]

    def two_ggx(n, l):
        node = n.new("ShaderNodeMixShader")
        node.inputs[0].default_value = 0.5
        l.new(shader(n, "ShaderNodeBsdfPrincipled", Roughness=0.2).outputs[0], node.inputs[1])
        l.new(shader(n, "ShaderNodeBsdfGlossy", Color=(0.5, 0.5, 0.5), Roughness=0.2).outputs[0], node.inputs[2])
        return node.outputs[0]

    def add(n, l):
        node = n.new("ShaderNodeAddShader")
        l.new(shader(n, "ShaderNodeBsdfDiffuse", Color=(0.5, 0.25, 0.5)).outputs[0], node.inputs[0])
        l.new(shader(n, "ShaderNodeEmission", Color=(1.0, 1.0, 1.0), Strength=3.0).outputs[0], node.inputs[1])
        return node.outputs[0]

    def muted(n, l):
        node = n.new("ShaderNodeMixShader")   # muted: passes its first shader through
        node.mute = True
        l.new(shader(n, "ShaderNodeBsdfDiffuse", Color=(0.1, 0.2, 0.3)).outputs[0], node.inputs[1])
        l.new(shader(n, "ShaderNodeEmission").outputs[0], node.inputs[2])
        return node.outputs[0]

    s, rows = exported(node_material("Mix", mix), node_material("TwoGGX", two_ggx), node_material("Add", add),
                       node_material("Muted", muted))
    assert_row(row(s, rows["Mix"]), diffuse=(0.6, 0.3, 0.15), specular_tint=(0.25, 0.25, 0.125), specular_f0=1.0,
               roughness=0.2)
    # Half Principled (F0 0.04, its edge on the exact Fresnel) + half Glossy (tint 0.5, F0
    # 1), same roughness: the exact sum of the two lobes.
    assert_row(row(s, rows["TwoGGX"]), diffuse=0.4, specular_tint=0.75, specular_f0=(0.02 + 0.25) / 0.75,
               specular_dielectric=0.48, specular_ior=1.5, roughness=0.2)
    assert_row(row(s, rows["Add"]), diffuse=(0.5, 0.25, 0.5), specular_tint=0.0, emission=3.0)
    assert_row(row(s, rows["Muted"]), diffuse=(0.1, 0.2, 0.3), emission=0.0)
    assert s.warnings == []


def test_multiscatter_share_of_the_glass_lobe():
    # Multiscatter GGX (the default) compensates the glass lobe; GGX and Beckmann do not;
    # a mix weights the compensation by the glass lobes' weights.
    def glass(n, distribution, **inputs):
        node = shader(n, "ShaderNodeBsdfGlass", Roughness=0.5, **inputs)
        node.distribution = distribution
        return node

    def principled(distribution):
        def build(n, l):
            node = shader(n, "ShaderNodeBsdfPrincipled", Transmission_Weight=1.0, Roughness=0.5)
            node.distribution = distribution
            return node.outputs[0]
        return build

    def mix(n, l):
        node = n.new("ShaderNodeMixShader")
        node.inputs[0].default_value = 0.25
        l.new(glass(n, "MULTI_GGX").outputs[0], node.inputs[1])
        l.new(glass(n, "GGX").outputs[0], node.inputs[2])
        return node.outputs[0]

    s, rows = exported(node_material("PrincipledMS", principled("MULTI_GGX")),
                       node_material("PrincipledGGX", principled("GGX")),
                       node_material("Beckmann", lambda n, l: glass(n, "BECKMANN").outputs[0]),
                       node_material("Mix", mix))
    for name, share in (("PrincipledMS", 1.0), ("PrincipledGGX", 0.0), ("Beckmann", 0.0), ("Mix", 0.75)):
        assert_row(row(s, rows[name]), multiscatter=share, transmission=1.0)


def write_png(path, pixels8):
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(pixels8.shape[1], pixels8.shape[0], pixels8.shape[2], "uint8"))
    out.write_image(pixels8)
    out.close()


TEXELS = np.array([[[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 255]],
                   [[128, 128, 128], [64, 32, 16], [200, 100, 50], [0, 0, 0]]], np.uint8)   # top row first


def textured_material(path, colorspace, name, principled=True):
    """Principled (texture on Base Color, its alpha on Roughness) or Diffuse BSDF."""
    def build(n, l):
        bsdf = shader(n, "ShaderNodeBsdfPrincipled" if principled else "ShaderNodeBsdfDiffuse")
        tex = n.new("ShaderNodeTexImage")
        tex.image = bpy.data.images.load(str(path))
        tex.image.colorspace_settings.name = colorspace
        l.new(tex.outputs["Color"], bsdf.inputs[0])
        if principled:
            l.new(tex.outputs["Alpha"], bsdf.inputs["Roughness"])
        return bsdf.outputs[0]
    return node_material(name, build)


@pytest.mark.parametrize("colorspace", ["sRGB", "Non-Color"])
def test_image_texture_through_uvs(colorspace, tmp_path):
    path = tmp_path / "texels.png"
    write_png(path, TEXELS)
    s, rows = exported(textured_material(path, colorspace, "Textured"))
    m = row(s, rows["Textured"])
    texture = s.materials.textures[m["base_texture"]]
    encoded = TEXELS / 255.0
    srgb = np.where(encoded <= 0.04045, encoded / 12.92, ((encoded + 0.055) / 1.055) ** 2.4)
    expected = srgb if colorspace == "sRGB" else encoded
    np.testing.assert_allclose(texture.pixels, expected, atol=1e-5)
    assert s.materials.textures[m["roughness_texture"]].pixels.shape == (2, 4, 1)   # alpha: 1
    # The core's lookup through the plane's UVs (v = 0 at the image bottom) finds each texel.
    bsdf = sys.modules["vpl_render"].vpl_engine.bsdf
    tex_u, tex_v = np.meshgrid((np.arange(4) + 0.5) / 4, 1 - (np.arange(2) + 0.5) / 2)
    uv = np.stack([tex_u.ravel(), tex_v.ravel()], axis=1)
    params = bsdf.params_at(s.materials, np.full(8, rows["Textured"], np.int32), uv)
    np.testing.assert_allclose(params.diffuse, expected.reshape(-1, 3), atol=1e-4)
    # And the plane carries the UVs Blender gave it: the full [0, 1] square.
    assert s.corner_uvs.min() == pytest.approx(0.0) and s.corner_uvs.max() == pytest.approx(1.0)


@pytest.mark.parity
def test_textured_plane_renders_like_cycles(tmp_path):
    """Uniform white world, no bounces: each pixel shows the texture's albedo, sRGB decoded.

    Only texel interiors are compared: Cycles interpolates 8-bit sRGB images before
    decoding them, the core decodes each texel first, so the two differ where the
    bilinear filter blends neighbouring texels."""
    path = tmp_path / "texels.png"
    write_png(path, np.repeat(np.repeat(TEXELS, 4, axis=0), 4, axis=1))
    scene = bpy.context.scene
    set_resolution(scene, 16, 8)
    add_camera(scene, (0, 0, 3), (0, 0, 0), ortho_scale=2.0)
    plane = uv_plane(scene, material=textured_material(path, "sRGB", "Textured", principled=False))
    plane.scale = (1.0, 0.5, 1.0)
    set_world_color(scene, (1, 1, 1))
    configure_cycles(scene, samples=64, max_bounces=0)
    scene.cycles.pixel_filter_type, scene.cycles.filter_width = "BOX", 1.0
    ref = render_to_exr(scene, tmp_path / "cycles.exr")["Combined"][..., :3]
    configure_vpl(scene, auto_samples=False, use_local=False, distribution="LIGHT_TRACING", aa_samples=16, direct_samples=4, max_bounces=0)
    ours = render_to_exr(scene, tmp_path / "vpl.exr")["Combined"][..., :3]
    inner = np.array([1, 2])   # the 2x2 inner pixels of each 4x4-pixel texel block
    interior = np.zeros((8, 16), bool)
    interior[np.ix_(np.concatenate([inner, inner + 4]), np.concatenate([inner + 4 * k for k in range(4)]))] = True
    assert np.abs(ours[interior].mean() / ref[interior].mean() - 1) < 0.02
    np.testing.assert_allclose(ours[interior], ref[interior], atol=0.03)


def test_missing_texture_is_magenta_and_named(tmp_path):
    missing = tmp_path / "no_such_texture.png"

    def build(n, l):
        bsdf = shader(n, "ShaderNodeBsdfDiffuse")
        tex = n.new("ShaderNodeTexImage")
        tex.image = bpy.data.images.new("Missing", 4, 4)
        tex.image.source, tex.image.filepath = "FILE", str(missing)
        l.new(tex.outputs["Color"], bsdf.inputs["Color"])
        return bsdf.outputs[0]

    s, rows = exported(node_material("Broken", build))
    m = row(s, rows["Broken"])
    np.testing.assert_allclose(s.materials.textures[m["base_texture"]].pixels.reshape(-1, 3), [[1, 0, 1]])
    assert len([w for w in s.warnings if "no_such_texture.png" in w and "magenta" in w]) == 1


def test_unsupported_nodes_are_neutral_and_named_once(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))   # the Brick Texture's bake
    toon = [node_material(f"Toon{i}", lambda n, l: shader(n, "ShaderNodeBsdfToon").outputs[0]) for i in range(2)]

    def brick_mix(n, l):
        node = n.new("ShaderNodeMixShader")
        l.new(n.new("ShaderNodeTexBrick").outputs["Fac"], node.inputs[0])
        l.new(shader(n, "ShaderNodeBsdfDiffuse", Color=(1.0, 1.0, 1.0)).outputs[0], node.inputs[1])
        l.new(shader(n, "ShaderNodeBsdfDiffuse", Color=(0.0, 0.0, 1.0)).outputs[0], node.inputs[2])
        return node.outputs[0]

    s, rows = exported(*toon, node_material("BrickMix", brick_mix))
    for name in ("Toon0", "Toon1"):
        assert_row(row(s, rows[name]), diffuse=0.8, specular_tint=0.0, emission=0.0)
    # A factor the evaluator does not know is baked by Cycles: the mix varies per point.
    assert s.materials.mix_texture[rows["BrickMix"]] >= 0
    assert any("Brick Texture" in w and "baked by Cycles" in w for w in s.warnings)
    unsupported = [w for w in s.warnings if "unsupported" in w]
    assert len(unsupported) == 1
    assert unsupported[0].count("Toon BSDF") == 1 and "Brick Texture" not in unsupported[0]
    assert "'Toon0'" in unsupported[0] and "'Toon1'" in unsupported[0]


@pytest.mark.parity
def test_ggx_metal_under_area_light_matches_cycles(tmp_path):
    def metal(n, l):
        bsdf = shader(n, "ShaderNodeBsdfPrincipled", Base_Color=(0.9, 0.6, 0.3), Metallic=1.0, Roughness=0.4)
        bsdf.distribution = "GGX"   # single scattering (Multiscatter GGX: test_glossy_parity.py)
        return bsdf.outputs[0]

    scene = bpy.context.scene
    set_resolution(scene, 32, 24)
    add_camera(scene, (0, -4, 2.5), (math.radians(58), 0, 0), lens=35)
    add_plane(scene, size=8, material=node_material("Metal", metal))
    light = bpy.data.lights.new("Area", "AREA")
    light.energy, light.size = 150, 1.0
    obj = bpy.data.objects.new("Area", light)
    obj.location, obj.rotation_euler = (0, 3, 2.5), (math.radians(-50), 0, 0)   # mirrored towards the camera
    scene.collection.objects.link(obj)
    set_world_color(scene, (0, 0, 0))
    configure_cycles(scene, samples=256, max_bounces=0)
    scene.cycles.pixel_filter_type, scene.cycles.filter_width = "BOX", 1.0
    ref = render_to_exr(scene, tmp_path / "cycles.exr")["Combined"][..., :3]
    configure_vpl(scene, auto_samples=False, use_local=False, distribution="LIGHT_TRACING", aa_samples=16, direct_samples=8, max_bounces=0)
    ours = render_to_exr(scene, tmp_path / "vpl.exr")["Combined"][..., :3]
    print(f"\nGGX metal: mean ours {ours.mean(axis=(0, 1))} Cycles {ref.mean(axis=(0, 1))}")
    assert ref.mean() > 0.01
    np.testing.assert_allclose(ours.mean(axis=(0, 1)), ref.mean(axis=(0, 1)), rtol=0.10)


def test_textured_diffuse_mixed_with_glossy(tmp_path):
    """The core re-evaluates a textured material per texel: the mixed-in Glossy lobe keeps
    its F0 = 1 and the texture its weight."""
    path = tmp_path / "texels.png"
    write_png(path, TEXELS)

    def build(n, l):
        mix = n.new("ShaderNodeMixShader")
        mix.inputs[0].default_value = 0.5
        diffuse = shader(n, "ShaderNodeBsdfDiffuse")
        tex = n.new("ShaderNodeTexImage")
        tex.image = bpy.data.images.load(str(path))
        tex.image.colorspace_settings.name = "Non-Color"
        l.new(tex.outputs["Color"], diffuse.inputs["Color"])
        l.new(diffuse.outputs[0], mix.inputs[1])
        l.new(shader(n, "ShaderNodeBsdfGlossy", Color=(0.6, 0.6, 0.6), Roughness=0.3).outputs[0], mix.inputs[2])
        return mix.outputs[0]

    s, rows = exported(node_material("Varnished", build))
    bsdf = sys.modules["vpl_render"].vpl_engine.bsdf
    uv = np.array([[0.125, 0.75], [0.625, 0.25]])   # texels (row 0, col 0) and (row 1, col 2)
    params = bsdf.params_at(s.materials, np.full(2, rows["Varnished"], np.int32), uv)
    np.testing.assert_allclose(params.diffuse, 0.5 * TEXELS[[0, 1], [0, 2]] / 255.0, atol=1e-4)
    np.testing.assert_allclose(params.spec_f0, 1.0, atol=1e-5)
    np.testing.assert_allclose(params.spec_tint, 0.3, atol=1e-5)
    np.testing.assert_allclose(params.alpha, 0.3 ** 2, atol=1e-5)


def test_other_colour_spaces_go_through_blenders_ocio_config(tmp_path):
    path = tmp_path / "texels.png"
    write_png(path, TEXELS)
    s, rows = exported(textured_material(path, "Linear Rec.2020", "Wide"))
    texture = s.materials.textures[row(s, rows["Wide"])["base_texture"]]
    rec2020_to_rec709 = np.array([[1.6605, -0.5876, -0.0728], [-0.1246, 1.1329, -0.0083], [-0.0182, -0.1006, 1.1187]])
    np.testing.assert_allclose(texture.pixels, (TEXELS / 255.0) @ rec2020_to_rec709.T, atol=2e-3)
    assert s.warnings == []


def test_packed_image_is_read_from_its_bytes(tmp_path):
    path = tmp_path / "packed.png"
    write_png(path, TEXELS)
    mat = textured_material(path, "Non-Color", "Packed", principled=False)
    mat.node_tree.nodes["Image Texture"].image.pack()
    path.unlink()
    s, rows = exported(mat)
    texture = s.materials.textures[row(s, rows["Packed"])["base_texture"]]
    np.testing.assert_allclose(texture.pixels, TEXELS / 255.0, atol=1e-6)
    assert s.warnings == []


@pytest.mark.parametrize("distribution", ["GGX", "MULTI_GGX"])
@pytest.mark.parity
def test_principled_diffuse_under_its_specular_layer_matches_cycles(tmp_path, distribution):
    """Cycles dims a Principled diffuse by its specular layer's albedo seen from the camera
    (closure_layering_weight): ~14% here, at a 70 degree view of a rough plastic with a
    strong specular (IOR 1.5, level 1: F0 0.08) under a sun. The diffuse part is the
    render minus the same with a black base colour (the specular alone)."""
    def plastic(base):
        def build(n, l):
            node = shader(n, "ShaderNodeBsdfPrincipled", Base_Color=(base,) * 3, Roughness=0.6,
                          Specular_IOR_Level=1.0)
            node.distribution = distribution
            return node.outputs[0]
        return node_material(f"Plastic {base}", build)

    scene = bpy.context.scene
    set_resolution(scene, 24, 16)
    add_camera(scene, (0, -6, 2.2), (math.radians(70), 0, 0), lens=50)
    plane = add_plane(scene, size=40, material=plastic(0.8))
    sun = bpy.data.lights.new("Sun", "SUN")
    sun.energy = 3.0
    obj = bpy.data.objects.new("Sun", sun)
    obj.rotation_euler = (math.radians(-40), 0, 0)
    scene.collection.objects.link(obj)
    set_world_color(scene, (0, 0, 0))
    scene.cycles.pixel_filter_type, scene.cycles.filter_width = "BOX", 1.0
    s = export_scene()
    m = s.materials.names.index("Plastic 0.8")
    assert s.materials.layer_weight[m] == pytest.approx(1.0)
    np.testing.assert_allclose(s.materials.layer_f0[m], 0.08, rtol=1e-4)
    bsdf = sys.modules["vpl_render"].vpl_engine.bsdf
    params = bsdf.params_at(s.materials, np.array([m], np.int32), np.zeros((1, 2)))
    dimming = 1 - bsdf.layer(params, np.array([math.cos(math.radians(70))]))[0]

    def diffuse_part(configure, name):
        configure()
        plane.data.materials[0] = bpy.data.materials["Plastic 0.8"]
        whole = render_to_exr(scene, tmp_path / f"{name}.exr")["Combined"][..., :3].mean()
        plane.data.materials[0] = plastic(0.0)
        return whole - render_to_exr(scene, tmp_path / f"{name}_black.exr")["Combined"][..., :3].mean()
    ref = diffuse_part(lambda: configure_cycles(scene, samples=256, max_bounces=0), "cycles")
    ours = diffuse_part(lambda: configure_vpl(scene, auto_samples=False, use_local=False, distribution="LIGHT_TRACING", aa_samples=16, direct_samples=4, max_bounces=0), "vpl")
    print(f"\n{distribution}: diffuse part ours {ours:.5f} Cycles {ref:.5f}, the layer dims it by {dimming:.3f}")
    assert ref > 0.3 and dimming > 0.1
    assert ours == pytest.approx(ref, rel=0.015)


def test_image_alpha_into_principled_alpha_and_a_mix_factor_renders(tmp_path):
    """Every leaf and decal asset links an Image Texture's Alpha to the Principled Alpha
    (and often to a Mix factor): the export takes the texture's alpha as the material's
    cut-out (tests/blender/test_alpha.py renders it against Cycles), and the render finishes."""
    path = tmp_path / "leaf.png"
    texels = np.concatenate([TEXELS[..., :3], np.full(TEXELS.shape[:2] + (1,), 64, np.uint8)], axis=2)
    write_png(path, texels)

    def build(n, l):
        bsdf = shader(n, "ShaderNodeBsdfPrincipled")
        tex = n.new("ShaderNodeTexImage")
        tex.image = bpy.data.images.load(str(path))
        l.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
        l.new(tex.outputs["Alpha"], bsdf.inputs["Alpha"])
        mix = n.new("ShaderNodeMixShader")
        l.new(tex.outputs["Alpha"], mix.inputs[0])
        l.new(bsdf.outputs[0], mix.inputs[1])
        l.new(shader(n, "ShaderNodeBsdfDiffuse").outputs[0], mix.inputs[2])
        return mix.outputs[0]

    s, rows = exported(node_material("Leaf", build))
    alpha_texture = s.materials.alpha_texture[rows["Leaf"]]
    assert alpha_texture >= 0 and s.materials.textures[alpha_texture].name.endswith("(alpha)")
    assert not any("alpha" in w for w in s.warnings)
    scene = bpy.context.scene
    set_resolution(scene, 8, 8)
    set_world_color(scene, (1, 1, 1))
    configure_vpl(scene, auto_samples=False, use_local=False, distribution="LIGHT_TRACING", aa_samples=1, num_vpls=16, vpl_passes=1)
    image = render_to_exr(scene, tmp_path / "leaf.exr")["Combined"]
    assert np.all(np.isfinite(image)) and image[..., :3].mean() > 0


@pytest.mark.parametrize("kind, output, settings, expected", [
    ("ShaderNodeFresnel", 0, {"IOR": 1.5}, 0.0919),          # 2 int F(mu) mu dmu of IOR 1.5
    ("ShaderNodeLayerWeight", "Facing", {"Blend": 0.5}, 1 / 3),   # 2 int (1 - mu) mu dmu
    ("ShaderNodeLayerWeight", "Fresnel", {"Blend": 1 / 3}, 0.0919)])   # eta = 1 / (1 - blend)
def test_view_dependent_mix_factor_takes_its_view_average(kind, output, settings, expected):
    """Fresnel and Layer Weight feeding a Mix Shader: the mix varies per point, and the
    material's own row, which holds what cannot (the emission), is the constant merge at
    the factor's cosine-weighted average over the view, named as an approximation."""
    def build(n, l):
        factor = shader(n, kind, **settings)
        mix = n.new("ShaderNodeMixShader")
        l.new(factor.outputs[output], mix.inputs[0])
        l.new(shader(n, "ShaderNodeBsdfDiffuse", Color=(1.0, 1.0, 1.0)).outputs[0], mix.inputs[1])
        l.new(shader(n, "ShaderNodeEmission", Color=(1.0, 1.0, 1.0)).outputs[0], mix.inputs[2])
        return mix.outputs[0]

    s, rows = exported(node_material("Coated", build))
    r = row(s, rows["Coated"])
    assert r["emission"][0] == pytest.approx(expected, abs=2e-3)
    assert r["diffuse"][0] == pytest.approx(1 - expected, abs=2e-3)
    assert any("average over the view" in w and "'Coated'" in w for w in s.warnings)
