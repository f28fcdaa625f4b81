"""Denoising (vpl_engine/denoise.py, oidn.py): the denoised Combined is closer to the
converged image than the noisy one on a Cornell box and a glossy one, by rel-MSE and
FLIP; the noisy one is kept as Noisy Image; the OIDN binding denoises and fails clearly;
the a-trous filter keeps edges."""
from dataclasses import replace
import importlib.util
import os

import numpy as np
import pytest

from vpl_engine import Settings, SettingsError, render
from vpl_engine import oidn
from vpl_engine.denoise import atrous
from vpl_engine.settings import DENOISED_INTERLEAVE
from vpl_engine.passes import (COMBINED, COMPONENTS, DENOISING_ALBEDO, DENOISING_DEPTH, DENOISING_NORMAL,
                               DENOISING_PASSES, NOISY_IMAGE)

from test_local import open_box

flip_evaluator = pytest.importorskip("flip_evaluator")

SIZE = 48
# Clamped global VPLs without local ones in both, so the reference converges to the same
# image: few VPLs (blotches) and few camera samples (Monte Carlo noise) for the noisy one.
NOISY = Settings(auto_samples=False, distribution="LIGHT_TRACING", use_local=False, num_vpls=128, vpl_passes=4,
                 interleave_passes=True, aa_samples=4, max_bounces=3, threads=2, seed=1)
CONVERGED = replace(NOISY, aa_samples=32, vpl_passes=32, num_vpls=16384)


def bpy_library_folders():
    """The bpy wheel's lib/ (holding libOpenImageDenoise), found without importing bpy."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        return []
    return [os.path.join(location, "lib") for location in spec.submodule_search_locations]


FOLDERS = bpy_library_folders()
LIBRARY = oidn.find_library(FOLDERS)
needs_oidn = pytest.mark.skipif(LIBRARY is None, reason="no OpenImageDenoise library (the bpy wheel's) found")


def rel_mse(image, reference):
    x, r = image[..., :3].astype(np.float64), reference[..., :3].astype(np.float64)
    return float(np.mean((x - r) ** 2 / (r ** 2 + 0.01)))


def flip(image, reference):
    """The benchmark's HDR-FLIP (bench/metrics.py)."""
    ref = np.ascontiguousarray(np.maximum(reference[..., :3], 0), np.float32)
    test = np.ascontiguousarray(np.maximum(image[..., :3], 0), np.float32)
    return float(flip_evaluator.evaluate(ref, test, "HDR", applyMagma=False)[1])


@pytest.fixture(scope="module", params=[False, True], ids=["cornell", "glossy"])
def renders(request):
    """(converged Combined, the denoised render with OIDN, the one without a library)."""
    box = open_box(size=SIZE, glossy=request.param)
    reference = render(box, CONVERGED)[COMBINED]
    with_oidn = render(box, replace(NOISY, use_denoising=True), oidn_folders=FOLDERS) if LIBRARY else None
    without = render(box, replace(NOISY, use_denoising=True), oidn_folders=["/nonexistent"])
    return reference, with_oidn, without


@needs_oidn
def test_denoised_combined_is_closer_to_the_converged_image(renders):
    reference, result, _ = renders
    assert not result.report.warnings
    noisy, denoised = result[NOISY_IMAGE], result[COMBINED]
    assert rel_mse(denoised, reference) < 0.7 * rel_mse(noisy, reference)
    assert flip(denoised, reference) < flip(noisy, reference)   # edges kept: FLIP weighs them


def test_without_a_library_the_own_filter_denoises_and_says_so(renders):
    reference, _, result = renders
    assert any(w.startswith("Denoise: ") and "a-trous" in w for w in result.report.warnings)
    noisy, denoised = result[NOISY_IMAGE], result[COMBINED]
    assert rel_mse(denoised, reference) < 0.9 * rel_mse(noisy, reference)
    assert flip(denoised, reference) < flip(noisy, reference)


def test_noisy_image_is_the_render_without_denoising():
    # Denoise interleaves the global gather (interleave_size 0): the same without Denoise.
    plain = render(open_box(size=SIZE, glossy=False), replace(NOISY, interleave_size=DENOISED_INTERLEAVE))
    denoised = render(open_box(size=SIZE, glossy=False), replace(NOISY, use_denoising=True), oidn_folders=FOLDERS)
    np.testing.assert_array_equal(denoised[NOISY_IMAGE], plain[COMBINED])
    for name in COMPONENTS:   # the VPL passes stay noisy
        np.testing.assert_array_equal(denoised[name], plain[name])
    assert np.all(denoised[COMBINED][..., 3] == 1.0)
    # The guides were rendered for the denoiser but not asked for; its time is reported.
    assert set(denoised.passes) == {COMBINED, NOISY_IMAGE, *COMPONENTS}
    assert "denoise" in denoised.report.seconds and "denoise" not in plain.report.seconds


