"""Denoise in Blender: Render > Sampling > Denoise (the Noisy Image pass, Blender's own
OpenImageDenoise found), the Add Denoise Nodes operator's compositor tree and the
command line's --denoise."""
import subprocess
from types import SimpleNamespace

import bpy
import numpy as np
import pytest

from blender_util import configure_vpl, passes_from_exr, render_to_exr, reset_blender, set_resolution
from tools.devenv import REPO, load_addon, load_scene_script
from vpl_engine.passes import COMBINED, COMPONENTS, DENOISING_PASSES, NOISY_IMAGE, PASSES

SIZE = 32
NOISY = dict(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", aa_samples=2, num_vpls=64,
             vpl_passes=2, interleave_passes=True, max_bounces=2, seed=5, threads=2)
CONVERGED = dict(NOISY, aa_samples=32, vpl_passes=32, num_vpls=8192)


def cornell_box(**settings):
    module = load_scene_script(REPO / "examples" / "cornell_box.py")
    scene = reset_blender()
    module.build(scene)
    set_resolution(scene, SIZE, SIZE)
    configure_vpl(scene, **settings)
    return scene


def rel_mse(image, reference):
    x, r = image[..., :3].astype(np.float64), reference[..., :3].astype(np.float64)
    return float(np.mean((x - r) ** 2 / (r ** 2 + 0.01)))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    return render_to_exr(cornell_box(**CONVERGED), tmp_path_factory.mktemp("ref") / "ref.exr")[COMBINED]


def test_denoise_setting_denoises_combined_and_keeps_the_noisy_image(reference, tmp_path):
    scene = cornell_box(**NOISY, use_denoising=True)
    passes = render_to_exr(scene, tmp_path / "denoised.exr")
    assert set(passes) == {COMBINED, NOISY_IMAGE, *COMPONENTS}   # the guides only when their flag is on
    assert passes[NOISY_IMAGE].shape == (SIZE, SIZE, 4)
    # The VPL passes stay noisy: their sum is the Noisy Image, not the denoised Combined.
    np.testing.assert_allclose(passes[NOISY_IMAGE][..., :3], sum(passes[n] for n in COMPONENTS), rtol=1e-6, atol=1e-7)
    assert rel_mse(passes[COMBINED], reference) < 0.7 * rel_mse(passes[NOISY_IMAGE], reference)
    assert not any("Denoise" in w for w in load_addon().engine.last_render.report.warnings)   # OIDN was found
    scene.view_layers[0].cycles.denoising_store_passes = True
    with_guides = render_to_exr(scene, tmp_path / "guides.exr")
    assert set(DENOISING_PASSES) <= set(with_guides)


def test_blender_ships_an_oidn_library_where_the_engine_looks():
    from vpl_engine import oidn
    assert oidn.find_library(load_addon().engine.oidn_folders()) is not None


def test_the_denoise_panel_is_cycles_sampling_denoise():
    panels = load_addon().ui.panels
    panel = bpy.types.VPL_PT_denoise
    assert panel.bl_parent_id == "VPL_PT_sampling" and panel.bl_label == "Denoise"
    assert panel.header_property == "use_denoising" and 'DEFAULT_CLOSED' in panel.bl_options
    drawn = []
    layout = SimpleNamespace(prop=lambda data, name, **_: drawn.append(name))
    panel.draw_header(SimpleNamespace(layout=layout, header_property=panel.header_property),
                      SimpleNamespace(scene=bpy.context.scene))
    assert drawn == ["use_denoising"]
    operators = []
    panels.VPL_PT_passes_denoise.draw(SimpleNamespace(layout=SimpleNamespace(
        operator=lambda idname, **_: operators.append(idname))), None)
    assert operators == ["render.vpl_add_denoise_nodes"]


def compositor_links(tree):
    return sorted((link.from_node.bl_idname, link.from_socket.name, link.to_node.bl_idname, link.to_socket.name)
                  for link in tree.links)


def test_add_denoise_nodes_wires_the_compositor_once(reference, tmp_path):
    scene = cornell_box(**NOISY)
    noisy = render_to_exr(scene, tmp_path / "noisy.exr", multilayer=False)[COMBINED]
    for _ in range(2):
        assert bpy.ops.render.vpl_add_denoise_nodes() == {'FINISHED'}
    assert scene.view_layers[0].cycles.denoising_store_passes
    tree = scene.compositing_node_group
    assert sorted(node.bl_idname for node in tree.nodes) == \
        ["CompositorNodeDenoise", "CompositorNodeRLayers", "NodeGroupOutput"]
    assert compositor_links(tree) == [
        ("CompositorNodeDenoise", "Image", "NodeGroupOutput", "Image"),
        ("CompositorNodeRLayers", "Denoising Albedo", "CompositorNodeDenoise", "Albedo"),
        ("CompositorNodeRLayers", "Denoising Normal", "CompositorNodeDenoise", "Normal"),
        ("CompositorNodeRLayers", "Image", "CompositorNodeDenoise", "Image")]
    denoise = next(node for node in tree.nodes if node.bl_idname == "CompositorNodeDenoise")
    assert denoise.inputs["HDR"].default_value and denoise.inputs["Prefilter"].default_value == "Accurate"
    composited = render_to_exr(scene, tmp_path / "composited.exr", multilayer=False)[COMBINED]
    assert rel_mse(composited, reference) < 0.7 * rel_mse(noisy, reference)


def test_add_denoise_nodes_needs_an_engine_with_denoising_data():
    scene = cornell_box(**NOISY)
    operator = load_addon().operators.VPL_OT_add_denoise_nodes
    assert operator.poll(bpy.context)
    scene.render.engine = "BLENDER_WORKBENCH"
    assert not operator.poll(bpy.context)
    with pytest.raises(RuntimeError, match="poll"):
        bpy.ops.render.vpl_add_denoise_nodes()
    assert scene.compositing_node_group is None


def test_cli_denoise_flag(tmp_path):
    result = subprocess.run([str(REPO / "vpl-render"), "--resolution", "16x16", "--denoise", "--",
                             "auto_samples=0", "aa_samples=1", "num_vpls=32", "vpl_passes=1", "max_bounces=1"],
                            cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    passes = passes_from_exr(tmp_path / "out" / "cornell_box.exr")
    assert set(passes) == {spec.name for spec in PASSES if spec.always} | {NOISY_IMAGE}
    np.testing.assert_allclose(passes[NOISY_IMAGE][..., :3], sum(passes[n] for n in COMPONENTS), rtol=1e-6, atol=1e-7)
    assert not np.array_equal(passes[COMBINED], passes[NOISY_IMAGE])
    assert "Warning" not in result.stdout
