"""bench/results/: README.md (tables and an honest summary), error-vs-time plots, scaling plot
and side-by-side crops, all from the results dict run.py builds (also saved as results.json).

    .venv/bin/python bench/report.py [bench/results]    # re-render the report from results.json
"""
import json
import sys
from pathlib import Path

import numpy as np
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import NullFormatter  # noqa: E402

BENCH = Path(__file__).resolve().parent
sys.path[:0] = [str(BENCH.parent), str(BENCH.parent / "tests"), str(BENCH)]

import metrics  # noqa: E402
from run import DEFAULTS_LIMITS, GOAL_FROM_BUDGET, GOAL_RATIO, GOAL_SCENES, LOCAL_CLAMP  # noqa: E402

VARIANTS = {"ours": ("ours (Combined)", "C3"), "cycles": ("Cycles", "C0"), "cycles_oidn": ("Cycles + OIDN", "C2"),
            "ours_oidn": ("ours + Denoise", "C1")}
CROP_BUDGET = 10.0


def runs_of(scene, variant):
    return sorted((r for r in scene["runs"] if r["variant"] == variant), key=lambda r: r["budget"])


def fmt(x, digits=4):
    return "-" if x is None else f"{x:.{digits}g}"


# ---------------------------------------------------------------------------------------
# Plots

def plot_errors(results, out, key, label, filename):
    scenes = results["scenes"]
    cols = min(3, len(scenes))
    rows = (len(scenes) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False)
    for ax, scene in zip(axes.flat, scenes):
        for variant, (name, color) in VARIANTS.items():
            runs = runs_of(scene, variant)
            ax.loglog([r["seconds"] for r in runs], [r[key] for r in runs], "o-", color=color, label=name)
        if key == "rel_mse":
            ax.axhline(scene["reference"]["rel_mse_self"], color="0.6", ls=":", label="reference's own")
        ax.set_title(f"{scene['name']} {scene['width']}x{scene['height']}", fontsize=9)
        ax.set_xlabel("render wall time [s]")
        ax.set_ylabel(label)
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.grid(True, which="both", alpha=0.3)
    for ax in axes.flat[len(scenes):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / filename, dpi=110)
    plt.close(fig)


