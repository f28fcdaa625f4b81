"""Global component: the gather of a VPL set at the G-buffer (docs/ALGORITHMS.md 1.3, 1.4, 6).

L(x, wo) = sum_i power_i f_y(w_in,i -> y_i->x) min(G(x, y_i), b) V(x, y_i) f_x(x->y_i -> wo)

Work is a grid of blocks (G-buffer points x VPLs). Both sides are sorted pure Lambert
first, then glossy, then rough glass (bsdf.has_rough_glass); blocks do not straddle the
VPLs' glass boundary, nor the points' except with rough glass VPLs. A block without
rough glass culls the pairs that face away from each other with dense matrix products,
traces the survivors' shadow rays (_Rays: between the ends moved off their surfaces
along their normals) and shades the visible ones: pure Lambert blocks as one matrix
product (dense visible clamped G times the VPLs' diffuse power); blocks with a glossy
end evaluate f = diffuse + spec_base s + spec_edge t (bsdf.View, the GGX factors s, t in
float32) on the visible pairs only and sum them per receiver. `connections.threads`
workers each run whole blocks, NumPy work and shadow rays (NumPy and Embree release the
GIL on a block's arrays); blocks are summed in a fixed order, so the image does not
depend on the thread count.

Blocks with a rough glass end (its light crosses the surface) take a slower path:
pairs are culled only at the horizon of an end without rough glass, the BSDFs are
evaluated by bsdf.evaluate_points (float64, both sides of the glass; the glass lobe from
per-point bsdf.GlassView constants), the glass end's first and the other's only where
that is not 0, G = |cos_x| |cos_y| / d^2 clamped as elsewhere, and only the lit pairs
are traced.
"""
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, fields, replace
import math
import threading

import numpy as np

from . import bsdf, sampling
from .accel import segments
from .light_groups import slot_of
from .light_passes import add_rows, lobe_split
from .surface import ray_offset

PROGRESSIVE_CLAMP_EXPONENT = 0.66
# A block is (points x VPLs) pairs: big enough to amortise its NumPy calls (~50, ~110
# with glossy ends, many on the visible pairs only; measured with the shadow rays
# traced alongside: 256k pairs 6-10% faster than 64k, 512k no better). The VPL width
# keeps the dense products efficient; a power of two splits flat indices by shifts.
VPLS_PER_BLOCK = 256
# Per kind of block: (pairs, working memory per pair in bytes, about twice what
# tracemalloc measured: Lambert ~0.07 KB, glossy ~0.11 KB, VSL ~0.85 KB, rough glass's
# float64 temporaries 0.1-0.2 KB). Rough glass blocks of 2^15 pairs, not 2^13: as fast
# on one thread, and a quarter of the Python between NumPy calls, which holds the GIL
# (2 threads: 10% less CPU on CornellBox-Glossy-Floor).
BLOCKS = {"vpl": (1 << 18, 256), "vsl": (1 << 15, 2048), "glass": (1 << 15, 1024)}
# Largest matrix product (multiply-adds) OpenBLAS runs single-threaded (see _matmul).
MATMUL_CHUNK = 1 << 18
# Each VPL span is cut into at least this many row blocks (of at least MIN_BLOCK_PAIRS
# pairs): a gather of a few VPLs (bitterli_veach_mi's ~20 per pass) would otherwise be
# one block, run by one worker while the others wait. Not by thread count: blocks do not
# change a receiver's sum, but the same blocks keep that obvious.
ROW_BLOCKS = 8
MIN_BLOCK_PAIRS = 1 << 14


def scale_free_bound(clamp, scene_radius):
    """b = 1/(clamp * scene_radius)^2, inf for clamp 0: G has units 1/length^2, so the
    clamp is a fraction of the scene's size."""
    return np.inf if clamp == 0 else 1.0 / (clamp * scene_radius) ** 2


def clamp_bound(settings, scene_radius, pass_index):
    """Cap b on the geometry term for pass `pass_index` (0-based); inf = unclamped.

    Progressive clamping relaxes scale_free_bound as b_i = b * i^0.66 (i = pass_index +
    1), so the passes converge to the unclamped image. VSLs replace clamping, so they are
    unclamped."""
    if settings.use_vsl:
        return np.inf
    bound = scale_free_bound(settings.clamp, scene_radius)
    if settings.progressive_clamp:
        bound *= (pass_index + 1) ** PROGRESSIVE_CLAMP_EXPONENT
    return bound


