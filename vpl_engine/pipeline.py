"""render(): camera paths, direct light, the global VPL component, the passes.

1. For every AA sample, primary rays (offsets drawn from the pixel filter, camera.py's
   film_offsets) follow delta bounces (mirror / smooth glass, up to max_specular_depth).
   Emission, lights and background seen along that chain go to VPL Direct (lights
   hidden from the camera are skipped by the primary rays only, as in Cycles); those the
   primary rays see come from rays of their own instead, max(emission_samples,
   aa_samples) per pixel, unless emission_samples is 0 (the outline of a bright emitter
   is the noisiest edge of an image, and these rays are only intersected). Every
   hit with a non-delta lobe becomes a G-buffer point (a surface with both kinds of
   lobes is shaded AND continued along its delta lobe) and gets next-event estimation
   with MIS (direct.py).
2. The global component: for each VPL pass, a VPL set (distribute.make_vpls) gathered
   at the G-buffer of the first global_samples AA samples (all by default; gather.gather),
   or with interleave_passes at one of them (pass k at sample k mod global_samples). The
   sets of all passes sum to the estimate (their powers are divided by the total number
   of light paths), so either way each pass is an unbiased share of it.
3. The local component (use_local, local.py): local_per_pixel batches of local VPLs traced
   from the camera points of AA sample (batch mod aa_samples), over the tiles that meet
   the window (their points outside it only generate local VPLs and count in the tiles'
   densities), restore what the clamp removed; it needs the VPL sets of every pass.
   Combined = Direct + Global + Local; alpha is 1 everywhere, as Blender's Combined with
   Film > Transparent off (there is no transparent film yet).

`info` gets: stage ("emission", "direct", "global", "local", then "done" or "cancelled"), rays (traced
so far), vpl_set (the last VPLSet), vpls_total (VPLs in the sets made so far), vpls_done
(VPLs of the sets fully gathered), local_candidates / local_vpls (local VPLs hit / kept
and connected, over the finished batches), local_batches (finished), warnings (the
scene's and the renderer's).

Randomness is keyed by full-frame pixel index (sampling.pixel_rng), so the image does
not depend on the window, the chunking or the thread count. Work is chunked by pixel so
the working set stays within settings.memory_budget_mb: resources.plan() estimates the
memory first (a render that cannot fit raises ResourceError before any work) and sizes
the camera-ray chunks and the G-buffer cache (info["memory"]: the estimated peak bytes).
"""
import copy

import numpy as np

from . import bsdf
from . import resources
from . import sampling
from .accel import Accel, spawn
from .camera import camera_rays, film_offsets
from .direct import direct_lighting
from .lights import LightSampler
from .passes import PASSES, COMBINED, DIRECT, GLOBAL, LOCAL
from .settings import FIELDS
from .surface import SurfacePoints, interaction, ray_offset, take_hits

# Camera paths at different delta depths of one pixel draw direct-light numbers from
# different streams: key = full-frame pixel * DEPTH_KEYS + depth.
DEPTH_KEYS = FIELDS["max_specular_depth"].maximum + 1


def render(scene, settings, progress=None, cancel=None, info=None):
    """Render the camera window -> {pass name: float32 (H, W, 4)} (see module doc)."""
    memory = resources.plan(scene, settings)
    accel = Accel(scene.vertices, scene.triangles, settings.thread_count)
    try:
        return _Render(scene, settings, accel, progress, cancel, info, memory).run()
    finally:
        accel.close()


def _accumulate(target, index, values):
    """target[index] += values, summed per index in array order (deterministic)."""
    for c in range(3):
        target[:, c] += np.bincount(index, weights=values[:, c], minlength=len(target))


