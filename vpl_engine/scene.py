"""The scene the core renders: geometry, materials, lights, camera as arrays.

Everything is in world space, metres (whatever unit the scene uses), scene-linear RGB.
Construction validates and cleans the arrays (`SceneError` names what is wrong), so the
rest of the core can trust them: finite, correctly shaped, float32/int32.
"""
from dataclasses import InitVar, dataclass, field, fields, replace
import numpy as np

from .environment import Environment

# Upper limits of the material fields that may exceed 1 (the others are clamped to
# [0, 1]): F82-tint's b grows without bound as a Specular Tint darkens; the tint of an
# Add Shader of GGX closures may pass 1 a little.
MATERIAL_MAXIMA = {"emission": np.inf, "ior": np.inf, "layer_ior": np.inf, "specular_ior": np.inf,
                   "specular_f82": np.inf, "specular_tint": 1.1, "normal_strength": 10.0, "bump_distance": 1e3,
                   "roughness_weight": np.inf, "ior_weight": np.inf, "specular_ior_weight": np.inf,
                   "specular_fss_weight": np.inf}


# Materials fields that may be left out (None): their defaults, which Materials.build
# gives missing entry keys and Scene fills in (int32 for the texture indices and the
# normal map's space, float32 otherwise; a tuple is one value per channel).
_OPTIONAL_MATERIAL_FIELDS = dict(
    alpha=1.0, alpha_texture=-1, normal_texture=-1, normal_strength=1.0, normal_space=0, bump_texture=-1,
    bump_strength=1.0, bump_distance=1.0, specular_dielectric=(0.0, 0.0, 0.0), specular_ior=1.5,
    specular_f82=(0.0, 0.0, 0.0), specular_multiscatter=(0.0, 0.0, 0.0), bump_object_space=0, bump_correction=0,
    mix_texture=-1, mix_first=-1, mix_second=-1, roughness_weight=1.0, ior_weight=1.0, specular_ior_weight=1.0,
    specular_fss_weight=(1.0, 1.0, 1.0))
_INT_MATERIAL_FIELDS = {"alpha_texture", "normal_texture", "normal_space", "bump_texture", "bump_object_space",
                        "bump_correction", "mix_texture", "mix_first", "mix_second"}
# Materials.normal_space: the space of a normal map's texels, by index (Blender's Normal
# Map node's `space` names).
NORMAL_SPACES = ("TANGENT", "WORLD", "BLENDER_WORLD", "OBJECT", "BLENDER_OBJECT")


# Geometry and lights farther from the origin than this are dropped: float32 steps there
# are ~1e5 units, and products of such coordinates overflow.
MAX_COORDINATE = 1e12


class SceneError(ValueError):
    """The scene cannot be rendered; the message says what to fix."""


def _f32(a, shape_tail, name):
    a = np.ascontiguousarray(np.asarray(a, dtype=np.float32))
    if a.ndim != 1 + len(shape_tail) or a.shape[1:] != tuple(shape_tail):
        raise SceneError(f"{name}: expected shape (N, {', '.join(map(str, shape_tail))}), got {a.shape}")
    return a


@dataclass
class Texture:
    """An image in scene-linear float32 (H, W, C), rows top-down, wrapped in u and v."""
    name: str
    pixels: np.ndarray

    def __post_init__(self):
        px = np.asarray(self.pixels, dtype=np.float32)
        if px.ndim == 2:
            px = px[:, :, None]
        if px.ndim != 3 or px.shape[0] < 1 or px.shape[1] < 1:
            raise SceneError(f"texture '{self.name}': expected an (H, W, C) image, got {px.shape}")
        self.pixels = np.ascontiguousarray(np.nan_to_num(px, nan=0.0, posinf=0.0, neginf=0.0))


