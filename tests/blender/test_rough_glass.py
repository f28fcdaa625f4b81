"""Rough glass against Cycles: a diffuse floor lit only through rough glass, a closed slab
(light -> slab top -> slab bottom -> floor: VPLs on the rough glass and its refraction) or
a single pane, one interface, where the light's side is inside or outside the glass (the
camera's BTDF and the light paths' adjoint must then differ as Cycles' does)."""
import math

import bpy
import numpy as np
import pytest

from blender_util import (add_camera, add_light, add_plane, configure_cycles, configure_vpl, diffuse_material,
                          render_to_exr, reset_blender, set_resolution, set_world_color)

pytestmark = pytest.mark.parity


def glass_material(roughness, base=(1.0, 1.0, 1.0), distribution="GGX"):
    mat = bpy.data.materials.new("RoughGlass")
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    nodes.clear()
    out = nodes.new("ShaderNodeOutputMaterial")
    node = nodes.new("ShaderNodeBsdfPrincipled")
    node.distribution = distribution
    node.inputs["Transmission Weight"].default_value = 1.0
    node.inputs["Roughness"].default_value = roughness
    node.inputs["IOR"].default_value = 1.5
    node.inputs["Base Color"].default_value = (*base, 1.0)
    links.new(node.outputs[0], out.inputs["Surface"])
    return mat


def slab(scene, material, size=2.4, thickness=0.1, z=1.0):
    """A closed box (the light enters and leaves the glass)."""
    mesh = bpy.data.meshes.new("Slab")
    h, t = size / 2, thickness / 2
    corners = [(x, y, zz) for zz in (-t, t) for y in (-h, h) for x in (-h, h)]
    faces = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    mesh.from_pydata(corners, [], faces)
    mesh.materials.append(material)
    obj = bpy.data.objects.new("Slab", mesh)
    obj.location = (0, 0, z)
    scene.collection.objects.link(obj)


def pane(scene, material, light_inside, size=2.4, z=1.0):
    """One interface; its normal points away from the light when the light is 'inside'."""
    add_plane(scene, size=size, location=(0, 0, z), material=material, name="Pane")
    if light_inside:
        bpy.data.objects["Pane"].rotation_euler = (math.pi, 0, 0)


# Within 1-4% of Cycles' single-scattering GGX glass here, as rough as 0.9, once its
# evaluation of refractions that sampling never produces is matched (bsdf.rough_glass);
# Multiscatter GGX (Cycles' default, 6-14% brighter at roughness 0.9) likewise.
@pytest.mark.parametrize("distribution, shape, roughness, mean_tolerance, block_tolerance",
                         [("GGX", "slab", 0.4, 0.03, 0.1), ("GGX", "slab", 0.9, 0.05, 0.15),
                          ("GGX", "pane, light outside", 0.5, 0.05, 0.1), ("GGX", "pane, light inside", 0.5, 0.05, 0.12),
                          ("MULTI_GGX", "slab", 0.9, 0.05, 0.15), ("MULTI_GGX", "pane, light outside", 0.9, 0.05, 0.12),
                          ("MULTI_GGX", "pane, light inside", 0.9, 0.05, 0.12),
                          ("GGX", "seen through a pane", 0.5, 0.05, 0.12),
                          ("MULTI_GGX", "seen through a pane", 0.9, 0.05, 0.12)])
def test_floor_lit_through_rough_glass_matches_cycles(tmp_path, distribution, shape, roughness, mean_tolerance,
                                                       block_tolerance):
    reset_blender()
    scene = bpy.context.scene
    set_resolution(scene, 24, 24)
    set_world_color(scene, (0, 0, 0))
    add_plane(scene, size=8, material=diffuse_material((0.8, 0.8, 0.8)), name="Floor")
    glass = glass_material(roughness, base=(1.0, 0.8, 0.6), distribution=distribution)
    if shape == "slab":
        slab(scene, glass)
    else:
        pane(scene, glass, light_inside=shape.endswith("inside"))
    add_light(scene, "AREA", (0, 0, 1.8), energy=400, size=1.0)
    through = shape == "seen through a pane"
    if through:
        # Above the glass, looking down through it at the floor its light crossed: the
        # pane's points gather the floor's VPLs, light Cycles reaches by BSDF sampling.
        add_camera(scene, (0, 0, 1.5), (0, 0, 0), lens=35)
    else:
        # Below the glass, looking down at the floor: the camera sees only light that crossed it.
        add_camera(scene, (0, -1.2, 0.8), (math.radians(25), 0, 0), lens=35)
    configure_cycles(scene, samples=256, max_bounces=3)
    reference = render_to_exr(scene, tmp_path / "cycles.exr")["Combined"][..., :3]
    # Many VPLs gathered at one AA sample: few of them light the floor through the slab.
    configure_vpl(scene, auto_samples=False, local_clamp=0.0, distribution="LIGHT_TRACING", max_bounces=3, aa_samples=4, global_samples=1, direct_samples=1, num_vpls=32768,
                  vpl_passes=4, clamp=0.0, use_local=False, seed=3)
    passes = render_to_exr(scene, tmp_path / "vpl.exr")
    ours = passes["Combined"][..., :3]
    # The floor's direct light is blocked by the glass: all of it comes through it.
    assert through or passes["VPL Direct"].max() == 0
    print(f"\nrough glass {distribution} {shape} {roughness}: mean ours {ours.mean(axis=(0, 1))} Cycles {reference.mean(axis=(0, 1))}")
    assert reference.mean() > 0.02
    np.testing.assert_allclose(ours.mean(axis=(0, 1)), reference.mean(axis=(0, 1)), rtol=mean_tolerance)
    # Per 8x8 block (the shape of the transmitted light, not only its total).
    blocks = lambda x: x.reshape(3, 8, 3, 8, 3).mean(axis=(1, 3))
    np.testing.assert_allclose(blocks(ours), blocks(reference), rtol=block_tolerance)
