"""Local component (local.py): local VPLs over jittered tiles and Kollig & Keller
compensation, against a quadrature of the integral they estimate, and through render().

The reference: at a camera point x the local component is

    L_local(x) = int f_x cos_x (1 - w1(G(x, y))) L_refl(y -> x) dw,  y = the hit along w,

with L_refl the light of the VPLs (unclamped, their visibility traced) and of the point
lights reflected at y towards x. `quadrature` integrates it on a midpoint grid over the
cosine-warped hemisphere with the scene's own rays and BSDFs (independent of local.py's
sampling, pdfs and tiles): E[estimate] = quadrature for every pixel.
"""
from dataclasses import replace

import numpy as np
import pytest

import vpl_engine
from vpl_engine import Lights, Settings, bsdf, sampling
from vpl_engine.accel import Accel
from vpl_engine.camera import camera_rays
from vpl_engine.gather import clamp_bound
from vpl_engine.lights import LightSampler
from vpl_engine.local import NEAR_FRACTION, LocalComponent, tile_bands, tile_offset, tile_region
from vpl_engine.plan import make_plan
from vpl_engine.surface import interaction, ray_offset, take_hits
from vpl_engine.vpls import VPLSet

from test_camera import look_down, orthographic
from test_direct import make_scene, point_light, quad

GREY = dict(name="grey", diffuse=(0.5, 0.5, 0.5), specular_tint=(0, 0, 0))
GLOSSY = dict(name="glossy", diffuse=(0.2, 0.2, 0.2), specular_tint=(1, 1, 1), specular_f0=(0.5, 0.5, 0.5),
              roughness=0.4)
SIZE = 16
CLAMP = 0.3


def corner_scene(wall=GREY, floor=GREY, fin=False, light=False):
    """A floor z = 0 (x in [0, 2]) meeting a wall x = 0, seen straight down by an
    orthographic camera over x in [0.02, 0.82]; optionally a fin (y = 0, x < 0.4,
    z < 0.15) casting shadows inside the tiles, and a point light."""
    quads = [(quad((1, 0, 0), (1, 0, 0), (0, 1, 0)), 1), (quad((0, 0, 1), (0, 1, 0), (0, 0, 1)), 0)]
    if fin:
        quads.append((quad((0.2, 0, 0.075), (0.2, 0, 0), (0, 0, 0.075)), 1))
    camera_to_world = look_down(3.0, x=0.42)
    camera = vpl_engine.Camera(camera_to_world, orthographic(SIZE, SIZE, 0.8, 0.01, 100), SIZE, SIZE,
                               orthographic=True, clip_start=0.01, clip_end=100)
    lights = point_light((0.6, -0.3, 0.8), (0.5, 0.5, 0.5)) if light else Lights()
    return make_scene(camera, quads, materials=(dict(wall, name="wall"), dict(floor, name="floor")), lights=lights)


def floor_vpls(scene, positions, power):
    """VPLs of depth 1 on the floor (normal and incoming direction up)."""
    n = len(positions)
    up = np.tile(np.float32([0, 0, 1]), (n, 1))
    params = bsdf.params_at(scene.materials, np.ones(n, int), np.zeros((n, 2)))
    return VPLSet(np.asarray(positions, np.float32), up, up.copy(), np.asarray(power, np.float32), params,
                  np.ones(n, np.int32))


def pixel_gbuffer(scene, accel):
    """G-buffer points at the pixel centres (the floor), with their pixel coordinates."""
    camera = scene.camera
    py, px = np.divmod(np.arange(camera.width * camera.height), camera.width)
    origins, directions, tmax = camera_rays(camera, px + 0.5, py + 0.5)
    hits = accel.intersect(origins, directions, 0.0, tmax)
    assert hits.hit.all()
    return interaction(scene, hits, origins, directions, np.arange(len(px))), px, py


