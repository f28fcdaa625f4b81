"""render(): camera paths, direct light, the global VPL component, the passes.

1. For every AA sample, primary rays (offsets drawn from the pixel filter, camera.py's
   film_offsets) follow delta bounces (mirror / smooth glass, up to max_specular_depth).
   Emission, lights and background seen along that chain go to VPL Direct (lights
   hidden from the camera are skipped by the primary rays only, as in Cycles). Every hit with a non-delta lobe
   becomes a G-buffer point (a surface with both kinds of lobes is shaded AND continued
   along its delta lobe) and gets next-event estimation with MIS (direct.py).
2. The global component: for each VPL pass, a VPL set (distribute.make_vpls) gathered
   at the G-buffer of every AA sample (gather.gather). The sets of all passes sum to the
   estimate (their powers are divided by the total number of light paths).
3. VPL Local is zero for now. Combined = Direct + Global + Local; alpha is 1 everywhere,
   as Blender's Combined with Film > Transparent off (there is no transparent film yet).

`info` gets: stage ("direct", "global", then "done" or "cancelled"), rays (traced so
far), vpl_set (the last VPLSet), vpls_total (VPLs in the sets made so far), vpls_done
(VPLs of the sets fully gathered), warnings (the scene's and the renderer's).

Randomness is keyed by full-frame pixel index (sampling.pixel_rng), so the image does
not depend on the window, the chunking or the thread count. Work is chunked by pixel so
the working set stays within settings.memory_budget_mb.
"""
import numpy as np

from . import bsdf
from . import sampling
from .accel import Accel
from .camera import camera_rays, film_offsets
from .direct import direct_lighting
from .lights import LightSampler
from .passes import PASSES, COMBINED, DIRECT, GLOBAL, LOCAL
from .settings import FIELDS
from .surface import SurfacePoints, interaction, ray_offset, spawn, take_hits

# Working memory of one camera ray in a chunk (rays, hits, G-buffer, shading temporaries).
BYTES_PER_CAMERA_RAY = 4096
# One cached G-buffer point (SurfacePoints fields), with margin for split paths.
BYTES_PER_GBUFFER_POINT = 256
# Camera paths at different delta depths of one pixel draw direct-light numbers from
# different streams: key = full-frame pixel * DEPTH_KEYS + depth.
DEPTH_KEYS = FIELDS["max_specular_depth"].maximum + 1


def render(scene, settings, progress=None, cancel=None, info=None):
    """Render the camera window -> {pass name: float32 (H, W, 4)} (see module doc)."""
    accel = Accel(scene.vertices, scene.triangles, settings.thread_count)
    try:
        return _Render(scene, settings, accel, progress, cancel, info).run()
    finally:
        accel.close()


def _accumulate(target, index, values):
    """target[index] += values, summed per index in array order (deterministic)."""
    for c in range(3):
        target[:, c] += np.bincount(index, weights=values[:, c], minlength=len(target))


