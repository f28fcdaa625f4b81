"""The Cornell box against Cycles: direct light only, and Direct + Global (unclamped VPLs)
against full path tracing with the same bounce limit, in image mean and per wall."""
import numpy as np
import bpy
import pytest

from blender_util import configure_cycles, configure_vpl, render_to_exr, reset_blender, set_resolution
from tools.devenv import SCENES

SCENE = SCENES / "mcguire_cornellbox" / "CornellBox-Original_setup.blend"
SIZE = 32

pytestmark = pytest.mark.parity


def open_cornell_box():
    reset_blender()
    bpy.ops.wm.open_mainfile(filepath=str(SCENE))
    scene = bpy.context.scene
    set_resolution(scene, SIZE, SIZE)
    for index, material in enumerate(bpy.data.materials):
        material.pass_index = index + 1
    return scene


def cycles_reference(scene, tmp_path, bounces, samples):
    scene.view_layers[0].use_pass_material_index = True
    configure_cycles(scene, samples, bounces)
    passes = render_to_exr(scene, tmp_path / f"cycles_{bounces}.exr")
    scene.view_layers[0].use_pass_material_index = False
    return passes["Combined"][..., :3], passes["Material Index"][..., 0]


def region_means(image, index):
    """Mean RGB over the pixels that see one material only (Cycles' unfiltered index)."""
    means = {}
    for value in np.unique(index):
        mask = index == value
        if value == round(value) and mask.sum() >= 8:
            means[bpy.data.materials[int(value) - 1].name] = image[mask].mean(axis=0)
    return means


def assert_close_to_cycles(ours, reference, index, tolerance):
    mean_error = np.abs(ours.mean(axis=(0, 1)) / reference.mean(axis=(0, 1)) - 1)
    assert mean_error.max() < tolerance, f"image mean off by {mean_error}"
    ours_regions, ref_regions = region_means(ours, index), region_means(reference, index)
    assert len(ref_regions) >= 6
    for name, ref in ref_regions.items():
        lum_ref, lum_ours = ref @ [0.2126, 0.7152, 0.0722], ours_regions[name] @ [0.2126, 0.7152, 0.0722]
        assert abs(lum_ours / lum_ref - 1) < tolerance, f"{name}: ours {ours_regions[name]} vs Cycles {ref}"


def test_direct_only_matches_cycles(tmp_path):
    scene = open_cornell_box()
    reference, index = cycles_reference(scene, tmp_path, bounces=0, samples=512)
    # The light's edge pixels (value ~14 against walls ~0.05) dominate the image and the
    # ceiling means: many stratified camera samples, one light sample each.
    configure_vpl(scene, auto_samples=False, use_local=False, distribution="LIGHT_TRACING", max_bounces=0, aa_samples=1024, direct_samples=1, seed=1)
    passes = render_to_exr(scene, tmp_path / "vpl_direct.exr")
    assert np.abs(passes["VPL Global"]).max() == 0
    assert_close_to_cycles(passes["Combined"][..., :3], reference, index, 0.02)


def test_unclamped_global_matches_cycles_path_tracing(tmp_path):
    scene = open_cornell_box()
    reference, index = cycles_reference(scene, tmp_path, bounces=4, samples=1024)
    # Camera samples as in the direct-only test, the (smooth) global component gathered at 4.
    configure_vpl(scene, auto_samples=False, use_local=False, distribution="LIGHT_TRACING", max_bounces=4, aa_samples=1024, direct_samples=1, global_samples=4, num_vpls=8192,
                  vpl_passes=2, clamp=0.0, seed=2)
    passes = render_to_exr(scene, tmp_path / "vpl_global.exr")
    combined = passes["Combined"][..., :3]
    np.testing.assert_allclose(combined, passes["VPL Direct"] + passes["VPL Global"] + passes["VPL Local"],
                               rtol=1e-5, atol=1e-7)
    assert passes["VPL Global"].mean() > 0.1 * passes["VPL Direct"].mean()
    assert_close_to_cycles(combined, reference, index, 0.03)
