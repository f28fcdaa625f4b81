"""World lighting from world node trees: the HDRI room (examples/hdri_room.py) against
Cycles, the node evaluator's map against Cycles' own rendering of the same world,
worlds outside the evaluator rendered by Cycles once and cached, Light Path's Is Camera
Ray, and the world's camera visibility."""
import math
import sys

import bpy
import numpy as np
import pytest

from blender_util import (add_camera, add_plane, configure_cycles, configure_vpl, diffuse_material, export_scene,
                          render_to_exr, reset_blender, set_resolution)
from tools.devenv import REPO, load_scene_script

EXAMPLES = REPO / "examples"

WIDTH, HEIGHT = 48, 36
MANUAL = dict(auto_samples=False, distribution="LIGHT_TRACING")


def _room(tmp_path, engine, bounces, **vpl):
    scene = reset_blender()
    load_scene_script(EXAMPLES / "hdri_room.py").build(scene)
    set_resolution(scene, WIDTH, HEIGHT)
    if engine == "CYCLES":
        configure_cycles(scene, 1024, bounces)
    else:
        configure_vpl(scene, max_bounces=bounces, **MANUAL, **vpl)
    return render_to_exr(scene, tmp_path / f"{engine}_{bounces}.exr")["Combined"][..., :3]


def _regions(image, rows=2, cols=3):
    h, w = image.shape[0] // rows, image.shape[1] // cols
    return image[:rows * h, :cols * w].reshape(rows, h, cols, w, 3).mean(axis=(1, 3, 4))


@pytest.mark.parametrize("bounces", [0, 2])
def test_hdri_room_matches_cycles(tmp_path, bounces):
    """Sun, sky and ground of an HDRI behind a rotating Mapping node, seen directly and
    lighting a diffuse and a glossy sphere between two walls, with and without
    indirect light: the image mean within 2%, each of six regions within 3%."""
    reference = _room(tmp_path, "CYCLES", bounces)
    # Unclamped VPLs: the global component alone is the whole indirect light.
    ours = _room(tmp_path, "VPL", bounces, aa_samples=64, num_vpls=4096, clamp=0.0, use_local=False)
    assert np.all(np.isfinite(ours))
    assert ours.mean() == pytest.approx(reference.mean(), rel=0.02)
    np.testing.assert_allclose(_regions(ours), _regions(reference), rtol=0.03)


def _export_modules():
    """The extension's world_bake and world modules (loaded by reset_blender)."""
    return sys.modules["vpl_render.export.world_bake"], sys.modules["vpl_render.export.world"]


def _world(tree_builder):
    scene = reset_blender()
    world = bpy.data.worlds.new("Test world")
    scene.world = world
    tree = world.node_tree
    tree.nodes.clear()
    output = tree.nodes.new("ShaderNodeOutputWorld")
    tree.links.new(tree_builder(tree), output.inputs["Surface"])
    add_camera(scene, (0, 0, 1), (0, 0, 0))
    set_resolution(scene, 8, 8)
    configure_vpl(scene, **MANUAL)
    return scene, world


def _gradient_sky(tree):
    """A procedural sky the evaluator knows: a Gradient of the direction through a Color
    Ramp, mixed with a second colour by a Math node of the height."""
    coords = tree.nodes.new("ShaderNodeTexCoord")
    separate = tree.nodes.new("ShaderNodeSeparateXYZ")
    gradient = tree.nodes.new("ShaderNodeTexGradient")
    gradient.gradient_type = "EASING"
    ramp = tree.nodes.new("ShaderNodeValToRGB")
    ramp.color_ramp.elements[0].color = (0.1, 0.2, 0.6, 1)
    ramp.color_ramp.elements[1].color = (1.0, 0.8, 0.5, 1)
    mix = tree.nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    mix.blend_type = "MULTIPLY"
    mix.inputs["B"].default_value = (0.5, 1.0, 1.5, 1)
    power = tree.nodes.new("ShaderNodeMath")
    power.operation = "POWER"
    power.use_clamp = True
    power.inputs[1].default_value = 0.5
    background = tree.nodes.new("ShaderNodeBackground")
    background.inputs["Strength"].default_value = 2.0
    link = tree.links.new
    link(coords.outputs["Generated"], gradient.inputs["Vector"])
    link(gradient.outputs["Fac"], ramp.inputs["Fac"])
    link(coords.outputs["Generated"], separate.inputs[0])
    link(separate.outputs["Z"], power.inputs[0])
    link(power.outputs[0], mix.inputs["Factor"])
    link(ramp.outputs["Color"], mix.inputs["A"])
    link(mix.outputs["Result"], background.inputs["Color"])
    return background.outputs[0]


def _noise_sky(tree):
    """Cycles' Noise Texture (fBM, 3.5 octaves, distorted) of the direction."""
    noise = tree.nodes.new("ShaderNodeTexNoise")
    noise.inputs["Scale"].default_value = 4.0
    noise.inputs["Detail"].default_value = 3.5
    noise.inputs["Distortion"].default_value = 0.7
    background = tree.nodes.new("ShaderNodeBackground")
    tree.links.new(noise.outputs["Color"], background.inputs["Color"])
    return background.outputs[0]


