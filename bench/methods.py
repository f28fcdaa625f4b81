"""The global gather's methods at equal time on the benchmark scenes: ALL,
TILED_STOCHASTIC_LIGHTCUTS, STOCHASTIC_LIGHTCUTS and LIGHTCUTS (vpl_engine/lightcuts.py),
whole renders against Cycles' references.

    .venv/bin/python bench/methods.py [SCENE[@WxH] ...] [--scale 0.25] [--ref-spp 4096] [--quick]
                                      [--methods ALL,...]

Each scene (bench/scenes.py's DEFAULT_SCENES at --scale of their sizes) is rendered by
bench/job.py as run.py renders ours (run.with_counts: automatic samples off, one VPL pass
per AA sample, gathered by that sample alone (interleave_passes), light-traced VPLs,
local VPLs on), by each method with PATHS_PER_PASS light paths a pass, over a ladder of
AA samples (AA_LADDER), so that direct light, the VPLs and the local VPLs all refine as
the time grows. Each render's wall time and rel-MSE against the scene's cached Cycles
reference (run.reference, the bench's box filter, 4 bounces) give the method's rel-MSE
at the equal times TIMES, interpolated log-log between its renders (none outside them),
and ALL's over the best lightcut method's (issue #22's target: at least 2).

--methods renders only those: the other methods' renders are kept from the last
results (each run keeps its date), so one method can be re-measured alone.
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
METHODS = ("ALL", "TILED_STOCHASTIC_LIGHTCUTS", "STOCHASTIC_LIGHTCUTS", "LIGHTCUTS")
# Light paths of each VPL pass (one an AA sample): ALL's cost grows with points x VPLs, so
# it takes few; the cuts' grows with points x log VPLs (the tiled one's with points x its
# tile cut alone), so theirs take many.
PATHS_PER_PASS = {"ALL": 1000, "TILED_STOCHASTIC_LIGHTCUTS": 4000, "STOCHASTIC_LIGHTCUTS": 16000,
                  "LIGHTCUTS": 16000}
# Each method's renders: AA samples (and VPL passes), so that every component's error falls
# as the time grows. LIGHTCUTS' ladder is shorter: an AA sample of it takes ~15 s here.
AA_LADDER = {"ALL": (1, 2, 4, 8, 16, 32), "TILED_STOCHASTIC_LIGHTCUTS": (1, 2, 4, 8, 16, 32),
             "STOCHASTIC_LIGHTCUTS": (1, 2, 4, 8, 16), "LIGHTCUTS": (1, 2, 4)}
QUICK_LADDER = {"ALL": (1, 2), "TILED_STOCHASTIC_LIGHTCUTS": (1, 2), "STOCHASTIC_LIGHTCUTS": (1, 2),
                "LIGHTCUTS": (1,)}
TIMES = (2.0, 5.0, 10.0, 30.0, 60.0)
TARGET = 2.0


def bench_scene(spec, args, workdir, kept_runs):
    """The scene's renders by args.methods, plus `kept_runs` (the other methods' from the
    last results), and every method's rel-MSE at TIMES."""
    ref_image, ref_meta, _ = run.reference(spec, args, workdir)
    out = {"name": spec.name, "width": spec.width, "height": spec.height, "reference": ref_meta,
           "runs": [r for r in kept_runs if r["method"] not in args.methods]}
    for method in args.methods:
        for aa in args.ladder[method]:
            paths = aa * PATHS_PER_PASS[method]
            settings = run.with_counts(BASE, aa, paths, LOCAL_BATCHES, global_method=method)
            tag = f"{spec.name}_{method}_{aa}"
            stats, image, _ = run.run_job(run.base_job(spec, args, "vpl", settings=settings), workdir, tag)
            values, _ = metrics.evaluate(image, ref_image)
            info = stats["core_info"]
            entry = {"method": method, "date": args.started, "aa_samples": aa, "paths": paths,
                     "vpls": info["vpls_total"],
                     "seconds": stats["render_seconds"],
                     "cpu_seconds": stats["cpu_seconds"], "peak_rss_mb": stats["peak_rss_mb"],
                     "stage_seconds": info["stage_seconds"], **values}
            out["runs"].append(entry)
            run.log(f"  {method:26s} {aa:3d} AA {paths:8d} paths {entry['vpls']:9d} VPLs  {entry['seconds']:7.2f} s  "
                    f"rel-MSE {entry['rel_mse']:.5f}  FLIP {entry['flip']:.4f}")
    out["runs"].sort(key=lambda r: (METHODS.index(r["method"]), r["aa_samples"]))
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
             f"outside). *ALL / best cut*: ALL's rel-MSE over the lowest of the lightcut methods' (target >= "
             f"{TARGET:g}). Rendered on: " + "; ".join(
                 f"{m} {', '.join(sorted({r.get('date', '?') for s in results for r in s['runs'] if r['method'] == m}))}"
                 for m in METHODS) + ".", ""]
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
            lines.append(f"| {float(t):g} | " + " | ".join(fmt(row.get(m)) for m in METHODS) + f" | {fmt(row['ratio'])} |")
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
    parser.add_argument("--methods", default=",".join(METHODS),
                        help="comma-separated methods to render; the others' renders are kept from the last results")
    args = parser.parse_args()
    args.methods = [m.strip().upper() for m in args.methods.split(",") if m.strip()]
    unknown = [m for m in args.methods if m not in METHODS]
    if unknown:
        parser.error(f"unknown method {', '.join(unknown)} (known: {', '.join(METHODS)})")
    args.bounces, args.threads = 4, 2
    args.ladder = QUICK_LADDER if args.quick else AA_LADDER
    texts = args.scenes or scenes.DEFAULT_SCENES
    specs = [scenes.resolve(scenes.parse_spec(t).scaled(args.scale)) for t in texts]
    started = datetime.datetime.now()
    args.started = f"{started:%Y-%m-%dT%H:%M}"
    last = OUT / "methods.json"
    previous = json.loads(last.read_text()) if last.exists() else []
    kept = {scene["name"]: scene["runs"] for scene in previous}
    results = []
    for spec in specs:
        run.log(f"scene {spec.name} {spec.width}x{spec.height}")
        results.append(bench_scene(spec, args, args.work / spec.name, kept.get(spec.name, [])))
        if not args.quick:
            # The scenes still to render keep their last results meanwhile.
            done = {scene["name"] for scene in results}
            write(results + [scene for scene in previous if scene["name"] not in done], args, started)


if __name__ == "__main__":
    main()
