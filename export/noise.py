"""Cycles' Noise, Voronoi and Wave Textures in NumPy (kernel/svm/noise.h, fractal_noise.h,
noisetex.h, voronoi.h, wave.h; the hashes of util/hash.h): 3D Perlin gradient noise, fractal
Brownian motion over `detail` octaves (a fractional last one blended in), distortion and
the colour output's offset copies; 3D F1 Voronoi cells with their fractal octaves; wave
bands and rings with their profiles and noise distortion; bit
for bit the same lattice hashes (Jenkins' lookup3 and PCG, on uint32)."""
import numpy as np

_U32 = np.uint32


def _rot(x, k):
    return (x << _U32(k)) | (x >> _U32(32 - k))


# lookup3's final mix: (target, source, rotation) of each step target ^= source,
# target -= rot(source, rotation), over the state (a, b, c) = indices (0, 1, 2).
_FINAL_STEPS = ((2, 1, 14), (0, 2, 11), (1, 0, 25), (2, 1, 16), (0, 2, 4), (1, 0, 14), (2, 1, 24))


def _final(a, b, c):
    state = [a, b, c]
    for target, source, rotation in _FINAL_STEPS:
        state[target] ^= state[source]
        state[target] -= _rot(state[source], rotation)
    return state[2]


def _hash(*keys):
    """hash_uint, hash_uint2, hash_uint3 of uint32 arrays."""
    start = _U32((0xDEADBEEF + (len(keys) << 2) + 13) & 0xFFFFFFFF)
    shape = np.broadcast(*keys).shape
    a, b, c = (np.full(shape, start, np.uint32) for _ in range(3))
    with np.errstate(over="ignore"):
        for target, key in zip((a, b, c), keys):
            target += key
        return _final(a, b, c)


def _hash_float2_to_float(x, y):
    bits = [np.asarray(v, np.float32).view(np.uint32) for v in (x, y)]
    return _hash(*bits).astype(np.float64) * (1.0 / 0xFFFFFFFF)


def _offset3(seed):
    """random_float3_offset: three offsets in [100, 200] from a float seed."""
    return np.array([100.0 + _hash_float2_to_float(np.float32(seed), np.float32(i)) * 100.0 for i in range(3)])


def _fade(t):
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


def _grad3(h, x, y, z):
    h = h & _U32(15)
    u = np.where(h < 8, x, y)
    vt = np.where((h == 12) | (h == 14), x, z)
    v = np.where(h < 4, y, vt)
    return np.where(h & _U32(1), -u, u) + np.where(h & _U32(2), -v, v)


def _perlin3(p):
    cell = np.floor(p)
    f = p - cell
    i = cell.astype(np.int64).astype(np.uint32)   # two's complement, as Cycles' int -> uint
    fx, fy, fz = f[:, 0], f[:, 1], f[:, 2]
    X, Y, Z = i[:, 0], i[:, 1], i[:, 2]
    one = _U32(1)
    corners = {}
    with np.errstate(over="ignore"):
        for dz in (0, 1):
            for dy in (0, 1):
                for dx in (0, 1):
                    corners[dx, dy, dz] = _grad3(_hash(X + one * dx, Y + one * dy, Z + one * dz),
                                                 fx - dx, fy - dy, fz - dz)
    u, v, w = _fade(fx), _fade(fy), _fade(fz)

    def lerp(a, b, t):
        return (1 - t) * a + t * b

    x00 = lerp(corners[0, 0, 0], corners[1, 0, 0], u)
    x10 = lerp(corners[0, 1, 0], corners[1, 1, 0], u)
    x01 = lerp(corners[0, 0, 1], corners[1, 0, 1], u)
    x11 = lerp(corners[0, 1, 1], corners[1, 1, 1], u)
    return lerp(lerp(x00, x10, v), lerp(x01, x11, v), w)


