"""Viewport latency on a ~1M-triangle scene: from an edit to the first refined image.

The scene (built with bpy): three ico spheres of 327,680 triangles each, a floor, ten
small cubes, a point lamp and a camera. The 3D view is the camera's at REGION pixels;
the first image a viewport job shows is the first step of viewport.plan_steps (1/8 of
the resolution, cheap settings), so each case times an edit up to that step's image:

- before: what the viewport did before Persistent Data: export.build_scene (a full
  export) + a fresh vpl_engine.Session + the first step, for a moved object and an orbit
  alike;
- after, move: a ViewportRender (the engine's view_update path) whose exporter exports
  the edit in a depsgraph_update_post handler (where Blender fills depsgraph.updates, as
  in view_update), its update() makes the job, and the job's first step runs: session
  update, Embree, light sampler, render. The first move of an object builds the Embree
  layer of all the other objects; later moves of the same object (a drag) only the
  small layer of the moved ones;
- after, orbit: ViewportRender.update(view=...) only (view_draw: no export), then the
  job's first step, whose session.update sees a camera change.

Jobs run synchronously on this thread (ViewportJob.run, the thread's own code) with their
steps cut to the first, and Session / accel.Layer methods are wrapped to time the phases,
each without the others: export; session update (dropping what the change invalidates,
finding the edited objects' triangles); Embree (the layers built, the kept one of the
untouched objects in session.update included, with their BVH: the bench makes Embree
build it at once instead of at the first ray); light sampler; first step (the rest of the
render: camera rays, VPLs, gathering). Medians of REPEATS; ratios are of medians measured in this one run.
`.venv/bin/python bench/viewport.py [repeats]` (make bench-viewport) writes
bench/results/viewport.md and viewport.json.
"""
import json
import math
import os
import platform
import statistics
import sys
import time
from datetime import datetime
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests"), str(REPO / "tests" / "blender")]

import bpy  # noqa: E402
import numpy as np  # noqa: E402
from mathutils import Matrix  # noqa: E402

from blender_util import add_camera, add_light, diffuse_material, reset_blender  # noqa: E402
from test_export import cube  # noqa: E402

REPEATS = 5
REGION = (960, 540)
SMALL_OBJECTS = 10
PHASES = ("export", "session update", "Embree", "light sampler", "first step")
RESULTS = REPO / "bench" / "results"
# Written by hand from profiles of this benchmark (2026-12-18), not regenerated.
FINDINGS = (
    "Findings (by hand, from profiles on 2026-12-18): the first move of an object costs about one Embree build "
    "of the scene, because its session builds the layer of every untouched triangle (embreex has no instances "
    "or refits, so the layer that held the object at its old place cannot be reused); every later move of the "
    "same objects (a drag) rebuilds only their own small layer. What a drag costs beyond the export and the "
    "update is the first step's render itself, the same as an orbit's.")


def build():
    scene = reset_blender()
    scene.render.engine = "VPL_RENDER"
    add_camera(scene, (0, -14, 6), (math.radians(68), 0, 0))
    bpy.ops.mesh.primitive_plane_add(size=30)
    bpy.context.object.data.materials.append(diffuse_material((0.7, 0.7, 0.7), name="Floor"))
    for i, colour in enumerate(((0.8, 0.2, 0.2), (0.2, 0.8, 0.2), (0.2, 0.2, 0.8))):
        bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=8, radius=1.5, location=(4 * (i - 1), 2, 1.5))
        bpy.context.object.name = f"Sphere{i}"
        bpy.context.object.data.materials.append(diffuse_material(colour, name=f"Colour{i}"))
    for i in range(SMALL_OBJECTS):
        cube(f"Small{i}", location=(1.2 * (i - SMALL_OBJECTS / 2), -3, 0.3), scale=(0.3, 0.3, 0.3))
    add_light(scene, "POINT", (0, -2, 8), energy=1500.0, name="Lamp")
    return scene


