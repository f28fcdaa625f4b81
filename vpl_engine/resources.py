"""Memory needed by a render, estimated before it starts (part of the render's Plan, plan.py).

Some parts cannot be chunked: the geometry and its Embree BVH, the per-pixel image
buffers, one VPL pass's light-path wavefront and VPL sets (the set being made and the
last one, kept in `info`; with local VPLs every pass's set), the gather's blocks in
flight. What is left of settings.memory_budget_mb is the working budget of
the parts that adapt: camera-ray chunks (at least MIN_CAMERA_CHUNK rays) and the
G-buffer cache (dropped, and recomputed per pass, when it does not fit). A render whose
fixed parts and smallest chunk exceed the budget, or the memory the machine has free,
fails up front with a ResourceError saying what to lower.

The per-item sizes were measured with tracemalloc (NumPy) and RSS (Embree) on the test
scenes, rounded up.
"""
from dataclasses import dataclass, field

import numpy as np

from .scene import SceneError
from .distribute.light_tracing import MAX_CONTINUATION, MAX_PATHS_PER_BATCH, paths_in_set
from .gather import gather_bytes
from .light_passes import FILM_BYTES_PER_PIXEL as LIGHT_FILM_BYTES_PER_PIXEL

# Scene arrays (~130 B), Embree BVH and its copies (~120 B), construction temporaries.
BYTES_PER_TRIANGLE = 384
BYTES_PER_VERTEX = 32
# Core sums and passes (float64 sums, float32 passes, temporaries) and Blender's result.
BYTES_PER_PIXEL = 512
# A VPL in a set (100 B) and its copy in the gather.
BYTES_PER_VPL = 256
# Light-path wavefront per path in flight: emission sample, hits, surface points, BSDF
# samples (Metropolis also keeps its chains' states and proposals).
BYTES_PER_LIGHT_PATH = {"LIGHT_TRACING": 1024, "REJECTION": 2048, "METROPOLIS": 6144}
# Working memory of one camera ray and one cached G-buffer point (as pipeline.py sizes them).
BYTES_PER_CAMERA_RAY = 4096
BYTES_PER_GBUFFER_POINT = 256
# The smallest camera-ray chunk the pipeline uses, and the largest.
MIN_CAMERA_CHUNK = 4096
MAX_CAMERA_CHUNK = 1 << 18
# Interpreter, NumPy and embreex themselves are outside the budget.
MB = 1 << 20


class ResourceError(SceneError):
    """The render cannot fit the memory budget; the message says what to lower."""


@dataclass
class Part:
    bytes: int
    what: str       # e.g. "1,000,000 light paths per VPL pass"
    remedy: str     # e.g. "lower num_vpls or raise vpl_passes"


@dataclass
class MemoryPlan:
    """`fixed` parts (name -> Part) and the working budget left for the adaptive ones."""
    budget: int
    fixed: dict = field(default_factory=dict)
    working: int = 0
    camera_chunk: int = MIN_CAMERA_CHUNK   # rays per chunk
    cache_gbuffer: bool = False
    adaptive_bytes: int = 0                # camera chunk + G-buffer cache (when kept)

    @property
    def fixed_bytes(self):
        return sum(p.bytes for p in self.fixed.values())

    @property
    def total(self):
        """Estimated peak bytes."""
        return self.fixed_bytes + self.adaptive_bytes


def vpls_per_path(scene, settings):
    """Expected VPLs one light path leaves, bounded by the scenes' brightest material:
    a walk continues with probability <= min(albedo, MAX_CONTINUATION)."""
    m = scene.materials
    albedo = float(np.max(np.maximum.reduce([m.diffuse.max(axis=1) * m.diffuse_scale,
                                             (m.specular_f0 * m.specular_tint).max(axis=1), m.transmission])))
    keep_going = min(max(albedo, 0.0), MAX_CONTINUATION)
    return float(sum(keep_going ** k for k in range(settings.max_bounces)))


