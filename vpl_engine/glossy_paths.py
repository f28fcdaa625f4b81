"""Sharp glossy receivers: their GGX lobe's indirect light by continued camera paths
(docs/ALGORITHMS.md 21).

A clamped VPL bounds G but not the receiver's BSDF: a GGX lobe of roughness 0.15 peaks
hundreds of times above a Lambert's 1/pi, so the one VPL that falls in a receiver's
lobe makes a spike (glossy_kitchen: 90% of its error in 0.1% of the pixels, in Glossy
Indirect). At such receivers (`routed`: the lobe's peak, relative to Lambert's, above
settings.glossy_route) the gather and the local component see the BSDF without its GGX
lobe (`without_routed`), and the lobe's share comes from `continuation`: per VPL pass,
one direction sampled from the GGX lobe alone, and at its hit y the light y reflects
towards x, the direct light (light and BSDF samples with MIS) and the pass's VPLs of
depth <= max_bounces - 1 gathered with the pass's clamp. What x sees of emitters through
its lobe stays direct light's (its BSDF samples hit them). The lobes sum to the full
BSDF: the estimate is the unrouted one's, apart from the clamp at y (the local component
restores the clamp at x only).
"""
from dataclasses import replace
from functools import cached_property

import numpy as np

from . import bsdf, interleave, sampling
from .accel import spawn
from .direct import direct_lighting_in_pieces
from .distribute.light_tracing import paths_in_set
from .gather import position_keys, scale_free_bound
from .light_groups import weighted
from .light_passes import lobe_split, without_lobes
from .surface import SurfacePoints, interaction, ray_offset, scatters, take_hits

# Light-pass category of the routed light (light_passes: diffuse, glossy, transmission).
GLOSSY = 1
# The view at which a surface's GGX peak decides whether VPLs emit through it (sharp).
SHARP_COS = 0.5


def routed(points, settings):
    """(N,) bool: the points (SurfacePoints) whose GGX lobe `continuation` estimates whole
    (their peak towards their own wo). Not with virtual spherical lights (they stay
    bounded at glossy receivers) nor at rough glass (its lobes share the roughness and are
    gathered together)."""
    if not _routes(settings) or len(points) == 0:
        return np.zeros(len(points), bool)
    params = points.params
    peaked = bsdf.glossy_peak_ratio(params, points.normal, points.wo) > settings.glossy_route
    return peaked & ~bsdf.has_rough_glass(params) & ~bsdf.is_delta(params)


def sharp(params, settings):
    """(N,) bool: surfaces (BSDFParams) whose GGX lobe VPLs do not emit through: its peak
    seen at n.w = SHARP_COS (a property of the surface alone, so the VPLs on it and the
    continuations that reach it agree on it), above glossy_route."""
    if not _routes(settings) or len(params) == 0:
        return np.zeros(len(params), bool)
    view = np.zeros((len(params), 3))
    view[:, 2] = SHARP_COS
    normal = np.zeros((len(params), 3))
    normal[:, 2] = 1.0
    return (bsdf.glossy_peak_ratio(params, normal, view) > settings.glossy_route) & ~bsdf.has_rough_glass(params)


def scene_has_sharp(scene, settings):
    """Whether any surface of `scene` may be sharp: a material whose constant inputs are
    (at uv 0), or whose roughness comes from a texture or a node graph. Decided per scene,
    not from a VPL set, so that the VPLs drop their sharp lobes exactly where the
    continuations pick them up; without any, the continuations serve the routed points
    alone, and a scene with neither pays for nothing."""
    return _routes(settings) and _any_material(scene, lambda params: sharp(params, settings))


def scene_has_delta(scene):
    """Whether any surface of `scene` may have a delta lobe (a mirror, smooth glass), as
    scene_has_sharp decides it: only then do continued paths look for delta chains."""
    return _any_material(scene, bsdf.has_delta_lobe)


def _any_material(scene, test):
    """Whether test(BSDFParams) -> (N,) bool holds for a material of `scene` at uv 0, or
    one's roughness comes from a texture or a node graph (it may hold somewhere)."""
    materials = scene.materials
    count = len(materials.roughness)
    if count == 0:
        return False
    params = bsdf.params_at(materials, np.arange(count, dtype=np.int32), np.zeros((count, 2), np.float32))
    varying = np.any(np.asarray(materials.roughness_texture) >= 0) or bsdf.has_programs(materials)
    return bool(varying or test(params).any())


def _routes(settings):
    return settings.glossy_route > 0 and not settings.use_vsl


