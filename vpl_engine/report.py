"""What a render returns: its passes and a typed report of what it did.

The report is filled in as the render goes, so a progress callback (the engine's stats
line, the viewport's status) reads it live; at the end it holds the stages run with
their wall and CPU time, the rays, the VPL counts, the distribution's statistics, the
warnings, the last VPL set (Show VPLs) and what the session reused. A render with
automatic samples (auto.py) fills one report over all its rounds, its AutoPlan as the
plan.
"""
from collections.abc import Mapping
from dataclasses import dataclass, field

from .distribute.contribution import summary as distribution_summary


@dataclass
class RenderReport:
    """plan: the render's Plan. stage: the stage running ("emission", "direct",
    "global", "local"), then "done" or "cancelled". seconds / cpu_seconds: per stage run,
    wall time and the process's CPU time (all threads) it took; stage_rays: the rays
    each traced. rays: rays traced.
    vpls_total: VPLs in the sets made so far; vpls_done: in the sets fully gathered.
    vpl_set: the last VPLSet made (or None). distribution: the rejection / Metropolis
    statistics summed over the passes (distribute.contribution.record; empty for light
    tracing). local_candidates / local_vpls: local VPLs hit / kept and connected, over the
    finished batches; local_batches: batches finished. cut_nodes / cut_points: the
    lightcut gathers' (lightcuts.py) cut nodes over the points they gathered, summed
    over the passes and samples. warnings: the scene's and the
    render's. reused: what the session kept from an earlier render ("accel", "lights":
    bool; "vpl_sets": how many VPL sets)."""
    plan: object
    stage: str = "starting"
    seconds: dict = field(default_factory=dict)
    cpu_seconds: dict = field(default_factory=dict)
    stage_rays: dict = field(default_factory=dict)
    rays: int = 0
    vpls_total: int = 0
    vpls_done: int = 0
    vpl_set: object = None
    distribution: dict = field(default_factory=dict)
    local_candidates: int = 0
    local_vpls: int = 0
    local_batches: int = 0
    cut_nodes: int = 0
    cut_points: int = 0
    warnings: list = field(default_factory=list)
    reused: dict = field(default_factory=dict)

    @property
    def stages_run(self):
        return tuple(self.seconds)

    @property
    def auto(self):
        """The AutoPlan (auto.py) of a render with automatic samples or distribution, else None."""
        from .auto import AutoPlan
        return self.plan if isinstance(self.plan, AutoPlan) else None

    @property
    def memory(self):
        """The plan's estimated peak bytes."""
        return self.plan.memory.total

    @property
    def finished(self):
        return self.stage in ("done", "cancelled")

    def distribution_summary(self):
        """'12.5% accepted, 40% useful' (rejection), '...% moves accepted, b ..., ...% useful'
        (Metropolis), '' for light tracing."""
        return distribution_summary(self.distribution).lstrip(", ")

    def cut_summary(self):
        """'cut 31.2 nodes/point' (the lightcut gathers' mean cut size), '' without them."""
        return f"cut {self.cut_nodes / self.cut_points:.1f} nodes/point" if self.cut_points else ""

    def stage_times(self):
        """'direct 1.2 s (1.9 CPU), global 3.4 s (3.8 CPU)'."""
        return ", ".join(f"{stage} {self.seconds[stage]:.1f} s ({self.cpu_seconds[stage]:.1f} CPU)"
                         for stage in self.seconds)


@dataclass
class RenderResult(Mapping):
    """passes: {pass name: float32 (H, W, 4), a data pass (H, W, its channels)}
    (passes.PASSES); report: a RenderReport.
    The result reads as its passes: result["VPL Direct"], dict(result)."""
    passes: dict
    report: RenderReport

    def __getitem__(self, name):
        return self.passes[name]

    def __iter__(self):
        return iter(self.passes)

    def __len__(self):
        return len(self.passes)
