"""A light tree for choosing the emitter of next-event estimation (docs/ALGORITHMS.md 10).

Cycles' light tree (kernel/light/tree.h, after Conty Estevez & Kulla 2018): a binary
tree over the emitters that have a position (point, spot, area lights, emissive
triangles). Every node bounds its emitters by an axis-aligned box, their summed
intensity and an orientation cone (axis, theta_o bounding the emitters' normals or spot
axes, theta_e the spread of emission around them). A receiving point descends from the
root, choosing each child with a probability from that child's importance for the point
(intensity x incidence cosine x emission cosine / distance^2, from bounds of the angles
the box can subtend), the average of the probabilities from the most and the least
importance, as Cycles does, except where a child has no least importance: Cycles then
gives it a share regardless, which in a room of lamps around a mesh light sends half of
the samples at every level to the wrong side (at surface points of
examples/many_lights.py: 6x the variance of the most importances alone there, two
thirds of the flux choice's). The choice probability of an emitter is the product along its
root-to-leaf path.

Importance is zero only where no emitter of the node can light the point (behind every
emitting side, outside every spot cone), so every emitter that contributes keeps a
positive probability and the estimator stays unbiased. The receiver's hemisphere is not
used to cull (rough glass receives from both sides): it weights by |cos| only.

The build is top-down, one level at a time: every node with more than one emitter splits
its emitters at the middle of their centres' longest extent (at the median deeper than
MAX_MIDPOINT_LEVELS levels, or where all centres coincide), one emitter per leaf.
"""
from functools import cached_property

import numpy as np

# Levels split at the middle of the emitters' extent; deeper ones at the median, which
# bounds the depth of clustered emitters.
MAX_MIDPOINT_LEVELS = 32
# Slack (radians) of the emission-cone test: rounding must never cull a point that is lit.
_EPS_ANGLE = 1e-7
# Receivers per step of a descent: a chunk's arrays fit in a core's cache.
_CHUNK = 8192


def _dot(a, b):
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def _sin_from_cos(c):
    return np.sqrt(np.maximum(0.0, 1.0 - c * c))


def _angle_between(a, b):
    """Angles between unit vectors, accurate near 0 and pi."""
    return 2.0 * np.arctan2(np.linalg.norm(a - b, axis=1), np.linalg.norm(a + b, axis=1))


