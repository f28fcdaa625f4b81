"""Bad and odd scenes in Blender: each renders sensibly or fails with one clear ERROR,
Blender keeps running; the command line fails with one line and leaves no partial file;
50 frames in one process do not grow memory.
"""
import gc
import os
import subprocess
import tracemalloc

import bpy
import numpy as np
import pytest

from blender_util import (add_camera, add_plane, configure_vpl, diffuse_material, render_to_exr, reset_blender,
                          set_resolution, set_world_color)
from tools import cli
from tools.devenv import REPO, load_addon
from vpl_engine.passes import COMBINED, COMPONENTS

SIZE = 12
TINY = dict(distribution="LIGHT_TRACING", use_local=False, aa_samples=1, num_vpls=32, vpl_passes=1, max_bounces=1, seed=3, threads=1)


def lamp(scene, location=(0.0, 0.0, 2.0), energy=200.0, name="Lamp"):
    light = bpy.data.lights.new(name, "POINT")
    light.energy = energy
    light.shadow_soft_size = 0.0
    obj = bpy.data.objects.new(name, light)
    obj.location = location
    scene.collection.objects.link(obj)
    return obj


def lit_plane(scale=1.0):
    """A white plane under a point light, seen from above; lengths x scale, power x scale^2."""
    scene = reset_blender()
    set_resolution(scene, SIZE, SIZE)
    add_plane(scene, size=4.0 * scale, material=diffuse_material((0.8, 0.8, 0.8), name="White"))
    lamp(scene, (0.0, 0.0, 2.0 * scale), 200.0 * scale ** 2)
    cam = add_camera(scene, (0.0, 0.0, 3.0 * scale), (0.0, 0.0, 0.0))
    cam.data.clip_start, cam.data.clip_end = 0.01 * scale, 100 * scale
    configure_vpl(scene, auto_samples=False, **TINY)
    return scene


def render(scene, tmp_path, name="out"):
    passes = render_to_exr(scene, tmp_path / f"{name}.exr")
    combined = passes[COMBINED]
    assert np.all(np.isfinite(combined)) and np.all(combined >= 0)
    np.testing.assert_allclose(combined[..., :3], sum(passes[n] for n in COMPONENTS), rtol=1e-5, atol=1e-6)
    return combined[..., :3]


# ---------------------------------------------------------------------------- scene builders
def no_camera():
    scene = lit_plane()
    bpy.data.objects.remove(scene.camera)
    return scene


def no_lights():
    scene = lit_plane()
    bpy.data.objects.remove(bpy.data.objects["Lamp"])
    set_world_color(scene, (0, 0, 0), 0.0)
    return scene


def unsupported_node():
    scene = lit_plane()
    mat = bpy.data.materials["White"]
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    toon = nodes.new("ShaderNodeBsdfToon")
    links.new(toon.outputs[0], nodes["Material Output"].inputs["Surface"])
    return scene


def missing_texture():
    scene = lit_plane()
    mat = bpy.data.materials["White"]
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    tex = nodes.new("ShaderNodeTexImage")
    image = bpy.data.images.new("missing_wood.png", 4, 4)
    image.source, image.filepath = "FILE", "/nonexistent/missing_wood.png"
    tex.image = image
    bsdf = next(n for n in nodes if n.bl_idname == "ShaderNodeBsdfDiffuse")
    links.new(tex.outputs["Color"], bsdf.inputs["Color"])
    return scene


def unreadable_texture(tmp_path):
    path = tmp_path / "garbage.png"
    path.write_bytes(b"not a png at all")
    scene = missing_texture()
    bpy.data.images["missing_wood.png"].filepath = str(path)
    return scene


def zero_power_light():
    scene = lit_plane()
    bpy.data.lights["Lamp"].energy = 0.0
    return scene


def zero_size_area_light():
    scene = lit_plane()
    light = bpy.data.lights.new("Panel", "AREA")
    light.size = 0.0
    obj = bpy.data.objects.new("Panel", light)
    obj.location = (0, 0, 1.5)
    scene.collection.objects.link(obj)
    return scene


def only_behind_camera():
    scene = lit_plane()
    scene.camera.rotation_euler = (np.pi, 0.0, 0.0)   # looking up, away from the plane
    return scene


# (case, build, expected): ("error", words of the one ERROR line) or ("warning", words
# of one WARNING line, image check: "lit" / "black" / "magenta" / None).
CASES = [
    ("no camera", no_camera, ("error", ["no camera"])),
    ("panoramic camera", lambda: _set(lit_plane(), "camera.data.type", "PANO"), ("error", ["panoramic"])),
    ("camera of zero scale", lambda: _set(lit_plane(), "camera.scale", (0.0, 0.0, 0.0)),
     ("error", ["camera transform is singular"])),
    ("memory budget too small", lambda: _vpl(lit_plane(), num_vpls=10_000_000, vpl_passes=1, memory_budget_mb=64),
     ("error", ["needs ~", "num_vpls", "Memory Budget"])),
    ("no lights, no emission", no_lights, ("warning", ["image is black"], "black")),
    ("zero-power light", zero_power_light, ("warning", ["'Lamp'", "emits no light"], "black")),
    ("zero-size area light", zero_size_area_light, ("warning", [], "lit")),
    ("unsupported shader node", unsupported_node, ("warning", ["unsupported shader nodes", "Toon BSDF", "'White'"], "lit")),
    ("missing image texture", missing_texture, ("warning", ["missing_wood.png", "magenta"], "magenta")),
    ("everything behind the camera", only_behind_camera, ("warning", [], "black")),
]


