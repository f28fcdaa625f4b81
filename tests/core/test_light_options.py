"""Sphere lights with Cycles' Soft Falloff, points inside a sphere light, lights hidden
from the camera, and shadow rays to mesh emitters at grazing angles: analytic values and
the consistency of next-event estimation, emission along rays (MIS) and light tracing."""
import numpy as np
import pytest

from vpl_engine import Lights, render
from vpl_engine.accel import Accel
from vpl_engine.direct import direct_lighting
from vpl_engine.lights import LightSampler
from vpl_engine.surface import interaction, ray_offset

from test_direct import DIRECT, RHO, WHITE, down_camera, floor, make_scene, quad, settings

I, R = 10.0, 0.5


def sphere_light(height, soft, visible_camera=True, cos_half=-1.0):
    return Lights(point_position=[(0, 0, height)], point_intensity=[(I, I, I)], point_radius=[R],
                  point_direction=[(0, 0, -1)], point_cos_half=[cos_half], point_spot_smooth=[0.0],
                  point_soft_falloff=[soft], point_visible_camera=[visible_camera])


def floor_points(scene, xy):
    """Surface points of the floor at (x, y), seen from straight above."""
    n = len(xy)
    origins = np.c_[xy, np.full(n, 5.0)]
    directions = np.broadcast_to([0.0, 0.0, -1.0], (n, 3))
    with Accel(scene.vertices, scene.triangles) as accel:
        hits = accel.intersect(origins, directions)
    assert np.all(hits.prim >= 0)
    return interaction(scene, hits, origins, directions)


def reflected(scene, points, strategy, n_samples=64, seed=0):
    rng = np.random.default_rng(seed)
    u = rng.random((len(points), 6 * n_samples))
    with Accel(scene.vertices, scene.triangles) as accel:
        return direct_lighting(accel, LightSampler(scene), points, lambda dim: u[:, dim], n_samples,
                               ray_offset(scene.radius), strategy)


def soft_irradiance(x, y, h):
    """Irradiance on the floor under a soft light: the cone of its facing disk, fully
    above the horizon here, gives I cos / (d^2 + r^2) exactly."""
    d2 = x * x + y * y + h * h
    return I * (h / np.sqrt(d2)) / (d2 + R * R)


@pytest.mark.parametrize("strategy", ["light", "bsdf", "mis"])
def test_soft_falloff_irradiance(strategy):
    h = 1.0
    scene = make_scene(down_camera(3.0, 2.0, 4), [floor()], lights=sphere_light(h, soft=True))
    xy = np.repeat([[0.0, 0.0], [0.3, 0.1], [0.6, -0.4]], 1500, axis=0)
    points = floor_points(scene, xy)
    # BSDF sampling finds the light's small cone rarely: more samples.
    radiance = reflected(scene, points, strategy, n_samples=64 if strategy == "bsdf" else 8)[:, 0]
    radiance = radiance.reshape(3, -1).mean(axis=1)
    expected = RHO / np.pi * soft_irradiance(xy[::1500, 0], xy[::1500, 1], h)
    np.testing.assert_allclose(radiance, expected, rtol=0.02)


@pytest.mark.parametrize("strategy", ["light", "bsdf", "mis"])
def test_point_inside_a_sphere_light_sees_its_radiance_everywhere(strategy):
    """The floor cuts the sphere: inside, every direction of the hemisphere meets the
    sphere's surface of radiance I / (pi r^2) (Cycles), so E = I / r^2."""
    scene = make_scene(down_camera(3.0, 2.0, 4), [floor()], lights=sphere_light(0.2, soft=False))
    points = floor_points(scene, np.zeros((2000, 2)) + [0.1, 0.05])
    radiance = reflected(scene, points, strategy, n_samples=4)[:, 0].mean()
    assert radiance == pytest.approx(RHO / np.pi * I / R ** 2, rel=0.02)


@pytest.mark.parametrize("soft, height", [(True, 1.0), (True, 0.2), (False, 0.2), (False, 1.0)])
def test_pdf_and_emission_agree_with_sample_direct(soft, height):
    scene = make_scene(down_camera(3.0, 2.0, 4), [floor()], lights=sphere_light(height, soft))
    sampler = LightSampler(scene)
    rng = np.random.default_rng(3)
    n = 20000
    position = np.c_[rng.uniform(-0.6, 0.6, (n, 2)), np.zeros(n)]
    normal = np.broadcast_to([0.0, 0.0, 1.0], (n, 3))
    ls = sampler.sample_direct(position, normal, rng.random((n, 3)))
    ok = ls.pdf_w > 0
    assert ok.mean() > 0.99
    with Accel(scene.vertices, scene.triangles) as accel:
        hits = accel.intersect(position + normal * ray_offset(scene.radius), ls.wi)
    found = sampler.emitted(position, ls.wi, hits)
    weighted = sampler.emitted(position, ls.wi, hits, mis_pdf=ls.pdf_w, mis_normal=normal)
    le = ls.radiance_over_pdf * ls.pdf_w[:, None]
    up = ok & (ls.wi[:, 2] > 0)
    np.testing.assert_allclose(found[up], le[up], rtol=1e-6)
    np.testing.assert_allclose(weighted[up], 0.5 * le[up], rtol=1e-6)
    # The sampled point lies where the ray meets the light.
    if soft:
        hit = position + ls.wi * ls.distance[:, None]
        np.testing.assert_allclose(np.sum((hit - [0, 0, height]) * (position - [0, 0, height]), axis=1), 0, atol=1e-7)
        assert np.all(np.linalg.norm(hit - [0, 0, height], axis=1) <= R * (1 + 1e-9))
    else:
        hit = position + ls.wi * ls.distance[:, None]
        np.testing.assert_allclose(np.linalg.norm(hit - [0, 0, height], axis=1), R, rtol=1e-7)


