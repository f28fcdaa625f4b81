"""Render passes as Blender sees them: multilayer EXR parts and compositor sockets."""
import bpy
import numpy as np
import pytest

from blender_util import configure_vpl, read_exr, render_to_exr, reset_blender, set_resolution
from tools.devenv import REPO, load_scene_script
from vpl_engine.passes import COMBINED, COMPONENTS, PASSES

SIZE = 24
# The passes rendered without data pass flags (test_data_passes.py has those).
LIGHT_PASSES = [spec for spec in PASSES if spec.always]


@pytest.fixture
def cornell_box():
    """The built-in Cornell box at a tiny size: every pass has light in it."""
    module = load_scene_script(REPO / "examples" / "cornell_box.py")
    scene = reset_blender()
    module.build(scene)
    set_resolution(scene, SIZE, SIZE)
    configure_vpl(scene, auto_samples=False, use_local=False, distribution="LIGHT_TRACING", aa_samples=1, num_vpls=128, vpl_passes=1, max_bounces=2, seed=5)
    return scene


def test_multilayer_exr_holds_every_pass_and_combined_is_their_sum(cornell_box, tmp_path):
    passes = render_to_exr(cornell_box, tmp_path / "box.exr")
    assert set(passes) == {spec.name for spec in LIGHT_PASSES}
    for spec in LIGHT_PASSES:
        assert passes[spec.name].shape == (SIZE, SIZE, spec.channels)
    combined = passes[COMBINED]
    np.testing.assert_allclose(combined[..., :3], sum(passes[name] for name in COMPONENTS), rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(combined[..., 3], 1.0)
    assert passes["VPL Direct"].mean() > 0 and passes["VPL Global"].mean() > 0


def compositor_with_render_layers(scene):
    """Blender 5's compositor: a node group on the scene with a Render Layers node."""
    tree = bpy.data.node_groups.new("Compositing", "CompositorNodeTree")
    scene.compositing_node_group = tree
    tree.interface.new_socket("Image", in_out="OUTPUT", socket_type="NodeSocketColor")
    layers = tree.nodes.new("CompositorNodeRLayers")
    layers.scene = scene
    output = tree.nodes.new("NodeGroupOutput")
    return tree, layers, output


def test_passes_are_render_layers_node_outputs(cornell_box):
    _, layers, _ = compositor_with_render_layers(cornell_box)
    enabled = [socket.name for socket in layers.outputs if socket.enabled]
    assert enabled[:2] == ["Image", "Alpha"]   # Combined's sockets
    assert set(COMPONENTS) <= set(enabled)


@pytest.mark.parametrize("name", COMPONENTS[:2])
def test_the_compositor_receives_the_pass_pixels(cornell_box, tmp_path, name):
    """Routing a pass to the compositor output writes exactly that pass (single-layer EXR)."""
    tree, layers, output = compositor_with_render_layers(cornell_box)
    tree.links.new(layers.outputs[name], output.inputs[0])
    reference = render_to_exr(cornell_box, tmp_path / "passes.exr")[name]
    composited = render_to_exr(cornell_box, tmp_path / "composited.exr", multilayer=False)["Combined"]
    np.testing.assert_allclose(composited[..., :3], reference, rtol=1e-6, atol=1e-7)


def test_exr_part_names_follow_the_view_layer(cornell_box, tmp_path):
    cornell_box.view_layers[0].name = "Beauty"
    render_to_exr(cornell_box, tmp_path / "named.exr")
    parts = set(read_exr(tmp_path / "named.exr"))
    assert {f"Beauty.{spec.name}" for spec in LIGHT_PASSES} == parts
