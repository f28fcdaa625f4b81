"""Animation benchmark: a 50-frame camera fly-through of the Cornell box (static geometry),
rendered with `bpy.ops.render.render(animation=True)`.

    .venv/bin/python bench/animation.py [--frames 50] [--resolution 48x36] [--out bench/results]

Measures, each configuration in a fresh `.venv/bin/python bench/animation.py --child JOB`
process (engine defaults plus resolution, max bounces 4 as bench/run.py, 2 threads):
- Persistent Data off vs on (light tracing, the default distribution): total wall time of
  the animation render call, each frame's time (render_pre -> render_post handlers) and
  resident memory after each frame (VmRSS / VmHWM from /proc/self/status in render_post);
  whether both give the same pixels.
- Flicker and error of light tracing, rejection, Metropolis, and rejection / Metropolis
  with keep_vpls (all with Persistent Data), and of Cycles at equal time (its samples
  fitted to our light-tracing frame time from a pilot and the reference's halves).
Against a converged Cycles reference R_t of every frame (REF_SPP samples as two
independent halves, cached in bench/refs/):
    error_t   = relMSE(I_t, R_t)                                      (bench/metrics.py)
    flicker_t = mean over pixels, channels of ((I_t - I_{t-1}) - (R_t - R_{t-1}))^2 / w
                with w = (R_t^2 + R_{t-1}^2) / 2 + 0.01
the temporal change that is not in the true image, averaged over frames 2..N (rel-MSE's
weight, of both frames: an error that is fresh noise in every frame then gives about
twice its rel-MSE, one that stays put 0). Both also
on the means of BLOCK x BLOCK pixel blocks (the low-frequency part: VPL blotches that
come and go, where pixel noise averages out). The reference's own share (its halves'
difference gives it) is listed and subtracted in the "true" columns.
Writes bench/results/animation.md and animation.json.
"""
import argparse
import datetime
import hashlib
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent
sys.path[:0] = [str(REPO), str(REPO / "tests"), str(BENCH)]

import metrics  # noqa: E402

PYTHON = REPO / ".venv" / "bin" / "python"
REFS = BENCH / "refs"
SCENE = REPO / "examples" / "cornell_box.py"
FRAMES = 50
RESOLUTION = (48, 36)
BOUNCES, THREADS = 4, 2
# Camera keyframes (frame as a fraction of the animation, location in m, pitch and yaw in
# degrees: pitch 0 looks horizontally along +Y into the box, yaw > 0 turns left). From the
# original viewpoint outside the open front, in through the opening past the short block,
# looking around at the walls and the blocks (frames 6-17 of 50 see past the front edge
# of a side wall into the black world, up to 10% of the pixels).
CAMERA_PATH = (
    (0.0, (0.0, -0.75, 0.27), (0.0, 0.0)),
    (0.35, (0.06, -0.35, 0.30), (-4.0, -12.0)),
    (0.7, (-0.08, -0.05, 0.34), (-12.0, 22.0)),
    (1.0, (0.10, 0.02, 0.38), (-22.0, -28.0)),
)
# (name, engine settings beyond the defaults); all rendered with Persistent Data on.
VPL_CONFIGS = (
    ("LIGHT_TRACING", {"distribution": "LIGHT_TRACING"}),
    ("REJECTION", {"distribution": "REJECTION"}),
    ("REJECTION + keep_vpls", {"distribution": "REJECTION", "keep_vpls": True}),
    ("METROPOLIS", {"distribution": "METROPOLIS"}),
    ("METROPOLIS + keep_vpls", {"distribution": "METROPOLIS", "keep_vpls": True}),
)
REF_SPP, REF_SEEDS = 512, (1001, 1002)
PILOT_SPP, PILOT_FRAMES = 16, 8
BLOCK = 4
RSS_TARGET = 0.05


def log(text):
    print(text, flush=True)


# ---------------------------------------------------------------------------------------
# The child: one animation render in this process