@dataclass
class Materials:
    """Per-material parameters of the layered BSDF (see bsdf.py), M entries.

    diffuse        (M,3) Lambert albedo
    specular_tint  (M,3) colour multiplying the GGX lobe
    specular_f0    (M,3) Schlick reflectance at normal incidence of the GGX lobe
    roughness      (M,)  perceptual roughness (alpha = roughness^2); ~0 = delta mirror
    transmission   (M,)  weight of the dielectric (glass) lobe, delta when roughness ~0
    ior            (M,)  index of refraction of the glass lobe
    transmission_tint (M,3) colour of the light the glass lobe refracts
    multiscatter   (M,)  share of the glass lobe with Cycles' Multiscatter GGX energy
        preservation (rough glass scaled to its lost single-scattering energy, bsdf.py);
        0 = single scattering (the default), 1 = Multiscatter GGX
    emission       (M,3) emitted radiance (both sides, as Cycles' mesh emission)
    base_texture, roughness_texture, metallic_texture  (M,) int32 index into `textures`
        or -1. A base texture replaces `diffuse`/`specular_f0`'s colour as Principled
        does: diffuse = tex * diffuse_scale, f0 = lerp(dielectric_f0, tex, metallic).
    metallic       (M,)  kept for textured re-evaluation
    dielectric_f0  (M,3) f0 of the non-metal part
    diffuse_scale  (M,)  weight of the diffuse lobe, before base colour
    layer_weight   (M,)  share of the diffuse under a specular layer that dims it by its
        albedo seen from the camera side (Principled; bsdf.py); 0 = none (the default)
    layer_f0       (M,3) that layer's F0 x specular tint
    layer_ior      (M,)  the IOR of its F0
    layer_multiscatter (M,) its share with Multiscatter GGX
    pass_index     (M,)  int32 Blender's material pass index (the Material Index pass); 0 by default
    alpha          (M,)  probability that a ray stops at the surface (1 = opaque, the
        default; cutouts.py), replaced per texel by alpha_texture's channel 0 where that
        (M,) int32 texture index is not -1
    normal_texture (M,)  int32 texture index of a normal map or -1 (surface.py)
    normal_strength (M,) its strength, as the Normal Map node's (0 = the mesh's normal)
    normal_space   (M,)  int32 the space of its texels, an index into NORMAL_SPACES
        (0 = tangent space, the default; Blender's spaces negate y and z)
    bump_texture   (M,)  int32 texture index of a Bump node's height (channel 0) or -1
    bump_strength, bump_distance (M,) the Bump node's (the distance negative when inverted)
    bump_object_space (M,) int32 1: the distance is in object space (a Displacement node's
        Object space), scaled at each point by the instance's stretch along the normal
    bump_correction (M,) int32 1: Cycles' Bump Map Correction, the grazing-light shadowing
        of the diffuse under a mapped normal (bsdf.bump_shadowing); 0 by default (the
        exporter sets Blender's default, on)
    specular_dielectric (M,3), specular_ior (M,), specular_f82 (M,3),
    specular_multiscatter (M,3): the GGX lobe's Fresnel terms beyond Schlick's and its
        Multiscatter GGX Fss (bsdf.py)
    mix_texture    (M,)  int32: the material is Mix Shader(factor, mix_first, mix_second) by
        this texture's channel 0 (an image or a program: bsdf.params_at), -1 = not a mix;
        its own fields are then the constant merge at the factor's mean, which stands in
        where one value must (emission, alpha, the shading normal)
    mix_first, mix_second (M,) int32 rows of the two materials mixed, after the mix's own row
    roughness_weight, ior_weight, specular_ior_weight (M,), specular_fss_weight (M,3): the
        weights of the material's roughness, IOR, dielectric-edge IOR and Multiscatter Fss
        means, with which a Mix merges it (bsdf.lobe_sums; 1 by default)
    names          M material names (for messages)
    """
    names: list
    diffuse: np.ndarray
    specular_tint: np.ndarray
    specular_f0: np.ndarray
    roughness: np.ndarray
    transmission: np.ndarray
    ior: np.ndarray
    transmission_tint: np.ndarray
    multiscatter: np.ndarray
    emission: np.ndarray
    metallic: np.ndarray
    dielectric_f0: np.ndarray
    diffuse_scale: np.ndarray
    layer_weight: np.ndarray
    layer_f0: np.ndarray
    layer_ior: np.ndarray
    layer_multiscatter: np.ndarray
    base_texture: np.ndarray
    roughness_texture: np.ndarray
    metallic_texture: np.ndarray
    textures: list = field(default_factory=list)
    pass_index: np.ndarray = None
    alpha: np.ndarray = None
    alpha_texture: np.ndarray = None
    normal_texture: np.ndarray = None
    normal_strength: np.ndarray = None
    normal_space: np.ndarray = None
    bump_texture: np.ndarray = None
    bump_strength: np.ndarray = None
    bump_distance: np.ndarray = None
    bump_object_space: np.ndarray = None
    bump_correction: np.ndarray = None
    specular_dielectric: np.ndarray = None
    specular_ior: np.ndarray = None
    specular_f82: np.ndarray = None
    specular_multiscatter: np.ndarray = None
    mix_texture: np.ndarray = None
    mix_first: np.ndarray = None
    mix_second: np.ndarray = None
    roughness_weight: np.ndarray = None
    ior_weight: np.ndarray = None
    specular_ior_weight: np.ndarray = None
    specular_fss_weight: np.ndarray = None

    @classmethod
    def build(cls, entries, textures=()):
        """From a list of dicts with the keys above (missing keys take defaults)."""
        defaults = dict(diffuse=(0.8, 0.8, 0.8), specular_tint=(1.0, 1.0, 1.0), specular_f0=(0.0, 0.0, 0.0),
                        roughness=0.5, transmission=0.0, ior=1.5, transmission_tint=(1.0, 1.0, 1.0), multiscatter=0.0,
                        emission=(0.0, 0.0, 0.0), metallic=0.0,
                        dielectric_f0=(0.0, 0.0, 0.0), diffuse_scale=1.0, layer_weight=0.0, layer_f0=(0.0, 0.0, 0.0),
                        layer_ior=1.0, layer_multiscatter=0.0, base_texture=-1,
                        roughness_texture=-1, metallic_texture=-1, pass_index=0, **_OPTIONAL_MATERIAL_FIELDS)
        entries = [dict(defaults, **e) for e in entries] or [dict(defaults, name="default")]
        def col(k, dtype=np.float32):
            return np.array([e[k] for e in entries], dtype=dtype)
        return cls(names=[e.get("name", f"material {i}") for i, e in enumerate(entries)],
                   diffuse=col("diffuse"), specular_tint=col("specular_tint"), specular_f0=col("specular_f0"),
                   roughness=col("roughness"), transmission=col("transmission"), ior=col("ior"),
                   transmission_tint=col("transmission_tint"), multiscatter=col("multiscatter"),
                   emission=col("emission"), metallic=col("metallic"), dielectric_f0=col("dielectric_f0"),
                   diffuse_scale=col("diffuse_scale"), layer_weight=col("layer_weight"), layer_f0=col("layer_f0"),
                   layer_ior=col("layer_ior"), layer_multiscatter=col("layer_multiscatter"),
                   base_texture=col("base_texture", np.int32),
                   roughness_texture=col("roughness_texture", np.int32),
                   metallic_texture=col("metallic_texture", np.int32), textures=list(textures),
                   pass_index=col("pass_index", np.int32),
                   **{name: col(name, np.int32 if name in _INT_MATERIAL_FIELDS else np.float32)
                      for name in _OPTIONAL_MATERIAL_FIELDS})

    def __len__(self):
        return len(self.names)


