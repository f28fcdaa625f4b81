"""Direct light at surface points: next-event estimation with multiple importance sampling.

Per sample, one light sample (LightSampler.sample_direct, shadow ray through
accel.occluded) and one BSDF sample (bsdf.sample, closest-hit ray, emission found by
LightSampler.emitted) are combined with the power heuristic (Veach 1997), at the points
whose BSDF sample can lower the variance (mis_points); elsewhere the light sample alone
(every emitter a ray can hit has a light-sample density) costs less for about the same
noise. Delta emitters (point lights, zero-angle suns) take the light sample with
weight 1. BSDF samples of delta lobes are dropped: the camera path follows those lobes
itself (pipeline), so their emission is counted there. BSDF samples are skipped when no emitter can be hit.
Rough glass points are lit from both sides (through the surface by its refraction).
"""
import numpy as np

from . import bsdf
from . import sampling
from .accel import spawn
from .gather import in_order, pieces
from .light_passes import lobe_split
from .surface import scatters

STRATEGIES = ("mis", "light", "bsdf")


def _dot(a, b):
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


# Uniform numbers per sample, in the order that pairs them for a stratified draw
# (sampling.pixel_sequence): the point on the light, the BSDF direction, then the light's
# and the lobe's choices.
DIMS_PER_SAMPLE = 6
_LIGHT_SAMPLE = (4, 0, 1)     # as LightSampler.sample_direct takes them: choice, point
_BSDF_SAMPLE = (5, 2, 3)      # as bsdf.sample takes them: lobe, direction
# Points whose GGX lobe peaks above this many times a white Lambert's value take a BSDF
# sample too. Below it the lobe is about as wide as the lights the light sample already
# finds: on the area-lights room (diffuse walls and furniture, 8 AA samples) the light
# sample alone has 4% more error in 0.55-0.7 of the time.
MIS_PEAK = 1.0


def mis_points(points):
    """(N,) bool: the points that combine a BSDF sample with the light sample: a GGX lobe
    peaking above MIS_PEAK, or rough glass (light through it from the other side)."""
    params = points.params
    return (bsdf.glossy_peak_ratio(params, points.normal, points.wo) > MIS_PEAK) | bsdf.has_rough_glass(params)


def direct_lighting(accel, lights, points, draw, num_samples, eps, strategy="mis", by_group=False, split=False):
    """Reflected direct radiance (N,3) float64 at `points` towards their wo (not
    multiplied by their throughput). `draw(dim)` returns (N,) uniform numbers for
    dimension dim (DIMS_PER_SAMPLE per sample, used as _LIGHT_SAMPLE and _BSDF_SAMPLE say).
    `strategy` "light" or "bsdf" keeps one technique only (unweighted), for validating
    the MIS combination. by_group: (N, lights.group_slots, 3),
    each sample's light in the slot of the light group of the emitter it sampled or hit.
    `split`: the radiance split by the points' lobe categories (light_passes.lobe_split; it
    sums to the unsplit one), (N,3,3), or (N, slots, 3, 3) with by_group."""
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
    n = len(points)
    total = np.zeros((n,) + ((lights.group_slots,) if by_group else ()) + ((3, 3) if split else (3,)))
    if n == 0 or not lights.has_emitters:
        return total
    position, normal, geo, wo, params = points.position, points.normal, points.geo_normal, points.wo, points.params
    bump = points.bump()
    # The points that take the BSDF sample: all of them with the "bsdf" strategy alone.
    bsdf_sampled = mis_points(points) if strategy == "mis" else np.full(n, strategy == "bsdf")
    sampled = np.flatnonzero(bsdf_sampled)
    sampled_params = params.take(sampled)
    sampled_bump = None if bump is None else (bump[0][sampled], bump[1][sampled])
    for j in range(num_samples):
        u = np.stack([draw(DIMS_PER_SAMPLE * j + k) for k in range(DIMS_PER_SAMPLE)], axis=1)
        if strategy in ("mis", "light"):
            ls = lights.sample_direct(position, normal, u[:, _LIGHT_SAMPLE])
            cos = _dot(normal, ls.wi)
            if strategy == "mis":
                f, pdf_bsdf = bsdf.evaluate_with_pdf(params, normal, wo, ls.wi, bump)
            else:
                f = bsdf.evaluate(params, normal, wo, ls.wi, bump=bump)
            contribution = f * np.abs(cos)[:, None] * ls.radiance_over_pdf
            if strategy == "mis":
                mis = sampling.power_heuristic(ls.pdf_w, pdf_bsdf)
                contribution *= np.where(ls.delta | ~bsdf_sampled, 1.0, mis)[:, None]
            rows = np.flatnonzero(scatters(points, ls.wi) & np.any(contribution > 0, axis=1))
            if len(rows):
                wi = ls.wi[rows]
                origins = spawn(position[rows], geo[rows], wi, eps)
                tmax = ls.shadow_length(eps)[rows]
                visible = ~accel.occluded(origins, wi, 0.0, tmax)
                lit = contribution[rows] * visible[:, None]
                if split:
                    lit = lobe_split(params.take(rows), normal[rows], wo[rows], wi, lit,
                                     bump=None if bump is None else (bump[0][rows], bump[1][rows]))
                if by_group:
                    total[rows, lights.group_slot[ls.emitter[rows]]] += lit
                else:
                    total[rows] += lit
        if len(sampled) and lights.has_area_emitters:
            wi, weight, pdf_b, delta = bsdf.sample(sampled_params, normal[sampled], wo[sampled],
                                                   u[sampled][:, _BSDF_SAMPLE], bump=sampled_bump)
            kept = ~delta & scatters(points, wi, sampled) & np.any(weight > 0, axis=1)
            rows = sampled[kept]
            wi, weight, pdf_b = wi[kept], weight[kept], pdf_b[kept]
            if len(rows):
                hits = accel.intersect(spawn(position[rows], geo[rows], wi, eps), wi)
                # Emission as seen from the point itself (analytic lights and the MIS pdfs
                # exact); only the Embree query needs the offset origin.
                if strategy == "mis":
                    le = lights.emitted(position[rows], wi, hits, mis_pdf=pdf_b, mis_normal=normal[rows],
                                        by_group=by_group)
                else:
                    le = lights.emitted(position[rows], wi, hits, by_group=by_group)
                lit = (weight[:, None] if by_group else weight) * le
                if split:
                    lit = lobe_split(params.take(rows), normal[rows], wo[rows], wi, lit, sampled=True,
                                     bump=None if bump is None else (bump[0][rows], bump[1][rows]))
                total[rows] += lit
    return total / num_samples


def direct_lighting_in_pieces(accel, lights, points, draw, num_samples, eps, threads, by_group=False, split=False):
    """direct_lighting() run on gather.pieces of `points` by `threads` workers, joined in
    piece order: the same result on any thread count. draw's numbers are drawn once, for
    all the points."""
    ranges = pieces(0, len(points))
    if len(ranges) == 1:
        return direct_lighting(accel, lights, points, draw, num_samples, eps, by_group=by_group, split=split)
    numbers = np.stack([draw(dim) for dim in range(DIMS_PER_SAMPLE * num_samples)])

    def job(piece):
        a, b = piece
        return direct_lighting(accel, lights, points.take(slice(a, b)), lambda dim: numbers[dim, a:b], num_samples,
                               eps, by_group=by_group, split=split)
    return np.concatenate([light for _, light in in_order(job, ranges, threads)])
