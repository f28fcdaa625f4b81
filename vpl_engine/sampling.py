"""Seeded random streams and the warps from [0,1)^2 to directions and shapes.

Streams are derived from (seed, purpose, index) so that every stage and every pass has
its own reproducible numbers regardless of how work is split over threads or chunks.
"""
import numpy as np

# Purposes of the random streams; a new purpose gets a new number here.
STREAM_CAMERA, STREAM_DIRECT, STREAM_LIGHT_PATHS, STREAM_LOCAL, STREAM_DISTRIBUTION, STREAM_PREVIEW, \
    STREAM_VSL, STREAM_LIGHTCUTS, STREAM_GLOSSY = range(9)


def rng(seed, purpose, *index):
    """An independent numpy Generator for (seed, purpose, index...)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), int(purpose), *map(int, index)])))


_MASK64 = (1 << 64) - 1
_GOLDEN = 0x9E3779B97F4A7C15


def _mix64(x):
    """splitmix64 finaliser on a uint64 array (wraps modulo 2^64 by design)."""
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def pixel_rng(seed, purpose, pixel_index, sample):
    """Per-pixel uniform numbers independent of the render window: a counter-based hash
    of (seed, purpose, pixel, sample, dimension). Returns a function dim -> (N,) float64
    in [0,1), so border renders and tiles see the same numbers as the full frame."""
    # Scalar parts in Python integers: NumPy warns on scalar uint64 overflow.
    stream = np.uint64(((int(seed) * _GOLDEN) ^ (int(purpose) << 56) ^ (int(sample) * 0xD6E8FEB86659FD93)) & _MASK64)
    key = _mix64(_mix64(np.asarray(pixel_index, np.uint64) + stream) + np.uint64(_GOLDEN))

    def draw(dim):
        x = _mix64(key + np.uint64(((dim + 1) * _GOLDEN) & _MASK64))
        return (x >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))
    return draw


def orthonormal_basis(n):
    """Tangent frames (t, b) for unit normals n (N,3) (Duff et al. 2017)."""
    sign = np.where(n[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t = np.stack([1.0 + sign * n[:, 0] ** 2 * a, sign * b, -sign * n[:, 0]], axis=1)
    bt = np.stack([b, sign + n[:, 1] ** 2 * a, -n[:, 1]], axis=1)
    return t, bt


def to_world(local, n):
    t, b = orthonormal_basis(n)
    return local[:, 0:1] * t + local[:, 1:2] * b + local[:, 2:3] * n


def to_local(v, n):
    t, b = orthonormal_basis(n)
    return np.stack([np.sum(v * t, 1), np.sum(v * b, 1), np.sum(v * n, 1)], axis=1)


def cosine_hemisphere(u1, u2):
    """Local directions with pdf cos(theta)/pi."""
    r = np.sqrt(u1)
    phi = 2 * np.pi * u2
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0.0, 1 - u1))], axis=1)


def uniform_sphere(u1, u2):
    z = 1 - 2 * u1
    r = np.sqrt(np.maximum(0.0, 1 - z * z))
    phi = 2 * np.pi * u2
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def uniform_cone(u1, u2, cos_max):
    """Local directions around +z within cos_max, pdf 1/(2 pi (1 - cos_max))."""
    z = 1 - u1 * (1 - cos_max)
    r = np.sqrt(np.maximum(0.0, 1 - z * z))
    phi = 2 * np.pi * u2
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def concentric_disk(u1, u2):
    """Points on the unit disk, uniform in area (Shirley-Chiu)."""
    a = 2 * u1 - 1
    b = 2 * u2 - 1
    use_a = np.abs(a) > np.abs(b)
    r = np.where(use_a, a, b)
    safe_a = np.where(a == 0, 1e-30, a)
    safe_b = np.where(b == 0, 1e-30, b)
    phi = np.where(use_a, (np.pi / 4) * (b / safe_a), np.pi / 2 - (np.pi / 4) * (a / safe_b))
    zero = (a == 0) & (b == 0)
    return np.stack([np.where(zero, 0, r * np.cos(phi)), np.where(zero, 0, r * np.sin(phi))], axis=1)


def uniform_triangle(u1, u2):
    """Barycentrics (b0, b1, b2) uniform over a triangle."""
    s = np.sqrt(u1)
    b0 = 1 - s
    b1 = u2 * s
    return np.stack([b0, b1, 1 - b0 - b1], axis=1)


def power_heuristic(pdf_a, pdf_b):
    a2 = pdf_a * pdf_a
    return a2 / np.maximum(a2 + pdf_b * pdf_b, 1e-300)