def quadrature(scene, accel, points, vpls, bound, n=96):
    """(N,3) L_local at `points` by the midpoint rule over n x n cosine-warped directions."""
    u1, u2 = np.meshgrid((np.arange(n) + 0.5) / n, (np.arange(n) + 0.5) / n)
    local_dirs = sampling.cosine_hemisphere(u1.ravel(), u2.ravel())
    eps = ray_offset(scene.radius)
    out = np.zeros((len(points), 3))
    for i in range(len(points)):
        x, nx, wo = points.position[i], points.normal[i:i + 1], points.wo[i]
        w = sampling.to_world(local_dirs, np.repeat(nx, len(local_dirs), axis=0))
        hits = accel.intersect(np.repeat([x + eps * nx[0]], len(w), axis=0), w)
        rows = np.flatnonzero(hits.hit)
        y = interaction(scene, take_hits(hits, rows), np.repeat([x], len(rows), axis=0), w[rows])
        d2 = hits.t[rows].astype(np.float64) ** 2
        geometry = np.sum(nx * w[rows], axis=1) * np.sum(y.normal * -w[rows], axis=1) / d2
        residual = np.maximum(0.0, 1.0 - bound / np.maximum(geometry, 1e-300))
        reflected = np.zeros((len(rows), 3))
        sources = [(vpls.position[k], vpls.normal[k], vpls.incoming[k], vpls.power[k], vpls.params.take([k]))
                   for k in range(len(vpls))]
        for position, normal, incoming, power, params in sources:
            to = position - y.position
            dist = np.linalg.norm(to, axis=1)
            wi = to / dist[:, None]
            cos_v = np.maximum(0.0, -wi @ normal)
            f_vpl = bsdf.evaluate(params.take(np.zeros(len(rows), int)), np.tile(normal, (len(rows), 1)),
                                  np.tile(incoming, (len(rows), 1)), -wi)
            visible = ~accel.occluded_between(y.position, y.geo_normal, np.tile(position, (len(rows), 1)),
                                              np.tile(normal, (len(rows), 1)), eps)
            irradiance = power * f_vpl * (np.maximum(0.0, np.sum(y.normal * wi, axis=1)) * cos_v / dist ** 2
                                          * visible)[:, None]
            reflected += bsdf.evaluate(y.params, y.normal, y.wo, wi) * irradiance
        lights = scene.lights
        for position, intensity in zip(lights.point_position, lights.point_intensity):
            to = position - y.position
            dist = np.linalg.norm(to, axis=1)
            wi = to / dist[:, None]
            visible = ~accel.occluded_between(y.position, y.geo_normal, np.tile(position, (len(rows), 1)), None, eps)
            reflected += bsdf.evaluate(y.params, y.normal, y.wo, wi) * intensity * \
                (np.maximum(0.0, np.sum(y.normal * wi, axis=1)) / dist ** 2 * visible)[:, None]
        # int f cos g dw = E_cos[pi f g] for directions drawn with pdf cos / pi.
        f = bsdf.evaluate(points.params.take(np.zeros(len(rows), int) + i), np.repeat(nx, len(rows), axis=0),
                          np.repeat([wo], len(rows), axis=0), w[rows])
        out[i] = np.sum(np.pi * f * residual[:, None] * reflected, axis=0) / len(w)
    return out


def pass_connections(scene, settings):
    """The global passes' connections of a render of `scene` with `settings`."""
    return make_plan(scene, settings).connections


def local_estimates(scene, accel, vpls, settings, batches, points=None):
    """Per-batch local radiance (batches, N, 3) at the pixel-centre G-buffer."""
    gbuffer, px, py = pixel_gbuffer(scene, accel)
    component = LocalComponent(scene, accel, LightSampler(scene), [vpls], settings, pass_connections(scene, settings))
    everyone = np.ones(len(px), bool)
    return np.stack([component.shade(gbuffer, px, py, everyone, b) for b in range(batches)]), gbuffer