@dataclass
class Lights:
    """Analytic lights. All colours are scene-linear RGB and already include strength.

    point_position (P,3), point_intensity (P,3) W/sr (= power/(4 pi) * colour),
    point_radius (P,) sphere radius (0 = delta), point_direction (P,3) spot axis,
    point_cos_half (P,) cos(spot_size/2) (-1 for a point light), point_spot_smooth (P,)
    (Cycles' smoothstep factor; 0 = hard edge), point_soft_falloff (P,) bool (Cycles'
    "Soft Falloff" of sphere lights), point_visible_camera (P,) bool.
    area_center (A,3), area_u (A,3), area_v (A,3) half-extent axes (|u|, |v| = half
    width/height), area_normal (A,3) emitting side, area_ellipse (A,) bool,
    area_radiance (A,3) = power/(pi * area) * colour, area_visible_camera (A,) bool.
    *_visible_camera: whether primary camera rays see the light itself, as the light
    object's Ray Visibility > Camera in Blender (Cycles: mirrors and glass still show it).
    sun_direction (S,3) unit vector towards the sun, sun_irradiance (S,3) W/m^2,
    sun_half_angle (S,) radians.
    point_group (P,), area_group (A,), sun_group (S,) int32: the light group
    (Scene.light_groups index) of each light, -1 for none (the default).
    """
    point_position: np.ndarray = None
    point_intensity: np.ndarray = None
    point_radius: np.ndarray = None
    point_direction: np.ndarray = None
    point_cos_half: np.ndarray = None
    point_spot_smooth: np.ndarray = None
    point_soft_falloff: np.ndarray = None
    point_visible_camera: np.ndarray = None
    area_center: np.ndarray = None
    area_u: np.ndarray = None
    area_v: np.ndarray = None
    area_normal: np.ndarray = None
    area_ellipse: np.ndarray = None
    area_radiance: np.ndarray = None
    area_visible_camera: np.ndarray = None
    sun_direction: np.ndarray = None
    sun_irradiance: np.ndarray = None
    sun_half_angle: np.ndarray = None
    point_group: np.ndarray = None
    area_group: np.ndarray = None
    sun_group: np.ndarray = None
    names: list = field(default_factory=list)

    def __post_init__(self):
        shapes = dict(point_position=(3,), point_intensity=(3,), point_radius=(), point_direction=(3,),
                      point_cos_half=(), point_spot_smooth=(), point_soft_falloff=(), point_visible_camera=(),
                      area_center=(3,), area_u=(3,), area_v=(3,),
                      area_normal=(3,), area_ellipse=(), area_radiance=(3,), area_visible_camera=(), sun_direction=(3,),
                      sun_irradiance=(3,), sun_half_angle=())
        flags = {"area_ellipse": False, "point_soft_falloff": False, "point_visible_camera": True,
                 "area_visible_camera": True}
        counts = {"point": len(self.point_position if self.point_position is not None else ()),
                  "area": len(self.area_center if self.area_center is not None else ()),
                  "sun": len(self.sun_direction if self.sun_direction is not None else ())}
        for kind, count in counts.items():
            group = getattr(self, f"{kind}_group")
            group = np.full(count, -1, np.int32) if group is None else np.asarray(group, np.int32).reshape(-1)
            if len(group) != count:
                raise SceneError(f"lights.{kind}_group: expected {count} entries, got {len(group)}")
            setattr(self, f"{kind}_group", group)
        for name, tail in shapes.items():
            value = getattr(self, name)
            if value is None and name in flags:
                value = np.full(counts[name.split("_")[0]], flags[name], bool)
            elif value is None:
                value = np.zeros((0,) + tail, np.float32)
            if name in flags:
                value = np.asarray(value, dtype=bool).reshape(-1)
            else:
                value = _f32(value, tail, f"lights.{name}") if tail else np.asarray(value, np.float32).reshape(-1)
            setattr(self, name, value)

    def cleaned(self):
        """(a copy without the entries that cannot emit, warnings naming those lights).

        Lights with non-finite positions, axes, powers or spot sizes and lights that emit
        nothing (zero power, area, spot size or sun direction) are removed; negative
        colours, radii and blends become 0; sun half-angles are clipped to [0, 90] degrees.
        Lights without a name are called e.g. "point light 0" (their index by kind)."""
        counts = (self.num_points, self.num_areas, self.num_suns)
        default = [f"{kind} light {i}" for kind, c in zip(("point", "area", "sun"), counts) for i in range(c)]
        names = list(self.names[:len(default)]) + default[len(self.names):]
        first = np.cumsum((0,) + counts)
        v = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "names"}
        problems = {}

        def note(kind, bad, problem):
            for i in np.flatnonzero(bad):
                problems.setdefault(problem, []).append(names[first[kind] + i])

        def placed(kind, *arrays):
            ok = np.ones(counts[kind], bool)
            for a in arrays:
                ok &= np.all(np.isfinite(a) & (np.abs(a) < MAX_COORDINATE), axis=1)
            note(kind, ~ok, "position or size is not finite, removed")
            return ok

        def colour(kind, name, alive):
            value = v[name]
            finite = np.all(np.isfinite(value), axis=1)
            note(kind, alive & ~finite, "power is not finite, removed")
            value = np.where(finite[:, None], value, 0)
            note(kind, alive & finite & np.any(value < 0, axis=1), "negative colour set to 0")
            v[name] = np.maximum(value, 0).astype(np.float32)
            dark = alive & finite & ~np.any(v[name] > 0, axis=1)
            note(kind, dark, "emits no light, removed")
            return alive & finite & ~dark

        def non_negative(kind, name, alive, problem):
            value = v[name]
            note(kind, alive & ~(value >= 0), problem)
            v[name] = np.where(value >= 0, value, 0).astype(np.float32)

        def unit(value):
            value = np.asarray(value, np.float64)
            length = np.linalg.norm(value, axis=1)
            good = np.isfinite(length) & (length > 0)
            return (value / np.where(good, length, 1)[:, None]).astype(np.float32), good

        # Point and spot lights.
        alive = colour(0, "point_intensity", placed(0, v["point_position"]))
        non_negative(0, "point_radius", alive, "radius is negative or not finite, set to 0")
        cos_half = v["point_cos_half"]
        is_spot = ~(cos_half <= -1)
        note(0, alive & ~np.isfinite(cos_half), "spot size is not finite, removed")
        note(0, alive & (cos_half >= 1), "spot size is zero, removed")
        alive &= np.isfinite(cos_half) & ~(cos_half >= 1)
        v["point_cos_half"] = np.clip(np.nan_to_num(cos_half, nan=-1.0), -1, 1).astype(np.float32)
        direction, good = unit(v["point_direction"])
        note(0, alive & is_spot & ~good, "spot direction is zero or not finite, removed")
        alive &= good | ~is_spot
        v["point_direction"] = np.where(good[:, None], direction, np.float32([0, 0, -1]))
        non_negative(0, "point_spot_smooth", alive, "spot blend is negative or not finite, set to 0")
        keep = {"point": alive}
        # Area lights: the normal may be left to u x v.
        alive = colour(1, "area_radiance", placed(1, v["area_center"], v["area_u"], v["area_v"]))
        u_cross_v = np.cross(np.asarray(v["area_u"], np.float64), np.asarray(v["area_v"], np.float64))
        flat = ~(np.linalg.norm(u_cross_v, axis=1) > 0)
        note(1, alive & flat, "has zero area, removed")
        alive &= ~flat
        normal, good = unit(v["area_normal"])
        v["area_normal"] = np.where(good[:, None], normal, unit(np.where(flat[:, None], 1.0, u_cross_v))[0])
        keep["area"] = alive
        # Suns.
        v["sun_direction"], alive = unit(v["sun_direction"])
        note(2, ~alive, "direction is zero or not finite, removed")
        alive = colour(2, "sun_irradiance", alive)
        angle = v["sun_half_angle"]
        note(2, alive & ~((angle >= 0) & (angle <= np.pi / 2)), "angle out of range, clipped to [0, 180] degrees")
        v["sun_half_angle"] = np.clip(np.nan_to_num(angle, nan=0.0), 0, np.pi / 2).astype(np.float32)
        keep["sun"] = alive

        kept = np.concatenate([keep["point"], keep["area"], keep["sun"]])
        lights = Lights(**{name: value[keep[name.split("_")[0]]] for name, value in v.items()},
                        names=[n for n, k in zip(names, kept) if k])
        warnings = [f"light{'s' if len(who) > 1 else ''} {', '.join(repr(n) for n in who[:5])}"
                    f"{f' and {len(who) - 5} more' if len(who) > 5 else ''}: {problem}"
                    for problem, who in problems.items()]
        return lights, warnings

    @property
    def num_points(self):
        return len(self.point_position)

    @property
    def num_areas(self):
        return len(self.area_center)

    @property
    def num_suns(self):
        return len(self.sun_direction)


