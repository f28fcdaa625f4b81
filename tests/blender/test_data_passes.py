"""Cycles' data passes (Depth, Mist, Position, Normal, Object Index, Material Index) against
Cycles' own, on a floor, a box and a smooth sphere with object and material pass indices,
seen at an angle through a perspective and an orthographic camera, with 1 sample.

Cycles jitters even its 1-sample box filter within the pixel, so the renders that compare
values use near-point filters on both sides: Cycles' Gaussian of width 0.01 (samples
within 0.015 px of the centre) and this engine's Blackman-Harris of width 0.01 (0.01 px).
Depth and Position then agree to what 0.025 px moves a point on a face (3.5e-4 relative,
3 mm), the sphere's smooth normals to 1.5e-3, Mist to 6e-4; Cycles' own Depth is the
view-axis depth of its Position to float rounding, as ours is (tests/core). Flat faces'
normals and both indices agree exactly away from edges, with the point filters and with
both engines' 1-pixel box."""
import math
from types import SimpleNamespace

import bpy
import numpy as np
import pytest

from blender_util import (add_camera, add_light, add_plane, configure_cycles, configure_vpl, diffuse_material,
                          render_to_exr, reset_blender, set_resolution, set_world_color)
from test_passes import compositor_with_render_layers
from vpl_engine.passes import BY_NAME, COMPONENTS, DATA_PASSES, PASSES

WIDTH, HEIGHT = 40, 30
MISS_DEPTH = 1e10
FLAGS = list(dict.fromkeys(spec.view_layer_flag for spec in PASSES if spec.is_data))


def set_flag(view_layer, flag, value):
    """Set a data pass flag ("a.b": view_layer.a's b)."""
    *path, name = flag.split(".")
    for attribute in path:
        view_layer = getattr(view_layer, attribute)
    setattr(view_layer, name, value)


BY_FLAG = {spec.view_layer_flag: spec for spec in PASSES if spec.is_data}


def data_scene(ortho, flags=FLAGS):
    """Floor (object pass index 3, material Red 2), a rotated box (4, Blue 5) and a smooth
    sphere (6, Red), a lamp, a mist from 4 m over 12 m (linear, inverse quadratic for the
    orthographic camera); the background above the horizon."""
    scene = reset_blender()
    set_resolution(scene, WIDTH, HEIGHT)
    red, blue = diffuse_material((0.8, 0.2, 0.2), "Red"), diffuse_material((0.2, 0.3, 0.8), "Blue")
    red.pass_index, blue.pass_index = 2, 5
    add_plane(scene, size=8.0, material=red, name="Floor").pass_index = 3
    bpy.ops.mesh.primitive_cube_add(size=1.6, location=(-1.0, 0.8, 0.8), rotation=(0, 0, math.radians(30)))
    box = bpy.context.active_object
    box.data.materials.append(blue)
    box.pass_index = 4
    bpy.ops.mesh.primitive_uv_sphere_add(segments=48, ring_count=24, radius=1.0, location=(1.2, -0.6, 1.0))
    sphere = bpy.context.active_object
    sphere.data.shade_smooth()
    sphere.data.materials.append(red)
    sphere.pass_index = 6
    add_light(scene, "POINT", (2.0, -2.0, 4.0), energy=300.0)
    world = set_world_color(scene, (0.05, 0.05, 0.05))
    world.mist_settings.start, world.mist_settings.depth = 4.0, 12.0
    world.mist_settings.falloff = "INVERSE_QUADRATIC" if ortho else "LINEAR"
    # Blender's default camera: 11 m from the origin, looking 27 degrees down.
    add_camera(scene, (7.36, -6.93, 4.96), (1.109, 0.0, 0.815), ortho_scale=9.0 if ortho else None)
    view_layer = scene.view_layers[0]
    for flag in FLAGS:
        set_flag(view_layer, flag, flag in flags)
    return scene


def render(scene, engine, tmp_path, pixel_filter):
    """The passes of a 1-sample render by `engine` ('CYCLES' or 'VPL') with a near-point
    filter ('POINT') or the 1-pixel box ('BOX')."""
    if engine == "CYCLES":
        configure_cycles(scene, samples=1, max_bounces=0)
        scene.cycles.pixel_filter_type = "GAUSSIAN" if pixel_filter == "POINT" else "BOX"
        scene.cycles.filter_width = 0.01 if pixel_filter == "POINT" else 1.0
    else:
        configure_vpl(scene, auto_samples=False, use_local=False, distribution="LIGHT_TRACING", aa_samples=1, max_bounces=0, direct_samples=1,
                      pixel_filter="BLACKMAN_HARRIS" if pixel_filter == "POINT" else "BOX",
                      filter_width=0.01 if pixel_filter == "POINT" else 1.0)
    return render_to_exr(scene, tmp_path / f"{engine}_{pixel_filter}.exr")


