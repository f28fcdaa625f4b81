"""Global component: light-traced VPLs (distribute/light_tracing.py) and the gather (gather.py).

Analytic anchors:
- Sphere furnace: inside a closed, uniformly emitting (Le) Lambert (rho) enclosure the
  radiance is Le/(1-rho) everywhere. This holds for ANY closed shape (every direction sees
  radiance L, so the reflected part is rho L), so the icosphere's flat facets do not change
  the expected value; the tolerances below are Monte Carlo noise only. Emission (Le) and
  direct light (rho Le) are the direct pass; the VPLs carry the light that scattered at
  least once before the camera point: sum_{k>=2} rho^k Le = Le rho^2/(1-rho).
- Clamping caps G = cos cos/d^2 at b = 1/(clamp R)^2, so it can only act on pairs closer
  than 1/sqrt(b) = clamp R: in an empty box that is within clamp R of an edge.
"""
from dataclasses import replace

import numpy as np
import pytest

import vpl_engine
from vpl_engine import Camera, Lights, Materials, Scene, Settings, sampling
from vpl_engine.accel import Accel
from vpl_engine.distribute import make_vpls
from vpl_engine.distribute.light_tracing import paths_in_set
from vpl_engine.gather import Connections, clamp_bound, clamp_weight, gather
from vpl_engine import bsdf
from vpl_engine.lights import LightSampler
from vpl_engine.surface import interaction, take_hits
from vpl_engine.vpls import VPLSet

RHO, LE = 0.5, 1.0
GLOBAL_EXPECTED = LE * RHO ** 2 / (1 - RHO)


def perspective(fov_y, near, far):
    f = 1.0 / np.tan(fov_y / 2)
    return np.array([[f, 0, 0, 0], [0, f, 0, 0], [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)],
                     [0, 0, -1, 0]])


def camera_at(position, size=16, near=0.01, far=100.0):
    """A square camera at `position` looking down world -z."""
    m = np.eye(4)
    m[:3, 3] = position
    return Camera(m, perspective(1.0, near, far), size, size, clip_start=near, clip_end=far)


def icosphere(level):
    t = (1 + 5 ** 0.5) / 2
    v = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
         (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2), (10, 7, 6),
         (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7),
         (9, 8, 1)]
    v = [np.array(p, float) / np.linalg.norm(p) for p in v]
    for _ in range(level):
        cache, faces = {}, []

        def mid(a, b):
            key = (min(a, b), max(a, b))
            if key not in cache:
                m = v[a] + v[b]
                v.append(m / np.linalg.norm(m))
                cache[key] = len(v) - 1
            return cache[key]
        for a, b, c in f:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            faces += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        f = faces
    return np.array(v), np.array(f)[:, ::-1]        # reversed winding: normals point inward


def furnace(radius=2.0, level=3):
    v, f = icosphere(level)
    material = dict(name="furnace", diffuse=(RHO,) * 3, emission=(LE,) * 3, specular_tint=(0, 0, 0))
    return Scene(v * radius, f, Materials.build([material]), Lights(), camera_at((0, 0, 0)))


def box_room(size=1.0, glossy=False, x0_wall=None):
    """Closed cube [0, size]^3 seen from inside, lit by a point light under the ceiling;
    `x0_wall` optionally a material dict for the wall x = 0."""
    s = size
    corners = np.array([[x, y, z] for x in (0, s) for y in (0, s) for z in (0, s)], float)
    quads = [(0, 2, 6, 4), (1, 5, 7, 3), (0, 4, 5, 1), (2, 3, 7, 6), (0, 1, 3, 2), (4, 6, 7, 5)]   # z0 z1 y0 y1 x0 x1
    tris = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    spec = dict(specular_tint=(1, 1, 1), specular_f0=(0.04,) * 3, roughness=0.3) if glossy else \
        dict(specular_tint=(0, 0, 0))
    materials = [dict(name="wall", diffuse=(0.7, 0.6, 0.5), **spec)]
    triangle_material = np.zeros(len(tris), int)
    if x0_wall is not None:
        materials.append(dict(name="x0 wall", **x0_wall))
        triangle_material[[8, 9]] = 1             # quad (0, 1, 3, 2)
    lights = Lights(point_position=[(0.5 * s, 0.5 * s, 0.9 * s)], point_intensity=[(s * s,) * 3], point_radius=[0],
                    point_direction=[(0, 0, -1)], point_cos_half=[-1], point_spot_smooth=[0])
    return Scene(corners, tris, Materials.build(materials), lights, camera_at((0.5 * s, 0.5 * s, 0.5 * s), near=0.01 * s,
                                                                               far=100 * s),
                 triangle_material=triangle_material)


