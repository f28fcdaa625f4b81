"""Equal-time comparison of the ways to get the clamped energy back, on a glossy scene.

    .venv/bin/python bench/local.py [--size 64] [--budgets 10 30] [--reference-spp 2048] [--out bench/results]

Scene: the Cornell box of tests/blender/test_local_cornell.py (an area light instead of
the light mesh, a gold GGX metal tall block). Reference: Cycles path tracing, the mean of
two independent halves of --reference-spp each (cached in bench/refs/; its own error is a
quarter of the halves' squared difference), Cycles' default pixel filter, 4 bounces.

Methods, all with our default pixel filter, 4 bounces, 2 threads, the core called
directly on the exported scene (wall time of vpl_engine.render):
- unclamped: plain VPLs, clamp 0 (unbiased, splotchy); the budget buys VPLs.
- tiles: clamp 0.1 with half the VPLs, the rest of the budget buys batches of local
  VPLs over 16 x 16 tiles (Davidovic et al. 2010).
- kollig-keller: the same clamped VPLs, the rest buys per-pixel compensation paths.
- clamped: the shared clamped global part alone (not equal time): the bias the local
  methods remove.
Each budget is filled by calibration: the unclamped render time is modelled as linear
in the number of light paths (two pilots); for the local methods a pilot with two local
batches gives the time of the global part and of one batch. The table lists the times
actually measured. Metrics (bench/metrics.py):
relative MSE over the image, the image-mean bias, and the mean bias where surfaces meet
(the contact pixels of test_local_cornell, where clamping removes light).
"""
import argparse
import datetime
import hashlib
import json
import os
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent
sys.path[:0] = [str(REPO), str(REPO / "tests"), str(REPO / "tests" / "blender"), str(BENCH)]

import metrics  # noqa: E402

REFS = BENCH / "refs"
THREADS, BOUNCES, CLAMP = 2, 4, 0.3
SEEDS = (11, 12)
BASE = dict(distribution="LIGHT_TRACING", local_clamp=0.0, max_bounces=BOUNCES, aa_samples=4, direct_samples=2, vpl_passes=1, threads=THREADS, seed=SEEDS[0],
            local_tile_size=16)
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


def log(text):
    print(text, flush=True)


def build_scene(size):
    from test_local_cornell import glossy_cornell_box
    return glossy_cornell_box(size)


def reference(size, spp, scene_file):
    """Cycles reference (mean of two halves), its own rel-MSE and the material index."""
    import bpy
    from blender_util import configure_cycles, read_exr, render_to_exr, write_exr
    # Keyed by everything the image depends on: the file, the scene setup code, size, samples, Blender.
    setup = (REPO / "tests" / "blender" / "test_local_cornell.py").read_bytes()
    key = hashlib.sha256(scene_file.read_bytes() + setup + f"{size} {spp} {BOUNCES} {bpy.app.version_string}".encode())
    key = key.hexdigest()[:12]
    path = REFS / f"local_glossy_cornell_{size}_{key}.exr"
    meta = path.with_suffix(".json")
    if path.exists() and meta.exists():
        data = read_exr(path)[""]
        info = json.loads(meta.read_text())
        return data[..., :3], data[..., 3], info
    REFS.mkdir(exist_ok=True)
    halves, seconds = [], 0.0
    for seed in (1001, 1002):
        scene = build_scene(size)
        scene.view_layers[0].use_pass_material_index = True
        configure_cycles(scene, spp, BOUNCES, threads=THREADS, seed=seed)
        start = time.perf_counter()
        passes = render_to_exr(scene, REFS / f"tmp_{seed}.exr")
        seconds += time.perf_counter() - start
        (REFS / f"tmp_{seed}.exr").unlink()
        halves.append(passes["Combined"][..., :3])
        index = passes["Material Index"][..., 0]
    ref = (halves[0] + halves[1]) / 2
    info = {"spp": 2 * spp, "seconds": seconds, "rel_mse": metrics.reference_rel_mse(halves[0], halves[1], ref)}
    write_exr(path, np.concatenate([ref, index[..., None]], axis=2))
    meta.write_text(json.dumps(info))
    return ref, index, info


def timed_render(core_scene, settings):
    """(passes, CPU seconds of all threads, info): the cost measure, robust to other jobs on
    the machine; info["wall_seconds"] too, and info["global_seconds"] = the CPU time until
    the local stage began (the report's CPU seconds of the stages before it)."""
    import vpl_engine
    start, wall = time.process_time(), time.perf_counter()
    result = vpl_engine.render(core_scene, settings)
    end = time.process_time()
    cpu = result.report.cpu_seconds
    info = {"wall_seconds": time.perf_counter() - wall,
            "global_seconds": sum(seconds for stage, seconds in cpu.items() if stage != "local"),
            "vpls_total": result.report.vpls_total}
    return result.passes, end - start, info


