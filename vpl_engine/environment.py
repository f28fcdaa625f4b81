"""The world as a lat-long radiance map, importance-sampled (docs/ALGORITHMS.md 12).

Layout: Cycles' equirectangular one (camera/projection.h direction_to_equirectangular),
rows top-down. A unit direction (x, y, z) is at u = 0.5 - atan2(y, x) / (2 pi) across
the W columns (u = 0 looks along -X, 0.25 along +Y, 0.5 along +X) and at
theta = acos(z) down the H rows (row 0 holds the zenith). The map is piecewise constant:
a direction sees the radiance of the pixel it falls in, the same function the sampling
below is proportional to, so a map's NEE weight L / pdf is constant inside the pixels
of one luminance.

Sampling picks a pixel with probability proportional to its mean RGB radiance times its
solid angle (a marginal CDF over rows, a conditional one over the columns of a row),
then a direction uniform in the pixel's solid angle (phi uniform, cos(theta) uniform
between the pixel's edges), so pdf(w) = P(pixel) / solid_angle(pixel).
"""
import numpy as np


def _mean(c):
    return np.mean(c, axis=-1)


class Environment:
    """radiance (H, W, 3): what every ray but the camera's sees where it leaves the scene;
    camera_radiance (H, W, 3) or None: what camera rays see there (a world that tells
    camera rays apart by Light Path "Is Camera Ray"; None: the same map)."""

    def __init__(self, radiance, camera_radiance=None):
        self.radiance = np.ascontiguousarray(radiance, np.float64)
        self.camera_radiance = None if camera_radiance is None else np.ascontiguousarray(camera_radiance, np.float64)
        h, w = self.radiance.shape[:2]
        self.height, self.width = h, w
        # Pixel edges: cos(theta) of each row's upper and lower edge, the phi step.
        self.cos_edges = np.cos(np.pi * np.arange(h + 1) / h)
        row_solid_angle = (2 * np.pi / w) * (self.cos_edges[:-1] - self.cos_edges[1:])
        self.solid_angle = np.broadcast_to(row_solid_angle[:, None], (h, w))
        # A map with non-finite pixels is only built to be cleaned (scene.Scene): quietly.
        with np.errstate(invalid="ignore", over="ignore"):
            weight = np.maximum(_mean(self.radiance), 0.0) * self.solid_angle
            self.integral = np.einsum("hwc,hw->c", self.radiance, self.solid_angle)   # int L dw, (3,)
            row_weight = weight.sum(axis=1)
            total = row_weight.sum()
            self.is_black = not total > 0
            self.is_constant = bool(np.all(self.radiance == self.radiance[0, 0]))
            self.row_pmf = row_weight / total if total > 0 else np.full(h, 1.0 / h)
            self.row_cdf = np.cumsum(self.row_pmf)
            col_pmf = np.where(row_weight[:, None] > 0, weight / np.where(row_weight > 0, row_weight, 1.0)[:, None],
                               1.0 / w)
            self.col_cdf = np.cumsum(col_pmf, axis=1)
            self.pixel_pdf = self.row_pmf[:, None] * col_pmf / self.solid_angle   # solid-angle pdf in each pixel

    @classmethod
    def constant(cls, color):
        return cls(np.asarray(color, np.float64).reshape(1, 1, 3))

    def same_as(self, other):
        """Whether `other` renders exactly like this world."""
        if other is self:
            return True
        pairs = ((self.radiance, other.radiance), (self.camera_radiance, other.camera_radiance))
        return all(a is b or (a is not None and b is not None and np.array_equal(a, b)) for a, b in pairs)

    @property
    def mean(self):
        """Solid-angle mean radiance (3,)."""
        return self.integral / (4 * np.pi)

    def pixel_of(self, directions):
        """(row, column) of unit directions (N,3)."""
        return _pixel_of(directions, self.height, self.width)

    def lookup(self, directions, camera=False):
        """Radiance (N,3) arriving from unit directions (N,3), as camera rays see it
        (camera=True) or as every other ray does."""
        image = self.camera_radiance if camera and self.camera_radiance is not None else self.radiance
        row, col = _pixel_of(directions, *image.shape[:2])
        return image[row, col]

    def pdf(self, directions):
        """Solid-angle pdf (N,) of sample() at unit directions."""
        row, col = self.pixel_of(directions)
        return self.pixel_pdf[row, col]

    def sample(self, u1, u2):
        """Unit directions (N,3) from uniform numbers (N,): u1 picks the row, u2 the
        column, and where each falls inside its row's / column's CDF step places the
        direction inside the pixel (pbrt's piecewise-constant 2D distribution); and their
        solid-angle pdf (N,)."""
        h, w = self.height, self.width
        u1, u2 = np.asarray(u1, np.float64), np.asarray(u2, np.float64)
        row = np.minimum(np.searchsorted(self.row_cdf, u1 * self.row_cdf[-1], side="right"), h - 1)
        row_start = np.where(row > 0, self.row_cdf[np.maximum(row - 1, 0)], 0.0)
        v1 = np.clip((u1 * self.row_cdf[-1] - row_start) / np.maximum(self.row_pmf[row], 1e-300), 0.0, 1.0)
        col = np.minimum(_search_rows(self.col_cdf, row, u2), w - 1)
        cdf_row = self.col_cdf[row]
        col_end = cdf_row[np.arange(len(row)), col] / cdf_row[:, -1]
        col_start = np.where(col > 0, cdf_row[np.arange(len(row)), np.maximum(col - 1, 0)] / cdf_row[:, -1], 0.0)
        v2 = np.clip((u2 - col_start) / np.maximum(col_end - col_start, 1e-300), 0.0, 1.0)
        cos_theta = self.cos_edges[row] + v1 * (self.cos_edges[row + 1] - self.cos_edges[row])
        phi = (0.5 - (col + v2) / w) * 2 * np.pi
        sin_theta = np.sqrt(np.maximum(0.0, 1 - cos_theta * cos_theta))
        d = np.stack([sin_theta * np.cos(phi), sin_theta * np.sin(phi), cos_theta], axis=1)
        return d, self.pixel_pdf[row, col]