@dataclass(frozen=True)
class Connections:
    """How a gather connects its points to its VPLs: the cap b on the geometry term (inf:
    unclamped), the radius of virtual spherical lights in scene units (0: point VPLs;
    VSLs are unclamped), the seed of the VSLs' samples, the threads and the memory budget
    its blocks share."""
    bound: float
    vsl_radius: float = 0.0
    seed: int = 0
    threads: int = 1
    memory_budget_mb: int = 2048

    @classmethod
    def of(cls, settings, scene_radius, pass_index):
        """The connections of global VPL pass `pass_index` of a render with `settings`."""
        return cls(clamp_bound(settings, scene_radius, pass_index),
                   settings.vsl_radius * scene_radius if settings.use_vsl else 0.0, settings.seed,
                   settings.thread_count, settings.memory_budget_mb)

    @property
    def spherical(self):
        return self.vsl_radius > 0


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
    records: np.ndarray     # (N,) complex128: the positions padded to 4 float32 each, for _take_points
    origins: np.ndarray     # (N,) complex128: as records, offset by eps along the normal (shadow ray ends)
    normal: np.ndarray      # (N,3)
    direction: np.ndarray   # (N,3) wo at receivers, incoming at VPLs
    params: bsdf.BSDFParams
    view: bsdf.View         # float32, seen from `direction`, layered if `direction` is on the camera side
    first_glossy: int       # entries from here on have a glossy lobe (view.glossy) or a layer seen per pair
    first_glass: int        # entries from here on have a rough glass lobe
    layers: np.ndarray      # bsdf.layer_table of the entries, or None (layered, or no layer)
    glass: bsdf.GlassView   # of the entries from first_glass on, or None (none there)
    # Bump shadowing (bsdf.bump_shadowing) of receivers with mapped normals, None where
    # none has one: the smooth normals (N,3), Ns.N (N,), alpha2 (N,), and which entries
    # have a mapped normal (N,) bool.
    smooth_normal: np.ndarray = None
    smooth_dot: np.ndarray = None
    bump_alpha2: np.ndarray = None
    bumped: np.ndarray = None

    @classmethod
    def build(cls, index, position, normal, direction, params, eps, layered, bump=None, group=None):
        """`layered`: the camera side is `direction` (receivers; VPLs of a transposed
        gather); elsewhere the layer over a diffuse is seen from the other end, per pair,
        and such entries take the glossy path. `bump`: SurfacePoints.bump of receivers
        (light from the other end), or None. `group` (N,), if given, orders the entries
        of each kind by it (runs of one light group)."""
        normal = np.ascontiguousarray(normal, np.float32)
        direction = np.ascontiguousarray(direction, np.float32)
        per_pair = np.zeros(len(index), bool) if layered else bsdf.has_layer(params)
        glossy = bsdf.has_glossy(params) & (_dot(normal, direction) > 0) | per_pair
        glass = bsdf.has_rough_glass(params)
        kind = np.where(glass, 2, glossy.astype(np.int8))
        order = np.argsort(kind, kind="stable") if group is None else np.lexsort((group, kind))
        position = np.ascontiguousarray(np.take(position, order, axis=0), np.float32)
        normal, direction = np.take(normal, order, axis=0), np.take(direction, order, axis=0)
        params = _take_params(params, order)
        first_glass = int(np.count_nonzero(kind < 2))
        glass = bsdf.glass_view(params.take(slice(first_glass, None)), normal[first_glass:], direction[first_glass:],
                                adjoint=not layered, first=first_glass) if first_glass < len(index) else None
        ends = cls(np.take(index, order), position, _records(position), _records(position + np.float32(eps) * normal),
                   normal, direction, params, bsdf.view(params, normal, direction, np.float32, layered),
                   int(np.count_nonzero(kind == 0)), first_glass, bsdf.layer_table(params) if per_pair.any() else None,
                   glass)
        if bump is not None:
            smooth = np.ascontiguousarray(np.take(bump[0], order, axis=0), np.float32)
            ends.smooth_normal, ends.smooth_dot = smooth, _dot(smooth, normal)
            ends.bump_alpha2 = np.take(bump[1], order).astype(np.float32)
            ends.bumped = (ends.bump_alpha2 > 0) | np.any(smooth != normal, axis=1)
        return ends

    def radiant(self, power):
        """power * (diffuse, spec_base, spec_edge): three (N,3) float32 matrices."""
        return [np.ascontiguousarray((c * power.T).T) for c in (self.view.diffuse, self.view.spec_base, self.view.spec_edge)]


def _take_params(params, index):
    # np.take is several times faster than fancy indexing for row gathers.
    return bsdf.BSDFParams(*(np.take(getattr(params, f.name), index, axis=0) for f in fields(bsdf.BSDFParams)))


def _records(points):
    """(N,3) points as (N,) complex128 records of 4 float32 (the last 0), for _take_points."""
    padded = np.zeros((len(points), 4), np.float32)
    padded[:, :3] = points
    return padded.view(np.complex128).ravel()


# np.take(..., out=...) is given mode="clip" throughout: with mode="raise" (the default)
# NumPy writes into a buffer and copies it to `out`. Indices are in range by construction.
def _take_points(records, index, out):
    """(n,4) float32 view of records[index] (_Ends.records) into `out` ((n,) complex128):
    NumPy gathers 16-byte numbers 3x faster than 12-byte records."""
    return np.take(records, index, out=out, mode="clip").view(np.float32).reshape(-1, 4)


def _dot(a, b):
    """Dot products along the last axis (of length 3), broadcasting the others."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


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


def _split_index(idx, width, rows, cols):
    """Row and column of flat indices into a row-major (., width) block, into rows, cols."""
    if width & (width - 1) == 0:
        return np.right_shift(idx, width.bit_length() - 1, out=rows), np.bitwise_and(idx, width - 1, out=cols)
    return np.divmod(idx, width, out=(rows, cols))


def _across(vectors, points, others):
    """(N,M) v_i . (q_j - p_i) of vectors v at points p (N,3) and others q (M,3), float64,
    elementwise (rounded alike in every block)."""
    v = vectors.astype(np.float64)
    out = np.multiply.outer(v[:, 0], others[:, 0])
    out += np.multiply.outer(v[:, 1], others[:, 1])
    out += np.multiply.outer(v[:, 2], others[:, 2])
    out -= _dot(v, points)[:, None]
    return out


def _homogeneous(vectors, points):
    """(N,4) [v, -v.p]: its product with [q, 1] is v.(q - p)."""
    out = np.empty((len(vectors), 4), np.float32)
    out[:, :3] = vectors
    out[:, 3] = -_dot(vectors, points)
    return out


def _ones(scratch, n):
    ones = scratch("ones", n)
    ones.fill(1)
    return ones


class _Scratch:
    """Reusable arrays of one block in flight. A block's temporaries are as big as the last
    block's, and fresh ones of that size come from mmap (page faults, ~2x slower blocks)."""
    def __init__(self):
        self.arrays = {}

    def __call__(self, name, shape, dtype=np.float32):
        size = math.prod(shape) if isinstance(shape, tuple) else shape      # np.prod: ~5 us a call
        array = self.arrays.get(name)
        if array is None or array.size < size:
            array = self.arrays[name] = np.empty(size, dtype)
        return array[:size].reshape(shape)


@dataclass
class _Rays:
    """A block's shadow rays for accel.occluded_flags: segments between the pairs' ends,
    each moved eps off its surface along its normal to the side facing the other end
    (as accel.occluded_between)."""
    origins: np.ndarray     # (N,3), rows may be padded (Embree reads three floats a row)
    directions: np.ndarray  # (N,3), likewise: the far end minus the origin
    lengths: np.ndarray     # (N,) ones

    def __len__(self):
        return len(self.lengths)


