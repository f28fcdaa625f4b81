"""One render of a session: camera paths, direct light, the global and local VPL components, the passes.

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
   at the G-buffer of the first global_samples AA samples (all by default; gather.gather,
   or the lightcut gather of settings.global_method: lightcuts.pass_gather),
   or with interleave_passes at one of them (pass k at sample k mod global_samples). The
   sets of all passes sum to the estimate (their powers are divided by the total number
   of light paths), so either way each pass is an unbiased share of it.
3. The local component (use_local, local.py): local_per_pixel batches of local VPLs traced
   from the camera points of AA sample (batch mod aa_samples), over the tiles that meet
   the window (their points outside it only generate local VPLs and count in the tiles'
   densities), restore what the clamp removed; it needs the VPL sets of every pass.
   Combined = Direct + Global + Local; alpha is 1 everywhere, as Blender's Combined with
   Film > Transparent off (there is no transparent film yet).
4. The data passes the plan asks for (Cycles' Depth, Normal, ...; data_passes.py) come
   from the primary hits of the direct stage's camera paths; Emission and Environment,
   the shares of VPL Direct that Cycles' passes of those names hold, from the rays that
   give VPL Direct what the camera sees (the emission stage's, or the primary rays); the
   Denoising Data along the camera paths' delta bounces (a feature throughput they carry
   only while it is asked for). Cycles' Diffuse / Glossy / Transmission passes split the
   three stages' estimates by the lobes of the camera's first bounce (light_passes.py's
   LightFilm; the stages' `split` only while one of them is asked for).
5. With light groups (scene.light_groups), every stage computes its light split by the
   emitters' groups (light_groups.py); a GroupFilm keeps those sums and makes the passes.
   With light passes too, the stages' light has both splits, (n, slots, 3, 3): the
   LightFilm takes its sum over the groups, the GroupFilm its sum over the categories.

What a render does is its Plan (plan.py), decided before any work: the stages, their
sample, pass and batch counts, the rough glass routing, the camera-ray chunks and the
memory estimate (a render that cannot fit raises ResourceError first). Its progress
goes to the session's RenderReport (report.py) as it runs.

Randomness is keyed by full-frame pixel index (sampling.pixel_rng), so the image does
not depend on the window, the chunking or the thread count. Work is chunked by pixel so
the working set stays within settings.memory_budget_mb.
"""
import contextlib
import time

import numpy as np

from . import bsdf
from . import glossy_paths
from . import interleave
from . import sampling
from .accel import spawn
from .camera import camera_rays, film_offsets
from .data_passes import DataFilm
from .direct import direct_lighting
from .gather import in_order, pieces
from .light_groups import EMISSION as EMISSION_LIGHT, GroupFilm, weighted
from .light_passes import NO_DELTA, SPLIT_KEY, LightFilm, add_rows, delta_category, wanted as light_passes_wanted
from .passes import PASSES, COMBINED, DIRECT, DIRECT_EMISSION, GLOBAL, LOCAL
from .plan import DIRECT as DIRECT_STAGE, EMISSION, GLOBAL as GLOBAL_STAGE, LOCAL as LOCAL_STAGE
from .settings import FIELDS
from .surface import SurfacePoints, interaction, ray_offset, take_hits

# Camera paths at different delta depths of one pixel draw direct-light numbers from
# different streams: key = full-frame pixel * DEPTH_KEYS + depth.
DEPTH_KEYS = FIELDS["max_specular_depth"].maximum + 1


def seen(lights, origins, directions, hits, tmax, pixel, data_film, by_group=False):
    """What primary rays see of the emitters and the world, summed (by_group: split by
    light group, (N, slots, 3)), shared out to the Emission and Environment passes of
    `data_film` (if not None) at `pixel`."""
    emission = lights.emitted(origins, directions, hits, tmax, camera=True, world=False, by_group=by_group)
    world = lights.world_seen(directions, hits)
    if data_film is not None:
        data_film.record_seen(pixel, emission.sum(axis=1) if by_group else emission, world)
    if by_group:
        emission[:, lights.world_slot] += world
        return emission
    return emission + world


