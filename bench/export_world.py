"""Full-export time of a real scene and of a 1M-triangle textured scene, and the world's share.

Every export is a fresh SceneExporter().export(depsgraph), as the engine's first render
(engine.py export, export.build_scene): its image cache is empty, so textures are decoded
again each time. Cases:

- the largest scene of the shared scene set (by triangles: bitterli_veach_mi, 19,852
  triangles, already copied into scenes/ with the others; its world is a constant colour);
- a ~1M-triangle textured scene built here: a subdivided grid floor and SPHERES UV spheres,
  each with its own mesh, all with one Principled material whose Base Color is an Image
  Texture of a 2048x2048 generated colour grid packed into the .blend (a PNG in memory);
  with four worlds:
  * a constant colour (the baseline: no world work);
  * a Sky Texture, which the node evaluator does not know, so export/world_bake.py has
    Cycles render it in a subprocess: cold (XDG_CACHE_HOME a fresh temporary directory
    and export.world._CACHE cleared: the bake runs), from the disk cache (_CACHE cleared
    again, as in a new Blender session) and from the in-memory cache (a second render in
    the same session). Subprocess runs are counted by replacing world_bake's subprocess
    module with a counting shim;
  * an HDRI: Environment Texture of a 2048x1024 generated float image, evaluated by the
    NumPy node evaluator (export/nodes.py) into a 2048x1024 map: cold (_CACHE cleared)
    and cached.

The world column is the time spent in export.world.export_world within each export (the
bake's own time is counted separately; export - world is the rest: geometry, materials,
the texture's decoding, lights, camera). The textured scene's cases run round robin, one
export of each per round. Medians of REPEATS (cold bakes: the first COLD_REPEATS rounds,
each with a fresh cache directory); ratios are of medians measured in this one run.
`.venv/bin/python bench/export_world.py [repeats]` (make bench-export) writes
bench/results/export_world.md and export_world.json. About 2 min on 2 cores.
"""
import gc
import json
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import types
from datetime import datetime
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests"), str(REPO / "tests" / "blender")]

import bpy  # noqa: E402
import numpy as np  # noqa: E402

from blender_util import add_camera, add_light, reset_blender  # noqa: E402
from tools.devenv import SCENES, load_addon  # noqa: E402

REPEATS = 5
COLD_REPEATS = 3
RESULTS = REPO / "bench" / "results"
LARGEST = SCENES / "bitterli_veach_mi" / "scene.blend"
GRID = 500            # subdivisions per side: ~500k triangles
SPHERES = 169         # 13 x 13 UV spheres of 48 segments x 32 rings (2,976 triangles each)
TEXTURE = 2048
HDRI = (2048, 1024)


class Probe:
    """Wraps export_world (as the exporter calls it), world_bake.bake and world_bake's
    subprocess.run: seconds in each and subprocess runs since the last `take()`."""

    def __init__(self, addon):
        self.incremental = sys.modules["vpl_render.export.incremental"]
        self.world_bake = sys.modules["vpl_render.export.world_bake"]
        self.saved = (self.incremental.export_world, self.world_bake.bake, self.world_bake.subprocess)
        self.take()
        self.incremental.export_world = self._timed(self.saved[0], "world")
        self.world_bake.bake = self._timed(self.saved[1], "bake")
        self.world_bake.subprocess = types.SimpleNamespace(
            run=self._counted(subprocess.run), TimeoutExpired=subprocess.TimeoutExpired)

    def _timed(self, function, name):
        def run(*args, **kwargs):
            start = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                self.seconds[name] += time.perf_counter() - start
        return run

    def _counted(self, function):
        def run(*args, **kwargs):
            self.runs += 1
            return function(*args, **kwargs)
        return run

    def take(self):
        out = dict(getattr(self, "seconds", {}), subprocess_runs=getattr(self, "runs", 0))
        self.seconds, self.runs = {"world": 0.0, "bake": 0.0}, 0
        return out

    def restore(self):
        self.incremental.export_world, self.world_bake.bake, self.world_bake.subprocess = self.saved


def full_export(addon, probe):
    """One fresh full export: (seconds, exported scene, probe readings)."""
    gc.collect()   # the last export's garbage is not this one's
    probe.take()
    start = time.perf_counter()
    exported, _ = addon.export.SceneExporter().export(bpy.context.evaluated_depsgraph_get())
    seconds = time.perf_counter() - start
    return seconds, exported, probe.take()