def interior(*images):
    """Pixels whose 3x3 neighbourhood is uniform in every (H, W, C) image: away from the
    edges of objects (by the Object Index) or of faces (by the Normal)."""
    same = np.ones(images[0].shape[:2], bool)
    for image in images:
        padded = np.pad(image, ((1, 1), (1, 1), (0, 0)), mode="edge")
        for dy in range(3):
            for dx in range(3):
                same &= np.all(padded[dy:dy + HEIGHT, dx:dx + WIDTH] == image, axis=2)
    return same


@pytest.fixture(scope="module", params=[False, True], ids=["perspective", "orthographic"])
def point_renders(request, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("data_passes")
    ortho = request.param
    cycles = render(data_scene(ortho), "CYCLES", tmp, "POINT")
    ours = render(data_scene(ortho), "VPL", tmp, "POINT")
    return ortho, cycles, ours


@pytest.mark.parity
def test_depth_and_position_match_cycles(point_renders):
    ortho, cycles, ours = point_renders
    hit = cycles["Depth"][..., 0] < MISS_DEPTH
    assert 0.1 < hit.mean() < 0.95   # the frame holds background too
    stable = interior(cycles["Object Index"])
    np.testing.assert_array_equal((ours["Depth"][..., 0] < MISS_DEPTH)[stable], hit[stable])
    np.testing.assert_array_equal(ours["Depth"][~hit & stable], MISS_DEPTH)
    np.testing.assert_array_equal(ours["Position"][~hit & stable], 0.0)
    both = hit & stable
    np.testing.assert_allclose(ours["Depth"][both], cycles["Depth"][both], rtol=1e-3)
    np.testing.assert_allclose(ours["Position"][both], cycles["Position"][both], atol=0.01)
    # Cycles' Depth is the view-axis distance of its own Position (not the ray length).
    camera = bpy.data.objects["Camera"].matrix_world.normalized()
    eye, axis = np.array(camera.translation), -np.array(camera.col[2].xyz)
    view_depth = (cycles["Position"][hit] - eye) @ axis
    np.testing.assert_allclose(cycles["Depth"][hit][:, 0], view_depth, rtol=1e-5)
    ray_length = np.linalg.norm(cycles["Position"][hit] - eye, axis=1)
    assert ortho or np.max(ray_length - view_depth) > 0.1


@pytest.mark.parity
def test_normal_and_indices_match_cycles(point_renders):
    _, cycles, ours = point_renders
    objects = cycles["Object Index"][..., 0]
    stable = interior(cycles["Object Index"])
    assert set(np.unique(objects[stable])) == {0, 3, 4, 6}   # background, floor, box, sphere
    for name in ("Object Index", "Material Index"):
        np.testing.assert_array_equal(ours[name][stable], cycles[name][stable], err_msg=name)
    assert set(np.unique(cycles["Material Index"][stable])) == {0, 2, 5}
    flat = interior(cycles["Object Index"], cycles["Normal"]) & (objects != 6)
    np.testing.assert_allclose(ours["Normal"][flat], cycles["Normal"][flat], atol=1e-5)
    # The sphere's interpolated normals turn by ~0.1 rad per pixel.
    sphere = stable & (objects == 6)
    assert sphere.sum() > 20
    np.testing.assert_allclose(ours["Normal"][sphere], cycles["Normal"][sphere], atol=5e-3)
    assert np.ptp(cycles["Normal"][sphere], axis=0).min() > 0.5   # it is round


@pytest.mark.parity
def test_mist_matches_cycles(point_renders):
    _, cycles, ours = point_renders
    mist_c, mist_v = cycles["Mist"][..., 0], ours["Mist"][..., 0]
    assert 0.3 < np.ptp(mist_c[mist_c < 1]) < 1.0
    np.testing.assert_allclose(mist_v, mist_c, atol=0.01)   # every pixel, edges included
    stable = interior(cycles["Object Index"])
    np.testing.assert_array_equal(mist_v[stable & (cycles["Depth"][..., 0] == MISS_DEPTH)], 1.0)


@pytest.mark.parity
def test_box_filter_normals_and_indices_match_cycles(tmp_path):
    """Both 1-pixel boxes jitter the sample over the pixel: away from edges, flat faces
    still give the same normal and both indices."""
    cycles = render(data_scene(False), "CYCLES", tmp_path, "BOX")
    ours = render(data_scene(False), "VPL", tmp_path, "BOX")
    objects = cycles["Object Index"][..., 0]
    flat = interior(cycles["Object Index"], cycles["Normal"]) & (objects != 6)
    assert flat.mean() > 0.5
    for name in ("Object Index", "Material Index"):
        np.testing.assert_array_equal(ours[name][flat], cycles[name][flat], err_msg=name)
    np.testing.assert_allclose(ours["Normal"][flat], cycles["Normal"][flat], atol=1e-5)


@pytest.mark.parity
def test_registered_passes_are_cycles_names_and_channels(tmp_path):
    """The multilayer EXR holds the data passes Cycles writes for the same flags, with
    their channels, besides the VPL passes; a Cycles compositor tree finds its sockets."""
    cycles = render(data_scene(False), "CYCLES", tmp_path, "POINT")
    ours = render(data_scene(False), "VPL", tmp_path, "POINT")
    assert set(ours) - set(COMPONENTS) == set(cycles) == {"Combined", *DATA_PASSES}
    for name in DATA_PASSES:
        assert ours[name].shape == cycles[name].shape == (HEIGHT, WIDTH, BY_NAME[name].channels), name
    scene = bpy.context.scene
    _, layers, _ = compositor_with_render_layers(scene)
    sockets = {socket.name for socket in layers.outputs if socket.enabled}
    scene.render.engine = "CYCLES"
    cycles_sockets = {socket.name for socket in layers.outputs if socket.enabled}
    assert set(DATA_PASSES) <= cycles_sockets and set(DATA_PASSES) <= sockets


def test_passes_are_absent_when_their_flag_is_off(tmp_path):
    scene = data_scene(False, flags=("use_pass_normal", "use_pass_object_index"))
    passes = render(scene, "VPL", tmp_path, "BOX")
    assert set(passes) == {"Combined", *COMPONENTS, "Normal", "Object Index"}
    np.testing.assert_allclose(passes["Combined"][..., :3], sum(passes[n] for n in COMPONENTS), rtol=1e-6, atol=1e-7)


def test_the_view_layer_passes_panel_draws_the_flags_as_cycles():
    """Passes (Blender's own parent panel) opens for this engine, and its Data and Light
    children draw Cycles' flags of the view layer as Cycles' panels of those names do
    (which draw more)."""
    from tools.devenv import load_addon
    panels = load_addon().ui.panels
    scene = data_scene(False)
    configure_vpl(scene, auto_samples=False, use_local=False, distribution="LIGHT_TRACING")
    context = SimpleNamespace(engine=scene.render.engine, view_layer=scene.view_layers[0])
    assert bpy.types.VIEWLAYER_PT_layer_passes.poll(context) and panels.VPL_PT_passes_data.poll(context)
    assert panels.VPL_PT_passes_light.poll(context)
    def flags_drawn(panel, context):
        drawn = []

        class Layout(SimpleNamespace):
            def column(self, heading="", align=False, **_):
                return self

            row = column

            def prop(self, data, name, **_):
                drawn.append((data, name))

        panel.draw(SimpleNamespace(layout=Layout()), context)
        return drawn

    cycles_context = SimpleNamespace(scene=scene, view_layer=scene.view_layers[0], preferences=bpy.context.preferences)
    for ours, cycles in ((panels.VPL_PT_passes_data, bpy.types.CYCLES_RENDER_PT_passes_data),
                         (panels.VPL_PT_passes_light, bpy.types.CYCLES_RENDER_PT_passes_light)):
        flags = [flag.split(".")[-1] for flag in FLAGS if BY_FLAG[flag].panel == ours.bl_label]
        drawn = flags_drawn(ours, context)
        assert flags and sorted(name for _, name in drawn) == sorted(flags)
        assert all(data in (scene.view_layers[0], scene.view_layers[0].cycles) for data, _ in drawn)
        assert ours.bl_parent_id == "VIEWLAYER_PT_layer_passes" and ours.bl_label == cycles.bl_label
        # In Cycles' own order, Cycles' other flags left out.
        cycles_drawn = [name for _, name in flags_drawn(cycles, cycles_context)]
        assert [name for name in cycles_drawn if name in flags] == [name for _, name in drawn]