def memory_plan(scene, settings, uses_global, uses_local, global_samples, kept_bytes=0, data_channels=0,
                light_passes=False):
    """The MemoryPlan of rendering `scene` with `settings`, with or without the global
    component and the local one (which keeps every pass's VPL set), caching the G-buffer
    of the first `global_samples` AA samples, with `kept_bytes` of VPL sets a session
    keeps from earlier renders, `data_channels` channels of data passes and, if
    `light_passes`, the light passes' film (light_passes.py); ResourceError if it cannot fit."""
    budget = settings.memory_budget_mb * MB
    x0, y0, x1, y1 = scene.camera.window
    pixels = (x1 - x0) * (y1 - y0)
    p = MemoryPlan(budget=budget)
    p.fixed["geometry"] = Part(len(scene.triangles) * BYTES_PER_TRIANGLE + len(scene.vertices) * BYTES_PER_VERTEX,
                               f"{len(scene.triangles):,} triangles", "simplify the scene")
    p.fixed["image"] = Part(pixels * BYTES_PER_PIXEL, f"{x1 - x0}x{y1 - y0} pixels",
                            "lower the resolution or render a border")
    if data_channels:
        # float64 sums and their float32 image.
        p.fixed["data passes"] = Part(pixels * data_channels * 12, f"{data_channels} data pass channels",
                                      "turn off data passes")
    if light_passes:
        p.fixed["light passes"] = Part(pixels * LIGHT_FILM_BYTES_PER_PIXEL, "the Diffuse / Glossy / Transmission passes",
                                       "turn off the Diffuse, Glossy and Transmission passes")
    if uses_global:
        paths = paths_in_set(settings.num_vpls, settings.vpl_passes, 0)
        in_flight = min(paths, MAX_PATHS_PER_BATCH) if settings.distribution != "METROPOLIS" else paths
        # The set being made and the last one; local VPLs connect to all sets (kept, and
        # concatenated once).
        kept_paths = 2 * (settings.num_vpls if uses_local else paths)
        vpls = kept_paths * vpls_per_path(scene, settings) * BYTES_PER_VPL
        p.fixed["vpls"] = Part(int(in_flight * BYTES_PER_LIGHT_PATH[settings.distribution] + vpls),
                               f"{settings.vpl_passes} VPL passes x {paths:,} light paths",
                               "lower num_vpls or raise vpl_passes")
        threads = settings.thread_count
        p.fixed["gather"] = Part(gather_bytes(settings.use_vsl, settings.memory_budget_mb, threads), f"{threads} threads",
                                 "use fewer threads")
    if kept_bytes:
        p.fixed["kept"] = Part(int(kept_bytes), "the VPL sets kept from earlier renders", "lower num_vpls")
    p.working = budget - p.fixed_bytes
    smallest = min(pixels, MIN_CAMERA_CHUNK) * BYTES_PER_CAMERA_RAY
    if p.working < smallest:
        raise ResourceError(_message(p, p.fixed_bytes + smallest, f"memory budget is {settings.memory_budget_mb} MB",
                                     "raise Memory Budget"))
    p.camera_chunk = int(np.clip(p.working // 4 // BYTES_PER_CAMERA_RAY, MIN_CAMERA_CHUNK, MAX_CAMERA_CHUNK))
    cache = pixels * global_samples * BYTES_PER_GBUFFER_POINT
    p.cache_gbuffer = "vpls" in p.fixed and cache <= p.working // 4
    p.adaptive_bytes = min(pixels, p.camera_chunk) * BYTES_PER_CAMERA_RAY + (cache if p.cache_gbuffer else 0)
    available = available_memory()
    if available is not None and p.total > available:
        raise ResourceError(_message(p, p.total, f"only {_size(available)} of memory is free",
                                     "close other programs"))
    return p


def _message(p, needed, limit, last_remedy):
    """'needs ~3.1 GB for 4 VPL passes x 1,000,000 light paths; memory budget is 2048 MB:
    lower num_vpls or raise vpl_passes, or raise Memory Budget' (the biggest part named)."""
    biggest = max(p.fixed.values(), key=lambda part: part.bytes)
    return f"needs ~{_size(needed)} for {biggest.what}; {limit}: {biggest.remedy}, or {last_remedy}"


def _size(n):
    return f"{n / (1 << 30):.1f} GB" if n >= 1 << 30 else f"{max(1, round(n / MB))} MB"


def available_memory():
    """Bytes the system can give this process now (Linux MemAvailable), None if unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None
