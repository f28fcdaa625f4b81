"""VPL rejection sampling and Metropolis Instant Radiosity (distribute/rejection.py,
distribute/metropolis.py, distribute/contribution.py).

Both must be unbiased with respect to light tracing with the same clamp: averaged over
seeds, their VPL Global pass equals light tracing's (a reference from many more light
paths) within the statistical error. The scene is two rooms joined by a slit in the
dividing wall; the light is in one room, the camera looks into the other.
"""
from dataclasses import replace

import numpy as np
import pytest

from vpl_engine import Camera, Lights, Materials, Scene, Settings, render
from vpl_engine.accel import Accel
from vpl_engine.distribute import make_vpls
from vpl_engine.distribute.contribution import (RELATIVE_FLOOR, camera_points, image_contributions, luminance,
                                                relative_weights, run_pilot)
from vpl_engine.direct import direct_lighting
from vpl_engine.gather import Connections, gather
from vpl_engine.distribute.light_tracing import light_tracing_vpls
from vpl_engine.distribute.rejection import acceptance_probability, equal_share_target, rejection_vpls
from vpl_engine.lights import LightSampler

from test_camera import look_at, perspective

GLOBAL = "VPL Global"


def rect(origin, e1, e2):
    o, a, b = (np.asarray(x, np.float64) for x in (origin, e1, e2))
    return [o, o + a, o + a + b, o + b]


def two_rooms(pixels=16, slit=0.3):
    """Rooms [-2, 0] x [0, 1]^2 (a point light under its ceiling) and [0, 2] x [0, 1]^2
    (the camera, looking away from the wall), joined by a full-height slit of width
    `slit` in the wall x = 0."""
    half = 0.5 - slit / 2
    quads = [rect((-2, 0, 0), (4, 0, 0), (0, 1, 0)), rect((-2, 0, 1), (4, 0, 0), (0, 1, 0)),
             rect((-2, 0, 0), (4, 0, 0), (0, 0, 1)), rect((-2, 1, 0), (4, 0, 0), (0, 0, 1)),
             rect((-2, 0, 0), (0, 1, 0), (0, 0, 1)), rect((2, 0, 0), (0, 1, 0), (0, 0, 1)),
             rect((0, 0, 0), (0, half, 0), (0, 0, 1)), rect((0, 1 - half, 0), (0, half, 0), (0, 0, 1))]
    vertices = np.concatenate(quads)
    triangles = [(4 * q + a, 4 * q + b, 4 * q + c) for q in range(len(quads)) for a, b, c in ((0, 1, 2), (0, 2, 3))]
    wall = dict(name="wall", diffuse=(0.7, 0.7, 0.7), specular_tint=(0, 0, 0))
    light = Lights(point_position=[(-1.0, 0.5, 0.8)], point_intensity=[(5.0,) * 3], point_radius=[0.0],
                   point_direction=[(0, 0, -1)], point_cos_half=[-1.0], point_spot_smooth=[0.0])
    camera = Camera(look_at((0.4, 0.5, 0.5), (2.0, 0.5, 0.4)), perspective(pixels, pixels, 1.4, 0.01, 100),
                    pixels, pixels, clip_start=0.01, clip_end=100)
    return Scene(vertices, np.array(triangles), Materials.build([wall]), light, camera)


def settings(**kw):
    base = dict(distribution="LIGHT_TRACING", use_local=False, local_clamp=0.0, num_vpls=192, vpl_passes=2, aa_samples=1, max_bounces=3, camera_points=64, metropolis_tries=2,
                threads=2)
    return Settings(auto_samples=False, **dict(base, **kw))


def regions(image):
    """Means of the whole image and of its halves (top, bottom, left, right)."""
    g = image[..., :3].astype(np.float64)
    h, w = g.shape[0] // 2, g.shape[1] // 2
    return np.array([g.mean(), g[:h].mean(), g[h:].mean(), g[:, :w].mean(), g[:, w:].mean()])


@pytest.fixture(scope="module")
def scene():
    return two_rooms()


@pytest.fixture(scope="module")
def reference(scene):
    """Light tracing's Global pass region means from many light paths: (mean, standard error)."""
    runs = np.array([regions(render(scene, settings(num_vpls=6000, vpl_passes=1, seed=1000 + s))[GLOBAL])
                     for s in range(4)])
    return runs.mean(axis=0), runs.std(axis=0, ddof=1) / np.sqrt(len(runs))


