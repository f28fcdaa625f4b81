"""Procedural inputs against Cycles: a grid of UV spheres, each with a Diffuse BSDF whose
colour comes from one node graph over the UVs (checker, gradient and colour ramp, mixes,
maths, map range, hue/saturation, RGB curves, separate/combine, invert, gamma,
bright/contrast on an image), which the exporter bakes into a texture, or over the
Generated coordinates (a checker by default, a mapped gradient), which the core
evaluates at its hits: each sphere's mean within 3%. A node that needs more is named in
a warning. Every sphere has a colour attribute, which one material reads."""
import math

import bpy
import numpy as np
import OpenImageIO as oiio

from blender_util import (add_camera, add_light, configure_cycles, configure_vpl, diffuse_material, export_scene,
                          render_to_exr, reset_blender, set_resolution, set_world_color)

GRID = 5
SPACING = 2.0
RADIUS = 0.8
SIZE = 160


def _image(folder):
    """A 64x64 sRGB PNG of colour bands, for the nodes that work on an image: periodic
    across u, so the UV spheres' seam is no edge (where the image would blend its first
    and last columns over a texel, which sampling at 96 px resolves poorly)."""
    y, x = (np.mgrid[0:64, 0:64] + 0.5) / 64.0
    rgb = np.stack([0.5 + 0.45 * np.sin(2 * np.pi * x), 1 - y, 0.5 + 0.45 * np.sin(6 * np.pi * x)], axis=-1)
    path = str(folder / "bands.png")
    out = oiio.ImageOutput.create(path)
    out.open(path, oiio.ImageSpec(64, 64, 3, "uint8"))
    out.write_image((rgb * 255).astype(np.uint8))
    out.close()
    return bpy.data.images.load(path)


