"""Camera rays from Blender's projection matrix, and the inverse projection.

Pixel coordinates are full-frame: x to the right, y DOWN from the top-left corner, pixel
(i, j) covers [i, i+1) x [j, j+1) so its centre is at +0.5. NDC follow OpenGL, as
Blender's `calc_matrix_camera`: x right, y up, z = -1 on the near plane, +1 on the far.
Clipping is by planes along the view axis, as Cycles does: rays start on the
clip_start plane and end on the clip_end plane. Matrix products are written out
per component (no BLAS) so a pixel's ray never depends on the batch it is in.
"""
import numpy as np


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
    for ndc_z in (-1.0, 1.0):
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