class _Deferred:
    """A film (DataFilm, LightFilm) as a worker tracing a piece sees it: its record* calls
    are kept for replay(), which the calling thread makes in piece order, so no two
    threads write a film at once and its sums do not depend on the thread count."""

    def __init__(self, film):
        self.film, self.calls = film, []

    def __getattr__(self, name):
        value = getattr(self.film, name)
        if name == "record_features":   # its result is needed now, its recording is not
            return self._record_features
        if not name.startswith("record"):
            return value
        return lambda *args, **kwargs: self.calls.append((value, args, kwargs))

    def _record_features(self, points, feature_throughput, distance):
        go_on, after, albedos = self.film.feature_step(points, feature_throughput)
        self.calls.append((self.film.add_features, (points, feature_throughput, distance, go_on, albedos), {}))
        return go_on, after

    def replay(self):
        for method, args, kwargs in self.calls:
            method(*args, **kwargs)


def deferred(film):
    """A _Deferred for `film`, None for none."""
    return None if film is None else _Deferred(film)


class CameraPaths:
    """The camera paths of a rectangle of pixels: primary rays through delta bounces, the
    G-buffer of their shaded hits and, if asked, their direct light."""

    def __init__(self, scene, settings, accel, lights, own_emission, sequence_seed=None, first_sample=0):
        self.scene, self.settings, self.accel, self.lights = scene, settings, accel, lights
        self.own_emission = own_emission   # primary rays leave the emitters they see to the emission stage
        self.eps = ray_offset(scene.radius)
        # AA sample s is sample first_sample + s of the pixels' sequences (Plan).
        self.sequence_seed = settings.seed if sequence_seed is None else sequence_seed
        self.first_sample = first_sample

    def primary_rays(self, x0, y0, width, a, b, sample):
        """(full-frame pixel index, camera rays) of pixels [a, b) of the rectangle at (x0,
        y0), `width` pixels wide, rows first, for AA sample `sample`."""
        settings, camera = self.settings, self.scene.camera
        row, col = np.divmod(np.arange(a, b, dtype=np.int64), width)
        full = (y0 + row) * camera.width + (x0 + col)
        dx, dy = film_offsets(self.sequence_seed, full, self.first_sample + sample, settings.pixel_filter,
                              settings.filter_width)
        return full, camera_rays(camera, x0 + col + dx, y0 + row + dy)

    def trace(self, x0, y0, width, a, b, sample, with_direct, data_film=None, by_group=False, light_film=None):
        """Trace the camera paths of pixels [a, b) of the rectangle for one AA sample ->
        (G-buffer (pixel: index in the rectangle), (b-a,3) direct radiance sum of these
        pixels or None); the primary hits go to `data_film` (a DataFilm) if given.
        by_group: the direct radiance split by light group, (b-a, slots, 3). With a
        `light_film` (light_passes.LightFilm) the G-buffer gets its delta_lobe and, with
        direct light, the film its Colors and the direct light split by category."""
        scene, settings = self.scene, self.settings
        full, (origins, directions, tmax) = self.primary_rays(x0, y0, width, a, b, sample)
        pixel, throughput = np.arange(a, b, dtype=np.int64), np.ones((b - a, 3))
        shape = (b - a, self.lights.group_slots, 3) if by_group else (b - a, 3)
        direct = np.zeros(shape) if with_direct else None
        parts, keys = [], []
        # The paths still looking for their denoising features, and their feature throughput.
        features = data_film is not None and data_film.wants_features
        looking, feature_throughput = (np.ones(b - a, bool), np.ones((b - a, 3))) if features else (None, None)
        # The light-pass category of each path's first bounce once that is a delta one.
        delta_lobe = np.full(b - a, NO_DELTA, np.int8) if light_film is not None else None
        records_light = with_direct and light_film is not None
        for depth in range(settings.max_specular_depth + 1):
            hits = self.accel.intersect(origins, directions, 0.0, tmax)
            if with_direct and depth > 0:
                emitted = self.lights.emitted(origins, directions, hits, tmax, by_group=by_group)
                add_rows(direct, pixel - a, weighted(throughput, emitted))
                emitted = emitted.sum(axis=1) if by_group else emitted
                if records_light:
                    light_film.record_emission(pixel, delta_lobe, depth, throughput * emitted)
                if features:
                    data_film.record_feature_emission(
                        pixel[looking], (feature_throughput * throughput * emitted)[looking])
            elif with_direct and not self.own_emission:
                emitted = seen(self.lights, origins, directions, hits, tmax, pixel, data_film, by_group)
                add_rows(direct, pixel - a, emitted)
            rows = np.flatnonzero(hits.hit)
            hit_rows = take_hits(hits, rows)
            points = interaction(scene, hit_rows, origins[rows], directions[rows], pixel[rows], throughput[rows])
            if depth == 0 and data_film is not None:
                data_film.record(sample, points, hit_rows.prim)
            if light_film is not None:
                delta_lobe = points.delta_lobe = delta_lobe[rows]
                if depth == 0 and records_light:
                    light_film.record_colours(points)
            if features:
                ask = np.flatnonzero(looking[rows])
                go_on, after = data_film.record_features(points.take(ask), feature_throughput[rows[ask]],
                                                         hit_rows.t[ask])
                looking = np.zeros(len(rows), bool)
                looking[ask] = go_on
                feature_throughput = np.zeros((len(rows), 3))
                feature_throughput[ask] = after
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
            if light_film is not None:
                delta_lobe = delta_lobe[go]
                first = delta_lobe == NO_DELTA
                delta_lobe[first] = delta_category(points.normal[go[first]], directions[first])
            if features:
                looking, feature_throughput = looking[go], feature_throughput[go]
        gbuffer = SurfacePoints.concatenate(parts)
        if with_direct and len(gbuffer):
            draw = sampling.pixel_sequence(self.sequence_seed, sampling.STREAM_DIRECT, np.concatenate(keys),
                                           self.first_sample + sample)
            radiance = direct_lighting(self.accel, self.lights, gbuffer, draw, settings.direct_samples, self.eps,
                                       by_group=by_group, split=records_light)
            light = weighted(gbuffer.throughput, radiance)
            if records_light:
                light_film.record_direct(gbuffer, light.sum(axis=1) if by_group else light)
                light = light.sum(axis=-2)
            add_rows(direct, gbuffer.pixel - a, light)
        return gbuffer, direct

    def trace_pieces(self, x0, y0, width, a, b, sample, with_direct, data_film=None, by_group=False,
                     light_film=None):
        """trace() on gather.pieces of the pixels, run by settings.thread_count
        workers (gather.in_order): the pieces' G-buffers in order, their direct light; the
        films get the pieces' records in order. The same result on any thread count."""
        ranges = pieces(a, b)
        if len(ranges) == 1:
            return self.trace(x0, y0, width, a, b, sample, with_direct, data_film, by_group, light_film)

        def job(piece):
            films = deferred(data_film), deferred(light_film)
            return films, self.trace(x0, y0, width, *piece, sample, with_direct, films[0], by_group, films[1])
        parts, direct = [], []
        for _, (films, (gbuffer, light)) in in_order(job, ranges, self.settings.thread_count):
            for film in films:
                if film is not None:
                    film.replay()
            parts.append(gbuffer)
            direct.append(light)
        return SurfacePoints.concatenate(parts), np.concatenate(direct) if with_direct else None