def check_unbiased(estimates, reference, sigmas=4.0):
    """Mean over batches against the reference: per image column (the distance from the
    wall) and overall, within `sigmas` standard errors plus 2% for the quadrature."""
    lum = estimates.mean(axis=2).reshape(len(estimates), SIZE, SIZE)
    ref = reference.mean(axis=1).reshape(SIZE, SIZE)
    columns = lum.mean(axis=1)                               # (batches, SIZE)
    mean, error = columns.mean(axis=0), columns.std(axis=0) / np.sqrt(len(lum))
    reached = ref.mean(axis=0) > 0.02 * ref.mean(axis=0).max()
    assert reached.sum() >= 3
    tolerance = sigmas * error + 0.02 * ref.mean(axis=0)
    assert np.all(np.abs(mean - ref.mean(axis=0))[reached] < tolerance[reached]), (mean, ref.mean(axis=0), error)
    total, total_error = lum.mean(axis=(1, 2)), lum.mean(axis=(1, 2)).std() / np.sqrt(len(lum))
    assert abs(total.mean() - ref.mean()) < sigmas * total_error + 0.02 * ref.mean()
    return total.mean() / ref.mean(), total_error / ref.mean()


@pytest.fixture(scope="module")
def accel_of():
    # Keyed by id(scene), with the scene kept alive: a freed scene's id can be reused by
    # the next test's scene, which then got the other scene's accel (a rare failure).
    accels = {}

    def get(scene):
        key = id(scene)
        if key not in accels:
            accels[key] = scene, Accel(scene.vertices, scene.triangles, 2)
        return accels[key][1]
    yield get
    for _, accel in accels.values():
        accel.close()


# ---------------------------------------------------------------------------- the estimator
@pytest.mark.parametrize("tile_size", [1, 8])
def test_tile_density_sum_is_unbiased(tile_size, accel_of):
    """A diffuse floor by a wall lit by one VPL: local VPLs shared over 8 x 8 tiles (each
    weighted by the density summed over the tile) estimate the same as one-pixel tiles,
    and both equal the quadrature."""
    scene = corner_scene()
    accel = accel_of(scene)
    vpls = floor_vpls(scene, [(0.6, 0.2, 0.0)], [(1.0, 1.0, 1.0)])
    settings = Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", clamp=CLAMP, max_bounces=2, num_vpls=1, vpl_passes=1, local_tile_size=tile_size)
    estimates, gbuffer = local_estimates(scene, accel, vpls, settings, 96)
    reference = quadrature(scene, accel, gbuffer, vpls, clamp_bound(settings, scene.radius, 0))
    ratio, error = check_unbiased(estimates, reference)
    print(f"\ntiles {tile_size}: estimate / quadrature = {ratio:.4f} +- {error:.4f}")


def test_near_receivers_add_samples_to_their_tiles_without_bias(accel_of, monkeypatch):
    """Near receivers add local_near_samples replicas to their tiles, which trace local
    VPLs but do not receive: the estimate still equals the quadrature, and those points'
    variance over batches drops (here the near set is fixed by hand: half the image)."""
    scene = corner_scene()
    accel = accel_of(scene)
    vpls = floor_vpls(scene, [(0.6, 0.2, 0.0)], [(1.0, 1.0, 1.0)])
    chosen = (np.arange(SIZE * SIZE) % SIZE) < SIZE // 2          # the columns near the wall
    monkeypatch.setattr(LocalComponent, "near_receivers", lambda self, gbuffer: chosen[gbuffer.pixel])
    spread = {}
    for samples in (0, 4):
        settings = Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", clamp=CLAMP, max_bounces=2, num_vpls=1, vpl_passes=1, local_tile_size=8,
                            local_near_samples=samples)
        estimates, gbuffer = local_estimates(scene, accel, vpls, settings, 96)
        reference = quadrature(scene, accel, gbuffer, vpls, clamp_bound(settings, scene.radius, 0))
        check_unbiased(estimates, reference)
        spread[samples] = estimates.mean(axis=2).var(axis=0)
    ratio = spread[4][chosen].mean() / spread[0][chosen].mean()
    print(f"\nvariance of the near points with 4 replicas / without: {ratio:.3f}")
    assert ratio < 0.4