@dataclass
class _Pairs:
    """The pairs of a block that face each other (n.(y - x) > -margin at both ends)."""
    dot_x: np.ndarray       # (R,C) dense n_x . (y - x)
    dot_y: np.ndarray       # (R,C) dense n_y . (x - y)
    wo_w: np.ndarray        # (R,C) dense wo . (y - x) if asked for (glossy receivers), else empty
    smooth_w: np.ndarray    # (R,C) dense smooth normal . (y - x) if asked for (bumped receivers), else empty
    win_w: np.ndarray       # (R,C) dense w_in . (x - y) if asked for (glossy VPLs), else empty
    idx: np.ndarray         # (M,) flat index of the surviving pairs, row-major
    rows: np.ndarray        # (M,) their receiver row
    cols: np.ndarray        # (M,) their VPL column
    x: np.ndarray           # (M,4) receiver position, padded with 0 (see _take_points)
    w: np.ndarray           # (M,4) y - x, padded with 0


class _Gather:
    def __init__(self, accel, receivers, vpls, power, bound, eps, vsl_radius, seed, pass_index, transposed, squared,
                 rec_sampled, vpl_sampled, split=False):
        self.accel, self.rec, self.vpl, self.power = accel, receivers, vpls, power
        # Blocks return their radiance split by the receivers' lobe categories, (R,3,3).
        self.split = split
        self.shape = (3, 3) if split else (3,)
        self.rec_sampled, self.vpl_sampled = rec_sampled, vpl_sampled
        self.transposed, self.squared = transposed, squared
        self.bound, self.eps, self.vsl_radius = bound, eps, vsl_radius
        self.seed, self.pass_index = seed, pass_index
        # VSLs (unclamped) bound rough glass connections as VPLs clamped at their own scale.
        self.glass_bound = 1.0 / vsl_radius ** 2 if np.isinf(bound) and vsl_radius > 0 else bound
        self.radiant = vpls.radiant(power)
        self.radiant_t = np.concatenate([c.T for c in self.radiant])    # (9,N) channels-first

    def _bumped(self, r0, r1):
        """Whether receivers r0:r1 have a mapped normal (bump shadowing)."""
        return self.rec.bumped is not None and bool(self.rec.bumped[r0:r1].any())

    def _shadowing(self, r0, rows, cos_x, smooth_x):
        """bsdf.bump_shadowing (lobes, diffuse) of pairs of receivers r0 + rows towards
        unit directions whose cosines with their normals and smooth normals are given."""
        rec = self.rec
        return bsdf.bump_shadowing(smooth_x, cos_x, np.take(rec.smooth_dot[r0:], rows),
                                   np.take(rec.bump_alpha2[r0:], rows))

    def _pairs(self, r0, r1, v0, v1, margin, wo_w, win_w, scratch, offset, smooth_w=False):
        """_Pairs of block (r0:r1, v0:v1), with the wo / w_in / smooth normal products if
        `wo_w` / `win_w` / `smooth_w`,
        between the ends offset along their normals if `offset` (_Ends.origins); arrays
        in `scratch`."""
        rec, vpl = self.rec, self.vpl
        R, C = r1 - r0, v1 - v0
        # Homogeneous coordinates about the block's first VPL keep the products' float32
        # cancellation small: n.(y - x) = [n, -n.(x - c)] . [y - c, 1]. The centre must not
        # depend on which receivers share the block, so border renders stay bit-identical.
        centre = vpl.position[v0]
        x = rec.position[r0:r1] - centre
        y = vpl.position[v0:v1] - centre
        left = np.concatenate([_homogeneous(rec.normal[r0:r1], x)] + [_homogeneous(rec.direction[r0:r1], x)] * wo_w
                              + ([_homogeneous(rec.smooth_normal[r0:r1], x)] if smooth_w else []))
        right = np.ones((4, C), np.float32)
        right[:3] = y.T
        along_x = _matmul(left, right, scratch("along_x", (len(left), C)))
        right = np.concatenate([_homogeneous(vpl.normal[v0:v1], y)] + [_homogeneous(vpl.direction[v0:v1], y)] * win_w).T
        left = np.ones((R, 4), np.float32)
        left[:, :3] = x
        along_y = _matmul(left, right, scratch("along_y", (R, right.shape[1])))
        dot_x, dot_y = along_x[:R], along_y[:, :C]
        mask = np.greater(dot_x, -margin, out=scratch("mask", (R, C), bool))
        mask &= np.greater(dot_y, -margin, out=scratch("mask_y", (R, C), bool))
        idx = np.flatnonzero(mask)
        n = len(idx)
        rows, cols = _split_index(idx, C, scratch("rows", n, np.int64), scratch("cols", n, np.int64))
        x = _take_points((rec.origins if offset else rec.records)[r0:r1], rows, scratch("x", n, np.complex128))
        w = _take_points((vpl.origins if offset else vpl.records)[v0:v1], cols, scratch("w", n, np.complex128))
        w -= x
        return _Pairs(dot_x, dot_y, along_x[R:R + R * wo_w], along_x[R + R * wo_w:], along_y[:, C:], idx, rows, cols,
                      x, w)

    @staticmethod
    def _squared_norms(w, scratch):
        """|w|^2 of the rows of (n,4) w (the first three columns)."""
        d2 = np.multiply(w[:, 0], w[:, 0], out=scratch("d2", len(w)))
        term = scratch("term", len(w))
        d2 += np.multiply(w[:, 1], w[:, 1], out=term)
        d2 += np.multiply(w[:, 2], w[:, 2], out=term)
        return d2

    def _segments(self, x, normal_x, y, normal_y):
        """_Rays between points x and y with their normals (accel.segments)."""
        start, direction = segments(x, normal_x, y, normal_y, self.eps)
        return _Rays(start.astype(np.float32), direction.astype(np.float32), np.ones(len(start), np.float32))

    def vpl_block(self, r0, r1, v0, v1, scratch):
        """Block (r0:r1, v0:v1) of the VPL gather as (rays, shade): the block's shadow rays
        (accel.occluded's arguments), and shade(visible) -> (summed radiance (r1-r0, 3) of
        VPLs v0:v1 at receivers r0:r1, shadow rays traced). Arrays in `scratch`.

        Pairs facing away are culled before tracing (zero powers and black receivers never
        reach the blocks); the rest of the work is done on the visible pairs only."""
        glossy_x, glossy_y = self.rec.first_glossy < r1, self.vpl.first_glossy < v1
        bumped = self._bumped(r0, r1)
        p = self._pairs(r0, r1, v0, v1, 0.0, glossy_x, glossy_y, scratch, offset=True, smooth_w=bumped)
        n = len(p.idx)
        # Both ends face each other (cosines > 0), so ends offset along their normals leave
        # their surfaces towards each other: the segment between them is the shadow ray.
        rays = _Rays(p.x[:, :3], p.w[:, :3], _ones(scratch, n))
        return rays, lambda visible: (self._vpl_shade(r0, r1, v0, v1, glossy_x, glossy_y, bumped, p, visible, scratch),
                                      n)

    def _vpl_shade(self, r0, r1, v0, v1, glossy_x, glossy_y, bumped, p, visible, scratch):
        """vpl_block's radiance from the visibility of its pairs.

        Pure Lambert: the visible clamped G scattered into a dense (points x VPLs) matrix
        W, times the VPLs' diffuse power. With a glossy end, f = diffuse + spec_base s +
        spec_edge t at both ends (bsdf.View), evaluated on the visible pairs only (a third
        of those facing each other in the bench's box): per pair the VPL's f_y power
        (3 channels), times W, W s_x, W t_x, summed per receiver over its run of pairs
        (they are in row order), times the receiver's diffuse, spec_base, spec_edge.
        `bumped` receivers' W and W s_x, W t_x take their bump shadowing's factors."""
        rec, vpl = self.rec, self.vpl
        R, C = r1 - r0, v1 - v0
        seen = np.flatnonzero(visible)
        k = len(seen)
        if k == 0:
            return np.zeros((R,) + self.shape)
        idx = np.take(p.idx, seen, out=scratch("seen_idx", k, np.int64), mode="clip")
        rows, cols = _split_index(idx, C, scratch("seen_rows", k, np.int64), scratch("seen_cols", k, np.int64))
        # The distance between the ends themselves, as the cosines (from the products) use:
        # near a sharp GGX peak a relative error of 1e-4 in it changes f by 20%.
        x = _take_points(rec.records[r0:r1], rows, scratch("seen_x", k, np.complex128))
        w = _take_points(vpl.records[v0:v1], cols, scratch("seen_w", k, np.complex128))
        w -= x
        inv_d2 = self._squared_norms(w, scratch)
        np.maximum(inv_d2, np.float32(1e-30), out=inv_d2)
        np.reciprocal(inv_d2, out=inv_d2)
        bound = np.float32(min(self.bound, 3e38))
        shadowing = None
        if bumped:
            inv_d = np.sqrt(inv_d2)
            shadowing = self._shadowing(r0, rows, np.take(p.dot_x, idx) * inv_d, np.take(p.smooth_w, idx) * inv_d)
        if not (glossy_x or glossy_y):
            geometry = np.take(np.multiply(p.dot_x, p.dot_y, out=scratch("product", (R, C))), idx,
                               out=scratch("geometry", k), mode="clip")
            geometry *= inv_d2
            geometry *= inv_d2
            np.minimum(geometry, bound, out=geometry)
            if shadowing is not None:
                geometry *= shadowing[1]
            weight = scratch("weight", R * C)
            weight.fill(0)
            if self.squared:
                weight[idx] = np.square(geometry)
                return _matmul(weight.reshape(R, C), np.square(self.radiant[0][v0:v1])) * np.square(rec.view.diffuse[:, r0:r1].T)
            weight[idx] = geometry
            lambert = _matmul(weight.reshape(R, C), self.radiant[0][v0:v1]) * rec.view.diffuse[:, r0:r1].T
            return self._as_diffuse(lambert) if self.split else lambert
        # Both ends' cosines as rows of one array, so the GGX kernel runs once for both.
        cos = scratch("cos", (2, k))
        np.take(p.dot_x, idx, out=cos[0], mode="clip")
        np.take(p.dot_y, idx, out=cos[1], mode="clip")
        inv_d = np.sqrt(inv_d2, out=scratch("inv_d", k))
        cos *= inv_d
        geometry = np.multiply(cos[0], cos[1], out=scratch("geometry", k))
        geometry *= inv_d
        geometry *= inv_d
        np.minimum(geometry, bound, out=geometry)
        # Layers seen from the other end (the kernel below overwrites cos): the VPLs', or
        # in a transposed gather the receivers'.
        layer_y = bsdf.layer_lookup(vpl.layers, cols + v0, cos[1]) if glossy_y and vpl.layers is not None else None
        layer_x = bsdf.layer_lookup(rec.layers, rows + r0, cos[0]) if glossy_x and rec.layers is not None else None
        sides = slice(0 if glossy_x else 1, 2 if glossy_y else 1)
        ends = [(rec, r0, rows, p.wo_w)] * glossy_x + [(vpl, v0, cols, p.win_w)] * glossy_y
        wo_wi, cos_o, alpha2, smith_o = (scratch(name, (len(ends), k))
                                         for name in ("wo_wi", "cos_o", "alpha2", "smith_o"))
        for e, (end, start, entry, dir_w) in enumerate(ends):
            np.take(dir_w, idx, out=wo_wi[e], mode="clip")
            for dest, constant in ((cos_o, end.view.cos_o), (alpha2, end.view.alpha2), (smith_o, end.view.smith_o)):
                np.take(constant[start:], entry, out=dest[e], mode="clip")
        wo_wi *= inv_d
        factors = scratch("factors", (2, len(ends), k))     # (s, t); the kernel overwrites cos and wo_wi
        bsdf.ggx_factors(cos_o, alpha2, smith_o, cos[sides], wo_wi, out=(factors[0], factors[1]))
        for e, (end, start, entry, _) in enumerate(ends):
            # Lambert entries of a mixed block: the kernel's values are finite but may be huge.
            if end.first_glossy > start:
                factors[:, e, entry < end.first_glossy - start] = 0
        # Per pair: f_y power, 3 channels (channels-first, so the products run along the pairs).
        f_y = np.take(self.radiant_t[:3 + 6 * glossy_y, v0:v1], cols, axis=1,
                      out=scratch("f_y", (3 + 6 * glossy_y, k)), mode="clip")
        if layer_y is not None:
            f_y[:3] *= layer_y
        if glossy_y:
            f_y[3:6] *= factors[0, -1]
            f_y[6:9] *= factors[1, -1]
            f_y[:3] += f_y[3:6]
            f_y[:3] += f_y[6:9]
        weights = scratch("weights", (1 + 2 * glossy_x, 1, k))
        weights[0, 0] = geometry
        if layer_x is not None:
            weights[0, 0] *= layer_x
        if glossy_x:
            np.multiply(factors[:, 0], geometry, out=weights[1:, 0])
        if shadowing is not None:
            weights[0, 0] *= shadowing[1]
            weights[1:, 0] *= shadowing[0]
        terms = np.multiply(weights, f_y[:3], out=scratch("terms", (len(weights), 3, k)))
        # Each receiver's run of pairs (rows are sorted): R binary searches, not passes over k.
        starts = np.searchsorted(rows, np.arange(R + 1))
        present = np.flatnonzero(starts[1:] > starts[:-1])
        out = np.zeros((R,) + self.shape)
        colours = (rec.view.diffuse, rec.view.spec_base, rec.view.spec_edge)[:len(weights)]
        if self.squared:
            pairs = sum(terms[a] * np.take(c, rows + r0, axis=1) for a, c in enumerate(colours))
            out[present] = np.add.reduceat(np.square(pairs), starts[present], axis=1).T
            return out
        sums = np.add.reduceat(terms.reshape(-1, k), starts[present], axis=1)
        lobes = [sums[3 * a:3 * a + 3].T * c[:, r0 + present].T for a, c in enumerate(colours)]
        if self.split:
            # The receiver's diffuse colour is its diffuse lobe; spec_base and spec_edge its GGX lobe.
            out[present, 0] = lobes[0]
            out[present, 1] = sum(lobes[1:], np.zeros_like(lobes[0]))
        else:
            out[present] = sum(lobes)
        return out

    @staticmethod
    def _as_diffuse(radiance):
        """(R,3) radiance of Lambert receivers as their split."""
        out = np.zeros(radiance.shape[:1] + (3, 3))
        out[:, 0] = radiance
        return out

    def _receiver_split(self, rows, direction, contribution, sampled):
        """light_passes.lobe_split of pair contributions (M,3) through receivers `rows`
        towards unit directions `direction`, `sampled` as bsdf.evaluate's."""
        rec = self.rec
        bump = None
        if rec.smooth_normal is not None:
            bump = (np.take(rec.smooth_normal, rows, axis=0), np.take(rec.bump_alpha2, rows))
        return lobe_split(_take_params(rec.params, rows), np.take(rec.normal, rows, axis=0).astype(np.float64),
                          np.take(rec.direction, rows, axis=0).astype(np.float64), direction, contribution,
                          sampled=sampled, bump=bump)

    def pair_bsdf(self, at_vpl, rows, cols, w, inv_d, cos_x, cos_y, bumped):
        """f (M,3) float64 at the VPL end (`at_vpl`) or the receiver end of pairs of
        receivers `rows` and VPLs `cols` (entries of the _Ends), with w = y - x (M,3)
        float64, inv_d = 1/|w| and the ends' cosines towards each other; `bumped`: some
        of the receivers may have a mapped normal (bump shadowing)."""
        rec, vpl = self.rec, self.vpl
        end, index, cos_i, towards = (vpl, cols, cos_y, -1.0) if at_vpl else (rec, rows, cos_x, 1.0)
        wo_wi = towards * _dot(np.take(end.direction, index, axis=0), w) * inv_d
        # A receiver's connection to a VPL stands for indirect light, which Cycles
        # reaches by BSDF sampling; the VPL's own, for a light sample when it came
        # straight from an emitter (bsdf module doc).
        sampled = np.take(self.vpl_sampled if at_vpl else self.rec_sampled, index)
        shadowing = None
        if not at_vpl and bumped:
            smooth_x = _dot(np.take(rec.smooth_normal, rows, axis=0), w) * inv_d
            shadowing = self._shadowing(0, rows, cos_x, smooth_x)
        return bsdf.evaluate_points(end.params, end.view, index, cos_i, wo_wi, self.transposed != at_vpl,
                                    sampled, end.glass, shadowing)

    def lit_pairs(self, rows, cols, w, inv_d, cos_x, cos_y, bumped, first_at_vpl):
        """The pairs of receivers `rows` and VPLs `cols` (pair_bsdf's arguments) that carry
        light before their visibility -> (their indices among the pairs, their connections
        f_x f_y power min(G, b) (K,3) float64). The end `first_at_vpl` says is evaluated
        first, the other only where that is not 0 (a rough glass end first: its lobe is 0
        in most directions)."""
        f_first = self.pair_bsdf(first_at_vpl, rows, cols, w, inv_d, cos_x, cos_y, bumped)
        nonzero = np.flatnonzero(bsdf.any_positive(f_first))
        f_first, rows, cols, w, inv_d, cos_x, cos_y = (np.take(a, nonzero, axis=0)
                                                       for a in (f_first, rows, cols, w, inv_d, cos_x, cos_y))
        geometry = np.minimum(np.abs(cos_x * cos_y) * np.square(inv_d), self.glass_bound)
        contribution = f_first * self.pair_bsdf(not first_at_vpl, rows, cols, w, inv_d, cos_x, cos_y, bumped) * \
            np.take(self.power, cols, axis=0) * geometry[:, None]
        lit = np.flatnonzero(bsdf.any_positive(contribution))
        return nonzero[lit], np.take(contribution, lit, axis=0)

    def glass_block(self, r0, r1, v0, v1, scratch):
        """As vpl_block for a block with rough glass at one end or both (see the module doc)."""
        rec, vpl = self.rec, self.vpl
        R, C = r1 - r0, v1 - v0
        out = np.zeros((R,) + self.shape)
        x, y = rec.position[r0:r1].astype(np.float64), vpl.position[v0:v1].astype(np.float64)
        cos_x, cos_y = _across(rec.normal[r0:r1], x, y), _across(vpl.normal[v0:v1], y, x).T
        # Rough glass ends take light from both sides, the others only above their horizon
        # (receivers may straddle the glass boundary, VPLs do not).
        keep = cos_x > 0
        keep[max(rec.first_glass - r0, 0):] = True
        if v0 < vpl.first_glass:
            keep &= cos_y > 0
        keep = np.flatnonzero(keep)
        rows, cols = np.divmod(keep, C)
        w = np.take(y, cols, axis=0) - np.take(x, rows, axis=0)
        inv_d = 1.0 / np.sqrt(np.maximum(_dot(w, w), 1e-30))
        cos_x, cos_y = np.take(cos_x, keep) * inv_d, np.take(cos_y, keep) * inv_d

        # The glass end first (the VPLs if they have it: not all of a block's receivers may).
        rows, cols = rows + r0, cols + v0
        lit, contribution = self.lit_pairs(rows, cols, w, inv_d, cos_x, cos_y, self._bumped(r0, r1),
                                           first_at_vpl=v0 >= vpl.first_glass)
        rows, cols = np.take(rows, lit), np.take(cols, lit)
        rays = self._segments(np.take(rec.position, rows, axis=0), np.take(rec.normal, rows, axis=0),
                              np.take(vpl.position, cols, axis=0), np.take(vpl.normal, cols, axis=0))
        if self.squared:
            contribution = np.square(contribution)
        if self.split:
            unit = np.take(w, lit, axis=0) * np.take(inv_d, lit)[:, None]
            contribution = self._receiver_split(rows, unit, contribution, np.take(self.rec_sampled, rows))

        def shade(visible):
            add_rows(out, rows[visible] - r0, contribution[visible])
            return out, len(lit)
        return rays, shade

    def vsl_block(self, r0, r1, v0, v1, scratch):
        """As vpl_block for virtual spherical lights of radius r (Hasan et al. 2009): the
        VPL's power spread over the cone its sphere subtends, integrated with one cone
        sample and one BSDF sample at the receiver (power heuristic); one shadow ray to
        the centre. Far away (d >> r) it equals the VPL; near it stays bounded."""
        rec, vpl = self.rec, self.vpl
        r = self.vsl_radius
        out = np.zeros((r1 - r0,) + self.shape)
        # The cone reaches above a tangent plane iff n . (y - x) > -r.
        p = self._pairs(r0, r1, v0, v1, r, False, False, scratch, offset=False)
        if len(p.idx) == 0:
            return self._segments(*[np.zeros((0, 3))] * 4), lambda visible: (out, 0)
        rs, vs = p.rows + r0, p.cols + v0
        d2 = self._squared_norms(p.w, scratch)
        dist = np.sqrt(d2.astype(np.float64))
        axis = p.w[:, :3] / np.maximum(dist, 1e-30)[:, None]
        sin2 = np.minimum(1.0, r * r / np.maximum(d2, 1e-30))
        cos_max = np.sqrt(1.0 - sin2)
        solid_angle = 2 * np.pi * sin2 / (1.0 + cos_max)      # 2 pi (1 - cos), without cancellation
        u = self._pair_uniforms(rs, vpl.index[vs])
        px, py = _take_params(rec.params, rs), _take_params(vpl.params, vs)
        nx, wo = np.take(rec.normal, rs, axis=0), np.take(rec.direction, rs, axis=0)
        ny, w_in = np.take(vpl.normal, vs, axis=0), np.take(vpl.direction, vs, axis=0)

        sampled = np.take(self.vpl_sampled, vs)

        def at_vsl(wi):
            return bsdf.evaluate(py, ny, w_in, -wi, adjoint=True, sampled=sampled) * np.maximum(-_dot(ny, wi), 0.0)[:, None]

        cone_dir = sampling.to_world(sampling.uniform_cone(u(0), u(1), cos_max), axis)
        bump = None if rec.smooth_normal is None else (np.take(rec.smooth_normal, rs, axis=0),
                                                       np.take(rec.bump_alpha2, rs))
        f_cone, pdf_cone = bsdf.evaluate_with_pdf(px, nx, wo, cone_dir, bump)
        f_cone *= np.maximum(_dot(nx, cone_dir), 0.0)[:, None]
        ratio = pdf_cone * solid_angle          # p_bsdf / p_cone
        contribution = f_cone * at_vsl(cone_dir) * (solid_angle / (1.0 + ratio * ratio))[:, None]
        bsdf_dir, weight, pdf, delta = bsdf.sample(px, nx, wo, np.stack([u(2), u(3), u(4)], axis=1), bump=bump)
        in_cone = (_dot(bsdf_dir, axis) >= cos_max) & ~delta & (pdf > 0)
        ratio = np.where(in_cone, pdf * solid_angle, 0.0)
        by_bsdf = weight * at_vsl(bsdf_dir) * (ratio * ratio / (1.0 + ratio * ratio))[:, None]
        if self.split:
            # Each technique's share split in its own direction.
            contribution = self._receiver_split(rs, cone_dir, contribution, False) + \
                self._receiver_split(rs, bsdf_dir, by_bsdf, True)
        else:
            contribution += by_bsdf
        power = np.take(self.power, vs, axis=0) / (np.pi * r * r)
        contribution *= power[:, None] if self.split else power
        bright = np.flatnonzero(contribution.reshape(len(rs), -1).max(axis=1) > 0)
        rays = self._segments(np.take(rec.position, rs[bright], axis=0), nx[bright],
                              np.take(vpl.position, vs[bright], axis=0), ny[bright])

        def shade(visible):
            add_rows(out, p.rows[bright[visible]], contribution[bright[visible]])
            return out, len(bright)
        return rays, shade

    def _pair_uniforms(self, receiver, vpl):
        """Counter-based uniforms per (receiver point, VPL, pass), keyed by the point's
        position bits and the VPL's index in its set: independent of G-buffer order,
        blocks and threads."""
        key = position_keys(np.take(self.rec.position, receiver, axis=0)) ^ \
            (vpl.astype(np.uint64) * np.uint64(0xD1B54A32D192ED03))
        return sampling.pixel_rng(self.seed, sampling.STREAM_VSL, key, self.pass_index)


