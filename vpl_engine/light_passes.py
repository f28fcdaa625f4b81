"""Cycles' Diffuse, Glossy and Transmission Direct, Indirect and Color passes
(kernel/film/light_passes.h, film/data_passes.h, film/read.h; docs/ALGORITHMS.md 17).

Cycles splits each path's light by the closures of its first scattering vertex: diffuse
(Lambert, Oren-Nayar, translucent, sheen, subsurface), glossy (the GGX lobes and the
reflection of glass) and transmission (the refraction of glass), in proportion to their
shares of the BSDF value in the sampled or lit direction. Light arriving there from an
emitter (a light sample, or a BSDF sample hitting an emitter or the world) is Direct, the
rest Indirect. A mirror or smooth glass is that first vertex too: what it shows of an
emitter is Direct of its category, everything lighting the surfaces seen in it Indirect.
Color is the albedo of each category's closures at the camera's first hit, averaged over
the samples; Direct and Indirect are divided by it, so that

    Combined = sum over categories (Direct + Indirect) Color + Emission + Environment.

Here the categories are this engine's lobes (bsdf.py): the Lambert lobe (the exporter
folds sheen, subsurface and translucency into it) is diffuse, the GGX lobe (mirrors
included) glossy, the glass lobe glossy where it reflects and transmission where it
refracts. Each estimator splits its own estimate at the camera's points (lobe_split, or
the gather's sums per receiver colour), so the split sums to the unsplit estimate, and
points behind a delta bounce give all their light to the Indirect of that bounce's
category (SurfacePoints.delta_lobe). Nothing of this runs unless one of these passes is
asked for.
"""
from dataclasses import dataclass, replace

import numpy as np

from . import bsdf, ggx_albedo
from .passes import LIGHT_CATEGORIES, LIGHT_KINDS, LIGHT_PASSES

DIFFUSE, GLOSSY, TRANSMISSION = range(3)
# SurfacePoints.delta_lobe of the camera's primary hits: no delta bounce before them.
NO_DELTA = -1
# Bytes per pixel of the light passes, however many are asked for: the LightFilm's
# float64 sums (the direct stage's 2 x 3 x 3, the global, local and Color 3 x 3 each),
# the LightSplit normalised from them and, over automatic rounds, LightRounds' sums.
FILM_BYTES_PER_PIXEL = 3 * (18 + 3 * 9) * 8
# Render's passes carry the LightSplit behind the light passes under this key, for auto.py
# to combine rounds before dividing by the colours.
SPLIT_KEY = "light split"


def wanted(names):
    """The light passes among the pass names `names`."""
    return tuple(name for name in names if name in LIGHT_PASSES)


def without_lobes(params, diffuse=False, glossy=False, glass=False):
    """params with the lobes named dropped (their weights zeroed)."""
    zero3 = np.zeros_like(params.diffuse)
    changes = {}
    if diffuse:
        changes["diffuse"] = zero3
    if glossy:
        changes.update(spec_tint=zero3, spec_dielectric=zero3, spec_f82=zero3)
    if glass:
        changes["transmission"] = np.zeros_like(params.transmission)
    return replace(params, **changes)


def _ratio(num, den):
    return np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)


def lobe_split(params, n, wo, wi, value, adjoint=False, sampled=False, bump=None):
    """(N,...,3,3) `value` (N,...,3), light that reached wo through the non-delta BSDF
    value f(wo, wi) (bsdf.evaluate's arguments), split into DIFFUSE, GLOSSY, TRANSMISSION
    by each category's share of f per channel; glossy takes the rest, so the split sums to
    `value` to float rounding. Axes between the first and the last (light groups) are
    split alike. Only BSDFs with lobes of more than one kind are evaluated."""
    value = np.asarray(value, np.float64)
    out = np.zeros((len(value), 3) + value.shape[1:])     # category second, moved last but one below
    diffuse = bsdf.any_positive(params.diffuse)
    glossy = bsdf.any_positive(params.spec_tint) | bsdf.any_positive(params.spec_dielectric)
    glass = params.transmission > 0
    refracted = np.sum(np.asarray(n) * np.asarray(wi), axis=1) < 0
    # One kind of lobe: all of the light is its (glass: by the side wi leaves on).
    alone = np.where(glass, np.where(refracted, TRANSMISSION, GLOSSY), np.where(glossy, GLOSSY, DIFFUSE))
    out[np.arange(len(value)), alone] = value
    rows = np.flatnonzero(diffuse.astype(int) + glossy + glass > 1)
    if len(rows):
        p, n, wo, wi = params.take(rows), n[rows], wo[rows], wi[rows]
        sampled = sampled if np.ndim(sampled) == 0 else np.asarray(sampled)[rows]
        bump = None if bump is None else (bump[0][rows], bump[1][rows])
        f = bsdf.evaluate(p, n, wo, wi, adjoint, sampled, bump)
        f_diffuse = bsdf.evaluate(without_lobes(p, glossy=True, glass=True), n, wo, wi, adjoint, sampled, bump)
        f_glass = bsdf.evaluate(without_lobes(p, diffuse=True, glossy=True), n, wo, wi, adjoint, sampled, bump)

        def per_row(a):     # (M,3) -> broadcast over value's middle axes
            return a.reshape((len(rows),) + (1,) * (value.ndim - 2) + (3,))
        v = value[rows]
        by_diffuse = v * per_row(_ratio(f_diffuse, f))
        by_refraction = v * per_row(np.where(refracted[rows, None], _ratio(f_glass, f), 0.0))
        out[rows] = 0.0
        out[rows, DIFFUSE] = by_diffuse
        out[rows, TRANSMISSION] = by_refraction
        out[rows, GLOSSY] = v - by_diffuse - by_refraction
    return np.moveaxis(out, 1, -2)


