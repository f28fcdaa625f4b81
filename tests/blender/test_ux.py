"""What users see: presets, render feedback, material previews, viewport rendering, the
Show VPLs and Render Comparison operators."""
import mmap
import threading
import time
from types import SimpleNamespace

import bpy
import numpy as np
import pytest

from blender_util import (add_camera, add_light, add_plane, configure_cycles, configure_vpl, diffuse_material, render_to_exr,
                          reset_blender, set_resolution)
from tools.devenv import load_addon
from vpl_engine.passes import COMBINED
from vpl_engine.settings import FIELDS, Settings

SIZE = 16


@pytest.fixture
def addon():
    return load_addon()


def lit_plane_scene(**settings):
    """A white plane under a point light seen from above, with a red wall for indirect light."""
    scene = reset_blender()
    set_resolution(scene, SIZE, SIZE)
    add_plane(scene, size=4.0, material=diffuse_material((0.8, 0.8, 0.8)))
    wall = add_plane(scene, size=4.0, location=(1.5, 0.0, 1.0), material=diffuse_material((0.8, 0.1, 0.1), "Red"),
                     name="Wall")
    wall.rotation_euler = (0.0, 1.5708, 0.0)
    add_light(scene, "POINT", (0.0, 0.0, 2.0), name="Lamp", energy=200.0)
    add_camera(scene, (0.0, 0.0, 3.0), (0.0, 0.0, 0.0), lens=50.0)
    configure_vpl(scene, auto_samples=False, **{**dict(distribution="LIGHT_TRACING", use_local=False, aa_samples=1, num_vpls=32, vpl_passes=2, max_bounces=1, seed=3), **settings})
    return scene


# ---------------------------------------------------------------------- presets
def test_every_preset_is_valid_and_sets_the_same_settings(addon):
    presets = addon.properties.PRESETS
    assert {"PREVIEW", "FINAL", "GLOSSY_INTERIOR"} <= set(presets)
    keys = set(FIELDS) - set(addon.properties.NOT_PRESET)
    for key, (name, description, values) in presets.items():
        assert name and description, key
        assert set(values) == keys, key   # each preset says something about every quality setting
        Settings(**values)                # raises SettingsError if a value is out of range
    distinct = {tuple(sorted(values.items())) for _, _, values in presets.values()}
    assert len(distinct) == len(presets)


def test_applying_a_preset_does_not_depend_on_what_was_set_before(addon):
    scene = reset_blender()
    scene.vpl.seed, scene.vpl.threads = 7, 1
    assert bpy.ops.render.vpl_apply_preset(preset="FINAL") == {'FINISHED'}
    final = addon.properties.to_settings(scene.vpl)
    bpy.ops.render.vpl_apply_preset(preset="GLOSSY_INTERIOR")
    scene.vpl.use_vsl, scene.vpl.clamp = True, 3.0
    bpy.ops.render.vpl_apply_preset(preset="FINAL")
    assert addon.properties.to_settings(scene.vpl) == final
    assert final == addon.vpl_engine.Settings(**addon.properties.PRESETS["FINAL"][2], seed=7, threads=1)


def test_the_preset_menu_offers_every_preset(addon):
    entries = []

    class Layout:
        def operator(self, idname, text=""):
            entry = SimpleNamespace(idname=idname, text=text)
            entries.append(entry)
            return entry

    addon.ui.panels.VPL_MT_presets.draw(SimpleNamespace(layout=Layout()), None)
    presets = addon.properties.PRESETS
    assert [(e.idname, e.text, e.preset) for e in entries] == [
        ("render.vpl_apply_preset", name, key) for key, (name, _, _) in presets.items()]


