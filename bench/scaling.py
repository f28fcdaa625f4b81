"""Throughput and scaling of our engine on the Cornell box (Original):

- wall time vs resolution (64^2 .. 1024^2) at a fixed VPL count,
- wall time vs VPL count (100 .. 100,000 light paths, i.e. `num_vpls`; each leaves up to
  max_bounces VPLs) at 64^2,
- pixel-VPL connections and rays per second from the VPL sweep (the VPL and ray counts
  come from the core's info dict, see job.py), next to the raw Embree shadow-ray rate
  that bench/gather_throughput.py measures (run as its own subprocess, output kept as is).

Every render is a fresh subprocess (bench/job.py) with the suite's settings except the
swept one. Standalone: `.venv/bin/python bench/scaling.py [--quick]` prints JSON.
"""
import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent
sys.path[:0] = [str(REPO), str(REPO / "tests"), str(BENCH)]

import scenes  # noqa: E402
from run import OURS_BASE  # noqa: E402

SCENE = scenes.parse_spec(scenes.CORNELL[0])
FULL = {"resolutions": (64, 128, 256, 512, 1024), "resolution_vpls": 256,
        "vpl_counts": (100, 300, 1000, 3000, 10000, 30000, 100000), "vpl_resolution": 64}
QUICK = {"resolutions": (64, 128, 256), "resolution_vpls": 256,
         "vpl_counts": (100, 300, 1000, 3000), "vpl_resolution": 64}
# The suite's clamp and local VPLs (run.OURS_BASE) at one camera sample and one light
# sample, with light tracing: its VPL count follows the light paths without a pilot.
SWEEP_SETTINGS = {"distribution": "LIGHT_TRACING", "clamp": OURS_BASE["clamp"], "use_local": True,
                  "local_per_pixel": 1, "local_tile_size": 16, "vpl_passes": 1, "seed": 7, "aa_samples": 1,
                  "direct_samples": 1}
GATHER_THROUGHPUT = BENCH / "gather_throughput.py"


def _render(run_job, workdir, tag, size, vpls, threads, bounces):
    job = dict(scene=str(SCENE.path), width=size, height=size, engine="vpl", bounces=bounces, threads=threads,
               settings=dict(SWEEP_SETTINGS, num_vpls=vpls))
    stats, _, _ = run_job(job, workdir, tag)
    info = stats["core_info"]
    return {"size": size, "pixels": size * size, "num_vpls": vpls, "vpls": info.get("vpls_total"),
            "rays": info.get("rays"), "seconds": stats["render_seconds"],
            "peak_rss_mb": stats["peak_rss_mb"], "render_rss_mb": stats["peak_rss_mb"] - stats["rss_before_mb"]}


def gather_throughput(quick):
    """Run bench/gather_throughput.py and keep what it prints (its markdown table and
    memory line), or the error that stopped it."""
    command = [str(REPO / ".venv" / "bin" / "python"), str(GATHER_THROUGHPUT)] + (["--quick"] if quick else [])
    proc = subprocess.run(command, cwd=REPO, capture_output=True, text=True)
    if proc.returncode != 0:
        return {"error": f"exit {proc.returncode}: {proc.stderr.strip().splitlines()[-1:] or ''}"}
    return {"text": proc.stdout.strip()}


def run(quick, threads, bounces, workdir, run_job):
    plan = QUICK if quick else FULL
    print(f"scaling ({'quick' if quick else 'full'})", flush=True)
    resolution = [_render(run_job, workdir, f"res{size}", size, plan["resolution_vpls"], threads, bounces)
                  for size in plan["resolutions"]]
    vpls = [_render(run_job, workdir, f"vpls{n}", plan["vpl_resolution"], n, threads, bounces)
            for n in plan["vpl_counts"]]
    for row in resolution + vpls:
        print(f"  {row['size']}^2  {row['num_vpls']:6d} light paths ({row['vpls']} VPLs)  {row['seconds']:7.2f} s", flush=True)
    # Marginal rates over the two largest VPL counts: fixed costs (export, BVH, direct, local)
    # cancel, leaving the cost of pixel-VPL connections (shading + one shadow ray each).
    a, b = vpls[-2], vpls[-1]
    seconds = max(b["seconds"] - a["seconds"], 1e-9)
    marginal = (b["vpls"] - a["vpls"]) * b["pixels"] * SWEEP_SETTINGS["aa_samples"] / seconds
    marginal_rays = (b["rays"] - a["rays"]) / seconds
    fit = lambda rows, key: float(np.polyfit(np.log([r[key] for r in rows]), np.log([r["seconds"] for r in rows]), 1)[0])
    return {"scene": SCENE.name, "settings": SWEEP_SETTINGS, "plan": plan, "resolution": resolution, "vpls": vpls,
            "connections_per_second": marginal, "rays_per_second": marginal_rays,
            "loglog_slope_resolution": fit(resolution, "pixels"), "loglog_slope_vpls": fit(vpls, "num_vpls"),
            "gather_throughput": gather_throughput(quick)}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="scaling measurements of our engine")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--bounces", type=int, default=4)
    parser.add_argument("--work", type=Path, default=BENCH / "work" / "scaling")
    args = parser.parse_args()
    from run import run_job
    print(json.dumps(run(args.quick, args.threads, args.bounces, args.work, run_job), indent=1))
