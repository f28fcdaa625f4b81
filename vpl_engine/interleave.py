"""Interleaved sampling of the exact VPL gather (Keller & Heidrich 2001; docs/ALGORITHMS.md 23).

A VPL pass's VPLs are dealt at random into K = interleave_size^2 subsets, and each
receiver gathers one subset, weighted K: an unbiased estimate of the whole pass's sum,
since every VPL is in a receiver's subset with probability 1/K whatever the receiver.
A pass of K times the VPLs then costs what a pass of its VPLs did. Camera points take
their subset from their pixel's place in its interleave_size x interleave_size block, so
every block sees every subset: the few VPLs' smooth blotches become noise between
neighbouring pixels, which the denoisers and the eye average away. Other receivers (the
local VPLs, the hits of continued camera paths) take it from a hash of their position.
"""
import numpy as np

from . import sampling
from .gather import position_keys
from .lightcuts import ALL, in_pieces, pass_gather

# sampling.rng index parts: the VPLs' subsets and the pixel pattern's labels.
_SUBSETS, _PATTERN = 0, 1


def subset_count(settings, method=None):
    """K: the number of subsets a pass's VPLs are dealt into for a gather by `method`
    (default settings.global_method; 1: not interleaved). Only the exact gather (ALL)
    interleaves: a lightcut's cost already grows with the log of the VPLs."""
    return settings.interleave ** 2 if (method or settings.global_method) == ALL else 1


def subsets(num_vpls, count, seed, pass_index):
    """(num_vpls,) int: each VPL's subset, a random permutation dealt round-robin (subset
    sizes differ by at most one)."""
    return sampling.rng(seed, sampling.STREAM_INTERLEAVE, _SUBSETS, pass_index).permutation(num_vpls) % count


def pixel_classes(x, y, size, seed, pass_index):
    """(N,) int: the subsets of the pixels (x, y) (image coordinates): their place in their
    size x size block, relabelled by a permutation per pass."""
    labels = sampling.rng(seed, sampling.STREAM_INTERLEAVE, _PATTERN, pass_index).permutation(size * size)
    return labels[(np.asarray(x) % size) + size * (np.asarray(y) % size)]


def position_classes(position, count, seed, pass_index):
    """(N,) int: subsets of points by a hash of their float32 positions (the same point,
    the same subset, however the points are split into calls)."""
    u = sampling.pixel_rng(seed, sampling.STREAM_INTERLEAVE, position_keys(position), pass_index)(0)
    return np.minimum((u * count).astype(np.int64), count - 1)


def interleaved(gather, count, seed, classes=None):
    """`gather` (gather_in_pieces' arguments and result) interleaved over `count` subsets:
    each point gathers the VPLs of its subset, weighted `count`. classes(points) -> (N,)
    int subsets of the points (default position_classes). count 1: `gather` itself.
    Each VPL set is dealt once per pass index, on the first call that gathers it (the
    calls of a pass's chunks, AA samples and tile bands share its subsets)."""
    if count == 1:
        return gather
    dealt_sets = {}     # (id of the VPL set, pass index) -> (the set, kept so the id stays its, its subsets)

    def parts_of(vpl_set, pass_index):
        key = (id(vpl_set), pass_index)
        if key not in dealt_sets:
            dealt = subsets(len(vpl_set), count, seed, pass_index)
            dealt_sets[key] = vpl_set, [vpl_set.take(np.flatnonzero(dealt == subset)) for subset in range(count)]
        return dealt_sets[key][1]

    def run(accel, vpl_set, points, connections, scene_radius, pass_index, cancel=None, **kwargs):
        parts = parts_of(vpl_set, pass_index)
        of_points = classes(points) if classes is not None else \
            position_classes(points.position, count, seed, pass_index)
        out = None
        for subset, part in enumerate(parts):
            rows = np.flatnonzero(of_points == subset)
            light = gather(accel, part, points.take(rows), connections, scene_radius, pass_index, cancel, **kwargs)
            if out is None:
                out = np.zeros((len(points),) + light.shape[1:], light.dtype)
            out[rows] = light * count
        return out
    return run


def hit_gather(settings, vpl_set, pass_index, report=None):
    """The gather of `vpl_set` by settings' global method (lightcuts.pass_gather, on pieces)
    interleaved by the points' positions: for points that are not camera pixels (the
    local VPLs' connections, continued camera paths' hits)."""
    return interleaved(in_pieces(pass_gather(settings, vpl_set, pass_index, report)), subset_count(settings),
                       settings.seed)
