"""Global component: the gather of a VPL set at the G-buffer (ALGORITHMS.md 1.3, 1.4, 6).

L(x, wo) = sum_i power_i f_y(w_in,i -> y_i->x) min(G(x, y_i), b) V(x, y_i) f_x(x->y_i -> wo)

Work is a grid of blocks (G-buffer points x VPLs). Both sides are sorted pure Lambert
first, so the glossy rows and columns of a block are a contiguous tail. A block culls
the pairs that face away from each other with dense matrix products, traces the
survivors' shadow rays (offset at both ends) and sums the visible ones as matrix
products: with f = diffuse + spec_base s + spec_edge t (bsdf.View), the sum over the VPLs
splits into dense (points x VPLs) matrices W = visible clamped G, W s_x and W t_x, times
s_y and t_y, times the VPLs' per-channel constants. The GGX factors s, t are evaluated
on whole blocks (their glossy rows / columns), in float32: cheaper than gathering
inputs and scattering results per surviving pair, and without per-pair Python work.
Blocks run on `settings.threads` workers (NumPy and Embree release the GIL) and are
summed in a fixed order, so the image does not depend on the thread count.
"""
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, fields
import threading
import numpy as np

from . import bsdf, sampling
from .accel import MIN_RAYS_PER_THREAD
from .surface import ray_offset

PROGRESSIVE_CLAMP_EXPONENT = 0.66
# A block is (points x VPLs) pairs: big enough to amortise its NumPy calls (~30, ~100
# with glossy ends), small enough that its arrays stay in cache (measured best: 64k pairs
# pure Lambert, 32k with the glossy arrays). The VPL width keeps the dense products
# efficient; a power of two splits flat indices by shifts.
VPLS_PER_BLOCK = 256
PAIRS_PER_BLOCK = 1 << 16
GLOSSY_PAIRS_PER_BLOCK = 1 << 15
# Largest matrix product (multiply-adds) OpenBLAS runs single-threaded (see _matmul).
MATMUL_CHUNK = 1 << 18
# Shadow rays go to a multi-threaded accel.py in batches it traces in the calling thread
# (it splits bigger ones over its own pool): the gather's workers are the threads. A
# single-threaded one gets a block's rays at once (~8% less per-call overhead).
RAY_BATCH = 2 * MIN_RAYS_PER_THREAD - 1
# Working memory of one pair in a block (tracemalloc: Lambert ~0.07 KB, glossy ~0.11 KB,
# VSL ~0.85 KB); blocks in flight stay in a tenth of the budget.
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
    """One side of the pairs (receivers or VPLs) as float32 arrays, pure Lambert first."""
    index: np.ndarray       # (N,) entry in the caller's arrays
    position: np.ndarray    # (N,3)
    normal: np.ndarray      # (N,3)
    direction: np.ndarray   # (N,3) wo at receivers, incoming at VPLs
    params: bsdf.BSDFParams
    view: bsdf.View         # float32, seen from `direction`
    first_glossy: int       # entries from here on have a glossy lobe (view.glossy)

    @classmethod
    def build(cls, index, position, normal, direction, params):
        normal = np.ascontiguousarray(normal, np.float32)
        direction = np.ascontiguousarray(direction, np.float32)
        glossy = bsdf.has_glossy(params) & (_dot(normal, direction) > 0)
        order = np.argsort(glossy, kind="stable")
        position = np.ascontiguousarray(np.take(position, order, axis=0), np.float32)
        normal, direction = np.take(normal, order, axis=0), np.take(direction, order, axis=0)
        params = _take_params(params, order)
        return cls(np.take(index, order), position, normal, direction, params,
                   bsdf.view(params, normal, direction, np.float32), int(np.count_nonzero(~glossy)))

    def radiant(self, power):
        """power * (diffuse, spec_base, spec_edge): three (N,3) float32 matrices."""
        return [np.ascontiguousarray((c * power.T).T) for c in (self.view.diffuse, self.view.spec_base, self.view.spec_edge)]


def _take_params(params, index):
    # np.take is several times faster than fancy indexing for row gathers.
    return bsdf.BSDFParams(*(np.take(getattr(params, f.name), index, axis=0) for f in fields(bsdf.BSDFParams)))


