"""Embree queries vs a brute-force NumPy Moller-Trumbore."""
import numpy as np

from vpl_engine.accel import Accel


def _random_scene(seed, n_tris=150, n_rays=3000):
    rng = np.random.default_rng(seed)
    centers = rng.uniform(-1, 1, (n_tris, 1, 3))
    vertices = (centers + rng.normal(scale=0.25, size=(n_tris, 3, 3))).reshape(-1, 3).astype(np.float32)
    triangles = np.arange(3 * n_tris, dtype=np.int32).reshape(-1, 3)
    origins = rng.uniform(-2, 2, (n_rays, 3))
    targets = rng.uniform(-0.8, 0.8, (n_rays, 3))
    directions = targets - origins
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return vertices, triangles, origins.astype(np.float32), directions.astype(np.float32)


def _brute_force(vertices, triangles, origins, directions):
    """Closest hit per ray (t, prim), float64 Moller-Trumbore over all triangles."""
    v = vertices.astype(np.float64)[triangles]
    o = origins.astype(np.float64)[:, None, :]
    d = directions.astype(np.float64)[:, None, :]
    e1 = (v[:, 1] - v[:, 0])[None]
    e2 = (v[:, 2] - v[:, 0])[None]
    p = np.cross(d, e2)
    det = np.sum(e1 * p, axis=2)
    inv = 1.0 / np.where(np.abs(det) > 1e-14, det, np.nan)
    s = o - v[None, :, 0]
    b1 = np.sum(s * p, axis=2) * inv
    q = np.cross(s, e1)
    b2 = np.sum(d * q, axis=2) * inv
    t = np.sum(e2 * q, axis=2) * inv
    valid = (b1 >= 0) & (b2 >= 0) & (b1 + b2 <= 1) & (t > 0)
    t = np.where(valid, t, np.inf)
    prim = np.argmin(t, axis=1)
    best = t[np.arange(len(t)), prim]
    second = np.partition(t, 1, axis=1)[:, 1] if t.shape[1] > 1 else np.full(len(t), np.inf)
    return best, np.where(np.isfinite(best), prim, -1), second, b1[np.arange(len(t)), prim], b2[np.arange(len(t)), prim]


def test_intersect_matches_brute_force():
    vertices, triangles, origins, directions = _random_scene(0)
    t_ref, prim_ref, second, u_ref, v_ref = _brute_force(vertices, triangles, origins, directions)
    with Accel(vertices, triangles, threads=1) as accel:
        hits = accel.intersect(origins, directions)
    # Rays grazing a triangle edge may go either way in float32: ignore those.
    edge = np.isfinite(t_ref) & ((np.minimum(u_ref, v_ref) < 1e-4) | (1 - u_ref - v_ref < 1e-4))
    missed = ~np.isfinite(t_ref)
    clear = ~edge & (missed | (second - np.where(missed, 0, t_ref) > 1e-4))
    assert clear.mean() > 0.95 and np.isfinite(t_ref).mean() > 0.3
    np.testing.assert_array_equal(hits.prim[clear], prim_ref[clear])
    both = clear & np.isfinite(t_ref)
    np.testing.assert_allclose(hits.t[both], t_ref[both], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(hits.u[both], u_ref[both], atol=1e-4)
    np.testing.assert_allclose(hits.v[both], v_ref[both], atol=1e-4)
    assert np.all(np.isinf(hits.t[hits.prim < 0]))


def test_occluded_agrees_with_intersect():
    vertices, triangles, origins, directions = _random_scene(1)
    rng = np.random.default_rng(5)
    with Accel(vertices, triangles, threads=1) as accel:
        hits = accel.intersect(origins, directions)
        tmax = rng.uniform(0, 4, len(origins)).astype(np.float32)
        blocked = accel.occluded(origins, directions, 0.0, tmax)
        tmin = rng.uniform(0, 1, len(origins)).astype(np.float32)
        late = accel.intersect(origins, directions, tmin)
    ambiguous = np.abs(hits.t - tmax) < 1e-4
    np.testing.assert_array_equal(blocked[~ambiguous], (hits.t < tmax)[~ambiguous])
    # tmin skips hits before it: later hits are at or beyond it.
    assert np.all(late.t[late.prim >= 0] >= tmin[late.prim >= 0] - 1e-5)
    assert np.all(late.t >= hits.t - 1e-5)


def test_one_and_two_threads_identical():
    vertices, triangles, origins, directions = _random_scene(2, n_rays=20000)
    with Accel(vertices, triangles, threads=1) as one, Accel(vertices, triangles, threads=2) as two:
        a, b = one.intersect(origins, directions), two.intersect(origins, directions)
        for name in ("t", "prim", "u", "v"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        np.testing.assert_array_equal(one.occluded(origins, directions, 0.0, 1.5),
                                      two.occluded(origins, directions, 0.0, 1.5))


def test_grazing_segments_between_close_parallel_surfaces_are_visible():
    """A plate 1 mm below a ceiling (as a lamp under it): segments from the ceiling to the
    plate's top, a few metres away, descend 1 mm over metres and nothing blocks them.
    Ends offset along the segment stay within float error of the surfaces and find them
    (all of them here; the test checks that most do); ends offset along the normals
    do not."""
    def quad(z, half, facing_up):
        corners = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]], np.float32)
        return corners, np.array([[0, 1, 2], [0, 2, 3]] if facing_up else [[0, 2, 1], [0, 3, 2]], np.int32)
    ceiling, plate = quad(2.75, 2.75, False), quad(2.749, 0.6, True)
    vertices = np.concatenate([ceiling[0], plate[0]])
    triangles = np.concatenate([ceiling[1], plate[1] + 4])
    rng = np.random.default_rng(3)
    n = 4000
    p = np.column_stack([rng.uniform(-2.7, -1.5, n), rng.uniform(-2.7, 2.7, n), np.full(n, 2.75)])
    q = np.column_stack([rng.uniform(-0.55, 0.55, n), rng.uniform(-0.55, 0.55, n), np.full(n, 2.749)])
    down, up = np.tile([0.0, 0.0, -1.0], (n, 1)), np.tile([0.0, 0.0, 1.0], (n, 1))
    eps = 1e-5 * 2.75 * np.sqrt(3)
    with Accel(vertices, triangles) as accel:
        assert not accel.occluded_between(p, down, q, up, eps).any()
        w = q - p
        d = np.linalg.norm(w, axis=1)
        along = accel.occluded(p, w / d[:, None], eps, d - eps)
    assert along.mean() > 0.5
