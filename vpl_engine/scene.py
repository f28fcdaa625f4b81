"""The scene the core renders: geometry, materials, lights, camera as arrays.

Everything is in world space, metres (whatever unit the scene uses), scene-linear RGB.
Construction validates and cleans the arrays (`SceneError` names what is wrong), so the
rest of the core can trust them: finite, correctly shaped, float32/int32.
"""
from dataclasses import dataclass, field
import numpy as np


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
    emission       (M,3) emitted radiance (both sides, as Cycles' mesh emission)
    base_texture, roughness_texture, metallic_texture  (M,) int32 index into `textures`
        or -1. A base texture replaces `diffuse`/`specular_f0`'s colour as Principled
        does: diffuse = tex * diffuse_scale, f0 = lerp(dielectric_f0, tex, metallic).
    metallic       (M,)  kept for textured re-evaluation
    dielectric_f0  (M,3) f0 of the non-metal part
    diffuse_scale  (M,)  weight of the diffuse lobe, before base colour
    names          M material names (for messages)
    """
    names: list
    diffuse: np.ndarray
    specular_tint: np.ndarray
    specular_f0: np.ndarray
    roughness: np.ndarray
    transmission: np.ndarray
    ior: np.ndarray
    emission: np.ndarray
    metallic: np.ndarray
    dielectric_f0: np.ndarray
    diffuse_scale: np.ndarray
    base_texture: np.ndarray
    roughness_texture: np.ndarray
    metallic_texture: np.ndarray
    textures: list = field(default_factory=list)

    @classmethod
    def build(cls, entries, textures=()):
        """From a list of dicts with the keys above (missing keys take defaults)."""
        defaults = dict(diffuse=(0.8, 0.8, 0.8), specular_tint=(1.0, 1.0, 1.0), specular_f0=(0.0, 0.0, 0.0),
                        roughness=0.5, transmission=0.0, ior=1.5, emission=(0.0, 0.0, 0.0), metallic=0.0,
                        dielectric_f0=(0.0, 0.0, 0.0), diffuse_scale=1.0, base_texture=-1,
                        roughness_texture=-1, metallic_texture=-1)
        entries = [dict(defaults, **e) for e in entries] or [dict(defaults, name="default")]
        def col(k, dtype=np.float32):
            return np.array([e[k] for e in entries], dtype=dtype)
        return cls(names=[e.get("name", f"material {i}") for i, e in enumerate(entries)],
                   diffuse=col("diffuse"), specular_tint=col("specular_tint"), specular_f0=col("specular_f0"),
                   roughness=col("roughness"), transmission=col("transmission"), ior=col("ior"),
                   emission=col("emission"), metallic=col("metallic"), dielectric_f0=col("dielectric_f0"),
                   diffuse_scale=col("diffuse_scale"), base_texture=col("base_texture", np.int32),
                   roughness_texture=col("roughness_texture", np.int32),
                   metallic_texture=col("metallic_texture", np.int32), textures=list(textures))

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
                  "area": len(self.area_center if self.area_center is not None else ())}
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


@dataclass
class Scene:
    """Triangles with per-corner normals and UVs, materials, lights, camera, world.

    vertices (V,3) float32, triangles (T,3) int32, corner_normals (T,3,3) float32 unit
    shading normals per triangle corner (flat faces repeat the face normal), corner_uvs
    (T,3,2), triangle_material (T,) int32 index into materials, object_names and
    triangle_object (T,) int32 for messages, world_color (3,) background radiance.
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
    world_color: np.ndarray = None
    warnings: list = field(default_factory=list)

    def __post_init__(self):
        self.vertices = _f32(self.vertices if len(self.vertices) else np.zeros((0, 3)), (3,), "vertices")
        tris = np.asarray(self.triangles if len(self.triangles) else np.zeros((0, 3)), dtype=np.int64)
        if tris.ndim != 2 or tris.shape[1] != 3:
            raise SceneError(f"triangles: expected shape (T, 3), got {tris.shape}")
        if len(tris) and (tris.min() < 0 or tris.max() >= len(self.vertices)):
            raise SceneError("triangles: vertex index out of range")
        T = len(tris)
        self.triangle_material = np.zeros(T, np.int32) if self.triangle_material is None else \
            np.asarray(self.triangle_material, np.int32).reshape(-1)
        self.triangle_object = np.zeros(T, np.int32) if self.triangle_object is None else \
            np.asarray(self.triangle_object, np.int32).reshape(-1)
        if len(self.triangle_material) != T or len(self.triangle_object) != T:
            raise SceneError("triangle_material / triangle_object must have one entry per triangle")
        if T and (self.triangle_material.min() < 0 or self.triangle_material.max() >= len(self.materials)):
            raise SceneError("triangle_material: material index out of range")
        corners = self.vertices[tris]
        face_n = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        area2 = np.linalg.norm(face_n, axis=1)
        finite = np.all(np.isfinite(corners), axis=(1, 2))
        keep = finite & (area2 > 0)
        if not np.all(keep):
            bad_objects = sorted({self._object_name(i) for i in np.flatnonzero(~keep)})
            self.warnings.append(f"removed {int((~keep).sum())} degenerate or non-finite triangles "
                                 f"(in {', '.join(bad_objects[:5])}{'...' if len(bad_objects) > 5 else ''})")
        self.face_normals = (face_n[keep] / area2[keep, None]).astype(np.float32)
        self.triangle_area = (0.5 * area2[keep]).astype(np.float32)
        self.triangles = np.ascontiguousarray(tris[keep], dtype=np.int32)
        self.triangle_material = self.triangle_material[keep]
        self.triangle_object = self.triangle_object[keep]
        self.corner_normals = self._per_corner(self.corner_normals, keep, 3, "corner_normals")
        if self.corner_normals is None:
            self.corner_normals = np.repeat(self.face_normals[:, None, :], 3, axis=1)
        else:
            n = np.nan_to_num(self.corner_normals)
            length = np.linalg.norm(n, axis=2, keepdims=True)
            good = length > 1e-12
            self.corner_normals = np.where(good, n / np.where(good, length, 1), self.face_normals[:, None, :]).astype(np.float32)
        self.corner_uvs = self._per_corner(self.corner_uvs, keep, 2, "corner_uvs")
        if self.corner_uvs is None:
            self.corner_uvs = np.zeros((len(self.triangles), 3, 2), np.float32)
        self.corner_uvs = np.nan_to_num(self.corner_uvs)
        self.world_color = np.zeros(3, np.float32) if self.world_color is None else \
            np.maximum(np.nan_to_num(np.asarray(self.world_color, np.float32).reshape(3)), 0)
        self._clean_materials()
        self.emissive_triangles = np.flatnonzero(
            np.max(self.materials.emission[self.triangle_material], axis=1) > 0).astype(np.int32)

    def _object_name(self, tri_index):
        i = int(self.triangle_object[tri_index])
        return self.object_names[i] if i < len(self.object_names) else f"object {i}"

    def _per_corner(self, values, keep, width, name):
        if values is None:
            return None
        values = np.asarray(values, np.float32)
        if values.shape != (len(keep), 3, width):
            raise SceneError(f"{name}: expected shape ({len(keep)}, 3, {width}), got {values.shape}")
        return np.ascontiguousarray(values[keep])

    def _clean_materials(self):
        m = self.materials
        for name in ("diffuse", "specular_tint", "specular_f0", "dielectric_f0", "emission", "roughness",
                     "transmission", "metallic", "diffuse_scale", "ior"):
            value = getattr(m, name)
            bad = ~np.isfinite(value) if value.ndim == 1 else ~np.all(np.isfinite(value), axis=1)
            high = 1.0 if name not in ("emission", "ior") else np.inf
            low = 1.0 if name == "ior" else 0.0
            clipped = np.clip(np.nan_to_num(value, nan=low, posinf=high, neginf=low), low, high)
            out_of_range = bad | (np.any(clipped != value, axis=-1) if value.ndim > 1 else clipped != value)
            for i in np.flatnonzero(out_of_range):
                self.warnings.append(f"material '{m.names[i]}': {name} out of range, clamped to [{low}, {high}]")
            setattr(m, name, clipped.astype(np.float32))
        for name in ("base_texture", "roughness_texture", "metallic_texture"):
            index = getattr(m, name)
            index[(index >= len(m.textures)) | (index < -1)] = -1

    @property
    def bounds(self):
        """(lo, hi) of all geometry and light positions."""
        pts = [self.vertices.reshape(-1, 3), self.lights.point_position, self.lights.area_center]
        pts = np.concatenate([p for p in pts if len(p)]) if any(len(p) for p in pts) else np.zeros((1, 3), np.float32)
        return pts.min(axis=0), pts.max(axis=0)

    @property
    def radius(self):
        """Bounding-sphere radius of the scene: the length unit of scale-free settings."""
        lo, hi = self.bounds
        return max(float(np.linalg.norm(hi - lo)) * 0.5, 1e-6)