class Render:
    """Runs `plan` for `session`'s scene with `settings`, filling in `report`."""

    def __init__(self, session, settings, plan, report, progress, cancel, shared=None, parts=False, completed=None):
        """`parts`: the passes include the light group passes' components (GroupFilm.images)
        and VPL Direct's emission apart (DIRECT_EMISSION, not in VPL Direct), for automatic rounds;
        `completed`: a list that gets the name of every stage run to its end, uncancelled."""
        self.session, self.scene, self.settings, self.plan, self.report = \
            session, session.scene, settings, plan, report
        self.accel = session.accel(settings.thread_count)
        self.lights = session.lights()
        # A report may already hold earlier renders of the same image (auto.py's rounds):
        # its counts go on from theirs.
        self.rays_at_start = self.accel.rays_traced - report.rays
        # What the VPL passes share (the rejection / Metropolis pilot); a caller may keep
        # it over several renders of the same view.
        self.shared = {} if shared is None else shared
        self.progress = progress
        self.poll_cancel = cancel or (lambda: False)
        self.cancelled = False
        camera = self.scene.camera
        self.x0, self.y0, x1, y1 = camera.window
        self.w, self.h = x1 - self.x0, y1 - self.y0
        num_pixels = self.w * self.h
        self.paths = CameraPaths(self.scene, settings, self.accel, self.lights, plan.runs(EMISSION),
                                 plan.sequence_seed, plan.first_sample)
        self.data_film = DataFilm(self.scene, plan.data_passes, plan.mist, num_pixels) if plan.data_passes else None
        light_passes = light_passes_wanted(plan.data_passes)
        self.light_film = LightFilm(light_passes, num_pixels) if light_passes else None
        self.direct_sum = np.zeros((num_pixels, 3))
        self.direct_count = np.zeros(num_pixels)
        self.emission = np.zeros((num_pixels, 3))
        self.global_sum = np.zeros((num_pixels, 3))
        self.local_sum = np.zeros((num_pixels, 3))
        self.vpl_sets = []
        self.passes_done = 0
        # This render's finished local batches (the report's count runs over every automatic round).
        self.batches_done = 0
        self.groups = GroupFilm(self.scene.light_groups, self.lights.group_slots, num_pixels) \
            if self.scene.light_groups else None
        self.by_group = self.groups is not None
        self.parts = parts
        self.completed = [] if completed is None else completed
        if not self.lights.has_emitters:
            report.warnings.append("the scene has no lights, emissive materials or world colour: the image is black")
        self.units_done = 0

    def cancel(self):
        self.cancelled = self.cancelled or bool(self.poll_cancel())
        return self.cancelled

    @contextlib.contextmanager
    def stage(self, name):
        """Runs stage `name`, its wall and CPU time added to the report."""
        self.report.stage = name
        wall, cpu, rays = time.perf_counter(), time.process_time(), self.accel.rays_traced
        try:
            yield
        finally:
            report = self.report
            report.seconds[name] = report.seconds.get(name, 0.0) + time.perf_counter() - wall
            report.cpu_seconds[name] = report.cpu_seconds.get(name, 0.0) + time.process_time() - cpu
            report.stage_rays[name] = report.stage_rays.get(name, 0) + self.accel.rays_traced - rays

    def camera_paths(self, a, b, sample, with_direct, data_film=None):
        """CameraPaths.trace_pieces over the window (split by light group if the scene has them)."""
        return self.paths.trace_pieces(self.x0, self.y0, self.w, a, b, sample, with_direct, data_film,
                                       with_direct and self.by_group, self.light_film)

    def zeros(self, n):
        """Sums of n pixels' light: (n, 3), or (n, slots, 3) split by light group."""
        return np.zeros((n, self.lights.group_slots, 3) if self.by_group else (n, 3))

    def unsplit(self, component, rows, light):
        """`light` of `rows` (a slice); split by light group, its slots go to the GroupFilm
        and their sum is returned."""
        return self.groups.add(component, rows, light) if self.by_group else light

    def split_light(self, target, index, points, radiance):
        """Add the lobe split of `radiance` (n, [slots,] 3, 3) at `points` to the LightFilm
        sum `target` at window pixels `index`; -> radiance summed over the categories."""
        self.light_film.add_indirect(target, index, points,
                                     weighted(points.throughput, radiance.sum(axis=1) if self.by_group else radiance))
        return radiance.sum(axis=-2)

    # ------------------------------------------------------------------ stages
    def emission_stage(self):
        """The emission the primary rays see, from plan.emission_samples rays per pixel (the
        AA samples' film positions, continued)."""
        samples = self.plan.emission_samples

        def piece(span):
            # All the samples of a piece (gather.pieces), on the render's threads.
            a, b = span
            film, total = deferred(self.data_film), self.zeros(b - a)
            for s in range(samples):
                _, (origins, directions, tmax) = self.paths.primary_rays(self.x0, self.y0, self.w, a, b, s)
                hits = self.accel.intersect(origins, directions, 0.0, tmax)
                total += seen(self.lights, origins, directions, hits, tmax, np.arange(a, b), film, self.by_group)
            return film, total / samples
        for a, b in self.plan.chunks:
            if self.cancel():
                return
            # Once cancelled, the pieces done still make an image.
            for (p0, p1), (film, light) in in_order(piece, pieces(a, b),
                                                    self.settings.thread_count, self.cancel):
                if film is not None:
                    film.replay()
                self.emission[p0:p1] = self.unsplit(EMISSION_LIGHT, slice(p0, p1), light)
            self.step("Emitters seen by the camera")

    def direct_stage(self, cache):
        aa = self.plan.aa_samples
        for s in range(aa):
            for c, (a, b) in enumerate(self.plan.chunks):
                if self.cancel():
                    return
                gbuffer, direct = self.camera_paths(a, b, s, with_direct=True, data_film=self.data_film)
                self.direct_sum[a:b] += self.unsplit(DIRECT, slice(a, b), direct)
                self.direct_count[a:b] += 1
                if cache is not None and s < self.plan.global_samples:
                    cache[s, c] = gbuffer
                self.step(f"Direct light, sample {s + 1}/{aa}")
            self.step(f"Direct light, sample {s + 1}/{aa}", partial=True, advance=0)

    def run(self):
        plan = self.plan
        cache = {} if plan.memory.cache_gbuffer else None
        for name, run in ((EMISSION, self.emission_stage), (DIRECT_STAGE, lambda: self.direct_stage(cache)),
                          (GLOBAL_STAGE, lambda: self.global_stage(cache)), (LOCAL_STAGE, self.local_stage)):
            if not plan.runs(name) or self.cancel():
                continue
            with self.stage(name):
                run()
            # Cancelling is for good, so a stage that returned uncancelled did all its work.
            if not self.cancel():
                self.completed.append(name)
        return self.finish()

    def global_stage(self, cache):
        from .distribute import make_vpls
        from .lightcuts import pass_gather
        from .local import glass_receivers
        settings, plan, report, shared = self.settings, self.plan, self.report, self.shared
        has_sharp = glossy_paths.scene_has_sharp(self.scene, settings)     # the scene's, not a pass's
        has_delta = glossy_paths.scene_has_delta(self.scene)
        for k in range(plan.vpl_passes):
            if self.cancel():
                return
            vpl_set = self.session.vpl_set(settings, k, lambda k=k: make_vpls(
                self.scene, self.accel, self.lights, settings, k, report.distribution, self.cancel, shared))
            if self.cancel():
                self.session.forget_vpl_set(settings, k)
                return
            report.vpl_set = vpl_set
            self.vpl_sets.append(vpl_set)
            report.vpls_total += len(vpl_set)
            pass_sum = self.zeros(len(self.global_sum))
            film = self.light_film
            pass_split = np.zeros_like(film.glob) if film is not None else None
            gathered_vpls = glossy_paths.without_sharp(vpl_set, settings) if has_sharp else vpl_set
            gather = self.pass_gatherer(pass_gather(settings, gathered_vpls, k, report), k)
            at_hits = glossy_paths.HitGather(vpl_set, settings, k, report)
            samples = [k % plan.global_samples] if settings.interleave_passes else range(plan.global_samples)
            for s in samples:
                for c, (a, b) in enumerate(plan.chunks):
                    if self.cancel():
                        return
                    gbuffer = cache[s, c] if cache is not None else self.camera_paths(a, b, s, with_direct=False)[0]
                    if plan.local_takes_rough_glass:
                        gbuffer = gbuffer.take(np.flatnonzero(~glass_receivers(gbuffer.params)))
                    # Sharp GGX lobes (glossy_paths): neither the VPLs nor the points use
                    # theirs in the gather; continued camera paths carry that light.
                    routed = glossy_paths.routed(gbuffer, settings)
                    radiance = self.gather_pieces(gather, gathered_vpls, glossy_paths.without_routed(gbuffer, routed),
                                                  plan.connections[k], k)
                    # Every gathered point may see a sharp surface or a delta lobe; else only
                    # the routed need paths.
                    continued = np.flatnonzero(~bsdf.is_delta(gbuffer.params) if has_sharp or has_delta else routed)
                    if len(continued):
                        groups = self.lights.group_slots if self.by_group else 0
                        radiance[continued] += glossy_paths.continuation(
                            self.scene, self.accel, self.lights, at_hits, gbuffer.take(continued), settings,
                            plan.connections[k], k, plan.vpl_passes, s, self.cancel, groups, film is not None,
                            has_sharp, has_delta)
                    if film is not None:
                        radiance = self.split_light(pass_split, gbuffer.pixel, gbuffer, radiance)
                    add_rows(pass_sum[a:b], gbuffer.pixel - a, weighted(gbuffer.throughput, radiance))
                    distribution = report.distribution_summary()
                    self.step(f"VPL pass {k + 1}/{plan.vpl_passes}, {len(vpl_set)} VPLs"
                              f"{', ' + distribution if distribution else ''}")
            if self.cancel():
                return
            self.global_sum += self.unsplit(GLOBAL, slice(None), pass_sum)
            if film is not None:
                film.glob += pass_split
            self.passes_done += 1
            report.vpls_done += len(vpl_set)
            self.step(f"VPL pass {k + 1}/{plan.vpl_passes} done", partial=True, advance=0)

    def pass_gatherer(self, gather, pass_index):
        """Pass `pass_index`'s gather (lightcuts.pass_gather's) as it runs on the G-buffer:
        the exact gather on pieces (gather.gather_in_pieces), interleaved over the pixel
        pattern (interleave.py); a lightcut gather spreads its own batches. Made once per
        pass, so that its VPLs are dealt into subsets once."""
        from .lightcuts import in_pieces
        settings = self.settings

        def pixel_classes(points):
            return interleave.pixel_classes(self.x0 + points.pixel % self.w, self.y0 + points.pixel // self.w,
                                            settings.interleave, settings.seed, pass_index)
        return interleave.interleaved(in_pieces(gather), interleave.subset_count(settings), settings.seed,
                                      pixel_classes)

    def gather_pieces(self, gather, vpl_set, gbuffer, connections, pass_index):
        """`gather` (pass_gatherer's) at `gbuffer`, its light split as the render wants it."""
        kwargs = dict(groups=self.lights.group_slots if self.by_group else 0, split=self.light_film is not None)
        return gather(self.accel, vpl_set, gbuffer, connections, self.scene.radius, pass_index, self.cancel, **kwargs)

    def local_stage(self):
        """plan.local_batches batches of local VPLs; each batch is a full estimate of the
        local component (the image shows the mean of the finished ones)."""
        from .local import LocalComponent, tile_bands, tile_offset, tile_region
        settings, camera, plan, report = self.settings, self.scene.camera, self.plan, self.report
        local = LocalComponent(self.scene, self.accel, self.lights, self.vpl_sets, settings, plan.connections)
        window = (self.x0, self.y0, self.x0 + self.w, self.y0 + self.h)
        band_pixels = max(b - a for a, b in plan.chunks)
        for batch in range(plan.local_batches):
            offset = tile_offset(settings.seed, batch, local.tile_size)
            # The tiles that meet the window: their pixels outside it only make local VPLs.
            x0, y0, x1, _ = region = tile_region(window, (camera.width, camera.height), local.tile_size, offset)
            width = x1 - x0
            bands = tile_bands(region, local.tile_size, offset[1], band_pixels)
            batch_sum = self.zeros(len(self.local_sum))
            film = self.light_film
            batch_split = np.zeros_like(film.local) if film is not None else None
            stats = {}
            for r0, r1 in bands:
                if self.cancel():
                    return
                gbuffer, _ = self.paths.trace_pieces(x0, y0, width, r0 * width, r1 * width, batch % plan.aa_samples,
                                                     with_direct=False, light_film=film)
                # The GGX lobes the global stage continues paths through are not the local VPLs'.
                gbuffer = glossy_paths.without_routed(gbuffer, glossy_paths.routed(gbuffer, settings))
                row, col = np.divmod(gbuffer.pixel, width)
                pixel_x, pixel_y = x0 + col, y0 + row
                wx, wy = pixel_x - self.x0, pixel_y - self.y0
                inside = (wx >= 0) & (wx < self.w) & (wy >= 0) & (wy < self.h)
                radiance = local.shade(gbuffer, pixel_x, pixel_y, inside, batch, self.cancel, stats, self.by_group,
                                       split=film is not None)
                if radiance is None or self.cancel():
                    return
                rows = np.flatnonzero(inside)
                index = wy[rows] * self.w + wx[rows]
                radiance = radiance[rows]
                if film is not None:
                    radiance = self.split_light(batch_split, index, gbuffer.take(rows), radiance)
                add_rows(batch_sum, index, weighted(gbuffer.throughput[rows], radiance))
                self.step(f"Local VPLs, batch {batch + 1}/{plan.local_batches}",
                          advance=len(plan.chunks) / len(bands))
            self.local_sum += self.unsplit(LOCAL, slice(None), batch_sum)
            if film is not None:
                film.local += batch_split
            self.batches_done += 1
            report.local_batches += 1
            report.local_candidates += stats.get("local_candidates", 0)
            report.local_vpls += stats.get("local_vpls", 0)
            self.step(f"Local VPLs, batch {batch + 1}/{plan.local_batches} done", partial=True, advance=0)

    def step(self, text, partial=False, advance=1):
        self.units_done += advance
        self.report.rays = self.accel.rays_traced - self.rays_at_start
        if self.progress is not None:
            self.progress(min(1.0, self.units_done / max(self.plan.units, 1)), text,
                          self.passes(report_problems=False) if partial else None)

    # ------------------------------------------------------------------ output
    def finish(self):
        self.report.stage = "cancelled" if self.cancelled else "done"
        self.report.rays = self.accel.rays_traced - self.rays_at_start
        return self.passes(report_problems=True)

    def passes(self, report_problems):
        """The image so far: each pixel's direct light averaged over the samples it has,
        the global component scaled up from the passes done, the local one averaged over
        the finished batches, the data passes and the light passes (with their LightSplit
        under light_passes.SPLIT_KEY, for combining automatic rounds)."""
        count = self.direct_count[:, None]
        direct = np.where(count > 0, self.direct_sum / np.maximum(count, 1), 0.0)
        global_scale = self.plan.vpl_passes / self.passes_done / self.plan.samples_per_pass if self.passes_done else 0.0
        glob = self.global_sum * global_scale
        local = self.local_sum / self.batches_done if self.batches_done else np.zeros_like(direct)
        components = {DIRECT: direct, GLOBAL: glob, LOCAL: local}
        if self.parts:
            components[DIRECT_EMISSION] = self.emission
        else:
            components[DIRECT] = direct + self.emission
        out = {}
        for name, rgb in components.items():
            rgb = rgb.astype(np.float32).reshape(self.h, self.w, 3)
            bad = ~np.all(np.isfinite(rgb), axis=2)
            if np.any(bad):
                rgb[bad] = 0.0
                if report_problems:
                    self.report.warnings.append(f"{name}: {int(bad.sum())} non-finite pixels set to zero")
            out[name] = rgb
        alpha = np.ones((self.h, self.w, 1), np.float32)
        out[COMBINED] = sum(out.values())
        names = [spec.name for spec in PASSES if spec.name in out] + ([DIRECT_EMISSION] if self.parts else [])
        images = {name: np.concatenate([out[name], alpha], axis=2) for name in names}
        if self.data_film is not None:
            images.update(self.data_film.images(self.direct_count, self.h, self.w))
        if self.groups is not None:
            images.update(self.groups.images(self.direct_count, global_scale, self.batches_done, self.h, self.w,
                                             self.parts))
        if self.light_film is not None:
            split = self.light_film.split(self.direct_count, global_scale, self.batches_done)
            images.update(split.images(self.light_film.names, self.h, self.w))
            images[SPLIT_KEY] = split
        return images