def colours(params, n, wo):
    """(N,3,3) Cycles' Diffuse, Glossy and Transmission Color of the BSDFs at wo (n on
    wo's side): the closures' albedo estimates (bsdf_albedo). The diffuse under its
    specular layer; the GGX lobe's Fresnel averaged over the lobe (mix(f0, f90, s) of
    ggx_albedo's tables, F82-tint's b left out as Cycles does) without the multiscatter
    factor; the glass lobe's reflection likewise (mix(F0, 1, s) where the IOR is above 1,
    else the Fresnel at wo) and its refraction (1 - F(wo)) times its tint."""
    n, wo = np.asarray(n, np.float64), np.asarray(wo, np.float64)
    cos = np.clip(np.sum(n * wo, axis=1), 0.0, 1.0)
    out = np.zeros((len(cos), 3, 3))
    out[:, DIFFUSE] = params.diffuse * bsdf.layer(params, cos)[:, None]
    roughness = np.sqrt(np.maximum(params.alpha.astype(np.float64), bsdf.ALPHA_DELTA))
    glossy = np.flatnonzero(bsdf.any_positive(params.spec_tint) | bsdf.any_positive(params.spec_dielectric))
    if len(glossy):
        r, mu = roughness[glossy], cos[glossy]
        x5, _ = ggx_albedo.edge_albedo(r, mu)
        _, _, s = ggx_albedo.reflection_albedo(r, mu, params.spec_ior[glossy].astype(np.float64))
        f0 = params.spec_f0[glossy].astype(np.float64)
        out[glossy, GLOSSY] = np.maximum(
            params.spec_tint[glossy] * (f0 + (1.0 - f0) * x5[:, None])
            + params.spec_dielectric[glossy] * (s - x5)[:, None], 0.0)
    glass = np.flatnonzero(params.transmission > 0)
    if len(glass):
        eta, mu = params.ior[glass].astype(np.float64), cos[glass]
        fresnel, _ = bsdf.fresnel_dielectric(mu, eta)
        _, _, s = ggx_albedo.reflection_albedo(roughness[glass], mu, eta)
        f0 = np.square((eta - 1.0) / (eta + 1.0))
        reflected = np.where(eta > 1.0, f0 + (1.0 - f0) * s, fresnel)
        weight = params.transmission[glass].astype(np.float64)
        out[glass, GLOSSY] += (weight * reflected)[:, None]
        out[glass, TRANSMISSION] = (weight * (1.0 - fresnel))[:, None] * params.transmission_tint[glass]
    return out


def delta_category(normal, wi):
    """The category of delta bounces from unit shading normals `normal` to `wi`:
    GLOSSY where they reflect, TRANSMISSION where they refract."""
    return np.where(np.sum(normal * wi, axis=1) > 0, GLOSSY, TRANSMISSION).astype(np.int8)


def behind_delta(points, split):
    """`split` (N,3,3) of SurfacePoints `points` with the light of the points reached
    through a delta bounce moved into that bounce's category (all of it, per channel)."""
    lobe = points.delta_lobe
    rows = np.flatnonzero(lobe != NO_DELTA)
    if len(rows) == 0:
        return split
    split = split.copy()
    total = split[rows].sum(axis=1)
    split[rows] = 0.0
    split[rows, lobe[rows]] = total
    return split


def add_rows(target, index, values):
    """target[index] += values (M, ...), summed per index in array order (deterministic),
    per entry of target's rows (RGB, or split by light group and / or lobe category).
    `target` must be reshapeable to (rows, entries) without a copy (contiguous rows)."""
    flat = target.reshape(len(target), -1)
    values = values.reshape(len(values), flat.shape[1])
    for c in range(flat.shape[1]):
        flat[:, c] += np.bincount(index, weights=values[:, c], minlength=len(flat))