def _without_glossy(params, mask):
    """params with the GGX lobe of the `mask` entries dropped."""
    if not mask.any():
        return params
    dropped = without_lobes(params, glossy=True)
    keep = ~mask[:, None]
    return replace(params, **{name: np.where(keep, getattr(params, name), getattr(dropped, name))
                              for name in ("spec_tint", "spec_dielectric", "spec_f82")})


def without_routed(points, mask):
    """`points` with the GGX lobe of the `mask` ones dropped (what the gather and the local
    component see of them)."""
    return points if not mask.any() else replace(points, params=_without_glossy(points.params, mask))


def without_sharp(vpl_set, settings):
    """`vpl_set` with the GGX lobe of its VPLs on sharp surfaces dropped: that light reaches
    the camera points through `continuation`."""
    if not _routes(settings):
        return vpl_set
    mask = sharp(vpl_set.params, settings)
    return vpl_set if not mask.any() else replace(vpl_set, params=_without_glossy(vpl_set.params, mask))


def sharp_dropped(points, settings):
    """SurfacePoints (local VPLs) with the GGX lobe of sharp surfaces dropped."""
    return without_routed(points, sharp(points.params, settings))


class HitGather:
    """What the continued camera paths of one VPL pass gather at their hits y: the pass's
    VPLs of depth <= max_bounces - 1 (the whole set: the light that reaches y through a
    sharp lobe is y's as well), by the pass's global method (lightcuts.pass_gather), made
    when first needed and kept for the pass's G-buffer chunks and AA samples; up_to() has
    the shallower ones that the later hits of delta chains gather (through_delta)."""

    def __init__(self, vpl_set, settings, pass_index, report):
        self.vpl_set, self.settings, self.pass_index, self.report = vpl_set, settings, pass_index, report
        self._up_to = {}

    @cached_property
    def vpls(self):
        vpl_set = self.vpl_set
        return vpl_set.take(np.flatnonzero(vpl_set.depth < self.settings.max_bounces)) if len(vpl_set) else vpl_set

    def up_to(self, depth):
        """(VPLs of `vpls` of depth <= `depth`, a gather of theirs as `gather`), made once
        per depth (a lightcut gather builds its tree over the set it is made for)."""
        if depth not in self._up_to:
            vpls = self.vpls
            vpls = vpls.take(np.flatnonzero(vpls.depth <= depth)) if len(vpls) else vpls
            self._up_to[depth] = vpls, self._gather_of(vpls) if len(vpls) else None
        return self._up_to[depth]

    @cached_property
    def gather(self):
        """A function with gather_in_pieces' arguments (interleaved by the hits' positions)."""
        return self._gather_of(self.vpls)

    def _gather_of(self, vpls):
        return interleave.hit_gather(self.settings, vpls, self.pass_index, self.report)


