"""The image contribution of VPLs estimated at K camera points (docs/ALGORITHMS.md 3, step 1),
the pilot that sets the per-VPL target of rejection sampling and Metropolis, and their stats.

Phi_i = sqrt((P/K) sum_k lum(c_ik^2)), c_ik = f_x f_y min(G, b) V alpha_i (RGB, squared
per channel) over the primary hits x_k of K random pixels of the frame (P pixels), with
the clamp of the final gather: the root of the VPL's summed squared pixel contributions,
not the paper's sum (P/K) sum_k lum(c_ik). For an expected number of VPLs, the pixels'
summed variance sum_p sum_i c_ip^2 (1/p_i - 1) is least with p_i proportional to
sqrt(sum_p c_ip^2) (a Lagrange multiplier: c^2 / p_i^2 the same for all i), for a
rejection's acceptance as for a Metropolis density; the sum undervalues VPLs that light
a few pixels brightly against those that light many dimly (the Glossy-Floor box's panel,
lit through its glass from the 1 cm gap above it: its VPL Global variance fell by a
third at the 5 s bench settings).
The connection is symmetric in its two ends, so the gather itself evaluates it with the
roles swapped: the VPLs are its receivers and the camera points its lights, of unit
power. Rays that miss or hit a delta surface count among the K with zero contribution.
The estimate is rough; the methods stay unbiased whatever its accuracy.

With `relative_contributions` (the default) the pilot weights camera point k by
C_mean / (C_k + RELATIVE_FLOOR C_mean), C_k the luminance of its pixel's estimated value
(emission + direct light + the pilot VPLs' global light). Phi_i then measures the VPL's
share of the pixels it lights rather than its absolute light: relative errors are what
the eye (and rel-MSE) sees, and an absolute Phi crowds the VPLs onto the brightly lit
parts of the image at the expense of the dim ones. Off, Phi measures absolute light.
"""
from dataclasses import dataclass, replace
import numpy as np

from .. import bsdf, sampling
from ..camera import camera_rays
from ..direct import direct_lighting
from ..gather import Connections, gather, scale_free_bound
from ..surface import SurfacePoints, interaction, ray_offset, take_hits
from ..vpls import VPLSet
from .light_tracing import trace_light_paths

LUMINANCE = np.array([0.2126, 0.7152, 0.0722])     # Rec. 709, scene-linear
# A VPL is useful when its contribution to the image is above this share of the average.
USEFUL_SHARE = 0.01
# The pilot traces this share of num_vpls light paths, within the bounds.
PILOT_SHARE, MIN_PILOT_PATHS, MAX_PILOT_PATHS = 0.1, 512, 16384
# Estimates of at most this many (VPL, camera point) pairs run on the calling thread.
SERIAL_PAIRS = 1 << 16
# Sub-streams of sampling.STREAM_DISTRIBUTION.
CAMERA_POINTS, PILOT, REJECTION, METROPOLIS_POOL, METROPOLIS_CHAIN, PIXEL_ESTIMATE = range(6)
# Relative contributions: a camera point's weight is at most 1 / RELATIVE_FLOOR times that
# of a point of average brightness (dark pixels, or pixels the pilot saw no light at, do
# not take every VPL), and its direct light is estimated with this many samples.
RELATIVE_FLOOR, PIXEL_DIRECT_SAMPLES = 0.1, 4


def luminance(rgb):
    return np.asarray(rgb, np.float64) @ LUMINANCE


@dataclass
class CameraPoints:
    lights: VPLSet    # the non-delta primary hits as lights of the swapped gather, power = weight
    pixels: int       # P, pixels of the full frame
    samples: int      # K, camera rays traced
    surface: SurfacePoints   # the same hits as receivers
    rays: tuple       # (origins, directions, tmax) of their camera rays


