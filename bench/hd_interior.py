"""A 1920x1080 interior with ~100,000 VPLs: wall time and peak memory of one render whose
global component does not scale with the VPL count (tiled stochastic lightcuts) or scales
with its log (stochastic lightcuts). Goal of "Many lights at scale": under 10 minutes and
2 GB on 2 cores.

    .venv/bin/python bench/hd_interior.py [--scale 1.0] [--runs METHOD:CUT ...] [--paths 45000]

examples/area_lights_room.py (furniture, six area lights, glossy and metal surfaces:
sharp lobes continue camera paths, glossy receivers bound their BSDF in the cuts) at
1920x1080 x scale, one AA sample, one VPL pass of `paths` light paths (~2.3 VPLs each),
local VPLs off (the global component is what is measured), 2 threads. Each run (a
method and its cut size: tile_cut or stochastic_cut) renders in a fresh process
(`--worker`): the scene is loaded and exported there (bpy, as the engine does), then
rendered by the core; the process's peak RSS (VmHWM, bpy and
the exported scene included) is read before and after the render call.
Writes bench/results/hd_interior.md and .json (not with --scale < 1).
"""
import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent
sys.path[:0] = [str(REPO), str(REPO / "tests"), str(BENCH)]

from animation import memory as memory_mb  # noqa: E402

PYTHON = REPO / ".venv" / "bin" / "python"
SCENE = REPO / "examples" / "area_lights_room.py"
SIZE = (1920, 1080)
THREADS = 2
TARGET_SECONDS, TARGET_MB = 600.0, 2048.0
# Each method's setting of its cut size.
CUT_SETTING = {"TILED_STOCHASTIC_LIGHTCUTS": "tile_cut", "STOCHASTIC_LIGHTCUTS": "stochastic_cut"}
RUNS = ("TILED_STOCHASTIC_LIGHTCUTS:512", "STOCHASTIC_LIGHTCUTS:64")


def worker(width, height, method, cut, paths):
    import scenes
    from blender_util import export_scene
    import vpl_engine as ve
    scenes.load(SCENE, width, height)
    scene = export_scene()
    before = memory_mb()
    settings = ve.Settings(auto_samples=False, aa_samples=1, use_local=False, distribution="LIGHT_TRACING",
                           num_vpls=paths, vpl_passes=1, global_method=method, threads=THREADS,
                           **{CUT_SETTING[method]: cut})
    start, cpu = time.perf_counter(), time.process_time()
    with ve.Session(scene) as session:
        result = session.render(settings)
    seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
    report = result.report
    after = memory_mb()
    print(json.dumps({"width": width, "height": height, "method": method, "cut": cut, "paths": paths,
                      "vpls": report.vpls_total,
                      "seconds": seconds, "cpu_seconds": cpu, "stages": report.seconds,
                      "stage_cpu_seconds": report.cpu_seconds, "cut_summary": report.cut_summary(),
                      "peak_rss_mb": after["VmHWM"], "rss_before_render_mb": before["VmRSS"],
                      "peak_before_render_mb": before["VmHWM"], "warnings": report.warnings}))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", type=float, default=1.0, help="of 1920x1080 (< 1: a smoke run, not written)")
    parser.add_argument("--runs", nargs="+", default=list(RUNS),
                        help=f"METHOD:CUT pairs ({', '.join(CUT_SETTING)}; CUT their cut size setting)")
    parser.add_argument("--paths", type=int, default=45000, help="light paths of the VPL pass")
    parser.add_argument("--worker", nargs=5, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        width, height, method, cut, paths = args.worker
        worker(int(width), int(height), method, int(cut), int(paths))
        return
    width, height = (max(1, round(s * args.scale)) for s in SIZE)
    runs = []
    for spec in args.runs:
        method, _, cut = spec.partition(":")
        if method not in CUT_SETTING or not cut.isdigit():
            parser.error(f"--runs takes METHOD:CUT with METHOD one of {', '.join(CUT_SETTING)}, got {spec!r}")
        started = time.perf_counter()
        done = subprocess.run([str(PYTHON), __file__, "--worker", str(width), str(height), method, cut,
                               str(args.paths)], capture_output=True, text=True)
        if done.returncode != 0:
            sys.exit(f"hd_interior: the render {spec} failed: {done.stderr.strip().splitlines()[-1:]}")
        run = json.loads(done.stdout.strip().splitlines()[-1])
        run["process_seconds"] = time.perf_counter() - started
        runs.append(run)
        print(f"{spec}: {run['seconds']:.0f} s ({run['cpu_seconds']:.0f} s CPU), {run['vpls']:,} VPLs, "
              f"peak RSS {run['peak_rss_mb']:.0f} MB", flush=True)
    if args.scale < 1:
        return
    out = {"date": time.strftime("%Y-%m-%dT%H:%M:%S"), "machine": f"{platform.machine()}, 2 cores",
           "git_head": subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                                      text=True).stdout.strip(), "runs": runs}
    (BENCH / "results" / "hd_interior.json").write_text(json.dumps(out, indent=1))
    lines = ["# A 1920x1080 interior with ~100,000 VPLs", "",
             f"`.venv/bin/python bench/hd_interior.py` on {out['date']} ({out['machine']}, shared machine; "
             f"{out['git_head']}): examples/area_lights_room.py at {width}x{height}, one AA sample, one VPL pass of "
             f"{args.paths:,} light paths, local VPLs off, {THREADS} threads. Peak RSS: the "
             "process's VmHWM (bpy, the exported scene and the render). Goal: under "
             f"{TARGET_SECONDS / 60:.0f} minutes and {TARGET_MB / 1024:.0f} GB.", "",
             "| method | cut | VPLs | render time [s] (CPU) | stages [s] | peak RSS [MB] (before the render) | "
             "goal met |",
             "|---|---|---|---|---|---|---|"]
    for r in runs:
        stages = ", ".join(f"{k} {v:.0f}" for k, v in r["stages"].items())
        met = r["seconds"] < TARGET_SECONDS and r["peak_rss_mb"] < TARGET_MB
        lines.append(f"| {r['method']} | {r['cut']} | {r['vpls']:,} | {r['seconds']:.0f} ({r['cpu_seconds']:.0f}) | "
                     f"{stages} | "
                     f"{r['peak_rss_mb']:.0f} ({r['peak_before_render_mb']:.0f}) | {'yes' if met else 'no'} |")
    (BENCH / "results" / "hd_interior.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
