"""Local component: the light the clamp removes, restored by local VPLs traced from the
camera (Davidovic et al. 2010; Kollig & Keller 2004 as the baseline; docs/ALGORITHMS.md 2, 5).

The global gather keeps the share w1 = min(1, b/G) of every connection between a camera
point x and the light-path vertex y next to it (gather.clamp_weight; with progressive
clamping the passes' weights averaged by their light paths). The local component
estimates the rest from the camera side,

    L_local(x) = int_A f_x(x -> y) G(x, y) V(x, y) (1 - w1(G)) L_refl(y -> x) dA(y),

where L_refl is the light y reflects towards x (not its emission), so that
Global + Local is the unclamped estimate.

Tiles (local_method TILES). Each camera point x_j of a batch samples w_j from its BSDF
(non-delta lobes, above both its normals) and the ray's hit y_j (non-delta) is a local
VPL. The points are grouped in tiles of s x s full-frame pixels, the grid shifted by an
offset drawn from (seed, batch) and anchored at pixel (0, 0), so border renders see the
same tiles (the pipeline renders the G-buffer of every tile that meets the window). A
local VPL lights every point x_i of its tile with

    C_ij = f_{x_i} G(x_i, y_j) (1 - w1) V~(x_i, y_j) L_refl(y_j -> x_i) / rho(y_j),
    rho(y) = sum_{k in tile} p_k(y),  p_k(y) = pdf_w(x_k; y - x_k) cos theta_y / |y - x_k|^2,

Veach's multi-sample estimator with the balance heuristic, each point of the tile one
technique: unbiased, as every point's own density is part of the sum, and bounded, as
G / rho <= G / p_i = cos theta_x / pdf_w. V~ is the paper's one-sample visibility: known
for the generating point, assumed 1 for the others (the global component keeps the
shadows); local_visibility traces it, for rho as well, which makes the estimate exact.
A local VPL that no point of its tile weights (G <= b everywhere) is dropped before
anything is traced from it.

Kollig & Keller (local_method KOLLIG_KELLER): every point is its own tile, so
C = f cos theta_x (1 - w1) L_refl / pdf_w, and its ray stops at sqrt(cos theta_x / b)
(G = cos theta_x cos theta_y / d^2 > b only closer than that): one compensation path
per point, "a lot of effort for compensating just a single pixel".

L_refl at a local VPL y, for both methods:
- Lambert part: diffuse / pi (dimmed by its specular layer seen from x) times the
  irradiance-like sum E(y) of the global VPLs of all passes at depth <= max_bounces - 1
  (gather() at a white Lambert receiver, by the global method: a lightcut method's over
  a VPL tree of those VPLs) and of direct light (direct_samples light and BSDF samples
  with MIS at that receiver).
- Glossy part, which depends on the direction to each receiving point: the same light
  samples and GLOSSY_CONNECTIONS global VPLs resampled in proportion to power x G, each
  kept as an incoming direction with its weight, so f_y is evaluated towards every x_i
  (exact in expectation).
- Rough glass: a camera point x with rough glass samples and weights directions on both
  sides (cos theta_x taken as |cos|); at a local VPL y with rough glass, which is seen
  from its own side (the side of its generating point; points of the tile on the other
  side are not lit by it), the light arriving from the far side reaches x through its
  refraction: its light samples and resampled global VPLs come from both sides and are
  evaluated with the whole non-diffuse BSDF.
- Rough glass receivers (glass_receivers: transmission >= 0.5; Plan.local_takes_rough_glass): the
  global gather skips them and their whole indirect light comes from local VPLs
  (w1 = 0): local_glass_samples replicas of each point per batch, every replica its own
  tile (C = f cos theta_x L_refl / pdf_w, a path tracer's estimate), so the spiky short
  connections of global VPLs through the glass (a panel light 1 cm below its ceiling)
  are never made. The points still light and weight their tiles' other points. Glass
  VPLs light y through their surface.
- Near receivers (near_receivers: a surface within NEAR_FRACTION of the clamp length
  along the normal, found by a probe ray, so without randomness): the clamp removes
  most of their indirect light, and few of their tile's local VPLs land near them (the
  ceiling above a light hung just below it, seen past the light's edge).
  local_near_samples replicas of each join its tile: they trace local VPLs and count in
  rho but do not receive, so the tile's estimate takes more samples from them (a
  multi-sample balance heuristic, unbiased).
- The connections at y are unclamped by default, so no energy is lost: this is Kollig &
  Keller's recursion (L_refl = direct + clamped VPLs + compensation) summed up.
  local_clamp caps their G at 1/(local_clamp R)^2, which removes the rare spikes of a
  global VPL next to a local VPL. What it removes, Kollig & Keller's compensation puts
  back (_compensate): one cosine-weighted path per local VPL to a point z closer than
  the clamp's reach, carrying direct light, clamped global VPLs and z's own
  compensation at z, recursively up to the bounce limit (a light hung 1 cm below its
  ceiling: the light going back and forth between them).
"""
from dataclasses import replace

import numpy as np