def wall_points(scene, accel, count, seed=1):
    """G-buffer of `count` points on the walls: hits of uniform rays from the camera."""
    rng = np.random.default_rng(seed)
    d = sampling.uniform_sphere(rng.random(count), rng.random(count))
    o = np.broadcast_to(scene.camera.world_from_camera[:3, 3], d.shape).copy()
    hits = accel.intersect(o, d)
    assert hits.hit.all()
    return interaction(scene, take_hits(hits, hits.hit), o, d)


def vpls_and_points(scene, settings, num_points, threads=2):
    with Accel(scene.vertices, scene.triangles, threads) as accel:
        lights = LightSampler(scene)
        sets = [make_vpls(scene, accel, lights, settings, k) for k in range(settings.vpl_passes)]
        points = wall_points(scene, accel, num_points)
    return sets, points


def gather_all(scene, sets, points, settings, threads=2, **kw):
    with Accel(scene.vertices, scene.triangles, threads) as accel:
        return sum(gather(accel, s, points, Connections.of(settings, scene.radius, k), scene.radius, k,
                          **kw).astype(np.float64)
                   for k, s in enumerate(sets))


# ---------------------------------------------------------------------------- sphere furnace
@pytest.fixture(scope="module")
def furnace_run():
    scene = furnace()
    settings = Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", num_vpls=20000, vpl_passes=2, max_bounces=64, clamp=0.0, seed=3)
    sets, points = vpls_and_points(scene, settings, 96)
    return scene, settings, sets, points


def test_furnace_global_gather_is_analytic(furnace_run):
    scene, settings, sets, points = furnace_run
    radiance = gather_all(scene, sets, points, settings)
    # Relative noise of the image mean: light paths leave a geometric number K of VPLs
    # (half start outwards and leave none): E[K] = 1, Var[K] = 2, so sigma = sqrt(2/N).
    sigma = np.sqrt(2 / settings.num_vpls)
    assert abs(radiance.mean() / GLOBAL_EXPECTED - 1) < 4 * sigma
    # Every point sees every VPL with the same G (up to facets): the image is flat.
    assert radiance.std() / radiance.mean() < 0.01