class PhaseClock:
    """Seconds per phase of the viewport's work, each phase's own (a phase run inside
    another, such as an Embree layer built by session.update, counts only for itself);
    read and reset by `take()`."""

    def __init__(self, session_class, layer_class):
        self.seconds = dict.fromkeys(PHASES, 0.0)
        self._inner = [0.0]   # per running phase: the seconds of the phases run inside it
        self._patched = [(cls, name, getattr(cls, name)) for cls, name in (
            (session_class, "update"), (session_class, "render"), (session_class, "accel"),
            (session_class, "lights"), (layer_class, "__init__"))]
        phases = {"update": "session update", "render": "first step", "accel": "Embree",
                  "lights": "light sampler", "__init__": "Embree"}
        for cls, name, function in self._patched:
            if cls is layer_class:
                function = _committed(function)
            setattr(cls, name, self._timed(function, phases[name]))

    def _timed(self, function, phase):
        def run(*args, **kwargs):
            self._inner.append(0.0)
            start = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                elapsed = time.perf_counter() - start
                self.seconds[phase] += elapsed - self._inner.pop()
                self._inner[-1] += elapsed
        return run

    def add(self, phase, seconds):
        self.seconds[phase] += seconds

    def take(self):
        out, self.seconds = self.seconds, dict.fromkeys(PHASES, 0.0)
        out["total"] = sum(out[p] for p in PHASES)
        return out

    def restore(self):
        for cls, name, function in self._patched:
            setattr(cls, name, function)


def _committed(layer_init):
    """Layer.__init__ followed by one ray: Embree builds a scene's BVH at its first query,
    which would otherwise count in the render that makes it."""
    def init(layer, *args, **kwargs):
        layer_init(layer, *args, **kwargs)
        if layer.scene is not None:
            ray = np.zeros((1, 3), np.float32)
            layer.scene.run(ray, ray + np.float32([0, 0, 1]), dists=np.ones(1, np.float32), query="OCCLUDED")
    return init


def view_of(camera, depsgraph, orbit=0.0):
    """A viewport View looking through `camera`, turned `orbit` radians about the z axis."""
    viewport = sys.modules["vpl_render"].viewport
    world_from_camera = Matrix.Rotation(orbit, 4, "Z") @ camera.matrix_world
    window = camera.calc_matrix_camera(depsgraph, x=REGION[0], y=REGION[1])
    return viewport.View(tuple(map(tuple, world_from_camera.inverted())), tuple(map(tuple, window)), True, *REGION)


def main(repeats=REPEATS):
    assert repeats <= SMALL_OBJECTS, "each first move needs an object not moved yet"
    scene = build()
    addon = sys.modules["vpl_render"]
    viewport, export, Session = addon.viewport, addon.export, addon.vpl_engine.Session
    depsgraph = bpy.context.evaluated_depsgraph_get()
    settings = addon.properties.to_settings(scene.vpl)
    view = view_of(scene.camera, depsgraph)
    first_step = viewport.plan_steps(settings, *REGION)[0]
    plan_steps = viewport.plan_steps
    viewport.plan_steps = lambda *args: plan_steps(*args)[:1]   # jobs stop after the first image
    viewport.ViewportJob.start = lambda job: None                # jobs run here, job.run()
    clock = PhaseClock(Session, addon.vpl_engine.accel.Layer)
    cases = {}

    def run_job(job):
        job.run()
        assert job.error is None, job.error
        assert job.latest()[1].shape[:2] == (first_step[1], first_step[0])

    # Before: a full export, a fresh session and the first step, every time.
    for _ in range(repeats):
        clock.take()
        start = time.perf_counter()
        exported = export.build_scene(bpy.context.evaluated_depsgraph_get(), camera=view.camera())
        clock.add("export", time.perf_counter() - start)
        session = Session(exported)
        run_job(viewport.ViewportJob(session, exported, addon.vpl_engine.Changes.all(), settings, view))
        session.close()
        cases.setdefault("before: full export + new session + first step", []).append(clock.take())
    triangles = len(exported.triangles)

    # After: the persistent path of view_update / view_draw.
    render = viewport.ViewportRender()
    render.update(*render.exporter.export(bpy.context.evaluated_depsgraph_get(), camera=view.camera()),
                  settings=settings, view=view)
    run_job(render.job)
    clock.take()

    def handler(_scene, depsgraph):
        start = time.perf_counter()
        exported, changes = render.exporter.export(depsgraph, camera=view.camera())
        clock.add("export", time.perf_counter() - start)
        render.update(scene=exported, changes=changes)
    bpy.app.handlers.depsgraph_update_post.append(handler)
    builds = {}
    try:
        def move(name, case, x):
            before = render.job
            bpy.data.objects[name].location.x = x
            bpy.context.view_layer.update()
            assert render.job is not before, "the move did not restart the job"
            run_job(render.job)
            cases.setdefault(case, []).append(clock.take())
            assert render.exporter.stats["triangles_cleaned"] == 12
        layers = render.session.builds["layers"]
        for i in range(repeats):   # each a first move: another object joins the edited layer
            move(f"Small{i}", "after: first move of a small object", bpy.data.objects[f"Small{i}"].location.x + 0.2)
        builds["kept layers built by first moves"] = render.session.builds["layers"] - layers
        layers = render.session.builds["layers"]
        for i in range(repeats):   # a drag: the last object again and again
            move(f"Small{repeats - 1}", "after: later moves of that object (drag)", bpy.data.objects[f"Small{repeats - 1}"].location.x + 0.1)
        builds["kept layers built by later moves"] = render.session.builds["layers"] - layers
    finally:
        bpy.app.handlers.depsgraph_update_post.remove(handler)
    accel, lights = render.session.builds["accel"], render.session.builds["lights"]
    for i in range(repeats):
        assert render.update(view=view_of(scene.camera, depsgraph, orbit=0.02 * (i + 1)))
        run_job(render.job)
        cases.setdefault("after: orbit (no export)", []).append(clock.take())
    builds["Embree scenes built by orbits"] = render.session.builds["accel"] - accel
    builds["light samplers built by orbits"] = render.session.builds["lights"] - lights
    render.stop()
    render.session.close()
    clock.restore()
    write(cases, builds, triangles, first_step, settings, repeats)


