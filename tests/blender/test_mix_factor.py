"""Mix Shader factors that vary over the surface, against Cycles (direct light only): a
red diffuse and a white glossy mixed by an Image Texture mask agree per 8x8 block; mixed
by Fresnel and by Layer Weight (Facing), spheres agree at their centre and at their rim,
where the factor's average over the view (what one BSDF per material held) is far off.
Mixes inside Mixes and Adds export per point, and replay from the conversion cache."""
import math
import sys
from dataclasses import fields

import bpy
import numpy as np
import OpenImageIO as oiio
import pytest

from blender_util import (add_camera, add_plane, configure_cycles, configure_vpl, export_scene, render_to_exr,
                          reset_blender, set_resolution, set_world_color)

RED = (0.8, 0.05, 0.05, 1.0)


def _mix_material(name, factor):
    """Mix(factor(nodes, links) -> output socket, red diffuse, white glossy)."""
    mat = bpy.data.materials.new(name)
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    nodes.clear()
    out = nodes.new("ShaderNodeOutputMaterial")
    mix = nodes.new("ShaderNodeMixShader")
    diffuse = nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = RED
    glossy = nodes.new("ShaderNodeBsdfGlossy")
    glossy.inputs["Color"].default_value = (0.9, 0.9, 0.9, 1.0)
    glossy.inputs["Roughness"].default_value = 0.25
    links.new(factor(nodes, links), mix.inputs[0])
    links.new(diffuse.outputs[0], mix.inputs[1])
    links.new(glossy.outputs[0], mix.inputs[2])
    links.new(mix.outputs[0], out.inputs["Surface"])
    return mat


VPL = dict(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", max_bounces=0, aa_samples=16,
           direct_samples=4)


def _render_both(scene, tmp_path, name):
    configure_cycles(scene, samples=64, max_bounces=0)
    reference = render_to_exr(scene, tmp_path / f"{name}_cycles.exr")["Combined"][..., :3]
    configure_vpl(scene, **VPL)
    return reference, render_to_exr(scene, tmp_path / f"{name}_vpl.exr")["Combined"][..., :3]


def _checker_mask(folder, texels=8):
    path = str(folder / "mask.png")
    i, j = np.mgrid[0:texels, 0:texels]
    pixels = np.repeat((((i + j) % 2) * 255).astype(np.uint8)[..., None], 3, axis=2)
    out = oiio.ImageOutput.create(path)
    out.open(path, oiio.ImageSpec(texels, texels, 3, "uint8"))
    out.write_image(pixels)
    out.close()
    image = bpy.data.images.load(path)
    image.colorspace_settings.name = "Non-Color"
    return image


@pytest.mark.parity
def test_image_mask_mix_matches_cycles_per_block(tmp_path):
    def factor(nodes, links):
        tex = nodes.new("ShaderNodeTexImage")
        tex.image = _checker_mask(tmp_path)
        return tex.outputs["Color"]

    def plane_scene(factor):
        scene = reset_blender()
        plane = add_plane(scene, size=2.0, material=_mix_material("Masked", factor))
        plane.data.uv_layers.new(name="UVMap")
        add_camera(scene, (0, 0, 3), (0, 0, 0), ortho_scale=2.0)
        set_resolution(scene, 64, 64)
        set_world_color(scene, (1.0, 1.0, 1.0))
        return scene

    scene = plane_scene(factor)
    assert not [w for w in export_scene().warnings if "approximated" in w or "unsupported" in w]
    reference, ours = _render_both(scene, tmp_path, "mask")
    scene = plane_scene(_constant(0.5))   # the mask's mean: what one BSDF per material held
    configure_vpl(scene, **VPL)
    averaged = render_to_exr(scene, tmp_path / "mask_average.exr")["Combined"][..., :3]
    blocks = lambda image: image.reshape(8, 8, 8, 8, 3).mean(axis=(1, 3))   # noqa: E731
    ref, our, avg = blocks(reference), blocks(ours), blocks(averaged)
    # The glossy squares reflect the white world, the diffuse ones are red.
    assert ref[..., 1].max() > 1.4 * ref[..., 1].min()
    error, before = np.max(np.abs(our - ref) / ref), np.max(np.abs(avg - ref) / ref)
    print(f"\nmask blocks: worst relative difference {error:.4f}; the mask's mean {before:.4f}")
    assert before > 0.1
    np.testing.assert_allclose(our, ref, rtol=0.04)