def animate_camera(scene, frames):
    camera = scene.camera
    camera.rotation_mode = "XYZ"
    for fraction, location, (pitch, yaw) in CAMERA_PATH:
        frame = 1 + round(fraction * (frames - 1))
        camera.location = location
        camera.rotation_euler = (math.radians(90.0 + pitch), 0.0, math.radians(yaw))
        camera.keyframe_insert("location", frame=frame)
        camera.keyframe_insert("rotation_euler", frame=frame)
    scene.frame_start, scene.frame_end, scene.frame_step = 1, frames, 1


def memory():
    """VmRSS and VmHWM (peak) of this process in MB."""
    out = {}
    with open("/proc/self/status") as status:
        for line in status:
            key, _, value = line.partition(":")
            if key in ("VmRSS", "VmHWM"):
                out[key] = int(value.split()[0]) / 1024
    return out


def child(job_path):
    import resource
    import bpy
    import scenes
    from blender_util import configure_cycles, configure_vpl, read_exr

    job = json.loads(Path(job_path).read_text())
    out = Path(job["out"])
    out.mkdir(parents=True, exist_ok=True)
    vpl = job["engine"] == "vpl"
    scene = scenes.load(SCENE, job["width"], job["height"], with_addon=vpl)
    animate_camera(scene, job["frames"])
    if vpl:
        configure_vpl(scene, auto_samples=False, use_local=False, max_bounces=BOUNCES, threads=THREADS, **job["settings"])
    else:
        configure_cycles(scene, job["samples"], BOUNCES, threads=THREADS, seed=job["seed"])
    scene.render.use_persistent_data = job["persistent"]
    image = scene.render.image_settings
    if hasattr(image, "media_type"):
        image.media_type = "IMAGE"
    image.file_format, image.color_depth = "OPEN_EXR", "32"
    scene.render.filepath = str(out / "frame_####")
    scene.render.use_file_extension = True

    frames, started = [], {}
    engine_module = sys.modules.get("vpl_render.engine")

    def cpu():
        usage = resource.getrusage(resource.RUSAGE_SELF)
        return usage.ru_utime + usage.ru_stime

    def pre(scene_, *args):
        started["t"], started["cpu"] = time.perf_counter(), cpu()

    def post(scene_, *args):
        row = {"frame": scene_.frame_current, "seconds": time.perf_counter() - started["t"],
               "cpu_seconds": cpu() - started["cpu"], **memory(),
               "maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
        if vpl and engine_module.last_render is not None:
            report = engine_module.last_render.report
            row.update(reused=dict(report.reused), vpls=report.vpls_total,
                       stage_seconds={k: round(v, 4) for k, v in report.seconds.items()})
        frames.append(row)
    bpy.app.handlers.render_pre.append(pre)
    bpy.app.handlers.render_post.append(post)
    before = memory()
    start = time.perf_counter()
    bpy.ops.render.render(animation=True, scene=scene.name)
    total = time.perf_counter() - start
    paths = [out / f"frame_{f:04d}.exr" for f in range(1, job["frames"] + 1)]
    missing = [p.name for p in paths if not p.exists()]
    if missing or len(frames) != job["frames"]:
        raise RuntimeError(f"animation wrote {len(frames)} frames, missing files {missing[:5]}")
    np.save(out / "frames.npy", np.stack([read_exr(p)[""][..., :3] for p in paths]).astype(np.float32))
    stats = {"total_seconds": total, "memory_before": before, "frames": frames, "blender": bpy.app.version_string}
    (out / "stats.json").write_text(json.dumps(stats, indent=1))


# ---------------------------------------------------------------------------------------
# The parent

def run_child(job, workdir, tag):
    out = workdir / tag.replace(" ", "").replace("+", "_")
    job = dict(job, out=str(out))
    out.mkdir(parents=True, exist_ok=True)
    job_path = out / "job.json"
    job_path.write_text(json.dumps(job, indent=1))
    start = time.perf_counter()
    with open(out / "log.txt", "w") as log_file:
        proc = subprocess.run([str(PYTHON), str(Path(__file__).resolve()), "--child", str(job_path)], cwd=REPO,
                              stdout=log_file, stderr=subprocess.STDOUT)
    if proc.returncode != 0 or not (out / "stats.json").exists():
        tail = "".join((out / "log.txt").read_text(errors="replace").splitlines(True)[-25:])
        raise RuntimeError(f"animation '{tag}' failed (exit {proc.returncode}):\n{tail}")
    stats = json.loads((out / "stats.json").read_text())
    stats["process_seconds"] = time.perf_counter() - start
    times = [f["seconds"] for f in stats["frames"]]
    log(f"  {tag:28s} total {stats['total_seconds']:6.1f}s  frame median {np.median(times):.2f}s"
        f"  first {times[0]:.2f}s  VmRSS {stats['frames'][-1]['VmRSS']:.0f} MB")
    return stats, np.load(out / "frames.npy")


def reference(args, workdir):
    """(a, b): two independent Cycles animations of REF_SPP / 2 samples each (cached), and
    the stats of the first (its frame times calibrate Cycles at equal time)."""
    import bpy
    from scenes import SceneSpec

    key_text = json.dumps([SceneSpec(SCENE, *args.resolution).file_hash(), CAMERA_PATH,
        args.frames, args.resolution, BOUNCES, REF_SPP, REF_SEEDS, bpy.app.version_string])
    key = hashlib.sha256(key_text.encode()).hexdigest()[:12]
    path = REFS / f"animation_{SCENE.stem}_{args.resolution[0]}x{args.resolution[1]}_{args.frames}f_{key}.npz"
    if path.exists():
        data = np.load(path)
        return data["a"], data["b"], json.loads(str(data["stats"])), True
    log(f"  reference: {REF_SPP} spp per frame as two halves")
    halves, stats = [], None
    for seed in REF_SEEDS:
        half_stats, frames = run_child(dict(base_job(args), engine="cycles", samples=REF_SPP // 2, seed=seed,
                                            persistent=True), workdir, f"reference_{seed}")
        halves.append(frames)
        stats = stats or half_stats
    REFS.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, a=halves[0], b=halves[1], stats=json.dumps(stats), key=key_text)
    return halves[0], halves[1], stats, False


