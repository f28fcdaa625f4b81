"""Many lights: next-event estimation choosing emitters by the light tree vs by flux
alone, on examples/many_lights.py (100 point lamps, an emissive sphere of 20,480
triangles in a room).

    .venv/bin/python bench/many_lights.py [--quick]

Direct light only (max_bounces 0), the scene exported as the engine does, rendered by the
core in this process and measured against a cached Cycles reference (bench/run.py's; its
own rel-MSE, from its two halves, is reported and subtracted):
- rel-MSE of VPL Direct at equal light samples (aa_samples camera samples, one light and
  one BSDF sample each), the tree vs the flux choice (a session given
  LightSampler(light_tree=False)), averaged over seeds;
- equal time against Cycles (its light tree on, as by default; tests/blender_util.py's
  fair settings): Cycles at several sample counts, its rel-MSE interpolated log-log at the
  tree renders' wall time.
Writes bench/results/many_lights.md and .json.
"""
import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent
sys.path[:0] = [str(REPO), str(REPO / "tests"), str(BENCH)]

import metrics  # noqa: E402
import scenes  # noqa: E402
from run import base_job, interpolate_loglog, log, reference, run_job  # noqa: E402

SCENE = f"{REPO}/examples/many_lights.py@128x96"
THREADS = 2
# The box filter of the Cycles references (bench/job.py's).
BASE = dict(distribution="LIGHT_TRACING", max_bounces=0, direct_samples=1, pixel_filter="BOX", filter_width=1.0, threads=THREADS)
TARGET_RATIO = 4.0


def render_direct(ve, scene, settings, light_tree):
    """(VPL Direct, wall seconds) of one render, the emitter choice by the tree or by flux."""
    start = time.perf_counter()
    with ve.Session(scene) as session:
        # The session keeps the light sampler it is given (Session.lights()).
        session._lights = ve.lights.LightSampler(scene, light_tree=light_tree)
        out = session.render(settings)
    return out["VPL Direct"], time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="fewer samples and seeds (a smoke run)")
    args = parser.parse_args()
    aa_samples, seeds, ref_spp = (4, 1, 256) if args.quick else (16, 3, 4096)
    cycles_samples = (4, 16) if args.quick else (4, 16, 64, 256)
    from blender_util import export_scene

    spec = scenes.parse_spec(SCENE)
    work = Path(tempfile.mkdtemp(prefix="many_lights_"))
    ref_image, ref_meta, _ = reference(spec, SimpleNamespace(bounces=0, ref_spp=ref_spp, threads=THREADS), work)
    ref_self = ref_meta["rel_mse_self"]
    scenes.load(spec.path, spec.width, spec.height)
    scene = export_scene()
    ve = sys.modules["vpl_render"].vpl_engine
    emitters = ve.lights.LightSampler(scene)
    log(f"{spec.name} {spec.width}x{spec.height}: {scene.lights.num_points} point lamps, "
        f"{len(scene.emissive_triangles)} emissive triangles; light tree of depth {emitters.light_tree.depth}")

    runs = []
    for light_tree in (True, False):
        for seed in range(seeds):
            image, seconds = render_direct(ve, scene, ve.Settings(auto_samples=False, **BASE, aa_samples=aa_samples, seed=seed), light_tree)
            runs.append(dict(choice="tree" if light_tree else "flux", seed=seed, seconds=seconds,
                             rel_mse=metrics.rel_mse(image, ref_image)))
            log(f"  {runs[-1]['choice']} seed {seed}: rel-MSE {runs[-1]['rel_mse']:.4g} in {seconds:.1f}s")
    mean = {c: float(np.mean([r["rel_mse"] for r in runs if r["choice"] == c])) for c in ("tree", "flux")}
    net = {c: mean[c] - ref_self for c in mean}
    tree_seconds = float(np.median([r["seconds"] for r in runs if r["choice"] == "tree"]))

    cycles = []
    for samples in cycles_samples:
        job = base_job(spec, SimpleNamespace(bounces=0, threads=THREADS), "cycles", samples=samples, seed=7)
        stats, image, _ = run_job(job, work, f"cycles_{samples}")
        cycles.append(dict(samples=samples, seconds=stats["render_seconds"],
                           rel_mse=metrics.rel_mse(image, ref_image)))
        log(f"  Cycles {samples} spp: rel-MSE {cycles[-1]['rel_mse']:.4g} in {cycles[-1]['seconds']:.1f}s")
    cycles_at_tree_time = interpolate_loglog([c["seconds"] for c in cycles],
                                             [c["rel_mse"] - ref_self for c in cycles], tree_seconds)

    result = dict(scene=spec.name, width=spec.width, height=spec.height, aa_samples=aa_samples, seeds=seeds,
                  point_lamps=int(scene.lights.num_points), emissive_triangles=int(len(scene.emissive_triangles)),
                  reference=dict(samples=ref_spp, rel_mse_self=ref_self), runs=runs, cycles=cycles,
                  rel_mse=mean, rel_mse_net=net, ratio=net["flux"] / net["tree"], target_ratio=TARGET_RATIO,
                  tree_seconds=tree_seconds, cycles_rel_mse_net_at_tree_seconds=cycles_at_tree_time)
    out = BENCH / "results"
    (out / "many_lights.json").write_text(json.dumps(result, indent=1))
    (out / "many_lights.md").write_text(report(result))
    log(report(result))


def report(r):
    return "\n".join([
        "# Many lights: light tree vs flux choice (VPL Direct)",
        "",
        f"`.venv/bin/python bench/many_lights.py` on `examples/many_lights.py` at {r['width']}x{r['height']}: "
        f"{r['point_lamps']} point lamps and {r['emissive_triangles']} emissive triangles, direct light only "
        f"(max_bounces 0). rel-MSE against Cycles at {r['reference']['samples']} spp, whose own rel-MSE "
        f"({r['reference']['rel_mse_self']:.2e}) is subtracted (net).",
        "",
        f"## Equal light samples ({r['aa_samples']} camera samples x 1 light + 1 BSDF sample, "
        f"mean of {r['seeds']} seeds)",
        "",
        "| emitter choice | rel-MSE | net rel-MSE | seconds (median) |",
        "|---|---|---|---|",
        *[f"| {c} | {r['rel_mse'][c]:.4g} | {r['rel_mse_net'][c]:.4g} | "
          f"{np.median([x['seconds'] for x in r['runs'] if x['choice'] == c]):.1f} |" for c in ("tree", "flux")],
        "",
        f"Net rel-MSE ratio flux / tree: **{r['ratio']:.1f}x** (target >= {r['target_ratio']:.0f}x).",
        *[f"Cycles at the same {c['samples']} spp: net rel-MSE {c['rel_mse'] - r['reference']['rel_mse_self']:.4g}."
          for c in r["cycles"] if c["samples"] == r["aa_samples"]],
        "",
        "## Equal time against Cycles (CPU, its light tree on)",
        "",
        "| Cycles spp | seconds | net rel-MSE |",
        "|---|---|---|",
        *[f"| {c['samples']} | {c['seconds']:.1f} | {c['rel_mse'] - r['reference']['rel_mse_self']:.4g} |"
          for c in r["cycles"]],
        "",
        f"At the tree render's {r['tree_seconds']:.1f} s Cycles reaches a net rel-MSE of "
        f"{r['cycles_rel_mse_net_at_tree_seconds']:.4g} (interpolated log-log), against the tree's "
        f"{r['rel_mse_net']['tree']:.4g}.",
        "",
    ])


if __name__ == "__main__":
    main()