def test_near_receivers_face_a_surface_within_a_quarter_of_the_clamp_length():
    from vpl_engine.surface import SurfacePoints
    camera = vpl_engine.Camera(look_down(3.0), orthographic(SIZE, SIZE, 0.8, 0.01, 100), SIZE, SIZE,
                               orthographic=True, clip_start=0.01, clip_end=100)
    settings = Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", clamp=CLAMP, num_vpls=1, vpl_passes=1)
    for height, near in ((0.02, True), (0.5, False)):
        scene = make_scene(camera, [(quad((0, 0, 0), (1, 0, 0), (0, 1, 0)), 1),
                                    (quad((0, 0, height), (0, 0.3, 0), (0.3, 0, 0)), 0)],   # a plate above the floor
                           materials=(dict(GREY, name="plate"), dict(GREY, name="floor")))
        with Accel(scene.vertices, scene.triangles) as accel:
            component = LocalComponent(scene, accel, LightSampler(scene), [floor_vpls(scene, [(0.6, 0.2, 0)], [(1, 1, 1)])],
                                       settings, pass_connections(scene, settings))
            reach = NEAR_FRACTION * CLAMP * scene.radius
            assert NEAR_FRACTION / np.sqrt(component.min_bound) == pytest.approx(reach)
            assert (height < reach) == near
            up = np.tile(np.float32([0, 0, 1]), (2, 1))
            under, beside = (0.1, 0.1, 0.0), (0.7, 0.7, 0.0)
            points = SurfacePoints(np.float32([under, beside]), up, up, up, bsdf.params_at(scene.materials, [1, 1],
                                   np.zeros((2, 2))), np.ones(2, np.int32), np.arange(2), np.ones((2, 3)))
            np.testing.assert_array_equal(component.near_receivers(points), [near, False])


def test_kollig_keller_is_unbiased(accel_of):
    """Per-pixel compensation paths, cut at sqrt(cos / b), estimate the same integral."""
    scene = corner_scene()
    accel = accel_of(scene)
    vpls = floor_vpls(scene, [(0.6, 0.2, 0.0)], [(1.0, 1.0, 1.0)])
    settings = Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", clamp=CLAMP, max_bounces=2, num_vpls=1, vpl_passes=1, local_method="KOLLIG_KELLER")
    estimates, gbuffer = local_estimates(scene, accel, vpls, settings, 96)
    reference = quadrature(scene, accel, gbuffer, vpls, clamp_bound(settings, scene.radius, 0))
    check_unbiased(estimates, reference)


def test_glossy_local_vpls_and_direct_light(accel_of):
    """Glossy floor and wall, two VPLs of different colours and a point light: the
    direction-dependent reflection at glossy local VPLs (light samples and resampled
    VPLs kept as incoming directions) and the glossy pdfs in the tile density."""
    scene = corner_scene(wall=GLOSSY, floor=GLOSSY, light=True)
    accel = accel_of(scene)
    vpls = floor_vpls(scene, [(0.6, 0.2, 0.0), (0.3, -0.4, 0.0)], [(1.0, 0.5, 0.2), (0.2, 0.4, 1.0)])
    # glossy_route 0: the local VPLs reflect through their GGX lobes, sharp or not (with
    # routing, continued camera paths carry that light: test_global's routing tests).
    settings = Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", clamp=CLAMP, max_bounces=2,
                        num_vpls=1, vpl_passes=1, local_tile_size=8, direct_samples=2, glossy_route=0.0)
    estimates, gbuffer = local_estimates(scene, accel, vpls, settings, 96)
    reference = quadrature(scene, accel, gbuffer, vpls, clamp_bound(settings, scene.radius, 0))
    check_unbiased(estimates, reference)
    # Both VPLs' colours arrive: the resampling picks each in proportion.
    for channel in range(3):
        assert estimates[..., channel].mean() == pytest.approx(reference[:, channel].mean(), rel=0.1)


def test_traced_tile_visibility_is_exact_and_one_sample_visibility_is_not(accel_of):
    """A fin on the floor shadows parts of the wall from parts of each tile. With
    local_visibility the estimate is unbiased; the paper's one-sample visibility lets
    local VPLs light pixels across the fin, which the quadrature does not."""
    scene = corner_scene(fin=True)
    accel = accel_of(scene)
    vpls = floor_vpls(scene, [(0.6, 0.3, 0.0)], [(1.0, 1.0, 1.0)])
    settings = Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", clamp=CLAMP, max_bounces=2, num_vpls=1, vpl_passes=1, local_tile_size=8,
                        local_visibility=True)
    traced, gbuffer = local_estimates(scene, accel, vpls, settings, 96)
    reference = quadrature(scene, accel, gbuffer, vpls, clamp_bound(settings, scene.radius, 0))
    check_unbiased(traced, reference)
    assumed, _ = local_estimates(scene, accel, vpls, replace(settings, local_visibility=False), 96)
    # Pixels on the shadowed side of the fin (y < 0) near the wall.
    shadowed = (gbuffer.position[:, 1] < -0.02) & (gbuffer.position[:, 0] < 0.3)
    lum = reference.mean(axis=1)[shadowed].mean()
    bias = assumed.mean(axis=(0, 2))[shadowed].mean() / lum - 1
    print(f"\none-sample visibility behind the fin: {bias:+.3f} relative to the quadrature")
    assert abs(bias) > 0.1


