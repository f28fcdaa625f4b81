"""The gather's float32 block kernel (dense GGX factors, matrix products) against a
float64 brute force over every point-VPL pair with bsdf.evaluate, for mixed Lambert /
glossy receivers and VPLs, and with rough glass among them (its float64 path), with
mapped receiver normals (Bump Map Correction), and bsdf.ggx_factors against bsdf.evaluate."""
from dataclasses import replace
from pathlib import Path
import sys

import numpy as np
import pytest

from vpl_engine import bsdf
from vpl_engine.accel import Accel
from vpl_engine.distribute import make_vpls
from vpl_engine.gather import Connections, clamp_bound, gather
from vpl_engine.lights import LightSampler
from vpl_engine.settings import Settings
from vpl_engine.surface import bump_alpha2, ray_offset

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from gather_throughput import cornell_box, gbuffer  # noqa: E402


def _mix_materials(params, rng):
    """Every third entry pure Lambert, the others GGX of random roughness and colour; every
    other entry with a specular layer over its diffuse (so Lambert ones with one too)."""
    n = len(params)
    lambert = np.arange(n) % 3 == 0
    params.spec_tint = np.where(lambert[:, None], 0, rng.uniform(0.2, 1, (n, 3))).astype(np.float32)
    params.spec_f0 = rng.uniform(0.02, 0.9, (n, 3)).astype(np.float32)
    params.alpha = (rng.uniform(0.1, 0.8, n) ** 2).astype(np.float32)
    _add_layers(params, rng, np.arange(n) % 2 == 0)
    return params


def _add_layers(params, rng, rows):
    n = len(params)
    params.layer_weight = np.where(rows, rng.uniform(0.5, 1, n), 0).astype(np.float32)
    params.layer_f0 = rng.uniform(0.02, 0.15, (n, 3)).astype(np.float32)
    params.layer_ior = rng.uniform(1.3, 2.5, n).astype(np.float32)
    params.layer_multiscatter = (rng.random(n) < 0.5).astype(np.float32)


def _add_rough_glass(params, rng, rows, bare):
    """Rough glass at `rows` (half of it seen from inside, half with Multiscatter GGX),
    without any other lobe if `bare`, else under a diffuse."""
    n = len(params)
    params.transmission = np.where(rows, rng.uniform(0.5, 1, n), 0).astype(np.float32)
    params.ior = np.where(rng.random(n) < 0.5, 1.5, 1 / 1.5).astype(np.float32)
    params.transmission_tint = rng.uniform(0.3, 1, (n, 3)).astype(np.float32)
    params.multiscatter = (rng.random(n) < 0.5).astype(np.float32)
    params.alpha = np.where(rows, rng.uniform(0.1, 0.9, n) ** 2, params.alpha).astype(np.float32)
    if bare:
        for lobe in (params.diffuse, params.spec_tint):
            lobe[rows] = 0
        params.layer_weight[rows] = 0
    return params


def _brute_force(accel, vpls, points, bound, eps, squared=False):
    """sum_j power_j f_y f_x min(G, b) V per point (of its squares if `squared`), in float64,
    one VPL at a time; rough glass ends take light from both sides, the VPLs' as light
    samples where they came straight from an emitter (bsdf `sampled`)."""
    out = np.zeros((len(points), 3))
    x = points.position.astype(np.float64)
    glass_x, glass_y = bsdf.has_rough_glass(points.params), bsdf.has_rough_glass(vpls.params)
    for j in range(len(vpls)):
        y = np.broadcast_to(vpls.position[j].astype(np.float64), x.shape)
        w = y - x
        d = np.linalg.norm(w, axis=1)
        wi = w / d[:, None]
        cos_x = np.sum(points.normal * wi, axis=1)
        cos_y = -wi @ vpls.normal[j].astype(np.float64)
        keep = ((cos_x > 0) | glass_x) & ((cos_y > 0) | glass_y[j])
        keep[keep] = ~accel.occluded_between(x[keep], points.normal[keep], y[keep],
                                             np.broadcast_to(vpls.normal[j], x.shape)[keep], eps)
        g = np.minimum(np.abs(cos_x * cos_y) / d ** 2, bound)
        py = vpls.params.take(np.full(len(x), j))
        f_y = bsdf.evaluate(py, np.broadcast_to(vpls.normal[j], x.shape), np.broadcast_to(vpls.incoming[j], x.shape), -wi,
                            adjoint=True, sampled=vpls.depth[j] > 1)
        f_x = bsdf.evaluate(points.params, points.normal, points.wo, wi, sampled=True, bump=points.bump())
        out += np.where(keep[:, None], f_x * f_y * vpls.power[j] * g[:, None], 0.0) ** (1 + squared)
    return out


