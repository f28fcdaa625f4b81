"""Cycles' Emission, Environment and Denoising Data passes against Cycles' own, on a
diffuse floor, an emitter and a mirror that shows what stands beyond the frame's edge (an
emitter, or a diffuse wall) and the sky, seen from above with 1 sample of the 1-pixel box
filter.

Emission and Environment hold what camera rays see directly (kernel/film/write.h: paths
without a bounce): away from the edges, where every jittered sample sees the same thing,
they agree to float rounding; what the mirror shows is in neither. The denoising
features follow the mirror to the wall: its normal, its albedo times the mirror's, the
two ray lengths; and smooth glass to the floor (or the sky) behind it."""
import math

import bpy
import numpy as np
import pytest

from blender_util import (add_camera, add_light, add_plane, configure_cycles, configure_vpl, diffuse_material,
                          render_to_exr, reset_blender, set_resolution, set_world_color)
from test_data_passes import interior

WIDTH, HEIGHT = 40, 30   # test_data_passes.interior's
GLOW = (1.0, 0.5, 0.25)
STRENGTH = 4.0
SKY = (0.2, 0.3, 0.4)
MIRROR_INDEX = 3
WALL = (0.2, 0.6, 0.3)
GLASS_INDEX = 4


def shader_material(name, shader, **inputs):
    """A material whose surface is one `shader` node with `inputs` (socket name: value)."""
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    nodes.clear()
    node = nodes.new(shader)
    for socket, value in inputs.items():
        node.inputs[socket].default_value = value
    links.new(node.outputs[0], nodes.new("ShaderNodeOutputMaterial").inputs["Surface"])
    return mat


def emission_material(name):
    return shader_material(name, "ShaderNodeEmission", Color=(*GLOW, 1.0), Strength=STRENGTH)


def mirror_material():
    return shader_material("Mirror", "ShaderNodeBsdfGlossy", Roughness=0.0, Color=(0.9, 0.9, 0.9, 1.0))


def glass_material():
    return shader_material("Glass", "ShaderNodeBsdfGlass", Roughness=0.0, IOR=1.45)


def emitters_scene(wall=False, glass=False):
    """An orthographic camera 5 m up looking down over 4 x 3 m: a floor on the left, an
    emitter in the middle, on the right a mirror tilted 45 degrees towards a standing
    emitter (or diffuse `wall`) beyond the frame's edge; the sky around them; a point
    lamp out of view."""
    scene = reset_blender()
    set_resolution(scene, WIDTH, HEIGHT)
    add_plane(scene, size=1.5, location=(-1.1, 0.0, 0.0), material=diffuse_material((0.7, 0.7, 0.7), "Floor"),
              name="Floor").pass_index = 1
    add_plane(scene, size=1.0, location=(0.2, 0.4, 0.0), material=emission_material("Glow"), name="Glow").pass_index = 2
    mirror = add_plane(scene, size=1.0, location=(1.3, -0.4, 0.0), material=mirror_material(), name="Mirror")
    mirror.pass_index = MIRROR_INDEX
    mirror.rotation_euler = (0.0, math.radians(45), 0.0)
    side = add_plane(scene, size=2.0, location=(2.6, -0.4, 0.0), name="Side",
                     material=diffuse_material(WALL, "Wall") if wall else emission_material("Side"))
    side.rotation_euler = (0.0, math.radians(90), 0.0)
    if glass:
        bpy.ops.mesh.primitive_cube_add(size=0.8, location=(-1.1, 0.0, 0.5))
        cube = bpy.context.active_object
        cube.data.materials.append(glass_material())
        cube.pass_index = GLASS_INDEX
    add_light(scene, "POINT", (-1.0, 0.0, 3.0), energy=200.0)
    set_world_color(scene, SKY)
    add_camera(scene, (0.0, 0.0, 5.0), (0.0, 0.0, 0.0), ortho_scale=4.0)
    view_layer = scene.view_layers[0]
    view_layer.use_pass_emit = view_layer.use_pass_environment = True
    view_layer.use_pass_object_index = True
    view_layer.cycles.denoising_store_passes = wall
    return scene


def render(engine, tmp_path, wall=False, glass=False, samples=1):
    scene = emitters_scene(wall, glass)
    if engine == "CYCLES":
        configure_cycles(scene, samples=samples, max_bounces=8)
        scene.cycles.pixel_filter_type, scene.cycles.filter_width = "BOX", 1.0
    else:
        configure_vpl(scene, auto_samples=False, use_local=False, distribution="LIGHT_TRACING", aa_samples=samples,
                      max_bounces=0, direct_samples=1, pixel_filter="BOX", filter_width=1.0)
    return render_to_exr(scene, tmp_path / f"{engine}_{wall}_{glass}.exr")


