"""Export time of a ~1M-triangle scene: full export vs incremental updates.

The scene: a 708x708 grid (1M triangles), 200 instances of a 2,000-triangle sphere
sharing one mesh, a small cube, two lights and a camera. Times a fresh full export,
then SceneExporter updates (run from a depsgraph_update_post handler, where Blender
fills depsgraph.updates as in view_update) after moving the cube, moving the camera,
editing a material and changing nothing; the Scene construction (validation) share of
each is timed apart. Standalone: `.venv/bin/python bench/export_incremental.py` prints
one line per case.
"""
import math
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests"), str(REPO / "tests" / "blender")]

import bpy  # noqa: E402

from blender_util import add_camera, add_light, diffuse_material, reset_blender  # noqa: E402
from test_export import cube  # noqa: E402


def build():
    scene = reset_blender()
    add_camera(scene, (0, -20, 10), (math.radians(65), 0, 0))
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=708, y_subdivisions=708, size=30)
    bpy.context.object.data.materials.append(diffuse_material((0.7, 0.7, 0.7), name="Floor"))
    bpy.ops.mesh.primitive_uv_sphere_add(segments=40, ring_count=26, radius=0.4)
    sphere = bpy.context.object
    sphere.data.materials.append(diffuse_material((0.2, 0.4, 0.8), name="Blue"))
    for i in range(199):
        copy = bpy.data.objects.new(f"Sphere{i}", sphere.data)
        copy.location = ((i % 20) - 10, (i // 20) - 5, 0.5)
        scene.collection.objects.link(copy)
    cube("Small", location=(0, -8, 1), scale=(0.3, 0.3, 0.3))
    add_light(scene, "POINT", (0, 0, 8), energy=500.0)
    add_light(scene, "SUN", (0, 0, 10), rotation=(0.3, 0.2, 0))
    return scene


def main():
    scene = build()
    export = sys.modules["vpl_render"].export
    Scene = sys.modules["vpl_render"].vpl_engine.scene.Scene
    construction = []
    original_init = Scene.__post_init__

    def timed_init(self):
        start = time.perf_counter()
        original_init(self)
        construction.append(time.perf_counter() - start)
    Scene.__post_init__ = timed_init

    exporter = export.SceneExporter()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    start = time.perf_counter()
    exported, _ = exporter.export(depsgraph)
    report("full export", time.perf_counter() - start, construction, exporter, exported)

    def handler(_scene, depsgraph):
        start = time.perf_counter()
        results.append((exporter.export(depsgraph), time.perf_counter() - start))
    results = []
    bpy.app.handlers.depsgraph_update_post.append(handler)
    edits = [("move the small cube", lambda: setattr(bpy.data.objects["Small"], "location", (1, -8, 1))),
             ("move the camera", lambda: setattr(scene.camera, "location", (1, -20, 10))),
             ("edit a material", lambda: bpy.data.materials["Blue"].node_tree.nodes["Diffuse BSDF"]
              .inputs["Color"].__setattr__("default_value", (0.9, 0.2, 0.2, 1)))]
    for name, edit in edits:
        construction.clear()
        edit()
        bpy.context.view_layer.update()
        (exported, changes), elapsed = results[-1]
        report(name, elapsed, construction, exporter, exported, changes)
    bpy.app.handlers.depsgraph_update_post.remove(handler)
    construction.clear()
    start = time.perf_counter()
    exported, changes = exporter.export(bpy.context.evaluated_depsgraph_get())
    report("nothing changed", time.perf_counter() - start, construction, exporter, exported, changes)


def report(name, elapsed, construction, exporter, exported, changes=None):
    what = "" if changes is None else f", changes: geometry {sorted(changes.geometry)}, " + ", ".join(
        f for f in ("materials", "lights", "camera", "world") if getattr(changes, f))
    print(f"{name}: {elapsed:.3f} s ({sum(construction):.3f} s Scene construction), "
          f"{len(exported.triangles)} triangles, {exporter.stats}{what}")


if __name__ == "__main__":
    main()
