"""Global component: the gather of a VPL set at the G-buffer (ALGORITHMS.md 1.3, 1.4, 6).

L(x, wo) = sum_i power_i f_y(w_in,i -> y_i->x) min(G(x, y_i), b) V(x, y_i) f_x(x->y_i -> wo)

Work is a grid of blocks (G-buffer points x VPLs). A block culls the pairs that face
away from each other with two dense matrix products, traces the survivors' shadow rays
(offset at both ends) and sums the visible ones. Pairs where both ends are pure Lambert
skip the BSDF code: their sum is one matrix product with the VPLs' diffuse radiant
intensity; the others evaluate both BSDFs. Blocks run on `settings.threads` workers
(NumPy and Embree release the GIL) and are summed in a fixed order, so the image does
not depend on the thread count.
"""
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, fields
from types import SimpleNamespace
import numpy as np

from . import bsdf, sampling
from .accel import MIN_RAYS_PER_THREAD
from .surface import ray_offset

PROGRESSIVE_CLAMP_EXPONENT = 0.66
# A block is (points x VPLs) pairs: small enough that its arrays stay in cache, big
# enough to amortise NumPy's per-call overhead in the BSDF code (16k pairs measured best
# between 8k and 256k). The VPL width keeps the dense products efficient.
VPLS_PER_BLOCK = 256
PAIRS_PER_BLOCK = 1 << 14
# Shadow rays go to accel.py in batches it traces in the calling thread (it splits bigger
# ones over its own pool): the gather's workers are the threads.
RAY_BATCH = 2 * MIN_RAYS_PER_THREAD - 1
# Working memory of one pair in a block, BSDF temporaries included (tracemalloc: Lambert
# ~0.02 KB, glossy ~0.2 KB, VSL ~0.85 KB); blocks in flight stay in a tenth of the budget.
BYTES_PER_PAIR = 1024


def clamp_bound(settings, scene_radius, pass_index):
    """Cap b on the geometry term for pass `pass_index` (0-based); inf = unclamped.

    b = 1/(clamp * scene_radius)^2 makes the clamp scale-free: G has units 1/length^2.
    Progressive clamping relaxes it as b_i = b * i^0.66 (i = pass_index + 1), so the
    passes converge to the unclamped image. VSLs replace clamping, so they are unclamped."""
    if settings.clamp == 0 or settings.use_vsl:
        return np.inf
    bound = 1.0 / (settings.clamp * scene_radius) ** 2
    if settings.progressive_clamp:
        bound *= (pass_index + 1) ** PROGRESSIVE_CLAMP_EXPONENT
    return bound


def clamp_weight(geometry, bound):
    """w1 = min(1, b/G): the share of a connection the clamped global gather keeps
    (the local component carries 1 - w1)."""
    geometry = np.asarray(geometry, np.float64)
    return np.minimum(1.0, bound / np.maximum(geometry, 1e-300))


@dataclass
class _Ends:
    """One side of the pairs (receivers or VPLs) as float32 arrays for the block kernels."""
    position: np.ndarray
    normal: np.ndarray
    direction: np.ndarray    # wo at receivers, incoming at VPLs
    params: bsdf.BSDFParams
    n_dot_p: np.ndarray      # n . p, for the dense dot products
    lambert: np.ndarray      # pure Lambert: f = diffuse / pi (no glossy lobe)
    lambert_f: np.ndarray    # (N,3) diffuse / pi where lambert, else 0

    @classmethod
    def build(cls, position, normal, direction, params):
        lambert = ~bsdf._has_glossy(params)
        return cls(np.ascontiguousarray(position, np.float32), np.ascontiguousarray(normal, np.float32),
                   np.ascontiguousarray(direction, np.float32), params,
                   np.einsum("ij,ij->i", np.asarray(normal, np.float64), np.asarray(position, np.float64)).astype(np.float32),
                   lambert, np.where(lambert[:, None], params.diffuse / np.float32(np.pi), np.float32(0)))

    def bsdf_values(self, index, wi):
        """f at entries `index` for directions wi (N,3): the Lambert constant, or the full
        BSDF where there is a glossy lobe."""
        f = np.take(self.lambert_f, index, axis=0).astype(np.float64)
        glossy = np.flatnonzero(~np.take(self.lambert, index))
        if len(glossy):
            rows = index[glossy]
            f[glossy] = bsdf.evaluate(_take_params(self.params, rows), np.take(self.normal, rows, axis=0),
                                      np.take(self.direction, rows, axis=0), wi[glossy])
        return f


