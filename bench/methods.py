"""The global gather's methods at equal time on the benchmark scenes: ALL,
STOCHASTIC_LIGHTCUTS and LIGHTCUTS (vpl_engine/lightcuts.py), whole renders against
Cycles' references.

    .venv/bin/python bench/methods.py [SCENE[@WxH] ...] [--scale 0.25] [--ref-spp 4096] [--quick]

Each scene (bench/scenes.py's DEFAULT_SCENES at --scale of their sizes) is rendered by
bench/job.py as run.py renders ours (run.with_counts: automatic samples off, one VPL pass
per AA sample, gathered by that sample alone (interleave_passes), light-traced VPLs,
local VPLs on), by each method with PATHS_PER_PASS light paths a pass, over a ladder of
AA samples (AA_LADDER), so that direct light, the VPLs and the local VPLs all refine as
the time grows. Each render's wall time and rel-MSE against the scene's cached Cycles
reference (run.reference, the bench's box filter, 4 bounces) give the method's rel-MSE
at the equal times TIMES, interpolated log-log between its renders (none outside them),
and ALL's over the best lightcut method's (issue #22's target: at least 2).

Writes bench/results/methods.md and .json.
"""
import argparse
import datetime
import json
import os
import platform
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))

from lightcuts import at_time  # noqa: E402
import metrics  # noqa: E402
import run  # noqa: E402
import scenes  # noqa: E402

OUT = BENCH / "results"
LOCAL_BATCHES = 1
BASE = {"distribution": "LIGHT_TRACING", "interleave_passes": True, "use_local": True, "seed": 7}
METHODS = ("ALL", "STOCHASTIC_LIGHTCUTS", "LIGHTCUTS")
# Light paths of each VPL pass (one an AA sample): ALL's cost grows with points x VPLs, so
# it takes few; the cuts' grows with points x log VPLs, so theirs take many.
PATHS_PER_PASS = {"ALL": 1000, "STOCHASTIC_LIGHTCUTS": 16000, "LIGHTCUTS": 16000}
# Each method's renders: AA samples (and VPL passes), so that every component's error falls
# as the time grows. LIGHTCUTS' ladder is shorter: an AA sample of it takes ~15 s here.
AA_LADDER = {"ALL": (1, 2, 4, 8, 16), "STOCHASTIC_LIGHTCUTS": (1, 2, 4, 8, 16), "LIGHTCUTS": (1, 2, 4)}
QUICK_LADDER = {"ALL": (1, 2), "STOCHASTIC_LIGHTCUTS": (1, 2), "LIGHTCUTS": (1,)}
TIMES = (2.0, 5.0, 10.0, 30.0, 60.0)
TARGET = 2.0


def bench_scene(spec, args, workdir):
    ref_image, ref_meta, _ = run.reference(spec, args, workdir)
    out = {"name": spec.name, "width": spec.width, "height": spec.height, "reference": ref_meta, "runs": []}
    for method in METHODS:
        for aa in args.ladder[method]:
            paths = aa * PATHS_PER_PASS[method]
            settings = run.with_counts(BASE, aa, paths, LOCAL_BATCHES, global_method=method)
            tag = f"{spec.name}_{method}_{aa}"
            stats, image, _ = run.run_job(run.base_job(spec, args, "vpl", settings=settings), workdir, tag)
            values, _ = metrics.evaluate(image, ref_image)
            info = stats["core_info"]
            entry = {"method": method, "aa_samples": aa, "paths": paths, "vpls": info["vpls_total"],
                     "seconds": stats["render_seconds"],
                     "cpu_seconds": stats["cpu_seconds"], "peak_rss_mb": stats["peak_rss_mb"],
                     "stage_seconds": info["stage_seconds"], **values}
            out["runs"].append(entry)
            run.log(f"  {method:22s} {aa:3d} AA {paths:8d} paths {entry['vpls']:9d} VPLs  {entry['seconds']:7.2f} s  "
                    f"rel-MSE {entry['rel_mse']:.5f}  FLIP {entry['flip']:.4f}")
    out["at_time"] = {}
    for t in TIMES:
        row = {m: at_time([r["seconds"] for r in out["runs"] if r["method"] == m],
                          [r["rel_mse"] for r in out["runs"] if r["method"] == m], t) for m in METHODS}
        cuts = [row[m] for m in METHODS[1:] if row[m] is not None]
        row["ratio"] = row["ALL"] / min(cuts) if cuts and row["ALL"] is not None else None
        out["at_time"][str(t)] = row
    return out