def _map_normals(points, rng):
    """Two thirds of the points' normals tilted up to ~55 degrees (kept on wo's side) as
    if mapped, half of those with Bump Map Correction. Not on the box's edges: a normal
    tilted there towards the other wall sees VPLs in that wall's plane, whose cosines
    float32 cannot tell from 0 (as it cannot for any shading normal there)."""
    n = len(points)
    smooth = points.normal
    tilted = smooth + rng.uniform(-0.8, 0.8, (n, 3))
    tilted /= np.linalg.norm(tilted, axis=1, keepdims=True)
    x = points.position
    bounds = np.isclose(x, x.min(axis=0), atol=1e-3) | np.isclose(x, x.max(axis=0), atol=1e-3)
    edge = np.sum(bounds, axis=1) >= 2
    mapped = (np.arange(n) % 3 != 0) & ~edge & (np.sum(tilted * points.wo, axis=1) > 0)
    points.normal = np.where(mapped[:, None], tilted, smooth)
    points.smooth_normal = smooth
    points.bump_alpha2 = bump_alpha2(smooth, points.normal, mapped & (np.arange(n) % 2 == 0))


def _gather_and_brute_force(seed, threads, materials, squared=False, mapped=False):
    """(gather, _brute_force, G-buffer points, VPLs) on a small glossy Cornell box whose points'
    and VPLs' params `materials(params, rng)` changes, and the points' normals
    _map_normals if `mapped`; small blocks, so that many mix Lambert, glossy and rough
    glass rows and columns."""
    rng = np.random.default_rng(seed)
    scene = cornell_box(16, 12, glossy=True)
    settings = Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", num_vpls=300, vpl_passes=1, max_bounces=3, clamp=0.1, threads=threads)
    with Accel(scene.vertices, scene.triangles, threads) as accel:
        vpls = make_vpls(scene, accel, LightSampler(scene), settings, 0)
        points = gbuffer(scene, accel)
        for ends in (points, vpls):
            materials(ends.params, rng)
        if mapped:
            _map_normals(points, rng)
        connections = Connections.of(replace(settings, memory_budget_mb=64), scene.radius, 0)
        result = gather(accel, vpls, points, connections, scene.radius, 0, squared=squared)
        reference = _brute_force(accel, vpls, points, clamp_bound(settings, scene.radius, 0), ray_offset(scene.radius),
                                 squared)
    return result, reference, points, vpls


@pytest.mark.parametrize("threads, squared, mapped", [(1, False, False), (2, False, False), (2, True, False),
                                                     (1, False, True)])
def test_block_kernel_matches_float64_brute_force(threads, squared, mapped):
    result, reference, _, _ = _gather_and_brute_force(5, threads, _mix_materials, squared, mapped)
    assert reference.mean() > 0
    # float32 against float64 (a square doubles the relative error), visibility identical
    # up to rays grazing an edge.
    rtol = 1e-3 * (1 + squared)
    np.testing.assert_allclose(result.sum(axis=0), reference.sum(axis=0), rtol=rtol)
    close = np.isclose(result, reference, rtol=2 * rtol, atol=1e-4 * reference.max())
    assert close.mean() > 0.99


@pytest.mark.parametrize("threads, bare, mapped", [(1, True, False), (2, False, False), (1, False, True)])
def test_rough_glass_blocks_match_float64_brute_force(threads, bare, mapped):
    # The rough glass path (bsdf.GlassView) against bsdf.evaluate, at receivers and VPLs
    # mixed with Lambert and glossy ones.
    def materials(params, rng):
        _add_rough_glass(_mix_materials(params, rng), rng, np.arange(len(params)) % 4 == 1, bare)
    result, reference, points, vpls = _gather_and_brute_force(6, threads, materials, mapped=mapped)
    assert np.any(vpls.depth[bsdf.has_rough_glass(vpls.params)] == 1)     # light samples too
    glass = bsdf.has_rough_glass(points.params)
    assert reference[glass].mean() > 0.1 * reference.mean()
    np.testing.assert_allclose(result.sum(axis=0), reference.sum(axis=0), rtol=1e-3)
    np.testing.assert_allclose(result[glass].sum(axis=0), reference[glass].sum(axis=0), rtol=1e-3)
    assert np.isclose(result, reference, rtol=2e-3, atol=1e-4 * reference.max()).mean() > 0.99


