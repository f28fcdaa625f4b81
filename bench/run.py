"""The benchmark suite: our engine against Cycles at equal wall time.

    .venv/bin/python bench/run.py [SCENE[@WxH] ...] [--quick] [--budgets 2 5 10 30 60] [--out DIR]

For every scene: a cached high-sample Cycles reference (bench/refs/), then for each time
budget one render with our engine, one with Cycles and one with Cycles + OpenImageDenoise,
each in its own subprocess (fresh bpy state; wall time of the render call, peak RSS), all
measured against the reference (relative MSE, HDR-FLIP; bench/metrics.py). Then the
scaling measurements (bench/scaling.py) and the report (bench/report.py).

How each renderer fills a budget (calibration, not a time limit):
- Cycles: wall time is modelled as t = a + b * samples, fitted by least squares to two
  pilot renders (1 and ~1 s worth of samples) and refitted after each budget with every
  render measured so far; the sample count for a budget is (budget - a) / b. Separately
  for the denoised variant, whose fixed cost a includes the denoiser.
- Ours: t = a + b * aa + c * num_vpls + d * local_per_pixel + e * local_per_pixel *
  num_vpls (interleaved VPL passes: each pixel gathers every VPL once whatever aa is; each
  local VPL gathers them all too), fitted to six pilots and refitted
  likewise. Two of the pilots differ only in the seed and give each pass's variance; per
  budget `our_settings()` splits the time after the fixed cost between AA samples
  (= VPL passes), light paths and local VPL batches so as to minimise the sum of the
  passes' errors. Local VPLs on (`--local off` to compare without).
- Either count is capped at MAX_GROWTH x the longest run so far, scaled to the budget, so a
  noisy fit (pilots dominated by fixed costs) cannot ask for hours.
The table reports the times actually measured, and compares ours against Cycles at our
measured wall time (the goal's measure) and at our CPU time (robust to other jobs
competing for the cores): see cycles_rel_mse_at().
"""
import argparse
import datetime
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent
sys.path[:0] = [str(REPO), str(REPO / "tests"), str(BENCH)]

import metrics  # noqa: E402
import scenes  # noqa: E402
from job import PIXEL_FILTER  # noqa: E402

PYTHON = REPO / ".venv" / "bin" / "python"
REFS = BENCH / "refs"
FULL_BUDGETS = (2.0, 5.0, 10.0, 30.0, 60.0)
QUICK_BUDGETS = (2.0, 5.0)
# The scenes at their own sizes (scenes.py: every default scene at least 320 px wide, issue
# #20); a scale below 1 never takes a default scene below scenes.MIN_WIDTH unless --scale
# asks for it. The quick run halves them (160 px Cornell) to stay quick.
DEFAULT_SCALE, QUICK_SCALE = 1.0, 0.5
# Reference samples: at 320 x 320 a 4096 spp Cycles reference takes ~25 min on 2 cores; 1024
# spp takes ~6 min and its own rel-MSE (listed in the report) is removed from both sides
# of the ratio against the true image.
DEFAULT_REF_SPP = 1024
# The defaults benchmark: one render with no time limit (the noise threshold stops it),
# then time_limit = 5, 10, 30, 60 s. Both renderers keep their default pixel filter
# (Blackman-Harris 1.5 px in both; the references of this benchmark are made with it).
DEFAULTS_LIMITS = (0.0, 5.0, 10.0, 30.0, 60.0)
DEFAULT_FILM = ("BLACKMAN_HARRIS", 1.5)
GOAL_SCENES = ("CornellBox-Original", "CornellBox-Glossy-Floor", "CornellBox-Sphere", "door_ajar")
GOAL_RATIO, GOAL_FROM_BUDGET = 0.5, 5.0

# Our settings that do not change with the budget: clamped global VPLs placed by rejection
# sampling (in 5 s renders about even with light tracing at equal time on the Cornell box,
# 2-5x lower rel-MSE on door_ajar), one VPL pass per AA sample (interleaved), plus local
# VPLs. The clamp: on the Cornell box at the 10 and 60 s settings, 0.15 erred 5-10% less
# than 0.1 (the local VPLs carry what it removes) and 0.3 more.
OURS_BASE = {"distribution": "REJECTION", "clamp": 0.15, "interleave_passes": True, "use_local": True,
             "local_tile_size": 16, "seed": 7}
# The local VPLs' own clamp on their connections to the global VPLs. Since a compensation
# path one bounce further restores what it removes (local.py), the bias it leaves is small
# and a larger clamp removes more spikes: at the 30 s and 60 s settings of CornellBox-Sphere,
# 0.1 erred 18% and 12% less than the earlier 0.05 / sqrt(local batches) (0.018) and left
# the image mean within 1%; on CornellBox-Original either way, on Glossy-Floor 6% more.
LOCAL_CLAMP = 0.1
MIN_VPLS = 64
MAX_GROWTH = 4
RETRY_PAUSE = 30