def _any_perpendicular(a):
    helper = np.where((np.abs(a[:, 0]) < 0.9)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    p = np.cross(a, helper)
    return p / np.linalg.norm(p, axis=1, keepdims=True)


def merge_cones(axis_a, theta_o_a, theta_e_a, two_sided_a, axis_b, theta_o_b, theta_e_b, two_sided_b):
    """The smallest cone of Conty Estevez & Kulla's union bounding cones a and b (arrays
    of rows). A two-sided cone stands for itself and its mirror image (emissive
    triangles); merged with a one-sided one it becomes the whole sphere."""
    two_sided = two_sided_a & two_sided_b
    theta_o_a = np.where(two_sided_a & ~two_sided, np.pi, theta_o_a)
    theta_o_b = np.where(two_sided_b & ~two_sided, np.pi, theta_o_b)
    axis_b = np.where((two_sided & (_dot(axis_a, axis_b) < 0))[:, None], -axis_b, axis_b)
    swap = theta_o_b > theta_o_a     # a: the wider cone
    wide_axis = np.where(swap[:, None], axis_b, axis_a)
    narrow_axis = np.where(swap[:, None], axis_a, axis_b)
    wide_o, narrow_o = np.maximum(theta_o_a, theta_o_b), np.minimum(theta_o_a, theta_o_b)
    theta_d = _angle_between(wide_axis, narrow_axis)
    contains = np.minimum(theta_d + narrow_o, np.pi) <= wide_o
    theta_o = 0.5 * (wide_o + theta_d + narrow_o)
    whole = ~contains & (theta_o >= np.pi)
    # Rotate the wide axis towards the narrow one by what the union adds on that side.
    perp = narrow_axis - _dot(wide_axis, narrow_axis)[:, None] * wide_axis
    perp_len = np.linalg.norm(perp, axis=1)
    perp = np.where((perp_len > 1e-12)[:, None], perp / np.maximum(perp_len, 1e-300)[:, None],
                    _any_perpendicular(wide_axis))
    rotate = theta_o - wide_o
    rotated = np.cos(rotate)[:, None] * wide_axis + np.sin(rotate)[:, None] * perp
    keep = contains | whole
    axis = np.where(keep[:, None], wide_axis, rotated)
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    theta_o = np.where(contains, wide_o, np.where(whole, np.pi, theta_o))
    return axis, theta_o, np.maximum(theta_e_a, theta_e_b), two_sided


def _levels(order, halves):
    """The topology of a tree built top-down one level at a time over the items of
    `order` (a permutation, rearranged in place): (left child of every node, -1 at leaves
    (the right child is left + 1); the item of every leaf, -1 at inner nodes; the node ids
    of each level). `halves(s, c, depth)` -> how many of each splitting node's items
    order[s:s+c] go to its left child, which it may first reorder in `order`."""
    n = len(order)
    # The nodes of one level as (first position in `order`, count).
    level_start, level_count = np.array([0]), np.array([n])
    starts, counts, lefts = [], [], []
    first_id = 0
    while len(level_start):
        split = level_count > 1
        left = np.full(len(level_start), -1, np.int64)
        next_first = first_id + len(level_start)
        left[split] = next_first + 2 * np.arange(int(split.sum()))
        starts.append(level_start)
        counts.append(level_count)
        lefts.append(left)
        s, c = level_start[split], level_count[split]
        if len(s) == 0:
            break
        half = halves(s, c, len(starts))
        level_start = np.stack([s, s + half], axis=1).reshape(-1)
        level_count = np.stack([half, c - half], axis=1).reshape(-1)
        first_id = next_first
    left = np.concatenate(lefts)
    first = np.concatenate(starts)
    leaf_item = np.where(left < 0, order[first], -1)
    bounds = np.cumsum([0] + [len(x) for x in lefts])
    return left, leaf_item, [np.arange(a, b) for a, b in zip(bounds[:-1], bounds[1:])], \
        (order, first, np.concatenate(counts))


def _split(centre):
    """The tree's topology (_levels) over emitters with centres `centre` (n,3): every
    node splits at the middle of its centres' longest extent."""
    order = np.arange(len(centre))

    def halves(s, c, depth):
        offsets = np.cumsum(c) - c
        positions = np.repeat(s - offsets, c) + np.arange(c.sum())
        segment = np.repeat(np.arange(len(s)), c)
        members = order[positions]
        pts = centre[members]
        extent = np.maximum.reduceat(pts, offsets, axis=0) - np.minimum.reduceat(pts, offsets, axis=0)
        longest = np.argmax(extent, axis=1)
        key = pts[np.arange(len(pts)), longest[segment]]
        sort = np.lexsort((key, segment))
        order[positions], key = members[sort], key[sort]
        if depth > MAX_MIDPOINT_LEVELS:
            return c // 2
        # The middle of the centres' extent: compact clusters (a mesh light's
        # triangles) get subtrees of their own, apart from the lamps around them.
        middle = key[offsets] + 0.5 * extent[np.arange(len(s)), longest]
        half = np.add.reduceat((key < middle[segment]).astype(np.int64), offsets)
        return np.where((half > 0) & (half < c), half, c // 2)
    return _levels(order, halves)


def _spread_bits(v):
    """The low 21 bits of uint64 v moved to every third bit (a Morton code's one axis)."""
    v = v & np.uint64(0x1FFFFF)
    for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                        (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)):
        v = (v | (v << np.uint64(shift))) & np.uint64(mask)
    return v


def _highest_bit(v):
    """The highest set bit of each uint64 (0 for 0)."""
    for shift in (1, 2, 4, 8, 16, 32):
        v = v | (v >> np.uint64(shift))
    return v ^ (v >> np.uint64(1))


def morton_codes(centre, classes=None):
    """(n,) uint64 Morton codes of points `centre` (n,3): 21 bits an axis over the cube
    bounding them; with `classes` (n,) in 0-7, those in the top 3 bits and 20 bits an axis."""
    lo = centre.min(axis=0)
    extent = max(float(np.max(centre.max(axis=0) - lo)), 1e-300)
    bits = 21 if classes is None else 20
    cell = np.minimum(((centre - lo) / extent * (1 << bits)).astype(np.int64), (1 << bits) - 1).astype(np.uint64)
    codes = (_spread_bits(cell[:, 0]) << np.uint64(2)) | (_spread_bits(cell[:, 1]) << np.uint64(1)) \
        | _spread_bits(cell[:, 2])
    if classes is not None:
        codes |= np.asarray(classes, np.uint64) << np.uint64(60)
    return codes


def morton_split(centre, classes=None):
    """As _split, from one sort: the centres' Morton codes (morton_codes) sorted once, every
    node splits its run of codes where their highest differing bit turns on (a binary
    radix tree: the middle of the node's cell along one axis), at the middle of the run
    where all codes are equal. Cheaper than _split's sort per level for many emitters (VPL
    sets, Lin & Yuksel 2020). `classes` (n,) in 0-7: the top levels split the emitters by
    class first."""
    codes = morton_codes(centre, classes)
    order = np.argsort(codes, kind="stable")
    codes = codes[order]

    def halves(s, c, depth):
        last = codes[s + c - 1]
        bit = _highest_bit(codes[s] ^ last)
        # The first code of the run with that bit (the run shares every higher bit).
        return np.where(bit > 0, np.searchsorted(codes, last & ~(bit - np.uint64(1))) - s, c // 2)
    return _levels(order, halves)


class LightTree:
    """Tree over n emitters given as arrays of rows: box `lo`, `hi` (n,3); `intensity`
    (n,) their mean-RGB radiant intensity along their axis (W/sr: I for point lights,
    L A for planar emitters), so that intensity cos / d^2 estimates the irradiance of
    every kind; cone `axis` (n,3), `theta_o`, `theta_e` (n,); `two_sided` (n,) emits
    around -axis as well; `omni` (n,) emits the same in every direction (point lights:
    the cone is ignored and the light is a disk facing the receiver, as in Cycles).
    `split`: the topology's build (_split, or morton_split). `flat_below`: subtrees of at
    most that many emitters choose one by intensity alone, not by descending them (VPL
    trees: vpl_tree.FLAT_BELOW); 0: every choice descends to a leaf."""

    def __init__(self, lo, hi, intensity, axis, theta_o, theta_e, two_sided, omni, split=_split, flat_below=0):
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        n = len(lo)
        if n == 0:
            raise ValueError("a light tree needs at least one emitter")
        # levels: the node ids of each level, root first.
        self.left, self.leaf_emitter, self.levels, (order, self._first, self._count) = split(0.5 * (lo + hi))
        # A node's emitters are order[first:first + count]; below flat_below of them the
        # choice is by intensity alone, from their running sum in that order (_cumulative).
        self.flat_below = flat_below
        self._order = order
        self.depth = len(self.levels) - 1
        m = len(self.left)
        leaf = self.left < 0

        self.lo, self.hi = np.zeros((m, 3)), np.zeros((m, 3))
        self.intensity = np.zeros(m)
        self.axis, self.theta_o, self.theta_e = np.zeros((m, 3)), np.zeros(m), np.zeros(m)
        self.two_sided, self.omni = np.zeros(m, bool), np.zeros(m, bool)
        e = self.leaf_emitter[leaf]
        self.lo[leaf], self.hi[leaf], self.intensity[leaf] = lo[e], hi[e], np.asarray(intensity, np.float64)[e]
        self.axis[leaf] = np.asarray(axis, np.float64)[e]
        self.theta_o[leaf], self.theta_e[leaf] = np.asarray(theta_o)[e], np.asarray(theta_e)[e]
        self.two_sided[leaf], self.omni[leaf] = np.asarray(two_sided)[e], np.asarray(omni)[e]
        # Bottom-up: inner nodes of the deepest level first.
        for level in range(self.depth - 1, -1, -1):
            ids = self.levels[level]
            ids = ids[self.left[ids] >= 0]
            a, b = self.left[ids], self.left[ids] + 1
            self.lo[ids] = np.minimum(self.lo[a], self.lo[b])
            self.hi[ids] = np.maximum(self.hi[a], self.hi[b])
            self.intensity[ids] = self.intensity[a] + self.intensity[b]
            self.axis[ids], self.theta_o[ids], self.theta_e[ids], self.two_sided[ids] = merge_cones(
                self.axis[a], self.theta_o[a], self.theta_e[a], self.two_sided[a],
                self.axis[b], self.theta_o[b], self.theta_e[b], self.two_sided[b])
            self.omni[ids] = self.omni[a] & self.omni[b]

        # Per-node constants of the importance: omni nodes face the receiver (theta = 0)
        # with theta_o = 0 and theta_e = pi / 2.
        theta_o_eff = np.where(self.omni, 0.0, self.theta_o)
        theta_e_eff = np.where(self.omni, 0.5 * np.pi, self.theta_e)
        self._centre = 0.5 * (self.lo + self.hi)
        self._radius2 = np.sum((self.hi - self._centre) ** 2, axis=1)
        reach = theta_o_eff + theta_e_eff + _EPS_ANGLE
        spread = theta_e_eff - theta_o_eff
        # cos theta = max(c, slope c + offset) with c the cosine to the axis: c one-sided,
        # |c| two-sided, 1 omni (its axis zeroed, so c = 0).
        slope = np.where(self.two_sided & ~self.omni, -1.0, 0.0)
        offset = np.where(self.omni, 1.0, np.where(self.two_sided, 0.0, -2.0))
        self._table = np.stack([
            *self._centre.T, self._radius2, np.sqrt(self._radius2),
            *np.where(self.omni[:, None], 0.0, self.axis).T, slope, offset,
            np.cos(theta_o_eff), np.sin(theta_o_eff),
            np.where(reach >= np.pi, -np.inf, np.cos(np.minimum(reach, np.pi))),
            np.where(spread < 0, np.inf, np.cos(np.maximum(spread, 0.0))),
            self.intensity])

    @cached_property
    def _leaf_node(self):
        """(n,) the leaf node of each emitter."""
        leaf = self.left < 0
        out = np.zeros(int(np.count_nonzero(leaf)), np.int64)
        out[self.leaf_emitter[leaf]] = np.flatnonzero(leaf)
        return out

    @cached_property
    def _cumulative(self):
        """(n + 1,) the running sum of the emitters' intensities in `_order`, from 0."""
        return np.concatenate([[0.0], np.cumsum(self.intensity[self._leaf_node[self._order]])])

    @cached_property
    def _rank(self):
        """(n,) each emitter's position in `_order`."""
        return np.argsort(self._order)

    @cached_property
    def _paths(self):
        """Each emitter's root-to-leaf path, made when first needed (pdf(); VPL trees never
        ask): the inner nodes (n, depth), -1 past the root, and whether it goes right there."""
        m, n = len(self.left), len(self._leaf_node)
        parent = np.full(m, -1, np.int64)
        inner = np.flatnonzero(self.left >= 0)
        parent[self.left[inner]] = inner
        parent[self.left[inner] + 1] = inner
        nodes = np.full((n, self.depth), -1, np.int64)
        right = np.zeros((n, self.depth), bool)
        child = self._leaf_node
        for k in range(self.depth):
            up = parent[np.maximum(child, 0)]
            up = np.where(child >= 0, up, -1)
            nodes[:, k] = up
            right[:, k] = (up >= 0) & (child == self.left[np.maximum(up, 0)] + 1)
            child = up
        return nodes, right

    @property
    def path_nodes(self):
        return self._paths[0]

    @property
    def path_right(self):
        return self._paths[1]

    def importance(self, position, normal, node, bound=np.inf):
        """(most, least) importance (N,) of nodes `node` (N,) for receivers at `position`
        with `normal` (zero: no incidence factor), Cycles' light_tree_importance with
        has_transmission (|cos| at the receiver); its geometry factor (cosines / d^2)
        capped at `bound` (a clamped gather's b)."""
        return self._importance(_Receivers.of(position, normal), np.asarray(node, np.int64), bound)

    def _importance(self, at, node, bound):
        """importance() of nodes `node` (..., N) for the _Receivers `at` (N of them)."""
        (cx, cy, cz, r2, r, ax, ay, az, slope, offset, cos_o, sin_o, cos_reach, cos_spread,
         intensity) = np.take(self._table, node, axis=1)
        dx, dy, dz = cx - at.x, cy - at.y, cz - at.z
        d2 = dx * dx + dy * dy + dz * dz
        inv_d = 1.0 / np.sqrt(np.maximum(d2, 1e-300))
        inside = d2 <= r2
        # The cone the box's bounding sphere subtends (the whole sphere from inside).
        cos_u = np.where(inside, -1.0, np.sqrt(np.maximum(0.0, 1.0 - r2 * inv_d * inv_d)))
        sin_u = _sin_from_cos(cos_u)
        cos_i = np.where(at.has_normal, np.abs(dx * at.nx + dy * at.ny + dz * at.nz) * inv_d, 1.0)
        sin_i = _sin_from_cos(cos_i)
        cos_min_incidence = np.where(cos_i >= cos_u, 1.0, cos_i * cos_u + sin_i * sin_u)
        cos_max_incidence = np.maximum(cos_i * cos_u - sin_i * sin_u, 0.0)

        c = -(ax * dx + ay * dy + az * dz) * inv_d
        cos_t = np.maximum(c, slope * c + offset)
        sin_t = _sin_from_cos(cos_t)
        cos_t_minus_u = cos_t * cos_u + sin_t * sin_u
        within = (cos_t >= cos_u) | (cos_t_minus_u >= cos_o)
        reached = cos_t_minus_u > cos_reach
        sin_t_minus_u = _sin_from_cos(cos_t_minus_u)
        cos_min_outgoing = np.where(within, 1.0, np.where(
            reached, np.maximum(cos_t_minus_u * cos_o + sin_t_minus_u * sin_o, 0.0), 0.0))
        near2 = np.maximum(d2, 0.25 * r2)
        most = intensity * np.minimum(cos_min_incidence * cos_min_outgoing / np.maximum(near2, 1e-20), bound)

        cos_t_plus_u = cos_t * cos_u - sin_t * sin_u
        sin_t_plus_u = _sin_from_cos(cos_t_plus_u)
        no_least = (cos_t < 0) | inside | (cos_t_plus_u < cos_spread)
        cos_max_outgoing = np.maximum(cos_t_plus_u * cos_o - sin_t_plus_u * sin_o, 0.0)
        far = d2 * inv_d + r
        least = np.where(no_least, 0.0, intensity * np.minimum(
            cos_max_incidence * cos_max_outgoing / np.maximum(far * far, 1e-20), bound))
        return most, least

    def _left_probability(self, at, left, bound=np.inf):
        """Probability (N,) of choosing child `left` (N,) over left + 1 for the _Receivers
        `at` (Cycles' get_left_probability), and whether either child can light the point."""
        (most_l, most_r), (least_l, least_r) = self._importance(at, np.stack([left, left + 1]), bound)
        total_most = most_l + most_r
        alive = total_most > 0
        p_most = most_l / np.where(alive, total_most, 1.0)
        # Cycles averages with the probability from the least importances. A child
        # without a least importance (P inside its bounding sphere, a cone of every
        # direction) is no evidence against it, so there the most importances decide.
        both_least = (least_l > 0) & (least_r > 0)
        p_least = np.where(both_least, least_l / np.where(both_least, least_l + least_r, 1.0), p_most)
        return np.where(alive, 0.5 * (p_most + p_least), 0.0), alive

    def sample(self, position, normal, u, start=None, bound=np.inf):
        """Emitters (N,) chosen for receivers (position, normal) by uniform numbers u (N,),
        -1 where no emitter can light the point, and their probabilities (N,): among all
        emitters, or among those under nodes `start` (N,) if given; importance's
        geometry factor capped at `bound`."""
        position, normal = np.asarray(position, np.float64), np.asarray(normal, np.float64)
        u = np.array(u, np.float64)
        n = len(u)
        node = np.zeros(n, np.int64) if start is None else np.array(start, np.int64)
        probability = np.ones(n)
        for first in range(0, n, _CHUNK):
            # A chunk at a time, so that the descent's arrays stay in the cache.
            chunk = np.arange(first, min(first + _CHUNK, n))
            at = _Receivers.of(position[chunk], normal[chunk])
            for _ in range(self.depth):
                down = np.flatnonzero((probability[chunk] > 0) & (self.left[node[chunk]] >= 0))
                if len(down) == 0:
                    break
                rows = chunk[down]
                flat = self._count[node[rows]] <= self.flat_below
                if flat.any():
                    self._choose_flat(rows[flat], node, u, probability)
                    down, rows = down[~flat], rows[~flat]
                    if len(down) == 0:
                        break
                left = self.left[node[rows]]
                p_left, alive = self._left_probability(at.take(down), left, bound)
                ur = u[rows]
                go_left = ur < p_left
                # The number is reused below: rescale the part of [0,1) the choice took.
                u[rows] = np.minimum(np.where(go_left, ur / np.where(go_left, p_left, 1.0),
                                              (ur - p_left) / np.where(go_left, 1.0, 1.0 - p_left)), 1.0 - 2 ** -53)
                node[rows] = np.where(go_left, left, left + 1)
                probability[rows] *= np.where(alive, np.where(go_left, p_left, 1.0 - p_left), 0.0)
        emitter = np.where(probability > 0, self.leaf_emitter[node], -1)
        return emitter, np.where(emitter >= 0, probability, 0.0)

    def _flat_share(self, position, node):
        """The intensity share of the emitters at `position`s of the order among those of
        `node`s (the flat choice's probability)."""
        first, count = self._first[node], self._count[node]
        total = self._cumulative[first + count] - self._cumulative[first]
        return (self._cumulative[position + 1] - self._cumulative[position]) / np.where(total > 0, total, 1.0)

    def _choose_flat(self, rows, node, u, probability):
        """An emitter under nodes node[rows] by intensity alone (their subtrees have at
        most flat_below emitters): node[rows] becomes its leaf, probability[rows] takes
        its share of the node's intensity."""
        emitter, share = self.choose_by_intensity(node[rows], u[rows])
        probability[rows] *= share
        node[rows] = self._leaf_node[emitter]

    def choose_by_intensity(self, node, u):
        """Emitters (N,) under nodes `node` (N,) chosen by uniform numbers u (N,) in
        proportion to their intensity alone, and their share of the node's intensity."""
        first, count = self._first[node], self._count[node]
        low, high = self._cumulative[first], self._cumulative[first + count]
        position = np.searchsorted(self._cumulative, low + u * (high - low), side="right") - 1
        position = np.clip(position, first, first + count - 1)
        return self._order[position], self._flat_share(position, node)

    def pdf(self, position, normal, emitter):
        """Probability (N,) with which sample() chooses `emitter` (N,) for the receivers."""
        position, normal = np.asarray(position, np.float64), np.asarray(normal, np.float64)
        emitter = np.asarray(emitter, np.int64)
        probability = np.ones(len(emitter))
        # The ancestors (parent first) whose subtrees sample() chooses from flat, and the
        # flat choice's share at the highest of them.
        flat = np.zeros(len(emitter), np.int64)
        if self.flat_below and len(emitter):
            path = self.path_nodes[emitter]
            small = (path >= 0) & (self._count[np.maximum(path, 0)] <= self.flat_below)
            flat = np.where(small.all(axis=1), self.depth, np.argmin(small, axis=1))
            rows = np.flatnonzero(flat > 0)
            probability[rows] = self._flat_share(self._rank[emitter[rows]], path[rows, flat[rows] - 1])
        for first in range(0, len(emitter), _CHUNK):
            chunk = np.arange(first, min(first + _CHUNK, len(emitter)))
            at = _Receivers.of(position[chunk], normal[chunk])
            for k in range(self.depth):
                node = self.path_nodes[emitter[chunk], k]
                up = np.flatnonzero((node >= 0) & (probability[chunk] > 0) & (flat[chunk] <= k))
                if len(up) == 0:
                    continue
                rows = chunk[up]
                p_left, _ = self._left_probability(at.take(up), self.left[node[up]])
                probability[rows] *= np.where(self.path_right[emitter[rows], k], 1.0 - p_left, p_left)
        return probability


class _Receivers:
    """Receiving points as the importance reads them: coordinates and normal components
    as contiguous rows (N,), and whether a normal is given (zero: no incidence factor)."""

    def __init__(self, x, y, z, nx, ny, nz, has_normal):
        self.x, self.y, self.z, self.nx, self.ny, self.nz, self.has_normal = x, y, z, nx, ny, nz, has_normal

    @classmethod
    def of(cls, position, normal):
        x, y, z = np.ascontiguousarray(np.asarray(position, np.float64).T)
        nx, ny, nz = np.ascontiguousarray(np.asarray(normal, np.float64).T)
        return cls(x, y, z, nx, ny, nz, nx * nx + ny * ny + nz * nz > 0)

    def take(self, rows):
        return _Receivers(*(a[rows] for a in (self.x, self.y, self.z, self.nx, self.ny, self.nz, self.has_normal)))