def continuation(scene, accel, lights, at_hits, points, settings, connections, pass_index, vpl_passes, sample,
                 cancel=None, groups=0, split=False, has_sharp=True, has_delta=False):
    """The light the gather leaves to camera paths at `points` (SurfacePoints, non-delta)
    for VPL pass `pass_index` of `vpl_passes`: shaped as gather()'s result with `groups`
    and `split`, float64. One direction per point from its whole BSDF; at the hit y, the
    light y reflects towards x (direct light, with MIS, and the VPLs of the pass's
    HitGather `at_hits`, which y receives without a sharp GGX lobe: a VPL in it would
    spike as at x; split by y's lobes): all of it through the routed GGX
    lobes of x, its GGX lobe's share through the rest of x's BSDF where y is sharp. The
    direct light at y is weighted by the pass's share of the light paths, as its VPLs
    are, so the passes sum to one estimate;
    `connections` are the pass's (their seed and threads, over which y's light runs in
    pieces; at y the bound is local_clamp's).
    `has_sharp`: scene_has_sharp (without, no y is sharp). `has_delta`: scene_has_delta;
    with it, where y has a delta lobe the path follows it (through_delta)."""
    n = len(points)
    shape = ((groups,) if groups else ()) + ((3, 3) if split else (3,))
    out = np.zeros((n,) + shape)
    if n == 0 or not (_routes(settings) or has_delta):
        return out
    eps = ray_offset(scene.radius)
    is_routed = routed(points, settings)
    gathered = _without_glossy(points.params, is_routed)
    keys = position_keys(points.position)
    draw = sampling.pixel_rng(settings.seed, sampling.STREAM_GLOSSY, keys, pass_index * 4096 + sample)
    u = np.stack([draw(d) for d in range(3)], axis=1)
    bump = points.bump()
    wi, weight, pdf, delta = bsdf.sample(points.params, points.normal, points.wo, u, bump=bump)
    go = np.flatnonzero(~delta & (pdf > 0) & scatters(points, wi) & np.any(weight > 0, axis=1))
    origins = spawn(points.position[go], points.geo_normal[go], wi[go], eps)
    hits = accel.intersect(origins, wi[go], 0.0, np.full(len(go), np.inf))
    found = np.flatnonzero(hits.hit)
    y = interaction(scene, take_hits(hits, found), origins[found], wi[go[found]])
    go = go[found]
    share = paths_in_set(settings.num_vpls, vpl_passes, pass_index) / max(1, settings.num_vpls)
    # Hits are connected as local VPLs are (local_clamp), so that with it 0 the
    # continuations add no clamp of their own.
    at_y = replace(connections, bound=scale_free_bound(settings.local_clamp, scene.radius))
    if has_delta:
        chain = np.flatnonzero(bsdf.has_delta_lobe(y.params))
        if len(chain):
            rows = go[chain]
            light = through_delta(scene, accel, lights, at_hits, y.take(chain), weight[rows], keys[rows], settings,
                                  at_y, pass_index, sample, share, cancel, groups, has_sharp)
            if split:
                light = lobe_split(points.params.take(rows), points.normal[rows], points.wo[rows], wi[rows], light,
                                   sampled=True, bump=None if bump is None else (bump[0][rows], bump[1][rows]))
            out[rows] += light
    y_sharp = sharp(y.params, settings) & has_sharp
    wanted = np.flatnonzero(~bsdf.is_delta(y.params) & (is_routed[go] | y_sharp))
    y, go, y_sharp = y.take(wanted), go[wanted], y_sharp[wanted]
    if len(go) == 0:
        return out
    # x's BSDF value towards y, the part the gather keeps and the routed GGX lobe's.
    p_go = gathered.take(go)
    cos = np.abs(np.sum(points.normal[go] * wi[go], axis=1))
    kept = bsdf.evaluate(p_go, points.normal[go], points.wo[go], wi[go], sampled=True,
                         bump=None if bump is None else (bump[0][go], bump[1][go])) * (cos / pdf[go])[:, None]
    through_routed = weight[go] - kept
    by_group = groups > 0
    y_draw = sampling.pixel_rng(settings.seed, sampling.STREAM_GLOSSY, keys[go], pass_index * 4096 + sample)
    light = direct_lighting_in_pieces(accel, lights, y, lambda d: y_draw(3 + d), settings.direct_samples, eps,
                                      connections.threads, by_group=by_group, split=True) * share
    if len(at_hits.vpls):
        receivers = sharp_dropped(y, settings) if has_sharp else y
        light = light + at_hits.gather(accel, at_hits.vpls, receivers, at_y, scene.radius, pass_index, cancel,
                                       groups=groups, split=True)
    every, glossy = light.sum(axis=-2), light[..., GLOSSY, :] * y_sharp.reshape((-1,) + (1,) * (light.ndim - 2))
    routed_part = weighted(through_routed, every)
    kept_part = weighted(kept, glossy)
    if split:
        out[go] = lobe_split(p_go, points.normal[go], points.wo[go], wi[go], kept_part, sampled=True)
        out[go, ..., GLOSSY, :] += routed_part
    else:
        out[go] = routed_part + kept_part
    return out


