"""Cycles' Diffuse / Glossy / Transmission Direct, Indirect and Color passes
(light_passes.py): each estimator's split sums to its unsplit estimate, and the passes
recombine to Combined as Cycles documents."""
from dataclasses import replace

import numpy as np
import pytest

from vpl_engine import Camera, Materials, Scene, Session, Settings, bsdf, resources, sampling
from vpl_engine.direct import direct_lighting
from vpl_engine.distribute import make_vpls
from vpl_engine.gather import Connections, gather
from vpl_engine.light_passes import FILM_BYTES_PER_PIXEL, NO_DELTA, LightFilm
from vpl_engine.local import LocalComponent
from vpl_engine.passes import COMBINED, EMISSION, ENVIRONMENT, LIGHT_CATEGORIES, LIGHT_PASSES
from vpl_engine.pipeline import CameraPaths
from vpl_engine.plan import make_plan
from vpl_engine.surface import ray_offset

from test_camera import look_at, perspective
from test_session import box, grid, room

SETTINGS = Settings(auto_samples=False, distribution="LIGHT_TRACING", aa_samples=2, num_vpls=256, vpl_passes=2,
                    max_bounces=3, clamp=0.1, seed=3, threads=2, local_per_pixel=1)
RECOMBINED = (*LIGHT_PASSES, EMISSION, ENVIRONMENT)


def pane(x, y, z, size):
    """A vertical square facing -y (one surface: light crosses it once)."""
    h = size / 2
    vertices = np.array([[x - h, y, z - h], [x + h, y, z - h], [x + h, y, z + h], [x - h, y, z + h]])
    return vertices, np.array([[0, 1, 2], [0, 2, 3]])


def showroom():
    """room() with a mirror post, a rough glass crate, a smooth glass block, a glossy
    metal floor and an emissive panel behind a rough glass pane."""
    scene = room()
    parts = [(grid(0.0, 12, 2.0), 1), (box((0, 0, 1), (4, 4, 2)), 0), (box((0.3, 0.2, 0.25), (0.5, 0.5, 0.5)), 3),
             (box((-0.8, 0.6, 0.4), (0.2, 0.2, 0.8)), 2), (box((0.6, -0.5, 0.2), (0.3, 0.2, 0.4)), 4),
             (box((-0.3, -0.2, 0.8), (0.3, 0.05, 0.3)), 5), (pane(-0.3, -0.5, 0.8, 0.4), 3)]
    vertices, triangles, material = [], [], []
    for v, t, m in ((v, t, m) for (v, t), m in parts):
        triangles.append(t + sum(len(x) for x in vertices))
        vertices.append(v)
        material += [m] * len(t)
    materials = Materials.build([
        dict(name="White", diffuse=(0.7, 0.7, 0.7)),
        dict(name="Metal", diffuse=(0.2, 0.3, 0.2), specular_f0=(0.6, 0.5, 0.3), roughness=0.3),
        dict(name="Mirror", diffuse=(0.0, 0.0, 0.0), specular_f0=(0.9, 0.9, 0.9), roughness=0.0),
        dict(name="Rough glass", diffuse=(0.0, 0.0, 0.0), specular_tint=(0.0, 0.0, 0.0), transmission=1.0,
             ior=1.45, roughness=0.3, transmission_tint=(0.9, 0.8, 0.7)),
        dict(name="Glass", diffuse=(0.0, 0.0, 0.0), specular_tint=(0.0, 0.0, 0.0), transmission=1.0, ior=1.5,
             roughness=0.0),
        dict(name="Panel", diffuse=(0.5, 0.5, 0.5), emission=(4.0, 3.0, 2.0))])
    camera = Camera(look_at((0.5, -1.5, 0.9), (0.0, 0.0, 0.5)), perspective(24, 16, np.radians(60), 0.05, 50), 24, 16,
                    clip_start=0.05, clip_end=50)
    return Scene(np.concatenate(vertices), np.concatenate(triangles), materials, scene.lights, camera,
                 triangle_material=material)


def render(scene, settings=SETTINGS, data_passes=LIGHT_PASSES + (EMISSION, ENVIRONMENT)):
    with Session(scene) as session:
        return session.render(settings, data_passes=data_passes).passes


def recombined(images):
    total = images[EMISSION] + images[ENVIRONMENT]
    for category in LIGHT_CATEGORIES:
        total = total + (images[f"{category} Direct"] + images[f"{category} Indirect"]) * images[f"{category} Color"]
    return total


@pytest.mark.parametrize("settings, chunk", [(SETTINGS, None), (SETTINGS, 100),
                                             (replace(SETTINGS, use_vsl=True, use_local=False), None),
                                             (replace(SETTINGS, auto_samples=True, noise_threshold=0.5), None)])