@dataclass
class Camera:
    """A Blender camera reduced to matrices.

    world_from_camera (4,4): camera frame (looks down -Z, +Y up), no scale.
    projection (4,4): Blender's own `calc_matrix_camera` for the full frame (sensor fit,
        shift, pixel aspect, lens/ortho scale and clipping included): NDC = P * p_cam.
    width, height: full-frame resolution in pixels (after resolution percentage).
    window: (x0, y0, x1, y1) pixel rectangle rendered, rows counted from the top,
        x1/y1 exclusive (the border region, or the full frame).
    """
    world_from_camera: np.ndarray
    projection: np.ndarray
    width: int
    height: int
    orthographic: bool = False
    clip_start: float = 0.1
    clip_end: float = 1000.0
    window: tuple = None

    def __post_init__(self):
        self.world_from_camera = np.asarray(self.world_from_camera, np.float64).reshape(4, 4)
        self.projection = np.asarray(self.projection, np.float64).reshape(4, 4)
        self.width, self.height = int(self.width), int(self.height)
        if self.width < 1 or self.height < 1:
            raise SceneError(f"camera resolution must be at least 1x1, got {self.width}x{self.height}")
        if not (np.all(np.isfinite(self.world_from_camera)) and np.all(np.isfinite(self.projection))):
            raise SceneError("camera matrix is not finite")
        # The rays come from the inverse projection: a zero lens, sensor or ortho scale has none.
        for name, m in (("projection", self.projection), ("transform", self.world_from_camera)):
            if not abs(np.linalg.det(m)) > 1e-300 or not np.all(np.isfinite(np.linalg.inv(m))):
                raise SceneError(f"camera {name} is singular (zero lens, sensor size, ortho scale or scale?)")
        if not (0 <= self.clip_start < self.clip_end and np.isfinite(self.clip_start)):
            raise SceneError(f"camera clipping range [{self.clip_start}, {self.clip_end}] is empty")
        if self.window is None:
            self.window = (0, 0, self.width, self.height)
        x0, y0, x1, y1 = (int(v) for v in self.window)
        x0, y0 = max(0, x0), max(0, y0)
        x1, y1 = min(self.width, x1), min(self.height, y1)
        if x1 <= x0 or y1 <= y0:
            raise SceneError(f"render border {self.window} is empty")
        self.window = (x0, y0, x1, y1)

    @property
    def window_size(self):
        x0, y0, x1, y1 = self.window
        return x1 - x0, y1 - y0


# CleanGeometry's arrays with a row per vertex, per kept triangle, per removed triangle,
# per instance.
_PER_VERTEX = ("vertices",)
_PER_TRIANGLE = ("corner_normals", "corner_uvs", "corner_generated", "corner_colors", "corner_object",
                 "triangle_material", "triangle_object", "triangle_instance", "face_normals", "triangle_area")
