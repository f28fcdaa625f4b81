"""Alpha: a half-transparent card halves the sun's light on the floor under it and is
seen half through; a texture's alpha casts its own shape of shadow; the same image
with any number of threads."""
import numpy as np
import pytest

from vpl_engine import Lights, Materials, Scene, Texture, render

from test_direct import DIRECT, RHO, WHITE, down_camera, quad, settings

SUN = Lights(sun_direction=[(0.0, 0.0, 1.0)], sun_irradiance=[(2.0, 2.0, 2.0)], sun_half_angle=[0.0])


def card_scene(card, textures=(), pixels=16, lights=SUN):
    """A floor (size 4) and a card of material `card` at height 0.5 covering x in [-1, 1]."""
    parts = [quad((0, 0, 0), (2, 0, 0), (0, 2, 0)), quad((0, 0, 0.5), (1, 0, 0), (0, 2.5, 0))]
    vertices = np.concatenate([np.array(v) for v, _ in parts])
    triangles = np.array([(0, 1, 2), (0, 2, 3), (4, 5, 6), (4, 6, 7)])
    uvs = np.array([[(0, 0), (1, 0), (1, 1)], [(0, 0), (1, 1), (0, 1)]] * 2, np.float32)
    materials = Materials.build([WHITE, dict(dict(name="card", diffuse=(0.2, 0.6, 0.2), specular_tint=(0, 0, 0)),
                                             **card)], textures)
    return Scene(vertices, triangles, materials, lights, down_camera(2.0, 4.0, pixels),
                 corner_uvs=uvs, triangle_material=[0, 0, 1, 1])


def test_half_transparent_card_halves_the_light_and_is_seen_half_through():
    image = render(card_scene(dict(alpha=0.5)), settings(aa_samples=64))[DIRECT][..., :3]
    lit_floor = RHO / np.pi * 2.0
    card = 0.2 / np.pi * 2.0   # its green-less red channel, lit by the sun from above
    # Columns outside the card see the lit floor; under it, half the card and half the floor
    # in half the light.
    outside = image[2:-2, 1:3, 0]
    under = image[:, 5:11, 0]
    np.testing.assert_allclose(outside.mean(), lit_floor, rtol=1e-4)
    assert under.mean() == pytest.approx(0.5 * card + 0.5 * 0.5 * lit_floor, rel=0.03)


def test_texture_alpha_casts_its_own_shadow():
    """Alpha 0 over the card's left half (u < 0.5, x < 0), 1 over its right half, and a sun
    at 45 degrees from +x: the camera sees the card only on the right and, through the
    left half, the floor, lit for x < -0.5 and in the right half's shadow beyond."""
    alpha = np.ones((8, 64, 1), np.float32)
    alpha[:, :32] = 0.0
    side_sun = Lights(sun_direction=[(np.sqrt(0.5), 0.0, np.sqrt(0.5))], sun_irradiance=[(2.0, 2.0, 2.0)],
                      sun_half_angle=[0.0])
    scene = card_scene(dict(alpha_texture=0), [Texture("leaf alpha", alpha)], pixels=32, lights=side_sun)
    image = render(scene, settings(aa_samples=16))[DIRECT][..., :3]
    lit_floor = RHO / np.pi * 2.0 * np.sqrt(0.5)
    # Camera column c looks down at x = (c + 0.5) / 8 - 2; bilinear alpha blends over half
    # a texel (0.016) either side of the card's edges and of u = 0.5.
    np.testing.assert_allclose(image[4:28, 9:11, 0], lit_floor, rtol=0.01)     # x -0.8, -0.7: lit
    np.testing.assert_array_equal(image[4:28, 13:15, 0], 0.0)                    # x -0.3, -0.2: shadow
    np.testing.assert_allclose(image[4:28, 18:22, 1], 0.6 * lit_floor / RHO, rtol=0.01)   # the card


def test_cutout_renders_do_not_depend_on_threads():
    scene = card_scene(dict(alpha=0.3))
    one = render(scene, settings(aa_samples=4, threads=1, max_bounces=2, num_vpls=256))
    two = render(scene, settings(aa_samples=4, threads=2, max_bounces=2, num_vpls=256))
    for name in one.passes:
        np.testing.assert_array_equal(one[name], two[name])