from . import bsdf, glossy_paths, interleave, sampling
from .accel import spawn
from .distribute.light_tracing import paths_in_set
from .direct import DIMS_PER_SAMPLE, direct_lighting_in_pieces
from .gather import Connections, clamp_weight, in_order, scale_free_bound
from .light_groups import slot_of
from .light_passes import lobe_split
from .surface import SurfacePoints, interaction, ray_offset, scatters, take_hits
from .vpls import VPLSet

# Global VPLs resampled per glossy local VPL for the direction-dependent part of L_refl.
GLOSSY_CONNECTIONS = 4
# (local VPL, tile point) pairs evaluated per array operation: bounds the working memory
# (~1 KB per pair with the BSDF temporaries) and amortises NumPy's call overhead.
PAIRS_PER_CHUNK = 1 << 16
# Stream keys of the rough glass replicas start here, above every point's own key, and
# those of the near receivers' replicas above theirs.
REPLICA_KEYS = 1 << 44
NEAR_REPLICA_KEYS = 1 << 52
# near_receivers: a surface this fraction of the clamp length away along the normal (G
# there is 16 times the bound or more towards it).
NEAR_FRACTION = 0.25
# Uniform numbers per local VPL: 3 for the BSDF sample at x, 3 per light sample at y,
# then one per glossy connection, then direct_lighting's per sample of the Lambert part,
# then 2 for the compensation path's direction and direct_lighting's at its end, and
# the same again for each deeper compensation level.
BSDF_DIMS, LIGHT_DIMS = 3, 3


def _dot(a, b):
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def tile_offset(seed, batch, tile_size):
    """The tile grid's shift (ox, oy) in [0, tile_size)^2 for local VPL batch `batch`:
    full-frame pixel (x, y) lies in tile ((x + ox) // s, (y + oy) // s)."""
    if tile_size == 1:
        return 0, 0
    ox, oy = sampling.rng(seed, sampling.STREAM_LOCAL, batch).integers(0, tile_size, 2)
    return int(ox), int(oy)


