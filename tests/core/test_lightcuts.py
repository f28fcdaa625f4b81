"""The VPL tree (vpl_tree.py) and the lightcut gathers (lightcuts.py) against the exact
gather (gather.gather, the ALL method).

- Tree: every inner node's radiant power and weight are its children's sums, its box and
  cone bound theirs, every VPL is one leaf, VPLs facing opposite ways part at the top; a
  node's representative is one of its VPLs, drawn in proportion to their weights.
- STOCHASTIC_LIGHTCUTS is unbiased: with cuts of 16 nodes, over 64 seeds (256 at rough
  glass receivers, whose estimates are heavy-tailed) the mean of each of 8
  pixel blocks' sums is within 4 standard errors (plus 2e-3 for the float32 kernel of
  ALL) of ALL's, per channel, clamped and not, at diffuse, glossy (layered, bumped) and
  rough glass receivers (and rough glass VPLs).
- TILED_STOCHASTIC_LIGHTCUTS is unbiased in the same way (cuts of 16 nodes shared by
  tiles of 8 points; 256 seeds where its estimates are heavy-tailed); with a cut as
  large as the VPL set it is ALL; its light-group and lobe splits sum to its unsplit
  result; it does not depend on the thread count.
- LIGHTCUTS: its node bounds hold (every node's bound >= the exact sum of its VPLs'
  connections, at diffuse and glossy receivers); 99% of the points within cut_error of
  ALL; its cuts stop at max_cut.
"""
from dataclasses import replace
from pathlib import Path
import sys

import numpy as np
import pytest

import vpl_engine
from vpl_engine import bsdf
from vpl_engine.accel import Accel
from vpl_engine.distribute import make_vpls
from vpl_engine.gather import Connections, _Ends, _take_params, gather
from vpl_engine.lightcuts import LIGHTCUTS, STOCHASTIC_LIGHTCUTS, TILED_STOCHASTIC_LIGHTCUTS, CutGather, _ReceiverBound, node_bound, pass_gather
from vpl_engine.lights import LightSampler
from vpl_engine.report import RenderReport
from vpl_engine.settings import Settings
from vpl_engine.surface import ray_offset
from vpl_engine.vpl_tree import VPLTree
from vpl_engine.vpls import VPLSet

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from gather_throughput import cornell_box, gbuffer  # noqa: E402
from test_bsdf import params  # noqa: E402
from test_gather_kernel import _add_rough_glass, _map_normals, _mix_materials  # noqa: E402

SETTINGS = Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", num_vpls=300, vpl_passes=1,
                    max_bounces=3, clamp=0.1, threads=1)


