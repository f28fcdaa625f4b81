"""Emitters: sampling for next-event estimation and for light tracing, and emission
found by rays.

Units are Cycles' (docs/BLENDER.md 1), as stored in scene.Lights:
- point/spot: intensity I W/sr. Radius r > 0 makes a sphere of uniform radiance
  I / (pi r^2) (same far field), seen from inside as well (a point inside gets that
  radiance from every direction, without spot attenuation, as Cycles). With Cycles'
  "Soft Falloff" (point_soft_falloff) the light is instead a disk of radius r and the
  same radiance facing whichever point it lights (Cycles' point.h), so the irradiance
  is about I cos / (d^2 + r^2) and stays finite at d = 0. Light tracing cannot start
  paths on a disk that depends on the receiver: soft lights emit from their centre and
  EmissionSample.first_hit_factor() applies d^2 / (d^2 + r^2) at the first hit (exact
  where the disk is above the receiver's horizon, hard-edged shadows). Paths of (hard)
  sphere lights leave the sphere outwards: what a sphere sheds on geometry inside it
  reaches the direct light only, not the VPLs.
  Spots are not renormalised by their cone; the attenuation is Cycles'
  smoothstep((cos_theta - cos_half) * spot_smooth) with
  spot_smooth = 1 / ((1 - cos_half) * spot_blend) (Cycles' light.cpp), a hard edge when
  spot_smooth is 0 (blend 0); cos_theta is measured between the spot axis and the
  emission direction (for a sphere spot: the direction of the ray leaving the sphere).
  Cycles measures it in the light's scaled frame; non-uniform light scale is ignored.
- area: one-sided Lambertian rectangle or ellipse, radiance L.
- sun: irradiance E on a facing surface, a disk of angular radius sun_half_angle with
  radiance E / (2 pi (1 - cos half)) (a delta direction when the angle is 0).
- emissive triangles: radiance = material emission, both sides (as Cycles). Next-event
  estimation samples a triangle uniformly in the solid angle it subtends (Arvo 1995)
  where the receiver is nearer its plane than its longest edge is long (Cycles' choice),
  else uniformly in area: near a big emitter (the ceiling 1 cm above a Cornell box's
  lamp) area sampling's 1/d^2 makes the direct light the noisiest part of the image.
- world: a lat-long radiance map (environment.py, docs/ALGORITHMS.md 12). Next-event
  estimation draws directions from the cosine about the receiver's normal for a
  constant map, else from the map's own distribution (as Cycles: MIS with the BSDF's
  samples covers what the map's distribution puts below the receiver's horizon); light
  paths start on the map's distribution. Camera rays see the map's camera version.

Lights are transparent to rays, as in Cycles: shadow rays ignore analytic lights, and
a ray collects the emission of every area / sphere light it passes before its hit.
Camera rays (emitted(camera=True), the primary rays only: Cycles' camera visibility
does not reach through mirrors or glass) skip the lights whose *_visible_camera is off.
Light tracing chooses emitters in proportion to their flux (mean over RGB). Next-event
estimation chooses them by a light tree (light_tree.py, docs/ALGORITHMS.md 10) for the
receiving point; suns and the world keep their flux share of the choice.
"""
from dataclasses import dataclass
import numpy as np

from . import sampling
from .light_groups import slot_of
from .light_tree import LightTree

KIND_POINT, KIND_AREA, KIND_SUN, KIND_TRIANGLE, KIND_WORLD = range(5)


@dataclass
class DirectSample:
    wi: np.ndarray                  # (N,3) unit direction towards the emitter
    distance: np.ndarray            # (N,) to the sampled point, inf for sun / world
    radiance_over_pdf: np.ndarray   # (N,3) Le / pdf_w, zero if the point is not lit by it
    pdf_w: np.ndarray               # (N,) solid-angle pdf incl. the emitter choice; 0 for delta emitters
    delta: np.ndarray               # (N,) bool: point light or zero-angle sun (no MIS)
    cos_light: np.ndarray           # (N,) |cos| between wi and the emitter's surface (1 for point, sun, world)
    emitter: np.ndarray = None      # (N,) the emitter chosen (index into the emitter table), -1 for none

    def shadow_length(self, eps):
        """(N,) length of the shadow ray from the receiver (its origin offset by eps) that
        stops eps short of the emitter's surface, measured along the emitter's normal: at
        grazing angles an offset along the ray alone would end inside a mesh emitter (or a
        surface an area light lies on) and find it as the occluder. inf for sun / world."""
        return np.maximum(self.distance - eps - eps / np.maximum(self.cos_light, 1e-3), 0.0)


@dataclass
class EmissionSample:
    origin: np.ndarray     # (N,3) on the emitter (offset it before tracing), upstream disk for sun/world
    direction: np.ndarray  # (N,3) unit
    normal: np.ndarray     # (N,3) emitting-side normal, zero for point/spot/sun/world
    weight: np.ndarray     # (N,3) Le |cos| / (p_choose p_area p_dir): alpha_0 of docs/ALGORITHMS.md 1.1
    falloff_center: np.ndarray   # (N,3) soft-falloff light centre (see first_hit_factor)
    falloff_radius2: np.ndarray  # (N,) its radius^2; 0 for every other emitter
    emitter: np.ndarray = None   # (N,) the emitter each path starts from (index into the emitter table)

    def first_hit_factor(self, index, position):
        """(len(index),) factor for the weight of paths `index` at their first hit
        `position`: d^2 / (d^2 + r^2) for soft-falloff lights (d = distance to the light's
        centre), 1 for all other emitters. Light tracers multiply it in once, at depth 1."""
        r2 = self.falloff_radius2[index]
        d2 = np.sum((np.asarray(position, np.float64) - self.falloff_center[index]) ** 2, axis=1)
        return np.where(r2 > 0, d2 / np.maximum(d2 + r2, 1e-300), 1.0)


@dataclass
class EmitterHit:
    """What a ray from `position` in direction wi hit, for pdf_direct()."""
    emitter: np.ndarray    # (N,) index into the emitter table
    distance: np.ndarray   # (N,) distance to the hit point (area lights, triangles)
    cos_light: np.ndarray  # (N,) |cos| between wi and the emitter's normal (area lights, triangles)
    normal: np.ndarray     # (N,3) receiver's normal (the light tree's choice and world sampling depend on it)


