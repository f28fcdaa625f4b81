"""Light that reaches a diffuse surface through a mirror, against Cycles: a floor lit
only by an area light's image in a mirror ceiling (the light faces away from the floor),
so all of the floor's light is a caustic, which the VPLs' straight connections never
carry and continued camera paths follow (glossy_paths.through_delta)."""
import math

import numpy as np
import pytest

from blender_util import (add_camera, add_light, add_plane, configure_cycles, configure_vpl, diffuse_material,
                          mirror_material, render_to_exr, reset_blender, set_resolution, set_world_color)

SIZE = 32

pytestmark = pytest.mark.parity


def mirror_ceiling_scene():
    """A white floor, a mirror ceiling 2 above it, and between them an area light facing
    the mirror; the camera looks down at the floor from under the mirror."""
    scene = reset_blender()
    set_resolution(scene, SIZE, SIZE)
    add_camera(scene, (0, 0, 1.5), (0, 0, 0), ortho_scale=3.0)
    set_world_color(scene, (0, 0, 0))
    add_plane(scene, size=12, material=diffuse_material((0.8, 0.8, 0.8), name="Floor"), name="Floor")
    add_plane(scene, size=12, location=(0, 0, 2), material=mirror_material((0.9, 0.9, 0.9)), name="Mirror")
    add_light(scene, "AREA", (0.3, 0, 1), (math.pi, 0, 0), energy=40, size=1.0)   # emits along +Z
    return scene


@pytest.mark.parametrize("bounces", [1, 3])
def test_light_through_a_mirror_matches_cycles(tmp_path, bounces):
    scene = mirror_ceiling_scene()
    configure_cycles(scene, samples=256, max_bounces=bounces)
    ref = render_to_exr(scene, tmp_path / f"cycles_{bounces}.exr")["Combined"][..., :3].astype(np.float64)
    configure_vpl(scene, auto_samples=False, use_local=False, distribution="LIGHT_TRACING", max_bounces=bounces,
                  aa_samples=64, num_vpls=2048, vpl_passes=4, seed=1)
    passes = render_to_exr(scene, tmp_path / f"vpl_{bounces}.exr")
    ours = passes["Combined"][..., :3].astype(np.float64)
    print(f"\nbounces {bounces}: mean ours {ours.mean():.4f} Cycles {ref.mean():.4f}")
    # No light reaches the floor but through the mirror, and VPL Direct holds none of it.
    assert ref.mean() > 0.05 and passes["VPL Direct"][..., :3].max() == 0.0
    assert ours.mean() == pytest.approx(ref.mean(), rel=0.04)
    # The caustic's shape, in quarters of the image (brighter under the light, x > 0).
    quarters = lambda image: image.reshape(2, SIZE // 2, 2, SIZE // 2, 3).mean(axis=(1, 3))
    np.testing.assert_allclose(quarters(ours), quarters(ref), rtol=0.06)