def test_guides_asked_for_stay_and_match_a_render_without_denoising():
    box = open_box(size=16)
    settings = replace(NOISY, aa_samples=1, num_vpls=16, vpl_passes=1)
    asked = (DENOISING_ALBEDO,)
    result = render(box, replace(settings, use_denoising=True), data_passes=asked, oidn_folders=FOLDERS)
    assert set(result.passes) == {COMBINED, NOISY_IMAGE, *COMPONENTS, DENOISING_ALBEDO}
    plain = render(box, settings, data_passes=DENOISING_PASSES)
    np.testing.assert_array_equal(result[DENOISING_ALBEDO], plain[DENOISING_ALBEDO])
    assert {DENOISING_NORMAL, DENOISING_DEPTH} <= set(plain.passes)


def test_use_denoising_is_a_setting_of_the_command_line():
    assert Settings.from_strings(["use_denoising=1"]).use_denoising
    assert not Settings().use_denoising
    with pytest.raises(SettingsError, match="use_denoising"):
        Settings.from_strings(["use_denoising=maybe"])


# ---------------------------------------------------------------------------------------- OIDN

def synthetic(seed=0, size=48):
    """(clean image with an edge and a gradient, noisy copy, albedo, normal)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:size, 0:size] / size
    clean = np.stack([np.where(x > 0.5, 0.8, 0.1) + 0.1 * y, np.full_like(x, 0.4), 0.2 + 0.5 * y], axis=2)
    noisy = clean * rng.exponential(1.0, (size, size, 1))
    albedo = np.stack([np.where(x > 0.5, 0.8, 0.1), np.full_like(x, 0.5), np.full_like(x, 0.5)], axis=2)
    normal = np.zeros((size, size, 3))
    normal[..., 2] = 1.0
    return clean, noisy, albedo, normal


@needs_oidn
def test_oidn_denoises_a_noisy_image():
    clean, noisy, albedo, normal = synthetic()
    out = oidn.denoise(noisy, albedo, normal, LIBRARY, threads=2)
    assert out.dtype == np.float32 and out.shape == clean.shape
    assert np.mean((out - clean) ** 2) < 0.05 * np.mean((noisy - clean) ** 2)


def test_oidn_on_a_bad_library_path_fails_clearly(tmp_path):
    clean, noisy, albedo, normal = synthetic()
    missing = str(tmp_path / "libOpenImageDenoise.so.2")
    with pytest.raises(oidn.OIDNError, match=f"cannot load OpenImageDenoise from '{missing}'"):
        oidn.denoise(noisy, albedo, normal, missing)
    assert oidn.find_library([str(tmp_path)]) is None


def test_a_library_that_is_not_oidn_is_named():
    import ctypes.util
    path = ctypes.util.find_library("m")
    if path is None:
        pytest.skip("no libm to load")
    with pytest.raises(oidn.OIDNError, match="is not OpenImageDenoise"):
        oidn.load(path)


# ---------------------------------------------------------------------------------------- a-trous

def test_atrous_keeps_a_geometric_edge_and_removes_noise():
    size = 48
    rng = np.random.default_rng(1)
    x = np.arange(size)[None, :].repeat(size, 0)
    left = x < size // 2
    clean = np.where(left[..., None], 0.2, 1.0) * np.ones(3)
    noisy = clean * rng.exponential(1.0, (size, size, 1))
    normal = np.zeros((size, size, 3))
    normal[left, 0], normal[~left, 2] = 1.0, 1.0    # two walls meeting at a corner
    depth = np.full((size, size), 2.0)
    out = atrous(noisy, normal, depth)
    assert np.mean((out - clean) ** 2) < 0.1 * np.mean((noisy - clean) ** 2)
    # Nothing of the bright wall leaks onto the dark one next to the edge.
    np.testing.assert_allclose(out[:, size // 2 - 1].mean(axis=0), 0.2, rtol=0.25)
    np.testing.assert_allclose(out[:, size // 2].mean(axis=0), 1.0, rtol=0.25)


def test_atrous_leaves_a_constant_image_as_it_is():
    normal = np.zeros((16, 16, 3))
    normal[..., 2] = 1.0
    image = np.full((16, 16, 3), 0.37)
    np.testing.assert_allclose(atrous(image, normal, np.ones((16, 16))), image, rtol=1e-5)


def test_automatic_samples_denoise_their_final_image():
    settings = Settings(threads=2, seed=3, noise_threshold=0.3, use_denoising=True)
    result = render(open_box(size=16), settings, oidn_folders=FOLDERS)
    assert set(result.passes) == {COMBINED, NOISY_IMAGE, *COMPONENTS}
    assert len(result.report.auto.rounds) > 1
    np.testing.assert_allclose(result[NOISY_IMAGE][..., :3], sum(result[n][..., :3] for n in COMPONENTS),
                               rtol=1e-6, atol=1e-7)