def _fresnel(nodes, links):
    node = nodes.new("ShaderNodeFresnel")
    node.inputs["IOR"].default_value = 1.45
    return node.outputs[0]


def _facing(nodes, links):
    node = nodes.new("ShaderNodeLayerWeight")
    node.inputs["Blend"].default_value = 0.3
    return node.outputs["Facing"]


def _average(kind):
    """The factor's cosine-weighted average over the view, 2 int f(mu) mu dmu: what the
    material's one BSDF held before."""
    mu = (np.arange(4096) + 0.5) / 4096
    if kind == "fresnel":
        from vpl_engine import bsdf
        f = bsdf.fresnel_dielectric(mu, 1.45)[0]
    else:
        f = 1 - mu ** 0.6   # Blend 0.3: exponent 2 x 0.3
    return float(np.mean(f * 2 * mu))


def _constant(value):
    def factor(nodes, links):
        node = nodes.new("ShaderNodeValue")
        node.outputs[0].default_value = value
        return node.outputs[0]
    return factor


SIZE = (96, 48)


def _spheres(factors):
    scene = reset_blender()
    for x, (name, factor) in zip((-1.1, 1.1), factors):
        bpy.ops.mesh.primitive_uv_sphere_add(segments=48, ring_count=24, radius=1.0, location=(x, 0, 0))
        bpy.ops.object.shade_smooth()
        bpy.context.active_object.data.materials.append(_mix_material(name, factor))
    add_camera(scene, (0, -10, 0), (math.radians(90), 0, 0), ortho_scale=4.4)
    set_resolution(scene, *SIZE)
    set_world_color(scene, (1.0, 1.0, 1.0))
    return scene


def _regions():
    """{(sphere, region): (H, W) bool}: the centre disc (r < 0.5) and the rim (0.85 < r <
    0.97) of each sphere, r in sphere radii, from pixel centres."""
    width, height = SIZE
    scale = 4.4 / width
    x = (np.arange(width) + 0.5) * scale - 2.2
    z = (height / 2 - np.arange(height) - 0.5) * scale
    px, pz = np.meshgrid(x, z)
    out = {}
    for sphere, cx in (("left", -1.1), ("right", 1.1)):
        r = np.hypot(px - cx, pz)
        out[sphere, "centre"] = r < 0.5
        out[sphere, "rim"] = (r > 0.85) & (r < 0.97)
    return out


@pytest.mark.parity
def test_fresnel_and_layer_weight_mixes_match_cycles_at_centre_and_rim(tmp_path):
    scene = _spheres([("Fresnel", _fresnel), ("Facing", _facing)])
    assert not [w for w in export_scene().warnings if "approximated" in w or "unsupported" in w]
    reference, ours = _render_both(scene, tmp_path, "view")
    scene = _spheres([("Fresnel average", _constant(_average("fresnel"))),
                      ("Facing average", _constant(_average("facing")))])
    configure_vpl(scene, **VPL)
    averaged = render_to_exr(scene, tmp_path / "average_vpl.exr")["Combined"][..., :3]
    for (sphere, region), mask in _regions().items():
        ref, our, avg = reference[mask].mean(axis=0), ours[mask].mean(axis=0), averaged[mask].mean(axis=0)
        error, before = np.max(np.abs(our - ref) / ref), np.max(np.abs(avg - ref) / ref)
        print(f"\n{sphere} {region}: Cycles {ref}, ours {our} (error {error:.4f}); "
              f"the view average {avg} (error {before:.4f})")
        assert before > 0.1
        np.testing.assert_allclose(our, ref, rtol=0.03)


