"""Throughput of the global gather against the raw Embree occlusion rate on the same rays.

    .venv/bin/python bench/gather_throughput.py [--quick]

For a Cornell box built here (no bpy): trace VPLs, shoot a G-buffer, run the gather with a
recording accel, then replay exactly the recorded shadow-ray batches through the same
`accel.occluded` and time them alone. The ratio gather rays/s : raw rays/s says how close
the NumPy shading around the shadow rays comes to the Embree floor (target >= 70%).
Measured for pure Lambert materials and for Lambert + GGX (the GGX factors of both ends
evaluated on the visible pairs), on 1 and 2 threads.

Then the peak memory of a 1920x1080 G-buffer with 10,000 VPLs: the real gather is run and
cancelled after a few blocks. Its memory does not grow with the number of blocks done
(the accumulators are allocated up front, blocks in flight are bounded), so the peak of
the partial run is the peak of the full run; the full run's time is extrapolated from
the measured pair rate.
"""
import argparse
import json
from pathlib import Path
import resource
import subprocess
import sys
import time
import tracemalloc

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from vpl_engine.settings import Settings  # noqa: E402
from vpl_engine.scene import Scene, Materials, Lights, Camera  # noqa: E402
from vpl_engine.accel import Accel  # noqa: E402
from vpl_engine.camera import primary_rays  # noqa: E402
from vpl_engine.distribute import make_vpls  # noqa: E402
from vpl_engine.gather import Connections, gather  # noqa: E402
from vpl_engine.lights import LightSampler  # noqa: E402
from vpl_engine.surface import SurfacePoints, interaction, take_hits  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "gather_throughput.md"
# Rays per raw accel call in the replay: its best rate (measured 64k-1M rays about
# equal, 4M rays 8% slower on 1 thread, 16k 25% slower on 2).
REPLAY_RAYS = 1 << 18
REPEATS = 5


def quad(corner, edge_u, edge_v):
    c = np.asarray(corner, float)
    u, v = np.asarray(edge_u, float), np.asarray(edge_v, float)
    return np.array([c, c + u, c + u + v, c + v]), np.array([[0, 1, 2], [0, 2, 3]])


