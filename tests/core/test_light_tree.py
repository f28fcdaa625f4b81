"""The light tree of next-event estimation: its bounds, that its choice is a distribution
that sample_direct, pdf_direct and the sampling frequencies agree on, and that direct
light keeps its expectation with much less noise among many lamps."""
import numpy as np
import pytest

from vpl_engine import Lights
from vpl_engine.accel import Accel
from vpl_engine.direct import direct_lighting
from vpl_engine.light_tree import LightTree
from vpl_engine.lights import KIND_TRIANGLE, LightSampler
from vpl_engine.surface import ray_offset

from test_direct import WHITE, down_camera, floor, make_scene, quad
from test_light_options import floor_points


def random_emitters(n, rng, same_position=False):
    """Boxes, intensities and cones of n emitters of every kind: omni points, spots, one-
    and two-sided planar emitters."""
    centre = np.zeros((n, 3)) if same_position else rng.uniform(-5, 5, (n, 3))
    size = rng.uniform(0, 0.5, (n, 3)) * (rng.random((n, 1)) < 0.7)
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    kind = rng.integers(0, 4, n)            # omni, spot, one-sided, two-sided
    theta_o = np.where(kind == 0, np.pi, np.where(kind == 1, 0.0, rng.uniform(0, 0.3, n)))
    theta_e = np.where(kind == 1, rng.uniform(0.1, 1.5, n), 0.5 * np.pi)
    return (centre - size, centre + size, rng.uniform(0.1, 10, n), axis, theta_o, theta_e, kind == 3, kind == 0)


def _angle(a, b):
    return np.arccos(np.clip(np.sum(a * b, axis=1), -1, 1))


@pytest.mark.parametrize("n, same_position", [(1, False), (2, False), (17, False), (300, False), (64, True)])
def test_every_node_bounds_its_children(n, same_position):
    tree = LightTree(*random_emitters(n, np.random.default_rng(n), same_position))
    if same_position:       # nothing to split by position: balanced
        assert tree.depth == int(np.ceil(np.log2(n)))
    leaves = tree.left < 0
    assert sorted(tree.leaf_emitter[leaves]) == list(range(n))
    inner = np.flatnonzero(~leaves)
    for child in (tree.left[inner], tree.left[inner] + 1):
        np.testing.assert_allclose(tree.intensity[inner], tree.intensity[tree.left[inner]]
                                   + tree.intensity[tree.left[inner] + 1], rtol=1e-12)
        assert np.all(tree.lo[inner] <= tree.lo[child]) and np.all(tree.hi[inner] >= tree.hi[child])
        assert np.all(tree.theta_e[inner] >= tree.theta_e[child])
        assert np.all(~tree.omni[inner] | tree.omni[child])
        whole = tree.theta_o[inner] >= np.pi
        # A two-sided node bounds its children's cones or their mirror images.
        assert np.all(whole | ~tree.two_sided[inner] | tree.two_sided[child])
        a, c = tree.axis[inner], tree.axis[child]
        gap = np.where(tree.two_sided[inner], np.minimum(_angle(a, c), _angle(a, -c)), _angle(a, c))
        assert np.all(whole | (gap + tree.theta_o[child] <= tree.theta_o[inner] + 1e-6))


def many_emitters_scene(sun=False, world=(0, 0, 0)):
    """A floor under 40 point / sphere / spot lamps, 6 area lights and 32 emissive triangles."""
    rng = np.random.default_rng(3)
    n = 40
    spot = np.arange(n) % 4 == 0
    lights = dict(point_position=np.c_[rng.uniform(-4, 4, (n, 2)), rng.uniform(0.3, 3, n)],
                  point_intensity=np.repeat(rng.uniform(0.1, 20, (n, 1)), 3, axis=1),
                  point_radius=np.where(np.arange(n) % 3 == 0, 0.0, 0.05), point_direction=np.tile([0, 0, -1.0], (n, 1)),
                  point_cos_half=np.where(spot, np.cos(0.5), -1.0), point_spot_smooth=np.where(spot, 2.0, 0.0),
                  area_center=np.c_[rng.uniform(-4, 4, (6, 2)), np.full(6, 2.5)], area_u=np.tile([0.3, 0, 0], (6, 1)),
                  area_v=np.tile([0, 0.2, 0], (6, 1)), area_normal=np.tile([0, 0, -1.0], (6, 1)),
                  area_radiance=np.tile([3.0, 2, 1], (6, 1)))
    if sun:
        lights.update(sun_direction=[(0, 0.6, 0.8)], sun_irradiance=[(2, 2, 2)], sun_half_angle=[0.1])
    lamp = dict(name="lamp", diffuse=(0, 0, 0), specular_tint=(0, 0, 0), emission=(1.0, 2.0, 3.0))
    quads = [floor(size=6.0)]
    for k in range(16):   # tilted small panels
        c = (rng.uniform(-4, 4), rng.uniform(-4, 4), rng.uniform(1, 3))
        quads.append((quad(c, (0.1, 0, 0.05 * np.sin(k)), (0, 0.1, 0.05 * np.cos(k))), 1))
    return make_scene(down_camera(5.0, 12.0, 4), quads, [WHITE, lamp], Lights(**lights), world=world)