_PER_REMOVED = ("removed_unplaced", "removed_zero_area")
_PER_INSTANCE = ("instance_transform",)


@dataclass
class CleanGeometry:
    """Triangle arrays as Scene keeps them, made by clean_geometry; parts cleaned apart
    join with `concatenate` into what cleaning them together gives.

    vertices (V,3) float32 (those not finite or beyond MAX_COORDINATE set to 0),
    triangles (T,3) int32 into `vertices`, corner_normals (T,3,3) unit, corner_uvs
    (T,3,2), corner_generated, corner_object and corner_colors (T,3,3) finite,
    triangle_material,
    triangle_object and triangle_instance (T,) int32, face_normals (T,3) unit and
    triangle_area (T,) float32, all of the kept triangles; instance_transform (I,3,3)
    float32 finite and invertible, the rows triangle_instance indexes (-1: none); removed_unplaced and
    removed_zero_area: the triangle_object of each removed triangle, by why;
    material_range: (lowest, highest) triangle_material of all the triangles given,
    removed ones too (None without triangles); vertex_bounds: (lo, hi) (3,) float32 of
    the vertices not set to 0 (None without any), so that Scene.bounds, asked for by
    every render, needs no pass over the vertices.
    """
    vertices: np.ndarray
    triangles: np.ndarray
    corner_normals: np.ndarray
    corner_uvs: np.ndarray
    corner_generated: np.ndarray
    corner_colors: np.ndarray
    corner_object: np.ndarray
    triangle_material: np.ndarray
    triangle_object: np.ndarray
    triangle_instance: np.ndarray
    instance_transform: np.ndarray
    face_normals: np.ndarray
    triangle_area: np.ndarray
    removed_unplaced: np.ndarray
    removed_zero_area: np.ndarray
    material_range: tuple = None
    vertex_bounds: tuple = None

    @classmethod
    def concatenate(cls, parts):
        """One geometry of `parts` in order (vertex and instance indices moved past the
        earlier parts' vertices and instances): equal to clean_geometry of the parts'
        input arrays concatenated."""
        if not parts:
            return clean_geometry(np.zeros((0, 3)), np.zeros((0, 3)))
        offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
        joined = {name: np.concatenate([getattr(p, name) for p in parts])
                  for name in _PER_VERTEX + _PER_TRIANGLE + _PER_REMOVED + _PER_INSTANCE}
        first_instance = np.cumsum([0] + [len(p.instance_transform) for p in parts[:-1]])
        joined["triangle_instance"] = np.concatenate([
            np.where(p.triangle_instance >= 0, p.triangle_instance + np.int32(first), np.int32(-1))
            for p, first in zip(parts, first_instance)])
        ranges = [p.material_range for p in parts if p.material_range is not None]
        bounds = [p.vertex_bounds for p in parts if p.vertex_bounds is not None]
        return cls(triangles=np.concatenate([p.triangles + np.int32(offset) for p, offset in zip(parts, offsets)]),
                   material_range=(min(r[0] for r in ranges), max(r[1] for r in ranges)) if ranges else None,
                   vertex_bounds=(np.min([b[0] for b in bounds], axis=0), np.max([b[1] for b in bounds], axis=0))
                   if bounds else None, **joined)

    def views(self, parts):
        """`parts`, which this geometry concatenates, with their per-vertex, per-triangle
        and per-instance arrays as views of this one's (their triangles and instance
        indices aside, which count from their own first vertex and instance), so keeping
        both holds one copy."""
        out, first_vertex, first_triangle, first_instance = [], 0, 0, 0
        for part in parts:
            vertices = slice(first_vertex, first_vertex + len(part.vertices))
            triangles = slice(first_triangle, first_triangle + len(part.triangles))
            instances = slice(first_instance, first_instance + len(part.instance_transform))
            out.append(replace(part, **{name: getattr(self, name)[vertices] for name in _PER_VERTEX},
                               **{name: getattr(self, name)[triangles] for name in _PER_TRIANGLE
                                  if name != "triangle_instance"},
                               **{name: getattr(self, name)[instances] for name in _PER_INSTANCE}))
            first_vertex, first_triangle, first_instance = vertices.stop, triangles.stop, instances.stop
        return out


