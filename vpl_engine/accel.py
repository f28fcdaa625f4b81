"""Embree ray queries, batched and split across threads (embreex releases the GIL).

The only module that talks to Embree. Rays are (N,3) float32 arrays; each query
returns arrays. embreex has no tnear, so `tmin` is applied by moving the origin.

The triangles may be split into layers, each an Embree scene of its own (a Layer): a
session keeps the layer of the objects that did not change and rebuilds only the layer
of the ones being edited (embreex has neither instances nor geometry updates). A query
runs through every layer: a closest hit searches each further layer only up to the hit
found so far, a shadow ray only where no layer blocked it yet.

With `cutouts` (cutouts.Cutouts: materials with an alpha below 1), every query passes
through the surfaces it finds transparent there and goes on from just past them, up to
MAX_TRANSPARENT of them (docs/ALGORITHMS.md 13); shadow rays are then traced as closest
hits, since Embree's occlusion query cannot say which surface blocked.
"""
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
import threading

import numpy as np
from embreex import rtcore_scene, mesh_construction
from embreex.rtcore import EmbreeDevice

# Below this many rays a batch is not worth splitting across threads.
MIN_RAYS_PER_THREAD = 4096
INFINITY = np.float32(1e37)
# Transparent surfaces a ray passes at most (Cycles' default Transparent Max Bounces);
# the next one stops it.
MAX_TRANSPARENT = 8


@dataclass
class Hits:
    """Closest hits: t (N,) float32 (inf on a miss), prim (N,) int32 (-1 on a miss), u, v."""
    t: np.ndarray
    prim: np.ndarray
    u: np.ndarray
    v: np.ndarray

    @property
    def hit(self):
        return self.prim >= 0


class Layer:
    """An Embree scene of the triangles `prims` (indices into `triangles`; None: all of
    them, in order), over their own vertices only (a small layer of a big scene builds
    in proportion to its own size)."""

    def __init__(self, vertices, triangles, prims=None):
        self.prims = None if prims is None else np.asarray(prims, np.int64)
        chosen = triangles if prims is None else triangles[self.prims]
        if prims is not None:
            used, corners = np.unique(chosen, return_inverse=True)
            vertices, chosen = vertices[used], corners.reshape(-1, 3)
        self.num_triangles = len(chosen)
        self._device = EmbreeDevice()
        self.scene = None
        if self.num_triangles:
            self.scene = rtcore_scene.EmbreeScene(self._device)
            # Embree may read the buffers later: the layer keeps them.
            self._buffers = (np.ascontiguousarray(vertices, np.float32), np.ascontiguousarray(chosen, np.int32))
            mesh_construction.TriangleMesh(self.scene, *self._buffers)

    def scene_prims(self, prim):
        """The scene's triangle indices of this layer's primIDs (-1 stays -1)."""
        if self.prims is None:
            return prim
        return np.where(prim >= 0, self.prims[np.maximum(prim, 0)], -1).astype(np.int32)