def base_job(args):
    return {"width": args.resolution[0], "height": args.resolution[1], "frames": args.frames}


def blocks(images):
    """Means of BLOCK x BLOCK pixel blocks of (N, H, W, 3) frames."""
    n, h, w = images.shape[0], images.shape[1] // BLOCK, images.shape[2] // BLOCK
    return images[:, :h * BLOCK, :w * BLOCK].reshape(n, h, BLOCK, w, BLOCK, 3).mean(axis=(2, 4))


def pair_weights(ref):
    """1 / w of every consecutive pair (t-1, t): w = (R_t^2 + R_{t-1}^2) / 2 + eps."""
    ref = metrics.rgb(ref)
    return 1.0 / ((ref[1:] ** 2 + ref[:-1] ** 2) / 2 + metrics.REL_MSE_EPSILON)


def errors(frames, ref):
    """Per-frame rel-MSE against R_t and per-pair flicker (see the module doc)."""
    rel = [metrics.rel_mse(frames[t], ref[t]) for t in range(len(ref))]
    change = np.diff(metrics.rgb(frames), axis=0) - np.diff(metrics.rgb(ref), axis=0)
    flicker = list(np.mean(change ** 2 * pair_weights(ref), axis=(1, 2, 3)).astype(float))
    return rel, flicker


def reference_own(a, b, ref):
    """The reference's own rel-MSE and flicker: d = (a - b) / 2 has the variance of R's
    error, so mean d^2 / (R^2 + eps) estimates what R's noise adds to every rel-MSE, and
    the same of d_t - d_{t-1} what it adds to every flicker."""
    d = (a.astype(np.float64) - b) / 2
    rel = float(np.mean(d ** 2 / (ref.astype(np.float64) ** 2 + metrics.REL_MSE_EPSILON)))
    flicker = float(np.mean((d[1:] - d[:-1]) ** 2 * pair_weights(ref)))
    return rel, flicker