class _Render:
    def __init__(self, scene, settings, accel, progress, cancel, info):
        self.scene = scene
        self.settings = settings
        self.accel = accel
        self.report = progress
        self.poll_cancel = cancel or (lambda: False)
        self.cancelled = False
        self.info = info if info is not None else {}
        self.lights = LightSampler(scene)
        self.eps = ray_offset(scene)
        camera = scene.camera
        self.x0, self.y0, x1, y1 = camera.window
        self.w, self.h = x1 - self.x0, y1 - self.y0
        num_pixels = self.w * self.h
        budget = settings.memory_budget_mb * (1 << 20)
        chunk = int(np.clip(budget // 4 // BYTES_PER_CAMERA_RAY, 4096, 1 << 18))
        self.chunks = [(a, min(a + chunk, num_pixels)) for a in range(0, num_pixels, chunk)]
        self.direct_sum = np.zeros((num_pixels, 3))
        self.direct_count = np.zeros(num_pixels)
        self.global_sum = np.zeros((num_pixels, 3))
        self.passes_done = 0
        self.warnings = list(scene.warnings)
        if not self.lights.has_emitters:
            self.warnings.append("the scene has no lights, emissive materials or world colour: the image is black")
        self.info.update(stage="direct", rays=0, vpls_total=0, vpls_done=0, vpl_set=None, warnings=self.warnings)
        self.use_global = settings.max_bounces > 0 and settings.num_vpls > 0
        self.units_total = len(self.chunks) * settings.aa_samples * (1 + (settings.vpl_passes if self.use_global else 0))
        self.units_done = 0

    def cancel(self):
        self.cancelled = self.cancelled or bool(self.poll_cancel())
        return self.cancelled

    # ------------------------------------------------------------------ camera paths
    def camera_paths(self, a, b, sample, with_direct):
        """Trace the camera paths of window pixels [a, b) for one AA sample -> (G-buffer,
        (b-a,3) direct radiance sum of these pixels or None)."""
        scene, settings, camera = self.scene, self.settings, self.scene.camera
        window_index = np.arange(a, b, dtype=np.int64)
        row, col = np.divmod(window_index, self.w)
        full = (self.y0 + row) * camera.width + (self.x0 + col)
        dx, dy = film_offsets(settings.seed, full, sample, settings.pixel_filter, settings.filter_width)
        origins, directions, tmax = camera_rays(camera, self.x0 + col + dx, self.y0 + row + dy)
        pixel, throughput = window_index, np.ones((b - a, 3))
        direct = np.zeros((b - a, 3)) if with_direct else None
        parts, keys = [], []
        for depth in range(settings.max_specular_depth + 1):
            hits = self.accel.intersect(origins, directions, 0.0, tmax)
            if with_direct:
                emitted = self.lights.emitted(origins, directions, hits, tmax, camera=depth == 0)
                _accumulate(direct, pixel - a, throughput * emitted)
            rows = np.flatnonzero(hits.hit)
            points = interaction(scene, take_hits(hits, rows), origins[rows], directions[rows], pixel[rows],
                                 throughput[rows])
            full = full[rows]
            shaded = ~bsdf.is_delta(points.params)
            parts.append(points.take(shaded))
            keys.append(full[shaded] * DEPTH_KEYS + depth)
            if depth == settings.max_specular_depth:
                break
            u = sampling.pixel_rng(settings.seed, sampling.STREAM_CAMERA, full, sample)(2 + depth)
            wi, weight, valid = bsdf.sample_delta(points.params, points.normal, points.wo, u)
            # Reflections must leave above the geometric surface, refractions below it.
            same_side = (np.sum(points.geo_normal * wi, axis=1) > 0) == (np.sum(points.normal * wi, axis=1) > 0)
            go = np.flatnonzero(valid & same_side & np.any(weight > 0, axis=1))
            if len(go) == 0:
                break
            origins = spawn(points.position[go], points.geo_normal[go], wi[go], self.eps)
            directions = wi[go]
            tmax = np.full(len(go), np.inf)
            pixel, full = points.pixel[go], full[go]
            throughput = points.throughput[go] * weight[go]
        gbuffer = SurfacePoints.concatenate(parts)
        if with_direct and len(gbuffer):
            draw = sampling.pixel_rng(settings.seed, sampling.STREAM_DIRECT, np.concatenate(keys), sample)
            radiance = direct_lighting(self.accel, self.lights, gbuffer, draw, settings.direct_samples, self.eps)
            _accumulate(direct, gbuffer.pixel - a, gbuffer.throughput * radiance)
        return gbuffer, direct

    # ------------------------------------------------------------------ stages
    def run(self):
        settings = self.settings
        aa = settings.aa_samples
        cache_bytes = self.w * self.h * aa * BYTES_PER_GBUFFER_POINT
        cache = {} if self.use_global and cache_bytes <= settings.memory_budget_mb * (1 << 20) // 4 else None
        for s in range(aa):
            for c, (a, b) in enumerate(self.chunks):
                if self.cancel():
                    return self.finish()
                gbuffer, direct = self.camera_paths(a, b, s, with_direct=True)
                self.direct_sum[a:b] += direct
                self.direct_count[a:b] += 1
                if cache is not None:
                    cache[s, c] = gbuffer
                self.step(f"Direct light, sample {s + 1}/{aa}")
            self.step(f"Direct light, sample {s + 1}/{aa}", partial=True, advance=0)
        if self.use_global:
            self.global_stage(cache)
        return self.finish()

    def global_stage(self, cache):
        from .distribute import make_vpls
        from .distribute.contribution import summary
        from .gather import gather
        settings = self.settings
        self.info["stage"] = "global"
        distribution_stats = self.info.setdefault("distribution_stats", {})
        for k in range(settings.vpl_passes):
            if self.cancel():
                return
            vpl_set = make_vpls(self.scene, self.accel, self.lights, settings, k, distribution_stats)
            self.info["vpl_set"] = vpl_set
            self.info["vpls_total"] += len(vpl_set)
            pass_sum = np.zeros_like(self.global_sum)
            for s in range(settings.aa_samples):
                for c, (a, b) in enumerate(self.chunks):
                    if self.cancel():
                        return
                    gbuffer = cache[s, c] if cache is not None else self.camera_paths(a, b, s, with_direct=False)[0]
                    radiance = gather(self.accel, vpl_set, gbuffer, settings, self.scene.radius, k, self.cancel)
                    _accumulate(pass_sum[a:b], gbuffer.pixel - a, gbuffer.throughput * radiance)
                    self.step(f"VPL pass {k + 1}/{settings.vpl_passes}, {len(vpl_set)} VPLs"
                              f"{summary(distribution_stats)}")
            if self.cancel():
                return
            self.global_sum += pass_sum
            self.passes_done += 1
            self.info["vpls_done"] += len(vpl_set)
            self.step(f"VPL pass {k + 1}/{settings.vpl_passes} done", partial=True, advance=0)

    def step(self, text, partial=False, advance=1):
        self.units_done += advance
        self.info["rays"] = self.accel.rays_traced
        if self.report is not None:
            self.report(min(1.0, self.units_done / max(self.units_total, 1)), text,
                        self.passes(report_problems=False) if partial else None)

    # ------------------------------------------------------------------ output
    def finish(self):
        self.info["stage"] = "cancelled" if self.cancelled else "done"
        self.info["rays"] = self.accel.rays_traced
        return self.passes(report_problems=True)

    def passes(self, report_problems):
        """The image so far: each pixel's direct light averaged over the samples it has,
        the global component scaled up from the passes done."""
        count = self.direct_count[:, None]
        direct = np.where(count > 0, self.direct_sum / np.maximum(count, 1), 0.0)
        glob = self.global_sum * (self.settings.vpl_passes / self.passes_done / self.settings.aa_samples) \
            if self.passes_done else np.zeros_like(self.global_sum)
        components = {DIRECT: direct, GLOBAL: glob, LOCAL: np.zeros_like(direct)}
        out = {}
        for name, rgb in components.items():
            rgb = rgb.astype(np.float32).reshape(self.h, self.w, 3)
            bad = ~np.all(np.isfinite(rgb), axis=2)
            if np.any(bad):
                rgb[bad] = 0.0
                if report_problems:
                    self.warnings.append(f"{name}: {int(bad.sum())} non-finite pixels set to zero")
            out[name] = rgb
        combined = out[DIRECT] + out[GLOBAL] + out[LOCAL]
        alpha = np.ones((self.h, self.w, 1), np.float32)
        out[COMBINED] = combined
        return {spec.name: np.concatenate([out[spec.name], alpha], axis=2) for spec in PASSES}