def synthetic_vpls(position, rng, glass_every=0):
    n = len(position)
    normal = rng.normal(size=(n, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    p = params(n, diffuse=0.6)
    p.diffuse = rng.uniform(0.1, 0.9, (n, 3)).astype(np.float32)
    if glass_every:
        p.transmission[::glass_every] = 1.0
        p.diffuse[::glass_every] = 0.0
    return VPLSet(np.asarray(position, np.float32), normal.astype(np.float32), normal.astype(np.float32),
                  rng.uniform(0.1, 1.0, (n, 3)).astype(np.float32), p, np.full(n, 2, np.int32))


def _angle(a, b):
    return np.arccos(np.clip(np.sum(a * b, axis=1), -1, 1))


@pytest.mark.parametrize("n, coincident", [(1, False), (2 ** 5 + 1, False), (2 ** 9 + 1, False), (200, True)])
def test_tree_nodes_bound_their_children(n, coincident):
    rng = np.random.default_rng(n)
    position = np.zeros((n, 3)) + 0.3 if coincident else rng.uniform(-1, 1, (n, 3))
    vpls = synthetic_vpls(position, rng, glass_every=7)
    index = np.arange(n)
    tree = VPLTree(vpls, index, seed=3, pass_index=0)
    lights = tree.lights
    leaf = tree.left < 0
    assert np.array_equal(np.sort(tree.vpl[leaf]), index)
    assert len(tree) == 2 * n - 1
    inner = np.flatnonzero(~leaf)
    for child in (tree.left[inner], tree.left[inner] + 1):
        assert np.all(lights.lo[inner] <= lights.lo[child]) and np.all(lights.hi[inner] >= lights.hi[child])
        whole = lights.theta_o[inner] >= np.pi
        inside = _angle(lights.axis[inner], lights.axis[child]) + lights.theta_o[child] <= lights.theta_o[inner] + 1e-9
        assert np.all(whole | inside)
    a, b = tree.left[inner], tree.left[inner] + 1
    np.testing.assert_allclose(tree.radiant[inner], tree.radiant[a] + tree.radiant[b], rtol=1e-12)
    np.testing.assert_allclose(lights.intensity[inner], lights.intensity[a] + lights.intensity[b], rtol=1e-12)
    np.testing.assert_allclose(lights.intensity, tree.radiant.mean(axis=1), rtol=1e-12)
    # Representatives: one of the children's, with that VPL's radiant power.
    assert np.all((tree.representative[inner] == tree.representative[a])
                  | (tree.representative[inner] == tree.representative[b]))
    leaf_of = np.empty(n, np.int64)
    leaf_of[tree.vpl[leaf]] = np.flatnonzero(leaf)
    np.testing.assert_array_equal(tree.representative_radiant, tree.radiant[leaf_of[tree.representative]])
    # Glass VPLs light the whole sphere, the others their hemisphere.
    glass = bsdf.has_rough_glass(vpls.params)[tree.vpl[leaf]]
    np.testing.assert_array_equal(lights.theta_o[leaf], np.where(glass, np.pi, 0.0))


def test_tree_keeps_vpls_of_opposite_facings_apart():
    # A ceiling and the back of a lamp 1 mm below it: mixed, their nodes' cones would
    # be the whole hemisphere sideways, and their bounds would never fall.
    rng = np.random.default_rng(1)
    n = 64
    position = np.concatenate([np.c_[rng.uniform(0, 1, (n, 2)), np.full(n, 1.0)],
                               np.c_[rng.uniform(0, 1, (n, 2)), np.full(n, 0.999)]])
    vpls = synthetic_vpls(position, rng)
    vpls.normal[:n], vpls.normal[n:] = (0, 0, -1), (0, 0, 1)
    tree = VPLTree(vpls, np.arange(2 * n), seed=0, pass_index=0)
    lights = tree.lights
    for child in (tree.left[0], tree.left[0] + 1):
        first, count = lights._first[child], lights._count[child]
        down = lights._order[first:first + count] < n      # the node's VPLs on the ceiling
        assert down.all() or not down.any()
        assert lights.theta_o[child] == 0.0


def test_representative_probability_is_the_weight_share():
    rng = np.random.default_rng(0)
    vpls = synthetic_vpls(rng.uniform(-1, 1, (5, 3)), rng)
    seeds = 1000
    counts = np.zeros(5)
    for seed in range(seeds):
        tree = VPLTree(vpls, np.arange(5), seed, 0)
        counts[tree.representative[0]] += 1
    leaves = np.flatnonzero(tree.left < 0)
    share = np.zeros(5)
    share[tree.vpl[leaves]] = tree.lights.intensity[leaves] / tree.lights.intensity[0]
    # Binomial counts: within 4 standard deviations.
    sigma = np.sqrt(seeds * share * (1 - share))
    assert np.all(np.abs(counts - seeds * share) <= 4 * sigma + 1)


def test_tree_needs_a_vpl():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="at least one VPL"):
        VPLTree(synthetic_vpls(np.zeros((1, 3)), rng), np.zeros(0, np.int64), 0, 0)


def _scene_run(glossy, receivers=None, vpl_materials=None, clamp=0.1, num_vpls=300, size=(16, 12)):
    """(accel-free results) VPLs, G-buffer, connections of a small Cornell box; `receivers`
    / `vpl_materials`(params, rng) change the points' / VPLs' BSDFs."""
    rng = np.random.default_rng(4)
    scene = cornell_box(*size, glossy=glossy)
    settings = replace(SETTINGS, clamp=clamp, num_vpls=num_vpls)
    accel = Accel(scene.vertices, scene.triangles, 1)
    vpls = make_vpls(scene, accel, LightSampler(scene), settings, 0)
    points = gbuffer(scene, accel)
    if receivers is not None:
        receivers(points, rng)
    if vpl_materials is not None:
        vpl_materials(vpls.params, rng)
    return scene, accel, vpls, points, Connections.of(settings, scene.radius, 0)


def _glossy_receivers(points, rng):
    _mix_materials(points.params, rng)
    _map_normals(points, rng)


def _glass_receivers(points, rng):
    _add_rough_glass(points.params, rng, np.arange(len(points)) % 2 == 0, bare=False)


def _block_sums(radiance, points, blocks=8):
    block = points.pixel * blocks // (points.pixel.max() + 1)
    return np.stack([np.bincount(block, weights=radiance[:, c], minlength=blocks) for c in range(3)], axis=1)


@pytest.mark.parametrize("method", [STOCHASTIC_LIGHTCUTS, TILED_STOCHASTIC_LIGHTCUTS])
@pytest.mark.parametrize("case, clamp", [("diffuse", 0.1), ("diffuse", 0.0), ("glossy", 0.1), ("glossy", 0.0),
                                         ("rough glass", 0.1), ("rough glass", 0.0)])
def test_stochastic_lightcuts_are_unbiased(method, case, clamp):
    receivers = {"diffuse": None, "glossy": _glossy_receivers, "rough glass": _glass_receivers}[case]
    # Rough glass at some VPLs too (their cones are the whole sphere).
    vpl_materials = (lambda p, rng: _add_rough_glass(p, rng, np.arange(len(p)) % 5 == 0, bare=True)) \
        if case == "rough glass" else None
    scene, accel, vpls, points, connections = _scene_run(case == "glossy", receivers, vpl_materials, clamp)
    # Heavy-tailed connections get more seeds, so that the standard error is a fair
    # estimate of the spread. Per point: rough glass ones (sharp lobes at both ends,
    # which the importance does not know; glossy ones were too before the receiver's lobe
    # was in the importance: a block 10 standard errors low at 64 seeds, within 1 at 256).
    # Tiled: a node's VPL is drawn by weight alone, blind to the receivers' lobes and to
    # the VPLs hidden above the light, so glossy, rough glass and unclamped ones (64
    # seeds: a glossy block 6 standard errors off; 1024: within 2.6).
    if method == STOCHASTIC_LIGHTCUTS:
        seeds = 256 if case == "rough glass" else 64
    else:
        seeds = 64 if case == "diffuse" and clamp > 0 else 256
    with accel:
        exact = _block_sums(gather(accel, vpls, points, connections, scene.radius, 0).astype(np.float64), points)
        sums = np.stack([_block_sums(CutGather(method, vpls, seed, 0, 16, 0.02, None, 8)(
            accel, vpls, points, connections, scene.radius, 0).astype(np.float64), points) for seed in range(seeds)])
    assert exact.min() > 0
    mean, error = sums.mean(axis=0), sums.std(axis=0, ddof=1) / np.sqrt(len(sums))
    assert np.all(np.abs(mean - exact) <= 4 * error + 2e-3 * exact)
    # Not exact: the cut (16 nodes) is far smaller than the VPL set.
    assert np.all(error > 1e-4 * exact)


def test_stochastic_lightcuts_split_by_lobes():
    # The split of Cycles' light passes and of the continued camera paths: each
    # connection split by the receiver's lobes, summing to the unsplit estimate, and
    # unbiased per category against the gather's own split.
    scene, accel, vpls, points, connections = _scene_run(True, _glossy_receivers)
    seeds = 64
    with accel:
        exact = gather(accel, vpls, points, connections, scene.radius, 0, split=True)
        splits = [CutGather(STOCHASTIC_LIGHTCUTS, vpls, seed, 0, 16, 0.02)(
            accel, vpls, points, connections, scene.radius, 0, split=True) for seed in range(seeds)]
        unsplit = CutGather(STOCHASTIC_LIGHTCUTS, vpls, 0, 0, 16, 0.02)(accel, vpls, points, connections,
                                                                       scene.radius, 0)
    assert splits[0].shape == (len(points), 3, 3)
    np.testing.assert_allclose(splits[0].sum(axis=1), unsplit, rtol=1e-5, atol=1e-7 * unsplit.max())
    for category in (0, 1):       # diffuse, glossy (no transmission here)
        reference = _block_sums(exact[:, category], points)
        sums = np.stack([_block_sums(s[:, category], points) for s in splits])
        mean, error = sums.mean(axis=0), sums.std(axis=0, ddof=1) / np.sqrt(seeds)
        assert reference.min() > 0
        assert np.all(np.abs(mean - reference) <= 4 * error + 2e-3 * reference)


def test_stochastic_lightcuts_reproducible_over_threads():
    scene, accel, vpls, points, connections = _scene_run(True, _glossy_receivers)
    with accel:
        one = CutGather(STOCHASTIC_LIGHTCUTS, vpls, 1, 0, 8, 0.02)(accel, vpls, points, connections, scene.radius, 0)
        two = CutGather(STOCHASTIC_LIGHTCUTS, vpls, 1, 0, 8, 0.02)(accel, vpls, points, replace(connections, threads=2),
                                                                   scene.radius, 0)
        other = CutGather(STOCHASTIC_LIGHTCUTS, vpls, 2, 0, 8, 0.02)(accel, vpls, points, connections, scene.radius, 0)
    assert np.array_equal(one, two)
    assert not np.array_equal(one, other)


def _tiled_gather(vpls, seed, cut=16, tile_points=8, report=None):
    return CutGather(TILED_STOCHASTIC_LIGHTCUTS, vpls, seed, 0, cut, 0.02, report, tile_points)


def test_tiled_cut_of_every_vpl_is_all():
    # A cut as large as the VPL set holds every VPL as a leaf, drawn with probability 1
    # at its own power: the exact gather, up to float32 rounding in other blocks (the
    # blocks' products are taken about their first VPL: 0.2% at a few grazing pairs).
    scene, accel, vpls, points, connections = _scene_run(True, _glossy_receivers)
    report = RenderReport(None)
    with accel:
        exact = gather(accel, vpls, points, connections, scene.radius, 0)
        tiled = _tiled_gather(vpls, 0, cut=len(vpls), report=report)(accel, vpls, points, connections,
                                                                       scene.radius, 0)
    np.testing.assert_allclose(tiled, exact, rtol=3e-3, atol=1e-6 * exact.max())
    lit = np.count_nonzero(np.max(vpls.power, axis=1) > 0)
    assert report.cut_nodes == lit * report.cut_points
    assert report.cut_points == np.count_nonzero(~bsdf.is_delta(points.params))


def test_tiled_stochastic_lightcuts_split_and_reproducible():
    scene, accel, vpls, points, connections = _scene_run(True, _glossy_receivers)
    vpls.group[:] = np.arange(len(vpls)) % 3
    with accel:
        unsplit = _tiled_gather(vpls, 1)(accel, vpls, points, connections, scene.radius, 0)
        by_group = _tiled_gather(vpls, 1)(accel, vpls, points, connections, scene.radius, 0, groups=3)
        by_lobe = _tiled_gather(vpls, 1)(accel, vpls, points, connections, scene.radius, 0, split=True)
        two = _tiled_gather(vpls, 1)(accel, vpls, points, replace(connections, threads=2), scene.radius, 0)
        other = _tiled_gather(vpls, 2)(accel, vpls, points, connections, scene.radius, 0)
    assert by_group.shape == (len(points), 3, 3) and by_lobe.shape == (len(points), 3, 3)
    # The same draws; float32 sums in another order (the groups' blocks).
    scale = 1e-6 * unsplit.max()
    np.testing.assert_allclose(by_group.sum(axis=1), unsplit, rtol=1e-3, atol=scale)
    np.testing.assert_allclose(by_lobe.sum(axis=1), unsplit, rtol=1e-3, atol=scale)
    assert all(by_group[:, g].max() > 0 for g in range(3))
    assert np.array_equal(unsplit, two)
    assert not np.array_equal(unsplit, other)


@pytest.mark.parametrize("method", [TILED_STOCHASTIC_LIGHTCUTS, STOCHASTIC_LIGHTCUTS, LIGHTCUTS])
def test_cuts_of_unlit_vpls_are_black(method):
    scene, accel, vpls, points, connections = _scene_run(False)
    vpls.power[:] = 0
    with accel:
        out = CutGather(method, vpls, 0, 0, 16, 0.02, None, 8)(accel, vpls, points, connections, scene.radius, 0)
    assert out.shape == (len(points), 3) and not out.any()


def _exact_node_sums(tree, vpls, points, connections, scene):
    """(points, nodes, 3) the exact sum of each node's VPLs' connections at each point,
    without visibility (an accel of one far triangle)."""
    far = 1e3 * scene.radius
    with Accel(np.array([[far, far, far], [far + 1, far, far], [far, far + 1, far]]), np.array([[0, 1, 2]]), 1) as empty:
        leaves = np.flatnonzero(tree.left < 0)
        per_vpl = np.stack([gather(empty, vpls.take(np.array([v])), points, connections, scene.radius, 0)
                            for v in tree.vpl[leaves]], axis=1).astype(np.float64)
    lights = tree.lights
    sums = np.zeros((len(points), len(tree), 3))
    sums[:, leaves] = per_vpl
    emitter = lights.leaf_emitter[leaves]
    for k in range(lights.depth):
        up = lights.path_nodes[emitter, k]
        np.add.at(sums, (slice(None), up[up >= 0]), per_vpl[:, up >= 0])
    return sums


@pytest.mark.parametrize("glossy", [False, True])
def test_lightcuts_node_bounds_hold(glossy):
    # Lambert VPLs (the only ones LIGHTCUTS bounds), diffuse or glossy / layered / bumped receivers.
    scene, accel, vpls, points, connections = _scene_run(False, _glossy_receivers if glossy else None, num_vpls=60,
                                                         size=(8, 6))
    accel.close()
    tree = CutGather(LIGHTCUTS, vpls, 0, 0, 1000, 0.02)._vpl_tree()
    index = np.arange(len(points))
    # The receivers as the gathers see them (_Ends: sorted by kind, float32 Views).
    rec = _Ends.build(index, points.position, points.normal, points.wo, _take_params(points.params, index),
                      ray_offset(scene.radius), layered=True, bump=points.bump())
    receiver = _ReceiverBound(rec, index)
    sums = _exact_node_sums(tree, vpls, points, connections, scene)[rec.index]
    point = np.repeat(np.arange(len(points)), len(tree))
    node = np.tile(np.arange(len(tree)), len(points))
    bound = node_bound(tree, receiver, rec.position.astype(np.float64), rec.normal.astype(np.float64), point, node,
                       connections.bound).reshape(len(points), len(tree), 3)
    inner = tree.left >= 0
    assert sums[:, inner].max() > 0
    # The float32 kernel's rounding (1e-3) above bounds that are tight.
    assert np.all(sums[:, inner] <= bound[:, inner] * (1 + 2e-3) + 1e-9 * sums.max())
    tight = sums[:, inner].mean(axis=2) / np.maximum(bound[:, inner].mean(axis=2), 1e-300)
    assert tight.max() > 0.5          # not vacuous: some bounds are nearly reached


@pytest.mark.parametrize("glossy", [False, True])
def test_lightcuts_error_against_all(glossy):
    # glossy: GGX receivers (layered, bumped) lit by Lambert VPLs, and glossy VPLs (gathered by ALL).
    receivers = _glossy_receivers if glossy else None
    vpl_materials = (lambda p, rng: _mix_materials(p, rng)) if glossy else None
    scene, accel, vpls, points, connections = _scene_run(False, receivers, vpl_materials, num_vpls=1000,
                                                         size=(24, 18))
    report = RenderReport(None)
    with accel:
        exact = gather(accel, vpls, points, connections, scene.radius, 0).astype(np.float64)
        settings = replace(SETTINGS, global_method=LIGHTCUTS)
        estimate = pass_gather(settings, vpls, 0, report)(accel, vpls, points, connections, scene.radius, 0)
    lit = exact.mean(axis=1) > 1e-3 * exact.mean()
    error = np.abs(estimate.mean(axis=1) - exact.mean(axis=1))[lit] / exact.mean(axis=1)[lit]
    # Measured (24x18 Cornell box, 1926 VPLs): 99.5% of the points within cut_error, 797
    # nodes per point; with glossy VPLs (gathered by ALL) all of them. Walter et al.'s
    # criterion alone (each node's bound under cut_error, not their root-sum-square):
    # 72% within, 327 nodes per point.
    assert np.mean(error <= settings.cut_error) >= 0.99
    assert report.cut_nodes <= settings.max_cut * report.cut_points
    assert report.cut_nodes < 0.5 * report.cut_points * len(vpls)
    assert any("glossy and rough glass VPLs" in w for w in report.warnings) == glossy


def test_lightcuts_stop_at_max_cut():
    scene, accel, vpls, points, connections = _scene_run(False, num_vpls=300)
    report = RenderReport(None)
    with accel:
        CutGather(LIGHTCUTS, vpls, 0, 0, 16, 1e-4, report)(accel, vpls, points, connections, scene.radius, 0)
    assert report.cut_nodes == 16 * report.cut_points


def test_vsl_fall_back_to_all_and_say_so():
    report = RenderReport(None)
    settings = replace(SETTINGS, global_method=STOCHASTIC_LIGHTCUTS, use_vsl=True)
    rng = np.random.default_rng(0)
    assert pass_gather(settings, synthetic_vpls(np.zeros((2, 3)), rng), 0, report) is gather
    assert report.warnings == ["STOCHASTIC_LIGHTCUTS does not take virtual spherical lights: the global gather sums "
                               "every VPL (ALL)"]


@pytest.mark.parametrize("method", [STOCHASTIC_LIGHTCUTS, TILED_STOCHASTIC_LIGHTCUTS])
def test_render_reports_the_cut_size(method):
    scene = cornell_box(12, 9, glossy=False)
    settings = replace(SETTINGS, global_method=method, stochastic_cut=16, tile_cut=16, tile_points=8, aa_samples=1)
    result = vpl_engine.render(scene, settings)
    report = result.report
    assert report.cut_points > 0 and report.cut_summary() == f"cut {report.cut_nodes / report.cut_points:.1f} nodes/point"
    assert float(report.cut_summary().split()[1]) <= 16
    # The pipeline's wiring (the unbiasedness is tested above): one estimate of 108
    # pixels, whose noise (16 VPLs a point) is ~5% of the image mean.
    exact = vpl_engine.render(scene, replace(settings, global_method="ALL"))["VPL Global"][..., :3].mean()
    assert abs(result["VPL Global"][..., :3].mean() / exact - 1) < 0.2


def test_split_results_fall_back_to_all(monkeypatch):
    # gather.gather's opt-in keywords that split its result (light groups; lobes for LIGHTCUTS) go to it.
    from vpl_engine import gather as gather_module
    calls = []
    monkeypatch.setattr(gather_module, "gather", lambda *args, **kw: calls.append(kw) or "exact")
    report = RenderReport(None)
    rng = np.random.default_rng(0)
    vpls = synthetic_vpls(np.zeros((2, 3)), rng)
    gatherer = CutGather(STOCHASTIC_LIGHTCUTS, vpls, 0, 0, 8, 0.02, report)
    connections = Connections(bound=1.0)
    assert gatherer(None, vpls, None, connections, 1.0, 0, groups=3) == "exact"
    assert calls[0]["groups"] == 3
    assert report.warnings == ["STOCHASTIC_LIGHTCUTS does not split the global component (groups): its gather "
                               "sums every VPL (ALL)"]
    # A lightcut's cluster estimates are not split by lobes (stochastic lightcuts' are).
    assert CutGather(LIGHTCUTS, vpls, 0, 0, 8, 0.02, report)(None, vpls, None, connections, 1.0, 0,
                                                             split=True) == "exact"
    assert calls[1]["split"]
    assert report.warnings[1] == ("LIGHTCUTS does not split the global component (split): its gather sums "
                                  "every VPL (ALL)")
