"""Image error metrics of the benchmark, all on scene-linear float RGB (alpha ignored).

Relative MSE (as in the rendering literature, e.g. Rousselle et al. 2011):

    relMSE(x, ref) = mean over pixels p and channels c of (x_pc - ref_pc)^2 / (ref_pc^2 + 0.01)

The 0.01 keeps black pixels from dominating; it is an absolute term, so the metric is
not scale-free for very dark scenes (ours are exposed to a mean of ~0.1-1).

FLIP: NVIDIA's HDR-FLIP (flip-evaluator's 'HDR' mode) on the linear images, negative
values clamped to 0. HDR-FLIP tone-maps both images at a range of exposures that it
derives from the reference alone (ACES tone mapper) and reports the mean over pixels of
the per-pixel maximum over exposures; 67 pixels per degree (its default viewing setup).
"""
import numpy as np
import flip_evaluator

REL_MSE_EPSILON = 0.01


def rgb(image):
    return np.asarray(image, np.float64)[..., :3]


def rel_mse(image, reference):
    x, ref = rgb(image), rgb(reference)
    return float(np.mean((x - ref) ** 2 / (ref ** 2 + REL_MSE_EPSILON)))


def reference_rel_mse(half_a, half_b, reference):
    """Relative MSE of reference = (a + b) / 2 itself, from two independent half-sample
    renders: E[(a - b)^2] = 2 var(half) and var(reference) = var(half) / 2, so the
    reference's own error is a quarter of the a-vs-b squared difference."""
    a, b, ref = rgb(half_a), rgb(half_b), rgb(reference)
    return float(np.mean((a - b) ** 2 / (ref ** 2 + REL_MSE_EPSILON)) / 4)


def flip(image, reference):
    """(mean HDR-FLIP error, per-pixel error map (H, W))."""
    ref = np.ascontiguousarray(np.maximum(rgb(reference), 0), np.float32)
    test = np.ascontiguousarray(np.maximum(rgb(image), 0), np.float32)
    error_map, mean, _ = flip_evaluator.evaluate(ref, test, "HDR", applyMagma=False)
    return float(mean), np.asarray(error_map)[..., 0]


def evaluate(image, reference):
    """The metrics of one render: {'rel_mse', 'flip'} plus the FLIP map (not serialised)."""
    mean_flip, flip_map = flip(image, reference)
    return {"rel_mse": rel_mse(image, reference), "flip": mean_flip}, flip_map
