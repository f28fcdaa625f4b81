"""The global gather over a VPL tree: stochastic lightcuts, tiled and per point, and
lightcuts (docs/ALGORITHMS.md 18).

gather.gather sums every VPL at every point (points x VPLs). These estimate the same
clamped sum over a VPLTree (vpl_tree.py), at a cost per point that grows with the depth
of the tree, or not at all:

- TILED_STOCHASTIC_LIGHTCUTS: the points in tiles of `tile_points` nearby points facing
  alike (runs of their Morton order); per tile a cut of up to `tile_cut` nodes, refined
  by the most importance at TILE_PROBES of its points (stochastic_cut), and
  per node one VPL drawn by weight, its power times the node's weight over its own;
  gather.gather of those VPLs at the tile's points. Unbiased, its noise shared by a
  tile; every gather.gather split (light groups, lobes) works.
- STOCHASTIC_LIGHTCUTS (Yuksel 2019): per point a cut of up to `stochastic_cut` nodes,
  refined from the root by splitting the node of largest priority (its importance for
  the point, LightTree.importance's most with its geometry term capped at the clamp's b,
  times a bound on a glossy receiver's BSDF towards the node); each node of the cut is a
  stratum: one VPL drawn by descending its subtree with the light tree's child
  probabilities (LightTree.sample from the node, the same cap and BSDF factor), its
  connection (one shadow ray) divided by its probability within the node. Unbiased.
- LIGHTCUTS (Walter et al. 2005): per point a cut refined from the root until every
  node's error bound, and their root-sum-square, are under `cut_error` of the estimate,
  or the cut has `max_cut` nodes. A node's estimate is its representative's connection
  (one shadow ray) times the node's radiant power over the representative's, per
  channel; its bound is the node's radiant power / pi times upper bounds over its box of
  the receiver's BSDF (Lambert and GGX) and of the clamped G (the cosines from the box's
  corners and the node's cone), visibility 1. Each step splits every node over the
  threshold at once (the largest first where the room left under max_cut is short); the
  split node's representative is one child's, so only the other child needs a new
  connection. The bound holds for Lambert VPLs only: the others (glossy, rough glass)
  and rough glass receivers are gathered by gather.gather and added.

A point and a VPL are connected exactly as the gather does (_Gather.pair_bsdf at both
ends, the same clamp, shadow rays between the ends moved off their surfaces). The VPL
tree and the VPLs' _Ends are made on a pass's first call and kept for its further
G-buffer chunks and AA samples. Points go in batches, `connections.threads` workers
each running whole batches (gather.in_order), summed in batch order. Stochastic cuts
split each connection by the receiver's lobes when asked (Cycles' light passes, the
continued camera paths). Virtual spherical lights, the transposed and squared gathers of
the distributions, and the per-point cuts' light-group splits and lightcuts' lobe
splits are left to gather.gather.
"""
from dataclasses import replace

import numpy as np

from . import bsdf, sampling
# The module, not its function: gather.gather is looked up when called (tests patch it).
from . import gather as exact
from .gather import _Ends, _Gather, _dot, _take_params, in_order, position_keys
from .light_passes import add_rows
from .light_tree import morton_codes
from .surface import ray_offset
from .vpl_tree import VPLTree, normal_class

# The values of settings.GLOBAL_METHODS.
ALL, TILED_STOCHASTIC_LIGHTCUTS, STOCHASTIC_LIGHTCUTS, LIGHTCUTS = \
    "ALL", "TILED_STOCHASTIC_LIGHTCUTS", "STOCHASTIC_LIGHTCUTS", "LIGHTCUTS"
# A tile's cut splits the nodes most important at any of this many of its points, spread
# along its run of the Morton order (the 64x48 Cornell box, tiles of 256 points: 8 no
# better than 4).
TILE_PROBES = 4
# Each step of a tile's cut splits this share of its nodes, those of largest priority:
# on the 64x48 Cornell box (4k and 16k light paths, 4 seeds) the gather took 0.13-0.14 s
# at 0.125-0.5, 0.29-0.33 s splitting one node a step, at the same rel-MSE within 6%.
TILE_CUT_GROWTH = 0.25
# A tile cut's priority is at least this times the node's intensity: above 0, and far
# below any importance a probe sees (an intensity times a geometry factor).
TILE_PRIORITY_FLOOR = 1e-290
# Tiles whose cuts are refined together (in lockstep, on one worker): enough to amortise
# the refinement's NumPy calls, few enough to keep both workers busy on small images.
TILES_PER_BATCH = 32
# Cut entries (points x nodes) per batch of points: a stochastic cut's entries each hold
# a few dozen float64 temporaries while they descend; a lightcut's ~64 bytes (only the
# nodes split in a step take temporaries).
BATCH_ENTRIES = {STOCHASTIC_LIGHTCUTS: 1 << 15, LIGHTCUTS: 1 << 18}