def clean_geometry(vertices, triangles, corner_normals=None, corner_uvs=None, triangle_material=None,
                   triangle_object=None, corner_generated=None, corner_colors=None, corner_object=None,
                   triangle_instance=None, instance_transform=None):
    """CleanGeometry of these arrays (Scene's fields of the same names): non-finite, too
    distant and zero-area triangles removed, corner normals renormalised (the face
    normal where they have no length; all of it without corner normals), UVs made
    finite, instance transforms not finite or not invertible the identity. Everything is per
    triangle, per vertex or per instance, so parts can be cleaned apart."""
    vertices = _f32(vertices if len(vertices) else np.zeros((0, 3)), (3,), "vertices")
    tris = np.asarray(triangles if len(triangles) else np.zeros((0, 3)), dtype=np.int64)
    if tris.ndim != 2 or tris.shape[1] != 3:
        raise SceneError(f"triangles: expected shape (T, 3), got {tris.shape}")
    if len(tris) and (tris.min() < 0 or tris.max() >= len(vertices)):
        raise SceneError("triangles: vertex index out of range")
    T = len(tris)
    triangle_material = np.zeros(T, np.int32) if triangle_material is None else \
        np.asarray(triangle_material, np.int32).reshape(-1)
    triangle_object = np.zeros(T, np.int32) if triangle_object is None else \
        np.asarray(triangle_object, np.int32).reshape(-1)
    triangle_instance = np.full(T, -1, np.int32) if triangle_instance is None else \
        np.asarray(triangle_instance, np.int32).reshape(-1)
    if len(triangle_material) != T or len(triangle_object) != T or len(triangle_instance) != T:
        raise SceneError("triangle_material / triangle_object / triangle_instance must have one entry per triangle")
    instance_transform = _instance_transforms(instance_transform)
    if T and (triangle_instance.min() < -1 or triangle_instance.max() >= len(instance_transform)):
        raise SceneError("triangle_instance: instance index out of range")
    material_range = (int(triangle_material.min()), int(triangle_material.max())) if T else None
    # float64: float32 cross products of large coordinates overflow, of tiny ones underflow.
    corners = vertices[tris].astype(np.float64)
    placed = np.all(np.isfinite(corners) & (np.abs(corners) < MAX_COORDINATE), axis=(1, 2))
    corners[~placed] = 0
    face_n = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    area2 = np.linalg.norm(face_n, axis=1)
    keep = placed & (area2 > 0) & (0.5 * area2 > np.finfo(np.float32).tiny)
    # Vertices only removed triangles use stay out of Embree and of the bounds.
    placed_vertices = np.all(np.isfinite(vertices) & (np.abs(vertices) < MAX_COORDINATE), axis=1)
    # Reduced along contiguous rows: min(axis=0) of a (V, 3) array is ~10x slower.
    coordinates = np.ascontiguousarray((vertices if np.all(placed_vertices) else vertices[placed_vertices]).T)
    vertex_bounds = (coordinates.min(axis=1), coordinates.max(axis=1)) if coordinates.shape[1] else None
    if not np.all(placed_vertices):
        vertices = np.where(placed_vertices[:, None], vertices, np.float32(0))
    face_normals = (face_n[keep] / area2[keep, None]).astype(np.float32)
    corner_normals = _per_corner(corner_normals, keep, 3, "corner_normals")
    if corner_normals is None:
        corner_normals = np.repeat(face_normals[:, None, :], 3, axis=1)
    else:
        n = np.nan_to_num(corner_normals)
        length = np.linalg.norm(n, axis=2, keepdims=True)
        good = length > 1e-12
        corner_normals = np.where(good, n / np.where(good, length, 1), face_normals[:, None, :]).astype(np.float32)
    # The other per-corner attributes: finite, zeros where not given.
    attributes = {}
    for name, values, width in (("corner_uvs", corner_uvs, 2), ("corner_generated", corner_generated, 3),
                                ("corner_colors", corner_colors, 3), ("corner_object", corner_object, 3)):
        kept = _per_corner(values, keep, width, name)
        attributes[name] = (np.zeros((int(keep.sum()), 3, width), np.float32) if kept is None
                            else np.nan_to_num(kept, posinf=0.0, neginf=0.0))
    return CleanGeometry(vertices=vertices, vertex_bounds=vertex_bounds,
                         triangles=np.ascontiguousarray(tris[keep], dtype=np.int32),
                         corner_normals=corner_normals, **attributes,
                         triangle_material=triangle_material[keep], triangle_object=triangle_object[keep],
                         triangle_instance=triangle_instance[keep], instance_transform=instance_transform,
                         face_normals=face_normals, triangle_area=(0.5 * area2[keep]).astype(np.float32),
                         removed_unplaced=triangle_object[~placed], removed_zero_area=triangle_object[placed & ~keep],
                         material_range=material_range)


def _instance_transforms(values):
    """(I,3,3) float32 of the instances' transforms (none for None); one not finite or
    not invertible becomes the identity."""
    if values is None:
        return np.zeros((0, 3, 3), np.float32)
    values = np.asarray(values, np.float32)
    if values.ndim != 3 or values.shape[1:] != (3, 3):
        raise SceneError(f"instance_transform: expected shape (I, 3, 3), got {values.shape}")
    with np.errstate(all="ignore"):
        usable = np.all(np.isfinite(values), axis=(1, 2)) & (np.abs(np.linalg.det(values.astype(np.float64))) > 1e-30)
    return np.ascontiguousarray(np.where(usable[:, None, None], values, np.eye(3, dtype=np.float32)))


def normal_transform(linear):
    """(n,3,3) matrices taking object-space normals to world space, of the linear parts
    (n,3,3) of object-to-world matrices: their inverse transpose times |det|, the
    cofactor matrix [c1 x c2, c2 x c0, c0 x c1] (columns c_i) times the determinant's
    sign. Normals are renormalised after it, so the positive factor does not matter."""
    c0, c1, c2 = linear[:, :, 0], linear[:, :, 1], linear[:, :, 2]
    sign = np.sign(np.einsum("ni,ni->n", c0, np.cross(c1, c2)))
    return np.stack([np.cross(c1, c2), np.cross(c2, c0), np.cross(c0, c1)], axis=2) * sign[:, None, None]


def _per_corner(values, keep, width, name):
    if values is None:
        return None
    values = np.asarray(values, np.float32)
    if values.shape != (len(keep), 3, width):
        raise SceneError(f"{name}: expected shape ({len(keep)}, 3, {width}), got {values.shape}")
    return np.ascontiguousarray(values[keep])


def _pass_index(values, count, name):
    """`count` int32 pass indices (zeros for None); SceneError for another count."""
    if values is None:
        return np.zeros(count, np.int32)
    index = np.asarray(values).reshape(-1)
    if len(index) != count or (count and not np.issubdtype(index.dtype, np.integer)):
        raise SceneError(f"{name}: expected {count} integers, got {len(index)} of {index.dtype}")
    return index.astype(np.int32)