def log(text):
    print(text, flush=True)


# ---------------------------------------------------------------------------------------
# Subprocess renders

class JobTimeout(RuntimeError):
    """A render killed after its timeout."""


def run_job(job, workdir, tag, retry=True, timeout=None):
    """Render one job in a fresh `.venv/bin/python bench/job.py`; returns its stats with the
    child's peak RSS (os.wait4) and total process time, plus the loaded image. A failed
    render is retried once after a pause (the repository may be mid-edit while the suite
    runs); a second failure raises with the log's tail. With `timeout` (seconds) the process
    is killed after that long and JobTimeout raised (not retried)."""
    from blender_util import read_exr
    import threading

    workdir.mkdir(parents=True, exist_ok=True)
    job = dict(job, output=str(workdir / f"{tag}.exr"))
    job_path = workdir / f"{tag}.job.json"
    job_path.write_text(json.dumps(job, indent=1))
    log_path = workdir / f"{tag}.log"
    start = time.perf_counter()
    with open(log_path, "w") as log_file:
        proc = subprocess.Popen([str(PYTHON), str(BENCH / "job.py"), str(job_path)], cwd=REPO,
                                stdout=log_file, stderr=subprocess.STDOUT)
        killer = threading.Timer(timeout, proc.kill) if timeout else None
        if killer:
            killer.start()
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        if killer:
            killer.cancel()
    process_seconds = time.perf_counter() - start
    if timeout and process_seconds >= timeout and proc.returncode != 0:
        raise JobTimeout(f"render '{tag}' killed after {timeout:.0f} s; log {log_path}")
    stats_path = Path(job["output"]).with_suffix(".json")
    if (proc.returncode != 0 or not stats_path.exists()) and retry:
        log(f"  render '{tag}' failed (exit {proc.returncode}), retrying in {RETRY_PAUSE} s")
        time.sleep(RETRY_PAUSE)
        return run_job(job, workdir, tag, retry=False, timeout=timeout)
    if proc.returncode != 0 or not stats_path.exists():
        tail = "".join(log_path.read_text(errors="replace").splitlines(True)[-25:])
        raise RuntimeError(f"render '{tag}' failed (exit {proc.returncode}); log {log_path}:\n{tail}")
    stats = json.loads(stats_path.read_text())
    stats["peak_rss_mb"] = usage.ru_maxrss / 1024
    stats["process_seconds"] = process_seconds
    passes = read_exr(job["output"])
    combined = next(v for k, v in passes.items() if k.endswith("Combined"))
    return stats, combined, job["output"]


def base_job(spec, args, engine, **extra):
    return dict(scene=str(spec.path), width=spec.width, height=spec.height, engine=engine,
                bounces=args.bounces, threads=args.threads, **extra)


# ---------------------------------------------------------------------------------------
# References

def reference_key(spec, args, film=PIXEL_FILTER):
    """The cache key of a scene's reference: scene file, resolution, bounces, samples,
    pixel filter (the bench's box, or DEFAULT_FILM: both renderers' defaults) and Blender."""
    import bpy

    return json.dumps([spec.file_hash(), spec.width, spec.height, args.bounces, args.ref_spp,
                       list(film), bpy.app.version_string])


def reference(spec, args, workdir, film=PIXEL_FILTER):
    """The cached Cycles reference of a scene: (RGBA image, metadata). Two independent
    half-sample renders, averaged; their difference gives the reference's own rel-MSE.
    `film`: the pixel filter, PIXEL_FILTER (the bench's) or DEFAULT_FILM (the renderers'
    own defaults, for the defaults benchmark)."""
    from blender_util import read_exr, write_exr

    key_text = reference_key(spec, args, film)
    key = hashlib.sha256(key_text.encode()).hexdigest()[:12]
    path = REFS / f"{spec.name}_{spec.width}x{spec.height}_{key}.exr"
    meta_path = path.with_suffix(".json")
    if path.exists() and meta_path.exists():
        return read_exr(path)[""], json.loads(meta_path.read_text()), path
    log(f"  reference: {args.ref_spp} spp at {spec.width}x{spec.height} (two halves)")
    halves, seconds = [], 0.0
    for seed in (1001, 1002):
        job = base_job(spec, args, "cycles", samples=args.ref_spp // 2, seed=seed,
                       default_filter=tuple(film) == DEFAULT_FILM)
        stats, image, _ = run_job(job, workdir, f"{spec.name}_ref_{seed}")
        halves.append(image)
        seconds += stats["render_seconds"]
    image = (halves[0] + halves[1]) / 2
    REFS.mkdir(parents=True, exist_ok=True)
    write_exr(path, image)
    meta = {"samples": args.ref_spp, "render_seconds": seconds, "key": key_text, "film": list(film),
            "rel_mse_self": metrics.reference_rel_mse(halves[0], halves[1], image)}
    meta_path.write_text(json.dumps(meta, indent=1))
    return image, meta, path


