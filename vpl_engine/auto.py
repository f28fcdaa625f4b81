"""Automatic samples: a render that stops at a noise threshold or a time limit, its counts
and its VPL distribution chosen from what the render itself measures (docs/ALGORITHMS.md 11).

The render runs in rounds, each a complete render of its own plan (make_plan) with a seed
of its own: AA samples (direct light), emission rays (the emitters the camera sees, at
least one per AA sample), light paths (the global component, one interleaved VPL pass per
AA sample) and local VPL batches. The AA samples of all rounds continue one sequence per
pixel (Plan.first_sample), so together they stay stratified. Each pass of the image is the
average of its rounds weighted by the units each round spent on it, so every round is an
unbiased share of the estimate and the image refines after each.

- Noise: the spread of a pass between rounds gives its variance per unit v_i (per pixel,
  relative to the image, as the benchmark's rel-MSE weights it); the image's relative MSE
  is about sum_i v_i / n_i with n_i the units spent so far.
- Cost: the work each stage did per unit, c_i: its rays weighted by what a ray of that
  stage costs with the shading and NumPy work around it (RAY_COST, measured). Unlike
  wall time it is the same in every run: with a noise threshold alone the same seed
  makes the same rounds and the same image. A local batch connects to its round's VPLs,
  so its cost is fitted as a + b * paths.
- Split: the least error for a cost gives n_i ~ sqrt(v_i / c_i); the totals that reach
  the noise threshold (or fill the time left) follow, and the next round adds what is
  missing, at most GROWTH times what all rounds before it cost, so the estimate is refitted
  often while rounds stay few.
- Time: with a time limit, the costs are the seconds each pass's stage took per unit,
  measured over the rounds (plus a round's overhead besides its stages); a round is sized
  to fit the time left, and one that the limit or a cancel cuts is dropped (except the
  first).
- Distribution (distribution AUTO): a pilot of light-traced VPLs measures each one's
  contribution to the image (contribution.py), which predicts how much lower rejection
  sampling's variance would be (rejection_gain). Rejection where that is at least
  REJECTION_GAIN, light tracing otherwise (its VPLs depend on no camera: kept over camera
  moves, no flicker).
With automatic samples off, the counts are rendered as set, stopped at the time limit.
"""
from dataclasses import dataclass, field, replace
import time

import numpy as np

from .distribute.contribution import pass_pilot, useful_count
from .distribute.rejection import acceptance_probability, equal_share_target
from .light_passes import SPLIT_KEY, LightRounds, wanted
from .passes import (ALL_ROUNDS, COMBINED, DATA_PASSES, DIRECT, DIRECT_EMISSION, EMISSION as EMISSION_PASS,
                     ENVIRONMENT, GLOBAL, LIGHT_PASSES, LOCAL, light_group_passes)
from .plan import (DIRECT as DIRECT_STAGE, EMISSION, GLOBAL as GLOBAL_STAGE, LOCAL as LOCAL_STAGE, make_plan,
                   planned_data_passes)
from .report import RenderResult
from .resources import ResourceError
from .settings import FIELDS