def test_equal_share_target_analytic():
    # Equal contributions c: Phi_v = c accepts every candidate.
    eps = 0.05
    target = equal_share_target(np.full(10, 2.0), eps)
    assert target == pytest.approx(2.0)
    assert np.all(acceptance_probability(np.full(10, 2.0), target, eps) == 1)
    # A share q of candidates with contribution C, the rest 0: Phi_v = q C / (q + (1-q) eps),
    # so the useful ones are always kept, the others with probability eps.
    q, c = 0.1, 3.0
    phi = np.where(np.arange(1000) < 100, c, 0.0)
    target = equal_share_target(phi, eps)
    assert target == pytest.approx(q * c / (q + (1 - q) * eps), rel=1e-9)
    assert acceptance_probability(phi, target, eps).mean() == pytest.approx(q + (1 - q) * eps)
    assert equal_share_target(np.zeros(5), eps) == 0


def test_rejection_with_zero_target_is_light_tracing(scene):
    s = settings(num_vpls=300, seed=3)
    with Accel(scene.vertices, scene.triangles, 2) as accel:
        lights = LightSampler(scene)
        for k in range(s.vpl_passes):
            traced = light_tracing_vpls(scene, accel, lights, s, k)
            stats = {}
            rejected = rejection_vpls(scene, accel, lights, s, k, stats, target=0.0)
            assert len(traced) > 100 and stats["acceptance_rate"] == 1
            for name, value in traced.to_dict().items():
                np.testing.assert_array_equal(rejected.to_dict()[name], value, err_msg=name)


@pytest.mark.parametrize("distribution", ["REJECTION", "METROPOLIS"])
def test_unbiased_against_light_tracing(scene, reference, distribution):
    runs = np.array([regions(render(scene, settings(distribution=distribution, seed=seed))[GLOBAL])
                     for seed in range(12)])
    mean, ref_mean = runs.mean(axis=0), reference[0]
    error = np.sqrt(runs.var(axis=0, ddof=1) / len(runs) + reference[1] ** 2)
    assert np.all(np.abs(mean - ref_mean) < 3 * error), (mean, ref_mean, error)
    # The test has power: the standard error is a few percent of the value.
    assert np.all(error < 0.06 * ref_mean)


def test_rejection_thins_the_same_light_paths_without_bias(scene):
    """Paired: rejection's candidates are the light paths light tracing traces with the same
    seed and path count, so per seed the two differ only by the accept / reweight noise,
    whose mean is zero (a far stronger test than the unpaired one)."""
    ratios = []
    for seed in range(12):
        rejection = render(scene, settings(distribution="REJECTION", vpl_passes=1, seed=seed))
        rejected = rejection[GLOBAL]
        traced = render(scene, settings(num_vpls=rejection.report.distribution["paths"], vpl_passes=1, seed=seed))[GLOBAL]
        ratios.append(regions(rejected) / regions(traced))
    ratios = np.array(ratios)
    error = ratios.std(axis=0, ddof=1) / np.sqrt(len(ratios))
    assert np.all(np.abs(ratios.mean(axis=0) - 1) < 3 * error) and np.all(error < 0.02), (ratios.mean(axis=0), error)


@pytest.mark.parametrize("relative", [False, True])
def test_metropolis_vpls_contribute_equally(scene, relative):
    """Off, absolute contributions: every VPL brings the same Phi (the root of its summed
    squared pixel contributions) to the image. On, the same holds for the contributions
    weighted by the camera points' brightness."""
    s = settings(num_vpls=400, vpl_passes=1, camera_points=256, seed=5, relative_contributions=relative)
    with Accel(scene.vertices, scene.triangles, 2) as accel:
        lights = LightSampler(scene)
        stats = {}
        chain = make_vpls(scene, accel, lights, replace(s, distribution="METROPOLIS"), 0, stats)
        traced = make_vpls(scene, accel, lights, s, 0)
        # On the chain's own camera points every VPL brings b/N times f_d without its floor
        # over f_d: at most b/N, and b/N where the floor is negligible.
        points = run_pilot(scene, accel, lights, s, camera_points(scene, accel, s), 0).points
        own = image_contributions(accel, chain, points, s, scene.radius, 0)
        share = own * len(chain) / stats["b"]
        assert np.all(share <= 1 + 1e-5) and np.median(share) > 0.95
        if relative:
            return
        # On independent camera points they are equal up to the noise of the estimate
        # (a root of a sum of squares over 256 points: cv 0.32 here), unlike light tracing's.
        other = camera_points(scene, accel, replace(s, camera_points=4096, seed=99))
        cv = [np.std(c) / np.mean(c) for c in (image_contributions(accel, v, other, s, scene.radius, 0)
                                                for v in (chain, traced))]
    assert cv[0] < 0.4 and cv[0] < 0.1 * cv[1], cv


