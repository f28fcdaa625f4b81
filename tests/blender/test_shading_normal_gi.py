"""Light paths over mapped shading normals against Cycles (docs/ALGORITHMS.md 1.2): a
normal-mapped floor under a grazing sun lights a ceiling above it, which the camera sees
from below and the sun does not reach. Cycles' camera paths weigh the sun at the floor by
the shading cosine and take no light from below the mapped normals; the VPLs' flux lands
on the geometric floor. Without the adjoint correction (Veach 1997, 5.3) the ceiling came
out 14% dark; with it the image mean is within 3% and every 8x8 block within 5% (0.1% and
1.2% with 400k VPLs)."""
import math

import numpy as np
import pytest

from blender_util import (add_camera, add_light, add_plane, configure_cycles, configure_vpl, diffuse_material,
                          render_to_exr, reset_blender, set_resolution)
from test_normal_maps import mapped_material

SIZE = 32


def lit_ceiling(folder):
    scene = reset_blender()
    floor = add_plane(scene, size=3.0, material=mapped_material("normal_map", folder), name="Bumpy")
    floor.data.uv_layers.new(name="UVMap")
    add_plane(scene, size=1.0, location=(0, 0, 0.5), material=diffuse_material(), name="Ceiling")
    # 70 degrees from the zenith: under the ceiling's edge onto the floor below it.
    add_light(scene, "SUN", (0, 0, 5), (math.radians(70), 0, math.radians(30)), energy=3.0, angle=0.0)
    add_camera(scene, (0, 0, 0.02), (math.pi, 0, 0), ortho_scale=1.0)
    set_resolution(scene, SIZE, SIZE)
    return scene


def test_ceiling_lit_by_a_normal_mapped_floor_matches_cycles(tmp_path):
    scene = lit_ceiling(tmp_path)
    configure_cycles(scene, 1024, 1)
    reference = render_to_exr(scene, tmp_path / "cycles.exr")["Combined"][..., :3]
    scene = lit_ceiling(tmp_path)
    # Unclamped VPLs: the global component alone is the whole indirect light.
    configure_vpl(scene, auto_samples=False, distribution="LIGHT_TRACING", max_bounces=1, aa_samples=1,
                  num_vpls=131072, clamp=0.0, use_local=False)
    ours = render_to_exr(scene, tmp_path / "ours.exr")["Combined"][..., :3]
    assert reference.mean() > 0.01
    assert ours.mean() == pytest.approx(reference.mean(), rel=0.03)
    blocks = lambda image: image.reshape(SIZE // 8, 8, SIZE // 8, 8, 3).mean(axis=(1, 3))   # noqa: E731
    np.testing.assert_allclose(blocks(ours), blocks(reference), rtol=0.05)
