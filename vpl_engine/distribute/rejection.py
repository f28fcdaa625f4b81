"""VPL rejection sampling (Georgiev & Slusallek 2010; docs/ALGORITHMS.md 3).

Candidates are the VPLs of ordinary light tracing (the same stream as light_tracing.py).
Each is accepted with p_i = min(Phi_i / Phi_v + eps, 1), Phi_i its image contribution at
the camera points (contribution.py), Phi_v the target per-VPL contribution, eps the
contribution floor; an accepted VPL carries alpha_i / (N_p p_i). E[accept / p_i] = 1 for
every candidate, so the set is unbiased with respect to light tracing with the same clamp
for any Phi_v, and rejection never stops the walk: the path goes on from a rejected vertex.

Phi_v is the paper's Phi / N, the share of the image's total Phi each of the N accepted
VPLs should bring, found from a pilot (equal_share_target). N_p is fixed before tracing
(a count-based stopping rule would make it random, a ratio bias): num_vpls / (the pilot's
mean acceptance probability), so that the accepted VPLs number, in expectation, what light
tracing leaves with num_vpls paths. Phi_v = 0 accepts everything and is light tracing
exactly.
"""
import numpy as np

from .. import sampling
from ..vpls import VPLSet
from .contribution import REJECTION, camera_points, image_contributions, pass_pilot, record
from .light_tracing import MAX_PATHS_PER_BATCH, paths_in_set, trace_light_paths

BISECTION_STEPS = 60


def acceptance_probability(contributions, target, floor):
    """p_i = min(Phi_i / Phi_v + eps, 1); 1 for every candidate when the target is 0."""
    if target <= 0:
        return np.ones(len(contributions))
    return np.minimum(np.asarray(contributions, np.float64) / target + floor, 1.0)


def equal_share_target(contributions, floor):
    """Phi_v = Phi / N for candidates with these contributions (same units): with the
    acceptance a(Phi_v) = mean p_i, N = candidates * a, so Phi_v * a(Phi_v) = mean Phi_i,
    i.e. mean(min(Phi_i + eps Phi_v, Phi_v)) = mean Phi_i, whose left side grows with Phi_v
    from below the right side at Phi_v = mean Phi_i to above it at max Phi_i / (1 - eps).
    0 (accept all) when the contributions are all 0."""
    phi = np.asarray(contributions, np.float64)
    mean = phi.mean() if len(phi) else 0.0
    if mean <= 0 or floor >= 1:
        return float(mean)
    low, high = mean, phi.max() / (1.0 - floor)
    for _ in range(BISECTION_STEPS):
        middle = 0.5 * (low + high)
        if np.minimum(phi + floor * middle, middle).mean() < mean:
            low = middle
        else:
            high = middle
    return float(high)


def rejection_vpls(scene, accel, light_sampler, settings, pass_index, stats=None, target=None, cancel=None,
                   cache=None):
    """The VPL set of pass `pass_index`. `target` is Phi_v in per-light-path units (as
    stats["target"]; e.g. that of the previous frame of an animation); None finds it from
    a pilot, 0 accepts every candidate. `cache`: pass_pilot's."""
    acceptance = 1.0
    if target is not None and target <= 0:
        points = camera_points(scene, accel, settings)
    else:
        pilot = pass_pilot(scene, accel, light_sampler, settings, pass_index, cache)
        points = pilot.points
        if target is None:
            target = equal_share_target(pilot.contributions, settings.contribution_floor)
        if len(pilot.contributions) and target > 0:
            acceptance = float(acceptance_probability(pilot.contributions, target, settings.contribution_floor).mean())
    paths_started = round(settings.num_vpls / acceptance)
    count = paths_in_set(paths_started, settings.vpl_passes, pass_index)
    walk = sampling.rng(settings.seed, sampling.STREAM_LIGHT_PATHS, pass_index)
    decide = sampling.rng(settings.seed, sampling.STREAM_DISTRIBUTION, REJECTION, pass_index)
    radius = scene.radius
    kept_contributions = []
    candidates = 0

    def select(part, path):
        nonlocal candidates
        # Per light path, as the target.
        phi = image_contributions(accel, part, points, settings, radius, pass_index) * paths_started
        p = acceptance_probability(phi, target, settings.contribution_floor)
        keep = np.flatnonzero(decide.random(len(part)) < p)
        kept = part.take(keep)
        kept.power = (kept.power / p[keep, None]).astype(np.float32)
        candidates += len(part)
        kept_contributions.append(phi[keep] / p[keep])
        return kept

    batches = [min(MAX_PATHS_PER_BATCH, count - start) for start in range(0, count, MAX_PATHS_PER_BATCH)] or [0]
    # Once cancel() is True: the batches walked so far.
    vpls = VPLSet.concatenate([trace_light_paths(scene, accel, light_sampler, size, paths_started,
                                                 settings.max_bounces, walk, select) for i, size in enumerate(batches)
                               if i == 0 or cancel is None or not cancel()])
    contributions = np.concatenate(kept_contributions) if kept_contributions else np.zeros(0)
    record(stats, "REJECTION", contributions, candidates=candidates, accepted=len(vpls), paths=count, target=target)
    return vpls
