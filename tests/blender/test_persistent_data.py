"""Render > Performance > Persistent Data: the engine keeps its exporter and session across
renders and frames, re-exports only what changed and renders exactly what a fresh render
of the edited scene renders."""
import bpy
import numpy as np
import pytest

from blender_util import (add_camera, add_light, add_plane, configure_vpl, diffuse_material, passes_from_exr,
                          render_to_exr, reset_blender, set_resolution)
from tools.devenv import load_addon


@pytest.fixture
def work(monkeypatch):
    """Records, per render: the exporter's counters and the session's builds so far."""
    addon = load_addon()
    renders = []
    export, render = addon.engine.SceneExporter.export, addon.vpl_engine.Session.render

    def counted_export(exporter, *args, **kwargs):
        out = export(exporter, *args, **kwargs)
        renders.append({"export": dict(exporter.stats), "changes": out[1]})
        return out

    def counted_render(session, *args, **kwargs):
        result = render(session, *args, **kwargs)
        renders[-1].update(builds=dict(session.builds), session=id(session), reused=dict(result.report.reused))
        return result
    monkeypatch.setattr(addon.engine.SceneExporter, "export", counted_export)
    monkeypatch.setattr(addon.vpl_engine.Session, "render", counted_render)
    return renders


def room():
    """A floor, a red wall, a crate (a cube) with its own material, a lamp, a camera."""
    scene = reset_blender()
    set_resolution(scene, 24, 16)
    add_plane(scene, size=4.0, material=diffuse_material((0.8, 0.8, 0.8)), name="Floor")
    wall = add_plane(scene, size=4.0, location=(1.5, 0.0, 1.0), material=diffuse_material((0.8, 0.1, 0.1), "Red"),
                     name="Wall")
    wall.rotation_euler = (0.0, 1.5708, 0.0)
    bpy.ops.mesh.primitive_cube_add(size=0.6, location=(-0.4, 0.2, 0.3))
    bpy.context.object.name = "Crate"
    bpy.context.object.data.materials.append(diffuse_material((0.2, 0.5, 0.3), "Green"))
    add_light(scene, "POINT", (0.0, 0.0, 2.0), name="Lamp", energy=200.0)
    add_camera(scene, (0.3, -3.0, 2.0), (1.0, 0.0, 0.1), lens=30.0)
    configure_vpl(scene, auto_samples=False, use_local=False, distribution="LIGHT_TRACING", aa_samples=2, num_vpls=128, vpl_passes=2, max_bounces=2, seed=3, threads=2)
    return scene


def render_both(scene, tmp_path, name):
    """(the image the persistent engine renders now, the one a fresh render of the same
    scene renders)."""
    scene.render.use_persistent_data = True
    kept = render_to_exr(scene, tmp_path / f"{name}_kept.exr")
    scene.render.use_persistent_data = False
    fresh = render_to_exr(scene, tmp_path / f"{name}_fresh.exr")
    scene.render.use_persistent_data = True
    return kept, fresh


def assert_same(kept, fresh):
    assert kept.keys() == fresh.keys()
    for name in kept:
        np.testing.assert_array_equal(kept[name], fresh[name], err_msg=name)


def edit_crate_position(scene):
    bpy.data.objects["Crate"].location.x += 0.3


def edit_crate_colour(scene):
    bpy.data.materials["Green"].node_tree.nodes["Diffuse BSDF"].inputs["Color"].default_value = (0.6, 0.5, 0.1, 1)


def edit_lamp(scene):
    bpy.data.lights["Lamp"].energy = 320.0


@pytest.mark.parametrize("edit, exported, rebuilt", [
    (edit_crate_position, dict(meshes_read=0, materials_converted=0, instances_transformed=1), dict(lights=1)),
    (edit_crate_colour, dict(meshes_read=0, materials_converted=1, instances_transformed=0), dict(accel=0, lights=1)),
    (edit_lamp, dict(meshes_read=0, materials_converted=0, instances_transformed=0), dict(accel=0, lights=1)),
])
def test_an_edit_re_exports_only_its_datablock_and_renders_as_a_fresh_render(work, tmp_path, edit, exported, rebuilt):
    scene = room()
    scene.render.use_persistent_data = True
    render_to_exr(scene, tmp_path / "first.exr")
    first = work[-1]
    assert first["export"]["meshes_read"] == 3 and first["changes"].everything
    edit(scene)
    kept, fresh = render_both(scene, tmp_path, edit.__name__)
    again = work[-2]   # the persistent render (the fresh one came after it)
    assert again["session"] == first["session"], "the session was not kept"
    assert {k: again["export"][k] for k in exported} == exported
    assert {k: again["builds"][k] - first["builds"][k] for k in rebuilt} == rebuilt
    assert_same(kept, fresh)


def test_an_animation_keeps_static_geometry_and_the_light_tracing_vpls(work, tmp_path):
    """A camera fly-by over frames 1-3 after a still: one export of the meshes, one Embree
    scene, one set of VPLs per pass for all of them, and a frame as a fresh render of it."""
    scene = room()
    camera = scene.camera
    for frame, x in ((1, 0.3), (3, -0.5)):
        camera.location.x = x
        camera.keyframe_insert("location", frame=frame)
    scene.frame_start, scene.frame_end = 1, 3
    scene.render.use_persistent_data = True
    render_to_exr(scene, tmp_path / "first.exr")   # sets the multilayer EXR output of the frames
    scene.render.filepath = str(tmp_path / "frame_####.exr")
    bpy.ops.render.render(animation=True, scene=scene.name)
    frames = work[-3:]
    assert len({f["session"] for f in work}) == 1
    assert work[0]["export"]["meshes_read"] == 3 and [f["export"]["meshes_read"] for f in frames] == [0, 0, 0]
    assert all(f["changes"].camera and not f["changes"].geometry for f in frames[1:])
    assert frames[-1]["builds"]["accel"] == 1 and frames[-1]["builds"]["vpl_sets"] == 2
    assert frames[-1]["reused"] == {"accel": True, "lights": True, "vpl_sets": 2}
    # The last frame as a fresh render of frame 3.
    scene.frame_set(3)
    scene.render.use_persistent_data = False
    assert_same(passes_from_exr(tmp_path / "frame_0003.exr"), render_to_exr(scene, tmp_path / "fresh3.exr"))