# ---------------------------------------------------------------------------------------
# Calibration

class LinearTimeModel:
    """Wall time as a linear function of features, least squares over all measurements."""

    def __init__(self, features):
        self.features = features
        self.params, self.rows, self.times = [], [], []

    def add(self, params, seconds):
        self.params.append(params)
        self.rows.append(self.features(params))
        self.times.append(seconds)

    def coefficients(self):
        coef, *_ = np.linalg.lstsq(np.array(self.rows, float), np.array(self.times, float), rcond=None)
        return np.maximum(coef, [0.0] + [1e-9] * (len(coef) - 1))   # costs are not negative

    def predict(self, params):
        return float(np.dot(self.coefficients(), self.features(params)))


def growth_cap(model, count_of, budget):
    """At most MAX_GROWTH x the count of the longest run measured so far, scaled by budget /
    its time: a noisy fit (pilots dominated by fixed costs) must not ask for hours."""
    longest = int(np.argmax(model.times))
    return MAX_GROWTH * count_of(model.params[longest]) * budget / max(model.times[longest], 1e-3)


def cycles_samples(model, budget):
    a, b = model.coefficients()
    return int(max(1, min((budget - a) / b, growth_cap(model, lambda spp: spp, budget))))


# Light samples per camera sample: AA samples then carry direct light's noise along with
# the edges'.
DIRECT_SAMPLES = 2
# Pilot renders (aa_samples, num_vpls, local_per_pixel, seed): the first two differ only in
# the seed and give each pass's variance; the others vary the counts for the time model.
OUR_PILOTS = ((4, 256, 1, 7), (4, 256, 1, 8), (4, 1024, 1, 7), (16, 256, 1, 7), (4, 256, 4, 7), (4, 1024, 4, 7))
# Which pass's noise each count reduces.
UNIT_PASSES = {"aa_samples": "VPL Direct", "num_vpls": "VPL Global", "local_per_pixel": "VPL Local"}


def unit_variances(passes_a, passes_b, ref_image):
    """Each count's error per unit from two pilots that differ only in the seed: a pass's
    variance in rel-MSE terms (half the mean squared difference) times the pilot's count,
    so that its error with n units is about v / n."""
    weight = 1.0 / (ref_image[..., :3] ** 2 + 0.01)
    aa, paths, local, _ = OUR_PILOTS[0]
    pilot_counts = {"aa_samples": aa, "num_vpls": paths, "local_per_pixel": local}
    out = {}
    for count, name in UNIT_PASSES.items():
        units = pilot_counts[count]
        a, b = (next(v for k, v in p.items() if k.endswith(name))[..., :3] for p in (passes_a, passes_b))
        out[count] = float(np.mean((a - b) ** 2 / 2 * weight)) * units
    return out


def our_settings(model, budget, base, variances):
    """Settings for a budget. The error is about sum_i v_i / n_i (n_i: AA samples, light
    paths, local VPL batches; v_i from unit_variances), each unit costing c_i (the time
    model); the least error at a given time gives every count n_i ~ sqrt(v_i / c_i), the
    time after the fixed cost split in proportion to sqrt(v_i c_i). Every local VPL
    gathers all global VPLs, so a local batch costs more with more light paths and vice
    versa: the split is iterated with the costs at the counts of the last round. One
    interleaved VPL pass per AA sample."""
    fixed, per_sample, per_path, per_local, per_local_path = model.coefficients()
    counts = [c for c in ("aa_samples", "num_vpls", "local_per_pixel") if base["use_local"] or c != "local_per_pixel"]
    n = {"aa_samples": 1.0, "num_vpls": 0.0, "local_per_pixel": 1.0 if base["use_local"] else 0.0}
    for _ in range(20):
        cost = {"aa_samples": per_sample, "num_vpls": per_path + per_local_path * n["local_per_pixel"],
                "local_per_pixel": per_local + per_local_path * n["num_vpls"]}
        total = sum(np.sqrt(variances[c] * cost[c]) for c in counts)
        n.update({c: max(budget - fixed, 0.0) * np.sqrt(variances[c] / cost[c]) / total for c in counts})
    aa = int(np.clip(round(n["aa_samples"]), 1, 256))
    local = int(np.clip(round(n["local_per_pixel"]), 1, 64))
    settings = with_counts(base, aa, 0, local)
    rest = budget - model.predict(settings)
    paths = rest / (per_path + per_local_path * local * base["use_local"])
    cap = growth_cap(model, lambda p: p["num_vpls"], budget)
    return dict(settings, num_vpls=int(max(MIN_VPLS, min(paths, cap))))


