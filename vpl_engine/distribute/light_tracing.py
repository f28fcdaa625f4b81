"""Instant Radiosity VPLs by light tracing (Keller 1997; docs/ALGORITHMS.md 1.1-1.2).

Light paths start on the emitters (the light sampler picks point, spot, area, sun,
emissive triangles and the world background proportionally to power) and random-walk
through the scene as one wavefront per bounce. Every surface hit on a non-delta
material becomes a VPL carrying the path throughput divided by the number of paths
STARTED over all passes, so missed paths and terminated walks still count. The
throughput carries the adjoint BSDF's shading-normal correction (Veach 1997, 5.3) and,
at mapped normals, Cycles' bump shadowing of the light's arrival (bsdf.bump_shadowing).
"""
import numpy as np

from .. import bsdf, sampling
from ..accel import spawn
from ..surface import interaction, ray_offset, take_hits
from ..vpls import VPLSet

# Russian roulette never continues with more than this probability, so walks end even
# in a furnace of white walls.
MAX_CONTINUATION = 0.95
# Light paths walked at once (bounds the wavefront's memory; cancel is polled between
# batches); more are walked in batches from the same stream.
MAX_PATHS_PER_BATCH = 1 << 17
# Bound on the shading-normal correction |Ns.wo| / |Ng.wo| of light arriving at a hit: it
# grows without bound as the light grazes the geometric surface, where few paths arrive,
# and a single such VPL would be a bright spike (Veach's correction is unbounded there).
MAX_SHADING_CORRECTION = 10.0


def paths_in_set(num_paths, num_sets, index):
    """Light paths traced by set `index`: num_paths split as evenly as possible."""
    base, extra = divmod(int(num_paths), int(num_sets))
    return base + (index < extra)


def light_tracing_vpls(scene, accel, light_sampler, settings, pass_index, cancel=None):
    """The pass's VPL set; once `cancel()` is True the batches walked so far."""
    count = paths_in_set(settings.num_vpls, settings.vpl_passes, pass_index)
    rng = sampling.rng(settings.seed, sampling.STREAM_LIGHT_PATHS, pass_index)
    sets = []
    for start in range(0, count, MAX_PATHS_PER_BATCH):
        if cancel is not None and cancel():
            break
        sets.append(trace_light_paths(scene, accel, light_sampler, min(MAX_PATHS_PER_BATCH, count - start),
                                      settings.num_vpls, settings.max_bounces, rng))
    return VPLSet.concatenate(sets) if sets else _empty_set(scene)


def _empty_set(scene):
    params = bsdf.params_at(scene.materials, np.zeros(0, np.int32), np.zeros((0, 2), np.float32))
    z3 = np.zeros((0, 3), np.float32)
    return VPLSet(z3, z3.copy(), z3.copy(), z3.copy(), params, np.zeros(0, np.int32))


def trace_light_paths(scene, accel, light_sampler, count, paths_started, max_bounces, rng, select=None):
    """VPLs of `count` light paths, powers divided by `paths_started` (>= count).

    VPL depth k is the k-th surface hit of its path, k <= max_bounces: a VPL at depth k
    lights camera points with k bounces, so depth max_bounces is the last one stored.
    `select(part, path)`, when given, sees the VPLs of each bounce (`path`: the index of
    the light path each one belongs to) and returns those to keep; the walk goes on
    regardless (rejection sampling)."""
    return walk_light_paths(scene, accel, light_sampler, rng.random((count, 6)),
                            lambda depth, path: rng.random((len(path), 4)), paths_started, max_bounces, select)


