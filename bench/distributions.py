"""VPL distribution benchmark: light tracing, rejection sampling and Metropolis Instant
Radiosity at equal VPL count and at equal time, against a Cycles reference.

    .venv/bin/python bench/distributions.py [--quick] [--seeds 8] [--counts 64 256 1024]

Scenes: examples/door_gap.py (the light far from the small part the camera sees) and the
Cornell box. For each method and light-path count (num_vpls; every method then places
about the same number of VPLs) several seeds are rendered through the core in this process
(the scene exported as the engine does) and measured:
- rel-MSE of Combined against the cached Cycles reference (bench/run.py's; path traced,
  unclamped), rendered with local VPLs so that it measures the distribution's error, not
  the energy the clamp removes (the same for every method); per pixel, and of the means
  of BLOCK x BLOCK pixel blocks, where the reference's own pixel noise (large on the
  far-light scene at any affordable sample count) averages out but the VPLs' low-frequency
  error does not;
- rel-MSE of VPL Global against the converged clamped solution: rejection sampling with
  16x the paths (unbiased with respect to light tracing with the same clamp,
  tests/core/test_distributions.py; on the far-light scene light tracing would need
  hundreds of times the paths): the distribution's own error;
- the useful-VPL fraction: VPLs whose image contribution, estimated at 4096 camera
  points independent of the render's, is above 1% of the set's average.
Equal time: each method's errors are interpolated (log-log) at light tracing's render
times, measured as the process's CPU time (the machine may be shared).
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
SCENES = (f"{REPO}/examples/door_gap.py@128x96", f"{scenes.SCENES}/mcguire_cornellbox/"
          "CornellBox-Original_setup.blend@128x128")
# The box filter of the Cycles references (bench/job.py's CYCLES_PIXEL_FILTER).
BASE = dict(aa_samples=2, direct_samples=4, max_bounces=4, clamp=0.1, vpl_passes=1, threads=2, pixel_filter="BOX",
            filter_width=1.0)
# Combined (vs Cycles) gets local VPLs; VPL Global (vs converged) is the same with or without.
LOCAL = dict(use_local=True, local_clamp=0.0)
CONVERGED_FACTOR, CONVERGED_METHOD = 16, "REJECTION"
BLOCK = 8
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


def blocks(image):
    """Means of BLOCK x BLOCK pixel blocks (RGB; the image cropped to whole blocks)."""
    x = metrics.rgb(image)
    h, w = x.shape[0] // BLOCK, x.shape[1] // BLOCK
    return x[:h * BLOCK, :w * BLOCK].reshape(h, BLOCK, w, BLOCK, 3).mean(axis=(1, 3))


def bench_scene(text, args):
    from blender_util import export_scene

    spec = scenes.parse_spec(text)
    log(f"scene {spec.name} {spec.width}x{spec.height}")
    ref_args = SimpleNamespace(bounces=BASE["max_bounces"], ref_spp=args.ref_spp, threads=BASE["threads"])
    ref_image, ref_meta, ref_path = reference(spec, ref_args, args.work / spec.name)
    scenes.load(spec.path, spec.width, spec.height)
    scene = export_scene()
    ve = engine()
    converged_settings = ve.Settings(auto_samples=False, use_local=False, **BASE, distribution=CONVERGED_METHOD, num_vpls=CONVERGED_FACTOR * max(args.counts),
                                     seed=999)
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
        log(f"  converged {CONVERGED_METHOD} ({converged_settings.num_vpls} paths): {time.perf_counter() - start:.0f}s")
    runs, pictures = [], {"Cycles": ref_image}
    for method in METHODS:
        for count in args.counts:
            for seed in range(args.seeds):
                settings = ve.Settings(auto_samples=False, **BASE, **LOCAL, distribution=method, num_vpls=count, seed=seed)
                start, cpu_start = time.perf_counter(), time.process_time()
                out = ve.render(scene, settings)
                report = out.report
                seconds, cpu_seconds = time.perf_counter() - start, time.process_time() - cpu_start
                run = dict(method=method, num_vpls=count, seed=seed, seconds=seconds, cpu_seconds=cpu_seconds,
                           vpls=report.vpls_total,
                           rel_mse_pixels=metrics.rel_mse(out["Combined"], ref_image),
                           rel_mse=metrics.rel_mse(blocks(out["Combined"]), blocks(ref_image)),
                           rel_mse_global=metrics.rel_mse(out["VPL Global"], converged),
                           useful=useful_fraction(scene, report.vpl_set, settings),
                           stats={k: v for k, v in report.distribution.items()
                                  if k in ("acceptance_rate", "acceptance_ratio", "b", "useful_fraction")})
                runs.append(run)
                log(f"  {method:13s} {count:5d} seed {seed}: {seconds:6.1f}s ({cpu_seconds:6.1f}s CPU) {run['vpls']:5d} VPLs"
                    f"  relMSE {run['rel_mse_pixels']:.4f} blocks {run['rel_mse']:.4f}  global {run['rel_mse_global']:.4f}  useful {run['useful']:.2f}")
                if seed == 0 and count == args.counts[len(args.counts) // 2]:
                    pictures[f"{method}, {count} paths"] = out["Combined"]
    save_picture(args.out / f"distributions_{spec.name}.png", pictures)
    return dict(name=spec.name, width=spec.width, height=spec.height, reference=ref_meta, runs=runs,
                summary=summarise(runs, args.counts))


def summarise(runs, counts):
    """Per method and count: means over seeds (and the errors' relative standard errors);
    and errors at light tracing's CPU times."""
    table = {}
    for method in METHODS:
        for count in counts:
            sel = [r for r in runs if r["method"] == method and r["num_vpls"] == count]
            table[method, count] = {key: float(np.mean([r[key] for r in sel]))
                                    for key in ("seconds", "cpu_seconds", "vpls", "rel_mse_pixels", "rel_mse", "rel_mse_global",
                                                "useful")}
            for key in ("rel_mse", "rel_mse_global"):
                values = [r[key] for r in sel]
                table[method, count][key + "_rse"] = float(np.std(values, ddof=1) / np.sqrt(len(values))
                                                           / np.mean(values)) if len(values) > 1 else 0.0
            stats = [r["stats"] for r in sel if r["stats"]]
            for key in ("acceptance_rate", "acceptance_ratio", "b"):
                if stats and key in stats[0]:
                    table[method, count][key] = float(np.mean([s[key] for s in stats]))
    for method in METHODS:
        times = [table[method, c]["cpu_seconds"] for c in counts]
        for count in counts:
            t = table["LIGHT_TRACING", count]["cpu_seconds"]
            for key in ("rel_mse", "rel_mse_global"):
                table[method, count][key + "_at_lt_time"] = interpolate_loglog(
                    times, [table[method, c][key] for c in counts], t)
    return {f"{m}@{c}": v for (m, c), v in table.items()}


def write_report(results, args):
    lines = ["# VPL distributions: light tracing, rejection sampling, Metropolis IR", "",
             f"`bench/distributions.py`, {results['date']}, {results['machine']}; "
             f"settings {BASE}, clamp shared by all; means over {args.seeds} seeds. "
             "Errors are rel-MSE (bench/metrics.py), with their relative standard error over the seeds. "
             f"*vs Cycles*: Combined, rendered with {LOCAL} (local VPLs give back the energy the clamp "
             "removes, so this measures the distribution's error), against the Cycles reference: *pixels* "
             "per pixel, which includes the reference's own error (given per scene; on door_gap it floors "
             f"every method), *blocks* on the means of {BLOCK}x{BLOCK}-pixel blocks, where the reference's "
             "pixel noise averages out (its own error there is about 1/64 of the per-pixel one) and "
             "the VPLs' blotchy error does not; the LT/method ratios use *blocks*. *global*: VPL Global (no local "
             f"VPLs) against the converged clamped solution, {CONVERGED_METHOD.lower()} with "
             f"{CONVERGED_FACTOR}x the paths (the distribution's own error). *LT / method*: light tracing's "
             "error over the method's (>1: the method is better; at equal count with the uncertainty "
             "from both standard errors), at equal VPL count and at equal time (the method's errors "
             "interpolated log-log at light tracing's CPU time; *CPU s* is the process's CPU time, "
             "robust to other load on the machine). *useful*: share of VPLs whose contribution "
             f"at {EVALUATION_POINTS} independent camera points is above 1% of the set's average. "
             "The errors are heavy-tailed, so one seed can dominate a mean (see the ±; every seed's "
             "errors are in distributions.json); *vs Cycles* also has rare spikes, for any method, from "
             "the local VPLs' unclamped connections to the global VPLs (local_clamp 0).", ""]
    for result in results["scenes"]:
        s = result["summary"]
        lines += [f"## {result['name']} ({result['width']}x{result['height']}, reference "
                  f"{result['reference']['samples']} spp, its own rel-MSE {result['reference']['rel_mse_self']:.2g})", "",
                  "| method | paths | VPLs | time (s) | CPU s | vs Cycles, pixels | blocks | global | LT/method vs Cycles, equal count | "
                  "equal time | LT/method global, equal count | equal time | useful | acceptance | b |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for method in METHODS:
            for count in args.counts:
                r, lt = s[f"{method}@{count}"], s[f"LIGHT_TRACING@{count}"]
                acceptance = r.get("acceptance_rate", r.get("acceptance_ratio"))
                cells = [method, count, f"{r['vpls']:.0f}", f"{r['seconds']:.1f}", f"{r['cpu_seconds']:.1f}",
                         f"{r['rel_mse_pixels']:.4f}"]
                cells += [f"{r[key]:.4f} ±{100 * r[key + '_rse']:.0f}%" for key in ("rel_mse", "rel_mse_global")]
                for key in ("rel_mse", "rel_mse_global"):
                    ratio = lt[key] / r[key]
                    spread = "" if method == "LIGHT_TRACING" else \
                        f" ±{ratio * np.hypot(lt[key + '_rse'], r[key + '_rse']):.2f}"
                    cells += [f"{ratio:.2f}{spread}", f"{lt[key] / r[key + '_at_lt_time']:.2f}"]
                cells += [f"{r['useful']:.2f}", "" if acceptance is None else f"{acceptance:.3f}",
                          f"{r['b']:.3g}" if "b" in r else ""]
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
    parser.add_argument("--seeds", type=int, default=8, help="seeds per method and count")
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