def _dot(a, b):
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def _mean(c):
    return (c[..., 0] + c[..., 1] + c[..., 2]) * (1.0 / 3.0)


def _one_minus_cos(half_angle):
    s = np.sin(0.5 * np.asarray(half_angle, np.float64))
    return 2.0 * s * s


def spot_attenuation(cos_theta, cos_half, smooth):
    """Cycles' spot falloff; 1 everywhere for point lights (cos_half = -1)."""
    t = cos_theta - cos_half
    x = np.clip(t * smooth, 0.0, 1.0)
    soft = x * x * (3.0 - 2.0 * x)
    attenuation = np.where(smooth > 0, soft, (t > 0).astype(np.float64))
    return np.where(cos_half <= -1.0, 1.0, attenuation)


def _one_minus_cos_from_sin2(sin2):
    """1 - cos for sin^2 of an angle below 90 degrees, without cancellation."""
    return sin2 / (1.0 + np.sqrt(np.maximum(0.0, 1.0 - sin2)))


def _cone_around(axis, u1, u2, one_minus_cos_max):
    """Uniform directions in the cone around unit axes; pdf 1 / (2 pi one_minus_cos_max)."""
    z = 1.0 - u1 * one_minus_cos_max
    r = np.sqrt(np.maximum(0.0, u1 * one_minus_cos_max * (2.0 - u1 * one_minus_cos_max)))
    phi = 2.0 * np.pi * u2
    return sampling.to_world(np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1), axis)


def _receiver_directions(normal, u1, u2):
    """Directions cosine-weighted about the receivers' normals (uniform over the sphere
    where the normal is zero) and their solid-angle pdfs; _receiver_pdf() is the pdf."""
    has_normal = _dot(normal, normal) > 0
    safe_n = np.where(has_normal[:, None], normal, np.array([0.0, 0.0, 1.0]))
    hemi = sampling.to_world(sampling.cosine_hemisphere(u1, u2), safe_n)
    w = np.where(has_normal[:, None], hemi, sampling.uniform_sphere(u1, u2))
    return w, _receiver_pdf(normal, w)


# Below this solid angle a triangle is sampled by area even near its plane (Arvo's
# construction loses its precision as the spherical triangle degenerates).
MIN_SOLID_ANGLE = 1e-4


def _length(v):
    return np.sqrt(np.einsum("ij,ij->i", v, v))     # np.linalg.norm is ~3x slower on (N,3) rows


def _normalized(v):
    return v / np.maximum(_length(v), 1e-300)[:, None]


def _cross(a, b):
    # np.cross is ~2x slower on (N,3) rows.
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)


def _solid_angle_sampled(x, corners):
    """(use, solid angle (N,), unit directions to the corners (3 of (N,3))) of triangles
    `corners` (N,3,3) seen from x (N,3): whether sample_direct samples them by solid angle
    (the receiver nearer the plane than the longest edge is long, and a solid angle above
    MIN_SOLID_ANGLE), and the solid angle (Van Oosterom & Strackee 1983)."""
    edges = corners[:, [1, 2, 0]] - corners
    longest2 = np.max(np.sum(edges * edges, axis=2), axis=1)
    plane = _cross(edges[:, 0], -edges[:, 2])
    height2 = _dot(plane, corners[:, 0] - x) ** 2 / np.maximum(_dot(plane, plane), 1e-300)
    a, b, c = (_normalized(corners[:, k] - x) for k in range(3))
    omega = 2.0 * np.arctan2(np.abs(_dot(a, _cross(b, c))), 1.0 + _dot(a, b) + _dot(b, c) + _dot(c, a))
    return (longest2 > height2) & (omega > MIN_SOLID_ANGLE), omega, (a, b, c)


def _sample_spherical_triangle(a, b, c, u1, u2):
    """Unit directions uniform in the solid angle of spherical triangles with unit corner
    directions a, b, c (Arvo 1995, "Stratified Sampling of Spherical Triangles", in PBRT
    v4's formulation)."""
    n_ab, n_bc, n_ca = (_normalized(_cross(p, q)) for p, q in ((a, b), (b, c), (c, a)))

    def angle(p, q):    # between unit vectors, accurate near 0 and pi
        return 2.0 * np.arctan2(_length(p - q), _length(p + q))
    alpha, beta, gamma = angle(n_ab, -n_ca), angle(n_bc, -n_ab), angle(n_ca, -n_bc)
    area_pi = np.pi + u1 * (alpha + beta + gamma - np.pi)       # the sub-triangle's area + pi
    cos_alpha, sin_alpha = np.cos(alpha), np.sin(alpha)
    sin_phi = np.sin(area_pi) * cos_alpha - np.cos(area_pi) * sin_alpha
    cos_phi = np.cos(area_pi) * cos_alpha + np.sin(area_pi) * sin_alpha
    k1 = cos_phi + cos_alpha
    k2 = sin_phi - sin_alpha * _dot(a, b)
    cos_bp = (k2 + (k2 * cos_phi - k1 * sin_phi) * cos_alpha) / np.where(
        (denom := (k2 * sin_phi + k1 * cos_phi) * sin_alpha) != 0, denom, 1e-300)
    cos_bp = np.clip(cos_bp, -1.0, 1.0)
    c_prime = cos_bp[:, None] * a + np.sqrt(1.0 - cos_bp * cos_bp)[:, None] * _normalized(c - _dot(c, a)[:, None] * a)
    cos_theta = 1.0 - u2 * (1.0 - _dot(c_prime, b))
    sin_theta = np.sqrt(np.maximum(0.0, 1.0 - cos_theta * cos_theta))
    return _normalized(cos_theta[:, None] * b
                       + sin_theta[:, None] * _normalized(c_prime - _dot(c_prime, b)[:, None] * b))


