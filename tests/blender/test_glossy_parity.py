"""Glossy parity with Cycles: a grid of spheres, Principled dielectrics (base colour 0.2,
IOR 1.5, whose specular lobe takes the exact dielectric Fresnel; black, the specular lobe
alone), a coloured Principled metal (Schlick; with a Specular Tint, F82-tint) and a
coloured Glossy BSDF at roughness 0.2, 0.5 and 0.9, each with
Multiscatter GGX (Cycles' default: the single-scattering lobe scaled to its lost energy,
bsdf.py) and with GGX, lit by an area light; direct light only (Max Bounces 0), so the
spheres' mean radiance is their BSDF integrated against the lamp."""
import math

import bpy
from mathutils import Vector
import numpy as np
import pytest

from blender_util import (add_camera, add_light, configure_cycles, configure_vpl, render_to_exr, reset_blender,
                          set_resolution, set_world_color)

pytestmark = pytest.mark.parity

ROUGHNESS = (0.2, 0.5, 0.9)
# Rows of the grid, top to bottom: (name, distribution, Principled inputs).
# A black dielectric is its specular lobe alone; a Specular Tint makes the metal's
# Fresnel F82-tint; a Glossy BSDF has a constant (colour) Fresnel.
ROWS = [(kind, distribution, inputs) for distribution in ("MULTI_GGX", "GGX")
        for kind, inputs in (("dielectric", dict(base=(0.2, 0.2, 0.2), metallic=0.0)),
                             ("black dielectric", dict(base=(0.0, 0.0, 0.0), metallic=0.0)),
                             ("metal", dict(base=(0.9, 0.6, 0.3), metallic=1.0)),
                             ("tinted metal", dict(base=(0.9, 0.6, 0.3), metallic=1.0, tint=(1.0, 0.6, 0.2))),
                             ("glossy", dict(glossy=(0.8, 0.5, 0.2))))]
CELL = 16            # pixels per sphere cell
TOLERANCE = 0.02     # per sphere, relative, on the mean of each channel's sum


def material(name, distribution, roughness, base=None, metallic=0.0, tint=(1.0, 1.0, 1.0), glossy=None):
    """A Principled BSDF (IOR 1.5), or a Glossy BSDF of colour `glossy`."""
    mat = bpy.data.materials.new(name)
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    nodes.clear()
    out = nodes.new("ShaderNodeOutputMaterial")
    node = nodes.new("ShaderNodeBsdfGlossy" if glossy is not None else "ShaderNodeBsdfPrincipled")
    node.distribution = distribution
    node.inputs["Roughness"].default_value = roughness
    if glossy is not None:
        node.inputs["Color"].default_value = (*glossy, 1.0)
    else:
        node.inputs["Base Color"].default_value = (*base, 1.0)
        node.inputs["Metallic"].default_value = metallic
        node.inputs["Specular Tint"].default_value = (*tint, 1.0)
        node.inputs["IOR"].default_value = 1.5
    links.new(node.outputs[0], out.inputs["Surface"])
    return mat


def build_scene():
    reset_blender()
    scene = bpy.context.scene
    columns, rows = len(ROUGHNESS), len(ROWS)
    set_resolution(scene, CELL * columns, CELL * rows)
    set_world_color(scene, (0, 0, 0))
    spacing = 2.2
    for r, (kind, distribution, inputs) in enumerate(ROWS):
        for c, roughness in enumerate(ROUGHNESS):
            x = (c - (columns - 1) / 2) * spacing
            z = ((rows - 1) / 2 - r) * spacing
            bpy.ops.mesh.primitive_uv_sphere_add(segments=48, ring_count=24, radius=1.0, location=(x, 0, z))
            sphere = bpy.context.active_object
            bpy.ops.object.shade_smooth()
            sphere.data.materials.append(material(f"{kind} {distribution} {roughness}", distribution, roughness,
                                                  **inputs))
    # Orthographic, looking along +y: one cell of CELL x CELL pixels per sphere (the
    # scale spans the image's longer side).
    add_camera(scene, (0, -10, 0), (math.radians(90), 0, 0), ortho_scale=spacing * max(columns, rows))
    # A large lamp (a softbox) left of and above the camera, facing the grid's centre: the
    # smooth spheres' highlights, its reflection, cover many pixels (a small bright one
    # makes the sphere's mean a matter of where its edges fall in the pixels), grazing
    # light at the rims.
    # A second one right of and behind the spheres lights them at wo.h ~ 0.5, where the
    # Fresnel's edge (Schlick's, the exact dielectric's, F82-tint's) tells them apart.
    for name, location, energy, size in (("Key", (-4.0, -9.0, 3.0), 10000, 10.0), ("Back", (9.0, 5.0, 3.0), 8000, 6.0)):
        location = Vector(location)
        rotation = (-location).to_track_quat("-Z", "Y").to_euler()
        add_light(scene, "AREA", tuple(location), rotation=tuple(rotation), energy=energy, size=size, name=name)
    scene.cycles.pixel_filter_type, scene.cycles.filter_width = "BOX", 1.0
    return scene


def sphere_means(image):
    """(rows, columns, 3) mean radiance of each sphere's cell."""
    h, w = len(ROWS), len(ROUGHNESS)
    return image.reshape(h, CELL, w, CELL, 3).mean(axis=(1, 3))


@pytest.fixture(scope="module")
def renders(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("glossy")
    scene = build_scene()
    configure_cycles(scene, samples=1024, max_bounces=0)
    cycles = render_to_exr(scene, tmp / "cycles.exr")["Combined"][..., :3]
    configure_vpl(scene, auto_samples=False, distribution="LIGHT_TRACING", use_local=False, local_clamp=0.0,
                  max_bounces=0, aa_samples=256, direct_samples=4, pixel_filter="BOX", seed=1)
    ours = render_to_exr(scene, tmp / "vpl.exr")["Combined"][..., :3]
    return sphere_means(ours), sphere_means(cycles)


@pytest.mark.parametrize("row", range(len(ROWS)), ids=[f"{k.replace(' ', '_')}-{d}" for k, d, _ in ROWS])
def test_principled_spheres_match_cycles(renders, row):
    ours, cycles = renders
    kind, distribution, _ = ROWS[row]
    error = ours[row].sum(axis=-1) / cycles[row].sum(axis=-1) - 1
    print(f"\n{kind} {distribution}: relative error per sphere (roughness {ROUGHNESS}): {np.round(error, 4)}; "
          f"channels ours {np.round(ours[row], 4).tolist()} Cycles {np.round(cycles[row], 4).tolist()}")
    assert cycles[row].sum(axis=-1).min() > 0.02
    np.testing.assert_allclose(ours[row].sum(axis=-1), cycles[row].sum(axis=-1), rtol=TOLERANCE)
    # Each channel (the metal's colour: its Fresnel and multi-bounce tint per channel).
    np.testing.assert_allclose(ours[row], cycles[row], rtol=2 * TOLERANCE)
