"""Data passes (Cycles' Depth, Mist, Position, Normal, Object / Material Index) from the
primary hits: what they hold, and that asking for them changes nothing else."""
from dataclasses import replace

import numpy as np
import pytest

from vpl_engine import Camera, Lights, Materials, Scene, Session, Settings
from vpl_engine.camera import film_offsets, project
from vpl_engine.data_passes import MISS_DEPTH
from vpl_engine.passes import (BY_NAME, COMBINED, COMPONENTS, DATA_PASSES, DENOISING_PASSES, DIRECT, EMISSION, ENVIRONMENT,
                              LIGHT_PASSES, Mist)

from test_camera import look_at, look_down, orthographic, perspective
from test_session import room

SETTINGS = Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", aa_samples=1, num_vpls=128, vpl_passes=1, max_bounces=2, clamp=0.1, seed=5, threads=2)


def seen_from(eye, target=(0.2, 0.2, 0.3), ortho=False):
    """room() from `eye` (a 60 degree lens or a 3 m wide orthographic view)."""
    scene = room()
    projection = orthographic(24, 16, 3.0, 0.05, 50) if ortho else perspective(24, 16, np.radians(60), 0.05, 50)
    scene.camera = Camera(look_at(eye, target), projection, 24, 16, clip_start=0.05, clip_end=50, orthographic=ortho)
    return scene


def with_indices(scene):
    """room() with object pass indices 3, 5, 7, 9 and material pass indices 2, 4."""
    scene.object_pass_index = np.array([3, 5, 7, 9], np.int32)
    scene.materials.pass_index = np.array([2, 4], np.int32)
    return scene


def render(scene, settings=SETTINGS, **kwargs):
    with Session(scene) as session:
        return session.render(settings, **kwargs).passes


def test_no_data_pass_leaves_the_light_passes_as_they_were():
    scene = with_indices(seen_from((0.5, -1.5, 0.9)))
    plain = render(scene)
    assert set(plain) == {COMBINED, *COMPONENTS}
    with_data = render(scene, data_passes=DATA_PASSES)
    assert set(with_data) == {COMBINED, *COMPONENTS, *DATA_PASSES}
    # The light passes' split sums in another order (test_light_passes); the others change nothing.
    others = render(scene, data_passes=tuple(name for name in DATA_PASSES if name not in LIGHT_PASSES))
    for name in plain:
        np.testing.assert_array_equal(plain[name], others[name], err_msg=name)
    for name in DATA_PASSES:
        assert with_data[name].shape == (16, 24, BY_NAME[name].channels) and with_data[name].dtype == np.float32


@pytest.mark.parametrize("ortho", [False, True])
def test_the_passes_describe_the_first_hit_of_sample_0(ortho):
    scene = with_indices(seen_from((0.5, -1.5, 0.9), ortho=ortho))
    mist = Mist(start=0.5, depth=2.0, falloff="QUADRATIC")
    passes = render(scene, data_passes=DATA_PASSES, mist=mist)
    position = passes["Position"].reshape(-1, 3).astype(np.float64)
    px, py, view_depth = project(scene.camera, position)
    # Each position is where sample 0's ray through its pixel lands, at the depth the Depth pass holds.
    col, row = (a.ravel() for a in np.meshgrid(np.arange(24), np.arange(16)))
    dx, dy = film_offsets(SETTINGS.seed, row * 24 + col, 0, SETTINGS.pixel_filter, SETTINGS.filter_width)
    # (Orthographic rays starting outside the room miss it.)
    hit = passes["Depth"].ravel() < MISS_DEPTH
    assert hit.sum() > 300
    np.testing.assert_allclose(px[hit], (col + dx)[hit], atol=1e-3)
    np.testing.assert_allclose(py[hit], (row + dy)[hit], atol=1e-3)
    np.testing.assert_allclose(passes["Depth"].ravel()[hit], view_depth[hit], rtol=1e-5)
    # On the floor (z = 0) the normal is +z, the material White (2), the object Floor (3)
    # or Walls (5: the room's bottom face is the floor's plane).
    floor = hit & (np.abs(position[:, 2]) < 1e-6)
    assert floor.sum() > 50
    np.testing.assert_allclose(passes["Normal"].reshape(-1, 3)[floor], [[0, 0, 1]] * floor.sum(), atol=1e-6)
    assert set(passes["Object Index"].ravel()[floor]) == {3, 5}
    assert np.all(passes["Material Index"].ravel()[floor] == 2)
    crate = passes["Object Index"].ravel() == 7
    assert crate.any() and np.all(passes["Material Index"].ravel()[crate] == 4)
    np.testing.assert_allclose(np.linalg.norm(passes["Normal"].reshape(-1, 3)[hit], axis=1), 1.0, atol=1e-6)
    distance = view_depth if ortho else np.linalg.norm(position - scene.camera.world_from_camera[:3, 3], axis=1)
    np.testing.assert_allclose(passes["Mist"].ravel()[hit], np.clip((distance[hit] - 0.5) / 2.0, 0, 1) ** 2,
                               atol=1e-6)


