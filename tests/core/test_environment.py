"""The world as a lat-long map: its sampling against its own pdf, direct light on a
plane against the exact integral of the map, MIS against BSDF sampling alone on a sharp
sun, camera rays against the map, and light paths carrying its flux."""
import numpy as np
import pytest

from vpl_engine import Camera, Lights, Materials, Scene, render
from vpl_engine.accel import Accel
from vpl_engine.bsdf import params_at
from vpl_engine.direct import direct_lighting
from vpl_engine.environment import Environment
from vpl_engine.lights import LightSampler
from vpl_engine.surface import SurfacePoints, ray_offset

from test_camera import look_at, perspective
from test_direct import DIRECT, RHO, WHITE, down_camera, floor, settings

SUN_DIRECTION = np.array([0.5, 0.3, 0.81])


def sky_map(height=32, sun_radiance=0.0, sun_rows=1):
    """A blue sky brightening to the zenith over a brown ground, and optionally a sun of
    sun_rows x sun_rows pixels around SUN_DIRECTION."""
    theta = (np.arange(height) + 0.5) / height * np.pi
    cos = np.cos(theta)[:, None, None]
    sky = np.array([0.3, 0.5, 1.0]) * (0.2 + 0.8 * np.maximum(cos, 0))
    ground = np.array([0.3, 0.2, 0.1]) * np.ones_like(cos)
    radiance = np.broadcast_to(np.where(cos > 0, sky, ground), (height, 2 * height, 3)).copy()
    if sun_radiance:
        env = Environment(radiance)
        row, col = env.pixel_of((SUN_DIRECTION / np.linalg.norm(SUN_DIRECTION))[None])
        radiance[row[0]:row[0] + sun_rows, col[0]:col[0] + sun_rows] = sun_radiance
    return radiance


def irradiance_up(env):
    """Exact irradiance (3,) on an upward plane from a piecewise-constant map: each pixel
    adds its radiance times int cos dw = dphi (sin^2 theta1 - sin^2 theta0) / 2 over its
    part above the horizon."""
    h, w = env.height, env.width
    theta = np.pi * np.arange(h + 1) / h
    upper = np.minimum(theta, np.pi / 2)
    row_factor = (2 * np.pi / w) * 0.5 * (np.sin(upper[1:]) ** 2 - np.sin(upper[:-1]) ** 2)
    return np.einsum("hwc,h->c", env.radiance, row_factor)


def floor_scene(env, camera=None):
    (verts, tris), _ = floor()
    return Scene(np.array(verts), np.array(tris), Materials.build([WHITE]), Lights(),
                 camera or down_camera(1.0, 2.0, 16), world=env)


def test_sampling_follows_its_pdf_and_the_map():
    rng = np.random.default_rng(3)
    radiance = rng.random((12, 24, 3)) ** 4
    radiance[2, 5] = 40.0
    env = Environment(radiance)
    d, pdf = env.sample(*rng.random((2, 200_000)))
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(pdf, env.pdf(d), rtol=1e-12)
    # Each pixel is hit in proportion to its mean radiance x solid angle.
    row, col = env.pixel_of(d)
    share = np.bincount(row * env.width + col, minlength=env.height * env.width) / len(d)
    expected = (radiance.mean(axis=2) * env.solid_angle).ravel() / (radiance.mean(axis=2) * env.solid_angle).sum()
    np.testing.assert_allclose(share, expected, atol=4 * np.sqrt(expected.max() / len(d)))
    # The pdf, constant in each pixel, integrates to 1 over the sphere.
    assert np.sum(env.pixel_pdf * env.solid_angle) == pytest.approx(1.0, rel=1e-12)
    assert env.solid_angle.sum() == pytest.approx(4 * np.pi, rel=1e-12)
    # Directions land in the pixel they are looked up in: column 0 looks along -X, row 0 up.
    assert env.pixel_of(np.array([[-1.0, 0, 0], [0, 1.0, 0], [1.0, 0, 0], [0, 0, 1.0]]))[1].tolist() == [0, 6, 12, 12]
    assert env.pixel_of(np.array([[0, 0, 1.0], [0, 0, -1.0]]))[0].tolist() == [0, 11]


