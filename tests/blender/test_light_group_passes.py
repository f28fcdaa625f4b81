"""Light groups as Cycles has them: View Layer > Light Groups, Object / World Light Group,
one Combined_<group> pass each.

Three lamps in three groups and the world in a fourth light a floor and a wall; an
emissive panel names a group the view layer does not have, which puts it in none (as
Cycles: its light is in Combined only). The groups' passes and the ungrouped light sum to
Combined to float rounding; a group's pass is, within noise, the render with the other
emitters switched off."""
import math
from types import SimpleNamespace

import bpy
import numpy as np
import pytest

from blender_util import (add_camera, add_light, add_plane, configure_cycles, configure_vpl, diffuse_material,
                          export_scene, passes_from_exr, render_to_exr, reset_blender, set_resolution,
                          set_world_color)
from tools.cli import CORNELL_BOX
from vpl_engine.passes import COMBINED, light_group_pass

WIDTH, HEIGHT = 32, 24
GROUPS = ("key", "fill", "rim", "sky")
LAMPS = {"key": ("POINT", (1.0, -1.0, 2.0), (0, 0, 0), dict(energy=150.0, shadow_soft_size=0.1)),
         "fill": ("AREA", (-1.5, -0.5, 2.0), (math.radians(20), math.radians(-30), 0), dict(energy=120.0, size=0.8)),
         "rim": ("SPOT", (0.5, 1.5, 2.5), (math.radians(-40), 0, 0), dict(energy=300.0, spot_size=math.radians(70)))}
VPL = dict(auto_samples=False, aa_samples=64, num_vpls=4096, vpl_passes=2, max_bounces=3, distribution="LIGHT_TRACING",
           use_local=True, local_per_pixel=2, clamp=0.1, seed=7, threads=2)


def emission_material(strength):
    mat = bpy.data.materials.new("Panel")
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    nodes.clear()
    emission = nodes.new("ShaderNodeEmission")
    emission.inputs["Color"].default_value = (1.0, 0.6, 0.3, 1.0)
    emission.inputs["Strength"].default_value = strength
    links.new(emission.outputs[0], nodes.new("ShaderNodeOutputMaterial").inputs["Surface"])
    return mat


def group_scene(panel_group="missing", only=None):
    """The floor, the wall, the lamps in their groups, the world in "sky" and the emissive
    panel in `panel_group`; `only` (a group name): every other emitter switched off (lamps
    hidden from the render, the world and the panel black), the geometry unchanged."""
    scene = reset_blender()
    set_resolution(scene, WIDTH, HEIGHT)
    add_plane(scene, size=6.0, material=diffuse_material((0.7, 0.7, 0.7), "Floor"), name="Floor")
    wall = add_plane(scene, size=6.0, location=(0.0, 2.0, 3.0), material=diffuse_material((0.5, 0.6, 0.7), "Wall"),
                     name="Wall")
    wall.rotation_euler = (math.radians(90), 0.0, 0.0)
    panel = add_plane(scene, size=0.6, location=(-0.8, 1.9, 1.0), name="Panel",
                      material=emission_material(0.0 if only else 6.0))
    panel.rotation_euler = (math.radians(90), 0.0, 0.0)
    panel.lightgroup = panel_group
    for group, (kind, location, rotation, props) in LAMPS.items():
        lamp = add_light(scene, kind, location, rotation, name=group.title(), **props)
        lamp.lightgroup = group
        lamp.hide_render = only is not None and only != group
    world = set_world_color(scene, (0.15, 0.2, 0.3), strength=0.0 if only not in (None, "sky") else 1.0)
    world.lightgroup = "sky"
    view_layer = scene.view_layers[0]
    for group in GROUPS + (() if panel_group in ("", "missing") else (panel_group,)):
        view_layer.lightgroups.add(name=group)
    add_camera(scene, (0.0, -5.0, 2.0), (math.radians(75), 0.0, 0.0), lens=30.0)
    return scene


def rgb(passes, name):
    return passes[name][..., :3].astype(np.float64)


def group_sum(passes, groups=GROUPS):
    return sum(rgb(passes, light_group_pass(group).name) for group in groups)


@pytest.fixture(scope="module")
def renders(tmp_path_factory):
    """The VPL renders: the panel in an unknown group, in a group of its own, and each
    group alone."""
    folder = tmp_path_factory.mktemp("light_groups")
    out = {}
    for key, kwargs in [("missing", {}), ("panel", dict(panel_group="panel"))] + \
            [(group, dict(only=group)) for group in GROUPS]:
        scene = group_scene(**kwargs)
        configure_vpl(scene, **VPL)
        out[key] = render_to_exr(scene, folder / f"{key}.exr")
    return out


def test_one_pass_per_group_of_the_view_layer(renders):
    assert {name for name in renders["missing"] if name.startswith("Combined_")} == \
        {light_group_pass(group).name for group in GROUPS}
    assert light_group_pass("panel").name in renders["panel"]
    assert renders["missing"][light_group_pass("key").name].shape == (HEIGHT, WIDTH, 3)


def test_group_passes_and_the_ungrouped_light_sum_to_combined(renders):
    """With the panel in a group of its own every emitter is in one: the five passes sum
    to Combined (float32 sums of the components in another order: 1e-5 of the brightest
    pixel). With it in an unknown group the same render (same seed, same numbers drawn)
    has its light in Combined and in no pass: Combined minus the four passes is the
    panel's pass of the other render."""
    grouped = renders["panel"]
    combined = rgb(grouped, COMBINED)
    tolerance = 1e-5 * combined.max()
    np.testing.assert_allclose(group_sum(grouped, GROUPS + ("panel",)), combined, rtol=0, atol=tolerance)
    ungrouped = renders["missing"]
    panel = rgb(grouped, light_group_pass("panel").name)
    assert panel.mean() > 0.02 * combined.mean()
    np.testing.assert_allclose(rgb(ungrouped, COMBINED) - group_sum(ungrouped), panel, rtol=0, atol=tolerance)
    np.testing.assert_allclose(rgb(ungrouped, COMBINED), combined, rtol=0, atol=tolerance)