def walk_light_paths(scene, accel, light_sampler, emission_u, bounce_u, paths_started, max_bounces, select=None):
    """The walk of trace_light_paths driven by given numbers: `emission_u` (count, 6) starts
    the paths, `bounce_u(depth, path)` -> (len(path), 4) are the numbers of the bounce
    leaving the depth-th hit of paths `path` (Metropolis passes primary sample space)."""
    count = len(emission_u)
    if count == 0 or max_bounces == 0 or not light_sampler.has_emitters or accel.num_triangles == 0:
        return _empty_set(scene)
    emitted = light_sampler.sample_emission(emission_u)
    origin = np.asarray(emitted.origin, np.float64)
    direction = np.asarray(emitted.direction, np.float64)
    beta = np.asarray(emitted.weight, np.float64)
    path = np.flatnonzero(beta.max(axis=1) > 0)
    origin, direction, beta = origin[path], direction[path], beta[path]
    # The light group of each path's emitter, -1 for none: its VPLs' tag.
    path_group = light_sampler.group[emitted.emitter]
    eps = ray_offset(scene.radius)
    tmin = eps      # emitters: step off along the ray; surfaces: spawn() offsets the origin
    parts = []
    for depth in range(1, max_bounces + 1):
        if len(origin) == 0:
            break
        hits = accel.intersect(origin, direction, tmin=tmin)
        hit = hits.hit
        origin, direction, beta, path = origin[hit], direction[hit], beta[hit], path[hit]
        points = interaction(scene, take_hits(hits, hit), origin, direction, from_light=True)
        if depth == 1:
            # Soft-falloff sphere lights start at their centre; their falloff applies here.
            beta = beta * emitted.first_hit_factor(path, points.position)[:, None]
        beta = beta * _arrival_correction(points)[:, None]
        # Cycles' bump shadowing sees the light from wo here: a constant of the VPL and of
        # the bounce from it (docs/ALGORITHMS.md 14).
        shadowed, diffuse = bsdf.bump_factors(points.bump(), points.normal, points.wo)
        if shadowed is not None:
            beta = beta * shadowed[:, None]
            points.params.diffuse = (points.params.diffuse * diffuse[:, None]).astype(np.float32)
        lit = beta.max(axis=1) > 0
        origin, direction, beta, path, points = origin[lit], direction[lit], beta[lit], path[lit], points.take(lit)
        store = ~bsdf.is_delta(points.params)
        part = VPLSet(points.position[store].astype(np.float32), _vpl_normal(points)[store].astype(np.float32),
                      points.wo[store].astype(np.float32), (beta[store] / paths_started).astype(np.float32),
                      points.params.take(store), np.full(int(store.sum()), depth, np.int32),
                      path_group[path[store]])
        parts.append(part if select is None else select(part, path[store]))
        if depth == max_bounces:
            break
        u = bounce_u(depth, path)
        # The first hit is where Cycles' paths take the emitter's light by a light sample.
        wi, weight, pdf, _ = bsdf.sample(points.params, points.normal, points.wo, u[:, :3], adjoint=True,
                                         light_sample=np.full(len(path), depth == 1))
        continue_prob = np.minimum(MAX_CONTINUATION, weight.max(axis=1))
        # Light-leak guard (Mitsuba): shading and geometric normal must agree on the side
        # the walk leaves to, else it would pass through a smoothly shaded surface.
        same_side = np.sum(points.geo_normal * wi, axis=1) * np.sum(points.normal * wi, axis=1) > 0
        survive = same_side & (pdf > 0) & (u[:, 3] < continue_prob)
        # The leaving half of the adjoint correction (_arrival_correction): |Ng.wi| / |Ns.wi|.
        leaving = (np.abs(np.sum(points.geo_normal * wi, axis=1))
                   / np.maximum(np.abs(np.sum(points.normal * wi, axis=1)), 1e-12))
        beta = beta[survive] * (weight[survive] * leaving[survive, None]) / continue_prob[survive, None]
        path = path[survive]
        direction = wi[survive]
        origin = spawn(points.position[survive], points.geo_normal[survive], direction, eps)
        tmin = 0.0
    parts = [p for p in parts if len(p)]
    return VPLSet.concatenate(parts) if parts else _empty_set(scene)


def _arrival_correction(points):
    """Ns.wo / |Ng.wo| (bounded by MAX_SHADING_CORRECTION) of the light arriving from wo:
    half of the adjoint BSDF's shading-normal factor (Veach 1997, 5.3; docs/ALGORITHMS.md
    1.2). A path carries flux, which lands on the geometric surface (|Ng.wo| per unit
    area), while Cycles' camera paths weigh the same light by the shading cosine, and by 0
    where it comes from below the shading normal (rough glass takes it from both sides)."""
    shading = np.sum(points.normal * points.wo, axis=1)
    shading = np.where(bsdf.has_rough_glass(points.params), np.abs(shading), np.maximum(shading, 0.0))
    geometric = np.abs(np.sum(points.geo_normal * points.wo, axis=1))
    return np.minimum(shading / np.maximum(geometric, 1e-12), MAX_SHADING_CORRECTION)


def _vpl_normal(points):
    """The normal the gather uses at VPLs: the geometric one where the BSDF is pure Lambert
    (its light leaves the surface in proportion to |Ng.w|, the other half of the adjoint
    correction, exactly), the shading normal where the BSDF itself depends on it (glossy,
    rough glass, a specular layer), which keeps |Ns.w| there (docs/ALGORITHMS.md 1.2)."""
    shaped = bsdf.has_glossy(points.params) | bsdf.has_rough_glass(points.params) | bsdf.has_layer(points.params)
    return np.where(shaped[:, None], points.normal, points.geo_normal)
