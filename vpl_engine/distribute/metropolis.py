"""Metropolis Instant Radiosity (Segovia, Iehl & Peroche 2007; docs/ALGORITHMS.md 4).

State: a light path in primary sample space, the vector u of its random numbers (6 to
start it, 4 per bounce; light_tracing.walk_light_paths turns u into VPLs). Its vertices
get f_d = Phi_d + floor_d: Phi_d the image contribution at the camera points of the VPL
the path leaves at depth d, with the path's own throughput (contribution.py), floor_d =
eps Phi_mean lum(alpha_d) / mean lum(alpha) (eps = metropolis_floor, Phi_mean and the
mean throughput those of the pilot), which keeps every vertex that can light the image
reachable, so the result stays unbiased where the camera points see nothing. It also
bounds the weight of a VPL whose Phi_d the K camera points underestimate (it carries
b / (N f_d)): at eps = 0.02 such VPLs made the Cornell box's VPL Global error 3x light
tracing's, at 0.1 it is light tracing's (bench/distributions.py), while on the door
scene 93-95% of the chains' VPLs stay useful (98% at 0.02). The chains target
F(u) = sum_d f_d(u); each state then yields one VPL, vertex d picked with probability
f_d / F, so (u, d) is distributed as f_d(u) / b, b = int F du. That VPL carries
alpha_d b / (N f_d): every VPL brings the same share b / N of the target to the image and
the set sums to light tracing's estimate.

b is estimated from independent light paths (mean F), and the chains start from states
resampled from those same paths in proportion to F: E[b_hat h(X_0)] = b E_pi[h] exactly,
and the Metropolis steps keep pi, so there is no start-up bias. Each step is a multiple-try
Metropolis step (Liu et al. 2000) with a symmetric proposal: k tries (all chains' tries
are one batch of light paths and one batch of shadow rays), one picked in proportion to F,
k-1 reference points drawn around it, accepted with min(1, sum F(tries) / sum F(references
+ current)). A step is large (independent uniform tries, for ergodicity) with probability
metropolis_large_step, else small (Kelemen et al. 2002 perturbation of every number).
"""
import numpy as np

from .. import sampling
from ..vpls import VPLSet
from .contribution import METROPOLIS_CHAIN, METROPOLIS_POOL, image_contributions, luminance, pass_pilot, record
from .light_tracing import paths_in_set, walk_light_paths

EMISSION_DIMS, BOUNCE_DIMS = 6, 4
# Kelemen's small step perturbs by s2 exp(-log(s2/s1) r): log-uniform in [s1, s2].
SMALL_STEP_RANGE = 16.0
# States recorded per chain: more, shorter chains decorrelate the VPLs (the states of a
# chain cluster), longer ones let each chain spread from its start. Measured on the door
# and Cornell scenes of bench/distributions.py, 4 to 16 states per chain: 4 erred least.
STATES_PER_CHAIN = 4
# Independent light paths that estimate b and seed the chains: this many times the
# pass's light paths, at least MIN_POOL_PATHS (b's error scales the whole pass, and more
# distinct seeds decorrelate the chains). Where few paths reach the image, b's error
# dominates: on bench/distributions.py's door scene at 256 paths, 8x / 1024 erred 5x more
# than 32x / 8192, which costs 30% more time.
POOL_FACTOR, MIN_POOL_PATHS = 32, 8192
# Light paths walked at once when evaluating states.
MAX_PATHS_PER_BATCH = 1 << 15


class _Target:
    """f_d of the vertices of light paths given by their primary samples."""

    def __init__(self, scene, accel, light_sampler, settings, points, pass_index, pilot):
        self.scene, self.accel, self.light_sampler = scene, accel, light_sampler
        self.settings, self.points, self.pass_index = settings, points, pass_index
        self.radius = scene.radius
        # Vertices of average throughput get eps Phi_mean; any positive scale will do when
        # the pilot saw nothing of the image.
        scale = pilot.mean_contribution if pilot.mean_contribution > 0 else 1.0
        self.floor_per_luminance = settings.metropolis_floor * scale / max(pilot.power_luminance, 1e-300)

    def vertices(self, u):
        """(VPLs with their path's throughput, index of the path (row of u) of each, f_d,
        Phi_d) of the light paths of the rows of u."""
        parts = [self._batch(u[start:start + MAX_PATHS_PER_BATCH], start)
                 for start in range(0, max(len(u), 1), MAX_PATHS_PER_BATCH)]
        return (VPLSet.concatenate([p[0] for p in parts]),) + tuple(np.concatenate([p[i] for p in parts])
                                                                    for i in (1, 2, 3))

    def __call__(self, u):
        """F(u) (len(u),) of the light paths of the rows of u."""
        out = np.zeros(len(u))
        for start in range(0, len(u), MAX_PATHS_PER_BATCH):
            _, path, f, _ = self._batch(u[start:start + MAX_PATHS_PER_BATCH], start)
            out += np.bincount(path, weights=f, minlength=len(u))
        return out

    def _batch(self, rows, first):
        paths = [np.zeros(0, np.int64)]

        def keep(part, path):
            paths.append(path + first)
            return part
        vpls = walk_light_paths(self.scene, self.accel, self.light_sampler, rows[:, :EMISSION_DIMS],
                                lambda depth, path: rows[path, EMISSION_DIMS + BOUNCE_DIMS * (depth - 1):
                                                         EMISSION_DIMS + BOUNCE_DIMS * depth],
                                1, self.settings.max_bounces, keep)
        phi = image_contributions(self.accel, vpls, self.points, self.settings, self.radius, self.pass_index)
        return vpls, np.concatenate(paths), phi + self.floor_per_luminance * luminance(vpls.power), phi