def test_zero_weight_local_vpls_are_rejected_before_tracing(accel_of):
    """Where every pixel is far from what its rays hit (G <= b), nothing is connected:
    the only rays are the ones that generate the local VPLs and the near receivers'
    probes (one per point)."""
    scene = corner_scene()
    accel = accel_of(scene)
    vpls = floor_vpls(scene, [(0.6, 0.2, 0.0)], [(1.0, 1.0, 1.0)])
    gbuffer, px, py = pixel_gbuffer(scene, accel)
    far = gbuffer.position[:, 0] > 0.6
    tiny_clamp = Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", clamp=0.01, max_bounces=2, num_vpls=1, vpl_passes=1, local_tile_size=4)
    component = LocalComponent(scene, accel, LightSampler(scene), [vpls], tiny_clamp,
                               pass_connections(scene, tiny_clamp))
    stats = {}
    before = accel.rays_traced
    out = component.shade(gbuffer.take(far), px[far], py[far], np.ones(far.sum(), bool), 0, stats=stats)
    assert np.all(out == 0) and stats["local_vpls"] == 0
    assert stats["local_candidates"] <= accel.rays_traced - before <= 2 * far.sum()
    unclamped_settings = replace(tiny_clamp, clamp=0.0)
    unclamped = LocalComponent(scene, accel, LightSampler(scene), [vpls], unclamped_settings,
                               pass_connections(scene, unclamped_settings))
    assert not unclamped.active


def test_tile_grid_is_anchored_to_the_frame():
    s = 16
    offsets = {tile_offset(7, batch, s) for batch in range(20)}
    assert len(offsets) > 10 and all(0 <= v < s for o in offsets for v in o)
    assert tile_offset(7, 3, s) == tile_offset(7, 3, s) and tile_offset(7, 3, 1) == (0, 0)
    ox, oy = 5, 9
    region = tile_region((20, 30, 40, 45), (64, 48), s, (ox, oy))
    # Tile edges where (x + ox) % s == 0, clipped to the frame.
    assert region == (11, 23, 43, 48)
    bands = tile_bands(region, s, oy, max_pixels=1)
    assert bands == [(0, 16), (16, 25)]
    assert tile_bands(region, s, oy, max_pixels=10_000) == [(0, 25)]


# ---------------------------------------------------------------------------- through render()
ROUGH_GLASS = dict(name="rough glass", diffuse=(0, 0, 0), specular_tint=(0, 0, 0), transmission=1.0, roughness=0.5)


def open_box(size=24, glossy=True, window=None, block_material=None):
    """A Cornell-like box open towards the camera, with a glossy block on the floor
    (or one of `block_material`)."""
    from test_camera import look_at, perspective
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    quads = [(0, 2, 6, 4), (1, 5, 7, 3), (2, 3, 7, 6), (0, 1, 3, 2), (4, 6, 7, 5)]     # z0 z1 y1 x0 x1
    lo, hi = np.array([0.55, 0.45, 0.0]), np.array([0.8, 0.7, 0.4])
    block = lo + (hi - lo) * np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    block_quads = [(0, 2, 6, 4), (1, 5, 7, 3), (0, 4, 5, 1), (2, 3, 7, 6), (0, 1, 3, 2), (4, 6, 7, 5)]
    tris = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))] + \
        [tuple(8 + i for i in t) for a, b, c, d in block_quads for t in ((a, b, c), (a, c, d))]
    material = [0] * 6 + [1, 1, 2, 2] + [3] * 12
    materials = [dict(name="white", diffuse=(0.7, 0.7, 0.7), specular_tint=(0, 0, 0)),
                 dict(name="red", diffuse=(0.6, 0.1, 0.1), specular_tint=(0, 0, 0)),
                 dict(name="green", diffuse=(0.1, 0.6, 0.1), specular_tint=(0, 0, 0)),
                 dict(block_material or (GLOSSY if glossy else GREY), name="block")]
    camera = vpl_engine.Camera(look_at((0.5, -1.1, 0.5), (0.5, 0.5, 0.45)), perspective(size, size, 0.9, 0.01, 100),
                               size, size, clip_start=0.01, clip_end=100, window=window)
    lights = point_light((0.5, 0.5, 0.9), (1.0, 1.0, 1.0))
    return vpl_engine.Scene(np.vstack([corners, block]), np.array(tris), vpl_engine.Materials.build(materials), lights,
                            camera, triangle_material=material)


