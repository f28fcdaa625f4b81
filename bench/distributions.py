"""VPL distribution benchmark: light tracing, rejection sampling and Metropolis Instant
Radiosity at equal VPL count and at equal time, against a Cycles reference.

    .venv/bin/python bench/distributions.py [--quick] [--seeds 3] [--counts 64 256 1024]

Scenes: examples/door_ajar.py (the light far from the small part the camera sees) and the
Cornell box. For each method and light-path count (num_vpls; every method then places
about the same number of VPLs) a few seeds are rendered through the core in this process
(the scene exported as the engine does) and measured:
- rel-MSE of Combined against the cached Cycles reference (bench/run.py's; path traced,
  unclamped), so clamping's energy loss is part of every method's error;
- rel-MSE of VPL Global against light tracing with 32x the paths, the converged clamped
  solution: the distribution's own error;
- the useful-VPL fraction: VPLs whose image contribution, estimated at 4096 camera
  points independent of the render's, is above 1% of the set's average.
Equal time: each method's errors are interpolated (log-log) at light tracing's render times.
Writes bench/results/distributions.md (and .json, and a picture per scene).
"""
import argparse
import hashlib
import json
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent
sys.path[:0] = [str(REPO), str(REPO / "tests"), str(BENCH)]

import metrics  # noqa: E402
import scenes  # noqa: E402
from run import interpolate_loglog, log, reference  # noqa: E402

METHODS = ("LIGHT_TRACING", "REJECTION", "METROPOLIS")
SCENES = (f"{REPO}/examples/door_ajar.py@128x96", f"{scenes.SHARED_SCENES}/mcguire_cornellbox/"
          "CornellBox-Original_setup.blend@128x128")
# The box filter of the Cycles references (bench/job.py's CYCLES_PIXEL_FILTER).
BASE = dict(aa_samples=2, direct_samples=4, max_bounces=4, clamp=0.1, vpl_passes=1, threads=2, pixel_filter="BOX",
            filter_width=1.0)
CONVERGED_FACTOR = 16
EVALUATION_POINTS, EVALUATION_SEED = 4096, 12345


def engine():
    """The core as the extension imported it (export_scene() builds its Scene class)."""
    return sys.modules["vpl_render"].vpl_engine


def useful_fraction(scene, vpls, settings):
    from importlib import import_module
    contribution = import_module("vpl_render.vpl_engine.distribute.contribution")
    accel_module = import_module("vpl_render.vpl_engine.accel")
    evaluation = replace(settings, camera_points=EVALUATION_POINTS, seed=EVALUATION_SEED)
    with accel_module.Accel(scene.vertices, scene.triangles, settings.thread_count) as accel:
        points = contribution.camera_points(scene, accel, evaluation)
        phi = contribution.image_contributions(accel, vpls, points, settings, scene.radius, 0)
    return contribution.useful_count(phi) / max(len(vpls), 1)