def test_furnace_clamp_that_cannot_bite_changes_nothing(furnace_run):
    scene, settings, sets, points = furnace_run
    unclamped = gather_all(scene, sets, points, settings)
    # On the sphere G = 1/(4 R^2) for every pair (R = sphere radius; scene.radius is the
    # bounding box's half diagonal, sqrt(3) R). Pick b a few times above it: the facets'
    # G exceeds the sphere's only for pairs next to shared edges.
    sphere_radius = np.linalg.norm(scene.vertices, axis=1).max()
    clamp = 0.5 * sphere_radius / scene.radius       # b = 4/R^2, 16 x the sphere's G
    assert clamp_bound(Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", clamp=clamp), scene.radius, 0) == pytest.approx(4 / sphere_radius ** 2)
    clamped = gather_all(scene, sets, points, replace(settings, clamp=clamp))
    assert np.all(clamped <= unclamped * (1 + 1e-6))
    assert clamped.mean() / unclamped.mean() > 1 - 1e-3
    # A clamp below the sphere's G scales everything by b / G.
    strong = 4 * sphere_radius / scene.radius          # b = 1/(16 R^2), a quarter of the sphere's G
    clamped = gather_all(scene, sets, points, replace(settings, clamp=strong))
    assert clamped.mean() / unclamped.mean() == pytest.approx(0.25, rel=0.01)


def test_furnace_vpl_power_per_bounce(furnace_run):
    """Powers are normalised by paths started: depth-1 VPLs carry the inward flux
    pi Le A, each further depth rho times the previous."""
    scene, settings, sets, _ = furnace_run
    depth = np.concatenate([s.depth for s in sets])
    power = np.concatenate([s.power[:, 0] for s in sets]).astype(np.float64)
    flux = np.pi * LE * scene.triangle_area.astype(np.float64).sum()
    per_depth = np.array([power[depth == k].sum() for k in range(1, 5)]) / flux
    # Russian roulette with q = rho keeps every VPL's power at alpha_0: depth k holds
    # ~ N/2 rho^(k-1) VPLs, a binomial count.
    expected = RHO ** np.arange(4)
    sigma = 1 / np.sqrt(settings.num_vpls / 2 * expected)
    assert np.all(np.abs(per_depth / expected - 1) < 4 * sigma)
    assert depth.min() == 1 and depth.max() <= settings.max_bounces


def test_furnace_render_is_le_over_one_minus_rho():
    """Through vpl_engine.render: emission + direct light + VPLs = Le/(1-rho) within 1%."""
    scene = furnace()
    for clamp in (0.0, 0.5 * np.linalg.norm(scene.vertices, axis=1).max() / scene.radius):
        out = vpl_engine.render(scene, Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", num_vpls=20000, vpl_passes=2, max_bounces=64, clamp=clamp,
                                                aa_samples=1, direct_samples=2, seed=1))
        assert out["Combined"][..., :3].mean() == pytest.approx(LE / (1 - RHO), rel=0.01)
        assert out["VPL Global"][..., :3].mean() == pytest.approx(GLOBAL_EXPECTED, rel=0.04)
        assert out.report.vpls_done == out.report.vpls_total > 0


def test_vsl_converge_to_vpls_as_radius_shrinks(furnace_run):
    """Far from the sphere (d >> r) a VSL is a VPL. On the faceted sphere the VPLs see a
    weak G singularity along shared edges that VSLs smooth out, so the gap shrinks with r
    (measured: -0.8% at r = 0.01, -0.09% at r = 0.001 scene radii)."""
    scene, settings, sets, points = furnace_run
    points = points.take(np.arange(32))
    unclamped = gather_all(scene, sets[:1], points, settings)
    gaps = [abs(gather_all(scene, sets[:1], points, replace(settings, use_vsl=True, vsl_radius=radius)).mean()
                / unclamped.mean() - 1) for radius in (0.01, 0.001)]
    assert gaps[1] < 0.003 and gaps[1] < gaps[0] < 0.02


# ---------------------------------------------------------------------------- clamping in a box
@pytest.fixture(scope="module")
def box_run():
    scene = box_room()
    settings = Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", num_vpls=2000, vpl_passes=2, max_bounces=4, clamp=0.0, seed=5)
    sets, points = vpls_and_points(scene, settings, 1024)
    return scene, settings, sets, points


def edge_distance(points, size):
    """Distance of wall points of the cube [0, size]^3 to the nearest other wall."""
    p = points.position
    to_wall = np.minimum(p, size - p)                    # distance to the 6 planes, per axis
    on_axis = np.argmin(to_wall, axis=1)                 # the wall the point lies on
    to_wall[np.arange(len(p)), on_axis] = np.inf
    return to_wall.min(axis=1)


def test_clamp_only_removes_energy_near_contact(box_run):
    scene, settings, sets, points = box_run
    clamp = 0.1
    unclamped = gather_all(scene, sets, points, settings)
    clamped = gather_all(scene, sets, points, replace(settings, clamp=clamp))
    removed = (unclamped - clamped).sum(axis=1)
    assert np.all(removed >= -1e-6 * unclamped.sum(axis=1))
    assert removed.sum() > 0.002 * unclamped.sum()
    # G > b needs d < clamp * radius: only points that close to another wall lose light.
    reach = clamp * scene.radius
    near = edge_distance(points, 1.0) < reach
    assert np.all(np.abs(removed[~near]) <= 1e-5 * unclamped[~near].sum(axis=1))
    # Per region: near edges the clamped mean is below the unclamped one, elsewhere equal.
    assert clamped[near].mean() < unclamped[near].mean()


