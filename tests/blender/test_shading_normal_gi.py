"""Light paths and the gather over mapped shading normals against Cycles (docs/ALGORITHMS.md
1.2, 14).

A normal-mapped floor under a grazing sun lights a ceiling above it, which the camera sees
from below and the sun does not reach. Cycles' camera paths weigh the sun at the floor by
the shading cosine and take no light from below the mapped normals; the VPLs' flux lands
on the geometric floor. Without the adjoint correction (Veach 1997, 5.3) the ceiling came
out 14% dark; with it the image mean is within 3% and every 8x8 block within 5% (0.1% and
1.2% with 400k VPLs), with Cycles' Bump Map Correction off and on (the floor's VPLs then
take its shadowing of the sun).

A normal-mapped floor seen from above, lit only by a wall the sun reaches from below the
floor's horizon: the gather's receivers take the correction's shadowing of the wall's
light, which dims the floor by 3-12% in Cycles (the most far from the wall). The mean is within
3% with the correction, and the ratio of each 8x8 block with and without it is within 2%
of Cycles' (measured: 0.2% and 0.8%); the blocks themselves differ from Cycles' by up to
7% with or without the correction (1024 and 4096 samples alike; 2% on a plain floor),
which is not the correction's."""
import math

import numpy as np
import pytest

from blender_util import (add_camera, add_light, add_plane, configure_cycles, configure_vpl, diffuse_material,
                          render_to_exr, reset_blender, set_resolution)
from test_normal_maps import mapped_material

SIZE = 32


def lit_ceiling(folder, correction):
    scene = reset_blender()
    floor = add_plane(scene, size=3.0, material=mapped_material("normal_map", folder, correction=correction),
                      name="Bumpy")
    floor.data.uv_layers.new(name="UVMap")
    add_plane(scene, size=1.0, location=(0, 0, 0.5), material=diffuse_material(), name="Ceiling")
    # 70 degrees from the zenith: under the ceiling's edge onto the floor below it.
    add_light(scene, "SUN", (0, 0, 5), (math.radians(70), 0, math.radians(30)), energy=3.0, angle=0.0)
    add_camera(scene, (0, 0, 0.02), (math.pi, 0, 0), ortho_scale=1.0)
    set_resolution(scene, SIZE, SIZE)
    return scene


def floor_lit_by_a_wall(folder, correction):
    scene = reset_blender()
    floor = add_plane(scene, size=3.0, material=mapped_material("normal_map", folder, correction=correction),
                      name="Bumpy")
    floor.data.uv_layers.new(name="UVMap")
    # The wall stands along the floor's +x edge, facing it; the sun shines 5 degrees
    # upwards onto it, from below the floor's horizon.
    wall = add_plane(scene, size=3.0, location=(1.5, 0, 1.5), material=diffuse_material(), name="Wall")
    wall.rotation_euler = (0, -math.pi / 2, 0)
    add_light(scene, "SUN", (0, 0, 5), (math.radians(-95), 0, math.radians(90)), energy=3.0, angle=0.0)
    add_camera(scene, (0, 0, 5), (0, 0, 0), ortho_scale=3.0)
    set_resolution(scene, SIZE, SIZE)
    return scene


def blocks(image):
    return image.reshape(SIZE // 8, 8, SIZE // 8, 8, 3).mean(axis=(1, 3))


def renders(make_scene, tmp_path):
    """(Cycles' image, the engine's) of make_scene()."""
    scene = make_scene()
    configure_cycles(scene, 1024, 1)
    reference = render_to_exr(scene, tmp_path / "cycles.exr")["Combined"][..., :3]
    scene = make_scene()
    # Unclamped VPLs: the global component alone is the whole indirect light.
    configure_vpl(scene, auto_samples=False, distribution="LIGHT_TRACING", max_bounces=1, aa_samples=1,
                  num_vpls=131072, clamp=0.0, use_local=False)
    ours = render_to_exr(scene, tmp_path / "ours.exr")["Combined"][..., :3]
    assert reference.mean() > 0.01
    return reference, ours


def assert_gi_matches_cycles(make_scene, tmp_path):
    reference, ours = renders(make_scene, tmp_path)
    assert ours.mean() == pytest.approx(reference.mean(), rel=0.03)
    np.testing.assert_allclose(blocks(ours), blocks(reference), rtol=0.05)


@pytest.mark.parametrize("correction", [False, True], ids=["plain", "bump_map_correction"])
def test_ceiling_lit_by_a_normal_mapped_floor_matches_cycles(tmp_path, correction):
    assert_gi_matches_cycles(lambda: lit_ceiling(tmp_path, correction), tmp_path)


def test_normal_mapped_floor_lit_by_a_wall_matches_cycles(tmp_path):
    reference, ours = renders(lambda: floor_lit_by_a_wall(tmp_path, True), tmp_path)
    assert ours.mean() == pytest.approx(reference.mean(), rel=0.03)
    plain_reference, plain_ours = renders(lambda: floor_lit_by_a_wall(tmp_path, False), tmp_path)
    dimmed = blocks(reference) / blocks(plain_reference)
    assert dimmed.min() < 0.92
    np.testing.assert_allclose(blocks(ours) / blocks(plain_ours), dimmed, rtol=0.02)