BOX_SETTINGS = Settings(auto_samples=False, local_clamp=0.0, distribution="LIGHT_TRACING", num_vpls=4000, vpl_passes=2, max_bounces=3, aa_samples=1, direct_samples=1,
                        use_local=True, local_per_pixel=8, local_tile_size=8, seed=4)


def rgb_mean(image):
    return float(image[..., :3].astype(np.float64).mean())


SEEDS = (0, 1, 2)


@pytest.fixture(scope="module")
def box_renders():
    """{(seed, clamp): RenderResult}: unclamped VPLs, and clamped ones plus Local."""
    scene = open_box()
    out = {}
    for seed in SEEDS:
        for clamp in (0.0, 0.1, 0.3):
            settings = replace(BOX_SETTINGS, seed=seed, clamp=clamp, use_local=clamp > 0)
            out[seed, clamp] = vpl_engine.render(scene, settings)
    return scene, out


def test_global_plus_local_is_the_unclamped_image(box_renders):
    """Clamped Global + Local = unclamped Global (the same VPLs in each seed; single
    seeds differ by the unclamped VPLs' splotches, which are heavy-tailed noise)."""
    _, out = box_renders
    errors = []
    for seed in SEEDS:
        target = rgb_mean(out[seed, 0.0]["VPL Global"])
        for clamp in (0.1, 0.3):
            passes = out[seed, clamp]
            report = passes.report
            glob, local = rgb_mean(passes["VPL Global"]), rgb_mean(passes["VPL Local"])
            print(f"\nseed {seed} clamp {clamp}: Global {glob:.5f} + Local {local:.5f} = {glob + local:.5f} vs "
                  f"unclamped {target:.5f}; {report.local_vpls} of {report.local_candidates} local VPLs kept")
            assert glob < target and local > 0
            assert abs((glob + local) / target - 1) < 0.015
            errors.append((glob + local) / target - 1)
            np.testing.assert_allclose(passes["Combined"][..., :3],
                                       passes["VPL Direct"][..., :3] + passes["VPL Global"][..., :3] +
                                       passes["VPL Local"][..., :3], rtol=1e-6)
    assert abs(np.mean(errors)) < 0.006