# ---------------------------------------------------------------------- feedback during a render
def test_stats_line_has_stage_vpls_acceptance_rays_and_time_left(addon):
    report = addon.vpl_engine.RenderReport(plan=None, vpls_done=1000, vpls_total=4000, rays=5_000_000, distribution=dict(
        method="REJECTION", acceptance_rate=0.125, useful_fraction=0.5))
    line = addon.engine.stats_line("VPL pass 2/4", report, fraction=0.25, elapsed=10.0)
    assert line == "VPL pass 2/4 | 12.5% accepted, 50% useful | VPLs 1,000/4,000 | 0.50 M rays/s | 30s left"
    # The core's own text may already carry the distribution's summary: not repeated.
    core_text = "VPL pass 2/4, 900 VPLs, 12.5% accepted, 50% useful"
    assert addon.engine.stats_line(core_text, report, 0.25, 10.0).count("accepted") == 1
    assert addon.engine.stats_line("Direct light", None, 1.0, 0.0) == "Direct light"
    assert [addon.engine.duration(s) for s in (4.4, 65, 3725)] == ["4s", "1m 05s", "1h 02m"]


def test_process_memory_is_read():
    """The resident memory the engine reports is the kernel's VmRSS (a fresh allocation
    need not raise it: Blender's allocator reuses pages earlier tests freed)."""
    engine = load_addon().engine
    resident = engine.process_memory()
    with open("/proc/self/status") as status:
        vm_rss = next(int(line.split()[1]) << 10 for line in status if line.startswith("VmRSS:"))
    assert resident > 0 and abs(resident - vm_rss) < 16 << 20


def test_feedback_drives_progress_stats_memory_and_the_progressive_image(addon):
    calls = []
    engine = SimpleNamespace(
        update_progress=lambda f: calls.append(("progress", f)),
        update_stats=lambda a, b: calls.append(("stats", b)),
        update_memory_stats=lambda memory_used, memory_peak: calls.append(("memory", memory_used, memory_peak)),
        update_result=lambda result: calls.append(("result", result)))
    clock = iter([100.0, 104.0, 108.0]).__next__
    session = SimpleNamespace(report=addon.vpl_engine.RenderReport(plan=None, vpls_done=0, vpls_total=100,
                                                                   rays=2_000_000))
    feedback = addon.engine.Feedback(engine, session, clock=clock)
    feedback.result = "RESULT"
    feedback.layer = SimpleNamespace(passes=SimpleNamespace(find_by_name=lambda name, view: None))
    feedback(0.5, "Direct light, sample 1/2", None)
    # 32 MiB more for the render, in fresh pages (malloc may reuse resident freed memory).
    held = mmap.mmap(-1, 32 << 20)
    held.write(b"\1" * (32 << 20))
    feedback(0.75, "VPL pass 1/2 done", {COMBINED: np.zeros((2, 2, 4), np.float32)})
    held.close()
    assert calls[0] == ("progress", 0.5) and calls[1] == ("stats", "Direct light, sample 1/2 | VPLs 0/100 | "
                                                                     "0.50 M rays/s | 4s left")
    memory = [c for c in calls if c[0] == "memory"]
    assert len(memory) == 2 and memory[1][1] >= 16 and memory[1][2] >= memory[0][2]
    assert calls[-1] == ("result", "RESULT")   # a partial image refines the Render window
    assert sum(c[0] == "result" for c in calls) == 1


def test_a_render_reports_stats_memory_and_keeps_its_vpls(addon, tmp_path):
    scene = lit_plane_scene(distribution="REJECTION", camera_points=16)
    lines = []

    def record(*stats):
        lines.extend(s for s in stats if isinstance(s, str))

    bpy.app.handlers.render_stats.append(record)
    try:
        render_to_exr(scene, tmp_path / "stats.exr")
    finally:
        bpy.app.handlers.render_stats.remove(record)
    text = "\n".join(lines)
    assert "Exporting scene" in text
    for part in ("VPLs ", "% accepted", " M rays/s", " left", "Done: emission", "direct 1 spp", "global 2 passes", " CPU)"):
        assert part in text, part
    last = addon.engine.last_render
    assert last.scene == scene.name and len(last.report.vpl_set) > 0 and last.radius > 0
    assert last.report.stage == "done" and set(last.report.stages_run) >= {"direct", "global"}