# Rejection sampling when its variance at equal VPL count is predicted this many times
# lower than light tracing's (rejection_gain): 13-14 on the door scene; 2.5-4.9 on the
# other benchmark scenes, where rejection's measured advantage (1.2-2x at equal time on
# the Cornell box, bench/results/distributions.md) is worth less than light tracing's
# VPLs, which are kept over camera moves (no flicker).
REJECTION_GAIN = 8.0
# The first two rounds (the pilot: their spread gives the first variances). Local VPLs,
# whose batches cost most, join from the third round (one batch a round until their
# variance is known), so a short time limit still gets the global component.
PILOT_COUNTS = {"aa": 1, "emission": 1, "paths": 64, "local": 0}
PILOT_ROUNDS = 2
# The fewest light paths of a round that renders the global component, and of one of its passes.
MIN_PATHS = 64
# With a time limit, a round is sized to this share of the time its model says is left
# (of a round the limit cuts only the stages it finished are kept).
TIME_MARGIN = 0.85
# A round costs at most this many times all rounds before it.
GROWTH = 1.0
MAX_ROUNDS = 64
# Work of a ray traced by each stage, with what is computed around it (microseconds on
# one core, the benchmark's Cornell box and area-lights room at 320 px: a direct-light
# ray comes with a camera path and its shading, a local one with the local VPLs' tile
# sums; the global gather's shadow rays are batched over every pair of points and VPLs).
RAY_COST = {EMISSION: 0.6, DIRECT_STAGE: 2.0, GLOBAL_STAGE: 0.15, LOCAL_STAGE: 2.0}
# A local batch's cost before one has run, in AA samples' (3.4-4.8 on the Cornell box and
# the area-lights room at 320 px).
LOCAL_PRIOR = 4.0
# Relative error as the benchmark measures it: (x - ref)^2 / (ref^2 + REL_FLOOR).
REL_FLOOR = 0.01
# Radius in pixels of the blur of the image the relative error is weighted by.
WEIGHT_BLUR = 2
# The count of each pass, and the largest total the settings allow for it. The emitters
# the camera sees are a pass of their own: their outlines need many more rays than the
# shading does (light sources at 11 AA samples: 80% of the Cornell box's direct-light
# error in 0.1% of its pixels), and their rays cost no shading.
COUNT_OF = {DIRECT: "aa", DIRECT_EMISSION: "emission", GLOBAL: "paths", LOCAL: "local"}
MAX_TOTAL = {"aa": FIELDS["aa_samples"].maximum, "emission": FIELDS["emission_samples"].maximum,
             "paths": FIELDS["num_vpls"].maximum, "local": FIELDS["local_per_pixel"].maximum}
# The data passes of what the camera sees directly, shares of the emission rays' light.
SEEN = (EMISSION_PASS, ENVIRONMENT)
# The stage whose rays and seconds are each pass's.
STAGE_OF = {DIRECT: DIRECT_STAGE, DIRECT_EMISSION: EMISSION, GLOBAL: GLOBAL_STAGE, LOCAL: LOCAL_STAGE}
# Stop reasons.
NOISE, TIME, SAMPLE_LIMIT, MEMORY, CANCELLED, COUNTS = \
    "noise threshold", "time limit", "sample limit", "memory budget", "cancelled", "counts"


@dataclass
class AutoPlan:
    """What a render with automatic samples or distribution chose, filled in as it runs:
    distribution: the one used; useful_fraction: the pilot's share of light-traced VPLs
    that light the view and rejection_gain its prediction of rejection's variance
    reduction (None when no pilot ran); rounds: their Plans; totals: units spent
    so far per count ("aa", "paths", "local"); error: the estimated relative RMS error of
    the image (None before two rounds); stop: why it stopped ("" while running)."""
    noise_threshold: float
    time_limit: float
    auto_samples: bool
    distribution: str = ""
    useful_fraction: float = None
    rejection_gain: float = None
    rounds: list = field(default_factory=list)
    totals: dict = field(default_factory=lambda: {"aa": 0, "emission": 0, "paths": 0, "local": 0})
    error: float = None
    stop: str = ""

    @property
    def stages(self):
        ran = {stage for plan in self.rounds for stage in plan.stages}
        return tuple(s for s in (EMISSION, DIRECT_STAGE, GLOBAL_STAGE, LOCAL_STAGE) if s in ran)

    def runs(self, stage):
        return stage in self.stages

    @property
    def memory(self):
        """The MemoryPlan of the round with the largest estimated peak."""
        return max((plan.memory for plan in self.rounds), key=lambda m: m.total)

    def __str__(self):
        return self.describe()

    def describe(self):
        """'auto, 5 rounds: 24 spp, 6,144 light paths (light tracing, 86% useful, rejection gain
        3.7), 5 local batches; noise 0.029 (threshold 0.03), stopped at the noise threshold'."""
        t = self.totals
        method = self.distribution.replace("_", " ").lower()
        if self.useful_fraction is not None:
            method += f", {100 * self.useful_fraction:.0f}% useful, rejection gain {self.rejection_gain:.1f}"
        counts = [f"{t['aa']} spp"]
        if t["emission"] > t["aa"]:
            counts.append(f"{t['emission']} emission rays per pixel")
        if self.runs(GLOBAL_STAGE):
            counts.append(f"{t['paths']:,} light paths ({method})")
        if self.runs(LOCAL_STAGE):
            counts.append(f"{t['local']} local batches")
        text = f"{'auto' if self.auto_samples else 'manual'}, {len(self.rounds)} round" \
               f"{'s' if len(self.rounds) != 1 else ''}: {', '.join(counts)}"
        if self.error is not None:
            text += f"; noise {self.error:.3g}"
            if self.noise_threshold:
                text += f" (threshold {self.noise_threshold:g})"
        if self.stop:
            text += f", stopped at the {self.stop}" if self.stop != COUNTS else ""
        return text


