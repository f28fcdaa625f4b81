"""The Blender-facing shell: registration, settings properties, panels, failures, cancel."""
import sys
from types import SimpleNamespace

import bpy
import numpy as np
import pytest

from blender_util import (add_camera, add_light, add_plane, configure_vpl, diffuse_material, render_to_exr, reset_blender,
                          set_resolution)
from tools.devenv import PACKAGE, REPO, load_addon, unload_addon
import vpl_engine
from vpl_engine.passes import COMBINED, COMPONENTS
from vpl_engine.settings import FIELDS

SIZE = 16


def lit_plane_scene():
    """A white plane under a point light, seen from above: every pixel is lit directly."""
    scene = reset_blender()
    set_resolution(scene, SIZE, SIZE)
    add_plane(scene, size=4.0, material=diffuse_material((0.8, 0.8, 0.8)))
    add_light(scene, "POINT", (0.0, 0.0, 2.0), name="Lamp", energy=200.0)
    add_camera(scene, (0.0, 0.0, 3.0), (0.0, 0.0, 0.0), lens=50.0)
    configure_vpl(scene, auto_samples=False, use_local=False, distribution="LIGHT_TRACING", aa_samples=1, num_vpls=16, vpl_passes=2, max_bounces=1, seed=3)
    return scene


@pytest.fixture
def addon():
    module = load_addon()
    yield module
    load_addon()   # leave it registered for the other tests


def test_the_addon_runs_the_same_core_modules_the_tests_import(addon):
    assert addon.vpl_engine is vpl_engine and vpl_engine.Scene is sys.modules[PACKAGE].vpl_engine.Scene
    prefix = f"{PACKAGE}."
    aliases = [name for name in sys.modules if name.startswith(f"{prefix}vpl_engine.")]
    assert f"{prefix}vpl_engine.passes" in aliases   # engine.py imports it by that name
    for name in aliases:
        assert sys.modules[name] is sys.modules[name.removeprefix(prefix)], name
    assert vpl_engine.distribute.__spec__.name == "vpl_engine.distribute"   # its lazy relative imports rely on it


def test_register_unregister_twice(addon):
    scene = reset_blender()
    for _ in range(2):
        unload_addon()
        assert not hasattr(bpy.types.Scene, "vpl")
        with pytest.raises(TypeError):
            scene.render.engine = "VPL_RENDER"
        load_addon()
        scene.render.engine = "VPL_RENDER"
        assert scene.render.engine == "VPL_RENDER" and scene.vpl.num_vpls == FIELDS["num_vpls"].default


def test_every_setting_is_a_described_property_with_the_core_defaults(addon):
    scene = reset_blender()
    rna = scene.vpl.bl_rna.properties
    for name, field in FIELDS.items():
        prop = rna[name]
        assert prop.description.strip(), name
        assert prop.description == field.description
        if field.minimum is not None:
            assert prop.hard_min == pytest.approx(field.minimum) and prop.soft_min == pytest.approx(field.minimum)
        if field.maximum is not None:
            assert prop.hard_max == pytest.approx(field.maximum) and prop.soft_max == pytest.approx(field.maximum)
        if field.choices:
            assert tuple(item.identifier for item in prop.enum_items) == field.choices
    assert addon.properties.to_settings(scene.vpl) == addon.vpl_engine.Settings()


def test_settings_round_trip_through_the_properties(addon):
    scene = reset_blender()
    values = dict(clamp=0.3, vsl_radius=0.0123, distribution="METROPOLIS", use_local=True, num_vpls=777)
    addon.properties.apply_settings(scene.vpl, values)
    settings = addon.properties.to_settings(scene.vpl)
    for name, value in values.items():
        assert getattr(settings, name) == value   # floats come back as typed, not as float32


