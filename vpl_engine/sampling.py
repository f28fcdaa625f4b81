"""Seeded random streams and the warps from [0,1)^2 to directions and shapes.

Streams are derived from (seed, purpose, index) so that every stage and every pass has
its own reproducible numbers regardless of how work is split over threads or chunks.
"""
import numpy as np

# Purposes of the random streams; a new purpose gets a new number here.
STREAM_CAMERA, STREAM_DIRECT, STREAM_LIGHT_PATHS, STREAM_LOCAL, STREAM_DISTRIBUTION, STREAM_PREVIEW, \
    STREAM_VSL, STREAM_LIGHTCUTS, STREAM_GLOSSY, STREAM_INTERLEAVE, STREAM_DELTA_CHAIN = range(11)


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


# Owen-scrambled Sobol' (0,2)-sequences (Burley 2020, "Practical Hash-based Owen
# Scrambling", as Cycles' Sobol-Burley; docs/ALGORITHMS.md 22), in uint32 arithmetic.
_U32 = np.uint32


def _sobol_directions():
    """Direction numbers of Sobol's second dimension: m_0 = 1, m_k = m_(k-1) xor (m_(k-1) << 1)."""
    m = [1]
    for _ in range(31):
        m.append(m[-1] ^ (m[-1] << 1))
    return np.array([(v << (31 - k)) & 0xFFFFFFFF for k, v in enumerate(m)], np.uint32)


_SOBOL_1 = _sobol_directions()


def _reverse_bits(x):
    x = ((x >> _U32(1)) & _U32(0x55555555)) | ((x & _U32(0x55555555)) << _U32(1))
    x = ((x >> _U32(2)) & _U32(0x33333333)) | ((x & _U32(0x33333333)) << _U32(2))
    x = ((x >> _U32(4)) & _U32(0x0F0F0F0F)) | ((x & _U32(0x0F0F0F0F)) << _U32(4))
    x = ((x >> _U32(8)) & _U32(0x00FF00FF)) | ((x & _U32(0x00FF00FF)) << _U32(8))
    return (x >> _U32(16)) | (x << _U32(16))


def _owen_scramble(x, seed):
    """Nested uniform scramble of the bits of x (uint32 arrays, wrapping by design):
    Laine-Karras' permutation on the reversed bits with Burley's constants."""
    x = _reverse_bits(x) + seed
    x ^= x * _U32(0x6C50B47C)
    x ^= x * _U32(0xB82F1E52)
    x ^= x * _U32(0xC7AFE638)
    x ^= x * _U32(0x8D22F6E6)
    return _reverse_bits(x)


def _sobol(index, axis):
    """Axis 0 or 1 of Sobol's (0,2)-sequence at uint32 `index`, as uint32 fractions."""
    if axis == 0:
        return _reverse_bits(index)
    out = np.zeros_like(index)
    for bit in range(int(index.max(initial=0)).bit_length()):
        out ^= _SOBOL_1[bit] * ((index >> _U32(bit)) & _U32(1))
    return out


def pixel_sequence(seed, purpose, pixel_index, sample):
    """pixel_rng's interface, but the dimensions (2k, 2k+1) of the samples 0, 1, 2, ... of
    a pixel are the points of an Owen-scrambled Sobol' (0,2)-sequence, scrambled (the
    sample order shuffled and each axis permuted) per (seed, purpose, pixel, k): every
    number is uniform, while the pixel's first 2^m samples stratify each pair of
    dimensions into 2^m cells of every shape (light positions across a penumbra, BSDF
    directions). Returns dim -> (N,) float64 in [0,1)."""
    stream = np.uint64(((int(seed) * _GOLDEN) ^ (int(purpose) << 56) ^ 0x5851F42D4C957F2D) & _MASK64)
    key = _mix64(_mix64(np.asarray(pixel_index, np.uint64) + stream) + np.uint64(_GOLDEN))
    index = np.full(len(key), int(sample) & 0xFFFFFFFF, np.uint32)

    def draw(dim):
        pair, axis = divmod(int(dim), 2)
        pair_key = _mix64(key + np.uint64(((pair + 1) * _GOLDEN) & _MASK64))
        shuffled = _owen_scramble(index, (pair_key & np.uint64(0xFFFFFFFF)).astype(np.uint32))
        axis_seed = (_mix64(pair_key + np.uint64(axis + 1)) >> np.uint64(32)).astype(np.uint32)
        return _owen_scramble(_sobol(shuffled, axis), axis_seed).astype(np.float64) * (1.0 / (1 << 32))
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