def box(lo, hi, angle):
    """Axis-aligned box rotated about its vertical axis: 6 outward quads."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    faces = [quad((x0, y0, z0), (0, y1 - y0, 0), (x1 - x0, 0, 0)),      # bottom
             quad((x0, y0, z1), (x1 - x0, 0, 0), (0, y1 - y0, 0)),      # top
             quad((x0, y0, z0), (x1 - x0, 0, 0), (0, 0, z1 - z0)),      # front
             quad((x0, y1, z0), (0, 0, z1 - z0), (x1 - x0, 0, 0)),      # back
             quad((x0, y0, z0), (0, 0, z1 - z0), (0, y1 - y0, 0)),      # left
             quad((x1, y0, z0), (0, y1 - y0, 0), (0, 0, z1 - z0))]      # right
    centre = 0.5 * (lo + hi)
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return [((v - centre) @ rot.T + centre, t) for v, t in faces]


def perspective(fov_y, aspect, near, far):
    f = 1.0 / np.tan(fov_y / 2)
    return np.array([[f / aspect, 0, 0, 0], [0, f, 0, 0],
                     [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)], [0, 0, -1, 0]])


def cornell_box(width, height, glossy):
    """The classic box (5.5 m, z up) with two blocks and a ceiling light, camera at the
    open front. glossy=False: pure Lambert; True: Lambert + GGX (f0 0.04, roughness 0.4)."""
    size = 5.5
    parts = [(quad((0, 0, 0), (0, size, 0), (size, 0, 0)), 0),                 # floor
             (quad((0, 0, size), (size, 0, 0), (0, size, 0)), 0),              # ceiling
             (quad((0, size, 0), (0, 0, size), (size, 0, 0)), 0),              # back
             (quad((0, 0, 0), (0, 0, size), (0, size, 0)), 1),                 # left, red
             (quad((size, 0, 0), (0, size, 0), (0, 0, size)), 2),              # right, green
             (quad((2.1, 2.1, size - 1e-3), (1.3, 0, 0), (0, 1.05, 0)), 3)]   # light, facing down
    parts += [(f, 0) for f in box((1.0, 0.8, 0), (2.65, 2.45, 1.65), -0.29)]
    parts += [(f, 0) for f in box((3.0, 2.6, 0), (4.65, 4.25, 3.3), 0.29)]
    vertices, triangles, material = [], [], []
    for (v, t), m in parts:
        triangles.append(t + sum(len(x) for x in vertices))
        vertices.append(v)
        material += [m] * len(t)
    spec = dict(specular_tint=(1, 1, 1), specular_f0=(0.04,) * 3, roughness=0.4) if glossy else \
        dict(specular_tint=(0, 0, 0))
    materials = Materials.build([dict(name="white", diffuse=(0.73, 0.73, 0.73), **spec),
                                 dict(name="red", diffuse=(0.63, 0.065, 0.05), **spec),
                                 dict(name="green", diffuse=(0.14, 0.45, 0.09), **spec),
                                 dict(name="light", diffuse=(0.78, 0.78, 0.78), emission=(17, 12, 4),
                                      specular_tint=(0, 0, 0))])
    # Camera x = world x, camera y = world z (up), looking down camera -z = world +y.
    world_from_camera = np.array([[1, 0, 0, size / 2], [0, 0, -1, -4.0], [0, 1, 0, size / 2], [0, 0, 0, 1]])
    camera = Camera(world_from_camera, perspective(np.radians(37), width / height, 0.1, 100), width, height)
    return Scene(np.concatenate(vertices), np.concatenate(triangles), materials, Lights(), camera,
                 triangle_material=np.array(material))


def gbuffer(scene, accel, rows_per_chunk=64):
    """Primary hits at the pixel centres, traced in row chunks as the pipeline does (the
    surface temporaries of a whole 1080p frame at once would dominate the memory peak)."""
    cam = scene.camera
    parts = []
    for y0 in range(0, cam.height, rows_per_chunk):
        ys, xs = np.mgrid[y0:min(y0 + rows_per_chunk, cam.height), 0:cam.width]
        origins, directions = primary_rays(cam, xs.ravel() + 0.5, ys.ravel() + 0.5)
        hits = accel.intersect(origins, directions)
        hit = hits.hit
        parts.append(interaction(scene, take_hits(hits, hit), origins[hit], directions[hit],
                                 pixel=y0 * cam.width + np.flatnonzero(hit)))
    return SurfacePoints.concatenate(parts)


class RecordingAccel:
    """Forwards the gather's occlusion queries to an Accel and keeps the batches for the
    replay (the gather calls it from its worker threads; list.append is atomic)."""
    def __init__(self, accel):
        self.accel = accel
        self.threads, self.num_triangles, self.rays_traced = accel.threads, accel.num_triangles, 0
        self.batches = []

    def occluded_flags(self, origins, directions, lengths):
        self.batches.append((np.array(origins), np.array(directions), np.array(lengths)))
        return self.accel.occluded_flags(origins, directions, lengths)


def throughput(glossy, threads, width, height, num_vpls, repeats):
    scene = cornell_box(width, height, glossy)
    settings = Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", num_vpls=num_vpls, vpl_passes=1, max_bounces=4, clamp=0.1, threads=threads)
    with Accel(scene.vertices, scene.triangles, threads) as accel:
        vpls = make_vpls(scene, accel, LightSampler(scene), settings, 0)
        points = gbuffer(scene, accel)
        recorder = RecordingAccel(accel)
        connections = Connections.of(settings, scene.radius, 0)
        gather(recorder, vpls, points, connections, scene.radius, 0)      # warm-up, records the rays
        batches = recorder.batches
        # The raw rate at its best: the same rays in big batches, which accel.py splits
        # over its threads.
        columns = [np.concatenate(column) for column in zip(*batches)]
        replay = [[column[a:a + REPLAY_RAYS] for column in columns] for a in range(0, len(columns[0]), REPLAY_RAYS)]
        times = {name: [] for name in ("gather", "raw", "gather_cpu", "raw_cpu")}

        def timed(name, work):
            start, start_cpu = time.perf_counter(), time.process_time()
            work()
            times[name].append(time.perf_counter() - start)
            times[name + "_cpu"].append(time.process_time() - start_cpu)
        # Gather and raw alternate, so each repeat's ratio sees the same machine load.
        for _ in range(repeats):
            stats = {}
            timed("gather", lambda: gather(accel, vpls, points, connections, scene.radius, 0, stats=stats))
            timed("raw", lambda: [accel.occluded(origins, directions, 0.0, lengths)
                                  for origins, directions, lengths in replay])
    rays = sum(len(b[0]) for b in batches)
    assert rays == stats["shadow_rays"]
    t = {name: np.array(value) for name, value in times.items()}
    gather_s, raw_s = np.median(t["gather"]), np.median(t["raw"])
    return dict(materials="Lambert + GGX" if glossy else "Lambert", threads=threads, points=len(points),
                vpls=len(vpls), pairs=stats["pairs"], rays=rays, pairs_per_s=stats["pairs"] / gather_s,
                gather_rays_per_s=rays / gather_s, raw_rays_per_s=rays / raw_s,
                ratio=np.median(t["raw"] / t["gather"]), cpu_ratio=np.median(t["raw_cpu"] / t["gather_cpu"]))


def peak_rss_mb():
    """This process's peak resident set. Linux keeps ru_maxrss across exec (a child would
    report its parent's peak), so read the per-process high-water mark where there is one."""
    try:
        with open("/proc/self/status") as status:
            return next(int(line.split()[1]) for line in status if line.startswith("VmHWM:")) / 1024
    except (OSError, StopIteration):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def peak_memory(num_vpls, max_blocks):
    """Run in a fresh process (--memory-child): peak Python-heap memory (tracemalloc,
    NumPy arrays included) of a 1920x1080 gather of `num_vpls` VPLs (Lambert + GGX)
    stopped after `max_blocks` blocks, and the peak RSS of the whole process (scene,
    G-buffer, VPLs, gather)."""
    scene = cornell_box(1920, 1080, glossy=True)
    settings = Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", num_vpls=num_vpls, vpl_passes=1, max_bounces=4, clamp=0.1, threads=2)
    with Accel(scene.vertices, scene.triangles, 2) as accel:
        vpls = make_vpls(scene, accel, LightSampler(scene), settings, 0)
        # Light paths leave fewer VPLs than paths: top up to num_vpls with more passes' sets.
        index = 1
        while len(vpls) < num_vpls:
            vpls = type(vpls).concatenate([vpls, make_vpls(scene, accel, LightSampler(scene), settings, index)])
            index += 1
        vpls = vpls.take(np.arange(num_vpls))
        points = gbuffer(scene, accel)
        polls = []

        def cancel():       # polled once before each block
            polls.append(1)
            return len(polls) > max_blocks
        tracemalloc.start()
        base, _ = tracemalloc.get_traced_memory()
        stats = {}
        gather(accel, vpls, points, Connections.of(settings, scene.radius, 0), scene.radius, 0, cancel=cancel, stats=stats)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    rss = peak_rss_mb()
    gbuffer_mb = sum(a.nbytes for a in (points.position, points.normal, points.geo_normal, points.wo,
                                        points.pixel, points.throughput, points.material)) / 2**20
    full_pairs = len(points) * num_vpls
    return dict(points=len(points), vpls=num_vpls, blocks=max_blocks, pairs=stats["pairs"],
                gather_peak_mb=(peak - base) / 2**20, rss_peak_mb=rss, gbuffer_mb=gbuffer_mb, full_pairs=full_pairs)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="small image, one repeat, no write-up")
    parser.add_argument("--memory-child", type=int, metavar="BLOCKS", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.memory_child:
        print(json.dumps(peak_memory(10_000, args.memory_child)))
        return
    width, height, num_vpls, repeats = (64, 48, 256, 1) if args.quick else (160, 120, 1024, REPEATS)
    rows = [throughput(glossy, threads, width, height, num_vpls, repeats)
            for glossy in (False, True) for threads in (1, 2)]
    lines = ["| materials | threads | points x VPLs | VPL-pixel pairs/s | gather shadow rays/s | raw accel rays/s "
             "| gather / raw (wall) | gather / raw (CPU time) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['materials']} | {r['threads']} | {r['points']} x {r['vpls']} | {r['pairs_per_s'] / 1e6:.2f} M "
                     f"| {r['gather_rays_per_s'] / 1e6:.2f} M | {r['raw_rays_per_s'] / 1e6:.2f} M | {100 * r['ratio']:.0f}% "
                     f"| {100 * r['cpu_ratio']:.0f}% |")
    table = "\n".join(lines)
    print(table)
    glossy_rate = max(r['pairs_per_s'] for r in rows if r['materials'] != 'Lambert')
    child = subprocess.run([sys.executable, __file__, "--memory-child", "6" if args.quick else "24"],
                           check=True, capture_output=True, text=True)
    mem = json.loads(child.stdout.strip().splitlines()[-1])
    mem["full_run_hours"] = mem["full_pairs"] / glossy_rate / 3600
    memory = (f"1920x1080 G-buffer ({mem['points']:,} points, {mem['gbuffer_mb']:.0f} MB of surface arrays) x "
              f"{mem['vpls']:,} VPLs: gather stopped after {mem['blocks']} blocks ({mem['pairs']:,} pairs). "
              f"Peak gather heap (tracemalloc, above the G-buffer) {mem['gather_peak_mb']:.0f} MB; "
              f"Peak RSS of that process {mem['rss_peak_mb']:.0f} MB (Python, NumPy, Embree, scene, G-buffer, VPLs, "
              f"gather). The gather allocates its accumulators up front and keeps at most one block per thread in "
              f"flight, so the peak does not grow with the blocks done. "
              f"A full run would take ~{mem['full_run_hours']:.1f} h at the Lambert + GGX pair rate above.")
    print(memory)
    if not args.quick:
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text(
            "# Gather throughput\n\n"
            "`bench/gather_throughput.py`: the global gather on a Cornell box (clamp 0.1, VPLs from light tracing, "
            "max bounces 4), against the same shadow rays replayed alone through `accel.occluded` in the same run "
            f"(in big batches, its best rate). Gather and replay alternate {REPEATS} times: rates from the median "
            "times, ratios the median of the per-repeat ratios. Machine: 2 cores shared with other jobs, so "
            "absolute rates are indicative.\n\n"
            + table + "\n\n## Memory\n\n" + memory + "\n")


if __name__ == "__main__":
    main()