# The least time limit of a denoised render (a budget shorter than the denoiser's time).
DENOISED_LEAST_LIMIT = 0.5


def with_counts(base, aa, paths, local, **extra):
    """Our settings with these counts: one interleaved VPL pass per AA sample (rendered as
    set: automatic samples off where the engine has them)."""
    fixed = {"auto_samples": False} if engine_has("auto_samples") else {}
    return dict(base, aa_samples=aa, vpl_passes=aa, direct_samples=DIRECT_SAMPLES, num_vpls=int(paths),
                local_per_pixel=local, local_clamp=LOCAL_CLAMP, **fixed, **extra)


def our_features(settings):
    """t = fixed + per AA sample + per light path + per local batch + per local batch and
    light path (each local VPL gathers every global VPL); with interleaved passes each
    pixel gathers every VPL once whatever aa is."""
    local = settings["local_per_pixel"] * settings["use_local"]
    return [1.0, settings["aa_samples"], settings["num_vpls"], local, local * settings["num_vpls"]]


# ---------------------------------------------------------------------------------------
# The quality benchmark of one scene

def interpolate_loglog(times, errors, t):
    """Error at time t from (time, error) points, log-log linear between neighbours and
    extrapolated with the slope of the nearest two at the ends."""
    order = np.argsort(times)
    lt, le = np.log(np.asarray(times, float)[order]), np.log(np.asarray(errors, float)[order])
    if len(lt) == 1:
        return float(np.exp(le[0]) * times[0] / t)
    x = np.log(t)
    i = int(np.clip(np.searchsorted(lt, x) - 1, 0, len(lt) - 2))
    slope = (le[i + 1] - le[i]) / max(lt[i + 1] - lt[i], 1e-9)
    return float(np.exp(le[i] + slope * (x - lt[i])))


def bench_scene(spec, args, workdir):
    from blender_util import read_exr

    log(f"scene {spec.name} {spec.width}x{spec.height}")
    ref_image, ref_meta, ref_path = reference(spec, args, workdir)
    result = {"name": spec.name, "path": str(spec.path), "width": spec.width, "height": spec.height,
              "reference": ref_meta, "reference_exr": str(ref_path), "runs": []}

    def measure(variant, budget, stats, image, exr, **params):
        values, _ = metrics.evaluate(image, ref_image)
        run = dict(variant=variant, budget=budget, seconds=stats["render_seconds"], cpu_seconds=stats["cpu_seconds"],
                   process_seconds=stats["process_seconds"], peak_rss_mb=stats["peak_rss_mb"],
                   render_rss_mb=stats["peak_rss_mb"] - stats["rss_before_mb"], pass_means=stats["pass_means"],
                   core_info=stats["core_info"],
                   exr=exr, **params, **values)
        result["runs"].append(run)
        log(f"  {variant:12s} budget {budget:5.1f}s  took {run['seconds']:6.2f}s  relMSE {run['rel_mse']:.5f}"
            f"  FLIP {run['flip']:.4f}  {params}")
        return run

    # Pilots.
    # Pilots: Cycles at 1 spp and at about one second's worth (guessed from the first,
    # whose time is mostly per-sample work at 1 spp); the denoised variant at the same counts.
    cycles_models, pilot_spp = {}, [1]
    for variant, denoise in (("cycles", False), ("cycles_oidn", True)):
        if args.oidn_column and not denoise:
            continue
        model = cycles_models[variant] = LinearTimeModel(lambda spp: [1.0, spp])
        for pilot in range(2):
            if len(pilot_spp) == pilot:
                pilot_spp.append(max(4, int(1.0 / max(model.times[0], 0.01))))
            job = base_job(spec, args, "cycles", samples=pilot_spp[pilot], seed=0, denoise=denoise)
            stats, _, _ = run_job(job, workdir, f"{spec.name}_{variant}_pilot{pilot}")
            model.add(pilot_spp[pilot], stats["render_seconds"])
    ours_model = LinearTimeModel(our_features)
    pilot_passes = []
    for pilot, (aa, vpls, local, seed) in enumerate(OUR_PILOTS if not args.oidn_column else ()):
        settings = with_counts(args.ours_base, aa, vpls, local, seed=seed)
        stats, _, exr = run_job(base_job(spec, args, "vpl", settings=settings), workdir, f"{spec.name}_ours_pilot{pilot}")
        ours_model.add(settings, stats["render_seconds"])
        if pilot < 2:
            pilot_passes.append(read_exr(exr))
    if pilot_passes:
        variances = result["unit_variances"] = unit_variances(*pilot_passes, ref_image)
        log(f"  per-unit variances: {variances}")

    # Ours denoised (use_denoising) is what a user gets: the engine's automatic plan with
    # Denoise, its time limit the budget less the denoiser's time (which comes after it):
    # measured on the first pilot's settings, then on each denoised render. The
    # calibrated counts are not for it: they would take the VPLs per pass as if every
    # point gathered every VPL, where Denoise interleaves them (docs/ALGORITHMS.md 23).
    denoise_seconds = 0.0
    if engine_has("use_denoising"):
        settings = with_counts(args.ours_base, *OUR_PILOTS[0][:3], seed=OUR_PILOTS[0][3], use_denoising=True)
        stats, _, _ = run_job(base_job(spec, args, "vpl", settings=settings), workdir, f"{spec.name}_ours_oidn_pilot")
        denoise_seconds = stats["core_info"]["stage_seconds"]["denoise"]
    for budget in args.budgets:
        tag = f"{spec.name}_{budget:g}s"
        kept = ("aa_samples", "vpl_passes", "direct_samples", "num_vpls", "use_local", "local_per_pixel", "clamp")
        if not args.oidn_column:
            settings = our_settings(ours_model, budget, args.ours_base, variances)
            stats, image, exr = run_job(base_job(spec, args, "vpl", settings=settings), workdir, f"{tag}_ours")
            ours_model.add(settings, stats["render_seconds"])
            measure("ours", budget, stats, image, exr, settings={k: settings[k] for k in kept})
        if engine_has("use_denoising"):
            settings = dict(use_denoising=True, noise_threshold=0.0, seed=args.ours_base["seed"],
                            time_limit=round(max(DENOISED_LEAST_LIMIT, budget - denoise_seconds), 2))
            stats, image, exr = run_job(base_job(spec, args, "vpl", settings=settings), workdir, f"{tag}_ours_oidn")
            denoise_seconds = stats["core_info"]["stage_seconds"]["denoise"]
            measure("ours_oidn", budget, stats, image, exr, settings=settings, denoise_seconds=denoise_seconds)
        for variant, denoise in ((("cycles", False),) if not args.oidn_column else ()) + (("cycles_oidn", True),):
            spp = cycles_samples(cycles_models[variant], budget)
            job = base_job(spec, args, "cycles", samples=spp, seed=0, denoise=denoise)
            stats, image, exr = run_job(job, workdir, f"{tag}_{variant}")
            cycles_models[variant].add(spp, stats["render_seconds"])
            measure(variant, budget, stats, image, exr, samples=spp)

    if not args.oidn_column:
        compare_at_equal_time(result)
    return result


