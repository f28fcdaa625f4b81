"""Camera sample positions: the pixel filter's distribution, stratification over the AA
samples, and independence from the render window."""
import numpy as np
import pytest

from vpl_engine import Settings
from vpl_engine.camera import blackman_harris, film_offsets, filter_offsets
from vpl_engine.settings import SettingsError


def blackman_harris_moments(width):
    """Mean and variance of Cycles' filter by quadrature: the window of twice `width`."""
    x = np.linspace(-width, width, 400_001)
    f = blackman_harris(x, 2 * width)
    mass = np.trapz(f, x)
    mean = np.trapz(x * f, x) / mass
    return mean, np.trapz((x - mean) ** 2 * f, x) / mass


@pytest.mark.parametrize("width", [1.5, 0.7, 3.0])
def test_jitter_distribution_is_blackman_harris(width):
    pixels = np.arange(200_000)
    dx, dy = film_offsets(3, pixels, 5, "BLACKMAN_HARRIS", width)
    mean, variance = blackman_harris_moments(width)
    assert mean == pytest.approx(0.0, abs=1e-12)
    for offsets in (dx - 0.5, dy - 0.5):
        assert abs(offsets.mean()) < 4 * np.sqrt(variance / len(pixels))
        assert offsets.var() == pytest.approx(variance, rel=0.01)
        assert np.abs(offsets).max() <= width
    # Separable: x and y independent.
    assert abs(np.corrcoef(dx, dy)[0, 1]) < 0.01
    # The window's own histogram: density of the offsets against the normalised filter.
    hist, edges = np.histogram(dx - 0.5, bins=30, range=(-width, width), density=True)
    centres = 0.5 * (edges[1:] + edges[:-1])
    x = np.linspace(-width, width, 100_001)
    density = blackman_harris(centres, 2 * width) / np.trapz(blackman_harris(x, 2 * width), x)
    np.testing.assert_allclose(hist, density, atol=0.03 * density.max())


def test_box_filter_is_one_pixel_wide_whatever_the_width():
    dx, dy = film_offsets(1, np.arange(100_000), 0, "BOX", 4.0)
    assert dx.min() >= 0 and dx.max() < 1 and dy.min() >= 0 and dy.max() < 1
    assert (dx - 0.5).var() == pytest.approx(1 / 12, rel=0.01)


def test_inverse_cdf_table_is_monotone_and_symmetric():
    u = np.linspace(0, 1, 10_001)
    offsets = filter_offsets(u, "BLACKMAN_HARRIS", 1.5)
    assert np.all(np.diff(offsets) >= 0)
    np.testing.assert_allclose(offsets, -offsets[::-1], atol=1e-9)
    assert offsets[0] == -1.5 and offsets[-1] == 1.5


def test_samples_of_a_pixel_stratify_it():
    """A slanted edge's coverage x + 0.3 y < c from 64 AA samples: the stratified samples
    of a pixel are far closer to the true fraction than independent ones would be
    (RMS up to sqrt(p(1-p)/64) = 0.06)."""
    pixels = np.arange(5_000)
    c = np.random.default_rng(0).uniform(0.15, 1.15, len(pixels))
    covered = np.zeros(len(pixels))
    for sample in range(64):
        dx, dy = film_offsets(7, pixels, sample, "BOX", 1.0)
        covered += (dx + 0.3 * dy < c) / 64
    y = (np.arange(1000) + 0.5) / 1000
    truth = np.clip(c[:, None] - 0.3 * y[None, :], 0.0, 1.0).mean(axis=1)
    assert np.sqrt(np.mean((covered - truth) ** 2)) < 0.025   # measured 0.017; independent: 0.050


def test_offsets_depend_on_the_full_frame_pixel_only():
    full = film_offsets(2, np.arange(1000), 3, "BLACKMAN_HARRIS", 1.5)
    part = film_offsets(2, np.arange(400, 600), 3, "BLACKMAN_HARRIS", 1.5)
    for a, b in zip(full, part):
        np.testing.assert_array_equal(a[400:600], b)
    # Different samples and seeds give different positions.
    assert not np.array_equal(film_offsets(2, np.arange(10), 4, "BOX", 1)[0], film_offsets(2, np.arange(10), 3, "BOX", 1)[0])
    assert not np.array_equal(film_offsets(1, np.arange(10), 3, "BOX", 1)[0], film_offsets(2, np.arange(10), 3, "BOX", 1)[0])


def test_filter_settings_are_validated():
    assert Settings().pixel_filter == "BLACKMAN_HARRIS" and Settings().filter_width == 1.5
    with pytest.raises(SettingsError, match="pixel_filter"):
        Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", pixel_filter="GAUSSIAN")
    with pytest.raises(SettingsError, match="filter_width"):
        Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", filter_width=0.0)