def position_keys(position):
    """(N,) uint64 keys of float32 points (N,3) from their bits, for counter-based random
    numbers that do not depend on the G-buffer's order, blocks or threads."""
    bits = np.ascontiguousarray(position, np.float32).view(np.uint32).astype(np.uint64)
    return (bits[:, 0] * np.uint64(0x9E3779B97F4A7C15)) ^ (bits[:, 1] * np.uint64(0xC2B2AE3D27D4EB4F)) ^ \
        (bits[:, 2] * np.uint64(0x165667B19E3779F9))


def gather(accel, vpl_set, gbuffer, connections, scene_radius, pass_index, cancel=None, progress=None, stats=None,
           transposed=False, squared=False, from_emitter=None, groups=0, split=False):
    """(N,3) float32 radiance leaving each G-buffer point towards gbuffer.wo, lit by the
    VPLs of `vpl_set` (not multiplied by the points' throughput), connected as
    `connections` (a Connections) says; `scene_radius` sets the rays' offsets and
    `pass_index` keys the VSLs' samples.

    `transposed`: the G-buffer holds light-path vertices (wo towards the light) and the
    VPL set camera points (incoming = towards the camera), so the BSDFs' refractions
    swap their camera and adjoint forms (bsdf module doc); not with VSLs.

    Rough glass at a VPL that came straight from an emitter is evaluated as in a light
    sample, elsewhere as BSDF sampling reaches it (bsdf module doc); `from_emitter` (N,)
    bool tells that of the G-buffer's points when they are light-path vertices
    (transposed; default none).

    `squared`: per point the sum over the VPLs of each connection's square (per channel),
    not of the connections: the second moments of the VPL distributions' estimates
    (distribute/contribution.py); not with VSLs.

    `cancel()` is polled between blocks: when it returns True the sum so far is returned
    (whole VPL blocks for some points, fewer for others). `progress(vpls_done)` is called
    each time every point has received another block of VPLs (counting the VPLs with
    non-zero power, the ones gathered). `stats`, when a dict, gets
    "pairs" (point-VPL pairs considered) and "shadow_rays" added.

    `groups` > 0: (N, groups, 3) float32, the radiance split by the VPLs' light group
    (vpl_set.group in slot group, -1 in the last slot). The VPLs are ordered by group
    within each kind and no block straddles two groups, so each block's sum goes whole
    to its group's slot: no per-pair cost.

    `split`: (N,3,3) float64 instead, the radiance split by the receivers' lobe categories
    (light_passes: the gather's sums per receiver colour, light_passes.lobe_split in its
    rough glass and VSL blocks); it sums to the (N,3) one. Not transposed or squared.
    With both, (N, groups, 3, 3)."""
    if (transposed or squared) and connections.spherical:
        raise ValueError("a transposed or squared gather takes VPLs, not VSLs")
    if split and (transposed or squared):
        raise ValueError("only a camera gather is split by lobes")
    shape = ((groups,) if groups else ()) + ((3, 3) if split else (3,))
    out = np.zeros((len(gbuffer.position),) + shape, np.float64 if split else np.float32)
    receivers = np.flatnonzero(~bsdf.is_delta(gbuffer.params))
    lit_vpls = np.flatnonzero(np.max(vpl_set.power, axis=1) > 0) if len(vpl_set) else np.zeros(0, np.int64)
    if len(receivers) == 0 or len(lit_vpls) == 0:
        return out
    eps = ray_offset(scene_radius)
    rec = _Ends.build(receivers, gbuffer.position[receivers], gbuffer.normal[receivers], gbuffer.wo[receivers],
                      _take_params(gbuffer.params, receivers), eps, layered=not transposed,
                      bump=gbuffer.bump(receivers))
    slot = slot_of(vpl_set.group[lit_vpls], groups) if groups else None
    vpl = _Ends.build(lit_vpls, vpl_set.position[lit_vpls], vpl_set.normal[lit_vpls], vpl_set.incoming[lit_vpls],
                      _take_params(vpl_set.params, lit_vpls), eps, layered=transposed, group=slot)
    job = _Gather(accel, rec, vpl, np.ascontiguousarray(vpl_set.power[vpl.index], np.float32),
                  connections.bound, eps, connections.vsl_radius, connections.seed, pass_index, transposed,
                  squared, np.ones(len(receivers), bool) if from_emitter is None else ~from_emitter[rec.index],
                  np.ones(len(lit_vpls), bool) if transposed else vpl_set.depth[vpl.index] > 1, split)
    plain = job.vsl_block if connections.spherical else job.vpl_block

    def kernel(r0, r1, v0, v1, scratch):
        glass = r0 >= rec.first_glass or v0 >= vpl.first_glass
        return (job.glass_block if glass else plain)(r0, r1, v0, v1, scratch)

    threads = connections.threads
    num_points, num_vpls = len(rec.position), len(vpl.position)
    plain_pairs = pairs_per_block("vsl" if connections.spherical else "vpl", connections.memory_budget_mb, threads)
    glass_pairs = pairs_per_block("glass", connections.memory_budget_mb, threads)

    # The VPLs' slot in vpl order, and the ends of its runs (VPL spans stop there).
    vpl_slot = np.zeros(num_vpls, np.int64) if slot is None else slot[np.searchsorted(lit_vpls, vpl.index)]
    run_ends = np.flatnonzero(np.diff(vpl_slot)) + 1

    def spans(start, stop, step):
        return [(a, min(a + step, stop)) for a in range(start, stop, step)]

    def vpl_spans(start, stop):
        cuts = [start] + [int(c) for c in run_ends if start < c < stop] + [stop]
        return [span for a, b in zip(cuts[:-1], cuts[1:]) for span in spans(a, b, VPLS_PER_BLOCK)]

    def row_spans(v0, v1):
        # Heights from the span's own width: the few rough glass VPLs of a set would
        # otherwise get blocks of a few hundred pairs, each paying a block's fixed cost.
        def height(pairs):
            split = max(-(-num_points // ROW_BLOCKS), MIN_BLOCK_PAIRS // (v1 - v0))
            return int(max(1, min(pairs, split * (v1 - v0)) // (v1 - v0)))
        if v0 >= vpl.first_glass:
            return spans(0, num_points, height(glass_pairs))
        return spans(0, rec.first_glass, height(plain_pairs)) + spans(rec.first_glass, num_points, height(glass_pairs))
    blocks = [(r0, r1, v0, v1)
              for v0, v1 in vpl_spans(0, vpl.first_glass) + vpl_spans(vpl.first_glass, num_vpls)
              for r0, r1 in row_spans(v0, v1)]
    total = np.zeros((num_points,) + shape)
    counts = {"pairs": 0, "shadow_rays": 0}

    def collect(block, result):
        r0, r1, v0, v1 = block
        if groups:
            total[r0:r1, vpl_slot[v0]] += result[0]
        else:
            total[r0:r1] += result[0]
        counts["pairs"] += (r1 - r0) * (v1 - v0)
        counts["shadow_rays"] += result[1]
        if progress is not None and r1 == num_points:
            progress(v1)

    _run_in_order(kernel, accel, blocks, threads, cancel, collect)
    out[rec.index] = total
    if stats is not None:
        for key, value in counts.items():
            stats[key] = stats.get(key, 0) + value
    return out


def blocks_in_flight(threads):
    """Blocks whose arrays are alive at once: one per worker (_run_in_order)."""
    return threads


def pairs_per_block(kind, memory_budget_mb, threads):
    """Pairs in a block of `kind` (BLOCKS), fewer if need be for its blocks in flight to
    stay within a tenth of the memory budget."""
    pairs, bytes_per_pair = BLOCKS[kind]
    return max(1, min(pairs, memory_budget_mb * (1 << 20) // (10 * bytes_per_pair * blocks_in_flight(threads))))


def gather_bytes(use_vsl, memory_budget_mb, threads):
    """The gather's working memory: its blocks in flight, of the biggest kind it uses."""
    return blocks_in_flight(threads) * max(pairs_per_block(kind, memory_budget_mb, threads) * BLOCKS[kind][1]
                                           for kind in ("vsl" if use_vsl else "vpl", "glass"))


def _run_block(kernel, accel, block, scratch):
    """One block whole: its NumPy work, its shadow rays in one Embree call, its shading ->
    (rays traced, shade's result)."""
    rays, shade = kernel(*block, scratch)
    n = len(rays)
    visible = scratch("visible", n, bool)
    if n:
        np.equal(accel.occluded_flags(rays.origins, rays.directions, rays.lengths), -1, out=visible)
    return n, shade(visible)


# Work spread over the render's threads outside the gather's blocks (the emission stage,
# camera paths, direct light, the exact gather of a G-buffer: pipeline.py) runs in pieces
# of at most this many pixels / points, so NumPy and Embree get arrays large enough to
# release the GIL most of the time; a range is cut into a multiple of PIECE_GROUPS equal
# pieces, which keeps up to that many workers equally busy. A range of fewer than
# PIECE_GROUPS * MIN_PIECE_SIZE entries is cut into fewer pieces, of at least MIN_PIECE_SIZE:
# below that a piece's per-call Python costs more than a second worker gains (a 24 x 24
# render in 8 pieces took 1.5x as long as in one). The pieces, hence the images, do not
# depend on the thread count.
PIECE_SIZE = 4096
PIECE_GROUPS = 8
MIN_PIECE_SIZE = 1024


def pieces(a, b):
    """[a, b) cut into a multiple of PIECE_GROUPS ranges of at most PIECE_SIZE, as equal as
    can be (fewer, of at least MIN_PIECE_SIZE, in a short range; one if it is shorter)."""
    n = b - a
    count = min(max(1, n // MIN_PIECE_SIZE), PIECE_GROUPS * -(-n // (PIECE_GROUPS * PIECE_SIZE)))
    edges = [a + (b - a) * i // count for i in range(count + 1)] if count else [a, a]
    return list(zip(edges[:-1], edges[1:]))


def gather_in_pieces(accel, vpl_set, gbuffer, connections, scene_radius, pass_index, cancel=None, **kwargs):
    """gather() of pieces of the G-buffer (pieces) on connections.threads workers, each
    gathering whole pieces on one thread, so its per-call setup of the receivers (_Ends.build,
    NumPy work on the pieces' points) runs in parallel too, as do passes of a few VPLs,
    which make few blocks. The blocks in flight stay those of gather() (each worker's
    budget its share). `cancel()` is polled by the calling thread; once True, the pieces
    not started stay 0 (as gather's own blocks do). `kwargs`: gather's groups / split.
    The same result on any thread count."""
    ranges, threads = pieces(0, len(gbuffer)), connections.threads
    if len(ranges) == 1:
        return gather(accel, vpl_set, gbuffer, connections, scene_radius, pass_index, cancel, **kwargs)
    one = replace(connections, threads=1, memory_budget_mb=max(1, connections.memory_budget_mb // threads))
    cancelled = [False]

    def poll():
        cancelled[0] = cancelled[0] or bool(cancel is not None and cancel())
        return cancelled[0]

    def job(piece):
        return gather(accel, vpl_set, gbuffer.take(slice(*piece)), one, scene_radius, pass_index,
                      lambda: cancelled[0], **kwargs)
    none = job((0, 0))
    out = np.zeros((len(gbuffer),) + none.shape[1:], none.dtype)
    for (a, b), radiance in in_order(job, ranges, threads, poll):
        out[a:b] = radiance
    return out


def in_order(job, items, threads, cancel=None):
    """(item, job(item)) for each of `items`, in their order, job run by `threads` workers
    (in the calling thread for one). Once cancel() turns True, items not started yet are
    dropped and those started still yielded. The queue holds twice as many items as
    workers, so none waits for the caller; closing the generator drops the items not
    started and waits for the others.

    For NumPy work on large arrays (NumPy and Embree release the GIL on them, so the
    workers hold it only for the Python between calls); the caller sums the results in
    item order, so they do not depend on the thread count."""
    if threads <= 1:
        for item in items:
            if cancel is not None and cancel():
                return
            yield item, job(item)
        return
    pool = ThreadPoolExecutor(threads)
    try:
        pending = deque()
        for item in items:
            if cancel is not None and cancel():
                dropped = [future.cancel() for _, future in pending]
                pending = deque(entry for entry, gone in zip(pending, dropped) if not gone)
                break
            pending.append((item, pool.submit(job, item)))
            if len(pending) >= 2 * threads:
                item, future = pending.popleft()
                yield item, future.result()
        while pending:
            item, future = pending.popleft()
            yield item, future.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _run_in_order(kernel, accel, blocks, threads, cancel, collect):
    """For each block: rays, shade = kernel(*block, scratch), shade(visibility of rays),
    collected in block order by the calling thread (a fixed summation order, whatever the
    thread count); blocks not started when cancel() turns True are dropped.

    `threads` workers each run whole blocks, NumPy work and shadow rays alike (in_order).
    (Leaving the NumPy work to one thread and only the shadow rays to the others kept
    ~1.5 cores busy on glossy and rough glass scenes, whose NumPy work outweighs their
    rays.) Blocks in flight: blocks_in_flight(threads), each with its worker's scratch
    arrays."""
    own = threading.local()

    def job(block):
        scratch = getattr(own, "scratch", None)
        if scratch is None:
            scratch = own.scratch = _Scratch()
        return _run_block(kernel, accel, block, scratch)
    for block, (n, result) in in_order(job, blocks, threads, cancel):
        accel.rays_traced += n
        collect(block, result)
