"""Sharp glossy receivers: their GGX lobe's indirect light by continued camera paths
(docs/ALGORITHMS.md 20).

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

import numpy as np

from . import bsdf, sampling
from .accel import spawn
from .direct import direct_lighting
from .distribute.light_tracing import paths_in_set
from .gather import gather, position_keys
from .light_passes import without_lobes
from .surface import interaction, ray_offset, scatters, take_hits

# Light-pass category of the routed light (light_passes: diffuse, glossy, transmission).
GLOSSY = 1
# n.wo floor of the peak estimate (grazing views).
MIN_COS = 0.05


def _luminance(rgb):
    return rgb[:, 0] * 0.2126 + rgb[:, 1] * 0.7152 + rgb[:, 2] * 0.0722


def peak_ratio(params, normal, wo):
    """(N,) the GGX lobe's f cos at its peak over a white Lambert's cos / pi, about
    F(wo) / (4 alpha^2 n.wo) (D peaks at 1 / (pi alpha^2)); 0 without a rough GGX lobe."""
    cos_o = np.clip(np.sum(normal * wo, axis=1), MIN_COS, 1.0)
    fresnel = _luminance(bsdf.glossy_fresnel(params, cos_o))
    alpha = np.maximum(params.alpha.astype(np.float64), bsdf.ALPHA_DELTA)
    return np.where(bsdf.has_glossy(params), fresnel / (4.0 * alpha * alpha * cos_o), 0.0)


def routed(points, settings):
    """(N,) bool: the points (SurfacePoints) whose GGX lobe `continuation` estimates. Not
    with virtual spherical lights (they stay bounded at glossy receivers) nor at rough
    glass (its lobes share the roughness and are gathered together)."""
    if settings.glossy_route <= 0 or settings.use_vsl or len(points) == 0:
        return np.zeros(len(points), bool)
    params = points.params
    return (peak_ratio(params, points.normal, points.wo) > settings.glossy_route) & ~bsdf.has_rough_glass(params) \
        & ~bsdf.is_delta(params)


def without_routed(points, mask):
    """`points` with the GGX lobe of the `mask` ones dropped (what the gather and the local
    component see of them)."""
    if not mask.any():
        return points
    dropped = without_lobes(points.params, glossy=True)
    keep = ~mask[:, None]
    params = replace(points.params, **{name: np.where(keep, getattr(points.params, name), getattr(dropped, name))
                                       for name in ("spec_tint", "spec_dielectric", "spec_f82")})
    return replace(points, params=params)


def continuation(scene, accel, lights, vpl_set, points, settings, connections, pass_index, vpl_passes, sample,
                 cancel=None, groups=0, split=False):
    """The GGX lobe's indirect light at `points` (all routed) for VPL pass `pass_index` of
    `vpl_passes`: shaped as gather()'s result with `groups` and `split` (the light in
    the glossy category), float64. The direct light at y is weighted by the pass's share
    of the light paths, as its VPLs are, so the passes sum to one estimate."""
    n = len(points)
    shape = ((groups,) if groups else ()) + ((3, 3) if split else (3,))
    out = np.zeros((n,) + shape)
    if n == 0:
        return out
    eps = ray_offset(scene.radius)
    lobe = without_lobes(points.params, diffuse=True, glass=True)
    keys = position_keys(points.position)
    draw = sampling.pixel_rng(settings.seed, sampling.STREAM_GLOSSY, keys, pass_index * 4096 + sample)
    u = np.stack([draw(d) for d in range(3)], axis=1)
    wi, weight, pdf, delta = bsdf.sample(lobe, points.normal, points.wo, u, bump=points.bump())
    go = np.flatnonzero(~delta & (pdf > 0) & scatters(points, wi) & np.any(weight > 0, axis=1))
    origins = spawn(points.position[go], points.geo_normal[go], wi[go], eps)
    hits = accel.intersect(origins, wi[go], 0.0, np.full(len(go), np.inf))
    found = np.flatnonzero(hits.hit)
    y = interaction(scene, take_hits(hits, found), origins[found], wi[go[found]])
    go = go[found]
    shaded = np.flatnonzero(~bsdf.is_delta(y.params))
    y, go = y.take(shaded), go[shaded]
    if len(go) == 0:
        return out
    by_group = groups > 0
    y_draw = sampling.pixel_rng(settings.seed, sampling.STREAM_GLOSSY, keys[go], pass_index * 4096 + sample)
    share = paths_in_set(settings.num_vpls, vpl_passes, pass_index) / max(1, settings.num_vpls)
    light = direct_lighting(accel, lights, y, lambda d: y_draw(3 + d), settings.direct_samples, eps,
                            by_group=by_group) * share
    usable = vpl_set.take(np.flatnonzero(vpl_set.depth < settings.max_bounces)) if len(vpl_set) else vpl_set
    if len(usable):
        light = light + gather(accel, usable, y, connections, scene.radius, pass_index, cancel, groups=groups)
    w = weight[go]
    radiance = (w[:, None] if by_group else w) * light
    if split:
        out[go, ..., GLOSSY, :] = radiance
    else:
        out[go] = radiance
    return out