def _nested_mixes_scene(tmp_path):
    """Planes of materials Nested: Mix(0.5, Mix(mask, red, glossy), blue), Deep: six Mixes
    by masks nested, Glowing: Mix(mask, red, an emission)."""
    scene = reset_blender()

    def diffuse(nodes, color):
        node = nodes.new("ShaderNodeBsdfDiffuse")
        node.inputs["Color"].default_value = color
        return node.outputs[0]

    def masked(nodes, links, first, second, factor=None):
        mix = nodes.new("ShaderNodeMixShader")
        if factor is None:
            tex = nodes.new("ShaderNodeTexImage")
            tex.image = _checker_mask(tmp_path)
            factor = tex.outputs["Color"]
        links.new(factor, mix.inputs[0])
        links.new(first, mix.inputs[1])
        links.new(second, mix.inputs[2])
        return mix.outputs[0]

    def nested(nodes, links):
        glossy = nodes.new("ShaderNodeBsdfGlossy")
        glossy.inputs["Color"].default_value = (0.9, 0.9, 0.9, 1.0)
        half = nodes.new("ShaderNodeValue")
        half.outputs[0].default_value = 0.5
        inner = masked(nodes, links, diffuse(nodes, RED), glossy.outputs[0])
        return masked(nodes, links, inner, diffuse(nodes, (0, 0, 0.8, 1)), half.outputs[0])

    def deep(nodes, links):
        out = diffuse(nodes, RED)
        for _ in range(6):
            out = masked(nodes, links, out, diffuse(nodes, (0, 0, 0.8, 1)))
        return out

    def glowing(nodes, links):
        emission = nodes.new("ShaderNodeEmission")
        return masked(nodes, links, diffuse(nodes, RED), emission.outputs[0])

    for i, (name, build) in enumerate((("Nested", nested), ("Deep", deep), ("Glowing", glowing))):
        mat = bpy.data.materials.new(name)
        mat.node_tree.nodes.clear()
        out = mat.node_tree.nodes.new("ShaderNodeOutputMaterial")
        mat.node_tree.links.new(build(mat.node_tree.nodes, mat.node_tree.links), out.inputs["Surface"])
        add_plane(scene, location=(3 * i, 0, 0), material=mat, name=name).data.uv_layers.new(name="UVMap")
    add_camera(scene, (0, 0, 10), (0, 0, 0))


def test_mixes_nested_in_mixes_and_adds_export_per_point(tmp_path):
    """The constant Mix goes into both shaders of the varying one (two rows besides the
    material's), exact at every point; Mixes nested deeper than MAX_MIX_DEPTH and emission
    under a varying factor are named."""
    from vpl_engine import bsdf
    _nested_mixes_scene(tmp_path)
    s = export_scene()
    names = s.materials.names
    row = names.index("Nested")
    assert names[row + 1:row + 3] == ["Nested: Mix Shader's first", "Nested: Mix Shader's second"]
    params = bsdf.params_at(s.materials, np.full(2, row), np.array([[1 / 16, 15 / 16], [3 / 16, 15 / 16]]))
    np.testing.assert_allclose(params.diffuse, [[0.4, 0.025, 0.425], [0.0, 0.0, 0.4]], atol=1e-6)
    np.testing.assert_allclose(params.spec_tint, [[0, 0, 0], [0.45, 0.45, 0.45]], atol=1e-6)
    approximated = " ".join(w for w in s.warnings if w.startswith("approximated"))
    assert "nested more than 4 deep" in approximated and "'Deep'" in approximated
    assert "emission mixed by Image Texture" in approximated and "'Glowing'" in approximated
    assert "'Nested'" not in approximated


def test_a_second_export_replays_the_mixes_from_its_conversions(tmp_path):
    _nested_mixes_scene(tmp_path)
    exporter = sys.modules["vpl_render"].export.SceneExporter()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    first = exporter.export(depsgraph)[0].materials
    again = exporter.export(depsgraph)[0].materials
    assert exporter.stats["materials_converted"] == 0 and first.names == again.names
    assert len(first.textures) == len(again.textures)
    for f in fields(first):
        if isinstance(getattr(first, f.name), np.ndarray):
            np.testing.assert_array_equal(getattr(again, f.name), getattr(first, f.name), err_msg=f.name)
