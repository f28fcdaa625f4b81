"""Cycles' Diffuse, Glossy and Transmission Direct / Indirect / Color passes against
Cycles' own (light_passes.py): a diffuse floor and wall, a glossy Principled metal
(roughness 0.3, metallic 0.5), a smooth mirror showing an emitter, a smooth glass cube
and an emitter behind a rough glass pane, lit by an area light and a point lamp (placed
so that little light reaches diffuse surfaces through the mirror or the glass: a
caustic, which Cycles traces and VPLs do not); and the passes recombining to Combined as
Cycles documents."""
import math

import bpy
from mathutils import Vector
import numpy as np
import pytest

from blender_util import (add_camera, add_light, add_plane, configure_cycles, configure_vpl, diffuse_material,
                          render_to_exr, reset_blender, set_resolution, set_world_color)
from test_cycles_light_passes import shader_material
from vpl_engine.passes import BY_NAME, EMISSION, ENVIRONMENT, LIGHT_CATEGORIES, LIGHT_PASSES

WIDTH, HEIGHT = 32, 24
BOUNCES = 4
BLOCK = 8   # pixels per side of the blocks compared


def principled(name, **inputs):
    return shader_material(name, "ShaderNodeBsdfPrincipled", **inputs)


def cube(location, size, material):
    bpy.ops.mesh.primitive_cube_add(size=size, location=location)
    obj = bpy.context.active_object
    obj.data.materials.append(material)
    return obj


def build_scene():
    scene = reset_blender()
    set_resolution(scene, WIDTH, HEIGHT)
    add_plane(scene, size=8.0, material=diffuse_material((0.7, 0.7, 0.7), "Floor"), name="Floor")
    wall = add_plane(scene, size=8.0, location=(0.0, 2.0, 2.0), material=diffuse_material((0.6, 0.5, 0.4), "Wall"),
                     name="Wall")
    wall.rotation_euler = (math.radians(90), 0.0, 0.0)
    cube((-1.1, 0.6, 0.55), 0.9, principled("Metal", **{"Base Color": (0.8, 0.5, 0.3, 1.0), "Metallic": 0.5,
                                                          "Roughness": 0.3}))
    mirror = add_plane(scene, size=1.4, location=(1.3, 1.0, 0.8), name="Mirror",
                       material=shader_material("Mirror", "ShaderNodeBsdfGlossy", Roughness=0.0,
                                                Color=(0.9, 0.9, 0.9, 1.0)))
    mirror.rotation_euler = (math.radians(90), 0.0, math.radians(-50))
    # The light through the glass (a caustic, Cycles traces it, VPLs do not) falls on a black mat.
    add_plane(scene, size=1.6, location=(0.1, -0.3, 0.001), material=diffuse_material((0.0, 0.0, 0.0), "Mat"),
              name="Mat")
    cube((0.1, -0.3, 0.4), 0.5, shader_material("Glass", "ShaderNodeBsdfGlass", Roughness=0.0, IOR=1.45))
    pane = add_plane(scene, size=0.9, location=(0.4, 1.75, 1.3), name="Pane",
                     material=shader_material("Rough glass", "ShaderNodeBsdfGlass", Roughness=0.3, IOR=1.45,
                                              Color=(0.9, 0.8, 0.7, 1.0)))
    pane.rotation_euler = (math.radians(90), 0.0, 0.0)
    glow = add_plane(scene, size=0.6, location=(0.4, 1.99, 1.3), name="Glow",
                     material=shader_material("Glow", "ShaderNodeEmission", Color=(1.0, 0.6, 0.3, 1.0), Strength=4.0))
    glow.rotation_euler = (math.radians(90), 0.0, 0.0)
    # An emitter the camera sees directly (Emission) and in the mirror (Glossy Direct).
    lamp = add_plane(scene, size=0.5, location=(-1.0, 1.3, 1.3), name="Lamp",
                     material=shader_material("Lamp", "ShaderNodeEmission", Color=(0.5, 0.8, 1.0, 1.0), Strength=3.0))
    lamp.rotation_euler = (0.0, math.radians(90), 0.0)
    # Both in the mirror's plane: it reflects (a caustic again) only the light of the walls.
    add_light(scene, "AREA", (0.66, 1.77, 3.0), energy=150.0, size=0.5)
    add_light(scene, "POINT", (1.94, 0.23, 2.0), energy=100.0, shadow_soft_size=0.0)
    set_world_color(scene, (0.0, 0.0, 0.0))
    location, target = Vector((0.3, -4.0, 2.2)), Vector((0.0, 0.6, 0.5))
    add_camera(scene, location, (target - location).to_track_quat("-Z", "Y").to_euler(), lens=30.0)
    view_layer = scene.view_layers[0]
    for name in (*LIGHT_PASSES, EMISSION, ENVIRONMENT):
        setattr(view_layer, BY_NAME[name].view_layer_flag, True)
    return scene


def render(tmp, engine, caustics=True):
    scene = build_scene()
    if engine == "CYCLES":
        configure_cycles(scene, samples=512, max_bounces=BOUNCES)
        scene.cycles.caustics_reflective = scene.cycles.caustics_refractive = caustics
    else:
        configure_vpl(scene, auto_samples=False, aa_samples=16, num_vpls=4000, vpl_passes=2, max_bounces=BOUNCES)
    return render_to_exr(scene, tmp / f"{engine}_{caustics}.exr")