def _take_params(params, index):
    # np.take is several times faster than fancy indexing for row gathers.
    return bsdf.BSDFParams(*(np.take(getattr(params, f.name), index, axis=0) for f in fields(bsdf.BSDFParams)))


def _dot(a, b):
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def _add_rows(out, rows, values):
    for c in range(3):
        out[:, c] += np.bincount(rows, weights=values[:, c], minlength=len(out))


class _Gather:
    def __init__(self, accel, receivers, vpls, power, bound, eps, vsl_radius, seed, pass_index):
        self.accel, self.rec, self.vpl, self.power = accel, receivers, vpls, power
        self.bound, self.eps, self.vsl_radius = bound, eps, vsl_radius
        self.seed, self.pass_index = seed, pass_index
        self.radiant = (power * vpls.lambert_f).astype(np.float32)   # power * f_y of Lambert VPLs
        self.all_lambert = bool(receivers.lambert.all() and vpls.lambert.all())

    def _pairs(self, r0, r1, v0, v1, margin):
        """The block's pairs that face each other (n.(y-x) > -margin at both ends): flat
        index, receiver row, VPL column, x, w = y - x, |w|^2 and the two dot products."""
        rec, vpl = self.rec, self.vpl
        dot_x = rec.normal[r0:r1] @ vpl.position[v0:v1].T - rec.n_dot_p[r0:r1, None]     # n_x . (y - x)
        dot_y = rec.position[r0:r1] @ vpl.normal[v0:v1].T - vpl.n_dot_p[None, v0:v1]     # n_y . (x - y)
        idx = np.flatnonzero((dot_x > -margin) & (dot_y > -margin))
        rows = idx // (v1 - v0)
        cols = idx - rows * (v1 - v0)
        x = np.take(rec.position[r0:r1], rows, axis=0)
        w = np.take(vpl.position[v0:v1], cols, axis=0) - x
        return idx, rows, cols, x, w, _dot(w, w), np.take(dot_x, idx), np.take(dot_y, idx)

    def _visible(self, origins, w, inv_d):
        """Visibility between origins and origins + w: rays along the unnormalised w
        (t = 1 at the far end), offset by eps at both ends."""
        tmin = self.eps * inv_d
        visible = np.empty(len(origins), bool)
        for a in range(0, len(origins), RAY_BATCH):
            b = a + RAY_BATCH
            visible[a:b] = ~self.accel.occluded(origins[a:b], w[a:b], tmin[a:b], 1 - tmin[a:b])
        return visible

    def vpl_block(self, r0, r1, v0, v1):
        """Summed radiance (r1-r0, 3) of VPLs v0:v1 at receivers r0:r1, and shadow rays traced.

        Pairs facing away are culled first (zero powers and black receivers never reach
        the blocks). BSDF evaluation costs several shadow rays, so the BSDFs of non-Lambert
        pairs are evaluated after the shadow rays, for the visible pairs only."""
        rec, vpl = self.rec, self.vpl
        out = np.zeros((r1 - r0, 3))
        idx, rows, cols, x, w, d2, dot_x, dot_y = self._pairs(r0, r1, v0, v1, 0.0)
        if len(idx) == 0:
            return out, 0
        inv_d2 = np.reciprocal(np.maximum(d2, np.float32(1e-30), out=d2), out=d2)
        geometry = dot_x
        geometry *= dot_y
        geometry *= inv_d2
        geometry *= inv_d2
        np.minimum(geometry, np.float32(min(self.bound, 3e38)), out=geometry)
        inv_d = np.sqrt(inv_d2, out=inv_d2)
        visible = self._visible(x, w, inv_d)
        if self.all_lambert:
            lit, shaded = visible, ()
        else:
            lambert = np.take(rec.lambert[r0:r1], rows) & np.take(vpl.lambert[v0:v1], cols)
            lit, shaded = visible & lambert, np.flatnonzero(visible & ~lambert)
        weights = np.zeros((r1 - r0) * (v1 - v0), np.float32)
        weights[idx] = geometry * lit
        out += (weights.reshape(r1 - r0, v1 - v0) @ self.radiant[v0:v1]) * rec.lambert_f[r0:r1]
        if len(shaded):
            ws = w[shaded] * inv_d[shaded, None]
            rs, vs = rows[shaded], cols[shaded]
            contribution = rec.bsdf_values(rs + r0, ws) * vpl.bsdf_values(vs + v0, -ws) * \
                (np.take(self.power, vs + v0, axis=0) * geometry[shaded, None])
            _add_rows(out, rs, contribution)
        return out, len(idx)

    def vsl_block(self, r0, r1, v0, v1):
        """As vpl_block for virtual spherical lights of radius r (Hasan et al. 2009): the
        VPL's power spread over the cone its sphere subtends, integrated with one cone
        sample and one BSDF sample at the receiver (power heuristic); one shadow ray to
        the centre. Far away (d >> r) it equals the VPL; near it stays bounded."""
        rec, vpl = self.rec, self.vpl
        r = self.vsl_radius
        out = np.zeros((r1 - r0, 3))
        # The cone reaches above a tangent plane iff n . (y - x) > -r.
        idx, rows, cols, x, w, d2, _, _ = self._pairs(r0, r1, v0, v1, r)
        if len(idx) == 0:
            return out, 0
        rs, vs = rows + r0, cols + v0
        dist = np.sqrt(d2.astype(np.float64))
        axis = w / np.maximum(dist, 1e-30)[:, None]
        sin2 = np.minimum(1.0, r * r / np.maximum(d2, 1e-30))
        cos_max = np.sqrt(1.0 - sin2)
        solid_angle = 2 * np.pi * sin2 / (1.0 + cos_max)      # 2 pi (1 - cos), without cancellation
        u = self._pair_uniforms(rs, vs)
        px, py = _take_params(rec.params, rs), _take_params(vpl.params, vs)
        nx, wo = np.take(rec.normal, rs, axis=0), np.take(rec.direction, rs, axis=0)
        ny, w_in = np.take(vpl.normal, vs, axis=0), np.take(vpl.direction, vs, axis=0)

        def at_vsl(wi):
            return bsdf.evaluate(py, ny, w_in, -wi) * np.maximum(-_dot(ny, wi), 0.0)[:, None]

        cone_dir = sampling.to_world(sampling.uniform_cone(u(0), u(1), cos_max), axis)
        f_cone = bsdf.evaluate(px, nx, wo, cone_dir) * np.maximum(_dot(nx, cone_dir), 0.0)[:, None]
        ratio = bsdf.pdf(px, nx, wo, cone_dir) * solid_angle          # p_bsdf / p_cone
        contribution = f_cone * at_vsl(cone_dir) * (solid_angle / (1.0 + ratio * ratio))[:, None]
        bsdf_dir, weight, pdf, delta = bsdf.sample(px, nx, wo, np.stack([u(2), u(3), u(4)], axis=1))
        in_cone = (_dot(bsdf_dir, axis) >= cos_max) & ~delta & (pdf > 0)
        ratio = np.where(in_cone, pdf * solid_angle, 0.0)
        contribution += weight * at_vsl(bsdf_dir) * (ratio * ratio / (1.0 + ratio * ratio))[:, None]
        contribution *= np.take(self.power, vs, axis=0) / (np.pi * r * r)
        bright = np.flatnonzero(contribution.max(axis=1) > 0)
        visible = self._visible(x[bright], w[bright], 1.0 / dist[bright])
        _add_rows(out, rows[bright[visible]], contribution[bright[visible]])
        return out, len(bright)

    def _pair_uniforms(self, receiver, vpl):
        """Counter-based uniforms per (receiver point, VPL, pass), keyed by the point's
        position bits: independent of G-buffer order, blocks and threads."""
        bits = np.take(self.rec.position, receiver, axis=0).view(np.uint32).astype(np.uint64)
        key = (bits[:, 0] * np.uint64(0x9E3779B97F4A7C15)) ^ (bits[:, 1] * np.uint64(0xC2B2AE3D27D4EB4F)) ^ \
            (bits[:, 2] * np.uint64(0x165667B19E3779F9)) ^ (vpl.astype(np.uint64) * np.uint64(0xD1B54A32D192ED03))
        return sampling.pixel_rng(self.seed, sampling.STREAM_VSL, key, self.pass_index)