def cycles_rel_mse_at(cycles_runs, time_key, t, reference_rel_mse):
    """Undenoised Cycles' rel-MSE against the reference had it run for time t. Every error
    is measured against the same noisy reference, which adds its own rel-MSE r to each:
    measured = k / spp + r for Monte Carlo, so k is the geometric mean of (rel-MSE - r) x spp
    over the measured runs, spp(t) comes from a least-squares fit t = a + b spp to the same
    runs (at least 1 sample), and the result is k / spp(t) + r, comparable with ours."""
    model = LinearTimeModel(lambda spp: [1.0, spp])
    for r in cycles_runs:
        model.add(r["samples"], r[time_key])
    a, b = model.coefficients() if len(cycles_runs) > 1 else (0.0, cycles_runs[0][time_key] / cycles_runs[0]["samples"])
    k = np.exp(np.mean([np.log(max(r["rel_mse"] - reference_rel_mse, 0.1 * r["rel_mse"]) * r["samples"])
                        for r in cycles_runs]))
    return float(k / max(1.0, (t - a) / b) + reference_rel_mse)


def compare_at_equal_time(result):
    """Add to each of our runs Cycles' rel-MSE at our measured wall time and the ratio, and
    the ratio at our CPU time (all threads; less sensitive to other jobs on the machine)."""
    cycles_runs = [r for r in result["runs"] if r["variant"] == "cycles"]
    reference_rel_mse = result["reference"]["rel_mse_self"]
    for run in result["runs"]:
        if run["variant"] == "ours":
            run["cycles_rel_mse_at_time"] = cycles_rel_mse_at(cycles_runs, "seconds", run["seconds"], reference_rel_mse)
            run["ratio"] = run["rel_mse"] / run["cycles_rel_mse_at_time"]
            # Against the true image: the reference's error is independent of both renders
            # and adds r to each measured rel-MSE in expectation, so both lose r.
            run["ratio_truth"] = (max(run["rel_mse"] - reference_rel_mse, 0.0)
                                  / (run["cycles_rel_mse_at_time"] - reference_rel_mse))
            run["ratio_cpu"] = run["rel_mse"] / cycles_rel_mse_at(cycles_runs, "cpu_seconds", run["cpu_seconds"],
                                                                  reference_rel_mse)


