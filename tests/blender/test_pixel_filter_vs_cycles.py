"""The pixel filter against Cycles: a sharp vertical edge of an emitter, seen through an
orthographic camera, rendered with Cycles' default filter (Blackman-Harris, width 1.5)
and with a 1-pixel box, by Cycles and by this engine. With importance-sampled filters a
pixel's value is the filter's CDF at the edge's distance from the pixel centre, so the
edge profile shows the filter itself: Cycles' Blackman-Harris reaches 1.5 px from the
pixel centre (twice the width over which the window is defined), its box 0.5 px."""
import bpy
import numpy as np
import pytest

from vpl_engine.camera import filter_offsets

from blender_util import (add_camera, add_plane, configure_cycles, configure_vpl, render_to_exr, reset_blender,
                          set_resolution, set_world_color)

WIDTH, HEIGHT = 24, 6
# The edge sits 0.1 px right of a pixel boundary, where the box, Blackman-Harris and a
# Blackman-Harris of half the support give pixel values at least 0.07 apart.
EDGE_PX = 12.1
ORTHO_SCALE = 2.4


def edge_scene():
    scene = reset_blender()
    set_resolution(scene, WIDTH, HEIGHT)
    add_camera(scene, (0, 0, 3), (0, 0, 0), ortho_scale=ORTHO_SCALE)
    set_world_color(scene, (0, 0, 0))
    mat = bpy.data.materials.new("Glow")
    nodes = mat.node_tree.nodes
    nodes.clear()
    emission = nodes.new("ShaderNodeEmission")
    emission.inputs["Strength"].default_value = 1.0
    mat.node_tree.links.new(emission.outputs[0], nodes.new("ShaderNodeOutputMaterial").inputs["Surface"])
    # A 4 x 4 emitter whose right edge is at x = (EDGE_PX / WIDTH - 0.5) * ORTHO_SCALE.
    edge_x = (EDGE_PX / WIDTH - 0.5) * ORTHO_SCALE
    add_plane(scene, size=4.0, location=(edge_x - 2.0, 0, 0), material=mat, name="Glow")
    return scene


def profile(passes):
    return passes["Combined"][..., 0].astype(np.float64).mean(axis=0)


@pytest.fixture(scope="module")
def renders(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("pixel_filter")
    scene = edge_scene()
    out = {}
    for name in ("BLACKMAN_HARRIS", "BOX"):
        configure_cycles(scene, samples=256, max_bounces=0)
        scene.cycles.pixel_filter_type = name
        scene.cycles.filter_width = 1.5
        out["cycles", name] = profile(render_to_exr(scene, tmp / f"cycles_{name}.exr"))
        configure_vpl(scene, auto_samples=False, use_local=False, distribution="LIGHT_TRACING", max_bounces=0, aa_samples=64, direct_samples=1, pixel_filter=name, filter_width=1.5)
        out["vpl", name] = profile(render_to_exr(scene, tmp / f"vpl_{name}.exr"))
    return out


def filter_cdf(name, x):
    """P(sample offset < x) of the core's filter table."""
    u = (np.arange(200_000) + 0.5) / 200_000
    return np.mean(filter_offsets(u, name, 1.5)[None, :] < np.asarray(x)[:, None], axis=1)


@pytest.mark.parametrize("name", ["BLACKMAN_HARRIS", "BOX"])
@pytest.mark.parity
def test_cycles_filter_is_the_cores_table(renders, name):
    """Cycles' edge profile is the CDF of the filter the core samples."""
    centres = np.arange(WIDTH) + 0.5
    expected = filter_cdf(name, EDGE_PX - centres)
    np.testing.assert_allclose(renders["cycles", name], expected, atol=0.012)


@pytest.mark.parametrize("name", ["BLACKMAN_HARRIS", "BOX"])
@pytest.mark.parity
def test_edge_profile_matches_cycles(renders, name):
    ours, ref = renders["vpl", name], renders["cycles", name]
    print(f"\n{name}\n ours   {np.round(ours[9:15], 3)}\n Cycles {np.round(ref[9:15], 3)}")
    # Far from the edge both are 1 (emitter) or 0 (black world).
    assert ref[:9] == pytest.approx(1.0, abs=1e-3) and ref[15:] == pytest.approx(0.0, abs=1e-3)
    np.testing.assert_allclose(ours, ref, atol=0.012)
    # The profile tells the two filters apart.
    other = renders["cycles", "BOX" if name == "BLACKMAN_HARRIS" else "BLACKMAN_HARRIS"]
    assert np.abs(ours - other).max() > 0.05


def test_default_filter_is_cycles_default():
    scene = edge_scene()
    assert scene.vpl.pixel_filter == scene.cycles.pixel_filter_type == "BLACKMAN_HARRIS"
    assert scene.vpl.filter_width == pytest.approx(scene.cycles.filter_width)