# ---------------------------------------------------------------------- material previews
def render_material_preview(addon, material, monkeypatch):
    """Blender's own material preview job (the spheres in the Material tab) rendered by this
    engine: -> (seconds inside render(), settings the core got, (H, W, 4) preview pixels).

    ed.lib_id_generate_preview renders on a job thread; headless nothing ends that job,
    so the test waits for this engine's render() to return and the pixels to arrive."""
    done, seen = threading.Event(), {}
    engine_cls, session_render = addon.engine.VPLRenderEngine, addon.vpl_engine.Session.render
    original = engine_cls.render

    def spy_render(session, settings, *args):
        seen["settings"] = settings
        return session_render(session, settings, *args)

    def timed(self, depsgraph):
        start = time.perf_counter()
        original(self, depsgraph)
        seen.update(seconds=time.perf_counter() - start, is_preview=self.is_preview)
        done.set()

    monkeypatch.setattr(addon.vpl_engine.Session, "render", spy_render)
    monkeypatch.setattr(engine_cls, "render", timed)
    with bpy.context.temp_override(id=material):
        assert bpy.ops.ed.lib_id_generate_preview() == {'FINISHED'}
    assert done.wait(120), "the preview render did not run"
    preview = material.preview
    # Blender copies the result into the preview after render(), on its job thread, which
    # a loaded machine may run late; take the pixels once two reads agree.
    pixels = None
    for _ in range(1200):
        latest = np.array(preview.image_pixels_float[:], np.float32)
        if latest.any() and pixels is not None and np.array_equal(latest, pixels):
            break
        pixels = latest
        time.sleep(0.05)
    width, height = preview.image_size
    return seen, pixels.reshape(height, width, 4)[::-1]