def pixel_directions(height, width):
    """Unit directions (height * width, 3) at the pixel centres of a map of this layout,
    row-major (where a map's pixels are evaluated)."""
    theta = (np.arange(height) + 0.5) / height * np.pi
    phi = (0.5 - (np.arange(width) + 0.5) / width) * 2 * np.pi
    st = np.sin(theta)[:, None]
    d = np.stack([st * np.cos(phi)[None, :], st * np.sin(phi)[None, :], np.cos(theta)[:, None] * np.ones(width)],
                 axis=-1)
    return d.reshape(-1, 3)


def _pixel_of(directions, height, width):
    d = np.asarray(directions, np.float64)
    u = 0.5 - np.arctan2(d[:, 1], d[:, 0]) / (2 * np.pi)
    theta = np.arccos(np.clip(d[:, 2], -1.0, 1.0))
    col = np.minimum((u * width).astype(np.int64), width - 1)
    row = np.minimum((theta / np.pi * height).astype(np.int64), height - 1)
    return row, col


def _search_rows(cdf, rows, values):
    """searchsorted(cdf[rows[i]] / cdf[rows[i], -1], values[i], 'right') for values in
    [0, 1), batched: each row's normalised CDF (0 to 1) is offset by twice its index, so
    one search over the flattened table finds them all."""
    h, w = cdf.shape
    offset = np.arange(h, dtype=np.float64)[:, None] * 2.0
    flat = (cdf / np.maximum(cdf[:, -1:], 1e-300) + offset).ravel()
    target = values + offset[rows, 0]
    return np.searchsorted(flat, target, side="right") - rows * w