@pytest.mark.parametrize("sun", [0.0, 200.0])
def test_direct_light_from_a_map_matches_its_exact_integral(sun):
    env = Environment(sky_map(sun_radiance=sun))
    image = render(floor_scene(env), settings(aa_samples=32, direct_samples=2))[DIRECT]
    expected = RHO / np.pi * irradiance_up(env)
    # The sun's pixel is ~25% of the light: 1% noise at these samples (unbiased over seeds).
    np.testing.assert_allclose(image[..., :3].mean(axis=(0, 1)), expected, rtol=0.02 if sun else 0.01)


def _direct_estimates(env, strategy, n=4000, seed=5):
    scene = floor_scene(env)
    position = np.zeros((n, 3))
    up = np.broadcast_to([0.0, 0.0, 1.0], (n, 3))
    wo = np.broadcast_to([0.0, 0.0, 1.0], (n, 3))
    points = SurfacePoints(position, up, up, wo, params_at(scene.materials, np.zeros(n, np.int32), np.zeros((n, 2))),
                           np.zeros(n, np.int32), np.full(n, -1, np.int64), np.ones((n, 3)))
    u = np.random.default_rng(seed).random((6, n))
    with Accel(scene.vertices, scene.triangles) as accel:
        return direct_lighting(accel, LightSampler(scene), points, lambda dim: u[dim], 1, ray_offset(scene.radius),
                               strategy)


def test_next_event_estimation_with_mis_beats_bsdf_sampling_on_a_sharp_sun():
    """A sun of one pixel (0.5 degrees across at 256 rows) carrying most of the light."""
    env = Environment(sky_map(height=256, sun_radiance=5e4))
    expected = RHO / np.pi * irradiance_up(env)
    errors = {}
    for strategy in ("mis", "bsdf"):
        value = _direct_estimates(env, strategy)
        if strategy == "mis":
            mean, se = value.mean(axis=0), value.std(axis=0) / np.sqrt(len(value))
            assert np.all(np.abs(mean - expected) < 5 * se), mean / expected
        # (BSDF sampling is unbiased too, but 4000 cosine directions rarely find the sun.)
        # The relative MSE of estimates from 16 samples each (a pixel's worth).
        estimates = value.reshape(-1, 16, 3).mean(axis=1)
        errors[strategy] = np.mean((estimates - expected) ** 2 / expected ** 2)
    assert errors["mis"] * 5 < errors["bsdf"], errors


def test_camera_rays_see_the_map_and_its_camera_version():
    lighting = sky_map()
    seen = np.full_like(lighting, 0.25)
    up = Camera(look_at((0, 0, 1), (0, 0, 5), up=(0, 1, 0)), perspective(8, 8, 1.0), 8, 8)
    image = render(floor_scene(Environment(lighting, seen), up), settings())[DIRECT]
    np.testing.assert_array_equal(image[..., :3], 0.25)
    # The floor is lit by the lighting map, not the camera's.
    lit = render(floor_scene(Environment(lighting, seen)), settings(aa_samples=16))[DIRECT]
    np.testing.assert_allclose(lit[..., :3].mean(axis=(0, 1)), RHO / np.pi * irradiance_up(Environment(lighting)),
                               rtol=0.01)
    # Without a camera version, camera rays look the map up pixel by pixel.
    env = Environment(lighting)
    sky = render(floor_scene(env, up), settings(aa_samples=1, emission_samples=0, pixel_filter="BOX"))[DIRECT]
    assert sky[..., :3].min() > 0 and np.all(np.isin(sky[..., 2], lighting[..., 2].astype(np.float32)))


def test_light_paths_carry_the_flux_of_the_map():
    env = Environment(sky_map(sun_radiance=300.0))
    sampler = LightSampler(floor_scene(env))
    es = sampler.sample_emission(np.random.default_rng(11).random((400_000, 6)))
    R = floor_scene(env).radius
    np.testing.assert_allclose(sampler.total_power, np.pi * R * R * env.integral, rtol=1e-9)
    np.testing.assert_allclose(es.weight.mean(axis=0), sampler.total_power, rtol=0.01)
    # Light leaves the sky towards the scene: mostly downwards, as the sky is brighter above.
    assert np.mean(es.direction[:, 2] < 0) > 0.7


def test_non_finite_map_pixels_are_black_with_a_warning():
    radiance = sky_map()
    radiance[3, 4] = np.nan
    radiance[5, 6] = -1.0
    scene = floor_scene(Environment(radiance))
    assert any("world radiance map" in w for w in scene.warnings)
    assert np.all(np.isfinite(scene.world.radiance)) and scene.world.radiance.min() >= 0