@pytest.fixture(scope="module")
def renders(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("emission_passes")
    return render("CYCLES", tmp), render("VPL", tmp)


@pytest.mark.parity
def test_emission_and_environment_match_cycles(renders):
    cycles, ours = renders
    stable = interior(cycles["Emission"], cycles["Environment"], cycles["Object Index"])
    assert stable.mean() > 0.4
    for name in ("Emission", "Environment"):
        assert ours[name].shape == cycles[name].shape == (HEIGHT, WIDTH, 3)
        np.testing.assert_allclose(ours[name][stable], cycles[name][stable], rtol=1e-5, atol=1e-7, err_msg=name)
    glow = np.float32(GLOW) * np.float32(STRENGTH)
    sees_glow = np.all(cycles["Emission"] == glow, axis=2) & stable
    sees_sky = np.all(cycles["Environment"] == np.float32(SKY), axis=2) & stable
    assert sees_glow.sum() > 10 and sees_sky.sum() > 50
    # The mirror shows the standing emitter: in Combined (and VPL Direct), in neither pass.
    mirror = stable & (cycles["Object Index"][..., 0] == MIRROR_INDEX)
    assert mirror.sum() > 10
    for images in renders:
        assert np.all(images["Emission"][mirror] == 0) and np.all(images["Environment"][mirror] == 0)
        assert np.all(images["Combined"][mirror][:, :3] > 0.5 * glow)
    direct = ours["VPL Direct"][..., :3]
    np.testing.assert_allclose(direct[sees_glow | sees_sky], (ours["Emission"] + ours["Environment"])[sees_glow | sees_sky],
                               rtol=1e-6)


@pytest.mark.parity
def test_denoising_data_matches_cycles_through_a_mirror(tmp_path):
    cycles, ours = render("CYCLES", tmp_path, wall=True), render("VPL", tmp_path, wall=True)
    names = ("Denoising Normal", "Denoising Albedo", "Denoising Depth")
    # (The ray lengths vary over the pixel.)
    stable = interior(cycles["Denoising Normal"], cycles["Denoising Albedo"], cycles["Object Index"])
    mirror = stable & (cycles["Object Index"][..., 0] == MIRROR_INDEX)
    assert stable.mean() > 0.4 and mirror.sum() > 10
    for name in names:
        assert ours[name].shape == cycles[name].shape, name
        np.testing.assert_allclose(ours[name][stable], cycles[name][stable], rtol=0.01, atol=1e-4, err_msg=name)
    # In the mirror: the wall's albedo times the mirror's, its normal (facing -x) in camera space.
    np.testing.assert_allclose(cycles["Denoising Albedo"][mirror], np.broadcast_to(0.9 * np.float32(WALL), (mirror.sum(), 3)),
                               rtol=1e-3)
    np.testing.assert_allclose(cycles["Denoising Normal"][mirror], np.broadcast_to((-1.0, 0.0, 0.0), (mirror.sum(), 3)),
                               atol=1e-5)


@pytest.mark.parity
def test_denoising_data_matches_cycles_behind_glass(tmp_path):
    """Through a smooth glass cube on the floor, seen from above, each sample refracts to
    the floor (its albedo and normal, the glass passing on F + (1 - F) = 1) or reflects
    to the sky (its radiance, no normal): 64 samples, compared over the cube's face."""
    cycles = render("CYCLES", tmp_path, wall=True, glass=True, samples=64)
    ours = render("VPL", tmp_path, wall=True, glass=True, samples=64)
    face = interior(cycles["Object Index"]) & (cycles["Object Index"][..., 0] == GLASS_INDEX)
    assert face.sum() > 20
    for name in ("Denoising Albedo", "Denoising Normal", "Denoising Depth"):
        np.testing.assert_allclose(ours[name][face].mean(axis=0), cycles[name][face].mean(axis=0), rtol=0.01,
                                   atol=1e-4, err_msg=name)
    # Mostly the floor (albedo 0.7, facing the camera), some sky (F = 3.4% at the top face).
    assert 0.62 < cycles["Denoising Albedo"][face][:, 0].mean() < 0.69
    assert -0.97 < cycles["Denoising Normal"][face][:, 2].mean() < -0.9
