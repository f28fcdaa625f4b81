"""One benchmark render in a fresh process: `python bench/job.py JOB.json`.

The job names a scene, a resolution, an engine ('cycles' or 'vpl') and its settings, and
an output EXR. The process loads the scene, renders once, writes the Combined pass (and,
for our engine, the component passes) to the EXR, and a JSON next to it with the wall
time and CPU time (all threads) of the render call and the process's resident memory
before and after.
The parent (run.py) reads the process's own peak RSS from os.wait4 as well.
"""
import json
import resource
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests"), str(REPO / "bench")]

# Both renderers use the same pixel filter, set explicitly: a 1-pixel box (both offer it;
# keeping it also keeps the cached references valid).
PIXEL_FILTER = ("BOX", 1.0)
# The most of str(report.auto) kept in the stats.
AUTO_CHARS = 2000


def configure(scene, job):
    from blender_util import configure_cycles, configure_vpl

    # default_filter: both renderers keep their own default pixel filter (Blackman-Harris,
    # 1.5 px in both), as the defaults benchmark (run.py --defaults) passes no setting.
    default_filter = job.get("default_filter", False)
    if job["engine"] == "cycles":
        configure_cycles(scene, job["samples"], job["bounces"], threads=job["threads"], seed=job["seed"])
        if not default_filter:
            scene.cycles.pixel_filter_type, scene.cycles.filter_width = PIXEL_FILTER
        if job.get("denoise"):
            scene.cycles.use_denoising = True
            scene.cycles.denoiser = "OPENIMAGEDENOISE"
            scene.cycles.denoising_input_passes = "RGB_ALBEDO_NORMAL"
            scene.cycles.denoising_prefilter = "ACCURATE"
    elif job["engine"] == "vpl":
        film = {} if default_filter else {"pixel_filter": PIXEL_FILTER[0], "filter_width": PIXEL_FILTER[1]}
        configure_vpl(scene, max_bounces=job["bounces"], threads=job["threads"], **film, **job["settings"])
        if job.get("denoising_data"):   # the guides, for denoisers run on the passes afterwards
            for view_layer in scene.view_layers:
                view_layer.cycles.denoising_store_passes = True
    else:
        raise ValueError(f"unknown engine {job['engine']!r}")


def core_info():
    """What the last render's RenderReport says that Blender's render result does not
    carry: VPL counts, rays traced, each stage's wall and CPU seconds."""
    import sys as _sys
    from tools.devenv import PACKAGE
    report = _sys.modules[f"{PACKAGE}.engine"].last_render.report
    info = {"vpls_total": report.vpls_total, "vpls_done": report.vpls_done, "rays": report.rays,
            "stage_seconds": report.seconds, "stage_cpu_seconds": report.cpu_seconds,
            "plan": report.plan.describe(), "local_batches": getattr(report, "local_batches", None)}
    auto = getattr(report, "auto", None)       # the automatic plan's choices, where the engine has one
    if auto is not None:                       # (its str holds every round's Plan: cut short)
        text = str(auto)
        info["auto"] = text if len(text) <= AUTO_CHARS else text[:AUTO_CHARS] + " ..."
    return info


def vpl_settings(scene):
    """Every setting of scene.vpl as rendered (what the defaults benchmark left alone)."""
    from vpl_engine.settings import FIELDS

    def plain(value):
        return value if isinstance(value, (bool, int, float, str)) else str(value)
    return {name: plain(getattr(scene.vpl, name)) for name in FIELDS if hasattr(scene.vpl, name)}


def main(job_path):
    job = json.loads(Path(job_path).read_text())
    import bpy
    import scenes
    from blender_util import render_to_exr

    scene = scenes.load(job["scene"], job["width"], job["height"], with_addon=job["engine"] == "vpl")
    configure(scene, job)
    before = resource.getrusage(resource.RUSAGE_SELF)
    start = time.perf_counter()
    passes = render_to_exr(scene, job["output"], multilayer=True)
    seconds = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_SELF)
    rss_before, rss_after = before.ru_maxrss, after.ru_maxrss
    cpu_seconds = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    if "Combined" not in passes:
        raise RuntimeError(f"render wrote no Combined pass (got {sorted(passes)})")
    stats = {"render_seconds": seconds, "cpu_seconds": cpu_seconds, "rss_before_mb": rss_before / 1024, "rss_peak_mb": rss_after / 1024,
             "width": scene.render.resolution_x, "height": scene.render.resolution_y,
             "blender": bpy.app.version_string,
             "core_info": core_info() if job["engine"] == "vpl" else {},
             "vpl_settings": vpl_settings(scene) if job["engine"] == "vpl" else {},
             "pass_means": {name: float(image[..., :3].mean()) for name, image in passes.items()}}
    Path(job["output"]).with_suffix(".json").write_text(json.dumps(stats, indent=1))


if __name__ == "__main__":
    main(sys.argv[1])
