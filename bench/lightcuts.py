"""The global gather's methods against the VPL count: ALL (every VPL at every point),
TILED_STOCHASTIC_LIGHTCUTS, STOCHASTIC_LIGHTCUTS and LIGHTCUTS (vpl_engine/lightcuts.py).

    .venv/bin/python bench/lightcuts.py [--quick]

Core only, in this process, one thread: the Lambert Cornell box of
bench/gather_throughput.py, its G-buffer the primary hits at the pixel centres of a
small image, VPLs by light tracing (max_bounces 4, clamp 0.1).
1. CPU time of one gather of one VPL set (the VPL tree's build included) against the
   VPL count, then of a second gather with the tree kept, and their log-log slopes
   between ~10k VPLs and the largest set.
2. rel-MSE (bench/metrics.py) of each of those gathers against a converged ALL
   reference (independent VPL sets of the largest size, averaged), and at equal time: each method's rel-MSE interpolated log-log in its gather time. Stochastic
   lightcuts with cuts of 16, 32, 64 and 128 nodes, the tiled ones with 512 (tiles of
   128 and 16 points).
Writes bench/results/lightcuts.md and .json.
"""
import argparse
from dataclasses import replace
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent
sys.path[:0] = [str(REPO), str(BENCH)]

from gather_throughput import cornell_box, gbuffer  # noqa: E402
from metrics import rel_mse  # noqa: E402
from vpl_engine.accel import Accel  # noqa: E402
from vpl_engine.distribute import make_vpls  # noqa: E402
from vpl_engine.gather import Connections  # noqa: E402
from vpl_engine.lightcuts import pass_gather  # noqa: E402
from vpl_engine.lights import LightSampler  # noqa: E402
from vpl_engine.report import RenderReport  # noqa: E402
from vpl_engine.settings import Settings  # noqa: E402

RESULTS = BENCH / "results"
SETTINGS = Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", vpl_passes=1, max_bounces=4,
                    clamp=0.1, threads=1)
# (label, settings changes)
METHODS = (("ALL", dict(global_method="ALL")),
           # Tiles of 128 points (the default) are a sixth of this small image; of 16, as
           # much of it as 128 points are of bench/methods.py's 80x80 renders.
           ("TILED_STOCHASTIC_LIGHTCUTS/512", dict(global_method="TILED_STOCHASTIC_LIGHTCUTS", tile_cut=512)),
           ("TILED_STOCHASTIC_LIGHTCUTS/512/16 points",
            dict(global_method="TILED_STOCHASTIC_LIGHTCUTS", tile_cut=512, tile_points=16)),
           ("STOCHASTIC_LIGHTCUTS/16", dict(global_method="STOCHASTIC_LIGHTCUTS", stochastic_cut=16)),
           ("STOCHASTIC_LIGHTCUTS/32", dict(global_method="STOCHASTIC_LIGHTCUTS", stochastic_cut=32)),
           ("STOCHASTIC_LIGHTCUTS/64", dict(global_method="STOCHASTIC_LIGHTCUTS", stochastic_cut=64)),
           ("STOCHASTIC_LIGHTCUTS/128", dict(global_method="STOCHASTIC_LIGHTCUTS", stochastic_cut=128)),
           ("LIGHTCUTS", dict(global_method="LIGHTCUTS")))
# 1k to 1M VPLs (~2.2 VPLs per light path).
FULL = dict(size=(32, 24), paths=(500, 1500, 5000, 15000, 50000, 150000, 450000), reference_sets=8)
QUICK = dict(size=(16, 12), paths=(500, 1500, 5000), reference_sets=2)


def _image(radiance, points, pixels):
    out = np.zeros((pixels, 3))
    for c in range(3):
        out[:, c] = np.bincount(points.pixel, weights=radiance[:, c], minlength=pixels)
    return out


def _slope(x, y):
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def at_time(times, errors, t):
    """rel-MSE interpolated log-log at time t, None outside the measured times."""
    order = np.argsort(times)
    lt, le = np.log(np.asarray(times)[order]), np.log(np.asarray(errors)[order])
    if not lt[0] <= np.log(t) <= lt[-1]:
        return None
    return float(np.exp(np.interp(np.log(t), lt, le)))