def bench_scene(text, args):
    from blender_util import export_scene

    spec = scenes.parse_spec(text)
    log(f"scene {spec.name} {spec.width}x{spec.height}")
    ref_args = SimpleNamespace(bounces=BASE["max_bounces"], ref_spp=args.ref_spp, threads=BASE["threads"])
    ref_image, ref_meta, ref_path = reference(spec, ref_args, args.work / spec.name)
    scenes.load(spec.path, spec.width, spec.height)
    scene = export_scene()
    ve = engine()
    converged_settings = ve.Settings(**BASE, num_vpls=CONVERGED_FACTOR * max(args.counts), seed=999)
    # Cached next to the Cycles reference (same scene file and size), keyed by the settings
    # (not by the renderer's code: delete bench/refs/*_converged_*.npy after changing it).
    key = hashlib.sha256(repr(converged_settings).encode()).hexdigest()[:8]
    cached = ref_path.with_name(f"{ref_path.stem}_converged_{key}.npy")
    if cached.exists():
        converged = np.load(cached)
    else:
        start = time.perf_counter()
        converged = ve.render(scene, converged_settings)["VPL Global"]
        np.save(cached, converged)
        log(f"  converged light tracing ({converged_settings.num_vpls} paths): {time.perf_counter() - start:.0f}s")
    runs, pictures = [], {"Cycles": ref_image}
    for method in METHODS:
        for count in args.counts:
            for seed in range(args.seeds):
                settings = ve.Settings(**BASE, distribution=method, num_vpls=count, seed=seed)
                info = {}
                start = time.perf_counter()
                out = ve.render(scene, settings, info=info)
                seconds = time.perf_counter() - start
                run = dict(method=method, num_vpls=count, seed=seed, seconds=seconds, vpls=info["vpls_total"],
                           rel_mse=metrics.rel_mse(out["Combined"], ref_image),
                           rel_mse_global=metrics.rel_mse(out["VPL Global"], converged),
                           useful=useful_fraction(scene, info["vpl_set"], settings),
                           stats={k: v for k, v in info.get("distribution_stats", {}).items()
                                  if k in ("acceptance_rate", "acceptance_ratio", "b", "useful_fraction")})
                runs.append(run)
                log(f"  {method:13s} {count:5d} seed {seed}: {seconds:6.1f}s {run['vpls']:5d} VPLs"
                    f"  relMSE {run['rel_mse']:.4f}  global {run['rel_mse_global']:.4f}  useful {run['useful']:.2f}")
                if seed == 0 and count == args.counts[len(args.counts) // 2]:
                    pictures[f"{method}, {count} paths"] = out["Combined"]
    save_picture(args.out / f"distributions_{spec.name}.png", pictures)
    return dict(name=spec.name, width=spec.width, height=spec.height, reference=ref_meta, runs=runs,
                summary=summarise(runs, args.counts))


def summarise(runs, counts):
    """Per method and count: means over seeds; and errors at light tracing's times."""
    table = {}
    for method in METHODS:
        for count in counts:
            sel = [r for r in runs if r["method"] == method and r["num_vpls"] == count]
            table[method, count] = {key: float(np.mean([r[key] for r in sel]))
                                    for key in ("seconds", "vpls", "rel_mse", "rel_mse_global", "useful")}
            stats = [r["stats"] for r in sel if r["stats"]]
            for key in ("acceptance_rate", "acceptance_ratio", "b"):
                if stats and key in stats[0]:
                    table[method, count][key] = float(np.mean([s[key] for s in stats]))
    for method in METHODS:
        times = [table[method, c]["seconds"] for c in counts]
        for count in counts:
            t = table["LIGHT_TRACING", count]["seconds"]
            for key in ("rel_mse", "rel_mse_global"):
                table[method, count][key + "_at_lt_time"] = interpolate_loglog(
                    times, [table[method, c][key] for c in counts], t)
    return {f"{m}@{c}": v for (m, c), v in table.items()}


def write_report(results, args):
    lines = ["# VPL distributions: light tracing, rejection sampling, Metropolis IR", "",
             f"`bench/distributions.py`, {results['date']}, {results['machine']}; "
             f"settings {BASE}, clamp shared by all; means over {args.seeds} seeds. "
             "Errors are rel-MSE (bench/metrics.py). *vs Cycles*: Combined against the Cycles "
             "reference (includes the clamp's energy loss, the same for every method). *global*: "
             f"VPL Global against light tracing with {CONVERGED_FACTOR}x the paths (the distribution's "
             "own error). *LT / method*: light tracing's error over the method's (>1: the method "
             "is better), at equal VPL count and at equal time (method's errors interpolated "
             "log-log at light tracing's render time). *useful*: share of VPLs whose contribution "
             f"at {EVALUATION_POINTS} independent camera points is above 1% of the set's average.", ""]
    for result in results["scenes"]:
        s = result["summary"]
        lines += [f"## {result['name']} ({result['width']}x{result['height']}, reference "
                  f"{result['reference']['samples']} spp, its own rel-MSE {result['reference']['rel_mse_self']:.2g})", "",
                  "| method | paths | VPLs | time (s) | vs Cycles | global | LT/method vs Cycles, equal count | "
                  "equal time | LT/method global, equal count | equal time | useful | acceptance | b |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for method in METHODS:
            for count in args.counts:
                r, lt = s[f"{method}@{count}"], s[f"LIGHT_TRACING@{count}"]
                acceptance = r.get("acceptance_rate", r.get("acceptance_ratio"))
                cells = [method, count, f"{r['vpls']:.0f}", f"{r['seconds']:.1f}", f"{r['rel_mse']:.4f}",
                         f"{r['rel_mse_global']:.4f}", f"{lt['rel_mse'] / r['rel_mse']:.2f}",
                         f"{lt['rel_mse'] / r['rel_mse_at_lt_time']:.2f}",
                         f"{lt['rel_mse_global'] / r['rel_mse_global']:.2f}",
                         f"{lt['rel_mse_global'] / r['rel_mse_global_at_lt_time']:.2f}", f"{r['useful']:.2f}",
                         "" if acceptance is None else f"{acceptance:.3f}", f"{r['b']:.3g}" if "b" in r else ""]
                lines.append("| " + " | ".join(str(c) for c in cells) + " |")
        lines.append("")
    (args.out / "distributions.md").write_text("\n".join(lines))
    (args.out / "distributions.json").write_text(json.dumps(results, indent=1))


def save_picture(path, images):
    """The images side by side, exposed alike (the first, the reference, to a mean of 0.5)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    reference_image = next(iter(images.values()))
    scale = 0.5 / max(float(np.mean(reference_image[..., :3])), 1e-6)
    fig, axes = plt.subplots(1, len(images), figsize=(4 * len(images), 3.4))
    for ax, (title, image) in zip(axes, images.items()):
        ax.imshow(np.clip(np.asarray(image[..., :3]) * scale, 0, 1) ** (1 / 2.2))
        ax.set_title(title)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main(argv=None):
    import os
    import platform

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenes", nargs="*", default=list(SCENES), help="scene files, optionally @WxH")
    parser.add_argument("--counts", type=int, nargs="+", default=[64, 256, 1024], help="num_vpls values")
    parser.add_argument("--seeds", type=int, default=3, help="seeds per method and count")
    parser.add_argument("--ref-spp", type=int, default=4096, help="Cycles reference samples per pixel")
    parser.add_argument("--quick", action="store_true", help="counts 64 and 256, two seeds")
    parser.add_argument("--out", type=Path, default=BENCH / "results")
    args = parser.parse_args(argv)
    if args.quick:
        args.counts, args.seeds = [64, 256], 2
    # The Cycles reference renders' scratch files (bench/work belongs to run.py, which clears it).
    args.work = Path(tempfile.mkdtemp(prefix="vpl_distributions_"))
    args.out.mkdir(parents=True, exist_ok=True)
    results = dict(date=time.strftime("%Y-%m-%d %H:%M"), machine=f"{platform.machine()}, {os.cpu_count()} cores",
                   counts=args.counts, seeds=args.seeds, scenes=[])
    for text in args.scenes:
        results["scenes"].append(bench_scene(text, args))
        write_report(results, args)
    shutil.rmtree(args.work)


if __name__ == "__main__":
    main()