def camera_points(scene, accel, settings):
    """Primary hits of `settings.camera_points` uniformly random points of the full frame,
    from a stream of their own (the same for every pass). The full frame, not the render
    window, so that a border render gets the VPLs of the full frame, as light tracing."""
    camera = scene.camera
    u = sampling.rng(settings.seed, sampling.STREAM_DISTRIBUTION, CAMERA_POINTS).random((settings.camera_points, 2))
    origins, directions, tmax = camera_rays(camera, u[:, 0] * camera.width, u[:, 1] * camera.height)
    hits = accel.intersect(origins, directions, 0.0, tmax)
    rows = np.flatnonzero(hits.hit)
    points = interaction(scene, take_hits(hits, rows), origins[rows], directions[rows])
    shaded = np.flatnonzero(~bsdf.is_delta(points.params))
    points, rows = points.take(shaded), rows[shaded]
    n = len(points)
    lights = VPLSet(points.position.astype(np.float32), points.normal.astype(np.float32),
                    points.wo.astype(np.float32), np.ones((n, 3), np.float32), points.params, np.zeros(n, np.int32))
    return CameraPoints(lights, camera.width * camera.height, settings.camera_points, points,
                        (origins[rows], directions[rows], tmax[rows]))


def relative_weights(scene, accel, light_sampler, settings, points, vpls, paths, pass_index):
    """(K,) weights C_mean / (C_k + RELATIVE_FLOOR C_mean) of the camera points, C_k the
    luminance of emission + direct light + the global light of `vpls` (powers per path, of
    `paths` light paths) there; all 1 when the points see no light."""
    surface, (origins, directions, tmax) = points.surface, points.rays
    n = len(surface)
    if n == 0:
        return np.ones(0)
    u = sampling.rng(settings.seed, sampling.STREAM_DISTRIBUTION, PIXEL_ESTIMATE).random((6 * PIXEL_DIRECT_SAMPLES, n))
    value = direct_lighting(accel, light_sampler, surface, lambda dim: u[dim], PIXEL_DIRECT_SAMPLES,
                            ray_offset(scene.radius))
    value += light_sampler.emitted(origins, directions, accel.intersect(origins, directions, 0.0, tmax), tmax,
                                   camera=True)
    if len(vpls) and paths:
        per_path = replace(vpls, power=(vpls.power / paths).astype(np.float32))
        connections = _estimate_connections(settings, scene.radius, pass_index, n * len(vpls))
        value += gather(accel, per_path, surface, connections, scene.radius, pass_index)
    c = luminance(value)
    c = np.where(np.isfinite(c), np.maximum(c, 0.0), 0.0)
    mean = c.mean()
    return mean / (c + RELATIVE_FLOOR * mean) if mean > 0 else np.ones(n)


def _estimate_connections(settings, scene_radius, pass_index, pairs):
    """The connections of the estimate: those of the render's pass, except that spherical
    lights are estimated as VPLs clamped at their own scale, 1/r^2 (VSLs stay bounded
    there, unclamped VPLs would not), and that few pairs run on the calling thread
    (starting workers would cost more)."""
    connections = Connections.of(settings, scene_radius, pass_index)
    if connections.spherical:
        connections = replace(connections, bound=scale_free_bound(settings.vsl_radius, scene_radius), vsl_radius=0.0)
    if pairs <= SERIAL_PAIRS:
        connections = replace(connections, threads=1)
    return connections


def image_contributions(accel, vpls, points, settings, scene_radius, pass_index):
    """(N,) float64 Phi of each VPL of `vpls`, in the units of its power: the root of the
    sum over the frame's pixels of the squared luminance it adds to them."""
    n = len(vpls)
    if n == 0 or len(points.lights) == 0:
        return np.zeros(n)
    receivers = SurfacePoints(vpls.position, vpls.normal, vpls.normal, vpls.incoming, vpls.params,
                              np.zeros(n, np.int32), np.full(n, -1, np.int64), np.ones((n, 3)))
    squares = gather(accel, points.lights, receivers,
                     _estimate_connections(settings, scene_radius, pass_index, n * len(points.lights)),
                     scene_radius, pass_index, transposed=True, squared=True, from_emitter=vpls.depth == 1)
    phi = np.sqrt(luminance(squares.astype(np.float64) * np.square(vpls.power.astype(np.float64)))
                  * (points.pixels / points.samples))
    # Absurd emitter strengths can overflow float32 in the gather; such a VPL gets no
    # preference (Phi 0) rather than poisoning the acceptance and chain statistics.
    return np.where(np.isfinite(phi), phi, 0.0)


