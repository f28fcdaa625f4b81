"""VPL rejection sampling (Georgiev & Slusallek 2010; ALGORITHMS.md 3).

Candidates are the VPLs of ordinary light tracing (the same stream as light_tracing.py).
Each is accepted with p_i = min(Phi_i / Phi_v + eps, 1), Phi_i its image contribution at
the camera points (contribution.py), Phi_v the target per-VPL contribution, eps the
contribution floor; an accepted VPL carries alpha_i / (N_p p_i). E[accept / p_i] = 1 for
every candidate, so the set is unbiased with respect to light tracing with the same clamp
for any Phi_v, and rejection never stops the walk: the path goes on from a rejected vertex.

N_p is fixed before tracing (a count-based stopping rule would make it random, a ratio
bias): num_vpls / (the pilot's mean acceptance probability), so that the accepted VPLs
number, in expectation, what light tracing leaves with num_vpls paths. Phi_v = 0 accepts
everything and is light tracing exactly.
"""
import numpy as np

from .. import sampling
from ..vpls import VPLSet
from .contribution import REJECTION, camera_points, image_contributions, record, run_pilot
from .light_tracing import paths_in_set, trace_light_paths

# Light paths walked at once; more are walked in batches from the same stream.
MAX_PATHS_PER_BATCH = 1 << 17


def acceptance_probability(contributions, target, floor):
    """p_i = min(Phi_i / Phi_v + eps, 1); 1 for every candidate when the target is 0."""
    if target <= 0:
        return np.ones(len(contributions))
    return np.minimum(np.asarray(contributions, np.float64) / target + floor, 1.0)


def rejection_vpls(scene, accel, light_sampler, settings, pass_index, stats=None, target=None):
    """The VPL set of pass `pass_index`. `target` is Phi_v in the pilot's units (per light
    path; e.g. stats["target"] of the previous frame of an animation); None estimates it
    from a pilot, 0 accepts every candidate."""
    points = camera_points(scene, accel, settings)
    acceptance = 1.0
    if target is None or target > 0:
        pilot = run_pilot(scene, accel, light_sampler, settings, points, pass_index)
        target = pilot.target if target is None else target
        if len(pilot.contributions) and target > 0:
            acceptance = float(acceptance_probability(pilot.contributions, target, settings.contribution_floor).mean())
    paths_started = round(settings.num_vpls / acceptance)
    count = paths_in_set(paths_started, settings.vpl_passes, pass_index)
    walk = sampling.rng(settings.seed, sampling.STREAM_LIGHT_PATHS, pass_index)
    decide = sampling.rng(settings.seed, sampling.STREAM_DISTRIBUTION, REJECTION, pass_index)
    kept_contributions = []
    candidates = 0

    def select(part, path):
        nonlocal candidates
        # Contributions per light path, as the target's.
        phi = image_contributions(accel, part, points, settings, scene.radius, pass_index) * paths_started
        p = acceptance_probability(phi, target, settings.contribution_floor)
        keep = np.flatnonzero(decide.random(len(part)) < p)
        kept = part.take(keep)
        kept.power = (kept.power / p[keep, None]).astype(np.float32)
        candidates += len(part)
        kept_contributions.append(phi[keep] / p[keep])
        return kept

    batches = [min(MAX_PATHS_PER_BATCH, count - start) for start in range(0, count, MAX_PATHS_PER_BATCH)] or [0]
    vpls = VPLSet.concatenate([trace_light_paths(scene, accel, light_sampler, size, paths_started,
                                                 settings.max_bounces, walk, select) for size in batches])
    contributions = np.concatenate(kept_contributions) if kept_contributions else np.zeros(0)
    record(stats, "REJECTION", contributions, candidates=candidates, accepted=len(vpls), paths=count, target=target)
    return vpls