def _set(scene, *pairs):
    for path, value in zip(pairs[::2], pairs[1::2]):
        owner, _, attr = ("scene." + path).rpartition(".")
        setattr(eval(owner, {"scene": scene}), attr, value)
    return scene


def _vpl(scene, **settings):
    configure_vpl(scene, **settings)
    return scene


def warnings_in(text):
    return [line for line in text.splitlines() if line.startswith("Warning:") or "WARNING" in line]


@pytest.mark.parametrize("build, expected", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_odd_scene(build, expected, tmp_path, capfd):
    scene = build()
    capfd.readouterr()
    if expected[0] == "error":
        with pytest.raises(RuntimeError) as failure:
            bpy.ops.render.render(scene=scene.name)
        # One message (Blender lists the report and error_set's copy of it).
        lines = sorted({line for line in str(failure.value).splitlines() if line.strip()})
        assert len(lines) == 1, lines
        for word in expected[1]:
            assert word in lines[0]
        assert "Traceback" not in capfd.readouterr().err
        assert bpy.context.scene == scene    # Blender still runs; the next render works
        assert render(lit_plane(), tmp_path).mean() > 0
        return
    _, words, check = expected
    rgb = render(scene, tmp_path)
    out = capfd.readouterr().out
    warnings = warnings_in(out)
    for word in words:
        assert any(word in w for w in warnings), out
    if words:   # each warning once
        assert len(warnings) == len(set(warnings)), warnings
    if check == "lit":
        assert rgb.mean() > 0
    elif check == "black":
        assert not rgb.any()
    elif check == "magenta":
        r, g, b = rgb.reshape(-1, 3).mean(axis=0)
        assert r > 0 and b > 0 and g < 1e-6 * r


def test_unreadable_texture_is_magenta_with_a_warning(tmp_path, capfd):
    scene = unreadable_texture(tmp_path)
    rgb = render(scene, tmp_path)
    assert any("garbage.png" in w for w in warnings_in(capfd.readouterr().out))
    assert rgb[..., 1].max() < 1e-6 * rgb[..., 0].max()


def test_scene_scale_does_not_change_the_image(tmp_path):
    unit = render(lit_plane(), tmp_path, "unit")
    for scale in (1e-3, 1e4):
        np.testing.assert_allclose(render(lit_plane(scale), tmp_path, f"s{scale}"), unit, rtol=2e-3, atol=1e-6)


def test_negative_scale_renders_like_the_mirror_image(tmp_path):
    scene = lit_plane()
    plain = render(scene, tmp_path, "plain")
    bpy.data.objects["Plane"].scale = (-1.0, 1.0, 1.0)   # the plane is symmetric: the same image
    np.testing.assert_allclose(render(scene, tmp_path, "mirrored"), plain, rtol=1e-4, atol=1e-6)
    bpy.data.objects["Plane"].scale = (1.0, 1.0, -1.0)   # flipped upside down: still lit from above
    np.testing.assert_allclose(render(scene, tmp_path, "flipped"), plain, rtol=1e-4, atol=1e-6)


def test_instancer_renders_like_the_real_object(tmp_path):
    scene = lit_plane()
    plane = bpy.data.objects["Plane"]
    real = render(scene, tmp_path, "real")
    group = bpy.data.collections.new("Group")
    scene.collection.objects.unlink(plane)
    group.objects.link(plane)
    empty = bpy.data.objects.new("Instancer", None)
    empty.instance_type = "COLLECTION"
    empty.instance_collection = group
    scene.collection.objects.link(empty)
    np.testing.assert_allclose(render(scene, tmp_path, "instanced"), real, rtol=1e-5, atol=1e-7)


def test_linked_library_objects_render(tmp_path):
    scene = lit_plane()
    real = render(scene, tmp_path, "real")
    library = tmp_path / "library.blend"
    plane = bpy.data.objects["Plane"]
    bpy.data.libraries.write(str(library), {plane}, fake_user=True)
    bpy.data.objects.remove(plane)
    assert render(scene, tmp_path, "without").max() == 0
    with bpy.data.libraries.load(str(library), link=True) as (source, target):
        target.objects = ["Plane"]
    linked = target.objects[0]
    assert linked.library is not None
    scene.collection.objects.link(linked)
    np.testing.assert_allclose(render(scene, tmp_path, "linked"), real, rtol=1e-5, atol=1e-7)


def test_camera_inside_a_closed_box_sees_the_lit_walls(tmp_path):
    scene = reset_blender()
    set_resolution(scene, SIZE, SIZE)
    bpy.ops.mesh.primitive_cube_add(size=2.0)
    box = bpy.context.object
    box.data.materials.append(diffuse_material((0.7, 0.7, 0.7)))
    lamp(scene, (0.0, 0.0, 0.8), 20.0)
    add_camera(scene, (0.0, -0.5, 0.0), (np.pi / 2, 0.0, 0.0), lens=18.0)
    configure_vpl(scene, auto_samples=False, **dict(TINY, max_bounces=2, num_vpls=128))
    rgb = render(scene, tmp_path)
    assert rgb.min() > 0   # every pixel sees a wall lit directly or by bounce light


def test_esc_during_export_stops_before_rendering(tmp_path, monkeypatch):
    """A test_break that turns True while exporting (test_break itself is RNA: the
    callback handed to the exporter and the core is replaced)."""
    addon = load_addon()
    scene = lit_plane()
    for i in range(100):
        add_plane(scene, size=0.1, location=(i * 0.01, 0.0, 0.5), name=f"Chip{i}")
    polls, exported = [], {}
    esc = lambda: polls.append(1) or len(polls) > 1   # noqa: E731 - the second poll is Esc

    class Exporter(addon.engine.SceneExporter):
        def export(self, depsgraph, camera=None, cancel=None):
            exported["scene"], changes = super().export(depsgraph, camera, cancel=esc)
            return exported["scene"], changes

    def session_render(session, settings, progress, cancel, *data_passes):
        return core(session, settings, progress, esc, *data_passes)
    core = addon.vpl_engine.Session.render
    monkeypatch.setattr(addon.engine, "SceneExporter", Exporter)
    monkeypatch.setattr(addon.vpl_engine.Session, "render", session_render)
    rgb = render(scene, tmp_path)
    assert len(polls) == 3   # two in the export (every 32 objects), one in the core before any work
    assert "export cancelled" in " ".join(exported["scene"].warnings)
    assert len(exported["scene"].object_names) < 40 and not rgb.any()


# ---------------------------------------------------------------------------- command line
VPL_RENDER = str(REPO / "vpl-render")


def run_cli(args, cwd):
    return subprocess.run([VPL_RENDER, *args], cwd=cwd, capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("args, words", [
    (["--resolution", "8x8", "--", "auto_samples=0", "num_vpls=10000000", "vpl_passes=1", "memory_budget_mb=64"],
     ["needs ~", "num_vpls"]),
    (["--resolution", "0x8"], ["--resolution"]),
    (["-s", "x"], ["-s"]),
    (["--", "num_vpls=lots"], ["num_vpls"]),
    (["--", "no_such_setting=1"], ["no_such_setting"]),
])
def test_cli_failures_are_one_line_and_write_nothing(tmp_path, args, words):
    result = run_cli(["-o", str(tmp_path / "out" / "frame_#"), *args], tmp_path)
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vpl-render: error: "), result.stderr
    for word in words:
        assert word in lines[0]
    assert [p for p in tmp_path.rglob("*") if p.is_file()] == []


def test_failed_save_leaves_neither_the_file_nor_its_temporary(tmp_path, monkeypatch):
    scene = lit_plane()
    bpy.ops.render.render(scene=scene.name)
    target = tmp_path / "frame.exr"
    real_replace = os.replace

    def full_disk(src, dst):
        assert os.path.getsize(src) > 0      # the whole image went to the temporary name
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(os, "replace", full_disk)
    with pytest.raises(cli.CLIError, match="No space left"):
        cli.save_atomically(bpy, scene, str(target), ("OPEN_EXR", "32"))
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setattr(os, "replace", real_replace)
    cli.save_atomically(bpy, scene, str(target), ("OPEN_EXR", "32"))
    assert [p.name for p in tmp_path.iterdir()] == ["frame.exr"]


# ---------------------------------------------------------------------------- memory over frames
def rss():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def test_fifty_animation_frames_do_not_grow_memory():
    scene = lit_plane()
    light = bpy.data.objects["Lamp"]
    scene.frame_start, scene.frame_end = 1, 50
    for frame, x in ((1, -1.0), (50, 1.0)):
        light.location.x = x
        light.keyframe_insert("location", frame=frame)
    means = []

    def frame(n):
        scene.frame_set(n)
        bpy.ops.render.render(scene=scene.name)
        means.append(np.array(bpy.data.images["Render Result"].size).sum())

    for n in range(1, 6):   # warm-up: caches, pools, first allocations
        frame(n)
    gc.collect()
    tracemalloc.start()
    start_rss, start_py = rss(), tracemalloc.get_traced_memory()[0]
    try:
        for n in range(6, 51):
            frame(n)
        gc.collect()
        grown_py = tracemalloc.get_traced_memory()[0] - start_py
    finally:
        tracemalloc.stop()
    grown_rss = rss() - start_rss
    assert len(means) == 50
    assert grown_py < 1 << 20, grown_py            # Python objects: < 1 MB over 45 frames
    assert grown_rss < 32 << 20, grown_rss          # process: < 32 MB (allocator slack), no per-frame leak