def snoise3(p):
    """Signed noise in about [-1, 1] at points p (N,3) (Cycles' snoise_3d)."""
    p = np.asarray(p, np.float64)
    correction = 0.5 * (np.abs(p) >= 1000000.0)
    p = np.fmod(p, 100000.0) + correction
    return 0.9820 * _perlin3(p)


def fbm(p, detail, roughness, lacunarity, normalize):
    """noise_fbm of points p (N,3), per-point parameters (N,) but for `normalize`."""
    detail = np.clip(detail, 0.0, 15.0)
    roughness = np.maximum(roughness, 0.0)
    octaves = int(np.floor(detail.max())) if len(detail) else 0
    scale = np.ones(len(p))
    amp = np.ones(len(p))
    maxamp = np.zeros(len(p))
    total = np.zeros(len(p))
    whole = np.floor(detail)
    for octave in range(octaves + 1):
        active = octave <= whole
        t = snoise3(scale[:, None] * p)
        total = np.where(active, total + t * amp, total)
        maxamp = np.where(active, maxamp + amp, maxamp)
        amp = np.where(active, amp * roughness, amp)
        scale = np.where(active, scale * lacunarity, scale)
    remainder = detail - whole
    t = snoise3(scale[:, None] * p)
    total2 = total + t * amp
    if normalize:
        base = 0.5 * total / maxamp + 0.5
        return np.where(remainder != 0, (1 - remainder) * base + remainder * (0.5 * total2 / (maxamp + amp) + 0.5),
                        base)
    return np.where(remainder != 0, (1 - remainder) * total + remainder * total2, total)


def noise_texture(p, scale, detail, roughness, lacunarity, distortion, normalize):
    """(value (N,), colour (N,3)) of a 3D FBM Noise Texture at points p (N,3)."""
    p = np.asarray(p, np.float64) * scale[:, None]
    if np.any(distortion != 0):
        offsets = [snoise3(p + _offset3(k)) for k in range(3)]
        p = p + np.stack(offsets, axis=1) * distortion[:, None]
    value = fbm(p, detail, roughness, lacunarity, normalize)
    color = np.stack([value] + [fbm(p + _offset3(k), detail, roughness, lacunarity, normalize) for k in (3, 4)],
                     axis=1)
    return value, color


def _pcg3d(cells):
    """Cycles' hash_pcg3d_i of int cells (N,3) -> uint32 (N,3) in [0, 2^31)."""
    v = cells.astype(np.int64).astype(np.uint32)
    with np.errstate(over="ignore"):
        v = v * _U32(1664525) + _U32(1013904223)
        x, y, z = v[:, 0].copy(), v[:, 1].copy(), v[:, 2].copy()
        x += y * z
        y += z * x
        z += x * y
        x, y, z = (c ^ (c.view(np.int32) >> 16).view(np.uint32) for c in (x, y, z))
        x += y * z
        y += z * x
        z += x * y
    return np.stack([x, y, z], axis=1) & _U32(0x7FFFFFFF)


def _cell_random(cells):
    """hash_int3_to_float3: (N,3) in [0, 1]."""
    return _pcg3d(cells).astype(np.float64) * (1.0 / 0x7FFFFFFF)


VORONOI_METRICS = {
    "EUCLIDEAN": (lambda d: np.sum(d * d, axis=1), lambda d: np.sqrt(np.sum(d * d, axis=1))),
    "MANHATTAN": (lambda d: np.sum(np.abs(d), axis=1),) * 2,
    "CHEBYCHEV": (lambda d: np.max(np.abs(d), axis=1),) * 2,
}


def _voronoi_f1(coord, randomness, metric):
    """One octave of voronoi_f1: (distance (N,), colour (N,3))."""
    bound, distance = VORONOI_METRICS[metric]
    cell = np.floor(coord)
    local = coord - cell
    best = np.full(len(coord), np.inf)
    target = np.zeros_like(coord)
    target_offset = np.zeros_like(coord)
    for k in (-1, 0, 1):
        for j in (-1, 0, 1):
            for i in (-1, 0, 1):
                offset = np.array([i, j, k], np.float64)
                point = offset + _cell_random(cell + offset) * randomness[:, None]
                d = bound(point - local)
                nearer = d < best
                best = np.where(nearer, d, best)
                target = np.where(nearer[:, None], point, target)
                target_offset = np.where(nearer[:, None], offset, target_offset)
    return distance(target - local), _cell_random(cell + target_offset)


