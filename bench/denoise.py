"""Which denoiser route suits VPL noise: one render per scene and budget, every route
applied to its passes afterwards, all measured against the cached Cycles reference.

    .venv/bin/python bench/denoise.py [SCENE@WxH ...] [--limits 3 10] [--scale 0.5] [--out DIR]

Ours renders with its defaults and a time limit (automatic samples, noise threshold 0 so
the limit ends it), the Denoising Data
passes on; the routes (vpl_engine.denoise's building blocks):
- noisy: Combined as rendered;
- oidn: OpenImageDenoise on Combined, albedo + normal guides prefiltered (Cycles' Accurate);
- atrous_indirect: the a-trous filter on demodulated Global + Local, Direct as rendered;
- atrous: the a-trous filter on demodulated Global + Local and on demodulated Direct;
- atrous_then_oidn: OIDN on Direct + the a-trous-filtered Global + Local;
- atrous_global_then_oidn: OIDN on Direct + Local + the a-trous-filtered Global;
- oidn_split: OIDN on Direct and on Global + Local separately, summed.
--reuse takes the renders of an earlier run (its --work EXRs) instead of rendering.
--interleave-size N renders with interleave_size=N (the engine's default without Denoise
is 1; Denoise takes 4: docs/ALGORITHMS.md 23).
Writes denoise.json and denoise.md to --out (bench/results/), denoise_interleave<N>.*
with --interleave-size.
"""
import argparse
import json
import sys
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent
sys.path[:0] = [str(REPO), str(REPO / "tests"), str(BENCH)]

import metrics  # noqa: E402
import scenes  # noqa: E402
from run import base_job, reference, run_job  # noqa: E402
from vpl_engine import denoise, oidn  # noqa: E402
from vpl_engine.passes import COMBINED, DENOISING_ALBEDO, DENOISING_DEPTH, DENOISING_NORMAL, DIRECT, GLOBAL, LOCAL  # noqa: E402

DEFAULT_SCENES = [scenes.CORNELL[0], scenes.CORNELL[1]]
OIDN_LIBRARY = oidn.find_library([str(REPO / ".venv/lib/python3.11/site-packages/bpy/lib")])


def routes(passes, threads):
    """({route: RGB image} of one render's passes, {route: seconds its filters took})."""
    albedo, normal = passes[DENOISING_ALBEDO], passes[DENOISING_NORMAL]
    depth = passes[DENOISING_DEPTH][..., 0]
    direct, local = passes[DIRECT][..., :3], passes[LOCAL][..., :3]
    indirect = passes[GLOBAL][..., :3] + local

    def run_oidn(image):
        return oidn.denoise(image, albedo, normal, OIDN_LIBRARY, threads)

    def atrous(image):
        return denoise.demodulated_atrous(image, albedo, normal, depth)
    out = {"noisy": passes[COMBINED][..., :3]}
    timed = {
        "oidn": lambda: run_oidn(passes[COMBINED]),
        "atrous_indirect": lambda: atrous(indirect) + direct,
        "atrous": lambda: atrous(indirect) + atrous(direct),
        "atrous_then_oidn": lambda: run_oidn(direct + atrous(indirect)),
        "atrous_global_then_oidn": lambda: run_oidn(direct + local + atrous(passes[GLOBAL][..., :3])),
        "oidn_split": lambda: run_oidn(direct) + run_oidn(indirect),
    }
    seconds = {}
    for name, make in timed.items():
        start = time.perf_counter()
        out[name] = make()
        seconds[name] = time.perf_counter() - start
    return out, seconds


def main(argv=None):
    from blender_util import read_exr

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenes", nargs="*")
    parser.add_argument("--limits", type=float, nargs="+", default=[3.0, 10.0], help="our time limits [s]")
    parser.add_argument("--scale", type=float, default=0.5)
    parser.add_argument("--ref-spp", type=int, default=1024)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--bounces", type=int, default=4)
    parser.add_argument("--out", type=Path, default=BENCH / "results")
    parser.add_argument("--work", type=Path, default=BENCH / "work" / "denoise")
    parser.add_argument("--reuse", action="store_true", help="filter the EXRs of an earlier run in --work")
    parser.add_argument("--interleave-size", type=int, help="render with this interleave_size")
    args = parser.parse_args(argv)
    name = "denoise" if args.interleave_size is None else f"denoise_interleave{args.interleave_size}"
    interleave = {} if args.interleave_size is None else {"interleave_size": args.interleave_size}
    specs = [scenes.resolve(scenes.parse_spec(text).scaled(args.scale)) for text in args.scenes or DEFAULT_SCENES]
    results = []
    for spec in specs:
        workdir = args.work / name / spec.name
        ref_image, ref_meta, _ = reference(spec, args, workdir)
        for limit in args.limits:
            tag = f"{spec.name}_{limit:g}s"
            if args.reuse:
                exr = workdir / f"{tag}.exr"
                stats = json.loads(exr.with_suffix(".json").read_text())
            else:
                job = base_job(spec, args, "vpl", settings={"time_limit": limit, "noise_threshold": 0.0, **interleave},
                               denoising_data=True)
                stats, _, exr = run_job(job, workdir, tag)
            passes = {name.rpartition(".")[2]: image for name, image in read_exr(exr).items()}
            images, seconds = routes(passes, args.threads)
            for route, image in images.items():
                values, _ = metrics.evaluate(image, ref_image)
                results.append(dict(scene=spec.name, width=spec.width, height=spec.height, limit=limit,
                                    render_seconds=stats["render_seconds"], route=route,
                                    denoise_seconds=seconds.get(route, 0.0), **values))
                print(f"{spec.name} {limit:g}s {route:18s} relMSE {values['rel_mse']:.5f} FLIP {values['flip']:.4f}",
                      flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{name}.json").write_text(json.dumps(results, indent=1))
    lines = ["# Denoiser routes on our passes", "",
             f"`{' '.join(['.venv/bin/python bench/denoise.py'] + (argv or sys.argv[1:]))}`: ours with its defaults and "
             f"a time limit (noise threshold 0){', interleave_size ' + str(args.interleave_size) if interleave else ''}, "
             "Denoising Data on; every route applied to the same render, against a "
             f"{args.ref_spp} spp Cycles reference (box filter, {args.bounces} bounces, {args.threads} threads).", "",
             "| scene | limit [s] | route | rel-MSE | FLIP | denoise [s] |", "|---|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r['scene']} {r['width']}x{r['height']} | {r['limit']:g} | {r['route']} | {r['rel_mse']:.5f} "
                     f"| {r['flip']:.4f} | {r['denoise_seconds']:.2f} |")
    (args.out / f"{name}.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
