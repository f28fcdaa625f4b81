"""Presets of the user's own: Python files under the user's scripts/presets folder, saved
with the + next to the preset menu, listed after the built-in presets, removed with -."""
from pathlib import Path
from types import SimpleNamespace

import bpy
import pytest

from blender_util import reset_blender
from tools.devenv import load_addon

MENU = "VPL_MT_presets"
CHANGED = dict(aa_samples=7, distribution="REJECTION", camera_points=512, clamp=0.25, use_local=True,
               local_method="KOLLIG_KELLER", max_bounces=3)


class LayoutRecorder:
    """A stand-in for a UILayout that records what is drawn: (kind, id, text, properties)."""

    def __init__(self):
        self.drawn = []

    def row(self, **kwargs):
        return self

    column = row

    def separator(self, **kwargs):
        self.drawn.append(("separator", None, None, None))

    def label(self, text="", **kwargs):
        self.drawn.append(("label", None, text, None))

    def menu(self, idname, text="", **kwargs):
        self.drawn.append(("menu", idname, text, None))

    def operator(self, idname, text="", icon='NONE', **kwargs):
        props = SimpleNamespace(icon=icon)
        self.drawn.append(("operator", idname, text, props))
        return props


@pytest.fixture
def addon():
    return load_addon()


@pytest.fixture
def presets_folder(tmp_path, monkeypatch):
    """The user's presets of this extension, in a folder of the test's own."""
    monkeypatch.setenv("BLENDER_USER_RESOURCES", str(tmp_path))
    assert Path(bpy.utils.user_resource('SCRIPTS')).is_relative_to(tmp_path)   # never the real profile
    yield tmp_path / "scripts" / "presets" / "vpl_render" / "sampling"
    getattr(bpy.types, MENU).bl_label = "VPL Presets"


def menu_entries(addon):
    """The menu's operator entries: (operator, text, properties)."""
    menu, layout = addon.ui.panels.VPL_MT_presets, LayoutRecorder()
    # The menu's own drawing code and Blender's preset listing, on an instance drawing into the recorder.
    stand_in = type("MenuStandIn", (), dict(
        layout=layout, bl_idname=menu.bl_idname, preset_subdir=menu.preset_subdir,
        preset_operator=menu.preset_operator, draw=menu.draw,
        draw_preset=bpy.types.Menu.draw_preset, path_menu=bpy.types.Menu.path_menu))()
    stand_in.draw(None)
    return [(idname, text, props) for kind, idname, text, props in layout.drawn if kind == "operator"]


def quality(addon, scene):
    return {name: getattr(scene.vpl, name) for name in addon.properties.PRESET_SETTINGS}


def test_a_saved_preset_holds_the_quality_settings_and_applies_them(addon, presets_folder):
    scene = reset_blender()
    for name, value in CHANGED.items():
        setattr(scene.vpl, name, value)
    scene.vpl.seed = 5
    saved = quality(addon, scene)
    assert bpy.ops.render.vpl_preset_add(name="My Look") == {'FINISHED'}
    path = presets_folder / "My_Look.py"
    assert [p.name for p in presets_folder.iterdir()] == ["My_Look.py"]
    lines = [line for line in path.read_text().splitlines() if line.startswith("vpl.")]
    assert [line.partition(" = ")[0] for line in lines] == [f"vpl.{name}" for name in addon.properties.PRESET_SETTINGS]

    # Back to the defaults, another seed: the preset sets the quality, not the seed.
    bpy.ops.render.vpl_reset_settings()
    scene.vpl.seed = 9
    assert quality(addon, scene) != saved
    assert bpy.ops.script.execute_preset(filepath=str(path), menu_idname=MENU) == {'FINISHED'}
    assert quality(addon, scene) == saved and scene.vpl.seed == 9

    # The built-in presets still apply over it.
    bpy.ops.render.vpl_apply_preset(preset="FINAL")
    final = addon.vpl_engine.Settings(**addon.properties.PRESETS["FINAL"][2], seed=9)
    assert addon.properties.to_settings(scene.vpl) == final


def test_the_menu_lists_the_built_in_presets_then_the_saved_ones(addon, presets_folder):
    reset_blender()
    builtin = [("render.vpl_apply_preset", name) for name, _, _ in addon.properties.PRESETS.values()]
    assert [(idname, text) for idname, text, _ in menu_entries(addon)] == builtin   # none saved yet
    for name in ("Studio", "Draft"):
        bpy.ops.render.vpl_preset_add(name=name)
    entries = menu_entries(addon)
    assert [(idname, text) for idname, text, _ in entries] == builtin + [
        ("script.execute_preset", "Draft"), ("script.execute_preset", "Studio")]
    draft = entries[len(builtin)][2]
    assert draft.filepath == str(presets_folder / "Draft.py") and draft.menu_idname == MENU


def test_minus_removes_the_saved_preset_last_chosen_and_only_that(addon, presets_folder):
    reset_blender()
    for name in ("Studio", "Draft"):
        bpy.ops.render.vpl_preset_add(name=name)
    bpy.ops.script.execute_preset(filepath=str(presets_folder / "Studio.py"), menu_idname=MENU)
    assert bpy.ops.render.vpl_preset_add(remove_active=True) == {'FINISHED'}
    assert sorted(p.name for p in presets_folder.iterdir()) == ["Draft.py"]
    # After a built-in preset, - has no preset of the user's to remove: Draft stays.
    bpy.ops.script.execute_preset(filepath=str(presets_folder / "Draft.py"), menu_idname=MENU)
    bpy.ops.render.vpl_apply_preset(preset="PREVIEW")
    assert bpy.ops.render.vpl_preset_add(remove_active=True) == {'CANCELLED'}
    assert sorted(p.name for p in presets_folder.iterdir()) == ["Draft.py"]


@pytest.mark.parametrize("name", ["", "   ", "Final", "glossy interior"])
def test_a_preset_needs_a_name_of_its_own(addon, presets_folder, name):
    reset_blender()
    assert bpy.ops.render.vpl_preset_add(name=name) == {'CANCELLED'}
    assert not presets_folder.exists() or not any(presets_folder.iterdir())


def test_plus_and_minus_sit_next_to_the_preset_menu(addon):
    layout = LayoutRecorder()
    panel = addon.ui.panels.CLASSES[0]
    panel.draw_header_preset(SimpleNamespace(layout=layout), None)
    assert [(kind, idname) for kind, idname, _, _ in layout.drawn] == [
        ("menu", MENU), ("operator", "render.vpl_preset_add"), ("operator", "render.vpl_preset_add"),
        ("operator", "render.vpl_reset_settings")]
    add, remove = layout.drawn[1][3], layout.drawn[2][3]
    assert (add.icon, remove.icon) == ('ADD', 'REMOVE')
    assert not getattr(add, "remove_active", False) and remove.remove_active