# ---------------------------------------------------------------------------------------
# The defaults benchmark (--defaults, make bench-defaults; issue #20 "good by default")

def cached_cycles_run(spec, args, workdir, tag, spp, ref_image, ref_key):
    """Cycles (undenoised, the renderers' default pixel filter) at `spp`, its stats and its
    error against the reference: cached in bench/refs/ under the reference's key, the
    samples and the seed, so the Cycles side of the defaults benchmark is rendered once
    (it does not depend on our engine) and a later run renders only ours."""
    key = hashlib.sha256(json.dumps([ref_key, spp, 0]).encode()).hexdigest()[:12]
    path = REFS / f"cycles_{spec.name}_{spec.width}x{spec.height}_{spp}spp_{key}.json"
    if path.exists():
        return json.loads(path.read_text())
    job = base_job(spec, args, "cycles", samples=spp, seed=0, default_filter=True)
    stats, image, _ = run_job(job, workdir, tag)
    values, _ = metrics.evaluate(image, ref_image)
    run = dict(variant="cycles", samples=spp, seconds=stats["render_seconds"], cpu_seconds=stats["cpu_seconds"],
               peak_rss_mb=stats["peak_rss_mb"], load_average=os.getloadavg()[0], **values)
    REFS.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(run, indent=1))
    return run


def defaults_cycles(spec, args, workdir, ref_image, ref_key):
    """Cycles' runs of the defaults benchmark: two pilots (1 spp and ~1 s worth) for the
    time model t = a + b spp, then one run per time limit with the samples the model (refit
    after each run) gives for it, as bench_scene does."""
    model, runs, pilot_spp = LinearTimeModel(lambda spp: [1.0, spp]), [], [1]
    for pilot in range(2):
        if len(pilot_spp) == pilot:
            pilot_spp.append(max(4, int(1.0 / max(model.times[0], 0.01))))
        run = cached_cycles_run(spec, args, workdir, f"{spec.name}_cycles_pilot{pilot}", pilot_spp[pilot],
                                ref_image, ref_key)
        model.add(run["samples"], run["seconds"])
        runs.append(dict(run, budget=0.0, pilot=True))
    for budget in sorted(b for b in args.limits if b > 0):
        spp = cycles_samples(model, budget)
        run = cached_cycles_run(spec, args, workdir, f"{spec.name}_{budget:g}s_cycles", spp, ref_image, ref_key)
        model.add(run["samples"], run["seconds"])
        runs.append(dict(run, budget=budget, pilot=False))
        log(f"  cycles       budget {budget:5.1f}s  took {run['seconds']:6.2f}s  relMSE {run['rel_mse']:.5f}"
            f"  FLIP {run['flip']:.4f}  spp {spp}")
    return runs


def engine_has(setting):
    """Whether the engine's settings have `setting` (FIELDS of vpl_engine/settings.py)."""
    from vpl_engine.settings import FIELDS

    return setting in FIELDS


def defaults_target(name, limit, seconds):
    """The issue's target for one run of ours (ratio ours / Cycles at equal time, against the
    true image) or None: 0.5 on the Cornell boxes and door_ajar, 1.0 on every scene, from
    5 s up (the no-limit run by its measured time)."""
    if (limit or seconds) < GOAL_FROM_BUDGET:
        return None
    return GOAL_RATIO if name in GOAL_SCENES else 1.0