class _Pass:
    """One light pass over the rounds: the unit-weighted sums of its images and squares."""

    def __init__(self):
        self.units, self.rounds, self.sum, self.squares = 0, 0, 0.0, 0.0

    def add(self, image, units):
        if units <= 0:
            return
        rgb = image[..., :3].astype(np.float64)
        self.units += units
        self.rounds += 1
        self.sum = self.sum + units * rgb
        self.squares = self.squares + units * rgb * rgb

    def mean(self, shape):
        return self.sum / self.units if self.units else np.zeros(shape)

    def unit_variance(self, weight):
        """Relative variance of one unit, averaged over the image (None before 2 rounds)."""
        if self.rounds < 2:
            return None
        spread = np.maximum(self.squares - self.sum * self.sum / self.units, 0.0) / (self.rounds - 1)
        return float(np.mean(spread * weight))


@dataclass
class _Round:
    counts: dict      # units spent: "aa", "emission", "paths", "local"
    work: dict        # work done (RAY_COST), by pass
    stage_seconds: dict   # wall seconds of the pass's stage, by pass
    seconds: float


def rejection_gain(contributions, floor):
    """How many times lower the variance of rejection's VPLs is than light tracing's at
    the same number of VPLs, predicted from light-traced VPLs' contributions Phi_i: light
    tracing's relative variance is E[Phi^2] / (N E[Phi]^2); rejection keeps a candidate with
    p_i and weights it 1 / p_i, over N / mean(p) candidates, so its is
    mean(p) E[Phi^2 / p] / (N E[Phi]^2)."""
    phi = np.asarray(contributions, np.float64)
    if len(phi) == 0 or not np.any(phi > 0):
        return 1.0
    p = acceptance_probability(phi, equal_share_target(phi, floor), floor)
    return float(np.mean(phi ** 2) / (p.mean() * np.mean(phi ** 2 / p)))


def box_blur(image, radius):
    """(H, W, C) mean over the (2 radius + 1)^2 pixels around each, clipped at the edges."""
    for axis in (0, 1):
        n = image.shape[axis]
        padded = np.concatenate([np.zeros_like(np.take(image, [0], axis=axis)), np.cumsum(image, axis=axis)], axis=axis)
        hi, lo = np.minimum(np.arange(n) + radius + 1, n), np.maximum(np.arange(n) - radius, 0)
        shape = [1, 1, 1]
        shape[axis] = n
        image = (np.take(padded, hi, axis=axis) - np.take(padded, lo, axis=axis)) / (hi - lo).reshape(shape)
    return image