class _SphericalRectangle:
    """Rectangles (centres, half-extent axes u, v (N,3)) seen from points x (N,3) as
    spherical rectangles, sampled uniformly in solid angle (Urena et al. 2013, "An
    Area-Preserving Parametrization for Spherical Rectangles", with Cycles' asin form of
    the angles, which keeps small ones precise). `solid_angle` (N,); `use`: where it is
    above MIN_SOLID_ANGLE (elsewhere the rectangle is sampled by area, as a triangle is)."""

    def __init__(self, x, center, u, v):
        len_u, len_v = 2.0 * _length(u), 2.0 * _length(v)
        self.ax, self.ay = u / (0.5 * len_u)[:, None], v / (0.5 * len_v)[:, None]
        az = _cross(self.ax, self.ay)
        to = center - x
        z0 = _dot(to, az)
        flip = z0 > 0                       # z points away from the rectangle
        self.az, self.z0 = np.where(flip[:, None], -az, az), np.where(flip, -z0, z0)
        xc, yc = _dot(to, self.ax), _dot(to, self.ay)
        self.x0, self.x1, self.y0, self.y1 = xc - 0.5 * len_u, xc + 0.5 * len_u, yc - 0.5 * len_v, yc + 0.5 * len_v
        nz = np.stack([-self.y0, self.x1, self.y1, -self.x0])
        nz = nz / np.sqrt(nz * nz + self.z0 * self.z0)
        self.b0, self.b1 = nz[0], nz[2]
        g = [np.arcsin(np.clip(-nz[k] * nz[(k + 1) % 4], -1.0, 1.0)) for k in range(4)]
        self.g23 = g[2] + g[3]
        self.solid_angle = -(g[0] + g[1] + g[2] + g[3])
        self.use = self.solid_angle > MIN_SOLID_ANGLE
        self.x = x

    def sample(self, rows, u1, u2):
        """Points (len(rows),3) on rectangles `rows`, uniform in their solid angle."""
        b0, b1, z0 = self.b0[rows], self.b1[rows], self.z0[rows]
        x0, x1, y0, y1 = self.x0[rows], self.x1[rows], self.y0[rows], self.y1[rows]
        au = u1 * self.solid_angle[rows] + self.g23[rows]
        sin_au = np.sin(au)
        fu = (np.cos(au) * b0 + b1) / np.where(sin_au != 0, sin_au, 1e-300)
        cu = np.clip(np.copysign(1.0 / np.sqrt(fu * fu + b0 * b0), fu), -1.0, 1.0)
        xu = np.clip(-(cu * z0) / np.maximum(np.sqrt(1.0 - cu * cu), 1e-12), x0, x1)
        d2 = xu * xu + z0 * z0
        h0, h1 = y0 / np.sqrt(d2 + y0 * y0), y1 / np.sqrt(d2 + y1 * y1)
        hv = h0 + u2 * (h1 - h0)
        hv2 = hv * hv
        yv = np.where(hv2 < 1.0 - 1e-12, hv * np.sqrt(d2 / np.maximum(1.0 - hv2, 1e-300)), y1)
        return self.x[rows] + xu[:, None] * self.ax[rows] + yv[:, None] * self.ay[rows] + z0[:, None] * self.az[rows]


def _receiver_pdf(normal, w):
    has_normal = _dot(normal, normal) > 0
    return np.where(has_normal, np.maximum(_dot(w, normal), 0.0) / np.pi, 0.25 / np.pi)