def test_rough_glass_takes_all_its_indirect_light_from_local_vpls():
    """Rough glass seen by the camera is not gathered (Global 0 there) when local VPLs
    run: its own local VPLs, traced through it, give Global + Local = the unclamped
    Global there and over the image, and local_glass_samples of them per batch lower
    its noise."""
    scene = open_box(32, block_material=ROUGH_GLASS)
    settings = replace(BOX_SETTINGS, max_bounces=4, local_per_pixel=4)
    accel = Accel(scene.vertices, scene.triangles)
    try:
        h, w = scene.camera.height, scene.camera.width
        px, py = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
        origins, directions, tmax = camera_rays(scene.camera, px.ravel(), py.ravel())
        found = accel.intersect(origins, directions, 0.0, tmax)
        hit = (found.hit & (scene.triangle_material[np.maximum(found.prim, 0)] == 3)).reshape(h, w)
    finally:
        accel.close()
    # Pixels whose whole footprint is glass: their neighbours' centres are glass too.
    glass = hit.copy()
    glass[1:-1, 1:-1] &= hit[:-2, 1:-1] & hit[2:, 1:-1] & hit[1:-1, :-2] & hit[1:-1, 2:]
    glass[[0, -1], :] = glass[:, [0, -1]] = False
    assert glass.sum() > 15
    target, local_on, noise = [], [], {}
    for seed in SEEDS:
        unclamped = vpl_engine.render(scene, replace(settings, seed=seed, clamp=0.0, use_local=False))
        for samples in (1, 8):
            passes = vpl_engine.render(scene, replace(settings, seed=seed, clamp=0.3, local_glass_samples=samples))
            assert np.all(passes["VPL Global"][glass][:, :3] == 0)
            indirect = (passes["VPL Global"][..., :3].astype(np.float64) + passes["VPL Local"][..., :3]).mean(axis=2)
            noise.setdefault(samples, []).append(indirect[glass])
            if samples == 8:
                local_on.append((indirect[glass].mean(), indirect.mean()))
        reference = unclamped["VPL Global"][..., :3].astype(np.float64).mean(axis=2)
        target.append((reference[glass].mean(), reference.mean()))
    (glass_on, image_on), (glass_ref, image_ref) = np.mean(local_on, axis=0), np.mean(target, axis=0)
    print(f"\nrough glass indirect: local {glass_on:.5f} vs unclamped {glass_ref:.5f}; "
          f"image {image_on:.5f} vs {image_ref:.5f}")
    assert glass_on == pytest.approx(glass_ref, rel=0.05)
    assert image_on == pytest.approx(image_ref, rel=0.02)
    spread = {k: np.mean(np.var(v, axis=0)) for k, v in noise.items()}
    print(f"per-pixel variance over seeds, 1 vs 8 samples: {spread[1]:.3g} vs {spread[8]:.3g}")
    assert spread[8] < 0.5 * spread[1]


def test_raising_the_clamp_moves_energy_from_global_to_local(box_renders):
    """From clamp 0.1 to 0.3 (same VPLs) Global loses what Local gains, in total and
    where it happens (4 x 4 blocks of the image)."""
    _, out = box_renders
    lost, gained = [], []
    for seed in SEEDS:
        weak, strong = out[seed, 0.1], out[seed, 0.3]
        d_global = (weak["VPL Global"][..., :3].astype(np.float64) - strong["VPL Global"][..., :3]).mean(axis=2)
        d_local = (strong["VPL Local"][..., :3].astype(np.float64) - weak["VPL Local"][..., :3]).mean(axis=2)
        print(f"\nseed {seed}: Global loses {d_global.mean():.5f}, Local gains {d_local.mean():.5f}")
        assert d_global.mean() > 0.02 * rgb_mean(weak["VPL Global"])
        assert d_local.mean() == pytest.approx(d_global.mean(), rel=0.2)
        blocks = [d.reshape(4, 6, 4, 6).mean(axis=(1, 3)).ravel() for d in (d_global, d_local)]
        assert np.corrcoef(*blocks)[0, 1] > 0.75
        lost.append(d_global.mean())
        gained.append(d_local.mean())
    assert np.sum(gained) == pytest.approx(np.sum(lost), rel=0.1)


def test_local_methods_agree(box_renders):
    """Kollig & Keller is the tile estimator with one-point tiles: cutting its rays at
    sqrt(cos / b) only drops paths of zero weight. Traced tile visibility agrees with the
    one-sample one here (nearby surfaces see each other; the block shadows little)."""
    scene, out = box_renders
    settings = replace(BOX_SETTINGS, seed=SEEDS[0], clamp=0.3, local_per_pixel=4)
    kk = vpl_engine.render(scene, replace(settings, local_method="KOLLIG_KELLER"))["VPL Local"]
    one_point_tiles = vpl_engine.render(scene, replace(settings, local_tile_size=1))["VPL Local"]
    np.testing.assert_allclose(kk, one_point_tiles, rtol=1e-5, atol=1e-9)
    tiles = out[SEEDS[0], 0.3]["VPL Local"]
    traced = vpl_engine.render(scene, replace(settings, local_per_pixel=BOX_SETTINGS.local_per_pixel,
                                              local_visibility=True))["VPL Local"]
    assert rgb_mean(traced) == pytest.approx(rgb_mean(tiles), rel=0.02)