def test_relative_weights_favour_dim_points(scene):
    """The relative contributions weigh a camera point by the inverse of its brightness C,
    mean(C) / (C + RELATIVE_FLOOR mean(C)): the pilot's weights agree with those of an
    independent estimate of C (more light paths, more direct samples) up to its noise."""
    s = settings(num_vpls=400, camera_points=256)
    with Accel(scene.vertices, scene.triangles, 2) as accel:
        lights = LightSampler(scene)
        points = camera_points(scene, accel, s)
        pilot = light_tracing_vpls(scene, accel, lights, replace(s, vpl_passes=1), 0)
        weights = relative_weights(scene, accel, lights, s, points, pilot, 1, 0)
        many = light_tracing_vpls(scene, accel, lights, replace(s, vpl_passes=1, num_vpls=8000, seed=3), 0)
        u = np.random.default_rng(4).random((6 * 16, len(points.surface)))
        brightness = luminance(gather(accel, many, points.surface, Connections.of(s, scene.radius, 0), scene.radius, 0)
                               + direct_lighting(accel, lights, points.surface, lambda d: u[d], 16, 1e-4))
    expected = brightness.mean() / (brightness + RELATIVE_FLOOR * brightness.mean())
    error = np.abs(weights / expected - 1)
    print(np.median(error), np.quantile(error, 0.9), expected.min(), expected.max())
    assert np.median(error) < 0.1 and np.quantile(error, 0.9) < 0.3


@pytest.mark.parametrize("distribution", ["REJECTION", "METROPOLIS"])
def test_stats_are_reported(scene, distribution):
    texts = []
    report = render(scene, settings(distribution=distribution, seed=1),
                    progress=lambda f, text, partial: texts.append(text)).report
    stats = report.distribution
    assert stats["passes"] == 2 and stats["vpls"] == report.vpls_total
    assert 0.5 < stats["useful_fraction"] <= 1
    if distribution == "REJECTION":
        assert 0 < stats["acceptance_rate"] < 1 and stats["candidates"] > stats["accepted"] == stats["vpls"]
        assert any("% accepted" in t and "% useful" in t for t in texts)
    else:
        assert 0 < stats["acceptance_ratio"] < 1 and stats["b"] > 0
        assert any("moves accepted" in t and "b " in t for t in texts)


@pytest.mark.parametrize("distribution", ["REJECTION", "METROPOLIS"])
def test_deterministic_over_threads_and_borders(distribution):
    scene = two_rooms(pixels=16)
    s = settings(distribution=distribution, num_vpls=64, vpl_passes=1, seed=4)
    full_result = render(scene, s)
    full = full_result[GLOBAL]
    np.testing.assert_array_equal(render(scene, replace(s, threads=1))[GLOBAL], full)
    # A border render places the same VPLs (the camera points cover the full frame).
    scene.camera = replace(scene.camera, window=(3, 5, 12, 14))
    border_result = render(scene, s)
    border = border_result[GLOBAL]
    for name, value in full_result.report.vpl_set.to_dict().items():
        np.testing.assert_array_equal(border_result.report.vpl_set.to_dict()[name], value, err_msg=name)
    np.testing.assert_allclose(border, full[5:14, 3:12], rtol=1e-6)


@pytest.mark.parametrize("distribution", ["REJECTION", "METROPOLIS"])
def test_shared_pilot_changes_nothing(scene, distribution):
    """The pilot a render keeps over its passes gives the VPLs each pass makes on its own."""
    s = settings(distribution=distribution, vpl_passes=3)
    with Accel(scene.vertices, scene.triangles, 2) as accel:
        lights = LightSampler(scene)
        shared = {}
        for k in range(s.vpl_passes):
            kept, alone = make_vpls(scene, accel, lights, s, k, cache=shared), make_vpls(scene, accel, lights, s, k)
            assert np.array_equal(kept.power, alone.power) and np.array_equal(kept.position, alone.position)
        assert "pilot" in shared
