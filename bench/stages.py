"""Per-stage wall time, CPU time and their ratio on 1 and 2 threads, for every benchmark
scene: which stages of a render run on one core.

    .venv/bin/python bench/stages.py [SCENE[@WxH] ...] [--repeats 3] [--scale 0.5] [--threads 1 2]
                                     [--variants defaults local] [--time-limit SECONDS]

Every scene (bench/scenes.py's DEFAULT_SCENES and the other examples/*.py scripts) is
loaded and exported (export.build_scene, as the engine does) in a subprocess of its own
(fresh bpy state), then rendered by the core in that process with the engine's defaults
(vpl_engine.Settings(), only `threads` set), and once more with local VPLs on
(`use_local=True`), on each thread count. Each render runs in a fresh Session; its
"build" stage is Session.accel(threads) + Session.lights() called and timed before
render() (the Embree scene and the light sampler), the other stages are the report's
(report.seconds / report.cpu_seconds: wall and process CPU seconds of "emission",
"direct", "global", "local"). Medians over the repeats, per stage. The resolution is the
bench's (bench/run.py: DEFAULT_SCALE of the scenes' sizes) unless --scale says otherwise.
Each stage also gets its mean count of runnable Python threads (bench/runnable.py: not
waiting for the GIL, a lock or a future), which unlike CPU/wall does not fall when other
processes share the cores: what the stage would keep busy on an idle machine.

Writes bench/results/stages.md and .json. A stage is flagged when it takes over
FLAG_SHARE of a render with CPU/wall below FLAG_RATIO on 2 threads (the goal of "Good by
default" item 4).
"""
import argparse
import datetime
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent
sys.path[:0] = [str(REPO), str(REPO / "tests"), str(BENCH)]

import scenes  # noqa: E402
from runnable import Runnable, stage_intervals  # noqa: E402

PYTHON = REPO / ".venv" / "bin" / "python"
OUT = BENCH / "results"
DEFAULT_SCALE = 0.5          # bench/run.py's
EXTRA_SCENES = [f"{REPO}/examples/cornell_box.py@256x256", f"{REPO}/examples/door_gap.py@320x240",
                f"{REPO}/examples/many_lights.py@256x192"]
STAGES = ("build", "emission", "direct", "global", "local")
VARIANTS = {"defaults": {}, "local": {"use_local": True}}
FLAG_SHARE, FLAG_RATIO, FLAG_THREADS = 0.05, 1.8, 2


def log(text):
    print(text, flush=True)


# ---------------------------------------------------------------------------------------
# The worker: one scene, in its own process

def measure_scene(spec, threads_list, repeats, variants, time_limit):
    """{variant: {threads: {"runs": [...], "stages": {stage: medians}}}} for one scene."""
    scenes.load(spec.path, spec.width, spec.height)
    from blender_util import export_scene
    start = time.perf_counter()
    scene = export_scene()
    out = {"export_seconds": time.perf_counter() - start, "triangles": int(len(scene.triangles)),
           "variants": {}}
    ve = sys.modules["vpl_render"].vpl_engine
    for variant in variants:
        extra = VARIANTS[variant]
        for threads in threads_list:
            settings = ve.Settings(threads=threads, **extra, **({"time_limit": time_limit} if time_limit else {}))
            runs = []
            for _ in range(repeats):
                with ve.Session(scene) as session, Runnable() as sampler, stage_intervals(ve) as intervals:
                    wall, cpu, start = time.perf_counter(), time.process_time(), time.monotonic()
                    session.accel(settings.thread_count)
                    session.lights()
                    build = (time.perf_counter() - wall, time.process_time() - cpu)
                    intervals.append(("build", start, time.monotonic()))
                    wall0 = time.perf_counter()
                    result = session.render(settings)
                    total = time.perf_counter() - wall0
                report = result.report
                runnable = sampler.per_stage(intervals)
                run = {"build": {"wall": build[0], "cpu": build[1], "runnable": runnable["build"][0]},
                       "render_wall": total + build[0], "rays": report.rays}
                for stage in report.seconds:
                    run[stage] = {"wall": report.seconds[stage], "cpu": report.cpu_seconds[stage],
                                  "runnable": runnable.get(stage, (float("nan"),))[0]}
                runs.append(run)
                log(f"  {spec.name} {variant} {threads}t: {run['render_wall']:.2f} s "
                    f"(build {build[0]:.2f} s, {report.stage_times()})")
            stages = {}
            for stage in STAGES:
                got = [r[stage] for r in runs if stage in r]
                if got:
                    stages[stage] = {key: statistics.median(g[key] for g in got) for key in ("wall", "cpu", "runnable")}
            out["variants"].setdefault(variant, {})[str(threads)] = {
                "runs": runs, "stages": stages, "render_wall": statistics.median(r["render_wall"] for r in runs),
                "rays_per_second": statistics.median(r["rays"] / r["render_wall"] for r in runs)}
    return out