def bench_defaults_scene(spec, args, workdir):
    """Our engine with its defaults only (resolution, max_bounces and threads set; with
    time_limit for each limit > 0), against Cycles at equal wall time."""
    log(f"scene {spec.name} {spec.width}x{spec.height} (defaults)")
    ref_image, ref_meta, ref_path = reference(spec, args, workdir, film=DEFAULT_FILM)
    ref_key = reference_key(spec, args, DEFAULT_FILM)
    result = {"name": spec.name, "path": str(spec.path), "width": spec.width, "height": spec.height,
              "reference": ref_meta, "reference_exr": str(ref_path), "runs": [], "not_run": []}
    cycles_runs = result["cycles"] = defaults_cycles(spec, args, workdir, ref_image, ref_key)
    if args.cycles_only:
        return result
    r = ref_meta["rel_mse_self"]
    measured = [c for c in cycles_runs if not c["pilot"]]      # as the main benchmark: the budget runs only
    has_limit = engine_has("time_limit")
    for limit in args.limits:
        if limit > 0 and not has_limit:
            result["not_run"].append(f"time_limit={limit:g}: the engine has no time_limit setting")
            continue
        settings = {"time_limit": limit} if limit > 0 else {}
        tag = f"{spec.name}_defaults_{limit:g}s"
        timeout = max(3 * limit, 600.0 if limit == 0 else 0.0) + 60.0
        try:
            stats, image, exr = run_job(base_job(spec, args, "vpl", settings=settings, default_filter=True),
                                        workdir, tag, timeout=timeout)
        except JobTimeout as exc:
            result["not_run"].append(f"time_limit={limit:g}: {exc}")
            log(f"  {exc}")
            continue
        values, _ = metrics.evaluate(image, ref_image)
        seconds = stats["render_seconds"]
        cycles_rel = cycles_rel_mse_at(measured, "seconds", seconds, r)
        cycles_flip = interpolate_loglog([c["seconds"] for c in measured], [c["flip"] for c in measured], seconds)
        run = dict(variant="defaults", limit=limit, settings=settings, seconds=seconds, cpu_seconds=stats["cpu_seconds"],
                   process_seconds=stats["process_seconds"], peak_rss_mb=stats["peak_rss_mb"],
                   within_limit=None if limit == 0 else bool(seconds <= 1.1 * limit),
                   stopped_early=None if limit == 0 else bool(seconds < 0.9 * limit),
                   pass_means=stats["pass_means"], core_info=stats["core_info"],
                   vpl_settings=stats.get("vpl_settings", {}), exr=exr, **values,
                   cycles_rel_mse_at_time=cycles_rel, cycles_flip_at_time=cycles_flip,
                   ratio=values["rel_mse"] / cycles_rel,
                   ratio_truth=max(values["rel_mse"] - r, 0.0) / max(cycles_rel - r, 1e-30),
                   flip_ratio=values["flip"] / cycles_flip)
        run["target"] = defaults_target(spec.name, limit, seconds)
        run["target_met"] = None if run["target"] is None else bool(run["ratio_truth"] <= run["target"])
        result["runs"].append(run)
        log(f"  defaults     limit {limit:5.1f}s  took {seconds:6.2f}s  relMSE {values['rel_mse']:.5f}"
            f"  FLIP {values['flip']:.4f}  Cycles {cycles_rel:.5f} / {cycles_flip:.4f}  ratio {run['ratio']:.2f}"
            f" (truth {run['ratio_truth']:.2f})  {stats['core_info'].get('plan', '')}"
            f"  auto: {stats['core_info'].get('auto', '-')}")
    return result


def main_defaults(args):
    """--defaults: bench/results/defaults.json and defaults.md (report.write_defaults)."""
    import report

    started = time.time()
    out_json = args.out / "defaults.json"
    results = {"meta": {"date": datetime.datetime.now().isoformat(timespec="seconds"),
                        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
                        "limits": args.limits, "bounces": args.bounces, "threads": args.threads,
                        "ref_spp": args.ref_spp, "film": list(DEFAULT_FILM), "cycles_only": args.cycles_only,
                        "scenes_requested": [str(s.path.name) + f"@{s.width}x{s.height}" for s in args.specs],
                        "engine_has_time_limit": engine_has("time_limit"),
                        "load_average": os.getloadavg()[0], "cpu_count": os.cpu_count(),
                        "git_head": subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO,
                                                   capture_output=True, text=True).stdout.strip()},
               "scenes": []}
    args.out.mkdir(parents=True, exist_ok=True)

    def save():
        results["meta"]["seconds"] = time.time() - started
        results["meta"]["load_average_end"] = os.getloadavg()[0]
        out_json.write_text(json.dumps(results, indent=1))

    for spec in args.specs:
        results["scenes"].append(bench_defaults_scene(spec, args, args.work / spec.name))
        save()
        if not args.cycles_only:
            report.write_defaults(results, args.out)
    save()
    if not args.cycles_only:
        report.write_defaults(results, args.out)
    log(f"done in {results['meta']['seconds']:.0f} s: {args.out / 'defaults.md'}")


# ---------------------------------------------------------------------------------------