def fmt(x, digits=3):
    return "-" if x is None else f"{x:.{digits}g}"


def write(results, args, started):
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "methods.json").write_text(json.dumps(results, indent=1))
    lines = ["# Global gather methods at equal time on the benchmark scenes", "",
             f"`.venv/bin/python bench/methods.py` on {started:%Y-%m-%dT%H:%M:%S} ({platform.machine()}, "
             f"{os.cpu_count()} cores, shared machine: timings can be off by tens of percent; load average "
             f"{os.getloadavg()[0]:.2f} at the end): each scene at {args.scale:g} x its benchmark size, our engine "
             f"through bench/job.py (Blender), automatic samples off, light-traced VPLs in one pass per AA sample "
             f"of {', '.join(f'{PATHS_PER_PASS[m]:,} light paths by {m}' for m in METHODS)}, {LOCAL_BATCHES} local "
             f"batch, {args.threads} threads, the methods' default cut settings; rel-MSE against Cycles at "
             f"{args.ref_spp} spp (its own rel-MSE in each heading). Each method renders a ladder of AA samples "
             f"({', '.join(f'{m} ' + '/'.join(map(str, AA_LADDER[m])) for m in METHODS)}), so every component "
             f"refines with the time; its rel-MSE at a wall time is interpolated log-log between them ('-' "
             f"outside). *ALL / best cut*: ALL's rel-MSE over the lower of the two lightcut methods' (target >= "
             f"{TARGET:g}).", ""]
    met, cases = 0, 0
    for scene in results:
        lines += [f"## {scene['name']} ({scene['width']}x{scene['height']}, reference's own rel-MSE "
                  f"{scene['reference']['rel_mse_self']:.2g})", "",
                  "| method | AA samples | light paths | VPLs | seconds | rel-MSE | FLIP | global stage [s] |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|"]
        for r in scene["runs"]:
            lines.append(f"| {r['method']} | {r['aa_samples']} | {r['paths']:,} | {r['vpls']:,} | {r['seconds']:.1f} | "
                         f"{r['rel_mse']:.4g} | {r['flip']:.4f} | {r['stage_seconds'].get('global', 0.0):.1f} |")
        lines += ["", "| seconds | " + " | ".join(METHODS) + " | ALL / best cut |",
                  "|---:|" + "---:|" * (len(METHODS) + 1)]
        for t, row in scene["at_time"].items():
            lines.append(f"| {float(t):g} | " + " | ".join(fmt(row[m]) for m in METHODS) + f" | {fmt(row['ratio'])} |")
            if row["ratio"] is not None:
                cases += 1
                met += row["ratio"] >= TARGET
        lines.append("")
    lines.insert(4, f"Target (the best lightcut method's rel-MSE at least {TARGET:g}x below ALL's at equal time) met "
                    f"in {met} of {cases} measured cases.\n")
    (OUT / "methods.md").write_text("\n".join(lines) + "\n")


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenes", nargs="*", help="scene files (.blend or examples/*.py), optionally @WxH")
    parser.add_argument("--scale", type=float, default=0.25, help="resolution factor of the scenes' sizes")
    parser.add_argument("--ref-spp", type=int, default=4096, help="reference samples per pixel")
    parser.add_argument("--quick", action="store_true", help="the shortest renders of each ladder, results not written")
    parser.add_argument("--work", type=Path, default=BENCH / "work" / "methods", help="renders (EXR, logs)")
    args = parser.parse_args()
    args.bounces, args.threads = 4, 2
    args.ladder = QUICK_LADDER if args.quick else AA_LADDER
    texts = args.scenes or scenes.DEFAULT_SCENES
    specs = [scenes.resolve(scenes.parse_spec(t).scaled(args.scale)) for t in texts]
    started = datetime.datetime.now()
    results = []
    for spec in specs:
        run.log(f"scene {spec.name} {spec.width}x{spec.height}")
        results.append(bench_scene(spec, args, args.work / spec.name))
        if not args.quick:
            write(results, args, started)


if __name__ == "__main__":
    main()