class LightSampler:
    def __init__(self, scene, light_tree=True):
        """light_tree=False: next-event estimation chooses emitters by flux alone (the
        baseline the tree is measured against)."""
        lights = scene.lights
        self.scene = scene
        self.lights = lights
        lo, hi = scene.bounds
        self.center = 0.5 * (lo.astype(np.float64) + hi.astype(np.float64))
        self.radius = scene.radius
        self.point_radius = lights.point_radius.astype(np.float64)
        self.point_soft = lights.point_soft_falloff & (self.point_radius > 0)
        half_extents = np.linalg.norm(lights.area_u, axis=1) * np.linalg.norm(lights.area_v, axis=1)
        self.area_area = np.where(lights.area_ellipse, np.pi, 4.0) * half_extents
        self.sun_one_minus_cos = _one_minus_cos(lights.sun_half_angle)
        self.sun_radiance = lights.sun_irradiance / np.where(
            self.sun_one_minus_cos > 0, 2 * np.pi * self.sun_one_minus_cos, 1.0)[:, None]
        tris = scene.emissive_triangles.astype(np.int64)
        self.triangle_radiance = scene.materials.emission[scene.triangle_material[tris]].astype(np.float64)
        self.environment = scene.world
        has_world = not self.environment.is_black

        spot_cone = np.where(lights.point_cos_half <= -1, 2.0, 1.0 - lights.point_cos_half)
        R2 = self.radius ** 2
        powers = [2 * np.pi * spot_cone[:, None] * lights.point_intensity,
                  np.pi * self.area_area[:, None] * lights.area_radiance,
                  np.pi * R2 * lights.sun_irradiance,
                  2 * np.pi * scene.triangle_area[tris][:, None] * self.triangle_radiance,
                  np.pi * R2 * self.environment.integral[None, :]]
        counts = [lights.num_points, lights.num_areas, lights.num_suns, len(tris), int(has_world)]
        self.kind = np.concatenate([np.full(c, k, np.int64) for k, c in enumerate(counts)])
        self.index = np.concatenate([np.arange(c) for c in counts]).astype(np.int64)
        self.power = np.concatenate([p.reshape(-1, 3)[:c] for p, c in zip(powers, counts)]).astype(np.float64)
        areas = [np.zeros(counts[0]), self.area_area, np.zeros(counts[2]), scene.triangle_area[tris], np.zeros(counts[4])]
        self.emitter_area = np.concatenate(areas).astype(np.float64)
        self.emitter_delta = np.concatenate([self.point_radius <= 0, np.zeros(counts[1], bool),
                                             self.sun_one_minus_cos <= 0, np.zeros(counts[3] + counts[4], bool)])
        self.total_power = self.power.sum(axis=0)
        # Emitters without flux are never chosen.
        weight = np.maximum(_mean(self.power), 0.0)
        total = weight.sum()
        self.pmf = weight / total if total > 0 else weight
        self.cdf = np.cumsum(self.pmf)
        # Rounding of u * total near 1 must not pick a trailing emitter without flux.
        self.last_emitter = int(np.flatnonzero(self.pmf > 0)[-1]) if total > 0 else 0
        self.triangle_emitter = np.full(len(scene.triangles), -1, np.int64)
        self.triangle_emitter[tris] = np.flatnonzero(self.kind == KIND_TRIANGLE)
        self.first = {k: int(np.searchsorted(self.kind, k)) for k in range(5)}

        # Next-event estimation: distant emitters (suns, world) keep their flux share,
        # the rest is chosen by the light tree.
        distant = (self.kind == KIND_SUN) | (self.kind == KIND_WORLD)
        self.distant_emitters = np.flatnonzero(distant & (self.pmf > 0))
        self.distant_cdf = np.cumsum(self.pmf[self.distant_emitters])
        self.distant_share = float(self.distant_cdf[-1]) if len(self.distant_emitters) else 0.0
        self.tree_emitters = np.flatnonzero(~distant & (self.pmf > 0))
        self.light_tree = self._build_tree() if light_tree and len(self.tree_emitters) else None
        self.tree_index = np.full(len(self.kind), -1, np.int64)
        self.tree_index[self.tree_emitters] = np.arange(len(self.tree_emitters))
        # Light groups: each emitter's group (scene.light_groups index, -1: none) and its
        # slot in a split by group, 0 .. G-1 the groups, G for the emitters in none.
        self.num_groups = len(scene.light_groups)
        self.group = np.concatenate([lights.point_group, lights.area_group, lights.sun_group,
                                     scene.triangle_light_group(tris), [scene.world_light_group] * counts[4]]
                                    ).astype(np.int32)
        self.group_slot = slot_of(self.group, self.group_slots)
        self.world_slot = int(slot_of(scene.world_light_group, self.group_slots))

    @property
    def group_slots(self):
        """Slots of a split by light group: one per group and one for the emitters in none."""
        return self.num_groups + 1

    def _build_tree(self):
        """LightTree over self.tree_emitters: boxes, peak intensities and emission cones."""
        e = self.tree_emitters
        kind, i = self.kind[e], self.index[e]
        L = self.lights
        n = len(e)
        lo, hi, axis = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        axis[:, 2] = 1.0
        intensity = np.zeros(n)
        theta_o, theta_e = np.zeros(n), np.full(n, 0.5 * np.pi)
        two_sided, omni = np.zeros(n, bool), np.zeros(n, bool)

        rows = np.flatnonzero(kind == KIND_POINT)
        k = i[rows]
        r = self.point_radius[k][:, None]
        lo[rows], hi[rows] = L.point_position[k] - r, L.point_position[k] + r
        intensity[rows] = _mean(L.point_intensity[k])
        spot = L.point_cos_half[k] > -1
        omni[rows] = ~spot
        axis[rows] = np.where(spot[:, None], L.point_direction[k], axis[rows])
        theta_o[rows] = np.where(spot, 0.0, np.pi)
        theta_e[rows] = np.where(spot, np.arccos(np.clip(L.point_cos_half[k], -1.0, 1.0)), 0.5 * np.pi)

        rows = np.flatnonzero(kind == KIND_AREA)
        k = i[rows]
        reach = np.abs(L.area_u[k]) + np.abs(L.area_v[k])
        lo[rows], hi[rows] = L.area_center[k] - reach, L.area_center[k] + reach
        intensity[rows] = _mean(L.area_radiance[k]) * self.area_area[k]
        axis[rows] = L.area_normal[k]

        rows = np.flatnonzero(kind == KIND_TRIANGLE)
        tri = self.scene.emissive_triangles[i[rows]]
        corners = self.scene.vertices[self.scene.triangles[tri]].astype(np.float64)
        lo[rows], hi[rows] = corners.min(axis=1), corners.max(axis=1)
        intensity[rows] = _mean(self.triangle_radiance[i[rows]]) * self.scene.triangle_area[tri]
        axis[rows] = self.scene.face_normals[tri]
        two_sided[rows] = True
        axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-300)
        return LightTree(lo, hi, intensity, axis, theta_o, theta_e, two_sided, omni)

    def choose_emitter(self, position, normal, u):
        """Emitters (N,) for next-event estimation at receivers (position, normal) from
        uniform numbers u (N,), -1 where none can light the point, and their probabilities."""
        if self.light_tree is None:
            e = self._choose(u)
            return e, self.pmf[e]
        e = np.full(len(u), -1, np.int64)
        p = np.zeros(len(u))
        distant = u < self.distant_share
        rows = np.flatnonzero(distant)
        if len(rows):
            pick = np.searchsorted(self.distant_cdf, u[rows], side="right")
            e[rows] = self.distant_emitters[np.minimum(pick, len(self.distant_emitters) - 1)]
            p[rows] = self.pmf[e[rows]]
        rows = np.flatnonzero(~distant)
        if len(rows):
            local_u = (u[rows] - self.distant_share) / (1.0 - self.distant_share)
            leaf, p_tree = self.light_tree.sample(position[rows], normal[rows], local_u)
            e[rows] = np.where(leaf >= 0, self.tree_emitters[np.maximum(leaf, 0)], -1)
            p[rows] = (1.0 - self.distant_share) * p_tree
        return np.where(p > 0, e, -1), p

    def choice_pdf(self, position, normal, e):
        """Probability (N,) with which choose_emitter() picks emitters e at the receivers."""
        if self.light_tree is None:
            return self.pmf[e]
        p = np.where(np.isin(e, self.distant_emitters), self.pmf[e], 0.0)
        rows = np.flatnonzero(self.tree_index[e] >= 0)
        if len(rows):
            p[rows] = (1.0 - self.distant_share) * self.light_tree.pdf(position[rows], normal[rows],
                                                                        self.tree_index[e[rows]])
        return p

    @property
    def has_emitters(self):
        return bool(self.cdf.size) and self.cdf[-1] > 0

    @property
    def has_area_emitters(self):
        """Whether a ray can hit an emitter (any besides point lights and zero-angle suns)."""
        return bool(np.any((self.pmf > 0) & ~self.emitter_delta))

    def _choose(self, u):
        e = np.searchsorted(self.cdf, u * self.cdf[-1], side="right")
        return np.minimum(e, self.last_emitter)

    # ---------------------------------------------------------------- next-event estimation
    def sample_direct(self, position, normal, u) -> DirectSample:
        """Choose one emitter (u[:,0], by the light tree for the receivers at `position`
        with `normal`) and a point / direction on it (u[:,1:3]) as seen from `position`."""
        x = np.asarray(position, np.float64)
        normal = np.asarray(normal, np.float64)
        u = np.asarray(u, np.float64)
        n = len(x)
        wi = np.zeros((n, 3))
        wi[:, 2] = 1.0
        distance = np.full(n, np.inf)
        rop = np.zeros((n, 3))
        pdf_w = np.zeros(n)
        delta = np.zeros(n, bool)
        cos_light = np.ones(n)
        if not self.has_emitters or n == 0:
            return DirectSample(wi, distance, rop, pdf_w, delta, cos_light, np.full(n, -1, np.int64))
        e, p_choose = self.choose_emitter(x, normal, u[:, 0])
        kind = np.where(e >= 0, self.kind[e], -1)
        L = self.lights
        u1, u2 = u[:, 1], u[:, 2]

        rows = np.flatnonzero(kind == KIND_POINT)
        if len(rows):
            i = self.index[e[rows]]
            to = L.point_position[i] - x[rows]
            d = np.linalg.norm(to, axis=1)
            axis = to / np.maximum(d, 1e-300)[:, None]
            r = self.point_radius[i]
            shaped = (r > 0) & (d > 0)
            inside = shaped & ~self.point_soft[i] & (d <= r)
            # Outside a sphere or facing a soft light's disk: the uniform cone it subtends.
            omc = self._point_cone(i, d)
            cone_dir = _cone_around(axis, u1[rows], u2[rows], omc)
            cos_t = _dot(cone_dir, axis)
            t_cone = np.where(self.point_soft[i], d / np.maximum(cos_t, 1e-300),
                              d * cos_t - np.sqrt(np.maximum(0.0, r * r - d * d * (1.0 - cos_t * cos_t))))
            # Inside a sphere its surface is everywhere: the receiver's hemisphere.
            inner_dir, inner_pdf = _receiver_directions(normal[rows], u1[rows], u2[rows])
            cos_i = _dot(inner_dir, axis)
            t_inner = d * cos_i + np.sqrt(np.maximum(0.0, r * r - d * d * (1.0 - cos_i * cos_i)))
            w = np.where(inside[:, None], inner_dir, np.where((r > 0)[:, None], cone_dir, axis))
            cos_spot = -_dot(w, L.point_direction[i].astype(np.float64))
            att = np.where(inside, 1.0, spot_attenuation(cos_spot, L.point_cos_half[i], L.point_spot_smooth[i]))
            intensity = L.point_intensity[i] * att[:, None]
            pdf = np.where(inside, inner_pdf, 1.0 / (2.0 * np.pi * np.where(omc > 0, omc, 1.0)))
            lit = shaped & (pdf > 0)
            shaped_rop = intensity / np.where(lit, np.pi * r * r * pdf * p_choose[rows], 1.0)[:, None]
            point_rop = intensity / (d * d * p_choose[rows])[:, None]
            wi[rows] = w
            distance[rows] = np.where(inside, t_inner, np.where(r > 0, t_cone, d))
            rop[rows] = np.where((r > 0)[:, None], np.where(lit[:, None], shaped_rop, 0.0), point_rop)
            pdf_w[rows] = np.where(lit, pdf * p_choose[rows], 0.0)
            delta[rows] = r <= 0

        rows = np.flatnonzero(kind == KIND_AREA)
        if len(rows):
            i = self.index[e[rows]]
            s, t = self._area_coords(i, u1[rows], u2[rows])
            y = L.area_center[i] + s[:, None] * L.area_u[i] + t[:, None] * L.area_v[i]
            # Rectangles by solid angle, as Cycles: by area, 1/d^2 makes the light next
            # to them (a ceiling around its panel, the walls of a window's recess) noisy.
            by_angle = np.zeros(len(rows), bool)
            rect = np.flatnonzero(~L.area_ellipse[i])
            if len(rect):
                spherical = self._rectangles(x[rows[rect]], i[rect])
                by_angle[rect] = spherical.use
                taken = np.flatnonzero(spherical.use)
                y[rect[taken]] = spherical.sample(taken, u1[rows[rect[taken]]], u2[rows[rect[taken]]])
            self._fill_area_sample(rows, x, y, L.area_normal[i].astype(np.float64), self.area_area[i],
                                   L.area_radiance[i], p_choose, wi, distance, rop, pdf_w, cos_light, two_sided=False)
            a = np.flatnonzero(by_angle)
            if len(a):
                r = rows[a]
                lit = cos_light[r] > 0
                pdf = p_choose[r] / spherical.solid_angle[spherical.use]
                pdf_w[r] = np.where(lit, pdf, 0.0)
                rop[r] = np.where(lit[:, None], L.area_radiance[i[a]] / pdf[:, None], 0.0)

        rows = np.flatnonzero(kind == KIND_SUN)
        if len(rows):
            i = self.index[e[rows]]
            omc = self.sun_one_minus_cos[i]
            sun_dir = L.sun_direction[i].astype(np.float64)
            wi[rows] = np.where((omc > 0)[:, None], _cone_around(sun_dir, u1[rows], u2[rows], omc), sun_dir)
            rop[rows] = L.sun_irradiance[i] / p_choose[rows][:, None]
            pdf_w[rows] = np.where(omc > 0, p_choose[rows] / (2 * np.pi * np.where(omc > 0, omc, 1.0)), 0.0)
            delta[rows] = omc <= 0

        rows = np.flatnonzero(kind == KIND_TRIANGLE)
        if len(rows):
            tri = self.scene.emissive_triangles[self.index[e[rows]]]
            corners = self.scene.vertices[self.scene.triangles[tri]].astype(np.float64)
            face_normal = self.scene.face_normals[tri].astype(np.float64)
            radiance = self.triangle_radiance[self.index[e[rows]]]
            use, omega, directions = _solid_angle_sampled(x[rows], corners)
            a = np.flatnonzero(~use)
            if len(a):
                b = sampling.uniform_triangle(u1[rows[a]], u2[rows[a]])
                y = b[:, 0:1] * corners[a, 0] + b[:, 1:2] * corners[a, 1] + b[:, 2:3] * corners[a, 2]
                area = self.scene.triangle_area[tri[a]].astype(np.float64)
                self._fill_area_sample(rows[a], x, y, face_normal[a], area, radiance[a], p_choose, wi, distance, rop,
                                       pdf_w, cos_light, two_sided=True)
            s = np.flatnonzero(use)
            if len(s):
                r = rows[s]
                w = _sample_spherical_triangle(*(d[s] for d in directions), u1[r], u2[r])
                along = _dot(w, face_normal[s])
                t = _dot(face_normal[s], corners[s, 0] - x[r]) / np.where(along != 0, along, 1e-300)
                lit = t > 0
                pdf = p_choose[r] / omega[s]
                wi[r] = w
                distance[r] = np.where(lit, t, 0.0)
                rop[r] = np.where(lit[:, None], radiance[s] / pdf[:, None], 0.0)
                pdf_w[r] = np.where(lit, pdf, 0.0)
                cos_light[r] = np.abs(along)

        rows = np.flatnonzero(kind == KIND_WORLD)
        if len(rows):
            env = self.environment
            if env.is_constant:
                w, pdf = _receiver_directions(normal[rows], u1[rows], u2[rows])
            else:
                w, pdf = env.sample(u1[rows], u2[rows])
            pdf = pdf * p_choose[rows]
            wi[rows] = w
            rop[rows] = np.where((pdf > 0)[:, None], env.lookup(w) / np.where(pdf > 0, pdf, 1.0)[:, None], 0.0)
            pdf_w[rows] = pdf
        return DirectSample(wi, distance, rop, pdf_w, delta, cos_light, e)

    def _point_cone(self, i, d):
        """1 - cos of the cone a sphere light (seen from outside) or a soft light's facing
        disk subtends at distance d from its centre (1 inside a sphere: unused there)."""
        r = self.point_radius[i]
        d2 = d * d
        sin2 = np.where(self.point_soft[i], r * r / np.maximum(d2 + r * r, 1e-300),
                        np.minimum(r * r / np.maximum(d2, 1e-300), 1.0))
        return _one_minus_cos_from_sin2(sin2)

    def _rectangles(self, x, i):
        """Area lights `i` (rectangles) seen from points x as _SphericalRectangles."""
        L = self.lights
        return _SphericalRectangle(x, L.area_center[i].astype(np.float64), L.area_u[i].astype(np.float64),
                                   L.area_v[i].astype(np.float64))

    def _area_coords(self, i, u1, u2):
        """Sample coordinates (s, t) in [-1,1]^2 (rectangle) or the unit disk (ellipse)."""
        disk = sampling.concentric_disk(u1, u2)
        ellipse = self.lights.area_ellipse[i]
        return np.where(ellipse, disk[:, 0], 2 * u1 - 1), np.where(ellipse, disk[:, 1], 2 * u2 - 1)

    @staticmethod
    def _fill_area_sample(rows, x, y, light_normal, area, radiance, p_choose, wi, distance, rop, pdf_w, cos_light,
                          two_sided):
        to = y - x[rows]
        d = np.linalg.norm(to, axis=1)
        w = to / np.maximum(d, 1e-300)[:, None]
        cos_l = -_dot(w, light_normal)
        if two_sided:
            cos_l = np.abs(cos_l)
        lit = (cos_l > 0) & (d > 0)
        pdf = np.where(lit, p_choose[rows] * d * d / np.maximum(area * cos_l, 1e-300), 0.0)
        wi[rows] = w
        distance[rows] = d
        rop[rows] = np.where(lit[:, None], radiance / np.where(lit, pdf, 1.0)[:, None], 0.0)
        pdf_w[rows] = pdf
        cos_light[rows] = np.maximum(cos_l, 0.0)

    def pdf_direct(self, position, wi, emitter_hit: EmitterHit) -> np.ndarray:
        """Solid-angle pdf with which sample_direct() from `position` picks direction wi
        on the given emitter (0 for delta emitters)."""
        x = np.asarray(position, np.float64)
        wi = np.asarray(wi, np.float64)
        e = np.asarray(emitter_hit.emitter, np.int64)
        out = np.zeros(len(e))
        if not self.has_emitters or len(e) == 0:
            return out
        kind = self.kind[e]
        p_choose = self.choice_pdf(x, np.asarray(emitter_hit.normal, np.float64), e)
        i = self.index[e]
        area_like = (kind == KIND_AREA) | (kind == KIND_TRIANGLE)
        area = self.emitter_area[e]
        cos_l = np.asarray(emitter_hit.cos_light, np.float64)
        dist = np.asarray(emitter_hit.distance, np.float64)
        out = np.where(area_like & (cos_l > 0), dist * dist / np.maximum(area * cos_l, 1e-300), 0.0)
        rows = np.flatnonzero(kind == KIND_TRIANGLE)
        if len(rows):
            tri = self.scene.emissive_triangles[i[rows]]
            corners = self.scene.vertices[self.scene.triangles[tri]].astype(np.float64)
            use, omega, _ = _solid_angle_sampled(x[rows], corners)
            out[rows] = np.where(use, 1.0 / omega, out[rows])
        rows = np.flatnonzero((kind == KIND_AREA) & (cos_l > 0))
        rows = rows[~self.lights.area_ellipse[i[rows]]]
        if len(rows):
            spherical = self._rectangles(x[rows], i[rows])
            out[rows] = np.where(spherical.use, 1.0 / np.maximum(spherical.solid_angle, 1e-300), out[rows])
        rows = np.flatnonzero(kind == KIND_POINT)
        if len(rows):
            k = i[rows]
            r = self.point_radius[k]
            d = np.linalg.norm(self.lights.point_position[k] - x[rows], axis=1)
            omc = self._point_cone(k, d)
            inside = ~self.point_soft[k] & (d <= r)
            inner = _receiver_pdf(np.asarray(emitter_hit.normal, np.float64)[rows], wi[rows])
            out[rows] = np.where((r > 0) & (d > 0),
                                 np.where(inside, inner, 1.0 / (2 * np.pi * np.where(omc > 0, omc, 1.0))), 0.0)
        rows = np.flatnonzero(kind == KIND_SUN)
        if len(rows):
            omc = self.sun_one_minus_cos[i[rows]]
            out[rows] = np.where(omc > 0, 1.0 / (2 * np.pi * np.where(omc > 0, omc, 1.0)), 0.0)
        rows = np.flatnonzero(kind == KIND_WORLD)
        if len(rows):
            out[rows] = self._world_pdf(np.asarray(emitter_hit.normal, np.float64)[rows], wi[rows])
        return out * p_choose

    def _world_pdf(self, normal, w):
        """Solid-angle pdf of the world's next-event directions w at receivers with `normal`."""
        if self.environment.is_constant:
            return _receiver_pdf(normal, w)
        return self.environment.pdf(w)

    # ---------------------------------------------------------------- emission along rays
    def emitted(self, origins, directions, hits, tmax=np.inf, mis_pdf=None, mis_normal=None,
                camera=False, world=True, by_group=False) -> np.ndarray:
        """Radiance (N,3) arriving at the origins along the rays from emitters: the
        emissive triangle they hit, area and sphere lights before the hit (and before
        tmax), and sun disks and the world where they miss. With mis_pdf (the BSDF's
        solid-angle pdf of each direction) and mis_normal (the receivers' normals) every
        term is weighted by the power heuristic against pdf_direct(). camera=True: the
        rays are primary camera rays, which do not see lights hidden from the camera.
        world=False leaves the world out (world_seen() has it, for the Environment pass).
        by_group: (N, group_slots, 3), the radiance split by the emitters' light groups."""
        o = np.asarray(origins, np.float64)
        d = np.asarray(directions, np.float64)
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        n = len(o)
        out = np.zeros((n, self.group_slots, 3) if by_group else (n, 3))
        camera_world = world and camera and self.environment.camera_radiance is not None
        if not (self.has_emitters or camera_world) or n == 0:
            return out
        limit = np.minimum(hits.t.astype(np.float64), tmax)
        normal = np.zeros((n, 3)) if mis_normal is None else np.asarray(mis_normal, np.float64)

        # Terms are collected and weighted in one pdf_direct() call (the light tree's
        # descent costs per call), then summed in the order they were found.
        found = []

        def add(rows, radiance, emitter, distance, cos_light):
            found.append((rows, np.broadcast_to(radiance, (len(rows), 3)), emitter, distance, cos_light))

        # Emissive triangles hit.
        rows = np.flatnonzero((hits.prim >= 0) & (hits.t <= tmax))
        if len(rows) and len(self.scene.emissive_triangles):
            emitter = self.triangle_emitter[hits.prim[rows]]
            rows, emitter = rows[emitter >= 0], emitter[emitter >= 0]
            if len(rows):
                tri = self.scene.emissive_triangles[self.index[emitter]]
                cos_l = np.abs(_dot(d[rows], self.scene.face_normals[tri].astype(np.float64)))
                add(rows, self.triangle_radiance[self.index[emitter]], emitter, hits.t[rows].astype(np.float64), cos_l)

        L = self.lights
        for k in range(L.num_points):
            r = self.point_radius[k]
            if r <= 0 or (camera and not L.point_visible_camera[k]):
                continue
            oc = o - L.point_position[k]
            b = _dot(oc, d)
            c = _dot(oc, oc) - r * r
            inside = np.zeros(n, bool)
            if self.point_soft[k]:
                # The disk faces the ray's origin: hit within the cone it subtends there.
                dist2 = _dot(oc, oc)
                t = dist2 / np.where(b < 0, -b, 1.0)
                in_cone = (b < 0) & (b * b * (dist2 + r * r) >= dist2 * dist2)
                rows = np.flatnonzero(in_cone & (dist2 > 0) & (t < limit))
            else:
                disc = b * b - c
                inside = c <= 0
                root = np.sqrt(np.maximum(disc, 0.0))
                t = np.where(inside, -b + root, -b - root)
                rows = np.flatnonzero((inside | ((disc > 0) & (t > 0))) & (t < limit))
            if len(rows):
                att = spot_attenuation(-_dot(d[rows], L.point_direction[k][None, :].astype(np.float64)),
                                       L.point_cos_half[k], L.point_spot_smooth[k])
                att = np.where(inside[rows], 1.0, att)
                radiance = att[:, None] * (L.point_intensity[k] / (np.pi * r * r))
                add(rows, radiance, np.full(len(rows), self.first[KIND_POINT] + k), t[rows], np.zeros(len(rows)))

        for k in range(L.num_areas):
            if camera and not L.area_visible_camera[k]:
                continue
            ln = L.area_normal[k][None, :].astype(np.float64)
            facing = -_dot(d, ln)
            t = _dot(L.area_center[k] - o, ln) / np.where(facing > 0, -facing, -1.0)
            y = o + d * t[:, None]
            rel = y - L.area_center[k]
            su = _dot(rel, L.area_u[k][None, :].astype(np.float64)) / np.dot(L.area_u[k], L.area_u[k])
            sv = _dot(rel, L.area_v[k][None, :].astype(np.float64)) / np.dot(L.area_v[k], L.area_v[k])
            inside = (su * su + sv * sv <= 1.0) if L.area_ellipse[k] else ((np.abs(su) <= 1) & (np.abs(sv) <= 1))
            rows = np.flatnonzero((facing > 0) & (t > 0) & (t < limit) & inside)
            if len(rows):
                add(rows, np.broadcast_to(L.area_radiance[k].astype(np.float64), (len(rows), 3)),
                    np.full(len(rows), self.first[KIND_AREA] + k), t[rows], facing[rows])

        miss = np.flatnonzero(hits.prim < 0)
        if len(miss):
            for k in range(L.num_suns):
                omc = self.sun_one_minus_cos[k]
                if omc <= 0:
                    continue
                cos_sun = _dot(d[miss], L.sun_direction[k][None, :].astype(np.float64))
                rows = miss[cos_sun >= 1.0 - omc]
                if len(rows):
                    add(rows, np.broadcast_to(self.sun_radiance[k], (len(rows), 3)),
                        np.full(len(rows), self.first[KIND_SUN] + k), np.full(len(rows), np.inf), np.zeros(len(rows)))
            env = self.environment
            if world and not camera_world and not env.is_black:
                add(miss, env.lookup(d[miss]), np.full(len(miss), self.first[KIND_WORLD]),
                    np.full(len(miss), np.inf), np.zeros(len(miss)))
        if found:
            rows, radiance, emitter, distance, cos_light = (np.concatenate(part) for part in zip(*found))
            if mis_pdf is not None:
                light_pdf = self.pdf_direct(o[rows], d[rows], EmitterHit(emitter, distance, cos_light, normal[rows]))
                radiance = radiance * sampling.power_heuristic(mis_pdf[rows], light_pdf)[:, None]
            np.add.at(out, (rows, self.group_slot[emitter]) if by_group else rows, radiance)
        if camera_world:
            # Last, as world_seen() adds it: the Environment pass splits VPL Direct exactly.
            if by_group:
                out[:, self.world_slot] += self.world_seen(d, hits)
            else:
                out += self.world_seen(d, hits)
        return out

    def world_seen(self, directions, hits) -> np.ndarray:
        """Radiance (N,3) of the world along primary camera rays that miss (never
        MIS-weighted, so the camera's own map needs no emitter); Cycles' Environment pass."""
        out = np.zeros((len(directions), 3))
        env = self.environment
        miss = np.flatnonzero(hits.prim < 0)
        if len(miss) and (env.camera_radiance is not None or not env.is_black):
            d = np.asarray(directions[miss], np.float64)
            out[miss] = env.lookup(d / np.linalg.norm(d, axis=1, keepdims=True), camera=True)
        return out

    # ---------------------------------------------------------------- light tracing
    def sample_emission(self, u) -> EmissionSample:
        """Start light paths: emitter (u[:,0]), point (u[:,1:3]), direction (u[:,3:5]),
        side of a two-sided triangle (u[:,5]). Sun and world rays start on a disk of
        radius R (the scene's bounding sphere) upstream of the scene."""
        u = np.asarray(u, np.float64)
        n = len(u)
        origin = np.zeros((n, 3))
        direction = np.zeros((n, 3))
        direction[:, 2] = 1.0
        normal = np.zeros((n, 3))
        weight = np.zeros((n, 3))
        falloff_center = np.zeros((n, 3))
        falloff_radius2 = np.zeros(n)
        if not self.has_emitters or n == 0:
            return EmissionSample(origin, direction, normal, weight, falloff_center, falloff_radius2,
                                  np.zeros(n, np.int64))
        e = self._choose(u[:, 0])
        p_choose = self.pmf[e]
        kind = self.kind[e]
        L = self.lights
        u1, u2, u3, u4 = u[:, 1], u[:, 2], u[:, 3], u[:, 4]
        R = self.radius

        rows = np.flatnonzero(kind == KIND_POINT)
        if len(rows):
            i = self.index[e[rows]]
            r = self.point_radius[i]
            axis = L.point_direction[i].astype(np.float64)
            cos_half = L.point_cos_half[i].astype(np.float64)
            omc = np.where(cos_half <= -1, 2.0, 1.0 - cos_half)
            # Delta point / spot and soft lights: from the centre, uniform over the cone
            # (the whole sphere for point lights).
            cone_dir = _cone_around(axis, u3[rows], u4[rows], omc)
            # Sphere light: uniform point on the sphere, cosine direction about its normal.
            m = sampling.uniform_sphere(u1[rows], u2[rows])
            cos_dir = sampling.to_world(sampling.cosine_hemisphere(u3[rows], u4[rows]), m)
            soft = self.point_soft[i]
            sphere = (r > 0) & ~soft
            falloff_center[rows] = L.point_position[i]
            falloff_radius2[rows] = np.where(soft, r * r, 0.0)
            w = np.where(sphere[:, None], cos_dir, cone_dir)
            att = spot_attenuation(_dot(w, axis), cos_half, L.point_spot_smooth[i])
            intensity = L.point_intensity[i] * att[:, None]
            origin[rows] = L.point_position[i] + np.where(sphere[:, None], m * r[:, None], 0.0)
            direction[rows] = w
            normal[rows] = np.where(sphere[:, None], m, 0.0)
            # Sphere: L cos / (1/(4 pi r^2) * cos/pi) = 4 pi^2 r^2 L = 4 pi I.
            weight[rows] = intensity * np.where(sphere, 4 * np.pi, 2 * np.pi * omc)[:, None] / p_choose[rows][:, None]

        rows = np.flatnonzero(kind == KIND_AREA)
        if len(rows):
            i = self.index[e[rows]]
            s, t = self._area_coords(i, u1[rows], u2[rows])
            ln = L.area_normal[i].astype(np.float64)
            origin[rows] = L.area_center[i] + s[:, None] * L.area_u[i] + t[:, None] * L.area_v[i]
            direction[rows] = sampling.to_world(sampling.cosine_hemisphere(u3[rows], u4[rows]), ln)
            normal[rows] = ln
            weight[rows] = L.area_radiance[i] * (np.pi * self.area_area[i] / p_choose[rows])[:, None]

        rows = np.flatnonzero(kind == KIND_SUN)
        if len(rows):
            i = self.index[e[rows]]
            omc = self.sun_one_minus_cos[i]
            sun_dir = L.sun_direction[i].astype(np.float64)
            towards = np.where((omc > 0)[:, None], _cone_around(sun_dir, u3[rows], u4[rows], omc), sun_dir)
            origin[rows] = self._upstream_disk(-towards, u1[rows], u2[rows])
            direction[rows] = -towards
            weight[rows] = L.sun_irradiance[i] * (np.pi * R * R / p_choose[rows])[:, None]

        rows = np.flatnonzero(kind == KIND_TRIANGLE)
        if len(rows):
            tri = self.scene.emissive_triangles[self.index[e[rows]]]
            corners = self.scene.vertices[self.scene.triangles[tri]].astype(np.float64)
            b = sampling.uniform_triangle(u1[rows], u2[rows])
            side = np.where(u[rows, 5] < 0.5, 1.0, -1.0)[:, None]
            tn = self.scene.face_normals[tri].astype(np.float64) * side
            origin[rows] = b[:, 0:1] * corners[:, 0] + b[:, 1:2] * corners[:, 1] + b[:, 2:3] * corners[:, 2]
            direction[rows] = sampling.to_world(sampling.cosine_hemisphere(u3[rows], u4[rows]), tn)
            normal[rows] = tn
            area = self.scene.triangle_area[tri].astype(np.float64)
            weight[rows] = self.triangle_radiance[self.index[e[rows]]] * (2 * np.pi * area / p_choose[rows])[:, None]

        rows = np.flatnonzero(kind == KIND_WORLD)
        if len(rows):
            # Light from the sky direction w travels along -w into the scene.
            w, pdf = self.environment.sample(u3[rows], u4[rows])
            origin[rows] = self._upstream_disk(-w, u1[rows], u2[rows])
            direction[rows] = -w
            weight[rows] = self.environment.lookup(w) * (np.pi * R * R / (pdf * p_choose[rows]))[:, None]
        return EmissionSample(origin, direction, normal, weight, falloff_center, falloff_radius2, e)

    def _upstream_disk(self, travel, u1, u2):
        """Points on a disk of radius R facing `travel`, just outside the bounding sphere."""
        R = self.radius
        disk = sampling.concentric_disk(u1, u2) * R
        t, b = sampling.orthonormal_basis(travel)
        return self.center - travel * (R * 1.001) + disk[:, 0:1] * t + disk[:, 1:2] * b
