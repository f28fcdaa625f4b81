"""Normal maps: a constant texel tilts a plane's shading as Cycles' Normal Map node does,
with its strength, in tangent, world and object space; the tangent frame follows the UV
map's orientation, object space the instance's transform."""
import numpy as np
import pytest

from vpl_engine import Lights, Materials, Scene, Texture, render
from vpl_engine.scene import NORMAL_SPACES, CleanGeometry, clean_geometry

from test_direct import DIRECT, RHO, WHITE, down_camera, quad, settings

SUN_DIR = np.array([0.6, 0.0, 0.8])


def mapped_plane(texel, strength=1.0, flip_u=False, **geometry):
    """A floor (size 4) with UVs u along +x (or -x), v along +y and a one-texel normal map;
    `geometry`: more Scene arrays."""
    verts, _ = quad((0, 0, 0), (2, 0, 0), (0, 2, 0))
    u0, u1 = (1.0, 0.0) if flip_u else (0.0, 1.0)
    uvs = np.array([[(u0, 0), (u1, 0), (u1, 1)], [(u0, 0), (u1, 1), (u0, 1)]], np.float32)
    texture = Texture("normal map", np.array(texel, np.float32).reshape(1, 1, 3))
    materials = Materials.build([dict(WHITE, normal_texture=0, normal_strength=strength)], [texture])
    lights = Lights(sun_direction=[SUN_DIR], sun_irradiance=[(2.0, 2.0, 2.0)], sun_half_angle=[0.0])
    return Scene(np.array(verts), np.array([(0, 1, 2), (0, 2, 3)]), materials, lights, down_camera(1.0, 2.0, 8),
                 corner_uvs=uvs, triangle_material=[0, 0], **geometry)


def shade(normal):
    return RHO / np.pi * 2.0 * max(float(np.dot(normal / np.linalg.norm(normal), SUN_DIR)), 0.0)


@pytest.mark.parametrize("strength", [1.0, 0.5, 0.0, 2.0])
def test_constant_normal_map_tilts_the_shading(strength):
    tilt = np.array([0.5, 0.0, np.sqrt(0.75)])          # 30 degrees towards +u
    image = render(mapped_plane(0.5 * tilt + 0.5, strength), settings(aa_samples=1))[DIRECT][..., 0]
    # Cycles: x, y scaled by the strength, z mixed from 1 by it (clamped to [0, 1]).
    expected = shade(np.array([tilt[0] * strength, 0.0, 1 + (tilt[2] - 1) * min(strength, 1.0)]))
    np.testing.assert_allclose(image, expected, rtol=1e-4)


def test_normal_map_frame_follows_the_uv_orientation():
    """With u running along -x, the same texel tilts the normal towards -x (away from the sun)."""
    tilt = np.array([0.5, 0.0, np.sqrt(0.75)])
    image = render(mapped_plane(0.5 * tilt + 0.5, flip_u=True), settings(aa_samples=1))[DIRECT][..., 0]
    np.testing.assert_allclose(image, shade(np.array([-0.5, 0.0, np.sqrt(0.75)])), rtol=1e-4)
    flat = render(mapped_plane((0.5, 0.5, 1.0)), settings(aa_samples=1))[DIRECT][..., 0]
    np.testing.assert_allclose(flat, shade(np.array([0.0, 0.0, 1.0])), rtol=1e-4)


def bumped_plane(slope, distance, strength=1.0, **geometry):
    """The floor with a Bump height rising linearly along u: h = slope * u over 16 texels."""
    scene = mapped_plane((0.5, 0.5, 1.0), **geometry)
    ramp = ((np.arange(16) + 0.5) / 16 * slope).astype(np.float32)
    scene.materials.textures.append(Texture("height", np.broadcast_to(ramp[None, :, None], (16, 16, 1))))
    scene.materials.normal_texture[0] = -1
    scene.materials.bump_texture[0] = len(scene.materials.textures) - 1
    scene.materials.bump_distance[0] = distance
    scene.materials.bump_strength[0] = strength
    return scene


@pytest.mark.parametrize("distance, strength", [(1.0, 1.0), (-1.0, 1.0), (2.0, 0.5)])
def test_bump_of_a_height_ramp_tilts_the_shading(distance, strength):
    """h rises by `slope` over the plane's 4 units: grad h = slope / 4 along +x, and the
    normal tilts against it, N' = normalize(N - distance grad h), mixed by the strength."""
    slope = 2.0
    image = render(bumped_plane(slope, distance, strength), settings(aa_samples=1))[DIRECT][..., 0]
    bumped = np.array([-distance * slope / 4, 0.0, 1.0])
    bumped /= np.linalg.norm(bumped)
    expected = shade(strength * bumped + (1 - strength) * np.array([0.0, 0.0, 1.0]))
    # The ramp wraps at the plane's edges: the middle columns only.
    np.testing.assert_allclose(image[:, 2:6], expected, rtol=1e-3)