def worker(args):
    spec = scenes.parse_spec(args.worker)
    result = measure_scene(spec, args.threads, args.repeats, args.variants, args.time_limit)
    Path(args.result).write_text(json.dumps(result, indent=1))


# ---------------------------------------------------------------------------------------
# The orchestrator

def run_scene(text, args, tmp):
    """One scene's measurements in a subprocess, or {"error": its one-line error}."""
    result_path = tmp / (Path(text.partition("@")[0]).stem + ".json")
    result_path.unlink(missing_ok=True)
    cmd = [str(PYTHON), str(Path(__file__).resolve()), "--worker", text, "--result", str(result_path),
           "--repeats", str(args.repeats), "--threads", *map(str, args.threads), "--variants", *args.variants,
           "--time-limit", str(args.time_limit)]
    proc = subprocess.run(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    for line in proc.stdout.splitlines():
        if line.startswith("  "):
            log(line)
    if proc.returncode != 0 or not result_path.exists():
        lines = [line for line in proc.stdout.strip().splitlines() if line.strip()]
        error = next((line for line in reversed(lines) if "Error" in line or "error" in line),
                     lines[-1] if lines else f"exit {proc.returncode}")
        return {"error": error.strip()}
    return json.loads(result_path.read_text())


def runnable_of(stage):
    """A stage's runnable threads (nan in results from before they were measured)."""
    return stage.get("runnable", float("nan"))


def sum_stages(stages):
    return sum(v["wall"] for v in stages.values())


def flags(result):
    """(scene, variant, stage, share, ratio, runnable) of every stage over FLAG_SHARE of a
    render with CPU/wall or runnable threads below FLAG_RATIO on FLAG_THREADS threads."""
    out = []
    for scene in result["scenes"]:
        for variant, by_threads in scene.get("variants", {}).items():
            entry = by_threads.get(str(FLAG_THREADS))
            if not entry:
                continue
            total = sum_stages(entry["stages"])
            for stage, v in entry["stages"].items():
                share, ratio = v["wall"] / total, v["cpu"] / max(v["wall"], 1e-9)
                if share > FLAG_SHARE and min(ratio, runnable_of(v)) < FLAG_RATIO:
                    out.append((scene["name"], variant, stage, share, ratio, runnable_of(v)))
    return out


def aggregate(result, variant, threads):
    """{stage: (wall, cpu)} summed over the scenes measured, and the scenes' count."""
    sums, count = {}, 0
    for scene in result["scenes"]:
        entry = scene.get("variants", {}).get(variant, {}).get(str(threads))
        if not entry:
            continue
        count += 1
        for stage, v in entry["stages"].items():
            wall, cpu = sums.get(stage, (0.0, 0.0))
            sums[stage] = (wall + v["wall"], cpu + v["cpu"])
    return sums, count


def one_core(result):
    """The "What runs on one core" paragraph, from the medians: per variant, the time in
    (scene, stage) pairs below FLAG_RATIO CPU/wall on FLAG_THREADS threads."""
    lines = []
    for variant in VARIANTS:
        entries = [(s["name"], s["variants"][variant][str(FLAG_THREADS)]) for s in result["scenes"]
                   if str(FLAG_THREADS) in s.get("variants", {}).get(variant, {})]
        if not entries:
            continue
        total = sum(sum_stages(e["stages"]) for _, e in entries)
        slow_total, parts = 0.0, []
        for stage in STAGES:
            got = [(name, e["stages"][stage]) for name, e in entries if stage in e["stages"]]
            if not got:
                continue
            wall, cpu = sum(v["wall"] for _, v in got), sum(v["cpu"] for _, v in got)
            slow = [(name, v) for name, v in got if v["cpu"] / max(v["wall"], 1e-9) < FLAG_RATIO]
            slow_wall = sum(v["wall"] for _, v in slow)
            slow_total += slow_wall
            where = ", ".join(f"{name} {v['cpu'] / max(v['wall'], 1e-9):.2f}" for name, v in slow)
            parts.append(f"{stage} {cpu / max(wall, 1e-9):.2f} overall ({wall / total:.1%} of the time), below "
                         f"{FLAG_RATIO} in {len(slow)} of {len(got)} scenes" + (f" ({where}; {slow_wall / total:.1%} "
                                                                               f"of the time)" if slow else ""))
        run = [f"{stage} " + "/".join(f"{runnable_of(e['stages'][stage]):.2f}" for _, e in entries
                                      if stage in e["stages"]) for stage in STAGES if any(stage in e["stages"]
                                                                                     for _, e in entries)]
        parts_runnable = f" Runnable threads per stage (scenes in order: {', '.join(n for n, _ in entries)}): " \
                         f"{'; '.join(run)}."
        # The renders stop at the time limit, so the work they do in it is what speeds up: rays per second.
        speedups = sorted((s["variants"][variant][str(FLAG_THREADS)]["rays_per_second"] /
                           s["variants"][variant]["1"]["rays_per_second"], s["name"])
                          for s in result["scenes"] if "1" in s.get("variants", {}).get(variant, {})
                          and str(FLAG_THREADS) in s["variants"][variant]
                          and "rays_per_second" in s["variants"][variant]["1"])
        speed = (f" Speed-up of the whole render from 1 to {FLAG_THREADS} threads (rays traced per second of "
                 f"render): {speedups[0][0]:.2f}x ({speedups[0][1]}) to {speedups[-1][0]:.2f}x ({speedups[-1][1]})."
                 if speedups else "")
        lines.append(f"- **{variant}** ({len(entries)} scenes, {FLAG_THREADS} threads, {total:.1f} s of stage time "
                     f"summed): {slow_total / total:.1%} of the time is in stages below {FLAG_RATIO} CPU/wall in "
                     f"their scene. Per stage: {'; '.join(parts)}.{parts_runnable}{speed}")
        sums1, count1 = aggregate(result, variant, 1)
        if count1:
            total1 = sum(w for w, _ in sums1.values())
            over = [f"{st} {c / max(w, 1e-9):.2f} ({w / total1:.1%} of the time)" for st, (w, c) in sums1.items()
                    if c / max(w, 1e-9) > 1.2]
            under = [f"{st} {c / max(w, 1e-9):.2f}" for st, (w, c) in sums1.items() if c / max(w, 1e-9) <= 1.2]
            lines.append(f"  On 1 thread (`threads=1`): {', '.join(under) or 'no stage'} CPU/wall; above 1.2, "
                         f"i.e. using more than the one thread asked for: {', '.join(over) or 'none'}.")
    return lines


def write_report(result, out):
    (out / "stages.json").write_text(json.dumps(result, indent=1))
    meta = result["meta"]
    lines = ["# Stage times: wall, CPU and CPU/wall on 1 and 2 threads", "",
             "`make bench-stages` (`.venv/bin/python bench/stages.py"
             + (f" --time-limit {meta['time_limit']:g}" if meta.get("time_limit") else "") +
             f"`), {meta['date']}, {meta['machine']} "
             f"(load average {meta['load_average']:.2f} at the start), {meta['seconds']:.0f} s in all.",
             "Engine defaults (`vpl_engine.Settings()`) with `threads` = 1 / 2"
             + (", and again with `use_local=True`" if "local" in meta.get("variants", VARIANTS) else "")
             + (f", each with a time limit of {meta['time_limit']:g} s" if meta.get("time_limit") else "") +
             f"; each render in a fresh Session of an exported scene, medians over "
             f"{meta['repeats']} repeats; resolution {meta['scale']:g} x the bench's scene sizes "
             f"(bench/run.py renders at 0.5). \"build\": `Session.accel(threads)` + `Session.lights()` "
             f"timed before `render()` (Embree scene, light sampler); the other stages are "
             f"`report.seconds` / `report.cpu_seconds` (process CPU time, all threads). Share: of "
             f"the sum of the stages' wall time (build included). **Flagged** (bold): over "
             f"{FLAG_SHARE:.0%} of the render with CPU/wall or runnable threads < {FLAG_RATIO} on "
             f"{FLAG_THREADS} threads. Runnable: the mean count of the render's Python threads runnable "
             f"(not waiting for the GIL, a lock or a future; bench/runnable.py), the cores the stage "
             f"would keep busy on an idle machine whatever the load.", ""]
    flagged = flags(result)
    lines += ["## What runs on one core", "",
              "Summed over the scenes, each stage's CPU/wall on 2 threads (process CPU seconds / wall "
              "seconds; 1.0 = one core busy, 2.0 = both) and its share of the render time:", ""]
    lines += one_core(result) + [""]
    if result.get("findings"):
        lines += ["## Findings", ""] + result["findings"] + [""]
    lines += [f"## Flagged stages ({FLAG_THREADS} threads, share > {FLAG_SHARE:.0%}, CPU/wall or runnable < "
              f"{FLAG_RATIO})", ""]
    if flagged:
        lines += ["| scene | variant | stage | share | CPU/wall | runnable |", "|---|---|---|---:|---:|---:|"]
        lines += [f"| {s} | {v} | {st} | {sh:.0%} | {r:.2f} | {n:.2f} |" for s, v, st, sh, r, n in flagged]
    else:
        lines.append("None.")
    lines.append("")
    lines += ["## Per scene", ""]
    for scene in result["scenes"]:
        lines.append(f"### {scene['name']} ({scene['size']})")
        lines.append("")
        if "error" in scene:
            lines += [f"Failed: `{scene['error']}`", ""]
            continue
        lines += [f"{scene['triangles']} triangles, export {scene['export_seconds']:.2f} s.", ""]
        for variant, by_threads in scene["variants"].items():
            for threads, entry in by_threads.items():
                total = sum_stages(entry["stages"])
                lines += [f"{variant}, {threads} thread{'s' if threads != '1' else ''}: "
                          f"{total:.2f} s (median stage sum)", "",
                          "| stage | wall s | CPU s | CPU/wall | runnable | share of the render |",
                          "|---|---:|---:|---:|---:|---:|"]
                for stage, v in entry["stages"].items():
                    share, ratio = v["wall"] / total, v["cpu"] / max(v["wall"], 1e-9)
                    bold = threads == str(FLAG_THREADS) and share > FLAG_SHARE and \
                        min(ratio, runnable_of(v)) < FLAG_RATIO
                    name = f"**{stage}**" if bold else stage
                    runnable = runnable_of(v)
                    lines.append(f"| {name} | {v['wall']:.3f} | {v['cpu']:.3f} | {ratio:.2f} | "
                                 f"{'-' if math.isnan(runnable) else f'{runnable:.2f}'} | {share:.1%} |")
                lines.append("")
    (out / "stages.md").write_text("\n".join(lines))


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenes", nargs="*", help="scene files (.blend or examples/*.py), optionally @WxH")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--scale", type=float, default=DEFAULT_SCALE, help="factor on the scenes' sizes")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    parser.add_argument("--time-limit", type=float, default=0.0,
                        help="a time limit on each render (make bench-stages: 10; 0 = none: each render ends at "
                             "the noise threshold, minutes on some scenes)")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--report-only", action="store_true", help="rewrite stages.md from --out's stages.json")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--result", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        return worker(args)
    if args.report_only:
        return write_report(json.loads((args.out / "stages.json").read_text()), args.out)
    import tempfile
    tmp = Path(tempfile.mkdtemp(prefix="stages_"))
    texts = args.scenes or (scenes.DEFAULT_SCENES + EXTRA_SCENES)
    started = time.time()
    result = {"meta": {"date": datetime.datetime.now().isoformat(timespec="seconds"),
                       "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
                       "load_average": os.getloadavg()[0], "repeats": args.repeats, "scale": args.scale,
                       "threads": args.threads, "time_limit": args.time_limit, "variants": {v: VARIANTS[v] for v in args.variants}},
              "scenes": []}
    args.out.mkdir(parents=True, exist_ok=True)
    for text in texts:
        spec = scenes.parse_spec(text)
        if "@" in text:
            spec = spec.scaled(args.scale)
        size = f"{spec.width}x{spec.height}"
        log(f"scene {spec.name} {size}")
        entry = run_scene(f"{spec.path}@{size}", args, tmp)
        if "error" in entry:
            log(f"  failed: {entry['error']}")
        result["scenes"].append({"name": spec.name, "path": str(spec.path), "size": size, **entry})
        result["meta"]["seconds"] = time.time() - started
        write_report(result, args.out)
    result["meta"]["seconds"] = time.time() - started
    write_report(result, args.out)
    log(f"done in {result['meta']['seconds']:.0f} s: {args.out / 'stages.md'}")


if __name__ == "__main__":
    main()