def fit_line(xs, ts):
    """t = a + b x by least squares (a >= 0)."""
    b, a = np.polyfit(np.asarray(xs, float), np.asarray(ts, float), 1)
    return max(a, 0.0), max(b, 1e-12)


def vpl_time_model(core_scene, settings):
    """Render time against light paths (unclamped VPLs): t = a + b x paths, from pilots."""
    counts, times = (512, 2048), []
    for paths in counts:
        times.append(timed_render(core_scene, replace(settings, num_vpls=paths, clamp=0.0))[1])
    model = fit_line(counts, times)
    log(f"pilots: t = {model[0]:.2f} s + {model[1] * 1000:.3f} ms x paths")
    return model


def local_batches(core_scene, settings, budget):
    """Local batches that fill `budget` after the global part of `settings`, from a pilot
    with two batches (a batch's cost grows with the VPLs its local VPLs connect to)."""
    pilot = 2
    _, seconds, info = timed_render(core_scene, replace(settings, local_per_pixel=pilot))
    per_batch = max(1e-3, (seconds - info["global_seconds"]) / pilot)
    batches = int(max(1, (budget - info["global_seconds"]) / per_batch))
    log(f"  {settings.local_method}: global {info['global_seconds']:.2f} s, {per_batch:.3f} s per batch -> {batches}")
    return batches


def contact_bias(image, ref, contact):
    return float(image[contact].mean(axis=0) @ LUMINANCE / (ref[contact].mean(axis=0) @ LUMINANCE) - 1)


def evaluate(image, ref, contact):
    return {"rel_mse": metrics.rel_mse(image, ref),
            "contact_rel_mse": metrics.rel_mse(image[contact], ref[contact]),
            "mean_bias": float(image[..., :3].mean() / ref.mean() - 1),
            "contact_bias": contact_bias(image[..., :3], ref, contact)}