def test_bump_distance_in_object_space():
    """A distance in object space (a Displacement node's) moves the surface along the
    object's normal: an instance scaled by 0.4 along it bumps 0.4 times as far (in
    world space the floor is the same), one stretched within the plane as far."""
    slope, distance = 2.0, 1.5
    for linear, scale in ((np.diag([1.0, 1.0, 0.4]), 0.4), (np.diag([3.0, 0.5, 1.0]), 1.0)):
        scene = bumped_plane(slope, distance, triangle_instance=[0, 0], instance_transform=linear[None])
        scene.materials.bump_object_space[0] = 1
        image = render(scene, settings(aa_samples=1))[DIRECT][..., 0]
        expected = shade(np.array([-scale * distance * slope / 4, 0.0, 1.0]))
        np.testing.assert_allclose(image[:, 2:6], expected, rtol=1e-3)


@pytest.mark.parametrize("blender_convention", [False, True])
def test_world_space_normal_map(blender_convention):
    """A world-space texel is the normal itself (Blender World: y and z stored negated)."""
    tilt = np.array([0.5, 0.0, np.sqrt(0.75)])
    stored = tilt * (np.array([1.0, -1.0, -1.0]) if blender_convention else 1.0)
    scene = mapped_plane(0.5 * stored + 0.5)
    scene.materials.normal_space[0] = NORMAL_SPACES.index("BLENDER_WORLD" if blender_convention else "WORLD")
    image = render(scene, settings(aa_samples=1))[DIRECT][..., 0]
    np.testing.assert_allclose(image, shade(tilt), rtol=1e-4)


@pytest.mark.parametrize("space, strength", [("OBJECT", 1.0), ("BLENDER_OBJECT", 1.0), ("OBJECT", 0.5)])
def test_object_space_normal_map(space, strength):
    """An object-space texel is taken to world space by the inverse transpose of the
    instance's linear part (Blender Object: y and z stored negated); the
    strength then interpolates from the mesh's normal, as in world space. The floor is
    an object's z = 0 plane turned half round z and scaled non-uniformly (z included,
    which tilts the mapped normal though it leaves the floor in place)."""
    turn = np.array([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]])
    linear = turn @ np.diag([2.0, 0.7, 0.4])
    tilt = np.array([0.5, 0.3, np.sqrt(0.66)])   # object space
    stored = tilt * (np.array([1.0, -1.0, -1.0]) if space == "BLENDER_OBJECT" else 1.0)
    scene = mapped_plane(0.5 * stored + 0.5, strength, triangle_instance=[0, 0],
                         instance_transform=linear[None])
    scene.materials.normal_space[0] = NORMAL_SPACES.index(space)
    image = render(scene, settings(aa_samples=1))[DIRECT][..., 0]
    world = np.linalg.inv(linear).T @ tilt
    world /= np.linalg.norm(world)
    expected = shade(np.array([0.0, 0.0, 1.0]) + (world - np.array([0.0, 0.0, 1.0])) * strength)
    assert expected < 0.8 * shade(tilt)   # the transform matters: the texel tilts towards +x, the normal towards -x
    np.testing.assert_allclose(image, expected, rtol=1e-4)


def test_object_space_without_an_instance_is_world_space():
    tilt = np.array([0.5, 0.0, np.sqrt(0.75)])
    scene = mapped_plane(0.5 * tilt + 0.5)
    scene.materials.normal_space[0] = NORMAL_SPACES.index("OBJECT")
    image = render(scene, settings(aa_samples=1))[DIRECT][..., 0]
    np.testing.assert_allclose(image, shade(tilt), rtol=1e-4)


def test_instance_indices_of_parts_joined():
    """Parts cleaned apart (one instance each) and joined index their own transforms,
    as vertex indices their own vertices; a part without instances keeps -1."""
    def part(matrix):
        verts, _ = quad((0, 0, 0), (1, 0, 0), (0, 1, 0))
        return clean_geometry(np.array(verts), np.array([(0, 1, 2), (0, 2, 3)]),
                              triangle_instance=None if matrix is None else [0, 0],
                              instance_transform=None if matrix is None else [matrix])
    parts = [part(np.eye(3)), part(None), part(np.diag([1.0, 2.0, 3.0]))]
    whole = CleanGeometry.concatenate(parts)
    np.testing.assert_array_equal(whole.triangle_instance, [0, 0, -1, -1, 1, 1])
    np.testing.assert_array_equal(whole.instance_transform[whole.triangle_instance[4]], np.diag([1.0, 2.0, 3.0]))
    for original, view in zip(parts, whole.views(parts)):
        np.testing.assert_array_equal(view.triangle_instance, original.triangle_instance)
        np.testing.assert_array_equal(view.instance_transform, original.instance_transform)