def through_delta(scene, accel, lights, at_hits, y, throughput, keys, settings, hit_connections, pass_index,
                  sample, share, cancel=None, groups=0, has_sharp=True):
    """The light reaching the continued paths' first hits `y` (SurfacePoints with a delta
    lobe) through their delta lobes, towards where the paths came from, times
    `throughput` (N,3): float64 (N,3) or (N, groups, 3). The VPLs' straight connections
    never reach through a delta lobe, so this is light no other estimate has (caustics:
    a lamp's light off a mirror onto a wall). The paths follow mirrors and smooth glass
    (bsdf.sample_delta) and count the emission each delta bounce sees; at a non-delta
    surface z they take its direct light and the pass's VPLs of the depths the bounce
    limit leaves (gathered as at continued hits, without a sharp GGX lobe), and sample
    z's BSDF once more, going on where that reaches a delta lobe (the light z itself
    receives through one). Direct light and emission are weighted by `share`, the pass's
    share of the light paths, as continuation()'s. `keys`: the paths' sample keys
    (gather.position_keys of their camera points); `hit_connections`: how the hits
    connect to VPLs (continuation()'s, with local_clamp's bound) and the threads."""
    by_group = groups > 0
    eps = ray_offset(scene.radius)
    limit = settings.max_bounces
    light = np.zeros((len(y),) + ((groups,) if by_group else ()) + (3,))
    # The paths at a delta lobe: their rows of `light`, throughput and the vertex's
    # number from the camera point (its first hit is 1; light leaving vertex v towards
    # the camera point has bounced v times, at most `limit`).
    index, vertex = np.arange(len(y)), np.ones(len(y), np.int64)
    # Every step raises each path's vertex number by one at least.
    for step in range(limit):
        if len(index) == 0:
            break
        counter = (pass_index * 4096 + sample) * 64 + step
        u = sampling.pixel_rng(settings.seed, sampling.STREAM_DELTA_CHAIN, keys[index], counter)(0)
        wi, weight, valid = bsdf.sample_delta(y.params, y.normal, y.wo, u)
        # Reflections leave above the geometric surface, refractions below it (as the camera's).
        same_side = (np.sum(y.geo_normal * wi, axis=1) > 0) == (np.sum(y.normal * wi, axis=1) > 0)
        go = np.flatnonzero(valid & same_side & bsdf.any_positive(weight))
        index, vertex, throughput, wi = index[go], vertex[go] + 1, throughput[go] * weight[go], wi[go]
        origins = spawn(y.position[go], y.geo_normal[go], wi, eps)
        hits = accel.intersect(origins, wi, 0.0, np.full(len(go), np.inf))
        # A path whose z has both kinds of lobe goes on twice (add.at: its rows repeat).
        np.add.at(light, index, weighted(throughput, lights.emitted(origins, wi, hits, by_group=by_group)) * share)
        found = np.flatnonzero(hits.hit & (vertex <= limit))
        z = interaction(scene, take_hits(hits, found), origins[found], wi[found])
        index, vertex, throughput = index[found], vertex[found], throughput[found]
        on = np.flatnonzero(bsdf.has_delta_lobe(z.params))
        chains = [(z.take(on), index[on], vertex[on], throughput[on])]
        shaded = np.flatnonzero(~bsdf.is_delta(z.params))
        if len(shaded):
            z, index, vertex, throughput = z.take(shaded), index[shaded], vertex[shaded], throughput[shaded]
            z_draw = sampling.pixel_rng(settings.seed, sampling.STREAM_DELTA_CHAIN, keys[index], counter)
            reflected = direct_lighting_in_pieces(accel, lights, z, lambda dim: z_draw(4 + dim),
                                                  settings.direct_samples, eps, hit_connections.threads,
                                                  by_group=by_group) * share
            receivers = sharp_dropped(z, settings) if has_sharp else z
            for v in np.unique(vertex):
                # A VPL of depth d lights z with d bounces; the camera point sees them after v more.
                vpls, gather = at_hits.up_to(limit - v)
                rows = np.flatnonzero(vertex == v)
                if len(vpls):
                    reflected[rows] += gather(accel, vpls, receivers.take(rows), hit_connections, scene.radius,
                                              pass_index, cancel, groups=groups)
            np.add.at(light, index, weighted(throughput, reflected))
            chains.append(_into_delta(scene, accel, z, index, vertex, throughput, z_draw, limit, eps))
        y = SurfacePoints.concatenate([chain[0] for chain in chains])
        index, vertex, throughput = (np.concatenate([chain[k] for chain in chains]) for k in (1, 2, 3))
    return light


def _into_delta(scene, accel, z, index, vertex, throughput, draw, limit, eps):
    """One sample of the BSDFs of `z` (non-delta SurfacePoints, vertex numbers `vertex`),
    kept where it reaches a delta lobe within the bounce limit: (those hits, their paths'
    index, vertex and throughput)."""
    again = np.flatnonzero(vertex < limit)
    z = z.take(again)
    u = np.stack([draw(1 + dim)[again] for dim in range(3)], axis=1)
    wi, weight, pdf, delta = bsdf.sample(z.params, z.normal, z.wo, u, bump=z.bump())
    go = np.flatnonzero(~delta & (pdf > 0) & scatters(z, wi) & bsdf.any_positive(weight))
    origins = spawn(z.position[go], z.geo_normal[go], wi[go], eps)
    hits = accel.intersect(origins, wi[go], 0.0, np.full(len(go), np.inf))
    found = np.flatnonzero(hits.hit)
    w = interaction(scene, take_hits(hits, found), origins[found], wi[go[found]])
    on = np.flatnonzero(bsdf.has_delta_lobe(w.params))
    rows = go[found[on]]
    return w.take(on), index[again[rows]], vertex[again[rows]] + 1, throughput[again[rows]] * weight[rows]