def save_crops(path, ref, images):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = ["reference"] + list(images)
    fig, axes = plt.subplots(1, len(names), figsize=(2.2 * len(names), 2.5))
    for ax, name in zip(axes, names):
        image = ref if name == "reference" else images[name]
        ax.imshow(np.clip(image[..., :3] / max(ref.max() * 0.25, 1e-6), 0, 1) ** (1 / 2.2), interpolation="nearest")
        ax.set_title(name, fontsize=8)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--budgets", type=float, nargs="+", default=[10.0, 30.0])
    parser.add_argument("--reference-spp", type=int, default=2048)
    parser.add_argument("--out", type=Path, default=BENCH / "results")
    args = parser.parse_args()
    started = time.perf_counter()
    load_start = os.getloadavg()[0]

    from blender_util import export_scene
    from test_cornell import SCENE
    from test_local_cornell import contact_pixels
    from vpl_engine import Settings

    ref, index, ref_info = reference(args.size, args.reference_spp, SCENE)
    log(f"reference: {ref_info}")
    build_scene(args.size)
    core_scene = export_scene()
    contact = contact_pixels(index)
    settings = Settings(auto_samples=False, **BASE)
    a, b = vpl_time_model(core_scene, settings)

    rows, last_images = [], {}
    for budget in args.budgets:
        unclamped_vpls = int(max(64, (budget - a) / b))
        clamped = replace(settings, num_vpls=unclamped_vpls // 2, clamp=CLAMP)
        log(f"budget {budget:g} s: {unclamped_vpls} paths unclamped")
        runs = {"unclamped": replace(settings, num_vpls=unclamped_vpls, clamp=0.0)}
        for name, method in (("tiles", "TILES"), ("kollig-keller", "KOLLIG_KELLER")):
            local = replace(clamped, use_local=True, local_method=method)
            runs[name] = replace(local, local_per_pixel=local_batches(core_scene, local, budget))
        runs["clamped"] = clamped
        for name, run_settings in runs.items():
            for seed in SEEDS:
                passes, seconds, info = timed_render(core_scene, replace(run_settings, seed=seed))
                image = passes["Combined"][..., :3]
                row = dict(budget=budget, method=name, seed=seed, seconds=seconds, wall_seconds=info["wall_seconds"],
                           paths=run_settings.num_vpls, vpls=info["vpls_total"],
                           batches=run_settings.local_per_pixel if run_settings.use_local else 0,
                           local_vpls=info.get("local_vpls", 0), local_candidates=info.get("local_candidates", 0),
                           local_mean=float(passes["VPL Local"][..., :3].mean()),
                           global_mean=float(passes["VPL Global"][..., :3].mean()), **evaluate(image, ref, contact))
                rows.append(row)
                log(json.dumps(row))
            last_images[name] = image
    args.out.mkdir(parents=True, exist_ok=True)
    save_crops(args.out / "local_crops.png", ref, last_images)
    (args.out / "local.json").write_text(json.dumps({"rows": rows, "reference": ref_info}, indent=1))
    write_report(args, rows, ref_info, time.perf_counter() - started, load_start)


def aggregate(rows):
    """{(budget, method): mean over seeds of every number, and the rows' seeds}."""
    groups = {}
    for r in rows:
        groups.setdefault((r["budget"], r["method"]), []).append(r)
    return {key: {k: (float(np.mean([r[k] for r in group])) if isinstance(group[0][k], (int, float)) else group[0][k])
                  for k in group[0]} | {"runs": len(group)}
            for key, group in groups.items()}


def write_report(args, rows, ref_info, total_seconds, load_start):
    lines = [
        "# Local component: tiles vs Kollig-Keller vs unclamped VPLs at equal time",
        "",
        f"Generated by `bench/local.py` on {datetime.datetime.now().isoformat(timespec='seconds')}, "
        f"{platform.machine()}, {os.cpu_count()} cores, load average {load_start:.2f} at the start, "
        f"{total_seconds / 60:.1f} min in all. The machine was shared with other jobs; budgets are CPU seconds "
        "(all threads), which other jobs disturb less than wall time.",
        "",
        "## Method",
        "",
        f"- Scene: the Cornell box of `tests/blender/test_local_cornell.py` (area light, gold GGX metal tall block, "
        f"roughness 0.5) at {args.size}x{args.size}, {BOUNCES} bounces.",
        f"- Reference: Cycles, {ref_info['spp']} spp as two halves averaged, default pixel filter; its own "
        f"rel-MSE {ref_info['rel_mse']:.2g}.",
        f"- Ours: {THREADS} threads, aa_samples {BASE['aa_samples']}, direct_samples {BASE['direct_samples']}, "
        "one VPL pass, the core's `vpl_engine.render` on the exported scene. "
        f"*unclamped*: clamp 0, the budget buys light paths. *tiles* / *kollig-keller*: clamp {CLAMP} (a strong "
        "clamp: the splotches go, the local component has much to restore) with half those paths; the rest of "
        "the budget buys local batches (16x16 tiles / one compensation path per pixel each); local_clamp 0 "
        "(unbiased). *clamped*: their global part alone (cheaper: the bias the local methods remove).",
        f"- Every number is the mean over seeds {', '.join(map(str, SEEDS))} (unclamped VPLs have heavy-tailed "
        "errors: single runs scatter).",
        "- rel-MSE = mean of (x - ref)^2 / (ref^2 + 0.01) over pixels and channels (bench/metrics.py), over the "
        "image and over the contact pixels (where two materials meet in the reference's material index: where "
        "clamping removes light); biases are relative errors of the image mean and of the contact pixels' mean "
        "luminance.",
        "",
        "## Results",
        "",
        "| budget [CPU s] | method | CPU [s] | wall [s] | light paths (VPLs) | local batches | local VPLs kept / hit "
        "(per run) | Local mean | rel-MSE | contact rel-MSE | image-mean bias | contact bias |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in aggregate(rows).values():
        local = f"{r['local_vpls']:,.0f} / {r['local_candidates']:,.0f}" if r["batches"] else "-"
        batches = f"{r['batches']:.0f}" if r["batches"] else "-"
        lines.append(f"| {r['budget']:g} | {r['method']} | {r['seconds']:.1f} | {r['wall_seconds']:.1f} | "
                     f"{r['paths']:,.0f} ({r['vpls']:,.0f}) | {batches} | {local} | {r['local_mean']:.5f} | "
                     f"{r['rel_mse']:.5f} | {r['contact_rel_mse']:.5f} | {r['mean_bias']:+.4f} | {r['contact_bias']:+.4f} |")
    lines += ["", "![crops](local_crops.png)", "",
              f"Images of seed {SEEDS[-1]} at the largest budget (the same tone mapping): reference, then each method.",
              ""]
    lines += summary(rows)
    (args.out / "local.md").write_text("\n".join(lines) + "\n")


def summary(rows):
    """Sentences from the numbers only."""
    out = ["## Summary", ""]
    table = aggregate(rows)
    for budget in sorted({r["budget"] for r in rows}):
        at = {method: r for (b, method), r in table.items() if b == budget}
        for metric, label in (("rel_mse", "rel-MSE"), ("contact_rel_mse", "contact rel-MSE")):
            best = min(("unclamped", "tiles", "kollig-keller"), key=lambda m: at[m][metric])
            ratios = ", ".join(f"{m} {at[m][metric] / at['tiles'][metric]:.2f}x" for m in ("unclamped", "kollig-keller"))
            out.append(f"- {budget:g} s, {label}: lowest {best}; relative to tiles: {ratios}.")
        out.append(f"- {budget:g} s, contact bias: " + ", ".join(f"{m} {at[m]['contact_bias']:+.3f}" for m in at) + ".")
    return out + [""]


if __name__ == "__main__":
    main()