def pass_gather(settings, vpl_set, pass_index, report=None):
    """The gather of global VPL pass `pass_index` of a render with `settings`, a function
    with gather.gather's arguments and result: gather.gather itself for ALL; for a lightcut
    method a CutGather, which builds the VPL tree of `vpl_set` on its first call. What is
    left to ALL goes to `report`'s warnings (a RenderReport, or None)."""
    method = settings.global_method
    if method == ALL:
        return exact.gather
    if settings.use_vsl:
        _warn(report, f"{method} does not take virtual spherical lights: the global gather sums every VPL (ALL)")
        return exact.gather
    cut_size = {TILED_STOCHASTIC_LIGHTCUTS: settings.tile_cut, STOCHASTIC_LIGHTCUTS: settings.stochastic_cut,
                LIGHTCUTS: settings.max_cut}[method]
    return CutGather(method, vpl_set, settings.seed, pass_index, cut_size, settings.cut_error, report,
                     settings.tile_points)


def in_pieces(gather):
    """A pass_gather's gather as it runs on many points: gather.gather on gather.pieces
    by the workers (gather_in_pieces); a CutGather spreads its own batches."""
    return exact.gather_in_pieces if gather is exact.gather else gather


def _warn(report, text):
    if report is not None and text not in report.warnings:
        report.warnings.append(text)