def test_ggx_factors_reproduce_evaluate_in_float32():
    rng = np.random.default_rng(6)
    n = 4096
    normal = np.broadcast_to([0.0, 0.0, 1.0], (n, 3))

    def upper(v):
        v = v / np.linalg.norm(v, axis=1, keepdims=True)
        v[:, 2] = np.abs(v[:, 2])
        return v
    wo, wi = upper(rng.normal(size=(n, 3))), upper(rng.normal(size=(n, 3)))
    p = bsdf.BSDFParams(diffuse=rng.random((n, 3)).astype(np.float32), spec_tint=rng.random((n, 3)).astype(np.float32),
                        spec_f0=rng.random((n, 3)).astype(np.float32),
                        alpha=(rng.uniform(0.1, 1, n) ** 2).astype(np.float32),
                        transmission=np.zeros(n, np.float32), ior=np.full(n, 1.5, np.float32),
                        transmission_tint=np.ones((n, 3), np.float32))
    v = bsdf.view(p, normal, wo, np.float32)
    s, t = bsdf.ggx_factors(v.cos_o, v.alpha2, v.smith_o, wi[:, 2].astype(np.float32),
                            np.sum(wo * wi, axis=1).astype(np.float32))
    assert s.dtype == np.float32
    f = (v.diffuse + v.spec_base * s + v.spec_edge * t).T
    np.testing.assert_allclose(f, bsdf.evaluate(p, normal, wo, wi), rtol=2e-4)


@pytest.mark.parametrize("transposed", [False, True])
def test_transposed_gather_swaps_camera_and_light_ends(transposed):
    # Sum over pairs of power_q f_p f_q G, once gathered at points P from VPLs Q, once
    # (transposed) at the light-path vertices Q from "VPLs" at P: the same double sum
    # only if the refractions of both ends swap their camera and adjoint forms (and the
    # VPLs' light-sample form, as they come straight from an emitter).
    from test_bsdf import params
    from vpl_engine.surface import SurfacePoints
    from vpl_engine.vpls import VPLSet
    rng = np.random.default_rng(8)

    def ends(n):
        normal = rng.normal(size=(n, 3))
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        side = rng.normal(size=(n, 3))
        side -= np.sum(side * normal, axis=1, keepdims=True) * normal
        direction = normal + 0.8 * side / np.linalg.norm(side, axis=1, keepdims=True)
        p = params(n, diffuse=0.2, transmission=0.8, alpha=0.3, ior=np.where(np.arange(n) % 2, 1.5, 1 / 1.5))
        _add_layers(p, rng, np.arange(n) % 3 > 0)
        return (rng.uniform(-1, 1, (n, 3)).astype(np.float32), normal.astype(np.float32),
                (direction / np.linalg.norm(direction, axis=1, keepdims=True)).astype(np.float32), p)

    def as_points(position, normal, direction, p):
        n = len(position)
        return SurfacePoints(position, normal, normal, direction, p, np.zeros(n, np.int32), np.full(n, -1, np.int64),
                             np.ones((n, 3)))

    def as_vpls(position, normal, direction, p, power):
        return VPLSet(position, normal, direction, power.astype(np.float32), p, np.ones(len(position), np.int32))
    camera, light = ends(40), ends(30)
    power = rng.uniform(0.5, 1.5, (30, 3))
    settings = Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", clamp=0.0, threads=1)
    far = np.array([[50, 50, 50], [51, 50, 50], [50, 51, 50]], np.float32)     # nothing occludes
    with Accel(far, np.array([[0, 1, 2]], np.int32), 1) as accel:
        connections = Connections.of(settings, 1.0, 0)
        at_camera = gather(accel, as_vpls(*light, power), as_points(*camera), connections, 1.0, 0)
        at_light = gather(accel, as_vpls(*camera, np.ones((40, 3))), as_points(*light), connections, 1.0, 0,
                          transposed=transposed, from_emitter=np.ones(30, bool) if transposed else None)
    forward, backward = at_camera.astype(np.float64).sum(axis=0), (at_light * power).sum(axis=0)
    if transposed:
        np.testing.assert_allclose(backward, forward, rtol=1e-4)
    else:
        assert not np.allclose(backward, forward, rtol=1e-2)