def test_misses_and_averages():
    """Without walls the camera sees the background above the floor: Depth 1e10, Normal
    0 and Mist 1 there; with 4 samples Normal and Mist are their mean, Depth sample 0's."""
    scene = seen_from((0.0, -1.9, 0.3), target=(0.0, 0.0, 0.6))
    keep = scene.triangle_object != 1
    per_corner = {name: getattr(scene, name)[keep] for name in ("corner_normals", "corner_uvs", "corner_generated",
                                                                "corner_object", "corner_colors",
                                                                "triangle_instance")}
    scene = replace(scene, triangles=scene.triangles[keep], triangle_material=scene.triangle_material[keep],
                    triangle_object=scene.triangle_object[keep], warnings=[], **per_corner)
    one = render(scene, data_passes=("Depth", "Normal", "Mist"))
    four = render(scene, replace(SETTINGS, aa_samples=4), data_passes=("Depth", "Normal", "Mist"))
    assert set(four) - {COMBINED, *COMPONENTS} == {"Depth", "Normal", "Mist"}
    miss = one["Depth"][..., 0] == MISS_DEPTH
    assert 0 < miss.sum() < miss.size
    assert np.all(one["Normal"][miss] == 0) and np.all(one["Mist"][miss] == 1)
    np.testing.assert_array_equal(four["Depth"], one["Depth"])
    # Every hit is nearer than the default mist start (5 m): Mist is the share of the 4
    # samples that missed, and the mean normal is at most as long as the share that hit.
    mist = four["Mist"][..., 0]
    assert set(np.unique(mist)) == {0.0, 0.25, 0.5, 0.75, 1.0}
    assert np.all(np.linalg.norm(four["Normal"], axis=2) <= 1.0 - mist + 1e-6)


def test_unknown_data_pass_is_refused():
    with pytest.raises(ValueError, match="data passes"):
        render(room(), data_passes=("Depth", "Vector"))


SKY = (0.3, 0.2, 0.1)
GLOW = (1.0, 2.0, 3.0)


def strips():
    """Seen from above (orthographic, 8 x 6 px over 2 x 1.5 m): a diffuse strip, an
    emissive one, a mirror facing the sky, each 0.5 m wide, then the sky; a lamp overhead."""
    materials = Materials.build([dict(name="White", diffuse=(0.5, 0.5, 0.5)),
                                 dict(name="Glow", diffuse=(0, 0, 0), specular_tint=(0, 0, 0), emission=GLOW),
                                 dict(name="Mirror", diffuse=(0, 0, 0), specular_tint=(1, 1, 1),
                                      specular_f0=(1, 1, 1), roughness=0.0)])
    vertices, triangles = [], []
    for x0 in (-1.0, -0.5, 0.0):
        vertices += [(x0, -1, 0), (x0 + 0.5, -1, 0), (x0 + 0.5, 1, 0), (x0, 1, 0)]
        triangles += [(len(vertices) - 4, len(vertices) - 3, len(vertices) - 2),
                      (len(vertices) - 4, len(vertices) - 2, len(vertices) - 1)]
    lights = Lights(point_position=[(0, 0, 3)], point_intensity=[(5, 5, 5)], point_radius=[0.0],
                    point_direction=[(0, 0, -1)], point_cos_half=[-1.0], point_spot_smooth=[0.0])
    camera = Camera(look_down(2.0), orthographic(8, 6, 2.0, 0.01, 10), 8, 6, orthographic=True, clip_start=0.01,
                    clip_end=10)
    return Scene(np.array(vertices, float), np.array(triangles), materials, lights, camera,
                 triangle_material=[0, 0, 1, 1, 2, 2], world_color=SKY)