def plot_scaling(scaling, out):
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, rows, key, xlabel in ((axes[0], scaling["resolution"], "pixels", "pixels"),
                                  (axes[1], scaling["vpls"], "vpls", "VPLs")):
        x = np.array([r[key] for r in rows], float)
        t = np.array([r["seconds"] for r in rows], float)
        ax.loglog(x, t, "o-", color="C3", label="ours")
        ax.loglog(x, t[-1] * x / x[-1], "--", color="0.6", label="linear")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("render wall time [s]")
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_title(f"{scaling['plan']['resolution_vpls']} light paths", fontsize=9)
    axes[1].set_title(f"{scaling['plan']['vpl_resolution']}^2 pixels", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "scaling.png", dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------------------
# Crops

def display(image, scale):
    """Linear RGB -> 8-bit sRGB for viewing only (fixed exposure, clipped)."""
    x = np.clip(np.asarray(image, np.float64)[..., :3] * scale, 0, 1)
    x = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
    return (x * 255 + 0.5).astype(np.uint8)


def crop_window(error, size):
    """The (row, col) of the size x size window with the largest summed error."""
    h, w = error.shape
    integral = np.pad(error, ((1, 0), (1, 0))).cumsum(0).cumsum(1)
    sums = integral[size:, size:] - integral[:-size, size:] - integral[size:, :-size] + integral[:-size, :-size]
    r, c = np.unravel_index(np.argmax(sums), sums.shape)
    return r, c


def write_crops(scene, out):
    """ours | Cycles | Cycles+OIDN | reference | FLIP ours | FLIP Cycles at the budget nearest
    CROP_BUDGET: full frames on top, below them the window where the two FLIP maps sum
    highest, enlarged."""
    from blender_util import read_exr
    import matplotlib.cm as cm

    budget = min({r["budget"] for r in scene["runs"]}, key=lambda b: abs(b - CROP_BUDGET))
    runs = {r["variant"]: r for r in scene["runs"] if r["budget"] == budget}
    ref = read_exr(scene["reference_exr"])[""]
    images = {v: next(im for k, im in read_exr(runs[v]["exr"]).items() if k.endswith("Combined")) for v in runs}
    lum = ref[..., :3] @ np.array([0.2126, 0.7152, 0.0722])
    scale = 1.0 / max(np.percentile(lum, 99), 1e-6)
    flips = {v: metrics.flip(images[v], ref)[1] for v in ("ours", "cycles")}
    panels = [("ours", display(images["ours"], scale)), ("Cycles", display(images["cycles"], scale)),
              ("Cycles + OIDN", display(images["cycles_oidn"], scale)), ("reference", display(ref, scale))]
    if "ours_oidn" in images:
        panels.insert(3, ("ours + Denoise", display(images["ours_oidn"], scale)))
    panels += [(f"FLIP {name}", (cm.magma(np.clip(flips[v], 0, 1))[..., :3] * 255).astype(np.uint8))
               for v, name in (("ours", "ours"), ("cycles", "Cycles"))]
    h, w = lum.shape
    size = max(8, min(h, w) // 3)
    r, c = crop_window(flips["ours"] + flips["cycles"], size)
    fig, axes = plt.subplots(2, len(panels), figsize=(2.1 * len(panels), 2.1 * (1 + 1) * 1.05))
    for k, (title, image) in enumerate(panels):
        axes[0, k].imshow(image, interpolation="nearest")
        axes[0, k].add_patch(plt.Rectangle((c - 0.5, r - 0.5), size, size, fill=False, color="cyan", lw=0.8))
        axes[0, k].set_title(title, fontsize=8)
        axes[1, k].imshow(image[r:r + size, c:c + size], interpolation="nearest")
        for ax in axes[:, k]:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle(f"{scene['name']} at a {budget:g} s budget (exposure: reference 99th percentile = 1)", fontsize=9)
    fig.tight_layout()
    name = f"crops_{scene['name']}.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name, budget


# ---------------------------------------------------------------------------------------
# Tables and text

def scene_table(scene):
    lines = ["| budget [s] | ours: settings | ours: time [s] (CPU) | ours rel-MSE | ours FLIP | Cycles spp | Cycles time [s] (CPU) "
             "| Cycles rel-MSE | Cycles FLIP | ours / Cycles rel-MSE at equal time (CPU time) | OIDN spp | OIDN time [s] | OIDN rel-MSE "
             "| OIDN FLIP | peak RSS ours / Cycles [MB] (+ during render) |",
             "|" + "---|" * 15]
    cycles, oidn = {r["budget"]: r for r in runs_of(scene, "cycles")}, {r["budget"]: r for r in runs_of(scene, "cycles_oidn")}
    denoised = {r["budget"]: r for r in runs_of(scene, "ours_oidn")}
    if denoised:
        lines[0] += " ours + Denoise time [s] | ours + Denoise rel-MSE | ours + Denoise FLIP |"
        lines[1] += "---|" * 3
    for ours in runs_of(scene, "ours"):
        b, s = ours["budget"], ours["settings"]
        cy, dn = cycles[b], oidn[b]
        lines.append(
            f"| {b:g} | aa {s['aa_samples']} ({s.get('vpl_passes', 1)} VPL passes), direct {s['direct_samples']}, "
            f"{s['num_vpls']} paths "
            f"({ours['core_info'].get('vpls_total', '?')} VPLs), "
            + (f"local {s['local_per_pixel']}/px " if s.get("use_local", True) else "local off ") +
            f"| {ours['seconds']:.2f} ({ours['cpu_seconds']:.1f}) | {fmt(ours['rel_mse'])} | {ours['flip']:.4f} | {cy['samples']} "
            f"| {cy['seconds']:.2f} ({cy['cpu_seconds']:.1f}) "
            f"| {fmt(cy['rel_mse'])} | {cy['flip']:.4f} | **{ours['ratio']:.2f}** ({ours['ratio_cpu']:.2f}) | {dn['samples']} | {dn['seconds']:.2f} "
            f"| {fmt(dn['rel_mse'])} | {dn['flip']:.4f} | {ours['peak_rss_mb']:.0f} (+{max(ours['render_rss_mb'], 0):.0f}) "
            f"/ {cy['peak_rss_mb']:.0f} (+{max(cy['render_rss_mb'], 0):.0f}) |"
            + (f" {denoised[b]['seconds']:.2f} | {fmt(denoised[b]['rel_mse'])} | {denoised[b]['flip']:.4f} |"
               if b in denoised else ""))
    return "\n".join(lines)


def oidn_rows(results):
    """(scene, ours denoised run, Cycles + OIDN run at its budget, in the target, FLIP ours <= theirs)."""
    rows = []
    for scene in results["scenes"]:
        oidn = {r["budget"]: r for r in runs_of(scene, "cycles_oidn")}
        for ours in runs_of(scene, "ours_oidn"):
            theirs = oidn[ours["budget"]]
            in_target = scene["name"] in GOAL_SCENES and ours["budget"] >= GOAL_FROM_BUDGET
            rows.append((scene["name"], ours, theirs, in_target, ours["flip"] <= theirs["flip"]))
    return rows


def oidn_summary(results):
    rows = oidn_rows(results)
    if not rows:
        return ""
    target = [(n, o, met) for n, o, _, t, met in rows if t]
    lower = [f"{n} {o['budget']:g} s" for n, o, _, _, met in rows if met]
    higher = [f"{n} {o['budget']:g} s" for n, o, _, _, met in rows if not met]
    return (f"Ours denoised (use_denoising) against Cycles + OIDN at equal wall time: FLIP lower or equal in "
            f"{', '.join(lower) or 'no case'}; higher in {', '.join(higher) or 'no case'}. The target (FLIP ours <= "
            f"Cycles + OIDN on the Cornell boxes and door_ajar from {GOAL_FROM_BUDGET:g} s up) is met in "
            f"{sum(m for _, _, m in target)} of {len(target)} measured cases. ")


def write_oidn_column(results, out):
    """oidn.md: ours denoised against Cycles + OIDN (run.py --oidn-column)."""
    out = Path(out)
    meta = results["meta"]
    lines = ["# Benchmark: ours denoised vs Cycles + OIDN", "",
             f"Generated by `make bench-oidn` (bench/run.py --oidn-column) on {meta['date']}, {meta['machine']}, "
             f"load average {meta['load_average']:.2f} at the start, {meta['seconds'] / 60:.1f} min in all; the "
             "machine was shared with other jobs. The method of README.md (Cycles' samples from its time model, "
             f"{meta['threads']} threads, {meta['bounces']} bounces, {meta['pixel_filter'][0].lower()} filter, "
             f"{meta['ref_spp']} spp Cycles references); ours with its defaults and use_denoising (the global gather "
             "interleaved over 4 x 4 pixels, then OpenImageDenoise on Combined; docs/ALGORITHMS.md 23), a time limit "
             "of the budget less the denoiser's measured time and no noise threshold; Cycles with OpenImageDenoise "
             "(albedo + normal, accurate prefilter).", "",
             oidn_summary(results), "",
             "| scene | budget [s] | ours: plan | ours time [s] (denoise) | ours rel-MSE | ours FLIP "
             "| Cycles + OIDN spp | time [s] | rel-MSE | FLIP | FLIP ours <= Cycles + OIDN |",
             "|" + "---|" * 11]
    for name, ours, theirs, in_target, met in oidn_rows(results):
        scene = next(sc for sc in results["scenes"] if sc["name"] == name)
        lines.append(
            f"| {name} {scene['width']}x{scene['height']} | {ours['budget']:g} | {ours['core_info'].get('plan', '?')} "
            f"({ours['core_info'].get('vpls_total', '?')} VPLs) | {ours['seconds']:.2f} ({ours['denoise_seconds']:.2f}) "
            f"| {fmt(ours['rel_mse'])} | {ours['flip']:.4f} | {theirs['samples']} | {theirs['seconds']:.2f} "
            f"| {fmt(theirs['rel_mse'])} | {theirs['flip']:.4f} | {('yes' if met else 'no') + (' (target)' if in_target else '')} |")
    (out / "oidn.md").write_text("\n".join(lines) + "\n")


def goal_rows(results):
    rows = []
    for scene in results["scenes"]:
        for ours in runs_of(scene, "ours"):
            in_goal = scene["name"] in GOAL_SCENES and ours["budget"] >= GOAL_FROM_BUDGET
            rows.append((scene["name"], ours, in_goal, ours["ratio_truth"] <= GOAL_RATIO))
    return rows


# Causes of our losses found by looking at the images, not regenerated from the numbers:
# update them when the renderer changes.
KNOWN_CAUSES = (
    "Causes found by inspecting the images (written by hand in bench/report.py, not regenerated): "
    "the lights of the three Cornell boxes hang 1 cm below their ceilings. The local VPLs' connections to the "
    "global VPLs are clamped (local_clamp) against spikes, and compensation paths, continued while the bounce "
    "limit allows, put back what that removes in the gap. CornellBox-Glossy-Floor's light is an emissive "
    "Principled glass panel of roughness 0.9, a single surface: the light of the 1 cm gap above it comes through "
    "the glass. Two biases there are removed: Cycles' Multiscatter GGX glass (now matched, vpl_engine/ggx_albedo.py) "
    "and the refractions through half vectors that sampling never produces, which Cycles evaluates in its light "
    "samples only (ours took them in every rough-glass connection: with GGX the box was 8% bright, the panel 18%; "
    "now 0.8% and 1.2%). The panel's own indirect light is no longer gathered from global VPLs, whose "
    "connections through the glass to the ceiling 1 cm above are spiky: rough glass seen by the camera takes it "
    "from local VPLs traced through it (vpl_engine/local.py, local_glass_samples), which halved the box's "
    "rel-MSE at the 5 s settings. The sliver of the gap seen past the panel's edge gets more local VPLs "
    "(near receivers, local_near_samples: a probe ray finds the ceiling just above them), which cut its error "
    "at the 30 s settings from 2.7e-5 to 1.2e-5; the floor is no longer ~5% bright, as the diffuse under a "
    "specular layer is dimmed by that layer's albedo as in Cycles (vpl_engine/bsdf.py layer). The float64 "
    "rough-glass evaluation of the VPLs on the panel was half the render time; with per-point constants "
    "(bsdf.GlassView), each pair's reflection or refraction only, and the other end evaluated only where the "
    "glass end is not 0, the box renders its 30 s settings 1.4x faster (37 s -> 26 s, same image). What "
    "remains from 10 s up: the panel's local VPLs (light from the gap through the glass) carry about 28% of "
    "the error at 30 s and 60 s (Cycles' error there is 30x lower), and the rest is smooth VPL noise (the "
    "means of 4 x 4 pixel blocks carry 60% of our error at 60 s, 7% of Cycles'): a second seed at the 60 s "
    "settings gives a variance of 3.1e-5 per render and leaves about 0.4e-5 for our bias beside the "
    "reference's own 3.3e-5. The spheres of Sphere were 6-25% dark "
    "where their specular reflects the light: Schlick's Fresnel reflects up to 20% less than the exact "
    "dielectric one Cycles uses at mid angles; the energy-matched Schlick tint, no longer capped at 1 "
    "(export/materials.py), halves that (the right sphere's highlight 0.91 -> 0.94 of Cycles'). "
    "bitterli_veach_mi (glossy plates lit by small sphere lights) and glossy_kitchen are glossy scenes: clamped "
    "VPLs cannot carry sharp glossy reflections, and the local VPLs that restore them are spiky; a path tracer "
    "with MIS is the better tool there.")


def summary_paragraph(results):
    """Where we win and lose, stated from the numbers (regenerated with them)."""
    rows = goal_rows(results)
    if not rows:
        return "No quality runs."
    wins = [f"{n} at {o['budget']:g} s ({o['ratio']:.2f}x)" for n, o, _, _ in rows if o["ratio"] < 1]
    losses = [f"{n} at {o['budget']:g} s ({o['ratio']:.2f}x)" for n, o, _, _ in rows if o["ratio"] >= 1]
    goal = [(n, o, met) for n, o, g, met in rows if g]
    text = []
    text.append("Lower rel-MSE than undenoised Cycles at equal wall time (ours / Cycles): "
                + (", ".join(wins) if wins else "nowhere") + ". ")
    text.append("Equal or higher: " + (", ".join(losses) if losses else "nowhere") + ". ")
    if goal:
        met = sum(m for _, _, m in goal)
        text.append(f"The goal (rel-MSE ratio against the true image <= {GOAL_RATIO} on the Cornell boxes and the far-light scene from "
                    f"{GOAL_FROM_BUDGET:g} s up) is met in {met} of {len(goal)} measured cases. ")
    else:
        text.append(f"No run in this report falls under the goal (Cornell boxes and door_ajar, budgets >= {GOAL_FROM_BUDGET:g} s). ")
    flip_losses = [f"{scene['name']} {o['budget']:g} s" for scene in results["scenes"] for o in runs_of(scene, "ours")
                   if next(r for r in runs_of(scene, "cycles") if r["budget"] == o["budget"])["flip"] < o["flip"]]
    text.append("By FLIP at the same budget, undenoised Cycles is better than ours in: "
                + (", ".join(flip_losses) if flip_losses else "no case")
                + " (FLIP weighs structured errors, such as smooth VPL blotches, more than rel-MSE does). ")
    beaten_by_oidn = []
    for scene in results["scenes"]:
        oidn = {r["budget"]: r for r in runs_of(scene, "cycles_oidn")}
        for ours in runs_of(scene, "ours"):
            if oidn[ours["budget"]]["flip"] < ours["flip"]:
                beaten_by_oidn.append(f"{scene['name']} {ours['budget']:g} s")
    text.append("Cycles with OpenImageDenoise has a lower FLIP than ours in: "
                + (", ".join(beaten_by_oidn) if beaten_by_oidn else "no case") + ". ")
    mem = [(o["peak_rss_mb"], next(r for r in s["runs"] if r["variant"] == "cycles" and r["budget"] == o["budget"])["peak_rss_mb"])
           for s in results["scenes"] for o in runs_of(s, "ours")]
    ratio = np.median([a / b for a, b in mem])
    text.append(f"Peak process memory (bpy included) is {ratio:.2f}x Cycles' in the median run. ")
    over = [f"{n} {o['budget']:g} s ({o['seconds']:.1f} s)" for n, o, _, _ in rows if o["seconds"] > 1.25 * o["budget"]]
    if over:
        text.append("Our calibration overshot the budget by more than 25% in: " + ", ".join(over)
                    + " (the ratio column compares at the measured time, so this does not favour us). ")
    slopes = []
    for scene in results["scenes"]:
        ours, cycles = runs_of(scene, "ours"), runs_of(scene, "cycles")
        if len(ours) > 1 and len(cycles) > 1:
            slope = lambda runs: np.polyfit(np.log([r["seconds"] for r in runs]), np.log([r["rel_mse"] for r in runs]), 1)[0]
            slopes.append(f"{scene['name']} {slope(ours):.2f} vs {slope(cycles):.2f}")
    if slopes:
        text.append("Log-log slope of rel-MSE over time, ours vs Cycles (-1 for an unbiased estimator whose "
                    "noise dominates; near 0 when bias dominates): " + ", ".join(slopes) + ". ")
    shares = [o["pass_means"].get("VPL Local", 0.0) / max(o["pass_means"]["Combined"], 1e-12)
              for s in results["scenes"] for o in runs_of(s, "ours")]
    if not results["meta"]["ours_base"].get("use_local", True):
        text.append("Local VPLs were off (`--local off`): the energy the clamp removes is missing from our Combined "
                    "image, a bias that more time does not reduce.")
    elif shares and max(shares) == 0:
        text.append("The VPL Local pass was zero in every run (this build has no local VPLs), so the energy the "
                    "clamp removes is missing from our Combined image, a bias that more time does not reduce.")
    elif shares:
        text.append(f"VPL Local carried {100 * min(shares):.1f}-{100 * max(shares):.1f}% of the mean Combined "
                    "brightness in our runs.")
    return "".join(text)


def scaling_section(scaling, out):
    if scaling is None:
        return ""
    if "error" in scaling:
        return f"## Throughput and scaling\n\nnot measured: {scaling['error']}\n"
    plot_scaling(scaling, out)
    lines = ["## Throughput and scaling", "",
             f"Our engine on {scaling['scene']} with the suite's settings at 1 camera sample per pixel "
             "(`aa_samples=1, direct_samples=1`, local VPLs on). Each row is a fresh process; time is the "
             "render call (export, BVH, VPLs, gather, local).", "",
             f"### Time vs resolution ({scaling['plan']['resolution_vpls']} light paths)", "",
             "| resolution | time [s] | peak RSS [MB] | render RSS [MB] |", "|---|---|---|---|"]
    lines += [f"| {r['size']}^2 | {r['seconds']:.2f} | {r['peak_rss_mb']:.0f} | {r['render_rss_mb']:.0f} |"
              for r in scaling["resolution"]]
    lines += ["", f"log-log slope: {scaling['loglog_slope_resolution']:.2f} (1 = linear in pixels)", "",
              f"### Time vs VPL count ({scaling['plan']['vpl_resolution']}^2 pixels)", "",
              "| light paths (num_vpls) | VPLs | time [s] | rays traced | rays / s | pixel-VPL pairs / s | peak RSS [MB] |",
              "|---|---|---|---|---|---|---|"]
    lines += [f"| {r['num_vpls']} | {r['vpls']} | {r['seconds']:.2f} | {r['rays']:.3g} | {r['rays'] / r['seconds']:.3g} "
              f"| {r['pixels'] * r['vpls'] / r['seconds']:.3g} | {r['peak_rss_mb']:.0f} |" for r in scaling["vpls"]]
    lines += ["", f"log-log slope of time over light paths: {scaling['loglog_slope_vpls']:.2f}. Marginal rates between "
              f"the two largest counts (fixed costs cancel): **{scaling['connections_per_second']:.3g} pixel-VPL "
              f"pairs/s, {scaling['rays_per_second']:.3g} rays/s** (all Embree queries of the render, shadow rays "
              "almost all of them), against the raw rate in the next table. "
              "A pair is shaded, and gets a shadow ray unless its contribution is zero.", "", "![scaling](scaling.png)", "",
              "### Gather vs raw Embree (bench/gather_throughput.py)", ""]
    gt = scaling["gather_throughput"]
    lines.append(gt["text"] if "text" in gt else f"not measured: {gt['error']}")
    return "\n".join(lines) + "\n"


def write(results, out):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    meta = results["meta"]
    parts = ["# Benchmark: VPL Render vs Cycles", "",
             f"Generated by `{'make bench-quick' if meta['quick'] else 'make bench'}` (bench/run.py) on {meta['date']}, "
             f"{meta['machine']}, load average {meta['load_average']:.2f} at the start, {meta['seconds'] / 60:.1f} min in all. "
             "This machine was shared with other jobs while measuring: single timings can be off by tens of percent.", ""]
    if results["scenes"]:
        parts += ["## Method", "",
                  f"- Same scene, resolution, {meta['threads']} threads, max bounces {meta['bounces']} and pixel filter "
                  f"({meta['pixel_filter'][0].lower()}, {meta['pixel_filter'][1]} px, set on both) for both. Cycles: CPU, "
                  "no adaptive sampling, no clamping, no glossy blur, light threshold 0, "
                  "denoiser off except in the OIDN column (OpenImageDenoise, albedo + normal, accurate prefilter).",
                  f"- Reference: Cycles, {meta['ref_spp']} spp as two independent halves (seeds 1001, 1002) averaged; "
                  "its own rel-MSE (a quarter of the halves' difference) is listed per scene. "
                  "Cached in bench/refs/ by scene file hash, resolution, bounces, samples, filter and Blender version.",
                  "- Each render is a fresh `.venv/bin/python bench/job.py` process; *time* is the wall time of the "
                  "render call (scene export / sync, BVH, rendering, EXR write); *(CPU)* the user + system time of all "
                  f"threads in that call ({meta['threads']} x wall time = all threads busy); *peak RSS* the process's maximum "
                  "resident memory (bpy itself is ~300 MB of it), *(+N)* how much it rose during the render call.",
                  "- Budgets are filled by calibration, not by a time limit: Cycles time = a + b x spp, ours = "
                  "a + b x aa + c x light paths + d x local VPL batches + e x local batches x light paths (interleaved "
                  "passes: each pixel gathers every VPL once; so does every local VPL), fitted by least squares to pilot renders and refitted after every budget. Two pilots "
                  "differ only in the seed: each pass's variance there gives the error per unit v_i of AA samples "
                  "(VPL Direct), light paths (VPL Global) and local batches (VPL Local), and the time after the fixed "
                  "cost is split in proportion to sqrt(v_i c_i) (c_i: unit cost), which minimises sum v_i / n_i. "
                  "The *ours / Cycles at equal time* column divides our rel-MSE by Cycles' at our measured wall "
                  "time: both are measured against the same reference, whose own rel-MSE r adds to each, so "
                  "Cycles' is k / spp(t) + r with k = geometric mean of (rel-MSE - r) x spp over the Cycles runs "
                  "(Monte Carlo) and spp(t) from the least-squares time model of the Cycles runs. In brackets the same at equal "
                  "CPU time (less sensitive to other jobs on a shared machine; it does not credit Cycles for using "
                  "both cores better). The goal is judged on the ratio *against the true image*: the reference's "
                  "error is independent of both renders and adds r to both measured rel-MSEs in expectation, so "
                  "(ours - r) / (Cycles - r); against the noisy reference itself every ratio tends to 1 as both "
                  "renders converge, whoever converges faster.",
                  f"- Our settings: {', '.join(f'{k}={v}' for k, v in meta['ours_base'].items())}; per budget aa_samples "
                  f"(= vpl_passes), direct_samples, local_per_pixel and num_vpls as listed, and local_clamp = {LOCAL_CLAMP} "
                  "(what it removes, the local component's compensation paths put back).",
                  "- rel-MSE = mean over pixels and RGB channels of (x - ref)^2 / (ref^2 + 0.01). "
                  "FLIP = HDR-FLIP (flip-evaluator, 'HDR' mode, exposure range from the reference, 67 ppd). "
                  "Both in bench/metrics.py.", "",
                  "## Summary", "", summary_paragraph(results) + oidn_summary(results), "", KNOWN_CAUSES, "",
                  f"| scene | budget [s] | ours rel-MSE | Cycles rel-MSE at our wall time | ratio | ratio at equal CPU time "
                  f"| ratio against the true image | goal (that ratio <= {GOAL_RATIO}) |",
                  "|---|---|---|---|---|---|---|---|"]
        for name, ours, in_goal, met in goal_rows(results):
            verdict = ("met" if met else "**missed**") if in_goal else "n/a"
            parts.append(f"| {name} | {ours['budget']:g} | {fmt(ours['rel_mse'])} | {fmt(ours['cycles_rel_mse_at_time'])} "
                         f"| {ours['ratio']:.2f} | {ours['ratio_cpu']:.2f} | {ours['ratio_truth']:.2f} | {verdict} |")
        plot_errors(results, out, "rel_mse", "relative MSE", "error_vs_time.png")
        plot_errors(results, out, "flip", "HDR-FLIP", "flip_vs_time.png")
        parts += ["", "![relative MSE vs time](error_vs_time.png)", "", "![FLIP vs time](flip_vs_time.png)", ""]
        for scene in results["scenes"]:
            crops, budget = write_crops(scene, out)
            ref = scene["reference"]
            parts += [f"## {scene['name']} ({scene['width']}x{scene['height']})", "",
                      f"Reference: {ref['samples']} spp, {ref['render_seconds']:.0f} s, own rel-MSE {ref['rel_mse_self']:.2g}.", "",
                      scene_table(scene), "",
                      f"![crops {scene['name']}]({crops})", "",
                      f"ours | Cycles | Cycles + OIDN | (ours + Denoise, where measured) | reference | FLIP maps at "
                      f"{budget:g} s; bottom row: the window "
                      "where the two FLIP maps sum highest.", ""]
    parts.append(scaling_section(results.get("scaling"), out))
    (out / "README.md").write_text("\n".join(parts))


# ---------------------------------------------------------------------------------------
# The defaults benchmark (run.py --defaults): defaults.md

def _limit(run):
    return "none" if run["limit"] == 0 else f"{run['limit']:g}"


def _yes_no(value):
    return "-" if value is None else ("yes" if value else "**no**")


def _choices(run):
    """What the engine says it chose: the plan's describe() (with automatic samples, the
    AutoPlan's); str(report.auto), which lists every round's Plan, is in defaults.json."""
    info = run["core_info"]
    text = f"{info.get('plan', '?')}"
    settings = run.get("vpl_settings", {})
    if settings.get("distribution"):
        text += f"; distribution setting {settings['distribution']}"
    return text.replace("|", "/").replace("\n", " ")


def _cycles_measured_at(scene, run, key):
    """Cross-check of the modelled Cycles error: `key` (rel_mse, flip) log-log interpolated
    between Cycles' measured runs at our wall time (no time model, so a noisy timing of
    one Cycles run moves only its neighbourhood)."""
    from run import interpolate_loglog
    measured = [c for c in scene.get("cycles", []) if not c.get("pilot")]
    if not measured or run["seconds"] > 1.5 * max(c["seconds"] for c in measured):
        return None                     # not extrapolated far beyond Cycles' runs
    return interpolate_loglog([c["seconds"] for c in measured], [c[key] for c in measured], run["seconds"])


def defaults_observations(results):
    """What the numbers show about the runs themselves: images without indirect light, limits
    that gave the same image as a shorter one, renders far from their limit or killed."""
    notes = []
    for scene in results["scenes"]:
        runs = scene["runs"]
        lit = any(r["pass_means"].get("VPL Global", 0.0) > 0 for r in runs)
        for run in runs:
            means = run["pass_means"]
            if lit and means.get("VPL Global", 0.0) == 0.0:
                share = 1 - means["Combined"] / max(max(r["pass_means"]["Combined"] for r in runs), 1e-12)
                notes.append(f"- {scene['name']} at limit {_limit(run)}: the image has no indirect light (VPL Global "
                             f"and VPL Local are 0; Combined {100 * share:.0f}% below the brightest run): the time limit "
                             f"stopped the first round before its global stage finished ({run['core_info'].get('plan', '')}).")
        for a, b in zip(runs, runs[1:]):
            if a["limit"] and b["limit"] and a["rel_mse"] == b["rel_mse"] and "noise threshold" in b["core_info"].get("plan", ""):
                notes.append(f"- {scene['name']}: the {_limit(a)} s and {_limit(b)} s limits both stopped at the noise "
                             f"threshold, with the same image (the same rounds from the same seed), after "
                             f"{a['seconds']:.1f} s and {b['seconds']:.1f} s (the difference is the shared machine).")
            elif a["limit"] and b["limit"] and a["rel_mse"] == b["rel_mse"]:
                notes.append(f"- {scene['name']}: the {_limit(b)} s limit gave the same image as {_limit(a)} s (rel-MSE "
                             f"{fmt(a['rel_mse'])} both): what it rendered beyond that was dropped (a round the limit cuts is not kept) "
                             f"({b['core_info'].get('plan', '')}).")
        for run in runs:
            if run["limit"] and not run["within_limit"]:
                notes.append(f"- {scene['name']} at limit {_limit(run)}: ended after {run['seconds']:.2f} s, more than 10% over.")
        for text in scene.get("not_run", []):
            notes.append(f"- {scene['name']}: {text}.")
    return notes


def defaults_target_rows(results):
    rows = []
    for scene in results["scenes"]:
        for run in scene["runs"]:
            if run["target"] is not None:
                rows.append((scene["name"], run))
    return rows


# Found by inspecting the images of the run committed with this report (written by hand,
# not regenerated: update them when the engine changes).
DEFAULTS_NOTES = (
    "Notes (by hand, not regenerated): two runs of one tree merged, the Cornell boxes with every limit (none, 5, "
    "10, 30, 60 s) and the other four scenes without the no-limit run (its noise threshold takes them up to the "
    "11 min timeout each). This run follows a fix of VPL Local in automatic renders: each round's local image "
    "was divided by the local batches of all rounds so far, not its own, so the pass came out too dark (at 40 s "
    "on the Cornell box at 160 px, 0.0018 against 0.0039) and its heavy tail was hidden. The Cornell boxes' and "
    "door_ajar's targets are met in all 19 of their runs again (CornellBox-Original at 30 s 0.26, was 0.31; "
    "CornellBox-Glossy-Floor now reaches the noise threshold in 16 s). The other scenes, at 5 / 10 / 30 / 60 s: "
    "bitterli_veach_mi 7.6 / 10.4 / 9.1 / 7.2 (the last stop 20.8 / 14.3 / 9.8 / 7.8), glossy_kitchen "
    "1.7 / 7.5 / 3.6 / 10.7 (3.0 / 2.5 / 5.1 / 5.6), area_lights_room 2.2 / 2.4 / 3.7 / 5.5 (4.2 / 3.4 / 4.5 / "
    "4.1); single runs move by 0.1-0.3 of a ratio between two benchmark runs, far more on the glossy scenes, "
    "whose errors are a few spots, and glossy_kitchen's 10 s and 60 s runs are such outliers: spikes of single "
    "global VPLs on its glossy counter (another 10 s run had rel-MSE 0.053, ratio ~2.1, its worst pixels VPL "
    "Global at 5-8 times the reference, no local batch yet). On bitterli_veach_mi direct light, 94% of the image, costs "
    "~1.1 s per AA sample at 360 x 240 on 2 threads, and its error per sample is Cycles' (rel-MSE x spp 2.4 "
    "against 3.2): in 30 s we render 13-20 AA samples where Cycles path-traces ~90-200 spp, which is the ratio. "
    "On area_lights_room the error was mostly the global component's clamped spots of single VPLs (replacing "
    "one pass at a time of a 30 s render by a 300 s render's: VPL Global 0.015-0.023 of its rel-MSE, Direct "
    "0.006-0.010, Local 0.003-0.006), as every pixel gathers every VPL (ALL); interleaving the gather "
    "(interleave_size, docs/ALGORITHMS.md 23) turns those spots into pixel noise at the same rel-MSE, which is "
    "why it is on only with Denoise. Emission rays are a pass of the plan, and direct light is drawn from "
    "Owen-scrambled Sobol' sequences continued over the rounds (docs/ALGORITHMS.md 11, 22).")


def write_defaults(results, out):
    """bench/results/defaults.md from run.py --defaults' results (also defaults.json)."""
    out = Path(out)
    meta = results["meta"]
    scenes = results["scenes"]
    requested = {s["name"] for s in scenes}
    ref_spps = sorted({s["reference"]["samples"] for s in scenes}, reverse=True) or [meta["ref_spp"]]
    parts = ["# Benchmark: VPL Render at its defaults vs Cycles", "",
             f"Generated by `make bench-defaults` (bench/run.py --defaults) on {meta['date']}, {meta['machine']}, git "
             f"{meta.get('git_head', '?')} (plus the working tree at the time), load average "
             f"{meta['load_average']:.2f} at the start and {meta.get('load_average_end', float('nan')):.2f} at the end, "
             f"{meta.get('seconds', 0) / 60:.1f} min. The machine was shared with other jobs: single timings can be "
             "off by tens of percent, and Cycles' runs (cached in bench/refs/, rendered once) were not measured at "
             "the same moment as ours.", "",
             "## Method", "",
             "- **Ours**: every setting at the engine's default; the benchmark sets only the resolution, "
             f"max_bounces = {meta['bounces']} and threads = {meta['threads']}, plus `time_limit` for the limited runs. "
             "One render with no time limit (the default noise threshold stops it) and one per time limit "
             f"({', '.join(f'{x:g} s' for x in meta['limits'] if x > 0)}). The pixel filter is each renderer's default "
             "(Blackman-Harris 1.5 px in both), so these references differ from the main benchmark's (box filter).",
             "- *wall time*: the render call in a fresh process (scene export / sync, BVH, rendering, EXR write), "
             "as in the main benchmark; *within 10%*: wall time <= 1.1 x the limit (a render may end earlier once "
             "it reaches the noise threshold: *early* says it ended below 0.9 x the limit).",
             "- **Cycles**: CPU, undenoised, no adaptive sampling, no clamping, the main benchmark's fair "
             "configuration, at the samples its time model (t = a + b spp, fitted to two pilots and refitted after "
             "each run) gives for each limit. *Cycles at equal time*: its rel-MSE at our measured wall time is "
             "k / spp(t) + r (k: geometric mean of (rel-MSE - r) x spp over its runs, spp(t) from the least-squares "
             "time model, r: the reference's own rel-MSE), its FLIP log-log interpolated between its runs "
             "(run.py cycles_rel_mse_at, interpolate_loglog). For our no-limit run both are extrapolated when its "
             "time lies outside Cycles' runs.",
             f"- **Reference**: Cycles, {' or '.join(str(n) for n in ref_spps)} spp (per scene below) as two "
             "independent halves averaged (a 4096 spp one at 320 x 320 takes ~25 min here); its own rel-MSE r "
             "per scene below. *ratio* = ours / Cycles "
             "rel-MSE at equal time against the reference; *vs truth* = (ours - r) / (Cycles - r), the error "
             "against the true image, on which the targets are judged (as the main benchmark's goal).",
             f"- **Targets** (issue #20): ratio vs truth <= {GOAL_RATIO} on {', '.join(GOAL_SCENES)}, and <= 1.0 on "
             f"every scene, for every run from {GOAL_FROM_BUDGET:g} s up (the no-limit run by its measured time).",
             "- rel-MSE and FLIP as in the main benchmark (bench/metrics.py).", ""]
    ours_use = [r["cpu_seconds"] / r["seconds"] for s in scenes for r in s["runs"] if r["seconds"] > 0]
    cycles_use = [c["cpu_seconds"] / c["seconds"] for s in scenes for c in s.get("cycles", []) if not c.get("pilot")]
    if ours_use and cycles_use:
        parts += [f"Load: CPU / wall time of the render calls, median (range): ours {np.median(ours_use):.2f} "
                  f"({min(ours_use):.2f}-{max(ours_use):.2f}), Cycles {np.median(cycles_use):.2f} "
                  f"({min(cycles_use):.2f}-{max(cycles_use):.2f}); 2 would be both cores busy with the render alone. "
                  "The machine is shared: other jobs may run beside the benchmark.", ""]

    not_run = [f"{s['name']}: {n}" for s in scenes for n in s.get("not_run", [])]
    from scenes import DEFAULT_SCENES
    missing = [Path(t.partition("@")[0]).stem.replace("_setup", "") for t in DEFAULT_SCENES]
    missing = [("bitterli_veach_mi" if m == "scene" else m) for m in missing]
    missing = [m for m in missing if m not in requested]
    def scene_line(scene):
        limits = ", ".join(_limit(r) for r in scene["runs"]) or "none"
        return (f"- {scene['name']} {scene['width']}x{scene['height']}: reference {scene['reference']['samples']} spp; "
                "Cycles at " + ", ".join(f"{c['budget']:g}" for c in scene.get("cycles", []) if not c.get("pilot")) + " s; "
                f"ours at limits {limits}")
    parts += ["## What was run", ""] + [scene_line(s) for s in scenes] + [""]
    for scene in scenes:
        made = {r["limit"] for r in scene["runs"]}
        skipped = [x for x in DEFAULTS_LIMITS if x not in made and not any(
            n.startswith(f"time_limit={x:g}:") for n in scene.get("not_run", []))]
        if skipped:
            parts.append(f"{scene['name']}: limits {', '.join(_limit({'limit': x}) for x in skipped)} not run (time).")
    if missing:
        parts.append(f"Not run (time): the default scenes {', '.join(missing)}.")
    if not_run:
        parts.append("Runs not made: " + "; ".join(not_run) + ".")
    parts.append("")

    rows = defaults_target_rows(results)
    by_name = {s["name"]: s for s in scenes}
    verdicts = []
    for name, run in rows:
        r = by_name[name]["reference"]["rel_mse_self"]
        interpolated = _cycles_measured_at(by_name[name], run, "rel_mse")
        cross = (None if interpolated is None or interpolated <= 1.05 * r
                 else max(run["rel_mse"] - r, 0.0) / (interpolated - r))
        both = run["target_met"] and (cross is None or cross <= run["target"])
        verdicts.append((name, run, cross, both))
    met = [v for v in verdicts if v[1]["target_met"]]
    met_both = [v for v in verdicts if v[3]]
    parts += ["## Targets", "",
              (f"Met in {len(met)} of {len(rows)} runs that have a target by the modelled Cycles error (the main "
               f"benchmark's measure), in {len(met_both)} of {len(rows)} by it and by the cross-check against Cycles' "
               "measured runs interpolated (see All runs) both." if rows else "No run has a target."), "",
              "| scene | limit [s] | wall [s] | ours rel-MSE | Cycles rel-MSE at equal time | ratio | ratio vs truth "
              "| ratio vs truth, Cycles interpolated (- : outside its runs) | target | met |", "|---|---|---|---|---|---|---|---|---|---|"]
    for name, run, cross, both in verdicts:
        verdict = "met" if both else ("met by the model only" if run["target_met"] else "**missed**")
        r = by_name[name]["reference"]["rel_mse_self"]
        if r > 0.5 * run["rel_mse"]:
            verdict += f" (uncertain: the reference's own rel-MSE is {100 * r / run['rel_mse']:.0f}% of ours)"
        parts.append(f"| {name} | {_limit(run)} | {run['seconds']:.2f} | {fmt(run['rel_mse'])} "
                     f"| {fmt(run['cycles_rel_mse_at_time'])} | {run['ratio']:.2f} | {run['ratio_truth']:.2f} "
                     f"| {'-' if cross is None else f'{cross:.2f}'} | <= {run['target']:g} | {verdict} |")
    parts.append("")
    parts += ["## Observations (regenerated from the numbers)", ""] + (defaults_observations(results) or ["none"]) + [""]
    parts += [DEFAULTS_NOTES, ""]

    parts += ["## All runs", "",
              "*Cycles interpolated*: Cycles' rel-MSE log-log interpolated between its measured runs at our wall time "
              "(no time model), and our ratio to it: a cross-check of the modelled column, which a noisy timing of "
              "one Cycles run on this shared machine can move.", "",
              "| scene | limit [s] | wall [s] (CPU) | within 10% | ours rel-MSE | ours FLIP | Cycles rel-MSE at equal time "
              "| Cycles FLIP at equal time | ratio (vs truth) | Cycles interpolated rel-MSE (ratio) | FLIP ratio "
              "| what the engine chose |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for scene in scenes:
        for run in scene["runs"]:
            within = _yes_no(run["within_limit"]) + (" (early)" if run.get("stopped_early") else "")
            interpolated = _cycles_measured_at(scene, run, "rel_mse")
            cross = "-" if interpolated is None else f"{fmt(interpolated)} ({run['rel_mse'] / interpolated:.2f})"
            parts.append(f"| {scene['name']} | {_limit(run)} | {run['seconds']:.2f} ({run['cpu_seconds']:.1f}) | {within} "
                         f"| {fmt(run['rel_mse'])} | {run['flip']:.4f} | {fmt(run['cycles_rel_mse_at_time'])} "
                         f"| {run['cycles_flip_at_time']:.4f} | **{run['ratio']:.2f}** ({run['ratio_truth']:.2f}) "
                         f"| {cross} | {run['flip_ratio']:.2f} | {_choices(run)} |")
    parts.append("")
    for scene in scenes:
        ref = scene["reference"]
        parts += [f"### {scene['name']} ({scene['width']}x{scene['height']})", "",
                  f"Reference: {ref['samples']} spp, {ref['render_seconds']:.0f} s, own rel-MSE {ref['rel_mse_self']:.2g}.",
                  "", "Cycles' runs:", "", "| limit [s] | spp | wall [s] (CPU) | rel-MSE | FLIP |", "|---|---|---|---|---|"]
        for c in scene.get("cycles", []):
            label = "pilot" if c.get("pilot") else f"{c['budget']:g}"
            parts.append(f"| {label} | {c['samples']} | {c['seconds']:.2f} ({c['cpu_seconds']:.1f}) | {fmt(c['rel_mse'])} "
                         f"| {c['flip']:.4f} |")
        parts.append("")
    (out / "defaults.md").write_text("\n".join(parts))


if __name__ == "__main__":
    directory = Path(sys.argv[1]) if len(sys.argv) > 1 else BENCH / "results"
    if len(sys.argv) > 2 and sys.argv[2] == "defaults":
        write_defaults(json.loads((directory / "defaults.json").read_text()), directory)
    else:
        write(json.loads((directory / "results.json").read_text()), directory)
