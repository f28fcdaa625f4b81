"""Denoising the final Combined (settings.use_denoising; docs/ALGORITHMS.md, Denoising).

The plan renders Cycles' Denoising Albedo, Normal and Depth as guides whenever the
setting is on (plan.planned_data_passes); finish() runs once on the render's passes:
Combined becomes the denoised image, the noisy one is kept as Cycles' "Noisy Image", the
VPL passes stay noisy (so Combined no longer equals their sum exactly), and the guides
the view layer did not ask for are dropped.

VPL noise is of two kinds, and each filter takes one (bench/denoise.py measured the
routes): the smooth blotches of VPL Global (and the noise of VPL Local) go to an
edge-avoiding a-trous wavelet filter (Dammertz et al. 2010) on the indirect light
demodulated by the albedo, whose wide, sparse kernel reaches across a blotch; the sum of
VPL Direct and that filtered indirect light then goes to OpenImageDenoise (oidn.py, the
library Blender ships) with the albedo and normal guides, which removes the Monte Carlo
noise left. When the global gather is interleaved (interleave.py, as Denoise makes it by
default) its noise is that kind too, and OpenImageDenoise alone takes the noisy Combined.
Without an OIDN library the a-trous-filtered sum is the result (a warning says so).
"""
import time

import numpy as np

from . import oidn
from .passes import (COMBINED, DENOISING_ALBEDO, DENOISING_DEPTH, DENOISING_NORMAL, DENOISING_PASSES, DIRECT, GLOBAL,
                     LOCAL, NOISY_IMAGE)

# The B3-spline kernel of the a-trous transform, one axis.
B3 = np.array([1.0, 4.0, 6.0, 4.0, 1.0]) / 16.0
ATROUS_ITERATIONS = 3
# Edge-stopping widths: luminance differences in local standard deviations (SVGF's
# sigma_l, Schied et al. 2017), the exponent of the normals' cosine, depth differences
# in depth-gradient steps.
SIGMA_LUMINANCE = 4.0
NORMAL_POWER = 64.0
SIGMA_DEPTH = 1.0
# The least albedo demodulated by: darker pixels keep the light as it is.
MIN_ALBEDO = 0.02
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


def _shift(image, dy, dx, pad):
    """image (padded by `pad` on both axes) seen from offset (dy, dx), cut to the original size."""
    height, width = image.shape[0] - 2 * pad, image.shape[1] - 2 * pad
    return image[pad + dy:pad + dy + height, pad + dx:pad + dx + width]


def _local_deviation(luminance):
    """The standard deviation of the luminance over each pixel's 3x3 neighbourhood."""
    padded = np.pad(luminance, 1, mode="edge")
    taps = np.stack([_shift(padded, dy, dx, 1) for dy in (-1, 0, 1) for dx in (-1, 0, 1)])
    return np.std(taps, axis=0)