def test_readme_settings_table_matches_the_fields():
    rows = {}
    for line in (REPO / "README.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and cells[0].startswith("`") and cells[0].strip("`") in FIELDS:
            rows[cells[0].strip("`")] = cells
    assert list(rows) == list(FIELDS)
    for name, (_, default, _, description) in rows.items():
        field = FIELDS[name]
        expected = ("on" if field.default else "off") if isinstance(field.default, bool) else f"`{field.default}`"
        assert (default, description) == (expected, field.description), name


def test_reset_operator_restores_the_defaults(addon):
    scene = reset_blender()
    scene.vpl.num_vpls = 5
    scene.vpl.distribution = "REJECTION"
    assert bpy.ops.render.vpl_reset_settings() == {'FINISHED'}
    assert addon.properties.to_settings(scene.vpl) == addon.vpl_engine.Settings()


class LayoutRecorder:
    """Stands in for a panel's UILayout: records the properties drawn."""
    def __init__(self, drawn):
        self.drawn = drawn

    def column(self, **kwargs):
        return LayoutRecorder(self.drawn)

    row = column

    def prop(self, data, name, **kwargs):
        assert hasattr(data, name)
        self.drawn.append(name)

    def operator(self, idname, **kwargs):
        self.drawn.append(idname)
        return SimpleNamespace()   # the operator's properties, which a panel may set

    def menu(self, idname, **kwargs):
        self.drawn.append(idname)


def test_panels_draw_every_setting_once_for_this_engine_only(addon):
    scene = reset_blender()
    drawn = []
    for cls in addon.ui.panels.CLASSES:
        assert cls.poll(SimpleNamespace(engine="VPL_RENDER")) and not cls.poll(SimpleNamespace(engine="CYCLES"))
        panel = SimpleNamespace(layout=LayoutRecorder(drawn), header_property=cls.header_property,
                                properties=cls.properties)
        context = SimpleNamespace(scene=scene, engine="VPL_RENDER")
        for method in ("draw_header", "draw_header_preset", "draw"):
            if hasattr(cls, method):
                getattr(cls, method)(panel, context)
    assert "render.vpl_reset_settings" in drawn
    drawn.remove("render.vpl_reset_settings")
    drawn.remove("VPL_MT_presets")
    drawn.remove("render.vpl_preset_add")   # save a user preset
    drawn.remove("render.vpl_preset_add")   # and remove one
    assert sorted(drawn) == sorted(FIELDS)


def test_performance_panel_has_persistent_data(addon):
    panel = addon.ui.panels.VPL_PT_performance_final_render
    assert panel.bl_parent_id in {cls.__name__ for cls in addon.ui.panels.CLASSES}
    assert getattr(bpy.types, panel.__name__).is_registered
    drawn = []
    panel.draw(SimpleNamespace(layout=LayoutRecorder(drawn)), SimpleNamespace(scene=reset_blender()))
    assert drawn == ["use_persistent_data"]


def test_standard_panels_opt_in_and_out(addon):
    panels = addon.ui.panels
    names = [name for name in panels.STANDARD_PANELS if hasattr(bpy.types, name)]
    assert len(names) >= 20   # the Blender version here has nearly all of them
    assert all("VPL_RENDER" in getattr(bpy.types, name).COMPAT_ENGINES for name in names)
    unload_addon()
    assert not any("VPL_RENDER" in getattr(bpy.types, name).COMPAT_ENGINES for name in names)
    load_addon()
    assert all("VPL_RENDER" in getattr(bpy.types, name).COMPAT_ENGINES for name in names)
    # Other engines keep their own entries.
    assert "CYCLES" in bpy.types.RENDER_PT_format.COMPAT_ENGINES


def test_render_passes_are_registered_with_blender(addon, tmp_path):
    scene = lit_plane_scene()
    passes = render_to_exr(scene, tmp_path / "passes.exr")
    assert list(passes) == [COMBINED, *COMPONENTS]
    assert passes[COMBINED].shape == (SIZE, SIZE, 4)
    assert all(passes[name].shape == (SIZE, SIZE, 3) for name in COMPONENTS)


def test_image_rows_are_not_flipped(addon, tmp_path):
    """A light near the top edge of the frame lights the top rows (EXR rows are top-down)."""
    scene = lit_plane_scene()
    bpy.data.objects["Lamp"].location = (0.0, 1.0, 0.3)   # +Y is up in the camera's view
    image = render_to_exr(scene, tmp_path / "flip.exr")["VPL Direct"].mean(axis=(1, 2))
    assert image[: SIZE // 4].mean() > 3 * image[-SIZE // 4:].mean()


def test_border_render_matches_the_full_frame(addon, tmp_path):
    scene = lit_plane_scene()
    bpy.data.objects["Lamp"].location = (0.7, 0.4, 1.0)   # an asymmetric image
    full = render_to_exr(scene, tmp_path / "full.exr")[COMBINED]
    r = scene.render
    r.use_border, r.use_crop_to_border = True, True
    r.border_min_x, r.border_max_x, r.border_min_y, r.border_max_y = 0.25, 0.75, 0.5, 1.0
    crop = render_to_exr(scene, tmp_path / "crop.exr")[COMBINED]
    # Top half of the frame (Blender's y is bottom-up), middle half of the columns.
    np.testing.assert_array_equal(crop, full[: SIZE // 2, SIZE // 4: 3 * SIZE // 4])
    r.use_crop_to_border = False
    uncropped = render_to_exr(scene, tmp_path / "uncropped.exr")[COMBINED]
    assert uncropped.shape == full.shape
    np.testing.assert_array_equal(uncropped[: SIZE // 2, SIZE // 4: 3 * SIZE // 4], crop)


def test_a_scene_error_is_one_error_report_and_blender_keeps_running(addon, tmp_path, capfd):
    scene = lit_plane_scene()
    scene.camera.data.type = "PANO"   # the exporter refuses panoramic cameras
    with pytest.raises(RuntimeError) as failure:
        bpy.ops.render.render(scene=scene.name)
    lines = {line for line in str(failure.value).splitlines() if line}
    assert len(lines) == 1 and "panoramic" in lines.pop()
    assert "Traceback" not in capfd.readouterr().err
    scene.camera.data.type = "PERSP"
    assert render_to_exr(scene, tmp_path / "after.exr")[COMBINED][..., :3].mean() > 0


def test_an_internal_error_is_reported_without_traceback(addon, tmp_path, capfd, monkeypatch):
    def broken(*args, **kwargs):
        raise ZeroDivisionError("division by zero\nsecond line")

    monkeypatch.setattr(addon.vpl_engine.Session, "render", broken)
    scene = lit_plane_scene()
    with pytest.raises(RuntimeError, match="ZeroDivisionError: division by zero") as failure:
        bpy.ops.render.render(scene=scene.name)
    assert "second line" not in str(failure.value)
    assert "Traceback" not in capfd.readouterr().err
    monkeypatch.undo()
    assert render_to_exr(scene, tmp_path / "after.exr")[COMBINED][..., :3].mean() > 0


def test_scene_warnings_are_reported_once(addon, tmp_path, capfd):
    scene = lit_plane_scene()
    scene.camera.data.dof.use_dof = True
    render_to_exr(scene, tmp_path / "dof.exr")
    out = capfd.readouterr().out
    assert out.count("depth of field") == 1 and "Warning:" in out


def test_no_camera_fails_cleanly(addon):
    scene = lit_plane_scene()
    bpy.data.objects.remove(scene.camera)
    with pytest.raises(RuntimeError, match="camera"):
        bpy.ops.render.render(scene=scene.name)
    assert bpy.context.scene == scene   # still running, same session


def test_cancel_returns_within_one_batch_with_a_valid_partial_image(addon, tmp_path, monkeypatch):
    """Esc as the core sees it: the engine's cancel callback turns True after two reports.

    (RenderEngine.test_break itself is an RNA function: a Python override on the class is
    not what Blender's instance calls, so the callback the engine hands the core is wrapped.)"""
    session_render = addon.vpl_engine.Session.render
    reports = []
    esc_after = 2

    def render_with_esc(session, settings, progress, cancel, *data_passes):
        def counting(fraction, stats, partial):
            reports.append(fraction)
            progress(fraction, stats, partial)
        return session_render(session, settings, counting, lambda: cancel() or len(reports) >= esc_after,
                              *data_passes)

    monkeypatch.setattr(addon.vpl_engine.Session, "render", render_with_esc)
    scene = lit_plane_scene()
    configure_vpl(scene, auto_samples=False, use_local=False, distribution="LIGHT_TRACING", aa_samples=4, vpl_passes=4)
    passes = render_to_exr(scene, tmp_path / "cancelled.exr")
    # The core polls before every batch: at most the batch running at the "Esc" reports.
    assert esc_after <= len(reports) <= esc_after + 1
    assert reports[-1] < 1.0
    combined = passes[COMBINED]
    assert np.all(np.isfinite(combined))
    np.testing.assert_allclose(combined[..., :3], sum(passes[name] for name in COMPONENTS), rtol=1e-6, atol=1e-7)
    assert combined[..., :3].mean() > 0   # the samples done are in the image