class Accel:
    def __init__(self, vertices, triangles, threads=1, layers=None, cutouts=None):
        """`layers`: the Layers to query (built by the caller, e.g. a session that keeps
        some); default one Layer of all triangles. `cutouts`: where rays pass through
        (settable later: a session sets its scene's)."""
        self.cutouts = cutouts
        self.threads = max(1, int(threads))
        self.num_triangles = len(triangles)
        layers = [Layer(vertices, triangles)] if layers is None else layers
        self.layers = [layer for layer in layers if layer.scene is not None]
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        self.rays_traced = 0
        self._count_lock = threading.Lock()     # queries come from several threads (gather, local)

    def use_threads(self, threads):
        """Split later queries over `threads` threads (a render with other settings)."""
        threads = max(1, int(threads))
        if threads != self.threads:
            if self._pool is not None:
                self._pool.shutdown(wait=True)
            self.threads = threads
            self._pool = ThreadPoolExecutor(threads) if threads > 1 else None

    def close(self):
        """Free Embree and the thread pool now, not whenever the GC gets to it."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        self.layers = []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _split(self, n):
        parts = min(self.threads, max(1, n // MIN_RAYS_PER_THREAD))
        bounds = np.linspace(0, n, parts + 1).astype(np.int64)
        return list(zip(bounds[:-1], bounds[1:]))

    def _run(self, fn, n):
        chunks = self._split(n)
        with self._count_lock:
            self.rays_traced += n
        if self._pool is None or len(chunks) == 1:
            for a, b in chunks:
                fn(a, b)
        else:
            list(self._pool.map(lambda ab: fn(*ab), chunks))

    @staticmethod
    def _prepare(origins, directions, tmin, tmax):
        d = np.asarray(directions, np.float32)
        n = len(d)
        tmin = np.broadcast_to(np.asarray(tmin, np.float32), (n,))
        tmax = np.broadcast_to(np.asarray(tmax, np.float32), (n,))
        # o + tmin d column by column: NumPy runs (N,3) * (N,1) as N loops of length 3,
        # and (3,N) strided rows (d.T) are no better (both ~3x slower).
        o = np.empty((n, 3), np.float32)
        for c in range(3):
            np.multiply(d[:, c], tmin, out=o[:, c])
        o += np.asarray(origins, np.float32)
        far = np.ascontiguousarray(np.minimum(tmax - tmin, INFINITY), np.float32)
        return o, np.ascontiguousarray(d), far, tmin

    def intersect(self, origins, directions, tmin=0.0, tmax=np.inf) -> Hits:
        n = len(origins)
        t = np.full(n, np.inf, np.float32)
        prim = np.full(n, -1, np.int32)
        u = np.zeros(n, np.float32)
        v = np.zeros(n, np.float32)
        if n == 0 or not self.layers:
            return Hits(t, prim, u, v)
        o, d, far, tmin = self._prepare(origins, directions, tmin, tmax)
        valid = far > 0

        def work(a, b):
            ct, cp, cu, cv = self._closest_through(o[a:b], d[a:b], far[a:b])
            nearer = np.flatnonzero(valid[a:b] & (cp >= 0))
            rows = a + nearer
            prim[rows], u[rows], v[rows] = cp[nearer], cu[nearer], cv[nearer]
            t[rows] = ct[nearer] + tmin[rows]
        self._run(work, n)
        return Hits(t, prim, u, v)

    def _closest(self, o, d, far):
        """Closest hits of rays o + t d, t in (0, far], in the calling thread ->
        (t, prim, u, v) with prim -1 on a miss."""
        t = np.full(len(o), np.inf, np.float32)
        prim = np.full(len(o), -1, np.int32)
        u = np.zeros(len(o), np.float32)
        v = np.zeros(len(o), np.float32)
        reach = far.copy()   # Embree writes each hit's distance into it
        for layer in self.layers:
            r = layer.scene.run(o, d, dists=reach, query="INTERSECT", output=1)
            nearer = np.flatnonzero(r["primID"] >= 0)
            if len(self.layers) > 1:   # later layers only search up to this hit
                reach = np.where(r["primID"] >= 0, r["tfar"], reach).astype(np.float32)
            prim[nearer] = layer.scene_prims(r["primID"][nearer])
            t[nearer], u[nearer], v[nearer] = r["tfar"][nearer], r["u"][nearer], r["v"][nearer]
        return t, prim, u, v

    def _closest_through(self, o, d, far):
        """_closest, passing the surfaces the cutouts make transparent where they are hit."""
        t, prim, u, v = self._closest(o, d, far)
        if self.cutouts is None:
            return t, prim, u, v
        rows = np.arange(len(o))
        step_length = self.cutouts.eps / np.maximum(np.linalg.norm(d, axis=1), 1e-30)
        for _ in range(MAX_TRANSPARENT):
            rows = rows[(prim[rows] >= 0) & self.cutouts.mask[np.maximum(prim[rows], 0)]]
            if len(rows):
                rows = rows[self.cutouts.passes(prim[rows], u[rows], v[rows], t[rows])]
            if not len(rows):
                break
            start = (t[rows] + step_length[rows]).astype(np.float32)
            reach = far[rows] - start
            origin = o[rows] + d[rows] * start[:, None]
            nt, np_, nu, nv = self._closest(origin, d[rows], np.maximum(reach, np.float32(1e-30)))
            found = (np_ >= 0) & (reach > 0)
            t[rows] = np.where(found, nt + start, np.inf)
            prim[rows] = np.where(found, np_, -1)
            u[rows], v[rows] = nu, nv
        return t, prim, u, v

    def occluded(self, origins, directions, tmin=0.0, tmax=np.inf) -> np.ndarray:
        """True where something blocks the segment (tmin, tmax)."""
        n = len(origins)
        blocked = np.zeros(n, bool)
        if n == 0 or not self.layers:
            return blocked
        o, d, far, _ = self._prepare(origins, directions, tmin, tmax)
        valid = far > 0

        def work(a, b):
            blocked[a:b] = (self.occluded_flags(o[a:b], d[a:b], far[a:b]) != -1) & valid[a:b]
        self._run(work, n)
        return blocked

    def occluded_flags(self, origins, directions, lengths):
        """Embree's own answer for segments origins + t directions, t in (0, lengths]:
        (N,) int32, -1 where nothing blocks. Contiguous float32 inputs, lengths > 0 (not
        checked), traced in the calling thread, which holds the GIL for nothing else:
        the gather's workers call this. Not counted in rays_traced (the caller counts
        them in one thread)."""
        if self.cutouts is not None:
            return np.where(self._closest_through(origins, directions, lengths)[1] >= 0, 0, -1).astype(np.int32)
        flags = np.full(len(origins), -1, np.int32)
        for layer in self.layers:
            # Every ray again (selecting the unblocked ones would copy them: slower).
            flags = np.maximum(flags, layer.scene.run(origins, directions, dists=lengths, query="OCCLUDED"))
        return flags

    def occluded_between(self, p, normal_p, q, normal_q, eps):
        """True where something blocks the segment between points p and q, each moved eps
        off its surface along its normal (spawn, to the side facing the other end; a None
        normal: not on a surface, not moved). An offset along the segment instead would
        leave a grazing segment within float error of the surfaces it joins, and they
        would block it (light between a lamp and the ceiling a centimetre above)."""
        start, direction = segments(p, normal_p, q, normal_q, eps)
        return self.occluded(start, direction, 0.0, 1.0)


def segments(p, normal_p, q, normal_q, eps):
    """(start, direction) float64 of occluded_between's segments: start + t direction,
    t in (0, 1]."""
    p, q = np.asarray(p, np.float64), np.asarray(q, np.float64)
    w = q - p
    start = p if normal_p is None else spawn(p, normal_p, w, eps)
    end = q if normal_q is None else spawn(q, normal_q, -w, eps)
    return start, end - start


def spawn(position, normal, directions, eps):
    """Ray origins just off the surface, on the side the directions leave to (along the
    geometric normal where there is one, so grazing rays do not re-hit their own triangle)."""
    # Products column by column: NumPy sums (N,3) along its rows slowly.
    along = normal[:, 0] * directions[:, 0] + normal[:, 1] * directions[:, 1] + normal[:, 2] * directions[:, 2]
    side = np.where(along < 0, -eps, eps)
    return position + normal * side[:, None]