def measure(name, stats, frames, ref, ref_blocks, own, own_blocks, persistent=True, **extra):
    times = [f["seconds"] for f in stats["frames"]]
    rss = [f["VmRSS"] for f in stats["frames"]]
    rel, flicker = errors(frames, ref)
    rel_b, flicker_b = errors(blocks(frames), ref_blocks)
    row = dict(name=name, persistent=persistent, total_seconds=stats["total_seconds"],
               frame_seconds_median=float(np.median(times)),
               frame_cpu_seconds_median=float(np.median([f["cpu_seconds"] for f in stats["frames"]])), first_frame_seconds=times[0],
               later_frames_seconds_median=float(np.median(times[1:])), frame_seconds=times,
               vmrss_mb=rss, vmhwm_mb=[f["VmHWM"] for f in stats["frames"]],
               rss_spread=(max(rss) - min(rss)) / min(rss), rss_growth_2_to_last=(rss[-1] - rss[1]) / rss[1],
               rel_mse=float(np.mean(rel)), rel_mse_true=float(np.mean(rel)) - own[0],
               flicker=float(np.mean(flicker)), flicker_true=float(np.mean(flicker)) - own[1],
               rel_mse_blocks_true=float(np.mean(rel_b)) - own_blocks[0],
               flicker_blocks_true=float(np.mean(flicker_b)) - own_blocks[1],
               rel_mse_per_frame=rel, flicker_per_pair=flicker, **extra)
    if "reused" in stats["frames"][-1]:
        row["vpl_sets_reused"] = [f["reused"].get("vpl_sets", 0) for f in stats["frames"]]
        row["vpls_per_frame_median"] = float(np.median([f["vpls"] for f in stats["frames"]]))
    log(f"    {name}: rel-MSE {row['rel_mse_true']:.5f}  flicker {row['flicker_true']:.5f}"
        f"  blocks {row['rel_mse_blocks_true']:.5f} / {row['flicker_blocks_true']:.5f}")
    return row


def git_state():
    """The commit and the files edited in the working tree (others may edit while it runs)."""
    def git(*cmd):
        return subprocess.run(["git", *cmd], cwd=REPO, capture_output=True, text=True).stdout.strip()
    dirty = [line[3:] for line in git("status", "--porcelain", "--untracked-files=no").splitlines()]
    return f"commit {git('rev-parse', '--short', 'HEAD')}" + (f", edited: {', '.join(dirty)}" if dirty else "")