def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scenes", nargs="*", help="scene files (.blend or examples/*.py), optionally @WxH")
    parser.add_argument("--quick", action="store_true", help="two scenes, budgets 2 and 5 s, short scaling sweeps")
    parser.add_argument("--budgets", type=float, nargs="+", help="time budgets in seconds")
    parser.add_argument("--out", type=Path, default=BENCH / "results", help="report directory")
    parser.add_argument("--work", type=Path, default=BENCH / "work", help="directory for the renders (EXR, logs)")
    parser.add_argument("--bounces", type=int, default=4, help="max bounces for both renderers")
    parser.add_argument("--threads", type=int, default=2, help="render threads for both renderers")
    parser.add_argument("--ref-spp", type=int, default=DEFAULT_REF_SPP, help="reference samples per pixel")
    parser.add_argument("--scale", type=float, help=f"resolution factor (default {DEFAULT_SCALE})")
    parser.add_argument("--skip-scaling", action="store_true", help="only the quality benchmark")
    parser.add_argument("--skip-quality", action="store_true", help="only the scaling measurements")
    parser.add_argument("--refs-only", action="store_true", help="only make (and cache) the references")
    parser.add_argument("--local", choices=("on", "off"), default="on", help="our local VPLs (default on)")
    parser.add_argument("--oidn-column", action="store_true",
                        help="only ours denoised (use_denoising) and Cycles + OIDN, no scaling -> oidn.md / oidn.json")
    parser.add_argument("--defaults", action="store_true",
                        help="the defaults benchmark: our engine with its defaults only (no limit, then each "
                             "--limits time_limit) against Cycles at equal time -> defaults.md / defaults.json")
    parser.add_argument("--limits", type=float, nargs="+", default=list(DEFAULTS_LIMITS),
                        help="--defaults: time limits in seconds, 0 = none (default 0 5 10 30 60)")
    parser.add_argument("--subset", action="store_true",
                        help="--defaults: Cornell-Original, door_ajar and area_lights_room only")
    parser.add_argument("--cycles-only", action="store_true",
                        help="--defaults: only the references and Cycles' runs (cached in bench/refs/)")
    args = parser.parse_args(argv)
    args.ours_base = dict(OURS_BASE, use_local=args.local == "on")
    args.budgets = sorted(args.budgets or (QUICK_BUDGETS if args.quick else FULL_BUDGETS))
    args.limits = sorted(args.limits)
    scale_given = args.scale is not None
    if not scale_given:
        args.scale = QUICK_SCALE if args.quick else DEFAULT_SCALE
    if args.scenes:
        texts = args.scenes
    elif args.defaults and args.subset:
        texts = scenes.DEFAULTS_SUBSET
    else:
        texts = scenes.QUICK_SCENES if args.quick else scenes.DEFAULT_SCENES
    specs = []
    for text in texts:
        spec = scenes.parse_spec(text).scaled(args.scale) if "@" in text else scenes.parse_spec(text, round(256 * args.scale))
        if not (scale_given or args.quick or args.scenes) and spec.width < scenes.MIN_WIDTH:
            spec = scenes.parse_spec(text)      # the default run keeps every default scene >= MIN_WIDTH wide
        specs.append(scenes.resolve(spec))
    args.specs = specs
    return args


def main(argv=None):
    import report
    import scaling

    args = parse_args(argv)
    if args.work.exists():
        shutil.rmtree(args.work)
    if args.refs_only:
        for spec in args.specs:
            _, meta, path = reference(spec, args, args.work / spec.name,
                                      film=DEFAULT_FILM if args.defaults else PIXEL_FILTER)
            log(f"{path.name}: {meta['samples']} spp, own rel-MSE {meta['rel_mse_self']:.3g}")
        return
    if args.defaults:
        main_defaults(args)
        return
    started = time.time()
    results = {"meta": {"date": datetime.datetime.now().isoformat(timespec="seconds"),
                        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
                        "quick": args.quick, "budgets": args.budgets, "bounces": args.bounces,
                        "threads": args.threads, "ref_spp": args.ref_spp, "ours_base": args.ours_base,

                        "pixel_filter": PIXEL_FILTER,
                        "load_average": os.getloadavg()[0], "cpu_count": os.cpu_count()},
               "scenes": [], "scaling": None}
    args.out.mkdir(parents=True, exist_ok=True)

    name = "oidn" if args.oidn_column else "results"
    results["meta"]["oidn_column"] = args.oidn_column

    def save():
        results["meta"]["seconds"] = time.time() - started
        (args.out / f"{name}.json").write_text(json.dumps(results, indent=1))

    if not args.skip_quality:
        for spec in args.specs:
            results["scenes"].append(bench_scene(spec, args, args.work / spec.name))
            save()
    if args.oidn_column:
        report.write_oidn_column(results, args.out)
        log(f"done in {results['meta']['seconds']:.0f} s: {args.out / 'oidn.md'}")
        return
    if not args.skip_scaling:
        try:
            results["scaling"] = scaling.run(quick=args.quick, threads=args.threads, bounces=args.bounces,
                                             workdir=args.work / "scaling", run_job=run_job)
        except RuntimeError as exc:      # a failed render: keep the quality results, say why
            results["scaling"] = {"error": str(exc).splitlines()[0]}
            log(f"scaling failed: {exc}")
    save()
    report.write(results, args.out)
    log(f"done in {results['meta']['seconds']:.0f} s: {args.out / 'README.md'}")


if __name__ == "__main__":
    main()