def test_material_preview_renders_with_cheap_settings(addon, monkeypatch):
    scene = reset_blender()
    scene.render.engine = "VPL_RENDER"
    red = diffuse_material((0.8, 0.05, 0.05), "Red")
    seen, pixels = render_material_preview(addon, red, monkeypatch)
    assert seen["is_preview"]
    print(f"material preview {pixels.shape[1]}x{pixels.shape[0]}: {seen['seconds']:.2f} s in render()")
    expected = addon.properties.MATERIAL_PREVIEW
    assert {name: getattr(seen["settings"], name) for name in expected} == expected
    # The sphere in the middle is red and lit (the preview is display-referred: AgX
    # desaturates it), the checkered backdrop around it grey.
    h, w = pixels.shape[:2]
    centre = pixels[h // 3: 2 * h // 3, w // 3: 2 * w // 3, :3].mean(axis=(0, 1))
    corner = pixels[: h // 8, : w // 8, :3].mean(axis=(0, 1))
    assert centre[0] > 0.3 and centre[0] > 1.5 * max(centre[1], centre[2])
    assert corner.max() < 1.3 * corner.min()


# ---------------------------------------------------------------------- viewport rendered mode
def export_camera_of(scene):
    addon = load_addon()
    return addon.export.camera.export_camera(bpy.context.evaluated_depsgraph_get(), [])


@pytest.mark.parametrize("kind", ["PERSP", "ORTHO"])
def test_viewport_camera_matches_the_scene_camera_it_is_built_from(addon, kind):
    """A 3D view looking through the camera has the camera's matrices: the viewport camera
    built from them must give the exported camera's rays."""
    from vpl_engine.camera import camera_rays
    scene = lit_plane_scene()
    set_resolution(scene, 40, 24)
    camera = scene.camera
    camera.location, camera.rotation_euler = (0.3, -2.0, 1.5), (1.0, 0.1, 0.2)
    camera.data.type = kind
    camera.data.ortho_scale = 3.0
    camera.data.clip_start, camera.data.clip_end = 0.25, 40.0
    bpy.context.view_layer.update()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    window = camera.calc_matrix_camera(depsgraph, x=40, y=24)
    view = addon.viewport.View(tuple(map(tuple, camera.matrix_world.inverted())), tuple(map(tuple, window)),
                               kind == "PERSP", 40, 24)
    ours, exported = view.camera(), export_camera_of(scene)
    assert (ours.width, ours.height, ours.orthographic) == (40, 24, kind == "ORTHO")
    assert ours.clip_start == pytest.approx(0.25, rel=1e-6) and ours.clip_end == pytest.approx(40.0, rel=1e-6)
    x, y = np.meshgrid(np.arange(40) + 0.5, np.arange(24) + 0.5)
    for a, b in zip(camera_rays(ours, x.ravel(), y.ravel()), camera_rays(exported, x.ravel(), y.ravel())):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)


def test_orthographic_view_with_a_near_plane_behind_it_moves_back(addon):
    """Blender's orthographic 3D view clips from -clip_end/2: the camera steps back so its
    near plane is at 0 and covers the same world-space rays."""
    from vpl_engine.camera import camera_rays
    near, far = -50.0, 50.0
    window = np.diag([0.5, 0.5, -2.0 / (far - near), 1.0])
    window[2, 3] = -(far + near) / (far - near)
    view = np.eye(4)
    view[:3, 3] = (0.0, 0.0, -10.0)   # view point at z = 10 looking down -z
    camera = addon.viewport.viewport_camera(view, window, 8, 8, False)
    assert camera.clip_start == 0.0 and camera.clip_end == pytest.approx(100.0)
    origins, directions, tmax = camera_rays(camera, np.array([4.0]), np.array([4.0]))
    np.testing.assert_allclose(origins[0], (0.0, 0.0, 60.0), atol=1e-9)     # 10 - near
    np.testing.assert_allclose(directions[0], (0.0, 0.0, -1.0), atol=1e-12)
    assert tmax[0] == pytest.approx(100.0)


def test_viewport_steps_go_from_coarse_and_cheap_to_the_scene_settings(addon):
    viewport = addon.viewport
    settings = Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", aa_samples=8, num_vpls=5000, vpl_passes=4, max_bounces=6)
    steps = viewport.plan_steps(settings, 400, 300)
    assert [(w, h) for w, h, _ in steps] == [(50, 38), (100, 75), (200, 150), (400, 300)]
    assert steps[-1][2] == settings
    for _, _, step in steps:
        for name in ("aa_samples", "num_vpls", "vpl_passes", "max_bounces"):
            assert getattr(step, name) <= getattr(settings, name)
    costs = [w * h * s.aa_samples * s.num_vpls for w, h, s in steps]
    assert costs == sorted(costs) and costs[0] * 1000 < costs[-1]
    # Never above what the user asked for, and a tiny view has no duplicate sizes.
    cheap = Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", aa_samples=1, num_vpls=16, vpl_passes=1, max_bounces=1)
    assert all(s.num_vpls == 16 for _, _, s in viewport.plan_steps(cheap, 400, 300))
    tiny = viewport.plan_steps(settings, 3, 2)
    assert [(w, h) for w, h, _ in tiny] == [(1, 1), (2, 1), (3, 2)] and tiny[-1][2] == settings


def test_viewport_job_refines_to_the_final_render_and_restarts_on_edits(addon):
    viewport = addon.viewport
    scene = lit_plane_scene()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    camera = scene.camera
    window = camera.calc_matrix_camera(depsgraph, x=24, y=16)
    view = viewport.View(tuple(map(tuple, camera.matrix_world.inverted())), tuple(map(tuple, window)), True, 24, 16)
    exported = addon.export.build_scene(depsgraph, camera=view.camera())
    settings = addon.properties.to_settings(scene.vpl)

    session = addon.vpl_engine.Session(exported)
    job = viewport.ViewportJob(session, exported, addon.vpl_engine.Changes.all(), settings, view)
    versions = []
    publish = job.publish
    job.publish = lambda passes: (publish(passes), versions.append(passes[COMBINED].shape[:2]))
    job.run()   # synchronously: the same code the thread runs
    assert job.error is None and job.finished.is_set()
    assert versions[0] == (2, 3) and versions[-1] == (16, 24)
    heights = [h for h, _ in versions]
    assert heights == sorted(heights)
    final = addon.vpl_engine.render(exported, settings)[COMBINED]
    np.testing.assert_array_equal(job.latest()[1], final)   # the last step is the full render
    # Every step is a new camera of the same scene: one Embree scene, one light sampler.
    assert session.builds["accel"] == session.builds["lights"] == 1

    render = viewport.ViewportRender()
    try:
        exporter = render.exporter
        assert render.update(*exporter.export(bpy.context.evaluated_depsgraph_get(), camera=view.camera()),
                             settings=settings, view=view)
        first = render.job
        # The same inputs again (a redraw, or view_update after a selection): no restart.
        assert not render.update(*exporter.export(bpy.context.evaluated_depsgraph_get(), camera=view.camera()),
                                 settings=settings, view=view) and render.job is first
        # view_update exports with the view's camera: a new camera alone is the view's business.
        assert not render.update(*exporter.export(bpy.context.evaluated_depsgraph_get(), camera=view.camera(12, 8)))
        assert render.job is first
        # An edit restarts; the old job stops within a batch.
        bpy.data.objects["Lamp"].location.x = 0.5
        bpy.context.view_layer.update()
        assert render.update(*exporter.export(bpy.context.evaluated_depsgraph_get(), camera=view.camera()))
        assert render.job is not first
        assert first.finished.wait(60) and first.stopping.is_set()
        # Orbiting: a new view, no export, the session keeps its Embree scene.
        moved = viewport.View(view.view_matrix, view.window_matrix, True, 30, 20)
        second = render.job
        assert render.update(view=moved) and render.job is not second
        assert render.job.finished.wait(60) and render.job.error is None
        assert render.job.latest()[1].shape == (20, 30, 4) and not render.busy
        assert render.session.builds["accel"] == 1 and render.session.builds["lights"] == 2   # the lamp moved
    finally:
        render.stop()


def test_view_update_and_view_draw_drive_the_viewport_job(addon):
    """The engine's viewport callbacks with Blender's context stood in for (no GPU here:
    uploading and drawing the texture are recorded instead)."""
    scene = lit_plane_scene()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    camera = scene.camera
    region = SimpleNamespace(width=24, height=16)
    region_data = SimpleNamespace(view_matrix=camera.matrix_world.inverted(), is_perspective=True,
                                  window_matrix=camera.calc_matrix_camera(depsgraph, x=24, y=16))
    context = SimpleNamespace(region=region, region_data=region_data)
    drawn, stats = [], []
    engine_cls = addon.engine.VPLRenderEngine
    fake = SimpleNamespace(viewport=None, texture=None, texture_key=None, update_stats=lambda a, b: stats.append(b),
                           upload=lambda image: image, draw_texture=lambda scene, region: drawn.append(fake.texture),
                           tag_redraw=lambda: None)
    engine_cls.view_update(fake, context, depsgraph)
    job = fake.viewport.job
    try:
        assert job.finished.wait(60) and job.error is None
        engine_cls.view_draw(fake, context, depsgraph)
        assert drawn[-1].shape == (16, 24, 4) and stats[-1].startswith("Done")
        np.testing.assert_array_equal(drawn[-1], job.latest()[1])
        engine_cls.view_draw(fake, context, depsgraph)   # a redraw: no restart, no new upload
        assert fake.viewport.job is job and drawn[-1] is drawn[-2]
        region.width = 30                                # the view changed: a new job
        engine_cls.view_draw(fake, context, depsgraph)
        assert fake.viewport.job is not job
    finally:
        fake.viewport.stop()


# ---------------------------------------------------------------------- operators
def test_show_vpls_makes_points_of_the_last_vpl_set(addon, tmp_path):
    scene = lit_plane_scene(num_vpls=64, vpl_passes=1)
    render_to_exr(scene, tmp_path / "vpls.exr")
    vpl_set = addon.engine.last_render.report.vpl_set
    assert bpy.ops.render.vpl_show_vpls() == {'FINISHED'}
    obj = bpy.data.objects["VPLs"]
    mesh = obj.data
    count = len(vpl_set)
    assert count > 10 and len(mesh.vertices) == count and obj.hide_render
    positions = np.empty(count * 3, np.float32)
    mesh.vertices.foreach_get("co", positions)
    np.testing.assert_array_equal(positions.reshape(-1, 3), vpl_set.position)
    power = np.empty(count * 4, np.float32)
    mesh.attributes["power"].data.foreach_get("color", power)
    np.testing.assert_array_equal(power.reshape(-1, 4)[:, :3], vpl_set.power)
    depth = np.empty(count, np.int32)
    mesh.attributes["depth"].data.foreach_get("value", depth)
    np.testing.assert_array_equal(depth, vpl_set.depth)
    # The modifier turns them into a point cloud with the same number of points.
    depsgraph = bpy.context.evaluated_depsgraph_get()
    clouds = [i.object for i in depsgraph.object_instances if i.object.type == "POINTCLOUD"
              and i.object.original == obj]
    assert len(clouds) == 1 and len(clouds[0].data.points) == count
    # Running it again replaces the points instead of adding another object.
    bpy.ops.render.vpl_show_vpls()
    assert len([o for o in bpy.data.objects if o.name.startswith("VPLs")]) == 1


@pytest.mark.parity
def test_render_comparison_puts_vpl_and_cycles_side_by_side(addon, tmp_path):
    scene = lit_plane_scene(aa_samples=2, num_vpls=64)
    configure_cycles(scene, samples=16, max_bounces=1)
    scene.cycles.samples = 3
    scene.render.engine = "VPL_RENDER"
    image_settings = scene.render.image_settings
    image_settings.file_format, image_settings.color_depth = "PNG", "8"
    assert bpy.ops.render.vpl_comparison(cycles_samples=16) == {'FINISHED'}
    # Everything the operator changed for its renders is back.
    assert scene.render.engine == "VPL_RENDER" and scene.cycles.samples == 3
    assert (image_settings.file_format, image_settings.color_depth) == ("PNG", "8")
    image = bpy.data.images["VPL | Cycles"]
    assert tuple(image.size) == (2 * SIZE, SIZE)
    pixels = np.empty(2 * SIZE * SIZE * 4, np.float32)
    image.pixels.foreach_get(pixels)
    side_by_side = pixels.reshape(SIZE, 2 * SIZE, 4)[::-1]   # rows top-down
    vpl = render_to_exr(scene, tmp_path / "vpl.exr", multilayer=False)[COMBINED]
    np.testing.assert_array_equal(side_by_side[:, :SIZE], vpl)
    configure_cycles(scene, samples=16, max_bounces=1)
    cycles = render_to_exr(scene, tmp_path / "cycles.exr", multilayer=False)[COMBINED]
    np.testing.assert_allclose(side_by_side[:, SIZE:].mean(axis=(0, 1)), cycles.mean(axis=(0, 1)), rtol=0.02)
    # Both engines render the same light: the halves agree on average.
    np.testing.assert_allclose(side_by_side[:, :SIZE, :3].mean(), side_by_side[:, SIZE:, :3].mean(), rtol=0.1)


def test_readme_presets_table_matches_the_presets(addon):
    from tools.devenv import REPO
    rows = {}
    for line in (REPO / "README.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and cells[0].startswith("**"):
            rows[cells[0].strip("*")] = cells[2]
    presets = addon.properties.PRESETS
    assert list(rows) == [name for name, _, _ in presets.values()]
    for name, _, values in presets.values():
        shown = {}
        for item in rows[name].split(", "):
            key, _, text = item.strip("`").partition("=")
            shown[key] = {"on": True, "off": False}.get(text, text)
        changed = {k: v for k, v in values.items() if v != FIELDS[k].default}
        assert shown == {k: v if isinstance(v, bool) else str(v) for k, v in changed.items()}, name