def atrous(color, normal, depth, iterations=ATROUS_ITERATIONS):
    """Edge-avoiding a-trous wavelet filter of `color` (H, W, 3) under the guides `normal`
    (H, W, 3) and `depth` (H, W) -> float32 (H, W, 3).

    Iteration i convolves with the 5x5 B3-spline kernel spread to holes of 2^i pixels,
    each tap q of pixel p weighed by
        w = h(q) * exp(-|l_p - l_q| / (sigma_l s_p)) * max(0, n_p . n_q)^k
                 * exp(-|z_p - z_q| / (sigma_z |grad z_p| |p - q|))
    l: luminance of the current iteration's image, s_p its 3x3 standard deviation (so
    the luminance weight adapts to the noise left); the weights of each pixel summed to 1."""
    color = np.asarray(color, np.float32)[..., :3]
    height, width = color.shape[:2]
    length = np.linalg.norm(normal[..., :3], axis=2, keepdims=True)
    normal = np.where(length > 0, normal[..., :3] / np.maximum(length, 1e-12), 0.0).astype(np.float32)
    depth = np.asarray(depth, np.float32).reshape(height, width)
    gradient = np.hypot(*np.gradient(depth))
    c = color
    for i in range(iterations):
        step = 1 << i
        pad = 2 * step
        luminance = c @ LUMINANCE.astype(np.float32)
        deviation = SIGMA_LUMINANCE * _local_deviation(luminance) + 1e-6
        padded = [np.pad(a, ((pad, pad), (pad, pad)) + ((0, 0),) * (a.ndim - 2), mode="edge")
                  for a in (c, luminance, normal, depth)]
        total = np.zeros_like(c)
        weights = np.zeros((height, width), np.float32)
        for ky, hy in enumerate(B3):
            for kx, hx in enumerate(B3):
                dy, dx = (ky - 2) * step, (kx - 2) * step
                cq, lq, nq, zq = (_shift(a, dy, dx, pad) for a in padded)
                cosine = np.maximum(np.sum(normal * nq, axis=2), 0.0)
                z_scale = SIGMA_DEPTH * gradient * np.hypot(dy, dx) + 1e-6
                w = (hy * hx) * np.exp(-np.abs(luminance - lq) / deviation - np.abs(depth - zq) / z_scale) \
                    * cosine ** NORMAL_POWER
                if dy == 0 and dx == 0:
                    w = np.full_like(w, hy * hx)   # the pixel itself, even without a normal
                total += w[..., None] * cq
                weights += w
        c = total / weights[..., None]
    return c.astype(np.float32)


def demodulated_atrous(light, albedo, normal, depth):
    """`light` divided by the albedo (where at least MIN_ALBEDO), a-trous filtered and
    multiplied back: texture detail stays out of the filter."""
    divisor = np.maximum(np.asarray(albedo, np.float32)[..., :3], MIN_ALBEDO)
    return atrous(light[..., :3] / divisor, normal, depth) * divisor


def finish(result, data_passes, oidn_folders=(), threads=0, interleaved=False):
    """Denoise the passes of `result` (a RenderResult of a render with use_denoising) in
    place: Combined denoised (alpha kept), NOISY_IMAGE the noisy one, the guides not among
    `data_passes` (the ones asked for) dropped; the time taken is the report's "denoise"
    stage. OpenImageDenoise from the first library in `oidn_folders` (else this process's
    symbols) on `threads` threads (0: all); when it cannot run, a warning and the
    a-trous-filtered image alone. `interleaved`: the global gather was interleaved
    (interleave.py), its noise is between neighbouring pixels and OpenImageDenoise takes
    it alone (the a-trous step before it, made for blotches, raised the Cornell box's
    FLIP from 0.085 to 0.091 and its rel-MSE from 0.0015 to 0.0017)."""
    images, report = result.passes, result.report
    wall, cpu = time.perf_counter(), time.process_time()
    combined, albedo, normal = images[COMBINED], images[DENOISING_ALBEDO], images[DENOISING_NORMAL]

    def filtered():
        indirect = images[GLOBAL][..., :3] + images[LOCAL][..., :3]
        return images[DIRECT][..., :3] + demodulated_atrous(indirect, albedo, normal, images[DENOISING_DEPTH][..., 0])
    try:
        denoised = oidn.denoise(combined[..., :3] if interleaved else filtered(), albedo, normal,
                                oidn.find_library(oidn_folders), threads)
    except oidn.OIDNError as exc:
        denoised = filtered()
        report.warnings.append(f"Denoise: {exc}; only the engine's own a-trous filter denoised the indirect light")
    images[NOISY_IMAGE] = combined
    images[COMBINED] = np.concatenate([denoised, combined[..., 3:]], axis=2).astype(np.float32)
    for name in DENOISING_PASSES:
        if name not in data_passes:
            del images[name]
    report.seconds["denoise"] = time.perf_counter() - wall
    report.cpu_seconds["denoise"] = time.process_time() - cpu