@pytest.fixture(scope="module")
def renders(tmp_path_factory):
    """Cycles' passes (with and without caustics) and ours."""
    tmp = tmp_path_factory.mktemp("diffuse_glossy_transmission")
    return render(tmp, "CYCLES"), render(tmp, "CYCLES", caustics=False), render(tmp, "VPL_RENDER")


def rgb(image):
    return image[..., :3].astype(np.float64)


def blocks(values):
    """Means of BLOCK x BLOCK pixel blocks of (HEIGHT, WIDTH, 3) values, per channel."""
    return values.reshape(HEIGHT // BLOCK, BLOCK, WIDTH // BLOCK, BLOCK, 3).mean(axis=(1, 3))


def light(images, category, kind):
    """What a Direct or Indirect pass stands for in Combined: it times the Color."""
    return rgb(images[f"{category} {kind}"]) * rgb(images[f"{category} Color"])


def recombined(images):
    return rgb(images["Emission"]) + rgb(images["Environment"]) + sum(
        light(images, category, kind) for category in LIGHT_CATEGORIES for kind in ("Direct", "Indirect"))


@pytest.mark.parity
def test_the_colors_are_cycles_albedos(renders):
    cycles, _, ours = renders
    for category in LIGHT_CATEGORIES:
        name = f"{category} Color"
        assert ours[name].shape == cycles[name].shape == (HEIGHT, WIDTH, 3)
        theirs, mine = blocks(rgb(cycles[name])), blocks(rgb(ours[name]))
        assert rgb(cycles[name]).max() > 0.4, name
        assert abs(mine.mean() / theirs.mean() - 1) < 0.025, name
        seen = theirs > 0.05
        np.testing.assert_allclose(mine[seen], theirs[seen], rtol=0.06, err_msg=name)


# Relative tolerances on the image mean of each pass's light (times its Color), and on
# the pass itself where both Colors are solid. Transmission Direct: the rough glass pane
# in front of the emitter transmits ~6% less of its light here than Cycles (a single
# rough refracting surface, bsdf.py), in Combined as well. Glossy Direct on solid
# pixels: the metal's highlight of the emitter beside it, lit at grazing angles, is ~20%
# dimmer than Cycles' (so is Combined there; the mirror's agrees within 2%).
TOLERANCE = {("Diffuse", "Direct"): (0.03, 0.03), ("Glossy", "Direct"): (0.06, 0.25),
             ("Glossy", "Indirect"): (0.06, 0.08), ("Transmission", "Direct"): (0.1, 0.12),
             ("Transmission", "Indirect"): (0.06, 0.08)}


@pytest.mark.parity
@pytest.mark.parametrize("category, kind", TOLERANCE)
def test_direct_and_indirect_passes_match_cycles(renders, category, kind):
    cycles, _, ours = renders
    (of_light, of_pass), name = TOLERANCE[category, kind], f"{category} {kind}"
    theirs, mine = light(cycles, category, kind), light(ours, category, kind)
    assert theirs.mean() > 1e-4
    assert abs(mine.mean() / theirs.mean() - 1) < of_light
    colour = f"{category} Color"
    solid = (rgb(cycles[colour]).mean(axis=2) > 0.1) & (rgb(ours[colour]).mean(axis=2) > 0.1)
    assert solid.sum() >= 40
    assert abs(rgb(ours[name])[solid].mean() / rgb(cycles[name])[solid].mean() - 1) < of_pass


@pytest.mark.parity
def test_diffuse_direct_matches_cycles_per_block(renders):
    cycles, _, ours = renders
    theirs, mine = (blocks(light(images, "Diffuse", "Direct")) for images in (cycles, ours))
    lit = theirs > 0.1 * theirs.max()
    assert lit.sum() > 20
    np.testing.assert_allclose(mine[lit], theirs[lit], rtol=0.06)


@pytest.mark.parity
def test_diffuse_indirect_lies_between_cycles_with_and_without_caustics(renders):
    """Cycles' Diffuse Indirect holds light that mirrors and glass focus on the diffuse
    surfaces (caustics), which the VPLs (light paths ending on diffuse or glossy
    surfaces) hold only when it went on to another surface; Cycles without caustics
    holds none of it."""
    cycles, without_caustics, ours = renders
    mine = light(ours, "Diffuse", "Indirect").mean()
    assert 0.97 * light(without_caustics, "Diffuse", "Indirect").mean() < mine
    assert mine < 1.03 * light(cycles, "Diffuse", "Indirect").mean()


@pytest.mark.parity
def test_the_passes_recombine_to_combined_as_in_cycles(renders):
    cycles, _, ours = renders
    np.testing.assert_allclose(recombined(ours), rgb(ours["Combined"]), rtol=1e-4, atol=1e-5)
    # Cycles' own passes obey the formula too (float32 sums of the samples).
    np.testing.assert_allclose(recombined(cycles).mean(), rgb(cycles["Combined"]).mean(), rtol=0.01)
    assert rgb(ours["Emission"]).max() > 1.0