def safe_divide_even_color(a, b):
    """Cycles' a / b per channel (util/color.h): where a channel of b is 0, the mean of
    the quotients of the others (0 where all are)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    nonzero = b != 0
    q = np.where(nonzero, a / np.where(nonzero, b, 1.0), 0.0)
    count = nonzero.sum(axis=-1, keepdims=True)
    even = q.sum(axis=-1, keepdims=True) / np.maximum(count, 1)
    return np.where(nonzero, q, even)


@dataclass
class LightSplit:
    """The light passes of a window of P pixels before the division by the colours, each
    stage normalised as its VPL pass: direct (P,2,3,3) the direct stage's light ([Direct,
    Indirect], category, RGB), glob and local (P,3,3) Indirect light of the global and
    local components, colour (P,3,3) the Colors averaged over the samples."""
    direct: np.ndarray
    glob: np.ndarray
    local: np.ndarray
    colour: np.ndarray

    def images(self, names, height, width):
        """{name: float32 (height, width, 3)} of the light passes `names`."""
        out = {}
        for c, category in enumerate(LIGHT_CATEGORIES):
            colour = self.colour[:, c]
            light = {"Direct": self.direct[:, 0, c], "Indirect": self.direct[:, 1, c] + self.glob[:, c] + self.local[:, c]}
            for kind in LIGHT_KINDS:
                name = f"{category} {kind}"
                if name in names:
                    value = colour if kind == "Color" else safe_divide_even_color(light[kind], colour)
                    out[name] = value.astype(np.float32).reshape(height, width, 3)
        return out


class LightRounds:
    """LightSplits of automatic rounds combined as auto.py combines the VPL passes: each
    stage's mean weighted by the units it ran (AA samples, light paths, local batches),
    the colours by the AA samples."""

    def __init__(self):
        self.sums, self.units = {}, {}

    def add(self, split, aa, paths, local):
        for name, units in (("direct", aa), ("colour", aa), ("glob", paths), ("local", local)):
            if units > 0:
                self.sums[name] = self.sums.get(name, 0.0) + units * getattr(split, name)
                self.units[name] = self.units.get(name, 0) + units

    def mean(self, like):
        """The combined LightSplit (stages that never ran 0, shaped as LightSplit `like`)."""
        return LightSplit(*(self.sums[name] / self.units[name] if name in self.sums else np.zeros_like(getattr(like, name))
                            for name in ("direct", "glob", "local", "colour")))


class LightFilm:
    """Per-pixel sums of the light passes over a window of `num_pixels`."""

    def __init__(self, names, num_pixels):
        self.names = names
        self.direct = np.zeros((num_pixels, 2, 3, 3))
        self.glob = np.zeros((num_pixels, 3, 3))
        self.local = np.zeros((num_pixels, 3, 3))
        self.colour = np.zeros((num_pixels, 3, 3))

    def record_colours(self, points):
        """Add the Colors of the camera's primary hits `points` (pixel: index in the window)."""
        add_rows(self.colour, points.pixel, colours(points.params, points.normal, points.wo))

    def record_emission(self, pixel, category, depth, radiance):
        """Add emission `radiance` (times the path throughput) that camera paths at delta
        depth `depth` >= 1 see, through a first delta bounce of `category` (N,)."""
        split = np.zeros((len(pixel), 3, 3))
        split[np.arange(len(pixel)), category] = radiance
        add_rows(self.direct[:, 0 if depth == 1 else 1], pixel, split)

    def record_direct(self, points, split):
        """Add the direct light split (N,3,3) (times the throughput) of G-buffer `points`
        (pixel: index in the window): Direct at primary hits, Indirect behind a delta bounce."""
        primary = points.delta_lobe == NO_DELTA
        for kind, rows in ((0, np.flatnonzero(primary)), (1, np.flatnonzero(~primary))):
            if len(rows):
                add_rows(self.direct[:, kind], points.pixel[rows], behind_delta(points.take(rows), split[rows]))

    def add_indirect(self, target, index, points, split):
        """Add Indirect light split (N,3,3) of `points` to `target` (a (P,3,3) sum) at `index`."""
        add_rows(target, index, behind_delta(points, split))

    def split(self, samples_done, global_scale, local_batches):
        """The LightSplit after `samples_done` (P,) AA samples, the global sum times
        `global_scale`, and `local_batches` finished local batches."""
        count = np.maximum(samples_done, 1)[:, None, None]
        parts = LightSplit(self.direct / count[:, None], self.glob * global_scale,
                           self.local / max(local_batches, 1), self.colour / count)
        for name in ("direct", "glob", "local"):
            value = getattr(parts, name)
            value[~np.isfinite(value)] = 0.0
        return parts