def _take_points(points, index, out):
    """points[index] for (N,3) float32 points into `out` (_POINT records): gathering
    12-byte records is several times faster than np.take along axis 0, or per channel."""
    return np.take(points.view(_POINT).ravel(), index, out=out, mode="clip").view(np.float32).reshape(-1, 3)


_POINT = np.dtype((np.void, 12))


def _dot(a, b):
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


# OpenBLAS computes the rows of a product that do not fill its micro-kernel with other
# kernels that round differently, so a receiver's sum would depend on how many others
# share its block (and a border render would differ from the full frame in the last
# bit). Products are therefore always taken over a multiple of this many rows.
ROW_GRAIN = 64


def _matmul(a, b, out=None):
    """a @ b in row chunks of at most 2^18 multiply-adds (OpenBLAS runs bigger products on
    its own threads, which then spin, taking CPU from the gather's workers and Embree),
    each padded to ROW_GRAIN rows so every row is rounded the same way."""
    if out is None:
        out = np.empty((len(a), b.shape[1]), np.result_type(a, b))
    step = ROW_GRAIN * max(1, MATMUL_CHUNK // max(1, a.shape[1] * b.shape[1] * ROW_GRAIN))
    for i in range(0, len(a), step):
        rows = a[i:i + step]
        short = -len(rows) % ROW_GRAIN
        if short:
            padded = np.concatenate([rows, np.zeros((short, a.shape[1]), a.dtype)])
            out[i:i + step] = np.matmul(padded, b)[:len(rows)]
        else:
            np.matmul(rows, b, out=out[i:i + step])
    return out


def _homogeneous(vectors, points):
    """(N,4) [v, -v.p]: its product with [q, 1] is v.(q - p)."""
    out = np.empty((len(vectors), 4), np.float32)
    out[:, :3] = vectors
    out[:, 3] = -_dot(vectors, points)
    return out


def _add_rows(out, rows, values):
    for c in range(3):
        out[:, c] += np.bincount(rows, weights=values[:, c], minlength=len(out))


class _Scratch:
    """Reusable arrays of one worker thread. A block's temporaries are as big as the last
    block's, and fresh ones of that size come from mmap (page faults, ~2x slower blocks)."""
    def __init__(self):
        self.arrays = {}

    def __call__(self, name, shape, dtype=np.float32):
        size = int(np.prod(shape))
        array = self.arrays.get(name)
        if array is None or array.size < size:
            array = self.arrays[name] = np.empty(size, dtype)
        return array[:size].reshape(shape)


@dataclass
class _Pairs:
    """The pairs of a block that face each other (n.(y - x) > -margin at both ends)."""
    dot_x: np.ndarray       # (R,C) dense n_x . (y - x)
    dot_y: np.ndarray       # (R,C) dense n_y . (x - y)
    wo_w: np.ndarray        # (R-g0, C) dense wo . (y - x) on the glossy rows g0:
    win_w: np.ndarray       # (R, C-h0) dense w_in . (x - y) on the glossy columns h0:
    idx: np.ndarray         # (M,) flat index of the surviving pairs, row-major
    rows: np.ndarray        # (M,) their receiver row
    cols: np.ndarray        # (M,) their VPL column
    x: np.ndarray           # (M,3) receiver position
    w: np.ndarray           # (M,3) y - x
    d2: np.ndarray          # (M,) |w|^2


class _Gather:
    def __init__(self, accel, receivers, vpls, power, bound, eps, vsl_radius, seed, pass_index):
        self.accel, self.rec, self.vpl, self.power = accel, receivers, vpls, power
        self.bound, self.eps, self.vsl_radius = bound, eps, vsl_radius
        self.seed, self.pass_index = seed, pass_index
        self.radiant = vpls.radiant(power)
        self._local = threading.local()

    def _scratch(self):
        scratch = getattr(self._local, "scratch", None)
        if scratch is None:
            scratch = self._local.scratch = _Scratch()
        return scratch

    def _pairs(self, r0, r1, v0, v1, margin, g0, h0, scratch):
        """_Pairs of block (r0:r1, v0:v1), the wo / w_in products on glossy rows g0: and
        columns h0: (block-relative); arrays in `scratch`."""
        rec, vpl = self.rec, self.vpl
        R, C = r1 - r0, v1 - v0
        # Homogeneous coordinates about the block's first VPL keep the products' float32
        # cancellation small: n.(y - x) = [n, -n.(x - c)] . [y - c, 1]. The centre must not
        # depend on which receivers share the block, so border renders stay bit-identical.
        centre = vpl.position[v0]
        x = rec.position[r0:r1] - centre
        y = vpl.position[v0:v1] - centre
        left = np.concatenate([_homogeneous(rec.normal[r0:r1], x), _homogeneous(rec.direction[r0 + g0:r1], x[g0:])])
        right = np.ones((4, C), np.float32)
        right[:3] = y.T
        along_x = _matmul(left, right, scratch("along_x", (len(left), C)))
        right = np.concatenate([_homogeneous(vpl.normal[v0:v1], y), _homogeneous(vpl.direction[v0 + h0:v1], y[h0:])]).T
        left = np.ones((R, 4), np.float32)
        left[:, :3] = x
        along_y = _matmul(left, right, scratch("along_y", (R, right.shape[1])))
        dot_x, dot_y = along_x[:R], along_y[:, :C]
        mask = np.greater(dot_x, -margin, out=scratch("mask", (R, C), bool))
        mask &= np.greater(dot_y, -margin, out=scratch("mask_y", (R, C), bool))
        idx = np.flatnonzero(mask)
        n = len(idx)
        if C & (C - 1) == 0:
            rows = np.right_shift(idx, C.bit_length() - 1, out=scratch("rows", n, np.int64))
            cols = np.bitwise_and(idx, C - 1, out=scratch("cols", n, np.int64))
        else:
            rows, cols = np.divmod(idx, C, out=(scratch("rows", n, np.int64), scratch("cols", n, np.int64)))
        x = _take_points(rec.position[r0:r1], rows, scratch("x", n, _POINT))
        w = _take_points(vpl.position[v0:v1], cols, scratch("w", n, _POINT))
        w -= x
        d2 = np.multiply(w[:, 0], w[:, 0], out=scratch("d2", n))
        term = scratch("term", n)
        d2 += np.multiply(w[:, 1], w[:, 1], out=term)
        d2 += np.multiply(w[:, 2], w[:, 2], out=term)
        return _Pairs(dot_x, dot_y, along_x[R:], along_y[:, C:], idx, rows, cols, x, w, d2)

    def _visible(self, origins, w, inv_d, scratch):
        """Visibility between origins and origins + w: rays along the unnormalised w
        (t = 1 at the far end), offset by eps at both ends."""
        n = len(origins)
        tmin = np.multiply(inv_d, np.float32(self.eps), out=scratch("tmin", n))
        tmax = np.subtract(np.float32(1), tmin, out=scratch("tmax", n))
        visible = scratch("visible", n, bool)
        batch = RAY_BATCH if self.accel.threads > 1 else max(n, 1)
        for a in range(0, n, batch):
            b = a + batch
            np.logical_not(self.accel.occluded(origins[a:b], w[a:b], tmin[a:b], tmax[a:b]), out=visible[a:b])
        return visible

    def vpl_block(self, r0, r1, v0, v1):
        """Summed radiance (r1-r0, 3) of VPLs v0:v1 at receivers r0:r1, and shadow rays traced.

        Pairs facing away are culled first (zero powers and black receivers never reach
        the blocks); the GGX factors are evaluated only on blocks with glossy entries."""
        rec, vpl = self.rec, self.vpl
        R, C = r1 - r0, v1 - v0
        g0, h0 = min(max(rec.first_glossy - r0, 0), R), min(max(vpl.first_glossy - v0, 0), C)
        scratch = self._scratch()
        p = self._pairs(r0, r1, v0, v1, 0.0, g0, h0, scratch)
        n = len(p.idx)
        if n == 0:
            return np.zeros((R, 3)), 0
        inv_d2 = np.maximum(p.d2, np.float32(1e-30), out=p.d2)
        np.reciprocal(inv_d2, out=inv_d2)
        geometry = np.take(np.multiply(p.dot_x, p.dot_y, out=scratch("product", (R, C))), p.idx,
                           out=scratch("geometry", n), mode="clip")
        geometry *= inv_d2
        geometry *= inv_d2
        np.minimum(geometry, np.float32(min(self.bound, 3e38)), out=geometry)
        inv_d = np.sqrt(inv_d2, out=inv_d2)
        geometry *= self._visible(p.x, p.w, inv_d, scratch)
        weight = scratch("weight", R * C)
        weight.fill(0)
        weight[p.idx] = geometry
        weight = weight.reshape(R, C)
        vd, vb, ve = (c[v0:v1] for c in self.radiant)
        if g0 == R and h0 == C:
            return _matmul(weight, vd) * rec.view.diffuse[:, r0:r1].T, n
        # Dense 1 / |y - x| (0 where culled: the GGX factors stay finite there, W is 0).
        inv_dist = scratch("inv_dist", R * C)
        inv_dist.fill(0)
        inv_dist[p.idx] = inv_d
        inv_dist = inv_dist.reshape(R, C)
        if h0 < C:
            # Glossy VPLs: f_y = diffuse + spec_base s_y + spec_edge t_y on columns h0:.
            v, at, shape = vpl.view, slice(v0 + h0, v1), (R, C - h0)
            s_y, t_y = bsdf.ggx_factors(v.cos_o[at], v.alpha2[at], v.smith_o[at],
                                        np.multiply(p.dot_y[:, h0:], inv_dist[:, h0:], out=scratch("cos", shape)),
                                        np.multiply(p.win_w, inv_dist[:, h0:], out=p.win_w),
                                        out=(scratch("s_y", shape), scratch("t_y", shape)))
            vb, ve = vb[h0:], ve[h0:]

        def over_vpls(w):
            """sum_j w_ij f_y,ij power_j for weights w on the last rows of the block."""
            total = _matmul(w, vd)
            if h0 < C:
                rows = slice(R - len(w), R)
                product = scratch("over_vpls", (len(w), C - h0))
                total += _matmul(np.multiply(w[:, h0:], s_y[rows], out=product), vb)
                total += _matmul(np.multiply(w[:, h0:], t_y[rows], out=product), ve)
            return total
        out = over_vpls(weight) * rec.view.diffuse[:, r0:r1].T
        if g0 < R:
            # Glossy receivers: f_x = diffuse + spec_base s_x + spec_edge t_x on rows g0:.
            v, at, shape = rec.view, slice(r0 + g0, r1), (R - g0, C)
            s_x, t_x = bsdf.ggx_factors(v.cos_o[at, None], v.alpha2[at, None], v.smith_o[at, None],
                                        np.multiply(p.dot_x[g0:], inv_dist[g0:], out=scratch("cos", shape)),
                                        np.multiply(p.wo_w, inv_dist[g0:], out=p.wo_w),
                                        out=(scratch("s_x", shape), scratch("t_x", shape)))
            s_x *= weight[g0:]
            t_x *= weight[g0:]
            out[g0:] += over_vpls(s_x) * v.spec_base[:, at].T
            out[g0:] += over_vpls(t_x) * v.spec_edge[:, at].T
        return out, n

    def vsl_block(self, r0, r1, v0, v1):
        """As vpl_block for virtual spherical lights of radius r (Hasan et al. 2009): the
        VPL's power spread over the cone its sphere subtends, integrated with one cone
        sample and one BSDF sample at the receiver (power heuristic); one shadow ray to
        the centre. Far away (d >> r) it equals the VPL; near it stays bounded."""
        rec, vpl = self.rec, self.vpl
        r = self.vsl_radius
        out = np.zeros((r1 - r0, 3))
        # The cone reaches above a tangent plane iff n . (y - x) > -r.
        scratch = self._scratch()
        p = self._pairs(r0, r1, v0, v1, r, r1 - r0, v1 - v0, scratch)
        if len(p.idx) == 0:
            return out, 0
        rs, vs = p.rows + r0, p.cols + v0
        dist = np.sqrt(p.d2.astype(np.float64))
        axis = p.w / np.maximum(dist, 1e-30)[:, None]
        sin2 = np.minimum(1.0, r * r / np.maximum(p.d2, 1e-30))
        cos_max = np.sqrt(1.0 - sin2)
        solid_angle = 2 * np.pi * sin2 / (1.0 + cos_max)      # 2 pi (1 - cos), without cancellation
        u = self._pair_uniforms(rs, vpl.index[vs])
        px, py = _take_params(rec.params, rs), _take_params(vpl.params, vs)
        nx, wo = np.take(rec.normal, rs, axis=0), np.take(rec.direction, rs, axis=0)
        ny, w_in = np.take(vpl.normal, vs, axis=0), np.take(vpl.direction, vs, axis=0)

        def at_vsl(wi):
            return bsdf.evaluate(py, ny, w_in, -wi) * np.maximum(-_dot(ny, wi), 0.0)[:, None]

        cone_dir = sampling.to_world(sampling.uniform_cone(u(0), u(1), cos_max), axis)
        f_cone, pdf_cone = bsdf.evaluate_with_pdf(px, nx, wo, cone_dir)
        f_cone *= np.maximum(_dot(nx, cone_dir), 0.0)[:, None]
        ratio = pdf_cone * solid_angle          # p_bsdf / p_cone
        contribution = f_cone * at_vsl(cone_dir) * (solid_angle / (1.0 + ratio * ratio))[:, None]
        bsdf_dir, weight, pdf, delta = bsdf.sample(px, nx, wo, np.stack([u(2), u(3), u(4)], axis=1))
        in_cone = (_dot(bsdf_dir, axis) >= cos_max) & ~delta & (pdf > 0)
        ratio = np.where(in_cone, pdf * solid_angle, 0.0)
        contribution += weight * at_vsl(bsdf_dir) * (ratio * ratio / (1.0 + ratio * ratio))[:, None]
        contribution *= np.take(self.power, vs, axis=0) / (np.pi * r * r)
        bright = np.flatnonzero(contribution.max(axis=1) > 0)
        visible = self._visible(p.x[bright], p.w[bright], (1.0 / dist[bright]).astype(np.float32), scratch)
        _add_rows(out, p.rows[bright[visible]], contribution[bright[visible]])
        return out, len(bright)

    def _pair_uniforms(self, receiver, vpl):
        """Counter-based uniforms per (receiver point, VPL, pass), keyed by the point's
        position bits and the VPL's index in its set: independent of G-buffer order,
        blocks and threads."""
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
    rec = _Ends.build(receivers, gbuffer.position[receivers], gbuffer.normal[receivers], gbuffer.wo[receivers],
                      _take_params(gbuffer.params, receivers))
    vpl = _Ends.build(lit_vpls, vpl_set.position[lit_vpls], vpl_set.normal[lit_vpls], vpl_set.incoming[lit_vpls],
                      _take_params(vpl_set.params, lit_vpls))
    job = _Gather(accel, rec, vpl, np.ascontiguousarray(vpl_set.power[vpl.index], np.float32),
                  clamp_bound(settings, scene_radius, pass_index), ray_offset(scene_radius),
                  settings.vsl_radius * scene_radius, settings.seed, pass_index)
    kernel = job.vsl_block if settings.use_vsl else job.vpl_block

    threads = settings.thread_count
    budget_pairs = settings.memory_budget_mb * (1 << 20) // (10 * BYTES_PER_PAIR * (threads + 1))
    num_points, num_vpls = len(rec.position), len(vpl.position)
    width = min(num_vpls, VPLS_PER_BLOCK)
    tall, short = (int(max(1, min(pairs, budget_pairs) // width)) for pairs in (PAIRS_PER_BLOCK, GLOSSY_PAIRS_PER_BLOCK))

    blocks = []
    for v0 in range(0, num_vpls, width):
        v1 = min(v0 + width, num_vpls)
        # Blocks with a glossy end (and VSL blocks) are shorter.
        lambert_rows = rec.first_glossy if v1 <= vpl.first_glossy and not settings.use_vsl else 0
        starts = list(range(0, lambert_rows, tall)) + list(range(lambert_rows, num_points, short))
        blocks += [(r0, r1, v0, v1) for r0, r1 in zip(starts, starts[1:] + [num_points])]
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
    out[rec.index] = total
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
