"""Interleaved sampling of the exact gather (interleave.py) against the gather itself.

- The VPLs' subsets differ in size by at most one; every interleave_size x interleave_size
  block of pixels holds every subset once; the position hash does not depend on how
  the points are split.
- Unbiased: over 64 seeds the mean of 8 pixel blocks' sums is within 4 standard errors
  of ALL's (plus 2e-3 for the float32 kernel), clamped and not, at diffuse and glossy
  receivers; a seed's image is the same on 1 and 2 threads.
- The setting: 0 interleaves (4 x 4) with Denoise only; the lightcut methods never.
- A render interleaved over the same VPL sets keeps the image's mean (within 2%).
"""
from dataclasses import replace

import numpy as np
import pytest

import vpl_engine
from vpl_engine import interleave
from vpl_engine.gather import gather, gather_in_pieces
from vpl_engine.settings import Settings

from test_lightcuts import SETTINGS, _block_sums, _glossy_receivers, _scene_run


def test_subsets_are_balanced():
    dealt = interleave.subsets(1000, 16, seed=3, pass_index=2)
    sizes = np.bincount(dealt, minlength=16)
    assert sizes.max() - sizes.min() <= 1 and sizes.sum() == 1000
    assert not np.array_equal(dealt, interleave.subsets(1000, 16, seed=3, pass_index=3))


@pytest.mark.parametrize("size", [2, 3, 4])
def test_every_block_holds_every_subset(size):
    y, x = np.mgrid[0:5 * size, 0:7 * size]
    classes = interleave.pixel_classes(x.ravel() + 1, y.ravel() + 2, size, seed=0, pass_index=1).reshape(x.shape)
    for by in range(0, classes.shape[0] - size + 1):
        for bx in range(0, classes.shape[1] - size + 1):
            assert sorted(classes[by:by + size, bx:bx + size].ravel()) == list(range(size * size))


def test_position_classes_do_not_depend_on_the_split():
    position = np.random.default_rng(1).uniform(-1, 1, (500, 3)).astype(np.float32)
    whole = interleave.position_classes(position, 16, 5, 0)
    parts = np.concatenate([interleave.position_classes(position[a:a + 100], 16, 5, 0) for a in range(0, 500, 100)])
    assert np.array_equal(whole, parts)
    assert np.bincount(whole, minlength=16).min() > 10      # spread over the subsets


@pytest.mark.parametrize("glossy, clamp", [(False, 0.1), (False, 0.0), (True, 0.1)])
def test_interleaved_gather_is_unbiased(glossy, clamp):
    scene, accel, vpls, points, connections = _scene_run(glossy, _glossy_receivers if glossy else None, clamp=clamp)
    seeds = 64
    with accel:
        exact = _block_sums(gather(accel, vpls, points, connections, scene.radius, 0).astype(np.float64), points)
        sums = []
        for seed in range(seeds):
            classes = (lambda p, seed=seed: interleave.pixel_classes(p.pixel % 16, p.pixel // 16, 4, seed, 0))
            run = interleave.interleaved(gather_in_pieces, 16, seed, classes)
            sums.append(_block_sums(run(accel, vpls, points, connections, scene.radius, 0).astype(np.float64), points))
    sums = np.stack(sums)
    assert exact.min() > 0
    mean, error = sums.mean(axis=0), sums.std(axis=0, ddof=1) / np.sqrt(seeds)
    assert np.all(np.abs(mean - exact) <= 4 * error + 2e-3 * exact)
    assert np.all(error > 1e-4 * exact)       # each seed's estimate is not the exact sum


def test_interleaved_gather_by_position_is_unbiased_and_thread_independent():
    scene, accel, vpls, points, connections = _scene_run(False)
    seeds = 64
    with accel:
        exact = _block_sums(gather(accel, vpls, points, connections, scene.radius, 0).astype(np.float64), points)
        sums = np.stack([_block_sums(interleave.interleaved(gather_in_pieces, 9, seed)(
            accel, vpls, points, connections, scene.radius, 0).astype(np.float64), points) for seed in range(seeds)])
        two = interleave.interleaved(gather_in_pieces, 9, 0)(accel, vpls, points, replace(connections, threads=2),
                                                             scene.radius, 0)
    mean, error = sums.mean(axis=0), sums.std(axis=0, ddof=1) / np.sqrt(seeds)
    assert np.all(np.abs(mean - exact) <= 4 * error + 2e-3 * exact)
    # The first seed's run, on one thread.
    np.testing.assert_array_equal(sums[0], _block_sums(two.astype(np.float64), points))


def test_the_setting_resolves():
    assert Settings().interleave == 1
    assert Settings(use_denoising=True).interleave == 4
    assert Settings(interleave_size=3).interleave == 3
    assert interleave.subset_count(Settings(interleave_size=3)) == 9
    for method in ("STOCHASTIC_LIGHTCUTS", "LIGHTCUTS"):
        assert interleave.subset_count(Settings(interleave_size=3, global_method=method)) == 1
        # The local VPLs' connections are exact gathers whatever the method.
        assert interleave.subset_count(Settings(interleave_size=3, global_method=method), "ALL") == 9


def test_an_interleaved_render_keeps_the_energy():
    # The same VPL sets (seed and light paths) gathered whole and interleaved: each pixel
    # gathers a sixteenth of them, the image's mean stays.
    from gather_throughput import cornell_box
    scene = cornell_box(32, 24, glossy=False)
    base = replace(SETTINGS, num_vpls=3200, aa_samples=2, vpl_passes=2, interleave_passes=True)
    with vpl_engine.Session(scene) as session:
        whole = session.render(replace(base, interleave_size=1))["VPL Global"][..., :3]
        mixed = session.render(replace(base, interleave_size=4))["VPL Global"][..., :3]
    assert whole.mean() > 0
    np.testing.assert_allclose(mixed.mean(axis=(0, 1)), whole.mean(axis=(0, 1)), rtol=0.02)
    assert np.abs(mixed - whole).mean() > 0.01 * whole.mean()      # not the same image