def _voronoi_sky(tree):
    """Cycles' Voronoi Texture (F1, 2.5 octaves): its cell colours times its distance."""
    voronoi = tree.nodes.new("ShaderNodeTexVoronoi")
    voronoi.inputs["Scale"].default_value = 6.0
    voronoi.inputs["Detail"].default_value = 2.5
    background = tree.nodes.new("ShaderNodeBackground")
    tree.links.new(voronoi.outputs["Color"], background.inputs["Color"])
    tree.links.new(voronoi.outputs["Distance"], background.inputs["Strength"])
    return background.outputs[0]


@pytest.mark.parametrize("sky", [_gradient_sky, _noise_sky, _voronoi_sky])
def test_evaluated_world_matches_cycles_rendering_of_it(tmp_path, monkeypatch, sky):
    """The evaluator's map and Cycles' panorama of the same world agree pixel by pixel
    (the panorama box-filters each pixel: compared where the map is smooth)."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    scene, world = _world(sky)
    world_bake, world_export = _export_modules()
    env = export_scene().world
    assert env.radiance.shape == (world_export.BAKE_HEIGHT, 2 * world_export.BAKE_HEIGHT, 3)
    baked = world_bake.bake(world, world_export.content_key(world), env.width, env.height)
    np.testing.assert_allclose(env.radiance.mean(axis=(0, 1)), baked.mean(axis=(0, 1)), rtol=0.005)
    # Cycles' panorama averages each pixel, the map holds its centre: they part where the
    # pattern changes within a pixel (the Voronoi's finer octaves and cell edges).
    assert np.median(np.abs(env.radiance - baked)) < 0.015 * baked.mean()


def _sky_texture(tree):
    sky = tree.nodes.new("ShaderNodeTexSky")
    background = tree.nodes.new("ShaderNodeBackground")
    tree.links.new(sky.outputs["Color"], background.inputs["Color"])
    return background.outputs[0]


def test_world_outside_the_evaluator_is_rendered_by_cycles_once(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    scene, world = _world(_sky_texture)
    world_bake, world_export = _export_modules()
    world_export._CACHE.clear()
    first = export_scene()
    assert any("Sky Texture rendered by Cycles" in w for w in first.warnings), first.warnings
    env = first.world
    assert env.radiance.max() > 0 and np.all(np.isfinite(env.radiance))
    # Brighter above the horizon than below it (Cycles' sky has a dark ground).
    assert env.radiance[: env.height // 2].mean() > env.radiance[env.height // 2:].mean()
    calls = []
    monkeypatch.setattr(world_bake.subprocess, "run", lambda *a, **k: calls.append(a))
    world_export._CACHE.clear()   # a new process: only the disk cache is left
    again = export_scene().world
    assert calls == [] and np.array_equal(again.radiance, env.radiance)
    image = render_to_exr(scene, tmp_path / "sky.exr")["Combined"]
    assert np.all(np.isfinite(image)) and image[..., :3].mean() > 0


def _camera_trick(tree):
    """Cycles users' trick: the camera sees a plain colour, everything else the bright sky."""
    path = tree.nodes.new("ShaderNodeLightPath")
    mix = tree.nodes.new("ShaderNodeMixShader")
    lighting = tree.nodes.new("ShaderNodeBackground")
    lighting.inputs["Color"].default_value = (1.0, 0.9, 0.8, 1)
    lighting.inputs["Strength"].default_value = 3.0
    seen = tree.nodes.new("ShaderNodeBackground")
    seen.inputs["Color"].default_value = (0.1, 0.2, 0.3, 1)
    tree.links.new(path.outputs["Is Camera Ray"], mix.inputs["Fac"])
    tree.links.new(lighting.outputs[0], mix.inputs[1])
    tree.links.new(seen.outputs[0], mix.inputs[2])
    return mix.outputs[0]


def test_light_path_camera_ray_trick_and_camera_visibility(tmp_path):
    scene, world = _world(_camera_trick)
    add_plane(scene, size=40, location=(0, 0, 0), material=diffuse_material((0.5, 0.5, 0.5)))
    scene.camera.location = (0, 0, 5)
    scene.camera.rotation_euler = (math.radians(90), 0, 0)      # level: the sky above, the floor below
    env = export_scene().world
    np.testing.assert_allclose(env.radiance, np.broadcast_to([3.0, 2.7, 2.4], env.radiance.shape), rtol=1e-6)
    np.testing.assert_allclose(env.camera_radiance, np.broadcast_to([0.1, 0.2, 0.3], env.camera_radiance.shape),
                               rtol=1e-6)
    image = render_to_exr(scene, tmp_path / "trick.exr")["Combined"][..., :3]
    np.testing.assert_allclose(image[0, 4], (0.1, 0.2, 0.3), rtol=1e-5)             # sky seen by the camera
    np.testing.assert_allclose(image[-1, 4], 0.5 * np.array([3.0, 2.7, 2.4]), rtol=0.05)   # floor lit by the other
    world.cycles_visibility.camera = False
    hidden = render_to_exr(scene, tmp_path / "hidden.exr")["Combined"][..., :3]
    np.testing.assert_array_equal(hidden[0, 4], 0.0)
    np.testing.assert_allclose(hidden[-1, 4], image[-1, 4], rtol=1e-6)