def run(config):
    width, height = config["size"]
    pixels = width * height
    scene = cornell_box(width, height, glossy=False)
    out = {"size": [width, height], "threads": 1, "runs": [], "machine": platform.machine(),
           "date": time.strftime("%Y-%m-%dT%H:%M:%S")}
    with Accel(scene.vertices, scene.triangles, 1) as accel:
        lights = LightSampler(scene)
        points = gbuffer(scene, accel)
        connections = Connections.of(SETTINGS, scene.radius, 0)
        # Reference: independent sets (another seed, other pass indices), every VPL.
        reference = np.zeros((pixels, 3))
        paths = config["paths"][-1]
        start = time.perf_counter()
        for k in range(config["reference_sets"]):
            vpls = make_vpls(scene, accel, lights, replace(SETTINGS, num_vpls=paths, seed=1), 100 + k)
            reference += _image(pass_gather(SETTINGS, vpls, 0)(accel, vpls, points, connections, scene.radius, 0)
                                .astype(np.float64), points, pixels)
        reference /= config["reference_sets"]
        out["reference"] = {"sets": config["reference_sets"], "paths_per_set": paths,
                            "seconds": time.perf_counter() - start}
        for paths in config["paths"]:
            vpls = make_vpls(scene, accel, lights, replace(SETTINGS, num_vpls=paths), 0)
            for label, changes in METHODS:
                settings = replace(SETTINGS, **changes)
                report = RenderReport(None)
                # CPU time of this process (one thread): other jobs on a shared machine
                # stretch wall times by tens of percent (bench/results/README.md).
                start, wall = time.process_time(), time.perf_counter()
                gather = pass_gather(settings, vpls, 0, report)
                radiance = gather(accel, vpls, points, connections, scene.radius, 0)
                seconds, wall = time.process_time() - start, time.perf_counter() - wall
                # Again with what the pass keeps (the VPL tree): the cost of each further
                # G-buffer chunk or AA sample of the pass.
                start = time.process_time()
                gather(accel, vpls, points, connections, scene.radius, 0)
                again = time.process_time() - start
                image = _image(radiance.astype(np.float64), points, pixels)
                out["runs"].append({"method": label, "paths": paths, "vpls": len(vpls), "seconds": seconds,
                                    "wall_seconds": wall, "seconds_again": again, "rel_mse": rel_mse(image, reference),
                                    "cut": report.cut_nodes / report.cut_points if report.cut_points else None})
                print(label, len(vpls), f"{seconds:.2f} s, again {again:.2f} s", report.cut_summary(), flush=True)
    return out


def summarise(out):
    runs = out["runs"]
    methods = [label for label, _ in METHODS]
    largest = max(r["vpls"] for r in runs)
    slopes, slopes_again = {}, {}
    for m in methods:
        rs = [r for r in runs if r["method"] == m and r["vpls"] >= 0.5 * 10_000]
        enough = len(rs) >= 2
        slopes[m] = _slope([r["vpls"] for r in rs], [r["seconds"] for r in rs]) if enough else None
        slopes_again[m] = _slope([r["vpls"] for r in rs], [r["seconds_again"] for r in rs]) if enough else None
    out["slopes"], out["slopes_again"] = slopes, slopes_again
    times = [0.1, 0.2, 0.5, 1.0, 1.5, 2.0, 5.0, 10.0, 20.0, 50.0]
    out["equal_time"] = {f"{t:g}": {m: at_time([r["seconds"] for r in runs if r["method"] == m],
                                                [r["rel_mse"] for r in runs if r["method"] == m], t)
                                    for m in methods} for t in times}
    lines = ["# Global gather methods against the VPL count", "",
             f"`.venv/bin/python bench/lightcuts.py` on {out['date']} ({out['machine']}, shared machine: timings can be "
             f"off by tens of percent): the Lambert Cornell box (bench/gather_throughput.py) at "
             f"{out['size'][0]}x{out['size'][1]} (one G-buffer point per pixel centre), light-traced VPLs "
             f"(max_bounces 4, clamp 0.1), one thread. Time: CPU seconds of one gather of one VPL set (the VPL "
             f"tree's build included; wall times in the JSON). rel-MSE against ALL over {out['reference']['sets']} independent sets of "
             f"{out['reference']['paths_per_set']} light paths (VPL noise included: each run gathers one set).", "",
             "## Time against the VPL count", "",
             "Per cell: the first gather of the set (the VPL tree built) / a second one (the tree kept, as for "
             "the pass's further chunks and AA samples), mean cut size.", "",
             "| method | " + " | ".join(f"{v:,} VPLs" for v in sorted({r['vpls'] for r in runs}))
             + " | slope (>= 10k), first / again |",
             "|---|" + "---|" * (len({r['vpls'] for r in runs}) + 1)]

    def number(x):
        return "n/a" if x is None else f"{x:.2f}"
    for m in methods:
        rs = sorted((r for r in runs if r["method"] == m), key=lambda r: r["vpls"])
        cells = [f"{r['seconds']:.2f} / {r['seconds_again']:.2f} s" + (f" ({r['cut']:.0f} nodes)" if r["cut"] else "")
                 for r in rs]
        lines.append(f"| {m} | " + " | ".join(cells) + f" | {number(slopes[m])} / {number(slopes_again[m])} |")
    lines += ["", f"Log-log slope of time over VPLs between ~10k and {largest:,} VPLs (target <= 0.3 for the lightcut "
                  "methods, ~1 for ALL).", "", "## rel-MSE against the reference", "",
              "| method | " + " | ".join(f"{v:,} VPLs" for v in sorted({r['vpls'] for r in runs})) + " |",
              "|---|" + "---|" * len({r['vpls'] for r in runs})]
    for m in methods:
        rs = sorted((r for r in runs if r["method"] == m), key=lambda r: r["vpls"])
        lines.append(f"| {m} | " + " | ".join(f"{r['rel_mse']:.3g}" for r in rs) + " |")
    lines += ["", "## rel-MSE at equal gather time (interpolated log-log; '-' outside a method's measured times)", "",
              "| seconds | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    for t, row in out["equal_time"].items():
        lines.append(f"| {t} | " + " | ".join("-" if row[m] is None else f"{row[m]:.3g}" for m in methods) + " |")
    return "\n".join(lines) + "\n"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (a smoke run; results not written)")
    args = parser.parse_args()
    out = run(QUICK if args.quick else FULL)
    text = summarise(out)
    print(text)
    if not args.quick:
        (RESULTS / "lightcuts.json").write_text(json.dumps(out, indent=1) + "\n")
        (RESULTS / "lightcuts.md").write_text(text)


if __name__ == "__main__":
    main()