@pytest.mark.parametrize("method", ["TILES", "KOLLIG_KELLER"])
def test_border_render_equals_region_of_full_render(method):
    """Tiles straddling the border still sum their density over every pixel, also the
    ones outside the window, so the window's local VPLs are those of the full frame."""
    settings = replace(BOX_SETTINGS, clamp=0.3, local_per_pixel=3, local_method=method)
    full = vpl_engine.render(open_box(), settings)
    x0, y0, x1, y1 = 5, 3, 19, 17
    border = vpl_engine.render(open_box(window=(x0, y0, x1, y1)), settings)
    assert rgb_mean(border["VPL Local"]) > 0
    np.testing.assert_allclose(border["VPL Local"], full["VPL Local"][y0:y1, x0:x1], rtol=1e-5, atol=1e-7)
    # The gathers' float32 block sums round differently for other window sizes.
    np.testing.assert_allclose(border["Combined"], full["Combined"][y0:y1, x0:x1], rtol=1e-4, atol=1e-7)


def test_deterministic_over_threads_and_memory_budget():
    settings = replace(BOX_SETTINGS, clamp=0.3, local_per_pixel=2, num_vpls=1000)
    a = vpl_engine.render(open_box(16), replace(settings, threads=1))["VPL Local"]
    b = vpl_engine.render(open_box(16), replace(settings, threads=2))["VPL Local"]
    assert rgb_mean(a) > 0 and np.array_equal(a, b)
    # Other block sizes in the gathers: the same sums in another float32 rounding.
    c = vpl_engine.render(open_box(16), replace(settings, threads=2, memory_budget_mb=64))["VPL Local"]
    np.testing.assert_allclose(a, c, rtol=1e-5, atol=1e-9)
    other = vpl_engine.render(open_box(16), replace(settings, seed=5, threads=1))["VPL Local"]
    assert not np.array_equal(a, other)


def test_cancel_in_the_local_stage_returns_the_finished_batches():
    settings = replace(BOX_SETTINGS, clamp=0.3, local_per_pixel=4, num_vpls=1000)
    reports = []
    session = vpl_engine.Session(open_box(16))

    def progress(fraction, text, partial):
        reports.append((fraction, text, partial))

    def cancel():   # the session's report is filled in as the render goes
        return session.report.local_batches >= 2
    with session:
        out = session.render(settings, progress=progress, cancel=cancel)
    assert out.report.stage == "cancelled" and out.report.local_batches == 2
    assert rgb_mean(out["VPL Local"]) > 0
    partials = [p for _, t, p in reports if p is not None and t.startswith("Local")]
    assert len(partials) == 2 and np.array_equal(partials[-1]["VPL Local"], out["VPL Local"])
    fractions = [f for f, _, _ in reports]
    assert fractions == sorted(fractions) and fractions[-1] < 1


def test_compensation_restores_what_the_connection_clamp_removes(monkeypatch):
    """local_clamp clamps the local VPLs' connections to the global VPLs; compensation
    paths (one per local VPL, continued while the bounce limit allows) restore what it
    removes: the Local pass matches unclamped connections (local_clamp 0), and is
    clearly darker without them."""
    scene = open_box()
    seeds = (0, 1, 2, 3)

    def local_mean(local_clamp):
        return np.mean([rgb_mean(vpl_engine.render(scene, replace(BOX_SETTINGS, seed=seed, clamp=0.3,
                                                                  local_clamp=local_clamp))["VPL Local"])
                        for seed in seeds])
    unclamped, compensated = local_mean(0.0), local_mean(0.3)
    monkeypatch.setattr(LocalComponent, "_compensate",
                        lambda self, y, draw, cancel, by_group: (y.normal, np.zeros((len(y), 1, 3))))
    cut = local_mean(0.3)
    print(f"\nLocal: unclamped connections {unclamped:.5f}, clamped + compensated {compensated:.5f}, clamped {cut:.5f}")
    assert cut < 0.93 * unclamped
    assert compensated == pytest.approx(unclamped, rel=0.02)
