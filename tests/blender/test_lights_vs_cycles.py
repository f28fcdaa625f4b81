"""Every light type exported in Cycles' units: a white diffuse plane lit directly
(max_bounces = 0), rendered by Cycles and by this engine, agrees in the image mean (2%)
and per pixel within the noise of the two renders.

The orthographic camera looks straight down at the middle of a large plane; every light
sits outside the camera's view column, so only the lit plane is seen (Blender 5 lights are
invisible to camera rays by default, the core shows area and sphere lights).
"""
import math

import bpy
import numpy as np
import pytest

from blender_util import (add_camera, add_light, add_plane, configure_cycles, configure_vpl, diffuse_material, export_scene,
                          render_to_exr, reset_blender, set_resolution, set_world_color)

SIZE = 32


def facing_origin(location):
    """Euler rotation about Y that points a light's -Z axis from `location` (y = 0) at the origin."""
    x, _, z = location
    return (0, math.atan2(x, z), 0)


AREA_AT = (1.6, 0, 1.0)


def emissive_quad(scene):
    mat = bpy.data.materials.new("Glow")
    nodes = mat.node_tree.nodes
    nodes.clear()
    emission = nodes.new("ShaderNodeEmission")
    emission.inputs["Color"].default_value = (1.0, 0.7, 0.4, 1)
    emission.inputs["Strength"].default_value = 6.0
    mat.node_tree.links.new(emission.outputs[0], nodes.new("ShaderNodeOutputMaterial").inputs["Surface"])
    quad = add_plane(scene, size=0.8, location=(1.7, 0, 0.8), material=mat, name="Glow")
    quad.rotation_euler = (0, math.radians(120), 0)   # its front faces away from the view: both sides emit
    return quad


LIGHTS = {
    "point": lambda s: add_light(s, "POINT", (1.5, 0, 1.0), energy=100, shadow_soft_size=0),
    # Soft Falloff (on by default) dims Cycles' sphere lights to I cos / (d^2 + r^2)
    # (measured: -3.8% here); the core renders the sphere itself.
    "point_radius": lambda s: add_light(s, "POINT", (1.5, 0.2, 1.2), energy=100, shadow_soft_size=0.3,
                                        color=(1, 0.5, 0.25), use_soft_falloff=False),
    "spot_blend": lambda s: add_light(s, "SPOT", (1.6, 0, 1.5), rotation=(0, math.radians(40), 0), energy=300,
                                      shadow_soft_size=0, spot_size=math.radians(50), spot_blend=0.6),
    "area_square": lambda s: add_light(s, "AREA", AREA_AT, facing_origin(AREA_AT), energy=50, size=0.8),
    "area_disk": lambda s: add_light(s, "AREA", AREA_AT, facing_origin(AREA_AT), energy=50, shape="DISK", size=0.9),
    "area_rectangle_scaled": lambda s: add_light(s, "AREA", AREA_AT, facing_origin(AREA_AT), scale=(0.5, 1.5, 1),
                                                 energy=50, shape="RECTANGLE", size=1.2, size_y=0.5),
    "sun_angle": lambda s: add_light(s, "SUN", (0, 0, 5), rotation=(math.radians(30), 0, 0), energy=3,
                                     angle=math.radians(10)),
    "emissive_mesh": emissive_quad,
    "world": lambda s: set_world_color(s, (0.2, 0.3, 0.5), 1.5),
}


def lit_plane(name):
    scene = reset_blender()
    set_resolution(scene, SIZE, SIZE)
    add_camera(scene, (0, 0, 3), (0, 0, 0), ortho_scale=2.0)
    add_plane(scene, size=12, material=diffuse_material((1, 1, 1), name="White"))
    set_world_color(scene, (0, 0, 0))
    LIGHTS[name](scene)
    return scene


def two_renders(scene, tmp_path, configure, label):
    images = []
    for seed in (0, 1):
        configure(seed)
        images.append(render_to_exr(scene, tmp_path / f"{label}_{seed}.exr")["Combined"][..., :3].astype(np.float64))
    return images


def cycles(scene, seed):
    configure_cycles(scene, samples=128, max_bounces=0, seed=seed)
    scene.cycles.pixel_filter_type = "BOX"   # the engine averages box-filtered pixels
    scene.cycles.filter_width = 1.0


def assert_agree(ours, ref):
    """Image means within 2%; per-pixel squared difference of the seed averages within
    1.5x its expected value from the seed-to-seed noise of both renderers (+1% bias)."""
    mean_ours, mean_ref = float(np.mean(ours)), float(np.mean(ref))
    assert mean_ref > 1e-3
    assert abs(mean_ours / mean_ref - 1) < 0.02, f"mean: ours {mean_ours:.5f} vs Cycles {mean_ref:.5f}"
    avg_ours, avg_ref = (ours[0] + ours[1]) / 2, (ref[0] + ref[1]) / 2
    noise = np.mean(((ours[0] - ours[1]) ** 2 + (ref[0] - ref[1]) ** 2) / 4)
    mse = np.mean((avg_ours - avg_ref) ** 2)
    allowed = 1.5 * noise + (0.01 * mean_ref) ** 2
    print(f"mean ours {mean_ours:.5f} Cycles {mean_ref:.5f}; rms diff {mse ** 0.5:.5f}, "
          f"noise {noise ** 0.5:.5f}, allowed {allowed ** 0.5:.5f}")
    assert mse < allowed, f"per-pixel rms {mse ** 0.5:.5f} > allowed {allowed ** 0.5:.5f}"