def test_scale_invariance_of_the_clamp():
    """The scene in millimetres and in kilometres: the same clamp gives the same image."""
    images = []
    for size in (1.0, 1000.0):
        scene = box_room(size)
        out = vpl_engine.render(scene, Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", num_vpls=2000, vpl_passes=1, max_bounces=3, clamp=0.2,
                                                aa_samples=1, seed=2))
        images.append(out["VPL Global"][..., :3].astype(np.float64))
    assert images[0].mean() > 0
    assert np.allclose(images[1], images[0], rtol=2e-3, atol=1e-4 * images[0].max())


def test_progressive_clamp_bounds():
    s = Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", clamp=0.5, progressive_clamp=True)
    b0 = 1 / (0.5 * 3.0) ** 2
    assert [clamp_bound(s, 3.0, i) for i in range(3)] == pytest.approx([b0, b0 * 2 ** 0.66, b0 * 3 ** 0.66])
    assert clamp_bound(Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", clamp=0.5), 3.0, 7) == pytest.approx(b0)
    assert clamp_bound(Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", clamp=0.0), 3.0, 0) == np.inf
    assert clamp_bound(Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", clamp=0.5, use_vsl=True), 3.0, 0) == np.inf


def one_vpl_by_the_wall(scene, accel, d, count):
    """A unit-power VPL on the floor at distance d from the wall x = 0 (normal up, light
    arriving from above) and `count` receivers on that wall at height d, a hair apart
    along y: every pair has cos = 1/sqrt(2) at both ends and G = 1/(4 d^2)."""
    params = bsdf.params_at(scene.materials, np.zeros(1, int), np.zeros((1, 2)))
    up = np.array([[0.0, 0.0, 1.0]], np.float32)
    vpl = VPLSet(np.array([[d, 0.5, 0.0]], np.float32), up, up, np.ones((1, 3), np.float32), params,
                 np.ones(1, np.int32))
    origin = np.tile([0.5, 0.5, d], (count, 1)) + np.outer(np.arange(count), [0, 1e-6, 0])
    direction = np.tile([-1.0, 0, 0], (count, 1))
    hits = accel.intersect(origin, direction)
    return vpl, interaction(scene, take_hits(hits, hits.hit), origin, direction)


def test_clamp_weight_is_what_the_gather_keeps():
    scene = box_room()
    f = 0.7 / np.pi                                          # wall red channel, Lambert
    with Accel(scene.vertices, scene.triangles, 1) as accel:
        for d in (0.3, 0.05, 0.01):
            vpl, points = one_vpl_by_the_wall(scene, accel, d, 4)
            unclamped, clamped = (gather(accel, vpl, points, Connections.of(Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", clamp=clamp), scene.radius, 0),
                                         scene.radius, 0)[:, 0]
                                  for clamp in (0.0, 0.1))
            geometry = 1 / (4 * d * d)
            assert unclamped == pytest.approx(np.full(4, f * f * geometry), rel=1e-4)
            weight = clamp_weight(geometry, clamp_bound(Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", clamp=0.1), scene.radius, 0))
            assert clamped == pytest.approx(weight * unclamped, rel=1e-4)
    assert weight < 0.1                                      # d = 0.01 is well inside the clamp


def test_vsl_bounded_near_contact():
    """The VPL's contribution grows as 1/d^2; a VSL of radius r stays bounded and equals
    the VPL for d >> r (averaged over receivers, each with its own random numbers)."""
    scene = box_room()
    r = 0.05 * scene.radius
    f = 0.7 / np.pi
    results = {}
    with Accel(scene.vertices, scene.triangles, 2) as accel:
        for d in (10 * r, 0.1 * r, 0.001 * r):
            vpl, points = one_vpl_by_the_wall(scene, accel, d, 256)
            results[d] = [gather(accel, vpl, points, Connections.of(Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", clamp=0.0, use_vsl=use_vsl, vsl_radius=0.05),
                                                                     scene.radius, 0),
                                 scene.radius, 0)[:, 0].mean() for use_vsl in (False, True)]
    point, sphere = results[10 * r]
    assert point == pytest.approx(f * f / (4 * (10 * r) ** 2), rel=1e-4)
    assert sphere == pytest.approx(point, rel=0.03)
    assert results[0.001 * r][0] > 1e7 * point                  # the VPL's weak singularity
    bound = f * f / r ** 2                                       # Phi f_x f_y / r^2, cosines <= 1
    assert 0 < results[0.001 * r][1] < bound and 0 < results[0.1 * r][1] < bound


# ---------------------------------------------------------------------------- determinism, passes, cancel
def test_same_seed_bit_identical_across_threads_and_budgets(box_run):
    scene, settings, sets, points = box_run
    s = replace(settings, clamp=0.1)
    one = gather_all(scene, sets, points, replace(s, threads=1), threads=1)
    two = gather_all(scene, sets, points, replace(s, threads=2), threads=2)
    assert np.array_equal(one, two)
    few = points.take(np.arange(128))
    small = gather_all(scene, sets, few, replace(s, memory_budget_mb=64))
    assert np.allclose(small, two[:128], rtol=1e-5, atol=0)
    again, _ = vpls_and_points(scene, settings, 1)
    assert all(np.array_equal(a.position, b.position) and np.array_equal(a.power, b.power)
               for a, b in zip(again, sets))


def test_render_same_seed_identical_other_seed_within_noise():
    scene = box_room()
    s = Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", num_vpls=1000, vpl_passes=2, max_bounces=3, clamp=0.1, aa_samples=1, seed=0)
    a = vpl_engine.render(scene, s)["VPL Global"]
    b = vpl_engine.render(scene, replace(s, threads=1))["VPL Global"]
    assert np.array_equal(a, b)
    means = [vpl_engine.render(scene, replace(s, seed=seed))["VPL Global"][..., :3].mean()
             for seed in (1, 2, 3)]
    means.append(a[..., :3].mean())
    assert not np.array_equal(a, vpl_engine.render(scene, replace(s, seed=1))["VPL Global"])
    # Four independent estimates of the same mean: spread within a few percent.
    assert np.std(means) / np.mean(means) < 0.05


def test_passes_split_paths_and_sum(box_run):
    scene, settings, sets, points = box_run
    assert [paths_in_set(10, 4, k) for k in range(4)] == [3, 3, 2, 2]
    # Each pass has its own stream; both are normalised by all paths started, so one
    # pass alone is about half the total.
    assert not np.array_equal(sets[0].position[:10], sets[1].position[:10])
    halves = [gather_all(scene, [s], points, settings).mean() for s in sets]
    assert halves[0] / halves[1] == pytest.approx(1.0, rel=0.15)


def test_cancel_returns_partial_sum_and_progress(box_run):
    scene, settings, sets, points = box_run
    done = []
    full = gather_all(scene, sets[:1], points, settings, progress=done.append)
    assert done == sorted(done) and done[-1] == len(sets[0])
    polls = []

    def cancel():
        polls.append(1)
        return len(polls) > 2
    partial = gather_all(scene, sets[:1], points, replace(settings, memory_budget_mb=64), cancel=cancel)
    assert 0 < partial.sum() < 0.5 * full.sum()
    assert np.all(partial <= full * (1 + 1e-5))


def test_no_vpls_on_delta_surfaces_and_bounce_limit():
    mirror = dict(diffuse=(0, 0, 0), specular_tint=(1, 1, 1), specular_f0=(1, 1, 1), roughness=0.0)
    scene = box_room(x0_wall=mirror)
    sets, _ = vpls_and_points(scene, Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", num_vpls=2000, vpl_passes=1, max_bounces=3), 1)
    vpls = sets[0]
    assert len(vpls) > 0 and vpls.depth.max() <= 3
    assert np.all(vpls.position[:, 0] > 1e-4)            # none on the mirror wall x = 0
    empty, _ = vpls_and_points(scene, Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", num_vpls=100, vpl_passes=1, max_bounces=0), 1)
    assert len(empty[0]) == 0