@dataclass
class Scene:
    """Triangles with per-corner normals and UVs, materials, lights, camera, world.

    vertices (V,3) float32, triangles (T,3) int32, corner_normals (T,3,3) float32 unit
    shading normals per triangle corner (flat faces repeat the face normal), corner_uvs
    (T,3,2), corner_generated, corner_object and corner_colors (T,3,3) the corners'
    Generated and Object coordinates and colour attribute (zeros when not given),
    triangle_material (T,) int32 index into materials, object_names and
    triangle_object (T,) int32 for messages, object_pass_index (len(object_names),) int32
    Blender's object pass index (the Object Index pass; 0 by default), triangle_instance
    (T,) int32 index into instance_transform (I,3,3) float32, the linear part of the
    object-to-world matrix of the instance the triangle belongs to (-1 = none: object
    space is world space, the default), world an
    Environment (the background's radiance maps) or world_color (3,) a constant
    background radiance instead; after construction world_color is the world's mean.
    light_groups: the names of the light groups (Blender's view layer light groups, in
    order), one pass each; object_light_group (len(object_names),) int32 the group index
    of each object's emissive triangles, world_light_group the world's (-1: no group).

    Construction drops what cannot render and clamps what is out of range, each with one
    line in `warnings` naming the object, material or light: non-finite, too distant and
    zero-area triangles, lights that cannot emit (Lights.cleaned), out-of-range material
    values, negative or non-finite world radiance, and an empty scene. `from_clean` takes
    geometry cleaned beforehand (clean_geometry, e.g. by parts) instead.
    """
    vertices: np.ndarray
    triangles: np.ndarray
    materials: Materials
    lights: Lights
    camera: Camera
    corner_normals: np.ndarray = None
    corner_uvs: np.ndarray = None
    triangle_material: np.ndarray = None
    triangle_object: np.ndarray = None
    object_names: list = field(default_factory=list)
    object_pass_index: np.ndarray = None
    world: Environment = None
    world_color: np.ndarray = None
    corner_generated: np.ndarray = None
    corner_colors: np.ndarray = None
    corner_object: np.ndarray = None
    triangle_instance: np.ndarray = None
    instance_transform: np.ndarray = None
    light_groups: list = field(default_factory=list)
    object_light_group: np.ndarray = None
    world_light_group: int = -1
    warnings: list = field(default_factory=list)
    # Geometry already cleaned: replaces the triangle arrays above (from_clean).
    clean: InitVar[CleanGeometry] = None

    @classmethod
    def from_clean(cls, geometry, materials, lights, camera, **rest):
        """The Scene of a CleanGeometry, not cleaned again; the same Scene, warnings
        included, as one given the arrays `geometry` was cleaned from."""
        return cls(vertices=geometry.vertices, triangles=geometry.triangles, materials=materials, lights=lights,
                   camera=camera, clean=geometry, **rest)

    def __post_init__(self, clean):
        self.lights, light_warnings = self.lights.cleaned()
        self.warnings = list(self.warnings) + light_warnings
        if clean is None:
            clean = clean_geometry(self.vertices, self.triangles, self.corner_normals, self.corner_uvs,
                                   self.triangle_material, self.triangle_object, self.corner_generated,
                                   self.corner_colors, self.corner_object, self.triangle_instance,
                                   self.instance_transform)
        if clean.material_range is not None and (clean.material_range[0] < 0
                                                 or clean.material_range[1] >= len(self.materials)):
            raise SceneError("triangle_material: material index out of range")
        for removed, what in ((clean.removed_unplaced, "non-finite or too distant (beyond 1e12)"),
                              (clean.removed_zero_area, "zero-area")):
            if len(removed):
                objects = sorted({self._object_name(i) for i in np.unique(removed)})
                self.warnings.append(f"removed {len(removed)} {what} triangles (in "
                                     f"{', '.join(objects[:5])}{'...' if len(objects) > 5 else ''})")
        self.vertices, self._vertex_bounds = clean.vertices, clean.vertex_bounds
        self.triangles, self.corner_normals, self.corner_uvs = clean.triangles, clean.corner_normals, clean.corner_uvs
        self.corner_generated, self.corner_colors = clean.corner_generated, clean.corner_colors
        self.corner_object = clean.corner_object
        self.triangle_material, self.triangle_object = clean.triangle_material, clean.triangle_object
        self.triangle_instance, self.instance_transform = clean.triangle_instance, clean.instance_transform
        self.face_normals, self.triangle_area = clean.face_normals, clean.triangle_area
        self.world = self._clean_world()
        self.world_color = self.world.mean.astype(np.float32)
        if len(self.triangles) == 0:
            self.warnings.append("the scene has no geometry: only the world and lights seen directly render")
        self.object_pass_index = _pass_index(self.object_pass_index, len(self.object_names), "object_pass_index")
        self._check_light_groups()
        self._clean_materials()
        emissive_materials = np.max(self.materials.emission, axis=1) > 0
        self.emissive_triangles = np.flatnonzero(emissive_materials[self.triangle_material]).astype(np.int32)

    def _check_light_groups(self):
        self.light_groups = list(self.light_groups)
        count = len(self.light_groups)
        groups = self.object_light_group
        groups = np.full(len(self.object_names), -1, np.int32) if groups is None \
            else np.asarray(groups, np.int32).reshape(-1)
        if len(groups) != len(self.object_names):
            raise SceneError(f"object_light_group: expected {len(self.object_names)} entries, got {len(groups)}")
        self.object_light_group = groups
        self.world_light_group = int(self.world_light_group)
        lights = self.lights
        for name, values in (("object_light_group", groups), ("world_light_group", [self.world_light_group]),
                             ("lights.point_group", lights.point_group), ("lights.area_group", lights.area_group),
                             ("lights.sun_group", lights.sun_group)):
            if np.any((np.asarray(values) < -1) | (np.asarray(values) >= count)):
                raise SceneError(f"{name}: light group index out of range (-1 .. {count - 1})")

    def triangle_light_group(self, triangles):
        """The light group (-1: none) of the objects of `triangles` (indices)."""
        objects = self.triangle_object[triangles]
        known = (objects >= 0) & (objects < len(self.object_light_group))
        return np.where(known, self.object_light_group[np.where(known, objects, 0)], -1) \
            if len(self.object_light_group) else np.full(len(objects), -1, np.int32)

    def _clean_world(self):
        if self.world is None:
            color = np.zeros(3) if self.world_color is None else np.asarray(self.world_color, np.float64).reshape(3)
            if not np.all(np.isfinite(color) & (color >= 0)):
                self.warnings.append("world colour is negative or not finite, set to black")
                color = np.zeros(3)
            return Environment.constant(color)
        world = self.world
        maps = [world.radiance] + ([] if world.camera_radiance is None else [world.camera_radiance])
        for image in maps:
            if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] < 1 or image.shape[1] < 1:
                raise SceneError(f"world: expected (H, W, 3) radiance maps, got {image.shape}")
        if all(np.all(np.isfinite(m) & (m >= 0)) for m in maps):
            return world
        self.warnings.append("world radiance map: negative or non-finite pixels set to black")
        clean = [np.where(np.isfinite(m) & (m >= 0), m, 0.0) for m in maps]
        return Environment(clean[0], clean[1] if len(clean) > 1 else None)

    def _object_name(self, object_index):
        i = int(object_index)
        return self.object_names[i] if i < len(self.object_names) else f"object {i}"

    def _clean_materials(self):
        m = self.materials
        count = len(m)
        for name, default in _OPTIONAL_MATERIAL_FIELDS.items():
            if getattr(m, name) is None:
                dtype = np.int32 if name in _INT_MATERIAL_FIELDS else np.float32
                setattr(m, name, np.full((count,) + np.shape(default), default, dtype))
        m.normal_space = np.clip(m.normal_space, 0, len(NORMAL_SPACES) - 1).astype(np.int32)
        m.bump_object_space = (np.asarray(m.bump_object_space) != 0).astype(np.int32)
        m.bump_correction = (np.asarray(m.bump_correction) != 0).astype(np.int32)
        for name in ("diffuse", "specular_tint", "specular_f0", "dielectric_f0", "emission", "roughness",
                     "transmission", "metallic", "diffuse_scale", "ior", "transmission_tint", "multiscatter",
                     "layer_weight", "layer_f0", "layer_ior", "layer_multiscatter", "alpha",
                     "normal_strength", "bump_strength", "bump_distance", "specular_dielectric", "specular_ior",
                     "specular_f82", "specular_multiscatter", "roughness_weight", "ior_weight",
                     "specular_ior_weight", "specular_fss_weight"):
            value = np.asarray(getattr(m, name), np.float32)
            tail = (3,) if name in ("diffuse", "specular_tint", "specular_f0", "dielectric_f0", "emission",
                                    "transmission_tint", "layer_f0", "specular_dielectric", "specular_f82",
                                    "specular_multiscatter", "specular_fss_weight") else ()
            if value.shape != (count,) + tail:
                raise SceneError(f"materials.{name}: expected shape {(count,) + tail}, got {value.shape}")
            bad = ~np.isfinite(value) if value.ndim == 1 else ~np.all(np.isfinite(value), axis=1)
            high = MATERIAL_MAXIMA.get(name, 1.0)
            low = 1.0 if name in ("ior", "layer_ior", "specular_ior") else (-high if name == "bump_distance" else 0.0)
            # Non-finite values become the low end (an infinite emission is no usable light).
            clipped = np.clip(np.nan_to_num(value, nan=low, posinf=high if high < np.inf else low, neginf=low),
                              low, high)
            out_of_range = bad | (np.any(clipped != value, axis=-1) if value.ndim > 1 else clipped != value)
            for i in np.flatnonzero(out_of_range):
                self.warnings.append(f"material '{m.names[i]}': {name} out of range or not finite, "
                                     f"clamped to [{low}, {high}]")
            setattr(m, name, clipped.astype(np.float32))
        for name in ("base_texture", "roughness_texture", "metallic_texture", "alpha_texture", "normal_texture",
                     "bump_texture", "mix_texture", "mix_first", "mix_second"):
            index = np.asarray(getattr(m, name), np.int32).reshape(-1)
            if len(index) != count:
                raise SceneError(f"materials.{name}: expected {count} entries, got {len(index)}")
            if name.endswith("_texture"):
                index[(index >= len(m.textures)) | (index < -1)] = -1
            setattr(m, name, index)
        # A mix's materials come after its own row (so nesting ends); else it is its constant merge.
        own = np.arange(count)
        mixes = m.mix_texture >= 0
        broken = mixes & ~((m.mix_first > own) & (m.mix_first < count) & (m.mix_second > own) & (m.mix_second < count))
        for i in np.flatnonzero(broken):
            self.warnings.append(f"material '{m.names[i]}': Mix Shader rows out of range, "
                                 "rendered with its mean factor")
        m.mix_texture[broken] = -1
        m.pass_index = _pass_index(m.pass_index, count, "materials.pass_index")

    @property
    def bounds(self):
        """(lo, hi) of all geometry and light positions."""
        pts = [np.stack(self._vertex_bounds) if self._vertex_bounds is not None else self.vertices[:0],
               self.lights.point_position, self.lights.area_center]
        pts = np.concatenate([p for p in pts if len(p)]) if any(len(p) for p in pts) else np.zeros((1, 3), np.float32)
        return pts.min(axis=0), pts.max(axis=0)

    @property
    def radius(self):
        """Bounding-sphere radius of the scene: the length unit of scale-free settings."""
        lo, hi = self.bounds
        return max(float(np.linalg.norm(hi - lo)) * 0.5, 1e-6)