@pytest.mark.parametrize("emission_samples", [0, 4])
def test_emission_and_environment_are_what_the_camera_sees_directly(emission_samples):
    """As Cycles': the emitter and the sky seen by camera rays, not the sky in the mirror;
    both are shares of VPL Direct, from the same rays (the emission stage's, or the
    primary rays' when it does not run), and asking for them changes no other pass."""
    settings = replace(SETTINGS, aa_samples=2, emission_samples=emission_samples, max_bounces=0, pixel_filter="BOX",
                       filter_width=1.0)
    passes = render(strips(), settings, data_passes=(EMISSION, ENVIRONMENT))
    emission, environment = passes[EMISSION], passes[ENVIRONMENT]
    assert emission.shape == environment.shape == (6, 8, 3)
    # Pixel columns: 0-1 diffuse, 2-3 emitter, 4-5 mirror, 6-7 sky.
    np.testing.assert_array_equal(emission[:, 2:4], np.broadcast_to(np.float32(GLOW), (6, 2, 3)))
    np.testing.assert_array_equal(emission[:, [0, 1, 4, 5, 6, 7]], 0.0)
    np.testing.assert_array_equal(environment[:, 6:], np.broadcast_to(np.float32(SKY), (6, 2, 3)))
    np.testing.assert_array_equal(environment[:, :6], 0.0)
    direct = passes[DIRECT][..., :3]
    np.testing.assert_allclose(direct[:, 2:4], emission[:, 2:4], rtol=1e-6)
    np.testing.assert_allclose(direct[:, 6:], environment[:, 6:], rtol=1e-6)
    assert np.all(direct[:, 4:6] > 0.9 * np.float32(SKY))   # the mirror shows the sky, as Cycles' Glossy
    plain = render(strips(), settings)
    for name in plain:
        np.testing.assert_array_equal(plain[name], passes[name], err_msg=name)


def test_emission_environment_and_denoising_data_follow_the_automatic_rounds():
    """With Automatic Samples each round adds to them as to VPL Direct: still its shares."""
    settings = replace(SETTINGS, auto_samples=True, time_limit=0.0, noise_threshold=0.5, max_bounces=0,
                       pixel_filter="BOX", filter_width=1.0)
    passes = render(strips(), settings, data_passes=(EMISSION, ENVIRONMENT, *DENOISING_PASSES))
    np.testing.assert_allclose(passes["Denoising Albedo"][:, :2], 0.5, rtol=1e-6)
    np.testing.assert_allclose(passes["Denoising Depth"][:, :6], 2.0 - 0.01, rtol=1e-5)
    np.testing.assert_allclose(passes[EMISSION][:, 2:4], np.broadcast_to(GLOW, (6, 2, 3)), rtol=1e-6)
    np.testing.assert_allclose(passes[ENVIRONMENT][:, 6:], np.broadcast_to(SKY, (6, 2, 3)), rtol=1e-6)
    np.testing.assert_allclose(passes[DIRECT][:, 2:4, :3], passes[EMISSION][:, 2:4], rtol=1e-6)


def test_denoising_data_follows_the_mirror():
    """Cycles' denoising features: the diffuse strip's albedo and normal (camera space, z
    forward), the emitter's radiance without a normal, the sky seen directly and in the
    mirror (which passes its features on), the ray lengths from the near plane."""
    settings = replace(SETTINGS, aa_samples=2, max_bounces=0, pixel_filter="BOX", filter_width=1.0)
    passes = render(strips(), settings, data_passes=DENOISING_PASSES)
    albedo, normal, depth = (passes[name] for name in ("Denoising Albedo", "Denoising Normal", "Denoising Depth"))
    np.testing.assert_allclose(albedo[:, :2], 0.5, rtol=1e-6)
    np.testing.assert_allclose(albedo[:, 2:4], np.broadcast_to(GLOW, (6, 2, 3)), rtol=1e-6)
    np.testing.assert_allclose(albedo[:, 4:], np.broadcast_to(SKY, (6, 4, 3)), rtol=1e-6)
    np.testing.assert_allclose(normal[:, :2], np.broadcast_to((0, 0, -1), (6, 2, 3)), atol=1e-6)
    np.testing.assert_array_equal(normal[:, 2:], 0.0)
    np.testing.assert_allclose(depth[:, :6, 0], 2.0 - 0.01, rtol=1e-5)
    np.testing.assert_array_equal(depth[:, 6:], 0.0)