def timing_summary(stats, persistent):
    frames = stats["frames"]
    rss = [f["VmRSS"] for f in frames]
    return {"persistent": persistent, "total_seconds": stats["total_seconds"],
            "frame_seconds": [f["seconds"] for f in frames], "frame_cpu_seconds": [f["cpu_seconds"] for f in frames],
            "vmrss_mb": rss, "vmhwm_mb": [f["VmHWM"] for f in frames],
            "rss_spread": (max(rss) - min(rss)) / min(rss), "rss_growth_2_to_last": (rss[-1] - rss[1]) / rss[1]}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--frames", type=int, default=FRAMES)
    parser.add_argument("--resolution", default="x".join(map(str, RESOLUTION)), help="WxH")
    parser.add_argument("--out", type=Path, default=BENCH / "results")
    parser.add_argument("--work", type=Path, help="directory for the frames (default: a temporary one)")
    parser.add_argument("--report", action="store_true", help="only rewrite animation.md from animation.json")
    args = parser.parse_args(argv)
    if args.child:
        return child(args.child)
    if args.report:
        return write_report(json.loads((args.out / "animation.json").read_text()), args.out / "animation.md")
    args.resolution = tuple(int(v) for v in args.resolution.lower().split("x"))
    work = args.work or Path(tempfile.mkdtemp(prefix="vpl_animation_"))
    started = time.time()
    meta = {"date": datetime.datetime.now().isoformat(timespec="seconds"), "git": git_state(),
            "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
            "load_average_start": os.getloadavg()[0], "scene": str(SCENE.relative_to(REPO)),
            "resolution": args.resolution, "frames": args.frames, "bounces": BOUNCES, "threads": THREADS,
            "ref_spp": REF_SPP, "block": BLOCK, "camera_path": CAMERA_PATH}
    log(f"animation: {SCENE.name} {args.resolution[0]}x{args.resolution[1]}, {args.frames} frames, work {work}")

    # Persistent Data off and on, light tracing, in the order off, on, on, off (other jobs'
    # load drifts: both see the same on average); per frame the median of the two repeats.
    timing = []
    for repeat, persistent in enumerate((False, True, True, False)):
        timing.append(run_child(dict(base_job(args), engine="vpl", settings=VPL_CONFIGS[0][1], persistent=persistent),
                                work, f"LIGHT_TRACING persistent {'on' if persistent else 'off'} {repeat}"))
    off_stats, off_frames = timing[0]
    runs = {"LIGHT_TRACING": timing[1]}
    for name, settings in VPL_CONFIGS[1:]:
        runs[name] = run_child(dict(base_job(args), engine="vpl", settings=settings, persistent=True), work, name)
    a, b, ref_stats, cached = reference(args, work)
    ref = (a.astype(np.float64) + b) / 2
    meta["reference_cached"] = cached
    # Cycles at equal time: t = a + b spp per frame (medians over frames 2..N) from a short
    # pilot and the reference's first half, solved for our light-tracing frame time.
    pilot_stats, _ = run_child(dict(base_job(args), frames=PILOT_FRAMES, engine="cycles", samples=PILOT_SPP, seed=0,
                                    persistent=True), work, "cycles pilot")
    pilot_t = float(np.median([f["seconds"] for f in pilot_stats["frames"][1:]]))
    half_t = float(np.median([f["seconds"] for f in ref_stats["frames"][1:]]))
    per_spp = max((half_t - pilot_t) / (REF_SPP // 2 - PILOT_SPP), 1e-6)
    fixed = max(pilot_t - per_spp * PILOT_SPP, 0.0)
    target = float(np.median([f["seconds"] for stats, _ in timing[1:3] for f in stats["frames"][1:]]))
    cycles_spp = int(max(1, round((target - fixed) / per_spp)))
    meta["cycles_fit"] = {"pilot_spp": PILOT_SPP, "pilot_frame_seconds": pilot_t, "half_spp": REF_SPP // 2,
                          "half_frame_seconds": half_t, "fixed": fixed, "per_spp": per_spp, "target": target,
                          "samples": cycles_spp}
    log(f"  Cycles at equal time: {cycles_spp} spp (frame time {fixed:.3f} + {per_spp * 1000:.2f} ms/spp,"
        f" target {target:.2f}s)")
    cycles = run_child(dict(base_job(args), engine="cycles", samples=cycles_spp, seed=0, persistent=True), work,
                       "Cycles equal time")

    ref_blocks = blocks(ref)
    own = reference_own(a, b, ref)
    own_blocks = reference_own(blocks(a), blocks(b), ref_blocks)
    meta["reference_own"] = {"rel_mse": own[0], "flicker": own[1], "rel_mse_blocks": own_blocks[0],
                             "flicker_blocks": own_blocks[1]}
    rows = [measure("LIGHT_TRACING (Persistent Data off)", off_stats, off_frames, ref, ref_blocks, own, own_blocks,
                    persistent=False)]
    rows += [measure(name, *runs[name], ref, ref_blocks, own, own_blocks) for name, _ in VPL_CONFIGS]
    rows.append(measure(f"Cycles {cycles_spp} spp", *cycles, ref, ref_blocks, own, own_blocks, samples=cycles_spp))
    meta["off_on_max_abs_difference"] = float(max(np.max(np.abs(frames - off_frames)) for _, frames in timing[1:]))
    meta["timing"] = [timing_summary(stats, persistent) for (stats, _), persistent in
                      zip(timing, (False, True, True, False))]
    meta["seconds"] = time.time() - started
    meta["load_average_end"] = os.getloadavg()[0]
    results = {"meta": meta, "runs": rows}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "animation.json").write_text(json.dumps(results, indent=1))
    write_report(results, args.out / "animation.md")
    log(f"done in {meta['seconds']:.0f} s: {args.out / 'animation.md'}")


# ---------------------------------------------------------------------------------------
# The report

# Written by hand from the committed run's numbers (not regenerated).
RECOMMENDATION = """
For camera animations of a static scene: **Persistent Data on, the default light tracing,
keep_vpls irrelevant** (light-tracing VPLs are always kept). Persistent Data rendered the
same pixels as fresh renders (largest difference 0), kept VmRSS flat (0.7% over the 50
frames; target 5%) and saved 4% of the CPU time per frame (wall time 0.84x, mostly other
jobs' load drifting): in this 48x36 box the gather is nearly all of a frame, and what
Persistent Data saves (export, Embree build, light tracing) grows with the scene.

Light tracing had the lowest low-frequency flicker (blocks 1.21e-3) together with
rejection (1.19e-3, with 5% less rel-MSE at 27% more CPU time per frame; the seed being
the same in every frame, consecutive frames probably accept mostly the same light paths).
keep_vpls did not help rejection here: its VPLs, placed for the first view from outside
the box, flickered a little more (1.36e-3) and erred more (blocks 2.51e-3 vs 1.81e-3)
once the camera was inside; leave it off unless the camera stays near its first view.
Metropolis flickered most (1.94e-3, 1.6x light tracing) at 2.9x light tracing's CPU time
per frame; keep_vpls brought it to 1.47e-3 at about light tracing's frame time, so an
animation that needs Metropolis (far-light scenes, not measured here) should turn
keep_vpls on.

The per-pixel flicker (about 0.01 in every configuration) is the pixel noise of 4 AA
samples (gather and direct light), the same whatever the distribution; it is mostly
the same from frame to frame (flicker / (2 rel-MSE) = 0.28: consecutive frames' errors
correlate about 0.7, the seed and the VPLs being the same). Cycles at 297 spp and 0.70x our frame time erred 25x less and flickered 16x
less (31x in blocks): with the engine's defaults, at this size and in this all-diffuse
box, Cycles is the better animation renderer; the tuned settings of bench/run.py
(rejection, local VPLs, more AA samples) were not measured here.
"""


def fmt(x, digits=3):
    return f"{x:.{digits}g}"


def write_report(results, path):
    meta, rows = results["meta"], results["runs"]
    by_name = {r["name"]: r for r in rows}
    on = by_name["LIGHT_TRACING"]
    own = meta["reference_own"]
    w, h = meta["resolution"]
    fit = meta["cycles_fit"]
    lines = [
        "# Animation: Persistent Data, memory over frames, flicker", "",
        f"Generated by `make bench-animation` (bench/animation.py) on {meta['date']}, {meta['machine']}, load average "
        f"{meta['load_average_start']:.2f} at the start and {meta['load_average_end']:.2f} at the end, "
        f"{meta['seconds'] / 60:.1f} min in all (reference {'cached' if meta['reference_cached'] else 'made in this run'})."
        " The machine was shared with other jobs: single timings can be off by tens of percent; ratios are from this "
        "one run, per-frame times are medians over the frames.", "",
        "## Setup", "",
        f"- Scene: {meta['scene']} (static geometry), {w}x{h} pixels, {meta['frames']} frames. The camera is "
        "keyframed (Bezier) from the original viewpoint outside the open front, in through the opening past the "
        "short block, turning right, left and right again while tilting down to the blocks (of 50 frames, 6-17 see "
        "past the front edge of a side wall into the black world, up to 10% of the pixels; black in every render). "
        f"Code: {meta.get('git', 'not recorded')}.",
        "- Every configuration renders the whole animation with `bpy.ops.render.render(animation=True)` in a fresh "
        "process. Engine defaults (4 AA samples, 1024 light paths in 4 VPL passes, clamp 0.1, Blackman-Harris 1.5 "
        f"px) plus resolution, max bounces {meta['bounces']} (as bench/run.py) and {meta['threads']} threads; the "
        "seed is the same in every frame (the engine's default 0).",
        "- Frame time: `render_pre` to `render_post` handler (export, build, render; not the EXR write). Memory: "
        "VmRSS (resident now) and VmHWM (peak so far) from /proc/self/status, read in `render_post` after each "
        "frame (this bpy 5.0 build calls both handlers once per frame of an animation render).",
        f"- Reference R_t: Cycles, CPU, {meta['ref_spp']} spp per frame as two independent halves (seeds 1001, "
        "1002) averaged, no denoiser, no adaptive sampling, clamps 0, blur_glossy 0, light threshold 0, same "
        "bounces and threads, same pixel filter (Blackman-Harris 1.5 px), Persistent Data on; compared in "
        "scene-linear EXR. Cached in bench/refs/.",
        f"- Cycles at equal time: per-frame time t = a + b spp fitted to a {fit['pilot_spp']} spp pilot "
        f"({fit['pilot_frame_seconds']:.2f} s/frame) and the reference's {fit['half_spp']} spp half "
        f"({fit['half_frame_seconds']:.2f} s/frame), solved for our light-tracing frame time with Persistent Data "
        f"({fit['target']:.2f} s): {fit['samples']} spp. Same fair settings as the reference, seed 0 in every frame "
        "(Cycles' default: no animated seed), Persistent Data on.", "",
        "## Definitions", "",
        "- rel-MSE = mean over frames t of relMSE(I_t, R_t), relMSE(x, r) = mean over pixels and RGB of "
        "(x - r)^2 / (r^2 + 0.01) (bench/metrics.py rel_mse).",
        "- **Flicker** = mean over consecutive frames t = 2..N and over pixels and RGB of "
        "((I_t - I_{t-1}) - (R_t - R_{t-1}))^2 / ((R_t^2 + R_{t-1}^2) / 2 + 0.01): the frame-to-frame change "
        "that is not in the true image (the camera's motion changes R as much as I), weighted as rel-MSE with "
        "both frames' reference. An error that is the same in consecutive frames adds nothing; an error "
        "independent from frame to frame adds about twice its rel-MSE, so flicker / (2 x rel-MSE) is about 1 "
        "for errors that are fresh noise every frame and 0 for errors that stay put on the screen.",
        f"- *true*: minus the reference's own share, estimated from its halves a, b: d = (a - b) / 2 has the "
        f"variance of R's noise, so mean d_t^2 / (R_t^2 + 0.01) = {fmt(own['rel_mse'])} is what R's noise adds to every "
        f"rel-MSE, and the same of d_t - d_(t-1), {fmt(own['flicker'])}, what it adds to every flicker.",
        f"- *blocks*: the same on the means of {meta['block']}x{meta['block']} pixel blocks (reference's own: "
        f"rel-MSE {fmt(own['rel_mse_blocks'])}, flicker {fmt(own['flicker_blocks'])}): the low-frequency part, "
        "where pixel noise averages out and what is left is blotches that come and go (what a viewer sees as "
        "flicker of VPL renders).", "",
        "## Persistent Data off vs on (light tracing)", "",
        "Rendered in the order off, on, on, off (other jobs' load drifts over the run). Per frame: wall time "
        "and CPU time (user + system of all threads) from `render_pre` to `render_post`.", "",
        "| run | total for the frames [s] | first frame [s] | frames 2.. median [s] | frames 2.. median CPU [s] | "
        "VmRSS after frame 1 [MB] | VmRSS min-max [MB] | spread (max-min)/min | VmRSS frame 2 -> last | "
        "VmHWM at the end [MB] |",
        "|---|---|---|---|---|---|---|---|---|---|"]
    timing = meta["timing"]
    for i, r in enumerate(timing):
        lines.append(f"| {i + 1}: Persistent Data {'on' if r['persistent'] else 'off'} | {r['total_seconds']:.1f} | "
                     f"{r['frame_seconds'][0]:.2f} | {np.median(r['frame_seconds'][1:]):.2f} | "
                     f"{np.median(r['frame_cpu_seconds'][1:]):.2f} | {r['vmrss_mb'][0]:.0f} | "
                     f"{min(r['vmrss_mb']):.0f}-{max(r['vmrss_mb']):.0f} | {100 * r['rss_spread']:.1f}% | "
                     f"{100 * r['rss_growth_2_to_last']:+.1f}% | {r['vmhwm_mb'][-1]:.0f} |")
    per_mode = {}
    for persistent in (False, True):
        reps = [r for r in timing if r["persistent"] == persistent]
        per_mode[persistent] = {
            "total": float(np.mean([r["total_seconds"] for r in reps])),
            "wall": np.median([r["frame_seconds"] for r in reps], axis=0),
            "cpu": np.median([r["frame_cpu_seconds"] for r in reps], axis=0),
            "spread": max(r["rss_spread"] for r in reps)}
    off_m, on_m = per_mode[False], per_mode[True]
    flat = on_m["spread"] <= RSS_TARGET
    lines += ["", f"Persistent Data on / off (the two repeats' mean total; per frame the median of the two repeats, "
              f"then the median over frames 2..): total {on_m['total'] / off_m['total']:.2f}x "
              f"({on_m['total']:.1f} s vs {off_m['total']:.1f} s), frames 2.. wall time "
              f"{np.median(on_m['wall'][1:]) / np.median(off_m['wall'][1:]):.2f}x, CPU time "
              f"{np.median(on_m['cpu'][1:]) / np.median(off_m['cpu'][1:]):.2f}x; frame 1 (nothing kept yet) "
              f"{on_m['wall'][0]:.2f} s vs {off_m['wall'][0]:.2f} s. RSS target (flat within {100 * RSS_TARGET:.0f}% "
              f"over the frames with Persistent Data): {'met' if flat else 'NOT met'} (largest spread "
              f"{100 * on_m['spread']:.1f}%). Largest pixel difference between the off and the on frames: "
              f"{meta['off_on_max_abs_difference']:.3g} (0: the kept VPL sets render exactly what fresh renders do).",
              ""]
    if "vpl_sets_reused" in on:
        lines += ["VPL sets reused per frame (frames 2..) with Persistent Data: "
                  + ", ".join(f"{r['name']} {int(np.median(r['vpl_sets_reused'][1:]))}" for r in rows[1:]
                              if "vpl_sets_reused" in r) + ".", ""]
    lines += ["## Flicker and error per distribution (Persistent Data on)", "",
              "| configuration | frame median [s] | frame median CPU [s] | rel-MSE | rel-MSE true | flicker | flicker true | flicker true / "
              "(2 rel-MSE true) | blocks: rel-MSE true | blocks: flicker true |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ratio = r["flicker_true"] / (2 * r["rel_mse_true"]) if r["rel_mse_true"] > 0 else float("nan")
        lines.append(f"| {r['name']} | {r['frame_seconds_median']:.2f} | {r['frame_cpu_seconds_median']:.2f} | "
                     f"{fmt(r['rel_mse'])} | {fmt(r['rel_mse_true'])} | "
                     f"{fmt(r['flicker'])} | {fmt(r['flicker_true'])} | {ratio:.2f} | {fmt(r['rel_mse_blocks_true'])} | "
                     f"{fmt(r['flicker_blocks_true'])} |")
    cyc = rows[-1]
    lines += ["", f"Cycles' measured frame time: {cyc['frame_seconds_median']:.2f} s, "
              f"{cyc['frame_seconds_median'] / on['frame_seconds_median']:.2f}x our light-tracing frame "
              f"({on['frame_seconds_median']:.2f} s; the load changed between the calibration and the run).",
              "", "## Recommendation", "", RECOMMENDATION.strip(), "",
              "## Per frame (light tracing)", "",
              "Time: the median of the two repeats; memory: the first repeat of each.", "",
              "| frame | off: time [s] | off: CPU [s] | off: VmRSS [MB] | off: VmHWM [MB] | on: time [s] | on: CPU [s] | "
              "on: VmRSS [MB] | on: VmHWM [MB] | on: flicker to the previous frame | on: rel-MSE |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    off_r, on_r = timing[0], timing[1]
    for i in range(len(on["frame_seconds"])):
        flick = fmt(on["flicker_per_pair"][i - 1]) if i else "-"
        lines.append(f"| {i + 1} | {off_m['wall'][i]:.2f} | {off_m['cpu'][i]:.2f} | {off_r['vmrss_mb'][i]:.0f} | "
                     f"{off_r['vmhwm_mb'][i]:.0f} | {on_m['wall'][i]:.2f} | {on_m['cpu'][i]:.2f} | "
                     f"{on_r['vmrss_mb'][i]:.0f} | {on_r['vmhwm_mb'][i]:.0f} | {flick} | "
                     f"{fmt(on['rel_mse_per_frame'][i])} |")
    path.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
