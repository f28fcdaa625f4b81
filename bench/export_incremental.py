"""Export time of a 1.4M-triangle scene: full export vs incremental updates.

The scene: a 708x708 grid (1M triangles), 200 instances of a 2,000-triangle sphere
sharing one mesh, a small cube, two lights and a camera. Times fresh full exports, then
SceneExporter updates (run from a depsgraph_update_post handler, where Blender fills
depsgraph.updates as in view_update) after moving the cube, moving one sphere (its mesh's
instances are cleaned in parts of ~65k triangles: its part's 32 spheres are cleaned
again), moving the camera, editing a material and changing nothing; medians of REPEATS of each. The validation share is the
time in vpl_engine.scene's clean_geometry (the triangles of the parts an update
re-cleans) and Scene.__post_init__ (the rest: lights, materials, warnings, emissive
triangles). Standalone: `.venv/bin/python bench/export_incremental.py [repeats]` prints a
Markdown table.
"""
import math
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests"), str(REPO / "tests" / "blender")]

import bpy  # noqa: E402

from blender_util import add_camera, add_light, diffuse_material, reset_blender  # noqa: E402
from test_export import cube  # noqa: E402

REPEATS = 5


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


class ValidationClock:
    """Seconds spent in clean_geometry and Scene.__post_init__ since the last `take()`."""

    def __init__(self, scene_module, mesh_module):
        self.seconds = 0.0
        clean, post_init = scene_module.clean_geometry, scene_module.Scene.__post_init__

        def timed(function):
            def run(*args, **kwargs):
                start = time.perf_counter()
                try:
                    return function(*args, **kwargs)
                finally:
                    self.seconds += time.perf_counter() - start
            return run
        # Scene.__post_init__ calls clean_geometry only for a Scene of raw arrays (not the exporter's).
        mesh_module.clean_geometry = timed(clean)
        scene_module.Scene.__post_init__ = timed(post_init)

    def take(self):
        seconds, self.seconds = self.seconds, 0.0
        return seconds


def main(repeats=REPEATS):
    scene = build()
    addon = sys.modules["vpl_render"]
    clock = ValidationClock(addon.vpl_engine.scene, addon.export.mesh)
    rows = {}

    def record(name, seconds, exporter, exported):
        rows.setdefault(name, []).append((seconds, clock.take(), exporter.stats["triangles_cleaned"]))
        rows[name][-1] += (len(exported.triangles),)

    for _ in range(repeats):
        exporter = addon.export.SceneExporter()
        clock.take()
        start = time.perf_counter()
        exported, _ = exporter.export(bpy.context.evaluated_depsgraph_get())
        record("full export", time.perf_counter() - start, exporter, exported)

    results = []

    def handler(_scene, depsgraph):
        start = time.perf_counter()
        out = exporter.export(depsgraph)
        results.append((out, time.perf_counter() - start))
    bpy.app.handlers.depsgraph_update_post.append(handler)
    small, camera = bpy.data.objects["Small"], scene.camera
    colour = bpy.data.materials["Blue"].node_tree.nodes["Diffuse BSDF"].inputs["Color"]
    sphere = bpy.data.objects["Sphere7"]
    edits = [("move the small cube", lambda i: setattr(small, "location", (0.1 * (i + 1), -8, 1))),
             ("move one of the 200 spheres sharing a mesh", lambda i: setattr(sphere, "location", (0.1 * i, -5, 0.5))),
             ("move the camera", lambda i: setattr(camera, "location", (0.1 * (i + 1), -20, 10))),
             ("edit a material", lambda i: setattr(colour, "default_value", (0.9, 0.1 * i, 0.2, 1)))]
    try:
        for name, edit in edits:
            for i in range(repeats):
                results.clear()
                clock.take()
                edit(i)
                bpy.context.view_layer.update()
                (exported, _), seconds = results[-1]
                assert len(results) == 1, "one depsgraph update per edit"
                record(name, seconds, exporter, exported)
    finally:
        bpy.app.handlers.depsgraph_update_post.remove(handler)
    for _ in range(repeats):
        clock.take()
        start = time.perf_counter()
        exported, changes = exporter.export(bpy.context.evaluated_depsgraph_get())
        assert changes.none
        record("nothing changed", time.perf_counter() - start, exporter, exported)

    full = statistics.median(s for s, _, _, _ in rows["full export"])
    print(f"Medians of {repeats} runs, {rows['full export'][0][3]:,} triangles. "
          f"Command: .venv/bin/python bench/export_incremental.py {repeats}\n")
    print("| case | time [s] | / full export | validation [s] | validation share | triangles re-cleaned |")
    print("|---|---|---|---|---|---|")
    for name, runs in rows.items():
        seconds = statistics.median(r[0] for r in runs)
        validation = statistics.median(r[1] for r in runs)
        print(f"| {name} | {seconds:.3f} | {seconds / full:.1%} | {validation:.3f} | "
              f"{statistics.median(r[1] / r[0] for r in runs):.0%} | {runs[-1][2]:,} |")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else REPEATS)