def test_the_passes_recombine_to_combined(settings, chunk, monkeypatch):
    if chunk is not None:   # camera rays in several chunks, G-buffers recomputed per VPL pass
        monkeypatch.setattr(resources, "MAX_CAMERA_CHUNK", chunk)
        monkeypatch.setattr(resources, "BYTES_PER_GBUFFER_POINT", 1 << 40)
    images = render(showroom(), settings)
    combined = images[COMBINED][..., :3].astype(np.float64)
    assert combined.mean() > 0.05
    np.testing.assert_allclose(recombined(images), combined, rtol=1e-4, atol=1e-5)
    for category in LIGHT_CATEGORIES:
        assert images[f"{category} Color"].max() > 0.1, category
        assert images[f"{category} Direct"].max() > 0.01, category
        assert images[f"{category} Indirect"].max() > 0.01, category


def test_asking_for_the_light_passes_changes_the_other_passes_only_by_rounding():
    scene = showroom()
    plain = render(scene, data_passes=())
    with_light = render(scene)
    for name in plain:
        np.testing.assert_allclose(with_light[name], plain[name], rtol=1e-5, atol=1e-6, err_msg=name)


@pytest.fixture(scope="module")
def camera_points():
    """(session, accel, lights, G-buffer of AA sample 0 with its delta lobes) of showroom()."""
    scene = showroom()
    with Session(scene) as session:
        accel, lights = session.accel(2), session.lights()
        paths = CameraPaths(scene, SETTINGS, accel, lights, own_emission=True)
        camera = scene.camera
        gbuffer, _ = paths.trace(0, 0, camera.width, 0, camera.width * camera.height, 0, with_direct=False,
                                 light_film=LightFilm(LIGHT_PASSES, camera.width * camera.height))
        yield scene, accel, lights, gbuffer


def test_the_split_direct_light_sums_to_the_direct_light(camera_points):
    scene, accel, lights, gbuffer = camera_points
    # Every category at the camera's points: the test means something.
    kinds = bsdf.any_positive(gbuffer.params.diffuse), bsdf.has_glossy(gbuffer.params), bsdf.has_rough_glass(gbuffer.params)
    assert all(kind.sum() > 10 for kind in kinds) and np.sum(gbuffer.delta_lobe != NO_DELTA) > 10

    def draw():
        return sampling.pixel_rng(SETTINGS.seed, sampling.STREAM_DIRECT, np.arange(len(gbuffer)), 0)
    eps = ray_offset(scene.radius)
    whole = direct_lighting(accel, lights, gbuffer, draw(), 2, eps)
    split = direct_lighting(accel, lights, gbuffer, draw(), 2, eps, split=True)
    assert split.shape == (len(gbuffer), 3, 3)
    np.testing.assert_allclose(split.sum(axis=1), whole, rtol=1e-12, atol=1e-15)
    for category in range(3):
        assert split[:, category].max() > 0.01


@pytest.mark.parametrize("use_vsl", [False, True])
def test_the_split_gather_sums_to_the_gather(camera_points, use_vsl):
    scene, accel, lights, gbuffer = camera_points
    settings = replace(SETTINGS, use_vsl=use_vsl)
    vpls = make_vpls(scene, accel, lights, settings, 0)
    connections = Connections.of(settings, scene.radius, 0)
    whole = gather(accel, vpls, gbuffer, connections, scene.radius, 0)
    split = gather(accel, vpls, gbuffer, connections, scene.radius, 0, split=True)
    assert split.shape == (len(gbuffer), 3, 3)
    # The unsplit gather sums in float32.
    np.testing.assert_allclose(split.sum(axis=1), whole, rtol=1e-5, atol=1e-6)
    for category in range(3):
        assert split[:, category].max() > 0.01
    rough_glass = bsdf.has_rough_glass(gbuffer.params)
    assert np.all(split[~rough_glass, 2] == 0)


def test_the_split_local_component_sums_to_it(camera_points):
    scene, accel, lights, gbuffer = camera_points
    vpls = make_vpls(scene, accel, lights, SETTINGS, 0)
    local = LocalComponent(scene, accel, lights, [vpls], SETTINGS, make_plan(scene, SETTINGS).connections)
    camera = scene.camera
    y, x = np.divmod(gbuffer.pixel, camera.width)
    receives = np.ones(len(gbuffer), bool)
    whole = local.shade(gbuffer, x, y, receives, 0)
    split = local.shade(gbuffer, x, y, receives, 0, split=True)
    assert split.shape == (len(gbuffer), 3, 3)
    np.testing.assert_allclose(split.sum(axis=1), whole, rtol=1e-12, atol=1e-15)
    assert whole.max() > 0.01
    for category in range(3):
        assert split[:, category].max() > 0.001, category


def test_the_memory_plan_counts_the_light_passes_film():
    scene = showroom()
    pixels = scene.camera.width * scene.camera.height
    assert "light passes" not in make_plan(scene, SETTINGS, data_passes=(EMISSION,)).memory.fixed
    part = make_plan(scene, SETTINGS, data_passes=("Glossy Color",)).memory.fixed["light passes"]
    assert part.bytes == pixels * FILM_BYTES_PER_PIXEL
