"""The plan of one render: every decision about what runs and how much, made once before
any work (docs/DESIGN.md 4).

The pipeline runs the plan's stages with its counts and chunks, the memory estimate is
part of it, the progress bar counts its work units, and the viewport and the engine
read it to know what the image will hold. Nothing else decides whether the global or
local component runs, which receivers the global gather leaves to the local one, or how
large the camera-ray chunks are.
"""
from dataclasses import dataclass

import numpy as np

from . import resources
from .data_passes import check_names
from .gather import Connections
from .light_passes import wanted as light_passes_wanted
from .passes import BY_NAME, DENOISING_PASSES, Mist

EMISSION, DIRECT, GLOBAL, LOCAL = "emission", "direct", "global", "local"


@dataclass(frozen=True)
class Plan:
    """stages: the stages that run, in order (EMISSION, DIRECT, GLOBAL, LOCAL).
    aa_samples: camera samples per pixel (direct light, and the G-buffer they shade).
    emission_samples: rays per pixel for the emitters the camera sees (EMISSION), else 0.
    global_samples: the first AA samples at which each VPL pass is gathered (or, with
    interleaving, one of which per pass); samples_per_pass: the AA samples one pass gathers.
    vpl_passes / local_batches: 0 when their stage does not run.
    connections: how the global passes connect points to VPLs, one per pass.
    memory: the MemoryPlan (camera chunk, G-buffer cache, estimated peak).
    chunks: the window's pixel ranges [a, b) one camera-ray chunk covers.
    units: work units of the progress bar (a chunk of one sample, emission, pass or batch).
    data_passes: the data passes (passes.DATA_PASSES) the direct stage records, in the
    table's order; mist: the passes.Mist of the Mist pass.
    sequence_seed, first_sample: the pixels' sample sequences the AA samples take their
    film positions and direct-light numbers from (settings.seed's when None), and the
    place of AA sample 0 in them: the rounds of an automatic render continue one
    sequence, so the samples of all its rounds are stratified together.
    """
    stages: tuple
    aa_samples: int
    emission_samples: int
    global_samples: int
    samples_per_pass: int
    vpl_passes: int
    local_batches: int
    connections: tuple
    memory: resources.MemoryPlan
    chunks: tuple
    units: int
    data_passes: tuple = ()
    mist: Mist = Mist()
    sequence_seed: int = None
    first_sample: int = 0

    def runs(self, stage):
        return stage in self.stages

    @property
    def local_takes_rough_glass(self):
        """Rough glass receivers take their indirect light from the local component alone
        whenever it runs, so the global gather skips them."""
        return self.runs(LOCAL)

    def describe(self):
        """'emission 16 spp, direct 4 spp, global 4 passes at 4 spp, local 1 batches' for reports."""
        parts = [f"{DIRECT} {self.aa_samples} spp"]
        if self.runs(EMISSION):
            parts.insert(0, f"{EMISSION} {self.emission_samples} spp")
        if self.runs(GLOBAL):
            parts.append(f"{GLOBAL} {self.vpl_passes} passes at {self.samples_per_pass} spp")
        if self.runs(LOCAL):
            parts.append(f"{LOCAL} {self.local_batches} batches")
        return ", ".join(parts)


def planned_data_passes(settings, data_passes):
    """The data passes a render with `settings` records: those asked for (`data_passes`,
    checked), and the Denoising Data, the denoiser's guides (denoise.py), when it runs;
    in the table's order."""
    return check_names(tuple(data_passes) + (DENOISING_PASSES if settings.use_denoising else ()))


def make_plan(scene, settings, kept_bytes=0, data_passes=(), mist=None):
    """The Plan of rendering `scene` with `settings` (with `kept_bytes` of VPL sets kept
    by the session) and the data passes `data_passes` (names, with the passes.Mist `mist`
    for the Mist pass; the denoiser's guides are added, planned_data_passes); ResourceError
    (before any work) if it cannot fit the memory budget."""
    data_passes = planned_data_passes(settings, data_passes)
    radius = scene.radius
    uses_global = settings.max_bounces > 0 and settings.num_vpls > 0
    connections = tuple(Connections.of(settings, radius, k) for k in range(settings.vpl_passes)) if uses_global else ()
    # The local component restores what the clamp removed: nothing without a clamp (the
    # first pass has the smallest bound).
    uses_local = settings.use_local and uses_global and bool(np.isfinite(connections[0].bound))
    emission_samples = max(settings.emission_samples, settings.aa_samples) if settings.emission_samples > 0 else 0
    global_samples = min(settings.global_samples or settings.aa_samples, settings.aa_samples)
    samples_per_pass = 1 if settings.interleave_passes else global_samples
    stages = tuple(stage for stage, runs in ((EMISSION, emission_samples > 0), (DIRECT, True),
                                             (GLOBAL, uses_global), (LOCAL, uses_local)) if runs)
    memory = resources.memory_plan(scene, settings, uses_global, uses_local, global_samples, kept_bytes,
                                   sum(BY_NAME[name].channels for name in data_passes),
                                   light_passes=bool(light_passes_wanted(data_passes)))
    x0, y0, x1, y1 = scene.camera.window
    pixels = (x1 - x0) * (y1 - y0)
    step = memory.camera_chunk
    chunks = tuple((a, min(a + step, pixels)) for a in range(0, pixels, step))
    vpl_passes = settings.vpl_passes if uses_global else 0
    local_batches = settings.local_per_pixel if uses_local else 0
    units = len(chunks) * (settings.aa_samples + (emission_samples > 0) + samples_per_pass * vpl_passes
                           + local_batches)
    return Plan(stages=stages, aa_samples=settings.aa_samples, emission_samples=emission_samples,
                global_samples=global_samples, samples_per_pass=samples_per_pass, vpl_passes=vpl_passes,
                local_batches=local_batches, connections=connections,
                memory=memory, chunks=chunks, units=units, data_passes=data_passes,
                mist=Mist() if mist is None else mist)