@dataclass
class Pilot:
    mean_contribution: float  # mean Phi of the pilot VPLs, each with its path's own throughput
    vpls_per_path: float      # VPLs a light path leaves on average
    power_luminance: float    # mean lum(throughput) of the pilot VPLs
    contributions: np.ndarray
    points: CameraPoints      # the camera points, weighted when contributions are relative


def run_pilot(scene, accel, light_sampler, settings, points, pass_index):
    """A small light-tracing set from its own stream, powers not divided by the path count
    (its Phi are per-path quantities, comparable across passes and sets of any size). Its
    `points` are the ones every later contribution of the pass is measured at."""
    paths = int(np.clip(round(PILOT_SHARE * settings.num_vpls), MIN_PILOT_PATHS, MAX_PILOT_PATHS))
    stream = sampling.rng(settings.seed, sampling.STREAM_DISTRIBUTION, PILOT)
    vpls = trace_light_paths(scene, accel, light_sampler, paths, 1, settings.max_bounces, stream)
    if settings.relative_contributions:
        weights = relative_weights(scene, accel, light_sampler, settings, points, vpls, paths, pass_index)
        lights = replace(points.lights, power=np.repeat(weights[:, None], 3, axis=1).astype(np.float32))
        points = replace(points, lights=lights)
    phi = image_contributions(accel, vpls, points, settings, scene.radius, pass_index)
    if len(vpls) == 0:
        return Pilot(0.0, 0.0, 0.0, phi, points)
    return Pilot(float(phi.mean()), len(vpls) / paths, float(luminance(vpls.power).mean()), phi, points)


def pass_pilot(scene, accel, light_sampler, settings, pass_index, cache=None):
    """run_pilot() at the camera points, for pass `pass_index`. Both come from streams of
    their own, the same in every pass: they differ between passes only by a progressive
    clamp, so with `cache` (a dict kept over the passes of one render) they are made once."""
    key = None if settings.progressive_clamp else "pilot"
    if cache is not None and key in cache:
        return cache[key]
    pilot = run_pilot(scene, accel, light_sampler, settings, camera_points(scene, accel, settings), pass_index)
    if cache is not None and key is not None:
        cache[key] = pilot
    return pilot


def useful_count(contributions):
    """VPLs whose contribution is above USEFUL_SHARE of the average of the set."""
    contributions = np.asarray(contributions, np.float64)
    if len(contributions) == 0:
        return 0
    return int(np.count_nonzero(contributions > USEFUL_SHARE * contributions.mean()))


def record(stats, method, contributions, **counts):
    """Add one pass to `stats` (a dict, or None): counts are summed over passes, `target`
    and `b` are averaged, and the rates are derived from the sums."""
    if stats is None:
        return
    stats["method"] = method
    stats["passes"] = stats.get("passes", 0) + 1
    counts.update(vpls=len(contributions), useful_vpls=useful_count(contributions))
    for key, value in counts.items():
        if key in ("target", "b"):
            stats[key + "_sum"] = stats.get(key + "_sum", 0.0) + float(value)
            stats[key] = stats[key + "_sum"] / stats["passes"]
        else:
            stats[key] = stats.get(key, 0) + value
    stats["useful_fraction"] = stats["useful_vpls"] / max(stats["vpls"], 1)
    if "candidates" in stats:
        stats["acceptance_rate"] = stats["accepted"] / max(stats["candidates"], 1)
    if "proposals" in stats:
        stats["acceptance_ratio"] = stats["accepted_moves"] / max(stats["proposals"], 1)


def summary(stats):
    """The stats line's part for the distribution ('' for light tracing)."""
    if not stats:
        return ""
    useful = f"{100 * stats['useful_fraction']:.0f}% useful"
    if stats["method"] == "REJECTION":
        return f", {100 * stats['acceptance_rate']:.1f}% accepted, {useful}"
    return f", {100 * stats['acceptance_ratio']:.0f}% moves accepted, b {stats['b']:.3g}, {useful}"