def build_textured():
    scene = reset_blender()
    scene.render.engine = "VPL_RENDER"
    add_camera(scene, (0, -24, 12), (math.radians(63), 0, 0))
    add_light(scene, "SUN", (0, 0, 10), rotation=(0.4, 0.2, 0), energy=3.0)
    image = bpy.data.images.new("Grid texture", TEXTURE, TEXTURE)
    image.generated_type = "COLOR_GRID"
    image.pack()   # as a .blend with packed textures: PNG bytes in memory
    material = bpy.data.materials.new("Textured")
    if bpy.app.version < (5, 0, 0):   # always True and deprecated from Blender 5
        material.use_nodes = True
    nodes, links = material.node_tree.nodes, material.node_tree.links
    texture = nodes.new("ShaderNodeTexImage")
    texture.image = image
    links.new(texture.outputs["Color"], nodes["Principled BSDF"].inputs["Base Color"])
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=GRID, y_subdivisions=GRID, size=30)
    bpy.context.object.data.materials.append(material)
    bpy.ops.mesh.primitive_uv_sphere_add(segments=48, ring_count=32, radius=0.8)
    sphere = bpy.context.object
    sphere.data.materials.append(material)
    side = round(math.sqrt(SPHERES))
    for i in range(SPHERES):
        obj = sphere if i == 0 else bpy.data.objects.new(f"Sphere{i}", sphere.data.copy())
        obj.location = (2 * (i % side - side // 2), 2 * (i // side - side // 2), 0.8)
        if i:
            scene.collection.objects.link(obj)
    return scene


def make_world(kind):
    """A world: 'constant', 'sky' (Sky Texture) or 'hdri' (Environment Texture of a
    generated float image)."""
    world = bpy.data.worlds.new(kind)
    tree = world.node_tree
    tree.nodes.clear()
    output = tree.nodes.new("ShaderNodeOutputWorld")
    background = tree.nodes.new("ShaderNodeBackground")
    tree.links.new(background.outputs[0], output.inputs["Surface"])
    if kind == "constant":
        background.inputs["Color"].default_value = (0.05, 0.06, 0.08, 1)
    elif kind == "sky":
        sky = tree.nodes.new("ShaderNodeTexSky")
        tree.links.new(sky.outputs["Color"], background.inputs["Color"])
    else:
        environment = tree.nodes.new("ShaderNodeTexEnvironment")
        environment.image = made_hdri()
        tree.links.new(environment.outputs["Color"], background.inputs["Color"])
    return world


def use_world(scene, world):
    scene.world = world
    bpy.context.view_layer.update()


def made_hdri():
    """A 2048x1024 float sky: a blue gradient above, a dark ground, a small bright sun."""
    width, height = HDRI
    image = bpy.data.images.new("HDRI", width, height, float_buffer=True)
    v = (np.arange(height) + 0.5)[:, None] / height        # Blender's rows are bottom-up
    u = (np.arange(width) + 0.5)[None, :] / width
    sky = np.where(v > 0.5, 1.0, 0.15) * np.ones_like(u)
    rgba = np.ones((height, width, 4), np.float32)
    rgba[..., 0], rgba[..., 1], rgba[..., 2] = 0.4 * sky, 0.6 * sky, sky * (0.6 + 0.8 * v)
    sun = (np.abs(u - 0.3) < 0.004) & (np.abs(v - 0.8) < 0.008)
    rgba[sun, :3] = 2000.0
    image.pixels.foreach_set(rgba.ravel())
    return image


def git(*args):
    done = subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True)
    return done.stdout.strip() if done.returncode == 0 else ""


def median(runs, key):
    return statistics.median(run[key] for run in runs)


def main(repeats=REPEATS):
    cases = {}   # name -> list of {export, world, bake, subprocess_runs}
    cache_home = os.environ.get("XDG_CACHE_HOME")
    temporary = []

    def fresh_cache():
        temporary.append(tempfile.mkdtemp(prefix="vpl_bench_world_cache_"))
        os.environ["XDG_CACHE_HOME"] = temporary[-1]

    try:
        # 1. The largest scene.
        bpy.ops.wm.open_mainfile(filepath=str(LARGEST))
        addon = load_addon()
        probe = Probe(addon)
        fresh_cache()

        def run(case):
            seconds, exported, readings = full_export(addon, probe)
            cases.setdefault(case, []).append(dict(readings, export=seconds))
            return exported

        for _ in range(repeats):
            exported = run("largest")
        largest = dict(triangles=len(exported.triangles), objects=len(exported.object_names),
                       lights=len(bpy.data.lights), materials=len(bpy.data.materials))
        probe.restore()

        # 2. The 1M-triangle textured scene.
        scene = build_textured()
        addon = load_addon()
        probe = Probe(addon)
        world_module = sys.modules["vpl_render.export.world"]
        cases.setdefault("textured, constant world", [])   # the table's order
        worlds = {kind: make_world(kind) for kind in ("constant", "sky", "hdri")}
        # Round robin, so that a shared machine's changing load falls on every case alike.
        for i in range(repeats):
            use_world(scene, worlds["constant"])
            run("textured, constant world")
            use_world(scene, worlds["sky"])
            if i < COLD_REPEATS:
                fresh_cache()
                world_module._CACHE.clear()
                exported = run("textured, Sky world, cold (baked by Cycles)")
                sky_notes = [w for w in exported.warnings if "Sky" in w]
            world_module._CACHE.clear()   # as a new Blender session: only the disk cache is left
            exported = run("textured, Sky world, disk cache (new session)")
            sky_map = list(exported.world.radiance.shape)
            run("textured, Sky world, memory cache (same session)")
            use_world(scene, worlds["hdri"])
            world_module._CACHE.clear()
            exported = run("textured, HDRI world, cold (NumPy evaluator)")
            hdri_map = list(exported.world.radiance.shape)
            exported = run("textured, HDRI world, memory cache")
        textured = dict(triangles=len(exported.triangles), objects=len(exported.object_names),
                        textures=[f"{t.name} {list(t.pixels.shape)}" for t in exported.materials.textures])
        probe.restore()
    finally:
        if cache_home is None:
            os.environ.pop("XDG_CACHE_HOME", None)
        else:
            os.environ["XDG_CACHE_HOME"] = cache_home
        for folder in temporary:
            shutil.rmtree(folder, ignore_errors=True)
    write(cases, repeats, largest, textured, sky_notes, sky_map, hdri_map)


def write(cases, repeats, largest, textured, sky_notes, sky_map, hdri_map):
    for runs in cases.values():
        for run in runs:
            run["rest"] = run["export"] - run["world"]
    medians = {name: {key: median(runs, key) for key in ("export", "world", "bake", "rest", "subprocess_runs")}
               for name, runs in cases.items()}
    runs_total = {name: sum(run["subprocess_runs"] for run in runs) for name, runs in cases.items()}
    meta = dict(date=datetime.now().isoformat(timespec="seconds"), machine=platform.machine(), cores=os.cpu_count(),
                load_average=os.getloadavg()[0], repeats=repeats, cold_repeats=COLD_REPEATS,
                command=f".venv/bin/python bench/export_world.py {repeats}", blender=bpy.app.version_string,
                commit=git("rev-parse", "--short", "HEAD"),
                uncommitted=git("status", "--porcelain", "--", "export", "vpl_engine", "__init__.py").splitlines(),
                largest_scene=str(LARGEST.relative_to(REPO)), largest=largest, textured=textured,
                texture=[TEXTURE, TEXTURE], hdri=list(HDRI), sky_map=sky_map, hdri_map=hdri_map, sky_notes=sky_notes)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "export_world.json").write_text(json.dumps(
        dict(meta=meta, medians=medians, subprocess_runs=runs_total, runs=cases), indent=1) + "\n")
    base = medians["textured, constant world"]["export"]
    cold = medians["textured, Sky world, cold (baked by Cycles)"]
    disk = medians["textured, Sky world, disk cache (new session)"]
    memory = medians["textured, Sky world, memory cache (same session)"]
    hdri_cold = medians["textured, HDRI world, cold (NumPy evaluator)"]
    hdri_cached = medians["textured, HDRI world, memory cache"]
    lines = ["# Export: a real scene, a 1M-triangle textured scene, and its world", "",
             f"Generated by `{meta['command']}` (`make bench-export`, bench/export_world.py) on {meta['date']}, "
             f"commit {meta['commit']}"
             + (" with uncommitted edits in " + ", ".join(line[3:] for line in meta["uncommitted"])
                if meta["uncommitted"] else "")
             + f", Blender {meta['blender']} as a module, {meta['machine']}, {meta['cores']} cores shared with "
             f"other work (load average {meta['load_average']:.1f} at the end). Each export is a fresh "
             "`SceneExporter().export(depsgraph)`, as the engine's first render; the textured scene's cases "
             "run round robin, one export of each per round. Medians of "
             f"{repeats} runs per case ({COLD_REPEATS} for the cold bake, each with a fresh `XDG_CACHE_HOME`), "
             "seconds; *world* is the time in `export_world` within the export, *bake* the time in "
             "`world_bake.bake` (the Cycles subprocess and the disk cache), *Cycles runs* the subprocesses "
             "started over all runs of the case.", "",
             f"- largest scene: `{meta['largest_scene']}`, {largest['triangles']:,} triangles, a constant world: "
             "the largest of the shared scene set by triangles, already in `scenes/` (byte-identical, listed in "
             "scenes/README.md). The set's larger files are not larger scenes: `bitterli_cornell-box/` (3.4 MB) is "
             "its Tungsten reference render around a 36-triangle .blend, `mori_knob/` an OBJ of 11,970 triangles "
             "with no .blend or camera, and `CornellBox-Water_setup.blend`, the largest .blend (275 KB), has 7,088 "
             "triangles;",
             f"- textured scene: {textured['triangles']:,} triangles in {textured['objects']} objects (a "
             f"{GRID}x{GRID} grid and {SPHERES} UV spheres, each its own mesh), one Principled material with a "
             f"{TEXTURE}x{TEXTURE} packed colour-grid Image Texture; the Sky world baked into a "
             f"{sky_map[1]}x{sky_map[0]} map, the HDRI ({HDRI[0]}x{HDRI[1]} float) evaluated into a "
             f"{hdri_map[1]}x{hdri_map[0]} map.", "",
             "| case | export | world | bake | export - world | Cycles runs | export / constant-world export |",
             "|---|---|---|---|---|---|---|"]
    for name, m in medians.items():
        ratio = "" if name == "largest" else f"{m['export'] / base:.0%}"
        label = f"largest scene ({largest['triangles']:,} triangles)" if name == "largest" else name
        lines.append(f"| {label} | **{m['export']:.3f}** | {m['world']:.3f} | {m['bake']:.3f} | "
                     f"{m['rest']:.3f} | {runs_total[name]} | {ratio} |")
    disk_runs = runs_total["textured, Sky world, disk cache (new session)"]
    memory_runs = runs_total["textured, Sky world, memory cache (same session)"]
    cold_runs = runs_total["textured, Sky world, cold (baked by Cycles)"]
    constant_rest = medians["textured, constant world"]["rest"]
    spread = max(abs(m["rest"] / constant_rest - 1) for m in (disk, memory))
    lines += ["", f"What they show: the Sky world is baked once. A cold export takes {cold['export']:.2f} s, "
              f"{cold['bake']:.2f} s of it Cycles baking the map in its own process "
              f"({cold['bake'] / cold['export']:.0%}; {cold_runs} Cycles runs for {COLD_REPEATS} cold exports); "
              "exported again, the world costs "
              f"{disk['world']:.3f} s from the disk cache (a new session) and {memory['world']:.3f} s from memory, "
              f"with no Cycles process started ({disk_runs} and {memory_runs} runs over {repeats} exports each), so "
              f"those exports are the rest of the export alone ({disk['rest']:.2f} and {memory['rest']:.2f} s against "
              f"{medians['textured, constant world']['rest']:.2f} s with a constant world: within {spread:.0%}). "
              f"The HDRI's NumPy evaluation ({HDRI[0]}x{HDRI[1]} pixels) takes "
              f"{hdri_cold['world']:.2f} s cold ({hdri_cold['world'] / hdri_cold['export']:.0%} of its export) and "
              f"{hdri_cached['world']:.3f} s cached. Without its world a 1M-triangle textured scene exports in "
              f"{base:.2f} s; the largest real scene in {medians['largest']['export'] * 1000:.0f} ms.", ""]
    (RESULTS / "export_world.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else REPEATS)