def test_light_tracing_flux_of_a_soft_light():
    """Paths from a soft light, weighted by first_hit_factor at their first hit, deliver
    the irradiance of next-event estimation: flux through a disk of the floor."""
    h, disk = 0.3, 1.2
    scene = make_scene(down_camera(3.0, 2.0, 4), [floor()], lights=sphere_light(h, soft=True))
    sampler = LightSampler(scene)
    n = 400_000
    es = sampler.sample_emission(np.random.default_rng(4).random((n, 6)))
    down = es.direction[:, 2] < 0
    t = -es.origin[:, 2] / np.where(down, es.direction[:, 2], -1.0)
    hit = es.origin + es.direction * t[:, None]
    inside = down & (np.hypot(hit[:, 0], hit[:, 1]) < disk)
    rows = np.flatnonzero(inside)
    flux = np.sum(es.weight[rows, 0] * es.first_hit_factor(rows, hit[rows])) / n
    rho = np.linspace(0, disk, 20001)
    expected = np.trapz(soft_irradiance(rho, 0.0, h) * 2 * np.pi * rho, rho)
    assert flux == pytest.approx(expected, rel=0.01)
    # Without the factor the light would be the brighter, unsoftened point.
    assert np.sum(es.weight[rows, 0]) / n > 1.1 * expected


def test_first_hit_factor_is_one_for_other_emitters():
    scene = make_scene(down_camera(3.0, 2.0, 4), [floor()], lights=sphere_light(1.0, soft=False))
    es = LightSampler(scene).sample_emission(np.random.default_rng(5).random((100, 6)))
    np.testing.assert_array_equal(es.first_hit_factor(np.arange(100), np.zeros((100, 3))), 1.0)


@pytest.mark.parametrize("soft", [True, False])
def test_lights_hidden_from_the_camera(soft):
    """Primary rays look straight at a sphere light and an area light (facing the camera):
    hidden lights vanish from the image but still light the floor."""
    area = dict(area_center=[(0.5, 0, 1)], area_u=[(0.2, 0, 0)], area_v=[(0, 0.2, 0)], area_normal=[(0, 0, 1)],
                area_radiance=[(5, 5, 5)])
    images = {}
    for visible in (True, False):
        lights = sphere_light(1.0, soft, visible_camera=visible)
        lights = Lights(**{k: getattr(lights, k) for k in ("point_position", "point_intensity", "point_radius",
                                                           "point_direction", "point_cos_half", "point_spot_smooth",
                                                           "point_soft_falloff", "point_visible_camera")},
                        area_visible_camera=[visible], **area)
        scene = make_scene(down_camera(3.0, 2.0, 16), [floor()], lights=lights)
        images[visible] = render(scene, settings(aa_samples=16))[DIRECT][..., 0]
    light_pixels = images[True] > 2.0
    assert light_pixels.sum() > 8
    assert np.all(images[False][light_pixels] < 2.0)
    # The floor away from the lights is lit the same (hidden lights still emit).
    floor_pixels = images[True] < 0.5
    np.testing.assert_allclose(images[False][floor_pixels].mean(), images[True][floor_pixels].mean(), rtol=0.02)


def test_grazing_shadow_rays_reach_a_mesh_emitter():
    """A ceiling 1 cm above an emissive quad (both sides emit): points of the ceiling
    beside the quad see it at grazing angles. Light sampling must find the radiance of
    the form factor there (an end offset along the ray alone made the emitter its own
    occluder and the ceiling black)."""
    lamp = dict(name="lamp", diffuse=(0, 0, 0), specular_tint=(0, 0, 0), emission=(10.0, 10.0, 10.0))
    ceiling = quad((0, 0, 1.0), (2, 0, 0), (0, -2, 0)), 0          # normal facing down
    emitter = quad((0, 0, 0.99), (0.25, 0, 0), (0, 0.25, 0)), 1
    scene = make_scene(down_camera(3.0, 2.0, 4), [ceiling, emitter], materials=(WHITE, lamp))
    n = 6000
    xy = np.repeat([[0.0, 0.3], [0.0, 0.4]], n // 2, axis=0)
    origins = np.c_[xy, np.zeros(n)]
    directions = np.broadcast_to([0.0, 0.0, 1.0], (n, 3))
    with Accel(scene.vertices, scene.triangles) as accel:
        hits = accel.intersect(origins, directions)
    points = interaction(scene, hits, origins, directions)
    # Reference: L rho / pi * integral of h^2 / d^4 over the quad (midpoint rule).
    h, m = 0.01, 2000
    s = (np.arange(m) + 0.5) / m * 0.5 - 0.25
    qx, qy = np.meshgrid(s, s)
    expected = [RHO / np.pi * 10.0 * np.sum(h * h / (qx ** 2 + (qy - y) ** 2 + h * h) ** 2) * (0.5 / m) ** 2
                for y in (0.3, 0.4)]
    for strategy in ("light", "mis"):
        radiance = reflected(scene, points, strategy, n_samples=16)[:, 0].reshape(2, -1).mean(axis=1)
        np.testing.assert_allclose(radiance, expected, rtol=0.05)
