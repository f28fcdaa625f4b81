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
from .light_passes import lobe_split, without_lobes
from .surface import interaction, ray_offset, scatters, take_hits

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
    materials = scene.materials
    count = len(materials.roughness)
    if not _routes(settings) or count == 0:
        return False
    params = bsdf.params_at(materials, np.arange(count, dtype=np.int32), np.zeros((count, 2), np.float32))
    varying = np.any(np.asarray(materials.roughness_texture) >= 0) or bsdf.has_programs(materials)
    return bool(varying or sharp(params, settings).any())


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
    when first needed and kept for the pass's G-buffer chunks and AA samples."""

    def __init__(self, vpl_set, settings, pass_index, report):
        self.vpl_set, self.settings, self.pass_index, self.report = vpl_set, settings, pass_index, report

    @cached_property
    def vpls(self):
        vpl_set = self.vpl_set
        return vpl_set.take(np.flatnonzero(vpl_set.depth < self.settings.max_bounces)) if len(vpl_set) else vpl_set

    @cached_property
    def gather(self):
        """A function with gather_in_pieces' arguments (interleaved as the camera points' gather)."""
        from .lightcuts import in_pieces, pass_gather
        settings = self.settings
        return interleave.interleaved(in_pieces(pass_gather(settings, self.vpls, self.pass_index, self.report)),
                                      interleave.subset_count(settings), settings.seed)


def continuation(scene, accel, lights, at_hits, points, settings, connections, pass_index, vpl_passes, sample,
                 cancel=None, groups=0, split=False, has_sharp=True):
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
    `has_sharp`: scene_has_sharp (without, no y is sharp)."""
    n = len(points)
    shape = ((groups,) if groups else ()) + ((3, 3) if split else (3,))
    out = np.zeros((n,) + shape)
    if n == 0 or not _routes(settings):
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
    share = paths_in_set(settings.num_vpls, vpl_passes, pass_index) / max(1, settings.num_vpls)
    light = direct_lighting_in_pieces(accel, lights, y, lambda d: y_draw(3 + d), settings.direct_samples, eps,
                                      connections.threads, by_group=by_group, split=True) * share
    if len(at_hits.vpls):
        # Connected at y as local VPLs are (local_clamp), so that with it 0 the
        # continuations add no clamp of their own.
        at_y = replace(connections, bound=scale_free_bound(settings.local_clamp, scene.radius))
        receivers = sharp_dropped(y, settings) if has_sharp else y
        light = light + at_hits.gather(accel, at_hits.vpls, receivers, at_y, scene.radius, pass_index, cancel,
                                       groups=groups, split=True)
    every, glossy = light.sum(axis=-2), light[..., GLOSSY, :] * y_sharp.reshape((-1,) + (1,) * (light.ndim - 2))

    def weighted(w, rgb):
        return (w[:, None] if by_group else w) * rgb
    routed_part = weighted(through_routed, every)
    kept_part = weighted(kept, glossy)
    if split:
        out[go] = lobe_split(p_go, points.normal[go], points.wo[go], wi[go], kept_part, sampled=True)
        out[go, ..., GLOSSY, :] += routed_part
    else:
        out[go] = routed_part + kept_part
    return out