@pytest.mark.parametrize("name", list(LIGHTS))
@pytest.mark.parity
def test_light_matches_cycles(name, tmp_path):
    scene = lit_plane(name)
    ref = two_renders(scene, tmp_path, lambda seed: cycles(scene, seed), "cycles")
    ours = two_renders(scene, tmp_path, lambda seed: configure_vpl(
        scene, auto_samples=False, use_local=False, distribution="LIGHT_TRACING", aa_samples=16, direct_samples=4, max_bounces=0, seed=seed), "vpl")
    print(f"\n{name}: ", end="")
    assert_agree(ours, ref)


@pytest.mark.parity
def test_area_light_without_normalize(tmp_path):
    """Cycles does not divide by the area when `normalize` is off: radiance P / pi."""
    scene = lit_plane("area_square")
    light = bpy.data.lights["Area"]
    light.normalize = False
    light.size = 0.5
    ref = two_renders(scene, tmp_path, lambda seed: cycles(scene, seed), "cycles")
    ours = two_renders(scene, tmp_path, lambda seed: configure_vpl(
        scene, auto_samples=False, use_local=False, distribution="LIGHT_TRACING", aa_samples=16, direct_samples=4, max_bounces=0, seed=seed), "vpl")
    assert_agree(ours, ref)


def test_light_arrays():
    """Units, shapes and frames of the exported lights, including instanced ones."""
    scene = lit_plane("world")
    point = add_light(scene, "POINT", (1, 2, 3), energy=100, color=(1, 0.5, 0.25), exposure=1.0, shadow_soft_size=0.1)
    spot = add_light(scene, "SPOT", (0, 0, 4), rotation=(math.radians(90), 0, 0), energy=10, spot_size=math.radians(60),
                     spot_blend=0.25, use_square=True)
    add_light(scene, "SPOT", (0, 0, 5), energy=10, spot_blend=0.0)
    add_light(scene, "AREA", (0, 0, 2), scale=(2, 3, 1), energy=30, shape="RECTANGLE", size=1.0, size_y=0.5)
    add_light(scene, "AREA", (0, 0, 2), energy=30, shape="ELLIPSE", size=1.0, size_y=2.0)
    sun = add_light(scene, "SUN", (0, 0, 9), rotation=(0, math.radians(90), 0), energy=4, angle=math.radians(2))
    sun.data.use_nodes = True
    sun.data.node_tree.nodes["Emission"].inputs["Strength"].default_value = 2.0
    # The point light twice more through collection instances.
    collection = bpy.data.collections.new("Lamps")
    lamp = bpy.data.objects.new("Lamp", point.data)
    collection.objects.link(lamp)
    for x in (10, 20):
        empty = bpy.data.objects.new(f"Holder{x}", None)
        empty.instance_type, empty.instance_collection, empty.location = "COLLECTION", collection, (x, 0, 0)
        scene.collection.objects.link(empty)
    s = export_scene()
    L = s.lights
    assert (L.num_points, L.num_areas, L.num_suns) == (5, 2, 1)
    i_point, i_spot, i_hard = (L.names.index(n) for n in ("Point", "Spot", "Spot.001"))
    instances = [L.names.index(f"Holder{x}/Lamp") for x in (10, 20)]
    intensity = 2 * 100 / (4 * math.pi) * np.array([1, 0.5, 0.25])
    np.testing.assert_allclose(L.point_intensity[[i_point] + instances], [intensity] * 3, rtol=1e-6)
    np.testing.assert_allclose(L.point_position[[i_point] + instances], [(1, 2, 3), (10, 0, 0), (20, 0, 0)], atol=1e-6)
    np.testing.assert_allclose(L.point_radius[i_point], 0.1, rtol=1e-6)
    np.testing.assert_allclose(L.point_cos_half[[i_point, i_spot]], [-1, math.cos(math.radians(30))], rtol=1e-6)
    np.testing.assert_allclose(L.point_direction[i_spot], (0, 1, 0), atol=1e-6)   # -Z rotated 90 degrees about X
    np.testing.assert_allclose(L.point_spot_smooth[[i_spot, i_hard]], [1 / ((1 - math.cos(math.radians(30))) * 0.25), 0.0],
                               rtol=1e-5)
    np.testing.assert_allclose(L.area_u[0], (1, 0, 0), atol=1e-6)       # half of size 1 x scale 2
    np.testing.assert_allclose(L.area_v[0], (0, 0.75, 0), atol=1e-6)    # half of size_y 0.5 x scale 3
    np.testing.assert_allclose(L.area_normal[0], (0, 0, -1), atol=1e-6)
    np.testing.assert_allclose(L.area_radiance[0], 30 / (math.pi * 3.0), rtol=1e-6)
    np.testing.assert_allclose(L.area_radiance[1], 30 / (math.pi * math.pi / 4 * 2.0), rtol=1e-6)
    assert list(L.area_ellipse) == [False, True]
    np.testing.assert_allclose(L.sun_direction[0], (1, 0, 0), atol=1e-6)
    np.testing.assert_allclose(L.sun_irradiance[0], 8.0, rtol=1e-6)
    np.testing.assert_allclose(L.sun_half_angle[0], math.radians(1), rtol=1e-6)
    assert any("square spot" in w and spot.name in w for w in s.warnings)