def receivers(n, rng):
    position = np.c_[rng.uniform(-6, 6, (n, 2)), rng.uniform(-0.5, 3.5, n)]
    normal = rng.normal(size=(n, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    normal[::7] = 0.0       # receivers without a normal
    return position, normal


@pytest.mark.parametrize("sun, world", [(False, (0, 0, 0)), (True, (0.2, 0.2, 0.3))])
def test_choice_is_a_distribution_that_sampling_follows(sun, world):
    sampler = LightSampler(many_emitters_scene(sun, world))
    rng = np.random.default_rng(1)
    m = len(sampler.kind)
    position, normal = receivers(50, rng)
    # Summed over every emitter, the choice probability is 1 at every point.
    e = np.tile(np.arange(m), len(position))
    pdf = sampler.choice_pdf(np.repeat(position, m, axis=0), np.repeat(normal, m, axis=0), e).reshape(-1, m)
    np.testing.assert_allclose(pdf.sum(axis=1), 1.0, rtol=1e-9)
    assert np.all(pdf[:, sampler.pmf == 0] == 0)
    # The probability the descent reports is the pdf of what it chose.
    n = 20000
    x, nrm = receivers(n, rng)
    chosen, p = sampler.choose_emitter(x, nrm, rng.random(n))
    assert np.all(chosen >= 0)
    np.testing.assert_allclose(p, sampler.choice_pdf(x, nrm, chosen), rtol=1e-9)
    # At one point the frequencies of 400,000 choices follow the pdf (chi-square).
    n = 400_000
    x, nrm = np.tile(position[3], (n, 1)), np.tile(normal[3], (n, 1))
    chosen, _ = sampler.choose_emitter(x, nrm, rng.random(n))
    expected = n * pdf[3]
    assert np.all(np.bincount(chosen, minlength=m)[expected == 0] == 0)
    big = expected >= 5
    counts = np.bincount(chosen, minlength=m)
    observed = np.r_[counts[big], counts[~big].sum()]
    want = np.r_[expected[big], expected[~big].sum()]
    keep = want > 0
    chi2 = np.sum((observed[keep] - want[keep]) ** 2 / want[keep])
    df = keep.sum() - 1
    # Wilson-Hilferty: the chi-square quantile of probability 1 - 1e-4.
    limit = df * (1 - 2 / (9 * df) + 3.72 * np.sqrt(2 / (9 * df))) ** 3
    assert chi2 < limit, (chi2, limit)


def test_pdf_direct_agrees_with_sample_direct():
    """With the BSDF pdf set to sample_direct's, the MIS weight emitted() applies is 1/2
    exactly when pdf_direct (with the tree's choice) reproduces that pdf."""
    scene = many_emitters_scene()
    sampler = LightSampler(scene)
    rng = np.random.default_rng(4)
    n = 20000
    position = np.c_[rng.uniform(-5, 5, (n, 2)), np.zeros(n)]
    normal = np.broadcast_to([0.0, 0.0, 1.0], (n, 3))
    u = rng.random((n, 3))
    ls = sampler.sample_direct(position, normal, u)
    chosen, _ = sampler.choose_emitter(position, normal, u[:, 0])
    with Accel(scene.vertices, scene.triangles) as accel:
        hits = accel.intersect(position, ls.wi, tmin=ray_offset(scene.radius))
    found = sampler.emitted(position, ls.wi, hits)
    weighted = sampler.emitted(position, ls.wi, hits, mis_pdf=ls.pdf_w, mis_normal=normal)
    le = ls.radiance_over_pdf * ls.pdf_w[:, None]
    # Rays that find the sampled emitter alone (transparent lights: not behind another
    # one), and the sampled triangle rather than a panel of the same colour before it.
    hit_emitter = np.where(hits.prim >= 0, sampler.triangle_emitter[np.maximum(hits.prim, 0)], -1)
    own = (sampler.kind[chosen] != KIND_TRIANGLE) | (hit_emitter == chosen)
    alone = (~ls.delta & (ls.pdf_w > 0) & own & np.isclose(found, le, rtol=1e-6).all(axis=1)
             & (le.max(axis=1) > 0))
    assert alone.sum() > 0.3 * n
    # rtol: area sampling's pdf from the hit's float32 distance.
    np.testing.assert_allclose(weighted[alone], 0.5 * le[alone], rtol=1e-3)


def lamps_over_floor():
    """100 point lamps of 1-200 W and 4 area lights over a 20 m floor."""
    rng = np.random.default_rng(7)
    n = 100
    watts = rng.uniform(1, 200, n)
    lights = Lights(point_position=np.c_[rng.uniform(-10, 10, (n, 2)), rng.uniform(0.5, 2.5, n)],
                    point_intensity=np.repeat(watts[:, None] / (4 * np.pi), 3, axis=1), point_radius=np.zeros(n),
                    point_direction=np.tile([0, 0, -1.0], (n, 1)), point_cos_half=np.full(n, -1.0),
                    point_spot_smooth=np.zeros(n),
                    area_center=[(-5, -5, 2), (5, -5, 2), (-5, 5, 2), (5, 5, 2)], area_u=np.tile([0.25, 0, 0], (4, 1)),
                    area_v=np.tile([0, 0.25, 0], (4, 1)), area_normal=np.tile([0, 0, -1.0], (4, 1)),
                    area_radiance=np.full((4, 3), 50.0))
    return make_scene(down_camera(5.0, 20.0, 4), [floor(size=10.0)], [WHITE], lights)


def test_direct_light_unbiased_with_less_noise_than_the_flux_choice():
    scene = lamps_over_floor()
    rng = np.random.default_rng(8)
    spots, replicas = 64, 512
    points = floor_points(scene, np.repeat(rng.uniform(-9, 9, (spots, 2)), replicas, axis=0))
    estimates = {}
    with Accel(scene.vertices, scene.triangles) as accel:
        for light_tree in (True, False):
            u = np.random.default_rng(int(light_tree)).random((len(points), 6))
            value = direct_lighting(accel, LightSampler(scene, light_tree=light_tree), points, lambda dim: u[:, dim],
                                    1, ray_offset(scene.radius))
            estimates[light_tree] = value[:, 0].reshape(spots, replicas)
    mean = {k: v.mean(axis=1) for k, v in estimates.items()}
    var = {k: v.var(axis=1, ddof=1) for k, v in estimates.items()}
    z = (mean[True] - mean[False]) / np.sqrt((var[True] + var[False]) / replicas)
    assert np.all(np.abs(z) < 4.5), z
    assert abs(z.mean()) < 4.5 / np.sqrt(spots)
    # Relative variance per point, averaged: the flux choice spends most samples on far lamps.
    ratio = np.mean(var[False] / mean[False] ** 2) / np.mean(var[True] / mean[True] ** 2)
    assert ratio > 8, ratio


@pytest.mark.parametrize("flat_below", [0, 8, 400])
def test_flat_subtrees_keep_sample_and_pdf_one_distribution(flat_below):
    # flat_below: subtrees of that many emitters or fewer choose by intensity alone (VPL
    # trees); 400 makes the root one of them.
    lo, hi, intensity, axis, _, theta_e, _, omni = random_emitters(300, np.random.default_rng(5))
    # Cones of every direction: no node is culled, so every descent lands on an emitter.
    tree = LightTree(lo, hi, intensity, axis, np.full(300, np.pi), theta_e, np.zeros(300, bool), omni,
                     flat_below=flat_below)
    rng = np.random.default_rng(6)
    position, normal = receivers(30, rng)
    e = np.tile(np.arange(300), len(position))
    pdf = tree.pdf(np.repeat(position, 300, axis=0), np.repeat(normal, 300, axis=0), e).reshape(-1, 300)
    np.testing.assert_allclose(pdf.sum(axis=1), 1.0, rtol=1e-9)
    n = 200_000
    x, nrm = np.tile(position[2], (n, 1)), np.tile(normal[2], (n, 1))
    chosen, p = tree.sample(x, nrm, rng.random(n))
    np.testing.assert_allclose(p, pdf[2, chosen], rtol=1e-9)
    counts = np.bincount(chosen, minlength=300)
    expected = n * pdf[2]
    assert np.all(counts[expected == 0] == 0)
    big = expected >= 5
    chi2 = np.sum((counts[big] - expected[big]) ** 2 / expected[big])
    df = int(big.sum()) - 1
    assert chi2 < df * (1 - 2 / (9 * df) + 3.72 * np.sqrt(2 / (9 * df))) ** 3
    if flat_below == 400:           # by intensity alone
        np.testing.assert_allclose(pdf[2], tree.intensity[tree.left < 0][np.argsort(tree.leaf_emitter[tree.left < 0])]
                                   / tree.intensity[0], rtol=1e-9)