@pytest.mark.parametrize("group", GROUPS)
def test_a_group_pass_is_the_render_of_its_emitters_alone(renders, group):
    """Same settings and seed, but switching the others off changes how emitters and light
    paths are chosen: the noise differs, not the expectation. In the full scene a group's
    pass gets only the light samples and light paths that chose its emitters (the dim rim
    spot few of them), so it is the noisier image: at these settings its 4x4-pixel block
    means differ between seeds 7 and 8 by 4-25% RMS (of the mean; the sky least, the rim
    most) while the renders alone differ by 1-3%, and the pass and the render alone differ
    by 2-18%. Tolerance: the image mean within 10%, the block means within 30% RMS."""
    grouped = rgb(renders["missing"], light_group_pass(group).name)
    alone = rgb(renders[group], COMBINED)
    assert alone.mean() > 0.005
    assert grouped.mean() == pytest.approx(alone.mean(), rel=0.1)
    blocks = [image.reshape(HEIGHT // 4, 4, WIDTH // 4, 4, 3).mean(axis=(1, 3)) for image in (grouped, alone)]
    error = np.sqrt(np.mean((blocks[0] - blocks[1]) ** 2)) / blocks[1].mean()
    assert error < 0.3, error


def test_cycles_puts_an_unknown_group_in_none_as_we_do(renders, tmp_path):
    """Cycles' passes for the same scene: the same four, and Combined minus their sum (the
    panel, ungrouped) matches ours within noise (10% of its mean)."""
    scene = group_scene()
    configure_cycles(scene, samples=64, max_bounces=3)
    cycles = render_to_exr(scene, tmp_path / "cycles.exr")
    assert {name for name in cycles if name.startswith("Combined_")} == \
        {light_group_pass(group).name for group in GROUPS}
    ours = rgb(renders["missing"], COMBINED) - group_sum(renders["missing"])
    theirs = rgb(cycles, COMBINED) - group_sum(cycles)
    assert theirs.mean() > 0.01
    assert ours.mean() == pytest.approx(theirs.mean(), rel=0.1)


def test_an_unknown_group_name_is_a_warning():
    group_scene()
    warnings = export_scene().warnings
    assert [w for w in warnings if "light group 'missing' (of Panel)" in w and "Combined only" in w]


def test_light_group_panels_draw_as_cycles():
    """View Layer > Light Groups is Blender's own list (Cycles draws the same one); the
    Object and World panels draw the Light Group search among the view layer's groups and
    the add button, as Cycles' do."""
    from tools.devenv import load_addon
    panels = load_addon().ui.panels
    scene = group_scene()
    configure_vpl(scene)
    view_layer = scene.view_layers[0]
    context = SimpleNamespace(engine=scene.render.engine, view_layer=view_layer, object=bpy.data.objects["Panel"],
                              world=scene.world, scene=scene)
    assert bpy.types.VIEWLAYER_PT_layer_passes_lightgroups.poll(context)
    assert panels.VPL_PT_object_light_group.poll(context) and panels.VPL_PT_world_light_group.poll(context)

    def drawn(draw):
        calls = []

        class Layout(SimpleNamespace):
            enabled = True

            def row(self, **_):
                return self

            column = row

            def prop_search(self, data, name, search_data, search_name, **kw):
                calls.append(("search", data, name, search_data, search_name, kw.get("text")))

            def operator(self, name, **_):
                calls.append(("operator", name, self.enabled))
                return SimpleNamespace(name=None)

        draw(SimpleNamespace(layout=Layout()), context)
        return calls

    for panel, owner in ((panels.VPL_PT_object_light_group, context.object),
                         (panels.VPL_PT_world_light_group, context.world)):
        calls = drawn(panel.draw)
        assert calls[0] == ("search", owner, "lightgroup", view_layer, "lightgroups", "Light Group")
        # The add button is on where the name is not among the view layer's groups.
        assert calls[1] == ("operator", "scene.view_layer_add_lightgroup", owner.lightgroup == "missing")
    assert drawn(bpy.types.CYCLES_OBJECT_PT_lightgroup.draw) == drawn(panels.VPL_PT_object_light_group.draw)


def test_the_command_line_writes_the_group_passes(tmp_path):
    """A scene script that adds light groups: ./vpl-render writes their passes to the
    multilayer EXR."""
    from test_cli import TINY, run
    script = tmp_path / "groups.py"
    script.write_text(f"import sys\nsys.path.insert(0, {str(CORNELL_BOX.parent)!r})\n"
                      "from cornell_box import build as _build\n"
                      "def build(scene):\n"
                      "    _build(scene)\n"
                      "    scene.view_layers[0].lightgroups.add(name='lamps')\n"
                      "    for obj in scene.objects:\n"
                      "        obj.lightgroup = 'lamps'\n")
    result = run(["--scene", str(script), "--resolution", "12x12", "--", *TINY], tmp_path)
    assert result.returncode == 0, result.stderr
    passes = passes_from_exr(tmp_path / "out" / "groups.exr")
    lamps = passes[light_group_pass("lamps").name]
    np.testing.assert_allclose(lamps, passes[COMBINED][..., :3], rtol=0, atol=1e-5 * passes[COMBINED].max())
