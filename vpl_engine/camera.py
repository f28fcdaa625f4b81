"""Camera rays from Blender's projection matrix, and the inverse projection.

Pixel coordinates are full-frame: x to the right, y DOWN from the top-left corner, pixel
(i, j) covers [i, i+1) x [j, j+1) so its centre is at +0.5. NDC follow OpenGL, as
Blender's `calc_matrix_camera`: x right, y up, z = -1 on the near plane, +1 on the far.
Clipping is by planes along the view axis, as Cycles does: rays start on the
clip_start plane and end on the clip_end plane. Matrix products are written out
per component (no BLAS) so a pixel's ray never depends on the batch it is in.

Pixel filter (film_offsets), as Cycles' film: every camera sample has weight 1 and its
offset from the pixel centre is drawn from the normalised filter, separably in x and y
(importance sampling through an inverse-CDF table). Cycles evaluates Blackman-Harris
over twice the filter width (film.cpp), so the default width 1.5 spreads a pixel's
samples over +-1.5 px; its box filter is always 1 px wide. The AA samples of a pixel
follow a 2D R2 sequence (Roberts 2018) shifted by one random offset per pixel
(Cranley-Patterson rotation): every sample is uniform, and together they stratify the
pixel, so edges converge about as fast as with Cycles' own stratified patterns.
"""
import functools

import numpy as np

from . import sampling
from .settings import PIXEL_FILTERS

BLACKMAN_HARRIS = (0.35875, 0.48829, 0.14128, 0.01168)
FILTER_TABLE_SIZE = 1 << 16
# R2: the plastic number g, steps 1/g and 1/g^2 per sample.
_PLASTIC = 1.32471795724474602596
R2_STEP = (1.0 / _PLASTIC, 1.0 / _PLASTIC ** 2)


def blackman_harris(x, width):
    """Cycles' Blackman-Harris window over [-width/2, width/2] (peak 1 at 0)."""
    a0, a1, a2, a3 = BLACKMAN_HARRIS
    t = 2.0 * np.pi * (np.asarray(x, np.float64) / width + 0.5)
    inside = np.abs(x) <= 0.5 * width
    return np.where(inside, a0 - a1 * np.cos(t) + a2 * np.cos(2 * t) - a3 * np.cos(3 * t), 0.0)


@functools.lru_cache(maxsize=16)
def _blackman_harris_table(filter_width):
    """The sampled filter's inverse CDF at FILTER_TABLE_SIZE + 1 evenly spaced u (offsets
    in [-filter_width, filter_width]): a lookup per sample, not a search."""
    a0, a1, a2, a3 = BLACKMAN_HARRIS
    # The CDF on a fine grid of offsets, then inverted onto the grid of u.
    offset = np.linspace(-filter_width, filter_width, 16 * FILTER_TABLE_SIZE + 1)
    t = np.linspace(0.0, 1.0, len(offset))
    # The window's integral in closed form, normalised to 1 at t = 1.
    cdf = (a0 * t - a1 * np.sin(2 * np.pi * t) / (2 * np.pi) + a2 * np.sin(4 * np.pi * t) / (4 * np.pi)
           - a3 * np.sin(6 * np.pi * t) / (6 * np.pi)) / a0
    cdf[0], cdf[-1] = 0.0, 1.0
    return np.interp(np.linspace(0.0, 1.0, FILTER_TABLE_SIZE + 1), cdf, offset)


def filter_offsets(u, pixel_filter, filter_width):
    """Uniform numbers u -> sample offsets in pixels from the pixel centre."""
    u = np.asarray(u, np.float64)
    if pixel_filter == "BOX":
        return u - 0.5
    if pixel_filter != "BLACKMAN_HARRIS":
        raise ValueError(f"pixel filter must be one of {PIXEL_FILTERS}, got {pixel_filter!r}")
    table = _blackman_harris_table(float(filter_width))
    x = u * FILTER_TABLE_SIZE
    cell = np.minimum(x.astype(np.int64), FILTER_TABLE_SIZE - 1)
    return table[cell] + (x - cell) * (table[cell + 1] - table[cell])


def film_offsets(seed, full_pixel, sample, pixel_filter, filter_width):
    """Sample positions of AA sample `sample` in full-frame pixels `full_pixel` ->
    (x, y) offsets from each pixel's top-left corner (the centre is at +0.5)."""
    rotation = sampling.pixel_rng(seed, sampling.STREAM_CAMERA, full_pixel, 0)
    u = [np.modf(rotation(dim) + sample * R2_STEP[dim])[0] for dim in (0, 1)]
    return tuple(0.5 + filter_offsets(v, pixel_filter, filter_width) for v in u)


def _apply(m, x, y, z, w=1.0):
    """m (4,4) times the column vectors (x, y, z, w) -> four (N,) arrays."""
    return tuple(m[r, 0] * x + m[r, 1] * y + m[r, 2] * z + m[r, 3] * w for r in range(4))


def camera_rays(camera, pixel_x, pixel_y):
    """Rays through full-frame pixel coordinates -> (origins (N,3), unit directions
    (N,3), tmax (N,)) in world space, float64; origins lie on the near plane and tmax
    reaches the far plane."""
    px = np.asarray(pixel_x, np.float64)
    py = np.asarray(pixel_y, np.float64)
    ndc_x = 2.0 * px / camera.width - 1.0
    ndc_y = 1.0 - 2.0 * py / camera.height
    inverse = np.linalg.inv(camera.projection)
    points = []
    # The near plane and mid-depth, not the far plane: with clip_end / clip_start ~1e8
    # (Blender stores the matrix in float32) the far plane unprojects to infinity.
    for ndc_z in (-1.0, 0.0):
        x, y, z, w = _apply(inverse, ndc_x, ndc_y, ndc_z)
        points.append(np.stack([x / w, y / w, z / w], axis=1))
    d = points[1] - points[0]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    # Move along the line through the frustum to the clip planes z = -clip_start / -clip_end.
    inv_dz = 1.0 / np.minimum(d[:, 2], -1e-300)
    start = (-camera.clip_start - points[0][:, 2]) * inv_dz
    origin_cam = points[0] + d * start[:, None]
    tmax = (camera.clip_start - camera.clip_end) * inv_dz
    m = camera.world_from_camera
    origins = np.stack(_apply(m, origin_cam[:, 0], origin_cam[:, 1], origin_cam[:, 2])[:3], axis=1)
    directions = np.stack(_apply(m, d[:, 0], d[:, 1], d[:, 2], 0.0)[:3], axis=1)
    return origins, directions, tmax


def primary_rays(camera, pixel_x, pixel_y):
    """(origins (N,3), directions (N,3)) through full-frame pixel coordinates."""
    origins, directions, _ = camera_rays(camera, pixel_x, pixel_y)
    return origins, directions


def project(camera, points):
    """World points (N,3) -> (pixel_x, pixel_y, depth along the view axis), full frame."""
    p = np.asarray(points, np.float64)
    m = np.linalg.inv(camera.world_from_camera)
    cx, cy, cz, _ = _apply(m, p[:, 0], p[:, 1], p[:, 2])
    x, y, _, w = _apply(camera.projection, cx, cy, cz)
    pixel_x = (x / w + 1.0) * 0.5 * camera.width
    pixel_y = (1.0 - y / w) * 0.5 * camera.height
    return pixel_x, pixel_y, -cz