def _zoo(folder):
    """name -> function(nodes, links, uv) returning the output socket for Color."""
    image = _image(folder)

    def node(nodes, kind, **inputs):
        n = nodes.new(kind)
        for key, value in inputs.items():
            n.inputs[key].default_value = value
        return n

    def checker(n, l, uv):
        c = node(n, "ShaderNodeTexChecker", Scale=4.0, Color1=(0.9, 0.2, 0.1, 1), Color2=(0.1, 0.3, 0.8, 1))
        l.new(uv, c.inputs["Vector"])
        return c.outputs["Color"]

    def gradient_ramp(n, l, uv):
        g = n.new("ShaderNodeTexGradient")
        l.new(uv, g.inputs["Vector"])
        ramp = n.new("ShaderNodeValToRGB")
        ramp.color_ramp.elements[0].color = (0.8, 0.1, 0.1, 1)
        ramp.color_ramp.elements[1].color = (0.1, 0.8, 0.3, 1)
        ramp.color_ramp.elements.new(0.5).color = (0.9, 0.9, 0.1, 1)
        l.new(g.outputs["Fac"], ramp.inputs["Fac"])
        return ramp.outputs["Color"]

    def mix_multiply(n, l, uv):
        g = n.new("ShaderNodeTexGradient")
        l.new(uv, g.inputs["Vector"])
        mix = n.new("ShaderNodeMix")
        mix.data_type, mix.blend_type = "RGBA", "MULTIPLY"
        mix.inputs["A"].default_value = (0.9, 0.7, 0.3, 1)
        mix.inputs["B"].default_value = (0.2, 0.5, 1.0, 1)
        l.new(g.outputs["Fac"], mix.inputs["Factor"])
        return mix.outputs["Result"]

    def math_power(n, l, uv):
        sep = n.new("ShaderNodeSeparateXYZ")
        l.new(uv, sep.inputs[0])
        power = n.new("ShaderNodeMath")
        power.operation = "POWER"
        power.inputs[1].default_value = 3.0
        l.new(sep.outputs["X"], power.inputs[0])
        combine = n.new("ShaderNodeCombineColor")
        l.new(power.outputs[0], combine.inputs[0])
        l.new(sep.outputs["Y"], combine.inputs[1])
        combine.inputs[2].default_value = 0.3
        return combine.outputs[0]

    def map_range(n, l, uv):
        sep = n.new("ShaderNodeSeparateXYZ")
        l.new(uv, sep.inputs[0])
        r = n.new("ShaderNodeMapRange")
        r.interpolation_type = "SMOOTHSTEP"
        r.inputs[1].default_value, r.inputs[2].default_value = 0.2, 0.8
        r.inputs[3].default_value, r.inputs[4].default_value = 0.1, 0.9
        l.new(sep.outputs["Y"], r.inputs[0])
        return r.outputs[0]

    def image_node(n, l, uv):
        tex = n.new("ShaderNodeTexImage")
        tex.image = image
        l.new(uv, tex.inputs["Vector"])
        return tex

    def hue_saturation(n, l, uv):
        hsv = node(n, "ShaderNodeHueSaturation", Hue=0.3, Saturation=1.5, Value=0.8)
        l.new(image_node(n, l, uv).outputs["Color"], hsv.inputs["Color"])
        return hsv.outputs[0]

    def rgb_curves(n, l, uv):
        curves = n.new("ShaderNodeRGBCurve")
        curves.mapping.curves[3].points[1].location = (1.0, 0.6)
        curves.mapping.curves[0].points.new(0.5, 0.8)
        curves.mapping.update()
        l.new(image_node(n, l, uv).outputs["Color"], curves.inputs["Color"])
        return curves.outputs[0]

    def invert_checker(n, l, uv):
        inv = n.new("ShaderNodeInvert")
        l.new(checker(n, l, uv), inv.inputs["Color"])
        return inv.outputs[0]

    def gamma_contrast(n, l, uv):
        gamma = node(n, "ShaderNodeGamma", Gamma=2.2)
        bc = node(n, "ShaderNodeBrightContrast", Bright=0.1, Contrast=0.4)
        l.new(image_node(n, l, uv).outputs["Color"], gamma.inputs["Color"])
        l.new(gamma.outputs[0], bc.inputs["Color"])
        return bc.outputs[0]

    def mapping_checker(n, l, uv):
        mapping = n.new("ShaderNodeMapping")
        mapping.inputs["Rotation"].default_value = (0, 0, 0.5)
        mapping.inputs["Scale"].default_value = (2.0, 1.0, 1.0)
        l.new(uv, mapping.inputs["Vector"])
        return checker(n, l, mapping.outputs[0])

    def generated_checker(n, l, uv):
        # No Vector input: Generated coordinates, Cycles' default for procedural textures.
        return node(n, "ShaderNodeTexChecker", Scale=3.0, Color1=(0.8, 0.7, 0.1, 1),
                    Color2=(0.1, 0.2, 0.6, 1)).outputs["Color"]

    def generated_gradient(n, l, uv):
        coords = n.new("ShaderNodeTexCoord")
        mapping = n.new("ShaderNodeMapping")
        mapping.inputs["Rotation"].default_value = (0, -math.pi / 2, 0)   # the gradient along z
        l.new(coords.outputs["Generated"], mapping.inputs["Vector"])
        g = n.new("ShaderNodeTexGradient")
        l.new(mapping.outputs[0], g.inputs["Vector"])
        ramp = n.new("ShaderNodeValToRGB")
        ramp.color_ramp.elements[0].color = (0.1, 0.1, 0.9, 1)
        ramp.color_ramp.elements[1].color = (0.9, 0.5, 0.1, 1)
        l.new(g.outputs["Fac"], ramp.inputs["Fac"])
        return ramp.outputs["Color"]

    def color_attribute(n, l, uv):
        mix = n.new("ShaderNodeMix")
        mix.data_type, mix.blend_type = "RGBA", "MULTIPLY"
        mix.inputs["Factor"].default_value = 0.7
        mix.inputs["B"].default_value = (0.9, 0.8, 0.5, 1)
        l.new(n.new("ShaderNodeVertexColor").outputs["Color"], mix.inputs["A"])
        return mix.outputs["Result"]

    def noise_ramp(n, l, uv):
        noise = node(n, "ShaderNodeTexNoise", Scale=3.0, Detail=4.0)
        ramp = n.new("ShaderNodeValToRGB")
        ramp.color_ramp.elements[0].position = 0.35
        ramp.color_ramp.elements[0].color = (0.6, 0.3, 0.1, 1)
        ramp.color_ramp.elements[1].position = 0.65
        ramp.color_ramp.elements[1].color = (0.9, 0.8, 0.6, 1)
        l.new(noise.outputs["Fac"], ramp.inputs["Fac"])
        return ramp.outputs["Color"]

    def voronoi_cells(n, l, uv):
        return node(n, "ShaderNodeTexVoronoi", Scale=4.0).outputs["Color"]

    def wave_rings(n, l, uv):
        wave = node(n, "ShaderNodeTexWave", Scale=1.5, Distortion=2.0)
        wave.wave_type = "RINGS"
        mix = n.new("ShaderNodeMix")
        mix.data_type = "RGBA"
        mix.inputs["A"].default_value = (0.1, 0.3, 0.6, 1)
        mix.inputs["B"].default_value = (0.9, 0.8, 0.3, 1)
        l.new(wave.outputs["Fac"], mix.inputs["Factor"])
        return mix.outputs["Result"]

    def object_checker(n, l, uv):
        c = node(n, "ShaderNodeTexChecker", Scale=2.0, Color1=(0.7, 0.2, 0.5, 1), Color2=(0.2, 0.7, 0.4, 1))
        l.new(n.new("ShaderNodeTexCoord").outputs["Object"], c.inputs["Vector"])
        return c.outputs["Color"]

    return dict(object_checker=object_checker, wave_rings=wave_rings, voronoi_cells=voronoi_cells,
                noise_ramp=noise_ramp, color_attribute=color_attribute, checker=checker, gradient_ramp=gradient_ramp,
                mix_multiply=mix_multiply, math_power=math_power, map_range=map_range, hue_saturation=hue_saturation,
                rgb_curves=rgb_curves, invert_checker=invert_checker, gamma_contrast=gamma_contrast,
                mapping_checker=mapping_checker, generated_checker=generated_checker,
                generated_gradient=generated_gradient)