def tile_region(window, frame, tile_size, offset):
    """The full-frame rectangle (x0, y0, x1, y1) covered by the tiles that meet `window`
    (x0, y0, x1, y1), clipped to the frame (width, height)."""
    x0, y0, x1, y1 = window
    s = tile_size
    ox, oy = offset
    return (max(0, (x0 + ox) // s * s - ox), max(0, (y0 + oy) // s * s - oy),
            min(frame[0], ((x1 - 1 + ox) // s + 1) * s - ox), min(frame[1], ((y1 - 1 + oy) // s + 1) * s - oy))


def tile_bands(region, tile_size, offset_y, max_pixels):
    """Row ranges [r0, r1) of `region` made of whole tile rows, about max_pixels each
    (at least one tile row): each band's points form complete tiles."""
    x0, y0, x1, y1 = region
    cuts = [y for y in range(y0 + 1, y1) if (y + offset_y) % tile_size == 0]
    starts, ends = [y0] + cuts, cuts + [y1]
    rows_per_band = max(1, max_pixels // max(1, x1 - x0))
    bands, begin = [], y0
    for a, b in zip(starts, ends):
        if b - begin >= rows_per_band or b == y1:
            bands.append((begin - y0, b - y0))
            begin = b
    return bands


def _white_lambert(n):
    """BSDF parameters with f = 1 (diffuse = pi): a gather at them returns the
    irradiance-like sum  power f_vpl G V."""
    z3 = np.zeros((n, 3), np.float32)
    z1 = np.zeros(n, np.float32)
    return bsdf.BSDFParams(np.full((n, 3), np.pi, np.float32), z3, z3.copy(), z1, z1.copy(), np.ones(n, np.float32),
                           np.ones((n, 3), np.float32))


def _glossy_only(params):
    return replace(params, diffuse=np.zeros_like(params.diffuse))


class _Pairs:
    """The (local VPL, point) pairs of each tile, produced in chunks of bounded size."""

    def __init__(self, tile):
        self.order = np.argsort(tile, kind="stable")
        sorted_tile = tile[self.order]
        self.start = np.flatnonzero(np.r_[True, sorted_tile[1:] != sorted_tile[:-1]]) if len(tile) \
            else np.zeros(0, np.int64)
        self.count = np.diff(np.r_[self.start, len(tile)])
        self.group = np.searchsorted(sorted_tile[self.start], tile)     # tile group of every point

    def chunks(self, vpls, generator):
        """One function per chunk, each returning (vpls of the chunk, pair -> index into
        them, pair -> point), for the local VPLs `vpls` (indices into `generator`, their
        generating points): the chunks' workers build their own index arrays."""
        if len(vpls) == 0:
            return []
        group = self.group[generator[vpls]]
        counts = self.count[group]
        first = np.cumsum(counts) - counts
        chunk = first // PAIRS_PER_CHUNK
        bounds = np.r_[0, np.flatnonzero(np.diff(chunk)) + 1, len(vpls)]

        def make(a, b):
            c = counts[a:b]
            local = np.repeat(np.arange(b - a), c)
            within = np.arange(c.sum()) - np.repeat(np.cumsum(c) - c, c)
            return vpls[a:b], local, self.order[np.repeat(self.start[group[a:b]], c) + within]
        return [lambda a=a, b=b: make(a, b) for a, b in zip(bounds[:-1], bounds[1:])]


# Receivers whose rough glass lobe carries at least this share of their BSDF take all
# their indirect light from local VPLs; a mostly glossy surface with a little
# transmission gathers as well as before and renders faster so (CornellBox-Sphere's).
GLASS_RECEIVER_TRANSMISSION = 0.5


def glass_receivers(params):
    """The points (BSDFParams) whose indirect light the local component takes whole."""
    return bsdf.has_rough_glass(params) & (params.transmission >= GLASS_RECEIVER_TRANSMISSION)


class LocalComponent:
    """The local component of one render: the clamp weights of the global passes, the
    global VPLs usable at local VPLs, and shade() for one batch of camera points."""

    def __init__(self, scene, accel, lights, vpl_sets, settings, connections):
        """`connections`: those of the global passes (Plan.connections), one per pass."""
        self.scene, self.accel, self.lights, self.settings = scene, accel, lights, settings
        self.eps = ray_offset(scene.radius)
        self.tiles = settings.local_method == "TILES"
        self.tile_size = settings.local_tile_size if self.tiles else 1
        passes = len(connections)
        shares = {}
        for k, pass_connections in enumerate(connections):
            bound = pass_connections.bound
            shares[bound] = shares.get(bound, 0.0) + paths_in_set(settings.num_vpls, passes, k) / max(1, settings.num_vpls)
        self.bound_shares = sorted(shares.items())
        self.min_bound = self.bound_shares[0][0]
        # Light at y reaches x over one more bounce: VPLs of depth <= max_bounces - 1.
        usable = [s.take(np.flatnonzero((s.depth < settings.max_bounces) & (s.power.max(axis=1) > 0)))
                  for s in vpl_sets]
        usable = [s for s in usable if len(s)]
        self.vpls = VPLSet.concatenate(usable) if usable else None
        if self.vpls is not None:
            self.vpl_position = self.vpls.position.astype(np.float64)
            self.vpl_normal = self.vpls.normal.astype(np.float64)
            self.vpl_luminance = self.vpls.power.astype(np.float64).mean(axis=1)
            self.vpl_through = bsdf.has_rough_glass(self.vpls.params)   # they light both sides
        self.threads = settings.thread_count
        self.has_sharp = glossy_paths.scene_has_sharp(scene, settings)
        self.connect = Connections(scale_free_bound(settings.local_clamp, scene.radius), seed=settings.seed,
                                   threads=settings.thread_count, memory_budget_mb=settings.memory_budget_mb)
        # The connections go by the global method (interleave.hit_gather: ALL's exact
        # gathers interleaved, each local VPL a subset; a lightcut method's over a VPL
        # tree of each VPL set), made on a set's first gather (by its id).
        self._gathers = {}
        # The VPLs that light the vertex z of compensation level k = 1, 2, ... (y is level
        # 0): their light reaches x over k + 1 more bounces. Level k exists while direct
        # light at z_k (k + 1 bounces, counted as Cycles does) is within max_bounces.
        self.compensation_vpls = []
        if np.isfinite(self.connect.bound):
            for k in range(1, settings.max_bounces):
                deeper = None if self.vpls is None else self.vpls.take(
                    np.flatnonzero(self.vpls.depth < settings.max_bounces - k))
                self.compensation_vpls.append(deeper if deeper is not None and len(deeper) else None)
        self.compensates = bool(self.compensation_vpls)

    @property
    def active(self):
        """False when the global component is not clamped: there is nothing to restore."""
        return bool(np.isfinite(self.min_bound))

    def residual(self, geometry, takes_whole):
        """residual_weight, or 1 at the pairs of glass receivers' replicas, which take all
        their indirect light from local VPLs."""
        return np.where(takes_whole, (geometry > 0).astype(np.float64), self.residual_weight(geometry))

    def near_receivers(self, gbuffer):
        """The points that face a surface closer than NEAR_FRACTION of the clamp length
        1 / sqrt(b) along their shading normal (a ceiling above a light hung just below
        it, a floor under an object): the clamp removes most of their indirect light,
        which their tiles' few local VPLs near them carry noisily. A probe ray per point,
        no randomness, so giving these points more local VPLs keeps the estimate unbiased."""
        normal = gbuffer.normal
        origins = spawn(gbuffer.position, gbuffer.geo_normal, normal, self.eps)
        reach = NEAR_FRACTION / np.sqrt(self.min_bound)
        return self.accel.intersect(origins, normal, 0.0, np.full(len(normal), reach)).hit

    def residual_weight(self, geometry):
        """w2 = 1 - w1: the share of a connection with geometry term G that the clamped
        global passes do not keep (exactly 0 where G <= every pass's bound)."""
        kept = sum(share * clamp_weight(geometry, bound) for bound, share in self.bound_shares)
        return np.where(geometry > self.min_bound, np.maximum(0.0, 1.0 - kept), 0.0)

    # ------------------------------------------------------------------ one batch
    def shade(self, gbuffer, pixel_x, pixel_y, receives, batch, cancel=None, stats=None, by_group=False,
              split=False):
        """Local radiance (N,3) float64 at the G-buffer points towards their wo (not
        multiplied by their throughput) from local VPL batch `batch`, or None if
        cancel() turned True. pixel_x, pixel_y: the points' full-frame pixels; the points
        must form complete tiles of this batch's grid (tile_region, tile_bands).
        `receives`: points whose radiance is wanted (the others only generate local VPLs
        and count in rho). `stats`, when a dict, gets "local_candidates" (local VPLs hit)
        and "local_vpls" (those kept and connected) added. by_group: (N, lights.group_slots, 3),
        split by the light group of the emitters and global VPLs whose light the local
        VPLs carry (the light at them is split so, and the rest is linear in it). `split`:
        the radiance split by the points' lobe categories (light_passes.lobe_split; it sums
        to the unsplit one), (N,3,3), or (N, slots, 3, 3) with by_group."""
        settings = self.settings
        n = len(gbuffer)
        slots = self._slots(by_group)
        if n == 0 or not self.active:
            return np.zeros((n,) + ((slots,) if by_group else ()) + ((3, 3) if split else (3,)))
        camera = self.scene.camera
        full = np.asarray(pixel_y, np.int64) * camera.width + np.asarray(pixel_x, np.int64)
        if self.tiles:
            ox, oy = tile_offset(settings.seed, batch, self.tile_size)
            columns = (camera.width + 2 * self.tile_size) // self.tile_size
            tile = (np.asarray(pixel_y) + oy) // self.tile_size * columns + (np.asarray(pixel_x) + ox) // self.tile_size
        else:
            tile = np.arange(n)
        keys = _point_keys(full)
        # Replicas (copies of points that trace local VPLs of their own; the points
        # themselves still light and weight their tiles' other points). Rough glass
        # receivers take all their indirect light from local VPLs (the global gather skips
        # them): local_glass_samples replicas, each its own tile, average it. Near
        # receivers (near_receivers) add local_near_samples replicas to their own tile,
        # which do not receive: the tile's estimate then takes more samples from them
        # (their densities count in rho, a multi-sample balance heuristic).
        glass_receiver = glass_receivers(gbuffer.params)
        glass = np.flatnonzero(glass_receiver & receives)
        near = np.flatnonzero(receives & ~glass_receiver) if settings.local_near_samples else np.zeros(0, np.int64)
        near = near[self.near_receivers(gbuffer.take(near))]
        k_glass, k_near = settings.local_glass_samples, settings.local_near_samples
        source = np.r_[np.repeat(glass, k_glass), np.repeat(near, k_near)]
        of_glass = np.arange(len(source)) < len(glass) * k_glass
        takes_whole = np.r_[np.zeros(n, bool), of_glass]
        receives = np.r_[receives & ~glass_receiver, of_glass]
        tile = np.r_[tile, np.where(of_glass, np.max(tile, initial=0) + 1 + np.arange(len(source)), tile[source])]
        keys = np.r_[keys, _replica_keys(REPLICA_KEYS, keys[glass], k_glass), _replica_keys(NEAR_REPLICA_KEYS, keys[near], k_near)]
        gbuffer = SurfacePoints.concatenate([gbuffer, gbuffer.take(source)])
        out = self._shade(gbuffer, tile, keys, receives, takes_whole, batch, cancel, stats, by_group, split)
        if out is None:
            return None
        result = out[:n]
        flat = result.reshape(n, -1)
        replicas = out[n:].reshape(len(source), flat.shape[1])
        for ch in range(flat.shape[1]):
            flat[:, ch] += np.bincount(source, weights=replicas[:, ch], minlength=n) / k_glass
        return result if by_group else result[:, 0]

    def _shade(self, gbuffer, tile, keys, receives, takes_whole, batch, cancel, stats, by_group, split):
        """shade() of the points (replicas included) with their tiles, stream keys,
        receivers and the replicas of glass receivers (`takes_whole`: they take all their
        indirect light from local VPLs: residual weight 1) -> (n, slots, 3): one slot, or
        one per light group slot (by_group); (n, slots, 3, 3) if `split`."""
        settings = self.settings
        n = len(gbuffer)
        slots = self._slots(by_group)
        out = np.zeros((n, slots) + ((3, 3) if split else (3,)))
        draw = sampling.pixel_rng(settings.seed, sampling.STREAM_LOCAL, keys, batch)

        # Local VPLs: the hits of one BSDF sample per point (of tiles with receivers).
        x, normal, geo = gbuffer.position, gbuffer.normal, gbuffer.geo_normal
        u = np.stack([draw(d) for d in range(BSDF_DIMS)], axis=1)
        wi, _, pdf, delta = bsdf.sample(gbuffer.params, normal, gbuffer.wo, u)
        cos_x = _dot(normal, wi)
        pairs = _Pairs(tile)
        tile_receives = np.bincount(pairs.group, weights=receives.astype(np.float64)) > 0
        valid = ~delta & (pdf > 0) & scatters(gbuffer, wi) & tile_receives[pairs.group]
        generator = np.flatnonzero(valid)
        # Kollig & Keller: beyond sqrt(cos / b) every bound exceeds G.
        tmax = np.where(takes_whole[generator] | self.tiles, np.inf, np.sqrt(np.abs(cos_x[generator]) / self.min_bound))
        origins = spawn(x[generator], geo[generator], wi[generator], self.eps)
        hits = self.accel.intersect(origins, wi[generator], 0.0, tmax)
        rows = np.flatnonzero(hits.hit)
        y = interaction(self.scene, take_hits(hits, rows), origins[rows], wi[generator[rows]])
        shaded = ~bsdf.is_delta(y.params)
        y, generator = y.take(shaded), generator[rows[shaded]]
        # What a sharp GGX lobe at y reflects, continued camera paths carry (glossy_paths).
        if self.has_sharp:
            y = glossy_paths.sharp_dropped(y, settings)
        if stats is not None:
            stats["local_candidates"] = stats.get("local_candidates", 0) + len(generator)

        # Rejection: G <= 1/d^2, so a local VPL farther than 1/sqrt(b) from its tile's
        # bounding box weights none of its points; the others are tested pair by pair.
        m = len(generator)
        kept = np.zeros(m, bool)
        rho = np.zeros(m)
        sorted_x = x[pairs.order]
        group = pairs.group[generator]
        lo, hi = np.minimum.reduceat(sorted_x, pairs.start)[group], np.maximum.reduceat(sorted_x, pairs.start)[group]
        gap = np.maximum(0.0, np.maximum(lo - y.position, y.position - hi))
        close = np.flatnonzero((np.sum(gap * gap, axis=1) * self.min_bound < 1.0) | takes_whole[generator])
        def weigh(make):
            """A chunk's local VPLs, which of them weight a receiver, their densities' sum."""
            vpls, local, point = make()
            geometry, w, cos_y_over_d2 = self._pair_geometry(gbuffer, point, y, vpls[local])
            weighted = (self.residual(geometry, takes_whole[point]) > 0) & receives[point]
            kept_here = np.bincount(local, weights=weighted, minlength=len(vpls)) > 0
            sel = np.flatnonzero(kept_here[local] & (geometry > 0))
            if len(sel) == 0:
                return vpls, kept_here, None
            p, v = point[sel], vpls[local[sel]]
            density = bsdf.pdf(gbuffer.params.take(p), normal[p], gbuffer.wo[p], w[sel]) * cos_y_over_d2[sel]
            if settings.local_visibility:
                density *= self._visible(gbuffer, p, y, v, p == generator[v])
            return vpls, kept_here, np.bincount(v, weights=density, minlength=m)
        # Chunks run on `threads` workers, summed here in chunk order (in_order).
        for _, (vpls, kept_here, density) in in_order(weigh, pairs.chunks(close, generator), self.threads, cancel):
            kept[vpls] = kept_here
            if density is not None:
                rho += density
        if cancel is not None and cancel():
            return None
        connected = np.flatnonzero(kept & (rho > 0))
        if stats is not None:
            stats["local_vpls"] = stats.get("local_vpls", 0) + len(connected)
        if len(connected) == 0:
            return out

        # L_refl at the kept local VPLs.
        y_draw = sampling.pixel_rng(settings.seed, sampling.STREAM_LOCAL, keys[generator[connected]], batch)
        light = self._connect(y.take(connected), y_draw, cancel, by_group)
        if light is None:
            return None
        irradiance, glossy_row, directions, weights = light
        # Per local VPL: its row among the connected ones and among the glossy ones.
        slot = np.full(m, -1)
        slot[connected] = np.arange(len(connected))
        glossy_slot = np.full(len(connected), -1)
        glossy_slot[glossy_row] = np.arange(len(glossy_row))
        lambert_part = (y.params.diffuse[connected].astype(np.float64) / np.pi)[:, None] * irradiance \
            / rho[connected, None, None]
        glossy_params = _glossy_only(y.params.take(connected))
        layered = bsdf.has_layer(y.params).any()

        def shine(make):
            """A chunk's local light at every point, per channel, or None if it has none."""
            vpls, local, point = make()
            v = vpls[local]
            geometry, w, _ = self._pair_geometry(gbuffer, point, y, v)
            residual = self.residual(geometry, takes_whole[point])
            sel = np.flatnonzero((residual > 0) & receives[point])
            if settings.local_visibility and len(sel):
                sel = sel[self._visible(gbuffer, point[sel], y, v[sel], point[sel] == generator[v[sel]])]
            if len(sel) == 0:
                return None
            p, v, w = point[sel], v[sel], w[sel]
            c = slot[v]
            reflected = lambert_part[c]
            if layered:
                # The diffuse at y under a specular layer, seen from x (y's camera side).
                reflected *= bsdf.layer(y.params, np.maximum(-_dot(y.normal[v], w), 0.0), index=v)[:, None, None]
            g = glossy_slot[c]
            shiny = np.flatnonzero(g >= 0)
            if len(shiny):
                params = glossy_params.take(c[shiny])
                n_y, wo_y = y.normal[v[shiny]], -w[shiny]
                # The first direct_samples slots are light samples, the others global
                # VPLs and compensation (bsdf's `sampled`).
                for s in range(directions.shape[1]):
                    reflected[shiny] += bsdf.evaluate(params, n_y, wo_y, directions[g[shiny], s],
                                                      sampled=s >= settings.direct_samples,
                                                      bump=y.bump(v[shiny]))[:, None] * \
                        weights[g[shiny], s] / rho[v[shiny], None, None]
            # The multi-sample estimator divides by the points' densities: f only where they are non-zero.
            params_x, bump_x = gbuffer.params.take(p), gbuffer.bump(p)
            f = bsdf.evaluate(params_x, normal[p], gbuffer.wo[p], w, sampled=True, bump=bump_x)
            contribution = f[:, None] * (geometry[sel] * residual[sel])[:, None, None] * reflected
            if split:
                contribution = lobe_split(params_x, normal[p], gbuffer.wo[p], w, contribution, sampled=True,
                                          bump=bump_x)
            contribution = contribution.reshape(len(p), -1)
            return [np.bincount(p, weights=contribution[:, ch], minlength=n) for ch in range(contribution.shape[1])]
        flat = out.reshape(n, -1)
        for _, sums in in_order(shine, pairs.chunks(connected, generator), self.threads, cancel):
            if sums is not None:
                for ch in range(flat.shape[1]):
                    flat[:, ch] += sums[ch]
        if cancel is not None and cancel():
            return None
        return out

    def _pair_geometry(self, gbuffer, point, y, vpl):
        """G(x_point, y_vpl) (0 unless y faces x and x's BSDF scatters towards y: above
        both its normals, or below both for rough glass), unit directions x -> y and
        cos theta_y / d^2."""
        w = y.position[vpl] - gbuffer.position[point]
        d2 = _dot(w, w)
        w /= np.sqrt(np.maximum(d2, 1e-300))[:, None]
        cos_x = _dot(gbuffer.normal[point], w)
        cos_y = -_dot(y.normal[vpl], w)
        facing = (cos_y > 0) & scatters(gbuffer, w, point)
        cos_y_over_d2 = np.where(facing, cos_y / np.maximum(d2, 1e-300), 0.0)
        return np.abs(cos_x) * cos_y_over_d2, w, cos_y_over_d2

    def _visible(self, gbuffer, point, y, vpl, known):
        """Visibility between G-buffer points and local VPLs (SurfacePoints at `point`,
        `vpl`); `known` pairs are not traced."""
        visible = np.ones(len(point), bool)
        trace = np.flatnonzero(~known)
        p, v = point[trace], vpl[trace]
        visible[trace] = ~self.accel.occluded_between(gbuffer.position[p], gbuffer.geo_normal[p], y.position[v],
                                                      y.geo_normal[v], self.eps)
        return visible

    # ------------------------------------------------------------------ light at local VPLs
    def _slots(self, by_group):
        """Slots of the light carried: one per light group slot (by_group), else one."""
        return self.lights.group_slots if by_group else 1

    def _direct(self, points, draw, by_group):
        """direct_lighting at `points` as (N, slots, 3)."""
        light = direct_lighting_in_pieces(self.accel, self.lights, points, draw, self.settings.direct_samples,
                                          self.eps, self.threads, by_group=by_group)
        return light if by_group else light[:, None]

    def _gather(self, vpls, points, cancel, by_group):
        """gather() of `vpls` (self.vpls or one of compensation_vpls) at `points` (local
        connections) as (N, slots, 3), by the global method."""
        if id(vpls) not in self._gathers:
            self._gathers[id(vpls)] = interleave.hit_gather(self.settings, vpls, 0)
        light = self._gathers[id(vpls)](self.accel, vpls, points, self.connect, self.scene.radius, 0, cancel,
                                        groups=self.lights.group_slots if by_group else 0)
        return light if by_group else light[:, None]

    def _connect(self, y, draw, cancel, by_group):
        """Light arriving at the local VPLs y: (irradiance-like sum E (M,slots,3) for the
        Lambert part, rows of the glossy ones, their incoming directions (Mg,S,3) and
        weights (Mg,S,slots,3) such that the glossy radiance towards wo is
        sum_s f(wo, dir_s) weight_s), or None if cancelled. slots: 1, or by_group the
        light group slots, the light split by the group of its emitter or global VPL."""
        settings = self.settings
        m = len(y)
        group_slots = self._slots(by_group)
        irradiance = np.zeros((m, group_slots, 3))
        glossy = np.flatnonzero(bsdf.has_glossy(y.params) | bsdf.has_rough_glass(y.params))
        samples = settings.direct_samples
        resampled = GLOSSY_CONNECTIONS if self.vpls is not None else 0
        slots = samples + resampled + self.compensates
        directions = np.zeros((len(glossy), slots, 3))
        weights = np.zeros((len(glossy), slots, group_slots, 3))
        is_glossy = np.zeros(m, bool)
        is_glossy[glossy] = True
        # y seen as a white Lambert receiver: its direct light and gather() give the
        # irradiance-like sums of the Lambert part (bump shadowing included).
        white = replace(y, params=_white_lambert(m))
        if self.lights.has_emitters:
            for s in range(samples):
                dims = BSDF_DIMS + LIGHT_DIMS * s
                u = np.stack([draw(dims + k) for k in range(LIGHT_DIMS)], axis=1)
                ls = self.lights.sample_direct(y.position, y.normal, u)
                cos = _dot(y.normal, ls.wi)
                lit = np.flatnonzero(scatters(y, ls.wi) & np.any(ls.radiance_over_pdf > 0, axis=1))
                origins = spawn(y.position[lit], y.geo_normal[lit], ls.wi[lit], self.eps)
                visible = ~self.accel.occluded(origins, ls.wi[lit], 0.0, ls.shadow_length(self.eps)[lit])
                lit = lit[visible]
                incoming = np.zeros((m, group_slots, 3))
                slot = self.lights.group_slot[ls.emitter[lit]] if by_group else 0
                incoming[lit, slot] = ls.radiance_over_pdf[lit] * (np.abs(cos[lit]) / samples)[:, None]
                directions[:, s] = ls.wi[glossy]
                weights[:, s] = incoming[glossy]
            # The Lambert part: direct light with MIS, as light samples alone are
            # heavy-tailed next to a large emitter (a ceiling over its light).
            offset = BSDF_DIMS + LIGHT_DIMS * samples + resampled
            irradiance += self._direct(white, lambda d: draw(offset + d), by_group)
        if self.vpls is not None:
            irradiance += self._gather(self.vpls, white, cancel, by_group)
            if cancel is not None and cancel():
                return None
            if len(glossy):
                u = np.stack([draw(BSDF_DIMS + LIGHT_DIMS * samples + k) for k in range(resampled)], axis=1)[glossy]
                directions[:, samples:samples + resampled], weights[:, samples:samples + resampled] = \
                    self._resample_vpls(y.take(glossy), u, by_group)
        if self.compensates:
            offset = BSDF_DIMS + LIGHT_DIMS * samples + resampled + DIMS_PER_SAMPLE * samples
            found = self._compensate(y, lambda d: draw(offset + d), cancel, by_group)
            if found is None:
                return None
            wz, light = found
            _, diffuse = bsdf.bump_factors(y.bump(), y.normal, wz)
            irradiance += light if diffuse is None else light * diffuse[:, None, None]
            directions[:, -1], weights[:, -1] = wz[glossy], light[glossy]
        return irradiance, glossy, directions, weights

    def _compensate(self, y, draw, cancel, by_group, level=1):
        """Kollig & Keller's compensation of the clamped connections at y (local_clamp):
        the light they leave out, from one cosine-weighted direction wz per point y whose
        hit z is closer than the clamp's reach, weighted by 1 - min(1, b/G(y, z)) and
        carrying L_refl(z -> y) = direct light, the clamped global VPLs of its level
        (compensation_vpls) and, while the bounce limit allows, z's own compensation
        (level + 1). Returns (wz (M,3), its irradiance-like sum pi (1 - w) L_refl (M,slots,3))
        or None if cancelled: the radiance towards wo is f(wo, wz) times that sum. This
        is what the gap of a light hung 1 cm below its ceiling loses, light going back and
        forth between the two. At rough glass, only the side of wo is compensated."""
        m = len(y)
        wz = sampling.to_world(sampling.cosine_hemisphere(draw(0), draw(1)), y.normal)
        cos_y = np.maximum(_dot(y.normal, wz), 0.0)
        light = np.zeros((m, self._slots(by_group), 3))
        rows = np.flatnonzero(scatters(y, wz))
        # G = cos_y cos_z / d^2 exceeds b only closer than sqrt(cos_y / b).
        origins = spawn(y.position[rows], y.geo_normal[rows], wz[rows], self.eps)
        hits = self.accel.intersect(origins, wz[rows], 0.0, np.sqrt(cos_y[rows] / self.connect.bound))
        found = np.flatnonzero(hits.hit)
        z = interaction(self.scene, take_hits(hits, found), origins[found], wz[rows[found]])
        rows = rows[found]
        d2 = np.sum((z.position - y.position[rows]) ** 2, axis=1)
        geometry = cos_y[rows] * np.maximum(_dot(z.normal, -wz[rows]), 0.0) / np.maximum(d2, 1e-300)
        residual = 1.0 - clamp_weight(geometry, self.connect.bound)
        keep = np.flatnonzero((residual > 0) & ~bsdf.is_delta(z.params))
        if len(keep) == 0:
            return wz, light
        z, rows = z.take(keep), rows[keep]
        samples = self.settings.direct_samples

        def z_draw(d):          # the numbers of the points y the paths start from
            return draw(2 + d)[rows]
        reflected = self._direct(z, z_draw, by_group)
        vpls = self.compensation_vpls[level - 1]
        if vpls is not None:
            reflected += self._gather(vpls, z, cancel, by_group)
            if cancel is not None and cancel():
                return None
        if level < len(self.compensation_vpls):
            deeper = self._compensate(z, lambda d: z_draw(DIMS_PER_SAMPLE * samples + d), cancel, by_group, level + 1)
            if deeper is None:
                return None
            wz_z, light_z = deeper
            reflected += bsdf.evaluate(z.params, z.normal, z.wo, wz_z, sampled=True, bump=z.bump())[:, None] * light_z
        # Cosine sampling: the white Lambert f cos / pdf = pi.
        light[rows] = np.pi * residual[keep, None, None] * reflected
        return wz, light

    def _resample_vpls(self, y, u, by_group):
        """For each point y, len(u[0]) global VPLs drawn in proportion to
        q = luminance(power) x min(G, b_local): their directions and weights
        power f_vpl V / (q / sum q) / K, with which sum f_y(wo, dir) weight estimates the
        VPLs' radiance reflected towards any wo (G cancels against q). The weights are
        (m, k, slots, 3), in the slot of the VPL's light group (by_group) or in one."""
        vp = self.vpls
        m, k = u.shape
        num = len(vp)
        group_slots = self._slots(by_group)
        directions = np.zeros((m, k, 3))
        weights = np.zeros((m, k, group_slots, 3))
        rows_per_chunk = max(1, PAIRS_PER_CHUNK // num)
        chosen = np.zeros((m, k), np.int64)
        total = np.zeros(m)
        # Rough glass at y takes light from both sides.
        through = bsdf.has_rough_glass(y.params)

        def choose(a):
            b = min(m, a + rows_per_chunk)
            w = self.vpl_position[None, :, :] - y.position[a:b, None, :]
            d2 = np.einsum("mnc,mnc->mn", w, w)
            cos_y = np.einsum("mnc,mc->mn", w, y.normal[a:b])
            cos_y = np.where(through[a:b, None], np.abs(cos_y), cos_y)
            cos_v = -np.einsum("mnc,nc->mn", w, self.vpl_normal)
            cos_v = np.where(self.vpl_through[None, :], np.abs(cos_v), cos_v)
            geometry = np.where((cos_y > 0) & (cos_v > 0), cos_y * cos_v / np.maximum(d2 * d2, 1e-300), 0.0)
            q = self.vpl_luminance[None, :] * np.minimum(geometry, self.connect.bound)
            cdf = np.cumsum(q, axis=1)
            total[a:b] = cdf[:, -1]
            target = u[a:b] * total[a:b, None]
            chosen[a:b] = np.minimum((cdf[:, None, :] <= target[:, :, None]).sum(axis=2), num - 1)
        # Rows apart, on `threads` workers (each writes its own rows).
        for _ in in_order(choose, range(0, m, rows_per_chunk), self.threads):
            pass
        rows = np.repeat(np.arange(m), k)
        index = chosen.ravel()
        lit = np.flatnonzero(total[rows] > 0)
        rows, index = rows[lit], index[lit]
        w = self.vpl_position[index] - y.position[rows]
        w /= np.linalg.norm(w, axis=1, keepdims=True)
        visible = ~self.accel.occluded_between(y.position[rows], y.geo_normal[rows], self.vpl_position[index],
                                               vp.normal[index], self.eps)
        f_vpl = bsdf.evaluate(vp.params.take(index), vp.normal[index], vp.incoming[index], -w, adjoint=True,
                              sampled=vp.depth[index] > 1)
        weight = vp.power[index].astype(np.float64) * f_vpl * \
            (visible * total[rows] / (k * self.vpl_luminance[index]))[:, None]
        directions.reshape(-1, 3)[lit] = w
        slot = slot_of(vp.group[index], group_slots) if by_group else 0
        weights.reshape(-1, group_slots, 3)[lit, slot] = weight
        return directions, weights


def _replica_keys(base, keys, k):
    """Stream keys of k replicas of each point with stream key `keys`, from `base` on."""
    return base + np.repeat(keys, k) * k + np.tile(np.arange(k), len(keys))


def _point_keys(full_pixel):
    """Stream keys of G-buffer points: full-frame pixel x DEPTH_KEYS + the point's rank
    among its pixel's points (one per delta depth, in depth order), window-independent."""
    from .pipeline import DEPTH_KEYS
    order = np.argsort(full_pixel, kind="stable")
    sorted_pixel = full_pixel[order]
    first = np.flatnonzero(np.r_[True, sorted_pixel[1:] != sorted_pixel[:-1]]) if len(full_pixel) else np.zeros(0, int)
    rank = np.empty(len(full_pixel), np.int64)
    rank[order] = np.arange(len(full_pixel)) - np.repeat(first, np.diff(np.r_[first, len(full_pixel)]))
    return full_pixel * DEPTH_KEYS + rank