def round_seed(seed, index):
    """The seed of round `index`: independent streams for every round of a render."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0] >> 1)


class AutoRender:
    """A render of `session` with `settings` whose auto_samples, AUTO distribution or
    time limit need more than one plan; run() -> RenderResult (Session.render's arguments)."""

    def __init__(self, session, settings, progress, cancel, data_passes, mist, clock=time.perf_counter):
        self.session, self.settings, self.progress = session, settings, progress
        self.poll_cancel = cancel or (lambda: False)
        self.data_passes, self.mist, self.clock = data_passes, mist, clock
        self.all_rounds = tuple(name for name in planned_data_passes(settings, data_passes) if name in ALL_ROUNDS)
        self.scene = session.scene
        self.uses_global = settings.max_bounces > 0 and (settings.num_vpls > 0 or settings.auto_samples)
        self.uses_local = self.uses_global and settings.use_local
        self.start = clock()
        self.user_cancelled = False

    # ------------------------------------------------------------------ time and cancel
    def elapsed(self):
        return self.clock() - self.start

    def out_of_time(self):
        return self.settings.time_limit > 0 and self.elapsed() >= self.settings.time_limit

    def cancel(self):
        self.user_cancelled = self.user_cancelled or bool(self.poll_cancel())
        return self.user_cancelled or self.out_of_time()

    # ------------------------------------------------------------------ run
    def run(self):
        settings, session = self.settings, self.session
        self.plan = AutoPlan(settings.noise_threshold, settings.time_limit, settings.auto_samples)
        self.report = session.report = session.new_report(self.plan)
        self.shared = {}
        self.plan.distribution = self.choose_distribution()
        if settings.auto_samples:
            images = self.rounds()
        else:
            images = self.as_set()
        report = self.report
        report.stage = "cancelled" if self.user_cancelled else "done"
        report.warnings[:] = list(dict.fromkeys(report.warnings))
        return RenderResult(images, report)

    def choose_distribution(self):
        settings = self.settings
        if settings.distribution != "AUTO":
            return settings.distribution
        if not self.uses_global:
            return "LIGHT_TRACING"
        session = self.session
        self.report.stage = "pilot"
        pilot_settings = replace(settings, distribution="REJECTION", auto_samples=False, time_limit=0.0)
        pilot = pass_pilot(self.scene, session.accel(settings.thread_count), session.lights(), pilot_settings, 0,
                           self.shared)
        n = len(pilot.contributions)
        self.plan.useful_fraction = useful_count(pilot.contributions) / n if n else 1.0
        self.plan.rejection_gain = rejection_gain(pilot.contributions, settings.contribution_floor)
        if self.plan.rejection_gain < REJECTION_GAIN:
            self.shared.clear()   # light tracing has no use for the pilot
            return "LIGHT_TRACING"
        return "REJECTION"

    def as_set(self):
        """The counts as set, in one round, stopped at the time limit."""
        settings = replace(self.settings, distribution=self.plan.distribution, time_limit=0.0)
        plan = make_plan(self.scene, settings, self.session.kept_vpl_bytes, self.data_passes, self.mist)
        self.plan.rounds.append(plan)
        self.plan.totals.update(aa=plan.aa_samples, emission=plan.emission_samples,
                                paths=settings.num_vpls if plan.vpl_passes else 0, local=plan.local_batches)
        images = self.session.render_plan(plan, settings, self.progress, self.cancel, self.shared)
        images.pop(SPLIT_KEY, None)
        self.plan.stop = CANCELLED if self.user_cancelled else TIME if self.out_of_time() else COUNTS
        return images

    def round_settings(self, index, counts):
        settings = self.settings
        aa, emission, paths, local = counts["aa"], counts["emission"], counts["paths"], counts["local"]
        return replace(settings, auto_samples=False, time_limit=0.0, distribution=self.plan.distribution,
                       seed=round_seed(settings.seed, index), aa_samples=aa,
                       # make_plan gives at least one emission ray per AA sample.
                       emission_samples=max(emission, 1) if settings.emission_samples else 0,
                       num_vpls=paths, vpl_passes=max(1, min(aa, paths // MIN_PATHS)), interleave_passes=True,
                       use_local=local > 0, local_per_pixel=max(local, 1))

    def rounds(self):
        plan, report, session = self.plan, self.report, self.session
        x0, y0, x1, y1 = self.scene.camera.window
        shape = (y1 - y0, x1 - x0, 3)
        light_passes = {name: _Pass() for name in COUNT_OF}
        # The light group passes' components, averaged as their component is.
        group_passes = {(spec.name, name): _Pass() for spec in light_group_passes(self.scene.light_groups)
                        for name in COUNT_OF}
        # The data passes averaged over all AA samples, weighed by the rounds' AA samples
        # (Emission and Environment, VPL Direct's shares, as its emission rays are); the
        # light passes' split combined as the VPL passes are, then divided by its Colors.
        averaged = {name: _Pass() for name in self.all_rounds if name not in LIGHT_PASSES}
        light_rounds, light_names = LightRounds(), wanted(self.all_rounds)
        self.history = []
        data_images, images = {}, None
        while len(self.history) < MAX_ROUNDS:
            index = len(self.history)
            counts = dict(PILOT_COUNTS) if index < PILOT_ROUNDS else self.next_counts(light_passes)
            if counts is None:
                break
            if not self.uses_global:
                counts.update(paths=0, local=0)
            elif not self.uses_local:
                counts["local"] = 0
            fitted = self.fitting_plan(index, counts)
            if fitted is None:
                plan.stop = MEMORY
                break
            settings, round_plan = fitted
            plan.rounds.append(round_plan)
            before_stage_rays, before_seconds = dict(report.stage_rays), dict(report.seconds)
            started, wall_started = self.clock(), time.perf_counter()
            completed = []
            round_images = session.render_plan(round_plan, settings, self.round_progress(index), self.cancel,
                                               self.shared, parts=True, completed=completed)
            cut = report.stage == "cancelled"
            ran = {DIRECT: counts["aa"], DIRECT_EMISSION: round_plan.emission_samples,
                   GLOBAL: counts["paths"] if round_plan.runs(GLOBAL_STAGE) else 0,
                   LOCAL: counts["local"] if round_plan.runs(LOCAL_STAGE) else 0}
            if cut:
                plan.stop = CANCELLED if self.user_cancelled else TIME
                # The rounds before it make the image, with the passes of the stages this
                # round finished (each an unbiased round of its own); the first round is all
                # there is.
                if index > 0:
                    ran = {name: units if STAGE_OF[name] in completed else 0 for name, units in ran.items()}
                    if not any(ran.values()):
                        plan.rounds.pop()
                        break
            for name, units in ran.items():
                light_passes[name].add(round_images[name], units)
                plan.totals[COUNT_OF[name]] += units
            for key, part in group_passes.items():
                part.add(round_images[key], ran[key[1]])
            for name, average in averaged.items():
                # Emission and Environment come from the emission rays (if any).
                seen_by = DIRECT_EMISSION if name in SEEN and ran[DIRECT_EMISSION] else DIRECT
                average.add(round_images[name], ran[seen_by])
            split = round_images.pop(SPLIT_KEY, None)
            if split is not None:
                light_rounds.add(split, ran[DIRECT], ran[GLOBAL], ran[LOCAL])
            work = {stage: RAY_COST[stage] * (report.stage_rays.get(stage, 0) - before_stage_rays.get(stage, 0))
                    for stage in RAY_COST}
            # The stages' wall seconds in the render's clock (the time limit's).
            seconds, wall = self.clock() - started, time.perf_counter() - wall_started
            in_clock = seconds / wall if wall > 0 else 1.0
            self.history.append(_Round(
                counts={COUNT_OF[name]: units for name, units in ran.items()},
                work={name: work[stage] for name, stage in STAGE_OF.items()},
                stage_seconds={name: in_clock * (report.seconds.get(stage, 0.0) - before_seconds.get(stage, 0.0))
                               for name, stage in STAGE_OF.items()},
                seconds=seconds))
            if index == 0:
                data_images = {name: image for name, image in round_images.items() if name in DATA_PASSES}
            data_images.update({name: average.mean(shape).astype(np.float32) for name, average in averaged.items()})
            if split is not None:
                data_images.update(light_rounds.mean(split).images(light_names, *shape[:2]))
            images = self.images(light_passes, shape, data_images, group_passes)
            self.estimate_error(light_passes, images[COMBINED])
            if self.progress is not None:
                self.progress(self.fraction(), self.status(), images)
            if cut:
                break
        return images if images is not None else self.images(light_passes, shape, data_images, group_passes)

    def fitting_plan(self, index, counts):
        """(settings, plan) of round `index` with `counts`, halved until the plan fits the
        memory budget; None when even the smallest does not. The first round raises the
        ResourceError, before any work."""
        while True:
            settings = self.round_settings(index, counts)
            try:
                plan = make_plan(self.scene, settings, self.session.kept_vpl_bytes,
                                 self.data_passes if index == 0 else self.all_rounds, self.mist)
                # The round's AA samples continue the render's sample sequences.
                return settings, replace(plan, sequence_seed=self.settings.seed, first_sample=self.plan.totals["aa"])
            except ResourceError:
                smaller = {"aa": max(1, counts["aa"] // 2), "emission": counts["emission"] // 2,
                           "paths": max(MIN_PATHS, counts["paths"] // 2), "local": counts["local"] // 2}
                if index == 0 or smaller == counts:
                    if index == 0:
                        raise
                    return None
                counts = smaller

    def images(self, light_passes, shape, data_images, group_passes):
        alpha = np.ones(shape[:2] + (1,), np.float32)
        rgb = {name: p.mean(shape).astype(np.float32) for name, p in light_passes.items()}
        rgb[DIRECT] = rgb[DIRECT] + rgb.pop(DIRECT_EMISSION)
        rgb[COMBINED] = rgb[DIRECT] + rgb[GLOBAL] + rgb[LOCAL]
        parts = {key: p.mean(shape).astype(np.float32) for key, p in group_passes.items()}
        for spec in light_group_passes(self.scene.light_groups):
            rgb[spec.name] = sum(parts[spec.name, name] for name in COUNT_OF)
        out = {name: np.concatenate([image, alpha], axis=2) for name, image in rgb.items()}
        out.update(data_images)
        return out

    # ------------------------------------------------------------------ measuring and splitting
    def estimate_error(self, light_passes, combined):
        # Each pixel is weighted by the lower of its value and its neighbourhood's mean:
        # by its own alone, the weights would be lowest where the noise made a pixel
        # bright; by the blurred image alone, a lamp's radiance would spread over the dark
        # pixels around its outline (most of the Cornell box's direct-light error). Both
        # would underrate the noise.
        image = combined[..., :3].astype(np.float64)
        weight = 1.0 / (np.minimum(image, box_blur(image, WEIGHT_BLUR)) ** 2 + REL_FLOOR)
        self.variances = {name: p.unit_variance(weight) for name, p in light_passes.items() if p.units}
        if all(v is not None for v in self.variances.values()):
            self.plan.error = float(np.sqrt(sum(v / light_passes[name].units for name, v in self.variances.items())))

    def unit_costs(self, paths, seconds=False):
        """Work per unit of each pass (or, with `seconds`, the wall seconds of its stage),
        a local batch's with `paths` light paths in its round."""
        rounds = self.history
        spent = (lambda r: r.stage_seconds) if seconds else (lambda r: r.work)
        costs = {}
        for name in (DIRECT, DIRECT_EMISSION, GLOBAL):
            units = sum(r.counts[COUNT_OF[name]] for r in rounds)
            costs[name] = sum(spent(r)[name] for r in rounds) / units if units else 0.0
        local = [r for r in rounds if r.counts["local"]]
        if local:
            n = np.array([r.counts["paths"] for r in local], float)
            per_batch = np.array([spent(r)[LOCAL] / r.counts["local"] for r in local], float)
            if len(np.unique(n)) > 1:
                (a, b), *_ = np.linalg.lstsq(np.stack([np.ones_like(n), n], axis=1), per_batch, rcond=None)
                a, b = max(a, 0.0), max(b, 0.0)
            else:
                a, b = 0.0, float(per_batch.mean() / max(n[0], 1.0))
            costs[LOCAL] = a + b * paths
        elif self.uses_local:   # not run yet: a prior, so that a time limit leaves room for it
            costs[LOCAL] = LOCAL_PRIOR * costs[DIRECT]
        floor = 1e-9 if seconds else 1.0
        return {name: max(cost, floor) for name, cost in costs.items()}

    def overhead(self):
        """Seconds a round takes besides its stages (the median over the rounds)."""
        return max(float(np.median([r.seconds - sum(r.stage_seconds.values()) for r in self.history])), 0.0)

    def next_counts(self, light_passes):
        """The counts of the next round, or None to stop (plan.stop says why)."""
        settings, plan = self.settings, self.plan
        threshold = settings.noise_threshold
        if self.user_cancelled:
            plan.stop = CANCELLED
            return None
        # The first estimate, from the pilot rounds alone, is too rough to stop on.
        if threshold and plan.error is not None and plan.error <= threshold and len(self.history) > PILOT_ROUNDS:
            plan.stop = NOISE
            return None
        variances = {name: v for name, v in self.variances.items() if v is not None and v > 0}
        if not variances:
            plan.stop = NOISE
            return None
        last_paths = self.history[-1].counts["paths"] or PILOT_COUNTS["paths"]
        # With a time limit the split is by seconds: the rays' work (RAY_COST) weighs the
        # stages' real costs only roughly, and a round the limit cuts loses its unfinished stages.
        costs = self.unit_costs(last_paths, seconds=bool(settings.time_limit))
        spent = sum(costs[name] * light_passes[name].units for name in costs)
        scale = sum(np.sqrt(variances[name] * costs[name]) for name in variances)
        # Totals n_i = k sqrt(v_i / c_i): the noise threshold needs k = scale / threshold^2
        # (sum v_i / n_i = threshold^2); a time limit affords k = cost budget / scale.
        k = scale / threshold ** 2 if threshold else np.inf
        cap = GROWTH * spent
        if settings.time_limit:
            affordable = TIME_MARGIN * (settings.time_limit - self.elapsed() - self.overhead())
            k = min(k, (spent + affordable) / scale)
            cap = min(cap, affordable)
        increments = {name: max(k * np.sqrt(variances.get(name, 0.0) / costs[name]) - light_passes[name].units, 0.0)
                      for name in COUNT_OF if name in costs}
        cost = sum(costs[name] * units for name, units in increments.items())
        if cost > cap > 0:
            increments = {name: units * cap / cost for name, units in increments.items()}
        paths = int(round(increments.get(GLOBAL, 0.0)))
        counts = {"aa": max(1, int(round(increments.get(DIRECT, 0.0)))),
                  "emission": int(round(increments.get(DIRECT_EMISSION, 0.0))),
                  # A round without light paths (nor local VPLs) refines direct light alone.
                  "paths": max(MIN_PATHS, paths) if paths >= MIN_PATHS // 2 else 0,
                  "local": int(round(increments.get(LOCAL, 0.0)))}
        if self.uses_local and light_passes[LOCAL].rounds < 2:
            counts["local"] = max(counts["local"], 1)   # its variance needs two rounds
        if counts["local"]:
            counts["paths"] = max(counts["paths"], MIN_PATHS)   # local VPLs connect to global ones
        if settings.time_limit:
            counts = self.fit_in(counts, costs, affordable)
            if counts is None:
                plan.stop = TIME
                return None
        for count, limit in MAX_TOTAL.items():
            counts[count] = max(min(counts[count], limit - plan.totals[count]), 0)
        if counts["aa"] < 1:
            plan.stop = SAMPLE_LIMIT
            return None
        return counts

    @staticmethod
    def fit_in(counts, costs, affordable):
        """`counts` scaled down to cost at most `affordable`, dropping local batches, then
        light paths, when the least of them does not fit; None when one AA sample does not."""
        def cost(c):
            return sum(costs[name] * c[COUNT_OF[name]] for name in costs)
        if cost(counts) <= affordable:
            return counts
        factor = max(affordable, 0.0) / cost(counts)
        fitted = {"aa": max(1, int(counts["aa"] * factor)), "emission": int(counts["emission"] * factor),
                  "paths": max(MIN_PATHS, int(counts["paths"] * factor)) if counts["paths"] else 0,
                  "local": int(counts["local"] * factor)}
        for fewer in ({"local": 0}, {"local": 0, "paths": 0}):
            if cost(fitted) <= affordable:
                break
            fitted.update(fewer)
        return fitted if cost(fitted) <= affordable else None

    # ------------------------------------------------------------------ progress
    def fraction(self):
        """Share of the render done: the time used of the limit, or the work done of what
        the noise threshold needs (the error falls as 1/sqrt(work))."""
        done = 0.0
        if self.settings.time_limit:
            done = self.elapsed() / self.settings.time_limit
        if self.settings.noise_threshold and self.plan.error:
            done = max(done, (self.settings.noise_threshold / self.plan.error) ** 2)
        return float(min(done, 1.0))

    def status(self):
        text = f"Round {len(self.plan.rounds)}"
        if self.plan.error is not None:
            text += f", noise {self.plan.error:.3g}"
            if self.settings.noise_threshold:
                text += f" of {self.settings.noise_threshold:g}"
        return text

    def round_progress(self, index):
        """The progress callback of round `index`: its texts behind the round's, the
        overall fraction, no partial images (the image is shown once a round is in)."""
        if self.progress is None:
            return None
        before = self.fraction()

        def progress(fraction, text, _partial):
            self.progress(max(before, self.fraction()), f"Round {index + 1}: {text}", None)
        return progress
