"""Stratified per-pixel numbers (sampling.pixel_sequence, docs/ALGORITHMS.md 22): uniform
in every dimension, stratified over a pixel's samples, independent between pixels and
between pairs of dimensions."""
import numpy as np
import pytest

from vpl_engine import sampling


def pixel_points(pixel, samples, pair=0, seed=7):
    """(samples, 2) points of pair `pair` of one pixel."""
    return np.array([[sampling.pixel_sequence(seed, sampling.STREAM_DIRECT, np.array([pixel]), j)(2 * pair + axis)[0]
                      for axis in (0, 1)] for j in range(samples)])


@pytest.mark.parametrize("m", [4, 6])
@pytest.mark.parametrize("pixel, pair", [(0, 0), (12345, 1), (987654321, 2)])
def test_first_power_of_two_samples_are_a_02_net(m, pixel, pair):
    """The first 2^m samples put one point in every cell of every 2^a x 2^(m-a) grid."""
    points = pixel_points(pixel, 2 ** m, pair)
    for a in range(m + 1):
        cells = {(int(x * 2 ** a), int(y * 2 ** (m - a))) for x, y in points}
        assert len(cells) == 2 ** m


def test_every_number_is_uniform_and_pixels_and_pairs_independent():
    pixels = np.arange(200_000)
    draw = sampling.pixel_sequence(3, sampling.STREAM_DIRECT, pixels, 5)
    numbers = np.stack([draw(dim) for dim in range(6)])
    assert numbers.min() >= 0.0 and numbers.max() < 1.0
    counts = np.stack([np.histogram(u, bins=20, range=(0, 1))[0] for u in numbers])
    expected = len(pixels) / 20
    # Chi-square with 19 degrees of freedom per dimension: 45 is beyond its 99.9th percentile.
    assert np.all(((counts - expected) ** 2 / expected).sum(axis=1) < 45)
    correlation = np.corrcoef(numbers)
    assert np.all(np.abs(correlation[~np.eye(6, dtype=bool)]) < 0.01)


def test_sequence_is_deterministic_and_seeded():
    pixels = np.arange(1000)
    a = sampling.pixel_sequence(1, sampling.STREAM_DIRECT, pixels, 3)(2)
    assert np.array_equal(a, sampling.pixel_sequence(1, sampling.STREAM_DIRECT, pixels, 3)(2))
    assert not np.allclose(a, sampling.pixel_sequence(2, sampling.STREAM_DIRECT, pixels, 3)(2))
    assert not np.allclose(a, sampling.pixel_sequence(1, sampling.STREAM_CAMERA, pixels, 3)(2))


def test_stratified_estimate_beats_independent_numbers():
    """A penumbra-like integrand (a step across the square) averaged over 16 samples per
    pixel: unbiased over pixels, and with far less spread than independent numbers."""
    pixels = np.arange(20_000)

    def estimates(make_draw):
        total = np.zeros(len(pixels))
        for j in range(16):
            draw = make_draw(j)
            total += (draw(0) + 0.6 * draw(1) < 0.8)
        return total / 16
    exact = 0.5   # the area of x < 0.8 - 0.6 y over the unit square
    stratified = estimates(lambda j: sampling.pixel_sequence(9, sampling.STREAM_DIRECT, pixels, j))
    independent = estimates(lambda j: sampling.pixel_rng(9, sampling.STREAM_DIRECT, pixels, j))
    assert stratified.mean() == pytest.approx(exact, abs=4 * stratified.std() / np.sqrt(len(pixels)))
    assert independent.mean() == pytest.approx(exact, abs=4 * independent.std() / np.sqrt(len(pixels)))
    assert stratified.var() < 0.25 * independent.var()