class _Render:
    def __init__(self, scene, settings, accel, progress, cancel, info, memory):
        self.scene = scene
        self.settings = settings
        self.accel = accel
        self.report = progress
        self.poll_cancel = cancel or (lambda: False)
        self.cancelled = False
        self.info = info if info is not None else {}
        self.lights = LightSampler(scene)
        self.eps = ray_offset(scene.radius)
        camera = scene.camera
        self.x0, self.y0, x1, y1 = camera.window
        self.w, self.h = x1 - self.x0, y1 - self.y0
        num_pixels = self.w * self.h
        self.memory = memory
        chunk = memory.camera_chunk
        self.chunks = [(a, min(a + chunk, num_pixels)) for a in range(0, num_pixels, chunk)]
        self.direct_sum = np.zeros((num_pixels, 3))
        self.direct_count = np.zeros(num_pixels)
        # Emission seen by the primary rays, from rays of its own (emission_stage) or not.
        self.own_emission = settings.emission_samples > 0
        self.emission = np.zeros((num_pixels, 3))
        self.global_sum = np.zeros((num_pixels, 3))
        self.local_sum = np.zeros((num_pixels, 3))
        self.local_batches = 0
        self.vpl_sets = []
        self.passes_done = 0
        self.warnings = list(scene.warnings)
        if not self.lights.has_emitters:
            self.warnings.append("the scene has no lights, emissive materials or world colour: the image is black")
        self.info.update(stage="direct", rays=0, vpls_total=0, vpls_done=0, vpl_set=None, warnings=self.warnings,
                         memory=memory.total)
        self.use_global = settings.max_bounces > 0 and settings.num_vpls > 0
        self.use_local = settings.use_local and self.use_global
        # The global component is gathered at the first global_samples AA samples of each pixel.
        self.global_count = min(settings.global_samples or settings.aa_samples, settings.aa_samples)
        self.samples_per_pass = 1 if settings.interleave_passes else self.global_count
        self.units_total = len(self.chunks) * (settings.aa_samples + self.own_emission
                                               + self.samples_per_pass * (settings.vpl_passes if self.use_global else 0)
                                               + (settings.local_per_pixel if self.use_local else 0))
        self.units_done = 0

    def cancel(self):
        self.cancelled = self.cancelled or bool(self.poll_cancel())
        return self.cancelled

    # ------------------------------------------------------------------ camera paths
    def primary_rays(self, a, b, sample):
        """(full-frame pixel index, camera rays) of window pixels [a, b) for AA sample `sample`."""
        settings, camera = self.settings, self.scene.camera
        row, col = np.divmod(np.arange(a, b, dtype=np.int64), self.w)
        full = (self.y0 + row) * camera.width + (self.x0 + col)
        dx, dy = film_offsets(settings.seed, full, sample, settings.pixel_filter, settings.filter_width)
        return full, camera_rays(camera, self.x0 + col + dx, self.y0 + row + dy)

    def camera_paths(self, a, b, sample, with_direct):
        """Trace the camera paths of window pixels [a, b) for one AA sample -> (G-buffer,
        (b-a,3) direct radiance sum of these pixels or None)."""
        scene, settings = self.scene, self.settings
        full, (origins, directions, tmax) = self.primary_rays(a, b, sample)
        pixel, throughput = np.arange(a, b, dtype=np.int64), np.ones((b - a, 3))
        direct = np.zeros((b - a, 3)) if with_direct else None
        parts, keys = [], []
        for depth in range(settings.max_specular_depth + 1):
            hits = self.accel.intersect(origins, directions, 0.0, tmax)
            if with_direct and (depth > 0 or not self.own_emission):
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
    def emission_stage(self):
        """The emission the primary rays see, from max(emission_samples, aa_samples) rays per
        pixel (the AA samples' film positions, continued)."""
        samples = max(self.settings.emission_samples, self.settings.aa_samples)
        self.info["stage"] = "emission"
        for a, b in self.chunks:
            if self.cancel():
                return
            total = np.zeros((b - a, 3))
            for s in range(samples):
                _, (origins, directions, tmax) = self.primary_rays(a, b, s)
                hits = self.accel.intersect(origins, directions, 0.0, tmax)
                total += self.lights.emitted(origins, directions, hits, tmax, camera=True)
            self.emission[a:b] = total / samples
            self.step("Emitters seen by the camera")

    def run(self):
        settings = self.settings
        aa = settings.aa_samples
        cache = {} if self.memory.cache_gbuffer else None
        if self.own_emission:
            self.emission_stage()
        self.info["stage"] = "direct"
        for s in range(aa):
            for c, (a, b) in enumerate(self.chunks):
                if self.cancel():
                    return self.finish()
                gbuffer, direct = self.camera_paths(a, b, s, with_direct=True)
                self.direct_sum[a:b] += direct
                self.direct_count[a:b] += 1
                if cache is not None and s < self.global_count:
                    cache[s, c] = gbuffer
                self.step(f"Direct light, sample {s + 1}/{aa}")
            self.step(f"Direct light, sample {s + 1}/{aa}", partial=True, advance=0)
        if self.use_global:
            self.global_stage(cache)
        if self.use_local and not self.cancelled:
            self.local_stage()
        return self.finish()

    def global_stage(self, cache):
        from .distribute import make_vpls
        from .distribute.contribution import summary
        from .gather import gather
        from .local import glass_receivers, takes_rough_glass
        settings = self.settings
        # Rough glass receivers then take their indirect light from local VPLs only.
        skips_glass = self.use_local and takes_rough_glass(settings, self.scene.radius)
        self.info["stage"] = "global"
        distribution_stats = self.info.setdefault("distribution_stats", {})
        shared = {}
        for k in range(settings.vpl_passes):
            if self.cancel():
                return
            vpl_set = make_vpls(self.scene, self.accel, self.lights, settings, k, distribution_stats, self.cancel,
                                shared)
            self.info["vpl_set"] = vpl_set
            self.vpl_sets.append(vpl_set)
            self.info["vpls_total"] += len(vpl_set)
            pass_sum = np.zeros_like(self.global_sum)
            samples = [k % self.global_count] if settings.interleave_passes else range(self.global_count)
            for s in samples:
                for c, (a, b) in enumerate(self.chunks):
                    if self.cancel():
                        return
                    gbuffer = cache[s, c] if cache is not None else self.camera_paths(a, b, s, with_direct=False)[0]
                    if skips_glass:
                        gbuffer = gbuffer.take(np.flatnonzero(~glass_receivers(gbuffer.params)))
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

    def local_stage(self):
        """local_per_pixel batches of local VPLs; each batch is a full estimate of the local
        component (the image shows the mean of the finished ones)."""
        from .local import LocalComponent, tile_bands, tile_offset, tile_region
        settings, camera = self.settings, self.scene.camera
        self.info["stage"] = "local"
        local = LocalComponent(self.scene, self.accel, self.lights, self.vpl_sets, settings)
        if not local.active:
            return
        window = (self.x0, self.y0, self.x0 + self.w, self.y0 + self.h)
        band_pixels = max(b - a for a, b in self.chunks)
        for batch in range(settings.local_per_pixel):
            offset = tile_offset(settings.seed, batch, local.tile_size)
            region = tile_region(window, (camera.width, camera.height), local.tile_size, offset)
            bands = tile_bands(region, local.tile_size, offset[1], band_pixels)
            # Camera paths of the tiles' pixels: this renderer's, over the region instead of the window.
            view = copy.copy(self)
            view.x0, view.y0, view.w = region[0], region[1], region[2] - region[0]
            batch_sum = np.zeros_like(self.local_sum)
            stats = {}
            for r0, r1 in bands:
                if self.cancel():
                    return
                gbuffer, _ = view.camera_paths(r0 * view.w, r1 * view.w, batch % settings.aa_samples, with_direct=False)
                row, col = np.divmod(gbuffer.pixel, view.w)
                pixel_x, pixel_y = view.x0 + col, view.y0 + row
                wx, wy = pixel_x - self.x0, pixel_y - self.y0
                inside = (wx >= 0) & (wx < self.w) & (wy >= 0) & (wy < self.h)
                radiance = local.shade(gbuffer, pixel_x, pixel_y, inside, batch, self.cancel, stats)
                if radiance is None or self.cancel():
                    return
                rows = np.flatnonzero(inside)
                _accumulate(batch_sum, wy[rows] * self.w + wx[rows], gbuffer.throughput[rows] * radiance[rows])
                self.step(f"Local VPLs, batch {batch + 1}/{settings.local_per_pixel}",
                          advance=len(self.chunks) / len(bands))
            self.local_sum += batch_sum
            self.local_batches += 1
            for key, value in stats.items():
                self.info[key] = self.info.get(key, 0) + value
            self.info["local_batches"] = self.local_batches
            self.step(f"Local VPLs, batch {batch + 1}/{settings.local_per_pixel} done", partial=True, advance=0)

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
        the global component scaled up from the passes done, the local one averaged over
        the finished batches."""
        count = self.direct_count[:, None]
        direct = np.where(count > 0, self.direct_sum / np.maximum(count, 1), 0.0) + self.emission
        glob = self.global_sum * (self.settings.vpl_passes / self.passes_done / self.samples_per_pass) \
            if self.passes_done else np.zeros_like(self.global_sum)
        local = self.local_sum / self.local_batches if self.local_batches else np.zeros_like(direct)
        components = {DIRECT: direct, GLOBAL: glob, LOCAL: local}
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