def voronoi_texture(p, scale, detail, roughness, lacunarity, randomness, metric, normalize):
    """(distance (N,), colour (N,3)) of a 3D F1 Voronoi Texture (fractal_voronoi_x_fx)
    at points p (N,3)."""
    detail = np.clip(detail, 0.0, 15.0)
    roughness = np.clip(roughness, 0.0, 1.0)
    randomness = np.clip(randomness, 0.0, 1.0)
    coord = np.asarray(p, np.float64) * scale[:, None]
    n = len(coord)
    max_distance = VORONOI_METRICS[metric][1](np.broadcast_to(0.5 + 0.5 * randomness[:, None], (n, 3)))
    single = (detail == 0) | (roughness == 0)
    amplitude, max_amplitude, octave_scale = np.ones(n), np.zeros(n), np.ones(n)
    dist, color = np.zeros(n), np.zeros((n, 3))
    remainder = detail - np.floor(detail)
    for octave in range(int(np.ceil(detail.max())) + 1 if n else 1):
        d, c = _voronoi_f1(coord * octave_scale[:, None], randomness, metric)
        first = single & (octave == 0)
        whole = ~single & (octave <= detail)
        part = ~single & (octave > detail) & (octave <= np.ceil(detail)) & (remainder != 0)
        a = amplitude[:, None]
        dist = np.where(first, d, np.where(whole, dist + d * amplitude,
                        np.where(part, dist + remainder * d * amplitude, dist)))
        color = np.where(first[:, None], c, np.where(whole[:, None], color + c * a,
                         np.where(part[:, None], color + remainder[:, None] * c * a, color)))
        max_amplitude = np.where(first, 1.0, np.where(whole, max_amplitude + amplitude,
                                 np.where(part, max_amplitude + remainder * amplitude, max_amplitude)))
        octave_scale = np.where(whole, octave_scale * lacunarity, octave_scale)
        amplitude = np.where(whole, amplitude * roughness, amplitude)
    if normalize:
        dist = dist / (max_amplitude * max_distance)
        color = color / max_amplitude[:, None]
    return dist, color


_WAVE_BANDS = {"X": [20.0, 0.0, 0.0], "Y": [0.0, 20.0, 0.0], "Z": [0.0, 0.0, 20.0], "DIAGONAL": [10.0, 10.0, 10.0]}
_WAVE_RINGS = {"X": [0.0, 1.0, 1.0], "Y": [1.0, 0.0, 1.0], "Z": [1.0, 1.0, 0.0], "SPHERICAL": [1.0, 1.0, 1.0]}


def wave_texture(p, kind, bands, rings, profile, distortion, detail, detail_scale, detail_roughness, phase):
    """Cycles' svm_wave at points p (N,3) (already scaled), per-point parameters (N,)."""
    p = (np.asarray(p, np.float64) + 0.000001) * 0.999999
    if kind == "BANDS":
        n = p @ np.array(_WAVE_BANDS[bands])
    else:
        n = np.linalg.norm(p * np.array(_WAVE_RINGS[rings]), axis=1) * 20.0
    n = n + phase
    if np.any(distortion != 0):
        noise = fbm(p * detail_scale[:, None], detail, detail_roughness, np.full(len(p), 2.0), True)
        n = n + distortion * (noise * 2.0 - 1.0)
    if profile == "SIN":
        return 0.5 + 0.5 * np.sin(n - np.pi / 2)
    n = n / (2 * np.pi)
    if profile == "SAW":
        return n - np.floor(n)
    return np.abs(n - np.floor(n + 0.5)) * 2.0