def write(cases, builds, triangles, first_step, settings, repeats):
    medians = {case: {phase: statistics.median(run[phase] for run in runs) for phase in PHASES + ("total",)}
               for case, runs in cases.items()}
    before = next(case for case in medians if case.startswith("before"))
    full_export = medians[before]["export"]
    width, height, step_settings = first_step
    meta = dict(date=datetime.now().isoformat(timespec="seconds"), machine=platform.machine(), cores=os.cpu_count(),
                load_average=os.getloadavg()[0], triangles=triangles, region=REGION, first_step=(width, height),
                repeats=repeats, distribution=settings.distribution, threads=settings.thread_count,
                command=f".venv/bin/python bench/viewport.py {repeats}",
                first_step_settings={name: getattr(step_settings, name) for name in
                                     ("aa_samples", "num_vpls", "vpl_passes", "max_bounces", "local_per_pixel")})
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "viewport.json").write_text(json.dumps(dict(meta=meta, medians=medians, runs=cases, builds=builds),
                                                      indent=1) + "\n")
    lines = ["# Viewport: from an edit to the first refined image", "",
             f"Generated by `{meta['command']}` (`make bench-viewport`, bench/viewport.py) on {meta['date']}, "
             f"{meta['machine']}, {meta['cores']} cores shared with other work (load average "
             f"{meta['load_average']:.1f} at the end). A {triangles:,}-triangle scene (three ico spheres of 327,680 "
             f"triangles, a floor, {SMALL_OBJECTS} small cubes, a point lamp), a {REGION[0]}x{REGION[1]} view; the "
             f"first image is the first step of viewport.plan_steps: {width}x{height}, "
             + ", ".join(f"{k}={v}" for k, v in meta["first_step_settings"].items())
             + f", distribution {settings.distribution}, {settings.thread_count} threads. Medians of {repeats} "
             "runs per case, seconds; the bench module's doc says what each phase holds.", "",
             "| case | " + " | ".join(PHASES) + " | total | total / full export | total / before |",
             "|---|" + "---|" * (len(PHASES) + 3)]
    for case, m in medians.items():
        lines.append(f"| {case} | " + " | ".join(f"{m[p]:.3f}" for p in PHASES)
                     + f" | **{m['total']:.3f}** | {m['total'] / full_export:.0%} "
                       f"| {m['total'] / medians[before]['total']:.0%} |")
    lines += ["", "Builds counted by the session: " + ", ".join(f"{k}: {v}" for k, v in builds.items()) + ".", "",
              f"Full export (the before case's export column): {full_export:.3f} s. Targets from the issue: "
              f"orbiting costs no export (orbit export column: {medians['after: orbit (no export)']['export']:.3f} s); "
              "moving an object under 20% of a full export: its export alone takes "
              + ", ".join(f"{medians[case]['export'] / full_export:.1%} ({kind})" for case, kind in (
                  ("after: first move of a small object", "first move"),
                  ("after: later moves of that object (drag)", "drag")))
              + "; the whole path to the first image "
              + ", ".join(f"{medians[case]['total'] / full_export:.0%} ({kind})" for case, kind in (
                  ("after: first move of a small object", "first move"),
                  ("after: later moves of that object (drag)", "drag"))) + ".", "", FINDINGS, ""]
    (RESULTS / "viewport.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else REPEATS)