class CutGather:
    """gather.gather by `method` over the VPL tree of `vpl_set` (built on the first call):
    cuts of up to `cut_size` nodes, LIGHTCUTS' relative error bound `cut_error`, the tiles
    of TILED_STOCHASTIC_LIGHTCUTS `tile_points` points each. Adds the cut nodes and the
    points gathered to `report`.cut_nodes / .cut_points."""

    def __init__(self, method, vpl_set, seed, pass_index, cut_size, cut_error, report=None, tile_points=1):
        self.method, self.vpl_set, self.seed, self.pass_index = method, vpl_set, seed, pass_index
        self.cut_size, self.cut_error, self.report, self.tile_points = cut_size, cut_error, report, tile_points
        self.tree = self.ends = None
        lit = np.max(vpl_set.power, axis=1) > 0
        if method == LIGHTCUTS:
            lambert = lit & bsdf.is_pure_diffuse(vpl_set.params)
            self.cut_vpls, self.other_vpls = np.flatnonzero(lambert), np.flatnonzero(lit & ~lambert)
            if len(self.other_vpls):
                _warn(report, f"{LIGHTCUTS} bounds Lambert VPLs only: glossy and rough glass VPLs "
                              f"({len(self.other_vpls)} of {np.count_nonzero(lit)} in pass {pass_index + 1}) "
                              f"and rough glass receivers are gathered by ALL")
        else:
            self.cut_vpls, self.other_vpls = np.flatnonzero(lit), np.zeros(0, np.int64)

    def _vpl_tree(self):
        if self.tree is None:
            vpl_set, vpls = self.vpl_set, self.cut_vpls
            albedo = vpl_set.params.diffuse[vpls].astype(np.float64) if self.method == LIGHTCUTS else None
            self.tree = VPLTree(vpl_set, vpls, self.seed, self.pass_index, albedo)
        return self.tree

    def __call__(self, accel, vpl_set, gbuffer, connections, scene_radius, pass_index, cancel=None, progress=None,
                 stats=None, transposed=False, squared=False, from_emitter=None, **split):
        """gather.gather's arguments; `split`: its opt-in keywords that split the result
        (by light group, by receiver lobe). Tiled cuts split both ways (gather.gather
        gathers their tiles); stochastic cuts split by lobes themselves; any other split
        is gathered by gather.gather, with a warning."""
        if self.method == TILED_STOCHASTIC_LIGHTCUTS and not (transposed or squared or connections.spherical):
            return self._tiles(accel, gbuffer, connections, scene_radius, pass_index, cancel, progress, stats, split)
        # Stochastic lightcuts split their connections by the receivers' lobes as the
        # gather does; light groups, and a lightcut's cluster estimates, are not split.
        lobes = bool(split.get("split")) and self.method == STOCHASTIC_LIGHTCUTS
        unsplit = [k for k, v in split.items() if v and not (k == "split" and lobes)]
        if transposed or squared or connections.spherical or unsplit:
            if unsplit:
                _warn(self.report, f"{self.method} does not split the global component "
                                   f"({', '.join(unsplit)}): its gather sums every VPL (ALL)")
            return exact.gather(accel, vpl_set, gbuffer, connections, scene_radius, pass_index, cancel, progress,
                                stats, transposed, squared, from_emitter, **split)
        out = np.zeros((len(gbuffer.position),) + ((3, 3) if lobes else (3,)), np.float64 if lobes else np.float32)
        receivers = np.flatnonzero(~bsdf.is_delta(gbuffer.params))
        if self.method == LIGHTCUTS:
            glass = bsdf.has_rough_glass(gbuffer.params)
            receivers = np.setdiff1d(receivers, np.flatnonzero(glass))
            if len(self.other_vpls):
                out += exact.gather(accel, vpl_set.take(self.other_vpls), gbuffer, connections, scene_radius,
                                    pass_index, cancel, stats=stats)
            if glass.any() and len(self.cut_vpls):
                index = np.flatnonzero(glass)
                out[index] += exact.gather(accel, vpl_set.take(self.cut_vpls), gbuffer.take(index), connections,
                                           scene_radius, pass_index, cancel, stats=stats)
        if len(receivers) and len(self.cut_vpls):
            self._cuts(out, accel, vpl_set, gbuffer, receivers, connections, scene_radius, pass_index, cancel, stats,
                       lobes)
        if progress is not None:
            progress(len(self.cut_vpls) + len(self.other_vpls))
        return out

    def _tiles(self, accel, gbuffer, connections, scene_radius, pass_index, cancel, progress, stats, split):
        """TILED_STOCHASTIC_LIGHTCUTS: the G-buffer's points in tiles of `tile_points`
        (runs of their Morton order, parted by facing first); per tile a cut of up to
        `cut_size` nodes (stochastic_cut at TILE_PROBES of its points) and per node one VPL
        drawn by weight, its power times the node's weight over its own: gather.gather of
        those VPLs at the tile's points, with gather's `split` keywords (light groups,
        lobes). An unbiased estimate of every point's sum (the draws are independent of
        the point); its noise is shared by a tile's points."""
        nothing = self.vpl_set.take(np.zeros(0, np.int64))
        out = exact.gather(accel, nothing, gbuffer, connections, scene_radius, pass_index, **split)
        receivers = np.flatnonzero(~bsdf.is_delta(gbuffer.params))
        if len(receivers) and len(self.cut_vpls):
            tree = self._vpl_tree()
            position = gbuffer.position[receivers].astype(np.float64)
            normal = gbuffer.normal[receivers].astype(np.float64)
            facing = normal_class(normal, bsdf.has_rough_glass(gbuffer.params.take(receivers)))
            receivers = receivers[np.argsort(morton_codes(position, facing), kind="stable")]
            starts = range(0, len(receivers), self.tile_points)
            tiles = [receivers[a:a + self.tile_points] for a in starts]
            batches = [tiles[a:a + TILES_PER_BATCH] for a in range(0, len(tiles), TILES_PER_BATCH)]
            one = replace(connections, threads=1,
                          memory_budget_mb=max(1, connections.memory_budget_mb // connections.threads))

            eps = ray_offset(scene_radius)

            def run(batch):
                counts = {}
                vpls = self._tile_vpls(tree, gbuffer, batch, connections.bound, eps)
                return [exact.gather(accel, v, gbuffer.take(t), one, scene_radius, pass_index, stats=counts, **split)
                        for t, v in zip(batch, vpls)], [len(v) for v in vpls], counts
            for batch, (lights, nodes, counts) in in_order(run, batches, connections.threads, cancel):
                for tile, light in zip(batch, lights):
                    out[tile] = light
                if self.report is not None:
                    self.report.cut_nodes += sum(len(t) * k for t, k in zip(batch, nodes))
                    self.report.cut_points += sum(len(t) for t in batch)
                accel.rays_traced += counts.get("shadow_rays", 0)
                if stats is not None:
                    for key, value in counts.items():
                        stats[key] = stats.get(key, 0) + value
        if progress is not None:
            progress(len(self.cut_vpls))
        return out

    def _tile_vpls(self, tree, gbuffer, tiles, bound, eps):
        """Per tile of G-buffer points (arrays of rows), the VPL set its points gather: one
        VPL per node of its cut, its power times the node's weight over its own. The cut's
        priorities take the probes' BSDF bounds (_bsdf_scale): without them, glossy
        receivers' tiles, whose highlights a few VPLs of a node light, were heavy-tailed."""
        probes = np.stack([t[(np.arange(TILE_PROBES) * (len(t) - 1)) // max(TILE_PROBES - 1, 1)] for t in tiles])
        flat = probes.ravel()
        x, n = gbuffer.position[flat].astype(np.float64), gbuffer.normal[flat].astype(np.float64)
        rec = _Ends.build(np.arange(len(flat)), gbuffer.position[flat], gbuffer.normal[flat], gbuffer.wo[flat],
                          _take_params(gbuffer.params, flat), eps, layered=True, bump=gbuffer.bump(flat))
        scale = _bsdf_scale(tree, rec, np.argsort(rec.index), x, n)
        # A node none of the probes can see may light the tile's other points: its
        # priority is floored, so it splits after the others, not never.
        cut = stochastic_cut(tree, x.reshape(probes.shape + (3,)), n.reshape(probes.shape + (3,)), self.cut_size,
                             bound, scale, TILE_CUT_GROWTH, TILE_PRIORITY_FLOOR)
        tile, slot = np.nonzero(cut >= 0)
        key = position_keys(gbuffer.position[probes[:, 0]])[tile] * np.uint64(self.cut_size) + slot.astype(np.uint64)
        u = sampling.pixel_rng(self.seed, sampling.STREAM_LIGHTCUTS, key, self.pass_index)(0)
        emitter, share = tree.lights.choose_by_intensity(cut[tile, slot], u)
        chosen = self.vpl_set.take(tree.vpls[emitter])
        chosen = replace(chosen, power=(chosen.power / share[:, None]).astype(np.float32))
        ends = np.cumsum(np.bincount(tile, minlength=len(tiles)))
        return [chosen.take(slice(a, b)) for a, b in zip(np.concatenate([[0], ends[:-1]]), ends)]

    def _vpl_ends(self, eps):
        """The tree's VPLs as the gather's _Ends (with rays offset by `eps`), their power, and
        the entry of each VPL of the set (-1: not in the tree); made once, as the tree."""
        if self.ends is None or self.ends[0] != eps:
            vpl_set, vpls = self.vpl_set, self._vpl_tree().vpls
            vpl = _Ends.build(vpls, vpl_set.position[vpls], vpl_set.normal[vpls], vpl_set.incoming[vpls],
                              _take_params(vpl_set.params, vpls), eps, layered=False)
            entry_of = np.full(len(vpl_set), -1, np.int64)
            entry_of[vpl.index] = np.arange(len(vpl.index))
            self.ends = eps, vpl, np.ascontiguousarray(vpl_set.power[vpl.index], np.float32), entry_of
        return self.ends[1:]

    def _cuts(self, out, accel, vpl_set, gbuffer, receivers, connections, scene_radius, pass_index, cancel, stats,
              lobes=False):
        """Adds the radiance of the tree's VPLs at G-buffer points `receivers` to `out`,
        split by the receivers' lobe categories if `lobes` (out (N,3,3))."""
        tree = self._vpl_tree()
        eps = ray_offset(scene_radius)
        vpl, power, entry_of = self._vpl_ends(eps)
        rec = _Ends.build(receivers, gbuffer.position[receivers], gbuffer.normal[receivers], gbuffer.wo[receivers],
                          _take_params(gbuffer.params, receivers), eps, layered=True, bump=gbuffer.bump(receivers))
        job = _Gather(accel, rec, vpl, power, connections.bound, eps, 0.0, connections.seed, pass_index, False, False,
                      np.ones(len(receivers), bool), vpl_set.depth[vpl.index] > 1, lobes)
        estimate = _stochastic if self.method == STOCHASTIC_LIGHTCUTS else _lightcut
        step = max(1, BATCH_ENTRIES[self.method] // self.cut_size)
        batches = [(a, min(a + step, len(receivers))) for a in range(0, len(receivers), step)]

        def run(batch):
            return estimate(self, job, tree, entry_of, np.arange(*batch))
        total = np.zeros((len(receivers),) + job.shape)
        counts = {"pairs": 0, "shadow_rays": 0}
        for (a, b), (radiance, nodes, rays) in in_order(run, batches, connections.threads, cancel):
            total[a:b] = radiance
            counts["pairs"] += nodes
            counts["shadow_rays"] += rays
            accel.rays_traced += rays
            if self.report is not None:
                self.report.cut_nodes += nodes
                self.report.cut_points += b - a
        out[rec.index] += total
        if stats is not None:
            for key, value in counts.items():
                stats[key] = stats.get(key, 0) + value


def _connect(job, rows, cols):
    """(M,3) float64 connections of receivers `rows` to VPLs `cols` (entries of the job's
    _Ends), their visibility included, and the shadow rays traced: as the gather's ((M,3,3)
    split by the receivers' lobes if the job is)."""
    rec, vpl = job.rec, job.vpl
    out = np.zeros((len(rows),) + job.shape)
    x = np.take(rec.position, rows, axis=0).astype(np.float64)
    w = np.take(vpl.position, cols, axis=0).astype(np.float64) - x
    inv_d = 1.0 / np.sqrt(np.maximum(_dot(w, w), 1e-30))
    cos_x = _dot(np.take(rec.normal, rows, axis=0).astype(np.float64), w) * inv_d
    cos_y = -_dot(np.take(vpl.normal, cols, axis=0).astype(np.float64), w) * inv_d
    # Rough glass ends take light from both sides, the others only above their horizon.
    keep = np.flatnonzero(((cos_x > 0) | (rows >= rec.first_glass)) & ((cos_y > 0) | (cols >= vpl.first_glass)))
    if len(keep) == 0:
        return out, 0
    r, c, w, inv_d, cos_x, cos_y = (np.take(a, keep, axis=0) for a in (rows, cols, w, inv_d, cos_x, cos_y))
    bumped = rec.bumped is not None and bool(np.take(rec.bumped, r).any())
    lit, contribution = job.lit_pairs(r, c, w, inv_d, cos_x, cos_y, bumped, first_at_vpl=False)
    r, c, keep = r[lit], c[lit], keep[lit]
    rays = job._segments(np.take(rec.position, r, axis=0), np.take(rec.normal, r, axis=0),
                         np.take(vpl.position, c, axis=0), np.take(vpl.normal, c, axis=0))
    visible = np.flatnonzero(job.accel.occluded_flags(rays.origins, rays.directions, rays.lengths) == -1)
    contribution = np.take(contribution, visible, axis=0)
    if job.split:
        r, seen = np.take(r, visible), np.take(lit, visible)
        unit = np.take(w, seen, axis=0) * np.take(inv_d, seen)[:, None]
        contribution = job._receiver_split(r, unit, contribution, np.take(job.rec_sampled, r))
    out[np.take(keep, visible)] = contribution
    return out, len(lit)


def _priority(tree, x, n, bound, scale=None, floor=0.0):
    """priority(points, nodes) of cut nodes for points x, n (P,K,3), K probes each: the
    nodes' most importance (geometry factor capped at the clamp's `bound`) times
    scale(probes, nodes) unless that is None (probes: rows p K + k of the probes), the
    most over a point's probes, and at least `floor` x the node's intensity; 0 at leaves."""
    probes = x.shape[1]
    x, n = x.reshape(-1, 3), n.reshape(-1, 3)

    def priority_of(point, node):
        probe = (point[:, None] * probes + np.arange(probes)).ravel()
        nodes = np.repeat(node, probes)
        most, _ = tree.lights.importance(x[probe], n[probe], nodes, bound)
        if scale is not None:
            most = most * scale(probe, nodes)
        most = np.maximum(most.reshape(-1, probes).max(axis=1), floor * tree.lights.intensity[node])
        return np.where(tree.left[node] >= 0, most, 0.0)
    return priority_of


def stochastic_cut(tree, x, n, size, bound, scale, growth=0.0, floor=0.0):
    """(P, size) node ids of each cut (-1 past its end), its probes x, n (P,K,3) (K = 1:
    a point's own cut): from the root, each step splits the `growth` share (at least one)
    of a cut's nodes of largest priority (_priority, with `scale` and `floor`) into their
    children, until the cut has `size` nodes or none has a positive priority (leaves have
    none). growth 0: one node a step (Yuksel's refinement); tiles take TILE_CUT_GROWTH, a
    few dozen steps where one a step takes `size` (each step's NumPy calls are most of a
    small image's cut)."""
    count = len(x)
    priority_of = _priority(tree, x, n, bound, scale, floor)
    cut = np.full((count, size), -1, np.int64)
    cut[:, 0] = 0
    priority = np.zeros((count, size))
    priority[:, 0] = priority_of(np.arange(count), cut[:, 0])
    filled = np.ones(count, np.int64)
    while True:
        wanted = np.minimum(np.maximum(1, (filled * growth).astype(np.int64)), size - filled)
        most = int(wanted.max())
        if most <= 0:
            break
        open_part = priority[:, :int(filled.max())]
        # (argmax where one node splits: the first largest, as the stable sort's.)
        top = np.argmax(open_part, axis=1)[:, None] if most == 1 else \
            np.argsort(-open_part, axis=1, kind="stable")[:, :most]
        chosen = (np.arange(top.shape[1])[None, :] < wanted[:, None]) & \
            (np.take_along_axis(open_part, top, axis=1) > 0)
        row, rank = np.nonzero(chosen)
        if len(row) == 0:
            break
        j = top[row, rank]
        splits = np.count_nonzero(chosen, axis=1)
        slot = filled[row] + np.arange(len(row)) - np.repeat(np.cumsum(splits) - splits, splits)
        left = tree.left[cut[row, j]]
        both = priority_of(np.concatenate([row, row]), np.concatenate([left, left + 1]))
        cut[row, j], cut[row, slot] = left, left + 1
        priority[row, j], priority[row, slot] = both[:len(row)], both[len(row):]
        filled += splits
    return cut


def _bsdf_scale(tree, rec, rows, x, n):
    """scale(points, nodes) of the stochastic cuts' priorities at receivers `rows` of the
    _Ends `rec` (points: indices into rows and x, n, their positions and normals): the
    channel mean of receiver_bound (the receiver's lobe towards the node: the cut splits
    the nodes in a highlight finer), 1 at rough glass receivers (whose glass lobe it does
    not bound). None without glossy receivers: a Lambert receiver's bound is the same
    towards every node."""
    receiver = _ReceiverBound(rec, rows)
    glass = rows >= rec.first_glass
    if not np.any(receiver.glossy & ~glass):
        return None

    def scale(point, node):
        towards, spread, theta_x, _ = _directions(tree.lights, x, n, point, node)
        return np.where(glass[point], 1.0, receiver_bound(receiver, point, towards, spread, theta_x).mean(axis=1))
    return scale


def _stochastic(gatherer, job, tree, entry_of, rows):
    """(radiance (P,3), cut nodes, shadow rays) of receivers `rows` by stochastic lightcuts."""
    size = gatherer.cut_size
    x, n = job.rec.position[rows].astype(np.float64), job.rec.normal[rows].astype(np.float64)
    scale = _bsdf_scale(tree, job.rec, rows, x, n)
    cut = stochastic_cut(tree, x[:, None], n[:, None], size, job.bound, scale)
    point, slot = np.nonzero(cut >= 0)
    key = position_keys(job.rec.position[rows])[point] * np.uint64(size) + slot.astype(np.uint64)
    u = sampling.pixel_rng(gatherer.seed, sampling.STREAM_LIGHTCUTS, key, gatherer.pass_index)(0)
    # The clamped G in the child probabilities too: unclamped, the VPLs next to a point
    # take most of them, and the far ones, which carry most of the clamped light, are
    # drawn rarely and weigh much (bench/lightcuts.py --quick, 16x12 Cornell box: 0-13%
    # lower rel-MSE, and no 8x outlier at 64 nodes of 10,896 VPLs).
    # The descent below the cut goes without the BSDF factor: with it, on the glossy
    # Cornell box (64 nodes, 3.5k-116k VPLs, 6 seeds) the rel-MSE was 1.2-1.4x higher
    # and the gather 1.5x slower (docs/ALGORITHMS.md, section 18).
    emitter, probability = tree.lights.sample(x[point], n[point], u, start=cut[point, slot], bound=job.bound)
    drawn = np.flatnonzero(emitter >= 0)
    value, rays = _connect(job, rows[point[drawn]], entry_of[tree.vpls[emitter[drawn]]])
    out = np.zeros((len(rows),) + job.shape)
    add_rows(out, point[drawn], value / probability[drawn].reshape((-1,) + (1,) * (value.ndim - 1)))
    return out, len(point), rays


class _ReceiverBound:
    """Per receiver `rows` of _Ends `rec`, the constants of LIGHTCUTS' bound on its BSDF (bsdf.View: f = diffuse
    + spec_base s + spec_edge t, t <= s)."""

    def __init__(self, rec, rows):
        view = rec.view
        self.diffuse = np.take(view.diffuse, rows, axis=1).T.astype(np.float64)
        self.spec = (np.take(view.spec_base, rows, axis=1).astype(np.float64)
                     + np.maximum(np.take(view.spec_edge, rows, axis=1), 0)).T
        self.glossy = np.take(view.glossy, rows)
        self.alpha2 = np.take(view.alpha2, rows).astype(np.float64)
        n = rec.normal[rows].astype(np.float64)
        wo = rec.direction[rows].astype(np.float64)
        self.mirror = 2 * _dot(n, wo)[:, None] * n - wo


def _angle(a, b):
    return np.arccos(np.clip(_dot(a, b), -1.0, 1.0))


def _directions(lights, x, n, point, node):
    """Towards the boxes of nodes `node` (K,) from points `point` (K,) (rows of x, n): the
    unit direction to the box centre, the half-angle of the cone of directions to its
    bounding sphere (pi from inside), the angle of the centre from the normal, and the
    squared distance to the box (0 inside)."""
    xp = x[point]
    to_centre = lights._centre[node] - xp
    d2 = _dot(to_centre, to_centre)
    towards = to_centre / np.sqrt(np.maximum(d2, 1e-300))[:, None]
    r2 = lights._radius2[node]
    spread = np.where(d2 <= r2, np.pi, np.arcsin(np.sqrt(np.minimum(1.0, r2 / np.maximum(d2, 1e-300)))))
    d_min2 = np.sum(np.square(np.maximum(lights.lo[node] - xp, 0) + np.maximum(xp - lights.hi[node], 0)), axis=1)
    return towards, spread, _angle(n[point], towards), d_min2


def receiver_bound(receiver, point, towards, spread, theta_x):
    """(K,3) upper bound of the receivers' f_x (without the cosine) towards the boxes
    _directions describes, for points `point` (K,) of the _ReceiverBound `receiver`."""
    f = receiver.diffuse[point]
    glossy = np.flatnonzero(receiver.glossy[point])
    if len(glossy):
        # GGX: s = 1 / (D' (S_o + S_i) n.wi) with D' = (1 - (n.h)^2 (1 - a^2))^2 and
        # (S_o + S_i) n.wi >= max(a, n.wi (1 + sqrt(1 - a^2))); D' is least at the largest
        # n.h, and h is at least half the angle of wi from the mirror direction off n
        # (wi = reflect(wo, h) turns at most twice as fast as h).
        p = point[glossy]
        alpha2 = receiver.alpha2[p]
        off = np.maximum(_angle(towards[glossy], receiver.mirror[p]) - spread[glossy], 0.0)
        cos_h2 = np.square(np.cos(0.5 * off))
        cos_i = np.cos(np.minimum(theta_x[glossy] + spread[glossy], 0.5 * np.pi))
        s = 1.0 / (np.square(1.0 - cos_h2 * (1.0 - alpha2))
                   * np.maximum(np.sqrt(alpha2), cos_i * (1.0 + np.sqrt(1.0 - alpha2))))
        f = f.copy()
        f[glossy] += receiver.spec[p] * s[:, None]
    return f


def node_bound(tree, receiver, x, n, point, node, clamp):
    """(K,3) upper bound of the connections of Lambert VPLs under `node` (K,) to points
    `point` (K,) (rows of x, n and the _ReceiverBound `receiver`), visibility 1: radiant
    power / pi x f_x bound x min(b, cos_x bound cos_y bound / d_min^2), over the node's
    box (its bounding sphere for the angles) and cone. 0 at leaves (their estimate is exact)."""
    lights = tree.lights
    towards, spread, theta_x, d_min2 = _directions(lights, x, n, point, node)
    cos_x = np.cos(np.clip(theta_x - spread, 0.0, 0.5 * np.pi))
    cos_y = np.cos(np.clip(_angle(lights.axis[node], -towards) - lights.theta_o[node] - spread, 0.0, 0.5 * np.pi))
    # The cosines' bounds from the box too: a cosine is a height over a plane divided by
    # the distance, and the height, linear, is largest at a corner of the box. Tighter
    # than the bounding sphere's for flat clusters near the receiver's plane (the 24x18
    # Cornell box: 2-8% fewer nodes per point, as many points within cut_error or more).
    xp, centre, half = x[point], lights._centre[node], 0.5 * (lights.hi[node] - lights.lo[node])
    outside = d_min2 > 0
    d_min = np.sqrt(np.where(outside, d_min2, 1.0))

    def corner_cosine(bound, normal, towards_normal):
        """min(bound, the most height over the plane of `normal` across the box / d_min)."""
        height = _dot(normal, towards_normal) + _dot(np.abs(normal), half)
        return np.where(outside, np.minimum(bound, np.maximum(height, 0.0) / d_min), bound)
    cos_x = corner_cosine(cos_x, n[point], centre - xp)
    # The VPLs' normals are within theta_o of the cone's axis a: m.v <= a.v + |v| slack.
    theta_o = np.minimum(lights.theta_o[node], 0.5 * np.pi)
    slack = np.sin(theta_o) + 1.0 - np.cos(theta_o)
    cos_y = np.minimum(cos_y, corner_cosine(np.inf, lights.axis[node], xp - centre) + slack)
    geometry = np.minimum(clamp, np.divide(cos_x * cos_y, d_min2, out=np.full(len(node), np.inf), where=d_min2 > 0))
    bound = tree.radiant[node] / np.pi * receiver_bound(receiver, point, towards, spread, theta_x) * geometry[:, None]
    return np.where((lights.left[node] >= 0)[:, None], bound, 0.0)


def _scaled(tree, node, value):
    """Nodes' estimates from their representatives' connections `value`: times the node's
    radiant power over the representative's, per channel."""
    own = tree.representative_radiant[node]
    return value * np.divide(tree.radiant[node], own, out=np.zeros_like(own), where=own > 0)


def _lightcut(gatherer, job, tree, entry_of, rows):
    """(radiance (P,3), cut nodes, shadow rays) of receivers `rows` by lightcuts."""
    max_cut, cut_error = gatherer.cut_size, gatherer.cut_error
    count = len(rows)
    x, n = job.rec.position[rows].astype(np.float64), job.rec.normal[rows].astype(np.float64)
    receiver = _ReceiverBound(job.rec, rows)
    cut = np.full((count, max_cut), -1, np.int64)
    value, estimate = np.zeros((count, max_cut, 3)), np.zeros((count, max_cut, 3))
    bound = np.zeros((count, max_cut))
    size = np.ones(count, np.int64)
    every = np.arange(count)
    root = np.zeros(count, np.int64)
    cut[:, 0] = 0
    value[:, 0], rays = _connect(job, rows, entry_of[tree.representative[root]])
    estimate[:, 0] = _scaled(tree, root, value[:, 0])
    bound[:, 0] = node_bound(tree, receiver, x, n, every, root, job.bound).mean(axis=1)
    # Walter et al. bound each node's error, not the point's: with that alone 28% of the
    # 24x18 Cornell box's points were off by more than cut_error. The nodes' estimates are
    # unbiased (representatives drawn by weight) and independent, each error in a range
    # as wide as its bound, so the point's standard deviation is at most half the bounds'
    # root-sum-square: while that is over cut_error x the estimate, the point's share of
    # it a node's bound must be under halves (0.5% of the points off by more).
    share = np.ones(count)
    # Per point, the estimate's channel mean and the bounds' sum of squares, kept up to
    # date split by split (summing the cut's columns every step was a third of the time).
    total, squares = estimate[:, 0].mean(axis=1), np.square(bound[:, 0])
    active = every
    while len(active):
        width = int(size[active].max())
        b = bound[active, :width]
        target = cut_error * total[active]
        spread = np.sqrt(np.maximum(squares[active], 0.0)) > target
        violating = b > (target * share[active])[:, None]
        # (A point whose nodes are all leaves has nothing left to split, whatever the
        # rounding left in its running sum of squares.)
        tighten = np.flatnonzero(spread & ~violating.any(axis=1) & (b.max(axis=1) > 0))
        while len(tighten):
            share[active[tighten]] *= 0.5
            violating[tighten] = b[tighten] > (target[tighten] * share[active[tighten]])[:, None]
            tighten = tighten[~violating[tighten].any(axis=1)]
        room = max_cut - size[active]
        over = np.flatnonzero(violating.sum(axis=1) > room)
        if len(over):
            # Not room for all: the largest bounds split.
            order = np.argsort(np.where(violating[over], -b[over], np.inf), axis=1, kind="stable")
            rank = np.empty_like(order)
            np.put_along_axis(rank, order, np.arange(width)[None, :], axis=1)
            violating[over] &= rank < room[over, None]
        splits = violating.sum(axis=1)
        go = np.flatnonzero(splits > 0)
        active, violating, splits = active[go], violating[go], splits[go]
        if len(active) == 0:
            break
        local, j = np.nonzero(violating)
        p = active[local]
        node = cut[p, j]
        left = tree.left[node]
        same = tree.representative[left] == tree.representative[node]
        kept, fresh = np.where(same, left, left + 1), np.where(same, left + 1, left)
        slot = size[p] + np.arange(len(p)) - np.repeat(np.cumsum(splits) - splits, splits)
        fresh_value, traced = _connect(job, rows[p], entry_of[tree.representative[fresh]])
        rays += traced
        before, before_bound = estimate[p, j].mean(axis=1), bound[p, j]
        cut[p, j], cut[p, slot] = kept, fresh
        value[p, slot] = fresh_value
        estimate[p, j] = _scaled(tree, kept, value[p, j])
        estimate[p, slot] = _scaled(tree, fresh, fresh_value)
        both = node_bound(tree, receiver, x, n, np.concatenate([p, p]), np.concatenate([kept, fresh]),
                          job.bound).mean(axis=1)
        bound[p, j], bound[p, slot] = both[:len(p)], both[len(p):]
        np.add.at(total, p, estimate[p, j].mean(axis=1) + estimate[p, slot].mean(axis=1) - before)
        np.add.at(squares, p, np.square(both[:len(p)]) + np.square(both[len(p):]) - np.square(before_bound))
        size[active] += splits
    return estimate.sum(axis=1), int(size.sum()), rays