def _material(name, build):
    """A Diffuse BSDF whose Color is `build(nodes, links, the UV output)`."""
    return diffuse_material(lambda n, l: build(n, l, n.new("ShaderNodeTexCoord").outputs["UV"]), name)


def _paint(mesh):
    """A colour attribute on the corners: a colour from each vertex's position."""
    colors = mesh.color_attributes.new("Col", "FLOAT_COLOR", "CORNER")
    for loop, value in zip(mesh.loops, colors.data):
        x, y, z = mesh.vertices[loop.vertex_index].co
        value.color = (0.5 + 0.6 * x, 0.5 + 0.6 * y, 0.5 + 0.6 * z, 1.0)


def _center(i):
    return ((i % GRID - (GRID - 1) / 2) * SPACING, ((GRID - 1) / 2 - i // GRID) * SPACING, 0.0)


def zoo_scene(folder, extra=None):
    scene = reset_blender()
    zoo = _zoo(folder)
    if extra:
        zoo.update(extra)
    for i, (name, build) in enumerate(zoo.items()):
        bpy.ops.mesh.primitive_uv_sphere_add(segments=48, ring_count=24, radius=RADIUS, location=_center(i))
        sphere = bpy.context.active_object
        sphere.name = name
        bpy.ops.object.shade_smooth()
        _paint(sphere.data)
        sphere.data.materials.append(_material(name, build))
    add_light(scene, "SUN", (0, 0, 5), (math.radians(25), 0, math.radians(40)), energy=3.0, angle=0.0)
    set_world_color(scene, (0.3, 0.35, 0.4))
    add_camera(scene, (0, 0, 6), (0, 0, 0), ortho_scale=GRID * SPACING)
    set_resolution(scene, SIZE, SIZE)
    return scene, list(zoo)


def _sphere_means(image, count):
    """Mean colour (count, 3) over the inner 80% of each sphere's disk in the image."""
    x = ((np.arange(SIZE) + 0.5) / SIZE - 0.5) * GRID * SPACING
    px, py = np.meshgrid(x, -x)
    means = []
    for i in range(count):
        cx, cy, _ = _center(i)
        disk = (px - cx) ** 2 + (py - cy) ** 2 < (0.8 * RADIUS) ** 2
        means.append(image[disk][:, :3].mean(axis=0))
    return np.array(means)


def test_node_zoo_matches_cycles_per_sphere(tmp_path):
    scene, names = zoo_scene(tmp_path)
    configure_cycles(scene, 64, 0)
    reference = _sphere_means(render_to_exr(scene, tmp_path / "cycles.exr")["Combined"], len(names))
    scene, _ = zoo_scene(tmp_path)
    configure_vpl(scene, auto_samples=False, distribution="LIGHT_TRACING", max_bounces=0, aa_samples=32)
    warnings = export_scene().warnings
    assert not [w for w in warnings if "unsupported" in w or "approximated" in w], warnings
    ours = _sphere_means(render_to_exr(scene, tmp_path / "ours.exr")["Combined"], len(names))
    for name, a, b in zip(names, ours, reference):
        np.testing.assert_allclose(a, b, rtol=0.03, atol=0.003, err_msg=name)


def test_node_outside_the_evaluator_is_named(tmp_path, monkeypatch):
    """Named, whether Cycles bakes it (the Magic Texture, over the spheres' UVs) or not."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))   # the bake's, not the user's

    def magic(n, l, uv):
        return n.new("ShaderNodeTexMagic").outputs["Color"]

    def normal_checker(n, l, uv):
        c = n.new("ShaderNodeTexChecker")
        l.new(n.new("ShaderNodeTexCoord").outputs["Normal"], c.inputs["Vector"])
        return c.outputs["Color"]

    zoo_scene(tmp_path, dict(magic=magic, normal_checker=normal_checker))
    warnings = " ".join(export_scene().warnings)
    assert "Magic Texture" in warnings and "Normal coordinates" in warnings
