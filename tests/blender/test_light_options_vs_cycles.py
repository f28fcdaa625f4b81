"""Light options Cycles honours, against Cycles: a sphere light's Soft Falloff (a disk
facing the lit point instead of the sphere), lights hidden from the camera (primary rays
only: mirrors still show them), and their export."""
import math

import numpy as np
import pytest

from blender_util import (add_camera, add_light, add_plane, configure_cycles, configure_vpl, diffuse_material, export_scene,
                          mirror_material, render_to_exr, reset_blender, set_resolution, set_world_color)

SIZE = 16


def render_both(scene, tmp_path, label, bounces, cycles_samples=256, aa_samples=64):
    configure_cycles(scene, samples=cycles_samples, max_bounces=bounces)
    ref = render_to_exr(scene, tmp_path / f"cycles_{label}.exr")["Combined"][..., :3].astype(np.float64)
    configure_vpl(scene, auto_samples=False, use_local=False, distribution="LIGHT_TRACING", max_bounces=bounces, aa_samples=aa_samples, direct_samples=2, num_vpls=0, seed=1)
    ours = render_to_exr(scene, tmp_path / f"vpl_{label}.exr")["Combined"][..., :3].astype(np.float64)
    return ours, ref


def sphere_over_plane(height, soft):
    """A sphere light (r = 0.5) `height` above a white plane; at 0.25 the plane cuts it."""
    scene = reset_blender()
    set_resolution(scene, SIZE, SIZE)
    add_camera(scene, (0, 0, 3), (0, 0, 0), ortho_scale=4.0)
    set_world_color(scene, (0, 0, 0))
    add_plane(scene, size=12, material=diffuse_material((1, 1, 1), name="White"))
    add_light(scene, "POINT", (0.1, -0.05, height), energy=4 * math.pi * 10, shadow_soft_size=0.5,
              use_soft_falloff=soft, color=(1.0, 0.8, 0.6))
    return scene


@pytest.mark.parametrize("soft", [True, False])
@pytest.mark.parametrize("height", [1.0, 0.25])
@pytest.mark.parity
def test_sphere_light_falloff_matches_cycles(tmp_path, height, soft):
    scene = sphere_over_plane(height, soft)
    exported = export_scene().lights
    assert exported.point_soft_falloff.tolist() == [soft] and exported.point_visible_camera.tolist() == [False]
    ours, ref = render_both(scene, tmp_path, "falloff", bounces=0)
    mean_ours, mean_ref = ours.mean(), ref.mean()
    print(f"\nheight {height} soft {soft}: mean ours {mean_ours:.4f} Cycles {mean_ref:.4f}")
    assert mean_ours == pytest.approx(mean_ref, rel=0.02)
    # The shape, in 4 x 4 pixel blocks (single pixels carry ~7% noise here).
    blocks = lambda image: image.reshape(SIZE // 4, 4, SIZE // 4, 4, 3).mean(axis=(1, 3))
    np.testing.assert_allclose(blocks(ours), blocks(ref), rtol=0.05, atol=0.005)


def test_soft_falloff_is_dimmer_near_the_light(tmp_path):
    """The two modes really differ where the test above looks (so it checks the flag)."""
    images = {}
    for soft in (True, False):
        scene = sphere_over_plane(1.0, soft)
        configure_vpl(scene, auto_samples=False, use_local=False, distribution="LIGHT_TRACING", max_bounces=0, aa_samples=16, direct_samples=2, seed=1)
        images[soft] = render_to_exr(scene, tmp_path / f"vpl_{soft}.exr")["Combined"][..., 0]
    assert images[True].max() < 0.85 * images[False].max()


def mirror_scene(visible_camera):
    """Left: an area light facing the camera. Right: a mirror that reflects a second area
    light, which faces away from the camera (its back is what primary rays pass)."""
    scene = reset_blender()
    set_resolution(scene, 2 * SIZE, SIZE)
    add_camera(scene, (0, 0, 3), (0, 0, 0), ortho_scale=4.0)
    set_world_color(scene, (0, 0, 0))
    for location, rotation in (((-1, 0, 1), (math.pi, 0, 0)), ((1, 0, 2.5), (0, 0, 0))):
        add_light(scene, "AREA", location, rotation, energy=10, size=1.0).visible_camera = visible_camera
    add_plane(scene, size=1.6, location=(1, 0, 0), material=mirror_material((1, 1, 1)), name="Mirror")
    return scene


@pytest.mark.parametrize("visible_camera", [False, True])
@pytest.mark.parity
def test_camera_visibility_matches_cycles(tmp_path, visible_camera):
    scene = mirror_scene(visible_camera)
    exported = export_scene().lights
    assert exported.area_visible_camera.tolist() == [visible_camera] * 2
    ours, ref = render_both(scene, tmp_path, "visibility", bounces=4, cycles_samples=64, aa_samples=16)
    left, right = slice(0, SIZE), slice(SIZE, 2 * SIZE)
    # The mirror shows its light either way; the light seen directly only when visible.
    assert ref[:, right].mean() > 0.5 and ours[:, right].mean() == pytest.approx(ref[:, right].mean(), rel=0.02)
    assert ours[:, left].mean() == pytest.approx(ref[:, left].mean(), rel=0.02, abs=1e-6)
    assert (ref[:, left].mean() > 0.5) == visible_camera
