"""Alpha: where rays pass through surfaces (docs/ALGORITHMS.md 13).

A material's `alpha` (constant) or `alpha_texture` (a texture's alpha channel through
the UVs, which replaces the constant, as a Principled BSDF's Alpha input linked to an
Image Texture's Alpha output) is the probability that a ray stops at a hit; otherwise
it passes straight through. Principled's Alpha is a mix of the surface with a
Transparent BSDF, so stopping with probability alpha and then taking the whole surface
is an unbiased estimate of it, for camera rays, light paths and shadow rays alike
(Cycles' own stochastic transparency, and in expectation its transparent shadows).

The decision is a hash of the hit (triangle, distance, barycentrics): the same ray
decides the same way in any thread and any chunk, so renders stay bit-identical.
"""
import numpy as np

from .bsdf import _sample_texture
from .sampling import _mix64
from .surface import ray_offset

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def _cut_materials(materials):
    """(M,) bool: the materials that may let rays through."""
    return (materials.alpha < 1) | (materials.alpha_texture >= 0)


class Cutouts:
    """mask (T,) bool: the triangles whose material may let rays through; eps: how far
    past a transparent hit a ray goes on."""

    def __init__(self, scene):
        m = scene.materials
        self.materials = m
        self.triangle_material = scene.triangle_material
        self.corner_uvs = scene.corner_uvs
        self.mask = _cut_materials(m)[scene.triangle_material]
        self.eps = ray_offset(scene.radius)

    @classmethod
    def of(cls, scene):
        """The scene's Cutouts, or None when every surface is opaque."""
        return cls(scene) if np.any(_cut_materials(scene.materials)) else None

    def alpha(self, prim, b1, b2):
        """Alpha (N,) at hits on triangles `prim` with barycentrics (b1, b2)."""
        material = self.triangle_material[prim]
        alpha = self.materials.alpha[material].astype(np.float64)
        texture = self.materials.alpha_texture[material]
        for index in np.unique(texture[texture >= 0]):
            rows = np.flatnonzero(texture == index)
            cuv = self.corner_uvs[prim[rows]].astype(np.float64)
            w1, w2 = b1[rows, None].astype(np.float64), b2[rows, None].astype(np.float64)
            uv = (1 - w1 - w2) * cuv[:, 0] + w1 * cuv[:, 1] + w2 * cuv[:, 2]
            alpha[rows] = np.clip(_sample_texture(self.materials.textures[index], uv)[:, 0], 0.0, 1.0)
        return alpha

    def passes(self, prim, b1, b2, t):
        """Whether rays hitting triangles `prim` at (b1, b2), distance t go through."""
        key = (prim.astype(np.uint64) * _GOLDEN) ^ np.ascontiguousarray(t, np.float32).view(np.uint32).astype(np.uint64)
        key = _mix64(key ^ (np.ascontiguousarray(b1, np.float32).view(np.uint32).astype(np.uint64) << np.uint64(32)))
        key = _mix64(key ^ np.ascontiguousarray(b2, np.float32).view(np.uint32).astype(np.uint64))
        u = (key >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))
        return u >= self.alpha(prim, b1, b2)