def _propose(rng, x, tries, large, step_size):
    """(C, tries, dims) proposals around the states x (C, dims): uniform for the chains
    with `large`, else a small step of every number (symmetric: a random sign, wrapped)."""
    shape = (len(x), tries, x.shape[1])
    uniform = rng.random(shape)
    size = step_size * np.exp(-np.log(SMALL_STEP_RANGE) * rng.random(shape))
    moved = x[:, None, :] + np.where(rng.random(shape) < 0.5, -size, size)
    moved -= np.floor(moved)
    moved = np.where(moved >= 1.0, 0.0, moved)
    return np.where(large[:, None, None], uniform, moved)


def _pick(rng, weights):
    """One column per row of weights (C, k) >= 0 with probability proportional to it."""
    total = weights.sum(axis=1)
    cumulative = np.cumsum(weights, axis=1)
    column = np.sum(cumulative < (rng.random(len(weights)) * total)[:, None], axis=1)
    return np.minimum(column, weights.shape[1] - 1)


def metropolis_vpls(scene, accel, light_sampler, settings, pass_index, stats=None, cancel=None, cache=None):
    """The VPL set of pass `pass_index`: as many VPLs, in expectation, as light tracing
    leaves with this pass's share of num_vpls paths, and its share of the image. Once
    `cancel()` (polled every chain step) is True: an empty set. `cache`: pass_pilot's."""
    paths = paths_in_set(settings.num_vpls, settings.vpl_passes, pass_index)
    dims = EMISSION_DIMS + BOUNCE_DIMS * max(settings.max_bounces - 1, 0)
    pilot = pass_pilot(scene, accel, light_sampler, settings, pass_index, cache)
    target = _Target(scene, accel, light_sampler, settings, pilot.points, pass_index, pilot)
    num_states = round(paths * pilot.vpls_per_path)
    pool = sampling.rng(settings.seed, sampling.STREAM_DISTRIBUTION, METROPOLIS_POOL, pass_index) \
        .random((max(MIN_POOL_PATHS, POOL_FACTOR * paths) if num_states else 0, dims))
    pool_f = target(pool)
    b = float(pool_f.mean()) if len(pool) else 0.0
    if num_states == 0 or b <= 0:
        record(stats, "METROPOLIS", np.zeros(0), proposals=0, accepted_moves=0, b=b)
        return target.vertices(pool[:0])[0]

    rng = sampling.rng(settings.seed, sampling.STREAM_DISTRIBUTION, METROPOLIS_CHAIN, pass_index)
    chains = int(np.clip(num_states // STATES_PER_CHAIN, 1, num_states))
    length = -(-num_states // chains)
    start = rng.choice(len(pool), size=chains, p=pool_f / pool_f.sum())
    x, fx = pool[start], pool_f[start]
    states = np.empty((length, chains, dims))
    states[0] = x
    tries = settings.metropolis_tries
    accepted = 0
    for t in range(1, length):
        if cancel is not None and cancel():
            return target.vertices(pool[:0])[0]
        large = rng.random(chains) < settings.metropolis_large_step
        proposals = _propose(rng, x, tries, large, settings.metropolis_step_size)
        f_proposals = target(proposals.reshape(-1, dims)).reshape(chains, tries)
        chosen = _pick(rng, f_proposals)
        y, fy = proposals[np.arange(chains), chosen], f_proposals[np.arange(chains), chosen]
        references = fx.copy()
        if tries > 1:
            around_y = _propose(rng, y, tries - 1, large, settings.metropolis_step_size)
            references += target(around_y.reshape(-1, dims)).reshape(chains, tries - 1).sum(axis=1)
        move = (rng.random(chains) * references < f_proposals.sum(axis=1)) & (fy > 0)
        x, fx = np.where(move[:, None], y, x), np.where(move, fy, fx)
        states[t] = x
        accepted += int(move.sum())

    vpls, path, f, phi = target.vertices(states.reshape(-1, dims)[:num_states])
    # One vertex per state, picked in proportion to f_d: vertices sorted by state, then
    # a draw within each state's run of the cumulative sum.
    order = np.argsort(path, kind="stable")
    path, f, phi = path[order], f[order], phi[order]
    cumulative = np.cumsum(f)
    first = np.searchsorted(path, np.arange(num_states))
    end = np.searchsorted(path, np.arange(num_states), side="right")
    before = np.where(first > 0, cumulative[np.maximum(first - 1, 0)], 0.0)
    total = np.where(end > first, cumulative[np.maximum(end - 1, 0)] - before, 0.0)
    draw = before + rng.random(num_states) * total
    pick = np.minimum(np.searchsorted(cumulative, draw, side="right"), end - 1)
    valid = (end > first) & (total > 0)
    pick, scale = pick[valid], b / (num_states * f[pick[valid]])
    chosen = vpls.take(order[pick])
    # This pass holds its share of the light paths, as a light-tracing pass would.
    chosen.power = (chosen.power * (scale * paths / settings.num_vpls)[:, None]).astype(np.float32)
    record(stats, "METROPOLIS", phi[pick] * scale * paths / settings.num_vpls,
           proposals=chains * (length - 1), accepted_moves=accepted, b=b)
    return chosen