def gather(accel, vpl_set, gbuffer, settings, scene_radius, pass_index, cancel=None, progress=None, stats=None):
    """(N,3) float32 radiance leaving each G-buffer point towards gbuffer.wo, lit by the
    VPLs of `vpl_set` (not multiplied by the points' throughput).

    `cancel()` is polled between blocks: when it returns True the sum so far is returned
    (whole VPL blocks for some points, fewer for others). `progress(vpls_done)` is called
    each time every point has received another block of VPLs (counting the VPLs with
    non-zero power, the ones gathered). `stats`, when a dict, gets
    "pairs" (point-VPL pairs considered) and "shadow_rays" added."""
    out = np.zeros((len(gbuffer.position), 3), np.float32)
    receivers = np.flatnonzero(~bsdf.is_delta(gbuffer.params))
    lit_vpls = np.flatnonzero(np.max(vpl_set.power, axis=1) > 0) if len(vpl_set) else np.zeros(0, np.int64)
    if len(receivers) == 0 or len(lit_vpls) == 0:
        return out
    points = gbuffer if len(receivers) == len(gbuffer.position) else gbuffer.take(receivers)
    lights = vpl_set if len(lit_vpls) == len(vpl_set) else vpl_set.take(lit_vpls)
    rec = _Ends.build(points.position, points.normal, points.wo, points.params)
    vpl = _Ends.build(lights.position, lights.normal, lights.incoming, lights.params)
    # ray_offset() only reads the scene's radius.
    job = _Gather(accel, rec, vpl, np.asarray(lights.power, np.float32), clamp_bound(settings, scene_radius, pass_index),
                  ray_offset(SimpleNamespace(radius=scene_radius)), settings.vsl_radius * scene_radius,
                  settings.seed, pass_index)
    kernel = job.vsl_block if settings.use_vsl else job.vpl_block

    threads = settings.thread_count
    budget_pairs = settings.memory_budget_mb * (1 << 20) // (10 * BYTES_PER_PAIR * (threads + 1))
    num_points, num_vpls = len(rec.position), len(vpl.position)
    width = min(num_vpls, VPLS_PER_BLOCK)
    height = int(max(1, min(PAIRS_PER_BLOCK, budget_pairs) // width))
    blocks = [(r0, min(r0 + height, num_points), v0, min(v0 + width, num_vpls))
              for v0 in range(0, num_vpls, width) for r0 in range(0, num_points, height)]
    total = np.zeros((num_points, 3))
    counts = {"pairs": 0, "shadow_rays": 0}

    def collect(block, result):
        r0, r1, v0, v1 = block
        total[r0:r1] += result[0]
        counts["pairs"] += (r1 - r0) * (v1 - v0)
        counts["shadow_rays"] += result[1]
        if progress is not None and r1 == num_points:
            progress(v1)

    _run_in_order(kernel, blocks, threads, cancel, collect)
    out[receivers] = total
    if stats is not None:
        for key, value in counts.items():
            stats[key] = stats.get(key, 0) + value
    return out


def _run_in_order(kernel, blocks, threads, cancel, collect):
    """kernel(*block) for each block on `threads` workers, results collected in block
    order (a fixed summation order); stops submitting once cancel() is True."""
    if threads == 1:
        for block in blocks:
            if cancel is not None and cancel():
                return
            collect(block, kernel(*block))
        return
    with ThreadPoolExecutor(threads) as pool:
        pending = deque()
        for block in blocks:
            if cancel is not None and cancel():
                break
            pending.append((block, pool.submit(kernel, *block)))
            if len(pending) > threads:
                done, future = pending.popleft()
                collect(done, future.result())
        while pending:
            done, future = pending.popleft()
            collect(done, future.result())
